//! The Net F/T driver against the emulator on loopback: calibration over HTTP and from a
//! file, the stream, sequence gaps, a status error, a stall, and the box's bias.
#![allow(clippy::unwrap_used)]

mod common;

use common::poll_until;

use std::time::Duration;

use tenon_ft::netft_driver::{CalibrationSource, NetFt, NetFtConfig};
use tenon_ft::netft_emu::{NetFtEmulator, NetFtEmulatorConfig, NetFtFaults};
use tenon_ft::{FtError, FtSource};

fn emulator() -> NetFtEmulator {
    NetFtEmulator::start(&NetFtEmulatorConfig {
        rdt_port: 0,
        ..Default::default()
    })
    .unwrap()
}

fn config(emu: &NetFtEmulator) -> NetFtConfig {
    let mut c = NetFtConfig::new("127.0.0.1");
    c.rdt_port = emu.rdt_addr().port();
    c.calibration = CalibrationSource::Http {
        port: emu.http_addr().port(),
    };
    // Generous for a loaded CI machine.
    c.max_age = Some(Duration::from_millis(30));
    c
}

#[test]
fn streams_scaled_readings_and_zeroes() {
    let emu = emulator();
    emu.set_wrench([1.5, -2.0, 12.25, 0.1, -0.2, 0.05]);
    let mut ft = NetFt::open(&config(&emu)).unwrap();
    assert_eq!(ft.calibration().counts_per_force, 1e6);
    let w = poll_until(&mut ft, |w| (w[2] - 12.25).abs() < 1e-6);
    assert!((w[4] + 0.2).abs() < 1e-6, "{w:?}");
    ft.zero().unwrap();
    emu.set_wrench([1.5, -2.0, 14.25, 0.1, -0.2, 0.05]);
    let w = poll_until(&mut ft, |w| w[2].abs() > 1.0);
    assert!((w[2] - 2.0).abs() < 1e-6 && w[0].abs() < 1e-6, "{w:?}");
    assert!(ft.describe().contains("Net F/T"));
    // The box's own bias.
    ft.bias().unwrap();
    std::thread::sleep(Duration::from_millis(20));
    assert_eq!(emu.biases(), 1);
}

#[test]
fn calibration_from_a_file() {
    let emu = emulator();
    let path = std::env::temp_dir().join(format!("tenon-netft-{}.xml", std::process::id()));
    std::fs::write(
        &path,
        "<netft><cfgcpf>1000000</cfgcpf><cfgcpt>1000000</cfgcpt><comrdtrate>1000</comrdtrate></netft>",
    )
    .unwrap();
    let mut c = config(&emu);
    c.calibration = CalibrationSource::File(path.clone());
    emu.set_wrench([0.0, 0.0, 3.0, 0.0, 0.0, 0.0]);
    let mut ft = NetFt::open(&c).unwrap();
    poll_until(&mut ft, |w| (w[2] - 3.0).abs() < 1e-6);
    c.calibration = CalibrationSource::File("/no/such/netftapi2.xml".into());
    assert!(
        NetFt::open(&c)
            .unwrap_err()
            .to_string()
            .contains("/no/such")
    );
    let _ = std::fs::remove_file(path);
}

#[test]
fn gaps_are_counted_and_status_errors_surface() {
    let emu = emulator();
    let mut ft = NetFt::open(&config(&emu)).unwrap();
    poll_until(&mut ft, |_| true);
    emu.set_faults(NetFtFaults {
        drop_every: 4,
        ..Default::default()
    });
    std::thread::sleep(Duration::from_millis(200));
    poll_until(&mut ft, |_| true);
    let st = ft.stats();
    assert!(st.dropped >= 20, "{st:?}");
    emu.set_faults(NetFtFaults {
        status: 0x8000_0001,
        ..Default::default()
    });
    std::thread::sleep(Duration::from_millis(20));
    let err = ft.poll().unwrap_err();
    assert!(
        matches!(
            err,
            FtError::Status {
                status: 0x8000_0001
            }
        ),
        "{err}"
    );
    emu.set_faults(NetFtFaults::default());
    std::thread::sleep(Duration::from_millis(20));
    poll_until(&mut ft, |_| true);
}

#[test]
fn a_stall_is_stale() {
    let emu = emulator();
    let mut ft = NetFt::open(&config(&emu)).unwrap();
    poll_until(&mut ft, |_| true);
    emu.set_faults(NetFtFaults {
        stall: true,
        ..Default::default()
    });
    std::thread::sleep(Duration::from_millis(10));
    let _ = ft.poll();
    std::thread::sleep(Duration::from_millis(60));
    assert!(matches!(ft.poll(), Err(FtError::Stale { .. })));
}

#[test]
fn no_box_at_the_address_is_a_timeout() {
    let emu = emulator();
    let mut c = config(&emu);
    // The configuration is served, but nothing answers RDT on this port.
    let free = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    c.rdt_port = free.local_addr().unwrap().port();
    c.timeout = Duration::from_millis(200);
    let err = NetFt::open(&c).unwrap_err();
    assert!(
        matches!(err, FtError::Timeout { .. } | FtError::Io { .. }),
        "{err}"
    );
}
