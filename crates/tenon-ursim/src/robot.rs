//! The emulated controller: registers, the program's command loop, Cartesian motion and the
//! contact simulator underneath.
//!
//! [`Robot::tick`] runs once per control cycle (2 ms of wall time at 500 Hz). It does what a
//! URScript program speaking ur_rtde's register handshake does in one `sync()` (docs/research/protocols.md
//! 2.3), then advances the motion and the contact model by the cycle's simulated time:
//! - command 255 ends the program; real-time commands (speedL, servoL) set the motion and
//!   write "ready" (1); command 0 clears; any other command runs once and writes "done" (2),
//!   a synchronous move only when it has finished;
//! - motion is kinematic in Cartesian space (no joints: `actual_q` is a fixed nominal
//!   configuration): trapezoidal moveL, speedL with an acceleration limit, servoL
//!   interpolation, stops at the commanded deceleration;
//! - the commanded TCP pose drives [`ContactSim`], whose wrench, through the sensor model,
//!   becomes `actual_TCP_force`. A force above the limit is a protective stop, as on a UR:
//!   motion halts, the arm backs to the last pose below the limit, commands are refused
//!   until the dashboard's `unlock protective stop`.

use std::collections::BTreeMap;
use std::time::Instant;

use nalgebra::{UnitQuaternion, Vector3};
use tenon_core::check::Limit;
use tenon_core::{Pose, Wrench};
use tenon_rtde::robot::{cmd, runtime, safety_bits};
use tenon_rtde::types::{RtdeType, Value};
use tenon_sim::{ContactSim, FtSensor};

use crate::config::UrSimConfig;
use crate::error::UrSimError;

/// The heartbeat's input int register above the offset.
const HEARTBEAT: usize = tenon_rtde::robot::HEARTBEAT_REGISTER as usize;
/// `robot_mode` RUNNING.
const ROBOT_MODE_RUNNING: i32 = 7;
/// `safety_mode` NORMAL.
const SAFETY_NORMAL: i32 = 1;
/// `safety_mode` PROTECTIVE_STOP.
const SAFETY_PROTECTIVE_STOP: i32 = 3;
/// `robot_status_bits`: power on.
const STATUS_POWER_ON: u32 = 1 << 0;
/// `robot_status_bits`: program running.
const STATUS_PROGRAM_RUNNING: u32 = 1 << 1;
/// The nominal joint positions reported (the emulator has no kinematics), radians.
const NOMINAL_Q: [f64; 6] = {
    use std::f64::consts::FRAC_PI_2;
    [0.0, -FRAC_PI_2, FRAC_PI_2, -FRAC_PI_2, -FRAC_PI_2, 0.0]
};

/// Tool speeds a controller takes (ur_rtde's range): anything else from the wire is refused.
const WIRE_SPEED: Limit = Limit::closed(0.0, 3.0, "m/s", "the UR's tool speed range");
/// Tool rotation speeds, rad/s.
const WIRE_ANGULAR_SPEED: Limit = Limit::closed(
    0.0,
    2.0 * std::f64::consts::PI,
    "rad/s",
    "a turn a second at most",
);
/// Tool accelerations, m/s^2.
const WIRE_ACCEL: Limit = Limit::closed(0.0, 150.0, "m/s^2", "the UR's tool acceleration range");

/// A trapezoidal profile over a unit path.
#[derive(Debug, Clone, Copy)]
struct Profile {
    v: f64,
    a: f64,
    t_acc: f64,
    total: f64,
}

impl Profile {
    fn new(v: f64, a: f64) -> Self {
        if v * v / a >= 1.0 {
            // Triangle: never reaches v.
            let t_acc = (1.0 / a).sqrt();
            Self {
                v: a * t_acc,
                a,
                t_acc,
                total: 2.0 * t_acc,
            }
        } else {
            let t_acc = v / a;
            Self {
                v,
                a,
                t_acc,
                total: 2.0 * t_acc + (1.0 - v * t_acc) / v,
            }
        }
    }

