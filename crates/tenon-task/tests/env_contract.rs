//! The environment's contract (the spirit of stable-baselines3's `check_env`), determinism, and
//! the TCS guarding every move on the simulator.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use proptest::prelude::*;
use tenon_core::{Action, Rng};
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode, StepResult};
use tenon_task::{Cell, Level, PegInHoleEnv, SimCell, TaskError, TcsThresholds};

fn env(cfg: EnvConfig) -> PegInHoleEnv<tenon_task::SimCell> {
    PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 1).unwrap()
}

fn finite(r: &StepResult) -> bool {
    r.reward.is_finite()
        && r.observation.pose.iter().all(|v| v.is_finite())
        && r.observation.wrench.iter().all(|v| v.is_finite())
}

#[test]
fn contract_holds_over_random_episodes() {
    let mut e = env(EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 150,
        ..Default::default()
    });
    let mut rng = Rng::seed_from_u64(3);
    for episode in 0..3 {
        let obs = e.reset(episode).unwrap();
        assert!(obs.pose.iter().chain(&obs.wrench).all(|v| v.is_finite()));
        // At the start the TCP is 1 mm + z_peg above the plate, pointing straight down, turned
        // about the tool axis by one of AASM's angles.
        assert!((obs.pose[2] - 0.041).abs() < 1e-9, "{:?}", obs.pose);
        assert!(obs.pose[3].abs() < 1e-12 && obs.pose[4].abs() < 1e-12);
        let turn = obs.pose[5].to_degrees();
        assert!(
            [-90.0, -45.0, 0.0, 45.0, 90.0]
                .iter()
                .any(|a| (a - turn).abs() < 1e-9),
            "turn {turn}"
        );
        let image = obs.image.as_ref().expect("the simulated cell has a camera");
        assert_eq!(image.len(), 100 * 100);
        let normalized = obs.image_normalized().unwrap();
        assert!(normalized.iter().all(|v| *v > 0.0 && *v <= 1.0));
        let mut steps = 0;
        loop {
            let r = e
                .step(Action::new(rng.below(33) as usize).unwrap())
                .unwrap();
            steps += 1;
            assert!(finite(&r));
            assert!(!(r.terminated && r.truncated));
            assert_eq!(r.info.steps, steps);
            assert!(r.info.penalty <= 0.0);
            if r.terminated || r.truncated {
                assert!(r.truncated == (steps == 150 && !r.terminated));
                break;
            }
        }
        assert!(matches!(
            e.step(Action::new(0).unwrap()),
            Err(TaskError::NotRunning)
        ));
    }
}

#[test]
fn same_seed_same_bits() {
    let run = || {
        let mut e = env(EnvConfig {
            start_mode: StartMode::Random,
            max_steps: 60,
            ..Default::default()
        });
        let mut rng = Rng::seed_from_u64(9);
        let mut trace = Vec::new();
        e.reset(5).unwrap();
        for _ in 0..60 {
            let r = e
                .step(Action::new(rng.below(33) as usize).unwrap())
                .unwrap();
            trace.push(r.reward.to_bits());
            trace.extend(r.observation.image.iter().flatten().map(|p| u64::from(*p)));
            trace.extend(
                r.observation
                    .pose
                    .iter()
                    .chain(&r.observation.wrench)
                    .map(|v| v.to_bits()),
            );
            if r.terminated || r.truncated {
                break;
            }
        }
        trace
    };
    assert_eq!(run(), run());
}

/// Training resumes mid-episode by resetting with the episode's seed and replaying its
/// actions, which needs an episode to depend on its seed alone, not on the episodes before it.
#[test]
fn an_episode_depends_on_its_seed_alone() {
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 40,
        ..Default::default()
    };
    let episode = |e: &mut PegInHoleEnv<SimCell>, seed: u64| {
        let mut rng = Rng::seed_from_u64(seed);
        let first = e.reset(seed).unwrap();
        let mut trace: Vec<u64> = first
            .image
            .iter()
            .flatten()
            .map(|p| u64::from(*p))
            .collect();
        for _ in 0..40 {
            let r = e
                .step(Action::new(rng.below(33) as usize).unwrap())
                .unwrap();
            trace.push(r.reward.to_bits());
            trace.extend(r.observation.image.iter().flatten().map(|p| u64::from(*p)));
            trace.extend(r.observation.wrench.iter().map(|v| v.to_bits()));
            if r.terminated || r.truncated {
                break;
            }
        }
        trace
    };
    let mut fresh = env(cfg.clone());
    let alone = episode(&mut fresh, 21);
    let mut used = env(cfg);
    episode(&mut used, 3);
    episode(&mut used, 4);
    assert_eq!(episode(&mut used, 21), alone);
}

