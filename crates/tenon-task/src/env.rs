//! The peg-in-hole environment: reset, step, reward (eq. 3-5), termination, preprocessing
//! (eq. 12, 14) and episode starts, on any [`Cell`].
//!
//! One step: the action's target pose ([`crate::motion`]) is approached by a guarded move. The
//! TCS judges every poll: Warning stops the move where it is, Dangerous cancels it and retreats
//! to the Latest Safe Pose (that retreat is guarded too), ten Dangerous readings in a row abort
//! the episode. Then reward and termination are computed:
//! - `r_gen = -0.001` per step; `r_ext = 75 (Pz_t - Pz_t+1)` with the TCP height in metres;
//!   `r_suc = 1 - Step_f / Step_max` on success; `r_pun` the sum of the step's TCS punishments;
//! - terminated: success (the TCP 10 mm below its start height), failure (the peg's bottom
//!   centre more than 10 mm from the estimated hole centre in the plate's plane), or a TCS
//!   abort; truncated: `max_steps` reached. The two are kept apart.
//!
//! Observation: the TCP pose relative to the estimated hole centre (`P_t = P_xyz - P'_hole`,
//! eq. 14, metres) and its rotation relative to the tool pointing straight down into the hole
//! (a rotation vector, radians: continuous, where the UR rotation vector of a downward tool
//! flips sign near pi), the F/T reading with its value at the episode start subtracted
//! (`F_nor = F - F_start`, eq. 12: `Fx Fy Fz Mx My`), and the camera's 100x100 crop
//! (`I_nor = 1 - I/256`, eq. 13, via [`Observation::image_normalized`]).
//!
//! AASM (section 3.2.3) runs at each reset when the cell has a camera: the wrist turns through
//! the turns the peg's symmetry allows (a round peg: -90, -45, 0, +45 and +90 deg; a
//! rectangle: 0 and a half turn; a square: quarter turns) and the episode starts at the turn
//! whose image shows the most black (hole) pixels. A symmetric peg stays aligned with its
//! pocket, and the camera looks from another side: where the peg hid the hole from one side,
//! the other shows it. Actions are in the tool's frame, so they turn with it, and so does the
//! frame the pose is observed in (the estimated hole frame turned by AASM's choice): for the
//! agent, a turned start looks like an unturned one from another place around the hole.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tenon_core::check::{Limit, check_all, check_each, check_len};
use tenon_core::pose::{Pose, rotvec_from_rotation};
use tenon_core::{Action, PegSymmetry, Rng, UnitQuaternion, Wrench};

use crate::cell::{Cell, PollAction, Randomization, SimCell, SimCellConfig};
use crate::error::TaskError;
use crate::motion::{ActionGeometry, target_pose};
use crate::tcs::{Decision, Level, Tcs, TcsThresholds};

/// Where episodes start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StartMode {
    /// Always the same start, `fixed_offset_mm` from the hole centre (the paper's FT, FNT).
    Fixed,
    /// Uniformly within `random_radius_mm` of the hole centre (the paper's RT).
    Random,
}

/// When `F_start` of eq. 12 is taken.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TareMode {
    /// At every episode start (tenon's default: sensor drift never accumulates).
    EachEpisode,
    /// Once, at the first episode start (the paper's procedure).
    Once,
}