    /// Position and speed along the unit path at time `t`.
    fn at(&self, t: f64) -> (f64, f64) {
        let t = t.clamp(0.0, self.total);
        let cruise_end = self.total - self.t_acc;
        if t < self.t_acc {
            (0.5 * self.a * t * t, self.a * t)
        } else if t <= cruise_end {
            (
                0.5 * self.a * self.t_acc * self.t_acc + self.v * (t - self.t_acc),
                self.v,
            )
        } else {
            let r = self.total - t;
            (1.0 - 0.5 * self.a * r * r, self.a * r)
        }
    }
}

#[derive(Debug, Clone)]
enum Motion {
    Idle,
    Line {
        from: Pose,
        to: Pose,
        profile: Profile,
        t: f64,
        asynchronous: bool,
    },
    Speed {
        twist: [f64; 6],
        accel: f64,
        remaining_s: Option<f64>,
    },
    Servo {
        target: Pose,
        remaining_s: f64,
    },
    Stop {
        decel: f64,
    },
}

/// What a non-real-time command waits for before it reports done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Busy {
    None,
    /// Until the motion is idle.
    Motion,
}

/// A snapshot for tests and the CLI.
#[derive(Debug, Clone, PartialEq)]
pub struct Snapshot {
    /// Simulated seconds since power-on.
    pub time_s: f64,
    /// The TCP pose.
    pub base_from_tcp: Pose,
    /// `actual_TCP_force`.
    pub tcp_force: [f64; 6],
    /// `safety_mode`.
    pub safety_mode: i32,
    /// `runtime_state`.
    pub runtime_state: u32,
    /// Protective stops so far.
    pub protective_stops: u32,
    /// Whether the TCP is moving.
    pub moving: bool,
    /// Programs received on the script port.
    pub programs_loaded: u32,
}

/// The emulated controller's whole state.
#[derive(Debug)]
pub struct Robot {
    cfg: UrSimConfig,
    sim: ContactSim,
    sensor: FtSensor,
    time_s: f64,
    lin_vel: Vector3<f64>,
    ang_vel: Vector3<f64>,
    motion: Motion,
    target: Pose,
    /// Input fields written by clients, by name.
    inputs: BTreeMap<String, Value>,
    /// Which connection owns each input field.
    owners: BTreeMap<String, u64>,
    out_int: [i32; 48],
    out_double: [f64; 48],
    runtime_state: u32,
    offset: usize,
    executing: bool,
    busy: Busy,
    safety_mode: i32,
    safety_bits: u32,
    tcp_force: [f64; 6],
    last_safe: Pose,
    last_input: Instant,
    /// The watchdog stopped a real-time motion; the command is not taken up again until the
    /// client writes anew.
    watchdog_tripped: bool,
    protective_stops: u32,
    programs_loaded: u32,
    /// tenon's move heartbeat: the last value seen and how long it has not changed, s (`None`
    /// for a program without one).
    heartbeat: Option<(i32, f64)>,
}

fn integrate(pose: &Pose, lin: &Vector3<f64>, ang: &Vector3<f64>, dt: f64) -> Pose {
    let turn = UnitQuaternion::from_scaled_axis(ang * dt);
    Pose::new(pose.translation_m + lin * dt, turn * pose.rotation)
}

impl Robot {
    /// A powered-on robot at the configured start, no program running.
    pub fn new(cfg: &UrSimConfig) -> Result<Self, UrSimError> {
        cfg.validate()?;
        let params = cfg
            .sim
            .to_params()
            .map_err(|e| UrSimError::Config(format!("sim: {e}")))?;
        let start = params.base_from_hole
            * cfg
                .start_in_hole
                .to_pose()
                .map_err(|e| UrSimError::Config(format!("start_in_hole: {e}")))?;
        let sim = ContactSim::new(params, start).map_err(UrSimError::Sim)?;
        let sensor = FtSensor::new(&cfg.sensor, cfg.seed).map_err(UrSimError::Sim)?;
        let mut r = Self {
            cfg: cfg.clone(),
            sim,
            sensor,
            time_s: 0.0,
            lin_vel: Vector3::zeros(),
            ang_vel: Vector3::zeros(),
            motion: Motion::Idle,
            target: start,
            inputs: BTreeMap::new(),
            owners: BTreeMap::new(),
            out_int: [0; 48],
            out_double: [0.0; 48],
            runtime_state: runtime::STOPPED,
            offset: 0,
            executing: false,
            busy: Busy::None,
            safety_mode: SAFETY_NORMAL,
            safety_bits: safety_bits::NORMAL,
            tcp_force: [0.0; 6],
            last_safe: start,
            last_input: Instant::now(),
            watchdog_tripped: false,
            protective_stops: 0,
            programs_loaded: 0,
            heartbeat: None,
        };
        // Let the sensor filter settle at power-on.
        for _ in 0..50 {
            r.read_sensor(0.01);
        }
        Ok(r)
    }

