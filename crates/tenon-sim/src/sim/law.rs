//! The contact law and the equilibrium it enters: where the peg is for a deflection
//! ([`Placement`]), and the residual `-K delta + W_contact(delta)` with its Jacobian over the
//! sub-step's candidate points. Each point in contact presses with a penalty force (quadratic
//! onset over `onset_m`, then linear) along the other body's normal, and holds a tangential
//! spring to its friction anchor up to the Coulomb limit, past which it slides with the
//! consistent tangent of the return mapping.

use nalgebra::{Matrix3, Matrix6, Vector3, Vector6};
use tenon_core::pose::{Pose, rotation_from_rotvec};

use super::ContactSim;
use crate::features::SamplePoint;

/// Length that converts moment residuals to force-like units in the line search, metres.
pub(super) const MERIT_LENGTH_M: f64 = 0.01;

/// Per-point result of one evaluation.
#[derive(Debug, Clone, Copy, Default)]
pub(super) struct PointState {
    pub(super) penetration_m: f64,
    pub(super) normal_force_n: f64,
    pub(super) slipping: bool,
    /// Anchor to commit if this evaluation is accepted (other body's frame).
    pub(super) anchor_after: Vector3<f64>,
    /// The point was proved clear by the solve's [`DistanceCache`] without an SDF query:
    /// `penetration_m` is then minus a lower bound of its distance, not the distance.
    pub(super) cached: bool,
}

impl PointState {
    /// A point that does not press: `penetration_m` (negative, or minus a bound when
    /// `cached`), no force, its anchor kept.
    fn clear(penetration_m: f64, anchor: Vector3<f64>, cached: bool) -> Self {
        Self {
            penetration_m,
            normal_force_n: 0.0,
            slipping: false,
            anchor_after: anchor,
            cached,
        }
    }
}

/// Margin by which a cached distance less the motion since it was measured must stay positive
/// for a point to count as clear without a query, metres: far above the rounding of the
/// bound (about 1e-20 m), far below any distance that matters.
const CACHE_SLACK_M: f64 = 1e-12;

/// Distances of one solve's candidate points measured at the placement of its first
/// evaluation (the predictor), so that later evaluations of the same solve, whose iterates
/// move by micrometres, skip the SDF queries of points that provably stay clear.
///
/// Exactness: a point skipped this way is one the query would have found clear, so it adds
/// nothing to the residual or the Jacobian, as a queried clear point adds nothing. Only the
/// distance stored in its state differs (a lower bound instead of the exact value); the
/// solve measures again, at its final placement, every cached point whose distance the
/// uncached code would have measured there ([`ContactSim::exact_cached_distances`]), so the
/// committed distances and with them every later culling decision are the same bits.
#[derive(Debug, Clone, Default)]
pub(super) struct DistanceCache {
    pub(super) phase: CachePhase,
    /// Signed distance of candidate `j` at the reference placement (minus infinity when not
    /// measured).
    pub(super) dist: Vec<f64>,
}

/// Where a [`DistanceCache`] stands.
// One value lives in the workspace and is set in place, never moved around: boxing the
// placement would allocate on every solve.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, Copy, Default)]
pub(super) enum CachePhase {
    /// Outside a solve (or switched off): [`ContactSim::evaluate`] neither reads nor fills it.
    #[default]
    Off,
    /// The next evaluation is the solve's first: it fills the cache.
    Filling,
    /// Filled at this placement.
    Ready(Placement),
}

/// The peg's placement for a deflection, in the hole frame.
#[derive(Debug, Clone, Copy)]
pub(super) struct Placement {
    pub(super) r_nominal: Matrix3<f64>,
    pub(super) r_peg: Matrix3<f64>,
    pub(super) t_peg: Vector3<f64>,
    pub(super) centre: Vector3<f64>,
    pub(super) left_jacobian: Matrix3<f64>,
}

/// Result of evaluating the equilibrium equations at one deflection.
#[derive(Debug, Clone, Copy)]
pub(super) struct Evaluation {
    pub(super) residual: Vector6<f64>,
    pub(super) jacobian: Matrix6<f64>,
    pub(super) force: Vector3<f64>,
    pub(super) moment_about_centre: Vector3<f64>,
    pub(super) centre: Vector3<f64>,
}

impl Evaluation {
    pub(super) fn merit(&self) -> f64 {
        let f = self.residual.fixed_rows::<3>(0).norm_squared();
        let m = self.residual.fixed_rows::<3>(3).norm_squared() / (MERIT_LENGTH_M * MERIT_LENGTH_M);
        f + m
    }

    pub(super) fn residual_norms(&self) -> (f64, f64) {
        (
            self.residual.fixed_rows::<3>(0).norm(),
            self.residual.fixed_rows::<3>(3).norm(),
        )
    }
}

