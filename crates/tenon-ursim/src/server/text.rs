//! The text servers: the dashboard (its commands, lines bounded as they arrive) and the script
//! port (programs between `def` and `end`, the register offset read from tenon's or
//! ur_rtde's control script).

use super::*;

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
pub(super) const DASHBOARD_LINE_MAX: usize = 4096;

pub(super) fn serve_dashboard(
    mut stream: TcpStream,
    shared: &Arc<Shared>,
    cfg: &UrSimConfig,
    activity: &Activity,
) {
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
        match fill(&mut stream, &mut buf, activity) {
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

/// The script port's reader: bytes in, complete programs out. Each byte is looked at once
/// (a program that never ends costs its length, not its length squared: the whole buffer was
/// scanned again on every read before).
#[derive(Debug, Default)]
pub struct ProgramScanner {
    /// Bytes not yet consumed: an open program, or a line without its newline.
    buf: Vec<u8>,
    /// Where the next unscanned line starts in `buf`.
    pos: usize,
    /// Where the open program's `def` line starts in `buf`.
    start: Option<usize>,
}

impl ProgramScanner {
    /// Adds `bytes`; returns the programs they complete.
    pub fn push(&mut self, bytes: &[u8]) -> Vec<String> {
        self.buf.extend_from_slice(bytes);
        let mut programs = Vec::new();
        let mut consumed = 0;
        while let Some(n) = self.buf[self.pos..].iter().position(|&b| b == b'\n') {
            let end = self.pos + n + 1;
            let line = String::from_utf8_lossy(&self.buf[self.pos..end]);
            let l = line.trim_end_matches(['\n', '\r']);
            if self.start.is_none() && (l.starts_with("def ") || l.starts_with("sec ")) {
                self.start = Some(self.pos);
            } else if self.start.is_some() && l == "end" {
                if let Some(s) = self.start.take() {
                    programs.push(String::from_utf8_lossy(&self.buf[s..end]).into_owned());
                }
                consumed = end;
            } else if self.start.is_none() {
                // A one-line primary command outside a program: not emulated.
                if !l.trim().is_empty() {
                    tracing::warn!("script line outside a program ignored: {l:?}");
                }
                consumed = end;
            }
            self.pos = end;
        }
        if consumed > 0 {
            self.buf.drain(..consumed);
            self.pos -= consumed;
            self.start = self.start.map(|s| s - consumed);
        }
        programs
    }

    /// Bytes held: an open program or a partial line.
    pub fn buffered(&self) -> usize {
        self.buf.len()
    }
}

pub(super) fn serve_script(
    mut stream: TcpStream,
    shared: &Arc<Shared>,
    idle: Duration,
    activity: &Activity,
) {
    let _ = stream.set_read_timeout(Some(Duration::from_millis(50)));
    let mut buf = Vec::new();
    let mut scan = ProgramScanner::default();
    let mut heard = Instant::now();
    while !shared.stop.load(Ordering::Relaxed) {
        match fill(&mut stream, &mut buf, activity) {
            Fill::Closed => return,
            Fill::Data => heard = Instant::now(),
            Fill::Quiet if heard.elapsed() > idle => return,
            Fill::Quiet => continue,
        }
        let programs = scan.push(&buf);
        buf.clear();
        for p in &programs {
            let offset = program_offset(p);
            tracing::info!(bytes = p.len(), offset, "program received");
            let heartbeat = p.contains("tenon_heartbeat");
            shared.robot().load_program(offset, heartbeat);
        }
        if scan.buffered() > 1 << 20 {
            tracing::warn!("script connection sent over 1 MiB without a complete program");
            return;
        }
    }
}
