//! Analytic signed-distance functions of the plate (with its hole) and of the peg.
//!
//! Each query returns the signed distance (negative inside the body, metres) and the body's
//! outward unit normal at the nearest surface point, both in the body's own frame (hole frame for
//! the plate, peg frame for the peg; see `tenon_core::geometry`). Inside the body the distance is
//! exact; outside it is exact for the round plate and the pegs, and a lower bound for the
//! rectangular plate, which is all that contact detection and culling need.

use nalgebra::{Vector2, Vector3};
use tenon_core::geometry::{HoleDepth, HoleShape, HoleSpec, PegShape, PegSpec};

/// A signed distance and the outward unit normal of the body at the closest surface point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SdfSample {
    /// Signed distance, metres; negative inside the body.
    pub distance_m: f64,
    /// Outward unit normal of the body, in the body's frame.
    pub normal: Vector3<f64>,
}

/// A straight boundary segment of the round plate's axisymmetric (rho, z) profile.
#[derive(Debug, Clone, Copy)]
struct Segment {
    a: Vector2<f64>,
    ab: Vector2<f64>,
    inv_len2: f64,
    /// Outward normal in (rho, z).
    normal: Vector2<f64>,
}

impl Segment {
    fn new(a: Vector2<f64>, b: Vector2<f64>, normal: Vector2<f64>) -> Self {
        let ab = b - a;
        Self {
            a,
            ab,
            inv_len2: 1.0 / ab.norm_squared(),
            normal: normal.normalize(),
        }
    }

    /// Squared distance from `q` to the segment, and the closest point's direction normal:
    /// the segment normal when the closest point is inside the segment, else `None` (a vertex).
    fn closest(&self, q: &Vector2<f64>) -> (f64, Vector2<f64>, bool) {
        let t = ((q - self.a).dot(&self.ab) * self.inv_len2).clamp(0.0, 1.0);
        let c = self.a + self.ab * t;
        ((q - c).norm_squared(), c, t > 0.0 && t < 1.0)
    }
}

/// The plate with its hole, as a signed-distance function in the hole frame.
#[derive(Debug, Clone)]
pub struct PlateSdf {
    kind: PlateKind,
}

#[derive(Debug, Clone)]
enum PlateKind {
    /// Axisymmetric: a round hole, with optional chamfer, through or blind.
    Round {
        /// Boundary segments of the material in the (rho, z) half-plane.
        segments: Vec<Segment>,
        /// Bore radius, chamfer width and depth, bottom depth, thickness, outer radius.
        bore_radius_m: f64,
        chamfer_width_m: f64,
        chamfer_depth_m: f64,
        bottom_depth_m: f64,
        blind: bool,
        thickness_m: f64,
        outer_radius_m: f64,
    },
    /// A rectangular pocket, sharp-edged or with a lead-in chamfer on its mouth edges.
    Rectangular {
        /// Hole half-widths.
        half_x_m: f64,
        half_y_m: f64,
        /// The chamfer's width across an edge and its depth, metres; `None` for sharp edges.
        chamfer: Option<(f64, f64)>,
        /// Depth of a blind hole's bottom, `None` for through.
        blind_depth_m: Option<f64>,
        thickness_m: f64,
        half_width_m: f64,
    },
}

impl PlateSdf {
    /// The SDF of a validated hole descriptor.
    pub fn new(hole: &HoleSpec) -> Self {
        Self {
            kind: PlateKind::new(hole),
        }
    }

    /// Signed distance and outward normal at `p` (hole frame).
    pub fn sample(&self, p: &Vector3<f64>) -> SdfSample {
        self.kind.sample(p)
    }
}

