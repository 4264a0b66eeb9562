//! The eye-in-hand camera: a pinhole camera fixed to the gripper, ray casting the plate with its
//! hole, the peg and the gripper's three fingers.
//!
//! Surfaces are smooth gray metal as the paper describes them: a little diffuse light from a
//! ring light around the lens, a specular glint, and a reflection of the room (bright overhead,
//! dark below). No markers. Inside the hole the walls fall into shadow with depth, and a through
//! hole shows black below. Because the camera looks from one side, a peg offset toward the
//! camera hides the hole: the paper's blind spot, which AASM works around.
//!
//! The agent sees a 100x100 grayscale crop. The crop's region of interest (ROI) is given by four
//! points in the full frame. [`Camera::render_roi`] casts one ray through each output pixel's
//! position inside that quadrilateral (what cropping the full frame there would sample), then
//! applies the seeded exposure, noise and blur, and quantises to `u8`. [`Camera::render_full`]
//! renders the whole frame, for `tenon render`.

use nalgebra::{Matrix3, Rotation3, Vector3};
use serde::{Deserialize, Serialize};
use tenon_core::geometry::{HoleDepth, HoleShape, PegShape};
use tenon_core::{Pose, Rng};

use crate::error::SimError;
use crate::sim::ContactSim;
use tenon_core::check::{Limit, check_all, check_each};
use tenon_core::image::{GrayImage, ROI_SIZE, check_quad, pixel_centre};

/// Largest radiance spread (full scale 1) among a pixel's four neighbours for which the
/// adaptive renderer takes their mean instead of tracing it: about 8 grey levels (the mean of
/// smooth shading errs by far less; a test holds it within 3 levels of tracing).
const INTERPOLATE_SPREAD: f64 = 0.03;

/// Stride of the grid [`Camera::render_roi`] traces first (a power of two).
const COARSE_STRIDE: usize = 4;

/// Camera settings, in millimetres, degrees and pixels.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraConfig {
    /// Full frame width and height, pixels. Default `[640, 480]`.
    pub resolution_px: [u32; 2],
    /// Focal length, pixels (both axes). Default 560 (about 60 deg horizontal field of view).
    pub focal_px: f64,
    /// Camera position in the TCP frame, mm. Default `[0, -55, 5]`: beside the gripper.
    pub position_in_tcp_mm: [f64; 3],
    /// Point the optical axis passes through, TCP frame, mm. Default `[0, 0, 45]`: just below
    /// the peg's tip (the TCP's z points down the tool).
    pub look_at_in_tcp_mm: [f64; 3],
    /// The four ROI corners in the full frame (pixels, clockwise from top left); absent: the
    /// projection of a square of side `roi_side_mm` around the tool axis on the plate, with
    /// the plate `roi_plane_below_tip_mm` below the peg's tip.
    pub roi_px: Option<[[f64; 2]; 4]>,
    /// Side of the default ROI's square on the plate, mm. Default 30.
    pub roi_side_mm: f64,
    /// Height of the peg's tip above the plate that the default ROI is framed for, mm.
    /// Default 1 (the task's start height).
    pub roi_plane_below_tip_mm: f64,
    /// Half-range of the per-episode exposure gain: the gain is drawn in `1 +- this`. Default 0.15.
    pub exposure_jitter: f64,
    /// Standard deviation of per-pixel noise, in full-scale units. Default 0.01.
    pub noise: f64,
    /// Standard deviation of the Gaussian blur of the crop, pixels; 0 turns it off. Default 0.6.
    pub blur_px: f64,
}

impl Default for CameraConfig {
    fn default() -> Self {
        Self {
            resolution_px: [640, 480],
            focal_px: 560.0,
            position_in_tcp_mm: [0.0, -55.0, 5.0],
            look_at_in_tcp_mm: [0.0, 0.0, 45.0],
            roi_px: None,
            roi_side_mm: 30.0,
            roi_plane_below_tip_mm: 1.0,
            exposure_jitter: 0.15,
            noise: 0.01,
            blur_px: 0.6,
        }
    }
}

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Material {
    Plate,
    Bore,
    Peg,
    Finger,
}

#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    normal: Vector3<f64>,
    material: Material,
    /// Depth below the plate's top surface, metres (0 above it).
    depth_m: f64,
}

/// One finger of the three-finger gripper: a box in the TCP frame.
#[derive(Debug, Clone, Copy)]
struct Finger {
    centre_in_tcp: Vector3<f64>,
    /// Rotates finger-box coordinates into the TCP frame.
    tcp_from_box: Matrix3<f64>,
    half: Vector3<f64>,
}

/// The camera of one simulator set-up.
#[derive(Debug, Clone)]
pub struct Camera {
    cfg: CameraConfig,
    tcp_from_camera: Pose,
    roi_px: [[f64; 2]; 4],
    fingers: [Finger; 3],
    gain: f64,
    rng: Rng,
    /// Unit ray directions (camera frame) through the ROI's output pixels: fixed, since the
    /// ROI is fixed in the image.
    roi_rays: Vec<Vector3<f64>>,
}

fn mm(v: [f64; 3]) -> Vector3<f64> {
    Vector3::from(v) * 1e-3
}

/// Smallest `t > 0` where the ray `o + t d` meets the box `|p| <= half` (slab method), with the
/// face normal.
fn ray_box(o: &Vector3<f64>, d: &Vector3<f64>, half: &Vector3<f64>) -> Option<(f64, Vector3<f64>)> {
    let (mut t0, mut t1) = (f64::NEG_INFINITY, f64::INFINITY);
    let mut axis = 0;
    for i in 0..3 {
        if d[i].abs() < 1e-15 {
            if o[i].abs() > half[i] {
                return None;
            }
            continue;
        }
        let (a, b) = ((-half[i] - o[i]) / d[i], (half[i] - o[i]) / d[i]);
        let (near, far) = if a < b { (a, b) } else { (b, a) };
        if near > t0 {
            t0 = near;
            axis = i;
        }
        t1 = t1.min(far);
        if t0 > t1 {
            return None;
        }
    }
    if t0 <= 1e-9 {
        return None;
    }
    let mut n = Vector3::zeros();
    n[axis] = -d[axis].signum();
    Some((t0, n))
}

