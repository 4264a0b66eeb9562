//! Scripted commanded-TCP paths for `tenon probe`: a scenario file describes a peg, a hole, the
//! compliance, friction and sensor, a start pose and a path; running it yields one [`ProbeRow`]
//! per simulator sub-step.
//!
//! Poses in a scenario are those of the peg's **nominal** tip (where the peg's bottom centre would
//! be with no deflection) in the **hole frame**, in millimetres and degrees. The TCP follows from
//! the grasp. The format, with every field, its unit and default, is documented in
//! `docs/probe.md` and exemplified by `examples/probe-tilted-insertion.toml`.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tenon_core::Wrench;
use tenon_core::pose::{Pose, rotation_from_rotvec, rotation_from_rpy};

use tenon_core::check::{Limit, check_each};

use crate::config::SimConfig;
use crate::error::SimError;
use crate::features::Feature;
use crate::sensor::{FtSensor, FtSensorConfig};
use crate::sim::{ContactSim, SubstepRecord};

/// How far from the hole, per axis, a probe's nominal tip may go, mm.
pub const PROBE_REACH_MM: f64 = 1000.0;
/// The most sub-steps (output rows) one probe may run: about 1.5 GB of CSV.
pub const MAX_PROBE_ROWS: u64 = 5_000_000;

/// A probe scenario, as read from TOML.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct Scenario {
    /// Seed of the sensor model's noise. Default 0.
    pub seed: u64,
    /// Simulator configuration (geometry, compliance, contact, grasp, solver, motion, hole pose).
    pub sim: SimConfig,
    /// F/T sensor model.
    pub sensor: FtSensorConfig,
    /// Where the nominal peg tip starts.
    pub start: TipPose,
    /// Tare the sensor at the start pose (before the first move). Default true.
    #[serde(default = "yes")]
    pub tare_at_start: bool,
    /// The path: segments run in order.
    pub path: Vec<PathSegment>,
}

fn yes() -> bool {
    true
}

/// A nominal peg-tip pose in the hole frame.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TipPose {
    /// Position of the nominal tip centre, mm. Default `[0, 0, 2]`: 2 mm above the hole centre.
    pub tip_mm: [f64; 3],
    /// Tilt of the peg, R-P-Y degrees (`M = Rz Ry Rx`) of the peg frame in the hole frame.
    /// Default `[0, 0, 0]`: upright.
    pub rpy_deg: [f64; 3],
}

impl Default for TipPose {
    fn default() -> Self {
        Self {
            tip_mm: [0.0, 0.0, 2.0],
            rpy_deg: [0.0; 3],
        }
    }
}

impl TipPose {
    fn to_pose(self) -> Result<Pose, SimError> {
        check_each("start.tip_mm", &self.tip_mm, Limit::finite("mm"))?;
        check_each("start.rpy_deg", &self.rpy_deg, Limit::finite("deg"))?;
        let [r, p, y] = self.rpy_deg.map(f64::to_radians);
        Ok(Pose::new(
            Vector3::from(self.tip_mm) * 1e-3,
            rotation_from_rpy(r, p, y),
        ))
    }
}

/// One segment of a path: either an absolute waypoint or a relative increment, possibly
/// repeated.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct PathSegment {
    /// Absolute target of the nominal tip, mm, hole frame. Excludes `by_mm` / `rotate_deg`.
    pub to_tip_mm: Option<[f64; 3]>,
    /// With `to_tip_mm`: absolute R-P-Y of the peg, degrees; absent keeps the current one.
    pub to_rpy_deg: Option<[f64; 3]>,
    /// Relative move of the nominal tip, mm, hole frame. Default none.
    pub by_mm: Option<[f64; 3]>,
    /// Relative rotation about the nominal tip, rotation vector in degrees, hole frame.
    pub rotate_deg: Option<[f64; 3]>,
    /// How many times to run this segment (an increment repeats from where it ended). Default 1.
    pub repeat: Option<u32>,
}

/// One output row: the state after a sub-step.
#[derive(Debug, Clone, PartialEq)]
pub struct ProbeRow {
    /// Index of the path segment (0-based; repeats share it).
    pub segment: usize,
    /// The sub-step record.
    pub record: SubstepRecord,
    /// Sensor reading (noise, bias, filter, tare applied), sensor frame.
    pub sensor: Wrench,
    /// Contact wrench on the peg in the hole frame, about the actual peg tip centre.
    pub wrench_at_tip_in_hole: Wrench,
    /// Per-feature `(points in contact, points slipping, normal force N)`, in [`Feature::ALL`]
    /// order restricted to the features present.
    pub contact: Vec<(Feature, u32, u32, f64)>,
}

