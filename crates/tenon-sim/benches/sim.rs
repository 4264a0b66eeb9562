//! `cargo bench -p tenon-sim`: RL steps per second of the contact simulator, single thread, and
//! memory per instance. Prints a table. A step is one commanded move of the given length.
#![allow(unsafe_code, clippy::unwrap_used, missing_docs)]

use std::alloc::{GlobalAlloc, Layout, System};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::time::Instant;

use nalgebra::Vector3;
use tenon_core::pose::{Pose, rotation_from_rpy};
use tenon_core::{Action, ActionKind, Axis, Rng};
use tenon_sim::{ContactSim, SimConfig};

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

/// Steps/s for repeated moves `d_mm` (alternating sign in x/y so the peg stays put on average).
fn case(
    name: &str,
    cfg: &SimConfig,
    tip_mm: [f64; 3],
    pitch: f64,
    pre_mm: [f64; 3],
    step_mm: f64,
    lateral: bool,
) -> (String, f64, f64) {
    let (mut sim, mut tip, peg_from_tcp) = sim_at(cfg, tip_mm, pitch);
    tip.translation_m += Vector3::from(pre_mm) * 1e-3;
    sim.move_tcp(&(tip * peg_from_tcp)).unwrap();
    let n = 400;
    let start = Instant::now();
    let mut substeps = 0u64;
    for i in 0..n {
        let sign = if i % 2 == 0 { 1.0 } else { -1.0 };
        let d = if lateral {
            Vector3::new(0.0, sign * step_mm, 0.0)
        } else {
            Vector3::new(sign * step_mm, 0.0, 0.0)
        };
        tip.translation_m += d * 1e-3;
        substeps += u64::from(sim.move_tcp(&(tip * peg_from_tcp)).unwrap().substeps);
    }
    let secs = start.elapsed().as_secs_f64();
    let st = sim.stats();
    eprintln!(
        "{name}: {:.2} iterations and {:.2} evaluations per sub-step, {} candidates",
        st.newton_iterations as f64 / st.substeps as f64,
        st.evaluations as f64 / st.substeps as f64,
        sim.contact_state().points_in_contact()
    );
    (name.to_owned(), n as f64 / secs, substeps as f64 / n as f64)
}

/// Random-action episodes on the paper's geometry: start 3 mm off the hole, 1 mm above the plate,
/// random actions of the 33; a crude force guard (lift 1 mm when |F| > 20 N) stands in for the TCS.
fn random_episodes(cfg: &SimConfig) -> (f64, f64) {
    let mut rng = Rng::seed_from_u64(1);
    let mut steps = 0u64;
    let mut substeps = 0u64;
    let (mut its, mut evals, mut subs, mut pts) = (0u64, 0u64, 0u64, 0u64);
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
            substeps += u64::from(sim.move_tcp(&(tip * peg_from_tcp)).unwrap().substeps);
            if sim.wrench_on_peg_in_hole().force_n.norm() > 20.0 {
                tip.translation_m.z += 1e-3;
                substeps += u64::from(sim.move_tcp(&(tip * peg_from_tcp)).unwrap().substeps);
            }
            steps += 1;
            pts += u64::from(sim.contact_state().points_in_contact());
        }
        let st = sim.stats();
        its += st.newton_iterations;
        evals += st.evaluations;
        subs += st.substeps;
    }
    eprintln!(
        "random: {:.2} iterations, {:.2} evaluations per sub-step; {:.1} points in contact per step",
        its as f64 / subs as f64,
        evals as f64 / subs as f64,
        pts as f64 / steps as f64
    );
    (
        steps as f64 / start.elapsed().as_secs_f64(),
        substeps as f64 / steps as f64,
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
    let rows = vec![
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
    println!("| case | RL steps/s | sub-steps/step |");
    println!("|---|---:|---:|");
    for (name, rate, sub) in rows {
        println!("| {name} | {rate:.0} | {sub:.1} |");
    }
    let (rate, sub) = random_episodes(&cfg);
    println!("| random-action episodes (paper geometry, 10 x 300 steps) | {rate:.0} | {sub:.1} |");
    println!(
        "\nmemory per simulator instance: {:.1} KiB",
        bytes as f64 / 1024.0
    );
}
