//! `tenon ursim` (the UR emulator) and `tenon run --cell` (the task on a UR cell).

use std::path::PathBuf;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result, bail};
use tenon_task::env::{PegInHoleEnv, StartMode};
use tenon_task::eval::{format_table3, records_csv, run_episodes, summarize};
use tenon_task::{Policy, RandomPolicy, SpiralPolicy};
use tenon_ur::cell::{UrCell, UrCellConfig};
use tenon_ursim::{UrSim, UrSimConfig};

/// What `tenon ursim` serves.
#[derive(Debug, Clone, clap::Args)]
pub struct UrSimArgs {
    /// Emulator settings (TOML; see examples/ursim.toml). Flags override it.
    #[arg(long)]
    config: Option<PathBuf>,
    /// Address to bind (default 127.0.0.1; anything else exposes the emulator to the network).
    #[arg(long)]
    bind: Option<String>,
    /// RTDE port (ur_rtde needs 30004).
    #[arg(long)]
    rtde_port: Option<u16>,
    /// Dashboard port (ur_rtde needs 29999).
    #[arg(long)]
    dashboard_port: Option<u16>,
    /// Script port (ur_rtde needs 30003).
    #[arg(long)]
    script_port: Option<u16>,
    /// Simulated seconds per wall-clock second (1 = real time).
    #[arg(long)]
    time_scale: Option<f64>,
}

/// Runs the emulator until Ctrl-C.
pub fn ursim(args: &UrSimArgs) -> Result<()> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            UrSimConfig::from_toml(&text).with_context(|| format!("in {}", p.display()))?
        }
        None => UrSimConfig::default(),
    };
    if let Some(b) = &args.bind {
        cfg.bind = b.clone();
    }
    if let Some(p) = args.rtde_port {
        cfg.rtde_port = p;
    }
    if let Some(p) = args.dashboard_port {
        cfg.dashboard_port = p;
    }
    if let Some(p) = args.script_port {
        cfg.script_port = p;
    }
    if let Some(t) = args.time_scale {
        cfg.time_scale = t;
    }
    let stop = Arc::new(AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, Arc::clone(&stop))
            .context("installing the Ctrl-C handler")?;
    }
    let sim = UrSim::start(&cfg).context("starting the emulator")?;
    let hole = cfg.sim.hole_pose;
    println!(
        "tenon-ursim: RTDE {}, dashboard {}, script {}; time scale {}",
        sim.rtde_addr(),
        sim.dashboard_addr(),
        sim.script_addr(),
        cfg.time_scale
    );
    println!(
        "hole at {:?} mm, rpy {:?} deg (base frame); Ctrl-C stops",
        hole.position_mm, hole.rpy_deg
    );
    sim.run_until(&stop);
    let snap = sim.snapshot();
    sim.shutdown();
    println!(
        "stopped after {:.1} s simulated, {} programs, {} protective stops",
        snap.time_s, snap.programs_loaded, snap.protective_stops
    );
    Ok(())
}

/// What `tenon run` does.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The cell file (TOML; see examples/cell-ursim.toml and examples/cell-ur5e-ft300.toml).
    #[arg(long)]
    cell: PathBuf,
    /// `random` or `spiral`; ignored with --checkpoint.
    #[arg(long, default_value = "spiral")]
    policy: String,
    /// A trained agent's checkpoint, run greedily.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// Table 3 row: FT (fixed start), RT (random starts within the cell's radius), FNT (the
    /// random policy from the fixed start).
    #[arg(long, default_value = "FT")]
    row: String,
    /// Episodes.
    #[arg(long, default_value_t = 4)]
    episodes: u32,
    /// Base seed; the row's episodes use the same seeds as `tenon eval` on the simulator.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Folder for episodes.csv (created if missing).
    #[arg(long)]
    out: Option<PathBuf>,
}

/// Evaluates a policy on a UR cell (a robot or the emulator), with `tenon eval`'s seeds.
pub fn run(args: &RunArgs) -> Result<()> {
    let cfg = UrCellConfig::load(&args.cell)?;
    if args.episodes == 0 {
        bail!("--episodes must be at least 1");
    }
    // The row numbering of tenon_task::eval::paper_protocol_rows, so seeds match.
    let (k, mode, untrained) = match args.row.as_str() {
        "FNT" => (0, StartMode::Fixed, true),
        "RT" => (1, StartMode::Random, false),
        "FT" => (2, StartMode::Fixed, false),
        other => bail!("--row {other:?}: a UR cell runs FT, RT or FNT"),
    };
    let row_seed = args.seed.wrapping_add(1000 * k);
    let env_cfg = tenon_task::EnvConfig {
        start_mode: mode,
        ..cfg.env.clone()
    };
    let geometry = cfg.geometry()?;
    let mut policy: Box<dyn Policy> = match (&args.checkpoint, untrained) {
        (_, true) => Box::new(RandomPolicy::default()),
        (Some(path), false) => {
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            Box::new(
                tenon_agent::policy::GreedyAgent::from_bytes(&bytes)
                    .with_context(|| format!("loading {}", path.display()))?,
            )
        }
        (None, false) => match args.policy.as_str() {
            "spiral" => Box::new(SpiralPolicy::with_plate_height(geometry.action.z_peg_m)),
            "random" => Box::new(RandomPolicy::default()),
            other => bail!("--policy {other:?}: random or spiral"),
        },
    };
    let cell = UrCell::connect(&cfg).with_context(|| {
        format!(
            "connecting to the UR at {} (RTDE port {})",
            cfg.robot.host, cfg.robot.rtde_port
        )
    })?;
    let mut env = PegInHoleEnv::new(cell, env_cfg, geometry)?;
    let records = run_episodes(
        &mut env,
        policy.as_mut(),
        &args.row,
        args.episodes,
        row_seed,
    )
    .context("running episodes on the cell")?;
    println!("{}", format_table3(&[summarize(&records)]));
    if let Some(dir) = &args.out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let csv = dir.join("episodes.csv");
        std::fs::write(&csv, records_csv(&records))
            .with_context(|| format!("writing {}", csv.display()))?;
        println!("wrote {}", csv.display());
    }
    Ok(())
}
