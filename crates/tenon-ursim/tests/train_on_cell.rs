//! Training on a UR cell (here the emulator) uses the simulator's trainer, experience log and
//! checkpoints: a stop and a resume lose no experience, and the episode that was in progress
//! is cut (a robot cannot replay it) instead of rebuilt.
#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tenon_agent::checkpoint;
use tenon_agent::network::{ConvLayer, NetworkConfig};
use tenon_agent::trainer::CheckpointMeta;
use tenon_agent::trainer::{Stop, TrainConfig, TrainerBuilder};
use tenon_task::env::PegInHoleEnv;
use tenon_ur::{CameraKind, UrCell, UrCellConfig};
use tenon_ursim::{UrSim, UrSimConfig};

fn tiny(total_steps: u64) -> TrainConfig {
    let mut c = TrainConfig::fast();
    c.total_steps = total_steps;
    c.learning_starts = 20;
    c.batch_size = 8;
    c.train_every = 2;
    c.target_update_steps = 30;
    c.replay.capacity = 500;
    c.checkpoint_every_steps = 10_000;
    c.eval_every_steps = 0;
    c.demo_episodes = 0;
    c.learner.network = NetworkConfig {
        conv: vec![
            ConvLayer {
                channels: 4,
                kernel: 8,
                stride: 4,
            },
            ConvLayer {
                channels: 4,
                kernel: 4,
                stride: 4,
            },
        ],
        image_features: 16,
        ..c.learner.network.clone()
    };
    c
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-cell-train-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn env(cfg: &UrCellConfig, train: &TrainConfig) -> PegInHoleEnv<UrCell> {
    let cell = UrCell::connect(cfg).unwrap();
    PegInHoleEnv::new(cell, train.env.clone(), cfg.geometry().unwrap()).unwrap()
}

fn steps_logged(d: &Path) -> usize {
    let (_, contents) =
        tenon_agent::explog::ExperienceLog::open(&d.join("experience.log")).unwrap();
    contents
        .records
        .iter()
        .filter(|r| matches!(r, tenon_agent::replay::Experience::Step { .. }))
        .count()
}

#[test]
fn training_on_the_emulator_stops_and_resumes_without_losing_experience() {
    let sim = UrSim::start(&UrSimConfig {
        time_scale: 10.0,
        ..UrSimConfig::on_free_ports()
    })
    .unwrap();
    let mut cell_cfg = common::cell_config(&sim);
    cell_cfg.camera.kind = CameraKind::Sim;
    let d = dir("resume");
    let stop = Arc::new(AtomicBool::new(false));

    let cfg = tiny(40);
    let mut t = TrainerBuilder::new(&d, cfg.clone())
        .device(tenon_agent::backend::device_by_name("cpu").unwrap())
        .on_cell(env(&cell_cfg, &cfg))
        .unwrap();
    assert_eq!(t.run(&stop, |_| {}).unwrap(), Stop::Finished);
    assert!(
        t.evaluate_and_keep_best().is_err(),
        "no evaluation environment on a robot"
    );
    drop(t);
    let (meta, _): (CheckpointMeta, _) = checkpoint::load(&d.join("checkpoint.ckpt")).unwrap();
    assert_eq!(meta.counters.env_steps, 40);
    // Stopped inside an episode: the resume must cut it, not try to replay it on the robot.
    assert!(meta.episode.is_some(), "stopped between episodes");
    let log_before = std::fs::read(d.join("experience.log")).unwrap();
    assert_eq!(steps_logged(&d), 40);

    let saved = TrainerBuilder::resume(&d, Some(70)).unwrap();
    let resumed_env = env(&cell_cfg, saved.config());
    let mut t = saved.on_cell(resumed_env).unwrap();
    assert_eq!(t.counters().env_steps, 40);
    assert_eq!(t.run(&stop, |_| {}).unwrap(), Stop::Finished);
    assert_eq!(t.counters().env_steps, 70);
    assert!(t.counters().updates > 0);
    drop(t);
    // Nothing experienced before the stop was lost or rewritten.
    let log_after = std::fs::read(d.join("experience.log")).unwrap();
    assert!(log_after.len() > log_before.len());
    assert_eq!(&log_after[..log_before.len()], &log_before[..]);
    assert_eq!(steps_logged(&d), 70);
    assert_eq!(sim.snapshot().protective_stops, 0);
    let _ = std::fs::remove_dir_all(&d);
}
