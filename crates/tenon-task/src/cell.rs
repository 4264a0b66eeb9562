//! The interface a robot cell implements for the task, and the simulator's cell.
//!
//! A cell moves the TCP along straight lines while reading its F/T sensor, as a robot polls its
//! sensor during motion, and lets the caller stop the motion after any reading: that is how the
//! TCS guards every move. The simulator's cell ([`SimCell`]) runs the contact simulator and the
//! F/T sensor model; the UR cell (its own issue) does the same over RTDE.

use serde::{Deserialize, Serialize};
use tenon_core::check::Limit;
use tenon_core::geometry::{PegHoleConfig, ShapeKind};
use tenon_core::image::{CropRays, GrayImage};
use tenon_core::{PegSymmetry, Pose, Rng, Wrench};
use tenon_sim::camera::{Camera, CameraConfig, CameraRandomization};
use tenon_sim::{ContactSim, FtSensor, FtSensorConfig, SimConfig, SimError};

/// What a poll callback tells the moving robot.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PollAction {
    /// Keep moving.
    Continue,
    /// Stop here.
    Stop,
}

/// A robot cell: a TCP that moves, an F/T sensor that reads.
pub trait Cell: Send {
    /// The cell's error type: a lost connection, a protective stop, a stale sensor.
    type Error: std::error::Error + Send + Sync + 'static;

    /// The commanded TCP pose, base frame.
    fn base_from_tcp(&self) -> Pose;

    /// Moves the TCP in a straight line toward `target`, reading the F/T sensor at its rate;
    /// `on_poll` sees the TCP pose and the reading (sensor frame) after each poll and may stop
    /// the motion there. Returns the pose where the TCP stopped.
    fn move_guarded(
        &mut self,
        target: &Pose,
        on_poll: &mut dyn FnMut(&Pose, &Wrench) -> PollAction,
    ) -> Result<Pose, Self::Error>;

    /// Brings the TCP to an episode's start pose, clear of contact (a real robot lifts, travels
    /// and descends; the simulator places it).
    fn go_to_start(&mut self, base_from_tcp: &Pose) -> Result<(), Self::Error>;

    /// One F/T reading at the current pose, sensor frame.
    fn read_wrench(&mut self) -> Result<Wrench, Self::Error>;

    /// The camera's view (the 100x100 grayscale crop the agent sees), if the cell has a camera.
    fn capture(&mut self) -> Result<Option<GrayImage>, Self::Error> {
        Ok(None)
    }

    /// Whether an episode on this cell is a function of its seed and actions alone, so that it
    /// can be played again exactly (a simulated cell). A robot's cannot; the default is false.
    fn replays_episodes(&self) -> bool {
        false
    }

    /// Called before each episode with that episode's random stream: a simulated cell draws
    /// its domain randomisation (friction, stiffness, sensor noise, grasp error) here. A real
    /// cell has nothing to draw; the default does nothing.
    fn begin_episode(
        &mut self,
        _rng: &mut Rng,
        _randomization: &Randomization,
    ) -> Result<(), Self::Error> {
        Ok(())
    }

    /// The symmetry of the episode's peg and hole, if the cell knows it (a simulated cell
    /// may draw a peg per episode, [`Randomization::pegs`]); `None` keeps the task
    /// geometry's.
    fn peg_symmetry(&self) -> Option<PegSymmetry> {
        None
    }

    /// The camera's calibration, if the cell has a camera and knows it: the rays of the
    /// crop's pixels in the TCP frame ([`CropRays`]), which an image-guided policy
    /// back-projects the crop onto the plate with. The default (a camera not calibrated to
    /// the tool, or none) is `None`.
    fn crop_rays(&self) -> Option<CropRays> {
        None
    }

    /// Whether the cell stopped itself during the episode (a protective stop: a contact more
    /// than it can take, which the TCS's thresholds did not see coming, such as a twist of a
    /// rectangular peg against its pocket's walls). It moves no more until the next episode;
    /// the task ends the episode, aborted. The default never stops.
    fn protective_stop(&self) -> bool {
        false
    }