/// Task settings, with the paper's values as defaults.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct EnvConfig {
    /// Fixed or random starts. Default fixed.
    pub start_mode: StartMode,
    /// Start offset of the peg's bottom centre from the hole centre for fixed starts, mm, in the
    /// plate's plane. Default `[3, 0]`: the paper's ~3 mm RGB-D error.
    pub fixed_offset_mm: [f64; 2],
    /// Radius of the disc random starts are drawn from, mm. Default 4 (the paper's RT).
    pub random_radius_mm: f64,
    /// Height of the peg's bottom above the plate at the start, mm. Default 1.
    pub start_height_mm: f64,
    /// Range of the error of the hole-centre estimate used for `P_nor`, mm; each episode draws
    /// a magnitude in it and a random direction. Default `[3, 4]`, as the paper's RGB-D estimate.
    pub hole_estimate_error_mm: [f64; 2],
    /// Success depth: how far the TCP must go below its start, mm. Default 10.
    pub success_depth_mm: f64,
    /// Failure distance of the peg's bottom centre from the estimated hole centre, mm.
    /// Default 10.
    pub max_offset_mm: f64,
    /// Step limit `Step_max` (truncation). Default 5000.
    pub max_steps: u32,
    /// When the F/T reading is zeroed. Default each episode.
    pub tare: TareMode,
    /// TCS thresholds.
    pub tcs: TcsThresholds,
    /// General per-step reward `r_gen`. Default -0.001.
    pub step_reward: f64,
    /// Scale of the descent reward `r_ext`, per metre. Default 75.
    pub descent_reward_per_m: f64,
    /// Domain randomisation drawn for every episode (simulated cells only). Default none.
    pub randomization: Randomization,
    /// AASM (section 3.2.3): before each episode, turn the last wrist through the turns the
    /// peg's symmetry allows (`aasm_angles_deg` for a round peg; a rectangle's half turn, a
    /// square's quarter turns) and start from the turn whose image shows the most black
    /// (hole) pixels. Needs a camera. Default on.
    pub aasm: bool,
    /// The wrist angles AASM tries for a round peg, degrees, at most [`MAX_AASM_ANGLES`].
    /// Default `[-90, -45, 0, 45, 90]`.
    pub aasm_angles_deg: Vec<f64>,
    /// A rectangular peg's yaw error: the hole's estimated orientation is off by a yaw drawn
    /// uniformly in `+- this` each episode (degrees), so the peg starts turned by it against
    /// the pocket and the pose the agent sees (relative to the estimate) does not show it; the
    /// +-z rotations correct it (section 4 of the paper). A round peg has none. Default 2.
    #[serde(skip_serializing_if = "is_default_yaw_error")]
    pub yaw_error_deg: f64,
}

// The settings added after runs existed are written only when they differ from their
// defaults: a configuration that does not use them serialises as before, so a run's id (a
// digest of its configuration) and its resume stay as they were.
const DEFAULT_YAW_ERROR_DEG: f64 = 2.0;

fn is_default_yaw_error(v: &f64) -> bool {
    *v == DEFAULT_YAW_ERROR_DEG
}

impl Default for EnvConfig {
    fn default() -> Self {
        Self {
            start_mode: StartMode::Fixed,
            fixed_offset_mm: [3.0, 0.0],
            random_radius_mm: 4.0,
            start_height_mm: 1.0,
            hole_estimate_error_mm: [3.0, 4.0],
            success_depth_mm: 10.0,
            max_offset_mm: 10.0,
            max_steps: 5000,
            tare: TareMode::EachEpisode,
            tcs: TcsThresholds::default(),
            step_reward: -0.001,
            descent_reward_per_m: 75.0,
            randomization: Randomization::default(),
            aasm: true,
            aasm_angles_deg: vec![-90.0, -45.0, 0.0, 45.0, 90.0],
            yaw_error_deg: DEFAULT_YAW_ERROR_DEG,
        }
    }
}

