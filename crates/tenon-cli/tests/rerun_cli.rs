//! `--rerun FILE.rrd` (the `rerun` feature): a recording of every step that the rerun SDK
//! from PyPI opens and finds the entities in, with as many steps as traces.csv; and a run
//! that records gives the same episodes and traces, to the byte, as one that does not.
//!
//! The read-back needs a Python with `rerun-sdk` 0.36.3 (the SDK's own version):
//! `scripts/test.sh` installs it in its peer venv and sets `TENON_PEER_PYTHON`; when it is
//! not set, the read-back is skipped and says so, and the rest still runs.
#![cfg(feature = "rerun")]

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{run_ok, tenon};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-rerun-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{e}"));
    d
}

fn fixture(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

fn read(path: &Path) -> Vec<u8> {
    std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

/// The agent on the RT and rectangular rows, 2 episodes each, cut at 12 steps, into `out`,
/// recorded to `rrd` when given.
fn eval(out: &Path, rrd: Option<&Path>) {
    let mut cmd = tenon();
    cmd.args(["eval", "--checkpoint"])
        .arg(fixture("main-job-agent.ckpt"))
        .args([
            "--rows",
            "RT,rectangular",
            "--episodes",
            "2",
            "--max-steps",
            "12",
        ])
        .args(["--seed", "50", "--jobs", "2", "--traces", "--out"])
        .arg(out);
    if let Some(rrd) = rrd {
        cmd.arg("--rerun").arg(rrd);
    }
    run_ok(&mut cmd);
}

/// Reads `rrd` back with the rerun SDK from PyPI, if `TENON_PEER_PYTHON` names a Python with
/// it: the script prints what it found, one `key value` line each.
fn read_back(rrd: &Path) -> Option<String> {
    let Ok(python) = std::env::var("TENON_PEER_PYTHON") else {
        eprintln!("read-back skipped: TENON_PEER_PYTHON is not set (scripts/test.sh sets it)");
        return None;
    };
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/read_rrd.py");
    let out = Command::new(python)
        .arg(script)
        .arg(rrd)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(
        out.status.success(),
        "read_rrd.py: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    Some(String::from_utf8_lossy(&out.stdout).into_owned())
}

/// The value of `key` in read_rrd.py's output.
fn value<'a>(found: &'a str, key: &str) -> &'a str {
    found
        .lines()
        .find_map(|l| l.strip_prefix(key)?.strip_prefix(' '))
        .unwrap_or_else(|| panic!("read_rrd.py did not report {key}:\n{found}"))
}

#[test]
fn a_recorded_evaluation_reads_back_with_every_step_and_changes_nothing() {
    let d = dir("eval");
    let rrd = d.join("eval.rrd");
    eval(&d.join("recorded"), Some(&rrd));
    eval(&d.join("plain"), None);
    for file in ["episodes.csv", "traces.csv"] {
        assert!(
            read(&d.join("recorded").join(file)) == read(&d.join("plain").join(file)),
            "{file}: a recording changed the episodes"
        );
    }
    let traces = String::from_utf8(read(&d.join("recorded/traces.csv"))).unwrap_or_default();
    let steps = traces.lines().count() - 1;
    assert!(steps >= 4 * 6, "{steps} traced steps");
    assert!(std::fs::metadata(&rrd).map(|m| m.len()).unwrap_or(0) > 0);
    // A recording is never overwritten, and a name that is not .rrd is refused, before any
    // episode runs.
    let again = tenon()
        .args(["eval", "--rows", "FT", "--episodes", "1", "--rerun"])
        .arg(&rrd)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!again.status.success());
    assert!(String::from_utf8_lossy(&again.stderr).contains("exists"));
    let bad = tenon()
        .args(["eval", "--rows", "FT", "--episodes", "1", "--rerun"])
        .arg(d.join("eval.txt"))
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains(".rrd"));

    let Some(found) = read_back(&rrd) else {
        return;
    };
    // Every step has its action, its wrench and its crop; the resets have theirs too.
    assert_eq!(value(&found, "steps"), steps.to_string(), "{found}");
    assert_eq!(value(&found, "episodes"), "4", "{found}");
    let moments = steps + 4;
    for entity in [
        "/camera/crop",
        "/camera/frame",
        "/world/tcp",
        "/wrench/Fz/value",
        "/world/truth/peg",
    ] {
        assert_eq!(
            value(&found, entity),
            moments.to_string(),
            "{entity}: {found}"
        );
    }
    assert_eq!(value(&found, "/agent/q_values"), steps.to_string());
    assert_eq!(value(&found, "q_values_len"), "33");
    assert_eq!(value(&found, "crop_size"), "100x100");
    // The actions are traces.csv's, in order.
    let traced: Vec<&str> = traces
        .lines()
        .skip(1)
        .filter_map(|l| l.split(',').nth(3))
        .collect();
    assert_eq!(value(&found, "actions"), traced.join(" "), "{found}");
}

#[test]
fn a_recorded_training_run_reads_back_with_every_step() {
    let d = dir("train");
    let rrd = d.join("train.rrd");
    let run = d.join("run");
    run_ok(
        tenon()
            .args(["train", "--steps", "40", "--out"])
            .arg(&run)
            .arg("--rerun")
            .arg(&rrd),
    );
    let Some(found) = read_back(&rrd) else {
        return;
    };
    assert_eq!(value(&found, "steps"), "40", "{found}");
    assert!(value(&found, "episodes").parse::<u32>().unwrap_or(0) >= 1);
}

#[test]
fn a_recorded_evaluation_on_the_emulated_cell_reads_back_without_simulator_truth() {
    let sim = tenon_ursim::UrSim::start(&tenon_ursim::UrSimConfig {
        time_scale: 10.0,
        ..tenon_ursim::UrSimConfig::on_free_ports()
    })
    .unwrap_or_else(|e| panic!("{e}"));
    let mut cell_cfg = common::cell_config(&sim);
    // The emulator's scene through the simulator's renderer: a camera with a whole frame.
    cell_cfg.camera.kind = tenon_ur::CameraKind::Sim;
    let d = dir("cell");
    let cell = d.join("cell.toml");
    std::fs::write(
        &cell,
        toml::to_string(&cell_cfg).unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let rrd = d.join("cell.rrd");
    run_ok(
        tenon()
            .args([
                "eval",
                "--rows",
                "FT",
                "--episodes",
                "1",
                "--max-steps",
                "8",
            ])
            .arg("--checkpoint")
            .arg(fixture("main-job-agent.ckpt"))
            .arg("--cell")
            .arg(&cell)
            .args(["--traces", "--out"])
            .arg(d.join("out"))
            .arg("--rerun")
            .arg(&rrd),
    );
    let traces = String::from_utf8(read(&d.join("out/traces.csv"))).unwrap_or_default();
    let steps = traces.lines().count() - 1;
    let Some(found) = read_back(&rrd) else {
        return;
    };
    assert_eq!(value(&found, "steps"), steps.to_string(), "{found}");
    for entity in [
        "/camera/crop",
        "/camera/frame",
        "/world/tcp",
        "/wrench/Fz/value",
    ] {
        assert_eq!(value(&found, entity), (steps + 1).to_string(), "{entity}");
    }
    assert!(
        !found.contains("/world/truth"),
        "a cell has no simulator truth:\n{found}"
    );
}
