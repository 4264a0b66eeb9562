//! The camera against what a camera must show: the hole dark and the plate lit, the blind spot,
//! seeds, the adaptive renderer against tracing every pixel, noise and blur.
use super::trace::{Material, shade};
use super::*;
use crate::config::SimConfig;

fn sim_with_tip_at(x_mm: f64, y_mm: f64, z_mm: f64) -> ContactSim {
    let params = SimConfig::default().to_params().unwrap();
    let down = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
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
    assert!(shade(&slanted, &wall, None) < shade(&down, &beside, None));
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
    let down = nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let sim = ContactSim::new(params, Pose::new(Vector3::new(0.0, 0.035, 0.045), down)).unwrap();
    let cam = Camera::new(&CameraConfig::default(), &sim, 0).unwrap();
    let scene = Scene::new(&cam, &sim);
    let hit = scene
        .trace(&Vector3::new(0.0, 0.0, 0.05), &Vector3::new(0.0, 0.0, -1.0))
        .unwrap();
    assert_eq!(hit.material, Material::Bore);
    assert!((hit.t - 0.062).abs() < 1e-12 && (hit.depth_m - 0.012).abs() < 1e-12);
    assert!(shade(&Vector3::new(0.0, 0.0, -1.0), &hit, None) < 0.01);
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
            exposure_gain: 0.0,
            ..Default::default()
        },
        CameraConfig {
            exposure_gain: f64::NAN,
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
        // Issue 27: the default region's square and plane, and a region off the frame.
        CameraConfig {
            roi_side_mm: f64::NAN,
            ..Default::default()
        },
        CameraConfig {
            roi_side_mm: 1e300,
            ..Default::default()
        },
        CameraConfig {
            roi_plane_below_tip_mm: -1e9,
            ..Default::default()
        },
        CameraConfig {
            roi_px: Some([[0.0, 0.0], [1e9, 0.0], [1e9, 1e9], [0.0, 1e9]]),
            ..Default::default()
        },
    ] {
        assert!(Camera::new(&cfg, &sim, 0).is_err(), "{cfg:?}");
    }
}

#[test]
fn the_exposure_gain_brightens_and_darkens_the_crop() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let mean = |gain: f64| {
        let cfg = CameraConfig {
            exposure_gain: gain,
            ..quiet()
        };
        let mut cam = Camera::new(&cfg, &sim, 0).unwrap();
        cam.begin_episode();
        let img = cam.render_roi(&sim);
        img.pixels.iter().map(|p| f64::from(*p)).sum::<f64>() / img.pixels.len() as f64
    };
    let (dark, nominal, bright) = (mean(0.6), mean(1.0), mean(1.4));
    assert!(dark < 0.7 * nominal, "{dark} {nominal}");
    assert!(bright > 1.2 * nominal, "{bright} {nominal}");
}

/// The quiet camera with `appearance`.
fn looking(appearance: Appearance) -> CameraConfig {
    CameraConfig {
        appearance,
        ..quiet()
    }
}

/// Pixels of two images that differ by more than `levels` grey levels.
fn differing(a: &GrayImage, b: &GrayImage, levels: u8) -> usize {
    a.pixels
        .iter()
        .zip(&b.pixels)
        .filter(|(x, y)| x.abs_diff(**y) > levels)
        .count()
}

fn mean(img: &GrayImage) -> f64 {
    img.pixels.iter().map(|&p| f64::from(p)).sum::<f64>() / img.pixels.len() as f64
}

#[test]
fn the_default_appearance_is_off_and_is_not_written() {
    let cfg = CameraConfig::default();
    assert!(cfg.appearance.is_off());
    let text = toml::to_string(&cfg).unwrap();
    assert!(!text.contains("appearance"), "{text}");
    // A table naming it reads back.
    let back: CameraConfig =
        toml::from_str("[appearance]\ntexture = 0.5\nvignetting = 0.2\n").unwrap();
    assert_eq!(back.appearance.texture, 0.5);
    assert!(!back.appearance.is_off());
}

