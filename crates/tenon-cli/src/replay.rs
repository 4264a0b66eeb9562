//! `tenon replay`: one episode of an evaluation row played again on the simulator and drawn as
//! an animated GIF (plotters' GIF backend, which encodes with the `gif` crate). Each frame
//! shows the 100x100 crop the agent saw, a side view of the peg in the hole (the simulator's
//! truth, and marked so), and Fz and Mx over the steps so far on the TCS zones of table 2,
//! under a line with the step, the action, the TCS level and the reward.
//!
//! The episode is the one `tenon eval` ran with the same arguments: the row's seed for it, on
//! an environment tared on the row's first episode as every worker of the row's run is
//! ([`tenon_task::eval::watch_episode`]). With `--traces` (an evaluation's `traces.csv`,
//! `tenon eval --out DIR --traces`) the actions come from there instead of a policy, the seed
//! from the `episodes.csv` beside it, and every step's pose and wrench are checked against the
//! trace: the animation is the evaluated episode, or an error names the first step where the
//! settings given differ from the evaluation's.
//!
//! Frames are collected while the episode plays and drawn after it, so that the axes span the
//! whole episode; `--every` draws one step in N (an episode of 5 000 steps would otherwise be
//! 5 000 frames).

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::prelude::*;
use tenon_core::Action;
use tenon_core::geometry::{HoleShape, PegShape};
use tenon_task::cell::{PegVariant, SimCell};
use tenon_task::eval::{EpisodeRecord, Row};
use tenon_task::{Observation, PegInHoleEnv, Policy, StepResult, TaskError, TcsThresholds};

use crate::eval::{PolicyArg, SimSettings, parse_peg, read_checkpoint, sim_setup};

/// What `tenon replay` draws.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// The row of the episode (FNT, RT, FT, circular, rectangular).
    #[arg(long)]
    row: Row,
    /// The episode's number in the row (0 is its first).
    #[arg(long, default_value_t = 0)]
    episode: u32,
    /// An evaluation's traces.csv: the episode's actions are taken from it, its seed from the
    /// episodes.csv beside it, and every step is checked against it. Without it the policy
    /// (--checkpoint or --policy) plays the episode.
    #[arg(long)]
    traces: Option<PathBuf>,
    /// A trained agent's checkpoint, run greedily (as `tenon eval --checkpoint`).
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The baseline to run without --checkpoint.
    #[arg(long, default_value = "spiral")]
    policy: PolicyArg,
    /// The evaluation's base seed (`tenon eval --seed`); with --traces, episodes.csv says.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// As `tenon eval --max-steps`.
    #[arg(long)]
    max_steps: Option<u32>,
    /// As `tenon eval --no-stall-escape`.
    #[arg(long)]
    no_stall_escape: bool,
    /// As `tenon eval --peg`.
    #[arg(long, value_parser = parse_peg)]
    peg: Option<PegVariant>,
    /// As `tenon eval --rect-chamfer-mm`.
    #[arg(long, allow_hyphen_values = true)]
    rect_chamfer_mm: Option<f64>,
    /// As `tenon eval --shift`.
    #[arg(long)]
    shift: Option<PathBuf>,
    /// The animated GIF to write.
    #[arg(long)]
    out: PathBuf,
    /// Frames a second.
    #[arg(long, default_value_t = 6, value_parser = clap::value_parser!(u32).range(1..=50))]
    fps: u32,
    /// Draw one step in this many (default: as few as keep the animation within 240 frames).
    /// The first and the last step are always drawn.
    #[arg(long, value_parser = clap::value_parser!(u32).range(1..))]
    every: Option<u32>,
}

/// The most frames an animation has by default.
const MAX_FRAMES: usize = 240;
/// The frame: three panels of 360 x 384 under two lines of text.
const W: u32 = 1080;
const H: u32 = 440;
const TOP: u32 = 56;
const TRUTH: RGBColor = RGBColor(200, 40, 40);
const STEEL: RGBColor = RGBColor(150, 155, 165);
const PEG: RGBColor = RGBColor(70, 110, 190);

/// One drawn moment of the episode: after the reset (step 0) or after a step.
#[derive(Debug, Clone)]
struct Frame {
    step: u32,
    image: Vec<u8>,
    wrench: [f64; 6],
    /// The step's action, level, reward and retreats; none after the reset.
    step_info: Option<(Action, tenon_task::Level, f64, u32)>,
    /// The peg in the hole frame (simulator truth): x, y, z of its tip centre (m), its tilt
    /// in the x-z plane (rad).
    peg: (f64, f64, f64, f64),
    ended: Option<&'static str>,
}

