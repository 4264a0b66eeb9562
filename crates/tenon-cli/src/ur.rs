//! `tenon ursim` (the UR emulator) and `tenon run --cell` (the task on a UR cell).

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
use tenon_task::env::PegInHoleEnv;
use tenon_task::eval::{format_table3, records_csv, run_episodes_into, summarize};
use tenon_task::{Policy, RandomPolicy, SpiralPolicy};
use tenon_ur::{UrCell, UrCellConfig};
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
    let stop = crate::interrupt_flag()?;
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
    let ran = sim.run_until(&stop);
    let snap = sim.snapshot();
    sim.shutdown();
    println!(
        "stopped after {:.1} s simulated, {} programs, {} protective stops",
        snap.time_s, snap.programs_loaded, snap.protective_stops
    );
    ran.context("the emulator failed")
}

/// What `tenon run` does.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// The cell file (TOML; see examples/cell-ursim.toml and examples/cell-ur5e-ft300.toml).
    #[arg(long)]
    cell: PathBuf,
    /// `random`, `spiral` or `guided` (the spiral told the taught hole pose); ignored with
    /// --checkpoint.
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
    /// Evaluating: folder for episodes.csv (created if missing). Training: the new run's
    /// folder (default `train-run-cell`).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Train on the cell instead of evaluating: a new run in --out, with the same experience
    /// log, checkpoints and exact counters as on the simulator.
    #[arg(long)]
    train: bool,
    /// Training: hyper-parameter preset (`paper` or `fast`).
    #[arg(long, default_value = "fast", requires = "train")]
    preset: String,
    /// Training: TOML file of fields to change from the preset. The task settings come from
    /// the cell file's `[env]`.
    #[arg(long, requires = "train")]
    config: Option<PathBuf>,
    /// Training: go on with the run in this folder (the episode that was in progress is cut:
    /// a robot cannot replay it).
    #[arg(long, requires = "train")]
    resume: Option<PathBuf>,
    /// Training: environment steps to train for (or to extend a resumed run to).
    #[arg(long, requires = "train")]
    steps: Option<u64>,
}

/// Trains on a UR cell: the simulator's trainer with the robot as its cell. There is no
/// periodic evaluation (robot time goes to training); evaluate the checkpoint with
/// `tenon run --cell F --checkpoint RUN/checkpoint.ckpt`.
fn train_on_cell(args: &RunArgs, cfg: &UrCellConfig) -> Result<()> {
    use tenon_agent::trainer::{SavedRun, Trainer};
    let stop = crate::interrupt_flag()?;
    let geometry = cfg.geometry()?;
    let device = tenon_agent::learner::device_by_name("flex")?;
    let (mut trainer, dir) = match &args.resume {
        Some(dir) => {
            let saved = SavedRun::open(dir, args.steps)
                .with_context(|| format!("reading the run in {}", dir.display()))?;
            if saved.config().env != cfg.env {
                tracing::warn!(
                    "the cell file's [env] differs from the run's; the run's settings are kept"
                );
            }
            let mut cell = connect(cfg)?;
            cell.set_interrupt(stop.clone());
            let env = PegInHoleEnv::new(cell, saved.config().env.clone(), geometry)?;
            let t = Trainer::resume_with(saved, device, env, None)
                .with_context(|| format!("resuming the run in {}", dir.display()))?;
            crate::say_resumed(dir, t.counters());
            (t, dir.clone())
        }
        None => {
            let mut tcfg = crate::resolve_train_config(
                &args.preset,
                args.config.as_deref(),
                args.steps,
                Some(args.seed),
            )?;
            tcfg.env = cfg.env.clone();
            let dir = args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("train-run-cell"));
            let mut cell = connect(cfg)?;
            cell.set_interrupt(stop.clone());
            let env = PegInHoleEnv::new(cell, tcfg.env.clone(), geometry)?;
            let t = Trainer::create_with(&dir, tcfg, device, env, None)
                .with_context(|| format!("starting a run in {}", dir.display()))?;
            // Keep the cell file with the run, for the record.
            let cell_text = std::fs::read(&args.cell)
                .with_context(|| format!("reading {}", args.cell.display()))?;
            crate::write_output(&dir.join("cell.toml"), &cell_text)?;
            (t, dir)
        }
    };
    let resume = format!(
        "tenon run --cell {} --train --resume {}",
        args.cell.display(),
        dir.display()
    );
    crate::drive_training(&mut trainer, &dir, &stop, &resume)
}

