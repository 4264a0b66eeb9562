//! Training resumes exactly: N steps in one go equal N/2, a stop, a resume and N/2 more, bit
//! for bit (weights, optimizer, counters and the experience log); after a crash the experience
//! since the last checkpoint is kept; a damaged checkpoint is a clear error.

mod common;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use common::tiny;
use tenon_agent::checkpoint;
use tenon_agent::learner::QLearner;
use tenon_agent::replay::Experience;
use tenon_agent::trainer::{
    CheckpointMeta, DemoPolicy, Stop, TrainConfig, Trainer, TrainerBuilder,
};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-resume-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    d
}

/// The folder of `name` as a test left it.
fn dir_kept(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("tenon-resume-{}-{name}", std::process::id()))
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
    straight_equals_resumed_after(name, stops_in_demo, cfg, |_| {});
}

/// [`straight_equals_resumed_with`], with `between` done to the stopped run's folder before
/// the resume.
fn straight_equals_resumed_after(
    name: &str,
    stops_in_demo: bool,
    cfg: impl Fn(u64) -> TrainConfig,
    between: impl Fn(&Path),
) {
    let a = dir(&format!("{name}-straight"));
    let mut straight = TrainerBuilder::new(&a, cfg(160))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(run(&mut straight), Stop::Finished);

    let b = dir(&format!("{name}-halves"));
    let mut first = TrainerBuilder::new(&b, cfg(40))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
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
    between(&b);
    let mut second = TrainerBuilder::resume(&b, Some(160))
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(second.counters().env_steps, 40);
    run(&mut second);

    assert_eq!(straight.counters(), second.counters());
    assert!(straight.counters().updates > 0);
    assert_eq!(weights_bits(&straight), weights_bits(&second));
    assert_eq!(log_bytes(&a), log_bytes(&b));
    let index = |d: &Path| std::fs::read(d.join("experience.log.idx")).unwrap_or_default();
    assert!(!index(&a).is_empty());
    assert_eq!(index(&a), index(&b), "the log's seek points");
}

