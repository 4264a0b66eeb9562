//! The solve of one sub-step: `-K delta + W_contact(delta) = 0` at a new commanded TCP pose.
//! Three predictors (the peg carried along, the deflection extrapolated from the previous
//! sub-step, the peg held where it is), then semismooth Newton with full trust-limited steps,
//! then a guarded variant (backtracking, relaxation through the spring, a few forced steps)
//! from the best iterate; points found to have crossed into contact join and the solve goes
//! on, from the predictor if that is better with them. Nothing is committed here.

use std::cell::RefCell;

use nalgebra::{Matrix3, Vector3, Vector6};
use tenon_core::pose::Pose;

use super::ContactSim;
use super::law::{CachePhase, DistanceCache, Evaluation, MERIT_LENGTH_M, Placement, PointState};

/// Trust region of one Newton step: the largest displacement of any point of the peg, metres.
const TRUST_DISPLACEMENT_M: f64 = 25e-6;

/// How many non-descending Newton steps one solve may take to cross a kink of the contact law.
const MAX_FORCED_STEPS: u32 = 3;

/// How many times one sub-step's solve may be repeated with points found to have crossed into
/// contact (a peg that snaps off an edge can sweep past several).
const MAX_CONTACT_ROUNDS: u32 = 16;

/// Plain full-step Newton iterations tried before the guarded variant.
const FULL_STEP_ITERATIONS: u32 = 30;

/// Plain Newton gives up when its merit grows beyond this multiple of the predictor's (or of
/// 1 N^2, if that is larger).
const FULL_STEP_DIVERGENCE: f64 = 1e8;

/// Merit (N^2) below which the extrapolated predictor is used without trying the carried one.
const EXTRAPOLATION_GOOD_MERIT: f64 = 1e-2;

/// Scratch buffers of one sub-step's solve, kept between sub-steps so that a warm simulator
/// allocates nothing per sub-step: the candidate points, their trial anchors, and the point
/// states of the best and of the running Newton iterate (which both Newton variants swap).
#[derive(Debug, Clone)]
pub(super) struct Workspace {
    /// Distances (or lower bounds) at the sub-step being solved.
    pub(super) dist_scratch: Vec<f64>,
    /// Per feature, whether the sub-step being solved looks at its points.
    pub(super) feature_active: Vec<bool>,
    /// Whether each point takes part in the sub-step being solved.
    pub(super) is_candidate: Vec<bool>,
    /// The committed placement the sub-step being solved starts from.
    pub(super) start_placement: Placement,
    /// Multiplier of the guarded Newton's iteration budget (1, or more for a last resort).
    pub(super) effort: u32,
    /// Evaluation count at which the sub-step being solved has spent its budget
    /// ([`MAX_EVALUATIONS_PER_SUBSTEP`](super::MAX_EVALUATIONS_PER_SUBSTEP)).
    pub(super) budget_end: u64,
    pub(super) candidates: Vec<usize>,
    pub(super) trial_anchors: Vec<Vector3<f64>>,
    pub(super) states: Vec<PointState>,
    pub(super) scratch_states: Vec<PointState>,
    /// The point states of the best iterate before the guarded Newton's forced steps.
    pub(super) best_states: Vec<PointState>,
    /// The solve's distances at its first evaluation (see [`DistanceCache`]); a cell, since
    /// the evaluations that fill and read it take the simulator by shared reference.
    pub(super) cache: RefCell<DistanceCache>,
    /// Whether solves use the cache (always, but for the test that holds it to the bits of
    /// solves without it).
    pub(super) use_cache: bool,
}

impl Workspace {
    /// Buffers for `points` sample points in `features` features.
    pub(super) fn new(points: usize, features: usize) -> Self {
        Self {
            dist_scratch: vec![f64::INFINITY; points],
            feature_active: vec![false; features],
            is_candidate: vec![false; points],
            start_placement: Placement {
                r_nominal: Matrix3::identity(),
                r_peg: Matrix3::identity(),
                t_peg: Vector3::zeros(),
                centre: Vector3::zeros(),
                left_jacobian: Matrix3::identity(),
            },
            effort: 1,
            budget_end: u64::MAX,
            candidates: Vec::new(),
            trial_anchors: Vec::new(),
            states: Vec::new(),
            scratch_states: Vec::new(),
            best_states: Vec::new(),
            cache: RefCell::new(DistanceCache::default()),
            use_cache: true,
        }
    }
}