impl PlateKind {
    fn new(hole: &HoleSpec) -> Self {
        let t = hole.plate_thickness_m;
        let w_out = hole.plate_half_width_m;
        let blind = matches!(hole.depth, HoleDepth::Blind { .. });
        let bottom = hole.bottom_depth_m();
        match hole.shape {
            HoleShape::Round {
                radius_m: r,
                chamfer,
            } => {
                let (w, h) = chamfer.map_or((0.0, 0.0), |c| (c.width_m, c.depth_m()));
                let v = Vector2::new;
                let mut segments = vec![
                    // Top face, outward +z.
                    Segment::new(v(r + w, 0.0), v(w_out, 0.0), v(0.0, 1.0)),
                    // Outer rim of the plate, outward +rho.
                    Segment::new(v(w_out, -t), v(w_out, 0.0), v(1.0, 0.0)),
                    // Bore wall, outward -rho (into the hole).
                    Segment::new(v(r, -bottom), v(r, -h), v(-1.0, 0.0)),
                ];
                if w > 0.0 {
                    // Chamfer face, outward into the hole and up.
                    segments.push(Segment::new(v(r, -h), v(r + w, 0.0), v(-h, w)));
                }
                if blind {
                    segments.push(Segment::new(v(0.0, -bottom), v(r, -bottom), v(0.0, 1.0)));
                    segments.push(Segment::new(v(0.0, -t), v(w_out, -t), v(0.0, -1.0)));
                } else {
                    segments.push(Segment::new(v(r, -t), v(w_out, -t), v(0.0, -1.0)));
                }
                PlateKind::Round {
                    segments,
                    bore_radius_m: r,
                    chamfer_width_m: w,
                    chamfer_depth_m: h,
                    bottom_depth_m: bottom,
                    blind,
                    thickness_m: t,
                    outer_radius_m: w_out,
                }
            }
            HoleShape::Rectangular {
                half_x_m,
                half_y_m,
                chamfer,
            } => PlateKind::Rectangular {
                half_x_m,
                half_y_m,
                chamfer: chamfer.map(|c| (c.width_m, c.depth_m())),
                blind_depth_m: blind.then_some(bottom),
                thickness_m: t,
                half_width_m: w_out,
            },
        }
    }

    fn sample(&self, p: &Vector3<f64>) -> SdfSample {
        self.sample_impl(p, true)
    }

    /// The round plate's distance through its whole profile, without the fast paths.
    #[cfg(test)]
    fn sample_general(&self, p: &Vector3<f64>) -> SdfSample {
        self.sample_impl(p, false)
    }

    fn sample_impl(&self, p: &Vector3<f64>, fast_paths: bool) -> SdfSample {
        match self {
            PlateKind::Round {
                segments,
                bore_radius_m,
                chamfer_width_m,
                chamfer_depth_m,
                bottom_depth_m,
                blind,
                thickness_m,
                outer_radius_m,
            } => {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                if let Some(fast) = fast_paths
                    .then(|| {
                        round_fast_path(
                            p,
                            rho,
                            *bore_radius_m,
                            *bore_radius_m + chamfer_width_m,
                            *chamfer_depth_m,
                            *bottom_depth_m,
                            *blind,
                            *thickness_m,
                            *outer_radius_m,
                        )
                    })
                    .flatten()
                {
                    return fast;
                }
                let q = Vector2::new(rho, p.z);
                let inside = {
                    let z = p.z;
                    let hole_rho = if z >= -chamfer_depth_m {
                        if *chamfer_depth_m > 0.0 {
                            bore_radius_m
                                + chamfer_width_m * (z + chamfer_depth_m) / chamfer_depth_m
                        } else {
                            *bore_radius_m
                        }
                    } else if *blind && z < -bottom_depth_m {
                        -1.0
                    } else {
                        *bore_radius_m
                    };
                    z < 0.0 && z > -thickness_m && rho < *outer_radius_m && rho > hole_rho
                };
                let (dist, n2) = nearest_on_profile(segments, &q, inside);
                let radial = if rho > 1e-15 {
                    Vector2::new(p.x / rho, p.y / rho)
                } else {
                    Vector2::new(1.0, 0.0)
                };
                SdfSample {
                    distance_m: if inside { -dist } else { dist },
                    normal: Vector3::new(n2.x * radial.x, n2.x * radial.y, n2.y),
                }
            }
            PlateKind::Rectangular {
                half_x_m,
                half_y_m,
                chamfer,
                blind_depth_m,
                thickness_m,
                half_width_m,
            } => {
                let half_t = 0.5 * thickness_m;
                let slab = box_sdf(
                    &Vector3::new(p.x, p.y, p.z + half_t),
                    &Vector3::new(*half_width_m, *half_width_m, half_t),
                );
                let void = pocket_void(p, (*half_x_m, *half_y_m), *chamfer, *blind_depth_m);
                if slab.distance_m >= -void.distance_m {
                    slab
                } else {
                    SdfSample {
                        distance_m: -void.distance_m,
                        normal: -void.normal,
                    }
                }
            }
        }
    }
}

