//! The Robotiq FT 300 on a serial port, as Robotiq's own driver drives it:
//!
//! 1. listen for 100 ms; if bytes arrive, a stream is already running (a previous session, or
//!    power-up): stop it with the jam, wait, and drop what is buffered;
//! 2. identify: FC03 of the firmware registers, whose first byte must be `F` ("FTS-...");
//!    read the serial number;
//! 3. start the stream (FC16 of 0x0200 to register 410); the echo is followed at once by
//!    stream bytes;
//! 4. from then on [`FtSource::poll`] reads what arrived without waiting, parses the frames and
//!    keeps the newest. No bytes for 80 ms is [`FtError::StreamLost`], no valid frame for
//!    160 ms is [`FtError::StreamInvalid`] (the driver's constants), and a newest sample older
//!    than `max_age` (two periods, 20 ms, by default) is [`FtError::Stale`].
//!
//! A sample is stamped when `poll` reads it, so its age is at most one poll interval late.
//! Zeroing is in software (the sensor has no tare register): the newest reading becomes the
//! offset.

use std::io::{Read, Write};
use std::time::{Duration, Instant};

use serialport::SerialPort;

use crate::error::FtError;
use crate::ft300::{
    self, BAUD, JAM_LEN, REG_FIRMWARE, REG_SERIAL, REG_STREAM, STREAM_START, StreamParser,
};
use crate::source::{FtSample, FtSource, LatestSample, SourceStats, check_fresh};

/// No bytes for this long: the stream is lost.
pub const STREAM_LOST_AFTER: Duration = Duration::from_millis(80);
/// No valid frame for this long: the stream is invalid.
pub const STREAM_INVALID_AFTER: Duration = Duration::from_millis(160);

/// What the sensor says it is.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Ft300Identity {
    /// Firmware string from registers 500..502, e.g. `FTS\u{3}\u{0}\u{1}` shown as
    /// `FTS-3.0.1`.
    pub firmware: String,
    /// Serial number from registers 510..513 (as the sensor sends it).
    pub serial: String,
}

/// Driver settings.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Ft300Config {
    /// How long to listen for a running stream before Modbus. Default 100 ms.
    pub listen: Duration,
    /// A Modbus reply's time limit. Default 200 ms.
    pub reply_timeout: Duration,
    /// Oldest acceptable sample. Default two stream periods (20 ms).
    pub max_age: Duration,
}

impl Default for Ft300Config {
    fn default() -> Self {
        Self {
            listen: Duration::from_millis(100),
            reply_timeout: Duration::from_millis(200),
            max_age: Duration::from_millis(20),
        }
    }
}

/// A streaming FT 300.
pub struct Ft300 {
    port: Box<dyn SerialPort>,
    path: String,
    cfg: Ft300Config,
    parser: StreamParser,
    identity: Ft300Identity,
    latest: LatestSample,
    last_byte: Instant,
    last_frame: Instant,
}

impl std::fmt::Debug for Ft300 {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Ft300")
            .field("path", &self.path)
            .field("identity", &self.identity)
            .field("stats", &self.parser.stats)
            .finish_non_exhaustive()
    }
}

fn io(path: &str, what: &str) -> impl FnOnce(std::io::Error) -> FtError {
    let context = format!("{what} {path}");
    move |source| FtError::Io { context, source }
}

/// Text of ASCII register pairs; other bytes as `.`, version bytes as digits.
fn register_text(regs: &[u16]) -> String {
    regs.iter()
        .flat_map(|r| r.to_be_bytes())
        .map(|b| {
            if b.is_ascii_graphic() {
                char::from(b)
            } else if b < 10 {
                char::from(b'0' + b)
            } else {
                '.'
            }
        })
        .collect()
}

impl Ft300 {
    /// Opens `path` (e.g. `/dev/ttyUSB0`) at 19200 8N1 and starts the stream.
    pub fn open(path: &str, cfg: Ft300Config) -> Result<Self, FtError> {
        let port = serialport::new(path, BAUD)
            .data_bits(serialport::DataBits::Eight)
            .parity(serialport::Parity::None)
            .stop_bits(serialport::StopBits::One)
            .flow_control(serialport::FlowControl::None)
            .timeout(Duration::from_millis(10))
            .open()
            .map_err(|e| FtError::SerialPort {
                path: path.into(),
                source: e,
            })?;
        Self::start(port, path, cfg)
    }

    /// Starts the stream on an opened port.
    pub fn start(
        mut port: Box<dyn SerialPort>,
        path: &str,
        cfg: Ft300Config,
    ) -> Result<Self, FtError> {
        // 1. A stream already running? Listen first.
        let mut seen = 0usize;
        let until = Instant::now() + cfg.listen;
        let mut chunk = [0u8; 256];
        while Instant::now() < until {
            match port.read(&mut chunk) {
                Ok(n) => seen += n,
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(io(path, "reading")(e)),
            }
        }
        if seen > 0 {
            tracing::info!(path, bytes = seen, "a stream is running: jamming it");
            jam(port.as_mut(), path)?;
        }
        let mut s = Self {
            port,
            path: path.into(),
            cfg,
            parser: StreamParser::new(),
            identity: Ft300Identity {
                firmware: String::new(),
                serial: String::new(),
            },
            latest: LatestSample::default(),
            last_byte: Instant::now(),
            last_frame: Instant::now(),
        };
        // 2. Identify.
        let fw = s.read_registers(REG_FIRMWARE, 3)?;
        if fw.first().map(|r| r.to_be_bytes()[0]) != Some(b'F') {
            return Err(FtError::NotFt300(format!(
                "the firmware registers read {fw:04x?}, not \"FTS...\""
            )));
        }
        let text = register_text(&fw);
        // "FTS" then one byte per version part: "FTS-3.0.1".
        let head: String = text.chars().take(3).collect();
        let parts: Vec<String> = text.chars().skip(3).map(String::from).collect();
        s.identity.firmware = format!("{head}-{}", parts.join("."));
        s.identity.serial = s
            .read_registers(REG_SERIAL, 4)?
            .iter()
            .flat_map(|r| r.to_be_bytes())
            .filter(u8::is_ascii_graphic)
            .map(char::from)
            .collect();
        // 3. Start the stream: the echo, then frames.
        let req = ft300::write_request(REG_STREAM, &[STREAM_START]);
        let reply = s.transact(&req, ft300::WRITE_REPLY_LEN)?;
        ft300::parse_write_reply(&reply, REG_STREAM, 1)?;
        let now = Instant::now();
        s.last_byte = now;
        s.last_frame = now;
        Ok(s)
    }