pub(super) fn skew(v: &Vector3<f64>) -> Matrix3<f64> {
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

impl ContactSim {
    pub(super) fn hole_from_nominal(&self, base_from_tcp: &Pose) -> Pose {
        self.hole_from_base * *base_from_tcp * self.params.tcp_from_peg
    }

    pub(super) fn placement(&self, hole_from_nominal: &Pose, delta: &Vector6<f64>) -> Placement {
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

    /// Residual and Jacobian of the equilibrium at `delta`, over the current candidates.
    pub(super) fn evaluate(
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
        let moved = self.motion_bound(&self.ws.start_placement, &pl);
        let (mut cache, filling, moved_since_reference) = self.open_cache(&pl);
        for (j, &i) in self.ws.candidates.iter().enumerate() {
            let anchor = self.ws.trial_anchors[j];
            let bound = self.dist[i] - moved;
            if bound > 0.0 {
                // Readers look at the other fields only when the point presses.
                states[j].penetration_m = -bound;
                states[j].cached = false;
                continue;
            }
            // Points that joined in a contact round have no cached distance.
            let cached_bound = cache
                .dist
                .get(j)
                .map_or(f64::NEG_INFINITY, |d| d - moved_since_reference);
            if cached_bound > CACHE_SLACK_M {
                states[j] = PointState::clear(-cached_bound, anchor, true);
                continue;
            }
            let sp = &self.points[i];
            let on_peg = sp.feature.on_peg();
            let (x, sample_d, n, u) = self.query(&pl, sp, anchor);
            if filling {
                cache.dist[j] = sample_d;
            }
            let pen = -sample_d;
            if pen <= 0.0 {
                states[j] = PointState::clear(pen, anchor, false);
                continue;
            }
            let k = sp.stiffness_n_per_m;
            let (fnm, dfn) = penalty(pen, k, onset);
            let Traction {
                ft,
                kc,
                slipping,
                back,
            } = traction(&n, &u, (fnm, dfn), k * ratio, mu);
            let anchor_after = match back {
                None => anchor,
                Some(back) if on_peg => x - back,
                Some(back) => pl.r_peg.transpose() * (x + back - pl.t_peg),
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
                cached: false,
            };
        }
        self.equilibrium(&pl, delta, (force, moment), [ja, jb, jc, jd])
    }

    /// The solve's [`DistanceCache`] for an evaluation at `pl`: whether this evaluation fills
    /// it (the solve's first; it then becomes the reference), and how far the peg has moved
    /// since the reference (infinite without one).
    fn open_cache(&self, pl: &Placement) -> (std::cell::RefMut<'_, DistanceCache>, bool, f64) {
        let mut cache = self.ws.cache.borrow_mut();
        let filling = matches!(cache.phase, CachePhase::Filling);
        let moved_since_reference = match &cache.phase {
            CachePhase::Ready(r) => self.motion_bound(r, pl),
            _ => f64::INFINITY,
        };
        if filling {
            cache.phase = CachePhase::Ready(*pl);
            cache.dist.clear();
            cache
                .dist
                .resize(self.ws.candidates.len(), f64::NEG_INFINITY);
        }
        (cache, filling, moved_since_reference)
    }

    /// One candidate point's SDF query at placement `pl`: where its force acts (`x`), its
    /// signed distance, the direction of the normal force on the peg (`n`), and the peg
    /// material's displacement from its friction anchor (`u`).
    #[inline]
    fn query(
        &self,
        pl: &Placement,
        sp: &SamplePoint,
        anchor: Vector3<f64>,
    ) -> (Vector3<f64>, f64, Vector3<f64>, Vector3<f64>) {
        if sp.feature.on_peg() {
            let x = pl.r_peg * sp.local_m + pl.t_peg;
            let s = self.plate.sample(&x);
            (x, s.distance_m, s.normal, x - anchor)
        } else {
            let e = sp.local_m;
            let q = pl.r_peg.transpose() * (e - pl.t_peg);
            let s = self.peg.sample(&q);
            let xa = pl.r_peg * anchor + pl.t_peg;
            (e, s.distance_m, -(pl.r_peg * s.normal), xa - e)
        }
    }

    /// The equilibrium's residual (the compliance spring plus the contact wrench, in the
    /// nominal frame) and its Jacobian, from the contact `(force, moment)` about the centre and
    /// the blocks `[ja, jb, jc, jd]` of its derivative in the peg's translation and rotation.
    #[inline]
    fn equilibrium(
        &self,
        pl: &Placement,
        delta: &Vector6<f64>,
        (force, moment): (Vector3<f64>, Vector3<f64>),
        [ja, jb, jc, jd]: [Matrix3<f64>; 4],
    ) -> Evaluation {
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
}

/// The tangential traction of one pressing point: its friction force, the derivative of its
/// total force in the point's displacement, whether it slips, and, when it does, how far the
/// anchor moves back towards the point.
struct Traction {
    ft: Vector3<f64>,
    kc: Matrix3<f64>,
    slipping: bool,
    back: Option<Vector3<f64>>,
}

/// Coulomb friction at a point with normal `n` (on the peg), displaced `u` from its anchor,
/// under the penalty normal force `(fnm, dfn)` (force and its derivative in the penetration):
/// a tangential spring of stiffness `kt` to the anchor while it sticks, the Coulomb limit
/// `mu fnm` against the sliding direction when it slips, with the consistent tangent of the
/// return mapping. Without friction the point slips freely.
#[inline]
fn traction(
    n: &Vector3<f64>,
    u: &Vector3<f64>,
    (fnm, dfn): (f64, f64),
    kt: f64,
    mu: f64,
) -> Traction {
    let nn = n * n.transpose();
    let proj = Matrix3::identity() - nn;
    let ut = proj * u;
    let limit = mu * fnm;
    let trial_ft = -ut * kt;
    if mu == 0.0 {
        Traction {
            ft: Vector3::zeros(),
            kc: -nn * dfn,
            slipping: true,
            back: None,
        }
    } else if trial_ft.norm() <= limit {
        // Stick: an elastic tangential spring to the anchor.
        Traction {
            ft: trial_ft,
            kc: -nn * dfn - proj * kt,
            slipping: false,
            back: None,
        }
    } else {
        // Slip: friction at the Coulomb limit against the sliding direction; the anchor
        // follows.
        let utn = ut.norm();
        let uhat = ut / utn;
        let kc = -nn * dfn + uhat * n.transpose() * (mu * dfn)
            - (Matrix3::identity() - uhat * uhat.transpose()) * proj * (limit / utn);
        Traction {
            ft: -uhat * limit,
            kc,
            slipping: true,
            back: Some(uhat * (limit / kt)),
        }
    }
}
