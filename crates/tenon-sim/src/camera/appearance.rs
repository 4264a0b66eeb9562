//! How the cell looks beyond the smooth default ([`Appearance`], `[camera.appearance]`):
//! machined metal (brushed grain, turning marks, scratches and stains in the plate's and the
//! peg's albedo), lights besides the ring light with a specular highlight of set roughness,
//! the lens's vignetting, and a camera mount and crop that are off by a little every episode.
//! Everything is off by default, and off it changes no bit of a render; on, every pattern and
//! draw comes from a seed, as the rest of the simulator.
//!
//! Written by hand: the patterns are a few sums of sines, segments and Gaussian blobs
//! evaluated at a hit point, which no image crate does for a ray caster.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex, OnceLock};

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tenon_core::Rng;
use tenon_core::check::{Limit, check_all, check_each};

use crate::error::SimError;

/// A light besides the ring light at the lens.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Light {
    /// Position in the hole frame (x, y on the plate, z up), mm.
    pub position_mm: [f64; 3],
    /// Intensity relative to the ring light's (1: as bright).
    pub intensity: f64,
}

/// The cell's appearance beyond the smooth default; every field's default turns its part off.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Appearance {
    /// Strength of the machining texture in the plate's and the peg's albedo, 0 (smooth) to 1
    /// (the albedo varies by up to about its own value): brushed grain, turning marks,
    /// scratches and stains.
    pub texture: f64,
    /// Seed of the texture's pattern: one cell's plate, the same every episode.
    pub texture_seed: u64,
    /// Lights besides the ring light (at most 8), each with a specular highlight.
    pub lights: Vec<Light>,
    /// Roughness of the extra lights' highlights, 0.02 (a mirror's pin point) to 1 (a broad
    /// sheen); 0 takes 0.3.
    pub roughness: f64,
    /// Light lost at the frame's corners to the lens (vignetting), 0 to 0.9, falling off with
    /// the square of the distance from the frame's centre.
    pub vignetting: f64,
    /// Half-range of each episode's shift of the camera on its mount, mm along each axis.
    /// The calibration (the crop's rays a policy reads) stays the nominal one.
    pub mount_jitter_mm: f64,
    /// Half-range of each episode's turn of the camera on its mount, degrees about each axis.
    pub mount_jitter_deg: f64,
    /// Half-range of each episode's shift of the crop's four corners, full-frame pixels.
    pub roi_jitter_px: f64,
    /// A photograph of the plate (PNG, binary PGM or PPM; 8-bit grey or RGB, any size): its
    /// luminance, over its mean, scales the plate's albedo, on top of `texture`'s pattern. A
    /// relative path is taken from the folder of the file that names it (a shift file, a cell
    /// file); elsewhere (Python) from the working folder.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plate_texture: Option<PathBuf>,
    /// The width of plate the photograph covers, mm, centred on the hole and tiled beyond.
    /// 0 (the default) takes 50.
    pub plate_texture_mm: f64,
}

impl Appearance {
    /// Whether every part is off (the smooth default, which renders as before it existed).
    pub fn is_off(&self) -> bool {
        *self == Self::default()
    }

    /// Whether the camera moves on its mount, or the crop in the frame, from episode to episode.
    pub(super) fn jitters(&self) -> bool {
        self.mount_jitter_mm > 0.0 || self.mount_jitter_deg > 0.0 || self.roi_jitter_px > 0.0
    }

    /// A relative `plate_texture` taken from `dir` (the folder of the file that names it).
    pub fn resolve_relative_to(&mut self, dir: &Path) {
        if let Some(p) = &mut self.plate_texture
            && p.is_relative()
        {
            *p = dir.join(&*p);
        }
    }

    /// Reads the plate's photograph, when there is one, so that a bad file is refused before
    /// anything runs (it is read once a process; the camera takes it from there).
    pub fn check_files(&self) -> Result<(), SimError> {
        match &self.plate_texture {
            Some(path) => photo(path).map(drop),
            None => Ok(()),
        }
    }

    /// The width of plate the photograph covers, metres.
    fn photo_width_m(&self) -> f64 {
        if self.plate_texture_mm > 0.0 {
            self.plate_texture_mm * 1e-3
        } else {
            50e-3
        }
    }

