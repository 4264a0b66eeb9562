//! `cargo bench -p tenon-task`: environment steps per second through the TCS-guarded moves,
//! single thread, with the eye-in-hand camera rendering every observation (and AASM's five
//! views at each reset). Prints a table.
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};
use tenon_task::{PegInHoleEnv, Policy, RandomPolicy, SpiralPolicy};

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
}