/// A solved, not yet committed sub-step.
#[derive(Debug, Clone, Copy)]
pub(super) struct Attempt {
    pub(super) delta: Vector6<f64>,
    pub(super) eval: Evaluation,
    pub(super) iterations: u32,
    pub(super) converged: bool,
    /// Bound of how far any point of the peg moved from the committed placement, metres.
    pub(super) moved_m: f64,
}

impl ContactSim {
    /// Whether the sub-step being solved has used its evaluations: it is not halved again and
    /// gets no last resort.
    pub(super) fn budget_spent(&self) -> bool {
        self.evaluations.get() >= self.ws.budget_end
    }

    /// Whether a last-resort solve must stop now and keep its best iterate: it has spent the
    /// sub-step's evaluations. (An ordinary solve is bounded by its own iteration caps.)
    fn cut_short(&self) -> bool {
        self.ws.effort > 1 && self.budget_spent()
    }

    /// The deflection that keeps the peg where it is in the world when the TCP moves to
    /// `base_from_tcp`: the predictor for a peg held back by contact.
    pub(super) fn world_fixed_deflection(&self, base_from_tcp: &Pose) -> Vector6<f64> {
        let c = Pose::from_translation(self.params.compliance_centre_in_peg_m);
        let hole_from_peg = self.hole_from_peg();
        let e = c.inverse() * self.hole_from_nominal(base_from_tcp).inverse() * hole_from_peg * c;
        let w = tenon_core::pose::rotvec_from_rotation(&e.rotation);
        let v = e.translation_m;
        Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
    }

    /// Solves the equilibrium at a new commanded TCP pose without committing anything. On
    /// return `self.ws.states` holds the point states of the returned deflection.
    pub(super) fn solve(
        &mut self,
        base_from_tcp: &Pose,
        extrapolated: Option<Vector6<f64>>,
    ) -> Attempt {
        let prev = self.placement(&self.hole_from_nominal(&self.base_from_tcp), &self.delta);
        self.ws.start_placement = prev;
        let nominal = self.hole_from_nominal(base_from_tcp);
        let margin = self.params.cull_margin_m;
        self.cull(&prev, margin);
        self.ws.cache.borrow_mut().phase = if self.ws.use_cache {
            CachePhase::Filling
        } else {
            CachePhase::Off
        };
        let mut moved;
        let mut pl;
        let mut cur = std::mem::take(&mut self.ws.states);
        let mut trial = std::mem::take(&mut self.ws.scratch_states);
        let mut best = std::mem::take(&mut self.ws.best_states);
        cur.resize(self.ws.candidates.len(), PointState::default());
        trial.resize(self.ws.candidates.len(), PointState::default());
        // Predictors: the peg carried along by the TCP (free or sliding); the deflection
        // extrapolated from the previous sub-step of this motion (exact for steady sliding and
        // for a steadily loaded, blocked peg); the peg held where it is. Start from the best.
        let (mut delta, mut eval) =
            self.predict(&nominal, base_from_tcp, extrapolated, &mut cur, &mut trial);
        let predicted = delta;
        let mut iterations = 0;
        let mut rounds = 0;
        loop {
            iterations += self.newton(
                &nominal,
                &mut delta,
                &mut eval,
                [&mut cur, &mut trial, &mut best],
            );
            // Points that were culled must not have crossed into contact. Their committed
            // distances, less how far any point of the peg can have moved, bound them from
            // below; only those whose bound reaches the margin are measured again.
            pl = self.placement(&nominal, &delta);
            moved = self.motion_bound(&prev, &pl);
            let added = self.add_crossed_points(&prev, &pl, moved, margin);
            if !added {
                break;
            }
            // The new points count from here on, in the residual too.
            cur.resize(self.ws.candidates.len(), PointState::default());
            trial.resize(self.ws.candidates.len(), PointState::default());
            eval = self.evaluate(&nominal, &delta, &mut cur);
            // Without the points that hold it, Newton may have let the peg fall far (0.4 mm
            // in a sub-step of 1 um, pushing a corner of a turned rectangular peg deep into a
            // pocket wall): from that penetration its penalty forces run to 1e4 N and more, and
            // the solves that follow fling the peg metres away. The points that joined were
            // culled as clear of the margin at the sub-step's start, which the predictor is
            // near: where its residual with them is smaller, start again from it.
            let again = self.evaluate(&nominal, &predicted, &mut trial);
            if again.merit() < eval.merit() {
                (delta, eval) = (predicted, again);
                std::mem::swap(&mut cur, &mut trial);
                pl = self.placement(&nominal, &delta);
                moved = self.motion_bound(&prev, &pl);
            }
            rounds += 1;
            if rounds >= MAX_CONTACT_ROUNDS || self.cut_short() {
                break;
            }
        }
        // `pl` and `moved` are the final deflection's: a contact round re-evaluates at the
        // same `delta` before it loops or stops.
        self.exact_cached_distances(&pl, moved, &mut cur);
        for (j, &i) in self.ws.candidates.iter().enumerate() {
            self.ws.dist_scratch[i] = -cur[j].penetration_m;
        }
        self.ws.states = cur;
        self.ws.scratch_states = trial;
        self.ws.best_states = best;
        let (rf, rm) = eval.residual_norms();
        let converged = rf <= self.params.residual_force_n && rm <= self.params.residual_torque_nm;
        Attempt {
            delta,
            eval,
            iterations,
            converged,
            moved_m: moved,
        }
    }

