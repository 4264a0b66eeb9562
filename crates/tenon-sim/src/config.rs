//! Simulator configuration: the TOML form (millimetres, degrees) and the validated SI form.
//!
//! Defaults follow `docs/research/simulator.md`: a 20 mm peg in a 20.10 mm hole held with a lateral
//! stiffness of 20 N/mm and a tilt stiffness of 50 N m/rad about the top of the peg, 40 mm above
//! its tip, with Coulomb friction 0.3 (dry steel on steel is 0.15-0.6).

use crate::error::SimError;
use nalgebra::{Matrix6, Vector3};
use serde::{Deserialize, Serialize};
use tenon_core::check::{Limit, check_all, check_each};
use tenon_core::geometry::{PegHole, PegHoleConfig};
use tenon_core::pose::{Pose, rotation_from_rpy};

/// Everything the contact simulator needs, as written in a TOML file.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct SimConfig {
    /// Peg and hole.
    pub geometry: PegHoleConfig,
    /// Compliance of the arm, gripper and grasp between the commanded TCP and the peg.
    pub compliance: ComplianceConfig,
    /// Contact law.
    pub contact: ContactConfig,
    /// Where the peg sits in the gripper.
    pub grasp: GraspConfig,
    /// Sub-stepping and Newton solver.
    pub solver: SolverConfig,
    /// TCP speeds, which set the simulated time of a motion.
    pub motion: MotionConfig,
    /// Pose of the hole frame in the robot base frame.
    pub hole_pose: PoseConfig,
}

/// A pose written as position (mm) and the paper's R-P-Y angles (deg).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PoseConfig {
    /// Position `[x, y, z]`, mm. Default `[0, 0, 0]`.
    pub position_mm: [f64; 3],
    /// `[roll, pitch, yaw]` with `M = Rz(yaw) Ry(pitch) Rx(roll)`, degrees. Default `[0, 0, 0]`.
    pub rpy_deg: [f64; 3],
}

impl PoseConfig {
    /// The SI pose.
    pub fn to_pose(&self) -> Result<Pose, SimError> {
        check_each("pose.position_mm", &self.position_mm, POSITION_LIMIT)?;
        check_each("pose.rpy_deg", &self.rpy_deg, ANGLE_LIMIT)?;
        let p = Vector3::from(self.position_mm) * 1e-3;
        let [r, pi, y] = self.rpy_deg;
        Ok(Pose::new(
            p,
            rotation_from_rpy(r.to_radians(), pi.to_radians(), y.to_radians()),
        ))
    }
}

/// Compliance between the commanded TCP and the peg: a 6x6 stiffness about a compliance centre
/// on the peg axis, in the peg frame.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ComplianceConfig {
    /// Lateral stiffness along the peg's x and y at the centre, N/mm (1-100 typical). Default 20.
    pub lateral_n_per_mm: f64,
    /// Axial stiffness along the peg axis, N/mm. Default 20.
    pub axial_n_per_mm: f64,
    /// Tilt stiffness about the peg's x and y at the centre, N m/rad (10-5000). Default 50.
    pub tilt_nm_per_rad: f64,
    /// Twist stiffness about the peg axis, N m/rad. Default 50.
    pub twist_nm_per_rad: f64,
    /// Height of the compliance centre above the peg's tip (CBP), mm. Default 40 (peg top).
    pub centre_above_tip_mm: f64,
    /// Optional full 6x6 stiffness in SI (rows/columns `[x, y, z, rx, ry, rz]`: N/m, N/rad,
    /// N m/m, N m/rad), replacing the four diagonal values; must be symmetric positive definite.
    pub matrix_si: Option<[[f64; 6]; 6]>,
}

impl Default for ComplianceConfig {
    fn default() -> Self {
        Self {
            lateral_n_per_mm: 20.0,
            axial_n_per_mm: 20.0,
            tilt_nm_per_rad: 50.0,
            twist_nm_per_rad: 50.0,
            centre_above_tip_mm: 40.0,
            matrix_si: None,
        }
    }
}

