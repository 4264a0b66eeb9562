//! The emulator's settings (TOML, millimetres and degrees at this edge).

use std::net::IpAddr;

use serde::{Deserialize, Serialize};
use tenon_core::check::{Limit, check_all};
use tenon_sim::config::PoseConfig;
use tenon_sim::{FtSensorConfig, SimConfig};

use crate::error::UrSimError;

/// Emulator settings.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct UrSimConfig {
    /// Address the three servers bind. Default `127.0.0.1`: loopback only. Anything else
    /// exposes an unauthenticated robot controller to the network; set it deliberately.
    pub bind: String,
    /// RTDE port. Default 30004 (0: any free port).
    pub rtde_port: u16,
    /// Dashboard port. Default 29999 (0: any free port).
    pub dashboard_port: u16,
    /// Script (secondary client) port. Default 30003 (0: any free port).
    pub script_port: u16,
    /// The controller version `v` reports, `[major, minor, bugfix, build]`. Default
    /// `[5, 11, 1, 108318]`, an e-Series with PolyScope 5.11.
    pub controller_version: [u32; 4],
    /// The serial number the dashboard reports (digits only). Default `20185500000`.
    pub serial_number: String,
    /// Simulated seconds per wall-clock second. Default 1 (real time, as a robot). At 5 a
    /// 500 Hz stream carries one package per 2 ms of wall time and 10 ms of simulated time:
    /// at 10 mm/s, one package per 0.1 mm, the in-process simulator's poll spacing.
    pub time_scale: f64,
    /// Control loop and output rate ceiling, Hz (an e-Series runs at 500). Default 500.
    pub tick_hz: f64,
    /// Contact force that raises a protective stop, N (the UR's default force limit is 150).
    /// Default 150.
    pub protective_stop_force_n: f64,
    /// A speedL or servoL motion stops when its client has sent nothing for this long, s.
    /// A closed connection stops any motion at once. Default 1.
    pub watchdog_s: f64,
    /// How far the emulated arm reaches from its base, mm: a moveL or servoL target farther
    /// away is refused, as a controller refuses an unreachable pose. Default 850 (a UR5e).
    pub reach_mm: f64,
    /// Connections each server holds at most; more are closed at once. Default 16.
    pub max_connections: u32,
    /// A connection that sends nothing for this long is closed, s (an RTDE connection only
    /// before it starts streaming: a receive-only client sends nothing after that). Default 600.
    pub idle_timeout_s: f64,
    /// What the dashboard's `is in remote control` answers. Default true.
    pub remote_control: bool,
    /// Where the TCP is at power-on, in the hole frame: position (mm) and R-P-Y (deg).
    /// Default 50 mm above the hole's mouth, tool pointing down into it.
    pub start_in_hole: PoseConfig,
    /// The scene: peg, hole (its pose in the base frame), compliance, friction.
    pub sim: SimConfig,
    /// The UR's internal F/T sensing, as the simulator's sensor model. Its frame is where the
    /// wrench is computed; `actual_TCP_force` reports it about the TCP in base axes.
    pub sensor: FtSensorConfig,
    /// Seed of the sensor noise. Default 0.
    pub seed: u64,
}

impl Default for UrSimConfig {
    fn default() -> Self {
        Self {
            bind: "127.0.0.1".into(),
            rtde_port: 30004,
            dashboard_port: 29999,
            script_port: 30003,
            controller_version: [5, 11, 1, 108318],
            serial_number: "20185500000".into(),
            time_scale: 1.0,
            tick_hz: 500.0,
            protective_stop_force_n: 150.0,
            watchdog_s: 1.0,
            reach_mm: 850.0,
            max_connections: 16,
            idle_timeout_s: 600.0,
            remote_control: true,
            start_in_hole: PoseConfig {
                position_mm: [0.0, 0.0, 90.0],
                rpy_deg: [180.0, 0.0, 0.0],
            },
            sim: SimConfig::default(),
            sensor: FtSensorConfig::default(),
            seed: 0,
        }
    }
}

impl UrSimConfig {
    /// The defaults with every server on a port the OS picks (port 0), still on 127.0.0.1:
    /// for tests and for embedding the emulator beside other software. [`crate::UrSim`]
    /// reports the ports it got.
    pub fn on_free_ports() -> Self {
        Self {
            rtde_port: 0,
            dashboard_port: 0,
            script_port: 0,
            ..Self::default()
        }
    }
}

impl UrSimConfig {
    /// Parses a TOML document.
    pub fn from_toml(text: &str) -> Result<Self, UrSimError> {
        let cfg: Self =
            toml::from_str(text).map_err(|e| UrSimError::because("emulator config", e))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// The bind address.
    pub fn bind_addr(&self) -> Result<IpAddr, UrSimError> {
        self.bind
            .parse()
            .map_err(|_| UrSimError::Config(format!("bind = {:?} is not an IP address", self.bind)))
    }

    /// Checks every value.
    pub fn validate(&self) -> Result<(), UrSimError> {
        self.bind_addr()?;
        check_all(&[
            (
                "time_scale",
                self.time_scale,
                Limit::closed(0.01, 100.0, "", "simulated seconds per wall second"),
            ),
            (
                "tick_hz",
                self.tick_hz,
                Limit::closed(
                    10.0,
                    1000.0,
                    "Hz",
                    "a controller cycle (an e-Series runs at 500)",
                ),
            ),
            (
                "protective_stop_force_n",
                self.protective_stop_force_n,
                Limit::above(0.0, 1e4, "N", "a force limit"),
            ),
            (
                "watchdog_s",
                self.watchdog_s,
                Limit::closed(0.001, 3600.0, "s", "a silence that stops real-time motion"),
            ),
            (
                "reach_mm",
                self.reach_mm,
                Limit::closed(100.0, 2000.0, "mm", "UR arms reach 500 to 1750 mm"),
            ),
            (
                "max_connections",
                f64::from(self.max_connections),
                Limit::closed(1.0, 1000.0, "", "connections per server"),
            ),
            (
                "idle_timeout_s",
                self.idle_timeout_s,
                Limit::closed(0.1, 86_400.0, "s", "a silent connection's life"),
            ),
        ])
        .map_err(|e| UrSimError::because("emulator config", e))?;
        if self.serial_number.is_empty() || !self.serial_number.bytes().all(|b| b.is_ascii_digit())
        {
            return Err(UrSimError::Config(format!(
                "serial_number = {:?} must be digits (ur_rtde checks)",
                self.serial_number
            )));
        }
        self.start_in_hole
            .to_pose()
            .map_err(|e| UrSimError::because("emulator config: start_in_hole", e))?;
        self.sim
            .to_params()
            .map_err(|e| UrSimError::because("emulator config: sim", e))?;
        tenon_sim::FtSensor::new(&self.sensor, 0)
            .map_err(|e| UrSimError::because("emulator config: sensor", e))?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// `tenon ursim --help` points at examples/ursim.toml: it exists, parses, and says the
    /// defaults.
    #[test]
    fn the_example_emulator_config_is_valid_and_states_the_defaults() {
        let path =
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples/ursim.toml");
        let text =
            std::fs::read_to_string(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
        let cfg = UrSimConfig::from_toml(&text).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(cfg, UrSimConfig::default());
    }
}
