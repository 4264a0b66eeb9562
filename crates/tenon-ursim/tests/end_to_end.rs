//! The spiral baseline through the emulator (RTDE, our control program, the UR cell's guarded
//! moves) scores as it does on the in-process simulator for the same seeds.
#![allow(clippy::unwrap_used)]

mod common;

use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, PegInHoleEnv, StartMode};
use tenon_task::eval::{paper_protocol_rows, run_episodes, summarize};
use tenon_task::{Policy, SpiralPolicy};
use tenon_ur::{CameraKind, UrCell};
use tenon_ursim::{UrSim, UrSimConfig};

const EPISODES: u32 = 2;

#[test]
fn spiral_through_the_emulator_matches_the_in_process_simulator() {
    // Time scale 5: one RTDE package per 0.1 mm at 10 mm/s, the in-process cell's poll spacing.
    let sim = UrSim::start(&UrSimConfig {
        time_scale: 5.0,
        ..UrSimConfig::on_free_ports()
    })
    .unwrap();
    let mut cell_cfg = common::cell_config(&sim);
    cell_cfg.camera.kind = CameraKind::Sim;
    let geometry = cell_cfg.geometry().unwrap();
    let make = |g: &tenon_task::env::TaskGeometry| -> Box<dyn Policy> {
        Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m))
    };
    // The in-process reference: `tenon eval --policy spiral --rows RT,FT`.
    let reference = paper_protocol_rows(
        &EnvConfig::default(),
        &SimCellConfig::default(),
        &make,
        EPISODES,
        0,
        false,
        &["RT", "FT"],
    )
    .unwrap();
    let mut cell = Some(UrCell::connect(&cell_cfg).unwrap());
    for (row, k, mode) in [("RT", 1u64, StartMode::Random), ("FT", 2, StartMode::Fixed)] {
        let env_cfg = EnvConfig {
            start_mode: mode,
            ..EnvConfig::default()
        };
        let mut env = PegInHoleEnv::new(cell.take().unwrap(), env_cfg, geometry).unwrap();
        let mut policy = make(&geometry);
        let records = run_episodes(&mut env, policy.as_mut(), row, EPISODES, 1000 * k).unwrap();
        let got = summarize(&records);
        let want = reference.table3.iter().find(|r| r.row == row).unwrap();
        eprintln!("{row}: emulator {got:?}\n{row}: in-process {want:?}");
        assert_eq!(got.successes, want.successes, "{row} successes");
        let (a, b) = (
            got.mean_completion_steps.unwrap_or(0.0),
            want.mean_completion_steps.unwrap_or(0.0),
        );
        assert!(
            (a - b).abs() <= 0.15 * b.max(1.0),
            "{row}: {a} completion steps through the emulator, {b} in process"
        );
        cell = Some(env.into_cell());
    }
    assert_eq!(sim.snapshot().protective_stops, 0);
}