    /// What the sensor said it is.
    pub fn identity(&self) -> &Ft300Identity {
        &self.identity
    }

    /// Stops the stream (the jam); the sensor answers Modbus afterwards.
    pub fn stop(mut self) -> Result<(), FtError> {
        let path = self.path.clone();
        jam(self.port.as_mut(), &path)
    }

    /// Sends a Modbus request and reads `reply_len` bytes (or an exception).
    fn transact(&mut self, req: &[u8], reply_len: usize) -> Result<Vec<u8>, FtError> {
        let path = self.path.clone();
        self.port.write_all(req).map_err(io(&path, "writing to"))?;
        let deadline = Instant::now() + self.cfg.reply_timeout;
        let mut reply = Vec::with_capacity(reply_len + 32);
        let mut chunk = [0u8; 256];
        loop {
            if reply.len() >= reply_len
                || (reply.len() >= ft300::EXCEPTION_LEN
                    && reply.get(1).is_some_and(|f| f & 0x80 != 0))
            {
                break;
            }
            if Instant::now() > deadline {
                return Err(FtError::Timeout {
                    what: format!("the FT 300's Modbus reply on {path}"),
                    after: self.cfg.reply_timeout,
                });
            }
            match self.port.read(&mut chunk) {
                Ok(n) => reply.extend_from_slice(&chunk[..n]),
                Err(e) if e.kind() == std::io::ErrorKind::TimedOut => {}
                Err(e) => return Err(io(&path, "reading")(e)),
            }
        }
        // Bytes after the reply (stream frames right after the start echo) go to the parser.
        if reply.len() > reply_len {
            let rest = reply.split_off(reply_len);
            self.take_frames(&rest);
        }
        Ok(reply)
    }

    fn read_registers(&mut self, start: u16, count: u16) -> Result<Vec<u16>, FtError> {
        let reply = self.transact(
            &ft300::read_request(start, count),
            ft300::read_reply_len(count),
        )?;
        ft300::parse_read_reply(&reply, count)
    }

    fn take_frames(&mut self, bytes: &[u8]) {
        let now = Instant::now();
        if !bytes.is_empty() {
            self.last_byte = now;
        }
        for raw in self.parser.push(bytes) {
            self.latest.record(ft300::wrench_from_raw(raw), now);
            self.last_frame = now;
        }
    }
}

/// The jam: 50 bytes of 0xFF, then a pause for the sensor to return to Modbus, then the input
/// dropped.
fn jam(port: &mut dyn SerialPort, path: &str) -> Result<(), FtError> {
    port.write_all(&[0xFF; JAM_LEN])
        .map_err(io(path, "writing the jam to"))?;
    port.flush().map_err(io(path, "flushing"))?;
    std::thread::sleep(Duration::from_millis(100));
    port.clear(serialport::ClearBuffer::Input)
        .map_err(|e| FtError::SerialPort {
            path: path.into(),
            source: e,
        })?;
    Ok(())
}

impl FtSource for Ft300 {
    fn poll(&mut self) -> Result<FtSample, FtError> {
        let path = self.path.clone();
        let waiting = self.port.bytes_to_read().map_err(|e| FtError::SerialPort {
            path: path.clone(),
            source: e,
        })?;
        if waiting > 0 {
            let mut buf = vec![0u8; waiting as usize];
            let n = self.port.read(&mut buf).map_err(io(&path, "reading"))?;
            buf.truncate(n);
            self.take_frames(&buf);
        }
        let now = Instant::now();
        let silent = now.saturating_duration_since(self.last_byte);
        if silent > STREAM_LOST_AFTER {
            return Err(FtError::StreamLost { silent });
        }
        let since = now.saturating_duration_since(self.last_frame);
        if since > STREAM_INVALID_AFTER {
            return Err(FtError::StreamInvalid { since });
        }
        let Some(sample) = self.latest.get() else {
            return Err(FtError::StreamInvalid { since });
        };
        check_fresh(&sample, now, self.cfg.max_age)?;
        Ok(sample)
    }

    fn zero(&mut self) -> Result<(), FtError> {
        if self.latest.zero() {
            Ok(())
        } else {
            Err(FtError::StreamInvalid {
                since: Instant::now().saturating_duration_since(self.last_frame),
            })
        }
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / ft300::STREAM_HZ)
    }

    fn stats(&self) -> SourceStats {
        SourceStats {
            samples: self.parser.stats.frames,
            dropped: 0,
            bad_frames: self.parser.stats.crc_errors,
        }
    }

    fn describe(&self) -> String {
        format!(
            "Robotiq FT 300 on {} (firmware {}, serial {})",
            self.path, self.identity.firmware, self.identity.serial
        )
    }
}
