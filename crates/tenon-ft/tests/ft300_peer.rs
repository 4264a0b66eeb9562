//! minimalmodbus + pyserial (installed by the test command) talk to the FT 300 emulator as to
//! a sensor: FC03 registers, FC16 stream start, stream frames and their CRCs, the jam
//! (tests/peer/ft300_minimalmodbus.py). Together with tests/ft300.rs this pins the emulator,
//! and so our driver, to what an independent Modbus client does.
//!
//! `scripts/test.sh` sets `TENON_PEER_PYTHON`; when it is set, the check must pass. Run by
//! hand without it, the test says it was skipped.

use std::process::Command;

use tenon_ft::ft300_emu::Ft300Emulator;

#[test]
fn minimalmodbus_reads_the_emulator() {
    let Ok(python) = std::env::var("TENON_PEER_PYTHON") else {
        eprintln!("skipped: TENON_PEER_PYTHON is not set (scripts/test.sh sets it)");
        return;
    };
    let emu = Ft300Emulator::start().unwrap_or_else(|e| panic!("{e}"));
    let w = [2.5, -1.25, 30.0, 0.25, -0.125, 0.002];
    emu.set_wrench(w);
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/tests/peer/ft300_minimalmodbus.py"
    );
    let out = Command::new(&python)
        .arg(script)
        .arg(emu.path())
        .args(w.iter().map(|v| v.to_string()))
        .output()
        .unwrap_or_else(|e| panic!("starting {python}: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("PEER OK"),
        "minimalmodbus peer failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    assert!(emu.jams() >= 1 && emu.modbus_requests() >= 3);
}
