//! Peg and hole descriptors: SI values that validate themselves, and their millimetre
//! configuration form for TOML files.
//!
//! Frames. The **peg frame** has its origin at the centre of the peg's bottom face (the paper's
//! CBP) and its z axis along the peg, pointing from the tip to the top. The **hole frame** has its
//! origin at the centre of the hole's mouth on the plate's top surface, z pointing out of the
//! plate; the plate occupies `-thickness <= z <= 0`.

use crate::error::{CoreError, positive};
use serde::{Deserialize, Serialize};

/// Cross-section of the peg.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum PegShape {
    /// A cylinder of the given radius, metres.
    Round {
        /// Radius, metres.
        radius_m: f64,
    },
    /// A rectangular bar; half-widths along the peg frame's x and y, metres.
    Rectangular {
        /// Half-width along x, metres.
        half_x_m: f64,
        /// Half-width along y, metres.
        half_y_m: f64,
    },
}

impl PegShape {
    fn name(&self) -> &'static str {
        match self {
            PegShape::Round { .. } => "round",
            PegShape::Rectangular { .. } => "rectangular",
        }
    }
}

/// A peg: cross-section and length. Validated by [`PegSpec::new`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PegSpec {
    /// Cross-section.
    pub shape: PegShape,
    /// Length from the bottom face (CBP) to the top, metres.
    pub length_m: f64,
}

impl PegSpec {
    /// A validated peg.
    pub fn new(shape: PegShape, length_m: f64) -> Result<Self, CoreError> {
        positive("peg.length_m", length_m)?;
        match shape {
            PegShape::Round { radius_m } => {
                positive("peg.radius_m", radius_m)?;
            }
            PegShape::Rectangular { half_x_m, half_y_m } => {
                positive("peg.half_x_m", half_x_m)?;
                positive("peg.half_y_m", half_y_m)?;
            }
        }
        Ok(Self { shape, length_m })
    }

    /// Largest distance of any point of the peg from its axis, metres.
    pub fn max_radius_m(&self) -> f64 {
        match self.shape {
            PegShape::Round { radius_m } => radius_m,
            PegShape::Rectangular { half_x_m, half_y_m } => half_x_m.hypot(half_y_m),
        }
    }
}

/// A conical chamfer at the mouth of a round hole.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Chamfer {
    /// Radial width of the chamfer at the top surface, metres.
    pub width_m: f64,
    /// Angle between the chamfer face and the hole axis, radians, in (0, pi/2). 45 deg is usual.
    pub angle_rad: f64,
}

impl Chamfer {
    /// Axial depth of the chamfer, metres: `width / tan(angle)`.
    pub fn depth_m(&self) -> f64 {
        self.width_m / self.angle_rad.tan()
    }
}

/// Cross-section of the hole.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HoleShape {
    /// A round bore, with an optional chamfer at the mouth.
    Round {
        /// Bore radius, metres.
        radius_m: f64,
        /// Mouth chamfer, if any.
        chamfer: Option<Chamfer>,
    },
    /// A rectangular pocket, half-widths along the hole frame's x and y, with sharp edges or a
    /// lead-in chamfer on its four mouth edges.
    Rectangular {
        /// Half-width along x, metres.
        half_x_m: f64,
        /// Half-width along y, metres.
        half_y_m: f64,
        /// Mouth chamfer on all four sides, if any (its width is measured across each side).
        chamfer: Option<Chamfer>,
    },
}

impl HoleShape {
    fn name(&self) -> &'static str {
        match self {
            HoleShape::Round { .. } => "round",
            HoleShape::Rectangular { .. } => "rectangular",
        }
    }
}

/// Whether the hole goes through the plate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum HoleDepth {
    /// Through the whole plate.
    Through,
    /// Blind, with a flat bottom at this depth below the top surface, metres.
    Blind {
        /// Depth of the flat bottom below the top surface, metres.
        depth_m: f64,
    },
}

/// A hole in a plate. Validated by [`HoleSpec::new`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct HoleSpec {
    /// Cross-section.
    pub shape: HoleShape,
    /// Through or blind.
    pub depth: HoleDepth,
    /// Plate thickness, metres.
    pub plate_thickness_m: f64,
    /// Half-width of the (square) plate around the hole, metres; its outer sides are surfaces too.
    pub plate_half_width_m: f64,
}

