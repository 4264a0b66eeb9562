//! The paper's evaluation protocol and its tables (tables 3 and 4).
//!
//! Table 3 has a row per condition: FNT, the agent without training (a freshly initialised network) from the fixed
//! start; RT, the policy under test from random starts within 4 mm; FT, the policy from the
//! fixed start. Table 4 compares a round and a rectangular peg (random starts). Each row
//! reports the average episode reward (ER), successes out of attempts with a 95% Wilson
//! interval on the rate, and the average completion steps of the successful episodes.

use serde::{Deserialize, Serialize};

use crate::cell::Cell;
use crate::env::PegInHoleEnv;
use crate::error::TaskError;
use crate::policy::Policy;

/// One evaluated episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    /// Row of the table it belongs to (`FT`, `RT`, ...).
    pub row: String,
    /// Policy name.
    pub policy: String,
    /// Episode number within the row.
    pub episode: u32,
    /// Seed of the episode's start and noise.
    pub seed: u64,
    /// Steps taken.
    pub steps: u32,
    /// Sum of rewards.
    pub reward: f64,
    /// Reached the success depth.
    pub success: bool,
    /// Ended by ten Dangerous readings in a row.
    pub aborted: bool,
    /// Ended by the step limit.
    pub truncated: bool,
    /// Retreats to the Latest Safe Pose over the episode.
    pub retreats: u32,
    /// Distance of the peg's bottom centre from the estimated hole centre at the end, mm.
    pub final_offset_mm: f64,
}

/// One step of an evaluated episode, for traces and plots (the paper's fig. 12 plots the F/T
/// reading of such traces against the TCS zones).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTrace {
    /// Row of the table.
    pub row: String,
    /// Episode number within the row.
    pub episode: u32,
    /// Step number, from 1.
    pub step: u32,
    /// The action's index (see `tenon_core::action`).
    pub action: usize,
    /// The step's reward.
    pub reward: f64,
    /// Level of the step's last F/T reading.
    pub tcs_level: crate::tcs::Level,
    /// Retreats during the step.
    pub retreats: u32,
    /// Observation after the step: pose (m, rad) and wrench (N, N m), as the agent sees them.
    pub pose: [f64; 6],
    /// `[Fx, Fy, Fz, Mx, My, Mz]`, start value subtracted.
    pub wrench: [f64; 6],
}

/// Runs `episodes` episodes of `policy`; episode `i` uses seed `seed + i`.
pub fn run_episodes<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    row: &str,
    episodes: u32,
    seed: u64,
) -> Result<Vec<EpisodeRecord>, TaskError>
where
    TaskError: From<C::Error>,
{
    let mut out = Vec::with_capacity(episodes.min(1 << 16) as usize);
    run_episodes_into(env, policy, row, episodes, seed, Hooks::default(), &mut out)?;
    Ok(out)
}

/// What a caller may hook into a run of episodes ([`run_episodes_into`]).
#[derive(Default)]
pub struct Hooks<'a> {
    /// Every step is appended here.
    pub traces: Option<&'a mut Vec<StepTrace>>,
    /// Checked before every step: when set, the episode in progress is abandoned and the run
    /// ends with [`TaskError::Interrupted`].
    pub stop: Option<&'a std::sync::atomic::AtomicBool>,
    /// Called with each finished episode (a progress display).
    pub on_episode: Option<&'a mut dyn FnMut(&EpisodeRecord)>,
    /// An episode is cut after this many steps, as a truncation (a greedy policy can stall
    /// far inside the environment's own limit); `None` leaves only the environment's.
    pub max_steps: Option<u32>,
}

