//! Rectangular peg in a rectangular hole: free when aligned, blocked when the yaw error exceeds
//! what the clearance allows, symmetric under a mirrored yaw.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use common::*;
use tenon_core::geometry::ShapeKind;
use tenon_sim::SimConfig;

fn rect() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.geometry.shape = ShapeKind::Rectangular;
    cfg
}

/// Largest yaw at which a 10 x 6 mm half-size peg fits a 10.05 x 6.05 mm hole.
fn yaw_limit_rad() -> f64 {
    let (a, b, big_a, big_b) = (10.0, 6.0, 10.05, 6.05);
    let (mut lo, mut hi) = (0.0f64, 0.1f64);
    for _ in 0..100 {
        let m = 0.5 * (lo + hi);
        let fits = a * m.cos() + b * m.sin() <= big_a && a * m.sin() + b * m.cos() <= big_b;
        if fits { lo = m } else { hi = m }
    }
    lo
}

#[test]
fn aligned_rectangular_peg_inserts_force_free() {
    let mut rig = Rig::new(&rect(), [0.0, 0.0, 1.0], [0.0; 3]);
    rig.descend(1.0, 15, |r| {
        assert_eq!(r.sim.wrench_on_peg_in_hole().force_n.norm(), 0.0)
    });
    assert!((rig.tip_m().z + 14e-3).abs() < 1e-12);
    assert_eq!(rig.sim.stats().unconverged_substeps, 0);
}

#[test]
fn yaw_beyond_the_clearance_blocks_and_below_it_enters() {
    let limit = yaw_limit_rad().to_degrees();
    let mut blocked = Rig::new(&rect(), [0.0, 0.0, 0.5], [0.0, 0.0, 1.5 * limit]);
    blocked.descend(0.25, 8, |_| {});
    assert!(
        blocked.tip_m().z > -5e-6,
        "entered at {} m",
        blocked.tip_m().z
    );
    assert!(blocked.sim.wrench_on_peg_in_hole().force_n.z > 20.0);
    let mut enters = Rig::new(&rect(), [0.0, 0.0, 0.5], [0.0, 0.0, 0.7 * limit]);
    enters.descend(0.5, 12, |_| {});
    assert!(enters.tip_m().z < -5e-3, "stuck at {} m", enters.tip_m().z);
    assert!(enters.sim.wrench_on_peg_in_hole().force_n.norm() < 1e-9);
    assert_eq!(blocked.sim.stats().unconverged_substeps, 0);
    assert_eq!(enters.sim.stats().unconverged_substeps, 0);
}

#[test]
fn mirrored_yaw_gives_a_mirrored_wrench() {
    let limit = yaw_limit_rad().to_degrees();
    let run = |yaw: f64| {
        let mut rig = Rig::new(&rect(), [0.3, 0.0, 0.5], [0.0, 0.0, yaw]);
        rig.descend(0.25, 6, |_| {});
        rig.contact_at_tip().to_array()
    };
    let p = run(1.5 * limit);
    let m = run(-1.5 * limit);
    // Mirror y -> -y: Fy, Mx, Mz flip.
    let mirrored = [p[0], -p[1], p[2], -p[3], p[4], -p[5]];
    for i in 0..6 {
        assert!(
            (m[i] - mirrored[i]).abs() < 1e-6 * p[2].abs().max(1.0),
            "{i}: {m:?} vs {mirrored:?}"
        );
    }
}