    /// A snapshot.
    pub fn snapshot(&self) -> Snapshot {
        Snapshot {
            time_s: self.time_s,
            base_from_tcp: self.sim.base_from_tcp(),
            tcp_force: self.tcp_force,
            safety_mode: self.safety_mode,
            runtime_state: self.runtime_state,
            protective_stops: self.protective_stops,
            moving: !matches!(self.motion, Motion::Idle),
            programs_loaded: self.programs_loaded,
        }
    }

    fn read_sensor(&mut self, dt: f64) {
        let truth = self.sensor.true_wrench(&self.sim);
        let reading = self.sensor.read(&truth, dt);
        // About the TCP, then in base axes, as `actual_TCP_force`.
        let in_tcp = reading.transformed(&self.sensor.tcp_from_sensor());
        let r = self.sim.base_from_tcp().rotation;
        let w = Wrench::new(r * in_tcp.force_n, r * in_tcp.torque_nm);
        self.tcp_force = w.to_array();
    }

    // --- Registers -------------------------------------------------------------------

    fn int_in(&self, k: usize) -> i32 {
        match self
            .inputs
            .get(&format!("input_int_register_{}", self.offset + k))
        {
            Some(Value::Int32(v)) => *v,
            _ => 0,
        }
    }

    fn dbl_in(&self, k: usize) -> f64 {
        match self
            .inputs
            .get(&format!("input_double_register_{}", self.offset + k))
        {
            Some(Value::Double(v)) => *v,
            _ => 0.0,
        }
    }

    fn pose_in(&self) -> Option<Pose> {
        let p: [f64; 6] = std::array::from_fn(|k| self.dbl_in(k));
        p.iter().all(|v| v.is_finite()).then(|| Pose::from_ur(p))
    }

    fn set_state_register(&mut self, v: i32) {
        self.out_int[self.offset] = v;
    }

    fn set_progress(&mut self, running: bool) {
        self.out_int[self.offset + 2] = if running { 1 << 15 } else { -1 };
    }

    /// Claims input fields for connection `conn`; returns, per field, `None` if it was
    /// granted or the owner's id.
    pub fn claim_inputs(&mut self, conn: u64, names: &[String]) -> Vec<Option<u64>> {
        let held: Vec<Option<u64>> = names
            .iter()
            .map(|n| self.owners.get(n).copied().filter(|o| *o != conn))
            .collect();
        if held.iter().all(Option::is_none) {
            for n in names {
                self.owners.insert(n.clone(), conn);
            }
        }
        held
    }

    /// Writes input fields (an input data package).
    pub fn write_inputs(&mut self, fields: &[(String, Value)]) {
        for (n, v) in fields {
            self.inputs.insert(n.clone(), *v);
        }
        self.last_input = Instant::now();
        self.watchdog_tripped = false;
    }

    /// A connection closed: its inputs are free again, and if it was driving the program,
    /// motion stops (a UR stops when its controlling client goes away).
    pub fn release(&mut self, conn: u64) {
        let cmd_reg = format!("input_int_register_{}", self.offset);
        let drove = self.owners.get(&cmd_reg) == Some(&conn);
        self.owners.retain(|_, o| *o != conn);
        if drove && !matches!(self.motion, Motion::Idle) {
            tracing::warn!("the controlling client disconnected: stopping");
            self.motion = Motion::Stop { decel: 10.0 };
        }
    }

