//! Training resumes exactly: N steps in one go equal N/2, a stop, a resume and N/2 more, bit
//! for bit (weights, optimizer, counters and the experience log); after a crash the experience
//! since the last checkpoint is kept; a damaged checkpoint is a clear error.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use tenon_agent::checkpoint;
use tenon_agent::learner::QLearner;
use tenon_agent::network::{ConvLayer, NetworkConfig};
use tenon_agent::replay::Experience;
use tenon_agent::trainer::{CheckpointMeta, DemoPolicy, Stop, TrainConfig, Trainer};

fn tiny(total_steps: u64) -> TrainConfig {
    let mut c = TrainConfig::fast();
    c.total_steps = total_steps;
    c.learning_starts = 40;
    c.batch_size = 8;
    c.train_every = 1;
    c.target_update_steps = 30;
    c.epsilon.decay_steps = 200;
    c.replay.capacity = 500;
    c.checkpoint_every_steps = 10_000;
    c.eval_every_steps = 0;
    c.demo_episodes = 0;
    // The blind spiral and no teacher steps unless a test asks: its demonstration episodes
    // then run past the 40-step stop.
    c.demo_policy = DemoPolicy::Spiral;
    c.teacher_step_fraction = 0.0;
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
        hidden: vec![16],
        ..NetworkConfig::fast()
    };
    c
}

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-resume-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

fn run(t: &mut Trainer) -> Stop {
    t.run(&Arc::new(AtomicBool::new(false)), |_| {})
        .unwrap_or_else(|e| panic!("{e}"))
}

fn weights_bits(t: &Trainer) -> Vec<u32> {
    let s = t.learner().export().unwrap_or_else(|e| panic!("{e}"));
    s.online
        .iter()
        .chain(&s.target)
        .flat_map(|(_, v)| v.iter().map(|x| x.to_bits()))
        .chain(
            s.optimizer
                .moments
                .iter()
                .flatten()
                .flat_map(|(m, v)| m.iter().chain(v).map(|x| x.to_bits())),
        )
        .collect()
}

fn log_bytes(d: &Path) -> Vec<u8> {
    std::fs::read(d.join("experience.log")).unwrap_or_default()
}

fn straight_equals_resumed(name: &str, demo_episodes: u32) {
    straight_equals_resumed_with(name, demo_episodes > 0, |steps| TrainConfig {
        demo_episodes,
        ..tiny(steps)
    });
}

