//! Helpers shared by the emulator's tests.
#![allow(dead_code)]

use tenon_ursim::UrSim;

/// A cell file's settings for `sim`: its address and ports, and its hole pose.
pub fn cell_config(sim: &UrSim) -> tenon_ur::UrCellConfig {
    tenon_ur::UrCellConfig::for_emulator(
        sim.rtde_addr(),
        sim.dashboard_addr(),
        sim.script_addr(),
        sim.hole_pose(),
        sim.tcp_to_peg_bottom_mm(),
    )
}
