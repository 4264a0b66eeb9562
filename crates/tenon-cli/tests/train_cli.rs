//! `tenon train` end to end: SIGINT saves and exits cleanly, SIGKILL at any moment never
//! leaves an unreadable checkpoint, every resume goes on, and `tenon eval --checkpoint` runs
//! the trained agent through the paper's tables.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Child, Stdio};
use std::time::{Duration, Instant};

use common::{run_ok, tenon};

/// A network small enough that a test trains hundreds of steps a second.
const TINY: &str = r#"
learning_starts = 30
batch_size = 8
train_every = 1
target_update_steps = 25
checkpoint_every_steps = 15
eval_every_steps = 0
[replay]
capacity = 2000
[epsilon]
decay_steps = 300
[learner.network]
image_features = 8
hidden = [8]
conv = [{ channels = 4, kernel = 8, stride = 4 }, { channels = 4, kernel = 4, stride = 4 }]
"#;

fn fresh(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-train-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(d.join("tiny.toml"), TINY).unwrap_or_else(|e| panic!("{e}"));
    d
}

fn spawn_train(d: &Path, steps: u64) -> Child {
    tenon()
        .args(["train", "--preset", "fast", "--steps"])
        .arg(steps.to_string())
        .arg("--config")
        .arg(d.join("tiny.toml"))
        .arg("--out")
        .arg(d.join("run"))
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap_or_else(|e| panic!("{e}"))
}

fn signal(child: &Child, sig: &str) {
    let ok = std::process::Command::new("kill")
        .args([sig, &child.id().to_string()])
        .status()
        .map(|s| s.success())
        .unwrap_or(false);
    assert!(ok, "kill {sig} failed");
}

fn wait_for(path: &Path) {
    let t = Instant::now();
    while !path.exists() {
        assert!(
            t.elapsed() < Duration::from_secs(120),
            "{} never appeared",
            path.display()
        );
        std::thread::sleep(Duration::from_millis(20));
    }
}

fn resume(d: &Path, steps: u64) -> String {
    let out = run_ok(
        tenon()
            .args(["train", "--steps", &steps.to_string(), "--resume"])
            .arg(d.join("run")),
    );
    String::from_utf8_lossy(&out.stdout).into_owned()
}

#[test]
fn sigint_saves_exits_130_and_the_run_resumes() {
    let d = fresh("sigint");
    let child = spawn_train(&d, 1_000_000);
    wait_for(&d.join("run/checkpoint.ckpt"));
    signal(&child, "-INT");
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    // 130, as a shell reports SIGINT: `train ... && eval ...` stops at a Ctrl-C.
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted at step"), "{stderr}");
    let at: u64 = stderr
        .split("interrupted at step ")
        .nth(1)
        .and_then(|s| s.split(';').next())
        .and_then(|s| s.parse().ok())
        .unwrap_or_else(|| panic!("{stderr}"));
    let out = resume(&d, at + 20);
    assert!(
        out.contains(&format!("finished {} steps", at + 20)),
        "{out}"
    );
    // Issue 27 item 7: resuming a finished run says it finished, with no "loss NaN".
    let again = run_ok(
        tenon()
            .args(["train", "--steps", &(at + 20).to_string(), "--resume"])
            .arg(d.join("run")),
    );
    let all = format!(
        "{}{}",
        String::from_utf8_lossy(&again.stdout),
        String::from_utf8_lossy(&again.stderr)
    );
    assert!(all.contains("finished"), "{all}");
    assert!(!all.contains("NaN"), "{all}");
}

#[test]
fn sigkill_at_any_moment_never_leaves_an_unreadable_checkpoint() {
    let d = fresh("sigkill");
    let ckpt = d.join("run/checkpoint.ckpt");
    let mut child = spawn_train(&d, 1_000_000);
    wait_for(&ckpt);
    // Kill it at a spread of moments (checkpoints are written every 15 steps, so some of
    // these land during a write), resuming after each.
    for (k, delay_ms) in [0_u64, 37, 83, 150, 260].iter().enumerate() {
        std::thread::sleep(Duration::from_millis(*delay_ms));
        signal(&child, "-KILL");
        let _ = child.wait();
        let names: Vec<String> = std::fs::read_dir(d.join("run"))
            .map(|r| {
                r.flatten()
                    .map(|e| e.file_name().to_string_lossy().into_owned())
                    .collect()
            })
            .unwrap_or_default();
        assert!(
            names.iter().any(|n| n == "checkpoint.ckpt"),
            "kill {k}: {names:?}"
        );
        child = tenon()
            .args(["train", "--steps", "1000000", "--resume"])
            .arg(d.join("run"))
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap_or_else(|e| panic!("{e}"));
        // Resuming reads the checkpoint; give it time to get going again.
        std::thread::sleep(Duration::from_millis(400));
        assert!(
            child.try_wait().ok().flatten().is_none(),
            "kill {k}: the resume exited: {:?}",
            child
                .wait_with_output()
                .map(|o| String::from_utf8_lossy(&o.stderr).into_owned())
        );
    }
    signal(&child, "-INT");
    let out = child.wait_with_output().unwrap_or_else(|e| panic!("{e}"));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{stderr}");
    assert!(stderr.contains("interrupted at step"), "{stderr}");
}

