//! Every file a `tenon` command reads is looked at before it is read: a device, a FIFO or a
//! folder given where a file belongs is a clear error that names it, at once, and never a read
//! that blocks or fills memory (`tenon eval --checkpoint /dev/zero` once read 9.4 GB in 8 s).
#![allow(clippy::unwrap_used)]

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use common::tenon;

fn scratch(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-input-cli-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

/// Runs `cmd`, killing it if it is still running after a minute (a hang is the failure that
/// this file pins; the command itself takes milliseconds).
fn run_bounded(cmd: &mut Command) -> Output {
    let mut child = cmd
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let t = Instant::now();
    while child.try_wait().unwrap().is_none() {
        if t.elapsed() > Duration::from_secs(60) {
            let _ = child.kill();
            let out = child.wait_with_output().unwrap();
            panic!(
                "{cmd:?} still ran after 60 s: {}",
                String::from_utf8_lossy(&out.stderr)
            );
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    child.wait_with_output().unwrap()
}

/// A FIFO in `dir`, or None where `mkfifo` is missing (and only then: a failing `mkfifo` that
/// exists fails the test).
fn fifo(dir: &Path) -> Option<PathBuf> {
    let p = dir.join("pipe");
    match Command::new("mkfifo").arg(&p).status() {
        Ok(s) => {
            assert!(s.success(), "mkfifo {} failed", p.display());
            Some(p)
        }
        Err(_) => None,
    }
}

/// The main job's agent, a good checkpoint beside a bad one.
const AGENT: &str = concat!(
    env!("CARGO_MANIFEST_DIR"),
    "/tests/fixtures/main-job-agent.ckpt"
);

/// Every command line that reads a file, with `FILE` where the file goes.
fn readers(out: &Path) -> Vec<Vec<String>> {
    let o = |n: &str| out.join(n).display().to_string();
    let lines: Vec<Vec<&str>> = vec![
        vec!["eval", "--checkpoint", "FILE", "--episodes", "1"],
        vec![
            "eval",
            "--checkpoint",
            AGENT,
            "--rect-checkpoint",
            "FILE",
            "--episodes",
            "1",
        ],
        vec![
            "eval",
            "--policy",
            "spiral",
            "--shift",
            "FILE",
            "--episodes",
            "1",
        ],
        vec![
            "eval",
            "--policy",
            "spiral",
            "--cell",
            "FILE",
            "--episodes",
            "1",
        ],
        vec!["train", "--init", "FILE", "--steps", "1"],
        vec!["train", "--shift", "FILE", "--steps", "1"],
        vec!["train", "--config", "FILE", "--steps", "1"],
        vec!["train", "--cell", "FILE", "--steps", "1"],
        vec!["export", "--checkpoint", "FILE"],
        vec!["probe", "--scenario", "FILE"],
        vec!["ursim", "--config", "FILE"],
        vec!["ft-check", "--cell", "FILE"],
        vec!["camera-check", "--cell", "FILE"],
    ];
    lines
        .into_iter()
        .enumerate()
        .map(|(i, l)| {
            let mut v: Vec<String> = l.iter().map(|s| (*s).to_owned()).collect();
            // Each command its own output, so that nothing is written where it must not be.
            match v[0].as_str() {
                "eval" | "train" | "probe" | "camera-check" => {
                    v.extend(["--out".into(), o(&format!("out{i}"))]);
                }
                "export" => v.extend(["--out".into(), o(&format!("out{i}.safetensors"))]),
                _ => {}
            }
            v
        })
        .collect()
}

fn refuses(bad: &Path, kind: &str) {
    let out = scratch(&format!("out-{}", kind.replace(' ', "-")));
    for line in readers(&out) {
        let args: Vec<String> = line
            .iter()
            .map(|a| {
                if a == "FILE" {
                    bad.display().to_string()
                } else {
                    a.clone()
                }
            })
            .collect();
        let got = run_bounded(tenon().args(&args).current_dir(&out));
        let err = String::from_utf8_lossy(&got.stderr);
        assert!(!got.status.success(), "{args:?} succeeded: {err}");
        assert!(
            err.contains(&format!("{} is {kind}", bad.display())) && err.contains("regular file"),
            "{args:?}: {err}"
        );
        assert!(
            err.lines().filter(|l| l.contains("regular file")).count() == 1
                && err.matches(&format!("{} is", bad.display())).count() == 1,
            "{args:?} says it more than once: {err}"
        );
    }
    // Nothing was written by any of them.
    let written: Vec<_> = std::fs::read_dir(&out).unwrap().collect();
    assert!(written.is_empty(), "{written:?}");
}

#[test]
fn a_device_is_refused_by_every_command_that_reads_a_file() {
    refuses(Path::new("/dev/zero"), "a device");
}

#[test]
fn a_folder_is_refused_by_every_command_that_reads_a_file() {
    let d = scratch("folder");
    refuses(&d, "a folder");
}

#[test]
fn a_fifo_is_refused_without_blocking_by_every_command_that_reads_a_file() {
    let d = scratch("fifo");
    let Some(p) = fifo(&d) else {
        // No mkfifo here: the device and folder cases still run.
        return;
    };
    refuses(&p, "a FIFO");
}

#[test]
fn plot_refuses_a_fifo_in_place_of_a_table() {
    let d = scratch("plot");
    let Some(p) = fifo(&d) else {
        return;
    };
    std::fs::rename(&p, d.join("episodes.csv")).unwrap();
    let got = run_bounded(tenon().arg("plot").arg(&d));
    let err = String::from_utf8_lossy(&got.stderr);
    assert!(!got.status.success(), "{err}");
    assert!(err.contains("episodes.csv is a FIFO"), "{err}");
}
