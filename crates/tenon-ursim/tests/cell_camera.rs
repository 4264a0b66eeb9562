//! The UR cell with a real camera source: a folder of frames stands in for a camera, cropped by
//! the shared region-of-interest code; and the errors a user meets when configuring one.
#![allow(clippy::unwrap_used)]

mod common;

use tenon_task::cell::Cell;
use tenon_ur::CellError;
use tenon_ur::{CameraKind, UrCell};
use tenon_ursim::{UrSim, UrSimConfig};

fn emulator() -> UrSim {
    UrSim::start(&UrSimConfig::on_free_ports()).unwrap()
}

#[test]
fn a_folder_of_frames_is_the_cells_camera() {
    let sim = emulator();
    let d = std::env::temp_dir().join(format!("tenon-cell-cam-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    // Two 64x48 frames: dark, then bright.
    for (name, v) in [("000.png", 10u8), ("001.png", 200u8)] {
        std::fs::write(
            d.join(name),
            tenon_sim::png::encode(64, 48, 1, &[v; 64 * 48]).unwrap(),
        )
        .unwrap();
    }
    let mut cfg = common::cell_config(&sim);
    cfg.camera.kind = CameraKind::Files;
    cfg.camera.path = Some(d.clone());
    cfg.camera.roi_px = Some([[8.0, 4.0], [56.0, 4.0], [56.0, 44.0], [8.0, 44.0]]);
    cfg.validate().unwrap();
    let mut cell = UrCell::connect(&cfg).unwrap();
    let a = cell.capture().unwrap().unwrap();
    assert_eq!((a.width, a.height), (100, 100));
    assert!(a.pixels.iter().all(|p| *p == 10));
    let b = cell.capture().unwrap().unwrap();
    assert!(b.pixels.iter().all(|p| *p == 200));
    // The recording has ended: an error, not a stale image.
    assert!(matches!(cell.capture(), Err(CellError::Camera(_))));
    let _ = std::fs::remove_dir_all(&d);
}

#[test]
fn camera_settings_are_checked_with_clear_errors() {
    let sim = emulator();
    let mut cfg = common::cell_config(&sim);
    cfg.camera.kind = CameraKind::Files;
    cfg.camera.path = Some("/no/such/frames".into());
    let err = tenon_core::error::chain(&cfg.validate().unwrap_err());
    assert!(err.contains("roi_px"), "{err}");
    cfg.camera.roi_px = Some([[0.0, 0.0], [10.0, 10.0], [10.0, 0.0], [0.0, 10.0]]);
    let err = tenon_core::error::chain(&cfg.validate().unwrap_err());
    assert!(err.contains("convex"), "{err}");
    cfg.camera.roi_px = Some([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]);
    cfg.validate().unwrap();
    let err = tenon_core::error::chain(&UrCell::connect(&cfg).unwrap_err());
    assert!(err.contains("/no/such/frames"), "{err}");
    assert_eq!(sim.snapshot().programs_loaded, 0, "failed before the robot");
    cfg.camera.kind = CameraKind::V4l;
    let err = tenon_core::error::chain(&cfg.validate().unwrap_err());
    assert!(err.contains("camera.device"), "{err}");
    cfg.camera.device = Some("/dev/tenon-no-video".into());
    let err = tenon_core::error::chain(&UrCell::connect(&cfg).unwrap_err());
    // Without the v4l feature: how to get it; with it: the missing device.
    assert!(
        err.contains("--features v4l") || err.contains("/dev/tenon-no-video"),
        "{err}"
    );
}
