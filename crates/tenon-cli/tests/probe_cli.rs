//! `tenon probe` end to end: the shipped example runs, writes a trace with one row per sub-step,
//! is bit-for-bit reproducible, and a bad scenario is a clear error with a non-zero exit.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use std::path::{Path, PathBuf};
mod common;

use common::{run_ok, tenon};

fn example() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/probe-tilted-insertion.toml")
}

fn scratch(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("tenon-probe-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir.join(name)
}

#[test]
fn example_scenario_writes_a_reproducible_trace() {
    let (a, b) = (scratch("a.csv"), scratch("b.csv"));
    for out in [&a, &b] {
        let run = run_ok(
            tenon()
                .args(["probe", "--scenario"])
                .arg(example())
                .arg("--out")
                .arg(out),
        );
        let stdout = String::from_utf8_lossy(&run.stdout);
        assert!(
            stdout.contains("0 sub-steps above the solver tolerance"),
            "{stdout}"
        );
    }
    let text = std::fs::read_to_string(&a).unwrap();
    assert_eq!(
        text,
        std::fs::read_to_string(&b).unwrap(),
        "same scenario and seed, different trace"
    );
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    assert!(header.contains(&"sensor_fz_n") && header.contains(&"peg_tip_rim_points"));
    let rows: Vec<Vec<f64>> = lines
        .map(|l| l.split(',').map(|v| v.parse::<f64>().unwrap()).collect())
        .collect();
    assert!(rows.len() > 60, "only {} rows", rows.len());
    assert!(rows.iter().all(|r| r.len() == header.len()));
    // The peg meets the chamfer: some row has rim contact and a downward-pointing tip force.
    let rim = header
        .iter()
        .position(|h| *h == "peg_tip_rim_points")
        .unwrap();
    let tip_fz = header.iter().position(|h| *h == "tip_fz_n").unwrap();
    assert!(rows.iter().any(|r| r[rim] > 0.0 && r[tip_fz] > 0.5));
    // No partial file is left behind.
    assert!(!a.with_extension("csv.partial").exists());
}

#[test]
fn a_bad_scenario_is_a_clear_error() {
    let bad = scratch("bad.toml");
    std::fs::write(
        &bad,
        "[sim.geometry]\nhole_radius_mm = 9.0\n[[path]]\nby_mm = [0.0, 0.0, -1.0]\n",
    )
    .unwrap();
    let run = tenon()
        .args(["probe", "--scenario"])
        .arg(&bad)
        .arg("--out")
        .arg(scratch("bad.csv"))
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("clearance"), "{err}");
    let missing = tenon()
        .args(["probe", "--scenario", "/nonexistent/x.toml", "--out"])
        .arg(scratch("m.csv"))
        .output()
        .unwrap();
    assert!(!missing.status.success());
    let err = String::from_utf8_lossy(&missing.stderr);
    assert!(
        err.contains("probe scenario /nonexistent/x.toml: No such file"),
        "{err}"
    );
}

/// Issue 17 item 7: `--out` through a symlink writes its target and keeps the link; a device
/// or a folder is refused before anything runs; a failed probe leaves no temporary file.
#[test]
fn the_output_never_clobbers_links_devices_or_folders() {
    let dir = scratch("outputs");
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let target = dir.join("real.csv");
    std::fs::write(&target, "old").unwrap();
    let link = dir.join("link.csv");
    std::os::unix::fs::symlink("real.csv", &link).unwrap();
    run_ok(
        tenon()
            .args(["probe", "--scenario"])
            .arg(example())
            .arg("--out")
            .arg(&link),
    );
    assert!(
        std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink()
    );
    assert!(
        std::fs::read_to_string(&target)
            .unwrap()
            .starts_with("segment,")
    );
    for bad in [Path::new("/dev/null"), dir.as_path()] {
        let run = tenon()
            .args(["probe", "--scenario"])
            .arg(example())
            .arg("--out")
            .arg(bad)
            .output()
            .unwrap();
        assert!(!run.status.success(), "{}", bad.display());
        let err = String::from_utf8_lossy(&run.stderr);
        assert!(err.contains("refusing to replace"), "{err}");
    }
    assert!(!std::fs::metadata("/dev/null").unwrap().is_file());
    // A probe that fails mid-run (the path drives the peg through the plate) leaves nothing.
    let through = dir.join("through.toml");
    std::fs::write(
        &through,
        "[[path]]\nby_mm = [0.0, 0.0, -0.5]\nrepeat = 40\n",
    )
    .unwrap();
    let out = dir.join("through.csv");
    let run = tenon()
        .args(["probe", "--scenario"])
        .arg(&through)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let mut names: Vec<String> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    if run.status.success() {
        assert_eq!(
            names,
            ["link.csv", "real.csv", "through.csv", "through.toml"]
        );
    } else {
        assert_eq!(names, ["link.csv", "real.csv", "through.toml"]);
    }
}