/// Keeps the nearer of two hits.
fn keep(best: &mut Option<Hit>, hit: Hit) {
    if best.is_none_or(|b| hit.t < b.t) {
        *best = Some(hit);
    }
}

/// [`keep`] for a hit inside the hole (chamfer, wall or floor) at `depth_m` below the top.
fn keep_bore(best: &mut Option<Hit>, t: f64, normal: Vector3<f64>, depth_m: f64) {
    keep(
        best,
        Hit {
            t,
            normal,
            material: Material::Bore,
            depth_m,
        },
    );
}

/// A bounding sphere seen from a fixed ray origin: the offset to its centre, that offset's
/// squared length, and the squared radius.
#[derive(Debug, Clone, Copy)]
struct Bound {
    offset: Vector3<f64>,
    offset2: f64,
    r2: f64,
}

impl Bound {
    fn new(origin: &Vector3<f64>, centre: &Vector3<f64>, r2: f64) -> Self {
        let offset = centre - origin;
        Self {
            offset,
            offset2: offset.norm_squared(),
            r2,
        }
    }

    /// Whether a ray from the origin along unit `d` passes within the sphere.
    fn meets(&self, d: &Vector3<f64>) -> bool {
        let along = self.offset.dot(d);
        self.offset2 - along * along <= self.r2 && (along >= 0.0 || self.offset2 <= self.r2)
    }

    /// The same test for a ray from another origin.
    fn meets_from(&self, origin_shift: &Vector3<f64>, d: &Vector3<f64>) -> bool {
        Bound::new(origin_shift, &self.offset, self.r2).meets(d)
    }
}

/// The smaller root of `a t^2 + 2 b t + c = 0` (`a > 0`), with one division.
fn near_root(a: f64, b: f64, c: f64) -> Option<f64> {
    if a < 1e-300 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    Some((-b - disc.sqrt()) / a)
}

/// Roots of `a t^2 + 2 b t + c = 0`, ascending.
fn quadratic(a: f64, b: f64, c: f64) -> Option<(f64, f64)> {
    if a.abs() < 1e-300 {
        return None;
    }
    let disc = b * b - a * c;
    if disc < 0.0 {
        return None;
    }
    let s = disc.sqrt();
    let (r0, r1) = ((-b - s) / a, (-b + s) / a);
    Some(if r0 < r1 { (r0, r1) } else { (r1, r0) })
}

impl Camera {
    /// A camera for a simulator set-up, with its per-episode draws (exposure, noise) from `seed`.
    pub fn new(cfg: &CameraConfig, sim: &ContactSim, seed: u64) -> Result<Self, SimError> {
        let bad = |field: &str, value: f64| SimError::Config {
            field: format!("camera.{field}"),
            value,
            reason: "out of range".into(),
        };
        let [w, h] = cfg.resolution_px;
        check_all(&[
            (
                "camera.resolution_px[0]",
                f64::from(w),
                Limit::closed(16.0, 8192.0, "px", "a sensor of 16 to 8192 pixels a side"),
            ),
            (
                "camera.resolution_px[1]",
                f64::from(h),
                Limit::closed(16.0, 8192.0, "px", "a sensor of 16 to 8192 pixels a side"),
            ),
            (
                "camera.focal_px",
                cfg.focal_px,
                Limit::above(1.0, 1e6, "px", "a pinhole focal length in pixels"),
            ),
            (
                "camera.exposure_jitter",
                cfg.exposure_jitter,
                Limit {
                    max_open: true,
                    ..Limit::closed(0.0, 1.0, "", "a relative exposure change under 100%")
                },
            ),
            (
                "camera.noise",
                cfg.noise,
                Limit::closed(0.0, 10.0, "", "noise relative to the nominal"),
            ),
            (
                "camera.blur_px",
                cfg.blur_px,
                Limit::closed(0.0, 10.0, "px", "a blur radius within the 100-pixel view"),
            ),
        ])?;
        check_each(
            "camera.position_in_tcp_mm",
            &cfg.position_in_tcp_mm,
            Limit::closed(-1e3, 1e3, "mm", "a camera on the gripper"),
        )?;
        check_each(
            "camera.look_at_in_tcp_mm",
            &cfg.look_at_in_tcp_mm,
            Limit::closed(-1e3, 1e3, "mm", "a point in front of the gripper"),
        )?;
        let eye = mm(cfg.position_in_tcp_mm);
        let target = mm(cfg.look_at_in_tcp_mm);
        let z = target - eye;
        if !eye.iter().chain(target.iter()).all(|v| v.is_finite()) || z.norm() < 1e-6 {
            return Err(bad("look_at_in_tcp_mm", z.norm()));
        }
        let z = z.normalize();
        // Image "up" is toward the wrist (the TCP's -z); OpenCV axes: x right, y down, z ahead.
        let up = -Vector3::z();
        let y = (-up + z * up.dot(&z))
            .try_normalize(1e-9)
            .ok_or_else(|| bad("look_at_in_tcp_mm", 0.0))?;
        let x = y.cross(&z);
        let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
        let tcp_from_camera = Pose::new(eye, nalgebra::UnitQuaternion::from_rotation_matrix(&rot));
        let peg = &sim.params().geometry.peg;
        let r = peg.max_radius_m();
        let top_in_tcp =
            sim.params()
                .tcp_from_peg
                .transform_point(&Vector3::new(0.0, 0.0, peg.length_m));
        let fingers = std::array::from_fn(|k| {
            let a = std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::TAU / 3.0;
            let radial = Vector3::new(a.cos(), a.sin(), 0.0);
            let tangential = Vector3::new(-a.sin(), a.cos(), 0.0);
            Finger {
                // Each finger clamps the top 12 mm of the peg and reaches 10 mm above it.
                centre_in_tcp: top_in_tcp + radial * (r + 3e-3) + Vector3::new(0.0, 0.0, 1e-3),
                tcp_from_box: Matrix3::from_columns(&[radial, tangential, Vector3::z()]),
                half: Vector3::new(3e-3, 5e-3, 11e-3),
            }
        });
        let mut cam = Self {
            cfg: cfg.clone(),
            tcp_from_camera,
            roi_px: [[0.0; 2]; 4],
            fingers,
            gain: 1.0,
            rng: Rng::derive(seed, "camera"),
            roi_rays: Vec::new(),
        };
        cam.roi_px = match cfg.roi_px {
            Some(q) => {
                if !q.iter().flatten().all(|v| v.is_finite()) {
                    return Err(bad("roi_px", f64::NAN));
                }
                check_quad(&q)?;
                q
            }
            None => cam.default_roi(sim)?,
        };
        cam.roi_rays = (0..ROI_SIZE * ROI_SIZE)
            .map(|k| {
                let [px, py] = cam.roi_point(k % ROI_SIZE, k / ROI_SIZE);
                cam.pixel_ray(px, py)
            })
            .collect();
        cam.begin_episode();
        Ok(cam)
    }

