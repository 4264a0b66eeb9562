//! `tenon plot RUN`: PNG figures of a run folder, drawn with `plotters`.
//!
//! - An evaluation run (`tenon eval --out`): `fig11.png`, after the paper's fig. 11 (episode
//!   reward, and completion steps of the successful episodes, per episode of one row), and with
//!   `--traces` `fig12.png`, after fig. 12 (Fz and Mx of the row's first episode, step by step,
//!   over the TCS zones of table 2: safe, warning, dangerous, with a legend).
//! - A training run (`tenon train --out`): `training.png`, the learning curve from its
//!   `metrics.csv` (success of each finished episode as a moving mean over 20, the greedy
//!   evaluations' success rate, and the TD loss, against environment steps).
//!
//! Every CSV is read with the `csv` crate, so a quoted policy name stays one field, and the
//! values drawn are the values read ([`read_episodes`], [`read_metrics`] are what a test
//! checks). Text uses DejaVu Sans, embedded by the `dejavu` crate, so a figure looks the same
//! on a machine without fonts.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use tenon_task::TcsThresholds;

const W: u32 = 1200;
const H: u32 = 520;
pub(crate) const SAFE: RGBColor = RGBColor(222, 242, 222);
pub(crate) const WARNING: RGBColor = RGBColor(250, 230, 200);
pub(crate) const DANGEROUS: RGBColor = RGBColor(250, 210, 210);
const LINE: RGBColor = RGBColor(31, 90, 180);
const SECOND: RGBColor = RGBColor(230, 120, 20);

/// Registers the embedded font once; plotters draws every label with it.
pub(crate) fn font() -> Result<()> {
    static ONCE: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = ONCE.get_or_init(|| {
        plotters::style::register_font("sans-serif", FontStyle::Normal, dejavu::sans::regular())
            .is_ok()
    });
    if *ok {
        Ok(())
    } else {
        bail!("the embedded DejaVu Sans font could not be loaded")
    }
}

/// Bound on a CSV read for a plot, which holds it in memory: 4 GiB (an evaluation's
/// `traces.csv` of 1 000 episodes of 5 000 steps is about 1 GB).
const MAX_CSV_BYTES: u64 = 4 << 30;

/// Reads a CSV file with the `csv` crate (quoted fields stay one field); a row whose field
/// count differs from the header's is an error.
pub(crate) fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<String>>)> {
    let mut r =
        csv::Reader::from_reader(tenon_core::input::open_input(path, "table", MAX_CSV_BYTES)?.0);
    let header: Vec<String> = r
        .headers()
        .with_context(|| format!("reading the header of {}", path.display()))?
        .iter()
        .map(str::to_owned)
        .collect();
    let mut rows = Vec::new();
    for (k, rec) in r.records().enumerate() {
        let rec = rec.with_context(|| format!("{}: record {}", path.display(), k + 1))?;
        rows.push(rec.iter().map(str::to_owned).collect());
    }
    Ok((header, rows))
}

pub(crate) fn column(header: &[String], name: &str) -> Result<usize> {
    header
        .iter()
        .position(|h| h == name)
        .with_context(|| format!("no column {name}"))
}

pub(crate) fn num(v: &str) -> Result<f64> {
    v.parse::<f64>()
        .with_context(|| format!("not a number: {v:?}"))
}

/// One episode of an evaluation row, as `episodes.csv` has it.
#[derive(Debug, Clone, PartialEq)]
pub struct EpisodePoint {
    /// The policy's name.
    pub policy: String,
    /// The episode's reward (ER).
    pub reward: f64,
    /// Steps taken.
    pub steps: f64,
    /// Whether it succeeded.
    pub success: bool,
}

/// The episodes of `row` in `RUN/episodes.csv`, in order.
pub fn read_episodes(run: &Path, row: &str) -> Result<Vec<EpisodePoint>> {
    let path = run.join("episodes.csv");
    let (header, rows) = read_csv(&path)?;
    let c = |n| column(&header, n);
    let (c_row, c_policy, c_reward, c_steps, c_success) = (
        c("row")?,
        c("policy")?,
        c("reward")?,
        c("steps")?,
        c("success")?,
    );
    let mut eps = Vec::new();
    for r in rows.iter().filter(|r| r[c_row] == row) {
        eps.push(EpisodePoint {
            policy: r[c_policy].clone(),
            reward: num(&r[c_reward])?,
            steps: num(&r[c_steps])?,
            success: r[c_success] == "1",
        });
    }
    if eps.is_empty() {
        bail!("no episodes of row {row} in {}", path.display());
    }
    Ok(eps)
}