    /// The candidates of a solve: every point of each feature not provably clear of the cull
    /// `margin`, with its friction anchor (its committed one, or where it sits at `prev`).
    fn cull(&mut self, prev: &Placement, margin: f64) {
        for &i in &self.ws.candidates {
            self.ws.is_candidate[i] = false;
        }
        self.ws.candidates.clear();
        self.ws.trial_anchors.clear();
        for f in 0..self.feature_ranges.len() {
            self.ws.feature_active[f] = false;
            if self.feature_min[f] - self.feature_slack[f] >= margin {
                continue;
            }
            self.activate_feature(f);
            for i in self.feature_ranges[f].clone() {
                if self.dist[i] < margin {
                    self.ws.is_candidate[i] = true;
                    self.ws.candidates.push(i);
                    let a = self.anchors[i].unwrap_or_else(|| self.anchor_at(prev, i));
                    self.ws.trial_anchors.push(a);
                }
            }
        }
    }

    /// The predictor a solve starts from, evaluated into `cur` (with `trial` as scratch): the
    /// deflection extrapolated from the previous sub-step when it is good, else the better of
    /// it and the peg carried along by the TCP, and the peg held where it is when that wins
    /// clearly.
    fn predict(
        &mut self,
        nominal: &Pose,
        base_from_tcp: &Pose,
        extrapolated: Option<Vector6<f64>>,
        cur: &mut Vec<PointState>,
        trial: &mut Vec<PointState>,
    ) -> (Vector6<f64>, Evaluation) {
        let tol = self.params.residual_force_n.powi(2);
        let (mut delta, mut eval) = match extrapolated {
            Some(x) => {
                let e = self.evaluate(nominal, &x, cur);
                (x, e)
            }
            None => {
                let e = self.evaluate(nominal, &self.delta, cur);
                (self.delta, e)
            }
        };
        // A good extrapolation is kept without a second look; a poor one is compared with the
        // carried predictor (it misleads at the start of a reversal or a new contact).
        if extrapolated.is_some() && eval.merit() > EXTRAPOLATION_GOOD_MERIT {
            let e = self.evaluate(nominal, &self.delta, trial);
            if e.merit() < eval.merit() {
                (delta, eval) = (self.delta, e);
                std::mem::swap(cur, trial);
            }
        }
        if eval.merit() > tol {
            let fixed = self.world_fixed_deflection(base_from_tcp);
            // "Held" leaves the contact forces as they were and stretches the spring by the
            // sub-step, so its residual is about K (fixed - delta); skip it when that cannot be
            // ten times better than what we have. When the peg must slide, starting from "held"
            // puts every point on the stick side of its friction cone, so it must win clearly.
            let stretch = self.params.stiffness * (fixed - self.delta);
            let estimate = stretch.fixed_rows::<3>(0).norm_squared()
                + stretch.fixed_rows::<3>(3).norm_squared() / (MERIT_LENGTH_M * MERIT_LENGTH_M);
            if 10.0 * estimate < eval.merit() {
                let e = self.evaluate(nominal, &fixed, trial);
                if 10.0 * e.merit() < eval.merit() {
                    (delta, eval) = (fixed, e);
                    std::mem::swap(cur, trial);
                }
            }
        }
        (delta, eval)
    }

