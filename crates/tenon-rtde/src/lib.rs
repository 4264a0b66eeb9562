//! Universal Robots over RTDE: the protocol, nothing of the task.
//!
//! - [`types`], [`package`], [`recipe`]: the RTDE codec, shared by the client and the emulator
//!   (`tenon-ursim`). It never panics on bytes from the network.
//! - [`client`]: one RTDE connection with an explicit [`ClientState`].
//! - [`dashboard`]: the dashboard server client.
//! - [`robot`]: a robot's state and control through our own URScript program
//!   (`tenon_control.script`) with ur_rtde's register handshake, and a move heartbeat.
//! - [`error`]: [`CodecError`] for bytes that are not RTDE, [`UrError`] for a connection.
//!
//! It depends on `tenon-core` only. The task's cell on a UR is `tenon-ur`'s; nothing here binds
//! a server socket (the emulator is `tenon-ursim`).

pub mod client;
pub mod dashboard;
pub mod error;
pub mod package;
pub mod recipe;
pub mod robot;
mod state;
pub mod types;

pub use client::{RtdeClient, Timeouts};
pub use dashboard::Dashboard;
pub use error::{CodecError, UrError};
pub use package::{Package, Sender};
pub use recipe::Recipe;
pub use robot::{RobotState, UrConfig, UrRobot};
pub use state::ClientState;
pub use types::{Direction, RtdeType, Value, field_type};
