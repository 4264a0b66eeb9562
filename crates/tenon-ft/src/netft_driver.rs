//! The ATI Net F/T over UDP: calibration from the box's XML (over HTTP, or a file), then a
//! real-time RDT stream read without blocking.
//!
//! Records whose `rdt_sequence` does not increase are dropped; gaps are counted as dropped
//! samples. A nonzero status word is an error ([`FtError::Status`]): the box reports a
//! saturated gauge or a broken one that way, and the TCS must not judge on such a reading.

use std::io::{Read, Write};
use std::net::{SocketAddr, TcpStream, ToSocketAddrs, UdpSocket};
use std::time::{Duration, Instant};

use crate::error::FtError;
use crate::netft::{Calibration, RECORD_LEN, Record, command, request};
use crate::source::{FtSample, FtSource, LatestSample, SourceStats, check_fresh};

/// Where the calibration comes from.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum CalibrationSource {
    /// `GET /netftapi2.xml` from the box's web server on this port (80 on a real box).
    Http {
        /// The port.
        port: u16,
    },
    /// A saved copy of the XML.
    File(std::path::PathBuf),
}

/// Driver settings.
#[derive(Debug, Clone, PartialEq)]
pub struct NetFtConfig {
    /// The box's address.
    pub host: String,
    /// The RDT port. Default 49152.
    pub rdt_port: u16,
    /// Where the calibration comes from. Default HTTP on port 80.
    pub calibration: CalibrationSource,
    /// Oldest acceptable sample; `None` is two RDT periods, at least 4 ms (what a 500 Hz
    /// control loop can resolve).
    pub max_age: Option<Duration>,
    /// Time limits for the HTTP request and the first record. Default 1 s.
    pub timeout: Duration,
}

impl NetFtConfig {
    /// Defaults for the box at `host`.
    pub fn new(host: &str) -> Self {
        Self {
            host: host.into(),
            rdt_port: crate::netft::RDT_PORT,
            calibration: CalibrationSource::Http { port: 80 },
            max_age: None,
            timeout: Duration::from_secs(1),
        }
    }
}

fn resolve(host: &str, port: u16) -> Result<SocketAddr, FtError> {
    (host, port)
        .to_socket_addrs()
        .map_err(|source| FtError::Io {
            context: format!("resolving {host}:{port}"),
            source,
        })?
        .next()
        .ok_or_else(|| FtError::Config(format!("{host}:{port} resolves to no address")))
}

/// `GET path` over HTTP/1.0; the body of a 200 reply.
pub fn http_get(addr: SocketAddr, path: &str, timeout: Duration) -> Result<String, FtError> {
    let io = |what: &str| {
        let context = format!("{what} http://{addr}{path}");
        move |source| FtError::Io { context, source }
    };
    let mut s = TcpStream::connect_timeout(&addr, timeout).map_err(io("connecting to"))?;
    s.set_read_timeout(Some(timeout))
        .map_err(io("configuring"))?;
    s.write_all(format!("GET {path} HTTP/1.0\r\nHost: {}\r\n\r\n", addr.ip()).as_bytes())
        .map_err(io("requesting"))?;
    let mut body = Vec::new();
    s.read_to_end(&mut body).map_err(io("reading"))?;
    let text = String::from_utf8_lossy(&body).into_owned();
    let (head, rest) = text
        .split_once("\r\n\r\n")
        .ok_or_else(|| FtError::Frame(format!("no HTTP header from http://{addr}{path}")))?;
    let status = head.lines().next().unwrap_or_default();
    if status.split_whitespace().nth(1) != Some("200") {
        return Err(FtError::Frame(format!(
            "http://{addr}{path} answered {status:?}"
        )));
    }
    Ok(rest.to_string())
}

/// A streaming Net F/T.
#[derive(Debug)]
pub struct NetFt {
    socket: UdpSocket,
    peer: SocketAddr,
    cal: Calibration,
    max_age: Duration,
    last_rdt: Option<u32>,
    latest: LatestSample,
    stats: SourceStats,
    status_error: Option<u32>,
}

