//! A sub-step whose Newton lets the peg fall where culled points hold it starts again from its
//! predictor, and the peg stays where the plate holds it.
//!
//! The fixture is an evaluation episode of the rectangular row (episode seed 14038) of an agent
//! fine-tuned on examples/shift-remounted-cell.toml, on that cell's physics (friction 0.45, a
//! grasp 0.3 mm off and tilted 0.3 deg, a hole estimate 3.5-4.5 mm off; its camera changes
//! nothing here). The peg, turned 1.5 deg against the estimate, presses on the mouth of the
//! pocket 0.5 mm from its centre, and step 31 moves it -x 1 mm. Half-way, a sub-step of about
//! 1 um converged on the points near contact with the peg moved 0.4 mm, through a corner of the
//! pocket's wall; the points found there put 2e4 N of penalty force on it, and the solves that
//! followed committed deflections of tens of metres. The peg then fell through the plate without
//! a force, and at step 36 the cell read 1.5e6 N and stopped. The episode was recorded as a TCS
//! abort, 4.4 mm off the hole.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use tenon_core::Action;
use tenon_task::PegInHoleEnv;

const ACTIONS: &str = "2 8 2 13 13 14 32 9 29 29 29 29 29 9 29 29 29 29 29 0 29 9 29 29 29 29 29 \
                       5 0 0 5 14 14 14 14 14";

#[test]
fn a_turned_rectangular_peg_pushed_along_the_pocket_mouth_stays_on_the_plate() {
    let (cell, cfg) = common::remounted_rectangular();
    let mut env = PegInHoleEnv::simulated(cfg, &cell, 14000).unwrap();
    env.reset(14038).unwrap();
    let hole = env.cell().sim().base_from_hole();
    let mut steps = 0;
    for (k, a) in ACTIONS.split_whitespace().enumerate() {
        let r = env.step(Action::new(a.parse().unwrap()).unwrap()).unwrap();
        let step = k + 1;
        // What the sensor reads stays within what a pressed peg can bear (the TCS's Dangerous
        // force is 6-10 N; a wedge may briefly read more, never thousands).
        let f = r.observation.wrench;
        assert!(
            f[..3].iter().all(|v| v.abs() < 200.0),
            "step {step}: force {f:?}"
        );
        // The peg stays at the mouth of the pocket: within the 10 mm zone, and no deeper
        // than its chamfer (turned 1.5 deg, 0.5 mm off, it cannot enter a pocket 0.05 mm
        // wider than it).
        let peg = hole.inverse() * env.cell().sim().base_from_peg();
        let p = peg.translation_m;
        assert!(
            p.x.hypot(p.y) < 10e-3 && p.z > -2e-3,
            "step {step}: peg at {:?} mm in the hole frame",
            p * 1e3
        );
        assert!(!r.info.aborted, "step {step}: {:?}", r.info);
        assert!(!r.terminated && !r.truncated, "step {step}: {:?}", r.info);
        steps = step;
    }
    assert_eq!(steps, 36);
    let stats = env.cell().sim().stats();
    assert!(
        stats.worst_residual_force_n.is_finite() && stats.worst_residual_force_n < 1.0,
        "{stats:?}"
    );
}