/// The penalty-and-friction contact law.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ContactConfig {
    /// Coulomb friction coefficient (0-1.5). Default 0.3.
    pub friction: f64,
    /// Normal penalty stiffness per unit length of feature edge, N/mm per mm of edge
    /// (1e3-1e6). Default 2e4, i.e. 1e7 N/m for a sample every 0.5 mm: about 1 um penetration
    /// at 35 N, far below the 50 um clearance.
    pub normal_stiffness_n_per_mm2: f64,
    /// Tangential (stick) stiffness as a multiple of the normal stiffness. Default 1.
    pub tangential_ratio: f64,
    /// Penetration over which the penalty force ramps in quadratically, micrometres; keeps the
    /// Newton solve smooth when points enter contact. Default 0.1.
    pub onset_um: f64,
    /// Spacing of the sample points along circular and horizontal feature edges, mm. Default 0.5.
    pub point_spacing_mm: f64,
    /// Spacing of the sample points along a rectangular peg's vertical edges, mm. Default 1.0.
    pub vertical_edge_spacing_mm: f64,
}

impl Default for ContactConfig {
    fn default() -> Self {
        Self {
            friction: 0.3,
            normal_stiffness_n_per_mm2: 2e4,
            tangential_ratio: 1.0,
            onset_um: 0.1,
            point_spacing_mm: 0.5,
            vertical_edge_spacing_mm: 1.0,
        }
    }
}

/// Where the peg sits in the gripper, relative to the TCP. The TCP's z axis points out of the
/// tool (down onto the work), as on a UR; the peg frame's z axis points from its tip to its top.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct GraspConfig {
    /// Distance from the TCP to the peg's bottom centre (the paper's `z_peg`) along the TCP z
    /// axis, mm. Default 40: the TCP is at the top of the 40 mm peg.
    pub tcp_to_tip_mm: f64,
    /// Extra offset of the peg's bottom centre in the TCP frame, mm (grasp error). Default 0.
    pub offset_mm: [f64; 3],
    /// Extra R-P-Y tilt of the peg in the TCP frame, degrees (grasp error). Default 0.
    pub tilt_rpy_deg: [f64; 3],
}

impl Default for GraspConfig {
    fn default() -> Self {
        Self {
            tcp_to_tip_mm: 40.0,
            offset_mm: [0.0; 3],
            tilt_rpy_deg: [0.0; 3],
        }
    }
}

/// Sub-stepping and Newton settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SolverConfig {
    /// Largest TCP translation per sub-step in contact, mm. Default 0.05.
    pub max_substep_mm: f64,
    /// Largest TCP rotation per sub-step in contact, degrees. Default 0.01.
    pub max_substep_deg: f64,
    /// Newton iteration cap per sub-step. Default 60.
    pub max_iterations: u32,
    /// Force residual below which a sub-step counts as converged, N. Default 1e-3.
    pub residual_force_n: f64,
    /// Moment residual below which a sub-step counts as converged, N m. Default 1e-6.
    pub residual_torque_nm: f64,
    /// Sample points closer than this to contact take part in a sub-step's Newton solve, mm.
    /// Default 0.06: a little over one 50 um sub-step. Points farther away that the solved
    /// motion brings into contact are found afterwards and the solve repeated with them, so the
    /// margin trades speed, not correctness.
    pub cull_margin_mm: f64,
}

impl Default for SolverConfig {
    fn default() -> Self {
        Self {
            max_substep_mm: 0.05,
            max_substep_deg: 0.01,
            max_iterations: 60,
            residual_force_n: 1e-3,
            residual_torque_nm: 1e-6,
            cull_margin_mm: 0.06,
        }
    }
}

/// TCP speeds during a motion; they only set the simulated clock (the model is quasi-static).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionConfig {
    /// Linear TCP speed, mm/s. Default 10.
    pub linear_speed_mm_s: f64,
    /// Angular TCP speed, deg/s. Default 5.
    pub angular_speed_deg_s: f64,
}

impl Default for MotionConfig {
    fn default() -> Self {
        Self {
            linear_speed_mm_s: 10.0,
            angular_speed_deg_s: 5.0,
        }
    }
}

