//! The error type of `tenon-ft`.

use std::time::Duration;
use thiserror::Error;

/// What an F/T sensor connection can fail with.
#[derive(Debug, Error)]
pub enum FtError {
    /// An input file is not a regular file, too large, or unreadable.
    #[error(transparent)]
    Input(#[from] tenon_core::input::InputError),
    /// The serial port or socket failed.
    #[error("{context}")]
    Io {
        /// What was being done, with the device.
        context: String,
        /// The I/O error.
        #[source]
        source: std::io::Error,
    },
    /// The serial port library failed on the port (opening, clearing, reading its state).
    #[error("serial port {path}")]
    SerialPort {
        /// The port.
        path: String,
        /// The library's error.
        #[source]
        source: serialport::Error,
    },
    /// The serial port could not be opened or set up.
    #[error("serial port {path}: {reason}")]
    Serial {
        /// The device path.
        path: String,
        /// What went wrong.
        reason: String,
    },
    /// A frame that breaks the protocol.
    #[error("bad frame: {0}")]
    Frame(String),
    /// A frame whose checksum is wrong.
    #[error("CRC error in {0}")]
    Crc(String),
    /// The sensor answered a Modbus request with an exception.
    #[error("Modbus exception {code} to function {function:#04x}")]
    ModbusException {
        /// The function code of the request.
        function: u8,
        /// The exception code.
        code: u8,
    },
    /// The device on the port is not the sensor expected.
    #[error("not a Robotiq FT 300: {0}")]
    NotFt300(String),
    /// No answer within the time limit.
    #[error("timed out after {:.3} s waiting for {what}", after.as_secs_f64())]
    Timeout {
        /// What was awaited.
        what: String,
        /// The limit.
        after: Duration,
    },
    /// No bytes from the stream for too long (80 ms on an FT 300).
    #[error("the F/T stream stopped: no bytes for {:.0} ms", silent.as_secs_f64() * 1e3)]
    StreamLost {
        /// How long it has been silent.
        silent: Duration,
    },
    /// Bytes, but no valid frame for too long (160 ms on an FT 300).
    #[error("the F/T stream is invalid: no valid frame for {:.0} ms", since.as_secs_f64() * 1e3)]
    StreamInvalid {
        /// Since the last valid frame.
        since: Duration,
    },
    /// The newest sample is older than the source allows (two sample periods).
    #[error(
        "the F/T sample is stale: {:.1} ms old, the limit is {:.1} ms",
        age.as_secs_f64() * 1e3,
        limit.as_secs_f64() * 1e3
    )]
    Stale {
        /// Age of the newest sample.
        age: Duration,
        /// The limit.
        limit: Duration,
    },
    /// The sensor reported an error in its status word.
    #[error("the sensor reports status {status:#010x}")]
    Status {
        /// The status word.
        status: u32,
    },
    /// A bad configuration value.
    #[error("F/T config: {0}")]
    Config(String),
}
