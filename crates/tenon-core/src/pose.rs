//! Rigid transforms: position in metres, orientation as a unit quaternion.
//!
//! A [`Pose`] named `a_from_b` maps coordinates in frame `b` to frame `a`. Conversions cover the
//! two orientation formats that meet the outside world:
//! - the UR rotation vector (`[x, y, z, rx, ry, rz]`, axis times angle in radians), which RTDE and
//!   URScript use; [`Pose::from_ur`] / [`Pose::to_ur`];
//! - the paper's roll-pitch-yaw angles, `M = Rz(yaw) Ry(pitch) Rx(roll)` (section 2.3.1, where
//!   they are written `a`, `b`, `g`); [`Pose::from_rpy`] / [`Pose::rpy`].

use nalgebra::{Matrix3, Quaternion, Unit, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};
use std::ops::Mul;

/// A rigid transform `a_from_b`: `p_in_a = rotation * p_in_b + translation_m`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    /// Origin of frame `b` expressed in frame `a`, metres.
    pub translation_m: Vector3<f64>,
    /// Orientation of frame `b` in frame `a`.
    pub rotation: UnitQuaternion<f64>,
}

impl Default for Pose {
    fn default() -> Self {
        Self::IDENTITY
    }
}

impl Pose {
    /// The identity transform.
    pub const IDENTITY: Pose = Pose {
        translation_m: Vector3::new(0.0, 0.0, 0.0),
        rotation: UnitQuaternion::new_unchecked(Quaternion::new(1.0, 0.0, 0.0, 0.0)),
    };

    /// A pose from a translation (metres) and a rotation.
    pub fn new(translation_m: Vector3<f64>, rotation: UnitQuaternion<f64>) -> Self {
        Self {
            translation_m,
            rotation,
        }
    }

    /// A pure translation, metres.
    pub fn from_translation(translation_m: Vector3<f64>) -> Self {
        Self::new(translation_m, UnitQuaternion::identity())
    }

    /// A pure rotation.
    pub fn from_rotation(rotation: UnitQuaternion<f64>) -> Self {
        Self::new(Vector3::zeros(), rotation)
    }

    /// The inverse transform `b_from_a`.
    pub fn inverse(&self) -> Pose {
        let inv = self.rotation.inverse();
        Pose::new(-(inv * self.translation_m), inv)
    }

    /// Maps a point given in frame `b` into frame `a`.
    pub fn transform_point(&self, p_in_b: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * p_in_b + self.translation_m
    }

    /// Rotates a free vector (direction, force) from frame `b` into frame `a`.
    pub fn transform_vector(&self, v_in_b: &Vector3<f64>) -> Vector3<f64> {
        self.rotation * v_in_b
    }

    /// The rotation matrix of this pose.
    pub fn rotation_matrix(&self) -> Matrix3<f64> {
        *self.rotation.to_rotation_matrix().matrix()
    }

    /// Builds a pose from a UR pose vector `[x, y, z, rx, ry, rz]`: metres and a rotation vector
    /// (unit axis times angle, radians), as RTDE's `actual_TCP_pose` and URScript's `p[...]`.
    pub fn from_ur(ur: [f64; 6]) -> Self {
        let position = Vector3::new(ur[0], ur[1], ur[2]);
        Self::new(
            position,
            rotation_from_rotvec(&Vector3::new(ur[3], ur[4], ur[5])),
        )
    }

    /// The UR pose vector `[x, y, z, rx, ry, rz]` of this pose; the rotation angle is in `[0, pi]`.
    pub fn to_ur(&self) -> [f64; 6] {
        let r = rotvec_from_rotation(&self.rotation);
        let t = self.translation_m;
        [t.x, t.y, t.z, r.x, r.y, r.z]
    }