    /// The ROI corners in the full frame, pixels.
    pub fn roi_px(&self) -> [[f64; 2]; 4] {
        self.roi_px
    }

    /// Pose of the camera (OpenCV axes) in the TCP frame.
    pub fn tcp_from_camera(&self) -> Pose {
        self.tcp_from_camera
    }

    /// Draws this episode's exposure gain.
    pub fn begin_episode(&mut self) {
        let j = self.cfg.exposure_jitter;
        self.gain = self.rng.uniform_range(1.0 - j, 1.0 + j);
    }

    /// Projects a point given in the TCP frame to pixels, if in front of the camera.
    fn project(&self, p_in_tcp: &Vector3<f64>) -> Option<[f64; 2]> {
        let c = self.tcp_from_camera.inverse().transform_point(p_in_tcp);
        if c.z <= 1e-6 {
            return None;
        }
        let [w, h] = self.cfg.resolution_px;
        Some([
            self.cfg.focal_px * c.x / c.z + 0.5 * f64::from(w),
            self.cfg.focal_px * c.y / c.z + 0.5 * f64::from(h),
        ])
    }

    /// The projection of a square around the tool axis on a plane normal to it, the plate as
    /// the camera sees it when the peg's tip is `roi_plane_below_tip_mm` above the plate. The
    /// camera rides on the gripper, so this quadrilateral is fixed in the image.
    fn default_roi(&self, sim: &ContactSim) -> Result<[[f64; 2]; 4], SimError> {
        let tip_in_tcp = sim.params().tcp_from_peg.translation_m;
        let plane = tip_in_tcp + Vector3::new(0.0, 0.0, self.cfg.roi_plane_below_tip_mm * 1e-3);
        let s = 0.5 * self.cfg.roi_side_mm * 1e-3;
        // Clockwise from top left in the image: the image's top is away from the camera.
        let corners = [[-s, s], [s, s], [s, -s], [-s, -s]];
        let mut out = [[0.0; 2]; 4];
        for (o, [dx, dy]) in out.iter_mut().zip(corners) {
            *o = self
                .project(&(plane + Vector3::new(dx, dy, 0.0)))
                .ok_or_else(|| SimError::Config {
                    field: "camera.roi_px".into(),
                    value: f64::NAN,
                    reason: "the default region of interest is behind the camera; give roi_px"
                        .into(),
                })?;
        }
        Ok(out)
    }

    /// Unit direction (camera frame) of the ray through full-frame pixel `(px, py)`.
    fn pixel_ray(&self, px: f64, py: f64) -> Vector3<f64> {
        let [w, h] = self.cfg.resolution_px;
        let f = self.cfg.focal_px;
        Vector3::new(
            (px - 0.5 * f64::from(w)) / f,
            (py - 0.5 * f64::from(h)) / f,
            1.0,
        )
        .normalize()
    }

    /// The full frame's pixel position of ROI output pixel `(i, j)` (bilinear in the quad).
    /// The same mapping a real frame's crop uses ([`crate::roi`]).
    fn roi_point(&self, i: usize, j: usize) -> [f64; 2] {
        pixel_centre(&self.roi_px, i, j, ROI_SIZE)
    }

    /// The agent's 100x100 image of the simulator's current state.
    pub fn render_roi(&mut self, sim: &ContactSim) -> GrayImage {
        let scene = Scene::new(self, sim);
        let n = ROI_SIZE;
        // Adaptive subsampling, coarse to fine: trace the pixels on a grid of stride
        // COARSE_STRIDE; then, at each level `s` (half the last stride, down to 1), fill the
        // pixels at odd multiples of `s` in both coordinates from their four diagonal
        // neighbours `s` away, then those at an odd multiple in one coordinate from their four
        // axis neighbours. A pixel whose neighbours all saw the same surface with nearly the
        // same radiance (within INTERPOLATE_SPREAD) takes their mean; where surfaces meet or
        // shading changes fast (an edge, a glint, the hole's shadow), it is traced. The pixels
        // of one pass depend only on earlier passes: each pass first interpolates what it can,
        // then traces the rest.
        let mut img = vec![0.0f64; n * n];
        let mut surface = vec![0u8; n * n];
        for j in (0..n).step_by(COARSE_STRIDE) {
            for i in (0..n).step_by(COARSE_STRIDE) {
                (img[j * n + i], surface[j * n + i]) =
                    scene.radiance_and_surface(&self.roi_rays[j * n + i]);
            }
        }
        let mut to_trace = Vec::with_capacity(n * n / 2);
        let mut s = COARSE_STRIDE / 2;
        while s >= 1 {
            let o = s as isize;
            for (offsets, first_column) in [
                ([(-o, -o), (o, -o), (-o, o), (o, o)], [None, Some(s)]),
                ([(-o, 0), (o, 0), (0, -o), (0, o)], [Some(s), Some(0)]),
            ] {
                to_trace.clear();
                for j in (0..n).step_by(s) {
                    // Which columns of row j this pass fills, if any.
                    let Some(start) = first_column[(j / s) % 2] else {
                        continue;
                    };
                    for i in (start..n).step_by(2 * s) {
                        let k = j * n + i;
                        let found = if i >= s && j >= s && i + s < n && j + s < n {
                            interpolate4(
                                &img,
                                &surface,
                                offsets.map(|(di, dj)| k.wrapping_add_signed(di + dj * n as isize)),
                            )
                        } else {
                            interpolate_edge(&img, &surface, n, i, j, &offsets)
                        };
                        match found {
                            Some(v) => (img[k], surface[k]) = v,
                            None => to_trace.push(k),
                        }
                    }
                }
                for &k in &to_trace {
                    (img[k], surface[k]) = scene.radiance_and_surface(&self.roi_rays[k]);
                }
            }
            s /= 2;
        }
        self.finish(img, ROI_SIZE, ROI_SIZE)
    }

