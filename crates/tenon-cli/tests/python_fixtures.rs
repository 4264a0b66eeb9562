//! The fixtures that hold the Python package's readers to tenon: `tenon export`'s
//! safetensors against tenon's Q values, and an experience log against tenon's reader.
//!
//! `python/tests/fixtures/main-job-agent.safetensors` is `tenon export` of
//! `tests/fixtures/main-job-agent.ckpt`, and `main-job-agent-q.json` holds episodes (seed,
//! actions) of the default task with random starts and the Q values tenon's learner gives at
//! each of their observations. This test holds both to what tenon computes now; run it with
//! `TENON_WRITE_FIXTURES=1` to write them again (after a deliberate change of the export or
//! of the task).
//!
//! `python/tests/fixtures/tiny-run-experience.log` is the `experience.log` of a 12-step
//! `tenon train --preset fast --config python/tests/fixtures/tiny-run.toml` (tiny network, one
//! demonstration episode, 5-step episodes, so three episodes, the last left open, with teacher
//! steps and teacher labels: format version 4); `tiny-run-experience.json` is what
//! `tenon_agent::explog` reads in it, record by record.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use std::path::PathBuf;

use common::{run_ok, tenon};
use tenon_agent::policy::GreedyAgent;
use tenon_core::{Action, Rng};
use tenon_task::PegInHoleEnv;
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};

fn repo() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../..")
}

fn ckpt() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("tests/fixtures/main-job-agent.ckpt")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-export-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// The episodes of the fixture: their seeds, their actions (random, from a fixed stream),
/// and tenon's Q values at each observation (the first, and after each action).
fn episodes() -> Vec<(u64, Vec<usize>, Vec<Vec<f32>>)> {
    let agent = GreedyAgent::load(&ckpt()).unwrap();
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        ..Default::default()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 0).unwrap();
    let mut rng = Rng::seed_from_u64(5);
    let mut out = Vec::new();
    for seed in [0_u64, 1, 2] {
        let mut obs = env.reset(seed).unwrap();
        let mut actions = Vec::new();
        let mut q = vec![agent.q_values(&obs).unwrap()];
        for _ in 0..10 {
            // Mostly downward moves (index 12-14: -z), so that some observations press.
            let a = if rng.below(3) == 0 {
                rng.below(33) as usize
            } else {
                12 + rng.below(3) as usize
            };
            let r = env.step(Action::new(a).unwrap()).unwrap();
            actions.push(a);
            obs = r.observation;
            q.push(agent.q_values(&obs).unwrap());
            if r.terminated || r.truncated {
                break;
            }
        }
        out.push((seed, actions, q));
    }
    out
}

#[test]
fn export_writes_the_fixture_and_tenon_s_q_values_are_the_fixture_s() {
    let dir = tmp("fixture");
    let out = dir.join("net.safetensors");
    let printed = run_ok(
        tenon()
            .arg("export")
            .arg("--checkpoint")
            .arg(ckpt())
            .arg("--out")
            .arg(&out),
    );
    assert!(String::from_utf8_lossy(&printed.stdout).contains("versatile preset"));
    let bytes = std::fs::read(&out).unwrap();
    let fixtures = repo().join("python/tests/fixtures");
    let q_path = fixtures.join("main-job-agent-q.json");
    let net_path = fixtures.join("main-job-agent.safetensors");
    let eps = episodes();
    let json = serde_json::json!({
        "checkpoint": "crates/tenon-cli/tests/fixtures/main-job-agent.ckpt",
        "settings": { "start_mode": "random" },
        "cell_seed": 0,
        "wrench_mz": true,
        "episodes": eps.iter().map(|(seed, actions, q)| serde_json::json!({
            "seed": seed, "actions": actions, "q": q,
        })).collect::<Vec<_>>(),
    });
    if std::env::var_os("TENON_WRITE_FIXTURES").is_some() {
        std::fs::write(&net_path, &bytes).unwrap();
        std::fs::write(&q_path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
    }
    assert_eq!(
        bytes,
        std::fs::read(&net_path).unwrap(),
        "tenon export no longer writes {}",
        net_path.display()
    );
    let fixture: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&q_path).unwrap()).unwrap();
    let want = fixture["episodes"].as_array().unwrap();
    assert_eq!(want.len(), eps.len());
    let mut pressed = 0;
    for (w, (seed, actions, q)) in want.iter().zip(&eps) {
        assert_eq!(w["seed"].as_u64(), Some(*seed));
        let wa: Vec<usize> = serde_json::from_value(w["actions"].clone()).unwrap();
        assert_eq!(&wa, actions);
        let wq: Vec<Vec<f32>> = serde_json::from_value(w["q"].clone()).unwrap();
        assert_eq!(wq.len(), q.len());
        for (a, b) in wq.iter().flatten().zip(q.iter().flatten()) {
            // The same code; a CPU with other SIMD kernels may round differently.
            assert!((a - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} against {b}");
        }
        pressed += q.len();
    }
    assert!(pressed > 20);
}