    /// Builds a pose from a position and the paper's R-P-Y angles (radians):
    /// `M = Rz(yaw) Ry(pitch) Rx(roll)`.
    pub fn from_rpy(
        translation_m: Vector3<f64>,
        roll_rad: f64,
        pitch_rad: f64,
        yaw_rad: f64,
    ) -> Self {
        Self::new(
            translation_m,
            rotation_from_rpy(roll_rad, pitch_rad, yaw_rad),
        )
    }

    /// The R-P-Y angles `(roll, pitch, yaw)` in radians, with `M = Rz(yaw) Ry(pitch) Rx(roll)`,
    /// pitch in `[-pi/2, pi/2]`. At gimbal lock (|pitch| = pi/2) roll is set to 0 and yaw carries
    /// the whole remaining rotation about z.
    pub fn rpy(&self) -> (f64, f64, f64) {
        rpy_from_rotation(&self.rotation)
    }

    /// Linear interpolation of position and spherical interpolation of orientation, as a UR
    /// `moveL` does between two poses; `s` in `[0, 1]`.
    pub fn interpolate(&self, other: &Pose, s: f64) -> Pose {
        let t = self.translation_m + (other.translation_m - self.translation_m) * s;
        let delta = self.rotation.inverse() * other.rotation;
        let step = rotation_from_rotvec(&(rotvec_from_rotation(&delta) * s));
        Pose::new(t, self.rotation * step)
    }

    /// Distance between the origins (metres) and angle of the relative rotation (radians).
    pub fn distance_to(&self, other: &Pose) -> (f64, f64) {
        let lin = (other.translation_m - self.translation_m).norm();
        let ang = (self.rotation.inverse() * other.rotation).angle();
        (lin, ang)
    }

    /// True when every component is finite.
    pub fn is_finite(&self) -> bool {
        self.translation_m.iter().all(|v| v.is_finite())
            && self.rotation.coords.iter().all(|v| v.is_finite())
    }
}

impl Mul for Pose {
    type Output = Pose;
    /// Composition: `a_from_b * b_from_c = a_from_c`.
    fn mul(self, rhs: Pose) -> Pose {
        Pose::new(
            self.rotation * rhs.translation_m + self.translation_m,
            self.rotation * rhs.rotation,
        )
    }
}

impl Mul<&Pose> for &Pose {
    type Output = Pose;
    fn mul(self, rhs: &Pose) -> Pose {
        *self * *rhs
    }
}

/// The rotation of a rotation vector (unit axis times angle, radians). Exact for every angle;
/// the small-angle branch uses the series of `sin(x/2)/x` so tiny vectors keep full precision.
pub fn rotation_from_rotvec(r: &Vector3<f64>) -> UnitQuaternion<f64> {
    let angle = r.norm();
    let half = 0.5 * angle;
    // sin(half)/angle, with its Taylor series below 1e-4 rad (error < 1e-18).
    let k = if angle < 1e-4 {
        0.5 - angle * angle / 48.0
    } else {
        half.sin() / angle
    };
    UnitQuaternion::new_normalize(Quaternion::new(half.cos(), r.x * k, r.y * k, r.z * k))
}

/// The rotation vector of a rotation, with angle in `[0, pi]`. Near `pi` the axis sign is the
/// one that makes the quaternion's scalar part non-negative, as UR controllers report it.
pub fn rotvec_from_rotation(q: &UnitQuaternion<f64>) -> Vector3<f64> {
    let (mut w, mut v) = (q.w, q.imag());
    if w < 0.0 {
        w = -w;
        v = -v;
    }
    let s = v.norm();
    if s < 1e-12 {
        // angle ~ 2 s / w: the first-order term is exact to 1e-24.
        return v * (2.0 / w);
    }
    let angle = 2.0 * s.atan2(w);
    v * (angle / s)
}

/// `Rz(yaw) Ry(pitch) Rx(roll)`.
pub fn rotation_from_rpy(roll_rad: f64, pitch_rad: f64, yaw_rad: f64) -> UnitQuaternion<f64> {
    let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), yaw_rad);
    let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), pitch_rad);
    let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), roll_rad);
    rz * ry * rx
}

