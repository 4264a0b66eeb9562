//! The `tenon` binary: `train` (the agent on the simulator, resumable), `eval` (the paper's
//! evaluation tables for a baseline or a trained checkpoint), `probe` (a scripted TCP path on
//! the contact simulator), `render` (the camera's view) and `plot` (figures of an evaluation).
//! The hardware commands come with their issues.

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tenon_sim::scenario::{ProbeError, ProbeRow, Scenario};

mod plot;
mod progress;
mod ur;

#[derive(Parser)]
#[command(
    name = "tenon",
    version,
    about = "Learning-based peg-in-hole assembly: simulator, agent and robot cell"
)]
struct Cli {
    /// More log output: -v info, -vv debug (RUST_LOG, in tracing's EnvFilter syntax, overrides).
    #[arg(short, long, action = clap::ArgAction::Count, global = true)]
    verbose: u8,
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
    /// Plot a run folder: an evaluation (`tenon eval --out`) gives fig11.png (reward and
    /// completion steps per episode) and, with `--traces`, fig12.png (Fz and Mx of the row's
    /// first episode over the TCS zones); a training run (`tenon train --out`) gives
    /// training.png (success and loss against environment steps).
    Plot {
        /// The run folder.
        run: PathBuf,
        /// The table row to plot of an evaluation (FNT, RT, FT, circular, rectangular).
        #[arg(long, default_value = "RT")]
        row: String,
    },
    /// Render what the eye-in-hand camera sees: the agent's 100x100 crop and the full frame
    /// with the region of interest drawn.
    Render(RenderArgs),
    /// Train the agent on the simulator. Writes the run folder (resolved config, experience
    /// log, checkpoints, metrics.csv, TensorBoard events); Ctrl-C saves and exits, and
    /// `--resume` goes on exactly where it stopped.
    Train(TrainArgs),
    /// Evaluate a policy with the paper's protocol on the simulator: table 3 (FNT, RT, FT) and
    /// table 4 (round and rectangular peg), with 95% Wilson intervals on the success rates.
    Eval(EvalArgs),
    /// Run the UR emulator: RTDE (30004), dashboard (29999) and script (30003) servers on
    /// 127.0.0.1, backed by the contact simulator, until Ctrl-C.
    Ursim(ur::UrSimArgs),
    /// Evaluate a policy on a UR cell (a real robot or the emulator) described by a cell file,
    /// with the same episode seeds as `tenon eval` on the simulator.
    Run(ur::RunArgs),
    /// Read the cell's external F/T sensor live, with the measured rate and the dropped and
    /// damaged samples: the first check after wiring a sensor.
    FtCheck(ur::FtCheckArgs),
    /// Grab a frame from the cell's camera: the full frame with the region of interest drawn,
    /// and the agent's 100x100 view, to choose and check `camera.roi_px`.
    CameraCheck(ur::CameraCheckArgs),
}

/// What `tenon eval` runs.
#[derive(Debug, Clone, clap::Args)]
struct EvalArgs {
    /// `random`, `spiral`, or `guided` (the spiral told where the hole is: the teacher of
    /// the fast preset's demonstrations, not a fair baseline); ignored with --checkpoint.
    #[arg(long, default_value = "spiral")]
    policy: PolicyArg,
    /// A trained agent's checkpoint (a run's best.ckpt or checkpoint.ckpt), run greedily.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The agent for the rectangular-peg row (one trained with `peg_shape = "rectangular"`);
    /// without it that row runs --checkpoint's agent.
    #[arg(long, requires = "checkpoint")]
    rect_checkpoint: Option<PathBuf>,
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
    /// Also write traces.csv (every step: action, reward, TCS level, pose, wrench) to --out.
    #[arg(long, requires = "out")]
    traces: bool,
    /// Only these rows (FNT, RT, FT, circular, rectangular), comma-separated; each keeps
    /// its seeds.
    #[arg(long, value_delimiter = ',')]
    rows: Option<Vec<String>>,
}

