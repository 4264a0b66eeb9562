//! `cargo bench -p tenon-agent --bench explog`: what the experience log costs a step, in bytes
//! and in encoding time, full records (version 5) against compact ones (version 6). The images
//! are the main job's: the `versatile` preset's task and camera randomisation, stepped by a
//! random policy (mostly downward, so that some steps press), or the records of a log given
//! with `--log PATH`. Then the replay's memory at capacity, for the `paper` and `versatile`
//! capacities: the process's resident set before and after filling a buffer, against
//! `ReplayBuffer::bytes_for`. Prints tables; no timing is asserted anywhere.

mod common;

use std::time::Instant;

use common::{fail, rendered, rss_bytes};
use tenon_agent::explog::{ExperienceLog, decode, encode, encode_full};
use tenon_agent::replay::{Experience, ReplayBuffer, ReplayConfig};
use tenon_agent::trainer::TrainConfig;

/// Fills a buffer of `capacity` with `records` over and over (25-step episodes) and prints its
/// row.
fn replay_row(name: &str, capacity: usize, records: &[Experience]) {
    let cfg = ReplayConfig {
        capacity,
        ..TrainConfig::paper().replay
    };
    let mut buffer = ReplayBuffer::new(cfg).unwrap_or_else(|e| fail(e));
    let before = rss_bytes();
    let steps: Vec<&Experience> = records
        .iter()
        .filter(|r| matches!(r, Experience::Step { .. }))
        .collect();
    let resets: Vec<&Experience> = records
        .iter()
        .filter(|r| matches!(r, Experience::Reset(_)))
        .collect();
    let (Some(first_reset), false) = (resets.first(), steps.is_empty()) else {
        return;
    };
    let mut k = 0;
    while buffer.len() < capacity {
        // A refused record would leave the buffer short of capacity for ever: stop instead.
        buffer
            .push(resets.get(k % resets.len()).unwrap_or(first_reset))
            .unwrap_or_else(|e| fail(e));
        for j in 0..25 {
            let step = steps[(k * 25 + j) % steps.len()];
            let Experience::Step {
                next,
                action,
                reward,
                ..
            } = step
            else {
                continue;
            };
            let last = j == 24;
            buffer
                .push(&Experience::Step {
                    action: *action,
                    reward: *reward,
                    terminated: last,
                    truncated: false,
                    success: false,
                    demo: false,
                    taught: None,
                    next: next.clone(),
                })
                .unwrap_or_else(|e| fail(e));
        }
        k += 1;
    }
    let grown = rss_bytes().saturating_sub(before);
    println!(
        "| {name} | {capacity} | {:.0} | {:.0} | {:.2} |",
        grown as f64 / capacity as f64,
        ReplayBuffer::bytes_for(capacity) as f64 / capacity as f64,
        grown as f64 / 1e9
    );
    drop(buffer);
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
            Err(e) => fail(e),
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
    if args.iter().any(|a| a == "--no-replay") {
        return;
    }
    println!("\nThe replay at capacity (25-step episodes; each state is stored once, shared by");
    println!("the transition it ends and the one it starts):\n");
    println!("| preset | capacity | RSS bytes a transition | bytes_for a transition | RSS GB |");
    println!("|---|---:|---:|---:|---:|");
    let versatile = TrainConfig::versatile().replay.capacity;
    let paper = TrainConfig::paper().replay.capacity;
    replay_row(
        "versatile",
        if quick { versatile / 10 } else { versatile },
        &records,
    );
    replay_row("paper", if quick { paper / 10 } else { paper }, &records);
}