impl HoleSpec {
    /// A validated hole.
    pub fn new(
        shape: HoleShape,
        depth: HoleDepth,
        plate_thickness_m: f64,
        plate_half_width_m: f64,
    ) -> Result<Self, CoreError> {
        positive("hole.plate_thickness_m", plate_thickness_m)?;
        positive("hole.plate_half_width_m", plate_half_width_m)?;
        let bottom = match depth {
            HoleDepth::Through => plate_thickness_m,
            HoleDepth::Blind { depth_m } => depth_m,
        };
        let check_chamfer = |chamfer: Option<Chamfer>| -> Result<f64, CoreError> {
            let Some(c) = chamfer else { return Ok(0.0) };
            positive("hole.chamfer.width_m", c.width_m)?;
            if !(c.angle_rad.is_finite()
                && c.angle_rad > 0.0
                && c.angle_rad < 0.5 * std::f64::consts::PI)
            {
                return Err(CoreError::OutOfRange {
                    field: "hole.chamfer.angle_rad".into(),
                    value: c.angle_rad,
                    reason: "must be strictly between 0 and pi/2".into(),
                });
            }
            if c.depth_m() >= bottom {
                return Err(CoreError::OutOfRange {
                    field: "hole.chamfer.width_m".into(),
                    value: c.width_m,
                    reason: format!(
                        "the chamfer ({:.3} mm deep) must end above the hole's bottom",
                        c.depth_m() * 1e3
                    ),
                });
            }
            Ok(c.width_m)
        };
        let extent = match shape {
            HoleShape::Round { radius_m, chamfer } => {
                positive("hole.radius_m", radius_m)?;
                radius_m + check_chamfer(chamfer)?
            }
            HoleShape::Rectangular {
                half_x_m,
                half_y_m,
                chamfer,
            } => {
                positive("hole.half_x_m", half_x_m)?;
                positive("hole.half_y_m", half_y_m)?;
                let w = check_chamfer(chamfer)?;
                (half_x_m + w).hypot(half_y_m + w)
            }
        };
        if let HoleDepth::Blind { depth_m } = depth {
            positive("hole.depth_m", depth_m)?;
            if depth_m >= plate_thickness_m {
                return Err(CoreError::OutOfRange {
                    field: "hole.depth_m".into(),
                    value: depth_m,
                    reason: "a blind hole must be shallower than the plate".into(),
                });
            }
        }
        if extent >= plate_half_width_m {
            return Err(CoreError::OutOfRange {
                field: "hole.plate_half_width_m".into(),
                value: plate_half_width_m,
                reason: "the plate must be wider than the hole".into(),
            });
        }
        Ok(Self {
            shape,
            depth,
            plate_thickness_m,
            plate_half_width_m,
        })
    }

    /// Depth of the hole's bottom below the top surface (the plate thickness for a through hole).
    pub fn bottom_depth_m(&self) -> f64 {
        match self.depth {
            HoleDepth::Through => self.plate_thickness_m,
            HoleDepth::Blind { depth_m } => depth_m,
        }
    }
}

/// A peg and the hole it goes into, checked to fit.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PegHole {
    /// The peg.
    pub peg: PegSpec,
    /// The hole.
    pub hole: HoleSpec,
}

/// The turns about the tool axis that map a peg and its hole onto themselves: what AASM may
/// turn the wrist by without misaligning the peg with its hole.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PegSymmetry {
    /// A round peg in a round hole: any turn.
    Round,
    /// `n` turns of `360 / n` degrees (2: a rectangle's half turn; 4: a square's quarter
    /// turns; 1: none but the identity).
    Turns(u32),
}

impl PegSymmetry {
    /// The turns, radians, in `(-pi, pi]`, the identity first: `k 2 pi / n` for `k < n`,
    /// taken past a half turn as negative. `round_angles_rad` for a round peg.
    pub fn turns_rad(self, round_angles_rad: &[f64]) -> Vec<f64> {
        match self {
            PegSymmetry::Round => round_angles_rad.to_vec(),
            PegSymmetry::Turns(n) => {
                let n = n.max(1);
                (0..n)
                    .map(|k| {
                        let a = std::f64::consts::TAU * f64::from(k) / f64::from(n);
                        if a > std::f64::consts::PI + 1e-12 {
                            a - std::f64::consts::TAU
                        } else {
                            a
                        }
                    })
                    .collect()
            }
        }
    }
}

impl PegHole {
    /// The turns about the axis that map this peg and hole onto themselves: a round pair any,
    /// a rectangular pair a half turn, a square peg in a square pocket quarter turns.
    pub fn symmetry(&self) -> PegSymmetry {
        match (self.peg.shape, self.hole.shape) {
            (PegShape::Round { .. }, _) => PegSymmetry::Round,
            (
                PegShape::Rectangular { half_x_m, half_y_m },
                HoleShape::Rectangular {
                    half_x_m: hx,
                    half_y_m: hy,
                    ..
                },
            ) if (half_x_m - half_y_m).abs() < 1e-9 && (hx - hy).abs() < 1e-9 => {
                PegSymmetry::Turns(4)
            }
            _ => PegSymmetry::Turns(2),
        }
    }