/// The nearest point of the round plate's profile (in the `(rho, z)` half plane) to `q`: its
/// distance, and the outward normal there (into the solid's outside; `inside` says which side
/// `q` is on).
fn nearest_on_profile(segments: &[Segment], q: &Vector2<f64>, inside: bool) -> (f64, Vector2<f64>) {
    let mut best = (f64::INFINITY, Vector2::zeros(), Vector2::zeros(), false);
    for s in segments {
        let (d2, c, interior) = s.closest(q);
        if d2 < best.0 {
            best = (d2, c, s.normal, interior);
        }
    }
    let (d2, c, seg_normal, interior) = best;
    let dist = d2.sqrt();
    let n2 = if interior || dist < 1e-15 {
        seg_normal
    } else if inside {
        (c - q) / dist
    } else {
        (q - c) / dist
    };
    (dist, n2)
}

/// The SDF of the rectangular plate's void at `p`: the pocket `|x| <= a`, `|y| <= b`,
/// `z >= -depth` (every `z` for a through hole), with its lead-in chamfer `(w, h)` when it
/// has one.
fn pocket_void(
    p: &Vector3<f64>,
    (half_x_m, half_y_m): (f64, f64),
    chamfer: Option<(f64, f64)>,
    blind_depth_m: Option<f64>,
) -> SdfSample {
    let qx = p.x.abs() - half_x_m;
    let qy = p.y.abs() - half_y_m;
    let sx = sign(p.x);
    let sy = sign(p.y);
    let pocket = match blind_depth_m {
        None => region_sdf(&[
            (qx, Vector3::new(sx, 0.0, 0.0)),
            (qy, Vector3::new(0.0, sy, 0.0)),
        ]),
        Some(d) => region_sdf(&[
            (qx, Vector3::new(sx, 0.0, 0.0)),
            (qy, Vector3::new(0.0, sy, 0.0)),
            (-d - p.z, Vector3::new(0.0, 0.0, -1.0)),
        ]),
    };
    match chamfer {
        None => pocket,
        Some((w, h)) => {
            // The lead-in: a frustum whose four faces run from the pocket's
            // walls at depth h out to w wider at the top, |q| = w (1 + z / h)
            // for z in [-h, 0]; the void is the pocket and the frustum.
            let k = w / h;
            let norm = (1.0 + k * k).sqrt();
            let lead_in = lead_in_sdf(
                (
                    (qx - w - k * p.z) / norm,
                    Vector3::new(sx / norm, 0.0, -k / norm),
                ),
                (
                    (qy - w - k * p.z) / norm,
                    Vector3::new(0.0, sy / norm, -k / norm),
                ),
                -h - p.z,
            );
            if lead_in.distance_m < pocket.distance_m {
                lead_in
            } else {
                pocket
            }
        }
    }
}

/// The round plate's SDF in the four regions where the nearest surface is known without
/// looking at every segment of the profile (the conditions are those under which every other
/// segment is provably farther): above or just under the top face, and on either side of the
/// bore wall. `None` elsewhere. `mouth` is the radius of the top of the chamfer.
#[allow(clippy::too_many_arguments)]
fn round_fast_path(
    p: &Vector3<f64>,
    rho: f64,
    bore: f64,
    mouth: f64,
    chamfer_depth: f64,
    bottom: f64,
    blind: bool,
    thickness: f64,
    outer: f64,
) -> Option<SdfSample> {
    let z = p.z;
    let up = Vector3::z();
    if rho >= mouth && rho <= outer {
        // Over the top face: closest point straight below.
        if z >= 0.0 {
            return Some(SdfSample {
                distance_m: z,
                normal: up,
            });
        }
        let depth = -z;
        if depth <= rho - mouth && depth <= outer - rho && depth <= 0.5 * thickness {
            return Some(SdfSample {
                distance_m: z,
                normal: up,
            });
        }
        return None;
    }
    if rho > 1e-12 && z <= -chamfer_depth {
        let radial_in = Vector3::new(-p.x / rho, -p.y / rho, 0.0);
        let gap = (rho - bore).abs();
        let below_vertex = -chamfer_depth - z >= gap;
        let above_floor = if blind {
            z >= -bottom + gap
        } else {
            z >= -thickness + gap
        };
        let clear_of_rim = rho < bore || outer - rho >= gap;
        if below_vertex && above_floor && clear_of_rim {
            // In the bore (distance to the wall) or inside its wall (penetration).
            let d = if rho < bore { gap } else { -gap };
            return Some(SdfSample {
                distance_m: d,
                normal: radial_in,
            });
        }
    }
    None
}

fn sign(x: f64) -> f64 {
    if x < 0.0 { -1.0 } else { 1.0 }
}

