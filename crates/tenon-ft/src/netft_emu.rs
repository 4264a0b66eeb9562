//! An ATI Net F/T on loopback: RDT on UDP (start, stop, bias; one record per datagram, at
//! the configured rate, to whoever sent the start, from the RDT port as a real box does) and
//! its XML configuration over HTTP. Faults: dropped records (sequence gaps), a status error,
//! a stall.

use std::io::{Read, Write};
use std::net::{IpAddr, Ipv4Addr, SocketAddr, TcpListener, UdpSocket};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::error::FtError;
use crate::netft::{Calibration, Record, command, parse_request};

/// Faults to inject.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct NetFtFaults {
    /// Skip every n-th record (its sequence number is used up; 0: never).
    pub drop_every: u32,
    /// Send this status word instead of 0.
    pub status: u32,
    /// Send nothing.
    pub stall: bool,
}

/// Emulator settings.
#[derive(Debug, Clone, PartialEq)]
pub struct NetFtEmulatorConfig {
    /// Bind address. Default 127.0.0.1.
    pub bind: IpAddr,
    /// RDT port; 0 for any free one. Default 49152.
    pub rdt_port: u16,
    /// HTTP port of the configuration; 0 for any free one. Default 0.
    pub http_port: u16,
    /// The calibration it reports. Default 1e6 counts/N and 1e6 counts/N m at 1000 Hz.
    pub calibration: Calibration,
}

impl Default for NetFtEmulatorConfig {
    fn default() -> Self {
        Self {
            bind: IpAddr::V4(Ipv4Addr::LOCALHOST),
            rdt_port: crate::netft::RDT_PORT,
            http_port: 0,
            calibration: Calibration {
                counts_per_force: 1e6,
                counts_per_torque: 1e6,
                newton_per_unit: 1.0,
                newton_metre_per_unit: 1.0,
                force_unit: "N".into(),
                torque_unit: "Nm".into(),
                rdt_rate_hz: 1000.0,
            },
        }
    }
}

#[derive(Debug, Default)]
struct Shared {
    wrench: Mutex<[f64; 6]>,
    bias: Mutex<[i32; 6]>,
    faults: Mutex<NetFtFaults>,
    stop: AtomicBool,
    sent: AtomicU64,
    biases: AtomicU64,
}

/// A running emulator. Dropping it stops it.
#[derive(Debug)]
pub struct NetFtEmulator {
    rdt: SocketAddr,
    http: SocketAddr,
    shared: Arc<Shared>,
    threads: Vec<JoinHandle<()>>,
}

impl NetFtEmulator {
    /// Binds and starts serving.
    pub fn start(cfg: &NetFtEmulatorConfig) -> Result<Self, FtError> {
        let io = |what: String| {
            move |source| FtError::Io {
                context: what,
                source,
            }
        };
        let udp = UdpSocket::bind(SocketAddr::new(cfg.bind, cfg.rdt_port))
            .map_err(io(format!("binding RDT on {}:{}", cfg.bind, cfg.rdt_port)))?;
        udp.set_nonblocking(true)
            .map_err(io("configuring the RDT socket".into()))?;
        let http = TcpListener::bind(SocketAddr::new(cfg.bind, cfg.http_port)).map_err(io(
            format!("binding HTTP on {}:{}", cfg.bind, cfg.http_port),
        ))?;
        http.set_nonblocking(true)
            .map_err(io("configuring the HTTP socket".into()))?;
        let rdt_addr = udp.local_addr().map_err(io("RDT address".into()))?;
        let http_addr = http.local_addr().map_err(io("HTTP address".into()))?;
        let shared = Arc::new(Shared::default());
        let (s1, s2) = (shared.clone(), shared.clone());
        let cal = cfg.calibration.clone();
        let xml = cfg.calibration.to_xml();
        let threads = vec![
            std::thread::spawn(move || serve_rdt(&udp, &s1, &cal)),
            std::thread::spawn(move || serve_http(&http, &s2, &xml)),
        ];
        Ok(Self {
            rdt: rdt_addr,
            http: http_addr,
            shared,
            threads,
        })
    }

    /// The RDT address.
    pub fn rdt_addr(&self) -> SocketAddr {
        self.rdt
    }

    /// The HTTP address of the configuration.
    pub fn http_addr(&self) -> SocketAddr {
        self.http
    }

    /// The wrench the sensor measures, `[F; M]` in N and N m.
    pub fn set_wrench(&self, w: [f64; 6]) {
        *self.shared.wrench.lock().unwrap_or_else(|p| p.into_inner()) = w;
    }