#[test]
fn a_trained_checkpoint_runs_through_the_paper_tables() {
    let d = fresh("eval");
    let out = run_ok(
        tenon()
            .args(["train", "--preset", "fast", "--steps", "60", "--config"])
            .arg(d.join("tiny.toml"))
            .arg("--out")
            .arg(d.join("run")),
    );
    assert!(String::from_utf8_lossy(&out.stdout).contains("finished 60 steps"));
    for f in ["config.toml", "experience.log", "metrics.csv"] {
        assert!(d.join("run").join(f).exists(), "{f}");
    }
    let out = run_ok(
        tenon()
            .args([
                "eval",
                "--episodes",
                "1",
                "--max-steps",
                "30",
                "--checkpoint",
            ])
            .arg(d.join("run/checkpoint.ckpt")),
    );
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("| FT |") && text.contains("| rectangular |"),
        "{text}"
    );
    // A damaged checkpoint is an error before any episode runs.
    std::fs::write(d.join("bad.ckpt"), b"TENONCK1 and then garbage")
        .unwrap_or_else(|e| panic!("{e}"));
    let out = tenon()
        .args(["eval", "--checkpoint"])
        .arg(d.join("bad.ckpt"))
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("checkpoint"));
}

#[test]
fn a_bad_config_file_is_a_clear_error_and_a_run_is_never_overwritten() {
    let d = fresh("badcfg");
    std::fs::write(d.join("bad.toml"), "[replay]\ncapacty = 3\n").unwrap_or_else(|e| panic!("{e}"));
    let out = tenon()
        .args(["train", "--config"])
        .arg(d.join("bad.toml"))
        .arg("--out")
        .arg(d.join("run"))
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("capacty"));
    run_ok(
        tenon()
            .args(["train", "--steps", "5", "--config"])
            .arg(d.join("tiny.toml"))
            .arg("--out")
            .arg(d.join("run")),
    );
    let out = tenon()
        .args(["train", "--steps", "5", "--out"])
        .arg(d.join("run"))
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("already holds a run"));
}