/// [`run_episodes`] with [`Hooks`], pushing each finished episode onto `out` as it
/// ends: after an error or a stop, the finished episodes are already in `out` (a robot run
/// keeps what it measured).
pub fn run_episodes_into<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    policy: &mut dyn Policy,
    row: &str,
    episodes: u32,
    seed: u64,
    hooks: Hooks<'_>,
    out: &mut Vec<EpisodeRecord>,
) -> Result<(), TaskError>
where
    TaskError: From<C::Error>,
{
    let Hooks {
        mut traces,
        stop,
        mut on_episode,
        max_steps,
    } = hooks;
    let stopped = || stop.is_some_and(|s| s.load(std::sync::atomic::Ordering::Relaxed));
    for episode in 0..episodes {
        if stopped() {
            return Err(TaskError::Interrupted);
        }
        let s = seed.wrapping_add(u64::from(episode));
        let mut obs = env.reset(s)?;
        policy.reset(s);
        policy.set_hole_estimate_error(env.hole_estimate_error_m());
        policy.set_camera(env.cell().crop_rays().as_ref());
        let mut rec = EpisodeRecord {
            row: row.to_owned(),
            policy: policy.name(),
            episode,
            seed: s,
            steps: 0,
            reward: 0.0,
            success: false,
            aborted: false,
            truncated: false,
            retreats: 0,
            final_offset_mm: 0.0,
        };
        loop {
            if stopped() {
                return Err(TaskError::Interrupted);
            }
            let action = policy.act(&obs)?;
            let r = env.step(action)?;
            if let Some(t) = traces.as_deref_mut() {
                t.push(StepTrace {
                    row: row.to_owned(),
                    episode,
                    step: r.info.steps,
                    action: action.index(),
                    reward: r.reward,
                    tcs_level: r.info.tcs_level,
                    retreats: r.info.retreats,
                    pose: r.observation.pose,
                    wrench: r.observation.wrench,
                });
            }
            rec.steps = r.info.steps;
            rec.reward += r.reward;
            rec.retreats += r.info.retreats;
            rec.final_offset_mm = r.info.offset_m * 1e3;
            obs = r.observation;
            let cut = max_steps.is_some_and(|m| r.info.steps >= m);
            if r.terminated || r.truncated || cut {
                rec.success = r.info.success;
                rec.aborted = r.info.aborted;
                rec.truncated = r.truncated || (cut && !r.terminated);
                break;
            }
        }
        if let Some(f) = on_episode.as_deref_mut() {
            f(&rec);
        }
        out.push(rec);
    }
    Ok(())
}

