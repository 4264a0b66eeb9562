//! `tenon plot RUN`: PNG figures of an evaluation run, after the paper's fig. 11 (reward and
//! completion steps per episode) and fig. 12 (the F/T reading of an episode against the TCS
//! zones). A small raster canvas with a 5x7 bitmap font; no plotting crate.

use anyhow::{Context, Result, bail};
use std::path::Path;
use tenon_task::TcsThresholds;

/// An RGB canvas.
struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

type Rgb = [u8; 3];
const BLACK: Rgb = [20, 20, 20];
const GRID: Rgb = [225, 225, 225];
const BLUE: Rgb = [31, 90, 180];
const ORANGE: Rgb = [230, 140, 30];

/// 5x7 glyphs, one byte per row, bit 4 the leftmost column.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_uppercase() {
        '0' => [14, 17, 19, 21, 25, 17, 14],
        '1' => [4, 12, 4, 4, 4, 4, 14],
        '2' => [14, 17, 1, 2, 4, 8, 31],
        '3' => [31, 2, 4, 2, 1, 17, 14],
        '4' => [2, 6, 10, 18, 31, 2, 2],
        '5' => [31, 16, 30, 1, 1, 17, 14],
        '6' => [6, 8, 16, 30, 17, 17, 14],
        '7' => [31, 1, 2, 4, 8, 8, 8],
        '8' => [14, 17, 17, 14, 17, 17, 14],
        '9' => [14, 17, 17, 15, 1, 2, 12],
        '.' => [0, 0, 0, 0, 0, 12, 12],
        '-' => [0, 0, 0, 31, 0, 0, 0],
        '(' => [2, 4, 8, 8, 8, 4, 2],
        ')' => [8, 4, 2, 2, 2, 4, 8],
        '/' => [1, 1, 2, 4, 8, 16, 16],
        ':' => [0, 12, 12, 0, 12, 12, 0],
        'A' => [14, 17, 17, 31, 17, 17, 17],
        'C' => [14, 17, 16, 16, 16, 17, 14],
        'D' => [28, 18, 17, 17, 17, 18, 28],
        'E' => [31, 16, 16, 30, 16, 16, 31],
        'F' => [31, 16, 16, 30, 16, 16, 16],
        'G' => [14, 17, 16, 23, 17, 17, 15],
        'I' => [14, 4, 4, 4, 4, 4, 14],
        'L' => [16, 16, 16, 16, 16, 16, 31],
        'M' => [17, 27, 21, 21, 17, 17, 17],
        'N' => [17, 17, 25, 21, 19, 17, 17],
        'O' => [14, 17, 17, 17, 17, 17, 14],
        'P' => [30, 17, 17, 30, 16, 16, 16],
        'R' => [30, 17, 17, 30, 20, 18, 17],
        'S' => [15, 16, 16, 14, 1, 1, 30],
        'T' => [31, 4, 4, 4, 4, 4, 4],
        'U' => [17, 17, 17, 17, 17, 17, 14],
        'W' => [17, 17, 17, 21, 21, 21, 10],
        'X' => [17, 17, 10, 4, 10, 17, 17],
        'Y' => [17, 17, 10, 4, 4, 4, 4],
        'Z' => [31, 1, 2, 4, 8, 16, 31],
        _ => [0; 7],
    }
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self {
            w,
            h,
            px: vec![255; w * h * 3],
        }
    }

    fn set(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = 3 * (y as usize * self.w + x as usize);
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.set(x, y, c);
            }
        }
    }

    fn line(&mut self, (x0, y0): (f64, f64), (x1, y1): (f64, f64), c: Rgb) {
        let n = ((x1 - x0).abs().max((y1 - y0).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            let (x, y) = (x0 + (x1 - x0) * t, y0 + (y1 - y0) * t);
            self.set(x.round() as i64, y.round() as i64, c);
            self.set(x.round() as i64, y.round() as i64 + 1, c);
        }
    }

    /// Text at 2x scale, top-left at (x, y).
    fn text(&mut self, x: i64, y: i64, s: &str, c: Rgb) {
        for (k, ch) in s.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (16 >> col) != 0 {
                        let (px, py) = (x + 12 * k as i64 + 2 * col, y + 2 * row as i64);
                        self.rect(px, py, px + 1, py + 1, c);
                    }
                }
            }
        }
    }

    fn save(&self, path: &Path) -> Result<()> {
        crate::write_output(path, &tenon_sim::png::encode(self.w, self.h, 3, &self.px)?)
    }
}

/// A plot panel: data coordinates mapped into a pixel box, with axes, ticks and a title.
struct Panel {
    x0: f64,
    y0: f64,
    w: f64,
    h: f64,
    xr: (f64, f64),
    yr: (f64, f64),
}