    /// The value of output field `name` of type `ty`.
    pub fn output(&self, name: &str, ty: RtdeType) -> Value {
        let pose = self.sim.base_from_tcp();
        let v6 = |a: [f64; 6]| Value::Vector6d(a);
        let reg = |prefix: &str| -> Option<usize> {
            name.strip_prefix(prefix)
                .and_then(|d| d.parse::<usize>().ok())
        };
        let v = match name {
            "timestamp" => Value::Double(self.time_s),
            "actual_TCP_pose" => v6(pose.to_ur()),
            "target_TCP_pose" => v6(self.target.to_ur()),
            "actual_TCP_speed" | "target_TCP_speed" => v6([
                self.lin_vel.x,
                self.lin_vel.y,
                self.lin_vel.z,
                self.ang_vel.x,
                self.ang_vel.y,
                self.ang_vel.z,
            ]),
            "actual_TCP_force" | "ft_raw_wrench" => v6(self.tcp_force),
            "actual_q" | "target_q" => v6(NOMINAL_Q),
            "robot_mode" => Value::Int32(ROBOT_MODE_RUNNING),
            "safety_mode" | "safety_status" => Value::Int32(self.safety_mode),
            "runtime_state" => Value::Uint32(self.runtime_state),
            "robot_status_bits" => Value::Uint32(
                STATUS_POWER_ON
                    | if self.runtime_state == runtime::PLAYING {
                        STATUS_PROGRAM_RUNNING
                    } else {
                        0
                    },
            ),
            "safety_status_bits" => Value::Uint32(self.safety_bits),
            "speed_scaling" | "target_speed_fraction" => Value::Double(1.0),
            "tcp_force_scalar" => Value::Double(
                Vector3::new(self.tcp_force[0], self.tcp_force[1], self.tcp_force[2]).norm(),
            ),
            "joint_mode" => Value::Vector6Int32([253; 6]),
            "actual_main_voltage" | "actual_robot_voltage" => Value::Double(48.0),
            _ => {
                if let Some(k) = reg("output_int_register_").filter(|k| *k < 48) {
                    Value::Int32(self.out_int[k])
                } else if let Some(k) = reg("output_double_register_").filter(|k| *k < 48) {
                    Value::Double(self.out_double[k])
                } else if let Some(v) = self.inputs.get(name) {
                    *v
                } else {
                    ty.zero()
                }
            }
        };
        if v.rtde_type() == ty { v } else { ty.zero() }
    }

    // --- The program ---------------------------------------------------------------------

    /// A program arrived on the script port. `offset` is its register offset (0 or 24).
    /// Starts a program at register `offset`; `heartbeat`: it is tenon's, whose asynchronous
    /// moves stop when the heartbeat register goes quiet ([`tenon_rtde::robot::MOVE_WATCHDOG_S`]).
    pub fn load_program(&mut self, offset: usize, heartbeat: bool) {
        self.offset = if offset == 24 { 24 } else { 0 };
        self.heartbeat = heartbeat.then(|| (self.int_in(HEARTBEAT), 0.0));
        self.runtime_state = runtime::PLAYING;
        self.executing = false;
        self.busy = Busy::None;
        self.programs_loaded += 1;
        self.set_progress(false);
        self.set_state_register(1);
    }

    /// The dashboard's `stop`.
    pub fn stop_program(&mut self) {
        if self.runtime_state == runtime::PLAYING {
            self.end_program();
        }
    }

    fn end_program(&mut self) {
        self.runtime_state = runtime::STOPPED;
        self.set_state_register(0);
        self.set_progress(false);
        self.busy = Busy::None;
        self.executing = false;
        if !matches!(self.motion, Motion::Idle) {
            self.motion = Motion::Stop { decel: 10.0 };
        }
    }

    /// The dashboard's `unlock protective stop`; false if the robot was not stopped.
    pub fn unlock_protective_stop(&mut self) -> bool {
        if self.safety_mode != SAFETY_PROTECTIVE_STOP {
            return false;
        }
        self.safety_mode = SAFETY_NORMAL;
        self.safety_bits = safety_bits::NORMAL;
        true
    }

    /// Raises a protective stop (as the force limit does; tests use it directly too).
    pub fn protective_stop(&mut self, why: &str) {
        tracing::warn!("protective stop: {why}");
        self.protective_stops += 1;
        self.safety_mode = SAFETY_PROTECTIVE_STOP;
        self.safety_bits = safety_bits::PROTECTIVE_STOPPED;
        self.motion = Motion::Idle;
        self.lin_vel = Vector3::zeros();
        self.ang_vel = Vector3::zeros();
        self.set_progress(false);
        // The arm's compliance relaxes as the brakes hold: back to the last pose below the
        // force limit.
        let back = self.last_safe;
        if self.sim.move_tcp(&back).is_err() {
            let _ = self.sim.teleport(back);
        }
        self.target = back;
    }