    /// The camera's whole frame at the last [`Cell::capture`], with the corners of the crop in
    /// it, for a recording of the episode; `None` for a cell without a camera or one that
    /// cannot give it (the default). It changes nothing the episode sees.
    fn full_frame(&self) -> Option<FullFrame> {
        None
    }

    /// What only a simulator knows of the cell's state (where the peg is in the true hole,
    /// its contacts), for a recording, marked there as simulator truth; `None` on a real cell
    /// (the default).
    fn truth(&self) -> Option<SimTruth> {
        None
    }
}

/// A camera's whole frame and where the agent's crop is in it ([`Cell::full_frame`]).
#[derive(Debug, Clone, PartialEq)]
pub struct FullFrame {
    /// The frame.
    pub image: GrayImage,
    /// The crop's corners in the frame, pixels: top-left, top-right, bottom-right,
    /// bottom-left.
    pub roi_px: [[f64; 2]; 4],
}

/// A simulated cell's state as only the simulator knows it ([`Cell::truth`]).
#[derive(Debug, Clone, PartialEq)]
pub struct SimTruth {
    /// The peg and its hole.
    pub geometry: tenon_core::geometry::PegHole,
    /// The peg's frame (at its tip's centre, along its axis) in the true hole's frame.
    pub hole_from_peg: Pose,
    /// The points in contact: position in the hole's frame (m) and normal force (N).
    pub contacts: Vec<([f64; 3], f64)>,
}

/// Domain randomisation of a simulated cell, drawn anew for every episode. Every range is
/// `[low, high]` of a uniform draw; `None` keeps the configured value.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Randomization {
    /// Coulomb friction coefficient. Default none.
    pub friction: Option<[f64; 2]>,
    /// Factor on the whole compliance stiffness. Default none.
    pub stiffness_scale: Option<[f64; 2]>,
    /// Factor on the sensor's noise, bias and drift. Default none.
    pub sensor_noise_scale: Option<[f64; 2]>,
    /// Grasp error: offset of the peg in the gripper, uniform in a disc of this radius in the
    /// TCP's x-y plane, mm. Default 0.
    pub grasp_offset_mm: f64,
    /// Grasp error: tilt of the peg in the gripper, uniform in magnitude up to this, about a
    /// random horizontal axis, degrees. Default 0.
    pub grasp_tilt_deg: f64,
    /// Pegs (and their holes) drawn one per episode, with equal chances; empty (the default)
    /// keeps the configured peg. For example
    /// `pegs = [{ shape = "round", diameter_mm = 16 }, { shape = "rectangular", sides_mm = [20, 12] }]`.
    /// (Written out only when not empty, as `peg_clearance_mm` only when not its default: a
    /// configuration from before they existed serialises, and so identifies its run, as it
    /// always did.)
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub pegs: Vec<PegVariant>,
    /// The holes of `pegs` are this much larger than their peg on every side (radial
    /// clearance), mm. Default 0.05.
    #[serde(skip_serializing_if = "is_default_clearance")]
    pub peg_clearance_mm: f64,
    /// How the simulated camera sees the cell, drawn per episode (`[env.randomization.camera]`:
    /// texture, lights, roughness, vignetting, exposure, noise, blur, a loose mount). Default
    /// off, and written out only when on. A real camera is what it is: a cell ignores it.
    #[serde(skip_serializing_if = "CameraRandomization::is_off")]
    pub camera: CameraRandomization,
}

const DEFAULT_PEG_CLEARANCE_MM: f64 = 0.05;

/// The most pegs [`Randomization::pegs`] may list.
pub const MAX_PEGS: usize = 32;

fn is_default_clearance(v: &f64) -> bool {
    *v == DEFAULT_PEG_CLEARANCE_MM
}

