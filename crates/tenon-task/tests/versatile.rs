//! The versatile task of the paper's table 4: a rectangular peg that starts with a yaw error
//! and out of the camera's blind spot, and pegs of several shapes and sizes drawn per episode.
#![allow(clippy::unwrap_used, missing_docs)]

use tenon_core::Action;
use tenon_core::geometry::ShapeKind;
use tenon_task::cell::{PegVariant, SimCellConfig};
use tenon_task::eval::run_episodes;
use tenon_task::{EnvConfig, PegInHoleEnv, Randomization, SimCell, SpiralPolicy, StartMode};

fn rect_cell() -> SimCellConfig {
    let mut c = SimCellConfig::default();
    c.sim.geometry.shape = ShapeKind::Rectangular;
    c
}

fn random_starts() -> EnvConfig {
    EnvConfig {
        start_mode: StartMode::Random,
        ..EnvConfig::default()
    }
}

/// The peg's yaw about the hole's axis, radians, from the simulator's truth.
fn true_yaw(env: &PegInHoleEnv<SimCell>) -> f64 {
    env.cell().sim().hole_from_peg().rotation.euler_angles().2
}

#[test]
fn a_rectangular_peg_starts_turned_by_a_yaw_error_its_pose_does_not_show() {
    let mut env = PegInHoleEnv::simulated(random_starts(), &rect_cell(), 3).unwrap();
    let mut errors = Vec::new();
    for seed in 0..20 {
        let obs = env.reset(seed).unwrap();
        let e = env.hole_estimate_yaw_error_rad();
        assert!(e.abs() <= 2f64.to_radians(), "{e}");
        // Turned against the pocket by the error, and the pose relative to the estimate
        // does not show it.
        assert!(
            (true_yaw(&env) + e).abs() < 1e-12,
            "{} vs {e}",
            true_yaw(&env)
        );
        assert!(obs.pose[5].abs() < 1e-12, "{:?}", obs.pose);
        errors.push(e);
    }
    assert!(errors.iter().any(|e| *e > 0.5f64.to_radians()));
    assert!(errors.iter().any(|e| *e < -0.5f64.to_radians()));
    // Same seed, same error.
    env.reset(4).unwrap();
    assert_eq!(env.hole_estimate_yaw_error_rad(), errors[4]);
    // A round peg has none.
    let mut round = PegInHoleEnv::simulated(random_starts(), &SimCellConfig::default(), 3).unwrap();
    round.reset(4).unwrap();
    assert_eq!(round.hole_estimate_yaw_error_rad(), 0.0);
}

#[test]
fn the_pose_is_expressed_in_the_estimated_frame() {
    let cfg = EnvConfig {
        aasm: false,
        ..random_starts()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &rect_cell(), 3).unwrap();
    let before = env.reset(7).unwrap().pose;
    assert!(env.hole_estimate_yaw_error_rad().abs() > 0.1f64.to_radians());
    // +x by 1 mm moves along the estimate's x, which the tool is aligned with.
    let after = env.step(Action::new(2).unwrap()).unwrap().observation.pose;
    let (dx, dy) = (after[0] - before[0], after[1] - before[1]);
    assert!((dx - 1e-3).abs() < 1e-9 && dy.abs() < 1e-9, "{dx} {dy}");
    // +Rz (0.1 deg) turns the peg about the hole's axis by +0.1 deg and lowers the pose's rz.
    let yaw = true_yaw(&env);
    let r = env.step(Action::new(3 * 9 + 2).unwrap()).unwrap();
    assert!((true_yaw(&env) - yaw - 0.1f64.to_radians()).abs() < 1e-9);
    assert!((r.observation.pose[5] + 0.1f64.to_radians()).abs() < 1e-9);
}

