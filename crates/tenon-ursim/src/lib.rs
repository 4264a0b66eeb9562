//! `tenon-ursim`: a UR controller emulator over tenon's contact simulator.
//!
//! It serves what a UR e-Series serves to an RTDE client, on 127.0.0.1 by default: RTDE on
//! 30004, the dashboard on 29999, the script port on 30003 (docs/research/protocols.md 2.6). Commanded moves
//! drive the contact simulator, so a peg pressed on the plate reads a real contact force in
//! `actual_TCP_force`, and too much of it is a protective stop. The unmodified `ur_rtde`
//! Python library and `tenon-ur`'s client both drive it.
//!
//! - [`config`]: settings ([`UrSimConfig`]); [`error`]: [`UrSimError`].
//! - `robot` (internal): the emulated controller (registers, program loop, motion, contact);
//!   its [`Snapshot`] is public, for tests and the `tenon ursim` summary.
//! - `server` (internal): the servers and the control loop, on threads, behind [`UrSim`].

pub mod config;
pub mod error;
mod robot;
mod server;

pub use config::UrSimConfig;
pub use error::UrSimError;
pub use robot::Snapshot;
pub use server::UrSim;
