//! The task's [`Cell`] on a UR robot, and the cell file that describes one.
//!
//! A guarded move is an asynchronous `moveL` while every RTDE package (one per controller
//! cycle, 2 ms on an e-Series) goes to the TCS as a poll; when the TCS says stop, a `stopL`
//! goes out in the same cycle. The F/T reading is the UR's own `actual_TCP_force`, re-expressed
//! in the sensor frame the TCS thresholds are written for (an external sensor is the F/T
//! issue's).
//!
//! Between episodes, [`Cell::go_to_start`] lifts the tool clear, travels above the next start
//! and descends to it; each of the three moves is guarded by a force limit, so hitting
//! anything on the way stops the robot and is an error.

use std::path::Path;

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tenon_core::check::{Limit, check_all};
use tenon_core::image::GrayImage;
use tenon_core::{Pose, Rng, Wrench};
use tenon_sim::camera::{Camera, CameraConfig};
use tenon_sim::config::PoseConfig;
use tenon_sim::{ContactSim, SimConfig};
use tenon_task::cell::{Cell, PollAction, Randomization};
use tenon_task::env::{EnvConfig, TaskGeometry};
use tenon_task::motion::ActionGeometry;

use tenon_camera::{DirSource, FileSource, FrameSource, RoiCamera};
use tenon_ft::{CalibrationSource, Ft300, Ft300Config, FtSource, NetFt, NetFtConfig};

use crate::error::UrError;
use crate::robot::{RobotState, UrConfig, UrRobot};

/// `[robot]`: how to reach the controller.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RobotSection {
    /// Controller address. Default `127.0.0.1` (the emulator).
    pub host: String,
    /// RTDE port. Default 30004.
    pub rtde_port: u16,
    /// Dashboard port. Default 29999.
    pub dashboard_port: u16,
    /// Script port. Default 30003.
    pub script_port: u16,
    /// RTDE output rate, Hz; 0 picks 500 on an e-Series, 125 on a CB3. Default 0.
    pub frequency_hz: f64,
    /// Use registers 24..47 (when a fieldbus owns 0..23). Default false.
    pub upper_range_registers: bool,
    /// How far the arm reaches from its base, mm: a hole pose farther away is refused before
    /// the robot moves. Default 850 (a UR5e; UR3e 500, UR10e 1300, UR20 1750).
    pub reach_mm: f64,
}

impl Default for RobotSection {
    fn default() -> Self {
        Self {
            host: "127.0.0.1".into(),
            rtde_port: 30004,
            dashboard_port: 29999,
            script_port: 30003,
            frequency_hz: 0.0,
            upper_range_registers: false,
            reach_mm: 850.0,
        }
    }
}

/// `[task]`: where the hole is and how the peg sits on the tool.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TaskSection {
    /// The estimated pose of the hole frame in the base frame (origin at the centre of the
    /// hole's mouth, z out of the plate), from the user's own vision as the paper's RGB-D
    /// step. Default the simulator's hole pose.
    pub hole_pose: PoseConfig,
    /// Distance from the TCP to the peg's bottom centre along the TCP's z, mm. Default 40
    /// (the simulator's grasp).
    pub tcp_to_peg_bottom_mm: f64,
    /// The peg is round (AASM may turn it). Default true.
    pub round_peg: bool,
}

impl Default for TaskSection {
    fn default() -> Self {
        Self {
            hole_pose: PoseConfig::default(),
            tcp_to_peg_bottom_mm: tenon_sim::config::GraspConfig::default().tcp_to_tip_mm,
            round_peg: true,
        }
    }
}

