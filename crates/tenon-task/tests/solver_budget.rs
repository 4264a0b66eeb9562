//! A contact state the solver cannot converge in costs bounded work, and the episode goes on.
//!
//! The fixture is the start of an evaluation episode (RT, episode seed 11196) of blind seed 2's
//! agent: by step 80 its round peg is pressed down while sliding along the hole's bore edge on
//! a dozen points, where every halving of a sub-step fails. Before the solver's evaluation
//! budget, that one episode did not finish.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

use tenon_core::Action;
use tenon_sim::sim::{MAX_EVALUATIONS_PER_SUBSTEP, SolverStats};
use tenon_task::PegInHoleEnv;
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};

const SEED: u64 = 11196;

fn actions() -> Vec<Action> {
    include_str!("fixtures/stall-rt-11196.actions")
        .lines()
        .filter(|l| !l.starts_with('#'))
        .flat_map(str::split_whitespace)
        .map(|a| Action::new(a.parse().unwrap()).unwrap())
        .collect()
}

/// Replays the fixture; the solver's counters after each step, and the last pose.
fn replay() -> (Vec<SolverStats>, [f64; 6]) {
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        ..Default::default()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), SEED).unwrap();
    env.reset(SEED).unwrap();
    let mut stats = Vec::new();
    let mut pose = [0.0; 6];
    for a in actions() {
        let r = env.step(a).unwrap();
        assert!(!r.terminated && !r.truncated, "{:?}", r.info);
        stats.push(env.cell().sim().stats());
        pose = r.observation.pose;
    }
    (stats, pose)
}

#[test]
fn a_stalled_sub_step_is_cut_at_its_budget_and_the_episode_goes_on() {
    let (stats, _) = replay();
    assert_eq!(stats.len(), 80);
    let before = stats[78];
    let last = stats[79];
    // The fixture must keep exercising the budget: the first 79 steps converge everywhere, the
    // 80th spends a sub-step's evaluations.
    assert_eq!(before.exhausted_substeps, 0, "{before:?}");
    assert!(last.exhausted_substeps >= 1, "{last:?}");
    assert!(last.unconverged_substeps >= last.exhausted_substeps);
    // The budget plus the ordinary solves of the pieces left once it is spent.
    assert!(
        last.max_substep_evaluations <= 2 * MAX_EVALUATIONS_PER_SUBSTEP,
        "{last:?}"
    );
    // What is committed is the best iterate, not a forced step's wild one.
    assert!(last.worst_residual_force_n.is_finite() && last.worst_residual_force_n < 1.0);
    assert!(last.worst_residual_torque_nm.is_finite() && last.worst_residual_torque_nm < 0.1);
    // The ordinary steps stay cheap: a few evaluations per sub-step on average.
    let per_substep = before.evaluations as f64 / before.substeps as f64;
    assert!(
        per_substep < 50.0,
        "{per_substep} evaluations per sub-step: {before:?}"
    );
}

#[test]
fn the_cut_is_deterministic() {
    let (a, pose_a) = replay();
    let (b, pose_b) = replay();
    assert_eq!(a, b);
    assert_eq!(pose_a.map(f64::to_bits), pose_b.map(f64::to_bits));
}
