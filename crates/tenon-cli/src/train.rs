//! `tenon train [--cell FILE]`: the agent trained on the simulator (the default cell) or on a
//! UR cell (a robot or the emulator), with the same run folder, experience log, checkpoints
//! and exact counters either way; Ctrl-C saves, and `--resume` goes on where it stopped.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use anyhow::{Context, Result};
use tenon_agent::trainer::{Counters, Stop, TrainConfig, Trainer, TrainerBuilder, WarmStart};
use tenon_task::env::PegInHoleEnv;
use tenon_ur::UrCellConfig;

use crate::record::Recorder;

/// What `tenon train` does.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// Train on this cell (a cell file, TOML: a UR robot or the emulator; see
    /// examples/cell-ursim.toml) instead of the simulator. The task settings then come from
    /// the cell file's `[env]`, and there is no periodic evaluation (robot time goes to
    /// training; evaluate the checkpoint with `tenon eval --cell`).
    #[arg(long)]
    cell: Option<PathBuf>,
    /// Hyper-parameter preset: `paper` (table 1 exactly), `fast` (the quickest to the round
    /// peg's goal on a CPU; see the README for each departure), `versatile` (`fast` on a mix
    /// of five pegs, round and rectangular: one network for table 4) or `blind` (`fast` with
    /// a teacher that sees nothing: the blind spiral's demonstrations only). `fast` and
    /// `versatile` learn from the sighted search, which finds the hole in the camera image;
    /// no preset uses a teacher told where the hole is.
    #[arg(long, default_value = "fast", conflicts_with = "resume")]
    preset: String,
    /// TOML file of fields to change from the preset (tables merge key by key).
    #[arg(long, conflicts_with = "resume")]
    config: Option<PathBuf>,
    /// Go on with the run in this folder, from its checkpoint and experience log (on a robot,
    /// the episode that was in progress is cut: a robot cannot replay it).
    #[arg(long)]
    resume: Option<PathBuf>,
    /// Run folder of a new run (default `train-run`; `train-run-cell` with --cell).
    #[arg(long, conflicts_with = "resume")]
    out: Option<PathBuf>,
    /// Environment steps to train for (overrides the preset, or extends a resumed run).
    #[arg(long)]
    steps: Option<u64>,
    /// Seed of a new run.
    #[arg(long, conflicts_with = "resume")]
    seed: Option<u64>,
    /// Start a new run from this checkpoint's trained weights (a run's best.ckpt or
    /// checkpoint.ckpt; from the simulator, to fine-tune on a cell): its network and input
    /// scaling, with fresh counters, a fresh optimizer and an empty replay. Epsilon starts
    /// over: set `[epsilon]` for fine-tuning (examples/finetune.toml).
    #[arg(long, conflicts_with = "resume")]
    init: Option<PathBuf>,
    /// Train on the simulator changed by this shift file (the format of `tenon eval --shift`:
    /// `[env]`, `[sim.*]`, `[sensor]`, `[camera]`), standing in for a real cell: with `--init`,
    /// fine-tuning measured before robot time is spent. As a cell is one cell, the preset's
    /// and --config's per-episode draws are off but the pegs (the file's own
    /// `[env.randomization]` draws). The run keeps the change in its
    /// config.toml (`[cell]`), so `--resume` trains on the same cell.
    #[arg(long, conflicts_with_all = ["resume", "cell"])]
    shift: Option<PathBuf>,
    /// Learner backend: `cpu` (tenon's own kernels), `flex` (burn's pure-Rust CPU backend) or
    /// `cuda` (burn on a GPU; a build with `--features cuda`).
    #[arg(long, default_value = "cpu")]
    device: String,
    #[command(flatten)]
    rerun: crate::record::RerunArgs,
}