    /// The safety mode.
    pub fn safety_mode(&self) -> i32 {
        self.safety_mode
    }

    /// Whether a target pose is one the arm can reach: finite and within `reach_mm` of the
    /// base, as a controller refuses an unreachable target.
    fn reachable(&self, to: &Pose, what: &str) -> bool {
        let d_mm = to.translation_m.norm() * 1e3;
        let ok = to.is_finite() && d_mm <= self.cfg.reach_mm;
        if !ok {
            tracing::warn!(
                "{what} to a pose {d_mm:.0} mm from the base (reach {} mm): refused",
                self.cfg.reach_mm
            );
        }
        ok
    }

    fn start_line(&mut self, to: Pose, v: f64, a: f64, asynchronous: bool) -> bool {
        if !(WIRE_SPEED.contains(v) && v > 0.0 && WIRE_ACCEL.contains(a) && a > 0.0) {
            tracing::warn!("moveL with speed {v}, acceleration {a}: refused");
            return false;
        }
        if !self.reachable(&to, "moveL") {
            return false;
        }
        let from = self.sim.base_from_tcp();
        let (lin, ang) = from.distance_to(&to);
        let p = self.sim.params();
        // Rotations run at the simulator's angular/linear speed ratio (5 deg/s per 10 mm/s).
        let rad_per_m = p.angular_speed_rad_s / p.linear_speed_m_s;
        let (vs, as_) = (
            (v / lin.max(1e-12)).min(v * rad_per_m / ang.max(1e-12)),
            (a / lin.max(1e-12)).min(a * rad_per_m / ang.max(1e-12)),
        );
        self.target = to;
        if lin < 1e-9 && ang < 1e-9 {
            self.motion = Motion::Idle;
            return true;
        }
        let profile = Profile::new(vs, as_);
        if !(profile.total.is_finite() && profile.t_acc.is_finite() && profile.total > 0.0) {
            tracing::warn!("moveL whose profile has no finite duration: refused");
            return false;
        }
        self.motion = Motion::Line {
            from,
            to,
            profile,
            t: 0.0,
            asynchronous,
        };
        if asynchronous {
            self.set_progress(true);
        }
        true
    }

    /// Runs one non-real-time command; returns what it waits for.
    fn run_command(&mut self, c: i32) -> Busy {
        match c {
            cmd::MOVE_L => {
                let asynchronous = self.int_in(1) == 1;
                let Some(to) = self.pose_in() else {
                    tracing::warn!("moveL with a non-finite pose: refused");
                    return Busy::None;
                };
                let started = self.start_line(to, self.dbl_in(6), self.dbl_in(7), asynchronous);
                if started && !asynchronous {
                    Busy::Motion
                } else {
                    Busy::None
                }
            }
            // stopL, stopJ, speedStop, servoStop, forceModeStop.
            33 | 34 | cmd::SPEED_STOP | 16 | 7 => {
                let decel = self.dbl_in(0);
                let decel = if decel.is_finite() && decel > 0.0 {
                    decel
                } else {
                    10.0
                };
                let asynchronous = matches!(c, 33 | 34) && self.int_in(1) == 1;
                if !matches!(self.motion, Motion::Idle) {
                    self.motion = Motion::Stop { decel };
                }
                self.set_progress(false);
                if asynchronous {
                    Busy::None
                } else {
                    Busy::Motion
                }
            }
            cmd::ZERO_FT_SENSOR => {
                self.sensor.tare();
                Busy::None
            }
            other => {
                tracing::warn!("command {other} is not emulated; reported done");
                Busy::None
            }
        }
    }

