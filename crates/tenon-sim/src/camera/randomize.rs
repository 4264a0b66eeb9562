//! Per-episode draws of how the camera sees the cell ([`CameraRandomization`],
//! `[env.randomization.camera]`): for training an agent that does not mind which plate, which
//! lights, which exposure and which loose mount a real cell has. Each episode draws a camera
//! configuration from the ranges, on top of the configured one; every draw comes from the
//! episode's stream, so the same seed gives the same bits.
//!
//! Written by hand: a handful of uniform draws onto [`CameraConfig`]'s fields.

use serde::{Deserialize, Serialize};
use tenon_core::Rng;

use super::{CameraConfig, Light};
use crate::error::SimError;

/// Ranges of the camera's per-episode draws; every field's default (`None`) keeps the
/// configured camera's value, and a range `[lo, hi]` is drawn uniformly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraRandomization {
    /// Strength of the machining texture (`appearance.texture`). Each episode also draws a new
    /// `texture_seed`: another plate, with its own grain, marks, scratches and stains.
    pub texture: Option<[f64; 2]>,
    /// How many extra lights (`appearance.lights`), from `lo` to `hi` inclusive (at most 8);
    /// each is drawn in `light_box_mm` with an intensity in `light_intensity`.
    pub lights: Option<[u32; 2]>,
    /// The box the extra lights are drawn in: its low and its high corner, hole frame, mm.
    /// Default from `[-300, -300, 150]` to `[300, 300, 600]`: the room's lamps and windows.
    pub light_box_mm: [[f64; 3]; 2],
    /// The extra lights' intensity relative to the ring light. Default `[0.1, 0.8]`.
    pub light_intensity: [f64; 2],
    /// Roughness of the extra lights' highlights (`appearance.roughness`).
    pub roughness: Option<[f64; 2]>,
    /// Light lost at the frame's corners (`appearance.vignetting`).
    pub vignetting: Option<[f64; 2]>,
    /// The exposure gain around which each episode's exposure jitter applies
    /// (`exposure_gain`).
    pub exposure_gain: Option<[f64; 2]>,
    /// Per-pixel noise (`noise`).
    pub noise: Option<[f64; 2]>,
    /// Blur of the crop, the lens's defocus (`blur_px`).
    pub blur_px: Option<[f64; 2]>,
    /// Half-range of the camera's shift on its mount, mm (`appearance.mount_jitter_mm`, which
    /// already draws per episode: this sets it).
    pub mount_jitter_mm: Option<f64>,
    /// Half-range of the camera's turn on its mount, deg (`appearance.mount_jitter_deg`).
    pub mount_jitter_deg: Option<f64>,
    /// Half-range of the crop corners' shift, px (`appearance.roi_jitter_px`).
    pub roi_jitter_px: Option<f64>,
}

impl Default for CameraRandomization {
    fn default() -> Self {
        Self {
            texture: None,
            lights: None,
            light_box_mm: [[-300.0, -300.0, 150.0], [300.0, 300.0, 600.0]],
            light_intensity: [0.1, 0.8],
            roughness: None,
            vignetting: None,
            exposure_gain: None,
            noise: None,
            blur_px: None,
            mount_jitter_mm: None,
            mount_jitter_deg: None,
            roi_jitter_px: None,
        }
    }
}

fn uniform(rng: &mut Rng, [lo, hi]: [f64; 2]) -> f64 {
    rng.uniform_range(lo, hi.max(lo))
}

impl CameraRandomization {
    /// The ranges the `versatile` preset (the README's main job) trains under: a plate of
    /// machined metal whose pattern is another every episode, at up to 0.7 of full strength;
    /// 0 to 2 lamps or windows of intensity 0.1-0.8 anywhere in the default box; highlights of
    /// roughness 0.05-0.5; vignetting to 0.4; an exposure gain of 0.75-1.35 (on top of the
    /// camera's own jitter of +-15%), noise of 0.005-0.03 and a blur of 0.4-1.2 px; and a
    /// camera that sits up to 0.5 mm and 0.5 deg off its calibrated mount, its crop's corners
    /// up to 2 px off. The mount's range is half of what the composite example's cell has:
    /// the sighted teacher back-projects through the nominal calibration, and at 1 mm and
    /// 1 deg it inserts 36 of 50 rectangular pegs, against 45 of 50 at these ranges.
    pub fn training() -> Self {
        Self {
            texture: Some([0.0, 0.7]),
            lights: Some([0, 2]),
            roughness: Some([0.05, 0.5]),
            vignetting: Some([0.0, 0.4]),
            exposure_gain: Some([0.75, 1.35]),
            noise: Some([0.005, 0.03]),
            blur_px: Some([0.4, 1.2]),
            mount_jitter_mm: Some(0.5),
            mount_jitter_deg: Some(0.5),
            roi_jitter_px: Some(2.0),
            ..Self::default()
        }
    }

