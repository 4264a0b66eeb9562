//! The UR cell reading an external FT 300 (its emulator on a pty) instead of the UR's own
//! wrench: the TCS sees the sensor's readings, and a stale or stopped sensor stops the motion
//! as a fault.
#![allow(clippy::unwrap_used)]

mod common;

use std::time::Duration;

use tenon_core::{Pose, Wrench};
use tenon_ft::{Ft300Emulator, Ft300Faults};
use tenon_task::cell::{Cell, PollAction};
use tenon_ur::CellError;
use tenon_ur::{FtKind, UrCell};
use tenon_ursim::{UrSim, UrSimConfig};

fn setup() -> (UrSim, Ft300Emulator, UrCell) {
    let sim = UrSim::start(&UrSimConfig {
        time_scale: 2.0,
        ..UrSimConfig::on_free_ports()
    })
    .unwrap();
    let ft = Ft300Emulator::start().unwrap();
    let mut cfg = common::cell_config(&sim);
    cfg.ft.kind = FtKind::Ft300;
    cfg.ft.device = Some(ft.path().to_string());
    // A loaded CI machine may delay a pty frame; 40 ms is still four RTDE cycles.
    cfg.ft.max_age_ms = 40.0;
    let cell = UrCell::connect(&cfg).unwrap();
    (sim, ft, cell)
}

#[test]
fn the_tcs_reads_the_external_sensor() {
    let (_sim, ft, mut cell) = setup();
    ft.set_wrench([0.0, 0.0, -7.5, 0.0, 0.0, 0.0]);
    std::thread::sleep(Duration::from_millis(50));
    let w = cell.read_wrench().unwrap();
    assert!((w.force_n.z + 7.5).abs() < 1e-9, "{w:?}");
    let start = cell.base_from_tcp();
    let mut target = start;
    target.translation_m.z -= 2e-3;
    let mut seen = Vec::new();
    cell.move_guarded(&target, &mut |_: &Pose, w: &Wrench| {
        seen.push(w.force_n.z);
        PollAction::Continue
    })
    .unwrap();
    assert!(seen.len() > 10);
    assert!(seen.iter().all(|f| (f + 7.5).abs() < 1e-9));
}

#[test]
fn a_stalled_sensor_stops_the_motion_as_a_fault() {
    let (sim, ft, mut cell) = setup();
    std::thread::sleep(Duration::from_millis(50));
    let start = cell.base_from_tcp();
    let mut target = start;
    target.translation_m.z -= 20e-3;
    let mut polls = 0;
    let err = cell
        .move_guarded(&target, &mut |_: &Pose, _: &Wrench| {
            polls += 1;
            if polls == 20 {
                ft.set_faults(Ft300Faults {
                    stall: true,
                    ..Default::default()
                });
            }
            PollAction::Continue
        })
        .unwrap_err();
    assert!(
        matches!(&err, CellError::Ft(tenon_ft::FtError::Stale { .. })),
        "{err}"
    );
    std::thread::sleep(Duration::from_millis(100));
    let snap = sim.snapshot();
    assert!(!snap.moving, "the robot must stop");
    assert!(
        snap.base_from_tcp.translation_m.z > target.translation_m.z + 10e-3,
        "stopped early, far from the target"
    );
}

#[test]
fn a_missing_sensor_device_fails_before_the_robot_moves() {
    let sim = UrSim::start(&UrSimConfig::on_free_ports()).unwrap();
    let mut cfg = common::cell_config(&sim);
    cfg.ft.kind = FtKind::Ft300;
    cfg.ft.device = Some("/dev/tenon-no-such-tty".into());
    let err = tenon_core::error::chain(&UrCell::connect(&cfg).unwrap_err());
    assert!(err.contains("/dev/tenon-no-such-tty"), "{err}");
    assert_eq!(sim.snapshot().programs_loaded, 0);
    cfg.ft.device = None;
    assert!(matches!(UrCell::connect(&cfg), Err(CellError::Config(_))));
}

#[test]
fn the_cell_reads_a_net_ft_too() {
    let sim = UrSim::start(&UrSimConfig::on_free_ports()).unwrap();
    let ft = tenon_ft::NetFtEmulator::start(&tenon_ft::NetFtEmulatorConfig {
        rdt_port: 0,
        ..Default::default()
    })
    .unwrap();
    ft.set_wrench([0.0, 1.0, -4.0, 0.0, 0.0, 0.0]);
    let mut cfg = common::cell_config(&sim);
    cfg.ft.kind = FtKind::Netft;
    cfg.ft.device = Some("127.0.0.1".into());
    cfg.ft.rdt_port = ft.rdt_addr().port();
    cfg.ft.http_port = ft.http_addr().port();
    cfg.ft.max_age_ms = 40.0;
    let mut cell = UrCell::connect(&cfg).unwrap();
    std::thread::sleep(Duration::from_millis(20));
    let w = cell.read_wrench().unwrap();
    assert!(
        (w.force_n.z + 4.0).abs() < 1e-6 && (w.force_n.y - 1.0).abs() < 1e-6,
        "{w:?}"
    );
}
