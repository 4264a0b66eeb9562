//! Universal Robots over RTDE.
//!
//! - [`types`], [`package`], [`recipe`]: the RTDE codec, shared by the client and the emulator
//!   (`tenon-ursim`). It never panics on bytes from the network.
//! - [`client`]: one RTDE connection with an explicit [`client::ClientState`].
//! - [`dashboard`]: the dashboard server client.
//! - [`robot`]: a robot's state and control through our own URScript program
//!   (`tenon_control.script`) with ur_rtde's register handshake.
//! - [`cell`]: the task's [`tenon_task::Cell`] on a UR: guarded motions for the TCS.
//!
//! Nothing here binds a server socket; the emulator lives in `tenon-ursim`.

pub mod cell;
pub mod client;
pub mod dashboard;
pub mod error;
pub mod package;
pub mod recipe;
pub mod robot;
pub mod state;
pub mod types;

pub use cell::{UrCell, UrCellConfig};
pub use client::{ClientState, RtdeClient, Timeouts};
pub use dashboard::Dashboard;
pub use error::{CodecError, UrError};
pub use package::{Package, Sender};
pub use recipe::Recipe;
pub use robot::{RobotState, UrConfig, UrRobot};
pub use types::{Direction, RtdeType, Value, field_type};