/// Exact SDF of an axis-aligned region `{q_i <= 0}` given each `q_i` and its outward direction.
fn region_sdf(terms: &[(f64, Vector3<f64>)]) -> SdfSample {
    let mut outside = Vector3::zeros();
    let mut max_q = f64::NEG_INFINITY;
    let mut max_dir = Vector3::zeros();
    for (q, dir) in terms {
        if *q > 0.0 {
            outside += dir * *q;
        }
        if *q > max_q {
            max_q = *q;
            max_dir = *dir;
        }
    }
    let out_len = outside.norm();
    if out_len > 0.0 {
        SdfSample {
            distance_m: out_len,
            normal: outside / out_len,
        }
    } else {
        SdfSample {
            distance_m: max_q,
            normal: max_dir,
        }
    }
}

/// SDF of the rectangular pocket's lead-in, the frustum `{q_x <= 0, q_y <= 0, q_b <= 0}` of its
/// two slanted faces on the point's side (signed plane distances with their unit outward
/// normals) and its bottom plane `q_b` (normal -z). Exact inside; outside, exact near a face
/// and near the edge where the two faces meet (the pocket's corners: the distance to that
/// line, continuous with the faces' on both sides, which a farthest-plane bound is not, and
/// the solver needs a continuous normal there); a lower bound near the bottom plane.
fn lead_in_sdf((qx, nx): (f64, Vector3<f64>), (qy, ny): (f64, Vector3<f64>), qb: f64) -> SdfSample {
    let c = nx.dot(&ny);
    let s2 = 1.0 - c * c;
    // The offset from the edge is a n_x + b n_y; the edge is nearest when both are positive.
    let (a, b) = ((qx - c * qy) / s2, (qy - c * qx) / s2);
    let (distance_m, normal) = if qx > 0.0 && qy > 0.0 && a > 0.0 && b > 0.0 {
        let v = nx * a + ny * b;
        let d = v.norm();
        (d, v / d)
    } else if qx >= qy {
        (qx, nx)
    } else {
        (qy, ny)
    };
    if qb > distance_m {
        SdfSample {
            distance_m: qb,
            normal: Vector3::new(0.0, 0.0, -1.0),
        }
    } else {
        SdfSample { distance_m, normal }
    }
}

/// Exact SDF of a box centred at the origin with half-extents `h`.
fn box_sdf(p: &Vector3<f64>, h: &Vector3<f64>) -> SdfSample {
    region_sdf(&[
        (p.x.abs() - h.x, Vector3::new(sign(p.x), 0.0, 0.0)),
        (p.y.abs() - h.y, Vector3::new(0.0, sign(p.y), 0.0)),
        (p.z.abs() - h.z, Vector3::new(0.0, 0.0, sign(p.z))),
    ])
}

/// The peg as a signed-distance function in the peg frame (bottom face at z = 0, top at z = L).
#[derive(Debug, Clone, Copy)]
pub struct PegSdf {
    shape: PegShape,
    length_m: f64,
}

impl PegSdf {
    /// The SDF of a validated peg descriptor.
    pub fn new(peg: &PegSpec) -> Self {
        Self {
            shape: peg.shape,
            length_m: peg.length_m,
        }
    }

