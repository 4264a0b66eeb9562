//! Cartesian motion of the emulated arm: trapezoidal moveL profiles, speedL with its
//! acceleration limit, servoL interpolation, stops at the commanded deceleration, and the reach
//! check that refuses targets a UR could not get to.

use nalgebra::{UnitQuaternion, Vector3};
use tenon_core::Pose;

use super::*;

/// A trapezoidal profile over a unit path.
#[derive(Debug, Clone, Copy)]
pub(super) struct Profile {
    pub(super) v: f64,
    pub(super) a: f64,
    pub(super) t_acc: f64,
    pub(super) total: f64,
}

impl Profile {
    pub(super) fn new(v: f64, a: f64) -> Self {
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
    pub(super) fn at(&self, t: f64) -> (f64, f64) {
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
pub(super) enum Motion {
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

pub(super) fn integrate(pose: &Pose, lin: &Vector3<f64>, ang: &Vector3<f64>, dt: f64) -> Pose {
    let turn = UnitQuaternion::from_scaled_axis(ang * dt);
    Pose::new(pose.translation_m + lin * dt, turn * pose.rotation)
}

impl Robot {
    /// Whether a target pose is one the arm can reach: finite and within `reach_mm` of the
    /// base, as a controller refuses an unreachable target.
    pub(super) fn reachable(&self, to: &Pose, what: &str) -> bool {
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

    pub(super) fn start_line(&mut self, to: Pose, v: f64, a: f64, asynchronous: bool) -> bool {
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

    /// The TCP pose `dt` after the current one under the motion in progress (a linear move's
    /// profile, a speed command's ramp, a servo target, or a stop's deceleration), with the
    /// velocities it implies.
    pub(super) fn next_pose(&mut self, dt: f64) -> Pose {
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
            } => self.line_step((from, to), profile, t + dt, asynchronous),
            Motion::Speed {
                twist,
                accel,
                remaining_s,
            } => self.speed_step(&now, twist, accel, remaining_s, dt),
            Motion::Servo {
                target,
                remaining_s,
            } => self.servo_step(&now, target, remaining_s, dt),
            Motion::Stop { decel } => self.stop_step(&now, decel, dt),
        }
    }

    /// A linear move at time `t` of its profile; at its end the motion is done.
    fn line_step(
        &mut self,
        (from, to): (Pose, Pose),
        profile: Profile,
        t: f64,
        asynchronous: bool,
    ) -> Pose {
        let (s, ds) = profile.at(t);
        let dir = to.translation_m - from.translation_m;
        let rot = (to.rotation * from.rotation.inverse()).scaled_axis();
        self.lin_vel = dir * ds;
        self.ang_vel = rot * ds;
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

    /// A speed command: the velocities ramp toward `twist` at `accel`; it stops when its time
    /// runs out.
    fn speed_step(
        &mut self,
        now: &Pose,
        twist: [f64; 6],
        accel: f64,
        remaining_s: Option<f64>,
        dt: f64,
    ) -> Pose {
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
        let p = integrate(now, &self.lin_vel, &self.ang_vel, dt);
        self.target = p;
        p
    }

    /// A servo command: a share `dt / remaining_s` of the way to its target each tick.
    fn servo_step(&mut self, now: &Pose, target: Pose, remaining_s: f64, dt: f64) -> Pose {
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

    /// A stop: both velocities decelerate at `decel` together until the TCP stands.
    fn stop_step(&mut self, now: &Pose, decel: f64, dt: f64) -> Pose {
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
            self.target = *now;
            return *now;
        }
        let p = integrate(now, &self.lin_vel, &self.ang_vel, dt);
        self.target = p;
        p
    }
}
