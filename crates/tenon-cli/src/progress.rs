//! Progress of long work, and where the logs go.
//!
//! [`Progress`] is an `indicatif` bar with a rate and an ETA when standard error is a terminal,
//! and a plain line every ten seconds (and at the end) when it is not (CI logs, `nohup`,
//! pipes), so a log file never fills with carriage returns.
//!
//! Logging is `tracing`, set up once in `main`: `-v` shows info, `-vv` debug, and `RUST_LOG`
//! (the `EnvFilter` syntax) overrides both. [`log_to_file`] adds a copy of every line to a file
//! (`tenon.log` in a run folder), from the moment the folder exists.

use std::io::{IsTerminal, Write};
use std::sync::{Arc, Mutex, OnceLock};
use std::time::{Duration, Instant};

use indicatif::{ProgressBar, ProgressStyle};

/// A progress display over `total` units.
pub struct Progress {
    bar: Option<ProgressBar>,
    what: String,
    total: u64,
    started: Instant,
    last_line: Instant,
}

impl Progress {
    /// A display of `what` (`"training"`, `"RT"`), `total` units (`unit`: "steps", "episodes").
    pub fn new(what: &str, total: u64, unit: &str) -> Self {
        let bar = std::io::stderr().is_terminal().then(|| {
            let b = ProgressBar::new(total);
            let style = ProgressStyle::with_template(&format!(
                "{{prefix}} [{{bar:30}}] {{pos}}/{{len}} {unit} | ETA {{eta}} | {{msg}}"
            ))
            .unwrap_or_else(|_| ProgressStyle::default_bar())
            .progress_chars("=> ");
            b.set_style(style);
            b.set_prefix(what.to_owned());
            b.enable_steady_tick(Duration::from_millis(250));
            b
        });
        Self {
            bar,
            what: what.to_owned(),
            total,
            started: Instant::now(),
            last_line: Instant::now(),
        }
    }

    /// Moves to `pos` with a status message.
    pub fn set(&mut self, pos: u64, msg: &str) {
        match &self.bar {
            Some(b) => {
                b.set_position(pos);
                b.set_message(msg.to_owned());
            }
            None => {
                if self.last_line.elapsed() >= Duration::from_secs(10) || pos >= self.total {
                    self.last_line = Instant::now();
                    let secs = self.started.elapsed().as_secs_f64();
                    eprintln!("{} {pos}/{} | {msg} | {secs:.0} s", self.what, self.total);
                }
            }
        }
    }

    /// Ends the display (the bar stays on screen with its last state).
    pub fn finish(&self) {
        if let Some(b) = &self.bar {
            b.finish();
        }
    }
}

/// A copy of the log lines, once a file is given.
static LOG_FILE: OnceLock<Arc<Mutex<Option<std::fs::File>>>> = OnceLock::new();

fn log_file() -> &'static Arc<Mutex<Option<std::fs::File>>> {
    LOG_FILE.get_or_init(|| Arc::new(Mutex::new(None)))
}

/// Standard error, and the log file when one is set.
pub struct Tee;

impl Write for Tee {
    fn write(&mut self, buf: &[u8]) -> std::io::Result<usize> {
        if let Ok(mut f) = log_file().lock()
            && let Some(f) = f.as_mut()
        {
            // A full disk must not stop the run; the line still reaches stderr.
            let _ = f.write_all(buf);
        }
        std::io::stderr().write_all(buf)?;
        Ok(buf.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        std::io::stderr().flush()
    }
}

/// Sets up `tracing` once: `verbose` 0 warn, 1 info, 2+ debug; `RUST_LOG` overrides.
pub fn init_logging(verbose: u8) {
    let level = match verbose {
        0 => "warn",
        1 => "info",
        _ => "debug",
    };
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new(level));
    tracing_subscriber::fmt()
        .with_writer(|| Tee)
        .with_ansi(false)
        .with_env_filter(filter)
        .init();
}

/// Appends every log line from now on to `path` as well (created if missing).
pub fn log_to_file(path: &std::path::Path) -> anyhow::Result<()> {
    use anyhow::Context;
    let f = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(path)
        .with_context(|| format!("opening the log file {}", path.display()))?;
    if let Ok(mut slot) = log_file().lock() {
        *slot = Some(f);
    }
    tracing::info!("logging to {}", path.display());
    Ok(())
}