/// `[motion]`: speeds and the between-episode travel.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct MotionSection {
    /// Tool speed of an action's move, mm/s. Default 10 (the simulator's).
    pub speed_mm_s: f64,
    /// Tool acceleration, mm/s^2. Default 500.
    pub accel_mm_s2: f64,
    /// Deceleration of a stop on the TCS's word, mm/s^2. Default 2000 (5 um of travel from
    /// 10 mm/s... 25 um).
    pub stop_decel_mm_s2: f64,
    /// Tool speed of the travel between episodes, mm/s. Default 30.
    pub travel_speed_mm_s: f64,
    /// Lift above the higher of the current and the next start height, mm. Default 15.
    pub clearance_mm: f64,
    /// Force change that stops a travel move, N. Default 15.
    pub travel_force_limit_n: f64,
}

impl Default for MotionSection {
    fn default() -> Self {
        Self {
            speed_mm_s: 10.0,
            accel_mm_s2: 500.0,
            stop_decel_mm_s2: 2000.0,
            travel_speed_mm_s: 30.0,
            clearance_mm: 15.0,
            travel_force_limit_n: 15.0,
        }
    }
}

/// Which F/T source the TCS reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FtKind {
    /// The UR's `actual_TCP_force`.
    Ur,
    /// A Robotiq FT 300 on a serial port (`device`).
    Ft300,
    /// An ATI Net F/T at an address (`device`), over UDP RDT.
    Netft,
}

/// `[ft]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FtSection {
    /// The source. Default `ur`.
    pub kind: FtKind,
    /// Pose of the sensor frame the TCS thresholds are written for, in the TCP frame.
    /// Default the simulator's (60 mm up the tool).
    pub tcp_from_sensor: PoseConfig,
    /// The sensor's device: for `ft300` its serial port (e.g. `/dev/ttyUSB0`), for `netft` the
    /// box's address (e.g. `192.168.1.1`).
    pub device: Option<String>,
    /// `netft`: the RDT port. Default 49152.
    pub rdt_port: u16,
    /// `netft`: the port of the box's web server, which serves the calibration
    /// (`/netftapi2.xml`). Default 80.
    pub http_port: u16,
    /// `netft`: read the calibration from this saved copy of `netftapi2.xml` instead.
    pub calibration_file: Option<std::path::PathBuf>,
    /// Oldest acceptable sample from an external sensor, ms; older is a fault that stops the
    /// motion. Default 20 (two FT 300 periods).
    pub max_age_ms: f64,
}

impl Default for FtSection {
    fn default() -> Self {
        Self {
            kind: FtKind::Ur,
            tcp_from_sensor: tenon_sim::FtSensorConfig::default().tcp_from_sensor,
            device: None,
            rdt_port: 49152,
            http_port: 80,
            calibration_file: None,
            max_age_ms: 20.0,
        }
    }
}

/// Which camera gives the agent's image.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraKind {
    /// No camera (the spiral baseline needs none; AASM is skipped).
    None,
    /// The simulator's renderer, at the TCP pose the robot reports: for the emulator.
    Sim,
    /// A V4L2 device (`device`), in a build with the `v4l` feature.
    V4l,
    /// An image file, or a folder of them in name order (`path`): a fixed scene, a recording.
    Files,
}

/// `[camera]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// The source. Default `none`.
    pub kind: CameraKind,
    /// For `sim`: the scene (peg, hole, grasp) as a simulator config file; default the
    /// built-in one with `task.hole_pose`.
    pub sim_config: Option<std::path::PathBuf>,
    /// For `sim`: seed of the renderer's noise. Default 0.
    pub seed: u64,
    /// For `v4l`: the device, e.g. `/dev/video0`.
    pub device: Option<String>,
    /// For `v4l`: the frame size asked for, pixels. Default `[640, 480]`.
    pub resolution_px: [u32; 2],
    /// For `files`: an image (`.png`, `.pgm`, `.ppm`) or a folder of them.
    pub path: Option<std::path::PathBuf>,
    /// For `files` with a folder: start over after the last image. Default false (the run
    /// ends with an error when the recording does).
    pub loop_frames: bool,
    /// For `v4l` and `files`: the four corners of the region of interest in the full frame,
    /// clockwise from top left, pixels; the agent sees this quad resampled to 100x100.
    pub roi_px: Option<[[f64; 2]; 4]>,
}

