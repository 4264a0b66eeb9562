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
use tenon_core::{Pose, Rng};

use crate::error::SimError;
use crate::sim::ContactSim;
use tenon_core::check::{Limit, check_all, check_each};
use tenon_core::image::{GrayImage, ROI_SIZE, check_quad_in, pixel_centre};
use trace::Scene;

mod appearance;
mod randomize;
#[cfg(test)]
mod tests;
mod trace;

pub use appearance::{Appearance, Light};
use appearance::{Jitter, Texture};
pub use randomize::CameraRandomization;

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
    /// The exposure gain around which each episode's is drawn: a cell brighter (above 1) or
    /// darker than the one trained on. Default 1.
    pub exposure_gain: f64,
    /// Half-range of the per-episode exposure gain: the gain is drawn in
    /// `exposure_gain (1 +- this)`. Default 0.15.
    pub exposure_jitter: f64,
    /// Standard deviation of per-pixel noise, in full-scale units. Default 0.01.
    pub noise: f64,
    /// Standard deviation of the Gaussian blur of the crop, pixels; 0 turns it off. Default 0.6.
    /// It stands for the lens's defocus too.
    pub blur_px: f64,
    /// How the cell looks beyond the smooth default (`[camera.appearance]`: machining texture,
    /// extra lights, vignetting, mount jitter); all off by default.
    #[serde(skip_serializing_if = "Appearance::is_off")]
    pub appearance: Appearance,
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
            exposure_gain: 1.0,
            exposure_jitter: 0.15,
            noise: 0.01,
            blur_px: 0.6,
            appearance: Appearance::default(),
        }
    }
}

impl CameraConfig {
    /// Refuses a setting out of its range (the sensor, the optics, the region of interest, the
    /// camera's place on the gripper).
    pub fn validate(&self) -> Result<(), SimError> {
        let [w, h] = self.resolution_px;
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
                self.focal_px,
                Limit::above(1.0, 1e6, "px", "a pinhole focal length in pixels"),
            ),
            (
                "camera.exposure_gain",
                self.exposure_gain,
                Limit::above(0.0, 10.0, "", "a gain on the nominal exposure"),
            ),
            (
                "camera.exposure_jitter",
                self.exposure_jitter,
                Limit {
                    max_open: true,
                    ..Limit::closed(0.0, 1.0, "", "a relative exposure change under 100%")
                },
            ),
            (
                "camera.noise",
                self.noise,
                Limit::closed(0.0, 10.0, "", "noise relative to the nominal"),
            ),
            (
                "camera.blur_px",
                self.blur_px,
                Limit::closed(0.0, 10.0, "px", "a blur radius within the 100-pixel view"),
            ),
            (
                "camera.roi_side_mm",
                self.roi_side_mm,
                Limit::above(
                    0.0,
                    200.0,
                    "mm",
                    "the side of the plate's square the view shows",
                ),
            ),
            (
                "camera.roi_plane_below_tip_mm",
                self.roi_plane_below_tip_mm,
                Limit::closed(
                    -50.0,
                    100.0,
                    "mm",
                    "the plate within reach of the peg's tip",
                ),
            ),
        ])?;
        check_each(
            "camera.position_in_tcp_mm",
            &self.position_in_tcp_mm,
            Limit::closed(-1e3, 1e3, "mm", "a camera on the gripper"),
        )?;
        check_each(
            "camera.look_at_in_tcp_mm",
            &self.look_at_in_tcp_mm,
            Limit::closed(-1e3, 1e3, "mm", "a point in front of the gripper"),
        )?;
        self.appearance.validate()?;
        Ok(())
    }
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
    /// ROI is fixed in the image. The calibration: what [`Camera::crop_rays`] gives.
    roi_rays: Vec<Vector3<f64>>,
    /// The machining texture, when the appearance has one.
    texture: Option<Texture>,
    /// The appearance is the smooth default: the renderer shades as it always has.
    plain: bool,
    /// This episode's camera pose (TCP frame) and crop rays when the mount jitters: the
    /// camera as it is, not as it was calibrated.
    jittered: Option<(Pose, Vec<Vector3<f64>>)>,
    /// The jitter's draws (a stream of their own: the exposure's and the noise's keep theirs).
    mount_rng: Rng,
    /// The adaptive renderer's fill passes over the ROI.
    fill_plan: Vec<FillPass>,
}

