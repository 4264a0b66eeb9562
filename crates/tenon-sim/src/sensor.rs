//! Model of a six-axis force/torque sensor mounted between the robot's wrist and the gripper.
//!
//! The reading is the external wrench on everything beyond the sensor (the peg's contact wrench
//! plus the tool's weight), expressed in the sensor frame about its origin, as a UR or Robotiq
//! FT 300 reports it: pressing the peg down onto the plate gives a negative Fz when the sensor's
//! z axis points down the tool. On top of the true wrench the model adds a per-instance bias, a
//! slow random-walk drift and white noise, then a first-order low-pass filter; [`FtSensor::tare`]
//! zeroes the output at the current value, as a software zero on the real sensor does. All draws
//! come from one seeded [`Rng`], so a seed fixes every reading.

use nalgebra::Vector3;
use serde::{Deserialize, Serialize};
use tenon_core::{Pose, Rng, Wrench};

use crate::config::PoseConfig;
use crate::error::SimError;
use crate::sim::ContactSim;

/// Standard gravity, m/s^2.
const GRAVITY_M_S2: f64 = 9.80665;

/// Sensor model settings. Defaults are of the order of a Robotiq FT 300's datasheet (noise
/// 0.1 N / 0.005 N m before filtering at 100 Hz) with a moderate bias and drift.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FtSensorConfig {
    /// Pose of the sensor frame in the TCP frame. Default: 60 mm up the tool from the TCP
    /// (`[0, 0, -60]`, TCP z points down the tool), axes parallel to the TCP's.
    pub tcp_from_sensor: PoseConfig,
    /// White-noise standard deviation per force axis, N. Default 0.05.
    pub noise_force_n: f64,
    /// White-noise standard deviation per moment axis, N m. Default 0.002.
    pub noise_torque_nm: f64,
    /// Standard deviation of the constant per-instance bias per force axis, N. Default 0.5.
    pub bias_force_n: f64,
    /// Standard deviation of the bias per moment axis, N m. Default 0.02.
    pub bias_torque_nm: f64,
    /// Random-walk drift of each force axis, N per sqrt(s). Default 0.002.
    pub drift_force_n_per_sqrt_s: f64,
    /// Random-walk drift of each moment axis, N m per sqrt(s). Default 1e-4.
    pub drift_torque_nm_per_sqrt_s: f64,
    /// Cut-off of the first-order low-pass filter, Hz; 0 turns the filter off. Default 30.
    pub cutoff_hz: f64,
    /// Mass of everything beyond the sensor (gripper and peg), kg. Default 0.
    pub tool_mass_kg: f64,
    /// Centre of mass of that tool in the sensor frame, mm. Default `[0, 0, 50]`.
    pub tool_com_mm: [f64; 3],
}

impl Default for FtSensorConfig {
    fn default() -> Self {
        Self {
            tcp_from_sensor: PoseConfig {
                position_mm: [0.0, 0.0, -60.0],
                rpy_deg: [0.0; 3],
            },
            noise_force_n: 0.05,
            noise_torque_nm: 0.002,
            bias_force_n: 0.5,
            bias_torque_nm: 0.02,
            drift_force_n_per_sqrt_s: 0.002,
            drift_torque_nm_per_sqrt_s: 1e-4,
            cutoff_hz: 30.0,
            tool_mass_kg: 0.0,
            tool_com_mm: [0.0, 0.0, 50.0],
        }
    }
}

impl FtSensorConfig {
    /// An ideal sensor: no noise, bias, drift, filter or tool weight.
    pub fn ideal() -> Self {
        Self {
            noise_force_n: 0.0,
            noise_torque_nm: 0.0,
            bias_force_n: 0.0,
            bias_torque_nm: 0.0,
            drift_force_n_per_sqrt_s: 0.0,
            drift_torque_nm_per_sqrt_s: 0.0,
            cutoff_hz: 0.0,
            tool_mass_kg: 0.0,
            ..Self::default()
        }
    }
}

/// A seeded F/T sensor model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FtSensor {
    tcp_from_sensor: Pose,
    cfg: FtSensorConfig,
    rng: Rng,
    bias: [f64; 6],
    drift: [f64; 6],
    filtered: Option<[f64; 6]>,
    tare: [f64; 6],
}