fn connect(cfg: &UrCellConfig) -> Result<UrCell> {
    UrCell::connect(cfg).with_context(|| {
        format!(
            "connecting to the UR at {} (RTDE port {})",
            cfg.robot.host, cfg.robot.rtde_port
        )
    })
}

/// Evaluates a policy on a UR cell (a robot or the emulator), with `tenon eval`'s seeds; or
/// trains on it with `--train`.
pub fn run(args: &RunArgs) -> Result<()> {
    let cfg = UrCellConfig::load(&args.cell)?;
    if args.train {
        return train_on_cell(args, &cfg);
    }
    if !(1..=crate::MAX_EVAL_EPISODES).contains(&args.episodes) {
        bail!(
            "--episodes {} must be in [1, {}]",
            args.episodes,
            crate::MAX_EVAL_EPISODES
        );
    }
    // The protocol's own row, so the seeds match `tenon eval` on the simulator.
    let row = tenon_task::eval::EvalRow::by_name(&args.row)?;
    if row.shape.is_some() {
        bail!(
            "--row {}: a UR cell runs FT, RT or FNT (the peg is the one in the gripper)",
            args.row
        );
    }
    let (mode, untrained, row_seed) = (row.start_mode, row.untrained, row.seed(args.seed));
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
            "guided" => Box::new(SpiralPolicy::guided(geometry.action.z_peg_m)),
            "random" => Box::new(RandomPolicy::default()),
            other => bail!("--policy {other:?}: random, spiral or guided"),
        },
    };
    if let Some(dir) = &args.out {
        crate::check_out_dir(dir, &["episodes.csv"])?;
    }
    let stop = crate::interrupt_flag()?;
    let mut cell = connect(&cfg)?;
    cell.set_interrupt(stop.clone());
    let mut env = PegInHoleEnv::new(cell, env_cfg, geometry)?;
    let mut records = Vec::new();
    let mut bar = crate::progress::Progress::new(&args.row, u64::from(args.episodes), "episodes");
    let (mut done, mut ok) = (0_u64, 0_u64);
    let mut on_episode = |r: &tenon_task::eval::EpisodeRecord| {
        done += 1;
        ok += u64::from(r.success);
        bar.set(
            done,
            &format!("{ok}/{done} successes, last {} steps", r.steps),
        );
    };
    let ran = run_episodes_into(
        &mut env,
        policy.as_mut(),
        &args.row,
        args.episodes,
        row_seed,
        tenon_task::eval::Hooks {
            stop: Some(&stop),
            on_episode: Some(&mut on_episode),
            ..Default::default()
        },
        &mut records,
    );
    bar.finish();
    let interrupted = match ran {
        Ok(()) => false,
        Err(e) if is_interrupt(&e) => true,
        Err(e) => {
            // Keep what was measured before the fault.
            write_records(args.out.as_deref(), &records)?;
            return Err(e).context("running episodes on the cell");
        }
    };
    if !records.is_empty() {
        println!("{}", format_table3(&[summarize(&records)]));
    }
    write_records(args.out.as_deref(), &records)?;
    if interrupted {
        bail!(
            "interrupted after {} of {} episodes; the robot was sent stopL",
            records.len(),
            args.episodes
        );
    }
    Ok(())
}

/// Whether a task error is Ctrl-C's: the environment's own, or the UR cell's stopped move.
fn is_interrupt(e: &tenon_task::TaskError) -> bool {
    match e {
        tenon_task::TaskError::Interrupted => true,
        tenon_task::TaskError::Cell(inner) => inner
            .downcast_ref::<tenon_ur::CellError>()
            .is_some_and(tenon_ur::CellError::is_interrupted),
        _ => false,
    }
}