impl ProbeRow {
    /// CSV header for rows with these features.
    pub fn csv_header(features: &[Feature]) -> String {
        let mut cols: Vec<String> = [
            "segment",
            "time_s",
            "tcp_x_mm",
            "tcp_y_mm",
            "tcp_z_mm",
            "tcp_roll_deg",
            "tcp_pitch_deg",
            "tcp_yaw_deg",
            "peg_x_mm",
            "peg_y_mm",
            "peg_z_mm",
            "peg_roll_deg",
            "peg_pitch_deg",
            "peg_yaw_deg",
            "sensor_fx_n",
            "sensor_fy_n",
            "sensor_fz_n",
            "sensor_mx_nm",
            "sensor_my_nm",
            "sensor_mz_nm",
            "tip_fx_n",
            "tip_fy_n",
            "tip_fz_n",
            "tip_mx_nm",
            "tip_my_nm",
            "tip_mz_nm",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .collect();
        for f in features {
            cols.push(format!("{}_points", f.name()));
            cols.push(format!("{}_slipping", f.name()));
            cols.push(format!("{}_force_n", f.name()));
        }
        cols.extend(
            [
                "iterations",
                "residual_force_n",
                "residual_torque_nm",
                "converged",
            ]
            .map(String::from),
        );
        cols.join(",")
    }

    /// The row as CSV (same column order as [`ProbeRow::csv_header`]).
    pub fn to_csv(&self) -> String {
        let mut v: Vec<String> = vec![
            self.segment.to_string(),
            format!("{:.6}", self.record.time_s),
        ];
        for pose in [&self.record.base_from_tcp, &self.record.base_from_peg] {
            let t = pose.translation_m * 1e3;
            let (r, p, y) = pose.rpy();
            v.extend([t.x, t.y, t.z].map(|x| format!("{x:.6}")));
            v.extend([r, p, y].map(|x| format!("{:.6}", x.to_degrees())));
        }
        v.extend(self.sensor.to_array().map(|x| format!("{x:.6}")));
        v.extend(
            self.wrench_at_tip_in_hole
                .to_array()
                .map(|x| format!("{x:.6}")),
        );
        for (_, n, s, f) in &self.contact {
            v.push(n.to_string());
            v.push(s.to_string());
            v.push(format!("{f:.6}"));
        }
        v.push(self.record.iterations.to_string());
        v.push(format!("{:.3e}", self.record.residual_force_n));
        v.push(format!("{:.3e}", self.record.residual_torque_nm));
        v.push(u8::from(self.record.converged).to_string());
        v.join(",")
    }
}

/// Totals of a scenario run.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize)]
pub struct ProbeSummary {
    /// Rows written (sub-steps).
    pub rows: u64,
    /// Sub-steps above the residual tolerance.
    pub unconverged_substeps: u64,
    /// Largest contact force magnitude seen, N.
    pub max_force_n: f64,
}

impl Scenario {
    /// Parses a scenario file's text.
    pub fn from_toml(text: &str) -> Result<Self, SimError> {
        let sc: Scenario = toml::from_str(text)?;
        sc.validate()?;
        Ok(sc)
    }

    /// Checks the whole scenario before anything runs: the scene and the sensor, every pose of
    /// the path within [`PROBE_REACH_MM`] of the hole, and the output size: at most
    /// [`MAX_PROBE_ROWS`] sub-steps, counted from the path as the simulator will cut it.
    pub fn validate(&self) -> Result<(), SimError> {
        if self.path.is_empty() {
            return Err(SimError::Scenario(
                "the path is empty: add at least one [[path]] segment".into(),
            ));
        }
        let params = self.sim.to_params()?;
        FtSensor::new(&self.sensor, self.seed)?;
        ContactSim::new(params.clone(), self.start_tcp()?)?;
        let near = Limit::closed(
            -PROBE_REACH_MM,
            PROBE_REACH_MM,
            "mm",
            "a probe works near the hole",
        );
        check_each("start.tip_mm", &self.start.tip_mm, near)?;
        let mut tip = self.start.to_pose()?;
        let mut rows: u64 = 0;
        for (index, seg) in self.path.iter().enumerate() {
            let repeat = seg.repeat.unwrap_or(1);
            Limit::closed(1.0, 1e6, "", "each segment runs at least once")
                .check(&format!("path[{index}].repeat"), f64::from(repeat))?;
            for _ in 0..repeat {
                let next = next_tip(&tip, seg, index)?;
                let p_mm = next.translation_m * 1e3;
                check_each(&format!("path[{index}] tip_mm"), p_mm.as_slice(), near)?;
                let (lin, ang) = tip.distance_to(&next);
                let steps = (lin / params.max_substep_m)
                    .max(ang / params.max_substep_rad)
                    .ceil()
                    + 1.0;
                rows = rows.saturating_add(steps as u64);
                if rows > MAX_PROBE_ROWS {
                    return Err(SimError::Scenario(format!(
                        "the path runs past {MAX_PROBE_ROWS} sub-steps (at segment {index}): \
                         shorten it, lower repeat or raise solver.max_substep_mm"
                    )));
                }
                tip = next;
            }
        }
        Ok(())
    }