/// The log's index is derived: a resume without it, or with a damaged one, rebuilds it from
/// the log and goes on bit for bit.
#[test]
fn a_resume_without_its_index_or_with_a_damaged_one_is_bit_exact_too() {
    let idx = |d: &Path| d.join("experience.log.idx");
    straight_equals_resumed_after("no-index", false, common::tiny, |d| {
        std::fs::remove_file(idx(d)).unwrap_or_else(|e| panic!("{e}"));
    });
    straight_equals_resumed_after("bad-index", false, common::tiny, |d| {
        let mut b = std::fs::read(idx(d)).unwrap_or_default();
        let n = b.len();
        b[n - 3] ^= 0xff;
        std::fs::write(idx(d), b).unwrap_or_else(|e| panic!("{e}"));
    });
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
    let mut t = TrainerBuilder::new(
        &d,
        TrainConfig {
            demo_episodes: 1,
            demo_policy: DemoPolicy::Guided,
            teacher_step_fraction: 0.5,
            ..tiny(120)
        },
    )
    .on_sim()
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

/// Fine-tuning's options: hindsight aim and self-imitation label the successful episodes of the
/// agent (here with the guided teacher acting on half its steps, so that some succeed), and
/// the learning rate halves every 20 updates. Stopped mid-episode and resumed: the labels are
/// rebuilt from the log's success flags, the rate from the optimizer's step count, bit for bit.
#[test]
fn a_resume_with_hindsight_aim_and_a_decaying_rate_is_bit_exact_too() {
    let cfg = |steps| {
        let mut c = TrainConfig {
            demo_episodes: 1,
            demo_policy: DemoPolicy::Guided,
            teacher_step_fraction: 0.5,
            ..tiny(steps)
        };
        c.replay.self_imitation = true;
        c.replay.hindsight_aim_mm = Some(0.5);
        c.learner.nadam.learning_rate_half_life_steps = Some(20.0);
        c
    };
    straight_equals_resumed_with("hindsight", false, cfg);
    // The agent's own episodes did succeed, so there was something to label.
    let (_, contents) = tenon_agent::explog::ExperienceLog::open(
        &dir_kept("hindsight-straight").join("experience.log"),
    )
    .unwrap_or_else(|e| panic!("{e}"));
    let (mut episodes, mut own_successes) = (0, 0);
    for r in &contents.records {
        match r {
            Experience::Reset(_) => episodes += 1,
            Experience::Step { success: true, .. } if episodes >= 2 => own_successes += 1,
            Experience::Step { .. } => {}
        }
    }
    assert!(own_successes >= 1, "no agent episode succeeded");
}

/// The sighted teacher labelling every step the agent takes (DAgger), and acting on some:
/// stopped inside an agent episode, the teacher's state is rebuilt and both its steps and its
/// labels are checked; the labels are in the log, on the agent's own steps only.
#[test]
fn a_resume_with_the_teacher_labelling_the_agents_steps_is_bit_exact_too() {
    let cfg = |steps| TrainConfig {
        demo_episodes: 1,
        demo_policy: DemoPolicy::Sighted,
        teacher_step_fraction: 0.25,
        teacher_labels: true,
        ..tiny(steps)
    };
    straight_equals_resumed_with("labels", false, cfg);
    let d = dir("labels-log");
    let mut t = TrainerBuilder::new(&d, cfg(120))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    let (_, contents) = tenon_agent::explog::ExperienceLog::open(&d.join("experience.log"))
        .unwrap_or_else(|e| panic!("{e}"));
    let (mut labelled, mut demos) = (0, 0);
    for r in &contents.records {
        if let Experience::Step { demo, taught, .. } = r {
            assert!(!(*demo && taught.is_some()), "a demonstration with a label");
            labelled += usize::from(taught.is_some());
            demos += usize::from(*demo);
        }
    }
    assert!(
        labelled > 40 && demos > 10,
        "labelled {labelled}, demos {demos}"
    );
}

#[test]
fn after_a_crash_the_experience_since_the_checkpoint_is_kept() {
    let d = dir("crash");
    let mut t = TrainerBuilder::new(&d, tiny(50))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let ckpt = d.join("checkpoint.ckpt");
    let at_50 = std::fs::read(&ckpt).unwrap_or_default();
    let mut t = TrainerBuilder::resume(&d, Some(90))
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    // As if the process died at step 90 with its last checkpoint at step 50.
    std::fs::write(&ckpt, &at_50).unwrap_or_else(|e| panic!("{e}"));
    let log_before = log_bytes(&d);
    let t = TrainerBuilder::resume(&d, Some(100))
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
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
    let mut t = TrainerBuilder::new(&d, c)
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    assert!(t.best().is_some());
    drop(t);
    for f in ["checkpoint.ckpt", "best.ckpt"] {
        let r: Result<(CheckpointMeta, _), _> = checkpoint::load(&d.join(f));
        assert!(r.is_ok(), "{f}: {:?}", r.err());
    }
    let t = TrainerBuilder::resume(&d, Some(60))
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 40);
}

#[test]
fn a_torn_log_record_is_cut_and_training_goes_on() {
    let d = dir("torn");
    let mut t = TrainerBuilder::new(&d, tiny(30))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    // A crash in the middle of writing a record after the checkpoint.
    let mut log = log_bytes(&d);
    log.extend_from_slice(&[0x11, 0x27, 0, 0, 1, 2, 3]);
    std::fs::write(d.join("experience.log"), &log).unwrap_or_else(|e| panic!("{e}"));
    let mut t = TrainerBuilder::resume(&d, Some(40))
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 30);
    run(&mut t);
    assert_eq!(t.counters().env_steps, 40);
}