/// Every scalar of `RUN/metrics.csv` by key: `(step, value)` in file order.
pub fn read_metrics(run: &Path) -> Result<BTreeMap<String, Vec<(f64, f64)>>> {
    let (header, rows) = read_csv(&run.join("metrics.csv"))?;
    let (c_step, c_key, c_value) = (
        column(&header, "step")?,
        column(&header, "key")?,
        column(&header, "value")?,
    );
    let mut out: BTreeMap<String, Vec<(f64, f64)>> = BTreeMap::new();
    for r in &rows {
        out.entry(r[c_key].clone())
            .or_default()
            .push((num(&r[c_step])?, num(&r[c_value])?));
    }
    Ok(out)
}

/// `[lo, hi]` padded by 8%, or `[0, 1]` for no values.
fn span(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in vals.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if lo > hi {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

/// A tick label with as many decimals as the axis span needs (none for spans over 20).
fn tick(v: f64, (lo, hi): (f64, f64)) -> String {
    let span = (hi - lo).abs().max(1e-12);
    let decimals = (2.0 - span.log10().floor()).clamp(0.0, 6.0) as usize;
    let decimals = if span > 20.0 { 0 } else { decimals };
    format!("{v:.decimals$}")
}

/// Draws into an RGB buffer and writes it as a PNG.
fn draw_png(
    path: &Path,
    draw: impl FnOnce(&DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>) -> Result<()>,
) -> Result<()> {
    font()?;
    let mut buf = vec![255u8; (W * H * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut buf, (W, H)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        draw(&root)?;
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    crate::files::write_output(
        path,
        &tenon_sim::png::encode(W as usize, H as usize, 3, &buf)?,
    )
}

pub(crate) fn err<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing: {e}")
}

/// A chart of `f64` against `f64` on a bitmap.
type Chart<'a, 'b> =
    ChartContext<'a, BitMapBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// A line of `points` with its entry in the legend.
fn labelled_line(
    chart: &mut Chart<'_, '_>,
    points: &[(f64, f64)],
    colour: RGBColor,
    label: impl Into<String>,
) -> Result<()> {
    chart
        .draw_series(LineSeries::new(
            points.iter().copied(),
            colour.stroke_width(2),
        ))
        .map_err(err)?
        .label(label)
        .legend(move |(px, py)| {
            PathElement::new([(px, py), (px + 18, py)], colour.stroke_width(2))
        });
    Ok(())
}

/// The legend, in the lower right corner.
fn legend<'a, 'b: 'a>(chart: &mut Chart<'a, 'b>) -> Result<()> {
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerRight)
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(err)
}

/// One panel: a line of `(x, y)` points with its axes.
struct Series<'a> {
    title: String,
    x_label: &'a str,
    y_label: &'a str,
    points: Vec<(f64, f64)>,
    color: RGBColor,
    /// Points are drawn as dots too (few, or sparse).
    dots: bool,
}

fn panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    s: &Series<'_>,
    x: (f64, f64),
    y: (f64, f64),
) -> Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption(&s.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(s.x_label)
        .y_desc(s.y_label)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .y_label_formatter(&|v| tick(*v, y))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()
        .map_err(err)?;
    chart
        .draw_series(LineSeries::new(
            s.points.iter().copied(),
            s.color.stroke_width(2),
        ))
        .map_err(err)?;
    if s.dots {
        chart
            .draw_series(
                s.points
                    .iter()
                    .map(|p| Circle::new(*p, 3, s.color.filled())),
            )
            .map_err(err)?;
    }
    Ok(())
}

/// Writes the figures of the run folder `run` (see the module doc); returns their paths.
pub fn plot(run: &Path, row: &str) -> Result<Vec<PathBuf>> {
    let evaluation = run.join("episodes.csv").exists();
    let training = run.join("metrics.csv").exists();
    if !evaluation && !training {
        bail!(
            "reading {}: neither episodes.csv (an evaluation run) nor metrics.csv (a training \
             run) is there",
            run.display()
        );
    }
    let mut written = Vec::new();
    if evaluation {
        written.extend(plot_evaluation(run, row)?);
    }
    if training {
        written.push(plot_training(run)?);
    }
    Ok(written)
}

/// fig11.png (reward and completion steps per episode of `row`) and, when the run has
/// traces.csv, fig12.png (Fz and Mx of the row's first episode over the TCS zones).
fn plot_evaluation(run: &Path, row: &str) -> Result<Vec<PathBuf>> {
    let eps = read_episodes(run, row)?;
    let mut written = vec![fig11(run, row, &eps)?];
    if let Some((fz, mx)) = first_episode_wrench(run, row)? {
        written.push(fig12(run, row, &fz, &mx)?);
    }
    Ok(written)
}

