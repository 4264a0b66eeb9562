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
                accept_loop(rtde_l, &s, max, "RTDE", move |stream, sh, id| {
                    serve_rtde(stream, sh, id, &c)
                })
            })
        }));
        let s = shared.clone();
        let c = cfg.clone();
        threads.push(std::thread::spawn(move || {
            let sh = s.clone();
            guarded(&sh, "dashboard accept", || {
                accept_loop(dash_l, &s, max, "dashboard", move |stream, sh, _| {
                    serve_dashboard(stream, sh, &c)
                })
            })
        }));
        let s = shared.clone();
        let idle = Duration::from_secs_f64(cfg.idle_timeout_s);
        threads.push(std::thread::spawn(move || {
            let sh = s.clone();
            guarded(&sh, "script accept", || {
                accept_loop(script_l, &s, max, "script", move |stream, sh, _| {
                    serve_script(stream, sh, idle)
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

    /// A cell file's settings for this emulator: its address and ports, and its hole pose.
    pub fn cell_config(&self) -> tenon_ur::UrCellConfig {
        let mut c = tenon_ur::UrCellConfig::default();
        c.robot.host = self.rtde.ip().to_string();
        c.robot.rtde_port = self.rtde.port();
        c.robot.dashboard_port = self.dashboard.port();
        c.robot.script_port = self.script.port();
        c.task.hole_pose = self.hole_pose;
        c.task.tcp_to_peg_bottom_mm = self.tcp_to_tip_mm;
        c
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
    F: Fn(TcpStream, &Arc<Shared>, u64) + Send + Sync + Clone + 'static,
{
    let mut workers: Vec<JoinHandle<()>> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        workers.retain(|w| !w.is_finished());
        match listener.accept() {
            Ok((stream, peer)) if workers.len() >= max => {
                tracing::warn!(%peer, "{what}: {max} connections held already; closing the new one");
                drop(stream);
            }
            Ok((stream, peer)) => {
                tracing::debug!(%peer, "connection");
                let _ = stream.set_nonblocking(false);
                let _ = stream.set_nodelay(true);
                let id = shared.next_conn.fetch_add(1, Ordering::Relaxed);
                let s = shared.clone();
                let f = serve.clone();
                workers.push(std::thread::spawn(move || {
                    let sh = s.clone();
                    guarded(&sh, what, || f(stream, &s, id));
                }));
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
    for w in workers {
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

/// Reads into `buf` with a short timeout so the stop flag is seen.
fn fill(stream: &mut TcpStream, buf: &mut Vec<u8>) -> Fill {
    let mut chunk = [0u8; 8192];
    match stream.read(&mut chunk) {
        Ok(0) => Fill::Closed,
        Ok(n) => {
            buf.extend_from_slice(&chunk[..n]);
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

/// Gives a connection's input fields back when its thread ends, however it ends.
struct ReleaseInputs<'a> {
    shared: &'a Shared,
    id: u64,
}

impl Drop for ReleaseInputs<'_> {
    fn drop(&mut self) {
        self.shared.robot().release(self.id);
    }
}

#[derive(Debug, Clone)]
struct OutputRecipe {
    fields: Vec<(String, RtdeType)>,
    period: Duration,
}

struct RtdeConn {
    id: u64,
    version: u16,
    output: Option<OutputRecipe>,
    inputs: Vec<(u8, Vec<(String, RtdeType)>)>,
    streaming: Arc<AtomicBool>,
    writer: Arc<Mutex<TcpStream>>,
    streamer: Option<JoinHandle<()>>,
}

fn write_all(writer: &Mutex<TcpStream>, bytes: &[u8]) -> bool {
    let mut w = writer.lock().unwrap_or_else(|p| p.into_inner());
    w.write_all(bytes).is_ok()
}

fn serve_rtde(mut stream: TcpStream, shared: &Arc<Shared>, id: u64, cfg: &UrSimConfig) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let Ok(w) = stream.try_clone() else { return };
    let mut conn = RtdeConn {
        id,
        version: 1,
        output: None,
        inputs: Vec::new(),
        streaming: Arc::new(AtomicBool::new(false)),
        writer: Arc::new(Mutex::new(w)),
        streamer: None,
    };
    let mut buf = Vec::new();
    let alive = Arc::new(AtomicBool::new(true));
    let _release = ReleaseInputs { shared, id };
    let idle = Duration::from_secs_f64(cfg.idle_timeout_s);
    let mut heard = Instant::now();
    'outer: while !shared.stop.load(Ordering::Relaxed) {
        match fill(&mut stream, &mut buf) {
            Fill::Closed => break,
            Fill::Data => heard = Instant::now(),
            Fill::Quiet => {
                // A receive-only client is silent once it streams; before that, silence
                // holds a connection slot for nothing.
                if !conn.streaming.load(Ordering::Relaxed) && heard.elapsed() > idle {
                    tracing::warn!(conn = id, "RTDE connection idle before start: closing");
                    break;
                }
            }
        }
        loop {
            let n = match frame_len(&buf) {
                Ok(Some(n)) => n,
                Ok(None) => break,
                Err(e) => {
                    tracing::warn!(conn = id, "closing an RTDE connection: {e}");
                    break 'outer;
                }
            };
            let frame: Vec<u8> = buf.drain(..n).collect();
            let pkg = match Package::decode(&frame, Sender::Client, conn.version) {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(conn = id, "closing an RTDE connection: {e}");
                    break 'outer;
                }
            };
            if !handle_rtde(&mut conn, pkg, shared, cfg, &alive) {
                break 'outer;
            }
        }
    }
    alive.store(false, Ordering::Relaxed);
    conn.streaming.store(false, Ordering::Relaxed);
    if let Some(t) = conn.streamer.take() {
        let _ = t.join();
    }
}

fn reply(conn: &RtdeConn, p: Package) -> bool {
    match p.encode(conn.version) {
        Ok(b) => write_all(&conn.writer, &b),
        Err(e) => {
            tracing::warn!("cannot encode a reply: {e}");
            false
        }
    }
}

fn handle_rtde(
    conn: &mut RtdeConn,
    pkg: Package,
    shared: &Arc<Shared>,
    cfg: &UrSimConfig,
    alive: &Arc<AtomicBool>,
) -> bool {
    match pkg {
        Package::RequestProtocolVersion { version } => {
            let ok = version == 1 || version == 2;
            if ok {
                conn.version = version;
            }
            reply(conn, Package::ProtocolVersionReply { accepted: ok })
        }
        Package::GetUrControlVersion => {
            let [major, minor, bugfix, build] = cfg.controller_version;
            reply(
                conn,
                Package::UrControlVersion {
                    major,
                    minor,
                    bugfix,
                    build,
                },
            )
        }
        Package::SetupOutputs {
            frequency_hz,
            names,
        } => {
            let types: Vec<Option<RtdeType>> = names
                .iter()
                .map(|n| field_type(n, Direction::Output))
                .collect();
            let f = frequency_hz.unwrap_or(125.0);
            // The controller streams at 1 Hz to its cycle rate; a slower stream cannot guard a
            // motion, and a rate like 1e-300 would be a period of 1e300 s.
            let rate_ok = (1.0..=cfg.tick_hz).contains(&f);
            conn.output =
                (types.iter().all(Option::is_some) && rate_ok && !names.is_empty()).then(|| {
                    OutputRecipe {
                        fields: names
                            .iter()
                            .cloned()
                            .zip(types.iter().flatten().copied())
                            .collect(),
                        period: Duration::from_secs_f64(1.0 / f),
                    }
                });
            let type_names = types
                .iter()
                .map(|t| t.map_or(NOT_FOUND, RtdeType::name).to_string())
                .collect();
            reply(
                conn,
                Package::SetupOutputsReply {
                    recipe_id: Some(1),
                    types: type_names,
                },
            )
        }
        Package::SetupInputs { names } => {
            let types: Vec<Option<RtdeType>> = names
                .iter()
                .map(|n| field_type(n, Direction::Input))
                .collect();
            let mut type_names: Vec<String> = types
                .iter()
                .map(|t| t.map_or(NOT_FOUND, RtdeType::name).to_string())
                .collect();
            let mut valid = types.iter().all(Option::is_some) && !names.is_empty();
            if valid {
                let held = shared.robot().claim_inputs(conn.id, &names);
                for (t, h) in type_names.iter_mut().zip(&held) {
                    if h.is_some() {
                        *t = IN_USE.to_string();
                        valid = false;
                    }
                }
            }
            let recipe_id = if valid {
                let id = u8::try_from(conn.inputs.len() + 1).unwrap_or(0);
                if id != 0 {
                    conn.inputs.push((
                        id,
                        names
                            .iter()
                            .cloned()
                            .zip(types.iter().flatten().copied())
                            .collect(),
                    ));
                }
                id
            } else {
                0
            };
            reply(
                conn,
                Package::SetupInputsReply {
                    recipe_id,
                    types: type_names,
                },
            )
        }
        Package::Start => {
            let ok = conn.output.is_some() || !conn.inputs.is_empty();
            if ok
                && let Some(out) = conn.output.clone()
                && !conn.streaming.swap(true, Ordering::Relaxed)
            {
                let streaming = conn.streaming.clone();
                let writer = conn.writer.clone();
                let alive = alive.clone();
                let version = conn.version;
                let shared = shared.clone();
                conn.streamer = Some(std::thread::spawn(move || {
                    guarded(&shared, "RTDE output", || {
                        stream_outputs(&shared, &out, version, &streaming, &alive, &writer)
                    })
                }));
            }
            reply(conn, Package::StartReply { accepted: ok })
        }
        Package::Pause => {
            conn.streaming.store(false, Ordering::Relaxed);
            if let Some(t) = conn.streamer.take() {
                let _ = t.join();
            }
            reply(conn, Package::PauseReply { accepted: true })
        }
        Package::Data { recipe_id, payload } => {
            let Some((_, fields)) = conn.inputs.iter().find(|(id, _)| Some(*id) == recipe_id)
            else {
                tracing::warn!(
                    conn = conn.id,
                    "data for unknown input recipe {recipe_id:?}"
                );
                return true;
            };
            let mut rest = payload.as_slice();
            let mut values = Vec::with_capacity(fields.len());
            for (name, ty) in fields {
                match Value::decode(*ty, rest) {
                    Ok((v, r)) => {
                        values.push((name.clone(), v));
                        rest = r;
                    }
                    Err(e) => {
                        tracing::warn!(conn = conn.id, "bad input package: {e}");
                        return false;
                    }
                }
            }
            if !rest.is_empty() {
                tracing::warn!(
                    conn = conn.id,
                    "input package {} bytes too long",
                    rest.len()
                );
                return false;
            }
            shared.robot().write_inputs(&values);
            true
        }
        Package::TextMessage { message, .. } => {
            tracing::info!(conn = conn.id, "client says: {message}");
            true
        }
        other => {
            tracing::warn!(
                conn = conn.id,
                "unexpected package from a client: {other:?}"
            );
            false
        }
    }
}

/// Streams output packages at the recipe's rate while the connection is streaming.
fn stream_outputs(
    shared: &Shared,
    out: &OutputRecipe,
    version: u16,
    streaming: &AtomicBool,
    alive: &AtomicBool,
    writer: &Mutex<TcpStream>,
) {
    let mut next = Instant::now();
    let mut payload = Vec::with_capacity(1024);
    while streaming.load(Ordering::Relaxed)
        && alive.load(Ordering::Relaxed)
        && !shared.stop.load(Ordering::Relaxed)
    {
        payload.clear();
        {
            let robot = shared.robot();
            for (name, ty) in &out.fields {
                robot.output(name, *ty).encode(&mut payload);
            }
        }
        let pkg = Package::Data {
            recipe_id: (version >= 2).then_some(1),
            payload: payload.clone(),
        };
        let Ok(bytes) = pkg.encode(version) else {
            tracing::warn!("an output recipe too large for one package");
            return;
        };
        if !write_all(writer, &bytes) {
            return;
        }
        next += out.period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(100) {
            next = now;
        }
    }
}

/// The dashboard's reply to one command line.
fn dashboard_reply(line: &str, shared: &Shared, cfg: &UrSimConfig) -> (String, bool) {
    let [major, minor, bugfix, build] = cfg.controller_version;
    let cmd = line.trim();
    let r = match cmd {
        "PolyscopeVersion" => {
            format!("URSoftware {major}.{minor}.{bugfix}.{build} (tenon-ursim)")
        }
        "get serial number" => cfg.serial_number.clone(),
        "stop" => {
            shared.robot().stop_program();
            "Stopped".into()
        }
        "is in remote control" => cfg.remote_control.to_string(),
        "unlock protective stop" => {
            if shared.robot().unlock_protective_stop() {
                "Protective stop releasing".into()
            } else {
                "Cannot unlock protective stop until 5s after occurrence. Always inspect cause \
                 of protective stop before unlocking"
                    .into()
            }
        }
        "close safety popup" => "closing safety popup".into(),
        "close popup" => "closing popup".into(),
        "robotmode" => "Robotmode: RUNNING".into(),
        "safetymode" | "safetystatus" => {
            let m = shared.robot().safety_mode();
            let name = if m == 3 { "PROTECTIVE_STOP" } else { "NORMAL" };
            format!(
                "Safety{}: {name}",
                if cmd == "safetymode" {
                    "mode"
                } else {
                    "status"
                }
            )
        }
        "programState" => {
            let playing =
                shared.robot().snapshot().runtime_state == tenon_rtde::robot::runtime::PLAYING;
            if playing {
                "PLAYING <unnamed>".into()
            } else {
                "STOPPED <unnamed>".into()
            }
        }
        "running" => {
            let playing =
                shared.robot().snapshot().runtime_state == tenon_rtde::robot::runtime::PLAYING;
            format!("Program running: {playing}")
        }
        "power on" => "Powering on".into(),
        "brake release" => "Brake releasing".into(),
        "quit" => return ("Disconnected".into(), true),
        other => format!("could not understand: '{other}'"),
    };
    (r, false)
}

/// The longest dashboard command line, bytes (a real controller's commands are far shorter).
const DASHBOARD_LINE_MAX: usize = 4096;

fn serve_dashboard(mut stream: TcpStream, shared: &Arc<Shared>, cfg: &UrSimConfig) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let Ok(mut writer) = stream.try_clone() else {
        return;
    };
    if writer
        .write_all(b"Connected: Universal Robots Dashboard Server\n")
        .is_err()
    {
        return;
    }
    let idle = Duration::from_secs_f64(cfg.idle_timeout_s);
    let mut heard = Instant::now();
    let mut buf: Vec<u8> = Vec::new();
    while !shared.stop.load(Ordering::Relaxed) {
        // Lines are cut as they arrive, and the limit is checked on what is buffered, so a
        // peer that never sends a newline holds at most one line's worth of memory.
        while let Some(n) = buf.iter().position(|&b| b == b'\n') {
            let line: Vec<u8> = buf.drain(..=n).collect();
            let (r, quit) = dashboard_reply(&String::from_utf8_lossy(&line), shared, cfg);
            if writer.write_all(format!("{r}\n").as_bytes()).is_err() || quit {
                return;
            }
        }
        if buf.len() > DASHBOARD_LINE_MAX {
            tracing::warn!("dashboard line over {DASHBOARD_LINE_MAX} bytes: closing");
            return;
        }
        match fill(&mut stream, &mut buf) {
            Fill::Closed => return,
            Fill::Data => heard = Instant::now(),
            Fill::Quiet if heard.elapsed() > idle => {
                tracing::warn!("dashboard connection idle for {idle:?}: closing");
                return;
            }
            Fill::Quiet => {}
        }
    }
}

/// The register offset of a program: the first number on the line after the
/// `# int register offset` marker (ur_rtde inserts it there; tenon's program writes
/// `global o_int = N`). Default 0.
pub fn program_offset(program: &str) -> usize {
    let mut lines = program.lines();
    while let Some(l) = lines.next() {
        if l.trim() == "# int register offset" {
            let next = lines.next().unwrap_or("");
            let digits: String = next
                .chars()
                .skip_while(|c| !c.is_ascii_digit())
                .take_while(char::is_ascii_digit)
                .collect();
            return digits.parse().unwrap_or(0);
        }
    }
    0
}

/// Splits complete programs off the front of `text`: a line `def name():` (or `sec`) in
/// column 0, through a line `end` in column 0. Returns the programs and the bytes consumed.
pub fn take_programs(text: &str) -> (Vec<String>, usize) {
    let mut programs = Vec::new();
    let mut consumed = 0;
    let mut start: Option<usize> = None;
    let mut pos = 0;
    for line in text.split_inclusive('\n') {
        if !line.ends_with('\n') {
            break;
        }
        let l = line.trim_end_matches(['\n', '\r']);
        if start.is_none() && (l.starts_with("def ") || l.starts_with("sec ")) {
            start = Some(pos);
        } else if start.is_some() && l == "end" {
            if let Some(s) = start.take() {
                programs.push(text[s..pos + line.len()].to_string());
            }
            consumed = pos + line.len();
        } else if start.is_none() {
            // A one-line primary command outside a program: not emulated.
            if !l.trim().is_empty() {
                tracing::warn!("script line outside a program ignored: {l:?}");
            }
            consumed = pos + line.len();
        }
        pos += line.len();
    }
    (programs, consumed)
}

fn serve_script(mut stream: TcpStream, shared: &Arc<Shared>, idle: Duration) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut buf = Vec::new();
    let mut heard = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        match fill(&mut stream, &mut buf) {
            Fill::Closed => return,
            Fill::Data => heard = Instant::now(),
            Fill::Quiet if heard.elapsed() > idle => return,
            Fill::Quiet => continue,
        }
        let text = String::from_utf8_lossy(&buf).into_owned();
        let (programs, consumed) = take_programs(&text);
        for p in &programs {
            let offset = program_offset(p);
            tracing::info!(bytes = p.len(), offset, "program received");
            let heartbeat = p.contains("tenon_heartbeat");
            shared.robot().load_program(offset, heartbeat);
        }
        if consumed > 0 {
            // `consumed` counts bytes of the lossy text; ASCII programs map 1:1.
            buf.drain(..consumed.min(buf.len()));
        }
        if buf.len() > 1 << 20 {
            tracing::warn!("script connection sent over 1 MiB without a complete program");
            return;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn programs_are_found_between_def_and_end_in_column_zero() {
        let text = "def a():\n  x = 1\n  if x:\n  end\nend\ndef b():\n  y\n";
        let (p, used) = take_programs(text);
        assert_eq!(p, ["def a():\n  x = 1\n  if x:\n  end\nend\n"]);
        assert_eq!(&text[used..], "def b():\n  y\n");
        let (p, _) = take_programs("def b():\n  y\nend\n");
        assert_eq!(p.len(), 1);
    }

    #[test]
    fn the_register_offset_is_read_from_either_program() {
        assert_eq!(program_offset(&tenon_rtde::robot::control_script(24)), 24);
        assert_eq!(program_offset(&tenon_rtde::robot::control_script(0)), 0);
        assert_eq!(
            program_offset("def x():\n  # int register offset\n24\nend\n"),
            24
        );
        assert_eq!(program_offset("def x():\nend\n"), 0);
    }
}