#[test]
fn a_damaged_checkpoint_is_a_clear_error() {
    let d = dir("damaged");
    let mut t = TrainerBuilder::new(&d, tiny(20))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let ckpt = d.join("checkpoint.ckpt");
    let good = std::fs::read(&ckpt).unwrap_or_default();
    let err = |bytes: &[u8]| {
        std::fs::write(&ckpt, bytes).unwrap_or_else(|e| panic!("{e}"));
        TrainerBuilder::resume(&d, None)
            .and_then(TrainerBuilder::on_sim)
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
    assert!(TrainerBuilder::new(&d, tiny(20)).on_sim().is_err());
    assert!(
        TrainerBuilder::resume(&dir("nothing-here"), None)
            .and_then(TrainerBuilder::on_sim)
            .is_err()
    );
}

/// Issue 17 item 4: a run killed before its first periodic checkpoint resumes from the one
/// written at step 0, keeping every step it logged.
#[test]
fn a_run_killed_before_its_first_periodic_checkpoint_resumes_with_its_experience() {
    let d = dir("early-kill");
    let mut t = TrainerBuilder::new(&d, tiny(100))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    for _ in 0..25 {
        t.step().unwrap_or_else(|e| panic!("{e}"));
    }
    // As if SIGKILLed: no save.
    drop(t);
    let log_before = log_bytes(&d);
    let mut t = TrainerBuilder::resume(&d, None)
        .and_then(TrainerBuilder::on_sim)
        .unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(t.counters().env_steps, 25, "the logged steps count");
    assert_eq!(log_bytes(&d), log_before);
    run(&mut t);
    assert_eq!(t.counters().env_steps, 100);
}

/// Items 5 and 6: a checkpoint of another run is refused, and a refused resume changes
/// nothing in the folder (a torn tail stays until a resume is accepted).
#[test]
fn a_foreign_checkpoint_is_refused_and_the_folder_is_left_as_it_was() {
    let a = dir("foreign-a");
    let mut t = TrainerBuilder::new(&a, tiny(30))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let b = dir("foreign-b");
    let other = TrainConfig {
        seed: 99,
        ..tiny(30)
    };
    let mut t = TrainerBuilder::new(&b, other)
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    // b's checkpoint into a's folder, and a crash's torn tail on a's log.
    std::fs::copy(b.join("checkpoint.ckpt"), a.join("checkpoint.ckpt"))
        .unwrap_or_else(|e| panic!("{e}"));
    let mut log = log_bytes(&a);
    log.extend_from_slice(&[0x11, 0x27, 0, 0, 1, 2, 3]);
    std::fs::write(a.join("experience.log"), &log).unwrap_or_else(|e| panic!("{e}"));
    let err = TrainerBuilder::resume(&a, Some(40))
        .and_then(TrainerBuilder::on_sim)
        .map(|_| ())
        .expect_err("a foreign checkpoint was accepted")
        .to_string();
    // The folder's config.toml and log are run a's: the checkpoint is the stranger, and
    // nothing was edited.
    assert!(
        err.contains("checkpoint.ckpt belongs to another run") && !err.contains("edit"),
        "{err}"
    );
    assert_eq!(log_bytes(&a), log, "a refused resume cut the log");
    // The same config text on disk too: the run id still tells them apart.
    std::fs::copy(b.join("config.toml"), a.join("config.toml")).unwrap_or_else(|e| panic!("{e}"));
    let err = TrainerBuilder::resume(&a, Some(40))
        .and_then(TrainerBuilder::on_sim)
        .map(|_| ())
        .expect_err("a foreign checkpoint was accepted")
        .to_string();
    assert!(err.contains("another run"), "{err}");
    assert_eq!(log_bytes(&a), log, "a refused resume cut the log");
}

/// Issue 27 item 4: a run killed in its first milliseconds (a log without a record, a
/// config.toml, perhaps a checkpoint at step 0) is no dead end: `--resume` says to start it
/// again in place, and a new run starts in place; a folder with a step in it is still refused.
#[test]
fn a_run_that_never_took_a_step_restarts_in_place() {
    for keep_checkpoint in [false, true] {
        let d = dir(&format!("stepless-{keep_checkpoint}"));
        drop(
            TrainerBuilder::new(&d, tiny(30))
                .on_sim()
                .unwrap_or_else(|e| panic!("{e}")),
        );
        assert_eq!(log_bytes(&d).len(), 20, "a fresh run's log is its header");
        if !keep_checkpoint {
            std::fs::remove_file(d.join("checkpoint.ckpt")).unwrap_or_else(|e| panic!("{e}"));
            let err = TrainerBuilder::resume(&d, None)
                .and_then(TrainerBuilder::on_sim)
                .map(|_| ())
                .expect_err("a run without a step resumed")
                .to_string();
            assert!(
                err.contains("stopped before its first step") && err.contains("tenon train --out"),
                "{err}"
            );
        }
        let other = TrainConfig {
            seed: 5,
            ..tiny(20)
        };
        let mut t = TrainerBuilder::new(&d, other)
            .on_sim()
            .unwrap_or_else(|e| panic!("{e}"));
        run(&mut t);
        assert_eq!(t.counters().env_steps, 20);
        drop(t);
        let err = TrainerBuilder::new(&d, tiny(30))
            .on_sim()
            .map(|_| ())
            .expect_err("a run with steps was started over")
            .to_string();
        assert!(err.contains("already holds a run's"), "{err}");
        assert!(
            TrainerBuilder::resume(&d, Some(25))
                .and_then(TrainerBuilder::on_sim)
                .is_ok()
        );
    }
}

/// Item 13: an edited config.toml, a budget below the steps taken, and a new run in a folder
/// that holds a run's config are refused.
#[test]
fn edited_configs_shrunk_budgets_and_reused_folders_are_refused() {
    let d = dir("edited");
    let mut t = TrainerBuilder::new(&d, tiny(30))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut t);
    drop(t);
    let err = TrainerBuilder::resume(&d, Some(10))
        .and_then(TrainerBuilder::on_sim)
        .map(|_| ())
        .expect_err("a budget below the steps taken was accepted")
        .to_string();
    assert!(err.contains("below the 30 steps"), "{err}");
    let path = d.join("config.toml");
    let text = std::fs::read_to_string(&path).unwrap_or_default();
    std::fs::write(&path, text.replace("batch_size = 8", "batch_size = 16"))
        .unwrap_or_else(|e| panic!("{e}"));
    let err = TrainerBuilder::resume(&d, Some(40))
        .and_then(TrainerBuilder::on_sim)
        .map(|_| ())
        .expect_err("an edited config.toml was ignored")
        .to_string();
    assert!(err.contains("config.toml differs"), "{err}");
    std::fs::write(&path, &text).unwrap_or_else(|e| panic!("{e}"));
    assert!(
        TrainerBuilder::resume(&d, Some(40))
            .and_then(TrainerBuilder::on_sim)
            .is_ok()
    );
    let only_config = dir("only-config");
    std::fs::create_dir_all(&only_config).unwrap_or_else(|e| panic!("{e}"));
    std::fs::write(only_config.join("config.toml"), "x").unwrap_or_else(|e| panic!("{e}"));
    assert!(
        TrainerBuilder::new(&only_config, tiny(30))
            .on_sim()
            .is_err()
    );
    assert_eq!(
        std::fs::read(only_config.join("config.toml")).unwrap_or_default(),
        b"x",
        "a new run overwrote a config.toml"
    );
}

