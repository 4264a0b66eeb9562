//! The emulator's three servers and its control loop, on plain threads.
//!
//! - RTDE (30004): per connection, protocol versions 1 and 2, the official field table,
//!   `NOT_FOUND` for unknown fields, input recipe ids from 1 per connection, `IN_USE` across
//!   connections (released on disconnect), output packages streamed at the requested rate by
//!   a writer thread, never an unsolicited text message (docs/research/protocols.md 2.6).
//! - Dashboard (29999): a welcome line, then one reply line per command.
//! - Script (30003): a complete `def ...():` ... `end` program starts it (the body is not
//!   interpreted: the emulator plays the register handshake itself).
//!
//! A malformed package closes its connection with a log line; the emulator keeps running.
//! Every write has a timeout ([`WRITE_TIMEOUT`]), so a client that stops reading loses its
//! connection instead of holding a thread, and shutdown is bounded. When a server holds its
//! `max_connections`, a new client evicts the connection idle the longest (silent for at
//! least [`EVICT_AFTER`]), so silent clients cannot lock the others out.

use std::io::{ErrorKind, Read, Write};
use std::net::{SocketAddr, TcpListener, TcpStream};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use tenon_rtde::package::{Package, Sender, frame_len};
use tenon_rtde::recipe::{IN_USE, NOT_FOUND};
use tenon_rtde::types::{Direction, RtdeType, Value, field_type};

use crate::config::UrSimConfig;
use crate::error::UrSimError;
use crate::robot::{Robot, Snapshot};
use rtde::serve_rtde;
use text::{serve_dashboard, serve_script};

mod rtde;
mod text;

/// How long one write to a client may block: a client that reads nothing for this long is
/// closed.
pub(crate) const WRITE_TIMEOUT: Duration = Duration::from_secs(1);
/// A connection silent this long may be evicted for a new one when the server is full.
pub(crate) const EVICT_AFTER: Duration = Duration::from_secs(1);

/// A connection's activity, which its server thread keeps and the accept loop reads: when it
/// last heard or wrote something, and whether it is asked to close for a newcomer.
#[derive(Debug)]
pub(crate) struct Activity {
    born: Instant,
    /// Milliseconds since `born` of the last byte read or package written.
    last_ms: AtomicU64,
    evict: AtomicBool,
}

impl Activity {
    fn new() -> Self {
        Self {
            born: Instant::now(),
            last_ms: AtomicU64::new(0),
            evict: AtomicBool::new(false),
        }
    }

    /// Something was read or written.
    pub(crate) fn touch(&self) {
        let ms = u64::try_from(self.born.elapsed().as_millis()).unwrap_or(u64::MAX);
        self.last_ms.store(ms, Ordering::Relaxed);
    }

    /// How long the connection has been silent.
    fn idle(&self) -> Duration {
        self.born
            .elapsed()
            .saturating_sub(Duration::from_millis(self.last_ms.load(Ordering::Relaxed)))
    }

    /// Whether the accept loop asked this connection to close.
    pub(crate) fn evicted(&self) -> bool {
        self.evict.load(Ordering::Relaxed)
    }
}

/// State shared by all threads.
#[derive(Debug)]
pub(crate) struct Shared {
    robot: Mutex<Robot>,
    stop: AtomicBool,
    next_conn: AtomicU64,
    /// Why a thread died, if one did: the emulator then stops every server (a frozen clock
    /// behind live sockets would look alive and lie).
    failure: Mutex<Option<String>>,
}

impl Shared {
    /// Records a dead thread and stops everything.
    fn fail(&self, what: &str, why: String) {
        tracing::error!("the emulator's {what} thread died: {why}; stopping the emulator");
        let mut f = self.failure.lock().unwrap_or_else(|p| p.into_inner());
        if f.is_none() {
            *f = Some(format!("{what} thread died: {why}"));
        }
        self.stop.store(true, Ordering::Relaxed);
    }

