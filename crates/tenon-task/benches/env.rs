//! `cargo bench -p tenon-task`: environment steps per second through the TCS-guarded moves,
//! single thread, with the eye-in-hand camera rendering every observation (and AASM's five
//! views at each reset), and the random policy's episodes with AASM off with the camera and
//! without it (the difference is the camera's cost). Prints a table; then a second one, of a
//! [`VecEnv`] of 1 to 16 environments on one thread and on two (random actions, whole vector
//! steps per second times the environments, and the ratio of the two).
#![allow(clippy::unwrap_used, missing_docs)]

use std::time::Instant;

use tenon_core::{Action, Rng};
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};
use tenon_task::{PegInHoleEnv, Policy, RandomPolicy, SpiralPolicy, VecEnv};

fn run(name: &str, policy: &mut dyn Policy, cfg: EnvConfig, cell: &SimCellConfig) {
    let mut env = PegInHoleEnv::simulated(cfg, cell, 1).unwrap();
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
    let cell = SimCellConfig::default();
    run("random", &mut RandomPolicy::default(), cfg.clone(), &cell);
    run(
        "spiral",
        &mut SpiralPolicy::with_plate_height(0.04),
        cfg.clone(),
        &cell,
    );
    // The camera's share: the random policy with AASM off (its start depends on the images),
    // with the camera and without it, on the same episodes.
    let fixed_starts = EnvConfig {
        aasm: false,
        ..cfg.clone()
    };
    run(
        "random, AASM off",
        &mut RandomPolicy::default(),
        fixed_starts.clone(),
        &cell,
    );
    let blind = SimCellConfig {
        camera: None,
        ..cell
    };
    run(
        "random, AASM off, no camera",
        &mut RandomPolicy::default(),
        fixed_starts,
        &blind,
    );
    println!();
    println!("| environments | 1 thread, env steps/s | 2 threads, env steps/s | speed-up |");
    println!("|---:|---:|---:|---:|");
    for num_envs in [1, 2, 4, 8, 16] {
        vec_run(num_envs, &cfg);
    }
}

/// A vector of `num_envs` environments of `cfg` on one thread and the same vector on two,
/// stepped in alternating chunks of 20 steps through the same actions: both step the same
/// episodes (the results do not depend on the thread count) and share the machine's drift,
/// so their ratio is the second thread's gain.
fn vec_run(num_envs: usize, cfg: &EnvConfig) {
    let make = |threads| {
        let mut v =
            VecEnv::simulated(num_envs, cfg, &SimCellConfig::default(), 1, threads).unwrap();
        v.reset(None).unwrap();
        v
    };
    let mut vecs = [make(1), make(2)];
    let mut secs = [0.0; 2];
    let mut rng = Rng::seed_from_u64(3);
    let chunk = 20;
    let chunks = 16_000 / num_envs / chunk;
    for _ in 0..chunks {
        let actions: Vec<Vec<Action>> = (0..chunk)
            .map(|_| {
                (0..num_envs)
                    .map(|_| Action::wrapping(rng.below(33) as usize))
                    .collect()
            })
            .collect();
        for (v, t) in vecs.iter_mut().zip(&mut secs) {
            let start = Instant::now();
            for a in &actions {
                v.step(a).unwrap();
            }
            *t += start.elapsed().as_secs_f64();
        }
    }
    let steps = (chunks * chunk * num_envs) as f64;
    println!(
        "| {num_envs} | {:.0} | {:.0} | {:.2} |",
        steps / secs[0],
        steps / secs[1],
        secs[0] / secs[1]
    );
}