    /// Faults from now on.
    pub fn set_faults(&self, f: NetFtFaults) {
        *self.shared.faults.lock().unwrap_or_else(|p| p.into_inner()) = f;
    }

    /// Records sent.
    pub fn records_sent(&self) -> u64 {
        self.shared.sent.load(Ordering::Relaxed)
    }

    /// Bias commands received.
    pub fn biases(&self) -> u64 {
        self.shared.biases.load(Ordering::Relaxed)
    }
}

impl Drop for NetFtEmulator {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

fn serve_rdt(udp: &UdpSocket, shared: &Shared, cal: &Calibration) {
    let period = Duration::from_secs_f64(1.0 / cal.rdt_rate_hz);
    // (client, records left: None = until stopped)
    let mut client: Option<(SocketAddr, Option<u32>)> = None;
    let mut seq: u32 = 0;
    let mut ft_seq: u32 = 0;
    let mut next = Instant::now();
    let mut buf = [0u8; 64];
    while !shared.stop.load(Ordering::Relaxed) {
        match udp.recv_from(&mut buf) {
            Ok((n, from)) => match parse_request(&buf[..n]) {
                Ok((command::STOP, _)) => client = None,
                Ok((command::START_REAL_TIME | command::START_BUFFERED, count)) => {
                    client = Some((from, (count > 0).then_some(count)));
                    next = Instant::now();
                }
                Ok((command::BIAS, _)) => {
                    let w = *shared.wrench.lock().unwrap_or_else(|p| p.into_inner());
                    *shared.bias.lock().unwrap_or_else(|p| p.into_inner()) = cal.counts(w);
                    shared.biases.fetch_add(1, Ordering::Relaxed);
                }
                Ok((other, _)) => tracing::debug!("RDT command {other:#06x} ignored"),
                Err(e) => tracing::debug!("bad RDT request: {}", tenon_core::error::chain(&e)),
            },
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {}
            Err(_) => std::thread::sleep(Duration::from_millis(1)),
        }
        let Some((to, left)) = client else {
            std::thread::sleep(Duration::from_micros(500));
            continue;
        };
        // Send what is due (one record per period; never a burst after a stall).
        let now = Instant::now();
        if now < next {
            std::thread::sleep((next - now).min(Duration::from_micros(500)));
            continue;
        }
        next += period;
        if now > next + period * 20 {
            next = now;
        }
        let faults = *shared.faults.lock().unwrap_or_else(|p| p.into_inner());
        ft_seq = ft_seq.wrapping_add(1);
        if faults.stall {
            continue;
        }
        seq = seq.wrapping_add(1);
        if faults.drop_every > 0 && seq.is_multiple_of(faults.drop_every) {
            continue;
        }
        let w = *shared.wrench.lock().unwrap_or_else(|p| p.into_inner());
        let bias = *shared.bias.lock().unwrap_or_else(|p| p.into_inner());
        let counts = cal.counts(w);
        let r = Record {
            rdt_sequence: seq,
            ft_sequence: ft_seq,
            status: faults.status,
            counts: std::array::from_fn(|k| counts[k].wrapping_sub(bias[k])),
        };
        if udp.send_to(&r.encode(), to).is_ok() {
            shared.sent.fetch_add(1, Ordering::Relaxed);
        }
        client = match left {
            Some(1) => None,
            Some(n) => Some((to, Some(n - 1))),
            None => Some((to, None)),
        };
    }
}

fn serve_http(listener: &TcpListener, shared: &Shared, xml: &str) {
    while !shared.stop.load(Ordering::Relaxed) {
        match listener.accept() {
            Ok((mut s, _)) => {
                let _ = s.set_nonblocking(false);
                let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
                let mut req = Vec::new();
                let mut chunk = [0u8; 1024];
                while !req.windows(4).any(|w| w == b"\r\n\r\n") && req.len() < 8192 {
                    match s.read(&mut chunk) {
                        Ok(0) | Err(_) => break,
                        Ok(n) => req.extend_from_slice(&chunk[..n]),
                    }
                }
                let text = String::from_utf8_lossy(&req);
                let path = text.split_whitespace().nth(1).unwrap_or("");
                let reply = if path.starts_with("/netftapi2.xml") {
                    format!(
                        "HTTP/1.0 200 OK\r\nContent-Type: text/xml\r\nContent-Length: {}\r\n\r\n{xml}",
                        xml.len()
                    )
                } else {
                    "HTTP/1.0 404 Not Found\r\nContent-Length: 0\r\n\r\n".to_string()
                };
                let _ = s.write_all(reply.as_bytes());
            }
            Err(e) if e.kind() == std::io::ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5));
            }
            Err(_) => std::thread::sleep(Duration::from_millis(20)),
        }
    }
}