    fn robot(&self) -> MutexGuard<'_, Robot> {
        // A panicking thread would be a bug; keep serving the others with the data as is.
        self.robot.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// A running emulator. Dropping it stops every thread.
#[derive(Debug)]
pub struct UrSim {
    shared: Arc<Shared>,
    rtde: SocketAddr,
    dashboard: SocketAddr,
    script: SocketAddr,
    hole_pose: tenon_sim::config::PoseConfig,
    tcp_to_tip_mm: f64,
    threads: Vec<JoinHandle<()>>,
}

fn bind(addr: SocketAddr, what: &str) -> Result<TcpListener, UrSimError> {
    let l = TcpListener::bind(addr).map_err(|source| UrSimError::Bind {
        what: what.into(),
        addr,
        source,
    })?;
    l.set_nonblocking(true).map_err(|source| UrSimError::Bind {
        what: what.into(),
        addr,
        source,
    })?;
    Ok(l)
}

impl UrSim {
    /// Binds the servers and starts the control loop.
    pub fn start(cfg: &UrSimConfig) -> Result<Self, UrSimError> {
        cfg.validate()?;
        let ip = cfg.bind_addr()?;
        if !ip.is_loopback() {
            tracing::warn!("binding {ip}: the emulator is reachable from the network");
        }
        let rtde_l = bind(SocketAddr::new(ip, cfg.rtde_port), "RTDE")?;
        let dash_l = bind(SocketAddr::new(ip, cfg.dashboard_port), "dashboard")?;
        let script_l = bind(SocketAddr::new(ip, cfg.script_port), "script")?;
        let local = |l: &TcpListener| {
            l.local_addr().map_err(|source| UrSimError::Bind {
                what: "local address".into(),
                addr: SocketAddr::new(ip, 0),
                source,
            })
        };
        let (rtde, dashboard, script) = (local(&rtde_l)?, local(&dash_l)?, local(&script_l)?);
        let shared = Arc::new(Shared {
            robot: Mutex::new(Robot::new(cfg)?),
            stop: AtomicBool::new(false),
            next_conn: AtomicU64::new(1),
            failure: Mutex::new(None),
        });
        let mut threads = Vec::new();
        let s = shared.clone();
        let (tick_hz, time_scale) = (cfg.tick_hz, cfg.time_scale);
        threads.push(std::thread::spawn(move || {
            guarded(&s, "control", || control_loop(&s, tick_hz, time_scale))
        }));
        let s = shared.clone();
        let c = cfg.clone();
        let max = cfg.max_connections as usize;
        threads.push(std::thread::spawn(move || {
            let sh = s.clone();
            guarded(&sh, "RTDE accept", || {
                accept_loop(rtde_l, &s, max, "RTDE", move |stream, sh, id, a| {
                    serve_rtde(stream, sh, id, &c, a)
                })
            })
        }));
        let s = shared.clone();
        let c = cfg.clone();
        threads.push(std::thread::spawn(move || {
            let sh = s.clone();
            guarded(&sh, "dashboard accept", || {
                accept_loop(dash_l, &s, max, "dashboard", move |stream, sh, _, a| {
                    serve_dashboard(stream, sh, &c, a)
                })
            })
        }));
        let s = shared.clone();
        let idle = Duration::from_secs_f64(cfg.idle_timeout_s);
        threads.push(std::thread::spawn(move || {
            let sh = s.clone();
            guarded(&sh, "script accept", || {
                accept_loop(script_l, &s, max, "script", move |stream, sh, _, a| {
                    serve_script(stream, sh, idle, a)
                })
            })
        }));
        Ok(Self {
            shared,
            rtde,
            dashboard,
            script,
            hole_pose: cfg.sim.hole_pose,
            tcp_to_tip_mm: cfg.sim.grasp.tcp_to_tip_mm,
            threads,
        })
    }

    /// The RTDE server's address.
    pub fn rtde_addr(&self) -> SocketAddr {
        self.rtde
    }

    /// The dashboard server's address.
    pub fn dashboard_addr(&self) -> SocketAddr {
        self.dashboard
    }

    /// The script server's address.
    pub fn script_addr(&self) -> SocketAddr {
        self.script
    }

    /// Connection settings for tenon-ur's client pointed at this emulator.
    pub fn ur_config(&self) -> tenon_rtde::UrConfig {
        let mut c = tenon_rtde::UrConfig::new(&self.rtde.ip().to_string());
        c.rtde_port = self.rtde.port();
        c.dashboard_port = self.dashboard.port();
        c.script_port = self.script.port();
        c
    }

    /// Where the emulator's hole is (base frame), as a cell file writes it: what a user
    /// teaches a real cell (`UrCellConfig::for_emulator` in tenon-ur takes it).
    pub fn hole_pose(&self) -> tenon_sim::config::PoseConfig {
        self.hole_pose
    }

    /// The emulated gripper's TCP-to-peg-bottom distance, mm.
    pub fn tcp_to_peg_bottom_mm(&self) -> f64 {
        self.tcp_to_tip_mm
    }

    /// The robot's state now.
    pub fn snapshot(&self) -> Snapshot {
        self.shared.robot().snapshot()
    }

    /// Raises a protective stop, as a safety event would (fault injection for tests).
    pub fn inject_protective_stop(&self) {
        self.shared.robot().protective_stop("injected");
    }

    /// Stops the servers and waits for their threads.
    pub fn shutdown(mut self) {
        self.stop_threads();
    }

    /// Blocks until `stop` is set (for the CLI: a signal handler sets it); an error if one of
    /// the emulator's threads died, which stops it.
    pub fn run_until(&self, stop: &AtomicBool) -> Result<(), UrSimError> {
        while !stop.load(Ordering::Relaxed) && !self.shared.stop.load(Ordering::Relaxed) {
            std::thread::sleep(Duration::from_millis(50));
        }
        self.health()
    }