/// Inverse of [`rotation_from_rpy`], see [`Pose::rpy`].
pub fn rpy_from_rotation(q: &UnitQuaternion<f64>) -> (f64, f64, f64) {
    let m = q.to_rotation_matrix();
    let m = m.matrix();
    // M = Rz Ry Rx: m20 = -sin(pitch), m21 = cos(pitch) sin(roll), m22 = cos(pitch) cos(roll),
    // m10 = sin(yaw) cos(pitch), m00 = cos(yaw) cos(pitch).
    let sp = (-m[(2, 0)]).clamp(-1.0, 1.0);
    let cp = m[(2, 1)].hypot(m[(2, 2)]);
    let pitch = sp.atan2(cp);
    if cp > 1e-9 {
        let roll = m[(2, 1)].atan2(m[(2, 2)]);
        let yaw = m[(1, 0)].atan2(m[(0, 0)]);
        (roll, pitch, yaw)
    } else {
        // Gimbal lock: only yaw - roll (pitch = +pi/2) or yaw + roll (pitch = -pi/2) is defined.
        // With roll = 0, M = Rz(yaw) Ry(+-pi/2) has m01 = -sin(yaw), m11 = cos(yaw).
        (0.0, pitch, (-m[(0, 1)]).atan2(m[(1, 1)]))
    }
}