#[test]
fn the_texture_marks_the_metal_from_its_seed() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let render = |a: Appearance| Camera::new(&looking(a), &sim, 0).unwrap().render_roi(&sim);
    let plain = render(Appearance::default());
    let textured = |seed| {
        render(Appearance {
            texture: 0.6,
            texture_seed: seed,
            ..Appearance::default()
        })
    };
    let (a, b, c) = (textured(1), textured(1), textured(2));
    assert_eq!(a, b, "the same seed, the same marks");
    assert!(differing(&a, &c, 2) > 500, "another seed, other marks");
    // Grain, rings, scratches and stains change the plate almost everywhere, a little.
    let changed = differing(&plain, &a, 2);
    assert!(changed > 3000, "{changed} pixels changed");
    assert!(
        (mean(&plain) - mean(&a)).abs() < 25.0,
        "{} {}",
        mean(&plain),
        mean(&a)
    );
}

#[test]
fn an_extra_light_brightens_the_plate_and_adds_a_highlight() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let plain = Camera::new(&quiet(), &sim, 0).unwrap().render_roi(&sim);
    let lit = Camera::new(
        &looking(Appearance {
            lights: vec![Light {
                position_mm: [0.0, 60.0, 300.0],
                intensity: 0.8,
            }],
            roughness: 0.1,
            ..Appearance::default()
        }),
        &sim,
        0,
    )
    .unwrap()
    .render_roi(&sim);
    assert!(
        mean(&lit) > mean(&plain) + 5.0,
        "{} {}",
        mean(&lit),
        mean(&plain)
    );
    // Nothing gets darker.
    assert!(
        lit.pixels
            .iter()
            .zip(&plain.pixels)
            .all(|(l, p)| *l + 1 >= *p)
    );
}

#[test]
fn vignetting_darkens_the_corners_not_the_centre() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let frame = |v| {
        let cfg = looking(Appearance {
            vignetting: v,
            ..Appearance::default()
        });
        Camera::new(&cfg, &sim, 0).unwrap().render_full(&sim)
    };
    let (plain, dim) = (frame(0.0), frame(0.5));
    // The light kept, over the lit pixels, near the centre and near the corners (the last
    // tenth of the way out).
    let (w, h) = (plain.width as f64, plain.height as f64);
    let corner = 0.5 * w.hypot(h);
    let (mut centre, mut rim) = (Vec::new(), Vec::new());
    for (k, (p, d)) in plain.pixels.iter().zip(&dim.pixels).enumerate() {
        if *p < 20 {
            continue;
        }
        let (x, y) = (
            (k % plain.width) as f64 + 0.5,
            (k / plain.width) as f64 + 0.5,
        );
        let r = (x - 0.5 * w).hypot(y - 0.5 * h) / corner;
        let kept = f64::from(*d) / f64::from(*p);
        if r < 0.1 {
            centre.push(kept);
        } else if r > 0.9 {
            rim.push(kept);
        }
    }
    let avg = |v: &[f64]| v.iter().sum::<f64>() / v.len().max(1) as f64;
    assert!(
        centre.len() > 100 && rim.len() > 100,
        "{} {}",
        centre.len(),
        rim.len()
    );
    assert!(avg(&centre) > 0.97, "centre keeps {}", avg(&centre));
    assert!(avg(&rim) < 0.7, "corners keep {}", avg(&rim));
}

#[test]
fn a_loose_mount_moves_the_view_and_not_the_calibration() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let loose = looking(Appearance {
        mount_jitter_mm: 1.0,
        mount_jitter_deg: 1.0,
        roi_jitter_px: 3.0,
        ..Appearance::default()
    });
    let calibrated = Camera::new(&quiet(), &sim, 7).unwrap();
    let mut cam = Camera::new(&loose, &sim, 7).unwrap();
    // A policy reads the calibration, which is the nominal camera's.
    assert_eq!(cam.crop_rays(), calibrated.crop_rays());
    let first = cam.render_roi(&sim);
    cam.begin_episode();
    let second = cam.render_roi(&sim);
    assert!(
        differing(&first, &second, 3) > 200,
        "each episode the camera sits elsewhere"
    );
    assert_eq!(cam.crop_rays(), calibrated.crop_rays());
    // The same seed draws the same mounts.
    let mut again = Camera::new(&loose, &sim, 7).unwrap();
    assert_eq!(again.render_roi(&sim), first);
    again.begin_episode();
    assert_eq!(again.render_roi(&sim), second);
}