    /// Signed distance and outward normal at `p` (peg frame).
    pub fn sample(&self, p: &Vector3<f64>) -> SdfSample {
        let half_l = 0.5 * self.length_m;
        let qz = (p.z - half_l).abs() - half_l;
        let nz = Vector3::new(0.0, 0.0, sign(p.z - half_l));
        match self.shape {
            PegShape::Round { radius_m } => {
                let rho = (p.x * p.x + p.y * p.y).sqrt();
                let radial = if rho > 1e-15 {
                    Vector3::new(p.x / rho, p.y / rho, 0.0)
                } else {
                    Vector3::x()
                };
                region_sdf(&[(rho - radius_m, radial), (qz, nz)])
            }
            PegShape::Rectangular { half_x_m, half_y_m } => region_sdf(&[
                (p.x.abs() - half_x_m, Vector3::new(sign(p.x), 0.0, 0.0)),
                (p.y.abs() - half_y_m, Vector3::new(0.0, sign(p.y), 0.0)),
                (qz, nz),
            ]),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tenon_core::geometry::{PegHoleConfig, ShapeKind};

    fn round_plate() -> PlateSdf {
        PlateSdf::new(&PegHoleConfig::default().to_spec().unwrap().hole)
    }

    #[test]
    fn round_plate_faces_and_normals() {
        let plate = round_plate();
        // Just inside the top face, far from the hole.
        let s = plate.sample(&Vector3::new(0.03, 0.0, -1e-6));
        assert!((s.distance_m + 1e-6).abs() < 1e-12);
        assert!((s.normal - Vector3::z()).norm() < 1e-12);
        // Inside the bore wall, 2 um into the material at y.
        let s = plate.sample(&Vector3::new(0.0, 10.052e-3, -5e-3));
        assert!((s.distance_m + 2e-6).abs() < 1e-12, "{}", s.distance_m);
        assert!((s.normal - Vector3::new(0.0, -1.0, 0.0)).norm() < 1e-12);
        // On the hole axis: outside, 10.05 mm from the bore.
        let s = plate.sample(&Vector3::new(0.0, 0.0, -10e-3));
        assert!((s.distance_m - 10.05e-3).abs() < 1e-12);
        // On the chamfer: its normal is 45 deg up and toward the axis.
        let s = plate.sample(&Vector3::new(10.55e-3 + 1e-6, 0.0, -0.5e-3));
        assert!(s.distance_m < 0.0);
        let k = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (s.normal - Vector3::new(-k, 0.0, k)).norm() < 1e-9,
            "{:?}",
            s.normal
        );
    }

    #[test]
    fn blind_hole_has_a_bottom() {
        let hole = PegHoleConfig {
            blind_depth_mm: Some(15.0),
            ..Default::default()
        }
        .to_spec()
        .unwrap()
        .hole;
        let plate = PlateSdf::new(&hole);
        let s = plate.sample(&Vector3::new(0.0, 0.0, -15.001e-3));
        assert!((s.distance_m + 1e-6).abs() < 1e-12);
        assert!((s.normal - Vector3::z()).norm() < 1e-12);
    }

    #[test]
    fn rectangular_plate_walls() {
        let cfg = PegHoleConfig {
            shape: ShapeKind::Rectangular,
            ..Default::default()
        };
        let plate = PlateSdf::new(&cfg.to_spec().unwrap().hole);
        let s = plate.sample(&Vector3::new(10.06e-3, 0.0, -5e-3));
        assert!((s.distance_m + 0.01e-3).abs() < 1e-12);
        assert!((s.normal - Vector3::new(-1.0, 0.0, 0.0)).norm() < 1e-12);
        let s = plate.sample(&Vector3::new(0.0, -6.06e-3, -5e-3));
        assert!((s.normal - Vector3::new(0.0, 1.0, 0.0)).norm() < 1e-12);
        let s = plate.sample(&Vector3::new(0.0, 0.0, -5e-3));
        assert!(s.distance_m > 0.0);
    }

    #[test]
    fn rectangular_lead_in_chamfer_faces() {
        let cfg = PegHoleConfig {
            shape: ShapeKind::Rectangular,
            rect_chamfer_width_mm: 1.0,
            ..Default::default()
        };
        let plate = PlateSdf::new(&cfg.to_spec().unwrap().hole);
        // Half-way down the 45 deg face the mouth is 10.05 + 0.5 mm wide; 10 um into the
        // plate along x is 10 um cos 45 deg from the face.
        let s = plate.sample(&Vector3::new(10.56e-3, 0.0, -0.5e-3));
        let c = std::f64::consts::FRAC_1_SQRT_2;
        assert!(
            (s.distance_m + 0.01e-3 * c).abs() < 1e-12,
            "{}",
            s.distance_m
        );
        assert!((s.normal - Vector3::new(-c, 0.0, c)).norm() < 1e-12);
        let s = plate.sample(&Vector3::new(0.0, -6.56e-3, -0.5e-3));
        assert!((s.normal - Vector3::new(0.0, c, c)).norm() < 1e-12);
        // Over the chamfer, in the void; below it, the straight wall as without one.
        assert!(
            plate
                .sample(&Vector3::new(10.5e-3, 0.0, -0.2e-3))
                .distance_m
                > 0.0
        );
        let s = plate.sample(&Vector3::new(10.06e-3, 0.0, -5e-3));
        assert!((s.distance_m + 0.01e-3).abs() < 1e-12);
    }

    /// Around the edge where two lead-in faces meet (a pocket corner), the plate's distance
    /// and normal change continuously: the solver's Newton steps need that.
    #[test]
    fn the_lead_in_corner_is_continuous() {
        let cfg = PegHoleConfig {
            shape: ShapeKind::Rectangular,
            rect_chamfer_width_mm: 1.0,
            ..Default::default()
        };
        let plate = PlateSdf::new(&cfg.to_spec().unwrap().hole);
        // The edge at depth 0.4 mm (45 deg faces: 0.6 mm out from the pocket's corner).
        let z = -0.4e-3;
        let edge = Vector3::new(10.65e-3, 6.65e-3, z);
        let at = |deg: f64| {
            let t = deg.to_radians();
            plate.sample(&(edge + Vector3::new(t.cos(), t.sin(), 0.0) * 20e-6))
        };
        let mut last = at(0.0);
        for k in 1..=90 {
            let s = at(f64::from(k));
            assert!(s.distance_m < 0.0, "{k}: inside the plate");
            assert!(
                (s.normal - last.normal).norm() < 0.05,
                "{k} deg: {:?} after {:?}",
                s.normal,
                last.normal
            );
            assert!((s.distance_m - last.distance_m).abs() < 1e-6);
            last = s;
        }
        // On the diagonal, the distance is to the edge line itself, which runs along
        // (1, 1, 1) / sqrt(3): 20 um along (1, 1, 0) / sqrt(2) is 20 um / sqrt(3) from it.
        let d = at(45.0).distance_m;
        assert!((d + 20e-6 / 3f64.sqrt()).abs() < 1e-12, "{d}");
    }

    #[test]
    fn peg_sdf_side_bottom_and_corner() {
        let spec = PegHoleConfig::default().to_spec().unwrap();
        let peg = PegSdf::new(&spec.peg);
        let s = peg.sample(&Vector3::new(9.999e-3, 0.0, 0.02));
        assert!((s.distance_m + 1e-6).abs() < 1e-12);
        assert!((s.normal - Vector3::x()).norm() < 1e-12);
        let s = peg.sample(&Vector3::new(0.0, 0.0, 1e-6));
        assert!((s.normal + Vector3::z()).norm() < 1e-12);
        let s = peg.sample(&Vector3::new(10.003e-3, 0.0, -0.004e-3));
        assert!((s.distance_m - 5e-6).abs() < 1e-12);
    }
}

#[cfg(test)]
mod fast_path_tests {
    use super::*;
    use tenon_core::Rng;
    use tenon_core::geometry::PegHoleConfig;