/// fig11.png: each episode's reward, and the completion steps of the successful ones.
fn fig11(run: &Path, row: &str, eps: &[EpisodePoint]) -> Result<PathBuf> {
    let n = eps.len() as f64;
    let policy = eps.first().map(|e| e.policy.clone()).unwrap_or_default();
    let rewards: Vec<(f64, f64)> = eps
        .iter()
        .enumerate()
        .map(|(i, e)| (i as f64 + 1.0, e.reward))
        .collect();
    let steps: Vec<(f64, f64)> = eps
        .iter()
        .enumerate()
        .filter(|(_, e)| e.success)
        .map(|(i, e)| (i as f64 + 1.0, e.steps))
        .collect();
    let x = (0.5, n + 0.5);
    let path = run.join("fig11.png");
    draw_png(&path, |root| {
        let (l, r) = root.split_horizontally(W / 2);
        panel(
            &l,
            &Series {
                title: format!("{row}, {policy}: episode reward"),
                x_label: "episode",
                y_label: "episode reward (ER, dimensionless)",
                points: rewards.clone(),
                color: LINE,
                dots: true,
            },
            x,
            span(rewards.iter().map(|p| p.1)),
        )?;
        panel(
            &r,
            &Series {
                title: format!("{row}: completion steps of the {} successes", steps.len()),
                x_label: "episode",
                y_label: "steps to success",
                points: steps.clone(),
                color: SECOND,
                dots: true,
            },
            x,
            span(steps.iter().map(|p| p.1).chain([0.0])),
        )
    })?;
    Ok(path)
}

/// Points of a curve, `(x, y)`.
type Curve = Vec<(f64, f64)>;

/// Fz and Mx against the step of `row`'s first episode in the run's traces.csv; `None` when
/// the run has no traces, or none of that episode.
fn first_episode_wrench(run: &Path, row: &str) -> Result<Option<(Curve, Curve)>> {
    let traces = run.join("traces.csv");
    if !traces.exists() {
        return Ok(None);
    }
    let (header, rows) = read_csv(&traces)?;
    let c = |n| column(&header, n);
    let (t_row, t_ep, t_step, t_fz, t_mx) = (
        c("row")?,
        c("episode")?,
        c("step")?,
        c("fz_n")?,
        c("mx_nm")?,
    );
    let first: Vec<&Vec<String>> = rows
        .iter()
        .filter(|r| r[t_row] == row && r[t_ep] == "0")
        .collect();
    if first.is_empty() {
        return Ok(None);
    }
    let series = |col: usize| -> Result<Vec<(f64, f64)>> {
        first
            .iter()
            .map(|r| Ok((num(&r[t_step])?, num(&r[col])?)))
            .collect()
    };
    Ok(Some((series(t_fz)?, series(t_mx)?)))
}

/// fig12.png: Fz and Mx over the steps of an episode, on the TCS zones of table 2.
fn fig12(run: &Path, row: &str, fz: &[(f64, f64)], mx: &[(f64, f64)]) -> Result<PathBuf> {
    let t = TcsThresholds::default();
    let x = (0.5, fz.last().map_or(2.0, |p| p.0.max(2.0)) + 0.5);
    let path = run.join("fig12.png");
    draw_png(&path, |root| {
        let (l, r) = root.split_horizontally(W / 2);
        let fz_zones = (t.warning_force_n[2], t.dangerous_force_n[2]);
        let subject = format!("{row}, episode 0");
        zone_panel(&l, &subject, x, fz, fz_zones, ("Fz", "Fz (N)"), true)?;
        let mx_zones = (t.warning_torque_nm[0], t.dangerous_torque_nm[0]);
        zone_panel(&r, &subject, x, mx, mx_zones, ("Mx", "Mx (N m)"), true)
    })?;
    Ok(path)
}