/// Runs `tenon train`: one path for the simulator and a cell, which differ only in the
/// environment the trainer is built on.
pub fn train(args: &TrainArgs) -> Result<()> {
    // A cell file, and the task geometry it gives, are checked before anything else.
    let cell = match &args.cell {
        Some(path) => {
            let cfg = UrCellConfig::load(path)?;
            let geometry = cfg.geometry()?;
            Some((path.as_path(), cfg, geometry))
        }
        None => None,
    };
    let stop = crate::stop::interrupt_flag()?;
    let device = tenon_agent::backend::device_by_name(&args.device)?;
    let (builder, dir) = match &args.resume {
        Some(dir) => {
            let b = TrainerBuilder::resume(dir, args.steps)
                .with_context(|| format!("reading the run in {}", dir.display()))?;
            if cell
                .as_ref()
                .is_some_and(|(_, c, _)| b.config().env != c.env)
            {
                tracing::warn!(
                    "the cell file's [env] differs from the run's; the run's settings are kept"
                );
            }
            (b, dir.clone())
        }
        None => {
            let mut cfg = resolve_config(args)?;
            if let Some((_, c, _)) = &cell {
                cfg.env = c.env.clone();
            }
            if let Some(path) = &args.shift {
                apply_shift(path, &mut cfg)
                    .with_context(|| format!("--shift {}", path.display()))?;
            }
            let warm = warm_start(args, &mut cfg)?;
            let default = if cell.is_some() {
                "train-run-cell"
            } else {
                "train-run"
            };
            let dir = args.out.clone().unwrap_or_else(|| default.into());
            let mut b = TrainerBuilder::new(&dir, cfg);
            if let Some(w) = warm {
                b = b.warm(w)?;
            }
            (b, dir)
        }
    };
    let builder = builder.device(device);
    // The recording's file is made before the run's folder or the robot.
    let recorder = Recorder::open(&args.rerun, "tenon train", &builder.config().env.tcs)?;
    let doing = match &args.resume {
        Some(_) => "resuming",
        None => "starting",
    };
    let context = || format!("{doing} the run in {}", dir.display());
    let cell_path = cell.as_ref().map(|(path, _, _)| *path);
    match &cell {
        None => {
            let mut t = builder.on_sim().with_context(context)?;
            go(&mut t, args, (&dir, cell_path), &stop, recorder)
        }
        Some((_, cfg, geometry)) => {
            let mut robot = crate::ur::connect(cfg)?;
            robot.set_interrupt(stop.clone());
            let env = PegInHoleEnv::new(robot, builder.config().env.clone(), *geometry)?;
            let mut t = builder.on_cell(env).with_context(context)?;
            go(&mut t, args, (&dir, cell_path), &stop, recorder)
        }
    }
}

/// Trains with a built trainer: says it resumed, or keeps the cell file of a new run on a cell
/// with it, then drives it to the end or a stop.
fn go<C: tenon_task::Cell>(
    trainer: &mut Trainer<C>,
    args: &TrainArgs,
    (dir, cell_path): (&Path, Option<&Path>),
    stop: &Arc<AtomicBool>,
    recorder: Option<Recorder>,
) -> Result<()>
where
    tenon_task::TaskError: From<C::Error>,
{
    match (&args.resume, cell_path) {
        (Some(_), _) => say_resumed(dir, trainer.counters()),
        (None, Some(path)) => {
            // Keep the cell file with the run, for the record.
            let text = tenon_core::input::read_input(
                path,
                "cell file",
                tenon_core::input::MAX_CONFIG_BYTES,
            )?;
            crate::files::write_output(&dir.join("cell.toml"), &text)?;
        }
        (None, None) => {}
    }
    let resume = match cell_path {
        Some(path) => format!(
            "tenon train --cell {} --resume {}",
            path.display(),
            dir.display()
        ),
        None => format!("tenon train --resume {}", dir.display()),
    };
    drive(trainer, dir, stop, &resume, recorder)
}

/// The line a resume prints.
fn say_resumed(dir: &Path, c: &Counters) {
    eprintln!(
        "resumed {} at step {} ({} episodes)",
        dir.display(),
        c.env_steps,
        c.episodes
    );
}

