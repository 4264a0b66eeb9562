//! `tenon ursim`, and `tenon eval --cell` and `tenon train --cell` on a cell, as a user runs them.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use std::io::{BufRead, BufReader};
use std::process::Stdio;

use common::tenon;

fn write(name: &str, text: &str) -> std::path::PathBuf {
    let p = std::env::temp_dir().join(format!("tenon-ur-cli-{}-{name}", std::process::id()));
    std::fs::write(&p, text).unwrap();
    p
}

#[test]
fn a_bad_cell_file_is_a_clear_error() {
    let bad_key = write("bad-key.toml", "[robot]\nhots = \"127.0.0.1\"\n");
    let out = tenon()
        .args(["eval", "--cell"])
        .arg(&bad_key)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("hots"), "{err}");
    let bad_value = write("bad-value.toml", "[motion]\nspeed_mm_s = -3\n");
    let out = tenon()
        .args(["eval", "--cell"])
        .arg(&bad_value)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("motion.speed_mm_s"), "{err}");
}

#[test]
fn no_robot_at_the_address_is_a_clear_error() {
    // A port nothing listens on: bind one, note it, close it.
    let port = std::net::TcpListener::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let cell = write(
        "no-robot.toml",
        &format!("[robot]\nhost = \"127.0.0.1\"\nrtde_port = {port}\n"),
    );
    let out = tenon()
        .args(["eval", "--cell"])
        .arg(&cell)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("connecting to the UR at 127.0.0.1") && err.contains(&port.to_string()),
        "{err}"
    );
}

#[test]
fn ursim_serves_until_interrupted() {
    let mut child = tenon()
        .args([
            "ursim",
            "--rtde-port",
            "0",
            "--dashboard-port",
            "0",
            "--script-port",
            "0",
        ])
        .stdout(Stdio::piped())
        .spawn()
        .unwrap();
    let mut first = String::new();
    BufReader::new(child.stdout.as_mut().unwrap())
        .read_line(&mut first)
        .unwrap();
    assert!(first.contains("RTDE 127.0.0.1:"), "{first}");
    // The RTDE address it printed accepts a connection.
    let addr = first
        .split_whitespace()
        .nth(2)
        .unwrap()
        .trim_end_matches(',');
    std::net::TcpStream::connect(addr).unwrap();
    let pid = child.id().to_string();
    std::process::Command::new("kill")
        .args(["-INT", &pid])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    // Interrupted, as every command stopped by Ctrl-C: 130 (issue 27 item 3).
    assert_eq!(out.status.code(), Some(130));
    assert!(String::from_utf8_lossy(&out.stdout).contains("stopped after"));
}

#[test]
fn ft_check_reads_an_ft300_live() {
    let emu = tenon_ft::Ft300Emulator::start().unwrap();
    emu.set_wrench([0.5, -0.25, 3.0, 0.01, 0.02, -0.03]);
    let cell = write(
        "ft300.toml",
        &format!("[ft]\nkind = \"ft300\"\ndevice = \"{}\"\n", emu.path()),
    );
    let out = tenon()
        .args(["ft-check", "--seconds", "1", "--cell"])
        .arg(&cell)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("Robotiq FT 300"), "{stdout}");
    assert!(stdout.contains("3.000"), "{stdout}");
    // About 100 samples in the second; the last line reports them.
    let last = stdout.lines().last().unwrap();
    let n: u64 = last.split_whitespace().next().unwrap().parse().unwrap();
    assert!((50..=130).contains(&n), "{last}");
    assert!(last.contains("0 damaged"), "{last}");
}

/// `tenon camera-check --cell CELL --out OUT`.
fn camera_check(cell: &std::path::Path, out: &std::path::Path) -> std::process::Output {
    tenon()
        .args(["camera-check", "--cell"])
        .arg(cell)
        .arg("--out")
        .arg(out)
        .output()
        .unwrap()
}