    /// The agent's view with every pixel traced (no interpolation), for tests.
    #[cfg(test)]
    fn render_roi_exact(&mut self, sim: &ContactSim) -> GrayImage {
        let scene = Scene::new(self, sim);
        let img = self
            .roi_rays
            .iter()
            .map(|d| scene.radiance_along(d))
            .collect();
        self.finish(img, ROI_SIZE, ROI_SIZE)
    }

    /// The whole frame (noise and blur included), for inspection.
    pub fn render_full(&mut self, sim: &ContactSim) -> GrayImage {
        let scene = Scene::new(self, sim);
        let [w, h] = self.cfg.resolution_px.map(|v| v as usize);
        let mut img = vec![0.0f64; w * h];
        for y in 0..h {
            for x in 0..w {
                img[y * w + x] = scene.radiance_at(x as f64 + 0.5, y as f64 + 0.5);
            }
        }
        self.finish(img, w, h)
    }

    /// Exposure, noise, blur, quantisation.
    fn finish(&mut self, img: Vec<f64>, w: usize, h: usize) -> GrayImage {
        // Per-pixel noise: the sum of four uniform 8-bit draws (Irwin-Hall, close to Gaussian),
        // scaled to the configured standard deviation; one random word serves two pixels. From
        // here on single precision is plenty for 8-bit output, and twice as many lanes for the
        // blur.
        let sum_std = (4.0 * (256.0f64 * 256.0 - 1.0) / 12.0).sqrt();
        let scale = (self.cfg.noise / sum_std) as f32;
        let gain = self.gain;
        let mut img: Vec<f32> = img.iter().map(|v| (v * gain) as f32).collect();
        for pair in img.chunks_mut(2) {
            let r = self.rng.next_u64();
            // Bytes summed pairwise in four 16-bit lanes, then in two 32-bit lanes: one sum of
            // four bytes per pixel.
            let twos = (r & 0x00FF_00FF_00FF_00FF) + ((r >> 8) & 0x00FF_00FF_00FF_00FF);
            let fours = (twos & 0x0000_FFFF_0000_FFFF) + ((twos >> 16) & 0x0000_FFFF_0000_FFFF);
            let sums = [fours & 0xFFFF_FFFF, fours >> 32];
            for (v, sum) in pair.iter_mut().zip(sums) {
                *v += (sum as i32 - 510) as f32 * scale;
            }
        }
        if self.cfg.blur_px > 0.0 {
            img = blur(&img, w, h, self.cfg.blur_px);
        }
        GrayImage {
            width: w,
            height: h,
            pixels: img
                .iter()
                .map(|v| (v.clamp(0.0, 1.0) * 255.0 + 0.5) as u8)
                .collect(),
        }
    }
}

/// The mean of four traced neighbours `nb` and their surface, if they all saw the same surface
/// within INTERPOLATE_SPREAD of each other.
#[inline]
fn interpolate4(img: &[f64], surface: &[u8], nb: [usize; 4]) -> Option<(f64, u8)> {
    let s = surface[nb[0]];
    if nb[1..].iter().any(|&m| surface[m] != s) {
        return None;
    }
    let [a, b, c, d] = nb.map(|m| img[m]);
    // Radiance is never NaN: plain comparisons (one instruction each) give what f64::min and
    // f64::max would.
    let (min, max) = (
        |x: f64, y: f64| if x < y { x } else { y },
        |x: f64, y: f64| if x > y { x } else { y },
    );
    let lo = min(min(a, b), min(c, d));
    let hi = max(max(a, b), max(c, d));
    (hi - lo <= INTERPOLATE_SPREAD).then_some((((a + b) + (c + d)) * 0.25, s))
}

/// [`interpolate4`] for pixel `(i, j)` on the border of the `n`x`n` grid: from the neighbours
/// at `offsets` inside it, at least three.
fn interpolate_edge(
    img: &[f64],
    surface: &[u8],
    n: usize,
    i: usize,
    j: usize,
    offsets: &[(isize, isize); 4],
) -> Option<(f64, u8)> {
    let mut nb = [0usize; 4];
    let mut len = 0;
    for &(di, dj) in offsets {
        if let (Some(x), Some(y)) = (i.checked_add_signed(di), j.checked_add_signed(dj))
            && x < n
            && y < n
        {
            nb[len] = y * n + x;
            len += 1;
        }
    }
    let inside = &nb[..len];
    let s = surface[*inside.first()?];
    if inside.len() < 3 || inside.iter().any(|&m| surface[m] != s) {
        return None;
    }
    let values = inside.iter().map(|&m| img[m]);
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.clone().fold(f64::NEG_INFINITY, f64::max);
    (hi - lo <= INTERPOLATE_SPREAD).then(|| (values.sum::<f64>() / inside.len() as f64, s))
}

