//! The spiral baseline through the emulator (RTDE, our control program, the UR cell's guarded
//! moves) scores as it does on the in-process simulator for the same seeds.
#![allow(clippy::unwrap_used)]

mod common;

use tenon_task::cell::SimCellConfig;
use tenon_task::env::EnvConfig;
use tenon_task::eval::{CellBench, ProtocolRun, Row, SimBench, run_protocol};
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
    // One protocol on both: the in-process simulator (`tenon eval --policy spiral --rows
    // RT,FT`) and the emulator's cell (`tenon eval --cell ... --rows RT,FT`).
    let random = |_: &tenon_task::env::TaskGeometry| -> Box<dyn Policy> {
        Box::new(tenon_task::RandomPolicy::default())
    };
    let run = ProtocolRun {
        episodes: EPISODES,
        seed: 0,
        with_traces: false,
        jobs: 1,
    };
    let rows = [Row::Rt, Row::Ft];
    let mut in_process = SimBench {
        env: EnvConfig::default(),
        cell: SimCellConfig::default(),
    };
    let (reference, ended) = run_protocol(
        &mut in_process,
        (&make, &random),
        run,
        &rows,
        &mut |_| {},
        None,
    );
    ended.unwrap();
    let cell = UrCell::connect(&cell_cfg).unwrap();
    let mut emulated = CellBench::new(cell, EnvConfig::default(), geometry, None);
    let (report, ended) = run_protocol(
        &mut emulated,
        (&make, &random),
        run,
        &rows,
        &mut |_| {},
        None,
    );
    ended.unwrap();
    assert_eq!(report.table3.len(), 2);
    for (got, want) in report.table3.iter().zip(&reference.table3) {
        let row = &got.row;
        assert_eq!(row, &want.row);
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
    }
    assert_eq!(sim.snapshot().protective_stops, 0);
}