/// The actions of a traced episode, given back in order (`--traces`).
struct Scripted {
    actions: Vec<Action>,
    next: usize,
}

impl Policy for Scripted {
    fn reset(&mut self, _seed: u64) {
        self.next = 0;
    }

    fn act(&mut self, _: &Observation) -> Result<Action, TaskError> {
        let a = self.actions.get(self.next).copied().ok_or_else(|| {
            TaskError::Policy(format!(
                "the episode goes on past the {} traced steps: the settings differ from the \
                 evaluation's",
                self.actions.len()
            ))
        })?;
        self.next += 1;
        Ok(a)
    }

    fn name(&self) -> String {
        "traced actions".into()
    }
}

/// A traced step: its action, pose and wrench.
type TracedStep = (Action, [f64; 6], [f64; 6]);

/// The seed of `episode` of `row` in the episodes.csv beside `traces`, and the episode's
/// traced steps.
fn read_traced(traces: &Path, row: Row, episode: u32) -> Result<(u64, Vec<TracedStep>)> {
    let episodes = traces.with_file_name("episodes.csv");
    let (header, rows) = crate::plot::read_csv(&episodes)?;
    let col = |n: &str| crate::plot::column(&header, n);
    let (r_row, r_ep, r_seed) = (col("row")?, col("episode")?, col("seed")?);
    let ep = episode.to_string();
    let seed = rows
        .iter()
        .find(|r| r[r_row] == row.name() && r[r_ep] == ep)
        .map(|r| r[r_seed].parse::<u64>())
        .with_context(|| {
            format!(
                "{} has no episode {episode} of row {row}",
                episodes.display()
            )
        })?
        .with_context(|| format!("{}: a seed that is not a number", episodes.display()))?;
    let (header, rows) = crate::plot::read_csv(traces)?;
    let col = |n: &str| crate::plot::column(&header, n);
    let (t_row, t_ep, t_step, t_action) =
        (col("row")?, col("episode")?, col("step")?, col("action")?);
    let names = ["x_m", "y_m", "z_m", "rx_rad", "ry_rad", "rz_rad"];
    let wrench_names = ["fx_n", "fy_n", "fz_n", "mx_nm", "my_nm", "mz_nm"];
    let pose_cols: Vec<usize> = names.iter().map(|n| col(n)).collect::<Result<_>>()?;
    let wrench_cols: Vec<usize> = wrench_names.iter().map(|n| col(n)).collect::<Result<_>>()?;
    let mut steps = Vec::new();
    for r in rows
        .iter()
        .filter(|r| r[t_row] == row.name() && r[t_ep] == ep)
    {
        let num =
            |i: usize| crate::plot::num(&r[i]).with_context(|| format!("{}", traces.display()));
        let step: usize = r[t_step].parse().unwrap_or(0);
        if step != steps.len() + 1 {
            bail!(
                "{}: row {row}, episode {episode}: step {} follows step {}",
                traces.display(),
                r[t_step],
                steps.len()
            );
        }
        let index: usize = r[t_action]
            .parse()
            .with_context(|| format!("{}: action {:?}", traces.display(), r[t_action]))?;
        let action = Action::new(index).with_context(|| format!("{}", traces.display()))?;
        let mut pose = [0.0; 6];
        let mut wrench = [0.0; 6];
        for k in 0..6 {
            pose[k] = num(pose_cols[k])?;
            wrench[k] = num(wrench_cols[k])?;
        }
        steps.push((action, pose, wrench));
    }
    if steps.is_empty() {
        bail!(
            "{} has no step of episode {episode} of row {row}",
            traces.display()
        );
    }
    Ok((seed, steps))
}

/// Whether a replayed value is the traced one: the trace prints six significant digits.
fn same(traced: f64, replayed: f64) -> bool {
    (traced - replayed).abs() <= 1e-5 * traced.abs().max(replayed.abs()) + 1e-12
}

