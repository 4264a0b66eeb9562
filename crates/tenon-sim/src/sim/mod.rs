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
//!
//! The solver's parts, a module each: `law` (the placement of the peg for a deflection, and the
//! contact law: penalty normal force, Coulomb friction by return mapping, its consistent
//! tangent), `culling` (which sample points can touch, from lower bounds of their distances),
//! `solver` (the predictors and both Newton variants over one `Workspace` of scratch
//! buffers), `substep` (cutting a motion into sub-steps, halving those that do not converge)
//! and `commit` (accepting a solved sub-step: anchors, distances, the contact report).

mod commit;
mod culling;
mod law;
mod solver;
mod substep;
#[cfg(test)]
mod tests;

use nalgebra::{Matrix6, Vector3, Vector6};
use serde::Serialize;
use tenon_core::pose::{Pose, rotation_from_rotvec};
use tenon_core::wrench::Wrench;

use crate::config::SimParams;
use crate::error::SimError;
use crate::features::{Feature, SamplePoint, sample_points};
use crate::shapes::{PegSdf, PlateSdf};
use law::PointState;
use solver::Workspace;
pub use substep::MAX_EVALUATIONS_PER_SUBSTEP;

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
    /// Of those, pieces of a sub-step that ended unconverged once the sub-step had used its
    /// evaluations ([`MAX_EVALUATIONS_PER_SUBSTEP`]) rather than its halvings.
    pub exhausted_substeps: u64,
    /// The most evaluations one sub-step used, its halvings included.
    pub max_substep_evaluations: u64,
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

impl FeatureContact {
    /// No contact on `feature`.
    pub fn none(feature: Feature) -> Self {
        Self {
            feature,
            points_in_contact: 0,
            points_slipping: 0,
            normal_force_n: 0.0,
            max_penetration_m: 0.0,
            centroid_in_hole_m: Vector3::zeros(),
        }
    }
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
            .unwrap_or_else(|| FeatureContact::none(feature))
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
    /// The sample points of each feature: a contiguous index range.
    feature_ranges: Vec<std::ops::Range<usize>>,
    /// Per feature, motion since its points' `dist` were last updated: their lower bounds are
    /// `dist - slack`. Lets a feature far from contact skip all per-point work.
    feature_slack: Vec<f64>,
    /// Per feature, the smallest `dist` of its points (before subtracting the slack).
    feature_min: Vec<f64>,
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
    /// The solver's scratch buffers.
    ws: Workspace,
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
                field: "compliance (the stiffness matrix's determinant)".into(),
                value: params.stiffness.determinant(),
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
        let ws = Workspace::new(n, feature_ranges.len());
        let mut sim = Self {
            features_present,
            plate: PlateSdf::new(&params.geometry.hole),
            peg: PegSdf::new(peg),
            hole_from_base: params.base_from_hole.inverse(),
            params,
            points,
            anchors: vec![None; n],
            dist: vec![f64::INFINITY; n],
            feature_slack: vec![0.0; feature_ranges.len()],
            feature_min: vec![f64::INFINITY; feature_ranges.len()],
            feature_ranges,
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
            ws,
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
            .map(|&feature| FeatureContact::none(feature))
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
            field: "compliance (the stiffness matrix's determinant)".into(),
            value: stiffness.determinant(),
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
}

fn check_finite(p: &Pose) -> Result<(), SimError> {
    if p.is_finite() {
        Ok(())
    } else {
        Err(SimError::NonFinitePose(p.to_ur()))
    }
}