/// A tick label with enough decimals to tell ticks `spacing` apart.
fn nice(v: f64, spacing: f64) -> String {
    let decimals = (1.0 - spacing.abs().max(1e-12).log10().floor()).clamp(0.0, 6.0) as usize;
    format!("{v:.decimals$}")
}

impl Panel {
    fn map(&self, x: f64, y: f64) -> (f64, f64) {
        let span = |r: (f64, f64)| (r.1 - r.0).max(1e-12);
        (
            self.x0 + (x - self.xr.0) / span(self.xr) * self.w,
            self.y0 + self.h - (y - self.yr.0) / span(self.yr) * self.h,
        )
    }

    fn frame(&self, c: &mut Canvas, title: &str, xlabel: &str) {
        for k in 0..=4 {
            let y = self.yr.0 + (self.yr.1 - self.yr.0) * f64::from(k) / 4.0;
            let (_, py) = self.map(self.xr.0, y);
            c.line((self.x0, py), (self.x0 + self.w, py), GRID);
            c.text(
                self.x0 as i64 - 80,
                py as i64 - 7,
                &nice(y, (self.yr.1 - self.yr.0) / 4.0),
                BLACK,
            );
            let x = self.xr.0 + (self.xr.1 - self.xr.0) * f64::from(k) / 4.0;
            let (px, _) = self.map(x, self.yr.0);
            c.text(
                px as i64 - 12,
                (self.y0 + self.h) as i64 + 8,
                &nice(x, (self.xr.1 - self.xr.0) / 4.0),
                BLACK,
            );
        }
        c.line((self.x0, self.y0), (self.x0, self.y0 + self.h), BLACK);
        c.line(
            (self.x0, self.y0 + self.h),
            (self.x0 + self.w, self.y0 + self.h),
            BLACK,
        );
        c.text(self.x0 as i64, self.y0 as i64 - 24, title, BLACK);
        c.text(
            (self.x0 + self.w) as i64 - 12 * xlabel.len() as i64,
            (self.y0 + self.h) as i64 + 28,
            xlabel,
            BLACK,
        );
    }

    fn polyline(&self, c: &mut Canvas, pts: &[(f64, f64)], color: Rgb) {
        for pair in pts.windows(2) {
            c.line(
                self.map(pair[0].0, pair[0].1),
                self.map(pair[1].0, pair[1].1),
                color,
            );
        }
        for p in pts {
            let (x, y) = self.map(p.0, p.1);
            c.rect(
                x as i64 - 2,
                y as i64 - 2,
                x as i64 + 2,
                y as i64 + 2,
                color,
            );
        }
    }
}

fn range(vals: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = vals.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), v| {
        (a.min(v), b.max(v))
    });
    if !lo.is_finite() {
        return (0.0, 1.0);
    }
    let pad = ((hi - lo) * 0.08).max(1e-3);
    (lo - pad, hi + pad)
}