/// The camera's pose in the TCP frame: at `position_in_tcp_mm`, looking at
/// `look_at_in_tcp_mm`, image "up" toward the wrist (OpenCV axes: x right, y down, z ahead).
fn camera_pose(cfg: &CameraConfig) -> Result<Pose, SimError> {
    let bad = |field: &str, value: f64| SimError::Config {
        field: format!("camera.{field}"),
        value,
        reason: "out of range".into(),
    };
    let eye = mm(cfg.position_in_tcp_mm);
    let target = mm(cfg.look_at_in_tcp_mm);
    let z = target - eye;
    if !eye.iter().chain(target.iter()).all(|v| v.is_finite()) || z.norm() < 1e-6 {
        return Err(bad("look_at_in_tcp_mm", z.norm()));
    }
    let z = z.normalize();
    // Image "up" is toward the wrist (the TCP's -z).
    let up = -Vector3::z();
    let y = (-up + z * up.dot(&z))
        .try_normalize(1e-9)
        .ok_or_else(|| bad("look_at_in_tcp_mm", 0.0))?;
    let x = y.cross(&z);
    let rot = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Ok(Pose::new(
        eye,
        nalgebra::UnitQuaternion::from_rotation_matrix(&rot),
    ))
}

/// The three fingers of the gripper, each clamping the top 12 mm of the simulator's peg and
/// reaching 10 mm above it.
fn gripper_fingers(sim: &ContactSim) -> [Finger; 3] {
    let peg = &sim.params().geometry.peg;
    let r = peg.max_radius_m();
    let top_in_tcp =
        sim.params()
            .tcp_from_peg
            .transform_point(&Vector3::new(0.0, 0.0, peg.length_m));
    std::array::from_fn(|k| {
        let a = std::f64::consts::FRAC_PI_2 + k as f64 * std::f64::consts::TAU / 3.0;
        let radial = Vector3::new(a.cos(), a.sin(), 0.0);
        let tangential = Vector3::new(-a.sin(), a.cos(), 0.0);
        Finger {
            // Each finger clamps the top 12 mm of the peg and reaches 10 mm above it.
            centre_in_tcp: top_in_tcp + radial * (r + 3e-3) + Vector3::new(0.0, 0.0, 1e-3),
            tcp_from_box: Matrix3::from_columns(&[radial, tangential, Vector3::z()]),
            half: Vector3::new(3e-3, 5e-3, 11e-3),
        }
    })
}

fn mm(v: [f64; 3]) -> Vector3<f64> {
    Vector3::from(v) * 1e-3
}