#[test]
fn camera_check_writes_the_frame_and_the_agents_view() {
    let frame = std::env::temp_dir().join(format!("tenon-ur-cli-{}-frame.png", std::process::id()));
    std::fs::write(
        &frame,
        tenon_sim::png::encode(64, 48, 1, &[90u8; 64 * 48]).unwrap(),
    )
    .unwrap();
    let out = std::env::temp_dir().join(format!("tenon-ur-cli-{}-check.png", std::process::id()));
    // No ROI yet: the full frame only, and a hint.
    let cell = write(
        "cam-no-roi.toml",
        &format!(
            "[camera]\nkind = \"files\"\npath = \"{}\"\n",
            frame.display()
        ),
    );
    let o = camera_check(&cell, &out);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(
        o.status.success(),
        "{stdout}{}",
        String::from_utf8_lossy(&o.stderr)
    );
    assert!(stdout.contains("no camera.roi_px yet"), "{stdout}");
    assert!(std::fs::read(&out).unwrap().starts_with(b"\x89PNG"));
    let cell = write(
        "cam-roi.toml",
        &format!(
            "[camera]\nkind = \"files\"\npath = \"{}\"\nroi_px = [[8, 4], [56, 4], [56, 44], [8, 44]]\n",
            frame.display()
        ),
    );
    let o = camera_check(&cell, &out);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let roi = out.with_file_name(format!(
        "{}-roi.png",
        out.file_stem().unwrap().to_string_lossy()
    ));
    assert!(std::fs::read(&roi).unwrap().starts_with(b"\x89PNG"));
}

#[test]
fn ft_check_reads_the_urs_own_wrench_without_moving_it() {
    let sim = tenon_ursim::UrSim::start(&tenon_ursim::UrSimConfig::on_free_ports()).unwrap();
    let cell = write(
        "ur-ft.toml",
        &format!("[robot]\nrtde_port = {}\n", sim.rtde_addr().port()),
    );
    let out = tenon()
        .args(["ft-check", "--seconds", "0.5", "--cell"])
        .arg(&cell)
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("actual_TCP_force at 500 Hz"), "{stdout}");
    let last = stdout.lines().last().unwrap();
    let n: u64 = last.split_whitespace().next().unwrap().parse().unwrap();
    assert!(n > 100, "{last}");
    assert_eq!(sim.snapshot().programs_loaded, 0, "no program uploaded");
}

