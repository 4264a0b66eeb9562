//! A retreat lifts the peg off the plate before it travels back to the Latest Safe Pose.
//!
//! The fixture is an evaluation episode of the rectangular row (episode seed 14014) of the
//! README's main-job agent, zero shot on examples/shift-remounted-cell.toml, on that cell's
//! physics (friction 0.45, a grasp 0.3 mm off and tilted 0.3 deg, a hole estimate 3.5-4.5 mm
//! off; its camera changes nothing here). The agent presses the peg on the plate at about 8.5 N
//! (Warning: the move goes on, and the Latest Safe Pose stays where the press began) and walks
//! it about 7 mm along +x; at step 55 a move of +y 1 mm reads Dangerous (7 N and 6 N sideways).
//! Straight back to the Latest Safe Pose, the pressed peg is dragged along the plate and every
//! reading on the way stays Dangerous: the tenth aborts the episode. Lifted 1 mm first, the
//! retreat reads Safe and the episode goes on.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use tenon_core::Action;
use tenon_task::PegInHoleEnv;
use tenon_task::env::StepResult;
use tenon_task::tcs::{Level, TcsThresholds};

const ACTIONS: &str = "8 8 8 5 8 5 4 13 13 14 2 3 3 29 2 3 3 29 2 3 3 3 12 2 3 3 3 2 3 3 29 3 2 3 \
                       3 3 2 3 3 3 2 3 3 3 2 3 3 3 29 2 3 3 3 29 8";

/// Plays the episode with the given lift; the last step's result and the steps before it.
fn play(retreat_lift_mm: f64) -> (StepResult, Vec<StepResult>) {
    let (cell, mut cfg) = common::remounted_rectangular();
    cfg.tcs.retreat_lift_mm = retreat_lift_mm;
    let mut env = PegInHoleEnv::simulated(cfg, &cell, 14000).unwrap();
    env.reset(14014).unwrap();
    let mut before = Vec::new();
    for a in ACTIONS.split_whitespace() {
        let r = env.step(Action::new(a.parse().unwrap()).unwrap()).unwrap();
        before.push(r);
    }
    let last = before.pop().unwrap();
    (last, before)
}

#[test]
fn a_pressed_peg_dragged_back_aborts_and_a_lifted_one_does_not() {
    let (straight, before) = play(0.0);
    assert_eq!(before.len(), 54);
    // The walk: no retreat before step 55, pressed at Warning for most of it.
    assert!(
        before
            .iter()
            .all(|r| r.info.retreats == 0 && !r.info.aborted)
    );
    let pressed = before
        .iter()
        .filter(|r| r.info.tcs_level == Level::Warning)
        .count();
    assert!(pressed >= 30, "{pressed} steps at Warning");
    // Straight back: the readings of the retreat stay Dangerous until the abort.
    assert_eq!(straight.info.retreats, 1);
    assert!(straight.info.aborted, "{:?}", straight.info);
    let on_the_way: Vec<_> = straight.info.polls.iter().filter(|p| p.1).collect();
    assert!(
        on_the_way.len() >= 9 && on_the_way.iter().all(|p| p.0 == Level::Dangerous),
        "{:?}",
        straight.info.polls
    );

    let (lifted, before_lifted) = play(TcsThresholds::default().retreat_lift_mm);
    // The same walk (nothing retreated before), then a retreat that ends the step Safe.
    assert_eq!(
        before_lifted
            .iter()
            .map(|r| r.observation.wrench)
            .collect::<Vec<_>>(),
        before
            .iter()
            .map(|r| r.observation.wrench)
            .collect::<Vec<_>>()
    );
    assert_eq!(lifted.info.retreats, 1);
    assert!(!lifted.info.aborted, "{:?}", lifted.info);
    assert!(!lifted.terminated, "{:?}", lifted.info);
    assert_eq!(
        lifted.info.tcs_level,
        Level::Safe,
        "{:?}",
        lifted.info.polls
    );
}