impl Default for CameraSection {
    fn default() -> Self {
        Self {
            kind: CameraKind::None,
            sim_config: None,
            seed: 0,
            device: None,
            resolution_px: [640, 480],
            path: None,
            loop_frames: false,
            roi_px: None,
        }
    }
}

/// Opens the frame source of `cfg` (`v4l` or `files`), uncropped; `None` for the other kinds.
pub fn open_frame_source(
    cfg: &CameraSection,
) -> Result<Option<Box<dyn FrameSource + Send>>, UrError> {
    Ok(Some(match cfg.kind {
        CameraKind::None | CameraKind::Sim => return Ok(None),
        CameraKind::Files => {
            let path = cfg.path.as_ref().ok_or_else(|| {
                UrError::Config("camera.kind = \"files\" needs camera.path".into())
            })?;
            if path.is_dir() {
                Box::new(DirSource::open(path, cfg.loop_frames)?)
            } else {
                Box::new(FileSource::open(path)?)
            }
        }
        CameraKind::V4l => open_v4l(cfg)?,
    }))
}

/// Opens the real camera of `cfg` (`v4l` or `files`) with its region of interest; `None` for
/// the other kinds.
pub fn open_camera(cfg: &CameraSection) -> Result<Option<RoiCamera>, UrError> {
    let Some(source) = open_frame_source(cfg)? else {
        return Ok(None);
    };
    let roi = cfg.roi_px.ok_or_else(|| {
        UrError::Config(
            "camera.roi_px is required for a real camera: the four corners of the region of \
             interest in the full frame (`tenon camera-check` writes a frame to choose them)"
                .into(),
        )
    })?;
    Ok(Some(RoiCamera::new(source, roi)?))
}

#[cfg(feature = "v4l")]
fn open_v4l(cfg: &CameraSection) -> Result<Box<dyn FrameSource + Send>, UrError> {
    let device = cfg
        .device
        .as_deref()
        .ok_or_else(|| UrError::Config("camera.kind = \"v4l\" needs camera.device".into()))?;
    let [w, h] = cfg.resolution_px;
    Ok(Box::new(tenon_camera::v4l_source::V4lSource::open(
        device, w, h,
    )?))
}

#[cfg(not(feature = "v4l"))]
fn open_v4l(_cfg: &CameraSection) -> Result<Box<dyn FrameSource + Send>, UrError> {
    Err(UrError::Config(
        "camera.kind = \"v4l\": this tenon was built without V4L2 support; build it with \
         `--features v4l` (needs libclang-dev)"
            .into(),
    ))
}

/// A cell file (TOML).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct UrCellConfig {
    /// The controller.
    pub robot: RobotSection,
    /// The hole and the peg.
    pub task: TaskSection,
    /// Speeds and travel.
    pub motion: MotionSection,
    /// The F/T source.
    pub ft: FtSection,
    /// The camera.
    pub camera: CameraSection,
    /// The task settings (start mode, start height, TCS thresholds...), as in a training
    /// config's `[env]`.
    pub env: EnvConfig,
}

