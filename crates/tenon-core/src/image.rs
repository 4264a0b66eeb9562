//! Grayscale frames and the agent's region of interest, below both the simulator's camera
//! (`tenon-sim`) and the real frame sources (`tenon-camera`): [`GrayImage`]; four corners in
//! the full frame, clockwise from top left, mapped bilinearly onto the 100x100 output; and the
//! grayscale conversion of colour frames.
//!
//! The simulator casts one ray through [`pixel_centre`] of every output pixel; a real frame is
//! sampled there by [`crop`], averaging `s x s` bilinear samples over each output pixel's
//! footprint so that a large ROI does not alias. Both go through the same corner mapping, so a
//! real frame and a simulated one frame the same part of the scene.

use crate::error::CoreError;
use nalgebra::Vector3;

/// Side of the square image the agent sees, pixels.
pub const ROI_SIZE: usize = 100;

/// Intensity (0-255) below which a pixel counts as black (the hole) for AASM: 40, about a
/// sixth of full scale. Lit metal reads above 60 with the default exposure.
pub const BLACK_LEVEL: u8 = 40;

/// A grayscale image, row-major, `u8`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct GrayImage {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// `width * height` intensities.
    pub pixels: Vec<u8>,
}

impl GrayImage {
    /// Pixels below [`BLACK_LEVEL`].
    pub fn black_pixels(&self) -> usize {
        self.pixels.iter().filter(|p| **p < BLACK_LEVEL).count()
    }
}

/// Where the crop's pixels look, in the TCP frame: the camera's optical centre and, for each
/// of the `ROI_SIZE x ROI_SIZE` output pixels (row-major), the direction of the ray through
/// its centre. This is the camera's calibration as the task needs it (intrinsics, the mount
/// on the gripper and the ROI together): with the plate's depth below the TCP, every pixel
/// maps to a point of the plate. The camera rides on the gripper, so the rays are fixed.
#[derive(Debug, Clone, PartialEq)]
pub struct CropRays {
    origin_in_tcp: Vector3<f64>,
    dirs_in_tcp: Vec<Vector3<f64>>,
}

impl CropRays {
    /// Rays from `origin_in_tcp` along `dirs_in_tcp`, one per output pixel, row-major; `None`
    /// unless there are `ROI_SIZE^2` finite directions and a finite origin.
    pub fn new(origin_in_tcp: Vector3<f64>, dirs_in_tcp: Vec<Vector3<f64>>) -> Option<Self> {
        let finite = |v: &Vector3<f64>| v.iter().all(|c| c.is_finite());
        (dirs_in_tcp.len() == ROI_SIZE * ROI_SIZE
            && finite(&origin_in_tcp)
            && dirs_in_tcp.iter().all(|d| finite(d) && d.norm() > 0.0))
        .then_some(Self {
            origin_in_tcp,
            dirs_in_tcp,
        })
    }

    /// The camera's optical centre in the TCP frame, metres.
    pub fn origin_in_tcp(&self) -> Vector3<f64> {
        self.origin_in_tcp
    }

    /// The direction of the ray through the centre of output pixel `(i, j)` (column, row),
    /// TCP frame; `None` outside the crop.
    pub fn dir(&self, i: usize, j: usize) -> Option<Vector3<f64>> {
        (i < ROI_SIZE && j < ROI_SIZE).then(|| self.dirs_in_tcp[j * ROI_SIZE + i])
    }

    /// Where a ray along `dir` from the optical centre meets the plane `z = plane_z_m` of the
    /// TCP frame (a plane normal to the tool axis, `plane_z_m` down the tool), as its `[x, y]`
    /// in the TCP frame; `None` when the ray does not reach it (parallel, or behind).
    pub fn on_plane(&self, dir: &Vector3<f64>, plane_z_m: f64) -> Option<[f64; 2]> {
        let o = self.origin_in_tcp;
        if dir.z.abs() < 1e-12 {
            return None;
        }
        let t = (plane_z_m - o.z) / dir.z;
        (t > 0.0).then(|| [o.x + t * dir.x, o.y + t * dir.y])
    }
}

/// The full-frame position of `(u, v)` in `[0, 1]^2` of the quad `[a, b, c, d]`
/// (top left, top right, bottom right, bottom left), pixels.
pub fn quad_point(quad: &[[f64; 2]; 4], u: f64, v: f64) -> [f64; 2] {
    let [a, b, c, d] = *quad;
    let top = [a[0] + (b[0] - a[0]) * u, a[1] + (b[1] - a[1]) * u];
    let bottom = [d[0] + (c[0] - d[0]) * u, d[1] + (c[1] - d[1]) * u];
    [
        top[0] + (bottom[0] - top[0]) * v,
        top[1] + (bottom[1] - top[1]) * v,
    ]
}

