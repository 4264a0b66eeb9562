//! The RTDE server: version and recipe negotiation, input registers claimed per connection
//! (released however the connection ends), and the output stream at the client's frequency.

use super::*;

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

/// A data package's bytes besides its fields: the length (2), the type (1) and the recipe id
/// (1, protocol version 2).
const DATA_HEADER_LEN: usize = 4;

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

pub(super) fn serve_rtde(
    mut stream: TcpStream,
    shared: &Arc<Shared>,
    id: u64,
    cfg: &UrSimConfig,
    activity: &Activity,
) {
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
        if !alive.load(Ordering::Relaxed) {
            // The output stream could not write: the client stopped reading.
            tracing::warn!(
                conn = id,
                "RTDE client stopped reading its outputs: closing"
            );
            break;
        }
        if conn.streaming.load(Ordering::Relaxed) {
            // A receive-only client is busy while its outputs flow.
            activity.touch();
        }
        match fill(&mut stream, &mut buf, activity) {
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
                    tracing::warn!(
                        conn = id,
                        "closing an RTDE connection: {}",
                        tenon_core::error::chain(&e)
                    );
                    break 'outer;
                }
            };
            let frame: Vec<u8> = buf.drain(..n).collect();
            let pkg = match Package::decode(&frame, Sender::Client, conn.version) {
                Ok(p) => p,
                Err(e) => {
                    tracing::warn!(
                        conn = id,
                        "closing an RTDE connection: {}",
                        tenon_core::error::chain(&e)
                    );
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
            tracing::warn!("cannot encode a reply: {}", tenon_core::error::chain(&e));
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
        } => setup_outputs(conn, frequency_hz, &names, cfg),
        Package::SetupInputs { names } => setup_inputs(conn, &names, shared),
        Package::Start => start(conn, shared, alive),
        Package::Pause => {
            conn.streaming.store(false, Ordering::Relaxed);
            if let Some(t) = conn.streamer.take() {
                let _ = t.join();
            }
            reply(conn, Package::PauseReply { accepted: true })
        }
        Package::Data { recipe_id, payload } => write_inputs(conn, recipe_id, &payload, shared),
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

/// `SetupOutputs`: the recipe of the output stream, or a refusal (recipe id 0) naming why.
fn setup_outputs(
    conn: &mut RtdeConn,
    frequency_hz: Option<f64>,
    names: &[String],
    cfg: &UrSimConfig,
) -> bool {
    let types: Vec<Option<RtdeType>> = names
        .iter()
        .map(|n| field_type(n, Direction::Output))
        .collect();
    let f = frequency_hz.unwrap_or(125.0);
    // The controller streams at 1 Hz to its cycle rate; a slower stream cannot guard a
    // motion, and a rate like 1e-300 would be a period of 1e300 s (NaN and the
    // infinities are outside too).
    let rate_ok = (1.0..=cfg.tick_hz).contains(&f);
    // One data package holds the whole recipe: its length field is 16 bits.
    let payload: usize = types.iter().flatten().map(|t| t.size()).sum();
    let fits = payload + DATA_HEADER_LEN <= usize::from(u16::MAX);
    let valid = types.iter().all(Option::is_some) && rate_ok && fits && !names.is_empty();
    if !valid {
        tracing::warn!(
            conn = conn.id,
            frequency_hz = f,
            payload,
            "refusing an output setup: {}",
            if !rate_ok {
                format!("a frequency outside [1, {}] Hz", cfg.tick_hz)
            } else if !fits {
                format!("{payload} bytes of fields do not fit one package")
            } else {
                "no fields, or a field that does not exist".into()
            }
        );
    }
    conn.output = valid.then(|| OutputRecipe {
        fields: names
            .iter()
            .cloned()
            .zip(types.iter().flatten().copied())
            .collect(),
        period: Duration::from_secs_f64(1.0 / f),
    });
    let type_names = types
        .iter()
        .map(|t| t.map_or(NOT_FOUND, RtdeType::name).to_string())
        .collect();
    // Recipe id 0 is a failed setup, as for inputs; the types say which field was
    // not found, if that was the reason.
    reply(
        conn,
        Package::SetupOutputsReply {
            recipe_id: Some(u8::from(valid)),
            types: type_names,
        },
    )
}

/// `SetupInputs`: an input recipe over registers no other connection holds, or a refusal.
fn setup_inputs(conn: &mut RtdeConn, names: &[String], shared: &Arc<Shared>) -> bool {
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
        let held = shared.robot().claim_inputs(conn.id, names);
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

/// `Start`: the output stream's thread starts (when there is an output recipe).
fn start(conn: &mut RtdeConn, shared: &Arc<Shared>, alive: &Arc<AtomicBool>) -> bool {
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
                if !stream_outputs(&shared, &out, version, &streaming, &alive, &writer) {
                    // A write failed or timed out: the connection is done.
                    alive.store(false, Ordering::Relaxed);
                }
            })
        }));
    }
    reply(conn, Package::StartReply { accepted: ok })
}

/// `Data` from the client: its input recipe's values, written to the robot's registers.
fn write_inputs(
    conn: &mut RtdeConn,
    recipe_id: Option<u8>,
    payload: &[u8],
    shared: &Arc<Shared>,
) -> bool {
    let Some((_, fields)) = conn.inputs.iter().find(|(id, _)| Some(*id) == recipe_id) else {
        tracing::warn!(
            conn = conn.id,
            "data for unknown input recipe {recipe_id:?}"
        );
        return true;
    };
    let mut rest = payload;
    let mut values = Vec::with_capacity(fields.len());
    for (name, ty) in fields {
        match Value::decode(*ty, rest) {
            Ok((v, r)) => {
                values.push((name.clone(), v));
                rest = r;
            }
            Err(e) => {
                tracing::warn!(
                    conn = conn.id,
                    "bad input package: {}",
                    tenon_core::error::chain(&e)
                );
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

/// Streams output packages at the recipe's rate while the connection is streaming; `false`
/// when a package could not be written (the client stopped reading: the write timed out).
fn stream_outputs(
    shared: &Shared,
    out: &OutputRecipe,
    version: u16,
    streaming: &AtomicBool,
    alive: &AtomicBool,
    writer: &Mutex<TcpStream>,
) -> bool {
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
            return false;
        };
        if !write_all(writer, &bytes) {
            return false;
        }
        next += out.period;
        let now = Instant::now();
        if next > now {
            std::thread::sleep(next - now);
        } else if now - next > Duration::from_millis(100) {
            next = now;
        }
    }
    true
}
