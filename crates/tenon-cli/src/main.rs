//! The `tenon` binary. `train` and `eval` run on a cell: the simulator by default, or a UR
//! robot or the emulator with `--cell FILE` (`train`, `eval`); `ursim` is the emulator,
//! `ft-check` and `camera-check` the wiring checks of a cell (`ur`); `probe` runs a scripted
//! TCP path on the contact simulator, `render` draws the camera's view, and `plot` the
//! figures of a run (`plot`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use std::io::Write;
use std::path::PathBuf;
use std::process::ExitCode;
use tenon_sim::scenario::{ProbeError, ProbeRow, Scenario};

use files::{frame_with_roi, write_output};
use stop::{EXIT_INTERRUPTED, Interrupted, interrupt_flag};

mod eval;
mod files;
mod plot;
mod progress;
mod record;
mod replay;
mod stop;
mod train;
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
    /// Train the agent on the simulator, or on a UR cell with --cell. Writes the run folder
    /// (resolved config, experience log, checkpoints, metrics.csv, TensorBoard events);
    /// Ctrl-C saves and exits, and `--resume` goes on exactly where it stopped.
    Train(train::TrainArgs),
    /// Evaluate a policy with the paper's protocol: on the simulator, table 3 (FNT, RT, FT)
    /// and table 4 (round and rectangular peg); on a UR cell (--cell), the table-3 rows with
    /// the same episode seeds. 95% Wilson intervals on the success rates.
    Eval(eval::EvalArgs),
    /// Play one episode of an evaluation row again on the simulator and draw it as an
    /// animated GIF: the agent's camera crop, a side view of the peg in the hole (simulator
    /// truth) and Fz and Mx on the TCS zones. With --traces (an evaluation's traces.csv) the
    /// actions come from the trace and every step is checked against it.
    Replay(replay::ReplayArgs),
    /// Run the UR emulator: RTDE (30004), dashboard (29999) and script (30003) servers on
    /// 127.0.0.1, backed by the contact simulator, until Ctrl-C.
    Ursim(ur::UrSimArgs),
    /// Replaced: `tenon eval --cell FILE` evaluates on a cell, `tenon train --cell FILE`
    /// trains on one.
    #[command(hide = true)]
    Run {
        /// Whatever was given.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Write a checkpoint's online network as safetensors: named tensors in PyTorch's layouts
    /// and the architecture and input scaling in the metadata (`tenon.qnet.QNet` in the
    /// Python package loads it).
    Export {
        /// The checkpoint (a run's best.ckpt or checkpoint.ckpt).
        #[arg(long)]
        checkpoint: PathBuf,
        /// Output file (.safetensors).
        #[arg(long)]
        out: PathBuf,
    },
    /// Read the cell's external F/T sensor live, with the measured rate and the dropped and
    /// damaged samples: the first check after wiring a sensor.
    FtCheck(ur::FtCheckArgs),
    /// Grab a frame from the cell's camera: the full frame with the region of interest drawn,
    /// and the agent's 100x100 view, to choose and check `camera.roi_px`.
    CameraCheck(ur::CameraCheckArgs),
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
    /// Render the cell changed by this file, as `tenon eval --shift` reads it: `[camera]` (its
    /// `[camera.appearance]` too: texture, lights, vignetting, mount jitter) and `[sim.*]`.
    #[arg(long)]
    shift: Option<PathBuf>,
}

/// `tenon export`: the checkpoint read and checked whole before anything is written.
fn export(checkpoint: &std::path::Path, out: &std::path::Path) -> Result<()> {
    let warm = tenon_agent::trainer::WarmStart::load(checkpoint)
        .with_context(|| format!("--checkpoint {}", checkpoint.display()))?;
    let bytes = tenon_agent::export::safetensors_bytes(&warm)?;
    write_output(out, &bytes)?;
    println!(
        "wrote {} ({} bytes: the online network of run {}, {} preset, {} steps)",
        out.display(),
        bytes.len(),
        warm.source().run_id,
        warm.source().preset,
        warm.source().env_steps
    );
    Ok(())
}

fn render(args: &RenderArgs) -> Result<()> {
    use tenon_core::{Pose, UnitQuaternion, Vector3};
    use tenon_sim::camera::{Camera, CameraConfig};
    use tenon_sim::{ContactSim, SimConfig};
    let [x, y, z] = [args.tip_mm[0], args.tip_mm[1], args.tip_mm[2]];
    let (sim_cfg, camera_cfg) = match &args.shift {
        None => (SimConfig::default(), CameraConfig::default()),
        Some(path) => {
            let text = tenon_core::input::read_input_text(
                path,
                "shift file",
                tenon_core::input::MAX_CONFIG_BYTES,
            )?;
            let shift = tenon_task::shift::Shift::apply_in(
                &text,
                &tenon_task::EnvConfig::default(),
                &tenon_task::cell::SimCellConfig::default(),
                path.parent(),
            )
            .with_context(|| format!("--shift {}", path.display()))?;
            let cell = shift.cell;
            let camera = cell
                .camera
                .with_context(|| format!("--shift {}: it turns the camera off", path.display()))?;
            (cell.sim, camera)
        }
    };
    let params = sim_cfg.to_params().context("the simulator")?;
    let z_peg = params.tcp_from_peg.translation_m.z;
    let down = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), std::f64::consts::PI)
        * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), args.wrist_deg.to_radians());
    let tcp =
        params.base_from_hole * Pose::new(Vector3::new(x * 1e-3, y * 1e-3, z * 1e-3 + z_peg), down);
    let sim =
        ContactSim::new(params, tcp).context("placing the peg (it must be clear of the plate)")?;
    let mut cam = Camera::new(&camera_cfg, &sim, args.seed).context("the camera")?;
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

/// An error and its causes on one line, each said once ([`tenon_core::error::chain`]).
fn one_line(e: &anyhow::Error) -> String {
    tenon_core::error::chain(e.as_ref())
}

/// What an interrupted probe says.
const INTERRUPTED_PROBE: &str = "interrupted (Ctrl-C); nothing was written";

fn probe(scenario: &std::path::Path, out: &std::path::Path, seed: Option<u64>) -> Result<()> {
    let text = tenon_core::input::read_input_text(
        scenario,
        "probe scenario",
        tenon_core::input::MAX_CONFIG_BYTES,
    )?;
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
                    INTERRUPTED_PROBE,
                ));
            }
            writeln!(w, "{}", row.to_csv())
        })
        .map_err(|e| match e {
            ProbeError::Sink(e) if e.kind() == std::io::ErrorKind::Interrupted => {
                anyhow::Error::new(Interrupted(INTERRUPTED_PROBE.into()))
            }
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
        Command::Train(args) => train::train(args),
        Command::Eval(args) => eval::eval(args),
        Command::Replay(args) => replay::replay(args),
        Command::Ursim(args) => ur::ursim(args),
        Command::Run { .. } => Err(anyhow::anyhow!(
            "`tenon run` is gone: evaluate on a cell with `tenon eval --cell FILE` (`--row R` \
             is now `--rows R`) and train on one with `tenon train --cell FILE` (was `tenon run \
             --train`)"
        )),
        Command::Export { checkpoint, out } => export(checkpoint, out),
        Command::FtCheck(args) => ur::ft_check(args),
        Command::CameraCheck(args) => ur::camera_check(args),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) if e.downcast_ref::<Interrupted>().is_some() => {
            eprintln!("{}", one_line(&e));
            ExitCode::from(EXIT_INTERRUPTED)
        }
        Err(e) => {
            eprintln!("error: {}", one_line(&e));
            ExitCode::FAILURE
        }
    }
}
