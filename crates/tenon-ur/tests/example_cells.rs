//! The example cell files shipped in `examples/` parse and pass every check, so docs/cell.md's
//! commands work as written.

use std::path::Path;

use tenon_ur::{CameraKind, FtKind, UrCellConfig};

fn load(name: &str) -> UrCellConfig {
    let p = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../../examples")
        .join(name);
    UrCellConfig::load(&p).unwrap_or_else(|e| panic!("{name}: {e}"))
}

#[test]
fn the_emulator_cell_file_is_valid() {
    let c = load("cell-ursim.toml");
    assert_eq!(c.robot.host, "127.0.0.1");
    assert_eq!(c.ft.kind, FtKind::Ur);
    assert_eq!(c.camera.kind, CameraKind::Sim);
}

#[test]
fn the_ur5e_cell_file_is_valid() {
    let c = load("cell-ur5e-ft300.toml");
    assert_eq!(c.ft.kind, FtKind::Ft300);
    assert_eq!(c.camera.kind, CameraKind::V4l);
    assert!(c.camera.roi_px.is_some());
}