    /// Pairs a peg with a hole; the shapes must match and every clearance must be > 0.
    pub fn new(peg: PegSpec, hole: HoleSpec) -> Result<Self, CoreError> {
        match (peg.shape, hole.shape) {
            (
                PegShape::Round { radius_m: r },
                HoleShape::Round {
                    radius_m: big_r, ..
                },
            ) => {
                check_clearance(big_r - r, "radius")?;
            }
            (
                PegShape::Rectangular {
                    half_x_m: a,
                    half_y_m: b,
                },
                HoleShape::Rectangular {
                    half_x_m: big_a,
                    half_y_m: big_b,
                    ..
                },
            ) => {
                check_clearance(big_a - a, "x")?;
                check_clearance(big_b - b, "y")?;
            }
            (p, h) => {
                return Err(CoreError::ShapeMismatch {
                    peg: p.name(),
                    hole: h.name(),
                });
            }
        }
        Ok(Self { peg, hole })
    }

    /// The smallest per-side clearance, metres.
    pub fn min_clearance_m(&self) -> f64 {
        match (self.peg.shape, self.hole.shape) {
            (
                PegShape::Round { radius_m: r },
                HoleShape::Round {
                    radius_m: big_r, ..
                },
            ) => big_r - r,
            (
                PegShape::Rectangular {
                    half_x_m: a,
                    half_y_m: b,
                },
                HoleShape::Rectangular {
                    half_x_m: big_a,
                    half_y_m: big_b,
                    ..
                },
            ) => (big_a - a).min(big_b - b),
            _ => 0.0,
        }
    }
}

fn check_clearance(c: f64, axis: &'static str) -> Result<(), CoreError> {
    if c.is_finite() && c > 0.0 {
        Ok(())
    } else {
        Err(CoreError::NoClearance {
            clearance_mm: c * 1e3,
            axis,
        })
    }
}

/// Peg and hole as written in a configuration file, in millimetres and degrees.
///
/// The defaults are the set-up of `docs/research/simulator.md`: a 20 mm round peg, 40 mm long, in a
/// 20.10 mm hole (0.05 mm radial clearance, below the paper's 0.1 mm tolerance) through a 20 mm
/// plate, with a 1 mm x 45 deg chamfer.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PegHoleConfig {
    /// `"round"` or `"rectangular"`. Default `"round"`.
    pub shape: ShapeKind,
    /// Round peg radius, mm. Default 10.0.
    pub peg_radius_mm: f64,
    /// Round hole radius, mm. Default 10.05.
    pub hole_radius_mm: f64,
    /// Rectangular peg half-widths `[x, y]`, mm. Default `[10.0, 6.0]`.
    pub peg_half_size_mm: [f64; 2],
    /// Rectangular hole half-widths `[x, y]`, mm. Default `[10.05, 6.05]`.
    pub hole_half_size_mm: [f64; 2],
    /// Peg length from bottom face to top, mm. Default 40.
    pub peg_length_mm: f64,
    /// Chamfer radial width at the mouth of a round hole, mm; 0 for a sharp edge. Default 1.0.
    pub chamfer_width_mm: f64,
    /// Chamfer angle from the hole axis, degrees (both shapes). Default 45.
    pub chamfer_angle_deg: f64,
    /// Lead-in chamfer width across each mouth edge of a rectangular pocket, mm; 0 for sharp
    /// edges. Default 1.0, as the round hole's.
    pub rect_chamfer_width_mm: f64,
    /// Plate thickness, mm. Default 20.
    pub plate_thickness_mm: f64,
    /// Half-width of the plate around the hole, mm. Default 60.
    pub plate_half_width_mm: f64,
    /// Depth of a blind hole's bottom, mm; absent (or 0) for a through hole. Default through.
    pub blind_depth_mm: Option<f64>,
}

/// Which cross-section a [`PegHoleConfig`] describes.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum ShapeKind {
    /// Round peg in a round hole.
    #[default]
    Round,
    /// Rectangular peg in a rectangular hole.
    Rectangular,
}