impl EnvConfig {
    /// Checks every value: a clear error names the field.
    pub fn validate(&self) -> Result<(), TaskError> {
        let [lo, hi] = self.hole_estimate_error_mm;
        check_all(&[
            (
                "env.random_radius_mm",
                self.random_radius_mm,
                Limit::closed(0.0, 20.0, "mm", "random starts near the hole"),
            ),
            (
                "env.start_height_mm",
                self.start_height_mm,
                Limit::above(0.0, 50.0, "mm", "the peg starts just above the plate"),
            ),
            (
                "env.hole_estimate_error_mm[0]",
                lo,
                Limit::closed(0.0, 20.0, "mm", "an estimate within the camera's view"),
            ),
            (
                "env.hole_estimate_error_mm[1]",
                hi,
                Limit::closed(lo, 20.0, "mm", "the upper end at least the lower"),
            ),
            (
                "env.success_depth_mm",
                self.success_depth_mm,
                Limit::closed(
                    self.start_height_mm + MIN_INSERTION_MM,
                    200.0,
                    "mm",
                    "success must put the peg's bottom at least 1 mm into the hole: \
                     start_height_mm + 1 or more",
                ),
            ),
            (
                "env.max_offset_mm",
                self.max_offset_mm,
                Limit::above(
                    0.0,
                    50.0,
                    "mm",
                    "the zone around the hole an episode stays in",
                ),
            ),
            (
                "env.max_steps",
                f64::from(self.max_steps),
                Limit::closed(1.0, 1e6, "", "an episode's step limit"),
            ),
            (
                "env.step_reward",
                self.step_reward,
                Limit::closed(-1.0, 1.0, "", "r_gen per step (the paper: -0.001)"),
            ),
            (
                "env.descent_reward_per_m",
                self.descent_reward_per_m,
                Limit::closed(0.0, 1e4, "1/m", "r_ext's scale (the paper: 75)"),
            ),
            (
                "env.yaw_error_deg",
                self.yaw_error_deg,
                Limit::closed(
                    0.0,
                    10.0,
                    "deg",
                    "a yaw error the +-z rotations can take out",
                ),
            ),
        ])?;
        check_each(
            "env.fixed_offset_mm",
            &self.fixed_offset_mm,
            Limit::closed(-20.0, 20.0, "mm", "a fixed start near the hole"),
        )?;
        if self.aasm && self.aasm_angles_deg.is_empty() {
            return Err(TaskError::Config {
                field: "env.aasm_angles_deg".into(),
                value: 0.0,
                reason: "is empty while aasm is on: give at least one wrist angle, or set \
                         aasm = false"
                    .into(),
            });
        }
        check_len(
            "env.aasm_angles_deg",
            self.aasm_angles_deg.len(),
            MAX_AASM_ANGLES,
            "AASM renders one view per angle before every episode",
        )?;
        check_each(
            "env.aasm_angles_deg",
            &self.aasm_angles_deg,
            Limit::closed(-360.0, 360.0, "deg", "a wrist turn"),
        )?;
        self.randomization.validate()?;
        self.tcs.validate()
    }
}

/// The most wrist angles AASM may try: each is a rendered view before every episode.
pub const MAX_AASM_ANGLES: usize = 16;

/// The punishing reward of a protective stop ([`Cell::protective_stop`]), which ends the
/// episode aborted: what ten Dangerous readings in a row cost before the TCS aborts.
pub const PROTECTIVE_STOP_PENALTY: f64 = 10.0 * crate::tcs::PENALTY_STILL_DANGEROUS;

/// How far below the plate's top a successful episode puts the peg's bottom at least, mm:
/// `success_depth_mm` counts from the start height, so a depth that does not reach below the
/// plate would count free-air descents as insertions.
pub const MIN_INSERTION_MM: f64 = 1.0;

/// Where the hole is and where the peg sits on the tool, as the task needs them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskGeometry {
    /// Pose of the hole frame in the base frame (the true one, in the simulator; the user's
    /// estimate, on a robot).
    pub base_from_hole: Pose,
    /// CBP on the TCP's z axis.
    pub action: ActionGeometry,
    /// The turns about the tool axis that map the peg and its hole onto themselves (AASM
    /// chooses among them).
    pub symmetry: PegSymmetry,
}

/// What the agent sees.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Observation {
    /// The camera's 100x100 grayscale crop, row-major (`None` for a cell without a camera).
    pub image: Option<Vec<u8>>,
    /// `[x, y, z]` of the TCP relative to the estimated hole centre (metres), then the
    /// rotation vector of the TCP relative to the tool pointing straight down into the hole
    /// (radians), both in the estimated hole frame turned by the wrist turn AASM chose: at
    /// the start the tool's x and y are the frame's, whichever turn AASM took.
    pub pose: [f64; 6],
    /// `[Fx, Fy, Fz, Mx, My, Mz]` of the F/T reading less its value at the start (N, N m),
    /// in the sensor frame. The paper's F is the first five; `Mz` is what a yaw error of a
    /// rectangular peg leaves its trace in (the chamfer turns the peg), and a network takes
    /// it only when its configuration says so (`network.mz_scale`).
    pub wrench: [f64; 6],
}

