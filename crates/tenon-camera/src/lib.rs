//! Camera sources for a real cell.
//!
//! A [`FrameSource`] gives full grayscale frames; a [`RoiCamera`] crops each to the agent's
//! 100x100 view with the region-of-interest code the simulator's camera uses
//! ([`tenon_core::image`]), so a real frame and a simulated frame are framed and resampled by the
//! same function.
//!
//! - [`frame`]: a frame, the `FrameSource` trait and the cropping `RoiCamera`.
//! - [`files`]: one image file, or a folder of them (a recording).
//! - `v4l_source` (cargo feature `v4l`): a live V4L2 device, YUYV or GREY.
//! - [`decode`]: PNG and binary PGM/PPM to gray.

pub mod decode;
pub mod error;
pub mod files;
pub mod frame;
#[cfg(feature = "v4l")]
pub mod v4l_source;

pub use error::CameraError;
pub use files::{DirSource, FileSource};
pub use frame::{Frame, FrameSource, RoiCamera};