/// The full-frame position of the centre of output pixel `(i, j)` of an `n x n` crop.
pub fn pixel_centre(quad: &[[f64; 2]; 4], i: usize, j: usize, n: usize) -> [f64; 2] {
    quad_point(
        quad,
        (i as f64 + 0.5) / n as f64,
        (j as f64 + 0.5) / n as f64,
    )
}

/// Checks four corners: finite, and a quad of nonzero area whose corners go around one way
/// (a twisted "bow tie" would flip part of the image).
pub fn check_quad(quad: &[[f64; 2]; 4]) -> Result<(), CoreError> {
    for (k, p) in quad.iter().enumerate() {
        for (axis, v) in p.iter().enumerate() {
            if !v.is_finite() {
                return Err(CoreError::OutOfRange {
                    field: format!("camera.roi_px[{k}][{axis}]"),
                    value: *v,
                    reason: "corners must be finite".into(),
                });
            }
        }
    }
    let cross = |k: usize| {
        let (p, q, r) = (quad[k], quad[(k + 1) % 4], quad[(k + 2) % 4]);
        (q[0] - p[0]) * (r[1] - q[1]) - (q[1] - p[1]) * (r[0] - q[0])
    };
    let c: Vec<f64> = (0..4).map(cross).collect();
    if !(c.iter().all(|v| *v > 0.0) || c.iter().all(|v| *v < 0.0)) {
        // The corner where the outline turns against the others, or not at all.
        let sign = c.iter().filter(|v| **v > 0.0).count() >= 2;
        let k = (0..4)
            .find(|&k| (c[k] > 0.0) != sign || c[k] == 0.0)
            .unwrap_or(0);
        return Err(CoreError::OutOfRange {
            field: format!("camera.roi_px (the turn at corner {}, px^2)", (k + 1) % 4),
            value: c[k],
            reason: "the four corners must form a convex quad, clockwise from top left".into(),
        });
    }
    Ok(())
}

/// [`check_quad`], and every corner inside a `width` x `height` frame (pixels, from 0 to the
/// frame's edge): a region of interest off the frame would crop the frame's clamped border.
pub fn check_quad_in(quad: &[[f64; 2]; 4], width: usize, height: usize) -> Result<(), CoreError> {
    check_quad(quad)?;
    for (k, p) in quad.iter().enumerate() {
        for (axis, (&v, size)) in p.iter().zip([width, height]).enumerate() {
            if !(0.0..=size as f64).contains(&v) {
                return Err(CoreError::OutOfRange {
                    field: format!("camera.roi_px[{k}][{axis}]"),
                    value: v,
                    reason: format!(
                        "a corner must lie in the {width}x{height} frame, [0, {size}] px"
                    ),
                });
            }
        }
    }
    Ok(())
}

/// BT.601 luma of an 8-bit RGB pixel, rounded.
pub fn luma(r: u8, g: u8, b: u8) -> u8 {
    // 0.299 R + 0.587 G + 0.114 B in fixed point (weights sum to 1000).
    let y = 299 * u32::from(r) + 587 * u32::from(g) + 114 * u32::from(b);
    ((y + 500) / 1000) as u8
}

fn bilinear(frame: &GrayImage, x: f64, y: f64) -> f64 {
    // Pixel centres at integer + 0.5; clamp to the frame's edge.
    let w = frame.width as f64;
    let h = frame.height as f64;
    let fx = (x - 0.5).clamp(0.0, w - 1.0);
    let fy = (y - 0.5).clamp(0.0, h - 1.0);
    let (x0, y0) = (fx.floor() as usize, fy.floor() as usize);
    let (x1, y1) = (
        (x0 + 1).min(frame.width - 1),
        (y0 + 1).min(frame.height - 1),
    );
    let (tx, ty) = (fx - x0 as f64, fy - y0 as f64);
    let p = |x: usize, y: usize| f64::from(frame.pixels[y * frame.width + x]);
    let top = p(x0, y0) * (1.0 - tx) + p(x1, y0) * tx;
    let bottom = p(x0, y1) * (1.0 - tx) + p(x1, y1) * tx;
    top * (1.0 - ty) + bottom * ty
}