impl Observation {
    /// The image as the network takes it, `I_nor = 1 - I / 256` (eq. 13).
    pub fn image_normalized(&self) -> Option<Vec<f32>> {
        self.image
            .as_ref()
            .map(|px| px.iter().map(|p| 1.0 - f32::from(*p) / 256.0).collect())
    }
}

/// Side information of a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepInfo {
    /// Level of the step's last reading.
    pub tcs_level: Level,
    /// The step's TCS punishments, summed (`r_pun`).
    pub penalty: f64,
    /// The move was stopped by a Warning.
    pub stopped: bool,
    /// Retreats to the Latest Safe Pose during the step.
    pub retreats: u32,
    /// Ten Dangerous readings in a row ended the episode.
    pub aborted: bool,
    /// The episode ended in success.
    pub success: bool,
    /// Steps taken in this episode, this one included.
    pub steps: u32,
    /// Distance of the peg's bottom centre from the estimated hole centre in the plate's plane,
    /// metres.
    pub offset_m: f64,
    /// Every poll of the step: its level, and whether it was taken while retreating.
    pub polls: Vec<(Level, bool)>,
}

/// The result of a step.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepResult {
    /// Observation after the step.
    pub observation: Observation,
    /// `r_gen + r_ext + r_suc + r_pun`.
    pub reward: f64,
    /// The episode ended by success, failure or TCS abort.
    pub terminated: bool,
    /// The episode hit the step limit.
    pub truncated: bool,
    /// Side information.
    pub info: StepInfo,
}

/// The peg-in-hole task on a cell.
#[derive(Debug)]
pub struct PegInHoleEnv<C: Cell> {
    cell: C,
    cfg: EnvConfig,
    geometry: TaskGeometry,
    tcs: Tcs,
    running: bool,
    steps: u32,
    start: Pose,
    /// The tool pointing straight down into the hole, base frame.
    tool_down: UnitQuaternion<f64>,
    /// The tool pointing down into the estimated hole of the open episode, turned about the
    /// tool axis by its yaw error and by AASM's turn, base frame: the agent's pose is
    /// relative to it.
    estimate_down: UnitQuaternion<f64>,
    /// The open episode's yaw error of the hole estimate about the tool axis, radians.
    yaw_error_rad: f64,
    /// The open episode's AASM turn about the tool axis, radians (0 without AASM).
    aasm_turn_rad: f64,
    /// The symmetry of the open episode's peg (a cell may change its peg per episode).
    symmetry: PegSymmetry,
    start_height_m: f64,
    hole_estimate_in_base: Vector3<f64>,
    f_start: Option<Wrench>,
}

impl PegInHoleEnv<SimCell> {
    /// The task on the built-in simulator.
    pub fn simulated(
        cfg: EnvConfig,
        cell_cfg: &SimCellConfig,
        seed: u64,
    ) -> Result<Self, TaskError> {
        let params = cell_cfg.sim.to_params()?;
        let geometry = TaskGeometry {
            base_from_hole: params.base_from_hole,
            action: ActionGeometry {
                z_peg_m: params.tcp_from_peg.translation_m.z,
            },
            symmetry: params.geometry.symmetry(),
        };
        // Created clear above the hole; reset places it at each episode's start.
        let parked = start_pose(&geometry, [0.0, 0.0], 50e-3);
        let cell = SimCell::new(cell_cfg, parked, seed)?;
        let env = Self::new(cell, cfg, geometry)?;
        // Every peg the episodes may draw must fit this plate: refused now, not at the
        // episode that draws it.
        env.cfg.randomization.check_pegs_fit(&cell_cfg.sim)?;
        Ok(env)
    }
}

/// The TCP pose that puts the peg's bottom centre at `offset_m` from the hole centre and
/// `height_m` above the plate, tool pointing straight down into the hole.
fn start_pose(geometry: &TaskGeometry, offset_m: [f64; 2], height_m: f64) -> Pose {
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI);
    let cbp = Vector3::new(offset_m[0], offset_m[1], height_m);
    // CBP is z_peg along the TCP's z, which points down: the TCP is z_peg above CBP.
    let tcp_in_hole = Pose::new(cbp + Vector3::new(0.0, 0.0, geometry.action.z_peg_m), down);
    geometry.base_from_hole * tcp_in_hole
}

