//! The error types of `tenon-rtde`: [`CodecError`] for bytes that are not RTDE, [`UrError`] for
//! everything a robot connection can fail with.

use std::time::Duration;
use thiserror::Error;

/// Bytes that do not form a valid RTDE package.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum CodecError {
    /// The header's size field is below the 3-byte header itself.
    #[error("RTDE package size {declared} is below the 3-byte header")]
    BadSize {
        /// The size the header declared.
        declared: u16,
    },
    /// A package type byte that RTDE does not define.
    #[error("unknown RTDE package type {0:#04x}")]
    UnknownType(u8),
    /// A payload shorter than its contents need.
    #[error("RTDE {what}: needs {need} bytes, {have} left")]
    Truncated {
        /// What was being read.
        what: &'static str,
        /// Bytes needed.
        need: usize,
        /// Bytes left.
        have: usize,
    },
    /// A payload longer than its contents.
    #[error("RTDE {what}: {extra} unexpected trailing bytes")]
    Trailing {
        /// The package.
        what: &'static str,
        /// How many bytes were left over.
        extra: usize,
    },
    /// A names or types list that is not ASCII.
    #[error("RTDE {what}: not ASCII text")]
    NotAscii {
        /// The package.
        what: &'static str,
    },
    /// A package too large for the 16-bit size field.
    #[error("RTDE package of {0} bytes exceeds the 65535-byte limit")]
    TooLarge(usize),
    /// A data package whose values do not match its recipe.
    #[error("RTDE data package: {0}")]
    Recipe(String),
}

/// What a UR connection can fail with.
#[derive(Debug, Error)]
pub enum UrError {
    /// The socket failed.
    #[error("{context}")]
    Io {
        /// What was being done, with the address.
        context: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The peer sent bytes that are not RTDE.
    #[error("from {peer}")]
    Codec {
        /// The peer's address.
        peer: String,
        /// What was wrong.
        #[source]
        source: CodecError,
    },
    /// Ctrl-C (or SIGTERM) stopped a move: the robot was sent stopL.
    #[error("interrupted: the robot was stopped (stopL)")]
    Interrupted,
    /// No answer within the time limit.
    #[error("timed out after {:.3} s waiting for {what}", after.as_secs_f64())]
    Timeout {
        /// What was awaited.
        what: String,
        /// The limit.
        after: Duration,
    },
    /// The controller refused a request (protocol version, start, pause).
    #[error("the controller refused {0}")]
    Refused(String),
    /// Fields that the controller does not know.
    #[error("the controller does not know these RTDE fields: {0:?}")]
    NotFound(Vec<String>),
    /// Input fields that another connection owns.
    #[error(
        "these RTDE input fields are in use by another connection (a fieldbus or a second \
         client; try the upper register range): {0:?}"
    )]
    InUse(Vec<String>),
    /// A reply that breaks the protocol (wrong package, wrong length).
    #[error("protocol: {0}")]
    Protocol(String),
    /// The robot is in a protective stop.
    #[error("the robot is in a protective stop (safety mode {safety_mode})")]
    ProtectiveStop {
        /// The reported safety mode.
        safety_mode: i32,
    },
    /// The robot is in an emergency stop.
    #[error("the robot is in an emergency stop (safety mode {safety_mode})")]
    EmergencyStop {
        /// The reported safety mode.
        safety_mode: i32,
    },
    /// The control program is not running on the controller.
    #[error("the control program is not running (runtime state {runtime_state})")]
    ProgramNotRunning {
        /// The reported runtime state.
        runtime_state: u32,
    },
    /// The connection is in the wrong state for the call.
    #[error("the client is {state:?}; {call} needs it {needs}")]
    State {
        /// The state it is in.
        state: crate::state::ClientState,
        /// The call made.
        call: &'static str,
        /// What the call needs.
        needs: &'static str,
    },
    /// The dashboard server answered something unexpected.
    #[error("dashboard: {0}")]
    Dashboard(String),
    /// A bad argument (non-finite pose, speed out of range).
    #[error("invalid argument: {0}")]
    Argument(String),
    /// A bad connection setting (a host that resolves to no address).
    #[error("robot configuration: {0}")]
    Config(String),
    /// The stream from the robot stopped.
    #[error("the connection to {0} was closed")]
    Closed(String),
}