#[test]
fn bad_appearances_are_refused_with_the_field_named() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let light = |intensity| Light {
        position_mm: [0.0, 0.0, 300.0],
        intensity,
    };
    for (a, field) in [
        (
            Appearance {
                texture: 2.0,
                ..Appearance::default()
            },
            "appearance.texture",
        ),
        (
            Appearance {
                roughness: 0.001,
                ..Appearance::default()
            },
            "appearance.roughness",
        ),
        (
            Appearance {
                vignetting: f64::NAN,
                ..Appearance::default()
            },
            "appearance.vignetting",
        ),
        (
            Appearance {
                mount_jitter_mm: 50.0,
                ..Appearance::default()
            },
            "mount_jitter_mm",
        ),
        (
            Appearance {
                lights: vec![light(1.0); 9],
                ..Appearance::default()
            },
            "lights",
        ),
        (
            Appearance {
                lights: vec![light(-1.0)],
                ..Appearance::default()
            },
            "lights[0].intensity",
        ),
    ] {
        let e = Camera::new(&looking(a), &sim, 0).err();
        let e = e.map(|e| tenon_core::error::chain(&e)).unwrap_or_default();
        assert!(e.contains(field), "{field}: {e}");
    }
}

/// A photograph of stripes 2 mm wide on a 40 mm plate, written to a temporary file.
fn striped_photo(name: &str, dark: u8) -> std::path::PathBuf {
    let (w, h) = (200usize, 200usize);
    let pixels: Vec<u8> = (0..w * h)
        .map(|k| if (k % w / 10) % 2 == 0 { 200 } else { dark })
        .collect();
    let bytes = crate::png::encode(w, h, 1, &pixels).unwrap();
    let path = std::env::temp_dir().join(format!("tenon-photo-{}-{name}.png", std::process::id()));
    std::fs::write(&path, bytes).unwrap();
    path
}

#[test]
fn a_photograph_of_the_plate_modulates_its_albedo() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let path = striped_photo("stripes", 60);
    let photo = |p: std::path::PathBuf| Appearance {
        plate_texture: Some(p),
        plate_texture_mm: 40.0,
        ..Appearance::default()
    };
    let plain = Camera::new(&quiet(), &sim, 0).unwrap().render_roi(&sim);
    let a = Camera::new(&looking(photo(path.clone())), &sim, 0)
        .unwrap()
        .render_roi(&sim);
    let b = Camera::new(&looking(photo(path.clone())), &sim, 0)
        .unwrap()
        .render_roi(&sim);
    assert_eq!(a, b);
    assert!(
        differing(&plain, &a, 5) > 2000,
        "{}",
        differing(&plain, &a, 5)
    );
    // The albedo's mean is kept: the stripes brighten as much as they darken.
    assert!(
        (mean(&plain) - mean(&a)).abs() < 20.0,
        "{} {}",
        mean(&plain),
        mean(&a)
    );
    // A relative path is the naming file's folder's.
    let mut rel = photo(path.file_name().unwrap().into());
    rel.resolve_relative_to(&std::env::temp_dir());
    assert_eq!(rel.plate_texture.as_deref(), Some(path.as_path()));
    rel.check_files().unwrap();
}

#[test]
fn a_missing_or_black_photograph_is_refused_with_its_path() {
    let sim = sim_with_tip_at(3.0, 0.0, 1.0);
    let missing = std::env::temp_dir().join("tenon-no-such-photo.png");
    let black = striped_photo("black", 0);
    std::fs::write(&black, crate::png::encode(4, 4, 1, &[0; 16]).unwrap()).unwrap();
    for (path, says) in [
        (missing, "tenon-no-such-photo.png"),
        (black.clone(), "black"),
    ] {
        let a = Appearance {
            plate_texture: Some(path),
            ..Appearance::default()
        };
        let e = a.check_files().err().map(|e| tenon_core::error::chain(&e));
        assert!(e.as_deref().unwrap_or("").contains(says), "{e:?}");
        assert!(Camera::new(&looking(a), &sim, 0).is_err());
    }
}

/// Ranges over every part the randomisation draws.
fn every_range() -> CameraRandomization {
    CameraRandomization {
        texture: Some([0.1, 0.7]),
        lights: Some([1, 3]),
        roughness: Some([0.1, 0.4]),
        vignetting: Some([0.1, 0.3]),
        exposure_gain: Some([0.8, 1.2]),
        noise: Some([0.01, 0.02]),
        blur_px: Some([0.5, 1.0]),
        mount_jitter_mm: Some(0.4),
        mount_jitter_deg: Some(0.3),
        roi_jitter_px: Some(1.5),
        ..CameraRandomization::default()
    }
}