/// The preset, the config file of overrides, and the flags over both.
fn resolve_config(args: &TrainArgs) -> Result<TrainConfig> {
    let mut cfg = TrainConfig::preset(&args.preset)?;
    if let Some(path) = &args.config {
        let text = tenon_core::input::read_input_text(
            path,
            "training config",
            tenon_core::input::MAX_CONFIG_BYTES,
        )?;
        cfg = cfg
            .with_overrides(&text)
            .with_context(|| format!("in {}", path.display()))?;
    }
    if let Some(s) = args.steps {
        cfg.total_steps = s;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    if cfg.uses_privileged_teacher() {
        eprintln!(
            "privileged teacher: demo_policy = \"guided\" is told where the hole is (the \
             simulator's truth; on a cell, the taught hole pose), which no cell knows so well; \
             the presets' sighted teacher reads only the observation"
        );
    }
    Ok(cfg)
}

/// `--shift`'s file, checked as an evaluation's (both pegs built on the shifted cell), onto
/// `cfg`: the configuration's per-episode draws but its pegs turned off
/// ([`tenon_task::Randomization::pegs_only`]), its `[env]` into the task settings, the rest
/// into `cell` with a relative photograph's path made absolute, so that the run's config.toml
/// names the same file from any working folder.
fn apply_shift(path: &Path, cfg: &mut TrainConfig) -> Result<()> {
    let text = tenon_core::input::read_input_text(
        path,
        "shift file",
        tenon_core::input::MAX_CONFIG_BYTES,
    )?;
    let dir = path.parent();
    let mut table: toml::Table =
        toml::from_str(&text).map_err(|e| tenon_task::TaskError::because("shift file", e))?;
    // The shifted simulator stands in for a cell, whose camera and physics are its own: the
    // preset's and --config's per-episode draws of them would train on other cells.
    let held = cfg.env.randomization.pegs_only();
    if held != cfg.env.randomization {
        eprintln!(
            "the run's per-episode draws of appearance and physics are off (the {} preset's and \
             --config's): the shifted cell is one cell (its shift file's [env.randomization] may \
             draw)",
            cfg.preset
        );
        cfg.env.randomization = held;
    }
    let shift = tenon_task::shift::Shift::apply_table(
        &table,
        &cfg.env,
        &tenon_task::cell::SimCellConfig::default(),
        dir,
    )?;
    table.remove("env");
    if let Some(toml::Value::String(photo)) = table
        .get_mut("camera")
        .and_then(|c| c.get_mut("appearance"))
        .and_then(|a| a.get_mut("plate_texture"))
    {
        let p = dir.unwrap_or(Path::new("")).join(&*photo);
        let p = std::path::absolute(&p).with_context(|| format!("the path {}", p.display()))?;
        *photo = p.display().to_string();
    }
    eprintln!("training on the cell changed by {}:", path.display());
    for (key, value) in &shift.changes {
        eprintln!("  {key} = {value}");
    }
    cfg.env = shift.env;
    cfg.cell = table;
    Ok(())
}

/// `--init`'s checkpoint, read and checked before anything runs; the run takes its network
/// (architecture and input scaling), which its weights belong to.
fn warm_start(args: &TrainArgs, cfg: &mut TrainConfig) -> Result<Option<WarmStart>> {
    let Some(path) = &args.init else {
        return Ok(None);
    };
    let warm = WarmStart::load(path).with_context(|| format!("--init {}", path.display()))?;
    if cfg.learner.network != *warm.network() {
        eprintln!(
            "the run takes the network of {} (its weights' architecture and input scaling), \
             not the {} preset's",
            path.display(),
            cfg.preset
        );
        cfg.learner.network = warm.network().clone();
    }
    let s = warm.source();
    eprintln!(
        "starting from the weights of {} ({} preset, {} steps, run {})",
        s.checkpoint, s.preset, s.env_steps, s.run_id
    );
    Ok(Some(warm))
}

/// Runs a trainer to its budget or to Ctrl-C, with the progress line, and says how it ended.
fn drive<C: tenon_task::Cell>(
    trainer: &mut Trainer<C>,
    dir: &Path,
    stop: &Arc<AtomicBool>,
    resume_command: &str,
    recorder: Option<Recorder>,
) -> Result<()>
where
    tenon_task::TaskError: From<C::Error>,
{
    if let Some(r) = &recorder {
        trainer.set_on_step(r.sink());
    }
    crate::progress::log_to_file(&dir.join("tenon.log"))?;
    let start = trainer.counters().env_steps;
    let mut bar = crate::progress::Progress::new("training", trainer.config().total_steps, "steps");
    bar.set(start, "starting");
    let outcome = trainer.run(stop, |p| {
        // No update yet in this process (a resumed run that is already at its budget, or
        // one still in its warm-up): no loss to show, rather than NaN.
        let loss = if p.loss.is_finite() {
            format!("{:.4}", p.loss)
        } else {
            "-".into()
        };
        let msg = format!(
            "episodes {} | success {:.0}% | eps {:.3} | loss {loss} | {:.0} steps/s",
            p.episodes,
            100.0 * p.success_rate,
            p.epsilon,
            p.steps_per_s,
        );
        bar.set(p.env_steps, &msg);
    });
    bar.finish();
    // The recording ends with the run, however it ended: what it holds is written.
    drop(trainer.take_on_step());
    if let Some(r) = recorder {
        r.finish()?;
    }
    let stopped = outcome.context("training")?;
    if stopped == Stop::Finished {
        println!(
            "finished {} steps ({} of this process's moves ran beside gradient updates); \
             checkpoint in {}",
            trainer.counters().env_steps,
            trainer.overlapped_steps(),
            dir.join("checkpoint.ckpt").display()
        );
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
    if stopped == Stop::Interrupted {
        return Err(crate::stop::Interrupted(format!(
            "interrupted at step {}; saved. Resume with: {resume_command}",
            trainer.counters().env_steps,
        ))
        .into());
    }
    Ok(())
}
