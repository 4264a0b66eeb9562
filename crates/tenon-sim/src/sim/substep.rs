//! Sub-stepping: a TCP motion (a UR `moveL`) cut into sub-steps of at most `max_substep` near
//! contact, advanced in strides through free space that the culled distances prove clear,
//! with a sub-step that does not converge halved (down to 1/64) before a residual is accepted.
//!
//! The work of one sub-step's halvings is bounded by [`MAX_EVALUATIONS_PER_SUBSTEP`]
//! evaluations of the contact equations. Without that bound, a contact state in which every
//! halving fails (a round peg sliding along the bore edge on a dozen points at once, reached by
//! blind seed 2's agent) gave each of its 64 pieces a last resort of thousands of iterations,
//! and one evaluation episode did not finish: a hang to its caller. Once the budget is spent a
//! sub-step is not halved again and gets no last resort (a last resort under way stops); each
//! piece left gets one ordinary solve, bounded by its own iteration caps, and keeps its best
//! iterate, counted as unconverged and in
//! [`SolverStats::exhausted_substeps`](super::SolverStats::exhausted_substeps).

use nalgebra::Vector6;
use tenon_core::pose::Pose;

use super::{ContactSim, MoveReport, SubstepRecord, check_finite};
use crate::error::SimError;

/// How close to contact free-space strides may bring a point, metres.
const FREE_SAFETY_M: f64 = 5e-6;

/// Iteration budget multiplier of the last attempt at a sub-step halved to the limit.
const LAST_RESORT_EFFORT: u32 = 50;

/// How many times a sub-step that does not converge may be halved.
const MAX_BISECTIONS: u32 = 6;

/// Evaluations of the contact equations after which a sub-step is no longer halved and gets no
/// last resort. Sub-steps use 14 on average over the first 79 steps of the stalled episode
/// above (the hardest of them, which converged, 6 951); in the whole episode, measured before
/// forced steps were undone, converging ones used up to about 12 000; a stalled sub-step costs
/// about 0.1 s at this bound.
pub const MAX_EVALUATIONS_PER_SUBSTEP: u64 = 20_000;

/// What [`ContactSim::advance`] needs of the motion in progress.
pub(super) struct MoveCtx<'a> {
    start: Pose,
    target: Pose,
    lin: f64,
    ang: f64,
    report: &'a mut MoveReport,
    on_substep: &'a mut dyn FnMut(&SubstepRecord),
    /// Deflection change over the last committed sub-step of this motion, and its length.
    last: Option<(Vector6<f64>, f64)>,
}

impl ContactSim {
    /// Moves the TCP along a straight line (and slerp) to `target`, as a UR `moveL` does.
    pub fn move_tcp(&mut self, target: &Pose) -> Result<MoveReport, SimError> {
        self.move_tcp_with(target, |_| {})
    }

    /// Like [`ContactSim::move_tcp`], calling `on_substep` after every sub-step.
    pub fn move_tcp_with(
        &mut self,
        target: &Pose,
        mut on_substep: impl FnMut(&SubstepRecord),
    ) -> Result<MoveReport, SimError> {
        check_finite(target)?;
        let start = self.base_from_tcp;
        let (lin, ang) = start.distance_to(target);
        let mut report = MoveReport::default();
        if lin == 0.0 && ang == 0.0 {
            return Ok(report);
        }
        let p = &self.params;
        let ds_contact =
            (p.max_substep_m / lin.max(1e-300)).min(p.max_substep_rad / ang.max(1e-300));
        let sweep_per_s = lin + ang * self.reach_m;
        let mut s = 0.0;
        let mut ctx = MoveCtx {
            start,
            target: *target,
            lin,
            ang,
            report: &mut report,
            on_substep: &mut on_substep,
            last: None,
        };
        while s < 1.0 {
            let mut ds = ds_contact;
            if self.committed.iter().all(|(_, st)| st.penetration_m <= 0.0) {
                // The culled points' distances are lower bounds that shrink with every
                // sub-step; if they are too short for the rest of the move, measure them
                // before a free-space stride is sized by them.
                let mut free = (self.min_distance_m() - FREE_SAFETY_M) / sweep_per_s;
                if free < 1.0 - s {
                    self.refresh_distances();
                    free = (self.min_distance_m() - FREE_SAFETY_M) / sweep_per_s;
                }
                ds = ds.max(free);
            }
            if s + ds > 1.0 - 1e-9 {
                ds = 1.0 - s;
            }
            let first = self.evaluations.get();
            self.ws.budget_end = first + MAX_EVALUATIONS_PER_SUBSTEP;
            self.advance(&mut ctx, s, s + ds, 0)?;
            let used = self.evaluations.get() - first;
            self.stats.max_substep_evaluations = self.stats.max_substep_evaluations.max(used);
            s += ds;
        }
        Ok(report)
    }

    /// Solves the sub-step from `s_from` to `s_to` of a motion; if Newton does not converge,
    /// halves it (down to 1/64 of a sub-step) before accepting a residual.
    fn advance(
        &mut self,
        ctx: &mut MoveCtx<'_>,
        s_from: f64,
        s_to: f64,
        depth: u32,
    ) -> Result<(), SimError> {
        let tcp = if s_to >= 1.0 {
            ctx.target
        } else {
            ctx.start.interpolate(&ctx.target, s_to)
        };
        let ds = s_to - s_from;
        let extrapolated = ctx
            .last
            .map(|(change, last_ds)| self.delta + change * (ds / last_ds));
        let before = self.delta;
        let mut attempt = self.solve(&tcp, extrapolated);
        let spent = self.budget_spent();
        if !attempt.converged && depth == MAX_BISECTIONS && !spent {
            // Last resort for a sub-step already halved to 1/64: the guarded Newton crawls
            // across a cluster of kinks slowly but surely, so give it a much larger budget.
            ctx.report.iterations += attempt.iterations;
            self.ws.effort = LAST_RESORT_EFFORT;
            attempt = self.solve(&tcp, extrapolated);
            self.ws.effort = 1;
        }
        if !attempt.converged && depth < MAX_BISECTIONS && !spent {
            ctx.report.iterations += attempt.iterations;
            let mid = 0.5 * (s_from + s_to);
            self.advance(ctx, s_from, mid, depth + 1)?;
            return self.advance(ctx, mid, s_to, depth + 1);
        }
        ctx.last = Some((attempt.delta - before, ds));
        let dt = (ctx.lin * ds / self.params.linear_speed_m_s)
            .max(ctx.ang * ds / self.params.angular_speed_rad_s);
        if !attempt.converged && self.budget_spent() {
            self.stats.exhausted_substeps += 1;
        }
        let rec = self.commit(tcp, attempt, dt)?;
        ctx.report.substeps += 1;
        ctx.report.iterations += rec.iterations;
        ctx.report.unconverged_substeps += u32::from(!rec.converged);
        ctx.report.duration_s += dt;
        (ctx.on_substep)(&rec);
        Ok(())
    }
}
