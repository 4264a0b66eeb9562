//! The three-layer cushioning structure (TCS, section 2.3.2 and table 2 of the paper).
//!
//! Every F/T reading is Safe, Warning or Dangerous by thresholds on each force and moment
//! ([`TcsThresholds`]). The TCS keeps the paper's two variables, **Last State** (the level of the
//! previous reading) and **Latest Safe Pose** (the TCP pose of the last Safe reading), and turns
//! each (last, current) pair into a [`Decision`] and a punishing reward, as in table 2:
//!
//! | last \ current | Safe | Warning | Dangerous |
//! |---|---|---|---|
//! | Safe | continue, 0 | stop and stay, 0 | retreat, -0.003 (*) |
//! | Warning | continue, 0 | continue, 0 | retreat, -0.003 |
//! | Dangerous | continue, 0 | continue, 0 | retreat, -0.01; abort at the 10th in a row |
//!
//! (*) The paper leaves Safe -> Dangerous unstated. A reading can jump from Safe to Dangerous
//! between two polls (a fast move onto a stiff contact); it is at least as bad as
//! Warning -> Dangerous, so it is treated the same way. The other pairs the table omits
//! (Dangerous -> Safe, Dangerous -> Warning) do nothing, as the paper says of "other pairs".
//!
//! Verdicts are data; a sensor that fails is an error of the cell, not a TCS level.

use serde::{Deserialize, Serialize};
use tenon_core::check::Limit;
use tenon_core::{Pose, Wrench};

use crate::error::TaskError;

/// A reading's level.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Level {
    /// Below every warning threshold.
    Safe,
    /// At or above a warning threshold, below every dangerous one.
    Warning,
    /// At or above a dangerous threshold.
    Dangerous,
}

/// What the motion must do after a reading.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum Decision {
    /// Carry on.
    Continue,
    /// Stop the movement and stay at the current pose (Safe -> Warning).
    Stop,
    /// Cancel the movement and move back to the Latest Safe Pose.
    Retreat,
    /// Ten Dangerous readings in a row: abort the episode.
    Abort,
}

/// The result of one reading.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Verdict {
    /// The reading's level.
    pub level: Level,
    /// What to do.
    pub decision: Decision,
    /// Punishing reward `r_pun` of this reading (table 2).
    pub penalty: f64,
}

/// Per-axis thresholds on the magnitude of the (tared) F/T reading, in the sensor frame.
///
/// Defaults: the paper calls Fz of -10 N and Mz of -1.78 N m dangerous. Warnings are set at half
/// of each dangerous level, so the robot stops before it gets there. The lateral forces get
/// 6 N dangerous (0.3 mm of lateral deflection at the default 20 N/mm). The tilting moments get
/// 0.6 N m dangerous: that is 6 N acting 0.1 m below the sensor, the tip's distance there in
/// the default set-up.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TcsThresholds {
    /// Warning level of |Fx|, |Fy|, |Fz|, N. Default `[3, 3, 5]`.
    pub warning_force_n: [f64; 3],
    /// Dangerous level of |Fx|, |Fy|, |Fz|, N. Default `[6, 6, 10]`.
    pub dangerous_force_n: [f64; 3],
    /// Warning level of |Mx|, |My|, |Mz|, N m. Default `[0.3, 0.3, 0.89]`.
    pub warning_torque_nm: [f64; 3],
    /// Dangerous level of |Mx|, |My|, |Mz|, N m. Default `[0.6, 0.6, 1.78]`.
    pub dangerous_torque_nm: [f64; 3],
    /// Consecutive Dangerous readings that abort the episode. Default 10.
    pub abort_after: u32,
    /// How far a retreat lifts the TCP along the plate's normal before it travels back to the
    /// Latest Safe Pose, mm: it rises by this, moves over to the pose raised as much, and
    /// lowers onto it. Default 1 (20 N of press at the default 20 N/mm is relieved by it).
    /// 0 is the paper's straight line back, which drags a pressed peg along the plate: every
    /// reading on the way can stay Dangerous (6-8 N sideways in the traced episodes), and ten
    /// of them abort the episode ([`TcsThresholds::abort_after`]). Written
    /// only when it differs from the default, so a run from before it keeps its id.
    #[serde(skip_serializing_if = "is_default_lift")]
    pub retreat_lift_mm: f64,
}

const DEFAULT_RETREAT_LIFT_MM: f64 = 1.0;

fn is_default_lift(v: &f64) -> bool {
    *v == DEFAULT_RETREAT_LIFT_MM
}

impl Default for TcsThresholds {
    fn default() -> Self {
        Self {
            warning_force_n: [3.0, 3.0, 5.0],
            dangerous_force_n: [6.0, 6.0, 10.0],
            warning_torque_nm: [0.3, 0.3, 0.89],
            dangerous_torque_nm: [0.6, 0.6, 1.78],
            abort_after: 10,
            retreat_lift_mm: DEFAULT_RETREAT_LIFT_MM,
        }
    }
}