/// Separable Gaussian blur with clamped edges.
fn blur(img: &[f32], w: usize, h: usize, sigma: f64) -> Vec<f32> {
    // Two standard deviations hold 95% of the kernel's weight; the rest is below one grey level.
    let radius = ((2.0 * sigma).ceil() as usize).min(w.min(h) / 2).max(1);
    let kernel: Vec<f64> = (0..=2 * radius)
        .map(|k| {
            let o = k as f64 - radius as f64;
            (-(o * o) / (2.0 * sigma * sigma)).exp()
        })
        .collect();
    let norm: f64 = kernel.iter().sum();
    let kernel: Vec<f32> = kernel.iter().map(|k| (k / norm) as f32).collect();
    // Along rows, then along columns; each tap is one pass over a contiguous row, which the
    // compiler vectorises.
    let mut rows = vec![0.0; w * h];
    let mut padded = vec![0.0; w + 2 * radius];
    for (row, out) in img.chunks_exact(w).zip(rows.chunks_exact_mut(w)) {
        padded[radius..radius + w].copy_from_slice(row);
        padded[..radius].fill(row[0]);
        padded[radius + w..].fill(row[w - 1]);
        for (k, kv) in kernel.iter().enumerate() {
            for (o, p) in out.iter_mut().zip(&padded[k..k + w]) {
                *o += kv * p;
            }
        }
    }
    let mut out = vec![0.0; w * h];
    for (y, out_row) in out.chunks_exact_mut(w).enumerate() {
        for (k, kv) in kernel.iter().enumerate() {
            let src = (y + k).saturating_sub(radius).min(h - 1);
            for (o, p) in out_row.iter_mut().zip(&rows[src * w..(src + 1) * w]) {
                *o += kv * p;
            }
        }
    }
    out
}

/// A finger in the hole frame: centre, `hole_from_box` rotation, half sizes, bounding sphere
/// seen from the camera.
type PlacedFinger = (Vector3<f64>, Matrix3<f64>, Vector3<f64>, Bound);

/// The scene in the hole frame for one frame.
struct Scene<'a> {
    cam: &'a Camera,
    eye: Vector3<f64>,
    hole_from_camera: Matrix3<f64>,
    /// The peg frame from the hole frame as a matrix and translation, and its inverse rotation.
    peg_rot: Matrix3<f64>,
    peg_trans: Vector3<f64>,
    hole_rot_from_peg: Matrix3<f64>,
    /// Bounding sphere of the peg (centre, squared radius), hole frame.
    /// The peg's bounding sphere seen from the camera.
    peg_bound: Bound,
    /// The camera's position in the peg frame.
    eye_in_peg: Vector3<f64>,
    /// The fingers in the hole frame.
    fingers: [PlacedFinger; 3],
    peg: PegShape,
    peg_length: f64,
    hole: HoleShape,
    bottom: Option<f64>,
    thickness: f64,
    half_width: f64,
    /// Round hole's chamfer width and depth (zero without one), metres.
    chamfer: (f64, f64),
}

impl<'a> Scene<'a> {
    fn new(cam: &'a Camera, sim: &ContactSim) -> Self {
        let hole_from_tcp = sim.base_from_hole().inverse() * sim.base_from_tcp();
        let hole_from_camera = hole_from_tcp * cam.tcp_from_camera;
        let g = &sim.params().geometry;
        let hole_from_peg = sim.hole_from_peg();
        let peg_from_hole = hole_from_peg.inverse();
        let half_l = 0.5 * g.peg.length_m;
        let peg_centre = hole_from_peg.transform_point(&Vector3::new(0.0, 0.0, half_l));
        let peg_r2 = half_l * half_l + g.peg.max_radius_m().powi(2);
        let tcp_rot = hole_from_tcp.rotation_matrix();
        let eye = hole_from_camera.translation_m;
        let fingers = cam.fingers.map(|f| {
            let centre = hole_from_tcp.transform_point(&f.centre_in_tcp);
            (
                centre,
                tcp_rot * f.tcp_from_box,
                f.half,
                Bound::new(&eye, &centre, f.half.norm_squared()),
            )
        });
        Scene {
            cam,
            eye: hole_from_camera.translation_m,
            hole_from_camera: hole_from_camera.rotation_matrix(),
            peg_rot: peg_from_hole.rotation_matrix(),
            peg_trans: peg_from_hole.translation_m,
            hole_rot_from_peg: hole_from_peg.rotation_matrix(),
            peg_bound: Bound::new(&hole_from_camera.translation_m, &peg_centre, peg_r2),
            eye_in_peg: peg_from_hole.transform_point(&hole_from_camera.translation_m),
            fingers,
            peg: g.peg.shape,
            peg_length: g.peg.length_m,
            hole: g.hole.shape,
            bottom: match g.hole.depth {
                HoleDepth::Blind { depth_m } => Some(depth_m),
                HoleDepth::Through => None,
            },
            thickness: g.hole.plate_thickness_m,
            half_width: g.hole.plate_half_width_m,
            chamfer: match g.hole.shape {
                HoleShape::Round {
                    chamfer: Some(c), ..
                } => (c.width_m, c.depth_m()),
                _ => (0.0, 0.0),
            },
        }
    }

    /// Radiance (full scale 1) seen through full-frame pixel `(px, py)`.
    fn radiance_at(&self, px: f64, py: f64) -> f64 {
        self.radiance_along(&self.cam.pixel_ray(px, py))
    }

    /// Radiance along the camera-frame unit direction `dir_cam`.
    fn radiance_along(&self, dir_cam: &Vector3<f64>) -> f64 {
        self.radiance_and_surface(dir_cam).0
    }

    /// Radiance along `dir_cam`, and which surface it came from (`Material as u8`, or 255 for
    /// none).
    fn radiance_and_surface(&self, dir_cam: &Vector3<f64>) -> (f64, u8) {
        let d = self.hole_from_camera * dir_cam;
        match self.trace(&self.eye, &d) {
            Some(hit) => (shade(&d, &hit), hit.material as u8),
            // Down the through hole, or off the plate onto the dark table.
            None => (0.02, u8::MAX),
        }
    }

