//! The unmodified `ur_rtde` Python package (1.6.5, installed by the test command) drives the
//! emulator: RTDEReceiveInterface getters; RTDEControlInterface moveL, stopL, speedL, servoL,
//! zeroFtSensor and stopScript; NOT_FOUND and IN_USE through ur_rtde and through an
//! independent raw-socket client (tests/peer/ur_rtde_peer.py).
//!
//! `scripts/test.sh` sets `TENON_PEER_PYTHON` to its venv's Python; when it is set, the check
//! must pass. Run by hand without it, the test says it was skipped. ur_rtde cannot be given
//! ports for the dashboard and script servers, so this test binds the default ports
//! 29999, 30003 and 30004 on 127.0.0.1 and is the only test that does.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use tenon_ursim::{UrSim, UrSimConfig};

#[test]
fn ur_rtde_drives_the_emulator() {
    let Ok(python) = std::env::var("TENON_PEER_PYTHON") else {
        eprintln!("skipped: TENON_PEER_PYTHON is not set (scripts/test.sh sets it)");
        return;
    };
    let sim = UrSim::start(&UrSimConfig::default())
        .unwrap_or_else(|e| panic!("{e} (is another emulator or robot driver running?)"));
    let script = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/peer/ur_rtde_peer.py");
    let mut child = Command::new(&python)
        .arg(script)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("starting {python}: {e}"));
    let deadline = Instant::now() + Duration::from_secs(120);
    while child.try_wait().ok().flatten().is_none() {
        if Instant::now() > deadline {
            let _ = child.kill();
            panic!("the ur_rtde peer did not finish in 120 s");
        }
        std::thread::sleep(Duration::from_millis(50));
    }
    let out = child
        .wait_with_output()
        .unwrap_or_else(|e| panic!("reading the peer's output: {e}"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success() && stdout.contains("PEER OK"),
        "ur_rtde peer failed ({}):\n{stdout}\n{stderr}",
        out.status
    );
    // The program it uploaded ran, and nothing tripped a protective stop.
    let snap = sim.snapshot();
    assert_eq!(snap.programs_loaded, 1);
    assert_eq!(snap.protective_stops, 0);
    sim.shutdown();
}