/// The 100x100 crop of a full grayscale frame: each output pixel averages `s x s` bilinear
/// samples over its footprint, `s` the footprint's size in frame pixels (1 to 8).
pub fn crop(frame: &GrayImage, quad: &[[f64; 2]; 4]) -> Result<GrayImage, CoreError> {
    check_quad(quad)?;
    if frame.width == 0 || frame.height == 0 || frame.pixels.len() != frame.width * frame.height {
        return Err(CoreError::OutOfRange {
            field: "frame".into(),
            value: frame.pixels.len() as f64,
            reason: format!(
                "a {}x{} frame needs {} pixels",
                frame.width,
                frame.height,
                frame.width * frame.height
            ),
        });
    }
    let n = ROI_SIZE;
    let side = |p: [f64; 2], q: [f64; 2]| (p[0] - q[0]).hypot(p[1] - q[1]);
    let footprint = [
        side(quad[0], quad[1]),
        side(quad[1], quad[2]),
        side(quad[2], quad[3]),
        side(quad[3], quad[0]),
    ]
    .into_iter()
    .fold(0.0, f64::max)
        / n as f64;
    let s = footprint.ceil().clamp(1.0, 8.0) as usize;
    let mut pixels = Vec::with_capacity(n * n);
    for j in 0..n {
        for i in 0..n {
            let mut sum = 0.0;
            for b in 0..s {
                for a in 0..s {
                    let u = (i as f64 + (a as f64 + 0.5) / s as f64) / n as f64;
                    let v = (j as f64 + (b as f64 + 0.5) / s as f64) / n as f64;
                    let [x, y] = quad_point(quad, u, v);
                    sum += bilinear(frame, x, y);
                }
            }
            pixels.push((sum / (s * s) as f64).round().clamp(0.0, 255.0) as u8);
        }
    }
    Ok(GrayImage {
        width: n,
        height: n,
        pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn gradient(w: usize, h: usize) -> GrayImage {
        GrayImage {
            width: w,
            height: h,
            pixels: (0..w * h)
                .map(|k| ((k % w) * 255 / (w - 1)) as u8)
                .collect(),
        }
    }

    #[test]
    fn the_whole_frame_as_roi_resamples_it() {
        let f = gradient(200, 200);
        let q = [[0.0, 0.0], [200.0, 0.0], [200.0, 200.0], [0.0, 200.0]];
        let c = crop(&f, &q).unwrap();
        assert_eq!((c.width, c.height), (100, 100));
        // Left edge dark, right edge bright, monotone along a row.
        assert!(c.pixels[0] < 5 && c.pixels[99] > 250);
        assert!(c.pixels[..100].windows(2).all(|w| w[0] <= w[1]));
    }

    #[test]
    fn a_rotated_roi_turns_the_image() {
        // The ROI's top edge runs down the frame's right side: the gradient turns 90 degrees.
        let f = gradient(100, 100);
        let q = [[100.0, 0.0], [100.0, 100.0], [0.0, 100.0], [0.0, 0.0]];
        let c = crop(&f, &q).unwrap();
        // Along the output's first column (v varies) x goes from 100 to 0.
        assert!(
            c.pixels[0] > 250 && c.pixels[99 * 100] < 5,
            "{} {}",
            c.pixels[0],
            c.pixels[9900]
        );
        // Along its first row x stays at the right edge.
        assert!(c.pixels[..100].iter().all(|p| *p > 245));
    }

    #[test]
    fn bad_quads_and_frames_are_refused() {
        let f = gradient(10, 10);
        let twisted = [[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]];
        assert!(crop(&f, &twisted).is_err());
        let flat = [[0.0, 0.0], [5.0, 0.0], [10.0, 0.0], [1.0, 0.0]];
        assert!(crop(&f, &flat).is_err());
        let nan = [[f64::NAN, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert!(crop(&f, &nan).is_err());
        let short = GrayImage {
            width: 10,
            height: 10,
            pixels: vec![0; 99],
        };
        assert!(
            crop(
                &short,
                &[[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]
            )
            .is_err()
        );
    }

    #[test]
    fn luma_weights() {
        assert_eq!(luma(255, 255, 255), 255);
        assert_eq!(luma(0, 0, 0), 0);
        assert_eq!(luma(255, 0, 0), 76);
        assert_eq!(luma(0, 255, 0), 150);
        assert_eq!(luma(0, 0, 255), 29);
    }
}