    fn run_real_time(&mut self, c: i32) {
        match c {
            cmd::SPEED_L => {
                let twist: [f64; 6] = std::array::from_fn(|k| self.dbl_in(k));
                let accel = self.dbl_in(6);
                let t = self.dbl_in(7);
                let (lin, ang) = (
                    Vector3::new(twist[0], twist[1], twist[2]).norm(),
                    Vector3::new(twist[3], twist[4], twist[5]).norm(),
                );
                if WIRE_SPEED.contains(lin)
                    && WIRE_ANGULAR_SPEED.contains(ang)
                    && WIRE_ACCEL.contains(accel)
                    && accel > 0.0
                    && t.is_finite()
                {
                    self.motion = Motion::Speed {
                        twist,
                        accel,
                        remaining_s: (t > 0.0).then_some(t),
                    };
                }
            }
            cmd::SERVO_L => {
                if let Some(target) = self.pose_in()
                    && self.reachable(&target, "servoL")
                {
                    let t = self.dbl_in(8);
                    self.target = target;
                    self.motion = Motion::Servo {
                        target,
                        remaining_s: if t.is_finite() && t > 0.0 { t } else { 0.008 },
                    };
                }
            }
            _ => {}
        }
    }

    /// What tenon's program does each cycle of an asynchronous move: stop it when the
    /// heartbeat has not changed for [`tenon_rtde::robot::MOVE_WATCHDOG_S`].
    fn watch_heartbeat(&mut self, dt_s: f64) {
        let beat = self.int_in(HEARTBEAT);
        let moving_async = matches!(
            self.motion,
            Motion::Line {
                asynchronous: true,
                ..
            }
        );
        let Some((last, quiet)) = self.heartbeat.as_mut() else {
            return;
        };
        if !moving_async || beat != *last {
            (*last, *quiet) = (beat, 0.0);
            return;
        }
        *quiet += dt_s;
        if *quiet > tenon_rtde::robot::MOVE_WATCHDOG_S {
            tracing::warn!("no heartbeat from the client during an asynchronous move: stopping it");
            *quiet = 0.0;
            self.motion = Motion::Stop { decel: 2.0 };
            self.set_progress(false);
        }
    }

    /// One pass of the program's loop (docs/research/protocols.md 2.3).
    fn program_cycle(&mut self) {
        if self.runtime_state != runtime::PLAYING || self.safety_mode != SAFETY_NORMAL {
            return;
        }
        let c = self.int_in(0);
        if c == cmd::STOP_SCRIPT {
            self.end_program();
        } else if cmd::is_real_time(c) {
            if !self.watchdog_tripped {
                self.run_real_time(c);
            }
            self.set_state_register(1);
        } else if c == cmd::CLEAR {
            self.executing = false;
            self.busy = Busy::None;
            self.set_state_register(1);
        } else if self.busy == Busy::Motion {
            if matches!(self.motion, Motion::Idle) {
                self.busy = Busy::None;
                self.executing = true;
                self.set_state_register(2);
            }
        } else if !self.executing {
            self.busy = self.run_command(c);
            if self.busy == Busy::None {
                self.executing = true;
                self.set_state_register(2);
            }
        }
    }

    // --- Motion and contact ----------------------------------------------------------------

