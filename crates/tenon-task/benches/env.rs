//! `cargo bench -p tenon-task`: environment steps per second through the TCS-guarded moves,
//! single thread, with the eye-in-hand camera rendering every observation (and AASM's five
//! views at each reset). Prints a table; then a second one, of a [`VecEnv`] of 1 to 16
//! environments on 1 and 2 threads (random actions, whole vector steps per second times the
//! environments). Rows with the same number of environments step the same episodes, so their
//! ratio is the pool's parallel efficiency.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use tenon_core::{Action, Rng};
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};
use tenon_task::{PegInHoleEnv, Policy, RandomPolicy, SpiralPolicy, VecEnv};

fn run(name: &str, policy: &mut dyn Policy, cfg: EnvConfig) {
    let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 1).unwrap();
    let (mut steps, mut polls, mut episodes) = (0u64, 0u64, 0u64);
    let start = Instant::now();
    while steps < 20_000 {
        let mut obs = env.reset(episodes).unwrap();
        policy.reset(episodes);
        episodes += 1;
        loop {
            let r = env.step(policy.act(&obs).unwrap()).unwrap();
            steps += 1;
            polls += r.info.polls.len() as u64;
            obs = r.observation;
            if r.terminated || r.truncated {
                break;
            }
        }
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "| {name} | {:.0} | {:.2} | {episodes} |",
        steps as f64 / secs,
        polls as f64 / steps as f64
    );
}

fn main() {
    println!("| policy (random starts) | env steps/s | F/T polls/step | episodes |");
    println!("|---|---:|---:|---:|");
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 2000,
        ..Default::default()
    };
    run("random", &mut RandomPolicy::default(), cfg.clone());
    run("spiral", &mut SpiralPolicy::with_plate_height(0.04), cfg);
    println!();
    println!("| environments | threads | env steps/s |");
    println!("|---:|---:|---:|");
    for (num_envs, threads) in [
        (1, 1),
        (2, 1),
        (2, 2),
        (4, 2),
        (8, 1),
        (8, 2),
        (16, 1),
        (16, 2),
    ] {
        vec_run(num_envs, threads);
    }
}

fn vec_run(num_envs: usize, threads: usize) {
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        max_steps: 2000,
        ..Default::default()
    };
    let mut v = VecEnv::simulated(num_envs, &cfg, &SimCellConfig::default(), 1, threads).unwrap();
    v.reset(None).unwrap();
    let mut rng = Rng::seed_from_u64(3);
    let rounds = 20_000 / num_envs;
    let start = Instant::now();
    for _ in 0..rounds {
        let actions: Vec<Action> = (0..num_envs)
            .map(|_| Action::wrapping(rng.below(33) as usize))
            .collect();
        v.step(&actions).unwrap();
    }
    let secs = start.elapsed().as_secs_f64();
    println!(
        "| {num_envs} | {threads} | {:.0} |",
        (rounds * num_envs) as f64 / secs
    );
}
