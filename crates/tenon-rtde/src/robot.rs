//! A UR robot over RTDE: the state it streams, and control through our own URScript program
//! with ur_rtde's register handshake (docs/research/protocols.md 2.3, 2.5).
//!
//! [`UrRobot::connect`] sets up one RTDE connection that both receives the state and writes the
//! command registers, connects the dashboard, and uploads `tenon_control.script` to port
//! 30003 unless the program already runs. Commands then go as ur_rtde sends them:
//! wait for the program's "ready" (1), write the command, wait for "done" (2) unless the
//! command is real-time, write the clear command (0). Every wait checks the safety status, so
//! a protective or emergency stop is an error, not a hang.

use std::io::Write;
use std::net::TcpStream;
use std::time::{Duration, Instant};

use tenon_core::Pose;

use crate::client::{RtdeClient, Timeouts, connect_tcp, resolve};
use crate::dashboard::Dashboard;
use crate::error::UrError;
use crate::recipe::Recipe;
use crate::types::Value;

/// Our control program, with `{OFFSET}` where the register offset goes.
pub const CONTROL_SCRIPT: &str = include_str!("tenon_control.script");

/// How long an asynchronous move runs on without tenon's heartbeat before the control program
/// stops it, s. The UR cell bumps the heartbeat (input int register o+5) with every state
/// package of a guarded move, so a stalled or crashed tenon never leaves the arm moving
/// unwatched. (The controller's own `rtde_set_watchdog` watches a register for the whole
/// program, which would stop it during the learner's updates between moves; ur_rtde, too,
/// leaves it off until the user arms it.)
pub const MOVE_WATCHDOG_S: f64 = 0.25;

/// The input int register, above the offset, of the move heartbeat.
pub const HEARTBEAT_REGISTER: u32 = 5;

/// The program text to upload for register offset `offset` (0 or 24).
pub fn control_script(offset: u32) -> String {
    CONTROL_SCRIPT
        .replace("{OFFSET}", &offset.to_string())
        .replace("{MOVE_WATCHDOG_S}", &MOVE_WATCHDOG_S.to_string())
}

/// Command ids (ur_rtde's `rtde.h` numbering).
pub mod cmd {
    /// No command / clear.
    pub const CLEAR: i32 = 0;
    /// moveL.
    pub const MOVE_L: i32 = 3;
    /// zeroFtSensor.
    pub const ZERO_FT_SENSOR: i32 = 8;
    /// speedL (real-time).
    pub const SPEED_L: i32 = 10;
    /// speedStop.
    pub const SPEED_STOP: i32 = 15;
    /// servoL (real-time).
    pub const SERVO_L: i32 = 24;
    /// stopL.
    pub const STOP_L: i32 = 33;
    /// stopScript.
    pub const STOP_SCRIPT: i32 = 255;
    /// Commands the program takes every cycle and does not answer with "done".
    pub fn is_real_time(c: i32) -> bool {
        matches!(c, 6 | 9 | 10 | 11 | 24 | 25 | 26 | 27 | 38 | 58 | 66..=71)
    }
}

/// `runtime_state` values.
pub mod runtime {
    /// Stopped.
    pub const STOPPED: u32 = 1;
    /// A program is playing.
    pub const PLAYING: u32 = 2;
}

/// Bits of `safety_status_bits`.
pub mod safety_bits {
    /// Normal.
    pub const NORMAL: u32 = 1 << 0;
    /// Protective stop.
    pub const PROTECTIVE_STOPPED: u32 = 1 << 2;
    /// System emergency stop.
    pub const SYSTEM_EMERGENCY_STOPPED: u32 = 1 << 5;
    /// Robot emergency stop.
    pub const ROBOT_EMERGENCY_STOPPED: u32 = 1 << 6;
    /// Emergency stopped.
    pub const EMERGENCY_STOPPED: u32 = 1 << 7;
}

/// The fields tenon streams, in this order.
pub const STATE_FIELDS: [&str; 11] = [
    "timestamp",
    "actual_TCP_pose",
    "actual_TCP_force",
    "actual_TCP_speed",
    "target_TCP_pose",
    "actual_q",
    "robot_mode",
    "safety_mode",
    "runtime_state",
    "robot_status_bits",
    "safety_status_bits",
];

