//! The simulator against Whitney's quasi-static theory of compliantly supported rigid parts
//! (Whitney 1982; the closed forms and tolerances of `docs/research/simulator.md`, section 1 and its
//! list of checks). Conventions of the tilt plane: see `common::Support`.
#![allow(clippy::unwrap_used, clippy::expect_used, missing_docs)]

mod common;

use common::*;
use nalgebra::{Matrix6, Vector6};
use tenon_sim::{Feature, SimConfig};

const R_PEG: f64 = 10e-3;
const R_HOLE: f64 = 10.05e-3;
const C_R: f64 = R_HOLE - R_PEG;
const L_G: f64 = 40e-3;
const MU: f64 = 0.3;
const K_X: f64 = 2e4;
const K_THETA: f64 = 50.0;
const CHAMFER_DEPTH: f64 = 1e-3;

/// Exact depth of two-point contact for tilt `theta` (tip centre below the bore edge).
fn l2(theta: f64) -> f64 {
    (2.0 * R_HOLE * theta.cos() - R_PEG * theta.cos().powi(2) - R_PEG) / theta.sin()
}

/// The tilt at which two-point contact happens at depth `l` (inverse of `l2`).
fn theta_at_depth(l: f64) -> f64 {
    let (mut lo, mut hi) = (1e-6, 0.2);
    for _ in 0..200 {
        let mid = 0.5 * (lo + hi);
        if l2(mid) > l { lo = mid } else { hi = mid }
    }
    0.5 * (lo + hi)
}

/// Depth of the actual tip centre below the bore edge (below the chamfer).
fn depth(rig: &Rig) -> f64 {
    -rig.tip_m().z - CHAMFER_DEPTH
}

fn stiff_tilt(cfg: &mut SimConfig, k_theta: f64) {
    cfg.compliance.tilt_nm_per_rad = k_theta;
}

/// Sharp-edged hole (no chamfer): a tilted rim on a 45 deg chamfer is conformal to it along a
/// long arc for some offsets and can seat there, so the two-point checks start the tilted peg
/// inside a plain bore, tip `depth_mm` below the mouth, and then push it onto the +x wall by
/// moving the support `push_mm` toward +x.
fn on_wall_in_plain_bore(k_theta: f64, theta_deg: f64, depth_mm: f64, push_mm: f64) -> Rig {
    let mut cfg = SimConfig::default();
    cfg.geometry.chamfer_width_mm = 0.0;
    stiff_tilt(&mut cfg, k_theta);
    let mut rig = Rig::tilted(&cfg, [(C_R - 2e-6) / MM, 0.0, -depth_mm], theta_deg);
    rig.move_by([push_mm, 0.0, 0.0]);
    rig
}

/// Depth of the actual tip centre below the mouth of a plain bore.
fn plain_depth(rig: &Rig) -> f64 {
    -rig.tip_m().z
}

/// True when the bore's edge bears on the peg's -x side: the second contact of two-point.
fn second_contact(rig: &Rig, feature: Feature) -> bool {
    let f = rig.sim.contact_state().feature(feature);
    f.points_in_contact > 0 && f.centroid_in_hole_m.x < 0.0
}

/// Every sub-step met the solver's residual tolerance (1 mN, 1e-6 N m).
fn assert_converged(rig: &Rig) {
    let st = rig.sim.stats();
    assert_eq!(st.unconverged_substeps, 0, "unconverged sub-steps: {st:?}");
}

// 1. Free motion and centred insertion.
#[test]
fn free_motion_follows_the_tcp_with_zero_wrench() {
    let cfg = SimConfig::default();
    let mut rig = Rig::new(&cfg, [3.0, -2.0, 5.0], [0.0; 3]);
    let moves: [([f64; 3], [f64; 3]); 2] = [
        ([1.0, 2.0, 3.0], [0.5, -0.3, 10.0]),
        ([-4.0, 0.5, 1.0], [0.0, 0.0, -30.0]),
    ];
    for (d, rpy) in moves {
        let mut tip = rig.tip;
        tip.translation_m += nalgebra::Vector3::from(d) * MM;
        tip.rotation = tenon_core::pose::rotation_from_rpy(
            rpy[0].to_radians(),
            rpy[1].to_radians(),
            rpy[2].to_radians(),
        );
        rig.move_tip_to(tip);
        let peg = rig.hole_from_peg();
        assert!((peg.translation_m - tip.translation_m).norm() < 1e-15);
        assert!(peg.rotation.angle_to(&tip.rotation) < 1e-12);
        assert_eq!(rig.sim.wrench_on_peg_in_hole().to_array(), [0.0; 6]);
    }
}

