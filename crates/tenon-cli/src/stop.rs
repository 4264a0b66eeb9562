//! How a long command stops: the Ctrl-C flag it polls, and the error that makes the process
//! exit with status 130 once it has saved what it had.

use anyhow::{Context, Result};

/// A command stopped by Ctrl-C (or SIGTERM) after it saved what it had: the process exits
/// with status 130, as a shell reports a command killed by SIGINT, so `train ... && eval ...`
/// stops there.
#[derive(Debug)]
pub struct Interrupted(pub String);

impl std::fmt::Display for Interrupted {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

impl std::error::Error for Interrupted {}

/// The exit status of an interrupted command.
pub const EXIT_INTERRUPTED: u8 = 130;

/// A flag that SIGINT (Ctrl-C) and SIGTERM set: every long command polls it and stops
/// cleanly within a second.
pub fn interrupt_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
            .context("installing the Ctrl-C handler")?;
    }
    Ok(stop)
}