/// [`run_episodes`] on `jobs` threads, each with its own environment from `make_env` and its
/// own policy from `make_policy`, taking the next episode as it finishes one. Every episode is
/// a function of its seed alone (the simulated cell is built anew from it), so the records, and
/// the traces when `traces` is given, are those of a serial run, in episode order, to the bit:
/// only `on_episode` sees them in the order they finish. One thing an environment keeps across
/// episodes is the F/T tare of its first reset (`TareMode::Once`, as the paper's F_start); a
/// worker that does not start with the first episode resets on that episode's seed first, so
/// that it tares as the serial run did. `jobs` of 1 (or 0) is [`run_episodes_into`] itself. The
/// first error, by episode, is returned once every worker has stopped.
#[allow(clippy::too_many_arguments)]
pub fn run_episodes_parallel<C: Cell>(
    make_env: &(dyn Fn() -> Result<PegInHoleEnv<C>, TaskError> + Sync),
    make_policy: &(dyn Fn(&crate::env::TaskGeometry) -> Box<dyn Policy> + Sync),
    row: &str,
    episodes: u32,
    seed: u64,
    jobs: usize,
    traces: Option<&mut Vec<StepTrace>>,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<Vec<EpisodeRecord>, TaskError>
where
    TaskError: From<C::Error>,
{
    use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
    let jobs = jobs.clamp(1, episodes.max(1) as usize);
    let mut out = Vec::with_capacity(episodes.min(1 << 16) as usize);
    if jobs == 1 {
        let mut env = make_env()?;
        let mut policy = make_policy(env.geometry());
        let hooks = Hooks {
            traces,
            stop: None,
            on_episode: Some(on_episode),
            max_steps: None,
        };
        run_episodes_into(
            &mut env,
            policy.as_mut(),
            row,
            episodes,
            seed,
            hooks,
            &mut out,
        )?;
        return Ok(out);
    }
    let with_traces = traces.is_some();
    let next = AtomicU32::new(0);
    let failed = AtomicBool::new(false);
    type Done = (u32, Result<(EpisodeRecord, Vec<StepTrace>), TaskError>);
    let (tx, rx) = std::sync::mpsc::channel::<Done>();
    let mut slots: Vec<Option<(EpisodeRecord, Vec<StepTrace>)>> = vec![None; episodes as usize];
    let mut first_error: Option<(u32, TaskError)> = None;
    std::thread::scope(|scope| {
        for _ in 0..jobs {
            let tx = tx.clone();
            let (next, failed) = (&next, &failed);
            scope.spawn(move || {
                let mut worker = None;
                loop {
                    if failed.load(Ordering::Relaxed) {
                        return;
                    }
                    let i = next.fetch_add(1, Ordering::Relaxed);
                    if i >= episodes {
                        return;
                    }
                    let result = (|| {
                        if worker.is_none() {
                            let mut env = make_env()?;
                            if i != 0 {
                                // Tare as the serial run did, on the row's first episode.
                                env.reset(seed)?;
                            }
                            let policy = make_policy(env.geometry());
                            worker = Some((env, policy));
                        }
                        let Some((env, policy)) = worker.as_mut() else {
                            return Err(TaskError::NotRunning);
                        };
                        let mut rec = Vec::with_capacity(1);
                        let mut tr = Vec::new();
                        let hooks = Hooks {
                            traces: with_traces.then_some(&mut tr),
                            ..Hooks::default()
                        };
                        let s = seed.wrapping_add(u64::from(i));
                        run_episodes_into(env, policy.as_mut(), row, 1, s, hooks, &mut rec)?;
                        let mut rec = rec.pop().ok_or(TaskError::NotRunning)?;
                        rec.episode = i;
                        for t in &mut tr {
                            t.episode = i;
                        }
                        Ok((rec, tr))
                    })();
                    if result.is_err() {
                        failed.store(true, Ordering::Relaxed);
                    }
                    if tx.send((i, result)).is_err() {
                        return;
                    }
                }
            });
        }
        drop(tx);
        for (i, result) in rx {
            match result {
                Ok((rec, tr)) => {
                    on_episode(&rec);
                    slots[i as usize] = Some((rec, tr));
                }
                Err(e) => {
                    if first_error.as_ref().is_none_or(|(j, _)| i < *j) {
                        first_error = Some((i, e));
                    }
                }
            }
        }
    });
    if let Some((_, e)) = first_error {
        return Err(e);
    }
    let mut traces = traces;
    for (rec, tr) in slots.into_iter().flatten() {
        if let Some(t) = traces.as_deref_mut() {
            t.extend(tr);
        }
        out.push(rec);
    }
    Ok(out)
}

/// A row of a table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RowSummary {
    /// Row name.
    pub row: String,
    /// Policy name.
    pub policy: String,
    /// Episodes run.
    pub attempts: u32,
    /// Successful episodes.
    pub successes: u32,
    /// Average episode reward (ER).
    pub mean_reward: f64,
    /// Success rate.
    pub success_rate: f64,
    /// 95% Wilson interval of the success rate.
    pub success_interval: (f64, f64),
    /// Average steps of the successful episodes (none if no success).
    pub mean_completion_steps: Option<f64>,
}

/// The 95% Wilson score interval of `successes` out of `n`.
pub fn wilson_interval(successes: u32, n: u32) -> (f64, f64) {
    if n == 0 {
        return (0.0, 1.0);
    }
    let z = 1.959_963_984_540_054_f64;
    let (n, p) = (f64::from(n), f64::from(successes) / f64::from(n));
    let denom = 1.0 + z * z / n;
    let centre = (p + z * z / (2.0 * n)) / denom;
    let half = z * (p * (1.0 - p) / n + z * z / (4.0 * n * n)).sqrt() / denom;
    ((centre - half).max(0.0), (centre + half).min(1.0))
}