/// What `tenon train` does.
#[derive(Debug, Clone, clap::Args)]
struct TrainArgs {
    /// Hyper-parameter preset: `paper` (table 1 exactly) or `fast` (the quickest to the goal
    /// on a CPU; see the README for each departure).
    #[arg(long, default_value = "fast", conflicts_with = "resume")]
    preset: String,
    /// TOML file of fields to change from the preset (tables merge key by key).
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Go on with the run in this folder, from its checkpoint and experience log.
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Run folder of a new run.
    #[arg(long, default_value = "train-run", conflicts_with = "resume")]
    out: PathBuf,
    /// Environment steps to train for (overrides the preset, or extends a resumed run).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed of a new run.
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Tensor device: `flex` (pure-Rust CPU) or `cuda` (a build with `--features cuda`).
    #[arg(long, default_value = "flex")]
    device: String,
}

/// What `tenon render` draws.
#[derive(Debug, Clone, clap::Args)]
struct RenderArgs {
    /// Output PNG of the agent's 100x100 view; the full frame with the ROI drawn goes beside it
    /// as `<stem>-full.png`.
    #[arg(long)]
    out: PathBuf,
    /// Peg tip position relative to the hole centre, mm (x, y, height above the plate).
    #[arg(long, num_args = 3, default_values_t = [3.0, 0.0, 1.0], allow_hyphen_values = true)]
    tip_mm: Vec<f64>,
    /// Wrist turn about the tool axis, degrees (as AASM would set it).
    #[arg(long, default_value_t = 0.0, allow_hyphen_values = true)]
    wrist_deg: f64,
    /// Seed of exposure and noise.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// Policies `tenon eval` can run.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum PolicyArg {
    /// Uniform over the 33 actions.
    Random,
    /// Spiral search under a light force.
    Spiral,
    /// The spiral search told where the hole is (the fast preset's teacher).
    Guided,
}

/// Evaluation protocols.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
enum ProtocolArg {
    /// Tables 3 and 4 of the paper.
    Paper,
}

/// Writes a result file without clobbering: a symlink is followed, a device, FIFO or folder
/// refused, the bytes renamed into place (see [`tenon_core::output`]).
pub(crate) fn write_output(path: &std::path::Path, bytes: &[u8]) -> Result<()> {
    tenon_core::output::OutputFile::write_all(path, bytes)
        .with_context(|| format!("writing {}", path.display()))
}

/// A grayscale frame as RGB with the region of interest's quad drawn in red.
pub(crate) fn frame_with_roi(
    full: &tenon_core::image::GrayImage,
    quad: Option<&[[f64; 2]; 4]>,
) -> Vec<u8> {
    let mut rgb: Vec<u8> = full.pixels.iter().flat_map(|p| [*p, *p, *p]).collect();
    let Some(quad) = quad else { return rgb };
    for k in 0..4 {
        let (a, b) = (quad[k], quad[(k + 1) % 4]);
        let steps = ((b[0] - a[0]).abs().max((b[1] - a[1]).abs()).ceil() as usize).max(1);
        for s in 0..=steps {
            let t = s as f64 / steps as f64;
            let (px, py) = (a[0] + (b[0] - a[0]) * t, a[1] + (b[1] - a[1]) * t);
            if px >= 0.0 && py >= 0.0 && (px as usize) < full.width && (py as usize) < full.height {
                let i = 3 * (py as usize * full.width + px as usize);
                rgb[i..i + 3].copy_from_slice(&[255, 40, 40]);
            }
        }
    }
    rgb
}

fn render(args: &RenderArgs) -> Result<()> {
    use tenon_core::{Pose, UnitQuaternion, Vector3};
    use tenon_sim::camera::{Camera, CameraConfig};
    use tenon_sim::{ContactSim, SimConfig};
    let [x, y, z] = [args.tip_mm[0], args.tip_mm[1], args.tip_mm[2]];
    let params = SimConfig::default()
        .to_params()
        .context("the default simulator")?;
    let z_peg = params.tcp_from_peg.translation_m.z;
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), args.wrist_deg.to_radians());
    let tcp =
        params.base_from_hole * Pose::new(Vector3::new(x * 1e-3, y * 1e-3, z * 1e-3 + z_peg), down);
    let sim =
        ContactSim::new(params, tcp).context("placing the peg (it must be clear of the plate)")?;
    let mut cam = Camera::new(&CameraConfig::default(), &sim, args.seed).context("the camera")?;
    let roi = cam.render_roi(&sim);
    write_output(
        &args.out,
        &tenon_sim::png::encode(roi.width, roi.height, 1, &roi.pixels)?,
    )?;
    let full = cam.render_full(&sim);
    let rgb = frame_with_roi(&full, Some(&cam.roi_px()));
    let stem = args
        .out
        .file_stem()
        .map_or_else(|| "frame".into(), |s| s.to_string_lossy().into_owned());
    let full_path = args.out.with_file_name(format!("{stem}-full.png"));
    write_output(
        &full_path,
        &tenon_sim::png::encode(full.width, full.height, 3, &rgb)?,
    )?;
    println!(
        "wrote {} ({} black pixels of {}) and {}",
        args.out.display(),
        roi.black_pixels(),
        roi.pixels.len(),
        full_path.display()
    );
    Ok(())
}