/// A peg of [`Randomization::pegs`]; its hole is larger by the clearance, and keeps the
/// configured plate, chamfers and depth.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(tag = "shape", rename_all = "snake_case", deny_unknown_fields)]
pub enum PegVariant {
    /// A round peg.
    Round {
        /// Its diameter, mm.
        diameter_mm: f64,
    },
    /// A rectangular peg.
    Rectangular {
        /// Its sides along the hole frame's x and y, mm.
        sides_mm: [f64; 2],
    },
}

/// The sizes a peg may have, mm.
const PEG_SIZE: Limit = Limit::closed(
    2.0,
    100.0,
    "mm",
    "a peg the gripper and the camera can take",
);

impl PegVariant {
    /// Checks its sizes, naming them under `field` (`peg`, `randomization.pegs[2]`): the one
    /// check of a peg, wherever one is given (a config, a shift, `--peg`, Python's settings).
    pub fn validate(&self, field: &str) -> Result<(), SimError> {
        match self {
            PegVariant::Round { diameter_mm } => {
                PEG_SIZE.check(&format!("{field}.diameter_mm"), *diameter_mm)?;
            }
            PegVariant::Rectangular { sides_mm } => {
                tenon_core::check::check_each(&format!("{field}.sides_mm"), sides_mm, PEG_SIZE)?;
            }
        }
        Ok(())
    }

    /// `geometry` with this peg and its hole, `clearance_mm` larger on every side.
    pub fn apply(&self, geometry: &mut PegHoleConfig, clearance_mm: f64) {
        match *self {
            PegVariant::Round { diameter_mm } => {
                geometry.shape = ShapeKind::Round;
                geometry.peg_radius_mm = 0.5 * diameter_mm;
                geometry.hole_radius_mm = 0.5 * diameter_mm + clearance_mm;
            }
            PegVariant::Rectangular { sides_mm } => {
                geometry.shape = ShapeKind::Rectangular;
                geometry.peg_half_size_mm = sides_mm.map(|s| 0.5 * s);
                geometry.hole_half_size_mm = sides_mm.map(|s| 0.5 * s + clearance_mm);
            }
        }
    }

    /// Its largest size, mm: the diameter, or the longer side.
    pub fn largest_mm(&self) -> f64 {
        match self {
            PegVariant::Round { diameter_mm } => *diameter_mm,
            PegVariant::Rectangular { sides_mm } => sides_mm[0].max(sides_mm[1]),
        }
    }

    /// A short name for tables: `round 16`, `rectangular 20x12`.
    pub fn label(&self) -> String {
        match self {
            PegVariant::Round { diameter_mm } => format!("round {diameter_mm}"),
            PegVariant::Rectangular { sides_mm } => {
                format!("rectangular {}x{}", sides_mm[0], sides_mm[1])
            }
        }
    }
}

impl Default for Randomization {
    fn default() -> Self {
        Self {
            friction: None,
            stiffness_scale: None,
            sensor_noise_scale: None,
            grasp_offset_mm: 0.0,
            grasp_tilt_deg: 0.0,
            pegs: Vec::new(),
            peg_clearance_mm: DEFAULT_PEG_CLEARANCE_MM,
            camera: CameraRandomization::default(),
        }
    }
}

fn draw(rng: &mut Rng, range: Option<[f64; 2]>, base: f64) -> f64 {
    match range {
        Some([lo, hi]) => rng.uniform_range(lo, hi.max(lo)),
        None => base,
    }
}

impl Randomization {
    /// These draws as a cell has them: only the pegs (the one a cell holds, or the
    /// simulator's choice among them), with every other draw off, since a cell's camera,
    /// physics and grasp are what they are. `tenon train --shift`, whose shifted simulator
    /// stands in for a cell, trains on these plus the shift file's own draws.
    pub fn pegs_only(&self) -> Self {
        Self {
            pegs: self.pegs.clone(),
            peg_clearance_mm: self.peg_clearance_mm,
            ..Self::default()
        }
    }

