//! tenon's built-in simulator: quasi-static compliant contact between a peg held in a gripper and
//! a plate with a hole, precise to the micrometre, plus a model of the force/torque sensor.
//!
//! Main types: [`ContactSim`] (the contact solver, [`sim`]), [`SimConfig`] / [`SimParams`]
//! ([`config`]), [`FtSensor`] ([`sensor`]), and the scripted-path runner behind `tenon probe`
//! ([`scenario`]). Theory and the validation plan: `docs/research/simulator.md`;
//! the tests in `tests/whitney.rs` check the solver against Whitney's quasi-static closed forms.
//!
//! The public surface is what a user of the simulator drives and reads: the solver and its
//! reports, the configurations, the sensor, the camera, the probe runner, PNG output. The
//! signed-distance fields of the peg and the plate (`shapes`) and the sampling of contact
//! points are internals of the solver and the camera.
//!
//! Deterministic: no hidden randomness, no threads, no hash-map iteration; the sensor's noise
//! comes from a seeded [`tenon_core::Rng`].

pub mod camera;
pub mod config;
pub mod error;
pub mod features;
pub mod png;
pub mod scenario;
pub mod sensor;
pub(crate) mod shapes;
pub mod sim;

pub use config::{SimConfig, SimParams};
pub use error::SimError;
pub use features::Feature;
pub use sensor::{FtSensor, FtSensorConfig};
pub use sim::{ContactSim, ContactState, FeatureContact, MoveReport, SolverStats, SubstepRecord};
