//! TensorBoard's own reader (the `tensorboard` Python package, installed by the test command)
//! reads the event files the metrics sink writes, tags, steps and values.
//!
//! `scripts/test.sh` sets `TENON_PEER_PYTHON` to its venv's Python; when it is set, the check
//! must pass. Run by hand without it, the test says it was skipped.

use std::process::Command;

use tenon_agent::metrics::MetricsSink;

#[test]
fn tensorboard_reads_our_event_files() {
    let Ok(python) = std::env::var("TENON_PEER_PYTHON") else {
        eprintln!("skipped: TENON_PEER_PYTHON is not set (scripts/test.sh sets it)");
        return;
    };
    let dir = std::env::temp_dir().join(format!("tenon-tb-peer-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
    let mut m = MetricsSink::open(&dir).unwrap_or_else(|e| panic!("{e}"));
    for step in [10_u64, 20, 300_000] {
        m.scalar(step, "charts/episode_reward", step as f64 * 0.5)
            .unwrap_or_else(|e| panic!("{e}"));
    }
    m.scalar(20, "losses/td_loss", -0.125)
        .unwrap_or_else(|e| panic!("{e}"));
    m.flush().unwrap_or_else(|e| panic!("{e}"));
    drop(m);
    let file = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{e}"))
        .flatten()
        .map(|e| e.path())
        .find(|p| p.to_string_lossy().contains("events.out.tfevents"))
        .unwrap_or_else(|| panic!("no event file"));
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../../scripts/read_tfevents.py"
    );
    let out = Command::new(&python)
        .arg(script)
        .arg(&file)
        .output()
        .unwrap_or_else(|e| panic!("running {python}: {e}"));
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let got: serde_json::Value =
        serde_json::from_slice(&out.stdout).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(
        got["charts/episode_reward"],
        serde_json::json!([[10, 5.0], [20, 10.0], [300_000, 150_000.0]])
    );
    assert_eq!(got["losses/td_loss"], serde_json::json!([[20, -0.125]]));
}
