//! What the camera shows of the hole: the dark part of the crop, back-projected onto the plate
//! through the camera's calibration ([`CropRays`]), and from it where the hole's centre lies
//! relative to the peg's axis. It reads only the image, the height of the tool above the
//! plate and the calibration: what a cell knows.
//!
//! The geometry. The camera looks down at the plate from one side of the gripper, so the peg
//! hides the part of the plate behind it; the hole is dark (its walls in shadow, and black
//! through it). A crop column is a line across the plate running toward the camera; where the
//! hole shows in it, its dark run ends toward the camera at the hole's front edge and away
//! from it where the peg's bottom edge hides the rest. So, in the plate's plane:
//! - across the view (perpendicular to the direction toward the camera), the hole's centre
//!   is the middle of its front edge. Its front is the block of neighbouring dark columns that
//!   holds the front-most one. A rectangle's front edge is straight and spans its whole
//!   width wherever it lies ahead of the peg: the middle of the block, which does not move
//!   when the edge is tilted in the view (a pocket off the tool's yaw, a camera turned on its
//!   mount). A round hole's front is an arc, symmetric about its centre, whose sides the peg
//!   may hide: the mean of the columns whose front lies within `front_band_m` of the
//!   front-most one. The block tells which by how far its fronts depart from a straight line
//!   (`flat_front_rms_m`). The mean near the front-most point alone is off by up to 5 mm on a
//!   tilted flat edge, whose front-most point is a corner;
//! - along it, the hole's front edge lies as far beyond the peg's front edge as the hole's
//!   centre beyond the peg's axis (peg and hole are the same size but for the clearance):
//!   the front-most point of the dark region minus the front-most point of the peg's edge.
//!   That edge is where the rays at the inner ends of the dark runs graze the peg's bottom,
//!   so those rays are followed up to the peg's bottom plane, not to the plate.
//!
//! Neither size nor shape of the peg is needed. When the hole is hidden (the peg between it
//! and the camera: too few pixels dark, or none near the axis, where only the hole's sides
//! show past the peg) there is no sighting.

use tenon_core::image::{CropRays, ROI_SIZE};

/// Settings of the hole's sighting.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SightConfig {
    /// A pixel is dark (the hole) below this fraction of the crop's median intensity (the
    /// lit metal of the peg and plate): a threshold that follows the exposure. Default 0.35.
    pub dark_fraction: f64,
    /// Fewest dark pixels that count as the hole in view. Default 12.
    pub min_dark_pixels: usize,
    /// Columns whose front lies within this of the front-most one mark a round front's
    /// middle, metres. Default 0.6 mm.
    pub front_band_m: f64,
    /// A front whose columns depart from their straight line by less than this (root mean
    /// square, metres) is a flat edge. Default 0.25 mm (a pixel is about 0.3 mm of the plate;
    /// a 12 mm round hole's front departs by 1.4 mm).
    pub flat_front_rms_m: f64,
    /// Crop columns without a dark pixel that may interrupt the hole's block of dark columns
    /// (noise, a highlight across the hole). Default 2.
    pub column_gap_max: usize,
    /// Columns nearest the tool axis that the peg's front edge is read from. Default 7
    /// (about 2 mm of the plate).
    pub axis_columns: usize,
    /// The hole is located only when it shows within this of the tool axis, across the view,
    /// metres (else it lies behind the peg, its sides showing past it). Default 1.5 mm.
    pub axis_half_width_m: f64,
    /// Width of the lead-in chamfer of the cell's holes, metres: its far slope faces away
    /// from the camera and shows dark, so the hole's dark front lies this much beyond the
    /// bore's. A property of the parts (their drawing), the same for every hole of a cell;
    /// the task's holes have 1 mm. Default 1 mm.
    pub lead_in_m: f64,
}

impl Default for SightConfig {
    fn default() -> Self {
        Self {
            dark_fraction: 0.35,
            min_dark_pixels: 12,
            front_band_m: 0.6e-3,
            flat_front_rms_m: 0.25e-3,
            column_gap_max: 2,
            axis_columns: 7,
            axis_half_width_m: 1.5e-3,
            lead_in_m: 1e-3,
        }
    }
}