#[test]
fn the_randomisation_off_draws_nothing_and_changes_nothing() {
    let base = quiet();
    let off = CameraRandomization::default();
    assert!(off.is_off());
    let mut rng = Rng::seed_from_u64(5);
    assert_eq!(off.draw(&base, &mut rng), base);
    // Not a draw was taken from the stream.
    assert_eq!(rng.next_u64(), Rng::seed_from_u64(5).next_u64());
    off.validate(&base).unwrap();
}

#[test]
fn the_randomisation_draws_each_part_within_its_range_from_the_seed() {
    let base = CameraConfig::default();
    let r = every_range();
    r.validate(&base).unwrap();
    let mut rng = Rng::seed_from_u64(11);
    let draws: Vec<CameraConfig> = (0..200).map(|_| r.draw(&base, &mut rng)).collect();
    let mut again = Rng::seed_from_u64(11);
    for d in &draws {
        assert_eq!(
            *d,
            r.draw(&base, &mut again),
            "the same seed draws the same cameras"
        );
        d.validate().unwrap();
        let a = &d.appearance;
        assert!((0.1..=0.7).contains(&a.texture));
        assert!((1..=3).contains(&a.lights.len()));
        for l in &a.lights {
            assert!((0.1..=0.8).contains(&l.intensity));
            assert!((-300.0..=300.0).contains(&l.position_mm[0]));
            assert!((150.0..=600.0).contains(&l.position_mm[2]));
        }
        assert!((0.1..=0.4).contains(&a.roughness));
        assert!((0.1..=0.3).contains(&a.vignetting));
        assert!((0.8..=1.2).contains(&d.exposure_gain));
        assert!((0.01..=0.02).contains(&d.noise));
        assert!((0.5..=1.0).contains(&d.blur_px));
        assert_eq!(
            [a.mount_jitter_mm, a.mount_jitter_deg, a.roi_jitter_px],
            [0.4, 0.3, 1.5]
        );
        // What the ranges leave alone stays the configured camera's.
        assert_eq!(d.position_in_tcp_mm, base.position_in_tcp_mm);
        assert_eq!(d.exposure_jitter, base.exposure_jitter);
    }
    // Every episode another plate, and every count of lights between the ends.
    let seeds: std::collections::HashSet<u64> =
        draws.iter().map(|d| d.appearance.texture_seed).collect();
    assert_eq!(seeds.len(), draws.len());
    for n in 1..=3 {
        assert!(
            draws.iter().any(|d| d.appearance.lights.len() == n),
            "{n} lights"
        );
    }
    // Two draws render two different crops.
    let sim = sim_with_tip_at(2.0, 1.0, 1.0);
    let a = Camera::new(&draws[0], &sim, 3).unwrap().render_roi(&sim);
    let b = Camera::new(&draws[1], &sim, 3).unwrap().render_roi(&sim);
    assert!(differing(&a, &b, 4) > 1000);
}

#[test]
fn bad_randomisation_ranges_are_refused_with_the_field_named() {
    let base = CameraConfig::default();
    for (r, says) in [
        (
            CameraRandomization {
                texture: Some([0.6, 0.2]),
                ..Default::default()
            },
            "randomization.camera.texture",
        ),
        (
            CameraRandomization {
                noise: Some([f64::NAN, 0.1]),
                ..Default::default()
            },
            "randomization.camera.noise",
        ),
        (
            CameraRandomization {
                lights: Some([3, 1]),
                ..Default::default()
            },
            "randomization.camera.lights",
        ),
        (
            CameraRandomization {
                light_box_mm: [[0.0, 0.0, 500.0], [0.0, 0.0, 100.0]],
                lights: Some([1, 1]),
                ..Default::default()
            },
            "light_box_mm",
        ),
        // In order, but beyond what the camera takes: at the high end.
        (
            CameraRandomization {
                texture: Some([0.5, 1.5]),
                ..Default::default()
            },
            "camera.appearance.texture",
        ),
        (
            CameraRandomization {
                lights: Some([0, 9]),
                ..Default::default()
            },
            "lights (count)",
        ),
        (
            CameraRandomization {
                mount_jitter_mm: Some(-1.0),
                ..Default::default()
            },
            "mount_jitter_mm",
        ),
        (
            CameraRandomization {
                lights: Some([1, 2]),
                light_box_mm: [[0.0, 0.0, 100.0], [0.0, 0.0, 5000.0]],
                ..Default::default()
            },
            "position_mm",
        ),
    ] {
        let err = r.validate(&base).unwrap_err();
        let text = tenon_core::error::chain(&err);
        assert!(text.contains(says), "{says}: {text}");
    }
}
