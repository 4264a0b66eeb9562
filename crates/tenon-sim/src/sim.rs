//! The quasi-static compliant-contact simulator (approach B of `docs/research/simulator.md`).
//!
//! State: the commanded TCP pose and the peg's deflection `delta = (v, w)` from its nominal pose
//! in the gripper, taken at the compliance centre in the nominal peg frame (`v` metres, `w` a
//! rotation vector). The peg is held by a linear 6x6 spring `K`; the spring's wrench on the peg is
//! `-K delta`. Contacts are penalty forces at points sampled on the sharp features of both bodies
//! ([`crate::features`]) with Coulomb friction through tangential anchors (elastic stick, plastic
//! slip, committed after each sub-step: this gives path-dependent stick/slip, jamming, wedging and
//! hysteresis).
//!
//! A TCP motion is cut into sub-steps of at most `max_substep` (50 um / 0.01 deg by default)
//! while anything is near contact, and advanced in one stride through free space. Each sub-step
//! solves `-K delta + W_contact(delta) = 0` by semismooth Newton with a consistent
//! (non-symmetric) friction tangent in a trust region: plain full steps first, a guarded variant
//! (backtracking, relaxation, forced steps) from the best iterate if those do not converge, then
//! halving of the sub-step. A sub-step that still ends above the residual tolerance is counted in
//! [`SolverStats`] and reported in its [`SubstepRecord`]: never silent. `ARCHITECTURE.md` lists
//! the stages.
//!
//! Inside, everything is in the hole frame (SI); poses cross the API in the robot base frame.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use serde::Serialize;
use tenon_core::pose::{Pose, rotation_from_rotvec};
use tenon_core::wrench::Wrench;

use crate::config::SimParams;
use crate::error::SimError;
use crate::features::{Feature, SamplePoint, sample_points};
use crate::shapes::{PegSdf, PlateSdf};

/// Length that converts moment residuals to force-like units in the line search, metres.
const MERIT_LENGTH_M: f64 = 0.01;
/// Trust region of one Newton step: the largest displacement of any point of the peg, metres.
const TRUST_DISPLACEMENT_M: f64 = 25e-6;
/// How close to contact free-space strides may bring a point, metres.
const FREE_SAFETY_M: f64 = 5e-6;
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
/// Iteration budget multiplier of the last attempt at a sub-step halved to the limit.
const LAST_RESORT_EFFORT: u32 = 50;
/// Merit (N^2) below which the extrapolated predictor is used without trying the carried one.
const EXTRAPOLATION_GOOD_MERIT: f64 = 1e-2;
/// How many times a sub-step that does not converge may be halved.
const MAX_BISECTIONS: u32 = 6;
/// Penetration beyond which the penalty model is no longer trusted, metres.
const OVERLOAD_PENETRATION_M: f64 = 50e-6;

/// Cumulative solver counters of a simulator instance.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct SolverStats {
    /// Sub-steps solved.
    pub substeps: u64,
    /// Newton iterations of the committed sub-steps (attempts discarded by halving excluded).
    pub newton_iterations: u64,
    /// Evaluations of the contact equations, all attempts included (each a pass over a
    /// sub-step's candidate points).
    pub evaluations: u64,
    /// Sub-steps that ended above the residual tolerance.
    pub unconverged_substeps: u64,
    /// Largest force residual at the end of any sub-step, N.
    pub worst_residual_force_n: f64,
    /// Largest moment residual at the end of any sub-step, N m.
    pub worst_residual_torque_nm: f64,
}

/// Contact on one feature at the committed state.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct FeatureContact {
    /// The feature.
    pub feature: Feature,
    /// Points pressing (penetration > 0).
    pub points_in_contact: u32,
    /// Of those, points sliding (friction at the Coulomb limit).
    pub points_slipping: u32,
    /// Sum of normal force magnitudes, N.
    pub normal_force_n: f64,
    /// Deepest penetration, metres.
    pub max_penetration_m: f64,
    /// Normal-force-weighted centre of the feature's contact points, hole frame, metres (zero
    /// when nothing touches): tells which side of the hole a contact is on.
    pub centroid_in_hole_m: Vector3<f64>,
}

/// The contact state after a sub-step: one entry per feature that the geometry has.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct ContactState {
    /// Per-feature contact, in [`Feature::ALL`] order.
    pub features: Vec<FeatureContact>,
}

impl ContactState {
    /// Total number of points in contact.
    pub fn points_in_contact(&self) -> u32 {
        self.features.iter().map(|f| f.points_in_contact).sum()
    }

    /// The entry of one feature (zero contact if the geometry lacks it).
    pub fn feature(&self, feature: Feature) -> FeatureContact {
        self.features
            .iter()
            .copied()
            .find(|f| f.feature == feature)
            .unwrap_or(FeatureContact {
                feature,
                points_in_contact: 0,
                points_slipping: 0,
                normal_force_n: 0.0,
                max_penetration_m: 0.0,
                centroid_in_hole_m: Vector3::zeros(),
            })
    }

    /// Deepest penetration over all features, metres.
    pub fn max_penetration_m(&self) -> f64 {
        self.features
            .iter()
            .map(|f| f.max_penetration_m)
            .fold(0.0, f64::max)
    }
}