impl UrCellConfig {
    /// Reads and checks a cell file.
    pub fn load(path: &Path) -> Result<Self, UrError> {
        let text = std::fs::read_to_string(path).map_err(|source| UrError::Io {
            context: format!("reading cell file {}", path.display()),
            source,
        })?;
        let cfg: UrCellConfig = toml::from_str(&text)
            .map_err(|e| UrError::Config(format!("{}: {e}", path.display())))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), UrError> {
        let (m, r) = (&self.motion, &self.robot);
        check_all(&[
            (
                "motion.speed_mm_s",
                m.speed_mm_s,
                Limit::closed(
                    0.1,
                    250.0,
                    "mm/s",
                    "slower never arrives; faster is no contact task",
                ),
            ),
            (
                "motion.accel_mm_s2",
                m.accel_mm_s2,
                Limit::closed(1.0, 1e4, "mm/s^2", "the UR's tool acceleration range"),
            ),
            (
                "motion.stop_decel_mm_s2",
                m.stop_decel_mm_s2,
                Limit::closed(10.0, 1e4, "mm/s^2", "a stop must stop within millimetres"),
            ),
            (
                "motion.travel_speed_mm_s",
                m.travel_speed_mm_s,
                Limit::closed(1.0, 250.0, "mm/s", "travel between episodes near the work"),
            ),
            (
                "motion.clearance_mm",
                m.clearance_mm,
                Limit::above(0.0, 200.0, "mm", "a lift above the plate between episodes"),
            ),
            (
                "motion.travel_force_limit_n",
                m.travel_force_limit_n,
                Limit::above(
                    0.0,
                    150.0,
                    "N",
                    "a travel contact stops below the UR's force limit",
                ),
            ),
            (
                "task.tcp_to_peg_bottom_mm",
                self.task.tcp_to_peg_bottom_mm,
                Limit::above(0.0, 1000.0, "mm", "a tool within a metre of the flange"),
            ),
            (
                "ft.max_age_ms",
                self.ft.max_age_ms,
                Limit::closed(
                    1.0,
                    1000.0,
                    "ms",
                    "older readings cannot guard a moving peg",
                ),
            ),
            (
                "robot.frequency_hz",
                r.frequency_hz,
                Limit::closed(
                    0.0,
                    500.0,
                    "Hz",
                    "0 = the controller's best; RTDE streams up to 500 Hz",
                ),
            ),
            (
                "robot.reach_mm",
                r.reach_mm,
                Limit::closed(
                    100.0,
                    2000.0,
                    "mm",
                    "UR arms reach 500 (UR3e) to 1750 mm (UR20)",
                ),
            ),
        ])?;
        if r.frequency_hz > 0.0 && r.frequency_hz < 1.0 {
            return Err(UrError::Config(format!(
                "robot.frequency_hz = {} is below 1 Hz: a guarded move needs a reading every few \
                 milliseconds (0 picks the controller's best)",
                r.frequency_hz
            )));
        }
        let hole = self
            .task
            .hole_pose
            .to_pose()
            .map_err(|e| UrError::Config(format!("task.hole_pose: {e}")))?;
        let hole_mm = hole.translation_m.norm() * 1e3;
        if hole_mm + self.task.tcp_to_peg_bottom_mm > r.reach_mm {
            return Err(UrError::Config(format!(
                "task.hole_pose is {hole_mm:.0} mm from the base, and the TCP sits {} mm above \
                 the peg: out of the robot's reach (robot.reach_mm = {})",
                self.task.tcp_to_peg_bottom_mm, r.reach_mm
            )));
        }
        let no_device = self.ft.device.as_deref().is_none_or(str::is_empty);
        if self.ft.kind == FtKind::Ft300 && no_device {
            return Err(UrError::Config(
                "ft.kind = \"ft300\" needs ft.device, the sensor's serial port (e.g. \
                 \"/dev/ttyUSB0\")"
                    .into(),
            ));
        }
        if self.ft.kind == FtKind::Netft && no_device {
            return Err(UrError::Config(
                "ft.kind = \"netft\" needs ft.device, the box's address (e.g. \"192.168.1.1\")"
                    .into(),
            ));
        }
        if self.robot.host.trim().is_empty() {
            return Err(UrError::Config("robot.host is empty".into()));
        }
        self.ft
            .tcp_from_sensor
            .to_pose()
            .map_err(|e| UrError::Config(format!("ft.tcp_from_sensor: {e}")))?;
        let cam = &self.camera;
        if matches!(cam.kind, CameraKind::V4l | CameraKind::Files) {
            match &cam.roi_px {
                Some(q) => tenon_core::image::check_quad(q)
                    .map_err(|e| UrError::Config(format!("camera.roi_px: {e}")))?,
                None => {
                    return Err(UrError::Config(
                        "camera.roi_px is required for a v4l or files camera: the four corners \
                         of the region of interest in the full frame, clockwise from top left \
                         (`tenon camera-check` writes a frame to choose them)"
                            .into(),
                    ));
                }
            }
        }
        if cam.kind == CameraKind::Files && cam.path.is_none() {
            return Err(UrError::Config(
                "camera.kind = \"files\" needs camera.path".into(),
            ));
        }
        if cam.kind == CameraKind::V4l && cam.device.as_deref().is_none_or(str::is_empty) {
            return Err(UrError::Config(
                "camera.kind = \"v4l\" needs camera.device, e.g. \"/dev/video0\"".into(),
            ));
        }
        self.env
            .validate()
            .map_err(|e| UrError::Config(format!("env: {e}")))?;
        Ok(())
    }

