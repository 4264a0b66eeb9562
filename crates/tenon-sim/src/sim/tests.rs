//! The analytic Jacobian of the contact law against finite differences; the solve's distance
//! cache against solves without it.
use super::law::PointState;
use super::*;
use crate::config::SimConfig;
use nalgebra::Vector3;

/// The analytic Jacobian against central differences, in a state with peg-rim and
/// hole-edge points in contact, sticking and slipping.
#[test]
fn jacobian_matches_finite_differences() {
    let mut cfg = SimConfig::default();
    cfg.geometry.chamfer_width_mm = 0.0;
    let params = cfg.to_params().unwrap();
    let peg_from_tcp = params.tcp_from_peg.inverse();
    let tip = Pose::new(
        Vector3::new(0.0495e-3, 0.0, -0.3e-3),
        tenon_core::pose::rotation_from_rpy(0.0, -2f64.to_radians(), 0.0),
    );
    let mut sim = ContactSim::new(params, tip * peg_from_tcp).unwrap();
    for _ in 0..70 {
        let mut t = sim.base_from_tcp();
        t.translation_m += Vector3::new(0.01e-3, 0.0, -0.05e-3);
        sim.move_tcp(&t).unwrap();
    }
    assert!(
        sim.contact_state()
            .feature(Feature::HoleMouthEdge)
            .points_in_contact
            > 0
    );
    assert!(
        sim.contact_state()
            .feature(Feature::PegTipRim)
            .points_in_contact
            > 0
    );
    // Perturb the TCP slightly so the state is off equilibrium, then compare.
    let mut t = sim.base_from_tcp();
    t.translation_m += Vector3::new(0.3e-6, 0.2e-6, -0.5e-6);
    let prev = sim.placement(&sim.hole_from_nominal(&sim.base_from_tcp), &sim.delta);
    let nominal = sim.hole_from_nominal(&t);
    sim.ws.candidates = (0..sim.points.len())
        .filter(|&i| sim.dist[i] < 3e-4)
        .collect();
    sim.ws.trial_anchors = sim
        .ws
        .candidates
        .iter()
        .map(|&i| sim.anchors[i].unwrap_or_else(|| sim.anchor_at(&prev, i)))
        .collect();
    let mut states = vec![PointState::default(); sim.ws.candidates.len()];
    let d0 = sim.delta;
    let e0 = sim.evaluate(&nominal, &d0, &mut states);
    let h = [1e-10, 1e-10, 1e-10, 1e-9, 1e-9, 1e-9];
    for c in 0..6 {
        let mut dp = d0;
        dp[c] += h[c];
        let mut dm = d0;
        dm[c] -= h[c];
        let fd = (sim.evaluate(&nominal, &dp, &mut states).residual
            - sim.evaluate(&nominal, &dm, &mut states).residual)
            / (2.0 * h[c]);
        let an = e0.jacobian.column(c);
        let err = (fd - an).norm() / an.norm().max(1.0);
        assert!(err < 1e-3, "column {c}: fd {fd:?} analytic {an:?}");
    }
}

/// Random moves in and out of contact (pressing on the plate, sliding into the chamfer and the
/// bore, tilting) give the same bits with the solve's distance cache as without it: every
/// committed deflection, wrench, distance and solver counter.
#[test]
fn the_distance_cache_changes_no_bits() {
    let run = |use_cache: bool| {
        let params = SimConfig::default().to_params().unwrap();
        let peg_from_tcp = params.tcp_from_peg.inverse();
        let tip = Pose::new(
            Vector3::new(1.2e-3, -0.4e-3, 0.2e-3),
            tenon_core::pose::rotation_from_rpy(0.0, 0.5f64.to_radians(), 0.0),
        );
        let mut sim = ContactSim::new(params, tip * peg_from_tcp).unwrap();
        sim.ws.use_cache = use_cache;
        let mut rng = tenon_core::Rng::seed_from_u64(11);
        let mut trace = Vec::new();
        let mut deepest: f64 = 0.0;
        for _ in 0..400 {
            let mut t = sim.base_from_tcp();
            let step = Vector3::new(
                rng.uniform_range(-0.15e-3, 0.15e-3),
                rng.uniform_range(-0.15e-3, 0.15e-3),
                rng.uniform_range(-0.25e-3, 0.1e-3),
            );
            t.translation_m += step;
            t.rotation *= tenon_core::pose::rotation_from_rpy(
                rng.uniform_range(-0.02, 0.02f64).to_radians(),
                rng.uniform_range(-0.02, 0.02f64).to_radians(),
                0.0,
            );
            if sim.move_tcp(&t).is_err() || sim.wrench_on_peg_in_hole().force_n.norm() > 30.0 {
                // Too hard a press: back off, as the TCS would.
                let mut up = sim.base_from_tcp();
                up.translation_m.z += 0.5e-3;
                sim.move_tcp(&up).unwrap();
            }
            trace.extend(sim.delta.iter().map(|v| v.to_bits()));
            trace.extend(sim.dist.iter().map(|v| v.to_bits()));
            let w = sim.wrench_on_peg_in_hole();
            trace.extend(
                w.force_n
                    .iter()
                    .chain(w.torque_nm.iter())
                    .map(|v| v.to_bits()),
            );
            deepest = deepest.max(sim.contact_state().max_penetration_m());
        }
        let st = sim.stats();
        (
            trace,
            st.evaluations,
            st.newton_iterations,
            st.substeps,
            deepest,
        )
    };
    let (with, without) = (run(true), run(false));
    assert!(
        with.4 > 1e-6 && with.1 > 1000,
        "the moves pressed: {:?}",
        (with.1, with.4)
    );
    assert_eq!(with, without);
}