/// Runs `tenon replay`.
pub fn replay(args: &ReplayArgs) -> Result<()> {
    if args.out.extension().and_then(|e| e.to_str()) != Some("gif") {
        bail!("--out {}: give a .gif file", args.out.display());
    }
    tenon_core::output::resolve_target(&args.out)
        .with_context(|| format!("--out {}", args.out.display()))?;
    let traced = match &args.traces {
        Some(path) => Some(read_traced(path, args.row, args.episode)?),
        None => None,
    };
    let checkpoint = read_checkpoint(args.checkpoint.as_deref())?;
    let setup = sim_setup(SimSettings {
        checkpoint,
        rect_checkpoint: None,
        policy: args.policy,
        peg: args.peg.as_ref(),
        rect_chamfer_mm: args.rect_chamfer_mm,
        shift: args.shift.as_deref(),
        max_steps: args.max_steps,
        seed: args.seed,
        stall_escape: crate::eval::stall_escape(args.no_stall_escape),
    })?;
    // The row's first seed: the evaluation's base seed's, or the traced episode's less its
    // number.
    let row_seed = match &traced {
        Some((seed, _)) => seed.wrapping_sub(u64::from(args.episode)),
        None => args.row.seed(args.seed),
    };
    let base = row_seed.wrapping_sub(args.row.seed(0));
    let mut env = setup.bench.row_env(args.row, base)?;
    let mut policy: Box<dyn Policy> = match &traced {
        Some((_, steps)) => Box::new(Scripted {
            actions: steps.iter().map(|s| s.0).collect(),
            next: 0,
        }),
        None => setup.policy_for(args.row, env.geometry()),
    };
    let thresholds = env.config().tcs;
    let mut frames = Vec::new();
    let mut mismatch = None;
    let mut watch =
        |env: &PegInHoleEnv<SimCell>, obs: &Observation, step: Option<(Action, &StepResult)>| {
            let frame = frame_of(env, obs, step);
            if let (Some((_, steps)), Some((_, r))) = (&traced, step) {
                let k = r.info.steps as usize;
                let agrees = steps.get(k - 1).is_some_and(|(_, pose, wrench)| {
                    pose.iter()
                        .zip(&r.observation.pose)
                        .all(|(a, b)| same(*a, *b))
                        && wrench
                            .iter()
                            .zip(&r.observation.wrench)
                            .all(|(a, b)| same(*a, *b))
                });
                if !agrees && mismatch.is_none() {
                    mismatch = Some(k);
                }
            }
            frames.push(frame);
        };
    let rec = tenon_task::eval::watch_episode(
        &mut env,
        policy.as_mut(),
        (args.row.name(), args.episode, row_seed),
        &mut watch,
    )
    .context("playing the episode")?;
    if let Some(k) = mismatch {
        bail!(
            "step {k} of the replay differs from the traced episode: give the evaluation's \
             settings (--shift, --peg, --rect-chamfer-mm, --max-steps)"
        );
    }
    if let Some((_, steps)) = &traced
        && steps.len() != rec.steps as usize
    {
        bail!(
            "the replay ended after {} steps, the traced episode after {}: give the \
             evaluation's settings",
            rec.steps,
            steps.len()
        );
    }
    let every = args
        .every
        .map_or_else(|| frames.len().div_ceil(MAX_FRAMES).max(1), |e| e as usize);
    let shown: Vec<&Frame> = frames
        .iter()
        .enumerate()
        .filter(|(i, _)| i % every == 0 || i + 1 == frames.len())
        .map(|(_, f)| f)
        .collect();
    let bytes = draw_gif(&shown, &frames, &env, &thresholds, &rec, args)?;
    crate::files::write_output(&args.out, &bytes)?;
    println!(
        "wrote {} ({} frames of {W}x{H}, one step in {every}: row {}, episode {}, seed {}, \
         {} steps, {})",
        args.out.display(),
        shown.len(),
        args.row,
        args.episode,
        rec.seed,
        rec.steps,
        outcome(&rec)
    );
    Ok(())
}

fn outcome(rec: &EpisodeRecord) -> &'static str {
    if rec.success {
        "inserted"
    } else if rec.aborted {
        "aborted by the TCS"
    } else {
        "not inserted"
    }
}

/// The frame of the environment's state after the reset (`None`) or a step, `obs` what it
/// gave.
fn frame_of(
    env: &PegInHoleEnv<SimCell>,
    obs: &Observation,
    step: Option<(Action, &StepResult)>,
) -> Frame {
    let peg = env.cell().sim().hole_from_peg();
    let t = peg.translation_m;
    // The peg's axis in the hole frame (the rotation's third column), and its tilt in the
    // x-z plane.
    let q = peg.rotation.quaternion();
    let (w, i, j, k) = (q.w, q.i, q.j, q.k);
    let axis_x = 2.0 * (i * k + w * j);
    let axis_z = 1.0 - 2.0 * (i * i + j * j);
    let tilt = axis_x.atan2(axis_z);
    let ended = step.and_then(|(_, r)| {
        if r.info.success {
            Some("inserted")
        } else if r.info.aborted {
            Some("aborted by the TCS")
        } else if r.truncated {
            Some("step limit")
        } else {
            None
        }
    });
    Frame {
        step: step.map_or(0, |(_, r)| r.info.steps),
        image: obs.image.clone().unwrap_or_default(),
        wrench: obs.wrench,
        step_info: step.map(|(a, r)| (a, r.info.tcs_level, r.reward, r.info.retreats)),
        peg: (t.x, t.y, t.z, tilt),
        ended,
    }
}