    /// The robot connection settings.
    pub fn ur_config(&self) -> UrConfig {
        let r = &self.robot;
        let mut c = UrConfig::new(&r.host);
        c.rtde_port = r.rtde_port;
        c.dashboard_port = r.dashboard_port;
        c.script_port = r.script_port;
        c.frequency_hz = (r.frequency_hz > 0.0).then_some(r.frequency_hz);
        c.upper_range_registers = r.upper_range_registers;
        c
    }

    /// The task geometry: the estimated hole, the peg on the tool.
    pub fn geometry(&self) -> Result<TaskGeometry, UrError> {
        Ok(TaskGeometry {
            base_from_hole: self
                .task
                .hole_pose
                .to_pose()
                .map_err(|e| UrError::Config(format!("task.hole_pose: {e}")))?,
            action: ActionGeometry {
                z_peg_m: self.task.tcp_to_peg_bottom_mm * 1e-3,
            },
            round_peg: self.task.round_peg,
        })
    }
}

/// The simulator's camera, rendering the scene at the pose the robot reports.
#[derive(Debug)]
struct SimCamera {
    scene: ContactSim,
    camera: Camera,
}

/// A UR robot as the task's cell.
pub struct UrCell {
    robot: UrRobot,
    cfg: UrCellConfig,
    sensor_from_tcp: Pose,
    camera: Option<SimCamera>,
    /// A real camera (V4L2 or files) with its region of interest.
    real_camera: Option<RoiCamera>,
    /// An external F/T sensor; `None` reads the UR's own.
    ft: Option<Box<dyn FtSource + Send>>,
    last: RobotState,
    /// Set by Ctrl-C: a guarded move in progress sends stopL and ends with
    /// [`UrError::Interrupted`].
    interrupt: Option<std::sync::Arc<std::sync::atomic::AtomicBool>>,
}

impl std::fmt::Debug for UrCell {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("UrCell")
            .field("robot", &self.robot)
            .field("ft", &self.ft.as_ref().map(|s| s.describe()))
            .finish_non_exhaustive()
    }
}

/// Opens the external F/T sensor of `cfg`, if it names one.
pub fn open_ft(cfg: &FtSection) -> Result<Option<Box<dyn FtSource + Send>>, UrError> {
    let max_age = std::time::Duration::from_secs_f64(cfg.max_age_ms * 1e-3);
    match cfg.kind {
        FtKind::Ur => Ok(None),
        FtKind::Ft300 => {
            let device = cfg.device.as_deref().unwrap_or_default();
            let ft = Ft300::open(
                device,
                Ft300Config {
                    max_age,
                    ..Ft300Config::default()
                },
            )?;
            tracing::info!("{}", ft.describe());
            Ok(Some(Box::new(ft)))
        }
        FtKind::Netft => {
            let mut c = NetFtConfig::new(cfg.device.as_deref().unwrap_or_default());
            c.rdt_port = cfg.rdt_port;
            c.calibration = match &cfg.calibration_file {
                Some(p) => CalibrationSource::File(p.clone()),
                None => CalibrationSource::Http {
                    port: cfg.http_port,
                },
            };
            c.max_age = Some(max_age);
            let ft = NetFt::open(&c)?;
            tracing::info!("{}", ft.describe());
            Ok(Some(Box::new(ft)))
        }
    }
}

