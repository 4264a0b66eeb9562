//! The PyPI `netft` package (installed by the test command) reads the Net F/T emulator as a
//! box: single measurements, streaming, its software tare (tests/peer/netft_peer.py).
//!
//! `scripts/test.sh` sets `TENON_PEER_PYTHON`; when it is set, the check must pass. Run by
//! hand without it, the test says it was skipped. `netft` has no port parameter, so this test
//! binds the RDT port 49152 on 127.0.0.1 and is the only one that does.

use std::process::Command;

use tenon_ft::netft_emu::{NetFtEmulator, NetFtEmulatorConfig};

#[test]
fn the_netft_package_reads_the_emulator() {
    let Ok(python) = std::env::var("TENON_PEER_PYTHON") else {
        eprintln!("skipped: TENON_PEER_PYTHON is not set (scripts/test.sh sets it)");
        return;
    };
    let emu = NetFtEmulator::start(&NetFtEmulatorConfig::default())
        .unwrap_or_else(|e| panic!("{e} (is something else on UDP 49152?)"));
    // 1e6 counts per N and per N m.
    emu.set_wrench([1.5, -2.0, 12.25, 0.1, -0.2, 0.05]);
    let counts = [
        "1500000", "-2000000", "12250000", "100000", "-200000", "50000",
    ];
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peer/netft_peer.py");
    let out = Command::new(&python)
        .arg(script)
        .args(counts)
        .output()
        .unwrap_or_else(|e| panic!("starting {python}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("PEER OK"),
        "netft peer failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    assert!(emu.records_sent() > 10);
}
