//! The `tenon` binary. Subcommands so far: `probe` (run a scripted TCP path on the contact
//! simulator and write a per-sub-step trace) and `eval` (the paper's evaluation tables for a
//! policy on the simulator). Training and the hardware commands come with their issues.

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
    /// Evaluate a policy with the paper's protocol on the simulator: table 3 (FNT, RT, FT) and
    /// table 4 (round and rectangular peg), with 95% Wilson intervals on the success rates.
    Eval {
        /// `random` or `spiral` (trained checkpoints come with the agent).
        #[arg(long, default_value = "spiral")]
        policy: PolicyArg,
        /// Evaluation protocol; `paper` is tables 3 and 4.
        #[arg(long, default_value = "paper")]
        protocol: ProtocolArg,
        /// Episodes per row (the paper used 24).
        #[arg(long, default_value_t = 24)]
        episodes: u32,
        /// Base seed of the episodes.
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Step limit per episode (the paper's Step_max is 5000).
        #[arg(long, default_value_t = 5000)]
        max_steps: u32,
        /// Folder for episodes.csv and report.json (created if missing).
        #[arg(long)]
        out: Option<PathBuf>,
    },
}

/// Policies `tenon eval` can run.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PolicyArg {
    /// Uniform over the 33 actions.
    Random,
    /// Spiral search under a light force.
    Spiral,
}

/// Evaluation protocols.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ProtocolArg {
    /// Tables 3 and 4 of the paper.
    Paper,
}

fn eval(
    policy: PolicyArg,
    episodes: u32,
    seed: u64,
    max_steps: u32,
    out: Option<&PathBuf>,
) -> Result<()> {
    use tenon_task::cell::SimCellConfig;
    use tenon_task::env::{EnvConfig, TaskGeometry};
    use tenon_task::eval::{format_table3, format_table4, paper_protocol, records_csv};
    use tenon_task::{Policy, RandomPolicy, SpiralPolicy};
    if episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    let env = EnvConfig {
        max_steps,
        ..EnvConfig::default()
    };
    let make = move |g: &TaskGeometry| -> Box<dyn Policy> {
        match policy {
            PolicyArg::Random => Box::new(RandomPolicy::default()),
            PolicyArg::Spiral => Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m)),
        }
    };
    let report = paper_protocol(&env, &SimCellConfig::default(), &make, episodes, seed)
        .context("running the evaluation")?;
    println!(
        "Table 3 (FNT: untrained, i.e. random, fixed start; RT: random starts within 4 mm; FT: fixed 3 mm start)\n"
    );
    println!("{}", format_table3(&report.table3));
    println!("Table 4 (random starts)\n");
    println!("{}", format_table4(&report.table4));
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let csv = dir.join("episodes.csv");
        std::fs::write(&csv, records_csv(&report.records))
            .with_context(|| format!("writing {}", csv.display()))?;
        let json = dir.join("report.json");
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        std::fs::write(&json, text).with_context(|| format!("writing {}", json.display()))?;
        println!("wrote {} and {}", csv.display(), json.display());
    }
    Ok(())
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
        Command::Eval {
            policy,
            protocol,
            episodes,
            seed,
            max_steps,
            out,
        } => match protocol {
            ProtocolArg::Paper => eval(*policy, *episodes, *seed, *max_steps, out.as_ref()),
        },
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