/// Issue 17 item 10: Ctrl-C in `tenon eval --cell` stops the robot (stopL) and writes the finished
/// episodes, within about a second, instead of dying mid-moveL.
#[test]
fn ctrl_c_in_run_stops_the_robot_and_keeps_the_episodes() {
    let sim = tenon_ursim::UrSim::start(&tenon_ursim::UrSimConfig {
        time_scale: 2.0,
        ..tenon_ursim::UrSimConfig::on_free_ports()
    })
    .unwrap();
    let cell = write(
        "run-ctrl-c.toml",
        &toml::to_string(&common::cell_config(&sim)).unwrap(),
    );
    let out_dir = std::env::temp_dir().join(format!("tenon-ur-cli-{}-run-out", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    let child = tenon()
        .args([
            "eval",
            "--policy",
            "spiral",
            "--rows",
            "FT",
            "--episodes",
            "50",
            "--cell",
        ])
        .arg(&cell)
        .arg("--out")
        .arg(&out_dir)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    // Let it connect and start moving.
    let t = std::time::Instant::now();
    while !sim.snapshot().moving && t.elapsed() < std::time::Duration::from_secs(20) {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    assert!(sim.snapshot().moving, "the robot never moved");
    std::process::Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(
        err.contains("interrupted after") && err.contains("stopL"),
        "{err}"
    );
    std::thread::sleep(std::time::Duration::from_millis(300));
    assert!(!sim.snapshot().moving, "the robot moves on after Ctrl-C");
    let csv = std::fs::read_to_string(out_dir.join("episodes.csv")).unwrap();
    assert!(csv.starts_with("row,policy,episode,seed"), "{csv}");
}

/// Issue 12 item 6: `tenon run` became `tenon eval --cell` and `tenon train --cell`; the old
/// command says so instead of failing obscurely.
#[test]
fn the_old_run_command_points_to_eval_and_train_with_a_cell() {
    let out = tenon()
        .args(["run", "--cell", "x.toml", "--row", "FT"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("tenon eval --cell") && err.contains("tenon train --cell"),
        "{err}"
    );
}

/// A cell runs the table-3 rows only; a shape row is refused before the robot is contacted.
#[test]
fn a_cell_refuses_the_simulators_shape_rows_before_connecting() {
    let cell = write("shape-row.toml", "");
    let out = tenon()
        .args(["eval", "--rows", "rectangular", "--cell"])
        .arg(&cell)
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("FT, RT or FNT"), "{err}");
    assert!(!err.contains("connecting"), "{err}");
}

/// FT successes of `tenon eval --cell CELL --checkpoint CKPT` (4 episodes), and the episodes.
fn ft_successes_on_cell(
    cell: &std::path::Path,
    ckpt: &std::path::Path,
    name: &str,
) -> (usize, String) {
    let out_dir = std::env::temp_dir().join(format!("tenon-ur-cli-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out_dir);
    let out = tenon()
        .args(["eval", "--rows", "FT", "--episodes", "4", "--checkpoint"])
        .arg(ckpt)
        .arg("--cell")
        .arg(cell)
        .arg("--out")
        .arg(&out_dir)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(out_dir.join("episodes.csv")).unwrap();
    let mut reader = csv::Reader::from_reader(csv.as_bytes());
    let col = reader
        .headers()
        .unwrap()
        .iter()
        .position(|h| h == "success")
        .unwrap();
    let successes = reader
        .records()
        .filter(|r| &r.as_ref().unwrap()[col] == "1")
        .count();
    let _ = std::fs::remove_dir_all(&out_dir);
    (successes, csv)
}

/// Issue 15 item 4: a simulator-trained agent (the main job's, `tests/fixtures/`), fine-tuned
/// on the UR emulator with `tenon train --cell --init`, starts from its weights with fresh
/// counters and an empty log, learns there, and keeps its success.
#[test]
fn a_simulator_trained_agent_fine_tuned_on_the_emulator_keeps_its_success() {
    let sim = tenon_ursim::UrSim::start(&tenon_ursim::UrSimConfig {
        time_scale: 10.0,
        ..tenon_ursim::UrSimConfig::on_free_ports()
    })
    .unwrap();
    let mut cell_cfg = common::cell_config(&sim);
    // The agent sees the emulator's scene through the simulator's renderer.
    cell_cfg.camera.kind = tenon_ur::CameraKind::Sim;
    let cell = write("finetune-cell.toml", &toml::to_string(&cell_cfg).unwrap());
    let manifest = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let agent = manifest.join("tests/fixtures/main-job-agent.ckpt");
    let (before, episodes) = ft_successes_on_cell(&cell, &agent, "before");
    eprintln!("before:\n{episodes}");
    assert!(
        before >= 3,
        "the simulator-trained agent on the emulator:\n{episodes}"
    );

    // The example's fine-tuning settings, with a warm-up short enough to learn in 60 steps.
    let example = std::fs::read_to_string(manifest.join("../../examples/finetune.toml")).unwrap();
    assert!(example.contains("learning_starts = 1000"), "{example}");
    let settings = write(
        "finetune.toml",
        &example.replace("learning_starts = 1000", "learning_starts = 20"),
    );
    let run = std::env::temp_dir().join(format!("tenon-ur-cli-{}-finetune", std::process::id()));
    let _ = std::fs::remove_dir_all(&run);
    let out = tenon()
        .args(["train", "--steps", "60", "--init"])
        .arg(&agent)
        .arg("--config")
        .arg(&settings)
        .arg("--cell")
        .arg(&cell)
        .arg("--out")
        .arg(&run)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    assert!(err.contains("starting from the weights of"), "{err}");
    let cfg = std::fs::read_to_string(run.join("config.toml")).unwrap();
    assert!(
        cfg.contains("[init]") && cfg.contains("main-job-agent.ckpt"),
        "{cfg}"
    );

    let (meta, state): (tenon_agent::trainer::CheckpointMeta, _) =
        tenon_agent::checkpoint::load(&run.join("checkpoint.ckpt")).unwrap();
    assert_eq!(meta.counters.env_steps, 60, "fresh counters");
    assert!(meta.counters.updates > 0, "it learned on the cell");
    let (_, source): (tenon_agent::trainer::CheckpointMeta, _) =
        tenon_agent::checkpoint::load(&agent).unwrap();
    assert_ne!(state.online, source.online, "the weights moved");
    let (_, log) = tenon_agent::explog::ExperienceLog::open(&run.join("experience.log")).unwrap();
    let steps = log
        .records
        .iter()
        .filter(|r| matches!(r, tenon_agent::replay::Experience::Step { .. }))
        .count();
    assert_eq!(steps, 60, "only the cell's own experience");

    let (after, episodes) = ft_successes_on_cell(&cell, &run.join("checkpoint.ckpt"), "after");
    eprintln!("after:\n{episodes}");
    assert!(
        after >= 3,
        "the fine-tuned agent keeps its success:\n{episodes}"
    );
    assert_eq!(sim.snapshot().protective_stops, 0);
    let _ = std::fs::remove_dir_all(&run);
}
