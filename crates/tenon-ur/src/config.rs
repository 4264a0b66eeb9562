//! The cell file (TOML) that describes a UR cell: how to reach the controller, where the hole
//! is, the speeds between episodes, the F/T sensor, the camera, and the task's settings. Every
//! value is checked by [`UrCellConfig::validate`] before the robot is touched.

use std::path::Path;

use serde::{Deserialize, Serialize};
use tenon_core::PegSymmetry;
use tenon_core::check::{Limit, check_all};
use tenon_rtde::UrConfig;
use tenon_sim::config::PoseConfig;
use tenon_task::env::{EnvConfig, TaskGeometry};
use tenon_task::motion::ActionGeometry;

use crate::error::CellError;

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
    /// The peg is round (AASM may turn it by any of its angles). Default true.
    pub round_peg: bool,
    /// For a peg that is not round: how many turns about the tool axis map the peg and its
    /// hole onto themselves, which AASM chooses among (2: a rectangle's half turn; 4: a
    /// square's quarter turns; 1: no turn). 1 to 8; default 2.
    #[serde(default = "default_symmetry_turns")]
    pub peg_symmetry_turns: u32,
}

fn default_symmetry_turns() -> u32 {
    2
}

impl Default for TaskSection {
    fn default() -> Self {
        Self {
            hole_pose: PoseConfig::default(),
            tcp_to_peg_bottom_mm: tenon_sim::config::GraspConfig::default().tcp_to_tip_mm,
            round_peg: true,
            peg_symmetry_turns: default_symmetry_turns(),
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
    /// For `sim`: how the simulated cell looks beyond the smooth default (machining
    /// texture, extra lights, vignetting, a loose mount: docs/simulator.md); off by default.
    #[serde(skip_serializing_if = "tenon_sim::camera::Appearance::is_off")]
    pub appearance: tenon_sim::camera::Appearance,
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
            appearance: tenon_sim::camera::Appearance::default(),
            device: None,
            resolution_px: [640, 480],
            path: None,
            loop_frames: false,
            roi_px: None,
        }
    }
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
    /// The default cell file pointed at a UR emulator (or any controller) at `rtde`,
    /// `dashboard` and `script`, with its hole pose and TCP-to-peg-bottom distance.
    pub fn for_emulator(
        rtde: std::net::SocketAddr,
        dashboard: std::net::SocketAddr,
        script: std::net::SocketAddr,
        hole_pose: PoseConfig,
        tcp_to_peg_bottom_mm: f64,
    ) -> Self {
        let mut c = Self::default();
        c.robot.host = rtde.ip().to_string();
        c.robot.rtde_port = rtde.port();
        c.robot.dashboard_port = dashboard.port();
        c.robot.script_port = script.port();
        c.task.hole_pose = hole_pose;
        c.task.tcp_to_peg_bottom_mm = tcp_to_peg_bottom_mm;
        c
    }