/// A flag that SIGINT (Ctrl-C) and SIGTERM set: every long command polls it and stops
/// cleanly within a second.
pub(crate) fn interrupt_flag() -> Result<std::sync::Arc<std::sync::atomic::AtomicBool>> {
    let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [signal_hook::consts::SIGINT, signal_hook::consts::SIGTERM] {
        signal_hook::flag::register(sig, std::sync::Arc::clone(&stop))
            .context("installing the Ctrl-C handler")?;
    }
    Ok(stop)
}

fn train(args: &TrainArgs) -> Result<()> {
    use tenon_agent::trainer::Trainer;
    let stop = interrupt_flag()?;
    let device = tenon_agent::learner::device_by_name(&args.device)?;
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let t = Trainer::resume_on(dir, args.steps, device)
                .with_context(|| format!("resuming the run in {}", dir.display()))?;
            say_resumed(dir, t.counters());
            (t, dir.clone())
        }
        None => {
            let cfg =
                resolve_train_config(&args.preset, args.config.as_deref(), args.steps, args.seed)?;
            let t = Trainer::create_on(&args.out, cfg, device)
                .with_context(|| format!("starting a run in {}", args.out.display()))?;
            (t, args.out.clone())
        }
    };
    let resume = format!("tenon train --resume {}", dir.display());
    drive_training(&mut trainer, &dir, &stop, &resume)
}

/// The line a resume prints.
pub(crate) fn say_resumed(dir: &std::path::Path, c: &tenon_agent::trainer::Counters) {
    eprintln!(
        "resumed {} at step {} ({} episodes)",
        dir.display(),
        c.env_steps,
        c.episodes
    );
}

/// A preset, a config file of overrides, and the flags over both.
pub(crate) fn resolve_train_config(
    preset: &str,
    config: Option<&std::path::Path>,
    steps: Option<u64>,
    seed: Option<u64>,
) -> Result<tenon_agent::trainer::TrainConfig> {
    let mut cfg = tenon_agent::trainer::TrainConfig::preset(preset)?;
    if let Some(path) = config {
        let text =
            std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
        cfg = cfg
            .with_overrides(&text)
            .with_context(|| format!("in {}", path.display()))?;
    }
    if let Some(s) = steps {
        cfg.total_steps = s;
    }
    if let Some(s) = seed {
        cfg.seed = s;
    }
    Ok(cfg)
}

/// Runs a trainer to its budget or to Ctrl-C, with the progress line, and says how it ended.
pub(crate) fn drive_training<C: tenon_task::Cell>(
    trainer: &mut tenon_agent::trainer::Trainer<C>,
    dir: &std::path::Path,
    stop: &std::sync::Arc<std::sync::atomic::AtomicBool>,
    resume_command: &str,
) -> Result<()>
where
    tenon_task::TaskError: From<C::Error>,
{
    use tenon_agent::trainer::Stop;
    progress::log_to_file(&dir.join("tenon.log"))?;
    let start = trainer.counters().env_steps;
    let mut bar = progress::Progress::new("training", trainer.config().total_steps, "steps");
    bar.set(start, "starting");
    let outcome = trainer.run(stop, |p| {
        let msg = format!(
            "episodes {} | success {:.0}% | eps {:.3} | loss {:.4} | {:.0} steps/s",
            p.episodes,
            100.0 * p.success_rate,
            p.epsilon,
            p.loss,
            p.steps_per_s,
        );
        bar.set(p.env_steps, &msg);
    });
    bar.finish();
    match outcome.context("training")? {
        Stop::Finished => println!(
            "finished {} steps; checkpoint in {}",
            trainer.counters().env_steps,
            dir.join("checkpoint.ckpt").display()
        ),
        Stop::Interrupted => println!(
            "interrupted at step {}; saved. Resume with: {resume_command}",
            trainer.counters().env_steps,
        ),
    }
    if let Some(b) = trainer.best() {
        println!(
            "best greedy evaluation: {:.0}% success, reward {:.4}, at step {} ({})",
            100.0 * b.success_rate,
            b.mean_reward,
            b.at_step,
            dir.join("best.ckpt").display()
        );
    }
    Ok(())
}

