//! Sample points on the sharp features of the peg and the hole.
//!
//! Contact between two bodies with sharp edges happens at an edge of one against a face of the
//! other. So the peg's edges (its tip rim; a rectangular peg's vertical edges) are tested against
//! the plate's SDF, and the hole's edges (mouth, chamfer-to-bore, exit) against the peg's SDF. Each
//! point carries the stiffness of the edge length it stands for, so results do not depend on the
//! sampling density. Circles get a multiple of 8 points at equal angles from +x, so the sample
//! set is symmetric under the mirror and quarter-turn symmetries that the tests check.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use std::f64::consts::PI;
use tenon_core::geometry::{HoleDepth, HoleShape, PegShape};

use crate::config::SimParams;

/// Which feature a sample point belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
pub enum Feature {
    /// The rim of the peg's bottom face.
    PegTipRim,
    /// The vertical edges of a rectangular peg.
    PegVerticalEdges,
    /// The hole's edge on the top surface (top of the chamfer, if any).
    HoleMouthEdge,
    /// The edge between a hole's chamfer and its bore (or a pocket's walls).
    HoleBoreEdge,
    /// The edge where a through hole leaves the plate's underside.
    HoleExitEdge,
}

impl Feature {
    /// All features, in report order.
    pub const ALL: [Feature; 5] = [
        Feature::PegTipRim,
        Feature::PegVerticalEdges,
        Feature::HoleMouthEdge,
        Feature::HoleBoreEdge,
        Feature::HoleExitEdge,
    ];

    /// Stable snake-case name, used in traces.
    pub fn name(self) -> &'static str {
        match self {
            Feature::PegTipRim => "peg_tip_rim",
            Feature::PegVerticalEdges => "peg_vertical_edges",
            Feature::HoleMouthEdge => "hole_mouth_edge",
            Feature::HoleBoreEdge => "hole_bore_edge",
            Feature::HoleExitEdge => "hole_exit_edge",
        }
    }

    /// True for features on the peg (their points move with it).
    pub fn on_peg(self) -> bool {
        matches!(self, Feature::PegTipRim | Feature::PegVerticalEdges)
    }
}

/// One sample point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct SamplePoint {
    /// The feature it belongs to.
    pub feature: Feature,
    /// Position in its body's frame (peg frame for peg features, hole frame for hole features).
    pub local_m: Vector3<f64>,
    /// Normal penalty stiffness of this point, N/m.
    pub stiffness_n_per_m: f64,
}

fn circle(
    out: &mut Vec<SamplePoint>,
    feature: Feature,
    radius: f64,
    z: f64,
    spacing: f64,
    k_line: f64,
) {
    let n = ((2.0 * PI * radius / spacing).ceil() as usize)
        .div_ceil(8)
        .max(1)
        * 8;
    let arc = 2.0 * PI * radius / n as f64;
    for i in 0..n {
        let a = 2.0 * PI * i as f64 / n as f64;
        out.push(SamplePoint {
            feature,
            local_m: Vector3::new(radius * a.cos(), radius * a.sin(), z),
            stiffness_n_per_m: k_line * arc,
        });
    }
}

fn rectangle(
    out: &mut Vec<SamplePoint>,
    feature: Feature,
    a: f64,
    b: f64,
    z: f64,
    spacing: f64,
    k_line: f64,
) {
    let nx = ((2.0 * a / spacing).ceil() as usize).max(1);
    let ny = ((2.0 * b / spacing).ceil() as usize).max(1);
    let (hx, hy) = (2.0 * a / nx as f64, 2.0 * b / ny as f64);
    let corner_k = k_line * 0.5 * (hx + hy);
    let mut push = |x: f64, y: f64, k: f64| {
        out.push(SamplePoint {
            feature,
            local_m: Vector3::new(x, y, z),
            stiffness_n_per_m: k,
        })
    };
    for i in 0..nx {
        let k = if i == 0 { corner_k } else { k_line * hx };
        push(-a + i as f64 * hx, -b, k);
        push(a - i as f64 * hx, b, k);
    }
    for j in 0..ny {
        let k = if j == 0 { corner_k } else { k_line * hy };
        push(a, -b + j as f64 * hy, k);
        push(-a, b - j as f64 * hy, k);
    }
}

/// The sample points of a validated configuration: the peg's, then the hole's.
pub(crate) fn sample_points(params: &SimParams) -> Vec<SamplePoint> {
    let mut pts = Vec::new();
    peg_points(params, &mut pts);
    hole_points(params, &mut pts);
    pts
}