/// A unit axis helper for building rotations about an arbitrary axis.
pub fn rotation_about(axis: &Vector3<f64>, angle_rad: f64) -> UnitQuaternion<f64> {
    match Unit::try_new(*axis, 1e-15) {
        Some(a) => UnitQuaternion::from_axis_angle(&a, angle_rad),
        None => UnitQuaternion::identity(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use proptest::prelude::*;
    use std::f64::consts::PI;

    fn same_rotation(a: &UnitQuaternion<f64>, b: &UnitQuaternion<f64>) -> f64 {
        a.angle_to(b)
    }

    #[test]
    fn rotvec_round_trip_near_zero() {
        for &angle in &[0.0, 1e-14, 1e-10, 1e-7, 1e-5, 1e-3] {
            let axis = Vector3::new(0.3, -0.5, 0.8).normalize();
            let r = axis * angle;
            let q = rotation_from_rotvec(&r);
            let back = rotvec_from_rotation(&q);
            assert!(
                (back - r).norm() <= 1e-15 + 1e-12 * angle,
                "angle {angle}: {back:?} vs {r:?}"
            );
        }
    }

    #[test]
    fn rotvec_round_trip_near_pi() {
        for &eps in &[0.0, 1e-12, 1e-9, 1e-6, 1e-3] {
            let angle = PI - eps;
            let axis = Vector3::new(-0.2, 0.9, 0.4).normalize();
            let q = rotation_from_rotvec(&(axis * angle));
            let back = rotvec_from_rotation(&q);
            assert!(
                (back.norm() - angle).abs() < 1e-9,
                "eps {eps}: norm {}",
                back.norm()
            );
            assert!(same_rotation(&rotation_from_rotvec(&back), &q) < 1e-9);
        }
        // Exactly pi about z: a UR pose of a tool pointing straight down.
        let down = Pose::from_ur([0.1, -0.2, 0.3, PI, 0.0, 0.0]);
        let v = down.transform_vector(&Vector3::z());
        assert!((v - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        let ur = down.to_ur();
        assert!((ur[3].abs() - PI).abs() < 1e-12 && ur[4].abs() < 1e-12 && ur[5].abs() < 1e-12);
    }

    #[test]
    fn rpy_matches_the_papers_matrix_order() {
        let (roll, pitch, yaw) = (0.1_f64, -0.2_f64, 0.3_f64);
        let q = rotation_from_rpy(roll, pitch, yaw);
        let (cg, sg) = (roll.cos(), roll.sin());
        let (cb, sb) = (pitch.cos(), pitch.sin());
        let (ca, sa) = (yaw.cos(), yaw.sin());
        let rz = Matrix3::new(ca, -sa, 0.0, sa, ca, 0.0, 0.0, 0.0, 1.0);
        let ry = Matrix3::new(cb, 0.0, sb, 0.0, 1.0, 0.0, -sb, 0.0, cb);
        let rx = Matrix3::new(1.0, 0.0, 0.0, 0.0, cg, -sg, 0.0, sg, cg);
        let m = rz * ry * rx;
        let diff = m - q.to_rotation_matrix().matrix();
        assert!(diff.norm() < 1e-14);
        let (r2, p2, y2) = rpy_from_rotation(&q);
        assert!(
            (r2 - roll).abs() < 1e-14 && (p2 - pitch).abs() < 1e-14 && (y2 - yaw).abs() < 1e-14
        );
    }

    #[test]
    fn rpy_gimbal_lock_keeps_the_rotation() {
        for &pitch in &[PI / 2.0, -PI / 2.0] {
            let q = rotation_from_rpy(0.4, pitch, -0.7);
            let (r, p, y) = rpy_from_rotation(&q);
            assert!(
                same_rotation(&rotation_from_rpy(r, p, y), &q) < 1e-7,
                "pitch {pitch}"
            );
        }
    }

    #[test]
    fn compose_and_inverse() {
        let a = Pose::from_ur([0.1, 0.2, 0.3, 0.1, -0.4, 2.0]);
        let b = Pose::from_ur([-0.3, 0.0, 0.05, 1.0, 0.2, 0.0]);
        let p = Vector3::new(0.01, -0.02, 0.5);
        let ab = a * b;
        assert!(
            (ab.transform_point(&p) - a.transform_point(&b.transform_point(&p))).norm() < 1e-15
        );
        let id = a * a.inverse();
        assert!(id.translation_m.norm() < 1e-15 && id.rotation.angle() < 1e-15);
    }

    #[test]
    fn interpolation_ends_and_midpoint() {
        let a = Pose::from_ur([0.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let b = Pose::from_ur([0.2, 0.0, 0.0, 0.0, 0.0, 1.0]);
        let mid = a.interpolate(&b, 0.5);
        assert!((mid.translation_m.x - 0.1).abs() < 1e-15);
        assert!((mid.rotation.angle() - 0.5).abs() < 1e-15);
        assert!(a.interpolate(&b, 1.0).distance_to(&b).1 < 1e-15);
    }

    proptest! {
        #[test]
        fn ur_round_trip(x in -1.0..1.0f64, y in -1.0..1.0f64, z in -1.0..1.0f64,
                         ax in -1.0..1.0f64, ay in -1.0..1.0f64, az in -1.0..1.0f64,
                         angle in 0.0..PI) {
            let axis = Vector3::new(ax, ay, az);
            prop_assume!(axis.norm() > 1e-3);
            let r = axis.normalize() * angle;
            let pose = Pose::from_ur([x, y, z, r.x, r.y, r.z]);
            let back = Pose::from_ur(pose.to_ur());
            prop_assert!(back.rotation.angle_to(&pose.rotation) < 1e-12);
            prop_assert!((back.translation_m - pose.translation_m).norm() < 1e-15);
        }

        #[test]
        fn rpy_round_trip(roll in -3.1..3.1f64, pitch in -1.5..1.5f64, yaw in -3.1..3.1f64) {
            let q = rotation_from_rpy(roll, pitch, yaw);
            let (r, p, y) = rpy_from_rotation(&q);
            prop_assert!((r - roll).abs() < 1e-12);
            prop_assert!((p - pitch).abs() < 1e-12);
            prop_assert!((y - yaw).abs() < 1e-12);
        }
    }
}
