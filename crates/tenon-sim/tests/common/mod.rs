//! Test rig shared by the simulator's integration tests: a simulator driven by the nominal peg-tip
//! pose in the hole frame, and Whitney's 2-D tilt-plane conventions for reading its wrench.
#![allow(dead_code, clippy::unwrap_used, clippy::expect_used)]

use nalgebra::Vector3;
use tenon_core::Wrench;
use tenon_core::pose::{Pose, rotation_from_rpy};
use tenon_sim::{ContactSim, MoveReport, SimConfig};

pub const MM: f64 = 1e-3;

pub struct Rig {
    pub sim: ContactSim,
    pub tip: Pose,
    peg_from_tcp: Pose,
    base_from_hole: Pose,
}

/// Loads on the peg from its support, at the tip centre, in Whitney's tilt-plane convention:
/// `fx` toward contact 1 (+x), `fz` pushing into the hole (-z), `m` rotating the top toward -x.
#[derive(Debug, Clone, Copy)]
pub struct Support {
    pub fx: f64,
    pub fz: f64,
    pub m: f64,
}

impl Rig {
    /// A rig with the nominal tip at `tip_mm` (hole frame) and the peg's R-P-Y `rpy_deg`.
    pub fn new(cfg: &SimConfig, tip_mm: [f64; 3], rpy_deg: [f64; 3]) -> Rig {
        let params = cfg.to_params().unwrap();
        let peg_from_tcp = params.tcp_from_peg.inverse();
        let base_from_hole = params.base_from_hole;
        let [r, p, y] = rpy_deg.map(f64::to_radians);
        let tip = Pose::new(Vector3::from(tip_mm) * MM, rotation_from_rpy(r, p, y));
        let sim = ContactSim::new(params, base_from_hole * tip * peg_from_tcp).unwrap();
        Rig {
            sim,
            tip,
            peg_from_tcp,
            base_from_hole,
        }
    }

    /// Peg tilted by `theta_deg` with its top toward -x (Whitney's positive tilt), tip at
    /// `tip_mm`.
    pub fn tilted(cfg: &SimConfig, tip_mm: [f64; 3], theta_deg: f64) -> Rig {
        Rig::new(cfg, tip_mm, [0.0, -theta_deg, 0.0])
    }

    pub fn move_tip_to(&mut self, tip: Pose) -> MoveReport {
        self.tip = tip;
        let target = self.base_from_hole * tip * self.peg_from_tcp;
        self.sim.move_tcp(&target).unwrap()
    }

    /// Moves the nominal tip by `d_mm` (hole frame).
    pub fn move_by(&mut self, d_mm: [f64; 3]) -> MoveReport {
        let mut tip = self.tip;
        tip.translation_m += Vector3::from(d_mm) * MM;
        self.move_tip_to(tip)
    }

    /// Moves down in steps of `step_mm`, calling `f` after each step, `n` times.
    pub fn descend(&mut self, step_mm: f64, n: usize, mut f: impl FnMut(&mut Rig)) {
        for _ in 0..n {
            self.move_by([0.0, 0.0, -step_mm]);
            f(self);
        }
    }

    pub fn hole_from_peg(&self) -> Pose {
        self.sim.hole_from_peg()
    }

    /// Actual tip centre in the hole frame.
    pub fn tip_m(&self) -> Vector3<f64> {
        self.hole_from_peg().translation_m
    }

    /// Contact wrench on the peg, hole frame, about the actual tip centre.
    pub fn contact_at_tip(&self) -> Wrench {
        self.sim.wrench_on_peg_in_hole().about(&self.tip_m())
    }

    /// Support loads in Whitney's convention (support = -contact at equilibrium).
    pub fn support(&self) -> Support {
        let c = self.contact_at_tip();
        Support {
            fx: -c.force_n.x,
            fz: c.force_n.z,
            m: c.torque_nm.y,
        }
    }

    /// Actual tilt, Whitney's sign (top toward -x positive), radians.
    pub fn tilt_rad(&self) -> f64 {
        let axis = self.hole_from_peg().transform_vector(&Vector3::z());
        (-axis.x).atan2(axis.z)
    }
}

/// Relative error.
pub fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Descends `n` steps of `step_mm` and returns `fx / fz` of the support at every step where the
/// peg's tip rim alone touches, every one of its points sliding (a rim sliding down a chamfer).
pub fn rim_sliding_ratios(rig: &mut Rig, step_mm: f64, n: usize) -> Vec<f64> {
    let mut ratios = Vec::new();
    rig.descend(step_mm, n, |r| {
        let cs = r.sim.contact_state();
        let rim = cs.feature(tenon_sim::Feature::PegTipRim);
        if rim.points_in_contact > 0
            && rim.points_slipping == rim.points_in_contact
            && cs.points_in_contact() == rim.points_in_contact
        {
            let s = r.support();
            ratios.push(s.fx / s.fz);
        }
    });
    ratios
}

/// The closed form of a peg edge sliding down a chamfer at `angle_deg` from the hole axis with
/// Coulomb friction `mu`: `fx / fz = (1 - mu tan(alpha)) / (tan(alpha) + mu)`.
pub fn chamfer_sliding_theory(angle_deg: f64, mu: f64) -> f64 {
    let a = angle_deg.to_radians();
    (1.0 - mu * a.tan()) / (a.tan() + mu)
}
