//! What the benches share: the main job's records, and the process's resident set.

// Each bench uses part of what is here.
#![allow(dead_code)]

use tenon_agent::replay::{Experience, StoredObs};
use tenon_agent::trainer::TrainConfig;
use tenon_core::{Action, Rng};
use tenon_task::PegInHoleEnv;
use tenon_task::cell::SimCellConfig;

/// Says what failed and stops the bench: a table from part of its input would mislead.
pub fn fail(e: impl std::fmt::Display) -> ! {
    eprintln!("{e}");
    std::process::exit(1);
}

/// At least `steps` records of the main job: the `versatile` preset's task and camera
/// randomisation, stepped by a random policy (mostly downward, so that some steps press), in
/// episodes of up to 60 steps.
pub fn rendered(steps: usize) -> Vec<Experience> {
    let cfg = TrainConfig::versatile();
    let mut env = PegInHoleEnv::simulated(cfg.env.clone(), &SimCellConfig::default(), 0)
        .unwrap_or_else(|e| fail(e));
    let mut rng = Rng::seed_from_u64(11);
    let mut out = Vec::new();
    let mut seed = 0;
    while out.len() < steps {
        let obs = env.reset(seed).unwrap_or_else(|e| fail(e));
        seed += 1;
        let first = StoredObs::from_observation(&obs).unwrap_or_else(|e| fail(e));
        out.push(Experience::Reset(first));
        for _ in 0..60 {
            let a = if rng.below(3) == 0 {
                rng.below(33)
            } else {
                12 + rng.below(3)
            };
            let r = env
                .step(Action::wrapping(a as usize))
                .unwrap_or_else(|e| fail(e));
            let next = StoredObs::from_observation(&r.observation).unwrap_or_else(|e| fail(e));
            let ended = r.terminated || r.truncated;
            out.push(Experience::Step {
                action: Action::wrapping(a as usize),
                reward: r.reward as f32,
                terminated: r.terminated,
                truncated: r.truncated,
                success: false,
                demo: false,
                taught: None,
                next,
            });
            if ended {
                break;
            }
        }
    }
    out
}

/// A size line of this process's `/proc/self/status` (Linux), bytes, or 0.
fn status_bytes(key: &str) -> u64 {
    std::fs::read_to_string("/proc/self/status")
        .ok()
        .and_then(|s| {
            s.lines()
                .find(|l| l.starts_with(key))
                .and_then(|l| l.split_whitespace().nth(1)?.parse::<u64>().ok())
        })
        .map_or(0, |kb| kb * 1024)
}

/// The resident set of this process, bytes (`VmRSS`), or 0.
pub fn rss_bytes() -> u64 {
    status_bytes("VmRSS:")
}

/// The peak resident set of this process, bytes (`VmHWM`), or 0.
pub fn peak_rss_bytes() -> u64 {
    status_bytes("VmHWM:")
}