/// The validated SI parameters of a [`crate::ContactSim`].
#[derive(Debug, Clone, PartialEq)]
pub struct SimParams {
    /// Peg and hole.
    pub geometry: PegHole,
    /// 6x6 stiffness about the compliance centre, peg frame, SI.
    pub stiffness: Matrix6<f64>,
    /// Compliance centre in the peg frame, metres.
    pub compliance_centre_in_peg_m: Vector3<f64>,
    /// Friction coefficient.
    pub friction: f64,
    /// Normal stiffness per unit edge length, N/m^2.
    pub normal_stiffness_n_per_m2: f64,
    /// Tangential / normal stiffness ratio.
    pub tangential_ratio: f64,
    /// Penalty onset, metres.
    pub onset_m: f64,
    /// Sample spacing along edges, metres.
    pub point_spacing_m: f64,
    /// Sample spacing along vertical edges, metres.
    pub vertical_edge_spacing_m: f64,
    /// Nominal pose of the peg in the TCP frame.
    pub tcp_from_peg: Pose,
    /// Pose of the hole frame in the base frame.
    pub base_from_hole: Pose,
    /// Largest sub-step translation, metres.
    pub max_substep_m: f64,
    /// Largest sub-step rotation, radians.
    pub max_substep_rad: f64,
    /// Newton iteration cap.
    pub max_iterations: u32,
    /// Force residual tolerance, N.
    pub residual_force_n: f64,
    /// Moment residual tolerance, N m.
    pub residual_torque_nm: f64,
    /// Culling margin, metres.
    pub cull_margin_m: f64,
    /// Linear speed, m/s.
    pub linear_speed_m_s: f64,
    /// Angular speed, rad/s.
    pub angular_speed_rad_s: f64,
}

/// The bounds of every scalar setting of a scene, with the reason for each (one table, checked
/// by [`tenon_core::check`] before anything is converted).
fn scalar_limits(c: &SimConfig) -> Vec<(&'static str, f64, Limit)> {
    let (k, g, s, m) = (&c.contact, &c.grasp, &c.solver, &c.motion);
    let mut rows = vec![
        (
            "compliance.centre_above_tip_mm",
            c.compliance.centre_above_tip_mm,
            Limit::closed(
                -1e3,
                1e3,
                "mm",
                "the compliance centre lies within a metre of the tip",
            ),
        ),
        (
            "contact.friction",
            k.friction,
            Limit::closed(0.0, 2.0, "", "a Coulomb coefficient"),
        ),
        (
            "contact.normal_stiffness_n_per_mm2",
            k.normal_stiffness_n_per_mm2,
            Limit::above(0.0, 1e8, "N/mm^2", "a positive contact stiffness"),
        ),
        (
            "contact.tangential_ratio",
            k.tangential_ratio,
            Limit::above(0.0, 10.0, "", "tangential over normal stiffness"),
        ),
        (
            "contact.onset_um",
            k.onset_um,
            Limit::above(0.0, 10.0, "um", "the contact law's smoothing depth"),
        ),
        (
            "contact.point_spacing_mm",
            k.point_spacing_mm,
            Limit::closed(
                0.01,
                5.0,
                "mm",
                "finer costs time without accuracy; coarser misses edges",
            ),
        ),
        (
            "contact.vertical_edge_spacing_mm",
            k.vertical_edge_spacing_mm,
            Limit::closed(
                0.01,
                10.0,
                "mm",
                "finer costs time without accuracy; coarser misses edges",
            ),
        ),
        (
            "grasp.tcp_to_tip_mm",
            g.tcp_to_tip_mm,
            Limit::closed(-1e3, 1e3, "mm", "a tool within a metre of the flange"),
        ),
        (
            "solver.max_substep_mm",
            s.max_substep_mm,
            Limit::closed(
                1e-4,
                1.0,
                "mm",
                "the sub-step that keeps contact quasi-static",
            ),
        ),
        (
            "solver.max_substep_deg",
            s.max_substep_deg,
            Limit::closed(
                1e-5,
                1.0,
                "deg",
                "the sub-step that keeps contact quasi-static",
            ),
        ),
        (
            "solver.max_iterations",
            f64::from(s.max_iterations),
            Limit::closed(
                1.0,
                10_000.0,
                "",
                "Newton converges in tens; 0 would never solve",
            ),
        ),
        (
            "solver.residual_force_n",
            s.residual_force_n,
            Limit::above(0.0, 10.0, "N", "a force tolerance"),
        ),
        (
            "solver.residual_torque_nm",
            s.residual_torque_nm,
            Limit::above(0.0, 1.0, "N m", "a moment tolerance"),
        ),
        (
            "solver.cull_margin_mm",
            s.cull_margin_mm,
            Limit::closed(
                0.01,
                100.0,
                "mm",
                "contact candidates kept within this distance",
            ),
        ),
        (
            "motion.linear_speed_mm_s",
            m.linear_speed_mm_s,
            Limit::closed(
                0.01,
                1000.0,
                "mm/s",
                "slower takes hours per millimetre; a UR moves at most 1 m/s in contact work",
            ),
        ),
        (
            "motion.angular_speed_deg_s",
            m.angular_speed_deg_s,
            Limit::closed(
                0.001,
                360.0,
                "deg/s",
                "slower takes hours per degree; faster is no assembly motion",
            ),
        ),
    ];
    if c.compliance.matrix_si.is_none() {
        let cc = &c.compliance;
        rows.extend([
            (
                "compliance.lateral_n_per_mm",
                cc.lateral_n_per_mm,
                Limit::closed(0.1, 1e6, "N/mm", STIFFNESS_WHY),
            ),
            (
                "compliance.axial_n_per_mm",
                cc.axial_n_per_mm,
                Limit::closed(0.1, 1e6, "N/mm", STIFFNESS_WHY),
            ),
            (
                "compliance.tilt_nm_per_rad",
                cc.tilt_nm_per_rad,
                Limit::closed(0.1, 1e7, "N m/rad", STIFFNESS_WHY),
            ),
            (
                "compliance.twist_nm_per_rad",
                cc.twist_nm_per_rad,
                Limit::closed(0.1, 1e7, "N m/rad", STIFFNESS_WHY),
            ),
        ]);
    }
    rows
}