/// The animation's bytes: `shown` drawn, with the curves of `all`.
fn draw_gif(
    shown: &[&Frame],
    all: &[Frame],
    env: &PegInHoleEnv<SimCell>,
    tcs: &TcsThresholds,
    rec: &EpisodeRecord,
    args: &ReplayArgs,
) -> Result<Vec<u8>> {
    crate::plot::font()?;
    let tmp = std::env::temp_dir().join(format!(
        "tenon-replay-{}-{}.gif",
        std::process::id(),
        args.episode
    ));
    let geometry = env.cell().sim().params().geometry;
    let fz: Vec<(f64, f64)> = all
        .iter()
        .map(|f| (f64::from(f.step), f.wrench[2]))
        .collect();
    let mx: Vec<(f64, f64)> = all
        .iter()
        .map(|f| (f64::from(f.step), f.wrench[3]))
        .collect();
    let last = f64::from(all.last().map_or(1, |f| f.step).max(1));
    {
        let root = BitMapBackend::gif(&tmp, (W, H), 1000 / args.fps)
            .map_err(|e| anyhow::anyhow!("{e}"))?
            .into_drawing_area();
        for f in shown {
            root.fill(&WHITE).map_err(crate::plot::err)?;
            let (head, body) = root.split_vertically(TOP);
            head.draw(&Text::new(
                caption(f, rec, args),
                (12, 10),
                ("sans-serif", 18).into_font(),
            ))
            .map_err(crate::plot::err)?;
            zone_key(&head)?;
            let panels = body.split_evenly((1, 3));
            draw_crop(&panels[0], f)?;
            draw_side(&panels[1], f, &geometry)?;
            let (upper, lower) = panels[2].split_vertically((H - TOP) / 2);
            let now = f64::from(f.step);
            let upto = |c: &[(f64, f64)]| -> Vec<(f64, f64)> {
                c.iter().copied().filter(|p| p.0 <= now).collect()
            };
            crate::plot::zone_panel(
                &upper,
                &format!("{} episode {}", args.row, args.episode),
                (0.0, last + 0.5),
                &upto(&fz),
                (tcs.warning_force_n[2], tcs.dangerous_force_n[2]),
                ("Fz", "Fz (N)"),
                false,
            )?;
            crate::plot::zone_panel(
                &lower,
                &format!("{} episode {}", args.row, args.episode),
                (0.0, last + 0.5),
                &upto(&mx),
                (tcs.warning_torque_nm[0], tcs.dangerous_torque_nm[0]),
                ("Mx", "Mx (N m)"),
                false,
            )?;
            root.present().map_err(crate::plot::err)?;
        }
    }
    let bytes = std::fs::read(&tmp).with_context(|| format!("reading {}", tmp.display()));
    let _ = std::fs::remove_file(&tmp);
    bytes
}

/// The key of the TCS zones' colours, at the right of the second line above a frame.
fn zone_key(head: &Area<'_>) -> Result<()> {
    let (w, _) = head.dim_in_pixel();
    let mut x = w as i32 - 330;
    for (colour, name) in [
        (crate::plot::SAFE, "safe"),
        (crate::plot::WARNING, "warning"),
        (crate::plot::DANGEROUS, "dangerous"),
    ] {
        head.draw(&Rectangle::new([(x, 34), (x + 18, 48)], colour.filled()))
            .map_err(crate::plot::err)?;
        head.draw(&Text::new(
            name,
            (x + 24, 33),
            ("sans-serif", 15).into_font(),
        ))
        .map_err(crate::plot::err)?;
        x += 100;
    }
    Ok(())
}