#[test]
fn a_bad_checkpoint_or_output_is_an_error_and_nothing_is_written() {
    let dir = tmp("bad");
    let bad = dir.join("bad.ckpt");
    std::fs::write(&bad, b"TENONCK1 not a checkpoint").unwrap();
    let out = dir.join("net.safetensors");
    let r = tenon()
        .args(["export", "--checkpoint"])
        .arg(&bad)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(String::from_utf8_lossy(&r.stderr).contains("--checkpoint"));
    assert!(!out.exists());
    // A folder as the output is refused, and left alone.
    let r = tenon()
        .args(["export", "--checkpoint"])
        .arg(ckpt())
        .arg("--out")
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!r.status.success());
    assert!(dir.is_dir() && bad.exists());
}

fn fixtures() -> PathBuf {
    repo().join("python/tests/fixtures")
}

/// `tiny-run-experience-v6.log` holds the same records as `tiny-run-experience.log`, appended
/// by today's writer (format version 6, compact records), for the Python reader's test of
/// compact records. Written again with `TENON_WRITE_FIXTURES=1`.
#[test]
fn the_compact_log_fixture_holds_the_same_records() {
    let old = tenon_agent::explog::ExperienceLog::read(&fixtures().join("tiny-run-experience.log"))
        .unwrap();
    let path = fixtures().join("tiny-run-experience-v6.log");
    if std::env::var_os("TENON_WRITE_FIXTURES").is_some() {
        let _ = std::fs::remove_file(&path);
        let mut log =
            tenon_agent::explog::ExperienceLog::create(&path, old.run_id.unwrap()).unwrap();
        for r in &old.records {
            log.append(r).unwrap();
        }
        log.sync().unwrap();
    }
    let new = tenon_agent::explog::ExperienceLog::read(&path).unwrap();
    assert_eq!(new.version, 6);
    assert_eq!(new.run_id, old.run_id);
    assert_eq!(new.records, old.records);
    assert_eq!(new.torn_tail_bytes, 0);
    // Compact: the images of the tiny run's render shrink to well under half.
    assert!(
        new.good_len * 2 < old.good_len,
        "{} vs {}",
        new.good_len,
        old.good_len
    );
}

#[test]
fn the_experience_log_fixture_reads_as_its_json_says() {
    use tenon_agent::replay::{Experience, StoredObs};
    let log = fixtures().join("tiny-run-experience.log");
    let contents = tenon_agent::explog::ExperienceLog::read(&log).unwrap();
    assert_eq!(contents.torn_tail_bytes, 0);
    let obs_json = |o: &StoredObs| {
        let sum: u64 = o.image.iter().map(|&p| u64::from(p)).sum();
        serde_json::json!({ "vector": o.vector, "image_sum": sum, "pixel_5050": o.image[5050] })
    };
    let records: Vec<serde_json::Value> = contents
        .records
        .iter()
        .map(|r| match r {
            Experience::Reset(o) => serde_json::json!({ "kind": 0, "obs": obs_json(o) }),
            Experience::Step {
                action,
                reward,
                terminated,
                truncated,
                demo,
                taught,
                next,
                // A version-4 log: no success flag (it reads as false).
                ..
            } => serde_json::json!({
                "kind": 1, "action": action.index(), "reward": reward,
                "terminated": terminated, "truncated": truncated, "demo": demo,
                "taught": taught.map_or(-1, |a| a.index() as i64),
                "obs": obs_json(next),
            }),
        })
        .collect();
    let json = serde_json::json!({
        "version": contents.version,
        "run_id": contents.run_id.map(|id| format!("{id:016x}")),
        "records": records,
    });
    let path = fixtures().join("tiny-run-experience.json");
    if std::env::var_os("TENON_WRITE_FIXTURES").is_some() {
        std::fs::write(&path, serde_json::to_string_pretty(&json).unwrap()).unwrap();
    }
    let want: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    // Through text both ways: serde_json's parse of a float's shortest text can differ from
    // the f64 it was written from in the last bit.
    let json: serde_json::Value = serde_json::from_str(&json.to_string()).unwrap();
    assert_eq!(json, want);
    // What the Python test relies on: episodes that end, one left open, teacher steps.
    let steps = |f: &dyn Fn(&Experience) -> bool| contents.records.iter().filter(|r| f(r)).count();
    assert_eq!(steps(&|r| matches!(r, Experience::Reset(_))), 3);
    assert!(steps(&|r| matches!(r, Experience::Step { demo: true, .. })) > 0);
    assert!(
        steps(&|r| matches!(
            r,
            Experience::Step {
                taught: Some(_),
                ..
            }
        )) > 0
    );
    assert!(
        steps(&|r| matches!(
            r,
            Experience::Step {
                truncated: true,
                ..
            }
        )) >= 2
    );
}
