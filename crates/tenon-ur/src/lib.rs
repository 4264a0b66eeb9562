//! A Universal Robots arm as the task's cell.
//!
//! - [`config`]: the cell file ([`UrCellConfig`]): the controller, the hole, speeds, the F/T
//!   sensor and the camera, validated before the robot is touched;
//! - [`sources`]: opening the F/T sensor and the camera a cell file selects;
//! - [`cell`]: [`UrCell`], the task's [`tenon_task::Cell`] on a UR: guarded motions for the
//!   TCS, episodes started clear of the plate;
//! - [`error`]: the cell's error type, [`CellError`].
//!
//! The robot protocol itself (RTDE, the dashboard, the control program) is `tenon-rtde`'s;
//! the emulator is `tenon-ursim`'s. Nothing here binds a server socket.

pub mod cell;
pub mod config;
pub mod error;
pub mod sources;

pub use cell::UrCell;
pub use config::{
    CameraKind, CameraSection, FtKind, FtSection, MotionSection, RobotSection, TaskSection,
    UrCellConfig,
};
pub use error::CellError;
pub use sources::{open_camera, open_frame_source, open_ft};
