//! `tenon ursim` (the UR emulator), `tenon ft-check` and `tenon camera-check` (a cell's
//! wiring checks), and connecting to a cell for `tenon train --cell` and `tenon eval --cell`.

use std::path::PathBuf;

use anyhow::{Context, Result, bail};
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

/// Runs the emulator until Ctrl-C; then `Err(Interrupted)`, so the process exits 130.
pub fn ursim(args: &UrSimArgs) -> Result<()> {
    let mut cfg = match &args.config {
        Some(p) => {
            let text = tenon_core::input::read_input_text(
                p,
                "emulator config",
                tenon_core::input::MAX_CONFIG_BYTES,
            )?;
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
    let stop = crate::stop::interrupt_flag()?;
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
    ran.context("the emulator failed")?;
    // Stopped by Ctrl-C, as it is meant to be: still an interrupted command (status 130).
    Err(crate::stop::Interrupted("tenon ursim: stopped (Ctrl-C)".into()).into())
}

/// Connects to the UR of a cell file, saying where on failure.
pub(crate) fn connect(cfg: &UrCellConfig) -> Result<UrCell> {
    UrCell::connect(cfg).with_context(|| {
        format!(
            "connecting to the UR at {} (RTDE port {})",
            cfg.robot.host, cfg.robot.rtde_port
        )
    })
}

/// Whether a task error is Ctrl-C's: the environment's own, or the UR cell's stopped move.
pub(crate) fn is_interrupt(e: &tenon_task::TaskError) -> bool {
    match e {
        tenon_task::TaskError::Interrupted => true,
        tenon_task::TaskError::Cell(inner) => inner
            .downcast_ref::<tenon_ur::CellError>()
            .is_some_and(tenon_ur::CellError::is_interrupted),
        _ => false,
    }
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
                    println!(
                        "{:7.3} s  fault: {}",
                        start.elapsed().as_secs_f64(),
                        tenon_core::error::chain(&e)
                    );
                    last_print = Instant::now();
                }
            }
        }
        std::thread::sleep(period / 4);
    }
    let st = ft.stats();
    let secs = start.elapsed().as_secs_f64();
    let samples = st.samples - first.samples;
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
    let text = tenon_core::input::read_input_text(
        &args.cell,
        "cell file",
        tenon_core::input::MAX_CONFIG_BYTES,
    )?;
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
    let rgb = crate::files::frame_with_roi(full, quad.as_ref());
    crate::files::write_output(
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
        crate::files::write_output(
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