    /// Refuses a value out of its range.
    pub fn validate(&self) -> Result<(), SimError> {
        let a = "camera.appearance";
        check_all(&[
            (
                &format!("{a}.plate_texture_mm"),
                self.plate_texture_mm,
                Limit::closed(
                    0.0,
                    2000.0,
                    "mm",
                    "0 (the default 50), or the plate the photograph covers",
                ),
            ),
            (
                &format!("{a}.texture"),
                self.texture,
                Limit::closed(0.0, 1.0, "", "a relative albedo change"),
            ),
            (
                &format!("{a}.roughness"),
                self.roughness,
                Limit::closed(0.0, 1.0, "", "0 (the default 0.3), or 0.02 to 1"),
            ),
            (
                &format!("{a}.vignetting"),
                self.vignetting,
                Limit::closed(0.0, 0.9, "", "the share of light lost at the corners"),
            ),
            (
                &format!("{a}.mount_jitter_mm"),
                self.mount_jitter_mm,
                Limit::closed(0.0, 5.0, "mm", "a camera loose on its mount"),
            ),
            (
                &format!("{a}.mount_jitter_deg"),
                self.mount_jitter_deg,
                Limit::closed(0.0, 5.0, "deg", "a camera turned on its mount"),
            ),
            (
                &format!("{a}.roi_jitter_px"),
                self.roi_jitter_px,
                Limit::closed(0.0, 20.0, "px", "a crop off by a few pixels"),
            ),
            (
                &format!("{a}.lights (count)"),
                self.lights.len() as f64,
                Limit::closed(0.0, 8.0, "", "at most 8 lights"),
            ),
        ])?;
        if self.roughness > 0.0 && self.roughness < 0.02 {
            return Err(SimError::Config {
                field: format!("{a}.roughness"),
                value: self.roughness,
                reason: "below 0.02 a highlight is a pin point no pixel samples; give 0.02 to 1"
                    .into(),
            });
        }
        for (i, l) in self.lights.iter().enumerate() {
            check_each(
                &format!("{a}.lights[{i}].position_mm"),
                &l.position_mm,
                Limit::closed(-2e3, 2e3, "mm", "a light in the cell"),
            )?;
            Limit::closed(0.0, 10.0, "", "relative to the ring light")
                .check(&format!("{a}.lights[{i}].intensity"), l.intensity)?;
        }
        Ok(())
    }

    /// The Blinn-Phong exponent of the extra lights' highlights.
    pub(super) fn shininess(&self) -> f64 {
        let r = if self.roughness > 0.0 {
            self.roughness
        } else {
            0.3
        };
        (2.0 / (r * r) - 2.0).clamp(1.0, 5000.0)
    }
}

/// A scratch on the plate: a segment, its half width and how much it darkens, metres.
#[derive(Debug, Clone, Copy)]
struct Scratch {
    a: [f64; 2],
    b: [f64; 2],
    half_width: f64,
    depth: f64,
}

/// A stain: a Gaussian blob of the albedo, centre and radius in metres.
#[derive(Debug, Clone, Copy)]
struct Stain {
    centre: [f64; 2],
    radius: f64,
    strength: f64,
}

/// A plate's photograph as luminance over its mean, row-major.
#[derive(Debug)]
pub(super) struct Photo {
    width: usize,
    height: usize,
    relative: Vec<f32>,
}

/// The photographs read in this process, by path: each is read and decoded once, however many
/// cameras (one per simulated cell, so per episode) use it.
fn photo(path: &Path) -> Result<Arc<Photo>, SimError> {
    static PHOTOS: OnceLock<Mutex<HashMap<PathBuf, Arc<Photo>>>> = OnceLock::new();
    let cache = PHOTOS.get_or_init(Mutex::default);
    if let Some(p) = cache.lock().ok().and_then(|c| c.get(path).cloned()) {
        return Ok(p);
    }
    let bad = |source| SimError::Photo {
        path: path.display().to_string(),
        source,
    };
    let img = tenon_camera::decode::read_gray(path).map_err(bad)?;
    let n = img.pixels.len().max(1) as f64;
    let mean = img.pixels.iter().map(|&v| f64::from(v)).sum::<f64>() / n;
    if mean < 1.0 {
        return Err(SimError::Config {
            field: "camera.appearance.plate_texture".into(),
            value: mean,
            reason: format!(
                "{} is black: no luminance to modulate the albedo with",
                path.display()
            ),
        });
    }
    let relative = img
        .pixels
        .iter()
        .map(|&v| (f64::from(v) / mean) as f32)
        .collect();
    let photo = Arc::new(Photo {
        width: img.width,
        height: img.height,
        relative,
    });
    if let Ok(mut c) = cache.lock() {
        c.insert(path.to_owned(), photo.clone());
    }
    Ok(photo)
}

