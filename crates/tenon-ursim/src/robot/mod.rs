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

use nalgebra::Vector3;
use tenon_core::check::Limit;
use tenon_core::{Pose, Wrench};
use tenon_rtde::robot::{cmd, runtime, safety_bits};
use tenon_rtde::types::{RtdeType, Value};
use tenon_sim::{ContactSim, FtSensor};

use crate::config::UrSimConfig;
use crate::error::UrSimError;
use motion::Motion;
use program::Busy;

mod motion;
mod program;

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

impl Robot {
    /// A powered-on robot at the configured start, no program running.
    pub fn new(cfg: &UrSimConfig) -> Result<Self, UrSimError> {
        cfg.validate()?;
        let params = cfg
            .sim
            .to_params()
            .map_err(|e| UrSimError::because("emulator config: sim", e))?;
        let start = params.base_from_hole
            * cfg
                .start_in_hole
                .to_pose()
                .map_err(|e| UrSimError::because("emulator config: start_in_hole", e))?;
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

    // --- Motion and contact ----------------------------------------------------------------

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
                self.protective_stop(&format!(
                    "the contact model failed: {}",
                    tenon_core::error::chain(&e)
                ));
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
mod tests;
