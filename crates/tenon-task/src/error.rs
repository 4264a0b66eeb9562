//! The error type of `tenon-task`.

use thiserror::Error;

/// Everything the task layer can fail with.
#[derive(Debug, Error)]
pub enum TaskError {
    /// The simulator refused a configuration or failed.
    #[error(transparent)]
    Sim(#[from] tenon_sim::SimError),
    /// A configuration value is out of range.
    #[error("task config: {field} = {value} is invalid: {reason}")]
    Config {
        /// Field path with unit.
        field: String,
        /// The offending value.
        value: f64,
        /// What it must satisfy.
        reason: String,
    },
    /// A setting is outside its allowed range.
    #[error("task config")]
    Range(#[from] tenon_core::check::RangeError),
    /// A vector environment was built or stepped with the wrong sizes.
    #[error("vector environment: {0}")]
    VecEnv(String),
    /// `step` was called before `reset`, or after the episode ended.
    #[error("the episode is not running: call reset first")]
    NotRunning,
    /// A policy could not pick an action (a learned policy's network failed, or the
    /// observation lacks what it needs).
    #[error("policy: {0}")]
    Policy(String),
    /// A robot cell failed: a lost connection, a protective stop, a stale sensor.
    #[error("cell")]
    Cell(#[source] Box<dyn std::error::Error + Send + Sync>),
    /// An evaluation row that the protocol does not have.
    #[error("unknown evaluation row {0:?}; the rows are FNT, RT, FT, circular, rectangular")]
    UnknownRow(String),
    /// A row whose peg is not the one in a robot cell's gripper (table 4's).
    #[error("row {0}: a robot cell runs FT, RT or FNT (the peg is the one in the gripper)")]
    RowNotOnCell(&'static str),
    /// Ctrl-C (or SIGTERM) stopped the work.
    #[error("interrupted")]
    Interrupted,
    /// A shift file (`tenon eval --shift`) is unreadable or names what cannot be shifted.
    #[error("shift file: {0}")]
    Shift(String),
    /// Task settings given as one table ([`crate::settings`]) that name an unknown key or a bad
    /// value.
    #[error("settings: {0}")]
    Settings(String),
    /// Something failed for another error, kept as its source (a policy's network, a
    /// shift file that is not TOML, a CSV writer, a thread pool).
    #[error(transparent)]
    Because(#[from] tenon_core::error::Because),
    /// A result could not be formatted for output.
    #[error("output: {0}")]
    Output(String),
}

impl TaskError {
    /// Wraps `source` with what failed (`context`, its kind first).
    pub fn because(
        context: impl Into<String>,
        source: impl Into<Box<dyn std::error::Error + Send + Sync>>,
    ) -> Self {
        Self::Because(tenon_core::error::Because::new(context, source))
    }
}
