//! `cargo bench -p tenon-agent --bench explog`: what the experience log costs a step, in bytes
//! and in encoding time, full records (version 5) against compact ones (version 6). The images
//! are the main job's: the `versatile` preset's task and camera randomisation, stepped by a
//! random policy (mostly downward, so that some steps press), or the records of a log given
//! with `--log PATH`. Prints a table; no timing is asserted anywhere.

use std::time::Instant;

use tenon_agent::explog::{ExperienceLog, decode, encode, encode_full};
use tenon_agent::replay::{Experience, StoredObs};
use tenon_agent::trainer::TrainConfig;
use tenon_core::{Action, Rng};
use tenon_task::PegInHoleEnv;
use tenon_task::cell::SimCellConfig;

fn rendered(steps: usize) -> Vec<Experience> {
    let cfg = TrainConfig::versatile();
    let mut env = match PegInHoleEnv::simulated(cfg.env.clone(), &SimCellConfig::default(), 0) {
        Ok(e) => e,
        Err(e) => {
            eprintln!("{e}");
            std::process::exit(1);
        }
    };
    let mut rng = Rng::seed_from_u64(11);
    let mut out = Vec::new();
    let mut seed = 0;
    while out.len() < steps {
        let Ok(obs) = env.reset(seed) else { break };
        seed += 1;
        let Ok(first) = StoredObs::from_observation(&obs) else {
            break;
        };
        out.push(Experience::Reset(first));
        for _ in 0..60 {
            let a = if rng.below(3) == 0 {
                rng.below(33)
            } else {
                12 + rng.below(3)
            };
            let Ok(r) = env.step(Action::wrapping(a as usize)) else {
                break;
            };
            let Ok(next) = StoredObs::from_observation(&r.observation) else {
                break;
            };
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

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let records = match args
        .iter()
        .position(|a| a == "--log")
        .and_then(|i| args.get(i + 1))
    {
        Some(path) => match ExperienceLog::read(std::path::Path::new(path)) {
            Ok(c) => c
                .records
                .into_iter()
                .take(if quick { 500 } else { 5_000 })
                .collect(),
            Err(e) => {
                eprintln!("{e}");
                std::process::exit(1);
            }
        },
        None => rendered(if quick { 300 } else { 2_000 }),
    };
    println!(
        "\n{} records ({}):\n",
        records.len(),
        if args.iter().any(|a| a == "--log") {
            "the given log"
        } else {
            "the versatile preset's render"
        }
    );
    println!("| records | bytes a step | encode us a record | decode us a record |");
    println!("|---|---:|---:|---:|");
    for (name, f) in [
        (
            "full (version 5)",
            encode_full as fn(&Experience) -> Vec<u8>,
        ),
        ("compact (version 6)", encode),
    ] {
        let t = Instant::now();
        let payloads: Vec<Vec<u8>> = records.iter().map(f).collect();
        let enc = t.elapsed().as_secs_f64() * 1e6 / records.len() as f64;
        let t = Instant::now();
        for p in &payloads {
            std::hint::black_box(decode(p));
        }
        let dec = t.elapsed().as_secs_f64() * 1e6 / records.len() as f64;
        // Each record is framed by its length and CRC.
        let bytes: usize = payloads.iter().map(|p| p.len() + 8).sum();
        println!(
            "| {name} | {:.0} | {enc:.0} | {dec:.0} |",
            bytes as f64 / records.len() as f64
        );
    }
}