    /// Checks the ranges.
    pub fn validate(&self) -> Result<(), SimError> {
        let mut rows = Vec::new();
        for (name, r, min, max, why) in [
            ("friction", self.friction, 0.0, 2.0, "a Coulomb coefficient"),
            (
                "stiffness_scale",
                self.stiffness_scale,
                0.01,
                100.0,
                "a factor on the stiffness (no stiffness is no compliance)",
            ),
            (
                "sensor_noise_scale",
                self.sensor_noise_scale,
                0.0,
                100.0,
                "a factor on the noise",
            ),
        ] {
            if let Some([lo, hi]) = r {
                rows.push((name, lo, Limit::closed(min, max, "", why)));
                rows.push((
                    name,
                    hi,
                    Limit::closed(lo.max(min), max, "", "the high end at least the low"),
                ));
            }
        }
        rows.push((
            "grasp_offset_mm",
            self.grasp_offset_mm,
            Limit::closed(0.0, 10.0, "mm", "a peg that far off is not held"),
        ));
        rows.push((
            "grasp_tilt_deg",
            self.grasp_tilt_deg,
            Limit::closed(0.0, 15.0, "deg", "a peg tilted that far is not held"),
        ));
        rows.push((
            "peg_clearance_mm",
            self.peg_clearance_mm,
            Limit::closed(
                0.005,
                1.0,
                "mm",
                "a tight fit: a hole larger by this on every side",
            ),
        ));
        tenon_core::check::check_len(
            "randomization.pegs",
            self.pegs.len(),
            MAX_PEGS,
            "one peg is drawn per episode; the check builds a cell for each",
        )?;
        for (i, p) in self.pegs.iter().enumerate() {
            p.validate(&format!("randomization.pegs[{i}]"))?;
        }
        let rows: Vec<(String, f64, Limit)> = rows
            .into_iter()
            .map(|(n, v, l)| (format!("randomization.{n}"), v, l))
            .collect();
        for (field, v, limit) in &rows {
            limit.check(field, *v)?;
        }
        if !self.camera.is_off() {
            // The draws set absolute values on a camera that passed its own checks, so the
            // default camera stands for any cell's.
            self.camera.validate(&CameraConfig::default())?;
        }
        Ok(())
    }

    /// Checks that the hole of every peg of [`Randomization::pegs`] fits the simulated plate
    /// of `sim` (each is made as an episode would make it).
    pub fn check_pegs_fit(&self, sim: &SimConfig) -> Result<(), SimError> {
        for peg in &self.pegs {
            let mut c = sim.clone();
            peg.apply(&mut c.geometry, self.peg_clearance_mm);
            c.to_params().map_err(|e| SimError::Config {
                field: format!("randomization.pegs ({}), largest size in mm", peg.label()),
                value: peg.largest_mm(),
                reason: format!(
                    "its hole does not fit the simulated cell: {}",
                    tenon_core::error::chain(&e)
                ),
            })?;
        }
        Ok(())
    }

    /// A copy of `base` with this episode's draws applied.
    pub fn apply(&self, base: &SimCellConfig, rng: &mut Rng) -> SimCellConfig {
        let mut cfg = base.clone();
        cfg.sim.contact.friction = draw(rng, self.friction, base.sim.contact.friction);
        let k = draw(rng, self.stiffness_scale, 1.0);
        let c = &mut cfg.sim.compliance;
        c.lateral_n_per_mm *= k;
        c.axial_n_per_mm *= k;
        c.tilt_nm_per_rad *= k;
        c.twist_nm_per_rad *= k;
        if let Some(m) = c.matrix_si.as_mut() {
            m.iter_mut().flatten().for_each(|v| *v *= k);
        }
        let noise = draw(rng, self.sensor_noise_scale, 1.0);
        let s = &mut cfg.sensor;
        for v in [
            &mut s.noise_force_n,
            &mut s.noise_torque_nm,
            &mut s.bias_force_n,
            &mut s.bias_torque_nm,
            &mut s.drift_force_n_per_sqrt_s,
            &mut s.drift_torque_nm_per_sqrt_s,
        ] {
            *v *= noise;
        }
        let r = self.grasp_offset_mm * rng.uniform().sqrt();
        let a = rng.uniform_range(0.0, std::f64::consts::TAU);
        cfg.sim.grasp.offset_mm[0] += r * a.cos();
        cfg.sim.grasp.offset_mm[1] += r * a.sin();
        let tilt = self.grasp_tilt_deg * rng.uniform();
        let axis = rng.uniform_range(0.0, std::f64::consts::TAU);
        cfg.sim.grasp.tilt_rpy_deg[0] += tilt * axis.cos();
        cfg.sim.grasp.tilt_rpy_deg[1] += tilt * axis.sin();
        if !self.pegs.is_empty() {
            // Drawn last, so that configurations without pegs draw as they always did.
            let k = rng.below(self.pegs.len() as u64) as usize;
            self.pegs[k].apply(&mut cfg.sim.geometry, self.peg_clearance_mm);
        }
        if let Some(camera) = cfg.camera.as_mut()
            && !self.camera.is_off()
        {
            // Drawn after the pegs, for the same reason.
            *camera = self.camera.draw(camera, rng);
        }
        cfg
    }
}

