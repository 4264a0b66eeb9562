//! The error type of `tenon-sim`.

use thiserror::Error;

/// Everything the simulator can refuse or report as a fault.
#[derive(Debug, Error)]
pub enum SimError {
    /// A descriptor in the configuration is invalid.
    #[error(transparent)]
    Geometry(#[from] tenon_core::CoreError),
    /// A configuration value is out of range.
    #[error("config: {field} = {} is invalid: {reason}", tenon_core::check::num(*.value))]
    Config {
        /// Field path with unit (`contact.friction`).
        field: String,
        /// The offending value.
        value: f64,
        /// What it must satisfy.
        reason: String,
    },
    /// A setting is outside its allowed range.
    #[error("config")]
    Range(#[from] tenon_core::check::RangeError),
    /// A TOML file failed to parse.
    #[error("config file")]
    Toml(#[from] toml::de::Error),
    /// A commanded pose has NaN or infinite components.
    #[error("commanded TCP pose is not finite: {0:?}")]
    NonFinitePose([f64; 6]),
    /// The peg would start inside the plate.
    #[error("the peg starts {penetration_um:.2} um inside the plate; start it clear of contact")]
    StartsInCollision {
        /// Deepest penetration, micrometres.
        penetration_um: f64,
    },
    /// The commanded motion pressed the peg through the plate's surface: the contact forces could
    /// no longer hold it (penetration beyond the model's validity).
    #[error(
        "contact overload: penetration {penetration_um:.1} um at {force_n:.1} N; the commanded motion drives the peg through the plate"
    )]
    Overload {
        /// Deepest penetration, micrometres.
        penetration_um: f64,
        /// Total contact force, newtons.
        force_n: f64,
    },
    /// An image could not be encoded.
    #[error("image: {0}")]
    Image(String),
    /// The plate's photograph (`camera.appearance.plate_texture`) could not be read.
    #[error("camera.appearance.plate_texture {path}")]
    Photo {
        /// The file.
        path: String,
        /// Why.
        #[source]
        source: tenon_camera::CameraError,
    },
    /// The PNG encoder failed.
    #[error("image")]
    Png(#[from] png::EncodingError),
    /// A scenario file is inconsistent.
    #[error("scenario: {0}")]
    Scenario(String),
}