/// Reads a CSV file with the `csv` crate (quoted fields, such as an agent's policy name with a
/// comma, stay one field); a row whose field count differs from the header's is an error.
fn read_csv(path: &Path) -> Result<(Vec<String>, Vec<Vec<String>>)> {
    let mut r =
        csv::Reader::from_path(path).with_context(|| format!("reading {}", path.display()))?;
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

fn column(header: &[String], name: &str) -> Result<usize> {
    header
        .iter()
        .position(|h| h == name)
        .with_context(|| format!("no column {name}"))
}

/// Writes fig11.png and, if the run has traces, fig12.png into `run`.
pub fn plot(run: &Path, row: &str) -> Result<Vec<std::path::PathBuf>> {
    let (header, rows) = read_csv(&run.join("episodes.csv"))?;
    let (c_row, c_reward, c_steps, c_success) = (
        column(&header, "row")?,
        column(&header, "reward")?,
        column(&header, "steps")?,
        column(&header, "success")?,
    );
    let num = |v: &str| {
        v.parse::<f64>()
            .with_context(|| format!("not a number: {v}"))
    };
    let mut eps = Vec::new();
    for r in rows
        .iter()
        .filter(|r| r.get(c_row).is_some_and(|v| v == row))
    {
        eps.push((num(&r[c_reward])?, num(&r[c_steps])?, r[c_success] == "1"));
    }
    if eps.is_empty() {
        bail!(
            "no episodes of row {row} in {}",
            run.join("episodes.csv").display()
        );
    }
    let mut written = Vec::new();
    let mut c = Canvas::new(1100, 520);
    let n = eps.len() as f64;
    let rewards: Vec<(f64, f64)> = eps
        .iter()
        .enumerate()
        .map(|(i, e)| (i as f64 + 1.0, e.0))
        .collect();
    let steps: Vec<(f64, f64)> = eps
        .iter()
        .enumerate()
        .filter(|(_, e)| e.2)
        .map(|(i, e)| (i as f64 + 1.0, e.1))
        .collect();
    let left = Panel {
        x0: 110.0,
        y0: 70.0,
        w: 400.0,
        h: 360.0,
        xr: (1.0, n.max(2.0)),
        yr: range(rewards.iter().map(|p| p.1)),
    };
    left.frame(&mut c, &format!("{row}: REWARD"), "EPISODE");
    left.polyline(&mut c, &rewards, BLUE);
    let right = Panel {
        x0: 650.0,
        y0: 70.0,
        w: 400.0,
        h: 360.0,
        xr: (1.0, n.max(2.0)),
        yr: range(steps.iter().map(|p| p.1)),
    };
    right.frame(&mut c, &format!("{row}: STEPS (SUCCESS)"), "EPISODE");
    right.polyline(&mut c, &steps, ORANGE);
    let path = run.join("fig11.png");
    c.save(&path)?;
    written.push(path);

    let traces = run.join("traces.csv");
    if traces.exists() {
        let (header, rows) = read_csv(&traces)?;
        let (t_row, t_ep, t_step, t_fz, t_mx) = (
            column(&header, "row")?,
            column(&header, "episode")?,
            column(&header, "step")?,
            column(&header, "fz_n")?,
            column(&header, "mx_nm")?,
        );
        let first: Vec<&Vec<String>> = rows
            .iter()
            .filter(|r| r.get(t_row).is_some_and(|v| v == row) && r[t_ep] == "0")
            .collect();
        if !first.is_empty() {
            let fz: Vec<(f64, f64)> = first
                .iter()
                .map(|r| Ok((num(&r[t_step])?, num(&r[t_fz])?)))
                .collect::<Result<_>>()?;
            let mx: Vec<(f64, f64)> = first
                .iter()
                .map(|r| Ok((num(&r[t_step])?, num(&r[t_mx])?)))
                .collect::<Result<_>>()?;
            let t = TcsThresholds::default();
            let mut c = Canvas::new(1100, 520);
            let xr = (1.0, fz.last().map_or(2.0, |p| p.0.max(2.0)));
            for (panel, data, warn, danger, title) in [
                (
                    Panel {
                        x0: 110.0,
                        y0: 70.0,
                        w: 400.0,
                        h: 360.0,
                        xr,
                        yr: (-1.2 * t.dangerous_force_n[2], 0.3 * t.dangerous_force_n[2]),
                    },
                    &fz,
                    t.warning_force_n[2],
                    t.dangerous_force_n[2],
                    "FZ (N)",
                ),
                (
                    Panel {
                        x0: 650.0,
                        y0: 70.0,
                        w: 400.0,
                        h: 360.0,
                        xr,
                        yr: (
                            -1.2 * t.dangerous_torque_nm[0],
                            1.2 * t.dangerous_torque_nm[0],
                        ),
                    },
                    &mx,
                    t.warning_torque_nm[0],
                    t.dangerous_torque_nm[0],
                    "MX (NM)",
                ),
            ] {
                // The TCS zones: safe (green), warning (orange) and dangerous (red), both signs.
                for (lo, hi, color) in [
                    (-warn, warn, [225, 245, 225]),
                    (warn, danger, [250, 232, 205]),
                    (-danger, -warn, [250, 232, 205]),
                    (danger, 1e9, [250, 215, 215]),
                    (-1e9, -danger, [250, 215, 215]),
                ] {
                    let (lo, hi) = (lo.max(panel.yr.0), hi.min(panel.yr.1));
                    if lo < hi {
                        let (_, y0) = panel.map(panel.xr.0, hi);
                        let (_, y1) = panel.map(panel.xr.0, lo);
                        c.rect(
                            panel.x0 as i64,
                            y0 as i64,
                            (panel.x0 + panel.w) as i64,
                            y1 as i64,
                            color,
                        );
                    }
                }
                panel.frame(&mut c, &format!("{row} EPISODE 0: {title}"), "STEP");
                panel.polyline(&mut c, data, BLUE);
            }
            let path = run.join("fig12.png");
            c.save(&path)?;
            written.push(path);
        }
    }
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn digits_have_glyphs_and_unknown_characters_are_blank() {
        for ch in "0123456789.-REWARDSTEPISODFZNMX()".chars() {
            assert!(glyph(ch).iter().any(|b| *b != 0), "{ch}");
        }
        assert_eq!(glyph('~'), [0; 7]);
    }

    #[test]
    fn missing_runs_are_clear_errors() {
        let err = plot(Path::new("/nonexistent/run"), "FT").unwrap_err();
        assert!(format!("{err:#}").contains("reading"));
    }
}