#[test]
fn centred_insertion_is_force_free_to_full_depth() {
    let cfg = SimConfig::default();
    let mut rig = Rig::new(&cfg, [0.0, 0.0, 1.0], [0.0; 3]);
    rig.descend(1.0, 19, |r| {
        assert_eq!(r.sim.wrench_on_peg_in_hole().force_n.norm(), 0.0);
        assert_eq!(r.sim.contact_state().points_in_contact(), 0);
    });
    assert!(
        (rig.tip_m().z + 18e-3).abs() < 1e-12,
        "tip at {}",
        rig.tip_m().z
    );
}

// 2. Blocked landing.
#[test]
fn blocked_landing_follows_the_axial_stiffness() {
    let cfg = SimConfig::default();
    // The whole face lands on the plate, 25 mm from the hole.
    let mut rig = Rig::new(&cfg, [25.0, 0.0, 0.5], [0.0; 3]);
    rig.move_by([0.0, 0.0, -0.5]);
    let k_z = 2e4;
    for travel_mm in [1.0, 2.5, 5.0] {
        let mut tip = rig.tip;
        tip.translation_m.z = -travel_mm * MM;
        rig.move_tip_to(tip);
        let fz = rig.sim.wrench_on_peg_in_hole().force_n.z;
        assert!(
            rel(fz, k_z * travel_mm * MM) < 0.01,
            "travel {travel_mm} mm: Fz {fz}"
        );
    }
    let pen = rig.sim.contact_state().max_penetration_m();
    assert!(pen <= 2e-6, "penetration {pen} at 100 N");
    assert!(rig.tip_m().z > -2e-6);
    assert_converged(&rig);
}

#[test]
fn sharp_edged_hole_blocks_an_offset_peg() {
    let mut cfg = SimConfig::default();
    cfg.geometry.chamfer_width_mm = 0.0;
    // 0.5 mm off: the face overlaps the hole's edge and cannot enter.
    let mut rig = Rig::new(&cfg, [0.5, 0.0, 0.5], [0.0; 3]);
    rig.move_by([0.0, 0.0, -0.5]);
    rig.move_by([0.0, 0.0, -5.0]);
    let fz = rig.sim.wrench_on_peg_in_hole().force_n.z;
    // The eccentric contact tilts the peg a little; the axial spring still carries the load.
    assert!(rel(fz, 2e4 * 5e-3) < 0.02, "Fz {fz}");
    assert!(
        rig.tip_m().z > -0.1e-3,
        "the tip entered: z = {}",
        rig.tip_m().z
    );
    assert!(rig.sim.contact_state().max_penetration_m() <= 2e-6);
    assert_converged(&rig);
}

// 3. Chamfer sliding.
fn chamfer_ratio(angle_deg: f64, mu: f64) -> (f64, f64) {
    let mut cfg = SimConfig::default();
    cfg.geometry.chamfer_angle_deg = angle_deg;
    cfg.contact.friction = mu;
    let mut rig = Rig::new(&cfg, [0.7, 0.0, 0.2], [0.0; 3]);
    let ratios = rim_sliding_ratios(&mut rig, 0.02, 80);
    assert_converged(&rig);
    assert!(ratios.len() >= 5, "too few sliding samples: {ratios:?}");
    let last = *ratios.last().unwrap();
    (last, chamfer_sliding_theory(angle_deg, mu))
}

#[test]
fn chamfer_sliding_force_ratio() {
    for (angle, mu) in [(45.0, 0.3), (45.0, 0.1), (30.0, 0.3)] {
        let (sim, theory) = chamfer_ratio(angle, mu);
        assert!(
            rel(sim, theory) < 0.01,
            "angle {angle} mu {mu}: {sim} vs {theory}"
        );
    }
}