impl UrCell {
    /// Connects to the robot of `cfg` and starts the control program.
    pub fn connect(cfg: &UrCellConfig) -> Result<Self, UrError> {
        cfg.validate()?;
        let camera = match cfg.camera.kind {
            CameraKind::None | CameraKind::V4l | CameraKind::Files => None,
            CameraKind::Sim => Some(Self::sim_camera(cfg)?),
        };
        // The sensors first: a missing device should fail before the robot is touched.
        let ft = open_ft(&cfg.ft)?;
        let real_camera = open_camera(&cfg.camera)?;
        let mut robot = UrRobot::connect(&cfg.ur_config())?;
        let last = robot.state()?;
        let tcp_from_sensor = cfg
            .ft
            .tcp_from_sensor
            .to_pose()
            .map_err(|e| UrError::Config(format!("ft.tcp_from_sensor: {e}")))?;
        Ok(Self {
            robot,
            cfg: cfg.clone(),
            sensor_from_tcp: tcp_from_sensor.inverse(),
            camera,
            real_camera,
            ft,
            last,
            interrupt: None,
        })
    }

    /// Gives the cell a flag (a Ctrl-C handler's) that stops a guarded move: the robot is
    /// sent stopL within one RTDE package and the move ends with [`UrError::Interrupted`].
    pub fn set_interrupt(&mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn sim_camera(cfg: &UrCellConfig) -> Result<SimCamera, UrError> {
        let mut sim_cfg = match &cfg.camera.sim_config {
            Some(p) => {
                let text = std::fs::read_to_string(p).map_err(|source| UrError::Io {
                    context: format!("reading camera.sim_config {}", p.display()),
                    source,
                })?;
                SimConfig::from_toml(&text)
                    .map_err(|e| UrError::Config(format!("{}: {e}", p.display())))?
            }
            None => SimConfig::default(),
        };
        sim_cfg.hole_pose = cfg.task.hole_pose;
        let params = sim_cfg
            .to_params()
            .map_err(|e| UrError::Config(format!("camera scene: {e}")))?;
        let parked = params.base_from_hole
            * Pose::new(
                Vector3::new(0.0, 0.0, 0.1),
                nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            );
        let scene = ContactSim::new(params, parked)
            .map_err(|e| UrError::Config(format!("camera scene: {e}")))?;
        let camera = Camera::new(&CameraConfig::default(), &scene, cfg.camera.seed)
            .map_err(|e| UrError::Config(format!("camera: {e}")))?;
        Ok(SimCamera { scene, camera })
    }

    /// The robot.
    pub fn robot(&mut self) -> &mut UrRobot {
        &mut self.robot
    }

    /// The configuration.
    pub fn config(&self) -> &UrCellConfig {
        &self.cfg
    }

    /// The wrench of a state in the sensor frame: `actual_TCP_force` is about the TCP with
    /// base-frame axes.
    fn wrench_in_sensor(&self, st: &RobotState) -> Wrench {
        let base_from_tcp = st.base_from_tcp();
        let w = Wrench::from_array(st.actual_tcp_force);
        let r_inv = base_from_tcp.rotation.inverse();
        let in_tcp = Wrench::new(r_inv * w.force_n, r_inv * w.torque_nm);
        in_tcp.transformed(&self.sensor_from_tcp)
    }

    /// The reading the TCS judges: the external sensor's newest sample (a stale one is an
    /// error), or the UR's own wrench in the sensor frame.
    fn reading(&mut self, st: &RobotState) -> Result<Wrench, UrError> {
        match self.ft.as_mut() {
            Some(src) => Ok(src.poll()?.wrench),
            None => Ok(self.wrench_in_sensor(st)),
        }
    }

    fn fresh_state(&mut self) -> Result<RobotState, UrError> {
        let st = self.robot.state()?;
        st.check_safety()?;
        self.last = st.clone();
        Ok(st)
    }

    /// One asynchronous moveL watched cycle by cycle; `on_poll` may stop it.
    fn watched_move(
        &mut self,
        target: &Pose,
        speed_m_s: f64,
        on_poll: &mut dyn FnMut(&Pose, &Wrench) -> PollAction,
    ) -> Result<Pose, UrError> {
        let m = &self.cfg.motion;
        let accel = m.accel_mm_s2 * 1e-3;
        let decel = m.stop_decel_mm_s2 * 1e-3;
        let start = self.last.base_from_tcp();
        let (lin, ang) = start.distance_to(target);
        // Generous: the move's nominal time twice over, plus two seconds.
        let nominal_s = lin / speed_m_s + ang / (speed_m_s * 10.0) + speed_m_s / accel;
        // Validated speeds and reach bound this to minutes; the clamp keeps it a Duration.
        let limit = std::time::Duration::from_secs_f64((2.0 * nominal_s + 2.0).clamp(2.0, 3600.0));
        let deadline = std::time::Instant::now() + limit;
        self.robot.move_l(target, speed_m_s, accel, true)?;
        let mut seen_running = false;
        loop {
            let st = self.robot.next_state()?;
            // Alive: the program stops the move if these stop coming.
            self.robot.kick()?;
            st.check_safety()?;
            self.last = st.clone();
            let pose = st.base_from_tcp();
            let wrench = match self.reading(&st) {
                Ok(w) => w,
                Err(e) => {
                    // No trustworthy reading: the TCS cannot guard this motion. Stop.
                    self.robot.stop_l(decel, false)?;
                    return Err(e);
                }
            };
            if self
                .interrupt
                .as_ref()
                .is_some_and(|f| f.load(std::sync::atomic::Ordering::Relaxed))
            {
                self.robot.stop_l(decel, false)?;
                return Err(UrError::Interrupted);
            }
            if on_poll(&pose, &wrench) == PollAction::Stop {
                self.robot.stop_l(decel, false)?;
                break;
            }
            let running = st.async_running();
            seen_running |= running;
            let (dl, da) = pose.distance_to(target);
            if !running && (seen_running || (dl < 1e-6 && da < 1e-5)) {
                break;
            }
            if std::time::Instant::now() > deadline {
                self.robot.stop_l(decel, false)?;
                return Err(UrError::Timeout {
                    what: "a guarded move to finish".into(),
                    after: limit,
                });
            }
        }
        Ok(self.fresh_state()?.base_from_tcp())
    }

    /// A travel move stopped, as an error, by a force change above the travel limit.
    fn travel(&mut self, target: &Pose) -> Result<(), UrError> {
        let limit = self.cfg.motion.travel_force_limit_n;
        let speed = self.cfg.motion.travel_speed_mm_s * 1e-3;
        let st = self.fresh_state()?;
        let before = self.reading(&st)?;
        let mut hit = None;
        let mut guard = |_: &Pose, w: &Wrench| {
            let df = (w.force_n - before.force_n).norm();
            if df > limit {
                hit = Some(df);
                PollAction::Stop
            } else {
                PollAction::Continue
            }
        };
        self.watched_move(target, speed, &mut guard)?;
        if let Some(df) = hit {
            return Err(UrError::Argument(format!(
                "contact during the travel between episodes: the force changed by {df:.1} N \
                 (limit {limit} N); the robot stopped"
            )));
        }
        Ok(())
    }
}

impl Cell for UrCell {
    type Error = UrError;