/// Summarises one row's episodes.
pub fn summarize(records: &[EpisodeRecord]) -> RowSummary {
    let attempts = records.len() as u32;
    let successes = records.iter().filter(|r| r.success).count() as u32;
    let mean_reward = records.iter().map(|r| r.reward).sum::<f64>() / f64::from(attempts.max(1));
    let done: Vec<f64> = records
        .iter()
        .filter(|r| r.success)
        .map(|r| f64::from(r.steps))
        .collect();
    RowSummary {
        row: records.first().map_or_else(String::new, |r| r.row.clone()),
        policy: records
            .first()
            .map_or_else(String::new, |r| r.policy.clone()),
        attempts,
        successes,
        mean_reward,
        success_rate: f64::from(successes) / f64::from(attempts.max(1)),
        success_interval: wilson_interval(successes, attempts),
        mean_completion_steps: (!done.is_empty())
            .then(|| done.iter().sum::<f64>() / done.len() as f64),
    }
}

/// Table 3 in the paper's layout, with the Wilson interval added.
pub fn format_table3(rows: &[RowSummary]) -> String {
    let mut s = String::from(
        "| Condition | Policy | ER | Successes/Attempts | Success rate (95% CI) | Completion steps |\n|---|---|---:|---:|---:|---:|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.4} | {}/{} | {:.1}% ({:.1}-{:.1}%) | {} |\n",
            r.row,
            r.policy,
            r.mean_reward,
            r.successes,
            r.attempts,
            100.0 * r.success_rate,
            100.0 * r.success_interval.0,
            100.0 * r.success_interval.1,
            r.mean_completion_steps
                .map_or_else(|| "-".to_owned(), |v| format!("{v:.1}")),
        ));
    }
    s
}

/// Table 4 in the paper's layout (episode reward and completion steps per peg), with the
/// success counts added.
pub fn format_table4(rows: &[RowSummary]) -> String {
    let mut s = String::from(
        "| Peg | Policy | ER | Completion steps | Successes/Attempts |\n|---|---|---:|---:|---:|\n",
    );
    for r in rows {
        s.push_str(&format!(
            "| {} | {} | {:.4} | {} | {}/{} |\n",
            r.row,
            r.policy,
            r.mean_reward,
            r.mean_completion_steps
                .map_or_else(|| "-".to_owned(), |v| format!("{v:.2}")),
            r.successes,
            r.attempts,
        ));
    }
    s
}

/// Writes CSV rows through the `csv` crate: a field with a comma, quote or newline (a
/// policy's name, say) is quoted, so every row has the header's number of fields.
fn csv_text(header: &[&str], rows: impl Iterator<Item = Vec<String>>) -> Result<String, TaskError> {
    let mut w = csv::Writer::from_writer(Vec::new());
    let bad = |e: csv::Error| TaskError::Output(format!("writing CSV: {e}"));
    w.write_record(header).map_err(bad)?;
    for r in rows {
        w.write_record(&r).map_err(bad)?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| TaskError::Output(format!("writing CSV: {e}")))?;
    String::from_utf8(bytes).map_err(|e| TaskError::Output(format!("writing CSV: {e}")))
}

/// The header of `traces.csv`.
pub const TRACES_HEADER: [&str; 19] = [
    "row",
    "episode",
    "step",
    "action",
    "reward",
    "tcs_level",
    "retreats",
    "x_m",
    "y_m",
    "z_m",
    "rx_rad",
    "ry_rad",
    "rz_rad",
    "fx_n",
    "fy_n",
    "fz_n",
    "mx_nm",
    "my_nm",
    "mz_nm",
];

/// The header of `episodes.csv`.
pub const EPISODES_HEADER: [&str; 11] = [
    "row",
    "policy",
    "episode",
    "seed",
    "steps",
    "reward",
    "success",
    "aborted",
    "truncated",
    "retreats",
    "final_offset_mm",
];

/// Every step of the traced episodes as CSV (`traces.csv`).
pub fn traces_csv(traces: &[StepTrace]) -> Result<String, TaskError> {
    csv_text(
        &TRACES_HEADER,
        traces.iter().map(|t| {
            let mut r = vec![
                t.row.to_string(),
                t.episode.to_string(),
                t.step.to_string(),
                t.action.to_string(),
                format!("{:.6}", t.reward),
                format!("{:?}", t.tcs_level),
                t.retreats.to_string(),
            ];
            r.extend(t.pose.iter().chain(&t.wrench).map(|v| format!("{v:.6e}")));
            r
        }),
    )
}