/// The hole as the camera shows it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Sighting {
    /// The hole's centre relative to the tool axis in the plate's plane, TCP frame `[x, y]`,
    /// metres.
    pub centre_in_tcp_m: [f64; 2],
    /// Dark pixels of the crop.
    pub dark_pixels: usize,
}

/// The median of `pixels` (a histogram: intensities are `u8`).
fn median(pixels: &[u8]) -> u8 {
    let mut counts = [0usize; 256];
    for p in pixels {
        counts[usize::from(*p)] += 1;
    }
    let half = pixels.len() / 2;
    let mut seen = 0;
    for (v, c) in counts.iter().enumerate() {
        seen += c;
        if seen > half {
            return v as u8;
        }
    }
    255
}

/// How far the fronts of `block` (across, front along the view) depart from their least-squares
/// straight line: the root mean square of the residuals, metres (infinite for fewer than three
/// columns, which say nothing of the front's shape).
fn departure_from_line(block: &[(usize, f64, f64, f64)]) -> f64 {
    if block.len() < 3 {
        return f64::INFINITY;
    }
    let n = block.len() as f64;
    let (mv, mf) = (
        block.iter().map(|c| c.1).sum::<f64>() / n,
        block.iter().map(|c| c.2).sum::<f64>() / n,
    );
    let svv: f64 = block.iter().map(|c| (c.1 - mv).powi(2)).sum();
    let svf: f64 = block.iter().map(|c| (c.1 - mv) * (c.2 - mf)).sum();
    let slope = if svv > 0.0 { svf / svv } else { 0.0 };
    let sse: f64 = block
        .iter()
        .map(|c| (c.2 - mf - slope * (c.1 - mv)).powi(2))
        .sum();
    (sse / n).sqrt()
}