/// The shifted simulator stands in for one cell: the configuration's per-episode draws of the
/// camera and the physics are off (its pegs stay: the peg the cell holds), and only the shift
/// file's own draws go on.
#[test]
fn a_shifted_cell_draws_only_its_pegs_and_its_own_ranges() {
    let d = fresh("shift-draws");
    let config = format!(
        "{TINY}\n[env.randomization]\ngrasp_offset_mm = 0.2\nfriction = [0.3, 0.5]\n\
         pegs = [{{ shape = \"round\", diameter_mm = 16.0 }}]\n\
         [env.randomization.camera]\nnoise = [0.01, 0.02]\nmount_jitter_mm = 0.5\n"
    );
    std::fs::write(d.join("draws.toml"), config).unwrap_or_else(|e| panic!("{e}"));
    let shift = "[env.randomization.camera]\nexposure_gain = [0.9, 1.1]\n";
    std::fs::write(d.join("cell.toml"), shift).unwrap_or_else(|e| panic!("{e}"));
    let out = run_ok(
        tenon()
            .args(["train", "--preset", "fast", "--steps", "20", "--config"])
            .arg(d.join("draws.toml"))
            .arg("--shift")
            .arg(d.join("cell.toml"))
            .arg("--out")
            .arg(d.join("run")),
    );
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(
        said.contains("per-episode draws of appearance and physics are off"),
        "{said}"
    );
    let cfg: toml::Table = toml::from_str(
        &std::fs::read_to_string(d.join("run/config.toml")).unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let r = &cfg["env"]["randomization"];
    assert_eq!(r["pegs"][0]["diameter_mm"].as_float(), Some(16.0), "{r}");
    assert_eq!(r["grasp_offset_mm"].as_float(), Some(0.0), "{r}");
    assert!(r.get("friction").is_none(), "{r}");
    let camera = &r["camera"];
    assert!(camera.get("noise").is_none(), "{camera}");
    assert!(camera.get("mount_jitter_mm").is_none(), "{camera}");
    assert_eq!(camera["exposure_gain"][1].as_float(), Some(1.1), "{camera}");
}

#[test]
fn a_run_trains_on_the_cell_of_its_shift_file_and_resumes_on_it() {
    let d = fresh("shift");
    let shifts = d.join("shifts");
    std::fs::create_dir_all(&shifts).unwrap_or_else(|e| panic!("{e}"));
    // A photograph named relative to the shift file's folder, 4x4 grey (binary PGM).
    let mut photo = b"P5\n4 4\n255\n".to_vec();
    photo.extend((0..16u8).map(|k| 90 + 4 * k));
    std::fs::write(shifts.join("plate.pgm"), photo).unwrap_or_else(|e| panic!("{e}"));
    let shift = "[env]\nhole_estimate_error_mm = [1.0, 2.0]\n\n[sim.contact]\nfriction = 0.45\n\n\
                 [camera]\nexposure_gain = 1.2\n\n[camera.appearance]\ntexture = 0.4\n\
                 plate_texture = \"plate.pgm\"\n";
    std::fs::write(shifts.join("cell.toml"), shift).unwrap_or_else(|e| panic!("{e}"));
    let out = run_ok(
        tenon()
            .args(["train", "--preset", "fast", "--steps", "20", "--config"])
            .arg(d.join("tiny.toml"))
            .arg("--shift")
            .arg(shifts.join("cell.toml"))
            .arg("--out")
            .arg(d.join("run")),
    );
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("sim.contact.friction = 0.45"), "{said}");
    let cfg: toml::Table = toml::from_str(
        &std::fs::read_to_string(d.join("run/config.toml")).unwrap_or_else(|e| panic!("{e}")),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    // The task keys went into [env], the cell's into [cell], the photograph's path absolute.
    assert_eq!(
        cfg["env"]["hole_estimate_error_mm"]
            .as_array()
            .map(Vec::len),
        Some(2)
    );
    assert_eq!(
        cfg["env"]["hole_estimate_error_mm"][1].as_float(),
        Some(2.0)
    );
    assert_eq!(
        cfg["cell"]["sim"]["contact"]["friction"].as_float(),
        Some(0.45)
    );
    assert_eq!(cfg["cell"]["camera"]["exposure_gain"].as_float(), Some(1.2));
    let kept = cfg["cell"]["camera"]["appearance"]["plate_texture"]
        .as_str()
        .map(PathBuf::from)
        .unwrap_or_default();
    assert!(kept.is_absolute(), "{}", kept.display());
    assert!(kept.ends_with("shifts/plate.pgm"), "{}", kept.display());
    // Resumed from another working folder: the same cell, photograph and all.
    let out = run_ok(
        tenon()
            .current_dir(std::env::temp_dir())
            .args(["train", "--steps", "40", "--resume"])
            .arg(d.join("run")),
    );
    assert!(out.status.success());
    let after =
        std::fs::read_to_string(d.join("run/config.toml")).unwrap_or_else(|e| panic!("{e}"));
    assert!(after.contains("[cell.sim.contact]"), "{after}");

    // A shift file that is not one, or changes what a run sets itself, is refused before
    // anything is written.
    for (name, text, says) in [
        (
            "unknown.toml",
            "[robot]\nspeed = 1\n",
            "unknown section [robot]",
        ),
        (
            "shape.toml",
            "[sim.geometry]\nshape = \"rectangular\"\n",
            "sim.geometry.shape",
        ),
        (
            "nophoto.toml",
            "[camera.appearance]\nplate_texture = \"none.png\"\n",
            "none.png",
        ),
        ("range.toml", "[sim.contact]\nfriction = -1.0\n", "friction"),
    ] {
        std::fs::write(shifts.join(name), text).unwrap_or_else(|e| panic!("{e}"));
        let run = d.join(format!("run-{name}"));
        let out = tenon()
            .args(["train", "--preset", "fast", "--steps", "5", "--config"])
            .arg(d.join("tiny.toml"))
            .arg("--shift")
            .arg(shifts.join(name))
            .arg("--out")
            .arg(&run)
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{name}");
        assert!(err.contains(says), "{name}: {err}");
        assert!(!run.exists(), "{name}: {} was made", run.display());
    }
}