    /// Whether it draws nothing (the default).
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    /// The ranges as `(name, range)`, for the checks.
    fn ranges(&self) -> [(&'static str, Option<[f64; 2]>); 7] {
        [
            ("texture", self.texture),
            ("light_intensity", Some(self.light_intensity)),
            ("roughness", self.roughness),
            ("vignetting", self.vignetting),
            ("exposure_gain", self.exposure_gain),
            ("noise", self.noise),
            ("blur_px", self.blur_px),
        ]
    }

    /// Refuses a range whose ends are not finite or out of order, and one whose ends would make
    /// a camera that `base`'s checks refuse (the camera's own limits, named as its fields).
    pub fn validate(&self, base: &CameraConfig) -> Result<(), SimError> {
        let field = |n: &str| format!("randomization.camera.{n}");
        let order = |name: &str, lo: f64, hi: f64| -> Result<(), SimError> {
            if lo.is_finite() && hi.is_finite() && lo <= hi {
                Ok(())
            } else {
                Err(SimError::Config {
                    field: field(name),
                    value: if lo.is_finite() { hi } else { lo },
                    reason: "a range [lo, hi] of finite values with lo <= hi".into(),
                })
            }
        };
        for (name, range) in self.ranges() {
            if let Some([lo, hi]) = range {
                order(name, lo, hi)?;
            }
        }
        for axis in 0..3 {
            let [lo, hi] = self.light_box_mm;
            order(&format!("light_box_mm (axis {axis})"), lo[axis], hi[axis])?;
        }
        if let Some([lo, hi]) = self.lights {
            order("lights", f64::from(lo), f64::from(hi))?;
        }
        for (end, at) in [("low", 0), ("high", 1)] {
            // The camera's own check names its field; say it is this range's end.
            let at_end = |field: String| format!("randomization.camera at its {end} end: {field}");
            self.at_end(base, at).validate().map_err(|e| match e {
                SimError::Range(mut r) => {
                    r.field = at_end(r.field);
                    SimError::Range(r)
                }
                SimError::Config {
                    field,
                    value,
                    reason,
                } => SimError::Config {
                    field: at_end(field),
                    value,
                    reason,
                },
                other => other,
            })?;
        }
        Ok(())
    }

    /// `base` with every range at one end (`at` 0: low, 1: high), the lights in the box's
    /// corner: what the checks hold to the camera's limits.
    fn at_end(&self, base: &CameraConfig, at: usize) -> CameraConfig {
        let mut c = base.clone();
        let a = &mut c.appearance;
        let pick = |r: [f64; 2]| r[at];
        if let Some(r) = self.texture {
            a.texture = pick(r);
        }
        if let Some(r) = self.lights {
            a.lights = (0..r[at])
                .map(|_| Light {
                    position_mm: self.light_box_mm[at],
                    intensity: pick(self.light_intensity),
                })
                .collect();
        }
        if let Some(r) = self.roughness {
            a.roughness = pick(r);
        }
        if let Some(r) = self.vignetting {
            a.vignetting = pick(r);
        }
        self.set_jitter(&mut c);
        if let Some(r) = self.exposure_gain {
            c.exposure_gain = pick(r);
        }
        if let Some(r) = self.noise {
            c.noise = pick(r);
        }
        if let Some(r) = self.blur_px {
            c.blur_px = pick(r);
        }
        c
    }

    fn set_jitter(&self, c: &mut CameraConfig) {
        let a = &mut c.appearance;
        for (to, from) in [
            (&mut a.mount_jitter_mm, self.mount_jitter_mm),
            (&mut a.mount_jitter_deg, self.mount_jitter_deg),
            (&mut a.roi_jitter_px, self.roi_jitter_px),
        ] {
            if let Some(v) = from {
                *to = v;
            }
        }
    }

    /// This episode's camera: `base` with the draws applied, in a fixed order (texture and
    /// its seed, lights, roughness, vignetting, exposure, noise, blur); a range not given
    /// draws nothing.
    pub fn draw(&self, base: &CameraConfig, rng: &mut Rng) -> CameraConfig {
        let mut c = base.clone();
        let a = &mut c.appearance;
        if let Some(r) = self.texture {
            a.texture = uniform(rng, r);
            a.texture_seed = rng.next_u64();
        }
        if let Some([lo, hi]) = self.lights {
            let n = u64::from(lo) + rng.below(u64::from(hi.max(lo) - lo) + 1);
            let [blo, bhi] = self.light_box_mm;
            a.lights = (0..n)
                .map(|_| Light {
                    position_mm: std::array::from_fn(|k| uniform(rng, [blo[k], bhi[k]])),
                    intensity: uniform(rng, self.light_intensity),
                })
                .collect();
        }
        if let Some(r) = self.roughness {
            a.roughness = uniform(rng, r);
        }
        if let Some(r) = self.vignetting {
            a.vignetting = uniform(rng, r);
        }
        if let Some(r) = self.exposure_gain {
            c.exposure_gain = uniform(rng, r);
        }
        if let Some(r) = self.noise {
            c.noise = uniform(rng, r);
        }
        if let Some(r) = self.blur_px {
            c.blur_px = uniform(rng, r);
        }
        self.set_jitter(&mut c);
        c
    }
}