/// The line above a frame.
fn caption(f: &Frame, rec: &EpisodeRecord, args: &ReplayArgs) -> String {
    let head = format!(
        "{} episode {} (seed {}), step {} of {}",
        args.row, args.episode, rec.seed, f.step, rec.steps
    );
    let step = match f.step_info {
        None => "reset".to_owned(),
        Some((a, level, reward, retreats)) => {
            let mut s = format!(
                "action {} ({}), TCS {level:?}, reward {reward:.3}",
                a.index(),
                a.label()
            );
            if retreats > 0 {
                s.push_str(&format!(", {retreats} retreat(s)"));
            }
            s
        }
    };
    match f.ended {
        Some(end) => format!("{head}: {step}: {end}"),
        None => format!("{head}: {step}"),
    }
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, plotters::coord::Shift>;

/// The agent's crop, three pixels a pixel.
fn draw_crop(area: &Area<'_>, f: &Frame) -> Result<()> {
    const SCALE: usize = 3;
    let side = 100;
    let (w, _) = area.dim_in_pixel();
    area.draw(&Text::new(
        "camera crop (the agent's view)",
        (12, 6),
        ("sans-serif", 16).into_font(),
    ))
    .map_err(crate::plot::err)?;
    if f.image.len() != side * side {
        return Ok(());
    }
    let mut rgb = vec![0u8; side * SCALE * side * SCALE * 3];
    for y in 0..side * SCALE {
        for x in 0..side * SCALE {
            let p = f.image[(y / SCALE) * side + x / SCALE];
            let i = 3 * (y * side * SCALE + x);
            rgb[i..i + 3].copy_from_slice(&[p, p, p]);
        }
    }
    let px = (side * SCALE) as u32;
    let left = (w.saturating_sub(px) / 2) as i32;
    let element =
        BitMapElement::with_owned_buffer((left, 30), (px, px), rgb).context("the crop's pixels")?;
    area.draw(&element).map_err(crate::plot::err)
}

/// The peg and the plate cut through the hole's x-z plane, in millimetres (simulator truth;
/// the tip's y is in the title).
fn draw_side(area: &Area<'_>, f: &Frame, g: &tenon_core::geometry::PegHole) -> Result<()> {
    let (hole_half, chamfer) = match g.hole.shape {
        HoleShape::Round { radius_m, chamfer } => (radius_m, chamfer),
        HoleShape::Rectangular {
            half_x_m, chamfer, ..
        } => (half_x_m, chamfer),
    };
    let peg_half = match g.peg.shape {
        PegShape::Round { radius_m } => radius_m,
        PegShape::Rectangular { half_x_m, .. } => half_x_m,
    };
    let mm = 1e3;
    let (hx, thick) = (hole_half * mm, g.hole.plate_thickness_m * mm);
    let span = hx + 8.0;
    let (cw, cd) = chamfer.map_or((0.0, 0.0), |c| (c.width_m * mm, c.depth_m() * mm));
    let (x, y, z, tilt) = f.peg;
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!(
                "side view, simulator truth: tip {:+.1}, {:+.1}, {:+.1} mm",
                x * 1e3,
                y * 1e3,
                z * 1e3
            ),
            ("sans-serif", 15).into_font().color(&TRUTH),
        )
        .margin(10)
        .x_label_area_size(30)
        .y_label_area_size(40)
        .build_cartesian_2d(-span..span, -thick.min(25.0)..(40.0 - thick.min(25.0)))
        .map_err(crate::plot::err)?;
    chart
        .configure_mesh()
        .x_desc("x in the hole frame (mm)")
        .y_desc("z (mm)")
        .label_style(("sans-serif", 12))
        .axis_desc_style(("sans-serif", 13))
        .light_line_style(WHITE)
        .draw()
        .map_err(crate::plot::err)?;
    let bottom = -thick.min(25.0);
    for side in [-1.0, 1.0] {
        // The plate beside the bore, its mouth cut by the chamfer.
        let wall = vec![
            (side * hx, bottom),
            (side * hx, -cd),
            (side * (hx + cw), 0.0),
            (side * span, 0.0),
            (side * span, bottom),
        ];
        chart
            .draw_series(std::iter::once(Polygon::new(wall, STEEL.filled())))
            .map_err(crate::plot::err)?;
    }
    let (x, z) = (x * mm, z * mm);
    let len = g.peg.length_m * mm;
    let (c, s) = (tilt.cos(), tilt.sin());
    // The peg's outline: its bottom face at the tip centre, its sides along its axis.
    let corner = |u: f64, v: f64| (x + u * c + v * s, z - u * s + v * c);
    let outline = vec![
        corner(-peg_half * mm, 0.0),
        corner(peg_half * mm, 0.0),
        corner(peg_half * mm, len),
        corner(-peg_half * mm, len),
    ];
    chart
        .draw_series(std::iter::once(Polygon::new(
            outline,
            PEG.mix(0.85).filled(),
        )))
        .map_err(crate::plot::err)?;
    chart
        .draw_series(std::iter::once(Circle::new((x, z), 3, TRUTH.filled())))
        .map_err(crate::plot::err)?;
    Ok(())
}
