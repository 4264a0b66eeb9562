//! The agent's error type.

use thiserror::Error;

/// Everything that can go wrong in the agent.
#[derive(Debug, Error)]
pub enum AgentError {
    /// A configuration value is out of range or inconsistent.
    #[error("invalid agent configuration: {0}")]
    Config(String),
    /// A checkpoint is unreadable, corrupt, truncated, of another version or of another network.
    #[error("checkpoint: {0}")]
    Checkpoint(String),
    /// The experience log is unreadable or corrupt.
    #[error("experience log: {0}")]
    ExperienceLog(String),
    /// An observation does not fit the network (no image, wrong size, non-finite values).
    #[error("observation: {0}")]
    Observation(String),
    /// The tensor backend failed.
    #[error("tensor backend: {0}")]
    Backend(String),
    /// The environment failed.
    #[error(transparent)]
    Task(#[from] tenon_task::TaskError),
    /// An input file is not a regular file, too large, or unreadable.
    #[error(transparent)]
    Input(#[from] tenon_core::input::InputError),
    /// Something failed for another error, kept as its source: a file's contents that do
    /// not encode or decode (TOML, JSON, safetensors).
    #[error(transparent)]
    Because(#[from] tenon_core::error::Because),
    /// A file could not be read or written.
    #[error("{context}")]
    Io {
        /// What was being done, with the path.
        context: String,
        /// The cause.
        #[source]
        source: std::io::Error,
    },
}

impl AgentError {
    /// Wraps `source` with what failed (`context`, its kind first).
    pub fn because(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self::Because(tenon_core::error::Because::new(context, source))
    }

    /// Wraps an I/O error with what was being done.
    pub fn io(context: impl Into<String>, source: std::io::Error) -> Self {
        Self::Io {
            context: context.into(),
            source,
        }
    }
}
