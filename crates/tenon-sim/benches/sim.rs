//! `cargo bench -p tenon-sim`: RL steps per second of the contact simulator, single thread, and
//! memory per instance. Prints a table. A step is one commanded move of the given length.
#![allow(unsafe_code, clippy::unwrap_used, missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use tenon_core::pose::{Pose, rotation_from_rpy};
use tenon_core::{Action, ActionKind, Axis, Rng};
use tenon_sim::{ContactSim, SimConfig, SolverStats};

/// Counts live heap bytes, to measure what one simulator instance holds.
struct Counting;
static LIVE: AtomicUsize = AtomicUsize::new(0);

// SAFETY: forwards to the system allocator and only adds bookkeeping.
unsafe impl GlobalAlloc for Counting {
    unsafe fn alloc(&self, l: Layout) -> *mut u8 {
        LIVE.fetch_add(l.size(), Ordering::Relaxed);
        // SAFETY: same layout contract as the caller's.
        unsafe { System.alloc(l) }
    }
    unsafe fn dealloc(&self, p: *mut u8, l: Layout) {
        LIVE.fetch_sub(l.size(), Ordering::Relaxed);
        // SAFETY: p was allocated by System with layout l.
        unsafe { System.dealloc(p, l) }
    }
}

#[global_allocator]
static GLOBAL: Counting = Counting;

fn sim_at(cfg: &SimConfig, tip_mm: [f64; 3], pitch_deg: f64) -> (ContactSim, Pose, Pose) {
    let params = cfg.to_params().unwrap();
    let peg_from_tcp = params.tcp_from_peg.inverse();
    let tip = Pose::new(
        Vector3::from(tip_mm) * 1e-3,
        rotation_from_rpy(0.0, pitch_deg.to_radians(), 0.0),
    );
    (
        ContactSim::new(params, tip * peg_from_tcp).unwrap(),
        tip,
        peg_from_tcp,
    )
}

/// One row of the table.
struct Row {
    name: String,
    steps_per_s: f64,
    substeps_per_step: f64,
    iterations_per_substep: f64,
    evaluations_per_substep: f64,
    unconverged: u64,
    substeps: u64,
}

fn row(name: &str, steps: u64, secs: f64, stats: &[SolverStats]) -> Row {
    let sum = |f: fn(&SolverStats) -> u64| stats.iter().map(f).sum::<u64>();
    let substeps = sum(|s| s.substeps);
    Row {
        name: name.to_owned(),
        steps_per_s: steps as f64 / secs,
        substeps_per_step: substeps as f64 / steps as f64,
        iterations_per_substep: sum(|s| s.newton_iterations) as f64 / substeps.max(1) as f64,
        evaluations_per_substep: sum(|s| s.evaluations) as f64 / substeps.max(1) as f64,
        unconverged: sum(|s| s.unconverged_substeps),
        substeps,
    }
}

/// Repeated moves of `step_mm`, alternating in sign (along y if `lateral`, else x) so the peg
/// stays in the same contact state, after a preparatory move `pre_mm` into it.
fn case(
    name: &str,
    cfg: &SimConfig,
    tip_mm: [f64; 3],
    pitch: f64,
    pre_mm: [f64; 3],
    step_mm: f64,
    lateral: bool,
) -> Row {
    let (mut sim, mut tip, peg_from_tcp) = sim_at(cfg, tip_mm, pitch);
    tip.translation_m += Vector3::from(pre_mm) * 1e-3;
    sim.move_tcp(&(tip * peg_from_tcp)).unwrap();
    let before = sim.stats();
    let n = 400;
    let start = Instant::now();
    for i in 0..n {
        let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
        let d = if lateral {
            Vector3::new(0.0, sign * step_mm, 0.0)
        } else {
            Vector3::new(sign * step_mm, 0.0, 0.0)
        };
        tip.translation_m += d * 1e-3;
        sim.move_tcp(&(tip * peg_from_tcp)).unwrap();
    }
    let secs = start.elapsed().as_secs_f64();
    let after = sim.stats();
    let delta = SolverStats {
        substeps: after.substeps - before.substeps,
        newton_iterations: after.newton_iterations - before.newton_iterations,
        evaluations: after.evaluations - before.evaluations,
        unconverged_substeps: after.unconverged_substeps - before.unconverged_substeps,
        ..after
    };
    row(name, n, secs, &[delta])
}