/// What one sub-step produced.
#[derive(Debug, Clone, PartialEq)]
pub struct SubstepRecord {
    /// Simulated time at the end of the sub-step, seconds.
    pub time_s: f64,
    /// Duration of the sub-step, seconds.
    pub dt_s: f64,
    /// Commanded TCP pose.
    pub base_from_tcp: Pose,
    /// Actual peg pose (peg frame: origin at the tip centre, z up the peg).
    pub base_from_peg: Pose,
    /// Contact wrench on the peg, base frame, about the base origin.
    pub wrench_on_peg_in_base: Wrench,
    /// Newton iterations used.
    pub iterations: u32,
    /// Norm of the force residual at the end, N.
    pub residual_force_n: f64,
    /// Norm of the moment residual at the end, N m.
    pub residual_torque_nm: f64,
    /// True if the residual met the tolerance.
    pub converged: bool,
    /// Per-feature contact at the end of the sub-step.
    pub contact: ContactState,
}

/// Summary of one commanded motion.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct MoveReport {
    /// Sub-steps used.
    pub substeps: u32,
    /// Newton iterations over the sub-steps.
    pub iterations: u32,
    /// Sub-steps that ended above the residual tolerance.
    pub unconverged_substeps: u32,
    /// Simulated duration, seconds.
    pub duration_s: f64,
}

/// A solved, not yet committed sub-step.
#[derive(Debug, Clone, Copy)]
struct Attempt {
    delta: Vector6<f64>,
    eval: Evaluation,
    iterations: u32,
    converged: bool,
    /// Bound of how far any point of the peg moved from the committed placement, metres.
    moved_m: f64,
}

/// What [`ContactSim::advance`] needs of the motion in progress.
struct MoveCtx<'a> {
    start: Pose,
    target: Pose,
    lin: f64,
    ang: f64,
    report: &'a mut MoveReport,
    on_substep: &'a mut dyn FnMut(&SubstepRecord),
    /// Deflection change over the last committed sub-step of this motion, and its length.
    last: Option<(Vector6<f64>, f64)>,
}

/// Per-point result of one evaluation.
#[derive(Debug, Clone, Copy, Default)]
struct PointState {
    penetration_m: f64,
    normal_force_n: f64,
    slipping: bool,
    /// Anchor to commit if this evaluation is accepted (other body's frame).
    anchor_after: Vector3<f64>,
}

/// The peg's placement for a deflection, in the hole frame.
#[derive(Debug, Clone, Copy)]
struct Placement {
    r_nominal: Matrix3<f64>,
    r_peg: Matrix3<f64>,
    t_peg: Vector3<f64>,
    centre: Vector3<f64>,
    left_jacobian: Matrix3<f64>,
}

/// Result of evaluating the equilibrium equations at one deflection.
#[derive(Debug, Clone, Copy)]
struct Evaluation {
    residual: Vector6<f64>,
    jacobian: Matrix6<f64>,
    force: Vector3<f64>,
    moment_about_centre: Vector3<f64>,
    centre: Vector3<f64>,
}

impl Evaluation {
    fn merit(&self) -> f64 {
        let f = self.residual.fixed_rows::<3>(0).norm_squared();
        let m = self.residual.fixed_rows::<3>(3).norm_squared() / (MERIT_LENGTH_M * MERIT_LENGTH_M);
        f + m
    }

    fn residual_norms(&self) -> (f64, f64) {
        (
            self.residual.fixed_rows::<3>(0).norm(),
            self.residual.fixed_rows::<3>(3).norm(),
        )
    }
}

fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
    Matrix3::new(0.0, -v.z, v.y, v.z, 0.0, -v.x, -v.y, v.x, 0.0)
}

/// Left Jacobian of SO(3) at rotation vector `w`.
fn left_jacobian(w: &Vector3<f64>) -> Matrix3<f64> {
    let theta = w.norm();
    let k = skew(w);
    let (a, b) = if theta < 1e-5 {
        (
            0.5 - theta * theta / 24.0,
            1.0 / 6.0 - theta * theta / 120.0,
        )
    } else {
        (
            (1.0 - theta.cos()) / (theta * theta),
            (theta - theta.sin()) / (theta * theta * theta),
        )
    };
    Matrix3::identity() + k * a + k * k * b
}

/// Penalty force and its derivative for a penetration, with a quadratic onset over `onset`.
fn penalty(pen: f64, k: f64, onset: f64) -> (f64, f64) {
    if pen <= 0.0 {
        (0.0, 0.0)
    } else if pen < onset {
        (0.5 * k * pen * pen / onset, k * pen / onset)
    } else {
        (k * (pen - 0.5 * onset), k)
    }
}

