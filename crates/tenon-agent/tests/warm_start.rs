//! A warm start (`tenon train --init`) begins a new run from another run's trained weights:
//! online and target equal the source's online network, the optimizer, counters, replay and
//! log are fresh, the configuration records the source, and it resumes like any run. A
//! foreign network, a damaged checkpoint or a hand-set `[init]` is refused before anything is
//! written.

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tenon_agent::checkpoint;
use tenon_agent::learner::QLearner;
mod common;

use tenon_agent::trainer::{CheckpointMeta, Stop, TrainConfig, Trainer, TrainerBuilder, WarmStart};

fn tiny(total_steps: u64, seed: u64) -> TrainConfig {
    let mut c = common::tiny(total_steps);
    c.seed = seed;
    c.learning_starts = 20;
    // No target copy in the source's 60 steps, so its target differs from its online network.
    c.target_update_steps = 1000;
    c
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-warm-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(t: &mut Trainer) {
    let stop = t
        .run(&Arc::new(AtomicBool::new(false)), |_| {})
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(stop, Stop::Finished);
}

fn bits(p: &[(Vec<usize>, Vec<f32>)]) -> Vec<u32> {
    p.iter()
        .flat_map(|(_, v)| v.iter().map(|x| x.to_bits()))
        .collect()
}

/// A source run trained for 60 steps; its checkpoint's path.
fn source(name: &str) -> PathBuf {
    let d = dir(name);
    let mut t = TrainerBuilder::new(&d, tiny(60, 1))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    assert!(t.counters().updates > 0);
    d.join("checkpoint.ckpt")
}

#[test]
fn a_warm_start_takes_the_weights_and_nothing_else() {
    let src = source("src");
    let (src_meta, src_state): (CheckpointMeta, _) =
        checkpoint::load(&src).unwrap_or_else(|e| panic!("{e}"));
    let warm = WarmStart::load(&src).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(warm.source().env_steps, 60);
    assert_eq!(warm.source().run_id, format!("{:016x}", src_meta.run_id));
    // The source's own target lags its online network (no copy in 60 steps): the warm run
    // takes the online one for both.
    assert_ne!(bits(&src_state.online), bits(&src_state.target));

    let d = dir("warm");
    let cfg = tiny(30, 2);
    let t = TrainerBuilder::new(&d, cfg.clone())
        .warm(warm.clone())
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    let state = t.learner().export().unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(bits(&state.online), bits(&src_state.online));
    assert_eq!(bits(&state.target), bits(&src_state.online));
    assert_eq!(state.optimizer.step, 0, "a fresh optimizer");
    assert!(state.optimizer.moments.iter().all(Option::is_none));
    assert_eq!(t.counters().env_steps, 0);
    assert_eq!(t.counters().updates, 0);
    drop(t);
    // The step-0 checkpoint holds the warm weights and records the source; the log is empty.
    let (meta, saved): (CheckpointMeta, _) =
        checkpoint::load(&d.join("checkpoint.ckpt")).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(bits(&saved.online), bits(&src_state.online));
    assert_eq!(meta.log_records, 0);
    assert_eq!(meta.config.init.as_ref(), Some(warm.source()));
    let toml = std::fs::read_to_string(d.join("config.toml")).unwrap_or_default();
    assert!(
        toml.contains("[init]") && toml.contains(&warm.source().run_id),
        "{toml}"
    );
    // Another run id than the same settings started fresh.
    assert_ne!(
        meta.run_id,
        tenon_agent::trainer::run_id(&cfg).unwrap_or_else(|e| panic!("{e}"))
    );

    // It trains and resumes as any run.
    let mut t = TrainerBuilder::resume(&d, None)
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    assert_eq!(t.counters().env_steps, 30);
    let after = t.learner().export().unwrap_or_else(|e| panic!("{e}"));
    assert_ne!(
        bits(&after.online),
        bits(&src_state.online),
        "it learned from its own steps"
    );
    let _ = std::fs::remove_dir_all(&d);
    let _ = std::fs::remove_dir_all(src.parent().unwrap_or(&src));
}

#[test]
fn a_warm_start_refuses_another_network_a_damaged_file_and_a_hand_set_init() {
    let src = source("refuse");
    let warm = WarmStart::load(&src).unwrap_or_else(|e| panic!("{e}"));

    let d = dir("other-net");
    let mut other = tiny(30, 2);
    other.learner.network.hidden = vec![32];
    let err = TrainerBuilder::new(&d, other)
        .warm(warm.clone())
        .and_then(TrainerBuilder::on_sim)
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("network") && err.contains("[32]"), "{err}");
    assert!(!d.join("config.toml").exists(), "nothing written");

    let mut bytes = std::fs::read(&src).unwrap_or_default();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x40;
    let bad = dir("bad").with_extension("ckpt");
    std::fs::write(&bad, &bytes).unwrap_or_else(|e| panic!("{e}"));
    assert!(WarmStart::load(&bad).is_err());
    std::fs::write(&bad, &bytes[..100]).unwrap_or_else(|e| panic!("{e}"));
    assert!(WarmStart::load(&bad).is_err());

    // `[init]` in a configuration would claim weights the run does not have.
    let text = format!(
        "[init]\ncheckpoint = \"x\"\nrun_id = \"{}\"\npreset = \"fast\"\nenv_steps = 1\nweights_crc32 = 0\n",
        warm.source().run_id
    );
    let hand_set = tiny(30, 2)
        .with_overrides(&text)
        .unwrap_or_else(|e| panic!("{e}"));
    let d2 = dir("hand-set");
    let err = TrainerBuilder::new(&d2, hand_set)
        .on_sim()
        .err()
        .map(|e| e.to_string())
        .unwrap_or_default();
    assert!(err.contains("tenon train --init"), "{err}");
    assert!(!d2.join("config.toml").exists(), "nothing written");
    let _ = std::fs::remove_file(&bad);
    let _ = std::fs::remove_dir_all(src.parent().unwrap_or(&src));
}