#[test]
fn a_centred_peg_pushed_down_succeeds_with_the_success_reward() {
    let mut e = env(EnvConfig {
        fixed_offset_mm: [0.0, 0.0],
        ..Default::default()
    });
    e.reset(0).unwrap();
    let down = Action::new(14).unwrap(); // -z 1 mm
    let mut total = 0.0;
    for k in 1..=10 {
        let r = e.step(down).unwrap();
        total += r.reward;
        assert_eq!(r.info.penalty, 0.0);
        if k < 10 {
            assert!(!r.terminated, "ended at step {k}");
            assert!(
                (r.reward - (-0.001 + 0.075)).abs() < 1e-9,
                "step {k}: {}",
                r.reward
            );
        } else {
            assert!(r.terminated && r.info.success);
            let expected = -0.001 + 0.075 + (1.0 - 10.0 / 5000.0);
            assert!((r.reward - expected).abs() < 1e-9, "{}", r.reward);
        }
    }
    assert!((total - (10.0 * 0.074 + 1.0 - 0.002)).abs() < 1e-9);
}

#[test]
fn pressing_on_the_plate_is_stopped_and_never_stays_dangerous() {
    // 3 mm off: the peg lands on the plate. Keep pushing down.
    let mut e = env(EnvConfig::default());
    e.reset(0).unwrap();
    let mut saw_stop = false;
    let mut saw_retreat = false;
    for _ in 0..40 {
        let r = e.step(Action::new(14).unwrap()).unwrap();
        saw_stop |= r.info.stopped;
        saw_retreat |= r.info.retreats > 0;
        assert!(!r.info.aborted);
        if r.terminated {
            break;
        }
    }
    assert!(saw_stop || saw_retreat, "the TCS never acted");
    // The force on the sensor stays below the dangerous level at the end of every step.
    let r = e.step(Action::new(12).unwrap()).unwrap();
    assert_ne!(r.info.tcs_level, Level::Dangerous);
}

#[test]
fn wandering_off_fails_and_the_step_limit_truncates() {
    let mut e = env(EnvConfig::default());
    e.reset(0).unwrap();
    let mut ended = None;
    for k in 1..=40 {
        let r = e.step(Action::new(2).unwrap()).unwrap(); // +x 1 mm
        if r.terminated {
            ended = Some((k, r.info.success, r.info.offset_m));
            break;
        }
    }
    let (k, success, offset) = ended.expect("never left the 10 mm disc");
    assert!(!success && offset > 0.01, "step {k}: offset {offset}");
    let mut e = env(EnvConfig {
        max_steps: 5,
        ..Default::default()
    });
    e.reset(0).unwrap();
    for k in 1..=5 {
        let r = e.step(Action::new(15).unwrap()).unwrap(); // a small tilt
        assert_eq!(r.truncated, k == 5);
        assert!(!r.terminated);
    }
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 12, .. ProptestConfig::default() })]
    /// After any Dangerous reading of a forward move, the very next reading belongs to a
    /// retreat (or the episode was aborted): no action sequence stays dangerous for more than
    /// one poll before a retreat starts.
    #[test]
    fn dangerous_is_followed_by_a_retreat(actions in prop::collection::vec(0usize..33, 1..40), seed in 0u64..1000) {
        // A 10 Hz sensor reads once per millimetre, so presses jump to Dangerous often.
        let cell = SimCellConfig { poll_rate_hz: 10.0, ..SimCellConfig::default() };
        let cfg = EnvConfig { start_mode: StartMode::Random, ..Default::default() };
        let mut e = PegInHoleEnv::simulated(cfg, &cell, seed).unwrap();
        e.reset(seed).unwrap();
        for a in actions {
            let r = e.step(Action::new(a).unwrap()).unwrap();
            for pair in r.info.polls.windows(2) {
                if pair[0] == (Level::Dangerous, false) {
                    prop_assert!(pair[1].1, "a forward poll followed a dangerous one: {:?}", r.info.polls);
                }
            }
            if let Some(&(Level::Dangerous, false)) = r.info.polls.last() {
                prop_assert!(r.info.aborted, "the step ended dangerous without a retreat");
            }
            if r.terminated || r.truncated {
                break;
            }
        }
    }
}