    fn trace(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        self.trace_peg(o, d, &mut best);
        // The plate and its hole lie at or below the top plane: a peg hit before the ray reaches
        // that plane hides them.
        let plane_t = if d.z < 0.0 { -o.z / d.z } else { f64::INFINITY };
        if best.is_none_or(|b| b.t > plane_t) {
            self.trace_plate(o, d, &mut best);
        }
        for (c, r, half, bound) in &self.fingers {
            let meets = if *o == self.eye {
                bound.meets(d)
            } else {
                bound.meets_from(&(o - self.eye), d)
            };
            if !meets {
                continue;
            }
            let (ol, dl) = (r.transpose() * (o - c), r.transpose() * d);
            if let Some((t, n)) = ray_box(&ol, &dl, half) {
                keep(
                    &mut best,
                    Hit {
                        t,
                        normal: r * n,
                        material: Material::Finger,
                        depth_m: 0.0,
                    },
                );
            }
        }
        best
    }

    fn trace_plate(&self, o: &Vector3<f64>, d: &Vector3<f64>, best: &mut Option<Hit>) {
        let up = Vector3::z();
        let floor = self.bottom.unwrap_or(f64::INFINITY);
        // Top face.
        if d.z < 0.0 && o.z > 0.0 {
            let t = -o.z / d.z;
            let p = o + d * t;
            let in_plate = p.x.abs() <= self.half_width && p.y.abs() <= self.half_width;
            let in_mouth = match self.hole {
                HoleShape::Round { radius_m, .. } => {
                    let mouth = radius_m + self.chamfer.0;
                    p.x * p.x + p.y * p.y < mouth * mouth
                }
                HoleShape::Rectangular { half_x_m, half_y_m } => {
                    p.x.abs() < half_x_m && p.y.abs() < half_y_m
                }
            };
            if in_plate && !in_mouth {
                keep(
                    best,
                    Hit {
                        t,
                        normal: up,
                        material: Material::Plate,
                        depth_m: 0.0,
                    },
                );
                return;
            }
        }
        match self.hole {
            HoleShape::Round { radius_m, .. } => {
                let (w, h) = self.chamfer;
                // Chamfer cone rho = a + k z for -h <= z <= 0.
                if h > 0.0 {
                    let (a, k) = (radius_m + w, w / h);
                    let qa = d.x * d.x + d.y * d.y - k * k * d.z * d.z;
                    let qb = o.x * d.x + o.y * d.y - k * (a + k * o.z) * d.z;
                    let qc = o.x * o.x + o.y * o.y - (a + k * o.z).powi(2);
                    if let Some((t0, t1)) = quadratic(qa, qb, qc) {
                        for t in [t0, t1] {
                            let p = o + d * t;
                            if t > 1e-9 && p.z <= 0.0 && p.z >= -h && a + k * p.z >= 0.0 {
                                let rho = (p.x * p.x + p.y * p.y).sqrt().max(1e-12);
                                let n = Vector3::new(-p.x / rho, -p.y / rho, k).normalize();
                                keep_bore(best, t, n, -p.z);
                                break;
                            }
                        }
                    }
                }
                // Bore wall, seen from inside.
                let qa = d.x * d.x + d.y * d.y;
                let qb = o.x * d.x + o.y * d.y;
                let qc = o.x * o.x + o.y * o.y - radius_m * radius_m;
                if let Some((_, t1)) = quadratic(qa, qb, qc) {
                    let p = o + d * t1;
                    if t1 > 1e-9 && p.z <= -h && p.z >= -self.thickness.min(floor) {
                        let n = Vector3::new(-p.x / radius_m, -p.y / radius_m, 0.0);
                        keep_bore(best, t1, n, -p.z);
                    }
                }
                self.floor_hit(o, d, |p| p.x * p.x + p.y * p.y <= radius_m * radius_m, best);
            }
            HoleShape::Rectangular { half_x_m, half_y_m } => {
                let depth = self.thickness.min(floor);
                // The four walls, seen from inside, and the floor of a blind hole.
                for (axis, half, other_half) in
                    [(0usize, half_x_m, half_y_m), (1, half_y_m, half_x_m)]
                {
                    if d[axis].abs() < 1e-15 {
                        continue;
                    }
                    for s in [-1.0, 1.0] {
                        let t = (s * half - o[axis]) / d[axis];
                        let p = o + d * t;
                        if t > 1e-9
                            && p[1 - axis].abs() <= other_half
                            && p.z <= 0.0
                            && p.z >= -depth
                        {
                            let mut n = Vector3::zeros();
                            n[axis] = -s;
                            keep_bore(best, t, n, -p.z);
                        }
                    }
                }
                self.floor_hit(
                    o,
                    d,
                    |p| p.x.abs() <= half_x_m && p.y.abs() <= half_y_m,
                    best,
                );
            }
        }
    }

    /// The floor of a blind hole, where `inside` says a point of its plane is within the hole.
    fn floor_hit(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        inside: impl Fn(&Vector3<f64>) -> bool,
        best: &mut Option<Hit>,
    ) {
        if let Some(depth) = self.bottom
            && d.z < 0.0
        {
            let t = (-depth - o.z) / d.z;
            let p = o + d * t;
            if t > 1e-9 && inside(&p) {
                keep_bore(best, t, Vector3::z(), depth);
            }
        }
    }

