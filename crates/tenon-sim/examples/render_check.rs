//! Writes a few camera frames to /tmp for a look (not part of the test suite).
#![allow(clippy::unwrap_used, missing_docs)]
use nalgebra::Vector3;
use tenon_core::Pose;
use tenon_sim::camera::{Camera, CameraConfig};
use tenon_sim::{ContactSim, SimConfig};

fn main() {
    for (name, x, y) in [
        ("centre", 0.0, 0.0),
        ("toward", 0.0, 4.0),
        ("away", 0.0, -4.0),
        ("side", 3.0, 0.0),
    ] {
        let params = SimConfig::default().to_params().unwrap();
        let down =
            nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
        let sim =
            ContactSim::new(params, Pose::new(Vector3::new(x, y, 41.0) * 1e-3, down)).unwrap();
        let mut cam = Camera::new(&CameraConfig::default(), &sim, 1).unwrap();
        let roi = cam.render_roi(&sim);
        std::fs::write(
            format!("/tmp/roi-{name}.png"),
            tenon_sim::png::encode(roi.width, roi.height, 1, &roi.pixels),
        )
        .unwrap();
        let full = cam.render_full(&sim);
        std::fs::write(
            format!("/tmp/full-{name}.png"),
            tenon_sim::png::encode(full.width, full.height, 1, &full.pixels),
        )
        .unwrap();
        println!("{name}: black {}", roi.black_pixels());
    }
}