/// Item 10: Ctrl-C lands between two gradient updates of a long phase, not after it; the
/// resume finishes the phase first and the run ends bit for bit as if never stopped.
#[test]
fn ctrl_c_inside_a_long_gradient_phase_stops_between_updates_and_resumes_exactly() {
    let cfg = |steps| TrainConfig {
        gradient_steps: 300,
        ..tiny(steps)
    };
    let a = dir("phase-straight");
    let mut straight = TrainerBuilder::new(&a, cfg(48))
        .on_sim()
        .unwrap_or_else(|e| panic!("{e}"));
    run(&mut straight);
    let mut caught_mid_phase = false;
    for attempt in 0..3 {
        let b = dir(&format!("phase-stopped-{attempt}"));
        let mut t = TrainerBuilder::new(&b, cfg(48))
            .on_sim()
            .unwrap_or_else(|e| panic!("{e}"));
        let stop = Arc::new(AtomicBool::new(false));
        let s = stop.clone();
        // Raised from another thread, as the signal handler does, well inside the learning.
        let raiser = std::thread::spawn(move || {
            std::thread::sleep(std::time::Duration::from_millis(700));
            s.store(true, std::sync::atomic::Ordering::Relaxed);
        });
        let how = t.run(&stop, |_| {}).unwrap_or_else(|e| panic!("{e}"));
        let _ = raiser.join();
        drop(t);
        let (meta, _): (CheckpointMeta, _) =
            checkpoint::load(&b.join("checkpoint.ckpt")).unwrap_or_else(|e| panic!("{e}"));
        caught_mid_phase |=
            how == Stop::Interrupted && meta.counters.unfinished.is_some_and(|n| n > 0);
        let mut resumed = TrainerBuilder::resume(&b, None)
            .and_then(TrainerBuilder::on_sim)
            .unwrap_or_else(|e| panic!("{e}"));
        run(&mut resumed);
        assert_eq!(straight.counters(), resumed.counters());
        assert_eq!(weights_bits(&straight), weights_bits(&resumed));
        assert_eq!(log_bytes(&a), log_bytes(&b));
        if caught_mid_phase {
            break;
        }
    }
    assert!(
        caught_mid_phase,
        "the stop never landed inside a gradient phase"
    );
}