    /// The features this scenario's geometry has, in report order.
    pub fn features(&self) -> Result<Vec<Feature>, SimError> {
        let sim = ContactSim::new(self.sim.to_params()?, self.start_tcp()?)?;
        Ok(sim
            .contact_state()
            .features
            .iter()
            .map(|f| f.feature)
            .collect())
    }

    fn start_tcp(&self) -> Result<Pose, SimError> {
        let params = self.sim.to_params()?;
        Ok(params.base_from_hole * self.start.to_pose()? * params.tcp_from_peg.inverse())
    }

    /// Runs the scenario, handing each row to `sink`; stops at the first error of either.
    pub fn run<E>(
        &self,
        mut sink: impl FnMut(&ProbeRow) -> Result<(), E>,
    ) -> Result<ProbeSummary, ProbeError<E>> {
        let params = self.sim.to_params()?;
        let base_from_hole = params.base_from_hole;
        let peg_from_tcp = params.tcp_from_peg.inverse();
        let mut sim = ContactSim::new(params, self.start_tcp()?)?;
        let mut sensor = FtSensor::new(&self.sensor, self.seed)?;
        let first = sensor.true_wrench(&sim);
        sensor.read(&first, 0.0);
        if self.tare_at_start {
            sensor.tare();
        }
        let mut tip = self.start.to_pose()?;
        let mut summary = ProbeSummary::default();
        for (index, seg) in self.path.iter().enumerate() {
            let repeat = seg.repeat.unwrap_or(1);
            for _ in 0..repeat {
                tip = next_tip(&tip, seg, index)?;
                let target = base_from_hole * tip * peg_from_tcp;
                let mut rows = Vec::new();
                sim.move_tcp_with(&target, |rec| rows.push(rec.clone()))?;
                for rec in rows {
                    let base_from_sensor = rec.base_from_tcp * sensor.tcp_from_sensor();
                    let truth = rec
                        .wrench_on_peg_in_base
                        .transformed(&base_from_sensor.inverse());
                    let reading = sensor.read(&truth, rec.dt_s);
                    let tip_in_base = rec.base_from_peg.translation_m;
                    let tip_in_hole = base_from_hole.inverse().transform_point(&tip_in_base);
                    let at_tip = rec
                        .wrench_on_peg_in_base
                        .transformed(&base_from_hole.inverse())
                        .about(&tip_in_hole);
                    let contact = rec
                        .contact
                        .features
                        .iter()
                        .map(|f| {
                            (
                                f.feature,
                                f.points_in_contact,
                                f.points_slipping,
                                f.normal_force_n,
                            )
                        })
                        .collect();
                    summary.rows += 1;
                    summary.unconverged_substeps += u64::from(!rec.converged);
                    summary.max_force_n = summary
                        .max_force_n
                        .max(rec.wrench_on_peg_in_base.force_n.norm());
                    let row = ProbeRow {
                        segment: index,
                        record: rec,
                        sensor: reading,
                        wrench_at_tip_in_hole: at_tip,
                        contact,
                    };
                    sink(&row).map_err(ProbeError::Sink)?;
                }
            }
        }
        Ok(summary)
    }
}

fn next_tip(tip: &Pose, seg: &PathSegment, index: usize) -> Result<Pose, SimError> {
    let absolute = seg.to_tip_mm.is_some() || seg.to_rpy_deg.is_some();
    let relative = seg.by_mm.is_some() || seg.rotate_deg.is_some();
    if absolute == relative {
        return Err(SimError::Scenario(format!(
            "path segment {index}: give either to_tip_mm/to_rpy_deg or by_mm/rotate_deg"
        )));
    }
    if absolute {
        let mut next = *tip;
        if let Some(p) = seg.to_tip_mm {
            check_each("path.to_tip_mm", &p, Limit::finite("mm"))?;
            next.translation_m = Vector3::from(p) * 1e-3;
        }
        if let Some(a) = seg.to_rpy_deg {
            check_each("path.to_rpy_deg", &a, Limit::finite("deg"))?;
            let [r, p, y] = a.map(f64::to_radians);
            next.rotation = rotation_from_rpy(r, p, y);
        }
        Ok(next)
    } else {
        let by = seg.by_mm.unwrap_or([0.0; 3]);
        let rot = seg.rotate_deg.unwrap_or([0.0; 3]);
        check_each("path.by_mm", &by, Limit::finite("mm"))?;
        check_each("path.rotate_deg", &rot, Limit::finite("deg"))?;
        let r = rotation_from_rotvec(&(Vector3::from(rot).map(f64::to_radians)));
        Ok(Pose::new(
            tip.translation_m + Vector3::from(by) * 1e-3,
            r * tip.rotation,
        ))
    }
}

/// Error of [`Scenario::run`]: the simulator's, or the row sink's.
#[derive(Debug, thiserror::Error)]
pub enum ProbeError<E> {
    /// The simulator refused the scenario or failed.
    #[error(transparent)]
    Sim(#[from] SimError),
    /// Writing a row failed.
    #[error("writing a row failed: {0}")]
    Sink(E),
}

#[cfg(test)]
mod tests {
    use super::*;