// 4. One-point sliding.
#[test]
fn one_point_tip_on_wall_matches_the_closed_form() {
    let cfg = SimConfig::default();
    let (theta0, x0) = (0.5f64.to_radians(), 0.2e-3);
    let mut rig = Rig::tilted(
        &cfg,
        [(x0 + L_G * theta0.sin()) / MM, 0.0, 0.5],
        theta0.to_degrees(),
    );
    let n_theory =
        K_X * (x0 + L_G * theta0 - C_R) / (1.0 + K_X * L_G * (L_G - MU * R_PEG) / K_THETA);
    let theta_theory = theta0 - (L_G - MU * R_PEG) * n_theory / K_THETA;
    let mut samples = 0;
    rig.descend(0.5, 14, |r| {
        let l = depth(r);
        if !(1.0e-3..=5.0e-3).contains(&l) {
            return;
        }
        assert_eq!(
            r.sim
                .contact_state()
                .feature(Feature::HoleBoreEdge)
                .points_in_contact,
            0
        );
        let s = r.support();
        assert!(
            rel(s.fx, n_theory) < 0.01,
            "N {} vs {n_theory} at {l}",
            s.fx
        );
        assert!(
            rel(s.fz, MU * n_theory) < 0.01,
            "Fz {} vs {}",
            s.fz,
            MU * n_theory
        );
        assert!(
            rel(r.tilt_rad(), theta_theory) < 0.01,
            "tilt {} vs {theta_theory}",
            r.tilt_rad()
        );
        assert!(rel(s.fx / s.fz, 1.0 / MU) < 0.02, "X = {}", s.fx / s.fz);
        assert!(
            rel(s.m / (R_PEG * s.fz), -1.0) < 0.02,
            "Y = {}",
            s.m / (R_PEG * s.fz)
        );
        samples += 1;
    });
    assert!(samples >= 5);
    assert_converged(&rig);
}

#[test]
fn one_point_bore_edge_on_peg_side() {
    let cfg = SimConfig::default();
    let theta0 = 1.0f64;
    // Tip 0.3 mm toward -x: the -x rim slides down the chamfer and the bore edge then bears on
    // the peg's side.
    let mut rig = Rig::tilted(&cfg, [-0.3, 0.0, 0.3], theta0);
    let mut samples = 0;
    rig.descend(0.1, 30, |r| {
        let cs = r.sim.contact_state();
        let edge = cs.feature(Feature::HoleBoreEdge);
        if edge.points_in_contact == 0 || edge.points_in_contact != cs.points_in_contact() {
            return;
        }
        let s = r.support();
        let theta = r.tilt_rad();
        let x_theory = -(1.0 - MU * theta.tan()) / (MU + theta.tan());
        assert!(
            rel(s.fx / s.fz, x_theory) < 0.02,
            "X {} vs {x_theory}",
            s.fx / s.fz
        );
        // Exact statics of an edge on a side tilted by theta (small angles give 2 lambda + 1).
        let l = depth(r);
        let (c, sn) = (theta.cos(), theta.sin());
        let along = (l + R_PEG * sn) / c;
        let y_theory =
            l * (c - MU * sn) / (R_PEG * (sn + MU * c)) + (R_PEG * c + along * sn) / R_PEG;
        assert!(
            rel(s.m / (R_PEG * s.fz), y_theory) < 0.02,
            "Y {} vs {y_theory}",
            s.m / (R_PEG * s.fz)
        );
        samples += 1;
    });
    assert!(samples >= 3, "bore-edge-only contact seen {samples} times");
    assert_converged(&rig);
}

// 5. Two-point onset depth.
#[test]
fn two_point_onset_depth_matches_geometry() {
    for theta_deg in [0.5, 1.0, 2.0, 3.0] {
        let mut rig = on_wall_in_plain_bore(5000.0, theta_deg, 0.3, 0.3);
        let mut onset = None;
        for _ in 0..600 {
            rig.move_by([0.0, 0.0, -0.025]);
            if second_contact(&rig, Feature::HoleMouthEdge) {
                onset = Some((plain_depth(&rig), rig.tilt_rad()));
                break;
            }
        }
        let (l, theta) = onset.expect("no two-point contact");
        let expected = l2(theta);
        assert!(
            (l - expected).abs() < 0.1e-3,
            "theta {theta_deg}: onset at {l} vs {expected}"
        );
        assert_converged(&rig);
    }
}

