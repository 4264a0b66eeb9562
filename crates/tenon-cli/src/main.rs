//! The `tenon` binary. Subcommands so far: `probe` (run a scripted TCP path on the contact
//! simulator and write a per-sub-step trace). Training, evaluation and the hardware commands
//! come with their issues.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tenon_sim::scenario::{ProbeError, ProbeRow, Scenario};

#[derive(Parser)]
#[command(
    name = "tenon",
    version,
    about = "Learning-based peg-in-hole assembly: simulator, agent and robot cell"
)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run a scripted commanded-TCP path on the contact simulator and write a CSV trace of every
    /// sub-step (poses, sensor and tip wrenches, contact per feature, solver residual).
    Probe {
        /// Scenario file (TOML); see docs/probe.md.
        #[arg(long)]
        scenario: PathBuf,
        /// Output CSV file.
        #[arg(long)]
        out: PathBuf,
        /// Override the scenario's sensor-noise seed.
        #[arg(long)]
        seed: Option<u64>,
    },
}

fn probe(scenario: &PathBuf, out: &PathBuf, seed: Option<u64>) -> Result<()> {
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("reading {}", scenario.display()))?;
    let mut sc = Scenario::from_toml(&text)
        .with_context(|| format!("in scenario {}", scenario.display()))?;
    if let Some(s) = seed {
        sc.seed = s;
    }
    let features = sc.features().context("setting up the scenario")?;
    let tmp = out.with_extension("csv.partial");
    let file =
        std::fs::File::create(&tmp).with_context(|| format!("creating {}", tmp.display()))?;
    let mut w = std::io::BufWriter::new(file);
    writeln!(w, "{}", ProbeRow::csv_header(&features))?;
    let summary = sc
        .run(|row| writeln!(w, "{}", row.to_csv()))
        .map_err(|e| match e {
            ProbeError::Sim(e) => anyhow::Error::new(e).context("simulating the scenario"),
            ProbeError::Sink(e) => {
                anyhow::Error::new(e).context(format!("writing {}", tmp.display()))
            }
        })?;
    w.flush()?;
    drop(w);
    std::fs::rename(&tmp, out).with_context(|| format!("moving the trace to {}", out.display()))?;
    println!(
        "wrote {} sub-steps to {}; peak contact force {:.2} N; {} sub-steps above the solver tolerance",
        summary.rows,
        out.display(),
        summary.max_force_n,
        summary.unconverged_substeps
    );
    if summary.rows == 0 {
        bail!("the path produced no motion");
    }
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Probe {
            scenario,
            out,
            seed,
        } => probe(scenario, out, *seed),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