#[test]
fn a_jump_to_dangerous_retreats_to_the_latest_safe_pose() {
    // A slow sensor (10 Hz: one reading per millimetre of travel) lets a press go from Safe to
    // Dangerous between two readings.
    let cell = SimCellConfig {
        poll_rate_hz: 10.0,
        ..SimCellConfig::default()
    };
    // The press ends 1 mm below the plate's top (as commanded): a lift of 2 mm clears it, up
    // 2 mm, over 1 mm (the Latest Safe Pose is 1 mm higher) and down 2 mm, a reading a
    // millimetre.
    for (lift_mm, retreat_polls) in [(0.0, 1), (2.0, 5)] {
        let cfg = EnvConfig {
            tcs: TcsThresholds {
                retreat_lift_mm: lift_mm,
                ..TcsThresholds::default()
            },
            ..EnvConfig::default()
        };
        jump_to_dangerous(cfg, &cell, retreat_polls);
    }
}

/// Two steps down onto the plate; the second retreats in `retreat_polls` Safe readings.
fn jump_to_dangerous(cfg: EnvConfig, cell: &SimCellConfig, retreat_polls: usize) {
    let mut e = PegInHoleEnv::simulated(cfg, cell, 1).unwrap();
    e.reset(0).unwrap();
    let down = Action::new(14).unwrap();
    let first = e.step(down).unwrap(); // ends touching the plate
    assert_eq!(first.info.polls, vec![(Level::Safe, false)]);
    let touching = e.cell().base_from_tcp();
    let second = e.step(down).unwrap(); // 1 mm into the plate: about 20 N
    let mut polls = vec![(Level::Dangerous, false)];
    polls.extend(std::iter::repeat_n((Level::Safe, true), retreat_polls));
    assert_eq!(second.info.polls, polls);
    assert_eq!(second.info.retreats, 1);
    assert_eq!(second.info.penalty, tenon_task::tcs::PENALTY_TO_DANGEROUS);
    assert!(
        (second.reward - (-0.001 - 0.003)).abs() < 1e-12,
        "{}",
        second.reward
    );
    let back = e.cell().base_from_tcp();
    assert!(
        back.distance_to(&touching).0 < 1e-12,
        "not back at the latest safe pose"
    );
}

/// The same property over a fixed sweep of random episodes, checked to be non-vacuous: the
/// sweep must meet Dangerous readings and retreats.
#[test]
fn dangerous_is_followed_by_a_retreat_in_a_sweep() {
    let cell = SimCellConfig {
        poll_rate_hz: 10.0,
        ..SimCellConfig::default()
    };
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 120,
        ..Default::default()
    };
    let mut e = PegInHoleEnv::simulated(cfg, &cell, 2).unwrap();
    let mut rng = Rng::seed_from_u64(77);
    let (mut dangerous, mut retreats) = (0, 0);
    for episode in 0..6 {
        e.reset(episode).unwrap();
        loop {
            // Bias toward pressing down, where contact is.
            let a = if rng.below(3) == 0 {
                14
            } else {
                rng.below(33) as usize
            };
            let r = e.step(Action::new(a).unwrap()).unwrap();
            retreats += r.info.retreats;
            for (i, poll) in r.info.polls.iter().enumerate() {
                if *poll == (Level::Dangerous, false) {
                    dangerous += 1;
                    match r.info.polls.get(i + 1) {
                        Some(next) => assert!(next.1, "forward poll after a dangerous one"),
                        None => assert!(r.info.aborted),
                    }
                }
            }
            if r.terminated || r.truncated {
                break;
            }
        }
    }
    assert!(
        dangerous > 0 && retreats > 0,
        "the sweep met no danger ({dangerous}, {retreats})"
    );
}

#[test]
fn randomisation_is_seeded_and_changes_the_physics() {
    use tenon_task::Randomization;
    let randomization = Randomization {
        friction: Some([0.1, 0.5]),
        stiffness_scale: Some([0.5, 2.0]),
        sensor_noise_scale: Some([0.5, 2.0]),
        grasp_offset_mm: 0.2,
        grasp_tilt_deg: 0.3,
        ..Randomization::default()
    };
    let cfg = EnvConfig {
        randomization,
        ..Default::default()
    };
    let press = |seed: u64| {
        let mut e = PegInHoleEnv::simulated(cfg.clone(), &SimCellConfig::default(), 1).unwrap();
        e.reset(seed).unwrap();
        let mut forces = Vec::new();
        for _ in 0..14 {
            let r = e.step(Action::new(12).unwrap()).unwrap(); // -z 0.1 mm
            forces.push(r.observation.wrench[2]);
        }
        (e.cell().sim().params().friction, forces)
    };
    let (mu_a, fa) = press(1);
    let (mu_a2, fa2) = press(1);
    let (mu_b, fb) = press(2);
    assert_eq!(
        (
            mu_a.to_bits(),
            fa.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        ),
        (
            mu_a2.to_bits(),
            fa2.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        )
    );
    assert!((0.1..=0.5).contains(&mu_a) && (0.1..=0.5).contains(&mu_b));
    assert_ne!(mu_a, mu_b);
    assert_ne!(fa, fb);
    let bad = EnvConfig {
        randomization: Randomization {
            friction: Some([0.5, 0.1]),
            ..Default::default()
        },
        ..Default::default()
    };
    assert!(PegInHoleEnv::simulated(bad, &SimCellConfig::default(), 1).is_err());
}

