//! `cargo bench -p tenon-agent --bench resume [-- --steps 80000,1000000] [--dir DIR]`: what
//! resuming a run costs against the length of its experience log. No timing is asserted.
//!
//! For each length it writes a log of the main job's records (2 000 records of the
//! `versatile` preset's render, each encoded once as the log encodes it and written over and
//! over in its frame, in segments as the writer makes them), then, each in a fresh process so that its peak resident set is its own:
//! - the seek points rebuilt, as a resume that finds no index does (a survey of the whole
//!   log, CRCs checked, nothing decoded);
//! - the resume: the survey from the index, checked against the digest a checkpoint at the
//!   last record holds, and the replay of the `versatile` capacity rebuilt from the window
//!   (`LogSurvey::restore_window`, every record of it decoded and its CRC checked);
//! - for lengths whose records fit in memory, the resume of the tenon before: the whole log
//!   read (`ExperienceLog::read`) and every record pushed.
//!
//! The log is in the page cache, having just been written: a cold disk adds the reading of
//! the window (about 0.5 GB) to the resume, and of the whole log to a rebuild. A trainer's
//! resume also loads the checkpoint and builds the learner, which this leaves out.

mod common;

use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use common::{fail, peak_rss_bytes, rendered};
use tenon_agent::explog::{
    ExperienceLog, LogSurvey, SEGMENT_BYTES, frame, index_path, segment_path,
};
use tenon_agent::replay::{Experience, ReplayBuffer};
use tenon_agent::trainer::TrainConfig;

/// Writes a version-6 log of `steps` step records at `path`, from `pool` over and over (each
/// pass from its first record, a reset); returns its records and the digest of all of them.
fn write_log(path: &Path, pool: &[Experience], steps: u64) -> (u64, u32) {
    let frames: Vec<(bool, Vec<u8>)> = pool
        .iter()
        .map(|r| (matches!(r, Experience::Reset(_)), frame(r).0))
        .collect();
    // The header as a new log has it, run id 1; the frames after it as `append` writes them,
    // a new segment at the first reset past `SEGMENT_BYTES`.
    drop(ExperienceLog::create(path, 1).unwrap_or_else(|e| fail(e)));
    let header = std::fs::read(path).unwrap_or_else(|e| fail(e));
    let open = |k: u32| {
        let file = std::fs::OpenOptions::new()
            .append(true)
            .create(true)
            .open(segment_path(path, k))
            .unwrap_or_else(|e| fail(e));
        std::io::BufWriter::with_capacity(1 << 22, file)
    };
    let mut out = open(0);
    let (mut segment, mut offset) = (0, header.len() as u64);
    let mut digest = crc32fast::Hasher::new();
    let (mut records, mut written) = (0u64, 0u64);
    'all: loop {
        for (reset, f) in &frames {
            if written >= steps && *reset {
                break 'all;
            }
            if *reset && offset >= SEGMENT_BYTES {
                out.flush().unwrap_or_else(|e| fail(e));
                segment += 1;
                out = open(segment);
                out.write_all(&header).unwrap_or_else(|e| fail(e));
                offset = header.len() as u64;
            }
            out.write_all(f).unwrap_or_else(|e| fail(e));
            offset += f.len() as u64;
            digest.update(&f[4..8]);
            records += 1;
            written += u64::from(!reset);
        }
    }
    out.flush().unwrap_or_else(|e| fail(e));
    (records, digest.finalize())
}

/// Removes the log at `path`: its segments and its index.
fn remove_log(path: &Path) {
    let _ = std::fs::remove_file(index_path(path));
    let mut k = 0;
    while std::fs::remove_file(segment_path(path, k)).is_ok() {
        k += 1;
    }
}

/// Runs this bench again as `args` and returns what it printed: one line of numbers.
fn child(args: &[String]) -> Vec<f64> {
    let exe = std::env::current_exe().unwrap_or_else(|e| fail(e));
    let out = Command::new(exe)
        .args(args)
        .output()
        .unwrap_or_else(|e| fail(e));
    if !out.status.success() {
        fail(String::from_utf8_lossy(&out.stderr));
    }
    String::from_utf8_lossy(&out.stdout)
        .split_whitespace()
        .map(|w| w.parse().unwrap_or_else(|e| fail(e)))
        .collect()
}

