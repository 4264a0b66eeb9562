//! From one of the 33 actions to the next target TCP pose (section 2.3.1 of the paper).
//!
//! Actions are given in the **action frame**: origin at the peg's bottom centre (CBP) in the
//! nominal grasp, `[0, 0, z_peg]` in the TCP frame; its axes are those of the peg frame of
//! `tenon-sim` (x along the TCP's x, y along the TCP's -y, z up the peg, i.e. along the TCP's
//! -z, so the only translation along z, "-z", pushes the peg down into the hole).
//!
//! - Translations move CBP, and the TCP with it, along the action frame's axes.
//! - Rotations follow the paper: the TCP's R-P-Y angle about the chosen axis changes by the step
//!   (`M = Rz(a) Ry(b) Rx(g)`; +Rx changes g, +Ry changes b, +Rz changes a) and the TCP
//!   position is corrected so that CBP stays where it was:
//!   `P_new = M_old [0 0 z_peg]^T + P_old - M_new [0 0 z_peg]^T`.

use nalgebra::Vector3;
use tenon_core::pose::{Pose, rotation_from_rpy};
use tenon_core::{Action, ActionKind, Axis};

/// Where CBP sits on the TCP's z axis: the paper's `z_peg`, metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ActionGeometry {
    /// CBP is at `[0, 0, z_peg_m]` in the TCP frame.
    pub z_peg_m: f64,
}

/// The target TCP pose (base frame) of `action` taken from `base_from_tcp`.
pub fn target_pose(base_from_tcp: &Pose, action: Action, geometry: &ActionGeometry) -> Pose {
    let cbp_in_tcp = Vector3::new(0.0, 0.0, geometry.z_peg_m);
    match action.kind() {
        ActionKind::Translate { axis, distance_m } => {
            // Action-frame axes in the TCP frame: x -> x, y -> -y, z -> -z.
            let d_in_tcp = match axis {
                Axis::X => Vector3::new(distance_m, 0.0, 0.0),
                Axis::Y => Vector3::new(0.0, -distance_m, 0.0),
                Axis::Z => Vector3::new(0.0, 0.0, -distance_m),
            };
            let mut next = *base_from_tcp;
            next.translation_m += base_from_tcp.transform_vector(&d_in_tcp);
            next
        }
        ActionKind::Rotate { axis, angle_rad } => {
            let (mut g, mut b, mut a) = base_from_tcp.rpy();
            match axis {
                Axis::X => g += angle_rad,
                Axis::Y => b += angle_rad,
                Axis::Z => a += angle_rad,
            }
            let m_new = rotation_from_rpy(g, b, a);
            // P_new = M_old [0 0 z_peg]^T + P_old - M_new [0 0 z_peg]^T.
            let p_new = base_from_tcp.rotation * cbp_in_tcp + base_from_tcp.translation_m
                - m_new * cbp_in_tcp;
            Pose::new(p_new, m_new)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Matrix3;
    use std::f64::consts::PI;

    fn geometry() -> ActionGeometry {
        ActionGeometry { z_peg_m: 0.04 }
    }

    fn tool_down() -> Pose {
        Pose::from_rpy(Vector3::new(0.4, -0.1, 0.3), PI - 0.02, 0.015, 0.3)
    }

    fn cbp(p: &Pose) -> Vector3<f64> {
        p.transform_point(&Vector3::new(0.0, 0.0, 0.04))
    }

    /// The paper's matrices, written out as in section 2.3.1.
    fn paper_m(g: f64, b: f64, a: f64) -> Matrix3<f64> {
        let (cg, sg, cb, sb, ca, sa) = (g.cos(), g.sin(), b.cos(), b.sin(), a.cos(), a.sin());
        let rz = Matrix3::new(ca, -sa, 0.0, sa, ca, 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(cb, 0.0, sb, 0.0, 1.0, 0.0, -sb, 0.0, cb);
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cg, -sg, 0.0, sg, cg);
        rz * ry * rx
    }

    #[test]
    fn rotations_keep_the_peg_tip_fixed_and_follow_the_papers_formula() {
        let start = tool_down();
        let (g, b, a) = start.rpy();
        for action in Action::all() {
            let ActionKind::Rotate { axis, angle_rad } = action.kind() else {
                continue;
            };
            let next = target_pose(&start, action, &geometry());
            assert!(
                (cbp(&next) - cbp(&start)).norm() < 1e-15,
                "{}",
                action.label()
            );
            let (g2, b2, a2) = match axis {
                Axis::X => (g + angle_rad, b, a),
                Axis::Y => (g, b + angle_rad, a),
                Axis::Z => (g, b, a + angle_rad),
            };
            let m_old = paper_m(g, b, a);
            let m_new = paper_m(g2, b2, a2);
            let z = Vector3::new(0.0, 0.0, 0.04);
            let p_new = m_old * z + start.translation_m - m_new * z;
            assert!((next.translation_m - p_new).norm() < 1e-15);
            assert!((next.rotation_matrix() - m_new).norm() < 1e-14);
            let turned = start.rotation.angle_to(&next.rotation);
            assert!(
                (turned - angle_rad.abs()).abs() < 1e-3 * angle_rad.abs(),
                "{}",
                action.label()
            );
        }
    }

    #[test]
    fn minus_z_pushes_the_peg_down_and_translations_keep_orientation() {
        let start = tool_down();
        let down = target_pose(&start, Action::new(14).unwrap(), &geometry());
        let moved = down.translation_m - start.translation_m;
        assert!((moved.norm() - 1e-3).abs() < 1e-15);
        assert!(moved.z < -0.99e-3, "-z must go down, moved {moved:?}");
        assert_eq!(down.rotation, start.rotation);
        for action in Action::all() {
            if let ActionKind::Translate { distance_m, .. } = action.kind() {
                let next = target_pose(&start, action, &geometry());
                let d = (next.translation_m - start.translation_m).norm();
                assert!((d - distance_m.abs()).abs() < 1e-15, "{}", action.label());
            }
        }
    }
}