    /// A contact round: the points outside the candidates whose committed distance, less the
    /// motion `moved` since the sub-step's start (at `prev`), no longer proves them clear of
    /// `margin` are measured at `pl`; those that crossed into contact join the candidates.
    /// Whether any did.
    fn add_crossed_points(
        &mut self,
        prev: &Placement,
        pl: &Placement,
        moved: f64,
        margin: f64,
    ) -> bool {
        let mut added = false;
        for f in 0..self.feature_ranges.len() {
            if !self.ws.feature_active[f] {
                // Still provably clear of the margin: nothing to look at.
                if self.feature_min[f] - self.feature_slack[f] - moved >= margin {
                    continue;
                }
                self.activate_feature(f);
            }
            for i in self.feature_ranges[f].clone() {
                if self.ws.is_candidate[i] {
                    continue;
                }
                let bound = self.dist[i] - moved;
                let d = if bound < margin {
                    self.point_distance(pl, i)
                } else {
                    bound
                };
                self.ws.dist_scratch[i] = d;
                if d < 0.0 {
                    self.ws.is_candidate[i] = true;
                    self.ws.candidates.push(i);
                    let a = self.anchors[i].unwrap_or_else(|| self.anchor_at(prev, i));
                    self.ws.trial_anchors.push(a);
                    added = true;
                }
            }
        }
        added
    }

    /// Ends a solve's [`DistanceCache`]: every point of `cur` (the states at placement `pl`,
    /// `moved` from the sub-step's start) that the cache proved clear but whose committed
    /// distance less the motion does not, gets the exact distance that an evaluation without
    /// the cache would have measured; the cache is then switched off until the next solve.
    fn exact_cached_distances(&self, pl: &Placement, moved: f64, cur: &mut [PointState]) {
        self.ws.cache.borrow_mut().phase = CachePhase::Off;
        for (j, &i) in self.ws.candidates.iter().enumerate() {
            if cur[j].cached && self.dist[i] - moved <= 0.0 {
                cur[j].penetration_m = -self.point_distance(pl, i);
                cur[j].cached = false;
            }
        }
    }

    /// Newton on the current candidates, from `delta` whose evaluation is `eval` and point
    /// states `cur`; updates all three in place and returns the iterations used. `trial` and
    /// `best` are scratch space.
    ///
    /// First plain Newton with full (trust-limited) steps: with a consistent tangent the
    /// semismooth Newton usually crosses the kinks of the contact law (stick/slip, in and out of
    /// contact) in a few steps, where a merit-decrease rule would stop at each. If that has not
    /// converged within its budget, or diverges, the guarded variant (backtracking, relaxation,
    /// forced steps) continues from the best iterate seen.
    pub(super) fn newton(
        &self,
        nominal: &Pose,
        delta: &mut Vector6<f64>,
        eval: &mut Evaluation,
        [cur, trial, best]: [&mut Vec<PointState>; 3],
    ) -> u32 {
        let tol_f = self.params.residual_force_n;
        let tol_m = self.params.residual_torque_nm;
        let start_merit = eval.merit();
        // The best iterate so far lives in (delta, eval, cur); the running one in (d, e, trial).
        let mut d = *delta;
        let mut e = *eval;
        let mut iterations = 0;
        while iterations < FULL_STEP_ITERATIONS {
            let (rf, rm) = eval.residual_norms();
            if rf <= tol_f && rm <= tol_m {
                return iterations;
            }
            // Diverging: the residual has grown far beyond both the predictor's and a newton.
            if e.merit() > FULL_STEP_DIVERGENCE * start_merit.max(1.0) || self.cut_short() {
                break;
            }
            iterations += 1;
            let Some(step) = self.trust_limited_step(&e) else {
                break;
            };
            d += step;
            e = self.evaluate(nominal, &d, trial);
            if e.merit() < eval.merit() {
                (*delta, *eval) = (d, e);
                std::mem::swap(cur, trial);
            }
        }
        let (rf, rm) = eval.residual_norms();
        if rf <= tol_f && rm <= tol_m || self.cut_short() {
            return iterations;
        }
        // Continue from the best iterate with the guarded variant.
        iterations + self.newton_guarded(nominal, delta, eval, [cur, trial, best])
    }