#[test]
fn aasm_turns_the_wrist_to_see_the_hole() {
    // The camera looks from the tool's -y side, the plate's +y for a downward tool: a start 4 mm
    // toward +y puts the peg between camera and hole (the blind spot).
    let blind = EnvConfig {
        fixed_offset_mm: [0.0, 4.0],
        aasm: false,
        ..Default::default()
    };
    let seeing = EnvConfig {
        aasm: true,
        ..blind.clone()
    };
    let black = |cfg: EnvConfig| {
        let mut e = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 1).unwrap();
        let obs = e.reset(0).unwrap();
        let px = obs.image.unwrap();
        (
            px.iter()
                .filter(|p| **p < tenon_core::image::BLACK_LEVEL)
                .count(),
            e.aasm_turn_rad(),
            obs.pose,
        )
    };
    let (without, turn0, pose0) = black(blind);
    let (with, turn, pose) = black(seeing);
    assert_eq!(turn0, 0.0);
    assert!(
        with > without,
        "AASM saw {with} black pixels, the plain start {without}"
    );
    assert!(turn.abs() > 0.1, "AASM kept the blind angle");
    // The pose is observed in the frame AASM turned to: no turn shows, and the start's
    // offset is the same one turned.
    assert!(pose[5].abs() < 1e-12 && pose0[5] == 0.0, "{pose:?}");
    let (c, s) = (turn.cos(), turn.sin());
    let turned = [c * pose0[0] - s * pose0[1], s * pose0[0] + c * pose0[1]];
    assert!(
        (turned[0] - pose[0]).abs() < 1e-9 && (turned[1] - pose[1]).abs() < 1e-9,
        "{turned:?} vs {pose:?}"
    );
}

#[test]
fn a_success_depth_that_does_not_reach_into_the_hole_is_refused() {
    // Issue 17 item 8: a start 30 mm up with the default 10 mm depth "succeeded" in free air.
    let high = EnvConfig {
        start_height_mm: 30.0,
        ..Default::default()
    };
    let e = tenon_core::error::chain(&high.validate().unwrap_err());
    assert!(e.contains("env.success_depth_mm"), "{e}");
    assert!(PegInHoleEnv::simulated(high, &SimCellConfig::default(), 1).is_err());
    // 1 mm up and 10 mm down (the paper) puts the peg 9 mm into the hole: accepted.
    assert!(EnvConfig::default().validate().is_ok());
    let deep_enough = EnvConfig {
        start_height_mm: 30.0,
        success_depth_mm: 40.0,
        ..Default::default()
    };
    assert!(deep_enough.validate().is_ok());
}

#[test]
fn nonsense_task_settings_are_named_errors() {
    for (cfg, field) in [
        (
            EnvConfig {
                step_reward: f64::NAN,
                ..Default::default()
            },
            "env.step_reward",
        ),
        (
            EnvConfig {
                aasm_angles_deg: vec![],
                ..Default::default()
            },
            "env.aasm_angles_deg",
        ),
        (
            EnvConfig {
                max_steps: 0,
                ..Default::default()
            },
            "env.max_steps",
        ),
        (
            EnvConfig {
                tcs: TcsThresholds {
                    retreat_lift_mm: -1.0,
                    ..TcsThresholds::default()
                },
                ..Default::default()
            },
            "tcs.retreat_lift_mm",
        ),
        (
            EnvConfig {
                tcs: TcsThresholds {
                    retreat_lift_mm: f64::NAN,
                    ..TcsThresholds::default()
                },
                ..Default::default()
            },
            "tcs.retreat_lift_mm",
        ),
    ] {
        let e = tenon_core::error::chain(&cfg.validate().unwrap_err());
        assert!(e.contains(field), "{e}");
    }
}