    fn next_pose(&mut self, dt: f64) -> Pose {
        let now = self.sim.base_from_tcp();
        match self.motion.clone() {
            Motion::Idle => {
                self.lin_vel = Vector3::zeros();
                self.ang_vel = Vector3::zeros();
                now
            }
            Motion::Line {
                from,
                to,
                profile,
                t,
                asynchronous,
            } => {
                let t = t + dt;
                let (s, ds) = profile.at(t);
                let (lin, ang) = from.distance_to(&to);
                let dir = to.translation_m - from.translation_m;
                let rot = (to.rotation * from.rotation.inverse()).scaled_axis();
                self.lin_vel = dir * ds;
                self.ang_vel = rot * ds;
                let _ = (lin, ang);
                if t >= profile.total {
                    self.motion = Motion::Idle;
                    self.lin_vel = Vector3::zeros();
                    self.ang_vel = Vector3::zeros();
                    if asynchronous {
                        self.set_progress(false);
                    }
                    to
                } else {
                    self.motion = Motion::Line {
                        from,
                        to,
                        profile,
                        t,
                        asynchronous,
                    };
                    from.interpolate(&to, s)
                }
            }
            Motion::Speed {
                twist,
                accel,
                remaining_s,
            } => {
                let want_l = Vector3::new(twist[0], twist[1], twist[2]);
                let want_a = Vector3::new(twist[3], twist[4], twist[5]);
                let step = accel * dt;
                let dl = want_l - self.lin_vel;
                self.lin_vel += if dl.norm() > step {
                    dl * (step / dl.norm())
                } else {
                    dl
                };
                let da = want_a - self.ang_vel;
                self.ang_vel += if da.norm() > step {
                    da * (step / da.norm())
                } else {
                    da
                };
                let remaining_s = remaining_s.map(|r| r - dt);
                self.motion = match remaining_s {
                    Some(r) if r <= 0.0 => Motion::Stop { decel: accel },
                    _ => Motion::Speed {
                        twist,
                        accel,
                        remaining_s,
                    },
                };
                let p = integrate(&now, &self.lin_vel, &self.ang_vel, dt);
                self.target = p;
                p
            }
            Motion::Servo {
                target,
                remaining_s,
            } => {
                let f = (dt / remaining_s).min(1.0);
                let p = now.interpolate(&target, f);
                self.lin_vel = (p.translation_m - now.translation_m) / dt;
                self.ang_vel = (p.rotation * now.rotation.inverse()).scaled_axis() / dt;
                self.motion = if f >= 1.0 {
                    Motion::Servo {
                        target,
                        remaining_s: dt,
                    }
                } else {
                    Motion::Servo {
                        target,
                        remaining_s: remaining_s - dt,
                    }
                };
                p
            }
            Motion::Stop { decel } => {
                let speed = self.lin_vel.norm();
                let ang = self.ang_vel.norm();
                let lin_ratio = if speed > 0.0 {
                    ((speed - decel * dt) / speed).max(0.0)
                } else {
                    0.0
                };
                let ang_ratio = if ang > 0.0 {
                    ((ang - decel * dt) / ang).max(0.0)
                } else {
                    0.0
                };
                // Both parts stop together: the slower-stopping one sets the pace.
                let ratio = lin_ratio.max(ang_ratio).min(1.0);
                self.lin_vel *= ratio;
                self.ang_vel *= ratio;
                if ratio == 0.0 {
                    self.motion = Motion::Idle;
                    self.target = now;
                    return now;
                }
                let p = integrate(&now, &self.lin_vel, &self.ang_vel, dt);
                self.target = p;
                p
            }
        }
    }