impl<C: Cell> PegInHoleEnv<C> {
    /// The task on `cell`.
    pub fn new(cell: C, cfg: EnvConfig, geometry: TaskGeometry) -> Result<Self, TaskError>
    where
        TaskError: From<C::Error>,
    {
        cfg.validate()?;
        let start = cell.base_from_tcp();
        let tcs = Tcs::new(cfg.tcs, start)?;
        Ok(Self {
            cell,
            cfg,
            geometry,
            tcs,
            running: false,
            steps: 0,
            start,
            tool_down: start_pose(&geometry, [0.0, 0.0], 0.0).rotation,
            estimate_down: start_pose(&geometry, [0.0, 0.0], 0.0).rotation,
            yaw_error_rad: 0.0,
            aasm_turn_rad: 0.0,
            symmetry: geometry.symmetry,
            start_height_m: 0.0,
            hole_estimate_in_base: geometry.base_from_hole.translation_m,
            f_start: None,
        })
    }

    /// The cell.
    pub fn cell(&self) -> &C {
        &self.cell
    }

    /// Gives the cell back (to run it under another configuration).
    pub fn into_cell(self) -> C {
        self.cell
    }

    /// The configuration.
    pub fn config(&self) -> &EnvConfig {
        &self.cfg
    }

    /// Where the hole is and where the peg sits on the tool.
    pub fn geometry(&self) -> &TaskGeometry {
        &self.geometry
    }

    /// The open episode's error of the hole-centre estimate that `P_nor` is relative to: the
    /// estimate minus the hole centre of [`TaskGeometry::base_from_hole`], metres, in the
    /// plate's plane (hole frame). The agent never sees it; a teacher that is told where the
    /// hole is ([`crate::policy::SpiralPolicy::guided`]) does.
    pub fn hole_estimate_error_m(&self) -> [f64; 2] {
        let hole = self.geometry.base_from_hole;
        let e = hole
            .inverse()
            .transform_vector(&(self.hole_estimate_in_base - hole.translation_m));
        let [x, y] = self.in_estimate_axes(e.x, e.y);
        [x, y]
    }

    /// The open episode's yaw error of the hole estimate, radians: the estimated hole frame
    /// turned about the tool axis against the true one, so the peg starts turned by it (zero
    /// for a round peg). With the pose's `rz` (relative to the estimate turned by AASM), the
    /// peg's yaw against the true pocket is `rz + this`, up to AASM's turn, which the pocket's
    /// symmetry maps onto itself. Only a privileged teacher is told it.
    pub fn hole_estimate_yaw_error_rad(&self) -> f64 {
        self.yaw_error_rad
    }