#[test]
fn the_searches_turn_a_yawed_peg_by_the_twist_its_pocket_gives() {
    let cfg = EnvConfig {
        max_steps: 600,
        ..random_starts()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &rect_cell(), 3).unwrap();
    let z = env.geometry().action.z_peg_m;
    let mut teacher = SpiralPolicy::guided(z);
    let records = run_episodes(&mut env, &mut teacher, "rectangular", 6, 100).unwrap();
    let ok = records.iter().filter(|r| r.success).count();
    assert!(ok >= 5, "{records:?}");
    // The turn comes from the measured moment alone: the blind spiral, which knows nothing of
    // the hole, turns the peg the same way.
    let mut blind = SpiralPolicy::with_plate_height(z);
    let records = run_episodes(&mut env, &mut blind, "rectangular", 6, 100).unwrap();
    assert!(
        records.iter().filter(|r| r.success).count() >= 4,
        "{records:?}"
    );
    // A search that does not follow the twist stays stuck on the chamfer whenever the yaw
    // error is more than the clearance allows.
    let mut stiff = SpiralPolicy::guided(z);
    stiff.twist_moment_nm = f64::INFINITY;
    let records = run_episodes(&mut env, &mut stiff, "rectangular", 6, 100).unwrap();
    let stiff_ok = records.iter().filter(|r| r.success).count();
    assert!(
        stiff_ok + 3 <= ok,
        "{stiff_ok} of 6 without turning, {ok} with"
    );
}

#[test]
fn rectangular_random_starts_keep_out_of_the_cameras_blind_spot() {
    // The default excludes the camera's half of the disc; a narrower sector is a setting.
    for (half, excluded) in [(None, 0.5), (Some(45.0), 0.25)] {
        let mut cfg = random_starts();
        if let Some(h) = half {
            cfg.blind_spot_half_angle_deg = h;
        }
        let half_deg = cfg.blind_spot_half_angle_deg;
        let mut env = PegInHoleEnv::simulated(cfg, &rect_cell(), 3).unwrap();
        let n = 400;
        for seed in 0..n {
            env.reset(seed).unwrap();
            // The camera sits on the hole frame's +y side for a tool pointing down: the
            // start's offset from the hole never points within the half angle of it.
            let tip = env.cell().sim().hole_from_peg().translation_m;
            let bearing = tip.y.atan2(tip.x).to_degrees();
            assert!(
                (bearing - 90.0).abs() >= half_deg - 1e-6,
                "seed {seed}: {bearing} deg"
            );
        }
        // Each draw lands in the excluded sector with its share of the disc.
        let redraws = env.blind_spot_redraws() as f64;
        let fraction = redraws / (redraws + n as f64);
        println!("half angle {half_deg}: {fraction:.4} of the draws of {n} episodes redrawn");
        assert!((fraction - excluded).abs() < 0.04, "{fraction}");
    }
    // A round peg's starts are not constrained.
    let mut round = PegInHoleEnv::simulated(random_starts(), &SimCellConfig::default(), 3).unwrap();
    for seed in 0..50 {
        round.reset(seed).unwrap();
    }
    assert_eq!(round.blind_spot_redraws(), 0);
}