fn eval(args: &EvalArgs) -> Result<()> {
    let EvalArgs {
        policy,
        checkpoint,
        rect_checkpoint: _,
        protocol: ProtocolArg::Paper,
        episodes,
        seed,
        max_steps,
        out,
        traces,
        rows,
    } = args;
    let (policy, episodes, seed, max_steps, traces) =
        (*policy, *episodes, *seed, *max_steps, *traces);
    let (checkpoint, out, rows) = (checkpoint.as_ref(), out.as_ref(), rows.as_deref());
    use tenon_task::cell::SimCellConfig;
    use tenon_task::env::{EnvConfig, TaskGeometry};
    use tenon_task::eval::{
        ROWS, format_table3, format_table4, paper_protocol_with_progress, records_csv,
    };
    use tenon_task::{Policy, RandomPolicy, SpiralPolicy};
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        bail!("--episodes {episodes} must be in [1, {MAX_EVAL_EPISODES}] per row");
    }
    if let Some(dir) = out {
        check_out_dir(dir, &["episodes.csv", "traces.csv", "report.json"])?;
    }
    let env = EnvConfig {
        max_steps,
        ..EnvConfig::default()
    };
    // Read and check the checkpoint once, before any episode runs; each row builds its agent
    // from these bytes.
    let read = |path: Option<&PathBuf>| -> Result<Option<Vec<u8>>> {
        let Some(path) = path else { return Ok(None) };
        let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
        tenon_agent::policy::GreedyAgent::from_bytes(&bytes)
            .with_context(|| format!("loading {}", path.display()))?;
        Ok(Some(bytes))
    };
    let checkpoint = read(checkpoint)?;
    let rect_checkpoint = read(args.rect_checkpoint.as_ref())?;
    let make = move |g: &TaskGeometry| -> Box<dyn Policy> {
        // The rectangular row runs the rectangular-peg agent when one is given.
        let bytes = match &rect_checkpoint {
            Some(rect) if !g.round_peg => Some(rect),
            _ => checkpoint.as_ref(),
        };
        if let Some(bytes) = bytes {
            return match tenon_agent::policy::GreedyAgent::from_bytes(bytes) {
                Ok(agent) => Box::new(agent),
                // Decoded once already; should it ever fail, every action reports it.
                Err(e) => Box::new(Broken(e.to_string())),
            };
        }
        match policy {
            PolicyArg::Random => Box::new(RandomPolicy::default()),
            PolicyArg::Spiral => Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m)),
            PolicyArg::Guided => Box::new(SpiralPolicy::guided(g.action.z_peg_m)),
        }
    };
    let rows: Vec<&str> = match rows {
        Some(r) => r.iter().map(String::as_str).collect(),
        None => ROWS.to_vec(),
    };
    let total = u64::from(episodes) * rows.len() as u64;
    let mut bar = progress::Progress::new("eval", total, "episodes");
    let (mut done, mut ok) = (0_u64, 0_u64);
    let report = paper_protocol_with_progress(
        &env,
        &SimCellConfig::default(),
        &make,
        (episodes, seed),
        traces,
        &rows,
        &mut |r| {
            done += 1;
            ok += u64::from(r.success);
            bar.set(done, &format!("row {} | {ok}/{done} successes", r.row));
        },
    )
    .context("running the evaluation")?;
    bar.finish();
    if !report.table3.is_empty() {
        println!(
            "Table 3 (FNT: untrained, i.e. random, fixed start; RT: random starts within 4 mm; FT: fixed 3 mm start)\n"
        );
        println!("{}", format_table3(&report.table3));
    }
    if !report.table4.is_empty() {
        println!("Table 4 (random starts)\n");
        println!("{}", format_table4(&report.table4));
    }
    if let Some(dir) = out {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        let csv = dir.join("episodes.csv");
        write_output(&csv, records_csv(&report.records)?.as_bytes())?;
        if traces {
            let path = dir.join("traces.csv");
            write_output(
                &path,
                tenon_task::eval::traces_csv(&report.traces)?.as_bytes(),
            )?;
            println!("wrote {}", path.display());
        }
        let json = dir.join("report.json");
        let text = serde_json::to_string_pretty(&report).context("encoding the report")?;
        write_output(&json, text.as_bytes())?;
        println!("wrote {} and {}", csv.display(), json.display());
    }
    Ok(())
}