    fn base_from_tcp(&self) -> Pose {
        self.last.base_from_tcp()
    }

    fn move_guarded(
        &mut self,
        target: &Pose,
        on_poll: &mut dyn FnMut(&Pose, &Wrench) -> PollAction,
    ) -> Result<Pose, UrError> {
        let speed = self.cfg.motion.speed_mm_s * 1e-3;
        self.watched_move(target, speed, on_poll)
    }

    fn go_to_start(&mut self, base_from_tcp: &Pose) -> Result<(), UrError> {
        let now = self.fresh_state()?.base_from_tcp();
        if (now.translation_m - base_from_tcp.translation_m).norm() < 1e-4 {
            // Only the wrist turns (AASM): one move in place.
            return self.travel(base_from_tcp);
        }
        let clear_z = now.translation_m.z.max(base_from_tcp.translation_m.z)
            + self.cfg.motion.clearance_mm * 1e-3;
        let mut up = now;
        up.translation_m.z = clear_z;
        self.travel(&up)?;
        let mut above = *base_from_tcp;
        above.translation_m.z = clear_z;
        self.travel(&above)?;
        self.travel(base_from_tcp)
    }

    fn read_wrench(&mut self) -> Result<Wrench, UrError> {
        let st = self.fresh_state()?;
        self.reading(&st)
    }