/// Writes the finished episodes' records to `DIR/episodes.csv`.
fn write_records(
    dir: Option<&std::path::Path>,
    records: &[tenon_task::eval::EpisodeRecord],
) -> Result<()> {
    let Some(dir) = dir else { return Ok(()) };
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let csv = dir.join("episodes.csv");
    crate::write_output(&csv, records_csv(records)?.as_bytes())?;
    println!("wrote {} ({} episodes)", csv.display(), records.len());
    Ok(())
}

/// What `tenon ft-check` reads.
#[derive(Debug, Clone, clap::Args)]
pub struct FtCheckArgs {
    /// The cell file whose `[ft]` section names the sensor.
    #[arg(long)]
    cell: PathBuf,
    /// How long to read, seconds.
    #[arg(long, default_value_t = 5.0)]
    seconds: f64,
}

/// Reads the cell's F/T sensor live: one line per 100 ms, then the measured rate and the
/// dropped and damaged samples. A user's first check after wiring a sensor.
pub fn ft_check(args: &FtCheckArgs) -> Result<()> {
    use std::time::{Duration, Instant};
    let cfg = UrCellConfig::load(&args.cell)?;
    if !(args.seconds.is_finite() && args.seconds > 0.0 && args.seconds <= 3600.0) {
        bail!("--seconds must be in (0, 3600]");
    }
    let Some(mut ft) = tenon_ur::open_ft(&cfg.ft).context("opening the F/T sensor")? else {
        return ur_wrench_check(&cfg, args.seconds);
    };
    println!("{}", ft.describe());
    let period = ft.period();
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(args.seconds);
    let mut last_print = start;
    let mut faults = 0u64;
    let first = ft.stats();
    let mut last_seq = None;
    while Instant::now() < until {
        match ft.poll() {
            Ok(s) => {
                last_seq = Some(s.seq);
                if last_print.elapsed() >= Duration::from_millis(100) {
                    print_wrench(start.elapsed().as_secs_f64(), &s.wrench.to_array());
                    last_print = Instant::now();
                }
            }
            Err(e) => {
                faults += 1;
                if last_print.elapsed() >= Duration::from_millis(100) {
                    println!("{:7.3} s  fault: {e}", start.elapsed().as_secs_f64());
                    last_print = Instant::now();
                }
            }
        }
        std::thread::sleep(period / 4);
    }
    let st = ft.stats();
    let secs = start.elapsed().as_secs_f64();
    let samples = st.samples - first.samples;
    #[allow(clippy::cast_precision_loss)]
    let rate = samples as f64 / secs;
    println!(
        "{samples} samples in {secs:.2} s: {rate:.1} Hz (nominal {:.1} Hz); {} dropped, {} damaged; {faults} polls without a fresh sample",
        1.0 / period.as_secs_f64(),
        st.dropped - first.dropped,
        st.bad_frames - first.bad_frames,
    );
    if last_seq.is_none() {
        bail!("no sample arrived: check the wiring, the port and the sensor's power");
    }
    Ok(())
}

/// What `tenon camera-check` grabs.
#[derive(Debug, Clone, clap::Args)]
pub struct CameraCheckArgs {
    /// The cell file whose `[camera]` section names the camera.
    #[arg(long)]
    cell: PathBuf,
    /// Output PNG of the full frame with the ROI drawn; the agent's view goes beside it as
    /// `<stem>-roi.png` when the cell file has `roi_px`.
    #[arg(long, default_value = "camera-check.png")]
    out: PathBuf,
}