// 6 and 7. Two-point sliding and the compliance closed form.
#[test]
fn two_point_sliding_obeys_statics_and_the_compliance_closed_form() {
    let theta0 = 1.0f64.to_radians();
    // The support sits 1 mm toward +x of where the tip touches the wall.
    let mut rig = on_wall_in_plain_bore(K_THETA, 1.0, 0.3, 1.0);
    let x0 = C_R - 2e-6 + 1.0e-3 - L_G * theta0.sin();
    let mut samples = 0;
    rig.descend(0.25, 64, |r| {
        let l = plain_depth(r);
        let cs = r.sim.contact_state();
        // Steady two-point sliding, past the onset transient.
        if !second_contact(r, Feature::HoleMouthEdge)
            || cs.feature(Feature::PegTipRim).points_in_contact == 0
            || l < 8e-3
        {
            return;
        }
        let s = r.support();
        // Statics of two-point sliding (docs/research/simulator.md, section 1).
        let n2 = (s.m + MU * R_PEG * s.fx) / l;
        let n1 = s.fx + n2;
        assert!(n1 > 0.0 && n2 > 0.0);
        assert!(
            rel(s.fz, MU * (n1 + n2)) < 0.03,
            "Fz {} vs mu(N1+N2) {} at {l}",
            s.fz,
            MU * (n1 + n2)
        );
        // The tilt is the geometric one at this depth.
        let theta = theta_at_depth(l);
        assert!(
            rel(r.tilt_rad(), theta) < 0.03,
            "tilt {} vs {theta}",
            r.tilt_rad()
        );
        // Compliance closed form.
        let fx = K_X * (x0 - C_R + L_G * theta);
        let fz = (MU * fx
            + 2.0 * MU / l * (K_THETA * (theta0 - theta) - L_G * fx + MU * R_PEG * fx))
            / (1.0 - 2.0 * MU * L_G * theta / l);
        let m = K_THETA * (theta0 - theta) - L_G * fx + L_G * theta * fz;
        assert!(rel(s.fx, fx) < 0.03, "Fx {} vs {fx} at {l}", s.fx);
        // M is a difference of two larger terms (spring couple and L_g F_x); judge it on their
        // scale.
        let m_scale = (K_THETA * (theta0 - theta)).abs().max(L_G * fx.abs());
        assert!((s.m - m).abs() < 0.03 * m_scale, "M {} vs {m} at {l}", s.m);
        assert!(rel(s.fz, fz) < 0.03, "Fz {} vs {fz} at {l}", s.fz);
        samples += 1;
    });
    assert!(samples >= 10, "two-point samples {samples}");
    // Inside the jamming parallelogram it keeps sliding: the tip follows the command.
    assert!(rig.tip_m().z < -15e-3);
    assert_converged(&rig);
}

// 8. Jamming.
#[test]
fn stiff_tilt_jams_just_past_two_point_onset() {
    let mut rig = on_wall_in_plain_bore(5000.0, 1.0, 0.3, 0.3);
    let mut onset = None;
    let mut jam_start = None;
    for _ in 0..600 {
        rig.move_by([0.0, 0.0, -0.05]);
        if onset.is_none() && second_contact(&rig, Feature::HoleMouthEdge) {
            onset = Some(plain_depth(&rig));
        } else if onset.is_some() && jam_start.is_none() && rig.support().fz > 30.0 {
            // Past the onset transient: the jam is established.
            jam_start = Some((rig.tip.translation_m.z, rig.support().fz));
        }
        if rig.support().fz > 90.0 {
            break;
        }
    }
    let onset = onset.expect("no two-point contact");
    let (z0, f0) = jam_start.expect("no step after onset");
    let stopped = plain_depth(&rig);
    assert!(
        stopped - onset < 0.5e-3,
        "peg went {} mm past onset",
        (stopped - onset) * 1e3
    );
    let commanded = z0 - rig.tip.translation_m.z;
    let k_measured = (rig.support().fz - f0) / commanded;
    assert!(
        rel(k_measured, 2e4) < 0.05,
        "force grows at {k_measured} N/m"
    );
    // Jammed on the friction limit: the wrench ratio sits on the two-point line.
    let s = rig.support();
    let lambda = stopped / (2.0 * MU * R_PEG);
    let y_line = lambda - MU * (1.0 + lambda) * s.fx / s.fz;
    assert!(
        rel(s.m / (R_PEG * s.fz), y_line) < 0.05,
        "Y {} vs line {y_line}",
        s.m / (R_PEG * s.fz)
    );
    assert_converged(&rig);
}

