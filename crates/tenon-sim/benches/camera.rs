//! `cargo bench -p tenon-sim --bench camera`: 100x100 agent frames per second, single thread,
//! the best of 10 batches of 200 frames per pose; the last rows with the appearance of
//! examples/shift-metal-cell.toml (texture, two lights, vignetting, a loose mount), whole and
//! part by part.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use nalgebra::Vector3;
use tenon_core::Pose;
use tenon_sim::camera::{Appearance, Camera, CameraConfig, Light};
use tenon_sim::{ContactSim, SimConfig};

fn main() {
    println!(
        "| peg tip offset from the hole | frames/s (100x100, noise and blur on) | black pixels |"
    );
    println!("|---|---:|---:|");
    // The appearance of examples/shift-metal-cell.toml.
    let metal = CameraConfig {
        appearance: Appearance {
            texture: 0.5,
            texture_seed: 3,
            roughness: 0.15,
            vignetting: 0.3,
            mount_jitter_mm: 0.5,
            mount_jitter_deg: 0.5,
            roi_jitter_px: 2.0,
            lights: vec![
                Light {
                    position_mm: [120.0, 80.0, 400.0],
                    intensity: 0.6,
                },
                Light {
                    position_mm: [-200.0, -50.0, 150.0],
                    intensity: 0.3,
                },
            ],
            ..Appearance::default()
        },
        ..CameraConfig::default()
    };
    let plain = CameraConfig::default();
    let part = |a: Appearance| CameraConfig {
        appearance: a,
        ..CameraConfig::default()
    };
    let tex = part(Appearance {
        texture: 0.5,
        texture_seed: 3,
        ..Appearance::default()
    });
    let lights = part(Appearance {
        lights: metal.appearance.lights.clone(),
        roughness: 0.15,
        ..Appearance::default()
    });
    let vig = part(Appearance {
        vignetting: 0.3,
        ..Appearance::default()
    });
    let jit = part(Appearance {
        mount_jitter_mm: 0.5,
        mount_jitter_deg: 0.5,
        roi_jitter_px: 2.0,
        ..Appearance::default()
    });
    for (name, x, y, cfg) in [
        ("centred, 1 mm above", 0.0, 0.0, &plain),
        ("3 mm aside", 3.0, 0.0, &plain),
        ("4 mm toward the camera", 0.0, 4.0, &plain),
        ("3 mm aside, the metal cell's appearance", 3.0, 0.0, &metal),
        ("3 mm aside, its texture alone", 3.0, 0.0, &tex),
        ("3 mm aside, its two lights alone", 3.0, 0.0, &lights),
        ("3 mm aside, its vignetting alone", 3.0, 0.0, &vig),
        ("3 mm aside, its loose mount alone", 3.0, 0.0, &jit),
    ] {
        let params = SimConfig::default().to_params().unwrap();
        let down =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let sim =
            ContactSim::new(params, Pose::new(Vector3::new(x, y, 41.0) * 1e-3, down)).unwrap();
        let mut cam = Camera::new(cfg, &sim, 1).unwrap();
        // The best of 10 batches of 200 frames: on a shared machine the slowest batches
        // measure the neighbours, the fastest the renderer.
        let mut best = f64::INFINITY;
        let mut black = 0;
        for _ in 0..10 {
            let start = Instant::now();
            for _ in 0..200 {
                black = cam.render_roi(&sim).black_pixels();
            }
            best = best.min(start.elapsed().as_secs_f64() / 200.0);
        }
        println!("| {name} | {:.0} | {black} |", 1.0 / best);
    }
}