    const OK: &str = "[start]\ntip_mm = [0.0, 0.0, 1.0]\n[[path]]\nby_mm = [0.0, 0.0, -3.0]\n";

    #[test]
    fn runs_and_writes_rows() {
        let sc = Scenario::from_toml(OK).unwrap();
        let mut n = 0;
        let summary = sc.run::<()>(|row| {
            assert_eq!(
                row.to_csv().split(',').count(),
                ProbeRow::csv_header(&sc.features().unwrap())
                    .split(',')
                    .count()
            );
            n += 1;
            Ok(())
        });
        assert_eq!(summary.unwrap().rows, n);
        assert!(n > 0);
    }

    #[test]
    fn bad_scenarios_are_clear_errors() {
        assert!(matches!(
            Scenario::from_toml("[start]\n"),
            Err(SimError::Scenario(_))
        ));
        assert!(matches!(
            Scenario::from_toml("bogus = 1\n[[path]]\nby_mm = [0.0, 0.0, 1.0]\n"),
            Err(SimError::Toml(_))
        ));
        // Every one of these is refused by from_toml, before anything runs.
        let both = "[[path]]\nby_mm = [0.0, 0.0, 1.0]\nto_tip_mm = [0.0, 0.0, 1.0]\n";
        assert!(matches!(
            Scenario::from_toml(both),
            Err(SimError::Scenario(_))
        ));
        let inside = "[start]\ntip_mm = [5.0, 0.0, -1.0]\n[[path]]\nby_mm = [0.0, 0.0, 1.0]\n";
        assert!(matches!(
            Scenario::from_toml(inside),
            Err(SimError::StartsInCollision { .. })
        ));
        let nan = "[[path]]\nby_mm = [nan, 0.0, 1.0]\n";
        assert!(matches!(Scenario::from_toml(nan), Err(SimError::Range(_))));
    }

    #[test]
    fn absurd_probes_are_refused_before_they_run() {
        let path = "[[path]]\nby_mm = [0.0, 0.0, 1.0]\n";
        for (bad, field) in [
            (
                "[sim.motion]\nlinear_speed_mm_s = 1e-300\n",
                "motion.linear_speed_mm_s",
            ),
            (
                "[sim.solver]\nmax_iterations = 0\n",
                "solver.max_iterations",
            ),
            ("[start]\ntip_mm = [1e300, 0.0, 2.0]\n", "start.tip_mm[0]"),
            (
                "[sim.geometry]\npeg_radius_mm = 1e300\nhole_radius_mm = 2e300\n",
                "peg.radius_m",
            ),
        ] {
            let e = tenon_core::error::chain(
                &Scenario::from_toml(&format!("{bad}{path}")).unwrap_err(),
            );
            assert!(e.contains(field), "{bad}: {e}");
        }
        let far = "[[path]]\nby_mm = [1e12, 0.0, 0.0]\n";
        let e = tenon_core::error::chain(&Scenario::from_toml(far).unwrap_err());
        assert!(e.contains("path[0] tip_mm[0]"), "{e}");
        let long = "[[path]]\nby_mm = [0.0, 0.0, 0.001]\nrepeat = 4000000000\n";
        let e = tenon_core::error::chain(&Scenario::from_toml(long).unwrap_err());
        assert!(e.contains("repeat"), "{e}");
        let rows = "[sim.solver]\nmax_substep_mm = 0.0001\n[[path]]\nby_mm = [0.0, 0.0, 900.0]\n";
        let e = tenon_core::error::chain(&Scenario::from_toml(rows).unwrap_err());
        assert!(e.contains("sub-steps"), "{e}");
    }
}