/// The per-episode records as CSV (`episodes.csv`).
pub fn records_csv(records: &[EpisodeRecord]) -> Result<String, TaskError> {
    csv_text(
        &EPISODES_HEADER,
        records.iter().map(|r| {
            vec![
                r.row.to_string(),
                r.policy.clone(),
                r.episode.to_string(),
                r.seed.to_string(),
                r.steps.to_string(),
                format!("{:.6}", r.reward),
                u8::from(r.success).to_string(),
                u8::from(r.aborted).to_string(),
                u8::from(r.truncated).to_string(),
                r.retreats.to_string(),
                format!("{:.4}", r.final_offset_mm),
            ]
        }),
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rows_are_the_protocols_in_order_with_their_seeds() {
        let names: Vec<&str> = PAPER_ROWS.iter().map(|r| r.name).collect();
        assert_eq!(names, ROWS);
        for (k, r) in PAPER_ROWS.iter().enumerate() {
            assert_eq!(r.seed(7), 7 + 1000 * k as u64);
            assert_eq!(
                EvalRow::by_name(r.name).map(|x| x.index).ok(),
                Some(k as u64)
            );
        }
        assert!(EvalRow::by_name("XX").is_err());
        assert!(PAPER_ROWS[0].untrained && PAPER_ROWS.iter().filter(|r| r.untrained).count() == 1);
    }

    #[test]
    fn a_policy_name_with_a_comma_is_quoted_and_every_row_has_the_header_s_fields() {
        let rec = EpisodeRecord {
            row: "RT".into(),
            policy: "agent (fast preset, 22500 steps)".into(),
            episode: 3,
            seed: 1003,
            steps: 29,
            reward: 1.739_1,
            success: true,
            aborted: false,
            truncated: false,
            retreats: 0,
            final_offset_mm: 0.0123,
        };
        let text = records_csv(&[rec.clone(), rec]).unwrap_or_else(|e| panic!("{e}"));
        let mut r = csv::Reader::from_reader(text.as_bytes());
        assert_eq!(r.headers().unwrap_or_else(|e| panic!("{e}")).len(), 11);
        let rows: Vec<csv::StringRecord> = r
            .records()
            .map(|x| x.unwrap_or_else(|e| panic!("{e}")))
            .collect();
        assert_eq!(rows.len(), 2);
        for row in rows {
            assert_eq!(row.len(), 11);
            assert_eq!(&row[1], "agent (fast preset, 22500 steps)");
            assert_eq!(&row[4], "29");
            assert_eq!(&row[5], "1.739100");
        }
        assert!(text.contains("\"agent (fast preset, 22500 steps)\""));
    }

    #[test]
    fn wilson_matches_known_values() {
        // 23/24: the paper's RT row. Reference values from the closed form.
        let (lo, hi) = wilson_interval(23, 24);
        assert!(
            (lo - 0.7976).abs() < 1e-3 && (hi - 0.9926).abs() < 1e-3,
            "{lo} {hi}"
        );
        let (lo, hi) = wilson_interval(0, 24);
        assert!(lo.abs() < 1e-12 && (hi - 0.1380).abs() < 1e-3, "{lo} {hi}");
        assert_eq!(wilson_interval(0, 0), (0.0, 1.0));
    }

    #[test]
    fn summary_counts_completion_steps_of_successes_only() {
        let rec = |success, steps, reward| EpisodeRecord {
            row: "FT".into(),
            policy: "p".into(),
            episode: 0,
            seed: 0,
            steps,
            reward,
            success,
            aborted: false,
            truncated: !success,
            retreats: 0,
            final_offset_mm: 0.0,
        };
        let s = summarize(&[
            rec(true, 10, 1.0),
            rec(false, 5000, -5.0),
            rec(true, 30, 1.5),
        ]);
        assert_eq!((s.successes, s.attempts), (2, 3));
        assert_eq!(s.mean_completion_steps, Some(20.0));
        assert!((s.mean_reward - (-2.5 / 3.0)).abs() < 1e-12);
        assert!(format_table3(std::slice::from_ref(&s)).contains("| FT | p | -0.8333 | 2/3 |"));
        assert!(format_table4(&[s]).contains("| 20.00 | 2/3 |"));
    }
}

/// Tables 3 and 4 of the paper for one policy, with every episode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ProtocolReport {
    /// Rows FNT, RT, FT.
    pub table3: Vec<RowSummary>,
    /// Rows circular, rectangular.
    pub table4: Vec<RowSummary>,
    /// Every episode of every row.
    pub records: Vec<EpisodeRecord>,
    /// Every step of every episode, when asked for.
    #[serde(skip)]
    pub traces: Vec<StepTrace>,
}

