//! Ray casting the camera's scene in the hole frame: the plate with its hole (through or
//! blind, round or rectangular, with its chamfer), the peg and the three fingers, each hit
//! shaded as smooth gray metal under the ring light. [`Scene`] is one frame's scene; the parent
//! module turns its radiance into an image.

use nalgebra::{Matrix3, Vector3};
use tenon_core::geometry::{HoleDepth, HoleShape, PegShape};

use super::Camera;
use crate::sim::ContactSim;

/// What a ray hit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(super) enum Material {
    Plate,
    Bore,
    Peg,
    Finger,
}

#[derive(Debug, Clone, Copy)]
pub(super) struct Hit {
    pub(super) t: f64,
    pub(super) normal: Vector3<f64>,
    pub(super) material: Material,
    /// Depth below the plate's top surface, metres (0 above it).
    pub(super) depth_m: f64,
}

/// Smallest `t > 0` where the ray `o + t d` meets the box `|p| <= half` (slab method), with the
/// face normal.
pub(super) fn ray_box(
    o: &Vector3<f64>,
    d: &Vector3<f64>,
    half: &Vector3<f64>,
) -> Option<(f64, Vector3<f64>)> {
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
pub(super) fn keep(best: &mut Option<Hit>, hit: Hit) {
    if best.is_none_or(|b| hit.t < b.t) {
        *best = Some(hit);
    }
}

/// [`keep`] for a hit inside the hole (chamfer, wall or floor) at `depth_m` below the top.
pub(super) fn keep_bore(best: &mut Option<Hit>, t: f64, normal: Vector3<f64>, depth_m: f64) {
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
pub(super) struct Bound {
    offset: Vector3<f64>,
    offset2: f64,
    r2: f64,
}

impl Bound {
    pub(super) fn new(origin: &Vector3<f64>, centre: &Vector3<f64>, r2: f64) -> Self {
        let offset = centre - origin;
        Self {
            offset,
            offset2: offset.norm_squared(),
            r2,
        }
    }

    /// Whether a ray from the origin along unit `d` passes within the sphere.
    pub(super) fn meets(&self, d: &Vector3<f64>) -> bool {
        let along = self.offset.dot(d);
        self.offset2 - along * along <= self.r2 && (along >= 0.0 || self.offset2 <= self.r2)
    }

    /// The same test for a ray from another origin.
    pub(super) fn meets_from(&self, origin_shift: &Vector3<f64>, d: &Vector3<f64>) -> bool {
        Bound::new(origin_shift, &self.offset, self.r2).meets(d)
    }
}

/// The smaller root of `a t^2 + 2 b t + c = 0` (`a > 0`), with one division.
pub(super) fn near_root(a: f64, b: f64, c: f64) -> Option<f64> {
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
pub(super) fn quadratic(a: f64, b: f64, c: f64) -> Option<(f64, f64)> {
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

/// A finger in the hole frame: centre, `hole_from_box` rotation, half sizes, bounding sphere
/// seen from the camera.
pub(super) type PlacedFinger = (Vector3<f64>, Matrix3<f64>, Vector3<f64>, Bound);

/// The scene in the hole frame for one frame.
pub(super) struct Scene<'a> {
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
    /// The hole's chamfer width and depth (zero without one), metres.
    chamfer: (f64, f64),
    /// The appearance is the smooth default: shading as it always was.
    plain: bool,
    /// The extra lights: position in the hole frame (metres) and intensity.
    lights: Vec<(Vector3<f64>, f64)>,
    /// The extra lights' Blinn-Phong exponent.
    shininess: f64,
    /// The angle one pixel of the image being rendered spans, radians.
    pixel_angle: f64,
}

/// What the appearance adds to one hit's shading.
pub(super) struct Looks<'a> {
    /// The texture's factor on the surface's albedo.
    albedo: f64,
    /// The hit point, hole frame.
    point: Vector3<f64>,
    lights: &'a [(Vector3<f64>, f64)],
    shininess: f64,
}

impl<'a> Scene<'a> {
    pub(super) fn new(cam: &'a Camera, sim: &ContactSim) -> Self {
        let hole_from_tcp = sim.base_from_hole().inverse() * sim.base_from_tcp();
        let hole_from_camera = hole_from_tcp * cam.view_pose();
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
                }
                | HoleShape::Rectangular {
                    chamfer: Some(c), ..
                } => (c.width_m, c.depth_m()),
                _ => (0.0, 0.0),
            },
            plain: cam.plain,
            lights: cam
                .cfg
                .appearance
                .lights
                .iter()
                .map(|l| (Vector3::from(l.position_mm) * 1e-3, l.intensity))
                .collect(),
            shininess: cam.cfg.appearance.shininess(),
            pixel_angle: 1.0 / cam.cfg.focal_px,
        }
    }

    /// The scene for an image whose pixels span `pixel_angle` radians each (the crop's are
    /// coarser than the frame's).
    pub(super) fn with_pixel_angle(mut self, pixel_angle: f64) -> Self {
        self.pixel_angle = pixel_angle;
        self
    }

    /// Radiance (full scale 1) seen through full-frame pixel `(px, py)`.
    pub(super) fn radiance_at(&self, px: f64, py: f64) -> f64 {
        self.radiance_along(&self.cam.pixel_ray(px, py))
    }

    /// Radiance along the camera-frame unit direction `dir_cam`.
    pub(super) fn radiance_along(&self, dir_cam: &Vector3<f64>) -> f64 {
        self.radiance_and_surface(dir_cam).0
    }

    /// Radiance along `dir_cam`, and which surface it came from (`Material as u8`, or 255 for
    /// none).
    pub(super) fn radiance_and_surface(&self, dir_cam: &Vector3<f64>) -> (f64, u8) {
        let d = self.hole_from_camera * dir_cam;
        let hit = self.trace(&self.eye, &d);
        if !self.plain {
            return self.radiance_with_looks(dir_cam, &d, hit);
        }
        match hit {
            Some(hit) => (shade(&d, &hit, None), hit.material as u8),
            // Down the through hole, or off the plate onto the dark table.
            None => (0.02, u8::MAX),
        }
    }

    /// [`Scene::radiance_and_surface`] with the appearance: the texture and the extra lights
    /// at the hit, then the vignetting.
    #[inline(never)]
    fn radiance_with_looks(
        &self,
        dir_cam: &Vector3<f64>,
        d: &Vector3<f64>,
        hit: Option<Hit>,
    ) -> (f64, u8) {
        let (radiance, surface) = match hit {
            Some(hit) => (
                shade(d, &hit, Some(&self.looks(d, &hit))),
                hit.material as u8,
            ),
            None => (0.02, u8::MAX),
        };
        (radiance * self.cam.vignette(dir_cam), surface)
    }

    /// What the appearance adds at `hit`: the texture's albedo there, and the extra lights.
    fn looks(&self, d: &Vector3<f64>, hit: &Hit) -> Looks<'_> {
        let p = self.eye + d * hit.t;
        // What one pixel sees of the surface: its angle times the distance, stretched where
        // the surface is seen edge on.
        let slant = hit.normal.dot(d).abs().max(0.2);
        let footprint = self.pixel_angle * hit.t / slant;
        let albedo = match (&self.cam.texture, hit.material) {
            (Some(t), Material::Plate | Material::Bore) => t.plate(&p, footprint),
            (Some(t), Material::Peg) => t.peg(&(self.peg_rot * p + self.peg_trans), footprint),
            _ => 1.0,
        };
        Looks {
            albedo,
            point: p,
            lights: &self.lights,
            shininess: self.shininess,
        }
    }

    pub(super) fn trace(&self, o: &Vector3<f64>, d: &Vector3<f64>) -> Option<Hit> {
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

    pub(super) fn trace_plate(&self, o: &Vector3<f64>, d: &Vector3<f64>, best: &mut Option<Hit>) {
        if self.trace_top_face(o, d, best) {
            return;
        }
        let floor = self.bottom.unwrap_or(f64::INFINITY);
        match self.hole {
            HoleShape::Round { radius_m, .. } => self.trace_round_hole(o, d, radius_m, floor, best),
            HoleShape::Rectangular {
                half_x_m, half_y_m, ..
            } => self.trace_rect_hole(o, d, (half_x_m, half_y_m), floor, best),
        }
    }

    /// The plate's top face outside the hole's mouth: whether the ray hits it (then nothing
    /// below can be nearer).
    fn trace_top_face(&self, o: &Vector3<f64>, d: &Vector3<f64>, best: &mut Option<Hit>) -> bool {
        let up = Vector3::z();
        if d.z < 0.0 && o.z > 0.0 {
            let t = -o.z / d.z;
            let p = o + d * t;
            let in_plate = p.x.abs() <= self.half_width && p.y.abs() <= self.half_width;
            let in_mouth = match self.hole {
                HoleShape::Round { radius_m, .. } => {
                    let mouth = radius_m + self.chamfer.0;
                    p.x * p.x + p.y * p.y < mouth * mouth
                }
                HoleShape::Rectangular {
                    half_x_m, half_y_m, ..
                } => {
                    let w = self.chamfer.0;
                    p.x.abs() < half_x_m + w && p.y.abs() < half_y_m + w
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
                return true;
            }
        }
        false
    }

    /// Inside a round hole: its chamfer cone, its bore wall and the floor of a blind one, at
    /// most `floor` deep.
    fn trace_round_hole(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        radius_m: f64,
        floor: f64,
        best: &mut Option<Hit>,
    ) {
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

    /// Inside a rectangular pocket: its lead-in's four faces, its four walls and the floor of a
    /// blind one, at most `floor` deep.
    fn trace_rect_hole(
        &self,
        o: &Vector3<f64>,
        d: &Vector3<f64>,
        (half_x_m, half_y_m): (f64, f64),
        floor: f64,
        best: &mut Option<Hit>,
    ) {
        let depth = self.thickness.min(floor);
        let (w, h) = self.chamfer;
        if h > 0.0 {
            // The lead-in's four faces, |q| = w + k z above the walls (z in [-h, 0]),
            // seen from inside.
            let k = w / h;
            for (axis, half, other_half) in [(0usize, half_x_m, half_y_m), (1, half_y_m, half_x_m)]
            {
                for s in [-1.0, 1.0] {
                    // s p[axis] - k p.z = half + w along the ray.
                    let den = s * d[axis] - k * d.z;
                    if den.abs() < 1e-15 {
                        continue;
                    }
                    let t = (half + w - s * o[axis] + k * o.z) / den;
                    let p = o + d * t;
                    if t > 1e-9
                        && p.z <= 0.0
                        && p.z >= -h
                        && p[1 - axis].abs() <= other_half + w + k * p.z
                    {
                        let mut n = Vector3::new(0.0, 0.0, k);
                        n[axis] = -s;
                        keep_bore(best, t, n.normalize(), -p.z);
                    }
                }
            }
        }
        // The four walls, seen from inside, and the floor of a blind hole.
        for (axis, half, other_half) in [(0usize, half_x_m, half_y_m), (1, half_y_m, half_x_m)] {
            if d[axis].abs() < 1e-15 {
                continue;
            }
            for s in [-1.0, 1.0] {
                let t = (s * half - o[axis]) / d[axis];
                let p = o + d * t;
                if t > 1e-9 && p[1 - axis].abs() <= other_half && p.z <= -h && p.z >= -depth {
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

    /// The floor of a blind hole, where `inside` says a point of its plane is within the hole.
    pub(super) fn floor_hit(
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

    pub(super) fn trace_peg(&self, o: &Vector3<f64>, d: &Vector3<f64>, best: &mut Option<Hit>) {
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

/// The extra lights' diffuse light and highlights at a hit of normal `n` (toward the camera),
/// seen from `to_camera`, of (textured) `albedo` and `specular`.
#[inline(never)]
fn extra_lights(
    n: &Vector3<f64>,
    to_camera: &Vector3<f64>,
    albedo: f64,
    specular: f64,
    l: &Looks<'_>,
) -> f64 {
    let mut lit = 0.0;
    for (position, intensity) in l.lights {
        let Some(to) = (position - l.point).try_normalize(1e-12) else {
            continue;
        };
        let n_l = n.dot(&to);
        if n_l <= 0.0 {
            continue;
        }
        let half = (to + to_camera).normalize();
        let highlight = n.dot(&half).max(0.0).powf(l.shininess);
        lit += intensity * (albedo * 0.9 * n_l + specular * highlight);
    }
    lit
}

/// Metal under a ring light at the lens, reflecting a room lit from above; with `looks`, its
/// albedo textured and the extra lights' diffuse light and highlights added (no shadows).
pub(super) fn shade(d: &Vector3<f64>, hit: &Hit, looks: Option<&Looks<'_>>) -> f64 {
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
    let lit = match looks {
        None => albedo * (0.08 + 0.9 * diffuse) + specular * glint + mirror * room,
        Some(l) => {
            let albedo = albedo * l.albedo;
            albedo * (0.08 + 0.9 * diffuse)
                + specular * glint
                + mirror * room
                + extra_lights(&n, &to_light, albedo, specular, l)
        }
    };
    // Light reaching into the hole falls off with depth.
    let occlusion = if hit.material == Material::Bore {
        (-hit.depth_m / 1.5e-3).exp()
    } else {
        1.0
    };
    lit * occlusion
}