    /// One control cycle of `dt_s` simulated seconds.
    pub fn tick(&mut self, dt_s: f64) {
        self.program_cycle();
        self.watch_heartbeat(dt_s);
        if matches!(self.motion, Motion::Speed { .. } | Motion::Servo { .. })
            && self.last_input.elapsed().as_secs_f64() > self.cfg.watchdog_s
        {
            tracing::warn!("the client went silent during a speed/servo motion: stopping");
            self.motion = Motion::Stop { decel: 10.0 };
            self.watchdog_tripped = true;
        }
        if self.safety_mode == SAFETY_NORMAL {
            let pose = self.next_pose(dt_s);
            if pose != self.sim.base_from_tcp()
                && let Err(e) = self.sim.move_tcp(&pose)
            {
                self.protective_stop(&format!("the contact model failed: {e}"));
            }
        }
        self.time_s += dt_s;
        self.read_sensor(dt_s);
        let f = Vector3::new(self.tcp_force[0], self.tcp_force[1], self.tcp_force[2]).norm();
        if self.safety_mode == SAFETY_NORMAL {
            if f > self.cfg.protective_stop_force_n {
                self.protective_stop(&format!(
                    "force {f:.1} N above the limit {} N",
                    self.cfg.protective_stop_force_n
                ));
                self.read_sensor(dt_s);
            } else {
                self.last_safe = self.sim.base_from_tcp();
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robot() -> Robot {
        let cfg = UrSimConfig {
            sensor: tenon_sim::FtSensorConfig::ideal(),
            ..Default::default()
        };
        Robot::new(&cfg).unwrap()
    }

    fn write(r: &mut Robot, ints: &[(usize, i32)], doubles: &[(usize, f64)]) {
        let mut f: Vec<(String, Value)> = ints
            .iter()
            .map(|(k, v)| (format!("input_int_register_{k}"), Value::Int32(*v)))
            .collect();
        f.extend(
            doubles
                .iter()
                .map(|(k, v)| (format!("input_double_register_{k}"), Value::Double(*v))),
        );
        r.write_inputs(&f);
    }

    /// The registers of a moveL at 10 mm/s and 0.5 m/s^2.
    fn write_move_l(r: &mut Robot, goal: &Pose, asynchronous: bool) {
        let p = goal.to_ur();
        let mut doubles: Vec<(usize, f64)> = p.iter().copied().enumerate().collect();
        doubles.extend([(6, 0.01), (7, 0.5)]);
        write(
            r,
            &[(0, cmd::MOVE_L), (1, i32::from(asynchronous))],
            &doubles,
        );
    }

    #[test]
    fn trapezoid_profile_reaches_the_end_with_zero_speed() {
        for (v, a) in [(1.0, 10.0), (10.0, 1.0), (0.5, 0.5)] {
            let p = Profile::new(v, a);
            let (s, ds) = p.at(p.total);
            assert!((s - 1.0).abs() < 1e-12 && ds.abs() < 1e-12, "{v} {a}");
            let (s0, _) = p.at(0.0);
            assert_eq!(s0, 0.0);
            // Monotone.
            let mut last = 0.0;
            for k in 0..=100 {
                let (s, _) = p.at(p.total * k as f64 / 100.0);
                assert!(s >= last - 1e-15);
                last = s;
            }
        }
    }

    #[test]
    fn sync_movel_reports_done_only_after_arriving() {
        let mut r = robot();
        r.load_program(0, false);
        let start = r.sim.base_from_tcp();
        let mut goal = start;
        goal.translation_m.z -= 5e-3;
        write_move_l(&mut r, &goal, false);
        let mut ticks = 0;
        while r.out_int[0] != 2 {
            r.tick(0.002);
            ticks += 1;
            assert!(ticks < 1000, "never done");
        }
        // 5 mm at 10 mm/s with 20 ms ramps: about 0.52 s.
        assert!((250..=270).contains(&ticks), "{ticks} ticks");
        let (d, _) = r.sim.base_from_tcp().distance_to(&goal);
        assert!(d < 1e-9);
        write(&mut r, &[(0, cmd::CLEAR)], &[]);
        r.tick(0.002);
        assert_eq!(r.out_int[0], 1);
    }

    #[test]
    fn pressing_on_the_plate_raises_a_protective_stop_and_backs_off() {
        let mut r = robot();
        r.cfg.protective_stop_force_n = 30.0;
        r.load_program(0, false);
        // Off the hole by 5 mm, then straight down into the plate.
        let hole = r.sim.params().base_from_hole;
        let over = hole
            * Pose::new(
                Vector3::new(5e-3, 0.0, 41e-3),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            );
        r.sim.teleport(over).unwrap();
        let into_plate = hole
            * Pose::new(
                Vector3::new(5e-3, 0.0, 38e-3),
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            );
        write_move_l(&mut r, &into_plate, true);
        for _ in 0..400 {
            r.tick(0.002);
        }
        assert_eq!(r.safety_mode, SAFETY_PROTECTIVE_STOP);
        assert_eq!(r.safety_bits, safety_bits::PROTECTIVE_STOPPED);
        assert_eq!(r.protective_stops, 1);
        let f = Vector3::new(r.tcp_force[0], r.tcp_force[1], r.tcp_force[2]).norm();
        assert!(f <= 30.0, "{f} N after backing off");
        assert!(r.unlock_protective_stop());
        assert_eq!(r.safety_mode, SAFETY_NORMAL);
    }

    #[test]
    fn speedl_stops_when_the_client_goes_silent() {
        let mut r = robot();
        r.cfg.watchdog_s = 0.05;
        r.load_program(0, false);
        write(
            &mut r,
            &[(0, cmd::SPEED_L)],
            &[(0, 0.01), (6, 0.5), (7, 0.0)],
        );
        for _ in 0..20 {
            r.tick(0.002);
        }
        assert!(r.lin_vel.x > 0.0);
        std::thread::sleep(std::time::Duration::from_millis(80));
        for _ in 0..100 {
            r.tick(0.002);
        }
        assert!(matches!(r.motion, Motion::Idle), "{:?}", r.motion);
        assert_eq!(r.lin_vel.norm(), 0.0);
    }
}