/// Runs the paper's protocol on the simulator: table 3 (FNT, here with the random policy as the
/// library's stand-in for an untrained agent, see [`paper_protocol_with_progress`]; RT and FT
/// with `make_policy`'s policy) on the configured
/// peg, and table 4 (random starts) on a round and a rectangular peg. `episodes` per row; row
/// `k` uses seeds from `seed + 1000 k`.
pub fn paper_protocol(
    env_cfg: &crate::env::EnvConfig,
    cell_cfg: &crate::cell::SimCellConfig,
    make_policy: MakePolicy<'_>,
    episodes: u32,
    seed: u64,
    with_traces: bool,
) -> Result<ProtocolReport, TaskError> {
    paper_protocol_rows(
        env_cfg,
        cell_cfg,
        make_policy,
        episodes,
        seed,
        with_traces,
        &ROWS,
    )
}

/// The rows of the paper's protocol, in order.
pub const ROWS: [&str; 5] = ["FNT", "RT", "FT", "circular", "rectangular"];

/// Which table a row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// Table 3: FNT, RT, FT.
    Three,
    /// Table 4: the circular and the rectangular peg.
    Four,
}

/// One row of the paper's evaluation, as the simulator and a robot cell both run it: where its
/// episodes start, on which peg, with which policy, from which seeds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EvalRow {
    /// Its name in the tables (`"RT"`).
    pub name: &'static str,
    /// Its place in the protocol: episode `i` of the row uses seed `base + 1000 * index + i`.
    pub index: u64,
    /// Fixed or random starts.
    pub start_mode: crate::env::StartMode,
    /// The peg it runs on; `None` keeps the cell's.
    pub shape: Option<tenon_core::geometry::ShapeKind>,
    /// The row of the agent without training (FNT).
    pub untrained: bool,
    /// The table it is printed in.
    pub table: Table,
}

impl EvalRow {
    /// The seed of the row's first episode, from the protocol's base seed.
    pub fn seed(&self, base: u64) -> u64 {
        base.wrapping_add(1000 * self.index)
    }

    /// The row called `name`.
    pub fn by_name(name: &str) -> Result<&'static EvalRow, TaskError> {
        PAPER_ROWS
            .iter()
            .find(|r| r.name == name)
            .ok_or_else(|| TaskError::UnknownRow(name.to_owned()))
    }
}

/// The paper's protocol, row by row (tables 3 and 4), in [`ROWS`] order.
pub const PAPER_ROWS: [EvalRow; 5] = {
    use crate::env::StartMode::{Fixed, Random};
    use tenon_core::geometry::ShapeKind::{Rectangular, Round};
    [
        EvalRow {
            name: "FNT",
            index: 0,
            start_mode: Fixed,
            shape: None,
            untrained: true,
            table: Table::Three,
        },
        EvalRow {
            name: "RT",
            index: 1,
            start_mode: Random,
            shape: None,
            untrained: false,
            table: Table::Three,
        },
        EvalRow {
            name: "FT",
            index: 2,
            start_mode: Fixed,
            shape: None,
            untrained: false,
            table: Table::Three,
        },
        EvalRow {
            name: "circular",
            index: 3,
            start_mode: Random,
            shape: Some(Round),
            untrained: false,
            table: Table::Four,
        },
        EvalRow {
            name: "rectangular",
            index: 4,
            start_mode: Random,
            shape: Some(Rectangular),
            untrained: false,
            table: Table::Four,
        },
    ]
};