    /// `Err` with the reason once any of the emulator's threads has died (every server is
    /// then stopped).
    pub fn health(&self) -> Result<(), UrSimError> {
        match &*self
            .shared
            .failure
            .lock()
            .unwrap_or_else(|p| p.into_inner())
        {
            Some(why) => Err(UrSimError::Died(why.clone())),
            None => Ok(()),
        }
    }

    fn stop_threads(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        for t in self.threads.drain(..) {
            let _ = t.join();
        }
    }
}

impl Drop for UrSim {
    fn drop(&mut self) {
        self.stop_threads();
    }
}

/// Runs a thread's body; a panic (a bug) stops the whole emulator loudly instead of leaving
/// its servers answering for a dead thread.
fn guarded(shared: &Shared, what: &str, body: impl FnOnce()) {
    if let Err(p) = std::panic::catch_unwind(std::panic::AssertUnwindSafe(body)) {
        let why = p
            .downcast_ref::<&str>()
            .map(|s| (*s).to_owned())
            .or_else(|| p.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "a panic".into());
        shared.fail(what, why);
    }
}

fn control_loop(shared: &Shared, tick_hz: f64, time_scale: f64) {
    let period = Duration::from_secs_f64(1.0 / tick_hz);
    let dt_sim = time_scale / tick_hz;
    let mut next = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        next += period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(100) {
            // Far behind (a stalled machine): do not run a burst of cycles to catch up.
            next = now;
        }
        shared.robot().tick(dt_sim);
    }
}

fn accept_loop<F>(
    listener: TcpListener,
    shared: &Arc<Shared>,
    max: usize,
    what: &'static str,
    serve: F,
) where
    F: Fn(TcpStream, &Arc<Shared>, u64, &Activity) + Send + Sync + Clone + 'static,
{
    let mut workers: Vec<(JoinHandle<()>, Arc<Activity>)> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        workers.retain(|(w, _)| !w.is_finished());
        match listener.accept() {
            Ok((stream, peer)) => {
                let live = workers.iter().filter(|(_, a)| !a.evicted()).count();
                if live >= max {
                    // Full: the connection silent the longest makes room, if any is idle.
                    let idlest = workers
                        .iter()
                        .filter(|(_, a)| !a.evicted() && a.idle() >= EVICT_AFTER)
                        .max_by_key(|(_, a)| a.idle());
                    match idlest {
                        Some((_, a)) => {
                            tracing::warn!(
                                %peer,
                                "{what}: {max} connections held; closing the one silent for \
                                 {:?} for the new one",
                                a.idle()
                            );
                            a.evict.store(true, Ordering::Relaxed);
                        }
                        None => {
                            tracing::warn!(
                                %peer,
                                "{what}: {max} active connections held already; closing the \
                                 new one"
                            );
                            drop(stream);
                            continue;
                        }
                    }
                }
                tracing::debug!(%peer, "connection");
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                let _ = stream.set_write_timeout(Some(WRITE_TIMEOUT));
                let id = shared.next_conn.fetch_add(1, Ordering::Relaxed);
                let s = shared.clone();
                let f = serve.clone();
                let activity = Arc::new(Activity::new());
                let a = activity.clone();
                workers.push((
                    std::thread::spawn(move || {
                        let sh = s.clone();
                        guarded(&sh, what, || f(stream, &s, id, &a));
                    }),
                    activity,
                ));
            }
            Err(e) if e.kind() == ErrorKind::WouldBlock => {
                std::thread::sleep(Duration::from_millis(5))
            }
            Err(e) => {
                tracing::warn!("accept failed: {e}");
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    }
    for (w, _) in workers {
        let _ = w.join();
    }
}

/// What one bounded read gave.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Fill {
    /// Bytes arrived.
    Data,
    /// Nothing within the read timeout.
    Quiet,
    /// The peer closed or the socket failed.
    Closed,
}

/// Reads into `buf` with a short timeout so the stop flag is seen; an evicted connection
/// reads as closed.
fn fill(stream: &mut TcpStream, buf: &mut Vec<u8>, activity: &Activity) -> Fill {
    if activity.evicted() {
        return Fill::Closed;
    }
    let mut chunk = [0u8; 8192];
    match stream.read(&mut chunk) {
        Ok(0) => Fill::Closed,
        Ok(n) => {
            buf.extend_from_slice(&chunk[..n]);
            activity.touch();
            Fill::Data
        }
        Err(e)
            if matches!(
                e.kind(),
                ErrorKind::WouldBlock | ErrorKind::TimedOut | ErrorKind::Interrupted
            ) =>
        {
            Fill::Quiet
        }
        Err(_) => Fill::Closed,
    }
}

#[cfg(test)]
mod tests;
