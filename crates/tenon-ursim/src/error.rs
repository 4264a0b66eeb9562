//! The error type of `tenon-ursim`.

use std::net::SocketAddr;
use thiserror::Error;

/// What starting the emulator can fail with.
#[derive(Debug, Error)]
pub enum UrSimError {
    /// A bad setting.
    #[error("emulator config: {0}")]
    Config(String),
    /// A setting that does not parse or check, kept as the source.
    #[error(transparent)]
    Because(#[from] tenon_core::error::Because),
    /// A port could not be bound (another emulator, or a robot driver, holds it).
    #[error("binding the {what} server on {addr}")]
    Bind {
        /// Which server.
        what: String,
        /// The address.
        addr: SocketAddr,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// One of the emulator's threads died (a bug); every server was stopped.
    #[error("the emulator stopped: {0}")]
    Died(String),
    /// The simulator refused the scene.
    #[error(transparent)]
    Sim(#[from] tenon_sim::SimError),
}

impl UrSimError {
    /// Wraps `source` with what failed (`context`, its kind first).
    pub fn because(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self::Because(tenon_core::error::Because::new(context, source))
    }
}
