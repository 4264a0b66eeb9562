//! The interface a robot cell implements for the task, and the simulator's cell.
//!
//! A cell moves the TCP along straight lines while reading its F/T sensor, as a robot polls its
//! sensor during motion, and lets the caller stop the motion after any reading: that is how the
//! TCS guards every move. The simulator's cell ([`SimCell`]) runs the contact simulator and the
//! F/T sensor model; the UR cell (its own issue) does the same over RTDE.

use tenon_core::{Pose, Wrench};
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
pub trait Cell {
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
}

impl Default for SimCellConfig {
    fn default() -> Self {
        Self {
            sim: SimConfig::default(),
            sensor: FtSensorConfig::default(),
            poll_rate_hz: 100.0,
        }
    }
}

/// The simulator as a cell: a [`ContactSim`] and an [`FtSensor`] polled at a fixed rate.
#[derive(Debug, Clone)]
pub struct SimCell {
    sim: ContactSim,
    sensor: FtSensor,
    poll_linear_m: f64,
    poll_angular_rad: f64,
}

impl SimCell {
    /// A cell with the TCP at `base_from_tcp` (clear of contact); the sensor's draws come
    /// from `seed`.
    pub fn new(cfg: &SimCellConfig, base_from_tcp: Pose, seed: u64) -> Result<Self, SimError> {
        let params = cfg.sim.to_params()?;
        if !(cfg.poll_rate_hz.is_finite() && cfg.poll_rate_hz > 0.0) {
            return Err(SimError::Config {
                field: "cell.poll_rate_hz".into(),
                value: cfg.poll_rate_hz,
                reason: "must be a finite number > 0".into(),
            });
        }
        // One poll per sensor period at the configured TCP speeds.
        let poll_linear_m = params.linear_speed_m_s / cfg.poll_rate_hz;
        let poll_angular_rad = params.angular_speed_rad_s / cfg.poll_rate_hz;
        let sim = ContactSim::new(params, base_from_tcp)?;
        let sensor = FtSensor::new(&cfg.sensor, seed)?;
        Ok(Self {
            sim,
            sensor,
            poll_linear_m,
            poll_angular_rad,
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
            let report = self.sim.move_tcp(&pose)?;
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
}