/// Refuses an output folder that cannot take the results, before any work is done: an
/// existing non-folder, or a folder whose result files are not regular files.
pub(crate) fn check_out_dir(dir: &std::path::Path, files: &[&str]) -> Result<()> {
    match std::fs::metadata(dir) {
        Ok(m) if !m.is_dir() => bail!("--out {} exists and is not a folder", dir.display()),
        Ok(_) => {
            for f in files {
                tenon_core::output::resolve_target(&dir.join(f))
                    .with_context(|| format!("--out {}", dir.display()))?;
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => Ok(()),
        Err(e) => Err(e).with_context(|| format!("--out {}", dir.display())),
    }
}

/// The most episodes `tenon eval` runs per row: a million is days of compute and hundreds of
/// megabytes of records; more is a typo.
pub(crate) const MAX_EVAL_EPISODES: u32 = 1_000_000;

/// A policy that could not be built: every action is the error.
struct Broken(String);

impl tenon_task::Policy for Broken {
    fn reset(&mut self, _seed: u64) {}
    fn act(
        &mut self,
        _: &tenon_task::Observation,
    ) -> Result<tenon_core::Action, tenon_task::TaskError> {
        Err(tenon_task::TaskError::Policy(self.0.clone()))
    }
    fn name(&self) -> String {
        "broken".into()
    }
}

fn probe(scenario: &std::path::Path, out: &std::path::Path, seed: Option<u64>) -> Result<()> {
    let text = std::fs::read_to_string(scenario)
        .with_context(|| format!("reading {}", scenario.display()))?;
    let mut sc = Scenario::from_toml(&text)
        .with_context(|| format!("in scenario {}", scenario.display()))?;
    if let Some(s) = seed {
        sc.seed = s;
    }
    let features = sc.features().context("setting up the scenario")?;
    let stop = interrupt_flag()?;
    let mut w = tenon_core::output::OutputFile::create(out)
        .with_context(|| format!("--out {}", out.display()))?;
    writeln!(w, "{}", ProbeRow::csv_header(&features))?;
    let summary = sc
        .run(|row| {
            if stop.load(std::sync::atomic::Ordering::Relaxed) {
                return Err(std::io::Error::new(
                    std::io::ErrorKind::Interrupted,
                    "interrupted (Ctrl-C); nothing was written",
                ));
            }
            writeln!(w, "{}", row.to_csv())
        })
        .map_err(|e| match e {
            ProbeError::Sim(e) => anyhow::Error::new(e).context("simulating the scenario"),
            ProbeError::Sink(e) => {
                anyhow::Error::new(e).context(format!("writing {}", out.display()))
            }
        })?;
    if summary.rows == 0 {
        bail!("the path produced no motion; nothing was written");
    }
    w.commit()
        .with_context(|| format!("writing {}", out.display()))?;
    println!(
        "wrote {} sub-steps to {}; peak contact force {:.2} N; {} sub-steps above the solver tolerance",
        summary.rows,
        out.display(),
        summary.max_force_n,
        summary.unconverged_substeps
    );
    Ok(())
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    progress::init_logging(cli.verbose);
    let result = match &cli.command {
        Command::Probe {
            scenario,
            out,
            seed,
        } => probe(scenario, out, *seed),
        Command::Render(args) => render(args),
        Command::Plot { run, row } => plot::plot(run, row).map(|files| {
            for f in files {
                println!("wrote {}", f.display());
            }
        }),
        Command::Train(args) => train(args),
        Command::Eval(args) => eval(args),
        Command::Ursim(args) => ur::ursim(args),
        Command::Run(args) => ur::run(args),
        Command::FtCheck(args) => ur::ft_check(args),
        Command::CameraCheck(args) => ur::camera_check(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e:#}");
            ExitCode::FAILURE
        }
    }
}