    /// The fast paths must agree with the general polygon distance wherever they answer.
    #[test]
    fn fast_paths_match_the_general_sdf() {
        for blind in [None, Some(15.0)] {
            for chamfer in [0.0, 1.0] {
                let cfg = PegHoleConfig {
                    blind_depth_mm: blind,
                    chamfer_width_mm: chamfer,
                    ..Default::default()
                };
                let hole = cfg.to_spec().unwrap().hole;
                let plate = PlateSdf::new(&hole);
                let PlateKind::Round { segments, .. } = &plate.kind else {
                    unreachable!()
                };
                let general = PlateSdf {
                    kind: PlateKind::Round {
                        segments: segments.clone(),
                        bore_radius_m: 10.05e-3,
                        chamfer_width_m: chamfer * 1e-3,
                        chamfer_depth_m: chamfer * 1e-3,
                        bottom_depth_m: hole.bottom_depth_m(),
                        blind: blind.is_some(),
                        thickness_m: 20e-3,
                        outer_radius_m: 60e-3,
                    },
                };
                let mut rng = Rng::seed_from_u64(11);
                let mut answered = 0;
                for _ in 0..200_000 {
                    let rho = rng.uniform_range(0.0, 0.07);
                    let a = rng.uniform_range(0.0, std::f64::consts::TAU);
                    let p = Vector3::new(
                        rho * a.cos(),
                        rho * a.sin(),
                        rng.uniform_range(-0.025, 0.005),
                    );
                    let Some(fast) = round_fast_path(
                        &p,
                        rho,
                        10.05e-3,
                        10.05e-3 + chamfer * 1e-3,
                        chamfer * 1e-3,
                        hole.bottom_depth_m(),
                        blind.is_some(),
                        20e-3,
                        60e-3,
                    ) else {
                        continue;
                    };
                    answered += 1;
                    let slow = general.kind.sample_general(&p);
                    assert!(
                        (fast.distance_m - slow.distance_m).abs() < 1e-12,
                        "{p:?}: {fast:?} vs {slow:?}"
                    );
                    assert!(
                        (fast.normal - slow.normal).norm() < 1e-9,
                        "{p:?}: {fast:?} vs {slow:?}"
                    );
                }
                assert!(answered > 50_000, "fast paths answered only {answered}");
            }
        }
    }
}