    fn trace_peg(&self, o: &Vector3<f64>, d: &Vector3<f64>, best: &mut Option<Hit>) {
        let meets = if *o == self.eye {
            self.peg_bound.meets(d)
        } else {
            self.peg_bound.meets_from(&(o - self.eye), d)
        };
        if !meets {
            return;
        }
        // Every ray leaves the camera: its origin in the peg frame is the frame's constant.
        let ol = if *o == self.eye {
            self.eye_in_peg
        } else {
            self.peg_rot * o + self.peg_trans
        };
        let dl = self.peg_rot * d;
        let hole_from_peg = self.hole_rot_from_peg;
        let l = self.peg_length;
        let found = match self.peg {
            PegShape::Rectangular { half_x_m, half_y_m } => {
                let c = Vector3::new(0.0, 0.0, 0.5 * l);
                ray_box(&(ol - c), &dl, &Vector3::new(half_x_m, half_y_m, 0.5 * l))
            }
            PegShape::Round { radius_m } => {
                let mut best: Option<(f64, Vector3<f64>)> = None;
                if let Some(t0) = near_root(
                    dl.x * dl.x + dl.y * dl.y,
                    ol.x * dl.x + ol.y * dl.y,
                    ol.x * ol.x + ol.y * ol.y - radius_m * radius_m,
                ) {
                    let p = ol + dl * t0;
                    if t0 > 1e-9 && (0.0..=l).contains(&p.z) {
                        best = Some((t0, Vector3::new(p.x, p.y, 0.0) / radius_m));
                    }
                }
                // A cap faces away from a viewpoint on the peg's side of its plane, where the
                // side hides it: test only caps the ray's origin is outside of.
                for (z, nz) in [(0.0, -1.0), (l, 1.0)] {
                    let outside = if nz < 0.0 { ol.z < z } else { ol.z > z };
                    if outside && dl.z.abs() > 1e-15 {
                        let t = (z - ol.z) / dl.z;
                        let p = ol + dl * t;
                        if t > 1e-9
                            && (p.x * p.x + p.y * p.y).sqrt() <= radius_m
                            && best.is_none_or(|b| t < b.0)
                        {
                            best = Some((t, Vector3::new(0.0, 0.0, nz)));
                        }
                    }
                }
                best
            }
        };
        if let Some((t, n)) = found {
            let p = o + d * t;
            keep(
                best,
                Hit {
                    t,
                    normal: hole_from_peg * n,
                    material: Material::Peg,
                    depth_m: (-p.z).max(0.0),
                },
            );
        }
    }
}