/// One output package of the robot's state (SI: metres, radians, newtons).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RobotState {
    /// Controller time, seconds since it started.
    pub timestamp_s: f64,
    /// Actual TCP pose, base frame, UR form `[x, y, z, rx, ry, rz]`.
    pub actual_tcp_pose: [f64; 6],
    /// Wrench at the TCP, base-frame axes (payload compensated), `[F; M]`.
    pub actual_tcp_force: [f64; 6],
    /// TCP velocity, base frame, `[v; w]`.
    pub actual_tcp_speed: [f64; 6],
    /// Target TCP pose, UR form.
    pub target_tcp_pose: [f64; 6],
    /// Joint positions, radians.
    pub actual_q: [f64; 6],
    /// `robot_mode` (7 = running).
    pub robot_mode: i32,
    /// `safety_mode` (1 = normal, 3 = protective stop).
    pub safety_mode: i32,
    /// `runtime_state` (2 = playing).
    pub runtime_state: u32,
    /// `robot_status_bits`.
    pub robot_status_bits: u32,
    /// `safety_status_bits`.
    pub safety_status_bits: u32,
    /// `output_int_register_{o+0..2}`: program state, result, async progress.
    pub output_int: [i32; 3],
}

impl RobotState {
    /// The actual TCP pose.
    pub fn base_from_tcp(&self) -> Pose {
        Pose::from_ur(self.actual_tcp_pose)
    }

    /// An error if the robot is stopped by its safety system.
    pub fn check_safety(&self) -> Result<(), UrError> {
        let b = self.safety_status_bits;
        if b & (safety_bits::EMERGENCY_STOPPED
            | safety_bits::SYSTEM_EMERGENCY_STOPPED
            | safety_bits::ROBOT_EMERGENCY_STOPPED)
            != 0
        {
            return Err(UrError::EmergencyStop {
                safety_mode: self.safety_mode,
            });
        }
        if b & safety_bits::PROTECTIVE_STOPPED != 0 {
            return Err(UrError::ProtectiveStop {
                safety_mode: self.safety_mode,
            });
        }
        Ok(())
    }

    /// An async move is running (bit 15 of the progress register, not negative).
    pub fn async_running(&self) -> bool {
        self.output_int[2] >= 0 && self.output_int[2] & (1 << 15) != 0
    }

    fn from_values(values: &[Value]) -> Result<Self, UrError> {
        let bad = |i: usize| {
            UrError::Protocol(format!(
                "field {} has the wrong type",
                STATE_FIELDS
                    .get(i)
                    .copied()
                    .unwrap_or("output_int_register")
            ))
        };
        let v6 = |i: usize| match values.get(i) {
            Some(Value::Vector6d(v)) => Ok(*v),
            _ => Err(bad(i)),
        };
        let i32_at = |i: usize| match values.get(i) {
            Some(Value::Int32(v)) => Ok(*v),
            _ => Err(bad(i)),
        };
        let u32_at = |i: usize| match values.get(i) {
            Some(Value::Uint32(v)) => Ok(*v),
            _ => Err(bad(i)),
        };
        let timestamp_s = match values.first() {
            Some(Value::Double(t)) => *t,
            _ => return Err(bad(0)),
        };
        Ok(Self {
            timestamp_s,
            actual_tcp_pose: v6(1)?,
            actual_tcp_force: v6(2)?,
            actual_tcp_speed: v6(3)?,
            target_tcp_pose: v6(4)?,
            actual_q: v6(5)?,
            robot_mode: i32_at(6)?,
            safety_mode: i32_at(7)?,
            runtime_state: u32_at(8)?,
            robot_status_bits: u32_at(9)?,
            safety_status_bits: u32_at(10)?,
            output_int: [i32_at(11)?, i32_at(12)?, i32_at(13)?],
        })
    }
}

/// How to reach a robot and how to talk to it.
#[derive(Debug, Clone, PartialEq)]
pub struct UrConfig {
    /// Host name or address of the controller.
    pub host: String,
    /// RTDE port. Default 30004.
    pub rtde_port: u16,
    /// Dashboard port. Default 29999.
    pub dashboard_port: u16,
    /// Script port (secondary client interface). Default 30003.
    pub script_port: u16,
    /// Output rate, Hz; `None` picks 500 on an e-Series (major > 3), else 125.
    pub frequency_hz: Option<f64>,
    /// Use input/output registers 24..47 (when a fieldbus owns 0..23). Default false.
    pub upper_range_registers: bool,
    /// Time limits.
    pub timeouts: Timeouts,
    /// How long the control program may take to report ready after the upload. Default 5 s.
    pub program_start_timeout: Duration,
    /// How long a non-real-time command may take to finish. Default 300 s (ur_rtde's).
    pub command_timeout: Duration,
    /// Refuse to start unless the dashboard says the robot is in remote control (a program
    /// sent to the script port does not run in local mode). `None`, the default: check, as
    /// ur_rtde does, unless the host is a loopback address (an emulator), and only from
    /// PolyScope 5.6, which has the query.
    pub require_remote_control: Option<bool>,
}