/// Random-action episodes on the paper's geometry: start 3 mm off the hole, 1 mm above the plate,
/// random actions of the 33; a crude force guard (lift 1 mm when |F| > 20 N) stands in for the TCS.
fn random_episodes(cfg: &SimConfig) -> Row {
    let mut rng = Rng::seed_from_u64(1);
    let mut steps = 0u64;
    let mut stats = Vec::new();
    let start = Instant::now();
    for _ in 0..10 {
        let a = rng.uniform_range(0.0, std::f64::consts::TAU);
        let (mut sim, mut tip, peg_from_tcp) =
            sim_at(cfg, [3.0 * a.cos(), 3.0 * a.sin(), 1.0], 0.0);
        for _ in 0..300 {
            let action = Action::new(rng.below(33) as usize).unwrap();
            match action.kind() {
                ActionKind::Translate { axis, distance_m } => {
                    tip.translation_m[axis.index()] += distance_m;
                }
                ActionKind::Rotate { axis, angle_rad } => {
                    let ax = match axis {
                        Axis::X => Vector3::x(),
                        Axis::Y => Vector3::y(),
                        Axis::Z => Vector3::z(),
                    };
                    tip.rotation =
                        tenon_core::pose::rotation_about(&(tip.rotation * ax), angle_rad)
                            * tip.rotation;
                }
            }
            sim.move_tcp(&(tip * peg_from_tcp)).unwrap();
            if sim.wrench_on_peg_in_hole().force_n.norm() > 20.0 {
                tip.translation_m.z += 1e-3;
                sim.move_tcp(&(tip * peg_from_tcp)).unwrap();
            }
            steps += 1;
        }
        stats.push(sim.stats());
    }
    row(
        "random-action episodes (paper geometry, 10 x 300 steps)",
        steps,
        start.elapsed().as_secs_f64(),
        &stats,
    )
}

fn main() {
    let mut cfg = SimConfig::default();
    // Knobs for exploring the solver's cost, e.g. TENON_BENCH_CULL_MM=0.1.
    if let Ok(v) = std::env::var("TENON_BENCH_CULL_MM") {
        cfg.solver.cull_margin_mm = v.parse().unwrap();
    }
    if let Ok(v) = std::env::var("TENON_BENCH_ONSET_UM") {
        cfg.contact.onset_um = v.parse().unwrap();
    }
    let before = LIVE.load(Ordering::Relaxed);
    let (sim, _, _) = sim_at(&cfg, [0.0, 0.0, 5.0], 0.0);
    let bytes = LIVE.load(Ordering::Relaxed) - before + std::mem::size_of::<ContactSim>();
    println!("points per instance: {}", sim.num_points());
    drop(sim);
    let mut plain = cfg.clone();
    plain.geometry.chamfer_width_mm = 0.0;
    if std::env::var("TENON_BENCH_RANDOM_ONLY").is_ok() {
        let r = random_episodes(&cfg);
        println!("random-action episodes: {:.0} steps/s", r.steps_per_s);
        return;
    }
    let mut rows = vec![
        case(
            "free space, 0.1 mm moves",
            &cfg,
            [5.0, 0.0, 10.0],
            0.0,
            [0.0; 3],
            0.1,
            false,
        ),
        case(
            "free space, 1 mm moves",
            &cfg,
            [5.0, 0.0, 10.0],
            0.0,
            [0.0; 3],
            1.0,
            false,
        ),
        case(
            "one-point (face on plate, 5 N), 0.1 mm moves",
            &cfg,
            [25.0, 0.0, 0.1],
            0.0,
            [0.0, 0.0, -0.35],
            0.1,
            false,
        ),
        case(
            "one-point (face on plate, 5 N), 1 mm moves",
            &cfg,
            [25.0, 0.0, 0.1],
            0.0,
            [0.0, 0.0, -0.35],
            1.0,
            false,
        ),
        case(
            "two-point (tilted 1 deg in bore), 0.1 mm moves",
            &plain,
            [0.048, 0.0, -2.0],
            -1.0,
            [0.3, 0.0, -8.0],
            0.1,
            true,
        ),
        case(
            "two-point (tilted 1 deg in bore), 1 mm moves",
            &plain,
            [0.048, 0.0, -2.0],
            -1.0,
            [0.3, 0.0, -8.0],
            1.0,
            true,
        ),
    ];
    rows.push(random_episodes(&cfg));
    println!(
        "| case | RL steps/s | sub-steps/step | Newton iterations/sub-step | evaluations/sub-step | unconverged sub-steps |"
    );
    println!("|---|---:|---:|---:|---:|---:|");
    for r in rows {
        println!(
            "| {} | {:.0} | {:.1} | {:.2} | {:.2} | {} of {} |",
            r.name,
            r.steps_per_s,
            r.substeps_per_step,
            r.iterations_per_substep,
            r.evaluations_per_substep,
            r.unconverged,
            r.substeps
        );
    }
    println!(
        "\nmemory per simulator instance: {:.1} KiB",
        bytes as f64 / 1024.0
    );
}