    fn capture(&mut self) -> Result<Option<GrayImage>, UrError> {
        if let Some(cam) = self.real_camera.as_mut() {
            return Ok(Some(cam.capture()?));
        }
        let pose = self.last.base_from_tcp();
        let Some(cam) = self.camera.as_mut() else {
            return Ok(None);
        };
        // Clear of the plate the scene jumps to the pose; in contact it follows it with the
        // contact solve, so the peg sits where the contact puts it.
        if cam.scene.teleport(pose).is_err() {
            cam.scene
                .move_tcp(&pose)
                .map_err(|e| UrError::Argument(format!("camera scene at the robot's pose: {e}")))?;
        }
        Ok(Some(cam.camera.render_roi(&cam.scene)))
    }

    fn begin_episode(&mut self, _rng: &mut Rng, _r: &Randomization) -> Result<(), UrError> {
        if let Some(cam) = self.camera.as_mut() {
            cam.camera.begin_episode();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn refused(edit: impl FnOnce(&mut UrCellConfig)) -> String {
        let mut c = UrCellConfig::default();
        edit(&mut c);
        match c.validate() {
            Ok(()) => panic!("accepted: {c:?}"),
            Err(e) => e.to_string(),
        }
    }

    /// Issue 17 items 2, 3 and 8: values that passed validation and then panicked or
    /// travelled, now refused before the robot is touched.
    #[test]
    fn absurd_cell_values_are_refused_with_the_field_named() {
        UrCellConfig::default()
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let e = refused(|c| c.motion.speed_mm_s = 1e-300);
        assert!(e.contains("motion.speed_mm_s = 1e-300"), "{e}");
        let e = refused(|c| c.motion.accel_mm_s2 = 1e-300);
        assert!(e.contains("motion.accel_mm_s2"), "{e}");
        let e = refused(|c| c.task.tcp_to_peg_bottom_mm = 1e300);
        assert!(e.contains("task.tcp_to_peg_bottom_mm"), "{e}");
        let e = refused(|c| c.task.hole_pose.position_mm = [1e200, 0.0, 0.0]);
        assert!(e.contains("position_mm"), "{e}");
        let e = refused(|c| c.task.hole_pose.position_mm = [5000.0, 0.0, 0.0]);
        assert!(e.contains("out of the robot's reach"), "{e}");
        let e = refused(|c| c.robot.frequency_hz = 1e-300);
        assert!(e.contains("robot.frequency_hz"), "{e}");
        let e = refused(|c| c.robot.frequency_hz = 0.001);
        assert!(e.contains("below 1 Hz"), "{e}");
        let e = refused(|c| c.env.start_height_mm = 30.0);
        assert!(e.contains("success_depth_mm"), "{e}");
    }
}