impl Photo {
    /// The relative luminance at plate point `(x, y)` (metres from the hole's centre), the
    /// photograph covering `width_m` and tiled beyond, sampled bilinearly.
    fn at(&self, x: f64, y: f64, width_m: f64) -> f64 {
        let (w, h) = (self.width as f64, self.height as f64);
        // The image's scale is the same in both directions: `width_m` across its width.
        let scale = w / width_m;
        let u = (x * scale + 0.5 * w - 0.5).rem_euclid(w);
        let v = (-y * scale + 0.5 * h - 0.5).rem_euclid(h);
        let (u0, v0) = (u.floor(), v.floor());
        let (fu, fv) = (u - u0, v - v0);
        let (i0, j0) = (u0 as usize % self.width, v0 as usize % self.height);
        let (i1, j1) = ((i0 + 1) % self.width, (j0 + 1) % self.height);
        let p = |i: usize, j: usize| f64::from(self.relative[j * self.width + i]);
        let top = p(i0, j0) * (1.0 - fu) + p(i1, j0) * fu;
        let bottom = p(i0, j1) * (1.0 - fu) + p(i1, j1) * fu;
        top * (1.0 - fv) + bottom * fv
    }
}

/// The machining texture of one cell, drawn once from `texture_seed`, and the plate's
/// photograph when there is one.
#[derive(Debug, Clone)]
pub(super) struct Texture {
    strength: f64,
    /// The plate's photograph and the width of plate it covers, metres.
    photo: Option<(Arc<Photo>, f64)>,
    /// Direction of the plate's brushing (the grain runs along it), radians.
    grain_angle: f64,
    /// The grain's three wavelengths (metres), amplitudes and phases.
    grain: [(f64, f64, f64); 3],
    /// Phase of the turning marks around the hole, and of the peg's.
    ring_phase: [f64; 2],
    scratches: Vec<Scratch>,
    stains: Vec<Stain>,
}

/// Wavelength of the facing marks around the hole and on the peg, metres.
const RING_PERIOD_M: f64 = 0.5e-3;

/// Wavelength of the slow swell of the brushed grain along its direction, metres.
const GRAIN_SWELL_M: f64 = 6e-3;

/// How much of a pattern of wavelength `l` survives a pixel that sees `footprint` of the
/// surface (both metres): a real pixel averages what it sees, so detail finer than it fades
/// instead of aliasing into moire.
fn band(l: f64, footprint: f64) -> f64 {
    let x = footprint / l;
    (-2.0 * x * x).exp()
}

impl Texture {
    /// The texture of `appearance`, `None` when it has none (no pattern, no photograph).
    pub(super) fn new(appearance: &Appearance) -> Result<Option<Self>, SimError> {
        let photo = match &appearance.plate_texture {
            Some(path) => Some((photo(path)?, appearance.photo_width_m())),
            None => None,
        };
        if appearance.texture <= 0.0 && photo.is_none() {
            return Ok(None);
        }
        let mut rng = Rng::derive(appearance.texture_seed, "camera-texture");
        let grain_angle = rng.uniform_range(0.0, std::f64::consts::PI);
        let grain = [(0.4e-3, 0.5), (0.9e-3, 0.3), (2.1e-3, 0.2)].map(|(l, a)| {
            (
                l * rng.uniform_range(0.8, 1.25),
                a,
                rng.uniform_range(0.0, std::f64::consts::TAU),
            )
        });
        let ring_phase = [
            rng.uniform_range(0.0, std::f64::consts::TAU),
            rng.uniform_range(0.0, std::f64::consts::TAU),
        ];
        let scratches = (0..12)
            .map(|_| {
                let a = [
                    rng.uniform_range(-25e-3, 25e-3),
                    rng.uniform_range(-25e-3, 25e-3),
                ];
                let len = rng.uniform_range(2e-3, 15e-3);
                let th = rng.uniform_range(0.0, std::f64::consts::TAU);
                Scratch {
                    a,
                    b: [a[0] + len * th.cos(), a[1] + len * th.sin()],
                    half_width: rng.uniform_range(0.03e-3, 0.08e-3),
                    depth: rng.uniform_range(0.3, 0.7),
                }
            })
            .collect();
        let stains = (0..5)
            .map(|_| Stain {
                centre: [
                    rng.uniform_range(-25e-3, 25e-3),
                    rng.uniform_range(-25e-3, 25e-3),
                ],
                radius: rng.uniform_range(2e-3, 8e-3),
                strength: rng.uniform_range(-0.5, 0.3),
            })
            .collect();
        Ok(Some(Self {
            strength: appearance.texture,
            photo,
            grain_angle,
            grain,
            ring_phase,
            scratches,
            stains,
        }))
    }