/// `cfg(total_steps)` trained 160 steps in one go, and 40 + a stop mid-episode (a
/// demonstration one if `stops_in_demo`) + a resume to 160: the same bits.
fn straight_equals_resumed_with(name: &str, stops_in_demo: bool, cfg: impl Fn(u64) -> TrainConfig) {
    let a = dir(&format!("{name}-straight"));
    let mut straight = Trainer::create(&a, cfg(160)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(run(&mut straight), Stop::Finished);

    let b = dir(&format!("{name}-halves"));
    let mut first = Trainer::create(&b, cfg(40)).unwrap_or_else(|e| panic!("{e}"));
    run(&mut first);
    drop(first);
    // Stopped mid-episode: the resume must rebuild that episode by replaying it.
    let (meta, _): (CheckpointMeta, _) =
        checkpoint::load(&b.join("checkpoint.ckpt")).unwrap_or_else(|e| panic!("{e}"));
    let ep = meta.episode.unwrap_or_else(|| panic!("not mid-episode"));
    assert!(ep.steps > 0);
    assert_eq!(
        ep.demo, stops_in_demo,
        "stopped in the wrong kind of episode"
    );
    let mut second = Trainer::resume(&b, Some(160)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(second.counters().env_steps, 40);
    run(&mut second);

    assert_eq!(straight.counters(), second.counters());
    assert!(straight.counters().updates > 0);
    assert_eq!(weights_bits(&straight), weights_bits(&second));
    assert_eq!(log_bytes(&a), log_bytes(&b));
}

#[test]
fn n_steps_in_one_go_equal_a_stop_and_a_resume_bit_for_bit() {
    straight_equals_resumed("agent", 0);
}

/// Stopped inside a spiral-search demonstration: its policy state is rebuilt by the replay.
#[test]
fn a_resume_inside_a_demonstration_is_bit_exact_too() {
    straight_equals_resumed("demo", 1);
}

/// Guided demonstrations, then the teacher acting on half the steps of the agent's own
/// episodes: stopped inside one of those, the teacher's state is rebuilt and its steps checked.
#[test]
fn a_resume_with_the_teacher_inside_the_agents_episodes_is_bit_exact_too() {
    straight_equals_resumed_with("teacher", false, |steps| TrainConfig {
        demo_episodes: 1,
        demo_policy: DemoPolicy::Guided,
        teacher_step_fraction: 0.5,
        ..tiny(steps)
    });
    // The log holds teacher steps inside the agent's episodes (where the agent also acted).
    let d = dir("teacher-mix");
    let mut t = Trainer::create(
        &d,
        TrainConfig {
            demo_episodes: 1,
            demo_policy: DemoPolicy::Guided,
            teacher_step_fraction: 0.5,
            ..tiny(120)
        },
    )
    .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    let (_, contents) = tenon_agent::explog::ExperienceLog::open(&d.join("experience.log"))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut episodes = 0;
    let (mut taught, mut own) = (0, 0);
    for r in &contents.records {
        match r {
            Experience::Reset(_) => episodes += 1,
            Experience::Step { demo, .. } if episodes >= 2 => {
                if *demo {
                    taught += 1;
                } else {
                    own += 1;
                }
            }
            Experience::Step { .. } => {}
        }
    }
    assert!(taught > 10 && own > 10, "taught {taught}, own {own}");
}

#[test]
fn after_a_crash_the_experience_since_the_checkpoint_is_kept() {
    let d = dir("crash");
    let mut t = Trainer::create(&d, tiny(50)).unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let ckpt = d.join("checkpoint.ckpt");
    let at_50 = std::fs::read(&ckpt).unwrap_or_default();
    let mut t = Trainer::resume(&d, Some(90)).unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    // As if the process died at step 90 with its last checkpoint at step 50.
    std::fs::write(&ckpt, &at_50).unwrap_or_else(|e| panic!("{e}"));
    let log_before = log_bytes(&d);
    let t = Trainer::resume(&d, Some(100)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 90, "the 40 logged steps count");
    assert_eq!(log_bytes(&d), log_before, "nothing of the log is lost");
}

/// An evaluation with no success, and one with, both leave a checkpoint that loads.
#[test]
fn checkpoints_after_greedy_evaluations_load() {
    let d = dir("evals");
    let mut c = tiny(40);
    c.eval_every_steps = 20;
    c.eval_episodes = 2;
    c.eval_max_steps = 15;
    let mut t = Trainer::create(&d, c).unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    assert!(t.best().is_some());
    drop(t);
    for f in ["checkpoint.ckpt", "best.ckpt"] {
        let r: Result<(CheckpointMeta, _), _> = checkpoint::load(&d.join(f));
        assert!(r.is_ok(), "{f}: {:?}", r.err());
    }
    let t = Trainer::resume(&d, Some(60)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 40);
}

#[test]
fn a_torn_log_record_is_cut_and_training_goes_on() {
    let d = dir("torn");
    let mut t = Trainer::create(&d, tiny(30)).unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    // A crash in the middle of writing a record after the checkpoint.
    let mut log = log_bytes(&d);
    log.extend_from_slice(&[0x11, 0x27, 0, 0, 1, 2, 3]);
    std::fs::write(d.join("experience.log"), &log).unwrap_or_else(|e| panic!("{e}"));
    let mut t = Trainer::resume(&d, Some(40)).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 30);
    run(&mut t);
    assert_eq!(t.counters().env_steps, 40);
}

#[test]
fn a_damaged_checkpoint_is_a_clear_error() {
    let d = dir("damaged");
    let mut t = Trainer::create(&d, tiny(20)).unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let ckpt = d.join("checkpoint.ckpt");
    let good = std::fs::read(&ckpt).unwrap_or_default();
    let err = |bytes: &[u8]| {
        std::fs::write(&ckpt, bytes).unwrap_or_else(|e| panic!("{e}"));
        Trainer::resume(&d, None)
            .map(|_| ())
            .expect_err("a damaged checkpoint was accepted")
            .to_string()
    };
    let mut flipped = good.clone();
    let mid = flipped.len() / 2;
    flipped[mid] ^= 0x01;
    assert!(err(&flipped).contains("checksum"), "{}", err(&flipped));
    assert!(err(&good[..good.len() / 3]).contains("truncated"));
    assert!(err(b"").contains("not a tenon checkpoint"));
    // A new run never overwrites an old one.
    std::fs::write(&ckpt, &good).unwrap_or_else(|e| panic!("{e}"));
    assert!(Trainer::create(&d, tiny(20)).is_err());
    assert!(Trainer::resume(&dir("nothing-here"), None).is_err());
}
