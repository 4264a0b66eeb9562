//! Cells the fixture tests replay their episodes on.

use tenon_core::geometry::ShapeKind;
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};

/// The physics of examples/shift-remounted-cell.toml with the rectangular peg: friction 0.45, a
/// grasp 0.3 mm off and tilted 0.3 deg, random starts and a hole estimate 3.5-4.5 mm off. Its
/// camera changes nothing when the actions are given, so there is none.
pub fn remounted_rectangular() -> (SimCellConfig, EnvConfig) {
    let mut cell = SimCellConfig::default();
    cell.sim.geometry.shape = ShapeKind::Rectangular;
    cell.sim.contact.friction = 0.45;
    cell.sim.grasp.offset_mm = [0.3, 0.0, 0.0];
    cell.sim.grasp.tilt_rpy_deg = [0.0, 0.3, 0.0];
    cell.camera = None;
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        hole_estimate_error_mm: [3.5, 4.5],
        ..Default::default()
    };
    (cell, cfg)
}
