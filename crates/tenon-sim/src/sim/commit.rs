//! Committing a solved sub-step: the deflection, the friction anchors of the points that
//! press, the distances (exact for the active features, slack for the others), the contact
//! wrench, the solver counters and the sub-step's record.

use tenon_core::pose::Pose;
use tenon_core::wrench::Wrench;

use super::solver::Attempt;
use super::{ContactSim, SubstepRecord};
use crate::error::SimError;

/// Penetration beyond which the penalty model is no longer trusted, metres.
const OVERLOAD_PENETRATION_M: f64 = 50e-6;

impl ContactSim {
    /// Commits a solved sub-step: deflection, friction anchors, distances, contact report.
    pub(super) fn commit(
        &mut self,
        base_from_tcp: Pose,
        attempt: Attempt,
        dt: f64,
    ) -> Result<SubstepRecord, SimError> {
        let Attempt {
            delta,
            eval,
            iterations,
            converged,
            moved_m,
        } = attempt;
        // Only points of active features can hold anchors (the others are far from contact).
        for f in 0..self.feature_ranges.len() {
            if self.ws.feature_active[f] {
                for i in self.feature_ranges[f].clone() {
                    self.anchors[i] = None;
                }
            }
        }
        self.committed.clear();
        let mut deepest: f64 = 0.0;
        for (j, &i) in self.ws.candidates.iter().enumerate() {
            let st = self.ws.states[j];
            if st.penetration_m > 0.0 {
                self.anchors[i] = Some(st.anchor_after);
                deepest = deepest.max(st.penetration_m);
            }
            self.committed.push((i, st));
        }
        for f in 0..self.feature_ranges.len() {
            if self.ws.feature_active[f] {
                let range = self.feature_ranges[f].clone();
                self.dist[range.clone()].copy_from_slice(&self.ws.dist_scratch[range.clone()]);
                self.feature_min[f] = self.dist[range]
                    .iter()
                    .copied()
                    .fold(f64::INFINITY, f64::min);
            } else {
                self.feature_slack[f] += moved_m;
            }
        }
        self.delta = delta;
        self.base_from_tcp = base_from_tcp;
        let about_origin = eval.moment_about_centre + eval.centre.cross(&eval.force);
        self.wrench_in_hole = Wrench::new(eval.force, about_origin);
        self.time_s += dt;
        let (rf, rm) = eval.residual_norms();
        self.stats.substeps += 1;
        self.stats.newton_iterations += u64::from(iterations);
        if !converged {
            self.stats.unconverged_substeps += 1;
        }
        self.stats.worst_residual_force_n = self.stats.worst_residual_force_n.max(rf);
        self.stats.worst_residual_torque_nm = self.stats.worst_residual_torque_nm.max(rm);
        if deepest > OVERLOAD_PENETRATION_M {
            return Err(SimError::Overload {
                penetration_um: deepest * 1e6,
                force_n: eval.force.norm(),
            });
        }
        Ok(SubstepRecord {
            time_s: self.time_s,
            dt_s: dt,
            base_from_tcp,
            base_from_peg: self.base_from_peg(),
            wrench_on_peg_in_base: self.wrench_in_hole.transformed(&self.params.base_from_hole),
            iterations,
            residual_force_n: rf,
            residual_torque_nm: rm,
            converged,
            contact: self.contact_state(),
        })
    }
}