/// The contact simulator of one peg and hole.
#[derive(Debug, Clone)]
pub struct ContactSim {
    params: SimParams,
    plate: PlateSdf,
    peg: PegSdf,
    points: Vec<SamplePoint>,
    /// Features the geometry has, in report order.
    features_present: Vec<Feature>,
    /// Committed friction anchors, in the other body's frame.
    anchors: Vec<Option<Vector3<f64>>>,
    /// Signed distance of every point at the committed state: exact for the points of the last
    /// solve, a lower bound for the others.
    dist: Vec<f64>,
    /// Distances (or lower bounds) at the sub-step being solved.
    dist_scratch: Vec<f64>,
    /// The sample points of each feature: a contiguous index range.
    feature_ranges: Vec<std::ops::Range<usize>>,
    /// Per feature, motion since its points' `dist` were last updated: their lower bounds are
    /// `dist - slack`. Lets a feature far from contact skip all per-point work.
    feature_slack: Vec<f64>,
    /// Per feature, the smallest `dist` of its points (before subtracting the slack).
    feature_min: Vec<f64>,
    /// Per feature, whether the sub-step being solved looks at its points.
    feature_active: Vec<bool>,
    /// Whether each point takes part in the sub-step being solved.
    is_candidate: Vec<bool>,
    /// The committed placement the sub-step being solved starts from.
    start_placement: Placement,
    /// Multiplier of the guarded Newton's iteration budget (1, or more for a last resort).
    effort: u32,
    /// Count of contact evaluations (interior mutability: `evaluate` is a pure function
    /// otherwise).
    evaluations: std::cell::Cell<u64>,
    /// Committed per-point states of the last solve's candidates.
    committed: Vec<(usize, PointState)>,
    hole_from_base: Pose,
    base_from_tcp: Pose,
    delta: Vector6<f64>,
    /// Contact wrench on the peg at the committed state: force and moment about the hole origin,
    /// hole frame.
    wrench_in_hole: Wrench,
    stiffness_inverse: Matrix6<f64>,
    /// Upper bound of the distance from the TCP origin to any point of the peg, metres.
    reach_m: f64,
    /// Upper bound of the distance from the compliance centre to any point of the peg, metres.
    lever_m: f64,
    /// Upper bound of the distance from the peg frame's origin to any point of the peg, metres.
    peg_radius_about_origin_m: f64,
    time_s: f64,
    stats: SolverStats,
    candidates: Vec<usize>,
    trial_anchors: Vec<Vector3<f64>>,
    states: Vec<PointState>,
    scratch_states: Vec<PointState>,
}

impl ContactSim {
    /// A simulator with the TCP at `base_from_tcp` and the peg undeflected. The peg must start
    /// clear of the plate.
    pub fn new(params: SimParams, base_from_tcp: Pose) -> Result<Self, SimError> {
        let points = sample_points(&params);
        let n = points.len();
        let stiffness_inverse = params
            .stiffness
            .try_inverse()
            .ok_or_else(|| SimError::Config {
                field: "compliance".into(),
                value: f64::NAN,
                reason: "the stiffness matrix is singular".into(),
            })?;
        let peg = &params.geometry.peg;
        let r = peg.max_radius_m();
        let tip_in_tcp = params.tcp_from_peg.transform_point(&Vector3::zeros());
        let top_in_tcp = params
            .tcp_from_peg
            .transform_point(&Vector3::new(0.0, 0.0, peg.length_m));
        let reach_m = tip_in_tcp.norm().max(top_in_tcp.norm()) + r;
        let cz = params.compliance_centre_in_peg_m.z;
        let lever_m = cz.abs().max((peg.length_m - cz).abs()).hypot(r);
        let peg_radius_about_origin_m = peg.length_m.hypot(r);
        let mut feature_ranges: Vec<std::ops::Range<usize>> = Vec::new();
        for (i, p) in points.iter().enumerate() {
            match feature_ranges.last_mut() {
                Some(r) if points[r.start].feature == p.feature => r.end = i + 1,
                _ => feature_ranges.push(i..i + 1),
            }
        }
        let features_present = Feature::ALL
            .into_iter()
            .filter(|f| points.iter().any(|p| p.feature == *f))
            .collect();
        let mut sim = Self {
            features_present,
            plate: PlateSdf::new(&params.geometry.hole),
            peg: PegSdf::new(peg),
            hole_from_base: params.base_from_hole.inverse(),
            params,
            points,
            anchors: vec![None; n],
            dist: vec![f64::INFINITY; n],
            dist_scratch: vec![f64::INFINITY; n],
            feature_slack: vec![0.0; feature_ranges.len()],
            feature_min: vec![f64::INFINITY; feature_ranges.len()],
            feature_active: vec![false; feature_ranges.len()],
            feature_ranges,
            is_candidate: vec![false; n],
            effort: 1,
            start_placement: Placement {
                r_nominal: Matrix3::identity(),
                r_peg: Matrix3::identity(),
                t_peg: Vector3::zeros(),
                centre: Vector3::zeros(),
                left_jacobian: Matrix3::identity(),
            },
            evaluations: std::cell::Cell::new(0),
            committed: Vec::new(),
            base_from_tcp,
            delta: Vector6::zeros(),
            wrench_in_hole: Wrench::ZERO,
            stiffness_inverse,
            reach_m,
            lever_m,
            peg_radius_about_origin_m,
            time_s: 0.0,
            stats: SolverStats::default(),
            candidates: Vec::new(),
            trial_anchors: Vec::new(),
            states: Vec::new(),
            scratch_states: Vec::new(),
        };
        sim.teleport(base_from_tcp)?;
        Ok(sim)
    }

    /// Places the TCP at a pose with the peg undeflected and every contact released, as after a
    /// free-space move. The peg must be clear of the plate there.
    pub fn teleport(&mut self, base_from_tcp: Pose) -> Result<(), SimError> {
        check_finite(&base_from_tcp)?;
        let pl = self.placement(&self.hole_from_nominal(&base_from_tcp), &Vector6::zeros());
        let deepest = (0..self.points.len())
            .map(|i| self.point_distance(&pl, i))
            .fold(f64::INFINITY, f64::min);
        if deepest < 0.0 {
            return Err(SimError::StartsInCollision {
                penetration_um: -deepest * 1e6,
            });
        }
        self.base_from_tcp = base_from_tcp;
        self.delta = Vector6::zeros();
        self.anchors.iter_mut().for_each(|a| *a = None);
        self.committed.clear();
        self.wrench_in_hole = Wrench::ZERO;
        self.refresh_distances();
        Ok(())
    }

