//! Rectangular peg in a rectangular hole: free when aligned, blocked when the yaw error exceeds
//! what the clearance allows, symmetric under a mirrored yaw; the lead-in chamfer against theory.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use common::*;
use tenon_core::geometry::ShapeKind;
use tenon_sim::SimConfig;

/// The sharp-edged pocket (the default has a 1 mm lead-in chamfer).
fn rect() -> SimConfig {
    let mut cfg = SimConfig::default();
    cfg.geometry.shape = ShapeKind::Rectangular;
    cfg.geometry.rect_chamfer_width_mm = 0.0;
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

fn chamfered(width_mm: f64, angle_deg: f64) -> SimConfig {
    let mut cfg = rect();
    cfg.geometry.rect_chamfer_width_mm = width_mm;
    cfg.geometry.chamfer_angle_deg = angle_deg;
    cfg
}

/// The rectangular pocket's lead-in chamfer against the same closed form as the round one: a
/// peg edge sliding down a face at `alpha` from the hole axis, with Coulomb friction `mu`, is
/// held by `fx / fz = (1 - mu tan(alpha)) / (tan(alpha) + mu)`.
#[test]
fn rectangular_chamfer_sliding_force_ratio() {
    for (angle, mu) in [(45.0, 0.3), (45.0, 0.1), (30.0, 0.3)] {
        let mut cfg = chamfered(1.0, angle);
        cfg.contact.friction = mu;
        let mut rig = Rig::new(&cfg, [0.7, 0.0, 0.2], [0.0; 3]);
        let ratios = rim_sliding_ratios(&mut rig, 0.02, 80);
        assert_eq!(rig.sim.stats().unconverged_substeps, 0);
        assert!(ratios.len() >= 5, "too few sliding samples: {ratios:?}");
        let sim = *ratios.last().unwrap();
        let theory = chamfer_sliding_theory(angle, mu);
        assert!(
            rel(sim, theory) < 0.01,
            "angle {angle} mu {mu}: {sim} vs {theory}"
        );
    }
}

/// A peg 0.4 mm off the centre lands on the sharp pocket's edge and stays there; the
/// chamfered pocket's lead-in slides it over the pocket, and it goes in.
#[test]
fn the_lead_in_chamfer_guides_an_offset_peg_that_a_sharp_edge_blocks() {
    let mut sharp = Rig::new(&rect(), [0.4, 0.0, 0.5], [0.0; 3]);
    sharp.descend(0.1, 15, |_| {});
    assert!(sharp.tip_m().z > -1e-4, "entered at {} m", sharp.tip_m().z);
    let mut lead_in = Rig::new(&chamfered(1.0, 45.0), [0.4, 0.0, 0.5], [0.0; 3]);
    lead_in.descend(0.1, 40, |_| {});
    assert!(
        lead_in.tip_m().z < -2e-3,
        "stuck at {} m",
        lead_in.tip_m().z
    );
    assert_eq!(sharp.sim.stats().unconverged_substeps, 0);
    assert_eq!(lead_in.sim.stats().unconverged_substeps, 0);
}

/// A yawed peg landing on the lead-in near a corner of the pocket, then turned while it
/// presses there: the contact at the chamfer's corners, where two slanted faces meet, solves
/// like any other (no sub-step above the tolerance, and quickly).
#[test]
fn a_yawed_peg_on_the_lead_in_corner_solves_cleanly() {
    for (x, y, yaw) in [(0.3, 0.2, 1.5), (0.6, 0.5, -2.0), (-0.4, 0.45, 1.0)] {
        let mut rig = Rig::new(&chamfered(1.0, 45.0), [x, y, 0.3], [0.0, 0.0, yaw]);
        let t = std::time::Instant::now();
        rig.descend(0.1, 20, |_| {});
        for _ in 0..20 {
            let mut tip = rig.tip;
            tip.rotation *= tenon_core::UnitQuaternion::from_axis_angle(
                &tenon_core::Vector3::z_axis(),
                -yaw.signum() * 0.1f64.to_radians(),
            );
            rig.move_tip_to(tip);
            rig.move_by([0.0, 0.0, -0.05]);
        }
        let s = rig.sim.stats();
        assert_eq!(s.unconverged_substeps, 0, "{x} {y} {yaw}: {s:?}");
        assert!(
            s.newton_iterations < 40 * s.substeps.max(1),
            "{x} {y} {yaw}: {s:?} in {:?}",
            t.elapsed()
        );
    }
}