impl Camera {
    /// A camera for a simulator set-up, with its per-episode draws (exposure, noise) from `seed`.
    pub fn new(cfg: &CameraConfig, sim: &ContactSim, seed: u64) -> Result<Self, SimError> {
        cfg.validate()?;
        let tcp_from_camera = camera_pose(cfg)?;
        let fingers = gripper_fingers(sim);
        let mut cam = Self {
            cfg: cfg.clone(),
            tcp_from_camera,
            roi_px: [[0.0; 2]; 4],
            fingers,
            gain: 1.0,
            rng: Rng::derive(seed, "camera"),
            roi_rays: Vec::new(),
            texture: Texture::new(&cfg.appearance)?,
            plain: cfg.appearance.is_off(),
            jittered: None,
            mount_rng: Rng::derive(seed, "camera-mount"),
            fill_plan: fill_plan(ROI_SIZE),
        };
        cam.roi_px = match cfg.roi_px {
            Some(q) => {
                let [w, h] = cfg.resolution_px;
                check_quad_in(&q, w as usize, h as usize)?;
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

    /// The rays of the crop's pixels in the TCP frame: the calibration an image-guided
    /// policy back-projects the crop onto the plate with (`None` only if a ray is not
    /// finite, which a validated camera's are).
    pub fn crop_rays(&self) -> Option<tenon_core::image::CropRays> {
        let r = self.tcp_from_camera.rotation;
        let dirs = self.roi_rays.iter().map(|d| r * d).collect();
        tenon_core::image::CropRays::new(self.tcp_from_camera.translation_m, dirs)
    }

    /// Draws this episode's exposure gain, and, when the appearance says so, where the camera
    /// sits on its mount and where the crop falls in the frame.
    pub fn begin_episode(&mut self) {
        let j = self.cfg.exposure_jitter;
        // `exposure_gain` 1 (the default) leaves the draw's bits as they were.
        self.gain = self.cfg.exposure_gain * self.rng.uniform_range(1.0 - j, 1.0 + j);
        if self.cfg.appearance.jitters() {
            let draw = Jitter::draw(&self.cfg.appearance, &mut self.mount_rng);
            let turn = tenon_core::pose::rotation_from_rotvec(&draw.turn_rad);
            let pose = self.tcp_from_camera * Pose::new(draw.shift_m, turn);
            let mut quad = self.roi_px;
            for (c, d) in quad.iter_mut().zip(draw.corners_px) {
                *c = [c[0] + d[0], c[1] + d[1]];
            }
            let rays = (0..ROI_SIZE * ROI_SIZE)
                .map(|k| {
                    let [px, py] = pixel_centre(&quad, k % ROI_SIZE, k / ROI_SIZE, ROI_SIZE);
                    self.pixel_ray(px, py)
                })
                .collect();
            self.jittered = Some((pose, rays));
        }
    }

    /// The angle between neighbouring pixels of the crop, radians (at its centre).
    fn crop_pixel_angle(&self) -> f64 {
        let c = ROI_SIZE / 2;
        let (a, b) = (
            &self.roi_rays[c * ROI_SIZE + c],
            &self.roi_rays[c * ROI_SIZE + c + 1],
        );
        a.angle(b)
    }

    /// The camera's pose in the TCP frame as it is this episode (the calibrated one unless the
    /// mount jitters).
    pub(super) fn view_pose(&self) -> Pose {
        self.jittered
            .as_ref()
            .map_or(self.tcp_from_camera, |(pose, _)| *pose)
    }

    /// The crop's rays as the camera takes them this episode (camera frame).
    fn view_rays(&self) -> &[Vector3<f64>] {
        self.jittered
            .as_ref()
            .map_or(self.roi_rays.as_slice(), |(_, rays)| rays.as_slice())
    }

    /// The light a pixel keeps after the lens's vignetting, along camera-frame unit direction
    /// `dir_cam`: 1 at the frame's centre, `1 - vignetting` at its corners.
    pub(super) fn vignette(&self, dir_cam: &Vector3<f64>) -> f64 {
        let v = self.cfg.appearance.vignetting;
        if v <= 0.0 || dir_cam.z <= 0.0 {
            return 1.0;
        }
        let [w, h] = self.cfg.resolution_px.map(f64::from);
        let f = self.cfg.focal_px;
        let r2 = f * f * (dir_cam.x * dir_cam.x + dir_cam.y * dir_cam.y) / (dir_cam.z * dir_cam.z);
        let corner2 = 0.25 * (w * w + h * h);
        1.0 - v * (r2 / corner2).min(1.5)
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
                    field: "camera.roi_plane_below_tip_mm".into(),
                    value: self.cfg.roi_plane_below_tip_mm,
                    reason: "the default region of interest, a square of roi_side_mm on this \
                             plane, is behind the camera; give roi_px"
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
        let scene = Scene::new(self, sim).with_pixel_angle(self.crop_pixel_angle());
        let n = ROI_SIZE;
        // Adaptive subsampling, coarse to fine (see [`FillPass`]): trace the grid of stride
        // COARSE_STRIDE, then fill the passes of the plan in order. A pixel whose neighbours
        // all saw the same surface with nearly the same radiance (within INTERPOLATE_SPREAD)
        // takes their mean; where surfaces meet or shading changes fast (an edge, a glint, the
        // hole's shadow), it is traced. The pixels of one pass depend only on earlier passes:
        // each pass first interpolates what it can, then traces the rest.
        let mut img = vec![0.0f64; n * n];
        let mut surface = vec![0u8; n * n];
        let rays = self.view_rays();
        for j in (0..n).step_by(COARSE_STRIDE) {
            for i in (0..n).step_by(COARSE_STRIDE) {
                (img[j * n + i], surface[j * n + i]) = scene.radiance_and_surface(&rays[j * n + i]);
            }
        }
        let mut to_trace = Vec::with_capacity(n * n / 2);
        for pass in &self.fill_plan {
            to_trace.clear();
            for &k in &pass.interior {
                let k = k as usize;
                let nb = pass.offsets.map(|o| k.wrapping_add_signed(o));
                match interpolate4(&img, &surface, nb) {
                    Some(v) => (img[k], surface[k]) = v,
                    None => to_trace.push(k),
                }
            }
            for (k, nb) in &pass.border {
                let k = *k as usize;
                match interpolate_border(&img, &surface, nb) {
                    Some(v) => (img[k], surface[k]) = v,
                    None => to_trace.push(k),
                }
            }
            to_trace.extend(pass.always_traced.iter().map(|&k| k as usize));
            for &k in &to_trace {
                (img[k], surface[k]) = scene.radiance_and_surface(&rays[k]);
            }
        }
        self.finish(img, ROI_SIZE, ROI_SIZE)
    }

    /// The agent's view with every pixel traced (no interpolation), for tests.
    #[cfg(test)]
    fn render_roi_exact(&mut self, sim: &ContactSim) -> GrayImage {
        let scene = Scene::new(self, sim).with_pixel_angle(self.crop_pixel_angle());
        let img = self
            .view_rays()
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

/// [`interpolate4`] for a pixel on the border of the grid, from its three neighbours inside
/// it (`nb`, in the pass's offset order).
fn interpolate_border(img: &[f64], surface: &[u8], nb: &[u32; 3]) -> Option<(f64, u8)> {
    let s = surface[nb[0] as usize];
    if nb.iter().any(|&m| surface[m as usize] != s) {
        return None;
    }
    let values = nb.iter().map(|&m| img[m as usize]);
    let lo = values.clone().fold(f64::INFINITY, f64::min);
    let hi = values.clone().fold(f64::NEG_INFINITY, f64::max);
    (hi - lo <= INTERPOLATE_SPREAD).then(|| (values.sum::<f64>() / 3.0, s))
}

/// One pass of the adaptive renderer's fill, fixed by the ROI's size alone and so made once
/// per camera: at level `s` (half the last stride, down to 1), first the pixels at odd
/// multiples of `s` in both coordinates from their four diagonal neighbours `s` away, then
/// those at an odd multiple in one coordinate from their four axis neighbours. The plan
/// replaces a walk over the grid that worked out, pixel by pixel, which pixels a pass fills
/// and which of their neighbours lie inside the grid; the pixels of a pass do not depend on
/// each other, so the order within a pass changes nothing.
#[derive(Debug, Clone)]
struct FillPass {
    /// The four neighbour offsets (flat indices) of this pass's pixels.
    offsets: [isize; 4],
    /// Pixels with all four neighbours inside the grid.
    interior: Vec<u32>,
    /// Pixels on the border with three neighbours inside, and those neighbours.
    border: Vec<(u32, [u32; 3])>,
    /// Pixels with fewer than three neighbours inside (corners): always traced.
    always_traced: Vec<u32>,
}

/// The fill passes of an `n`x`n` grid traced first at stride [`COARSE_STRIDE`].
fn fill_plan(n: usize) -> Vec<FillPass> {
    let mut plan = Vec::new();
    let mut s = COARSE_STRIDE / 2;
    while s >= 1 {
        let o = s as isize;
        for (offsets, first_column) in [
            ([(-o, -o), (o, -o), (-o, o), (o, o)], [None, Some(s)]),
            ([(-o, 0), (o, 0), (0, -o), (0, o)], [Some(s), Some(0)]),
        ] {
            let mut pass = FillPass {
                offsets: offsets.map(|(di, dj)| di + dj * n as isize),
                interior: Vec::new(),
                border: Vec::new(),
                always_traced: Vec::new(),
            };
            for j in (0..n).step_by(s) {
                // Which columns of row j this pass fills, if any.
                let Some(start) = first_column[(j / s) % 2] else {
                    continue;
                };
                for i in (start..n).step_by(2 * s) {
                    let k = (j * n + i) as u32;
                    if i >= s && j >= s && i + s < n && j + s < n {
                        pass.interior.push(k);
                        continue;
                    }
                    let inside: Vec<u32> = offsets
                        .iter()
                        .filter_map(|&(di, dj)| {
                            let x = i.checked_add_signed(di).filter(|&x| x < n)?;
                            let y = j.checked_add_signed(dj).filter(|&y| y < n)?;
                            Some((y * n + x) as u32)
                        })
                        .collect();
                    match <[u32; 3]>::try_from(inside) {
                        Ok(nb) => pass.border.push((k, nb)),
                        Err(_) => pass.always_traced.push(k),
                    }
                }
            }
            plan.push(pass);
        }
        s /= 2;
    }
    plan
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