fn non_negative(field: &str, v: f64) -> Result<f64, SimError> {
    Ok(
        tenon_core::check::Limit::closed(0.0, 1e6, "", "a sensor model's magnitude, 0 for none")
            .check(field, v)?,
    )
}

impl FtSensor {
    /// A sensor whose bias, drift and noise all come from `seed`.
    pub fn new(cfg: &FtSensorConfig, seed: u64) -> Result<Self, SimError> {
        non_negative("sensor.noise_force_n", cfg.noise_force_n)?;
        non_negative("sensor.noise_torque_nm", cfg.noise_torque_nm)?;
        non_negative("sensor.bias_force_n", cfg.bias_force_n)?;
        non_negative("sensor.bias_torque_nm", cfg.bias_torque_nm)?;
        non_negative(
            "sensor.drift_force_n_per_sqrt_s",
            cfg.drift_force_n_per_sqrt_s,
        )?;
        non_negative(
            "sensor.drift_torque_nm_per_sqrt_s",
            cfg.drift_torque_nm_per_sqrt_s,
        )?;
        non_negative("sensor.cutoff_hz", cfg.cutoff_hz)?;
        non_negative("sensor.tool_mass_kg", cfg.tool_mass_kg)?;
        for v in cfg.tool_com_mm {
            non_negative("sensor.tool_com_mm (absolute value)", v.abs())?;
        }
        let mut rng = Rng::derive(seed, "ft-sensor");
        let mut bias = [0.0; 6];
        for (i, b) in bias.iter_mut().enumerate() {
            let s = if i < 3 {
                cfg.bias_force_n
            } else {
                cfg.bias_torque_nm
            };
            *b = rng.gaussian(0.0, s);
        }
        Ok(Self {
            tcp_from_sensor: cfg.tcp_from_sensor.to_pose()?,
            cfg: cfg.clone(),
            rng,
            bias,
            drift: [0.0; 6],
            filtered: None,
            tare: [0.0; 6],
        })
    }

    /// Pose of the sensor frame in the TCP frame.
    pub fn tcp_from_sensor(&self) -> Pose {
        self.tcp_from_sensor
    }

    /// The noiseless wrench the sensor sees: the peg's contact wrench plus the tool's weight, in
    /// the sensor frame about its origin.
    pub fn true_wrench(&self, sim: &ContactSim) -> Wrench {
        let base_from_sensor = sim.base_from_tcp() * self.tcp_from_sensor;
        let contact = sim.wrench_on_peg_in(&base_from_sensor);
        if self.cfg.tool_mass_kg == 0.0 {
            return contact;
        }
        let weight_in_base = Vector3::new(0.0, 0.0, -self.cfg.tool_mass_kg * GRAVITY_M_S2);
        let weight = base_from_sensor.inverse().transform_vector(&weight_in_base);
        let com = Vector3::from(self.cfg.tool_com_mm) * 1e-3;
        contact + Wrench::from_force_at(weight, com)
    }

    /// One reading `dt_s` seconds after the previous one, given the true wrench.
    pub fn read(&mut self, true_wrench_in_sensor: &Wrench, dt_s: f64) -> Wrench {
        let dt = if dt_s.is_finite() && dt_s > 0.0 {
            dt_s
        } else {
            0.0
        };
        let truth = true_wrench_in_sensor.to_array();
        let mut raw = [0.0; 6];
        for i in 0..6 {
            let (drift_rate, noise) = if i < 3 {
                (self.cfg.drift_force_n_per_sqrt_s, self.cfg.noise_force_n)
            } else {
                (
                    self.cfg.drift_torque_nm_per_sqrt_s,
                    self.cfg.noise_torque_nm,
                )
            };
            self.drift[i] += self.rng.gaussian(0.0, drift_rate * dt.sqrt());
            raw[i] = truth[i] + self.bias[i] + self.drift[i] + self.rng.gaussian(0.0, noise);
        }
        let filtered = match (self.filtered, self.cfg.cutoff_hz > 0.0) {
            (Some(mut f), true) => {
                // Exact discretisation of a first-order low-pass over dt.
                let alpha = 1.0 - (-2.0 * std::f64::consts::PI * self.cfg.cutoff_hz * dt).exp();
                for i in 0..6 {
                    f[i] += alpha * (raw[i] - f[i]);
                }
                f
            }
            _ => raw,
        };
        self.filtered = Some(filtered);
        let mut out = [0.0; 6];
        for i in 0..6 {
            out[i] = filtered[i] - self.tare[i];
        }
        Wrench::from_array(out)
    }

