//! The versatile task of the paper's table 4: a rectangular peg that starts with a yaw error
//! from anywhere in the disc (AASM turning it by its half turn where the peg would hide the
//! pocket), and pegs of several shapes and sizes drawn per episode.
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
        // Turned against the pocket by the error (AASM may have added a half turn, which the
        // pocket maps onto itself), and the pose relative to the estimate does not show it.
        assert!(
            (yaw_mod_half_turn(&env) + e).abs() < 1e-9,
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
fn rectangular_random_starts_cover_the_whole_disc() {
    // Drawn as the round peg's: uniform over the disc, the camera's side included.
    let mut env = PegInHoleEnv::simulated(random_starts(), &rect_cell(), 3).unwrap();
    let n = 400;
    let (mut camera_side, mut inner) = (0, 0);
    for seed in 0..n {
        env.reset(seed).unwrap();
        // The start, before AASM's turn: the peg's bottom centre in the hole frame. A half
        // turn about the tool axis leaves it where it is.
        let tip = env.cell().sim().hole_from_peg().translation_m;
        let r = tip.x.hypot(tip.y);
        assert!(r <= 4e-3 + 1e-9, "seed {seed}: {r}");
        // The camera sits on the hole frame's +y side for a tool pointing down.
        let bearing = tip.y.atan2(tip.x).to_degrees();
        if (bearing - 90.0).abs() < 45.0 {
            camera_side += 1;
        }
        if r < 2e-3 {
            inner += 1;
        }
    }
    // A quarter of the disc within 45 deg of the camera, a quarter of its area within 2 mm.
    let share = |k: i32| f64::from(k) / f64::from(n as i32);
    assert!((share(camera_side) - 0.25).abs() < 0.05, "{camera_side}");
    assert!((share(inner) - 0.25).abs() < 0.05, "{inner}");
}

/// The peg's yaw against its pocket modulo the pocket's half turn, radians, from the
/// simulator's truth.
fn yaw_mod_half_turn(env: &PegInHoleEnv<SimCell>) -> f64 {
    let y = true_yaw(env);
    let pi = std::f64::consts::PI;
    (y + 0.5 * pi).rem_euclid(pi) - 0.5 * pi
}

#[test]
fn aasm_turns_a_rectangular_peg_by_a_half_turn_to_see_past_it() {
    // A start 3 mm toward the camera hides the pocket behind the peg; a half turn puts the
    // camera on the other side, and the peg stays aligned with the pocket.
    let at = |offset: [f64; 2], aasm: bool| {
        let cfg = EnvConfig {
            fixed_offset_mm: offset,
            aasm,
            ..EnvConfig::default()
        };
        let mut env = PegInHoleEnv::simulated(cfg, &rect_cell(), 3).unwrap();
        let obs = env.reset(5).unwrap();
        let black = obs
            .image
            .as_ref()
            .unwrap()
            .iter()
            .filter(|p| **p < tenon_core::image::BLACK_LEVEL)
            .count();
        (env, obs, black)
    };
    let (env, obs, black) = at([0.0, 3.0], true);
    let (_, plain_obs, plain_black) = at([0.0, 3.0], false);
    assert!(
        (env.aasm_turn_rad().abs() - std::f64::consts::PI).abs() < 1e-12,
        "{}",
        env.aasm_turn_rad()
    );
    assert!(black > plain_black + 100, "{black} vs {plain_black}");
    // Aligned with the pocket as before the turn: off by the yaw error only.
    let e = env.hole_estimate_yaw_error_rad();
    assert!((yaw_mod_half_turn(&env) + e).abs() < 1e-9, "{e}");
    // Observed in the turned frame: no turn shows, and the offset is the same one turned.
    assert!(obs.pose[5].abs() < 1e-12, "{:?}", obs.pose);
    assert!((obs.pose[0] + plain_obs.pose[0]).abs() < 1e-9);
    assert!((obs.pose[1] + plain_obs.pose[1]).abs() < 1e-9);
    // The +x action moves along the turned frame's +x.
    let mut env = env;
    let after = env.step(Action::new(2).unwrap()).unwrap().observation.pose;
    assert!((after[0] - obs.pose[0] - 1e-3).abs() < 1e-9, "{after:?}");
    // A start away from the camera shows the pocket unturned.
    let (env, _, _) = at([0.0, -3.0], true);
    assert_eq!(env.aasm_turn_rad(), 0.0);
}

#[test]
fn a_square_peg_may_take_a_quarter_turn() {
    let mut square = rect_cell();
    PegVariant::Rectangular {
        sides_mm: [14.0, 14.0],
    }
    .apply(&mut square.sim.geometry, 0.05);
    let mut turns = Vec::new();
    for offset in [[3.0, 0.0], [-3.0, 0.0], [0.0, 3.0], [0.0, -3.0]] {
        let cfg = EnvConfig {
            fixed_offset_mm: offset,
            ..EnvConfig::default()
        };
        let mut env = PegInHoleEnv::simulated(cfg, &square, 3).unwrap();
        env.reset(2).unwrap();
        let quarter = std::f64::consts::FRAC_PI_2;
        let t = env.aasm_turn_rad();
        assert!(
            ((t / quarter).round() * quarter - t).abs() < 1e-12,
            "{offset:?}: {t}"
        );
        turns.push((t / quarter).round() as i32);
    }
    // The four sides each show the pocket from another turn.
    turns.sort_unstable();
    turns.dedup();
    assert!(turns.len() >= 3, "{turns:?}");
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

/// A cell of `peg` (its hole 0.05 mm larger a side).
fn cell_of(peg: PegVariant) -> SimCellConfig {
    let mut c = SimCellConfig::default();
    peg.apply(&mut c.sim.geometry, 0.05);
    c
}

#[test]
fn the_sighted_search_inserts_every_peg_from_the_whole_disc() {
    // It reads only the observation and the camera's calibration, and moves over the hole
    // it sees before it goes down: quicker than the blind spiral on every peg.
    for peg in [
        PegVariant::Round { diameter_mm: 16.0 },
        PegVariant::Round { diameter_mm: 24.0 },
        PegVariant::Rectangular {
            sides_mm: [20.0, 12.0],
        },
        PegVariant::Rectangular {
            sides_mm: [16.0, 10.0],
        },
    ] {
        let cfg = EnvConfig {
            max_steps: 600,
            ..random_starts()
        };
        let mut env = PegInHoleEnv::simulated(cfg, &cell_of(peg), 3).unwrap();
        let z = env.geometry().action.z_peg_m;
        let mut sighted = SpiralPolicy::sighted(z);
        let seen = run_episodes(&mut env, &mut sighted, "RT", 8, 300).unwrap();
        let mut blind = SpiralPolicy::with_plate_height(z);
        let felt = run_episodes(&mut env, &mut blind, "RT", 8, 300).unwrap();
        let ok = seen.iter().filter(|r| r.success).count();
        let steps = |r: &[tenon_task::eval::EpisodeRecord]| {
            r.iter().map(|e| f64::from(e.steps)).sum::<f64>() / r.len() as f64
        };
        println!(
            "{}: sighted {ok}/8 in {:.1} steps, blind {:.1}",
            peg.label(),
            steps(&seen),
            steps(&felt)
        );
        assert!(ok >= 7, "{}: {seen:?}", peg.label());
        assert!(steps(&seen) < steps(&felt), "{}", peg.label());
    }
}

#[test]
fn the_sighted_search_is_told_nothing() {
    let cfg = EnvConfig {
        max_steps: 60,
        ..random_starts()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &rect_cell(), 3).unwrap();
    let z = env.geometry().action.z_peg_m;
    use tenon_task::{Cell, Policy};
    for seed in 0..3 {
        let mut obs = env.reset(seed).unwrap();
        let rays = env.cell().crop_rays();
        let (mut told, mut plain) = (SpiralPolicy::sighted(z), SpiralPolicy::sighted(z));
        for p in [&mut told, &mut plain] {
            p.reset(seed);
            p.set_camera(rays.as_ref());
        }
        told.set_hole_estimate_error(env.hole_estimate_error_m());
        for _ in 0..30 {
            let a = plain.act(&obs).unwrap();
            assert_eq!(told.act(&obs).unwrap(), a);
            let r = env.step(a).unwrap();
            if r.terminated || r.truncated {
                break;
            }
            obs = r.observation;
        }
    }
    // Without the cell's calibration it refuses to act, rather than search blind.
    let mut uncalibrated = SpiralPolicy::sighted(z);
    uncalibrated.reset(0);
    let obs = env.reset(0).unwrap();
    let e = uncalibrated.act(&obs).unwrap_err().to_string();
    assert!(e.contains("calibration"), "{e}");
}

#[test]
fn the_sighted_search_sees_through_the_training_appearances_and_the_bits_repeat() {
    // The versatile preset's camera randomisation: another plate, lights, exposure, noise,
    // blur and a loose mount every episode. The teacher that reads the image must still find
    // the hole (it back-projects through the nominal calibration, which the loose mount
    // leaves as it was).
    let randomization = Randomization {
        camera: tenon_sim::camera::CameraRandomization::training(),
        ..Randomization::default()
    };
    let cfg = EnvConfig {
        max_steps: 600,
        randomization,
        ..random_starts()
    };
    for (peg, need) in [
        (PegVariant::Round { diameter_mm: 20.0 }, 7),
        (
            PegVariant::Rectangular {
                sides_mm: [20.0, 12.0],
            },
            6,
        ),
    ] {
        let mut env = PegInHoleEnv::simulated(cfg.clone(), &cell_of(peg), 5).unwrap();
        let z = env.geometry().action.z_peg_m;
        let mut sighted = SpiralPolicy::sighted(z);
        let seen = run_episodes(&mut env, &mut sighted, "RT", 8, 300).unwrap();
        let ok = seen.iter().filter(|r| r.success).count();
        println!(
            "{}: sighted {ok}/8 under the training appearances",
            peg.label()
        );
        assert!(ok >= need, "{}: {seen:?}", peg.label());
    }
    // The same seed, the same images, appearance draws and all.
    let frames = |seed: u64| {
        let mut env = PegInHoleEnv::simulated(cfg.clone(), &SimCellConfig::default(), 9).unwrap();
        env.reset(seed).unwrap().image.unwrap()
    };
    assert_eq!(frames(1), frames(1));
}

#[test]
fn a_camera_randomisation_the_cell_cannot_take_is_refused_before_any_episode() {
    // A range the camera takes builds; one whose high end no camera takes is refused when the
    // environment is built, naming the field, not at the episode that would draw it.
    let mut cfg = random_starts();
    cfg.randomization.camera.exposure_gain = Some([1.0, 1.5]);
    let cell = SimCellConfig::default();
    PegInHoleEnv::simulated(cfg.clone(), &cell, 1).unwrap();
    cfg.randomization.camera.exposure_gain = Some([1.0, 12.0]);
    let err = PegInHoleEnv::simulated(cfg, &cell, 1).unwrap_err();
    let text = tenon_core::error::chain(&err);
    assert!(text.contains("exposure_gain"), "{text}");
}