impl UrConfig {
    /// Defaults for the controller at `host`.
    pub fn new(host: &str) -> Self {
        Self {
            host: host.into(),
            rtde_port: 30004,
            dashboard_port: 29999,
            script_port: 30003,
            frequency_hz: None,
            upper_range_registers: false,
            timeouts: Timeouts::default(),
            program_start_timeout: Duration::from_secs(5),
            command_timeout: Duration::from_secs(300),
            require_remote_control: None,
        }
    }
}

/// Our input recipes, in setup order.
#[derive(Debug, Clone)]
struct Recipes {
    cmd: Recipe,
    heartbeat: Recipe,
    move_l: Recipe,
    servo: Recipe,
    speed: Recipe,
    stop: Recipe,
}

/// A UR robot: state in, commands out.
#[derive(Debug)]
pub struct UrRobot {
    cfg: UrConfig,
    rtde: RtdeClient,
    dashboard: Dashboard,
    script: Option<TcpStream>,
    recipes: Recipes,
    offset: u32,
    controller_version: [u32; 4],
    last: RobotState,
    /// The last heartbeat value sent.
    beat: i32,
}

fn io_err(context: String) -> impl FnOnce(std::io::Error) -> UrError {
    move |source| UrError::Io { context, source }
}

/// ur_rtde's argument ranges (its `verifyValueIsWithin`), checked by [`tenon_core::check`]; a
/// refusal is [`UrError::Argument`], before anything is sent.
mod limits {
    use tenon_core::check::Limit;
    pub const POSE: Limit = Limit::finite("m or rad");
    pub const SPEED: Limit = Limit::closed(0.0, 3.0, "m/s", "ur_rtde's tool speed range");
    pub const ACCEL: Limit =
        Limit::closed(0.0, 150.0, "m/s^2", "ur_rtde's tool acceleration range");
    pub const SPEED_TIME: Limit = Limit::closed(0.0, 1e6, "s", "a speedL duration");
    pub const SERVO_TIME: Limit = Limit::closed(0.0, 10.0, "s", "a servoL step");
    pub const LOOKAHEAD: Limit = Limit::closed(0.03, 0.2, "s", "ur_rtde's servoL lookahead range");
    pub const GAIN: Limit = Limit::closed(100.0, 2000.0, "", "ur_rtde's servoL gain range");
}

fn arg(what: &str, values: &[f64], limit: tenon_core::check::Limit) -> Result<(), UrError> {
    let checked = match values {
        [v] => limit.check(what, *v).map(drop),
        _ => tenon_core::check::check_each(what, values, limit),
    };
    checked.map_err(|e| UrError::Argument(e.to_string()))
}

impl UrRobot {
    /// Connects, sets up the recipes, and starts our control program.
    pub fn connect(cfg: &UrConfig) -> Result<Self, UrError> {
        let addr = resolve(&cfg.host, cfg.rtde_port)?;
        let mut rtde = RtdeClient::connect(addr, cfg.timeouts)?;
        rtde.negotiate(2)?;
        let controller_version = rtde.controller_version()?;
        let dashboard_addr = resolve(&cfg.host, cfg.dashboard_port)?;
        let mut dashboard = Dashboard::connect(dashboard_addr, cfg.timeouts.reply)?;
        let check_remote = cfg
            .require_remote_control
            .unwrap_or(!dashboard_addr.ip().is_loopback());
        if check_remote {
            let [major, minor, ..] = dashboard.polyscope_version()?;
            if (major, minor) >= (5, 6) && !dashboard.is_in_remote_control()? {
                return Err(UrError::Dashboard(
                    "the robot is in local control: switch it to remote control on the teach \
                     pendant (the program tenon uploads does not run in local mode)"
                        .into(),
                ));
            }
        }
        let offset = if cfg.upper_range_registers { 24 } else { 0 };
        let frequency = cfg.frequency_hz.unwrap_or(if controller_version[0] > 3 {
            500.0
        } else {
            125.0
        });
        let mut outputs: Vec<String> = STATE_FIELDS.iter().map(|s| s.to_string()).collect();
        outputs.extend((0..3).map(|k| format!("output_int_register_{}", offset + k)));
        let out_refs: Vec<&str> = outputs.iter().map(String::as_str).collect();
        rtde.setup_outputs(frequency, &out_refs)?;
        let i = |k: u32| format!("input_int_register_{}", offset + k);
        let d = |k: u32| format!("input_double_register_{}", offset + k);
        let with = |doubles: u32, tail: Option<u32>| {
            let mut v = vec![i(0)];
            v.extend((0..doubles).map(d));
            v.extend(tail.map(i));
            v
        };
        let recipes = Recipes {
            cmd: rtde.setup_inputs(&with(0, None))?,
            heartbeat: rtde.setup_inputs(&[i(HEARTBEAT_REGISTER)])?,
            move_l: rtde.setup_inputs(&with(8, Some(1)))?,
            servo: rtde.setup_inputs(&with(11, None))?,
            speed: rtde.setup_inputs(&with(8, None))?,
            stop: rtde.setup_inputs(&with(1, Some(1)))?,
        };
        rtde.start()?;
        let first = RobotState::from_values(&rtde.next_output()?)?;
        let mut robot = Self {
            cfg: cfg.clone(),
            rtde,
            dashboard,
            script: None,
            recipes,
            offset,
            controller_version,
            last: first,
            beat: 0,
        };
        robot.clear()?;
        robot.start_program()?;
        Ok(robot)
    }

