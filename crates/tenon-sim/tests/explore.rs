#![allow(clippy::unwrap_used, missing_docs)]
mod common;
use common::*;
use tenon_sim::{Feature, SimConfig};

#[test]
fn explore() {
    let mut cfg = SimConfig::default();
    cfg.compliance.tilt_nm_per_rad = 5000.0;
    let theta0 = 1.0f64.to_radians();
    let mut rig = Rig::tilted(&cfg, [(0.3e-3 + 40e-3 * theta0.sin()) / MM, 0.0, 0.3], 1.0);
    for i in 0..64 {
        let before = rig.sim.stats().unconverged_substeps;
        rig.move_by([0.0, 0.0, -0.05]);
        let cs = rig.sim.contact_state();
        let s = rig.support();
        let rim = cs.feature(Feature::PegTipRim);
        let be = cs.feature(Feature::HoleBoreEdge);
        if i == 63 { for c in rig.sim.contact_points() { println!("  {:?} x {:.4} y {:.4} z {:.4} rho {:.4} pen {:.3}um f {:.3}", c.0, c.1.x*1e3, c.1.y*1e3, c.1.z*1e3, c.1.x.hypot(c.1.y)*1e3, c.2*1e6, c.3); } println!("tip {:?} peg rot {:?}", rig.tip_m()*1e3, rig.hole_from_peg().rotation.scaled_axis()); }
        if i % 4 == 0 || rig.sim.stats().unconverged_substeps > before {
        println!("{i} z {:.3} depth {:.3} fx {:.3} fz {:.3} m {:.4} tilt {:.4} rim {} @{:.3} bore {} @{:.3} mouth {} unconv {}",
            rig.tip_m().z * 1e3, (-rig.tip_m().z - 1e-3) * 1e3, s.fx, s.fz, s.m, rig.tilt_rad().to_degrees(),
            rim.points_in_contact, rim.centroid_in_hole_m.x * 1e3, be.points_in_contact, be.centroid_in_hole_m.x * 1e3,
            cs.feature(Feature::HoleMouthEdge).points_in_contact, rig.sim.stats().unconverged_substeps);
        }
    }
}