/// Why a compliance's stiffness has the bounds it has: 0.1 N/mm (100 N/m) and 0.1 N m/rad
/// are far softer than any compliance device, whose peg would sag centimetres under its own
/// contact forces; the upper ends are a rigid mount. The same bounds hold whichever keys set
/// the stiffness (the four per-axis values or `matrix_si`'s diagonal, in SI).
const STIFFNESS_WHY: &str = "a compliance between far softer than any device and a rigid mount";

/// A grasp offset beyond this misses the gripper's fingers, mm.
const GRASP_OFFSET_LIMIT: Limit =
    Limit::closed(-10.0, 10.0, "mm", "a peg that far off is not held");
/// A grasp tilt beyond this is no grasp, deg.
const GRASP_TILT_LIMIT: Limit =
    Limit::closed(-15.0, 15.0, "deg", "a peg tilted that far is not held");
/// Positions of a configured pose: no work cell is larger, mm.
const POSITION_LIMIT: Limit = Limit::closed(-1e4, 1e4, "mm", "no work cell is larger than 10 m");
/// Angles of a configured pose, deg.
const ANGLE_LIMIT: Limit = Limit::closed(-720.0, 720.0, "deg", "write angles within two turns");

impl SimConfig {
    /// Parses a TOML document.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        Ok(toml::from_str(text)?)
    }

    /// Validates and converts into SI parameters.
    pub fn to_params(&self) -> Result<SimParams, SimError> {
        let geometry = self.geometry.to_spec()?;
        check_all(&scalar_limits(self))?;
        let g = &self.grasp;
        check_each("grasp.offset_mm", &g.offset_mm, GRASP_OFFSET_LIMIT)?;
        check_each("grasp.tilt_rpy_deg", &g.tilt_rpy_deg, GRASP_TILT_LIMIT)?;
        let c = &self.compliance;
        let stiffness = stiffness(c)?;
        let k = &self.contact;
        let tcp_from_peg = tcp_from_peg(g);
        let s = &self.solver;
        let m = &self.motion;
        Ok(SimParams {
            geometry,
            stiffness,
            compliance_centre_in_peg_m: Vector3::new(0.0, 0.0, c.centre_above_tip_mm * 1e-3),
            friction: k.friction,
            normal_stiffness_n_per_m2: k.normal_stiffness_n_per_mm2 * 1e6,
            tangential_ratio: k.tangential_ratio,
            onset_m: k.onset_um * 1e-6,
            point_spacing_m: k.point_spacing_mm * 1e-3,
            vertical_edge_spacing_m: k.vertical_edge_spacing_mm * 1e-3,
            tcp_from_peg,
            base_from_hole: self.hole_pose.to_pose()?,
            max_substep_m: s.max_substep_mm * 1e-3,
            max_substep_rad: s.max_substep_deg.to_radians(),
            max_iterations: s.max_iterations,
            residual_force_n: s.residual_force_n,
            residual_torque_nm: s.residual_torque_nm,
            cull_margin_m: s.cull_margin_mm * 1e-3,
            linear_speed_m_s: m.linear_speed_mm_s * 1e-3,
            angular_speed_rad_s: m.angular_speed_deg_s.to_radians(),
        })
    }
}

