//! Culling: which sample points a sub-step must look at. Every point keeps its signed distance
//! at the committed state (exact for the last solve's points, a lower bound for the others);
//! a whole feature far from contact carries a slack (how far the peg moved since its points
//! were measured) instead of per-point updates, and only points whose bound falls within the
//! cull margin are queried against the other body's SDF.

use nalgebra::Vector3;

use super::ContactSim;
use super::law::Placement;

impl ContactSim {
    /// Upper bound of how far any point of the peg moves between two placements, metres.
    pub(super) fn motion_bound(&self, a: &Placement, b: &Placement) -> f64 {
        // ||R_b - R_a||_F = 2 sqrt(2) sin(angle / 2), precise for small angles.
        let half_sin = ((b.r_peg - a.r_peg).norm() / (2.0 * std::f64::consts::SQRT_2)).min(1.0);
        let angle = 2.0 * half_sin.asin();
        (b.t_peg - a.t_peg).norm() + angle * self.peg_radius_about_origin_m
    }

    /// Signed distance of point `i` to the other body.
    pub(super) fn point_distance(&self, pl: &Placement, i: usize) -> f64 {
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
    pub(super) fn anchor_at(&self, pl: &Placement, i: usize) -> Vector3<f64> {
        let sp = &self.points[i];
        if sp.feature.on_peg() {
            pl.r_peg * sp.local_m + pl.t_peg
        } else {
            pl.r_peg.transpose() * (sp.local_m - pl.t_peg)
        }
    }

    pub(super) fn refresh_distances(&mut self) {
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
    pub(super) fn activate_feature(&mut self, f: usize) {
        let slack = self.feature_slack[f];
        if slack != 0.0 {
            for i in self.feature_ranges[f].clone() {
                self.dist[i] -= slack;
            }
            self.feature_min[f] -= slack;
            self.feature_slack[f] = 0.0;
        }
        self.ws.feature_active[f] = true;
    }
}