impl Default for PegHoleConfig {
    fn default() -> Self {
        Self {
            shape: ShapeKind::Round,
            peg_radius_mm: 10.0,
            hole_radius_mm: 10.05,
            peg_half_size_mm: [10.0, 6.0],
            hole_half_size_mm: [10.05, 6.05],
            peg_length_mm: 40.0,
            chamfer_width_mm: 1.0,
            chamfer_angle_deg: 45.0,
            rect_chamfer_width_mm: 1.0,
            plate_thickness_mm: 20.0,
            plate_half_width_mm: 60.0,
            blind_depth_mm: None,
        }
    }
}

impl PegHoleConfig {
    /// The SI descriptors, validated.
    pub fn to_spec(&self) -> Result<PegHole, CoreError> {
        let mm = 1e-3;
        let chamfer = |width_mm: f64| {
            (width_mm != 0.0).then(|| Chamfer {
                width_m: width_mm * mm,
                angle_rad: self.chamfer_angle_deg.to_radians(),
            })
        };
        let (peg_shape, hole_shape) = match self.shape {
            ShapeKind::Round => {
                let chamfer = chamfer(self.chamfer_width_mm);
                (
                    PegShape::Round {
                        radius_m: self.peg_radius_mm * mm,
                    },
                    HoleShape::Round {
                        radius_m: self.hole_radius_mm * mm,
                        chamfer,
                    },
                )
            }
            ShapeKind::Rectangular => (
                PegShape::Rectangular {
                    half_x_m: self.peg_half_size_mm[0] * mm,
                    half_y_m: self.peg_half_size_mm[1] * mm,
                },
                HoleShape::Rectangular {
                    half_x_m: self.hole_half_size_mm[0] * mm,
                    half_y_m: self.hole_half_size_mm[1] * mm,
                    chamfer: chamfer(self.rect_chamfer_width_mm),
                },
            ),
        };
        let depth = match self.blind_depth_mm {
            None => HoleDepth::Through,
            Some(0.0) => HoleDepth::Through,
            Some(d) => HoleDepth::Blind { depth_m: d * mm },
        };
        let peg = PegSpec::new(peg_shape, self.peg_length_mm * mm)?;
        let hole = HoleSpec::new(
            hole_shape,
            depth,
            self.plate_thickness_mm * mm,
            self.plate_half_width_mm * mm,
        )?;
        PegHole::new(peg, hole)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn default_config_is_valid() {
        let spec = PegHoleConfig::default().to_spec().unwrap();
        assert!((spec.min_clearance_m() - 0.05e-3).abs() < 1e-12);
    }

    #[test]
    fn zero_or_negative_clearance_is_a_clear_error() {
        for hole in [10.0, 9.99] {
            let cfg = PegHoleConfig {
                hole_radius_mm: hole,
                ..Default::default()
            };
            let err = cfg.to_spec().unwrap_err();
            assert!(
                matches!(err, CoreError::NoClearance { axis: "radius", .. }),
                "{err}"
            );
            assert!(err.to_string().contains("clearance"));
        }
        let rect = PegHoleConfig {
            shape: ShapeKind::Rectangular,
            hole_half_size_mm: [10.05, 6.0],
            ..Default::default()
        };
        assert!(matches!(
            rect.to_spec(),
            Err(CoreError::NoClearance { axis: "y", .. })
        ));
    }

    #[test]
    fn bad_numbers_are_refused() {
        let cfg = PegHoleConfig {
            peg_length_mm: f64::NAN,
            ..Default::default()
        };
        assert!(matches!(cfg.to_spec(), Err(CoreError::OutOfRange { .. })));
        let cfg = PegHoleConfig {
            chamfer_angle_deg: 90.0,
            ..Default::default()
        };
        assert!(cfg.to_spec().is_err());
        let cfg = PegHoleConfig {
            blind_depth_mm: Some(25.0),
            ..Default::default()
        };
        assert!(cfg.to_spec().is_err());
        let cfg = PegHoleConfig {
            chamfer_width_mm: -1.0,
            ..Default::default()
        };
        assert!(cfg.to_spec().is_err());
    }

    #[test]
    fn blind_and_rectangular_configs_parse() {
        let text = "shape = \"rectangular\"\nblind_depth_mm = 15.0\n";
        let cfg: PegHoleConfig = toml::from_str(text).unwrap();
        let spec = cfg.to_spec().unwrap();
        assert_eq!(spec.hole.depth, HoleDepth::Blind { depth_m: 15.0e-3 });
        assert!(matches!(spec.peg.shape, PegShape::Rectangular { .. }));
    }

    #[test]
    fn unknown_fields_are_refused() {
        let err = toml::from_str::<PegHoleConfig>("peg_radius = 3.0\n").unwrap_err();
        assert!(err.to_string().contains("unknown field"), "{err}");
    }
}