    /// The Newton step at an evaluation, scaled into the trust region; `None` if singular.
    pub(super) fn trust_limited_step(&self, e: &Evaluation) -> Option<Vector6<f64>> {
        let mut step = e.jacobian.lu().solve(&(-e.residual))?;
        if !step.iter().all(|v| v.is_finite()) {
            return None;
        }
        let moved = step.fixed_rows::<3>(0).norm() + step.fixed_rows::<3>(3).norm() * self.lever_m;
        if moved > TRUST_DISPLACEMENT_M {
            step *= TRUST_DISPLACEMENT_M / moved;
        }
        Some(step)
    }

    /// Damped Newton on the current candidates, from `delta` whose evaluation is `eval` and
    /// point states `cur`; updates all three in place and returns the iterations used. `trial`
    /// is scratch space for line-search trials, `best` keeps the best iterate while forced
    /// steps look beyond it: a forced step that leads nowhere better is undone, so the solve
    /// never ends worse than where its descent stopped.
    pub(super) fn newton_guarded(
        &self,
        nominal: &Pose,
        delta: &mut Vector6<f64>,
        eval: &mut Evaluation,
        [cur, trial, best]: [&mut Vec<PointState>; 3],
    ) -> u32 {
        let tol_f = self.params.residual_force_n;
        let tol_m = self.params.residual_torque_nm;
        let mut iterations = 0;
        let mut forced = 0;
        // The iterate kept in `best` before the first forced step (and any better one before a
        // later forced step): its deflection and evaluation.
        let mut kept: Option<(Vector6<f64>, Evaluation)> = None;
        while iterations < self.params.max_iterations * self.ws.effort {
            let (rf, rm) = eval.residual_norms();
            if rf <= tol_f && rm <= tol_m || self.cut_short() {
                break;
            }
            iterations += 1;
            // A singular tangent: fall back to the spring alone.
            let step = self
                .trust_limited_step(eval)
                .unwrap_or_else(|| self.stiffness_inverse * eval.residual);
            let merit0 = eval.merit();
            // Backtracking along the Newton step; where the tangent misleads (a point switching
            // between stick and slip, or in and out of contact, inside the step), fall back to a
            // relaxation step through the spring alone.
            let relax = self.stiffness_inverse * eval.residual;
            let mut accepted = false;
            'directions: for dir in [step, relax] {
                let mut alpha = 1.0;
                for _ in 0..8 {
                    let d = *delta + dir * alpha;
                    let e = self.evaluate(nominal, &d, trial);
                    if e.merit() < merit0 {
                        (*delta, *eval) = (d, e);
                        std::mem::swap(cur, trial);
                        accepted = true;
                        break 'directions;
                    }
                    alpha *= 0.5;
                }
            }
            if !accepted {
                // At a kink of the contact law no direction descends: take the full Newton step
                // a few times to cross it, then give up and let the caller bisect.
                if forced >= MAX_FORCED_STEPS * self.ws.effort {
                    break;
                }
                if kept.is_none_or(|(_, k)| eval.merit() < k.merit()) {
                    kept = Some((*delta, *eval));
                    best.clear();
                    best.extend_from_slice(cur);
                }
                forced += 1;
                *delta += step;
                *eval = self.evaluate(nominal, delta, cur);
            }
        }
        let (rf, rm) = eval.residual_norms();
        let converged = rf <= tol_f && rm <= tol_m;
        if let Some((d, e)) = kept.filter(|(_, k)| !converged && k.merit() < eval.merit()) {
            (*delta, *eval) = (d, e);
            std::mem::swap(cur, best);
        }
        iterations
    }
}