/// Settings of the simulated cell.
#[derive(Debug, Clone, PartialEq)]
pub struct SimCellConfig {
    /// The contact simulator.
    pub sim: SimConfig,
    /// The F/T sensor model.
    pub sensor: FtSensorConfig,
    /// Sensor sampling rate during motion, Hz (the FT 300 streams at 100 Hz). Default 100.
    pub poll_rate_hz: f64,
    /// The eye-in-hand camera; `None` for a cell without one. Default the standard camera.
    pub camera: Option<CameraConfig>,
}

impl Default for SimCellConfig {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            sensor: FtSensorConfig::default(),
            poll_rate_hz: 100.0,
            camera: Some(CameraConfig::default()),
        }
    }
}

/// The simulator as a cell: a [`ContactSim`] and an [`FtSensor`] polled at a fixed rate.
#[derive(Debug, Clone)]
pub struct SimCell {
    cfg: SimCellConfig,
    sim: ContactSim,
    sensor: FtSensor,
    camera: Option<Camera>,
    poll_linear_m: f64,
    poll_angular_rad: f64,
    /// Where the cell was made, clear of contact; each episode's cell is made there again.
    parked: Pose,
    /// The contact simulator refused a sub-step as an overload (beyond what its penalty
    /// model is trusted for): a protective stop, until the next episode's fresh cell.
    stopped: bool,
}

impl SimCell {
    /// A cell with the TCP at `base_from_tcp` (clear of contact); the sensor's draws come
    /// from `seed`.
    pub fn new(cfg: &SimCellConfig, base_from_tcp: Pose, seed: u64) -> Result<Self, SimError> {
        let params = cfg.sim.to_params()?;
        Limit::closed(1.0, 10_000.0, "Hz", "an F/T sensor's sample rate")
            .check("cell.poll_rate_hz", cfg.poll_rate_hz)?;
        // One poll per sensor period at the configured TCP speeds.
        let poll_linear_m = params.linear_speed_m_s / cfg.poll_rate_hz;
        let poll_angular_rad = params.angular_speed_rad_s / cfg.poll_rate_hz;
        let sim = ContactSim::new(params, base_from_tcp)?;
        let sensor = FtSensor::new(&cfg.sensor, seed)?;
        let camera = cfg
            .camera
            .as_ref()
            .map(|c| Camera::new(c, &sim, seed))
            .transpose()?;
        Ok(Self {
            cfg: cfg.clone(),
            sim,
            sensor,
            camera,
            poll_linear_m,
            poll_angular_rad,
            parked: base_from_tcp,
            stopped: false,
        })
    }

    /// The simulator inside.
    pub fn sim(&self) -> &ContactSim {
        &self.sim
    }

    fn reading(&mut self, dt_s: f64) -> Wrench {
        let truth = self.sensor.true_wrench(&self.sim);
        self.sensor.read(&truth, dt_s)
    }
}

impl Cell for SimCell {
    type Error = SimError;

    fn base_from_tcp(&self) -> Pose {
        self.sim.base_from_tcp()
    }