/// `metrics.csv` without its wall-clock column: every scalar, its step and its order.
fn metrics_rows(d: &Path) -> Vec<String> {
    std::fs::read_to_string(d.join("metrics.csv"))
        .unwrap_or_default()
        .lines()
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            format!("{},{}", f[0], f[2..].join(","))
        })
        .collect()
}

/// Moves run beside the gradient updates (the default) give the same bits as steps that wait
/// for their updates: weights, optimizer, counters, experience log and metrics, with random
/// and greedy steps, ez-greedy repeats, demonstrations, the teacher in the agent's episodes,
/// two updates a step, and an evaluation; and some moves did overlap.
#[test]
fn moves_beside_the_updates_change_no_bits() {
    let configs = [
        ("plain", tiny(160)),
        (
            "teacher",
            TrainConfig {
                demo_episodes: 1,
                teacher_step_fraction: 0.3,
                explore_repeat_exponent: Some(2.0),
                gradient_steps: 2,
                eval_every_steps: 100,
                eval_episodes: 1,
                eval_max_steps: 20,
                ..tiny(160)
            },
        ),
    ];
    for (name, cfg) in configs {
        let mut dirs = Vec::new();
        let mut runs = Vec::new();
        for overlap in [true, false] {
            let d = dir(&format!("overlap-{name}-{overlap}"));
            let mut t = TrainerBuilder::new(&d, cfg.clone())
                .on_sim()
                .unwrap_or_else(|e| panic!("{e}"));
            t.set_overlap(overlap);
            assert_eq!(run(&mut t), Stop::Finished);
            if overlap {
                assert!(
                    t.overlapped_steps() > 20,
                    "{name}: {}",
                    t.overlapped_steps()
                );
            } else {
                assert_eq!(t.overlapped_steps(), 0);
            }
            dirs.push(d);
            runs.push(t);
        }
        assert_eq!(runs[0].counters(), runs[1].counters(), "{name}");
        assert!(runs[0].counters().updates > 100, "{name}");
        assert_eq!(weights_bits(&runs[0]), weights_bits(&runs[1]), "{name}");
        assert_eq!(log_bytes(&dirs[0]), log_bytes(&dirs[1]), "{name}");
        assert_eq!(metrics_rows(&dirs[0]), metrics_rows(&dirs[1]), "{name}");
        assert_eq!(runs[0].best(), runs[1].best(), "{name}");
    }
}