/// Writes one frame of the cell's camera, with its ROI, and the agent's view.
pub fn camera_check(args: &CameraCheckArgs) -> Result<()> {
    // Parsed without the full check: choosing roi_px is what this command is for.
    let text = std::fs::read_to_string(&args.cell)
        .with_context(|| format!("reading {}", args.cell.display()))?;
    let cfg: UrCellConfig =
        toml_from_str(&text).with_context(|| format!("in {}", args.cell.display()))?;
    let Some(mut source) = tenon_ur::open_frame_source(&cfg.camera)? else {
        bail!("the cell's [camera] kind is not a real camera (v4l or files)");
    };
    println!("{}", source.describe());
    let frame = source.next_frame().context("grabbing a frame")?;
    let full = &frame.image;
    let quad = cfg.camera.roi_px;
    if let Some(q) = &quad {
        tenon_core::image::check_quad(q).context("camera.roi_px")?;
    }
    let rgb = crate::frame_with_roi(full, quad.as_ref());
    crate::write_output(
        &args.out,
        &tenon_sim::png::encode(full.width, full.height, 3, &rgb)?,
    )?;
    println!(
        "wrote {} ({}x{} frame)",
        args.out.display(),
        full.width,
        full.height
    );
    if let Some(q) = quad {
        let view = tenon_core::image::crop(full, &q)?;
        let stem = args.out.file_stem().map_or_else(
            || "camera-check".into(),
            |s| s.to_string_lossy().into_owned(),
        );
        let path = args.out.with_file_name(format!("{stem}-roi.png"));
        crate::write_output(
            &path,
            &tenon_sim::png::encode(view.width, view.height, 1, &view.pixels)?,
        )?;
        println!(
            "wrote {} (the agent's 100x100 view; {} black pixels)",
            path.display(),
            view.black_pixels()
        );
    } else {
        println!(
            "no camera.roi_px yet: pick the four corners on this frame, clockwise from top left"
        );
    }
    Ok(())
}

fn toml_from_str(text: &str) -> Result<UrCellConfig> {
    Ok(toml::from_str(text)?)
}

/// `ft-check` for `[ft] kind = "ur"`: the UR's own `actual_TCP_force`, through a receive-only
/// RTDE connection (no program is uploaded, nothing moves).
fn ur_wrench_check(cfg: &UrCellConfig, seconds: f64) -> Result<()> {
    use std::time::{Duration, Instant};
    use tenon_rtde::client::{RtdeClient, resolve};
    use tenon_rtde::types::Value;
    let r = &cfg.robot;
    let addr = resolve(&r.host, r.rtde_port)?;
    let mut rtde = RtdeClient::connect(addr, tenon_rtde::Timeouts::default())
        .with_context(|| format!("connecting to the UR at {addr}"))?;
    rtde.negotiate(2)?;
    let version = rtde.controller_version()?;
    let hz = if r.frequency_hz > 0.0 {
        r.frequency_hz
    } else if version[0] > 3 {
        500.0
    } else {
        125.0
    };
    rtde.setup_outputs(hz, &["timestamp", "actual_TCP_force"])?;
    rtde.start()?;
    println!(
        "UR {}.{}.{} at {addr}: actual_TCP_force at {hz} Hz (base axes, about the TCP)",
        version[0], version[1], version[2]
    );
    let start = Instant::now();
    let until = start + Duration::from_secs_f64(seconds);
    let (mut n, mut first_t, mut last_t) = (0u64, None, 0.0);
    let mut last_print = start;
    while Instant::now() < until {
        let v = rtde.next_output()?;
        let (Some(Value::Double(t)), Some(Value::Vector6d(w))) = (v.first(), v.get(1)) else {
            bail!("the UR sent an unexpected package");
        };
        n += 1;
        first_t.get_or_insert(*t);
        last_t = *t;
        if last_print.elapsed() >= Duration::from_millis(100) {
            print_wrench(start.elapsed().as_secs_f64(), w);
            last_print = Instant::now();
        }
    }
    let secs = start.elapsed().as_secs_f64();
    #[allow(clippy::cast_precision_loss)]
    let rate = n as f64 / secs;
    let span = last_t - first_t.unwrap_or(last_t);
    println!(
        "{n} samples in {secs:.2} s: {rate:.1} Hz (nominal {hz:.1} Hz); controller time advanced {span:.2} s"
    );
    Ok(())
}

/// One `ft-check` line: time, force (N), moment (N m).
fn print_wrench(t_s: f64, w: &[f64; 6]) {
    println!(
        "{t_s:7.3} s  F [{:8.3} {:8.3} {:8.3}] N  M [{:7.4} {:7.4} {:7.4}] N m",
        w[0], w[1], w[2], w[3], w[4], w[5]
    );
}