impl TcsThresholds {
    /// Checks that every threshold is positive and every warning is below its danger.
    pub fn validate(&self) -> Result<(), TaskError> {
        const AXES: [&str; 6] = ["Fx", "Fy", "Fz", "Mx", "My", "Mz"];
        let pairs = self
            .warning_force_n
            .iter()
            .zip(&self.dangerous_force_n)
            .chain(self.warning_torque_nm.iter().zip(&self.dangerous_torque_nm));
        for (i, (w, d)) in pairs.enumerate() {
            let unit = if i < 3 { "N" } else { "N m" };
            tenon_core::check::check_all(&[
                (
                    &format!("tcs warning threshold {}", AXES[i]),
                    *w,
                    Limit::above(0.0, 1e4, unit, "a positive threshold"),
                ),
                (
                    &format!("tcs dangerous threshold {}", AXES[i]),
                    *d,
                    Limit {
                        min_open: true,
                        ..Limit::closed(*w, 1e4, unit, "above the warning threshold (table 2)")
                    },
                ),
            ])?;
        }
        Limit::closed(
            1.0,
            1e6,
            "readings",
            "Dangerous readings in a row that abort",
        )
        .check("tcs.abort_after", f64::from(self.abort_after))?;
        Limit::closed(0.0, 20.0, "mm", "a lift clear of the plate, within reach")
            .check("tcs.retreat_lift_mm", self.retreat_lift_mm)?;
        Ok(())
    }

    /// The level of a reading.
    pub fn level(&self, wrench: &Wrench) -> Level {
        let w = wrench.to_array();
        let dangerous = self
            .dangerous_force_n
            .iter()
            .chain(&self.dangerous_torque_nm);
        let warning = self.warning_force_n.iter().chain(&self.warning_torque_nm);
        // A NaN reading is treated as Dangerous: never as Safe.
        if w.iter()
            .zip(dangerous)
            .any(|(v, t)| v.abs() >= *t || v.is_nan())
        {
            Level::Dangerous
        } else if w.iter().zip(warning).any(|(v, t)| v.abs() >= *t) {
            Level::Warning
        } else {
            Level::Safe
        }
    }
}

/// Table 2's punishments.
pub const PENALTY_TO_DANGEROUS: f64 = -0.003;
/// Punishment of each Dangerous reading after a Dangerous one.
pub const PENALTY_STILL_DANGEROUS: f64 = -0.01;

/// The TCS state machine.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Tcs {
    thresholds: TcsThresholds,
    last: Level,
    latest_safe: Pose,
    dangerous_in_a_row: u32,
}

impl Tcs {
    /// A TCS that starts Safe at `start` (the episode's start pose).
    pub fn new(thresholds: TcsThresholds, start: Pose) -> Result<Self, TaskError> {
        thresholds.validate()?;
        Ok(Self {
            thresholds,
            last: Level::Safe,
            latest_safe: start,
            dangerous_in_a_row: 0,
        })
    }

    /// Starts a new episode at `start`.
    pub fn reset(&mut self, start: Pose) {
        self.last = Level::Safe;
        self.latest_safe = start;
        self.dangerous_in_a_row = 0;
    }

    /// The thresholds.
    pub fn thresholds(&self) -> &TcsThresholds {
        &self.thresholds
    }

    /// Last State.
    pub fn last_state(&self) -> Level {
        self.last
    }

    /// Latest Safe Pose (TCP, base frame).
    pub fn latest_safe_pose(&self) -> Pose {
        self.latest_safe
    }

    /// Dangerous readings in a row so far.
    pub fn dangerous_in_a_row(&self) -> u32 {
        self.dangerous_in_a_row
    }