#[test]
fn pegs_of_several_shapes_and_sizes_are_drawn_per_episode() {
    let cfg = EnvConfig {
        randomization: Randomization {
            pegs: vec![
                PegVariant::Round { diameter_mm: 16.0 },
                PegVariant::Round { diameter_mm: 24.0 },
                PegVariant::Rectangular {
                    sides_mm: [16.0, 10.0],
                },
            ],
            ..Randomization::default()
        },
        ..random_starts()
    };
    let mut env = PegInHoleEnv::simulated(cfg.clone(), &SimCellConfig::default(), 3).unwrap();
    let mut seen = Vec::new();
    for seed in 0..30 {
        env.reset(seed).unwrap();
        let g = env.cell().sim().params().geometry;
        let label = match (g.peg.shape, g.hole.shape) {
            (
                tenon_core::PegShape::Round { radius_m },
                tenon_core::HoleShape::Round { radius_m: h, .. },
            ) => {
                assert!((h - radius_m - 0.05e-3).abs() < 1e-12);
                assert!(env.round_peg());
                format!("round {:.0}", 2e3 * radius_m)
            }
            (
                tenon_core::PegShape::Rectangular { half_x_m, half_y_m },
                tenon_core::HoleShape::Rectangular {
                    half_x_m: hx,
                    half_y_m: hy,
                    ..
                },
            ) => {
                assert!((hx - half_x_m - 0.05e-3).abs() < 1e-12);
                assert!((hy - half_y_m - 0.05e-3).abs() < 1e-12);
                assert!(!env.round_peg());
                assert_ne!(env.hole_estimate_yaw_error_rad(), 0.0);
                format!("rectangular {:.0}x{:.0}", 2e3 * half_x_m, 2e3 * half_y_m)
            }
            other => panic!("{other:?}"),
        };
        if !seen.contains(&label) {
            seen.push(label);
        }
    }
    seen.sort();
    assert_eq!(seen, ["rectangular 16x10", "round 16", "round 24"]);
    // The same seed draws the same peg, in any order of episodes.
    let mut other = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 99).unwrap();
    other.reset(17).unwrap();
    env.reset(17).unwrap();
    assert_eq!(
        other.cell().sim().params().geometry,
        env.cell().sim().params().geometry
    );
}

#[test]
fn bad_peg_lists_are_refused() {
    for bad in [
        r#"pegs = [{ shape = "round", diameter_mm = 0.5 }]"#,
        r#"pegs = [{ shape = "oval", diameter_mm = 10 }]"#,
        r#"pegs = [{ shape = "round", sides_mm = [10, 10] }]"#,
        "peg_clearance_mm = 0",
    ] {
        let parsed: Result<Randomization, _> = toml::from_str(bad);
        let refused = match parsed {
            Err(_) => true,
            Ok(r) => r.validate().is_err(),
        };
        assert!(refused, "{bad}");
    }
    // A peg whose pocket does not fit the plate is refused when the task is made, not at
    // the episode that would draw it.
    let too_big = EnvConfig {
        randomization: toml::from_str(
            r#"pegs = [{ shape = "rectangular", sides_mm = [100, 100] }]"#,
        )
        .unwrap(),
        ..EnvConfig::default()
    };
    let err = PegInHoleEnv::simulated(too_big, &SimCellConfig::default(), 1)
        .map(|_| ())
        .unwrap_err()
        .to_string();
    assert!(err.contains("rectangular 100x100"), "{err}");
    let ok: Randomization =
        toml::from_str(r#"pegs = [{ shape = "rectangular", sides_mm = [20, 12] }]"#).unwrap();
    ok.validate().unwrap();
    assert_eq!(ok.pegs[0].label(), "rectangular 20x12");
}

/// A contact beyond what the simulator's penalty model is trusted for (here: a plate a
/// forty thousand times softer, pressed harder than the TCS's first poll can see) is the cell's
/// protective stop: the episode ends aborted and punished, and the next one starts afresh.
#[test]
fn an_overload_is_a_protective_stop_that_ends_the_episode() {
    use tenon_task::Cell;
    let mut cell = SimCellConfig::default();
    cell.sim.contact.normal_stiffness_n_per_mm2 = 0.5;
    let cfg = EnvConfig {
        start_height_mm: 0.2,
        ..EnvConfig::default()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &cell, 3).unwrap();
    env.reset(1).unwrap();
    // Off the hole (the fixed start is 3 mm off), 1 mm steps down onto the plate.
    let mut last = None;
    for _ in 0..5 {
        let r = env.step(Action::new(3 * 4 + 2).unwrap()).unwrap();
        let done = r.terminated;
        last = Some(r);
        if done {
            break;
        }
    }
    let r = last.unwrap();
    assert!(env.cell().protective_stop());
    assert!(
        r.terminated && r.info.aborted && !r.info.success,
        "{:?}",
        r.info
    );
    assert!(r.info.penalty <= tenon_task::env::PROTECTIVE_STOP_PENALTY);
    env.reset(2).unwrap();
    assert!(!env.cell().protective_stop());
}