/// One panel of fig12 (and of `tenon replay`'s frames): `data` over the step axis `x`, on the
/// bands of its warning and dangerous thresholds `(warn, danger)`, titled `(title, unit)`
/// after `subject` (the episode).
pub(crate) fn zone_panel(
    area: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    subject: &str,
    x: (f64, f64),
    data: &[(f64, f64)],
    (warn, danger): (f64, f64),
    (title, unit): (&str, &str),
    with_legend: bool,
) -> Result<()> {
    let lo = data.iter().map(|p| p.1).fold(-1.2 * danger, f64::min);
    let hi = data.iter().map(|p| p.1).fold(1.2 * danger, f64::max);
    let mut chart = ChartBuilder::on(area)
        .caption(
            format!("{subject}: {title} in the TCS zones"),
            ("sans-serif", 20),
        )
        .margin(12)
        .x_label_area_size(42)
        .y_label_area_size(64)
        .build_cartesian_2d(x.0..x.1, lo..hi)
        .map_err(err)?;
    // Table 2's zones, both signs: safe below the warning threshold, then warning,
    // then dangerous.
    let bands = [
        (-warn, warn, SAFE, Some("safe")),
        (warn, danger, WARNING, Some("warning")),
        (-danger, -warn, WARNING, None),
        (danger, hi, DANGEROUS, Some("dangerous")),
        (lo, -danger, DANGEROUS, None),
    ];
    for (b_lo, b_hi, colour, label) in bands {
        let (b_lo, b_hi) = (b_lo.max(lo), b_hi.min(hi));
        if b_lo >= b_hi {
            continue;
        }
        let s = chart
            .draw_series(std::iter::once(Rectangle::new(
                [(x.0, b_lo), (x.1, b_hi)],
                colour.filled(),
            )))
            .map_err(err)?;
        if let Some(label) = label {
            s.label(label).legend(move |(px, py)| {
                Rectangle::new([(px, py - 6), (px + 18, py + 6)], colour.filled())
            });
        }
    }
    chart
        .configure_mesh()
        .x_desc("step")
        .y_desc(unit)
        .x_label_formatter(&|v| format!("{v:.0}"))
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 16))
        .light_line_style(RGBColor(235, 235, 235).mix(0.5))
        .draw()
        .map_err(err)?;
    labelled_line(&mut chart, data, LINE, format!("{title} reading"))?;
    if with_legend {
        legend(&mut chart)?;
    }
    Ok(())
}