/// The compliance's stiffness matrix, SI: the given `matrix_si` once it is checked (finite,
/// its diagonal in the per-axis ranges, symmetric, positive definite), or the diagonal of the
/// per-axis stiffnesses.
fn stiffness(c: &ComplianceConfig) -> Result<Matrix6<f64>, SimError> {
    Ok(match c.matrix_si {
        Some(m) => {
            let k = Matrix6::from_fn(|i, j| m[i][j]);
            for (i, row) in m.iter().enumerate() {
                check_each(
                    &format!("compliance.matrix_si[{i}]"),
                    row,
                    Limit::finite("SI"),
                )?;
            }
            // The diagonal in the ranges of the per-axis stiffnesses, in SI: N/m for the
            // three forces, N m/rad for the three moments.
            for (i, row) in m.iter().enumerate() {
                let limit = if i < 3 {
                    Limit::closed(100.0, 1e9, "N/m", STIFFNESS_WHY)
                } else {
                    Limit::closed(0.1, 1e7, "N m/rad", STIFFNESS_WHY)
                };
                limit.check(&format!("compliance.matrix_si[{i}][{i}]"), row[i])?;
            }
            let (mut worst, mut at) = (0.0_f64, (0, 0));
            for (i, row) in m.iter().enumerate() {
                for (j, &v) in row.iter().enumerate() {
                    let d = (v - m[j][i]).abs();
                    if d > worst {
                        (worst, at) = (d, (i, j));
                    }
                }
            }
            if worst > 1e-9 * k.abs().max() {
                return Err(SimError::Config {
                    field: format!("compliance.matrix_si[{}][{}]", at.0, at.1),
                    value: m[at.0][at.1],
                    reason: format!(
                        "must be symmetric: matrix_si[{}][{}] is {}",
                        at.1,
                        at.0,
                        tenon_core::check::num(m[at.1][at.0])
                    ),
                });
            }
            if k.cholesky().is_none() {
                let lowest = k.symmetric_eigenvalues().min();
                return Err(SimError::Config {
                    field: "compliance.matrix_si (its lowest eigenvalue)".into(),
                    value: lowest,
                    reason: "must be positive definite".into(),
                });
            }
            k
        }
        None => {
            let (lat, ax) = (c.lateral_n_per_mm * 1e3, c.axial_n_per_mm * 1e3);
            let (tilt, twist) = (c.tilt_nm_per_rad, c.twist_nm_per_rad);
            Matrix6::from_diagonal(&nalgebra::Vector6::new(lat, lat, ax, tilt, tilt, twist))
        }
    })
}

/// The peg in the TCP frame: its tip `tcp_to_tip_mm` down the tool, offset and tilted as the
/// grasp says.
fn tcp_from_peg(g: &GraspConfig) -> Pose {
    // TCP z points down onto the work, the peg's z up along the peg: a half turn about x.
    let flip = Pose::from_rotation(nalgebra::UnitQuaternion::from_axis_angle(
        &Vector3::x_axis(),
        std::f64::consts::PI,
    ));
    let [gr, gp, gy] = g.tilt_rpy_deg;
    let tilt = Pose::from_rotation(rotation_from_rpy(
        gr.to_radians(),
        gp.to_radians(),
        gy.to_radians(),
    ));
    let offset = Vector3::new(
        g.offset_mm[0],
        g.offset_mm[1],
        g.tcp_to_tip_mm + g.offset_mm[2],
    ) * 1e-3;
    Pose::from_translation(offset) * tilt * flip
}