/// Where the hole is in `image` (the crop, row-major `ROI_SIZE^2`), seen through `rays`, with
/// the plate `plate_z_m` and the peg's bottom `peg_bottom_z_m` down the tool axis from the TCP
/// (TCP frame z). `None` when the hole is not in view, or the image is not a crop.
pub fn sight_hole(
    image: &[u8],
    rays: &CropRays,
    plate_z_m: f64,
    peg_bottom_z_m: f64,
    cfg: &SightConfig,
) -> Option<Sighting> {
    let n = ROI_SIZE;
    if image.len() != n * n {
        return None;
    }
    let threshold = cfg.dark_fraction * f64::from(median(image));
    let dark = |i: usize, j: usize| f64::from(image[j * n + i]) < threshold;
    let dark_pixels = image.iter().filter(|p| f64::from(**p) < threshold).count();
    if dark_pixels < cfg.min_dark_pixels {
        return None;
    }
    // Toward the camera in the plate's plane (`u`), and across the view (`v`).
    let o = rays.origin_in_tcp();
    let norm = o.x.hypot(o.y);
    if norm < 1e-6 {
        return None;
    }
    let u = [o.x / norm, o.y / norm];
    let v = [-u[1], u[0]];
    let dot = |a: [f64; 2], b: [f64; 2]| a[0] * b[0] + a[1] * b[1];
    // The occluding edge: the peg's bottom, or where its side enters the plate once inserted.
    let edge_z = peg_bottom_z_m.min(plate_z_m);
    let boundary = |i: usize, j: usize, k: usize, z: f64| -> Option<[f64; 2]> {
        // The ray between pixels (i, j) and (i, k) of one column.
        let d = (rays.dir(i, j)? + rays.dir(i, k)?) * 0.5;
        rays.on_plane(&d, z)
    };
    let mid = n / 2;
    let front_is_last = {
        let a = rays.on_plane(&rays.dir(mid, n - 1)?, plate_z_m)?;
        let b = rays.on_plane(&rays.dir(mid, 0)?, plate_z_m)?;
        dot(a, u) > dot(b, u)
    };
    // Row index `s` steps from the front of a column (0 the front-most row).
    let row = |s: usize| if front_is_last { n - 1 - s } else { s };
    // Per column with a dark run: (crop column, across, front along u, peg edge along u).
    let mut columns: Vec<(usize, f64, f64, f64)> = Vec::with_capacity(n);
    for i in 0..n {
        let Some(first) = (0..n).find(|&s| dark(i, row(s))) else {
            continue;
        };
        let mut last = first;
        while last + 1 < n && dark(i, row(last + 1)) {
            last += 1;
        }
        // The front edge between the first dark row and the one before it (toward the
        // camera); at the crop's border, the pixel's own ray.
        let front = boundary(i, row(first), row(first.saturating_sub(1)), plate_z_m)?;
        let inner = boundary(i, row(last), row((last + 1).min(n - 1)), edge_z)?;
        columns.push((i, dot(front, v), dot(front, u), dot(inner, u)));
    }
    // The front-most column, and the block of dark columns around it (in crop order, gaps
    // of up to `column_gap_max` bridged): the hole's span across the view.
    let front = (0..columns.len()).max_by(|&a, &b| columns[a].2.total_cmp(&columns[b].2))?;
    let front_max = columns[front].2;
    let bridged = |a: usize, b: usize| columns[b].0 - columns[a].0 <= cfg.column_gap_max + 1;
    let mut first = front;
    while first > 0 && bridged(first - 1, first) {
        first -= 1;
    }
    let mut last = front;
    while last + 1 < columns.len() && bridged(last, last + 1) {
        last += 1;
    }
    let block = &columns[first..=last];
    // The shape is read from the block's inner three quarters: at its ends a turned
    // rectangle's front runs down its short sides.
    let trim = block.len() / 8;
    let inner = &block[trim..block.len() - trim];
    let across = if departure_from_line(inner) < cfg.flat_front_rms_m {
        0.5 * (block[0].1 + block[block.len() - 1].1)
    } else {
        let band: Vec<f64> = block
            .iter()
            .filter(|c| c.2 >= front_max - cfg.front_band_m)
            .map(|c| c.1)
            .collect();
        band.iter().sum::<f64>() / band.len().max(1) as f64
    };
    // The peg's front edge, from the columns nearest its axis (a column beside the peg ends
    // its run at the hole's own far edge, not at the peg's): the median of the nearest few.
    // Where no column near the axis shows the hole, its front is behind the peg's and only
    // its sides show: that says which side, not where.
    let mut near: Vec<(f64, f64)> = columns.iter().map(|c| (c.1.abs(), c.3)).collect();
    near.sort_by(|a, b| a.0.total_cmp(&b.0));
    if near.first().is_none_or(|c| c.0 > cfg.axis_half_width_m) {
        return None;
    }
    let mut edges: Vec<f64> = near.iter().take(cfg.axis_columns).map(|c| c.1).collect();
    edges.sort_by(f64::total_cmp);
    let edge = edges[edges.len() / 2];
    let along = front_max - edge - cfg.lead_in_m;
    Some(Sighting {
        centre_in_tcp_m: [across * v[0] + along * u[0], across * v[1] + along * u[1]],
        dark_pixels,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use tenon_core::Vector3;

    /// A camera straight above the plate's origin, looking down the tool axis, each crop
    /// pixel 0.3 mm of the plate at 40 mm, with the image's bottom toward `+y` (the
    /// camera's side is taken from the origin: slightly to `+y`).
    fn overhead() -> CropRays {
        let origin = Vector3::new(0.0, 1e-6, 0.0);
        let dirs = (0..ROI_SIZE * ROI_SIZE)
            .map(|k| {
                let (i, j) = ((k % ROI_SIZE) as f64, (k / ROI_SIZE) as f64);
                Vector3::new((i + 0.5 - 50.0) * 0.3e-3, (j + 0.5 - 50.0) * 0.3e-3, 40e-3)
            })
            .collect();
        CropRays::new(origin, dirs).unwrap_or_else(|| panic!("finite rays"))
    }

    /// The crop of [`overhead`] with the plate points `(x, y)` (metres) for which `dark`
    /// holds dark and the rest lit metal.
    fn overhead_image(dark: impl Fn(f64, f64) -> bool) -> Vec<u8> {
        (0..ROI_SIZE * ROI_SIZE)
            .map(|k| {
                let x = ((k % ROI_SIZE) as f64 + 0.5 - 50.0) * 0.3e-3;
                let y = ((k / ROI_SIZE) as f64 + 0.5 - 50.0) * 0.3e-3;
                if dark(x, y) { 5 } else { 80 }
            })
            .collect()
    }

    /// Where the sighting puts the hole of `img` through [`overhead`], the peg's bottom on
    /// the plate, a hole without a lead-in.
    fn sight_overhead(img: &[u8]) -> [f64; 2] {
        let cfg = SightConfig {
            lead_in_m: 0.0,
            ..SightConfig::default()
        };
        sight_hole(img, &overhead(), 40e-3, 40e-3, &cfg)
            .unwrap_or_else(|| panic!("in view"))
            .centre_in_tcp_m
    }

    #[test]
    fn a_hole_beside_the_peg_is_found_at_its_centre() {
        // Overhead, the peg's bottom on the plate: a dark hole of radius 6 mm centred at
        // (2.1, 4.2) mm, and a peg of the same radius on the axis hiding what lies behind
        // its front edge (away from the camera, at +y). The hole's front is at 10.2 mm, the
        // peg's at 6 mm: 4.2 mm apart, as the centres.
        let r = 6e-3;
        let c = [2.1e-3, 4.2e-3];
        let img = overhead_image(|x, y| {
            let in_hole = (x - c[0]).hypot(y - c[1]) < r;
            // The peg hides everything behind its front edge (y below the peg's
            // front at this x).
            let hidden = x.abs() < r && y < (r * r - x * x).sqrt();
            in_hole && !hidden
        });
        let [x, y] = sight_overhead(&img);
        assert!((x - c[0]).abs() < 0.3e-3, "{x}");
        assert!((y - c[1]).abs() < 0.3e-3, "{y}");
    }

    #[test]
    fn a_rectangular_hole_turned_in_the_view_is_found_at_its_centre() {
        // A 20 x 12 mm pocket turned 3 deg (a yaw error, or a camera turned on its mount),
        // centred 1 mm across and 8 mm ahead of the axis; the same peg, square to the view,
        // hides what lies behind its front edge (6 mm ahead). Its tilted front edge puts
        // the front-most point at one corner, 0.5 mm ahead of the middle: the hole is still
        // where the middle of its span says.
        let (c, turn) = ([1.0e-3, 8.0e-3], 3f64.to_radians());
        let img = overhead_image(|x, y| {
            let (dx, dy) = (x - c[0], y - c[1]);
            let (hx, hy) = (
                dx * turn.cos() + dy * turn.sin(),
                -dx * turn.sin() + dy * turn.cos(),
            );
            let in_hole = hx.abs() < 10e-3 && hy.abs() < 6e-3;
            let hidden = x.abs() < 10e-3 && y < 6e-3;
            in_hole && !hidden
        });
        let [x, y] = sight_overhead(&img);
        assert!((x - c[0]).abs() < 0.3e-3, "{x}");
        assert!((y - c[1]).abs() < 0.8e-3, "{y}");
    }

    #[test]
    fn a_dark_stain_apart_from_the_hole_does_not_move_it() {
        // The round hole of the first test, and a dark stain 3 mm wide ahead of it and well
        // to one side: the front is read from the block of dark columns that holds the
        // front-most one, and the stain lies apart from it.
        let r = 6e-3;
        let c = [-3.0e-3, 2.0e-3];
        let img = overhead_image(|x, y| {
            let in_hole = (x - c[0]).hypot(y - c[1]) < r;
            let hidden = x.abs() < r && y < (r * r - x * x).sqrt();
            let stain = (x - 9e-3).abs() < 1.5e-3 && (y - 5e-3).abs() < 1.5e-3;
            (in_hole && !hidden) || stain
        });
        let seen = sight_overhead(&img);
        assert!((seen[0] - c[0]).abs() < 0.3e-3, "{seen:?}");
    }

    #[test]
    fn no_dark_pixels_is_no_sighting() {
        let img = vec![80u8; ROI_SIZE * ROI_SIZE];
        assert!(sight_hole(&img, &overhead(), 40e-3, 40e-3, &SightConfig::default()).is_none());
        assert!(
            sight_hole(
                &img[..10],
                &overhead(),
                40e-3,
                40e-3,
                &SightConfig::default()
            )
            .is_none()
        );
    }
}