/// A moving mean over the last `k` values.
fn moving_mean(points: &[(f64, f64)], k: usize) -> Vec<(f64, f64)> {
    let mut out = Vec::with_capacity(points.len());
    let mut sum = 0.0;
    for (i, (x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= k {
            sum -= points[i - k].1;
        }
        out.push((*x, sum / (i + 1).min(k) as f64));
    }
    out
}

fn plot_training(run: &Path) -> Result<PathBuf> {
    let m = read_metrics(run)?;
    let empty = Vec::new();
    let success = m.get("charts/success").unwrap_or(&empty);
    let eval = m.get("eval/success_rate").unwrap_or(&empty);
    let loss = m.get("losses/td_loss").unwrap_or(&empty);
    if success.is_empty() && eval.is_empty() && loss.is_empty() {
        bail!(
            "{} holds no charts/success, eval/success_rate or losses/td_loss yet",
            run.join("metrics.csv").display()
        );
    }
    let last_step = [success, eval, loss]
        .iter()
        .filter_map(|s| s.last().map(|p| p.0))
        .fold(1.0, f64::max);
    let x = (0.0, last_step * 1.02);
    let rolling: Vec<(f64, f64)> = moving_mean(success, 20)
        .into_iter()
        .map(|(s, v)| (s, 100.0 * v))
        .collect();
    let eval_pct: Vec<(f64, f64)> = eval.iter().map(|(s, v)| (*s, 100.0 * v)).collect();
    let path = run.join("training.png");
    draw_png(&path, |root| {
        let (l, r) = root.split_horizontally(W / 2);
        let mut chart = ChartBuilder::on(&l)
            .caption("success during training", ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(42)
            .y_label_area_size(64)
            .build_cartesian_2d(x.0..x.1, 0.0..105.0)
            .map_err(err)?;
        chart
            .configure_mesh()
            .x_desc("environment steps")
            .y_desc("success (%)")
            .x_label_formatter(&|v| format!("{v:.0}"))
            .y_label_formatter(&|v| format!("{v:.0}"))
            .label_style(("sans-serif", 14))
            .axis_desc_style(("sans-serif", 16))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()
            .map_err(err)?;
        labelled_line(
            &mut chart,
            &rolling,
            LINE,
            "training episodes, mean of the last 20",
        )?;
        labelled_line(
            &mut chart,
            &eval_pct,
            SECOND,
            "greedy evaluations (random starts)",
        )?;
        chart
            .draw_series(eval_pct.iter().map(|p| Circle::new(*p, 3, SECOND.filled())))
            .map_err(err)?;
        legend(&mut chart)?;
        panel(
            &r,
            &Series {
                title: "TD loss".into(),
                x_label: "environment steps",
                y_label: "loss (every 100th update)",
                points: loss.clone(),
                color: LINE,
                dots: false,
            },
            x,
            span(loss.iter().map(|p| p.1).chain([0.0])),
        )
    })?;
    Ok(path)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn missing_runs_are_clear_errors() {
        let err = plot(Path::new("/nonexistent/run"), "FT").unwrap_err();
        assert!(format!("{err:#}").contains("neither episodes.csv"));
    }

    /// Issue 17 item 14: an agent's evaluation (its name has commas) is plotted from the
    /// values in episodes.csv, not from fields shifted by the commas.
    #[test]
    fn an_agents_evaluation_is_plotted_from_the_values_it_wrote() {
        use tenon_task::eval::{EpisodeRecord, records_csv};
        let dir = std::env::temp_dir().join(format!("tenon-plot-agent-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let records: Vec<EpisodeRecord> = (0..5)
            .map(|k| EpisodeRecord {
                row: "RT".into(),
                policy: "agent (fast preset, 22500 steps)".into(),
                episode: k,
                seed: 1000 + u64::from(k),
                steps: 25 + k,
                reward: 1.7 + 0.01 * f64::from(k),
                success: k != 3,
                aborted: false,
                truncated: k == 3,
                retreats: 0,
                final_offset_mm: 0.01,
                escapes: 0,
            })
            .collect();
        let text = records_csv(&records).unwrap_or_else(|e| panic!("{e}"));
        std::fs::write(dir.join("episodes.csv"), text).unwrap_or_else(|e| panic!("{e}"));
        let files = plot(&dir, "RT").unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(files, [dir.join("fig11.png")]);
        let got = read_episodes(&dir, "RT").unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(got.len(), 5);
        for (g, r) in got.iter().zip(&records) {
            assert_eq!(g.policy, r.policy);
            assert!(
                (g.reward - r.reward).abs() < 1e-6,
                "{} vs {}",
                g.reward,
                r.reward
            );
            assert_eq!(g.steps, f64::from(r.steps));
            assert_eq!(g.success, r.success);
        }
        let png = std::fs::read(dir.join("fig11.png")).unwrap_or_default();
        let mut reader = png::Decoder::new(std::io::Cursor::new(&png))
            .read_info()
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!((reader.info().width, reader.info().height), (W, H));
        let mut buf = vec![0; reader.output_buffer_size().unwrap_or(0)];
        reader
            .next_frame(&mut buf)
            .unwrap_or_else(|e| panic!("{e}"));
        // Compressed, and not blank: the line's blue is in it.
        assert!(png.len() < 200_000, "{} bytes", png.len());
        assert!(buf.chunks(3).any(|p| p == [LINE.0, LINE.1, LINE.2]));
    }

    #[test]
    fn a_training_run_gives_its_learning_curve() {
        let dir = std::env::temp_dir().join(format!("tenon-plot-train-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap_or_else(|e| panic!("{e}"));
        let mut text = String::from("step,wall_time_s,key,value\n");
        for k in 1..=40 {
            text.push_str(&format!(
                "{},{}.0,charts/success,{}\n",
                30 * k,
                k,
                u8::from(k % 3 != 0)
            ));
            if k % 10 == 0 {
                text.push_str(&format!(
                    "{},{}.0,eval/success_rate,{}\n",
                    30 * k,
                    k,
                    f64::from(k) / 40.0
                ));
                text.push_str(&format!(
                    "{},{}.0,losses/td_loss,{}\n",
                    30 * k,
                    k,
                    1.0 / f64::from(k)
                ));
            }
        }
        std::fs::write(dir.join("metrics.csv"), text).unwrap_or_else(|e| panic!("{e}"));
        let files = plot(&dir, "RT").unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(files, [dir.join("training.png")]);
        let m = read_metrics(&dir).unwrap_or_else(|e| panic!("{e:#}"));
        assert_eq!(m["charts/success"].len(), 40);
        assert_eq!(
            m["eval/success_rate"],
            [(300.0, 0.25), (600.0, 0.5), (900.0, 0.75), (1200.0, 1.0)]
        );
        std::fs::write(dir.join("metrics.csv"), "step,wall_time_s,key,value\n")
            .unwrap_or_else(|e| panic!("{e}"));
        let e = plot(&dir, "RT").unwrap_err();
        assert!(format!("{e:#}").contains("no charts/success"), "{e:#}");
    }

    #[test]
    fn the_moving_mean_averages_what_it_has_then_the_last_k() {
        let p: Vec<(f64, f64)> = [1.0, 0.0, 1.0, 1.0]
            .iter()
            .enumerate()
            .map(|(i, v)| (i as f64, *v))
            .collect();
        let m = moving_mean(&p, 2);
        assert_eq!(
            m.iter().map(|q| q.1).collect::<Vec<_>>(),
            [1.0, 0.5, 0.5, 1.0]
        );
    }
}
