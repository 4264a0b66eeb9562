//! How near the sighting (`tenon_task::sight`) puts the hole, against the simulator's truth,
//! from the rows' random starts: on the nominal camera, and on a camera turned and shifted on
//! its mount, which the sighting cannot know (it back-projects through the nominal
//! calibration).

#![allow(clippy::unwrap_used, missing_docs)]

use tenon_task::cell::{PegVariant, SimCellConfig};
use tenon_task::sight::{SightConfig, sight_hole};
use tenon_task::{Cell, EnvConfig, PegInHoleEnv, StartMode};

/// The sighting's error across the view (TCP x; the camera looks from -y) and along it, mm, at
/// the first observation of each of `seeds` episodes: `None` where it saw nothing.
fn errors_mm(peg: PegVariant, mount_mm: f64, mount_deg: f64, seeds: u64) -> Vec<Option<[f64; 2]>> {
    let mut c = SimCellConfig::default();
    peg.apply(&mut c.sim.geometry, 0.05);
    let camera = c.camera.as_mut().unwrap();
    camera.appearance.mount_jitter_mm = mount_mm;
    camera.appearance.mount_jitter_deg = mount_deg;
    let cfg = EnvConfig {
        start_mode: StartMode::Random,
        ..EnvConfig::default()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &c, 3).unwrap();
    let z = env.geometry().action.z_peg_m;
    let rays = env.cell().crop_rays().unwrap();
    (0..seeds)
        .map(|seed| {
            let obs = env.reset(seed).unwrap();
            // The hole's centre from the peg's tip, peg frame; the TCP's y runs against it.
            let truth = env.cell().sim().hole_from_peg().inverse().translation_m;
            let seen = sight_hole(
                obs.image.as_deref().unwrap(),
                &rays,
                obs.pose[2],
                z,
                &SightConfig::default(),
            )?;
            let [x, y] = seen.centre_in_tcp_m;
            Some([(x - truth.x) * 1e3, (y + truth.y) * 1e3])
        })
        .collect()
}

fn worst(errors: &[Option<[f64; 2]>], axis: usize) -> f64 {
    errors
        .iter()
        .flatten()
        .map(|e| e[axis].abs())
        .fold(0.0, f64::max)
}

const RECT: PegVariant = PegVariant::Rectangular {
    sides_mm: [20.0, 12.0],
};
const ROUND: PegVariant = PegVariant::Round { diameter_mm: 20.0 };

/// Both pegs, 24 starts each under a mount loose by `mount_mm` and `mount_deg`: at least 20
/// sightings, and the worst of them within `across_max` and `along_max` of the truth, mm.
fn sees_within(mount_mm: f64, mount_deg: f64, across_max: f64, along_max: f64) {
    for peg in [ROUND, RECT] {
        let e = errors_mm(peg, mount_mm, mount_deg, 24);
        let seen = e.iter().flatten().count();
        let (across, along) = (worst(&e, 0), worst(&e, 1));
        println!(
            "{}: seen {seen}/24, worst across {across:.2} mm, along {along:.2} mm",
            peg.label()
        );
        assert!(seen >= 20, "{e:?}");
        assert!(across < across_max, "{}: {e:?}", peg.label());
        assert!(along < along_max, "{}: {e:?}", peg.label());
    }
}

#[test]
fn on_the_nominal_camera_the_hole_is_seen_within_a_few_tenths_of_a_millimetre() {
    // Across the view, a pixel is about 0.3 mm of the plate. (Before the sighting took the
    // middle of a flat front's span, a rectangular pocket off the tool's yaw was put 2 mm to
    // one side.) Along it, the chamfer's dark far slope is read as 1 mm of lead-in.
    sees_within(0.0, 0.0, 0.35, 0.8);
}

#[test]
fn on_a_camera_loose_on_its_mount_the_error_is_the_mounts_not_the_shapes() {
    // A camera shifted by up to 1 mm and turned by up to 1 deg: about 1 mm across the plate
    // per degree at its 55 mm from the axis, and up to 1 mm of shift, which the calibration
    // cannot know. Along the view the peg's own edge, seen through the same turn, takes most
    // of it out.
    sees_within(1.0, 1.0, 2.2, 2.0);
}
