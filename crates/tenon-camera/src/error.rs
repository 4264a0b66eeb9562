//! The error type of `tenon-camera`.

use thiserror::Error;

/// What a camera source can fail with.
#[derive(Debug, Error)]
pub enum CameraError {
    /// An input file is not a regular file, too large, or unreadable.
    #[error(transparent)]
    Input(#[from] tenon_core::input::InputError),
    /// A file or device could not be read.
    #[error("{context}")]
    Io {
        /// What was being read.
        context: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// An image that cannot be decoded, or of a kind not supported.
    #[error("image {path}: {reason}")]
    Image {
        /// The file.
        path: String,
        /// What is wrong.
        reason: String,
    },
    /// A PNG the decoder refuses.
    #[error("image {path}")]
    Png {
        /// The file.
        path: String,
        /// The decoder's error.
        #[source]
        source: png::DecodingError,
    },
    /// A folder with no image in it.
    #[error("no image (.png, .pgm, .ppm) in {0}")]
    NoImages(String),
    /// A folder source ran out of frames (and was not set to loop).
    #[error("the frame sequence in {0} has ended")]
    Ended(String),
    /// The device refused a setting, or offers no usable format.
    #[error("camera {device}: {reason}")]
    Device {
        /// The device.
        device: String,
        /// What is wrong.
        reason: String,
    },
    /// A bad region of interest or frame.
    #[error(transparent)]
    Roi(#[from] tenon_core::CoreError),
}