    /// The plate's albedo factor at `p` (hole frame, metres), seen by a pixel of `footprint`
    /// metres: grain, facing marks around the hole, scratches and stains.
    pub(super) fn plate(&self, p: &Vector3<f64>, footprint: f64) -> f64 {
        let photo = self
            .photo
            .as_ref()
            .map_or(1.0, |(photo, width)| photo.at(p.x, p.y, *width).max(0.05));
        if self.strength <= 0.0 {
            // A photograph alone: no pattern to evaluate.
            return photo;
        }
        let (s, c) = self.grain_angle.sin_cos();
        let (along, across) = (p.x * c + p.y * s, -p.x * s + p.y * c);
        let swell = 1.0 + 0.5 * (std::f64::consts::TAU * along / GRAIN_SWELL_M).sin();
        let grain: f64 = self
            .grain
            .iter()
            .map(|(l, a, ph)| {
                a * band(*l, footprint) * (std::f64::consts::TAU * across / l + ph).sin()
            })
            .sum();
        let rho = p.x.hypot(p.y);
        let rings = band(RING_PERIOD_M, footprint)
            * (std::f64::consts::TAU * rho / RING_PERIOD_M + self.ring_phase[0]).sin();
        let mut pattern = 0.5 * swell * grain + 0.2 * rings;
        for sc in &self.scratches {
            // A scratch narrower than the pixel darkens it by the share it covers.
            let half = sc.half_width.max(0.5 * footprint);
            let reach = 2.0 * half;
            // Most points are far from every scratch: its box rejects them cheaply.
            if p.x < sc.a[0].min(sc.b[0]) - reach
                || p.x > sc.a[0].max(sc.b[0]) + reach
                || p.y < sc.a[1].min(sc.b[1]) - reach
                || p.y > sc.a[1].max(sc.b[1]) + reach
            {
                continue;
            }
            let d2 = segment_distance2([p.x, p.y], sc.a, sc.b);
            if d2 < reach * reach {
                let depth = sc.depth * sc.half_width / half;
                pattern -= depth * (-d2 / (half * half)).exp();
            }
        }
        for st in &self.stains {
            let (dx, dy) = (p.x - st.centre[0], p.y - st.centre[1]);
            let r2 = (dx * dx + dy * dy) / (st.radius * st.radius);
            if r2 < 9.0 {
                pattern += st.strength * (-r2).exp();
            }
        }
        self.factor(pattern) * photo
    }

    /// The peg's albedo factor at `p` (peg frame, metres), seen by a pixel of `footprint`
    /// metres: turning marks along its length and a faint grain around it.
    pub(super) fn peg(&self, p: &Vector3<f64>, footprint: f64) -> f64 {
        let rings = band(RING_PERIOD_M, footprint)
            * (std::f64::consts::TAU * p.z / RING_PERIOD_M + self.ring_phase[1]).sin();
        let (l, a, ph) = self.grain[1];
        let around = p.y.atan2(p.x) * 10e-3;
        let grain = a * band(l, footprint) * (std::f64::consts::TAU * around / l + ph).sin();
        self.factor(0.6 * rings + 0.1 * grain)
    }

    fn factor(&self, pattern: f64) -> f64 {
        (1.0 + self.strength * pattern).max(0.1)
    }
}

/// Squared distance from `p` to the segment from `a` to `b`, in the plane.
fn segment_distance2(p: [f64; 2], a: [f64; 2], b: [f64; 2]) -> f64 {
    let (abx, aby) = (b[0] - a[0], b[1] - a[1]);
    let (apx, apy) = (p[0] - a[0], p[1] - a[1]);
    let len2 = abx * abx + aby * aby;
    let t = if len2 > 0.0 {
        ((apx * abx + apy * aby) / len2).clamp(0.0, 1.0)
    } else {
        0.0
    };
    let (dx, dy) = (apx - t * abx, apy - t * aby);
    dx * dx + dy * dy
}

/// One episode's draw of the mount and crop jitter: a shift and a turn of the camera (TCP
/// frame, metres and radians) and a shift of each crop corner (pixels).
pub(super) struct Jitter {
    pub(super) shift_m: Vector3<f64>,
    pub(super) turn_rad: Vector3<f64>,
    pub(super) corners_px: [[f64; 2]; 4],
}

impl Jitter {
    /// The draw of `appearance`'s ranges from `rng`.
    pub(super) fn draw(appearance: &Appearance, rng: &mut Rng) -> Self {
        let mut u = |h: f64| rng.uniform_range(-h, h);
        let (mm, deg, px) = (
            appearance.mount_jitter_mm * 1e-3,
            appearance.mount_jitter_deg.to_radians(),
            appearance.roi_jitter_px,
        );
        let shift_m = Vector3::new(u(mm), u(mm), u(mm));
        let turn_rad = Vector3::new(u(deg), u(deg), u(deg));
        let corners_px = std::array::from_fn(|_| [u(px), u(px)]);
        Self {
            shift_m,
            turn_rad,
            corners_px,
        }
    }
}
