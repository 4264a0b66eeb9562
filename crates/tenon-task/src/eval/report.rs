//! What an evaluation reports: a row's summary ([`RowSummary`]: episode reward, successes
//! with a 95% Wilson interval, completion steps), tables 3 and 4 in the paper's layout, and
//! the per-episode and per-step CSV files.

use serde::{Deserialize, Serialize};

use super::runner::{EpisodeRecord, StepTrace};
use crate::error::TaskError;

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
    /// Episodes in which the policy took a stall escape ([`EpisodeRecord::escapes`]).
    #[serde(default)]
    pub escaped_episodes: u32,
    /// Stall escapes over all the row's episodes.
    #[serde(default)]
    pub escapes: u32,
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
        escaped_episodes: records.iter().filter(|r| r.escapes > 0).count() as u32,
        escapes: records.iter().map(|r| r.escapes).sum(),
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
    let bad = |e: csv::Error| TaskError::because("output: writing CSV", e);
    w.write_record(header).map_err(bad)?;
    for r in rows {
        w.write_record(&r).map_err(bad)?;
    }
    let bytes = w
        .into_inner()
        .map_err(|e| TaskError::because("output: writing CSV", e.into_error()))?;
    String::from_utf8(bytes).map_err(|e| TaskError::because("output: writing CSV", e))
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
pub const EPISODES_HEADER: [&str; 12] = [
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
    "escapes",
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
                r.escapes.to_string(),
            ]
        }),
    )
}

/// Tables 3 and 4 of the paper for one policy, with every episode.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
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

#[cfg(test)]
mod tests {
    use super::*;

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
            escapes: 2,
        };
        let text = records_csv(&[rec.clone(), rec]).unwrap_or_else(|e| panic!("{e}"));
        let mut r = csv::Reader::from_reader(text.as_bytes());
        assert_eq!(
            r.headers().unwrap_or_else(|e| panic!("{e}")).len(),
            EPISODES_HEADER.len()
        );
        let rows: Vec<csv::StringRecord> = r
            .records()
            .map(|x| x.unwrap_or_else(|e| panic!("{e}")))
            .collect();
        assert_eq!(rows.len(), 2);
        for row in rows {
            assert_eq!(row.len(), EPISODES_HEADER.len());
            assert_eq!(&row[1], "agent (fast preset, 22500 steps)");
            assert_eq!(&row[11], "2");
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
            escapes: 0,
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