/// Metal under a ring light at the lens, reflecting a room lit from above.
fn shade(d: &Vector3<f64>, hit: &Hit) -> f64 {
    let mut n = hit.normal;
    if n.dot(d) > 0.0 {
        n = -n;
    }
    let to_light = -d;
    let (albedo, specular, mirror) = match hit.material {
        Material::Plate | Material::Bore => (0.30, 0.45, 0.35),
        Material::Peg => (0.38, 0.50, 0.35),
        Material::Finger => (0.12, 0.10, 0.05),
    };
    let diffuse = n.dot(&to_light).max(0.0);
    let reflected = d - n * (2.0 * d.dot(&n));
    // x^40 by squaring: x^8 * x^32; below x = 0.7 it is under 1e-6 (a 4,000th of a grey
    // level), and most rays skip the chain of multiplications.
    let x = reflected.dot(&to_light);
    let glint = if x > 0.7 {
        let x8 = (x * x).powi(2).powi(2);
        x8 * x8.powi(2).powi(2)
    } else {
        0.0
    };
    let room = 0.15 + 0.7 * reflected.z.max(0.0).powi(3);
    let lit = albedo * (0.08 + 0.9 * diffuse) + specular * glint + mirror * room;
    // Light reaching into the hole falls off with depth.
    let occlusion = if hit.material == Material::Bore {
        (-hit.depth_m / 1.5e-3).exp()
    } else {
        1.0
    };
    lit * occlusion
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::SimConfig;

    fn sim_with_tip_at(x_mm: f64, y_mm: f64, z_mm: f64) -> ContactSim {
        let params = SimConfig::default().to_params().unwrap();
        let down =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let tcp = Pose::new(Vector3::new(x_mm, y_mm, z_mm + 40.0) * 1e-3, down);
        ContactSim::new(params, tcp).unwrap()
    }

    /// The default camera without noise, blur or exposure jitter.
    fn quiet() -> CameraConfig {
        CameraConfig {
            noise: 0.0,
            blur_px: 0.0,
            exposure_jitter: 0.0,
            ..Default::default()
        }
    }

    #[test]
    fn the_hole_is_dark_and_the_plate_is_lit() {
        let quiet = quiet();
        // With the peg well aside: a ray down the hole's axis sees darkness, beside it metal,
        // and a ray into the bore at an angle meets its wall.
        let far = sim_with_tip_at(0.0, 35.0, 5.0);
        let cam = Camera::new(&quiet, &far, 0).unwrap();
        let scene = Scene::new(&cam, &far);
        let down = Vector3::new(0.0, 0.0, -1.0);
        assert!(scene.trace(&Vector3::new(0.0, 0.0, 0.05), &down).is_none());
        let beside = scene.trace(&Vector3::new(-0.03, 0.0, 0.05), &down).unwrap();
        assert_eq!(beside.material, Material::Plate);
        assert!((beside.t - 0.05).abs() < 1e-12);
        let slanted = Vector3::new(1.0, 0.0, -1.0).normalize();
        let wall = scene
            .trace(&Vector3::new(0.0, 0.0, 0.001), &slanted)
            .unwrap();
        assert_eq!(wall.material, Material::Bore);
        assert!(shade(&slanted, &wall) < shade(&down, &beside));
        let sim = sim_with_tip_at(3.0, 0.0, 1.0);
        let mut cam = Camera::new(&quiet, &sim, 0).unwrap();
        let img = cam.render_roi(&sim);
        assert_eq!(img.pixels.len(), ROI_SIZE * ROI_SIZE);
        let black = img.black_pixels();
        // The hole beside the peg is dark; the rest of the crop is peg and plate.
        assert!(black > 300 && black < 5000, "black pixels {black}");
        let lit = img.pixels.iter().filter(|p| **p > 60).count();
        assert!(lit > 4000, "lit pixels {lit}");
    }

    #[test]
    fn the_peg_hides_the_hole_when_offset_toward_the_camera() {
        // The camera sits on the TCP's -y side, which is the hole frame's +y for a tool pointing
        // down. Offsetting the peg toward the camera puts it between camera and hole.
        let quiet = quiet();
        let count = |x: f64, y: f64| {
            let sim = sim_with_tip_at(x, y, 1.0);
            Camera::new(&quiet, &sim, 0)
                .unwrap()
                .render_roi(&sim)
                .black_pixels()
        };
        let toward = count(0.0, 4.0);
        let away = count(0.0, -4.0);
        assert!(
            away > 2 * toward.max(1),
            "toward the camera {toward}, away {away}"
        );
    }

    #[test]
    fn same_seed_same_image_and_noise_changes_it() {
        let sim = sim_with_tip_at(3.0, 0.0, 1.0);
        let a = Camera::new(&CameraConfig::default(), &sim, 5)
            .unwrap()
            .render_roi(&sim);
        let b = Camera::new(&CameraConfig::default(), &sim, 5)
            .unwrap()
            .render_roi(&sim);
        let c = Camera::new(&CameraConfig::default(), &sim, 6)
            .unwrap()
            .render_roi(&sim);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn roi_render_matches_the_full_frame_at_its_sample_points() {
        let sim = sim_with_tip_at(2.0, -1.0, 1.0);
        let quiet = quiet();
        let mut cam = Camera::new(&quiet, &sim, 0).unwrap();
        let full = cam.render_full(&sim);
        let roi = cam.render_roi(&sim);
        let mut close = 0;
        for j in (0..ROI_SIZE).step_by(7) {
            for i in (0..ROI_SIZE).step_by(7) {
                let [x, y] = cam.roi_point(i, j);
                let f = full.pixels[y.floor() as usize * full.width + x.floor() as usize];
                if (i32::from(f) - i32::from(roi.pixels[j * ROI_SIZE + i])).abs() <= 12 {
                    close += 1;
                }
            }
        }
        // Edges between surfaces differ by up to a pixel's offset; the rest agrees.
        assert!(close >= 190, "only {close} of 225 samples agree");
    }

    #[test]
    fn adaptive_interpolation_matches_tracing_every_pixel() {
        let quiet = quiet();
        // Every start the task uses (within 4 mm), on a 1 mm grid, at two heights; and the
        // peg inside the chamfer.
        let mut tips = vec![(0.3, 0.2, -0.5)];
        for x in -4..=4 {
            for y in -4..=4 {
                for z in [1.0, 0.2] {
                    tips.push((f64::from(x), f64::from(y), z));
                }
            }
        }
        for (x, y, z) in tips {
            let sim = sim_with_tip_at(x, y, z);
            let fast = Camera::new(&quiet, &sim, 0).unwrap().render_roi(&sim);
            let exact = Camera::new(&quiet, &sim, 0).unwrap().render_roi_exact(&sim);
            let worst = fast
                .pixels
                .iter()
                .zip(&exact.pixels)
                .map(|(a, b)| (i32::from(*a) - i32::from(*b)).abs())
                .max()
                .unwrap();
            assert!(
                worst <= 3,
                "({x}, {y}, {z}): a pixel differs by {worst} grey levels"
            );
            assert!(fast.black_pixels().abs_diff(exact.black_pixels()) <= 20);
        }
    }

    #[test]
    fn a_blind_hole_shows_its_dark_floor() {
        let mut cfg = SimConfig::default();
        cfg.geometry.blind_depth_mm = Some(12.0);
        let params = cfg.to_params().unwrap();
        let down =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let sim =
            ContactSim::new(params, Pose::new(Vector3::new(0.0, 0.035, 0.045), down)).unwrap();
        let cam = Camera::new(&CameraConfig::default(), &sim, 0).unwrap();
        let scene = Scene::new(&cam, &sim);
        let hit = scene
            .trace(&Vector3::new(0.0, 0.0, 0.05), &Vector3::new(0.0, 0.0, -1.0))
            .unwrap();
        assert_eq!(hit.material, Material::Bore);
        assert!((hit.t - 0.062).abs() < 1e-12 && (hit.depth_m - 0.012).abs() < 1e-12);
        assert!(shade(&Vector3::new(0.0, 0.0, -1.0), &hit) < 0.01);
    }

    #[test]
    fn noise_has_the_configured_standard_deviation() {
        let sim = sim_with_tip_at(0.0, 0.0, 5.0);
        for noise in [0.01, 0.03] {
            let cfg = CameraConfig {
                noise,
                blur_px: 0.0,
                ..Default::default()
            };
            let mut cam = Camera::new(&cfg, &sim, 3).unwrap();
            let level = 0.5 / cam.gain;
            let out = cam.finish(vec![level; 101 * 99], 101, 99);
            let values: Vec<f64> = out.pixels.iter().map(|&p| f64::from(p) / 255.0).collect();
            let mean = values.iter().sum::<f64>() / values.len() as f64;
            let var = values.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / values.len() as f64;
            // Quantisation adds a variance of 1/12 grey level squared.
            let expected = (noise * noise + (1.0 / 255.0f64).powi(2) / 12.0).sqrt();
            assert!((mean - 0.5).abs() < 0.002, "mean {mean}");
            assert!(
                (var.sqrt() / expected - 1.0).abs() < 0.05,
                "noise {noise}: std {} against {expected}",
                var.sqrt()
            );
        }
    }

    #[test]
    fn blur_keeps_flat_images_and_total_light() {
        let flat = vec![0.4f32; 12 * 9];
        assert!(
            blur(&flat, 12, 9, 0.6)
                .iter()
                .all(|v| (v - 0.4).abs() < 1e-6)
        );
        let mut dot = vec![0.0f32; 12 * 9];
        dot[4 * 12 + 5] = 1.0;
        let out = blur(&dot, 12, 9, 0.8);
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-6);
        assert!(
            out[4 * 12 + 5] < 0.5
                && out[4 * 12 + 6] > 0.05
                && (out[3 * 12 + 5] - out[4 * 12 + 6]).abs() < 1e-7
        );
    }

    #[test]
    fn bad_settings_are_refused() {
        let sim = sim_with_tip_at(0.0, 0.0, 5.0);
        for cfg in [
            CameraConfig {
                focal_px: -1.0,
                ..Default::default()
            },
            CameraConfig {
                resolution_px: [4, 4],
                ..Default::default()
            },
            CameraConfig {
                exposure_jitter: 1.5,
                ..Default::default()
            },
            CameraConfig {
                look_at_in_tcp_mm: [0.0, -55.0, 5.0],
                ..Default::default()
            },
            CameraConfig {
                roi_px: Some([[f64::NAN, 0.0]; 4]),
                ..Default::default()
            },
        ] {
            assert!(Camera::new(&cfg, &sim, 0).is_err(), "{cfg:?}");
        }
    }
}
