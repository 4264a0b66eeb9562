//! `cargo bench -p tenon-agent`: milliseconds per update at batch 32, and the latency of one
//! greedy decision (goal: p99 at most 2 ms, one RTDE cycle at 500 Hz), for both networks.
//! Prints a table; no timing is asserted anywhere.

use std::time::Instant;

use tenon_agent::NadamConfig;
use tenon_agent::burn_learner::BurnLearner;
use tenon_agent::learner::{LearnerConfig, Loss, ObsBatch, QLearner, TrainBatch};
use tenon_agent::native::NativeLearner;
use tenon_agent::network::{IMAGE_PIXELS, NetworkConfig, VECTOR_LEN};
use tenon_core::Rng;

fn obs(n: usize, rng: &mut Rng) -> ObsBatch {
    ObsBatch {
        images: (0..n * IMAGE_PIXELS)
            .map(|_| rng.below(256) as u8)
            .collect(),
        vectors: (0..n * VECTOR_LEN)
            .map(|_| rng.uniform_range(-0.01, 0.01) as f32)
            .collect(),
    }
}

fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    sorted[i]
}

/// Update and decision times of `learner`, as a table row.
fn row(name: &str, params: usize, learner: &mut impl QLearner, updates: usize, decisions: usize) {
    let mut rng = Rng::seed_from_u64(7);
    let mut times = Vec::new();
    for k in 0..updates + 5 {
        let batch = TrainBatch {
            obs: obs(32, &mut rng),
            actions: (0..32).map(|i| (i * 5 % 33) as u32).collect(),
            returns: vec![0.1; 32],
            bootstrap_discount: vec![0.8; 32],
            next: obs(32, &mut rng),
            demo: Vec::new(),
            demo_actions: Vec::new(),
        };
        let t = Instant::now();
        if let Err(e) = learner.update(&batch) {
            eprintln!("{e}");
            std::process::exit(1);
        }
        if k >= 5 {
            times.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    times.sort_by(f64::total_cmp);
    let one = obs(1, &mut rng);
    let mut lat = Vec::new();
    for k in 0..decisions + 20 {
        let t = Instant::now();
        let q = learner.q_values(&one).unwrap_or_default();
        std::hint::black_box(q);
        if k >= 20 {
            lat.push(t.elapsed().as_secs_f64() * 1e3);
        }
    }
    lat.sort_by(f64::total_cmp);
    println!(
        "| {name} | {params} | {:.1} | {:.1} | {:.3} | {:.3} |",
        percentile(&times, 0.5),
        percentile(&times, 0.99),
        percentile(&lat, 0.5),
        percentile(&lat, 0.99)
    );
}

fn fail(e: impl std::fmt::Display) -> ! {
    eprintln!("{e}");
    std::process::exit(1);
}

/// `--quick`: 10 updates and 50 decisions per row. `--backend cpu|flex`: one backend only.
fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let only = args
        .iter()
        .position(|a| a == "--backend")
        .and_then(|i| args.get(i + 1).cloned());
    let (updates, decisions) = if quick { (10, 50) } else { (60, 1000) };
    for backend in ["cpu", "flex"] {
        if only.as_deref().is_some_and(|o| o != backend) {
            continue;
        }
        let threads = rayon::current_num_threads();
        match backend {
            "cpu" => println!("\ntenon's own kernels (`--device cpu`), {threads} threads:\n"),
            _ => println!("\nburn 0.22.1 flex (`--device flex`):\n"),
        }
        println!(
            "| network | params | update ms p50 | update ms p99 | decision ms p50 | decision ms p99 |"
        );
        println!("|---|---|---|---|---|---|");
        for (name, network) in [
            ("fast", NetworkConfig::fast()),
            ("paper", NetworkConfig::paper()),
        ] {
            // The peer's settings: the fast preset's Double DQN and Huber loss, the paper's
            // max target and half squared error.
            let fast = name == "fast";
            let cfg = LearnerConfig {
                network,
                nadam: NadamConfig::default(),
                double_dqn: fast,
                loss: if fast { Loss::Huber } else { Loss::HalfSquared },
                demo_loss_weight: 0.0,
                demo_margin: 0.8,
            };
            if backend == "cpu" {
                let mut l = NativeLearner::new(cfg, 1).unwrap_or_else(|e| fail(e));
                let params = l.num_params();
                row(name, params, &mut l, updates, decisions);
            } else {
                let mut l = BurnLearner::new(cfg, 1).unwrap_or_else(|e| fail(e));
                let params = l.num_params();
                row(name, params, &mut l, updates, decisions);
            }
        }
    }
}