    /// Drops the connections and makes them again (after a network fault or a restart of the
    /// controller). The program is uploaded again if it no longer runs.
    pub fn reconnect(&mut self) -> Result<(), UrError> {
        self.rtde.close();
        // The controller frees the old connection's registers once it sees it closed; until
        // then they are IN_USE. Retry for a second.
        let deadline = Instant::now() + Duration::from_secs(1);
        loop {
            match Self::connect(&self.cfg) {
                Ok(r) => {
                    *self = r;
                    return Ok(());
                }
                Err(UrError::InUse(_)) if Instant::now() < deadline => {
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(e) => return Err(e),
            }
        }
    }

    /// The controller's version.
    pub fn controller_version(&self) -> [u32; 4] {
        self.controller_version
    }

    /// The register offset in use (0 or 24).
    pub fn register_offset(&self) -> u32 {
        self.offset
    }

    /// The dashboard connection.
    pub fn dashboard(&mut self) -> &mut Dashboard {
        &mut self.dashboard
    }

    /// The last state received.
    pub fn last_state(&self) -> &RobotState {
        &self.last
    }

    /// The newest state (what arrived while the caller was busy is skipped).
    pub fn state(&mut self) -> Result<RobotState, UrError> {
        let v = self.rtde.latest_output()?;
        self.last = RobotState::from_values(&v)?;
        Ok(self.last.clone())
    }

    /// The next state package, in order: one per RTDE cycle.
    pub fn next_state(&mut self) -> Result<RobotState, UrError> {
        let v = self.rtde.next_output()?;
        self.last = RobotState::from_values(&v)?;
        Ok(self.last.clone())
    }

    /// Bumps the move heartbeat: call it with every state package while an asynchronous move
    /// runs; without it the program stops the move after [`MOVE_WATCHDOG_S`].
    pub fn kick(&mut self) -> Result<(), UrError> {
        self.beat = self.beat.wrapping_add(1);
        let r = self.recipes.heartbeat.clone();
        self.send(&r, &[Value::Int32(self.beat)])
    }

    fn upload(&mut self) -> Result<(), UrError> {
        let addr = resolve(&self.cfg.host, self.cfg.script_port)?;
        let mut s = connect_tcp(addr, self.cfg.timeouts.connect)?;
        s.write_all(control_script(self.offset).as_bytes())
            .map_err(io_err(format!("uploading the control program to {addr}")))?;
        // Kept open, as ur_rtde does: some controllers drop a program whose socket closes.
        self.script = Some(s);
        Ok(())
    }

    fn start_program(&mut self) -> Result<(), UrError> {
        let st = self.state()?;
        st.check_safety()?;
        if st.runtime_state == runtime::PLAYING {
            // A program runs already (ours from an earlier session, or another): stop it
            // and start ours fresh.
            self.send(&self.recipes.cmd.clone(), &[Value::Int32(cmd::STOP_SCRIPT)])?;
            let deadline = Instant::now() + self.cfg.program_start_timeout;
            while self.state()?.runtime_state == runtime::PLAYING {
                if Instant::now() > deadline {
                    break;
                }
            }
            self.dashboard.stop()?;
            std::thread::sleep(Duration::from_millis(100));
            self.clear()?;
        }
        self.upload()?;
        let deadline = Instant::now() + self.cfg.program_start_timeout;
        loop {
            let st = self.next_state()?;
            st.check_safety()?;
            if st.runtime_state == runtime::PLAYING && st.output_int[0] == 1 {
                return Ok(());
            }
            if Instant::now() > deadline {
                return Err(UrError::Timeout {
                    what: "the control program to start".into(),
                    after: self.cfg.program_start_timeout,
                });
            }
        }
    }

    fn send(&mut self, recipe: &Recipe, values: &[Value]) -> Result<(), UrError> {
        self.rtde.send_inputs(recipe, values)
    }

    fn clear(&mut self) -> Result<(), UrError> {
        let r = self.recipes.cmd.clone();
        self.send(&r, &[Value::Int32(cmd::CLEAR)])
    }

    /// Sends one command by the handshake of protocols.md 2.3.
    fn command(&mut self, recipe: Recipe, values: Vec<Value>) -> Result<(), UrError> {
        let id = match values.first() {
            Some(Value::Int32(c)) => *c,
            _ => return Err(UrError::Argument("a command needs its id first".into())),
        };
        let st = self.state()?;
        st.check_safety()?;
        if st.runtime_state != runtime::PLAYING {
            self.clear()?;
            return Err(UrError::ProgramNotRunning {
                runtime_state: st.runtime_state,
            });
        }
        // Ready (1)? A real-time command may follow another one at once.
        if !cmd::is_real_time(id) {
            let deadline = Instant::now() + Duration::from_secs(3);
            let mut st = st;
            while st.output_int[0] != 1 {
                if Instant::now() > deadline {
                    return Err(UrError::Timeout {
                        what: "the control program to be ready".into(),
                        after: Duration::from_secs(3),
                    });
                }
                st = self.next_state()?;
                st.check_safety()?;
            }
        }
        self.send(&recipe, &values)?;
        if cmd::is_real_time(id) {
            return Ok(());
        }
        if id == cmd::STOP_SCRIPT {
            let deadline = Instant::now() + self.cfg.program_start_timeout;
            while self.next_state()?.runtime_state == runtime::PLAYING {
                if Instant::now() > deadline {
                    return Err(UrError::Timeout {
                        what: "the control program to stop".into(),
                        after: self.cfg.program_start_timeout,
                    });
                }
            }
            return Ok(());
        }
        let deadline = Instant::now() + self.cfg.command_timeout;
        loop {
            let st = self.next_state()?;
            if let Err(e) = st.check_safety() {
                self.clear()?;
                return Err(e);
            }
            if st.runtime_state != runtime::PLAYING {
                self.clear()?;
                return Err(UrError::ProgramNotRunning {
                    runtime_state: st.runtime_state,
                });
            }
            if st.output_int[0] == 2 {
                break;
            }
            if Instant::now() > deadline {
                self.clear()?;
                return Err(UrError::Timeout {
                    what: format!("command {id} to finish"),
                    after: self.cfg.command_timeout,
                });
            }
        }
        self.clear()
    }

    /// `moveL`: a straight line to `pose` at `speed_m_s` (0..3) and `accel_m_s2` (0..150).
    /// With `asynchronous` it returns once the move has started; [`RobotState::async_running`]
    /// tells when it ends.
    pub fn move_l(
        &mut self,
        pose: &Pose,
        speed_m_s: f64,
        accel_m_s2: f64,
        asynchronous: bool,
    ) -> Result<(), UrError> {
        let p = pose.to_ur();
        arg("moveL pose", &p, limits::POSE)?;
        arg("moveL speed_m_s", &[speed_m_s], limits::SPEED)?;
        arg("moveL accel_m_s2", &[accel_m_s2], limits::ACCEL)?;
        let mut v = vec![Value::Int32(cmd::MOVE_L)];
        v.extend(p.iter().map(|x| Value::Double(*x)));
        v.push(Value::Double(speed_m_s));
        v.push(Value::Double(accel_m_s2));
        v.push(Value::Int32(i32::from(asynchronous)));
        self.command(self.recipes.move_l.clone(), v)
    }

    /// `stopL`: decelerate the tool at `decel_m_s2` (also ends an async moveL).
    pub fn stop_l(&mut self, decel_m_s2: f64, asynchronous: bool) -> Result<(), UrError> {
        arg("stopL decel_m_s2", &[decel_m_s2], limits::ACCEL)?;
        let v = vec![
            Value::Int32(cmd::STOP_L),
            Value::Double(decel_m_s2),
            Value::Int32(i32::from(asynchronous)),
        ];
        self.command(self.recipes.stop.clone(), v)
    }

    /// `speedL`: tool velocity `[v; w]` (base frame, m/s, rad/s) reached at `accel_m_s2`, for
    /// `time_s` (0: until the next command). Real-time: returns at once.
    pub fn speed_l(
        &mut self,
        twist: [f64; 6],
        accel_m_s2: f64,
        time_s: f64,
    ) -> Result<(), UrError> {
        arg("speedL twist", &twist, limits::POSE)?;
        arg("speedL accel_m_s2", &[accel_m_s2], limits::ACCEL)?;
        arg("speedL time_s", &[time_s], limits::SPEED_TIME)?;
        let mut v = vec![Value::Int32(cmd::SPEED_L)];
        v.extend(twist.iter().map(|x| Value::Double(*x)));
        v.push(Value::Double(accel_m_s2));
        v.push(Value::Double(time_s));
        self.command(self.recipes.speed.clone(), v)
    }

    /// `speedStop`.
    pub fn speed_stop(&mut self, decel_m_s2: f64) -> Result<(), UrError> {
        arg("speedStop decel_m_s2", &[decel_m_s2], limits::ACCEL)?;
        let v = vec![
            Value::Int32(cmd::SPEED_STOP),
            Value::Double(decel_m_s2),
            Value::Int32(0),
        ];
        self.command(self.recipes.stop.clone(), v)
    }

    /// `servoL`: track `pose` over `time_s`, with `lookahead_s` (0.03..0.2) and `gain`
    /// (100..2000). Real-time: call it once per cycle.
    pub fn servo_l(
        &mut self,
        pose: &Pose,
        time_s: f64,
        lookahead_s: f64,
        gain: f64,
    ) -> Result<(), UrError> {
        let p = pose.to_ur();
        arg("servoL pose", &p, limits::POSE)?;
        arg("servoL time_s", &[time_s], limits::SERVO_TIME)?;
        arg("servoL lookahead_s", &[lookahead_s], limits::LOOKAHEAD)?;
        arg("servoL gain", &[gain], limits::GAIN)?;
        let mut v = vec![Value::Int32(cmd::SERVO_L)];
        v.extend(p.iter().map(|x| Value::Double(*x)));
        v.extend([0.0, 0.0, time_s, lookahead_s, gain].map(Value::Double));
        self.command(self.recipes.servo.clone(), v)
    }

    /// `zeroFtSensor`: later `actual_TCP_force` readings are relative to now.
    pub fn zero_ft_sensor(&mut self) -> Result<(), UrError> {
        self.command(
            self.recipes.cmd.clone(),
            vec![Value::Int32(cmd::ZERO_FT_SENSOR)],
        )
    }

    /// `stopScript`: ends the control program.
    pub fn stop_script(&mut self) -> Result<(), UrError> {
        self.command(
            self.recipes.cmd.clone(),
            vec![Value::Int32(cmd::STOP_SCRIPT)],
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_control_program_is_one_def_block_with_the_offset_filled_in() {
        let s = control_script(24);
        assert!(s.starts_with("def tenon_control():\n"));
        assert!(s.ends_with("\nend\n"));
        assert!(s.contains("# int register offset\n  global o_int = 24\n"));
        assert!(!s.contains("{OFFSET}"));
        // Every other line is indented (URScript's rule for a program sent to a socket).
        for line in s.lines().skip(1) {
            assert!(
                line.is_empty() || line.starts_with(' ') || line == "end",
                "{line:?}"
            );
        }
        assert_eq!(s.lines().filter(|l| *l == "end").count(), 1);
    }

    #[test]
    fn safety_bits_become_errors() {
        let mut st = RobotState {
            safety_status_bits: safety_bits::NORMAL,
            ..Default::default()
        };
        assert!(st.check_safety().is_ok());
        st.safety_status_bits = safety_bits::PROTECTIVE_STOPPED;
        assert!(matches!(
            st.check_safety(),
            Err(UrError::ProtectiveStop { .. })
        ));
        st.safety_status_bits = safety_bits::EMERGENCY_STOPPED;
        assert!(matches!(
            st.check_safety(),
            Err(UrError::EmergencyStop { .. })
        ));
    }
}