/// [`paper_protocol`] for some of its rows (names of [`ROWS`]); each row keeps its seeds.
pub fn paper_protocol_rows(
    env_cfg: &crate::env::EnvConfig,
    cell_cfg: &crate::cell::SimCellConfig,
    make_policy: MakePolicy<'_>,
    episodes: u32,
    seed: u64,
    with_traces: bool,
    rows: &[&str],
) -> Result<ProtocolReport, TaskError> {
    paper_protocol_with_progress(
        env_cfg,
        cell_cfg,
        (make_policy, &|_| {
            Box::new(crate::policy::RandomPolicy::default())
        }),
        ProtocolRun {
            episodes,
            seed,
            with_traces,
            jobs: 1,
        },
        rows,
        &mut |_| {},
    )
}

/// Builds a policy for a row's task geometry, on any thread (a parallel run builds one per
/// worker).
pub type MakePolicy<'a> = &'a (dyn Fn(&crate::env::TaskGeometry) -> Box<dyn Policy> + Sync);

/// The policies of a protocol run: the policy under test (RT, FT and table 4), and the agent
/// without training (FNT), each built for a row's task geometry.
pub type RowPolicies<'a> = (MakePolicy<'a>, MakePolicy<'a>);

/// How a protocol run goes: `episodes` per row from the base `seed`, every step traced or not,
/// and the episodes of a row spread over `jobs` threads ([`run_episodes_parallel`]: the
/// results do not depend on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProtocolRun {
    /// Episodes per row.
    pub episodes: u32,
    /// The base seed: row `k` uses seeds from `seed + 1000 k`.
    pub seed: u64,
    /// Keep every step ([`ProtocolReport::traces`]).
    pub with_traces: bool,
    /// Threads a row's episodes run on.
    pub jobs: usize,
}

/// [`paper_protocol_rows`] with the untrained row's policy given (`tenon eval` gives a freshly
/// initialised network of the evaluated agent's architecture; [`paper_protocol`] the random
/// policy), calling `on_episode` with each finished episode (for a progress display), its
/// rows' episodes on `run.jobs` threads.
pub fn paper_protocol_with_progress(
    env_cfg: &crate::env::EnvConfig,
    cell_cfg: &crate::cell::SimCellConfig,
    (make_policy, make_untrained): RowPolicies<'_>,
    run: ProtocolRun,
    rows: &[&str],
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<ProtocolReport, TaskError> {
    for r in rows {
        EvalRow::by_name(r)?;
    }
    let ProtocolRun {
        episodes,
        seed,
        with_traces,
        jobs,
    } = run;
    let mut records = Vec::new();
    let mut traces = Vec::new();
    let mut run = |row: &EvalRow| -> Result<RowSummary, TaskError> {
        let cfg = crate::env::EnvConfig {
            start_mode: row.start_mode,
            ..env_cfg.clone()
        };
        let mut cell = cell_cfg.clone();
        if let Some(shape) = row.shape {
            cell.sim.geometry.shape = shape;
        }
        let row_seed = row.seed(seed);
        let make_env = || PegInHoleEnv::simulated(cfg.clone(), &cell, row_seed);
        let out = run_episodes_parallel(
            &make_env,
            if row.untrained {
                make_untrained
            } else {
                make_policy
            },
            row.name,
            episodes,
            row_seed,
            jobs,
            with_traces.then_some(&mut traces),
            &mut *on_episode,
        )?;
        let summary = summarize(&out);
        records.extend(out);
        Ok(summary)
    };
    let (mut table3, mut table4) = (Vec::new(), Vec::new());
    for row in PAPER_ROWS.iter().filter(|r| rows.contains(&r.name)) {
        let summary = run(row)?;
        match row.table {
            Table::Three => table3.push(summary),
            Table::Four => table4.push(summary),
        }
    }
    Ok(ProtocolReport {
        table3,
        table4,
        records,
        traces,
    })
}