// 9. Wedging.
/// Pushes a peg with its tilt held into two-point contact until it carries `load_n`, then
/// releases the support's stiffness to nothing and returns the contact force before and after.
fn release_after_two_point(theta_deg: f64, load_n: f64) -> (f64, f64) {
    let mut rig = on_wall_in_plain_bore(5000.0, theta_deg, 0.3, 0.3);
    for _ in 0..1200 {
        rig.move_by([0.0, 0.0, -0.02]);
        if second_contact(&rig, Feature::HoleMouthEdge) && rig.support().fz > load_n {
            break;
        }
    }
    assert!(
        second_contact(&rig, Feature::HoleMouthEdge),
        "no two-point contact at {theta_deg} deg"
    );
    let force = |rig: &Rig| {
        let cs = rig.sim.contact_state();
        cs.feature(Feature::PegTipRim).normal_force_n
            + cs.feature(Feature::HoleMouthEdge).normal_force_n
    };
    let before = force(&rig);
    let k0 = rig.sim.params().stiffness;
    for i in 1..=40 {
        let scale = 0.7f64.powi(i);
        rig.sim.set_stiffness(k0 * scale).unwrap();
    }
    // Whatever stiffness is left carries almost nothing.
    let k_left: Matrix6<f64> = rig.sim.params().stiffness;
    let spring = k_left * rig.sim.deflection();
    assert!(Vector6::from(spring).fixed_rows::<3>(0).norm() < 0.05);
    (before, force(&rig))
}

#[test]
fn wedging_persists_only_above_c_over_mu() {
    // c = (D - d)/D = 0.004975, c/mu = 0.95 deg for mu = 0.3.
    let (before, after) = release_after_two_point(2.0, 20.0);
    assert!(
        after > 0.25 * before,
        "2 deg: the wedge released ({before} N -> {after} N)"
    );
    let (before, after) = release_after_two_point(0.5, 20.0);
    assert!(
        after < 0.01 * before,
        "0.5 deg: contact forces stayed ({before} N -> {after} N)"
    );
}

// 10. Symmetry, hysteresis, determinism.
fn slide_wrench(tip_mm: [f64; 3]) -> [f64; 6] {
    let cfg = SimConfig::default();
    let mut rig = Rig::new(&cfg, tip_mm, [0.0; 3]);
    rig.descend(0.1, 8, |_| {});
    rig.contact_at_tip().to_array()
}

#[test]
fn mirrored_and_rotated_starts_give_mirrored_and_rotated_wrenches() {
    let px = slide_wrench([0.7, 0.0, 0.2]);
    assert!(px[0].abs() > 1.0, "expected a chamfer contact: {px:?}");
    let nx = slide_wrench([-0.7, 0.0, 0.2]);
    let py = slide_wrench([0.0, 0.7, 0.2]);
    let tol = 1e-6 * px[2].abs();
    // Mirror x -> -x: Fx, My, Mz... flip sign as a polar/axial pair.
    let mirrored = [-px[0], px[1], px[2], px[3], -px[4], -px[5]];
    // Quarter turn about z: (Fx, Fy) -> (-Fy, Fx), likewise the moment.
    let rotated = [-px[1], px[0], px[2], -px[4], px[3], px[5]];
    for i in 0..6 {
        assert!(
            (nx[i] - mirrored[i]).abs() < tol,
            "mirror component {i}: {nx:?} vs {mirrored:?}"
        );
        assert!(
            (py[i] - rotated[i]).abs() < tol,
            "rotation component {i}: {py:?} vs {rotated:?}"
        );
    }
}

#[test]
fn reversing_the_motion_flips_the_friction_force() {
    let cfg = SimConfig::default();
    let theta0 = 0.5f64.to_radians();
    let mut rig = Rig::tilted(&cfg, [(0.2e-3 + L_G * theta0.sin()) / MM, 0.0, 0.5], 0.5);
    rig.descend(0.5, 8, |_| {});
    let down = rig.support();
    rig.move_by([0.0, 0.0, 0.5]);
    let up = rig.support();
    assert!(
        rel(down.fz, MU * down.fx) < 0.02,
        "going down Fz {} vs mu N {}",
        down.fz,
        MU * down.fx
    );
    assert!(
        rel(up.fz, -MU * up.fx) < 0.02,
        "going up Fz {} vs -mu N {}",
        up.fz,
        -MU * up.fx
    );
    assert!(up.fz < 0.0 && down.fz > 0.0);
}

#[test]
fn same_inputs_same_bits() {
    let run = || {
        let cfg = SimConfig::default();
        let mut rig = Rig::tilted(&cfg, [0.698, 0.0, 0.3], 1.0);
        let mut trace = Vec::new();
        for i in 0..40 {
            rig.move_by([0.01 * (i % 3) as f64, -0.005, -0.3]);
            trace.extend(rig.sim.wrench_on_peg_in_hole().to_array().map(f64::to_bits));
            trace.extend(rig.sim.deflection().iter().map(|v| v.to_bits()));
        }
        trace
    };
    assert_eq!(run(), run());
}