    /// The validated parameters.
    pub fn params(&self) -> &SimParams {
        &self.params
    }

    /// Number of contact sample points.
    pub fn num_points(&self) -> usize {
        self.points.len()
    }

    /// Commanded TCP pose in the base frame.
    pub fn base_from_tcp(&self) -> Pose {
        self.base_from_tcp
    }

    /// Pose of the hole frame in the base frame.
    pub fn base_from_hole(&self) -> Pose {
        self.params.base_from_hole
    }

    /// Actual peg pose in the base frame (origin at the tip centre, z up the peg).
    pub fn base_from_peg(&self) -> Pose {
        self.params.base_from_hole * self.hole_from_peg()
    }

    /// Actual peg pose in the hole frame.
    pub fn hole_from_peg(&self) -> Pose {
        // Composed as quaternions: the same pose as `placement`, without converting a matrix.
        let nominal = self.hole_from_nominal(&self.base_from_tcp);
        let d = &self.delta;
        let rotation = nominal.rotation * rotation_from_rotvec(&Vector3::new(d[3], d[4], d[5]));
        let c = self.params.compliance_centre_in_peg_m;
        let centre = nominal.transform_point(&(c + Vector3::new(d[0], d[1], d[2])));
        Pose::new(centre - rotation * c, rotation)
    }

    /// The peg's deflection at the compliance centre, nominal peg frame: `[v (m); w (rad)]`.
    pub fn deflection(&self) -> Vector6<f64> {
        self.delta
    }

    /// Contact wrench on the peg, hole frame, about the hole origin.
    pub fn wrench_on_peg_in_hole(&self) -> Wrench {
        self.wrench_in_hole
    }

    /// Contact wrench on the peg expressed in frame `f` about f's origin, given `base_from_f`.
    pub fn wrench_on_peg_in(&self, base_from_f: &Pose) -> Wrench {
        let hole_from_f = self.hole_from_base * *base_from_f;
        self.wrench_in_hole.transformed(&hole_from_f.inverse())
    }

    /// Simulated time since creation, seconds.
    pub fn time_s(&self) -> f64 {
        self.time_s
    }

    /// Cumulative solver counters.
    pub fn stats(&self) -> SolverStats {
        SolverStats {
            evaluations: self.evaluations.get(),
            ..self.stats
        }
    }

    /// Per-feature contact at the committed state.
    pub fn contact_state(&self) -> ContactState {
        let mut features: Vec<FeatureContact> = self
            .features_present
            .iter()
            .map(|&feature| FeatureContact {
                feature,
                points_in_contact: 0,
                points_slipping: 0,
                normal_force_n: 0.0,
                max_penetration_m: 0.0,
                centroid_in_hole_m: Vector3::zeros(),
            })
            .collect();
        let pl = self.placement(&self.hole_from_nominal(&self.base_from_tcp), &self.delta);
        for (i, st) in &self.committed {
            if st.penetration_m <= 0.0 {
                continue;
            }
            let feature = self.points[*i].feature;
            if let Some(fc) = features.iter_mut().find(|f| f.feature == feature) {
                fc.points_in_contact += 1;
                fc.points_slipping += u32::from(st.slipping);
                fc.normal_force_n += st.normal_force_n;
                fc.max_penetration_m = fc.max_penetration_m.max(st.penetration_m);
                let sp = &self.points[*i];
                let x = if sp.feature.on_peg() {
                    pl.r_peg * sp.local_m + pl.t_peg
                } else {
                    sp.local_m
                };
                fc.centroid_in_hole_m += x * st.normal_force_n;
            }
        }
        for fc in &mut features {
            if fc.normal_force_n > 0.0 {
                fc.centroid_in_hole_m /= fc.normal_force_n;
            }
        }
        ContactState { features }
    }

    /// The points in contact at the committed state: feature, position in the hole frame
    /// (metres), penetration (metres), normal force (N) and whether it slips.
    pub fn contact_points(&self) -> Vec<(Feature, Vector3<f64>, f64, f64, bool)> {
        let pl = self.placement(&self.hole_from_nominal(&self.base_from_tcp), &self.delta);
        self.committed
            .iter()
            .filter(|(_, st)| st.penetration_m > 0.0)
            .map(|(i, st)| {
                let sp = &self.points[*i];
                let x = if sp.feature.on_peg() {
                    pl.r_peg * sp.local_m + pl.t_peg
                } else {
                    sp.local_m
                };
                (
                    sp.feature,
                    x,
                    st.penetration_m,
                    st.normal_force_n,
                    st.slipping,
                )
            })
            .collect()
    }

    /// Smallest signed distance of any sample point to the other body, metres.
    pub fn min_distance_m(&self) -> f64 {
        (0..self.feature_ranges.len())
            .map(|f| self.feature_min[f] - self.feature_slack[f])
            .fold(f64::INFINITY, f64::min)
    }

