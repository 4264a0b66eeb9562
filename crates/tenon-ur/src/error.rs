//! [`CellError`]: what the UR cell can fail with, the robot's connection ([`UrError`]) or the
//! cell's own parts (the cell file, the F/T sensor, the camera). It becomes the task's
//! [`tenon_task::TaskError::Cell`].

use tenon_rtde::UrError;
use thiserror::Error;

/// What a UR cell can fail with.
#[derive(Debug, Error)]
pub enum CellError {
    /// An input file is not a regular file, too large, or unreadable.
    #[error(transparent)]
    Input(#[from] tenon_core::input::InputError),
    /// The robot's connection or control program failed (or Ctrl-C stopped it:
    /// [`UrError::Interrupted`]).
    #[error(transparent)]
    Robot(#[from] UrError),
    /// A file could not be read.
    #[error("{context}")]
    Io {
        /// What was being done, with the path.
        context: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// A bad cell file.
    #[error("cell file: {0}")]
    Config(String),
    /// Something failed for another error, kept as its source (a part of the cell file that
    /// does not parse or check, the simulated camera's scene).
    #[error(transparent)]
    Because(#[from] tenon_core::error::Because),
    /// A setting is outside its allowed range.
    #[error("cell file")]
    Range(#[from] tenon_core::check::RangeError),
    /// A bad argument (a pose the camera scene cannot render, a non-finite target).
    #[error("invalid argument: {0}")]
    Argument(String),
    /// The external F/T sensor failed: a stale or missing sample, a lost stream. Guarded
    /// motion stops on it.
    #[error("F/T sensor")]
    Ft(#[from] tenon_ft::FtError),
    /// The camera failed: a missing device, a bad frame, a recording that ended.
    #[error("camera")]
    Camera(#[from] tenon_camera::CameraError),
}

impl CellError {
    /// Wraps `source` with what failed (`context`, its kind first).
    pub fn because(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self::Because(tenon_core::error::Because::new(context, source))
    }

    /// Whether Ctrl-C stopped the robot (stopL was sent).
    pub fn is_interrupted(&self) -> bool {
        matches!(self, CellError::Robot(UrError::Interrupted))
    }
}

impl From<CellError> for tenon_task::TaskError {
    fn from(e: CellError) -> Self {
        tenon_task::TaskError::Cell(Box::new(e))
    }
}