    /// Software zero: later readings are relative to the current filtered value.
    pub fn tare(&mut self) {
        if let Some(f) = self.filtered {
            self.tare = f;
        }
    }

    /// The random-walk drift accumulated so far, `[F; M]`.
    pub fn drift(&self) -> [f64; 6] {
        self.drift
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ideal_sensor_reads_the_truth() {
        let mut s = FtSensor::new(&FtSensorConfig::ideal(), 1).unwrap();
        let w = Wrench::from_array([1.0, -2.0, 3.0, 0.1, 0.2, -0.3]);
        assert_eq!(s.read(&w, 0.01), w);
    }

    #[test]
    fn noise_statistics_match_the_config() {
        let cfg = FtSensorConfig {
            cutoff_hz: 0.0,
            bias_force_n: 0.0,
            drift_force_n_per_sqrt_s: 0.0,
            ..Default::default()
        };
        let mut s = FtSensor::new(&cfg, 3).unwrap();
        let n = 20_000;
        let xs: Vec<f64> = (0..n)
            .map(|_| s.read(&Wrench::ZERO, 0.01).force_n.x)
            .collect();
        let mean = xs.iter().sum::<f64>() / n as f64;
        let sd = (xs.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n as f64).sqrt();
        assert!(mean.abs() < 0.002, "{mean}");
        assert!((sd - 0.05).abs() < 0.002, "{sd}");
    }

    #[test]
    fn low_pass_has_the_configured_time_constant() {
        let cfg = FtSensorConfig {
            cutoff_hz: 10.0,
            ..FtSensorConfig::ideal()
        };
        let mut s = FtSensor::new(&cfg, 0).unwrap();
        s.read(&Wrench::ZERO, 0.001);
        let step = Wrench::from_array([1.0, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let tau = 1.0 / (2.0 * std::f64::consts::PI * 10.0);
        let mut t = 0.0;
        let mut out = 0.0;
        while t < tau - 1e-12 {
            out = s.read(&step, 1e-4).force_n.x;
            t += 1e-4;
        }
        assert!((out - (1.0 - (-1.0f64).exp())).abs() < 0.01, "{out}");
    }

    #[test]
    fn tare_zeroes_bias() {
        let cfg = FtSensorConfig {
            noise_force_n: 0.0,
            noise_torque_nm: 0.0,
            drift_force_n_per_sqrt_s: 0.0,
            drift_torque_nm_per_sqrt_s: 0.0,
            ..Default::default()
        };
        let mut s = FtSensor::new(&cfg, 9).unwrap();
        let before = s.read(&Wrench::ZERO, 0.01);
        assert!(before.force_n.norm() > 0.0);
        s.tare();
        let after = s.read(&Wrench::ZERO, 0.01);
        assert!(after.force_n.norm() < 1e-12 && after.torque_nm.norm() < 1e-12);
    }

    #[test]
    fn same_seed_same_readings_and_drift_grows() {
        let mut a = FtSensor::new(&FtSensorConfig::default(), 5).unwrap();
        let mut b = FtSensor::new(&FtSensorConfig::default(), 5).unwrap();
        for _ in 0..100 {
            let (x, y) = (a.read(&Wrench::ZERO, 0.01), b.read(&Wrench::ZERO, 0.01));
            assert_eq!(
                x.to_array().map(f64::to_bits),
                y.to_array().map(f64::to_bits)
            );
        }
        assert!(a.drift()[0] != 0.0);
    }

    #[test]
    fn negative_settings_are_refused() {
        let cfg = FtSensorConfig {
            noise_force_n: -1.0,
            ..Default::default()
        };
        assert!(FtSensor::new(&cfg, 0).is_err());
    }
}