impl NetFt {
    /// Reads the calibration and starts the real-time stream.
    pub fn open(cfg: &NetFtConfig) -> Result<Self, FtError> {
        let xml = match &cfg.calibration {
            CalibrationSource::Http { port } => {
                http_get(resolve(&cfg.host, *port)?, "/netftapi2.xml", cfg.timeout)?
            }
            CalibrationSource::File(p) => tenon_core::input::read_input_text(
                p,
                "Net F/T configuration",
                tenon_core::input::MAX_CONFIG_BYTES,
            )?,
        };
        let cal = Calibration::from_xml(&xml)?;
        let peer = resolve(&cfg.host, cfg.rdt_port)?;
        let io = |what: &str| {
            let context = format!("{what} the Net F/T at {peer}");
            move |source| FtError::Io { context, source }
        };
        let bind: SocketAddr = if peer.is_ipv4() {
            "0.0.0.0:0"
        } else {
            "[::]:0"
        }
        .parse()
        .map_err(|_| FtError::Config("bind address".into()))?;
        let socket = UdpSocket::bind(bind).map_err(io("binding a socket for"))?;
        socket.connect(peer).map_err(io("connecting to"))?;
        let period = 1.0 / cal.rdt_rate_hz;
        let max_age = cfg
            .max_age
            .unwrap_or_else(|| Duration::from_secs_f64((2.0 * period).max(4e-3)));
        let mut s = Self {
            socket,
            peer,
            cal,
            max_age,
            last_rdt: None,
            latest: LatestSample::default(),
            stats: SourceStats::default(),
            status_error: None,
        };
        s.send(command::START_REAL_TIME, 0)?;
        // The first record, within the time limit, so a wrong address fails here.
        s.socket
            .set_read_timeout(Some(cfg.timeout))
            .map_err(io("configuring"))?;
        let mut buf = [0u8; 1500];
        let n = s.socket.recv(&mut buf).map_err(|e| match e.kind() {
            std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut => FtError::Timeout {
                what: format!("the first RDT record from {peer}"),
                after: cfg.timeout,
            },
            _ => io("receiving from")(e),
        })?;
        s.take(&buf[..n], Instant::now());
        s.socket.set_nonblocking(true).map_err(io("configuring"))?;
        Ok(s)
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &Calibration {
        &self.cal
    }

    /// The box's own bias (RDT command 0x42): later counts are relative to now.
    pub fn bias(&mut self) -> Result<(), FtError> {
        self.send(command::BIAS, 0)
    }

    /// Stops the stream.
    pub fn stop(self) -> Result<(), FtError> {
        self.send(command::STOP, 0)
    }

    fn send(&self, cmd: u16, count: u32) -> Result<(), FtError> {
        self.socket
            .send(&request(cmd, count))
            .map_err(|source| FtError::Io {
                context: format!("sending to the Net F/T at {}", self.peer),
                source,
            })?;
        Ok(())
    }

    fn take(&mut self, datagram: &[u8], now: Instant) {
        if !datagram.len().is_multiple_of(RECORD_LEN) || datagram.is_empty() {
            self.stats.bad_frames += 1;
            return;
        }
        for chunk in datagram.chunks_exact(RECORD_LEN) {
            let Ok(r) = Record::decode(chunk) else {
                self.stats.bad_frames += 1;
                continue;
            };
            if let Some(last) = self.last_rdt {
                let step = r.rdt_sequence.wrapping_sub(last);
                if step == 0 || step > u32::MAX / 2 {
                    // Old or repeated: out of order on the network.
                    continue;
                }
                self.stats.dropped += u64::from(step - 1);
            }
            self.last_rdt = Some(r.rdt_sequence);
            if r.status != 0 {
                self.status_error = Some(r.status);
                continue;
            }
            self.status_error = None;
            self.stats.samples += 1;
            self.latest.record(self.cal.wrench(r.counts), now);
        }
    }
}

impl FtSource for NetFt {
    fn poll(&mut self) -> Result<FtSample, FtError> {
        let mut buf = [0u8; 1500];
        loop {
            match self.socket.recv(&mut buf) {
                Ok(n) => {
                    let now = Instant::now();
                    self.take(&buf[..n], now);
                }
                Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => break,
                Err(e) if e.kind() == std::io::ErrorKind::Interrupted => {}
                Err(source) => {
                    return Err(FtError::Io {
                        context: format!("receiving from the Net F/T at {}", self.peer),
                        source,
                    });
                }
            }
        }
        if let Some(status) = self.status_error {
            return Err(FtError::Status { status });
        }
        let Some(sample) = self.latest.get() else {
            return Err(FtError::StreamInvalid {
                since: Duration::ZERO,
            });
        };
        check_fresh(&sample, Instant::now(), self.max_age)?;
        Ok(sample)
    }

    fn zero(&mut self) -> Result<(), FtError> {
        if self.latest.zero() {
            Ok(())
        } else {
            Err(FtError::StreamInvalid {
                since: Duration::ZERO,
            })
        }
    }

    fn period(&self) -> Duration {
        Duration::from_secs_f64(1.0 / self.cal.rdt_rate_hz)
    }

    fn stats(&self) -> SourceStats {
        self.stats
    }

    fn describe(&self) -> String {
        format!(
            "ATI Net F/T at {} ({} Hz, {} counts/{}, {} counts/{})",
            self.peer,
            self.cal.rdt_rate_hz,
            self.cal.counts_per_force,
            self.cal.force_unit,
            self.cal.counts_per_torque,
            self.cal.torque_unit
        )
    }
}