/// The peg's tip rim and, for a rectangular peg, its four vertical edges.
fn peg_points(params: &SimParams, pts: &mut Vec<SamplePoint>) {
    let k = params.normal_stiffness_n_per_m2;
    let h = params.point_spacing_m;
    let peg = &params.geometry.peg;
    match peg.shape {
        PegShape::Round { radius_m } => circle(pts, Feature::PegTipRim, radius_m, 0.0, h, k),
        PegShape::Rectangular { half_x_m, half_y_m } => {
            rectangle(pts, Feature::PegTipRim, half_x_m, half_y_m, 0.0, h, k);
            let nz = ((peg.length_m / params.vertical_edge_spacing_m).ceil() as usize).max(1);
            let hz = peg.length_m / nz as f64;
            for j in 1..=nz {
                for (sx, sy) in [(1.0, 1.0), (-1.0, 1.0), (-1.0, -1.0), (1.0, -1.0)] {
                    pts.push(SamplePoint {
                        feature: Feature::PegVerticalEdges,
                        local_m: Vector3::new(sx * half_x_m, sy * half_y_m, j as f64 * hz),
                        stiffness_n_per_m: k * hz,
                    });
                }
            }
        }
    }
}

/// The hole's mouth edge, the bore edge under a chamfer, and the exit edge of a through hole.
fn hole_points(params: &SimParams, pts: &mut Vec<SamplePoint>) {
    let k = params.normal_stiffness_n_per_m2;
    let h = params.point_spacing_m;
    let hole = &params.geometry.hole;
    let through = matches!(hole.depth, HoleDepth::Through);
    let t = hole.plate_thickness_m;
    match hole.shape {
        HoleShape::Round { radius_m, chamfer } => {
            match chamfer {
                Some(c) => {
                    circle(pts, Feature::HoleMouthEdge, radius_m + c.width_m, 0.0, h, k);
                    circle(pts, Feature::HoleBoreEdge, radius_m, -c.depth_m(), h, k);
                }
                None => circle(pts, Feature::HoleMouthEdge, radius_m, 0.0, h, k),
            }
            if through {
                circle(pts, Feature::HoleExitEdge, radius_m, -t, h, k);
            }
        }
        HoleShape::Rectangular {
            half_x_m,
            half_y_m,
            chamfer,
        } => {
            match chamfer {
                Some(c) => {
                    let w = c.width_m;
                    rectangle(
                        pts,
                        Feature::HoleMouthEdge,
                        half_x_m + w,
                        half_y_m + w,
                        0.0,
                        h,
                        k,
                    );
                    rectangle(
                        pts,
                        Feature::HoleBoreEdge,
                        half_x_m,
                        half_y_m,
                        -c.depth_m(),
                        h,
                        k,
                    );
                }
                None => rectangle(pts, Feature::HoleMouthEdge, half_x_m, half_y_m, 0.0, h, k),
            }
            if through {
                rectangle(pts, Feature::HoleExitEdge, half_x_m, half_y_m, -t, h, k);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;

    #[test]
    fn stiffness_per_length_is_independent_of_spacing() {
        let mut cfg = SimConfig::default();
        let total = |cfg: &SimConfig| -> f64 {
            sample_points(&cfg.to_params().unwrap())
                .iter()
                .filter(|p| p.feature == Feature::PegTipRim)
                .map(|p| p.stiffness_n_per_m)
                .sum()
        };
        let a = total(&cfg);
        cfg.contact.point_spacing_mm = 0.2;
        let b = total(&cfg);
        assert!((a - b).abs() < 1e-6 * a);
        // 2e10 N/m^2 times the rim's 62.8 mm.
        assert!((a - 2e10 * 2.0 * PI * 0.01).abs() < 1e-3 * a);
    }

    #[test]
    fn circles_are_symmetric() {
        let pts = sample_points(&SimConfig::default().to_params().unwrap());
        let rim: Vec<_> = pts
            .iter()
            .filter(|p| p.feature == Feature::PegTipRim)
            .collect();
        assert_eq!(rim.len() % 8, 0);
        for p in &rim {
            let mirrored = Vector3::new(p.local_m.x, -p.local_m.y, p.local_m.z);
            assert!(rim.iter().any(|q| (q.local_m - mirrored).norm() < 1e-15));
        }
    }
}