    /// Reads and checks a cell file.
    pub fn load(path: &Path) -> Result<Self, CellError> {
        let text = tenon_core::input::read_input_text(
            path,
            "cell file",
            tenon_core::input::MAX_CONFIG_BYTES,
        )?;
        let mut cfg: UrCellConfig = toml::from_str(&text)
            .map_err(|e| CellError::because(format!("cell file: {}", path.display()), e))?;
        // A file the cell file names is taken from the cell file's folder.
        cfg.camera
            .appearance
            .resolve_relative_to(path.parent().unwrap_or_else(|| Path::new("")));
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), CellError> {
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
                "task.peg_symmetry_turns",
                f64::from(self.task.peg_symmetry_turns),
                Limit::closed(1.0, 8.0, "", "turns that map the peg onto itself"),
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
            return Err(CellError::Config(format!(
                "robot.frequency_hz = {} is below 1 Hz: a guarded move needs a reading every few \
                 milliseconds (0 picks the controller's best)",
                r.frequency_hz
            )));
        }
        let hole = self
            .task
            .hole_pose
            .to_pose()
            .map_err(|e| CellError::because("cell file: task.hole_pose", e))?;
        let hole_mm = hole.translation_m.norm() * 1e3;
        if hole_mm + self.task.tcp_to_peg_bottom_mm > r.reach_mm {
            return Err(CellError::Config(format!(
                "task.hole_pose is {hole_mm:.0} mm from the base, and the TCP sits {} mm above \
                 the peg: out of the robot's reach (robot.reach_mm = {})",
                self.task.tcp_to_peg_bottom_mm, r.reach_mm
            )));
        }
        let no_device = self.ft.device.as_deref().is_none_or(str::is_empty);
        if self.ft.kind == FtKind::Ft300 && no_device {
            return Err(CellError::Config(
                "ft.kind = \"ft300\" needs ft.device, the sensor's serial port (e.g. \
                 \"/dev/ttyUSB0\")"
                    .into(),
            ));
        }
        if self.ft.kind == FtKind::Netft && no_device {
            return Err(CellError::Config(
                "ft.kind = \"netft\" needs ft.device, the box's address (e.g. \"192.168.1.1\")"
                    .into(),
            ));
        }
        if self.robot.host.trim().is_empty() {
            return Err(CellError::Config("robot.host is empty".into()));
        }
        self.ft
            .tcp_from_sensor
            .to_pose()
            .map_err(|e| CellError::because("cell file: ft.tcp_from_sensor", e))?;
        let cam = &self.camera;
        cam.appearance
            .validate()
            .and_then(|()| cam.appearance.check_files())
            .map_err(|e| CellError::because("cell file: camera.appearance", e))?;
        if !cam.appearance.is_off() && cam.kind != CameraKind::Sim {
            return Err(CellError::Config(
                "camera.appearance is the simulated camera's (camera.kind = \"sim\"): a real \
                 camera shows the cell as it is"
                    .into(),
            ));
        }
        if matches!(cam.kind, CameraKind::V4l | CameraKind::Files) {
            match &cam.roi_px {
                Some(q) => tenon_core::image::check_quad(q)
                    .map_err(|e| CellError::because("cell file: camera.roi_px", e))?,
                None => {
                    return Err(CellError::Config(
                        "camera.roi_px is required for a v4l or files camera: the four corners \
                         of the region of interest in the full frame, clockwise from top left \
                         (`tenon camera-check` writes a frame to choose them)"
                            .into(),
                    ));
                }
            }
        }
        if cam.kind == CameraKind::Files && cam.path.is_none() {
            return Err(CellError::Config(
                "camera.kind = \"files\" needs camera.path".into(),
            ));
        }
        if cam.kind == CameraKind::V4l && cam.device.as_deref().is_none_or(str::is_empty) {
            return Err(CellError::Config(
                "camera.kind = \"v4l\" needs camera.device, e.g. \"/dev/video0\"".into(),
            ));
        }
        self.env
            .validate()
            .map_err(|e| CellError::because("cell file: env", e))?;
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
    pub fn geometry(&self) -> Result<TaskGeometry, CellError> {
        Ok(TaskGeometry {
            base_from_hole: self
                .task
                .hole_pose
                .to_pose()
                .map_err(|e| CellError::because("cell file: task.hole_pose", e))?,
            action: ActionGeometry {
                z_peg_m: self.task.tcp_to_peg_bottom_mm * 1e-3,
            },
            symmetry: if self.task.round_peg {
                PegSymmetry::Round
            } else {
                PegSymmetry::Turns(self.task.peg_symmetry_turns)
            },
        })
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
            Err(e) => tenon_core::error::chain(&e),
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

    #[test]
    fn the_simulated_cameras_appearance_is_checked_with_the_file() {
        let ok: UrCellConfig = toml::from_str(
            "[camera]\nkind = \"sim\"\n[camera.appearance]\ntexture = 0.4\nvignetting = 0.2\n",
        )
        .unwrap_or_else(|e| panic!("{e}"));
        ok.validate().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(ok.camera.appearance.texture, 0.4);
        let bad = refused(|c| {
            c.camera.kind = CameraKind::Sim;
            c.camera.appearance.texture = 7.0;
        });
        assert!(bad.contains("camera.appearance.texture"), "{bad}");
        let real = refused(|c| {
            c.camera.kind = CameraKind::Files;
            c.camera.path = Some("frames".into());
            c.camera.roi_px = Some([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]]);
            c.camera.appearance.vignetting = 0.3;
        });
        assert!(real.contains("simulated camera"), "{real}");
    }
}