    /// Where the true hole's frame (on a cell, the taught one) is in the frame the pose is
    /// observed in: at the estimate's error back, turned about the hole axis by the yaw error
    /// and AASM's turn (the turn the observed pose's axes carry). For a
    /// recording's simulator truth; the agent never sees it.
    pub fn observed_from_hole(&self) -> Pose {
        let [ex, ey] = self.hole_estimate_error_m();
        let turn = self.yaw_error_rad + self.aasm_turn_rad;
        Pose::new(
            Vector3::new(-ex, -ey, 0.0),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn),
        )
    }

    /// Whether the open episode's peg is round.
    pub fn round_peg(&self) -> bool {
        self.symmetry == PegSymmetry::Round
    }

    /// The open episode's AASM turn of the wrist about the tool axis, radians (0 without
    /// AASM): the frame the pose is observed in is the estimated hole frame turned by it.
    pub fn aasm_turn_rad(&self) -> f64 {
        self.aasm_turn_rad
    }

    /// A hole-frame vector of the plate's plane in the axes the pose is observed in: the
    /// estimated hole frame's, turned by the yaw error and AASM's turn.
    fn in_estimate_axes(&self, x: f64, y: f64) -> [f64; 2] {
        // The tool turned by `yaw` about its own axis (pointing down) turns by `-yaw` about
        // the hole's z; the observed axes are the true ones turned so.
        let turn = self.yaw_error_rad + self.aasm_turn_rad;
        if turn == 0.0 {
            return [x, y];
        }
        let (c, s) = (turn.cos(), turn.sin());
        [c * x - s * y, s * x + c * y]
    }

    /// A random start offset, uniform over the disc of `random_radius_mm` around the hole,
    /// for every peg alike.
    fn random_offset(&self, rng: &mut Rng) -> [f64; 2] {
        let radius = self.cfg.random_radius_mm * 1e-3;
        let r = radius * rng.uniform().sqrt();
        let a = rng.uniform_range(0.0, std::f64::consts::TAU);
        [r * a.cos(), r * a.sin()]
    }

    /// Starts an episode; everything random in it comes from `seed`.
    pub fn reset(&mut self, seed: u64) -> Result<Observation, TaskError>
    where
        TaskError: From<C::Error>,
    {
        // The cell first (its own random stream): it may change the peg for this episode.
        let mut physics = Rng::derive(seed, "randomization");
        self.cell
            .begin_episode(&mut physics, &self.cfg.randomization)?;
        self.symmetry = self.cell.peg_symmetry().unwrap_or(self.geometry.symmetry);
        let round = self.symmetry == PegSymmetry::Round;
        let mut rng = Rng::derive(seed, "episode-start");
        let offset = match self.cfg.start_mode {
            StartMode::Fixed => self.cfg.fixed_offset_mm.map(|v| v * 1e-3),
            StartMode::Random => self.random_offset(&mut rng),
        };
        let [lo, hi] = self.cfg.hole_estimate_error_mm;
        let e = rng.uniform_range(lo, hi.max(lo + f64::EPSILON)) * 1e-3;
        let a = rng.uniform_range(0.0, std::f64::consts::TAU);
        let error_in_hole = Vector3::new(e * a.cos(), e * a.sin(), 0.0);
        let hole = self.geometry.base_from_hole;
        self.hole_estimate_in_base = hole.translation_m + hole.transform_vector(&error_in_hole);
        // A round peg has no yaw to get wrong (and draws nothing for it).
        self.yaw_error_rad = if round {
            0.0
        } else {
            let y = self.cfg.yaw_error_deg.to_radians();
            rng.uniform_range(-y, y)
        };
        self.start = start_pose(&self.geometry, offset, self.cfg.start_height_mm * 1e-3);
        self.estimate_down = self.tool_down;
        self.aasm_turn_rad = 0.0;
        if self.yaw_error_rad != 0.0 {
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.yaw_error_rad);
            self.estimate_down = self.tool_down * turn;
            self.start = Pose::new(self.start.translation_m, self.start.rotation * turn);
        }
        self.cell.go_to_start(&self.start)?;
        if self.cfg.aasm {
            let round_angles: Vec<f64> = self
                .cfg
                .aasm_angles_deg
                .iter()
                .map(|a| a.to_radians())
                .collect();
            let turns = self.symmetry.turns_rad(&round_angles);
            if turns.len() > 1 || turns.first().is_some_and(|a| *a != 0.0) {
                let (turn_rad, start) = self.aasm(&turns)?;
                self.aasm_turn_rad = turn_rad;
                self.start = start;
                let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), turn_rad);
                self.estimate_down *= turn;
            }
        }
        self.start_height_m = self.height_m();
        if self.f_start.is_none() || self.cfg.tare == TareMode::EachEpisode {
            self.f_start = Some(self.cell.read_wrench()?);
        }
        self.tcs.reset(self.start);
        self.steps = 0;
        self.running = true;
        let wrench = self.cell.read_wrench()?;
        self.observe(&wrench)
    }

    /// AASM: the start pose turned about the tool axis by the one of `turns_rad` whose image
    /// shows the most black pixels (ties keep the earlier turn). The TCP ends there; each turn
    /// is a move of the cell's guarded travel to a start. Without a camera, the start is kept
    /// (turn 0).
    fn aasm(&mut self, turns_rad: &[f64]) -> Result<(f64, Pose), TaskError>
    where
        TaskError: From<C::Error>,
    {
        let mut best: Option<(usize, f64, Pose)> = None;
        for &angle in turns_rad {
            let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), angle);
            let pose = Pose::new(self.start.translation_m, self.start.rotation * turn);
            self.cell.go_to_start(&pose)?;
            let Some(image) = self.cell.capture()? else {
                self.cell.go_to_start(&self.start)?;
                return Ok((0.0, self.start));
            };
            let black = image.black_pixels();
            if best.is_none_or(|(b, _, _)| black > b) {
                best = Some((black, angle, pose));
            }
        }
        let (angle, chosen) = best.map_or((0.0, self.start), |(_, a, p)| (a, p));
        self.cell.go_to_start(&chosen)?;
        Ok((angle, chosen))
    }

    fn tared(&self, w: &Wrench) -> Wrench {
        *w - self.f_start.unwrap_or(Wrench::ZERO)
    }

    fn observe(&mut self, wrench: &Wrench) -> Result<Observation, TaskError>
    where
        TaskError: From<C::Error>,
    {
        let image = self.cell.capture()?.map(|img| img.pixels);
        let tcp = self.cell.base_from_tcp();
        let rel = self
            .geometry
            .base_from_hole
            .inverse()
            .transform_vector(&(tcp.translation_m - self.hole_estimate_in_base));
        let [rx, ry] = self.in_estimate_axes(rel.x, rel.y);
        let rot = rotvec_from_rotation(&(self.estimate_down.inverse() * tcp.rotation));
        let f = self.tared(wrench).to_array();
        Ok(Observation {
            image,
            pose: [rx, ry, rel.z, rot.x, rot.y, rot.z],
            wrench: f,
        })
    }

    /// Height of the TCP above the plate (along the hole axis), metres: the paper's `P_z`.
    fn height_m(&self) -> f64 {
        self.above_plate_m(&self.cell.base_from_tcp().translation_m)
    }

    /// Height of a base-frame point above the plate's top (the hole frame's z), metres.
    fn above_plate_m(&self, p_in_base: &Vector3<f64>) -> f64 {
        self.geometry
            .base_from_hole
            .inverse()
            .transform_point(p_in_base)
            .z
    }

    /// CBP (the peg's bottom centre) in the base frame, metres.
    fn cbp_in_base(&self) -> Vector3<f64> {
        self.cell.base_from_tcp().transform_point(&Vector3::new(
            0.0,
            0.0,
            self.geometry.action.z_peg_m,
        ))
    }

    /// Height of CBP (the peg's bottom centre) above the plate's top, metres: negative in the
    /// bore.
    fn bottom_height_m(&self) -> f64 {
        self.above_plate_m(&self.cbp_in_base())
    }

    /// Distance of CBP from the estimated hole centre in the plate's plane, metres.
    fn offset_m(&self) -> f64 {
        let cbp = self.cbp_in_base();
        let rel = self
            .geometry
            .base_from_hole
            .inverse()
            .transform_vector(&(cbp - self.hole_estimate_in_base));
        rel.x.hypot(rel.y)
    }

    /// Takes one of the 33 actions.
    pub fn step(&mut self, action: Action) -> Result<StepResult, TaskError>
    where
        TaskError: From<C::Error>,
    {
        if !self.running {
            return Err(TaskError::NotRunning);
        }
        let z_before = self.height_m();
        let target = target_pose(&self.cell.base_from_tcp(), action, &self.geometry.action);
        let mut info = StepInfo {
            tcs_level: self.tcs.last_state(),
            penalty: 0.0,
            stopped: false,
            retreats: 0,
            aborted: false,
            success: false,
            steps: self.steps + 1,
            offset_m: 0.0,
            polls: Vec::new(),
        };
        let f_start = self.f_start.unwrap_or(Wrench::ZERO);
        let retreat = self.move_judged(&target, f_start, &mut info)?;
        if self.cell.protective_stop() {
            info.aborted = true;
            info.penalty += PROTECTIVE_STOP_PENALTY;
        }
        if retreat {
            self.retreat(f_start, &mut info)?;
        }
        self.steps += 1;
        info.steps = self.steps;
        let z_after = self.height_m();
        let depth = self.start_height_m - z_after;
        info.offset_m = self.offset_m();
        info.success = !info.aborted && depth >= self.cfg.success_depth_mm * 1e-3;
        let failed = info.offset_m > self.cfg.max_offset_mm * 1e-3;
        let terminated = info.success || failed || info.aborted;
        let truncated = !terminated && self.steps >= self.cfg.max_steps;
        // Eq. 3-5.
        let mut reward = self.cfg.step_reward
            + self.cfg.descent_reward_per_m * (z_before - z_after)
            + info.penalty;
        if info.success {
            reward += 1.0 - f64::from(self.steps) / f64::from(self.cfg.max_steps);
        }
        if terminated || truncated {
            self.running = false;
        }
        let wrench = self.cell.read_wrench()?;
        Ok(StepResult {
            observation: self.observe(&wrench)?,
            reward,
            terminated,
            truncated,
            info,
        })
    }

    /// The step's move to `target` under the TCS, every reading judged against the tare
    /// `f_start` into `info`: whether the TCS asked for a retreat.
    fn move_judged(
        &mut self,
        target: &Pose,
        f_start: Wrench,
        info: &mut StepInfo,
    ) -> Result<bool, TaskError>
    where
        TaskError: From<C::Error>,
    {
        let mut retreat = false;
        let tcs = &mut self.tcs;
        self.cell.move_guarded(target, &mut |pose, w| {
            let v = tcs.assess(&(*w - f_start), pose);
            info.penalty += v.penalty;
            info.tcs_level = v.level;
            info.polls.push((v.level, false));
            match v.decision {
                Decision::Continue => PollAction::Continue,
                Decision::Stop => {
                    info.stopped = true;
                    PollAction::Stop
                }
                Decision::Retreat => {
                    retreat = true;
                    PollAction::Stop
                }
                Decision::Abort => {
                    info.aborted = true;
                    PollAction::Stop
                }
            }
        })?;
        Ok(retreat)
    }

    /// The retreat's waypoints to the Latest Safe Pose: up from here along the plate's normal
    /// (the hole frame's z: the taught one on a robot), over to the pose raised as much, down
    /// onto it ([`TcsThresholds::retreat_lift_mm`]). With no lift, or with the peg's bottom (as
    /// commanded) further below the plate's top than the lift (in the bore, where a lift would
    /// pull against a jam; or pressed harder than the lift could relieve), the pose alone.
    fn retreat_path(&self) -> Vec<Pose> {
        let safe = self.tcs.latest_safe_pose();
        let lift_m = self.tcs.thresholds().retreat_lift_mm * 1e-3;
        if lift_m == 0.0 || self.bottom_height_m() < -lift_m {
            return vec![safe];
        }
        let here = self.cell.base_from_tcp();
        let up = self.geometry.base_from_hole.rotation * Vector3::z() * lift_m;
        vec![
            Pose::new(here.translation_m + up, here.rotation),
            Pose::new(safe.translation_m + up, safe.rotation),
            safe,
        ]
    }

    /// Back to the Latest Safe Pose, judged all the way; only an abort interrupts it (and an
    /// abort before it, a protective stop included, skips it).
    fn retreat(&mut self, f_start: Wrench, info: &mut StepInfo) -> Result<(), TaskError>
    where
        TaskError: From<C::Error>,
    {
        if !info.aborted {
            info.retreats += 1;
            for way in self.retreat_path() {
                if info.aborted {
                    break;
                }
                let tcs = &mut self.tcs;
                self.cell.move_guarded(&way, &mut |pose, w| {
                    let v = tcs.assess(&(*w - f_start), pose);
                    info.penalty += v.penalty;
                    info.tcs_level = v.level;
                    info.polls.push((v.level, true));
                    if v.decision == Decision::Abort {
                        info.aborted = true;
                        PollAction::Stop
                    } else {
                        PollAction::Continue
                    }
                })?;
            }
        }
        if self.cell.protective_stop() && !info.aborted {
            // It stopped during the retreat.
            info.aborted = true;
            info.penalty += PROTECTIVE_STOP_PENALTY;
        }
        Ok(())
    }
}