/// The child's side: does `what` on the log and prints seconds, peak RSS bytes and records
/// decoded.
fn run_child(what: &str, path: &Path, records: u64, digest: u32) {
    let capacity = TrainConfig::versatile().replay;
    let t = Instant::now();
    let mut replay_bytes = 0;
    let decoded = match what {
        "rebuild" => {
            let s = LogSurvey::new(path, records, false).unwrap_or_else(|e| fail(e));
            let log = ExperienceLog::open_for_append(path, &s).unwrap_or_else(|e| fail(e));
            drop(log);
            0
        }
        "resume" => {
            let s = LogSurvey::checked(path, records, Some(digest)).unwrap_or_else(|e| fail(e));
            if s.digest_at != Some(digest) || s.records != records {
                fail("the survey does not find the log that was written");
            }
            let w = s
                .restore_window(path, capacity, records)
                .unwrap_or_else(|e| fail(e))
                .unwrap_or_else(|| fail("the index does not chain"));
            if w.replay.is_empty() {
                fail("an empty replay");
            }
            replay_bytes = w.replay.bytes();
            w.records_read
        }
        _ => {
            let c = ExperienceLog::read(path).unwrap_or_else(|e| fail(e));
            let mut replay = ReplayBuffer::new(capacity).unwrap_or_else(|e| fail(e));
            for r in &c.records {
                replay.push(r).unwrap_or_else(|e| fail(e));
            }
            c.records.len() as u64
        }
    };
    println!(
        "{} {} {decoded} {replay_bytes}",
        t.elapsed().as_secs_f64(),
        peak_rss_bytes()
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let arg = |name: &str| {
        args.iter()
            .position(|a| a == name)
            .and_then(|i| args.get(i + 1))
    };
    if let Some(what) = arg("--child") {
        let num = |name: &str| -> u64 {
            arg(name)
                .and_then(|v| v.parse().ok())
                .unwrap_or_else(|| fail(format!("{name} is missing")))
        };
        let path = PathBuf::from(arg("--log").unwrap_or_else(|| fail("--log is missing")));
        run_child(what, &path, num("--records"), num("--digest") as u32);
        return;
    }
    let lengths: Vec<u64> = arg("--steps")
        .map_or("80000,1000000", String::as_str)
        .split(',')
        .map(|s| s.parse().unwrap_or_else(|e| fail(format!("--steps: {e}"))))
        .collect();
    let dir = arg("--dir").map_or_else(
        || std::env::temp_dir().join(format!("tenon-resume-bench-{}", std::process::id())),
        PathBuf::from,
    );
    std::fs::create_dir_all(&dir).unwrap_or_else(|e| fail(e));
    let pool = rendered(2_000);
    let replay_cfg = TrainConfig::versatile().replay;
    let replay_gb = ReplayBuffer::bytes_for(replay_cfg.capacity) as f64 / 1e9;
    println!(
        "\nResume against the log's length: the `versatile` replay ({} transitions, {replay_gb:.2} \
         GB by bytes_for), the log in the page cache.\n",
        replay_cfg.capacity
    );
    println!(
        "| steps | log GB | write s | rebuild index s | resume s | records decoded | resume peak RSS GB | replay GB | peak over the replay MB | whole-log resume s | its peak RSS GB |"
    );
    println!("|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|");
    for steps in lengths {
        let path = dir.join("experience.log");
        remove_log(&path);
        let t = Instant::now();
        let (records, digest) = write_log(&path, &pool, steps);
        let write_s = t.elapsed().as_secs_f64();
        let log_bytes: u64 = (0..)
            .map_while(|k| std::fs::metadata(segment_path(&path, k)).ok())
            .map(|m| m.len())
            .sum();
        let log_gb = log_bytes as f64 / 1e9;
        let child_args = |what: &str| {
            [
                "--child",
                what,
                "--log",
                &path.display().to_string(),
                "--records",
                &records.to_string(),
                "--digest",
                &digest.to_string(),
            ]
            .map(String::from)
            .to_vec()
        };
        let rebuild = child(&child_args("rebuild"));
        let resume = child(&child_args("resume"));
        // The tenon before read the whole log and decoded every record into memory.
        let whole = if log_gb < 1.0 {
            let w = child(&child_args("whole"));
            format!("{:.1} | {:.2}", w[0], w[1] / 1e9)
        } else {
            "- | -".into()
        };
        println!(
            "| {steps} | {log_gb:.2} | {write_s:.1} | {:.1} | {:.1} | {} | {:.2} | {:.2} | {:.0} | {whole} |",
            rebuild[0],
            resume[0],
            resume[2],
            resume[1] / 1e9,
            resume[3] / 1e9,
            (resume[1] - resume[3]) / 1e6,
        );
        remove_log(&path);
    }
    let _ = std::fs::remove_dir(&dir);
}
