//! The program's command loop, as tenon's control script (and ur_rtde's) runs it: one command
//! per `sync()` through the input registers, real-time commands (speedL, servoL), the move
//! heartbeat's watchdog, and the end of the program.

use super::*;

/// What a non-real-time command waits for before it reports done.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) enum Busy {
    None,
    /// Until the motion is idle.
    Motion,
}

impl Robot {
    /// Runs one non-real-time command; returns what it waits for.
    pub(super) fn run_command(&mut self, c: i32) -> Busy {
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

    pub(super) fn run_real_time(&mut self, c: i32) {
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
    pub(super) fn watch_heartbeat(&mut self, dt_s: f64) {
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
    pub(super) fn program_cycle(&mut self) {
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
}
