//! A rectangular peg held 0.3 mm and 0.3 deg off in its grasp, on a plate of friction 0.45 (the
//! realistic cell's dynamics), rests at the foot of the pocket's chamfer on the bore's edge,
//! pushed aside by less than an edge's push. The sighted search eases it in, reading only the
//! wrench and the TCP's height.

#![allow(clippy::unwrap_used, missing_docs)]

use tenon_core::geometry::ShapeKind;
use tenon_task::cell::SimCellConfig;
use tenon_task::{Cell, EnvConfig, PegInHoleEnv, Policy, SimCell, SpiralPolicy, StartMode};

fn realistic_dynamics() -> PegInHoleEnv<SimCell> {
    let mut c = SimCellConfig::default();
    c.sim.geometry.shape = ShapeKind::Rectangular;
    c.sim.contact.friction = 0.45;
    c.sim.grasp.offset_mm = [0.3, 0.0, 0.0];
    c.sim.grasp.tilt_rpy_deg = [0.0, 0.3, 0.0];
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 400,
        ..EnvConfig::default()
    };
    PegInHoleEnv::simulated(cfg, &c, 3).unwrap()
}

/// The peg's tip below the hole's mouth, mm (negative inside).
fn depth_mm(env: &PegInHoleEnv<SimCell>) -> f64 {
    env.cell().sim().hole_from_peg().translation_m.z * 1e3
}

/// Runs `policy` for one episode; `Ok(steps)` on success, `Err(depth)` where it jammed: 30 steps
/// more than half a millimetre in without going 0.05 mm deeper.
fn episode(
    env: &mut PegInHoleEnv<SimCell>,
    policy: &mut SpiralPolicy,
    seed: u64,
) -> Result<usize, f64> {
    let mut obs = env.reset(seed).unwrap();
    policy.reset(seed);
    policy.set_camera(env.cell().crop_rays().as_ref());
    let (mut deepest, mut since) = (f64::MAX, 0);
    for step in 1..=400 {
        let r = env.step(policy.act(&obs).unwrap()).unwrap();
        obs = r.observation;
        if r.terminated || r.truncated {
            return if r.info.success {
                Ok(step)
            } else {
                Err(depth_mm(env))
            };
        }
        let d = depth_mm(env);
        if d < deepest - 0.05 {
            (deepest, since) = (d, 0);
        } else {
            since += 1;
        }
        if deepest < -0.5 && since >= 30 {
            return Err(d);
        }
    }
    Err(depth_mm(env))
}

#[test]
fn a_peg_jammed_on_the_bores_edge_is_eased_in() {
    let mut env = realistic_dynamics();
    let z = env.geometry().action.z_peg_m;
    let runs: Vec<_> = (0..30)
        .map(|seed| episode(&mut env, &mut SpiralPolicy::sighted(z), seed))
        .collect();
    let jammed: Vec<_> = runs
        .iter()
        .enumerate()
        .filter(|(_, r)| r.is_err())
        .collect();
    println!("jammed {}/30: {jammed:?}", jammed.len());
    assert!(jammed.is_empty(), "{jammed:?}");
    // Without easing, some stay at the chamfer's foot, 1 mm in, to the end; those that go in
    // all go in with it too, in no more steps in all (it acts only where the peg stopped).
    let plain = |seed| {
        let mut p = SpiralPolicy::sighted(z);
        p.jammed_steps = u32::MAX;
        episode(&mut env, &mut p, seed)
    };
    let before: Vec<_> = (0..30).map(plain).collect();
    let stuck = before.iter().filter(|r| r.is_err()).count();
    println!("without easing, jammed {stuck}/30");
    assert!(stuck >= 2, "{before:?}");
    let (mut with_steps, mut without_steps) = (0, 0);
    for (with, without) in runs.iter().zip(&before) {
        if let Ok(n) = without {
            without_steps += n;
            with_steps += with.unwrap();
        }
    }
    println!("steps of those both insert: {with_steps} with easing, {without_steps} without");
    assert!(with_steps <= without_steps);
}
