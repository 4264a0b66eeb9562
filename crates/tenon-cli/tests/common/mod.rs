//! Helpers shared by the CLI's end-to-end tests.
#![allow(clippy::unwrap_used, dead_code)]

use std::process::{Command, Output};

/// The `tenon` binary under test.
pub fn tenon() -> Command {
    Command::new(env!("CARGO_BIN_EXE_tenon"))
}

/// Runs `cmd`, asserting that it succeeds (its stderr is the failure message).
pub fn run_ok(cmd: &mut Command) -> Output {
    let out = cmd.output().unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

/// A cell file's settings for the emulator `sim`: its address and ports, and its hole pose.
pub fn cell_config(sim: &tenon_ursim::UrSim) -> tenon_ur::UrCellConfig {
    tenon_ur::UrCellConfig::for_emulator(
        sim.rtde_addr(),
        sim.dashboard_addr(),
        sim.script_addr(),
        sim.hole_pose(),
        sim.tcp_to_peg_bottom_mm(),
    )
}
