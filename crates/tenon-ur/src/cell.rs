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

use nalgebra::Vector3;
use tenon_core::image::GrayImage;
use tenon_core::{Pose, Rng, Wrench};
use tenon_rtde::UrError;
use tenon_rtde::robot::{RobotState, UrRobot};
use tenon_sim::camera::{Camera, CameraConfig};
use tenon_sim::{ContactSim, SimConfig};
use tenon_task::cell::{Cell, PollAction, Randomization};

use tenon_camera::RoiCamera;
use tenon_ft::FtSource;

use crate::config::{CameraKind, UrCellConfig};
use crate::error::CellError;
use crate::sources::{open_camera, open_ft};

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
    /// [`UrError::Interrupted`] (as [`CellError::Robot`]).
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

impl UrCell {
    /// Connects to the robot of `cfg` and starts the control program.
    pub fn connect(cfg: &UrCellConfig) -> Result<Self, CellError> {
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
            .map_err(|e| CellError::because("cell file: ft.tcp_from_sensor", e))?;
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
    /// sent stopL within one RTDE package and the move ends with [`UrError::Interrupted`] (as [`CellError::Robot`]).
    pub fn set_interrupt(&mut self, flag: std::sync::Arc<std::sync::atomic::AtomicBool>) {
        self.interrupt = Some(flag);
    }

    fn sim_camera(cfg: &UrCellConfig) -> Result<SimCamera, CellError> {
        let mut sim_cfg = match &cfg.camera.sim_config {
            Some(p) => {
                let text = tenon_core::input::read_input_text(
                    p,
                    "camera.sim_config",
                    tenon_core::input::MAX_CONFIG_BYTES,
                )?;
                SimConfig::from_toml(&text)
                    .map_err(|e| CellError::because(format!("cell file: {}", p.display()), e))?
            }
            None => SimConfig::default(),
        };
        sim_cfg.hole_pose = cfg.task.hole_pose;
        let params = sim_cfg
            .to_params()
            .map_err(|e| CellError::because("cell file: camera scene", e))?;
        let parked = params.base_from_hole
            * Pose::new(
                Vector3::new(0.0, 0.0, 0.1),
                nalgebra::UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI),
            );
        let scene = ContactSim::new(params, parked)
            .map_err(|e| CellError::because("cell file: camera scene", e))?;
        let camera_cfg = CameraConfig {
            appearance: cfg.camera.appearance.clone(),
            ..CameraConfig::default()
        };
        let camera = Camera::new(&camera_cfg, &scene, cfg.camera.seed)
            .map_err(|e| CellError::because("cell file: camera", e))?;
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
    fn reading(&mut self, st: &RobotState) -> Result<Wrench, CellError> {
        match self.ft.as_mut() {
            Some(src) => Ok(src.poll()?.wrench),
            None => Ok(self.wrench_in_sensor(st)),
        }
    }

    fn fresh_state(&mut self) -> Result<RobotState, CellError> {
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
    ) -> Result<Pose, CellError> {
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
                return Err(CellError::Robot(UrError::Interrupted));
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
                return Err(CellError::Robot(UrError::Timeout {
                    what: "a guarded move to finish".into(),
                    after: limit,
                }));
            }
        }
        Ok(self.fresh_state()?.base_from_tcp())
    }

    /// A travel move stopped, as an error, by a force change above the travel limit.
    fn travel(&mut self, target: &Pose) -> Result<(), CellError> {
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
            return Err(CellError::Argument(format!(
                "contact during the travel between episodes: the force changed by {df:.1} N \
                 (limit {limit} N); the robot stopped"
            )));
        }
        Ok(())
    }
}

impl Cell for UrCell {
    type Error = CellError;

    fn base_from_tcp(&self) -> Pose {
        self.last.base_from_tcp()
    }

    fn move_guarded(
        &mut self,
        target: &Pose,
        on_poll: &mut dyn FnMut(&Pose, &Wrench) -> PollAction,
    ) -> Result<Pose, CellError> {
        let speed = self.cfg.motion.speed_mm_s * 1e-3;
        self.watched_move(target, speed, on_poll)
    }

    fn go_to_start(&mut self, base_from_tcp: &Pose) -> Result<(), CellError> {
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

    fn read_wrench(&mut self) -> Result<Wrench, CellError> {
        let st = self.fresh_state()?;
        self.reading(&st)
    }

    fn capture(&mut self) -> Result<Option<GrayImage>, CellError> {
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
            cam.scene.move_tcp(&pose).map_err(|e| {
                CellError::because("invalid argument: camera scene at the robot's pose", e)
            })?;
        }
        Ok(Some(cam.camera.render_roi(&cam.scene)))
    }

    fn full_frame(&self) -> Option<tenon_task::FullFrame> {
        if let Some(cam) = self.real_camera.as_ref() {
            return cam.last_frame().map(|f| tenon_task::FullFrame {
                image: f.image.clone(),
                roi_px: cam.roi_px(),
            });
        }
        // The emulator's rendered camera: a copy draws the frame, so that its noise stream is
        // the one without a recording.
        let cam = self.camera.as_ref()?;
        let mut camera = cam.camera.clone();
        Some(tenon_task::FullFrame {
            image: camera.render_full(&cam.scene),
            roi_px: camera.roi_px(),
        })
    }

    fn crop_rays(&self) -> Option<tenon_core::image::CropRays> {
        // The emulator's rendered camera knows its calibration; a real camera's is not
        // measured yet.
        self.camera.as_ref().and_then(|c| c.camera.crop_rays())
    }

    fn begin_episode(&mut self, _rng: &mut Rng, _r: &Randomization) -> Result<(), CellError> {
        if let Some(cam) = self.camera.as_mut() {
            cam.camera.begin_episode();
        }
        Ok(())
    }
}
