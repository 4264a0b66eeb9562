//! Force and moment acting on a body, about a named reference point, in a named frame.

use crate::pose::Pose;
use nalgebra::{Vector3, Vector6};
use serde::{Deserialize, Serialize};
use std::ops::{Add, AddAssign, Neg, Sub};

/// A wrench: force (N) and moment (N m) about the origin of the frame it is expressed in.
///
/// Variables say the frame: `wrench_in_sensor` is expressed in, and taken about the origin of,
/// the sensor frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct Wrench {
    /// Force, newtons.
    pub force_n: Vector3<f64>,
    /// Moment about the frame origin, newton metres.
    pub torque_nm: Vector3<f64>,
}

impl Wrench {
    /// The zero wrench.
    pub const ZERO: Wrench = Wrench {
        force_n: Vector3::new(0.0, 0.0, 0.0),
        torque_nm: Vector3::new(0.0, 0.0, 0.0),
    };

    /// A wrench from force (N) and moment (N m).
    pub fn new(force_n: Vector3<f64>, torque_nm: Vector3<f64>) -> Self {
        Self { force_n, torque_nm }
    }

    /// A pure force applied at `point_m` (same frame), as a wrench about the frame origin.
    pub fn from_force_at(force_n: Vector3<f64>, point_m: Vector3<f64>) -> Self {
        Self::new(force_n, point_m.cross(&force_n))
    }

    /// Re-expresses a wrench given in frame `b` (about b's origin) in frame `a`, about a's
    /// origin: `wrench_in_a = wrench_in_b.transformed(&a_from_b)`.
    pub fn transformed(&self, a_from_b: &Pose) -> Wrench {
        let f = a_from_b.transform_vector(&self.force_n);
        let m = a_from_b.transform_vector(&self.torque_nm) + a_from_b.translation_m.cross(&f);
        Wrench::new(f, m)
    }

    /// The same wrench taken about another point `p_m` (same frame): `M_p = M_o - p x F`.
    pub fn about(&self, p_m: &Vector3<f64>) -> Wrench {
        Wrench::new(self.force_n, self.torque_nm - p_m.cross(&self.force_n))
    }

    /// `[Fx, Fy, Fz, Mx, My, Mz]`.
    pub fn to_array(&self) -> [f64; 6] {
        let (f, m) = (self.force_n, self.torque_nm);
        [f.x, f.y, f.z, m.x, m.y, m.z]
    }

    /// From `[Fx, Fy, Fz, Mx, My, Mz]`.
    pub fn from_array(a: [f64; 6]) -> Self {
        Self::new(
            Vector3::new(a[0], a[1], a[2]),
            Vector3::new(a[3], a[4], a[5]),
        )
    }

    /// As a 6-vector `[F; M]`.
    pub fn to_vector6(&self) -> Vector6<f64> {
        Vector6::from_row_slice(&self.to_array())
    }

    /// True when all six components are finite.
    pub fn is_finite(&self) -> bool {
        self.to_array().iter().all(|v| v.is_finite())
    }
}

impl Add for Wrench {
    type Output = Wrench;
    fn add(self, o: Wrench) -> Wrench {
        Wrench::new(self.force_n + o.force_n, self.torque_nm + o.torque_nm)
    }
}

impl AddAssign for Wrench {
    fn add_assign(&mut self, o: Wrench) {
        self.force_n += o.force_n;
        self.torque_nm += o.torque_nm;
    }
}

impl Sub for Wrench {
    type Output = Wrench;
    fn sub(self, o: Wrench) -> Wrench {
        Wrench::new(self.force_n - o.force_n, self.torque_nm - o.torque_nm)
    }
}

impl Neg for Wrench {
    type Output = Wrench;
    fn neg(self) -> Wrench {
        Wrench::new(-self.force_n, -self.torque_nm)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::UnitQuaternion;

    #[test]
    fn transform_matches_force_at_point() {
        // A force applied at a point in frame b must give the same wrench in a whether we move the
        // point first or transform the wrench.
        let a_from_b = Pose::new(
            Vector3::new(0.1, -0.2, 0.05),
            UnitQuaternion::from_euler_angles(0.3, -0.1, 1.2),
        );
        let f_b = Vector3::new(1.0, 2.0, -3.0);
        let p_b = Vector3::new(0.02, 0.0, -0.04);
        let direct = Wrench::from_force_at(
            a_from_b.transform_vector(&f_b),
            a_from_b.transform_point(&p_b),
        );
        let via = Wrench::from_force_at(f_b, p_b).transformed(&a_from_b);
        assert!((direct.to_vector6() - via.to_vector6()).norm() < 1e-14);
    }

    #[test]
    fn about_shifts_the_moment() {
        let w = Wrench::from_force_at(Vector3::new(0.0, 0.0, -10.0), Vector3::new(0.01, 0.0, 0.0));
        let at_point = w.about(&Vector3::new(0.01, 0.0, 0.0));
        assert!(at_point.torque_nm.norm() < 1e-15);
        assert!((w.torque_nm.y - 0.1).abs() < 1e-15);
    }
}