    /// Judges one reading taken at TCP pose `pose`, updating Last State and Latest Safe Pose.
    pub fn assess(&mut self, wrench: &Wrench, pose: &Pose) -> Verdict {
        let current = self.thresholds.level(wrench);
        let (decision, penalty) = match (self.last, current) {
            // Table 2, rows Safe->Safe, Warning->Safe, Warning->Warning, and the pairs the table
            // leaves out of a Dangerous last state: do nothing.
            (_, Level::Safe) | (Level::Warning | Level::Dangerous, Level::Warning) => {
                (Decision::Continue, 0.0)
            }
            // Table 2, row Safe->Warning: stop the movement and stay at the current pose.
            (Level::Safe, Level::Warning) => (Decision::Stop, 0.0),
            // Table 2, row Warning->Dangerous (and Safe->Dangerous, treated alike): cancel the
            // movement and go back to the Latest Safe Pose.
            (Level::Safe | Level::Warning, Level::Dangerous) => {
                (Decision::Retreat, PENALTY_TO_DANGEROUS)
            }
            // Table 2, row Dangerous->Dangerous: punish; quit after ten in a row.
            (Level::Dangerous, Level::Dangerous) => (Decision::Retreat, PENALTY_STILL_DANGEROUS),
        };
        self.dangerous_in_a_row = if current == Level::Dangerous {
            self.dangerous_in_a_row + 1
        } else {
            0
        };
        let decision = if self.dangerous_in_a_row >= self.thresholds.abort_after {
            Decision::Abort
        } else {
            decision
        };
        if current == Level::Safe {
            self.latest_safe = *pose;
        }
        self.last = current;
        Verdict {
            level: current,
            decision,
            penalty,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    fn reading(level: Level) -> Wrench {
        match level {
            Level::Safe => Wrench::from_array([0.5, -0.5, -1.0, 0.01, 0.0, 0.1]),
            Level::Warning => Wrench::from_array([0.5, 0.0, -6.0, 0.0, 0.0, 0.0]),
            Level::Dangerous => Wrench::from_array([0.0, 0.0, -10.0, 0.0, 0.0, 0.0]),
        }
    }

    fn pose(x: f64) -> Pose {
        Pose::from_translation(Vector3::new(x, 0.0, 0.1))
    }

    /// Every (last, current) pair of table 2, with its decision and punishment.
    #[test]
    fn every_row_of_table_2() {
        use Decision::*;
        use Level::*;
        let rows = [
            (Safe, Safe, Continue, 0.0),
            (Safe, Warning, Stop, 0.0),
            (Warning, Safe, Continue, 0.0),
            (Warning, Warning, Continue, 0.0),
            (Warning, Dangerous, Retreat, -0.003),
            (Dangerous, Dangerous, Retreat, -0.01),
            (Safe, Dangerous, Retreat, -0.003),
            (Dangerous, Safe, Continue, 0.0),
            (Dangerous, Warning, Continue, 0.0),
        ];
        for (last, current, decision, penalty) in rows {
            let mut tcs = Tcs::new(TcsThresholds::default(), pose(0.0)).unwrap();
            tcs.assess(&reading(last), &pose(1.0));
            assert_eq!(tcs.last_state(), last);
            let v = tcs.assess(&reading(current), &pose(2.0));
            assert_eq!(
                (v.level, v.decision, v.penalty),
                (current, decision, penalty),
                "{last:?} -> {current:?}"
            );
            assert_eq!(tcs.last_state(), current);
        }
    }

    #[test]
    fn the_tenth_dangerous_reading_in_a_row_aborts() {
        let mut tcs = Tcs::new(TcsThresholds::default(), pose(0.0)).unwrap();
        for i in 1..=10 {
            let v = tcs.assess(&reading(Level::Dangerous), &pose(i as f64));
            if i < 10 {
                assert_eq!(v.decision, Decision::Retreat, "reading {i}");
            } else {
                assert_eq!(v.decision, Decision::Abort);
            }
        }
        // A safe reading in between restarts the count.
        let mut tcs = Tcs::new(TcsThresholds::default(), pose(0.0)).unwrap();
        for i in 0..30 {
            let level = if i % 9 == 8 {
                Level::Safe
            } else {
                Level::Dangerous
            };
            assert_ne!(
                tcs.assess(&reading(level), &pose(0.0)).decision,
                Decision::Abort
            );
        }
    }

    #[test]
    fn latest_safe_pose_is_the_last_safe_reading() {
        let mut tcs = Tcs::new(TcsThresholds::default(), pose(0.0)).unwrap();
        tcs.assess(&reading(Level::Safe), &pose(1.0));
        tcs.assess(&reading(Level::Warning), &pose(2.0));
        tcs.assess(&reading(Level::Dangerous), &pose(3.0));
        assert_eq!(tcs.latest_safe_pose(), pose(1.0));
        tcs.reset(pose(7.0));
        assert_eq!(tcs.latest_safe_pose(), pose(7.0));
        assert_eq!(tcs.last_state(), Level::Safe);
    }

    #[test]
    fn thresholds_are_per_axis_magnitudes_and_nan_is_dangerous() {
        let t = TcsThresholds::default();
        assert_eq!(
            t.level(&Wrench::from_array([0.0, 0.0, 10.0, 0.0, 0.0, 0.0])),
            Level::Dangerous
        );
        assert_eq!(
            t.level(&Wrench::from_array([0.0, 0.0, 0.0, 0.0, 0.0, -1.78])),
            Level::Dangerous
        );
        assert_eq!(
            t.level(&Wrench::from_array([2.9, -2.9, 4.9, 0.29, -0.29, 0.88])),
            Level::Safe
        );
        assert_eq!(
            t.level(&Wrench::from_array([0.0, 3.0, 0.0, 0.0, 0.0, 0.0])),
            Level::Warning
        );
        assert_eq!(
            t.level(&Wrench::from_array([f64::NAN, 0.0, 0.0, 0.0, 0.0, 0.0])),
            Level::Dangerous
        );
    }

    #[test]
    fn bad_thresholds_are_refused() {
        let t = TcsThresholds {
            warning_force_n: [3.0, 3.0, 12.0],
            ..Default::default()
        };
        assert!(t.validate().is_err());
        let t = TcsThresholds {
            abort_after: 0,
            ..Default::default()
        };
        assert!(t.validate().is_err());
    }
}