    /// Replaces the compliance stiffness (peg frame, at the compliance centre, SI) and re-solves
    /// the equilibrium at the current TCP pose, keeping the friction state: how a test releases
    /// the applied wrench, or a user models a gripper that softens.
    pub fn set_stiffness(
        &mut self,
        stiffness: nalgebra::Matrix6<f64>,
    ) -> Result<SubstepRecord, SimError> {
        let inverse = stiffness.try_inverse().ok_or_else(|| SimError::Config {
            field: "compliance".into(),
            value: f64::NAN,
            reason: "the stiffness matrix is singular".into(),
        })?;
        self.params.stiffness = stiffness;
        self.stiffness_inverse = inverse;
        self.settle()
    }

    /// Re-solves the equilibrium at the current TCP pose (a sub-step of zero length).
    pub fn settle(&mut self) -> Result<SubstepRecord, SimError> {
        let tcp = self.base_from_tcp;
        let attempt = self.solve(&tcp, None);
        self.commit(tcp, attempt, 0.0)
    }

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
            self.advance(&mut ctx, s, s + ds, 0)?;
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
        if !attempt.converged && depth == MAX_BISECTIONS {
            // Last resort for a sub-step already halved to 1/64: the guarded Newton crawls
            // across a cluster of kinks slowly but surely, so give it a much larger budget.
            ctx.report.iterations += attempt.iterations;
            self.effort = LAST_RESORT_EFFORT;
            attempt = self.solve(&tcp, extrapolated);
            self.effort = 1;
        }
        if !attempt.converged && depth < MAX_BISECTIONS {
            ctx.report.iterations += attempt.iterations;
            let mid = 0.5 * (s_from + s_to);
            self.advance(ctx, s_from, mid, depth + 1)?;
            return self.advance(ctx, mid, s_to, depth + 1);
        }
        ctx.last = Some((attempt.delta - before, ds));
        let dt = (ctx.lin * ds / self.params.linear_speed_m_s)
            .max(ctx.ang * ds / self.params.angular_speed_rad_s);
        let rec = self.commit(tcp, attempt, dt)?;
        ctx.report.substeps += 1;
        ctx.report.iterations += rec.iterations;
        ctx.report.unconverged_substeps += u32::from(!rec.converged);
        ctx.report.duration_s += dt;
        (ctx.on_substep)(&rec);
        Ok(())
    }

    fn hole_from_nominal(&self, base_from_tcp: &Pose) -> Pose {
        self.hole_from_base * *base_from_tcp * self.params.tcp_from_peg
    }

    fn placement(&self, hole_from_nominal: &Pose, delta: &Vector6<f64>) -> Placement {
        let r_nominal = hole_from_nominal.rotation_matrix();
        let t_nominal = hole_from_nominal.translation_m;
        let v = Vector3::new(delta[0], delta[1], delta[2]);
        let w = Vector3::new(delta[3], delta[4], delta[5]);
        let r_w = *rotation_from_rotvec(&w).to_rotation_matrix().matrix();
        let c = self.params.compliance_centre_in_peg_m;
        let r_peg = r_nominal * r_w;
        let centre = t_nominal + r_nominal * (c + v);
        let t_peg = centre - r_peg * c;
        Placement {
            r_nominal,
            r_peg,
            t_peg,
            centre,
            left_jacobian: left_jacobian(&w),
        }
    }

    /// Upper bound of how far any point of the peg moves between two placements, metres.
    fn motion_bound(&self, a: &Placement, b: &Placement) -> f64 {
        // ||R_b - R_a||_F = 2 sqrt(2) sin(angle / 2), precise for small angles.
        let half_sin = ((b.r_peg - a.r_peg).norm() / (2.0 * std::f64::consts::SQRT_2)).min(1.0);
        let angle = 2.0 * half_sin.asin();
        (b.t_peg - a.t_peg).norm() + angle * self.peg_radius_about_origin_m
    }

    /// Signed distance of point `i` to the other body.
    fn point_distance(&self, pl: &Placement, i: usize) -> f64 {
        let sp = &self.points[i];
        if sp.feature.on_peg() {
            self.plate
                .sample(&(pl.r_peg * sp.local_m + pl.t_peg))
                .distance_m
        } else {
            self.peg
                .sample(&(pl.r_peg.transpose() * (sp.local_m - pl.t_peg)))
                .distance_m
        }
    }

    /// Where point `i` sits at placement `pl`, in the other body's frame: a default anchor.
    fn anchor_at(&self, pl: &Placement, i: usize) -> Vector3<f64> {
        let sp = &self.points[i];
        if sp.feature.on_peg() {
            pl.r_peg * sp.local_m + pl.t_peg
        } else {
            pl.r_peg.transpose() * (sp.local_m - pl.t_peg)
        }
    }

    fn refresh_distances(&mut self) {
        let pl = self.placement(&self.hole_from_nominal(&self.base_from_tcp), &self.delta);
        for i in 0..self.points.len() {
            self.dist[i] = self.point_distance(&pl, i);
        }
        for f in 0..self.feature_ranges.len() {
            self.feature_slack[f] = 0.0;
            self.feature_min[f] = self.dist[self.feature_ranges[f].clone()]
                .iter()
                .copied()
                .fold(f64::INFINITY, f64::min);
        }
    }

    /// Makes feature `f`'s point distances current (folds its slack in) and marks it active.
    fn activate_feature(&mut self, f: usize) {
        let slack = self.feature_slack[f];
        if slack != 0.0 {
            for i in self.feature_ranges[f].clone() {
                self.dist[i] -= slack;
            }
            self.feature_min[f] -= slack;
            self.feature_slack[f] = 0.0;
        }
        self.feature_active[f] = true;
    }

    /// Residual and Jacobian of the equilibrium at `delta`, over the current candidates.
    fn evaluate(
        &self,
        hole_from_nominal: &Pose,
        delta: &Vector6<f64>,
        states: &mut [PointState],
    ) -> Evaluation {
        self.evaluations.set(self.evaluations.get() + 1);
        let pl = self.placement(hole_from_nominal, delta);
        let mu = self.params.friction;
        let ratio = self.params.tangential_ratio;
        let onset = self.params.onset_m;
        let mut force = Vector3::zeros();
        let mut moment = Vector3::zeros();
        let (mut ja, mut jb, mut jc, mut jd) = (
            Matrix3::zeros(),
            Matrix3::zeros(),
            Matrix3::zeros(),
            Matrix3::zeros(),
        );
        // Every candidate's distance at the sub-step's start, less how far the peg has moved
        // since, bounds its distance now: a point whose bound is positive cannot touch, and
        // needs no SDF query.
        let moved = self.motion_bound(&self.start_placement, &pl);
        for (j, &i) in self.candidates.iter().enumerate() {
            let anchor = self.trial_anchors[j];
            let bound = self.dist[i] - moved;
            if bound > 0.0 {
                // Readers look at the other fields only when the point presses.
                states[j].penetration_m = -bound;
                continue;
            }
            let sp = &self.points[i];
            let on_peg = sp.feature.on_peg();
            // x: where the force acts; n: direction of the normal force on the peg; u: the
            // peg material's displacement from its friction anchor.
            let (x, sample_d, n, u) = if on_peg {
                let x = pl.r_peg * sp.local_m + pl.t_peg;
                let s = self.plate.sample(&x);
                (x, s.distance_m, s.normal, x - anchor)
            } else {
                let e = sp.local_m;
                let q = pl.r_peg.transpose() * (e - pl.t_peg);
                let s = self.peg.sample(&q);
                let xa = pl.r_peg * anchor + pl.t_peg;
                (e, s.distance_m, -(pl.r_peg * s.normal), xa - e)
            };
            let pen = -sample_d;
            if pen <= 0.0 {
                states[j] = PointState {
                    penetration_m: pen,
                    normal_force_n: 0.0,
                    slipping: false,
                    anchor_after: anchor,
                };
                continue;
            }
            let k = sp.stiffness_n_per_m;
            let (fnm, dfn) = penalty(pen, k, onset);
            let kt = k * ratio;
            let nn = n * n.transpose();
            let proj = Matrix3::identity() - nn;
            let ut = proj * u;
            let limit = mu * fnm;
            let trial_ft = -ut * kt;
            let (ft, kc, slipping, anchor_after) = if mu == 0.0 {
                (Vector3::zeros(), -nn * dfn, true, anchor)
            } else if trial_ft.norm() <= limit {
                // Stick: an elastic tangential spring to the anchor.
                (trial_ft, -nn * dfn - proj * kt, false, anchor)
            } else {
                // Slip: friction at the Coulomb limit against the sliding direction, with the
                // consistent tangent of the return mapping; the anchor follows.
                let utn = ut.norm();
                let uhat = ut / utn;
                let kc = -nn * dfn + uhat * n.transpose() * (mu * dfn)
                    - (Matrix3::identity() - uhat * uhat.transpose()) * proj * (limit / utn);
                let back = uhat * (limit / kt);
                let anchor_after = if on_peg {
                    x - back
                } else {
                    pl.r_peg.transpose() * (x + back - pl.t_peg)
                };
                (-uhat * limit, kc, true, anchor_after)
            };
            let f = n * fnm + ft;
            let r = x - pl.centre;
            force += f;
            moment += r.cross(&f);
            // d(force, moment about the centre) / d(translation, rotation) of the peg.
            let rx = skew(&r);
            ja += kc;
            jb -= kc * rx;
            jc += rx * kc;
            jd -= rx * kc * rx;
            if on_peg {
                jd += skew(&f) * rx;
            } else {
                jc += skew(&f);
            }
            states[j] = PointState {
                penetration_m: pen,
                normal_force_n: fnm,
                slipping,
                anchor_after,
            };
        }
        let rn = pl.r_nominal;
        let rnt = rn.transpose();
        let spring = -(self.params.stiffness * delta);
        let f_n = rnt * force;
        let m_n = rnt * moment;
        let residual = Vector6::new(
            spring[0] + f_n.x,
            spring[1] + f_n.y,
            spring[2] + f_n.z,
            spring[3] + m_n.x,
            spring[4] + m_n.y,
            spring[5] + m_n.z,
        );
        let mut jacobian = -self.params.stiffness;
        let rot_in = rn * pl.left_jacobian;
        let blocks = [
            (0, 0, rnt * ja * rn),
            (0, 3, rnt * jb * rot_in),
            (3, 0, rnt * jc * rn),
            (3, 3, rnt * jd * rot_in),
        ];
        for (r0, c0, b) in blocks {
            let mut view = jacobian.fixed_view_mut::<3, 3>(r0, c0);
            view += b;
        }
        Evaluation {
            residual,
            jacobian,
            force,
            moment_about_centre: moment,
            centre: pl.centre,
        }
    }

    /// The deflection that keeps the peg where it is in the world when the TCP moves to
    /// `base_from_tcp`: the predictor for a peg held back by contact.
    fn world_fixed_deflection(&self, base_from_tcp: &Pose) -> Vector6<f64> {
        let c = Pose::from_translation(self.params.compliance_centre_in_peg_m);
        let hole_from_peg = self.hole_from_peg();
        let e = c.inverse() * self.hole_from_nominal(base_from_tcp).inverse() * hole_from_peg * c;
        let w = tenon_core::pose::rotvec_from_rotation(&e.rotation);
        let v = e.translation_m;
        Vector6::new(v.x, v.y, v.z, w.x, w.y, w.z)
    }

    /// Solves the equilibrium at a new commanded TCP pose without committing anything. On
    /// return `self.states` holds the point states of the returned deflection.
    fn solve(&mut self, base_from_tcp: &Pose, extrapolated: Option<Vector6<f64>>) -> Attempt {
        let prev = self.placement(&self.hole_from_nominal(&self.base_from_tcp), &self.delta);
        self.start_placement = prev;
        let nominal = self.hole_from_nominal(base_from_tcp);
        let margin = self.params.cull_margin_m;
        for &i in &self.candidates {
            self.is_candidate[i] = false;
        }
        self.candidates.clear();
        self.trial_anchors.clear();
        for f in 0..self.feature_ranges.len() {
            self.feature_active[f] = false;
            if self.feature_min[f] - self.feature_slack[f] >= margin {
                continue;
            }
            self.activate_feature(f);
            for i in self.feature_ranges[f].clone() {
                if self.dist[i] < margin {
                    self.is_candidate[i] = true;
                    self.candidates.push(i);
                    let a = self.anchors[i].unwrap_or_else(|| self.anchor_at(&prev, i));
                    self.trial_anchors.push(a);
                }
            }
        }
        let mut moved;
        let mut cur = std::mem::take(&mut self.states);
        let mut trial = std::mem::take(&mut self.scratch_states);
        cur.resize(self.candidates.len(), PointState::default());
        trial.resize(self.candidates.len(), PointState::default());
        // Predictors: the peg carried along by the TCP (free or sliding); the deflection
        // extrapolated from the previous sub-step of this motion (exact for steady sliding and
        // for a steadily loaded, blocked peg); the peg held where it is. Start from the best.
        let tol = self.params.residual_force_n.powi(2);
        let (mut delta, mut eval) = match extrapolated {
            Some(x) => {
                let e = self.evaluate(&nominal, &x, &mut cur);
                (x, e)
            }
            None => {
                let e = self.evaluate(&nominal, &self.delta, &mut cur);
                (self.delta, e)
            }
        };
        // A good extrapolation is kept without a second look; a poor one is compared with the
        // carried predictor (it misleads at the start of a reversal or a new contact).
        if extrapolated.is_some() && eval.merit() > EXTRAPOLATION_GOOD_MERIT {
            let e = self.evaluate(&nominal, &self.delta, &mut trial);
            if e.merit() < eval.merit() {
                (delta, eval) = (self.delta, e);
                std::mem::swap(&mut cur, &mut trial);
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
                let e = self.evaluate(&nominal, &fixed, &mut trial);
                if 10.0 * e.merit() < eval.merit() {
                    (delta, eval) = (fixed, e);
                    std::mem::swap(&mut cur, &mut trial);
                }
            }
        }
        let mut iterations = 0;
        let mut rounds = 0;
        loop {
            iterations += self.newton(&nominal, &mut delta, &mut eval, &mut cur, &mut trial);
            // Points that were culled must not have crossed into contact. Their committed
            // distances, less how far any point of the peg can have moved, bound them from
            // below; only those whose bound reaches the margin are measured again.
            let pl = self.placement(&nominal, &delta);
            moved = self.motion_bound(&prev, &pl);
            let mut added = false;
            for f in 0..self.feature_ranges.len() {
                if !self.feature_active[f] {
                    // Still provably clear of the margin: nothing to look at.
                    if self.feature_min[f] - self.feature_slack[f] - moved >= margin {
                        continue;
                    }
                    self.activate_feature(f);
                }
                for i in self.feature_ranges[f].clone() {
                    if self.is_candidate[i] {
                        continue;
                    }
                    let bound = self.dist[i] - moved;
                    let d = if bound < margin {
                        self.point_distance(&pl, i)
                    } else {
                        bound
                    };
                    self.dist_scratch[i] = d;
                    if d < 0.0 {
                        self.is_candidate[i] = true;
                        self.candidates.push(i);
                        let a = self.anchors[i].unwrap_or_else(|| self.anchor_at(&prev, i));
                        self.trial_anchors.push(a);
                        added = true;
                    }
                }
            }
            if !added {
                break;
            }
            // The new points count from here on, in the residual too.
            cur.resize(self.candidates.len(), PointState::default());
            trial.resize(self.candidates.len(), PointState::default());
            eval = self.evaluate(&nominal, &delta, &mut cur);
            rounds += 1;
            if rounds >= MAX_CONTACT_ROUNDS {
                break;
            }
        }
        for (j, &i) in self.candidates.iter().enumerate() {
            self.dist_scratch[i] = -cur[j].penetration_m;
        }
        self.states = cur;
        self.scratch_states = trial;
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

    /// Commits a solved sub-step: deflection, friction anchors, distances, contact report.
    fn commit(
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
            if self.feature_active[f] {
                for i in self.feature_ranges[f].clone() {
                    self.anchors[i] = None;
                }
            }
        }
        self.committed.clear();
        let mut deepest: f64 = 0.0;
        for (j, &i) in self.candidates.iter().enumerate() {
            let st = self.states[j];
            if st.penetration_m > 0.0 {
                self.anchors[i] = Some(st.anchor_after);
                deepest = deepest.max(st.penetration_m);
            }
            self.committed.push((i, st));
        }
        for f in 0..self.feature_ranges.len() {
            if self.feature_active[f] {
                let range = self.feature_ranges[f].clone();
                self.dist[range.clone()].copy_from_slice(&self.dist_scratch[range.clone()]);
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

    /// Newton on the current candidates, from `delta` whose evaluation is `eval` and point
    /// states `cur`; updates all three in place and returns the iterations used. `trial` is
    /// scratch space.
    ///
    /// First plain Newton with full (trust-limited) steps: with a consistent tangent the
    /// semismooth Newton usually crosses the kinks of the contact law (stick/slip, in and out of
    /// contact) in a few steps, where a merit-decrease rule would stop at each. If that has not
    /// converged within its budget, or diverges, the guarded variant (backtracking, relaxation,
    /// forced steps) continues from the best iterate seen.
    fn newton(
        &self,
        nominal: &Pose,
        delta: &mut Vector6<f64>,
        eval: &mut Evaluation,
        cur: &mut Vec<PointState>,
        trial: &mut Vec<PointState>,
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
            if e.merit() > FULL_STEP_DIVERGENCE * start_merit.max(1.0) {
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
        if rf <= tol_f && rm <= tol_m {
            return iterations;
        }
        // Continue from the best iterate with the guarded variant.
        iterations + self.newton_guarded(nominal, delta, eval, cur, trial)
    }

    /// The Newton step at an evaluation, scaled into the trust region; `None` if singular.
    fn trust_limited_step(&self, e: &Evaluation) -> Option<Vector6<f64>> {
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
    /// is scratch space for line-search trials.
    fn newton_guarded(
        &self,
        nominal: &Pose,
        delta: &mut Vector6<f64>,
        eval: &mut Evaluation,
        cur: &mut Vec<PointState>,
        trial: &mut Vec<PointState>,
    ) -> u32 {
        let tol_f = self.params.residual_force_n;
        let tol_m = self.params.residual_torque_nm;
        let mut iterations = 0;
        let mut forced = 0;
        while iterations < self.params.max_iterations * self.effort {
            let (rf, rm) = eval.residual_norms();
            if rf <= tol_f && rm <= tol_m {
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
                if forced >= MAX_FORCED_STEPS * self.effort {
                    break;
                }
                forced += 1;
                *delta += step;
                *eval = self.evaluate(nominal, delta, cur);
            }
        }
        iterations
    }
}

fn check_finite(p: &Pose) -> Result<(), SimError> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(SimError::NonFinitePose(p.to_ur()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;

    /// The analytic Jacobian against central differences, in a state with peg-rim and
    /// hole-edge points in contact, sticking and slipping.
    #[test]
    fn jacobian_matches_finite_differences() {
        let mut cfg = SimConfig::default();
        cfg.geometry.chamfer_width_mm = 0.0;
        let params = cfg.to_params().unwrap();
        let peg_from_tcp = params.tcp_from_peg.inverse();
        let tip = Pose::new(
            Vector3::new(0.0495e-3, 0.0, -0.3e-3),
            tenon_core::pose::rotation_from_rpy(0.0, -2f64.to_radians(), 0.0),
        );
        let mut sim = ContactSim::new(params, tip * peg_from_tcp).unwrap();
        for _ in 0..70 {
            let mut t = sim.base_from_tcp();
            t.translation_m += Vector3::new(0.01e-3, 0.0, -0.05e-3);
            sim.move_tcp(&t).unwrap();
        }
        assert!(
            sim.contact_state()
                .feature(Feature::HoleMouthEdge)
                .points_in_contact
                > 0
        );
        assert!(
            sim.contact_state()
                .feature(Feature::PegTipRim)
                .points_in_contact
                > 0
        );
        // Perturb the TCP slightly so the state is off equilibrium, then compare.
        let mut t = sim.base_from_tcp();
        t.translation_m += Vector3::new(0.3e-6, 0.2e-6, -0.5e-6);
        let prev = sim.placement(&sim.hole_from_nominal(&sim.base_from_tcp), &sim.delta);
        let nominal = sim.hole_from_nominal(&t);
        sim.candidates = (0..sim.points.len())
            .filter(|&i| sim.dist[i] < 3e-4)
            .collect();
        sim.trial_anchors = sim
            .candidates
            .iter()
            .map(|&i| sim.anchors[i].unwrap_or_else(|| sim.anchor_at(&prev, i)))
            .collect();
        let mut states = vec![PointState::default(); sim.candidates.len()];
        let d0 = sim.delta;
        let e0 = sim.evaluate(&nominal, &d0, &mut states);
        let h = [1e-10, 1e-10, 1e-10, 1e-9, 1e-9, 1e-9];
        for c in 0..6 {
            let mut dp = d0;
            dp[c] += h[c];
            let mut dm = d0;
            dm[c] -= h[c];
            let fd = (sim.evaluate(&nominal, &dp, &mut states).residual
                - sim.evaluate(&nominal, &dm, &mut states).residual)
                / (2.0 * h[c]);
            let an = e0.jacobian.column(c);
            let err = (fd - an).norm() / an.norm().max(1.0);
            assert!(err < 1e-3, "column {c}: fd {fd:?} analytic {an:?}");
        }
    }
}