    fn move_guarded(
        &mut self,
        target: &Pose,
        on_poll: &mut dyn FnMut(&Pose, &Wrench) -> PollAction,
    ) -> Result<Pose, SimError> {
        let start = self.sim.base_from_tcp();
        let (lin, ang) = start.distance_to(target);
        // The 1e-9 keeps a move of exactly n poll lengths at n polls despite rounding.
        let polls = ((lin / self.poll_linear_m).max(ang / self.poll_angular_rad) - 1e-9)
            .ceil()
            .max(1.0) as u64;
        for k in 1..=polls {
            let pose = if k == polls {
                *target
            } else {
                start.interpolate(target, k as f64 / polls as f64)
            };
            if self.stopped {
                break;
            }
            let report = match self.sim.move_tcp(&pose) {
                Ok(r) => r,
                Err(SimError::Overload {
                    penetration_um,
                    force_n,
                }) => {
                    // A robot stops itself at such a contact: so does this cell.
                    tracing::debug!(penetration_um, force_n, "protective stop");
                    self.stopped = true;
                    break;
                }
                Err(e) => return Err(e),
            };
            let wrench = self.reading(report.duration_s);
            if on_poll(&pose, &wrench) == PollAction::Stop {
                break;
            }
        }
        Ok(self.sim.base_from_tcp())
    }

    fn go_to_start(&mut self, base_from_tcp: &Pose) -> Result<(), SimError> {
        self.sim.teleport(*base_from_tcp)?;
        // A robot's travel to the start takes time; let the sensor filter settle there.
        let w = self.sensor.true_wrench(&self.sim);
        for _ in 0..20 {
            self.sensor.read(&w, 0.01);
        }
        Ok(())
    }

    fn read_wrench(&mut self) -> Result<Wrench, SimError> {
        Ok(self.reading(0.01))
    }

    fn capture(&mut self) -> Result<Option<GrayImage>, SimError> {
        Ok(self.camera.as_mut().map(|c| c.render_roi(&self.sim)))
    }

    fn replays_episodes(&self) -> bool {
        // A fresh cell every episode, seeded from the episode (begin_episode).
        true
    }

    fn peg_symmetry(&self) -> Option<PegSymmetry> {
        Some(self.sim.params().geometry.symmetry())
    }

    fn crop_rays(&self) -> Option<CropRays> {
        self.camera.as_ref().and_then(Camera::crop_rays)
    }

    fn protective_stop(&self) -> bool {
        self.stopped
    }

    fn full_frame(&self) -> Option<FullFrame> {
        // A copy of the camera, so that its noise stream, and with it the episode, is the
        // one without a recording.
        let mut camera = self.camera.clone()?;
        Some(FullFrame {
            image: camera.render_full(&self.sim),
            roi_px: camera.roi_px(),
        })
    }

    fn truth(&self) -> Option<SimTruth> {
        Some(SimTruth {
            geometry: self.sim.params().geometry,
            hole_from_peg: self.sim.hole_from_peg(),
            contacts: self
                .sim
                .contact_points()
                .into_iter()
                .map(|(_, x, _, force, _)| ([x.x, x.y, x.z], force))
                .collect(),
        })
    }

    fn begin_episode(
        &mut self,
        rng: &mut Rng,
        randomization: &Randomization,
    ) -> Result<(), SimError> {
        let cfg = if *randomization == Randomization::default() {
            self.cfg.clone()
        } else {
            randomization.validate()?;
            randomization.apply(&self.cfg, rng)
        };
        // A new cell every episode, its sensor and camera seeded from the episode's stream:
        // an episode is then a function of its seed alone, not of the episodes before it,
        // which is what lets training resume mid-episode by replaying its actions.
        let base = self.cfg.clone();
        *self = SimCell::new(&cfg, self.parked, rng.next_u64())?;
        // Keep the unperturbed configuration as the base of the next episode's draws.
        self.cfg = base;
        if let Some(c) = self.camera.as_mut() {
            c.begin_episode();
        }
        Ok(())
    }
}
