//! `tenon eval` end to end: both tables printed in the paper's layout, episodes written out.
#![allow(clippy::unwrap_used, missing_docs)]

mod common;

use common::{run_ok, tenon};

#[test]
fn eval_prints_both_tables_and_writes_the_episodes() {
    let dir = std::env::temp_dir().join(format!("tenon-eval-test-{}", std::process::id()));
    let run = run_ok(
        tenon()
            .args([
                "eval",
                "--policy",
                "spiral",
                "--episodes",
                "2",
                "--max-steps",
                "400",
                "--traces",
                "--out",
            ])
            .arg(&dir),
    );
    let out = String::from_utf8_lossy(&run.stdout);
    for row in [
        // Issue 13 item 3: the agent without training, not the random policy.
        "| FNT | untrained agent (fast network, seed 0) |",
        "| RT | spiral |",
        "| FT | spiral |",
        "| circular | spiral |",
        "| rectangular | spiral |",
    ] {
        assert!(out.contains(row), "missing {row} in\n{out}");
    }
    let csv = std::fs::read_to_string(dir.join("episodes.csv")).unwrap();
    assert_eq!(csv.lines().count(), 1 + 5 * 2);
    let traces =
        std::fs::read_to_string(dir.join("traces.csv")).unwrap_or_else(|e| panic!("{e}: {out}"));
    assert!(traces.starts_with("row,episode,step,action,reward,tcs_level"));
    assert!(traces.lines().count() > 10);
    let json = std::fs::read_to_string(dir.join("report.json")).unwrap();
    assert!(json.contains("\"table3\"") && json.contains("\"success_interval\""));
    // Plot the run: both figures, as PNG.
    run_ok(tenon().args(["plot", "--row", "FT"]).arg(&dir));
    for fig in ["fig11.png", "fig12.png"] {
        let png = std::fs::read(dir.join(fig)).unwrap();
        assert_eq!(&png[1..4], b"PNG");
    }
    let none = tenon()
        .args(["plot", "--row", "XX"])
        .arg(&dir)
        .output()
        .unwrap();
    assert!(!none.status.success());
    assert!(String::from_utf8_lossy(&none.stderr).contains("no episodes of row XX"));
}

/// Issue 29: `tenon render --shift` shows `[camera.appearance]`, and a plate photograph named by
/// a relative path is taken from the shift file's folder, whatever the working folder.
#[test]
fn render_shows_a_shift_files_appearance_with_its_photograph() {
    let dir = std::env::temp_dir().join(format!("tenon-render-look-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let pixels: Vec<u8> = (0..64 * 64)
        .map(|k| if k % 64 < 32 { 220 } else { 40 })
        .collect();
    let png = tenon_sim::png::encode(64, 64, 1, &pixels).unwrap();
    std::fs::write(dir.join("plate.png"), png).unwrap();
    let shift = dir.join("metal.toml");
    std::fs::write(
        &shift,
        "[camera.appearance]\ntexture = 0.4\nvignetting = 0.2\nplate_texture = \"plate.png\"\n\
         plate_texture_mm = 20\n",
    )
    .unwrap();
    let render = |args: &[&str], out: &std::path::Path| {
        tenon()
            .current_dir(std::env::temp_dir())
            .args(["render"])
            .args(args)
            .arg("--out")
            .arg(out)
            .output()
            .unwrap()
    };
    let (plain, metal) = (dir.join("plain.png"), dir.join("metal.png"));
    assert!(render(&[], &plain).status.success());
    let run = render(&["--shift", shift.to_str().unwrap()], &metal);
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert_ne!(
        std::fs::read(&plain).unwrap(),
        std::fs::read(&metal).unwrap()
    );
    // A photograph that is not there is refused with its path, and nothing is written.
    std::fs::write(
        &shift,
        "[camera.appearance]\nplate_texture = \"gone.png\"\n",
    )
    .unwrap();
    let gone = dir.join("gone-view.png");
    let run = render(&["--shift", shift.to_str().unwrap()], &gone);
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(
        err.contains(&dir.join("gone.png").display().to_string()),
        "{err}"
    );
    assert!(!gone.exists());
}

#[test]
fn eval_refuses_zero_episodes() {
    let run = tenon().args(["eval", "--episodes", "0"]).output().unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("--episodes"));
}

#[test]
fn render_writes_both_images() {
    let dir = std::env::temp_dir().join(format!("tenon-render-test-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let out = dir.join("view.png");
    run_ok(
        tenon()
            .args([
                "render",
                "--tip-mm",
                "3",
                "0",
                "1",
                "--wrist-deg",
                "-45",
                "--out",
            ])
            .arg(&out),
    );
    for path in [out.clone(), dir.join("view-full.png")] {
        let png = std::fs::read(&path).unwrap();
        assert_eq!(&png[1..4], b"PNG", "{}", path.display());
    }
    // Inside the plate: a clear error, no panic.
    let bad = tenon()
        .args(["render", "--tip-mm", "30", "0", "-2", "--out"])
        .arg(dir.join("bad.png"))
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("clear of the plate"));
}

#[test]
fn rows_selects_rows_and_an_unknown_row_is_an_error() {
    let out = run_ok(tenon().args([
        "eval",
        "--policy",
        "spiral",
        "--rows",
        "RT",
        "--episodes",
        "1",
    ]));
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(text.contains("| RT | spiral |"), "{text}");
    assert!(
        !text.contains("| FT |") && !text.contains("Table 4"),
        "{text}"
    );
    let bad = tenon()
        .args(["eval", "--rows", "RT,XY", "--episodes", "1"])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("unknown evaluation row \"XY\""));
}

/// Issue 17 items 11 and 13: an `--out` that is a file, and an absurd episode count, are
/// refused before any episode runs.
#[test]
fn eval_refuses_bad_outputs_and_counts_before_running() {
    let file = std::env::temp_dir().join(format!("tenon-eval-out-file-{}", std::process::id()));
    std::fs::write(&file, "keep me").unwrap();
    let run = tenon()
        .args(["eval", "--episodes", "200", "--out"])
        .arg(&file)
        .output()
        .unwrap();
    assert!(!run.status.success());
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(err.contains("is not a folder"), "{err}");
    assert!(!String::from_utf8_lossy(&run.stdout).contains("Table 3"));
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
    let run = tenon()
        .args(["eval", "--episodes", "4294967295"])
        .output()
        .unwrap();
    assert!(!run.status.success());
    assert!(String::from_utf8_lossy(&run.stderr).contains("must be in [1, 1000000]"));
}

/// Issue 13: a peg size for the breakdown is parsed and checked before anything runs.
#[test]
fn eval_checks_its_peg_and_chamfer() {
    for (flag, value, says) in [
        ("--peg", "oval:3", "round:DIAMETER"),
        (
            "--peg",
            "round:1",
            "--peg.diameter_mm = 1 is outside [2, 100] mm",
        ),
        ("--peg", "rectangular:20", "rectangular:XxY"),
        ("--rect-chamfer-mm", "-1", "chamfer"),
    ] {
        let out = tenon()
            .args(["eval", "--episodes", "1", flag, value])
            .output()
            .unwrap();
        assert!(!out.status.success(), "{flag} {value}");
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(err.contains(says), "{flag} {value}: {err}");
    }
}

/// Issue 15 item 3: `tenon eval --shift FILE` runs under the file's conditions, says what it
/// shifted, records it in report.json, and refuses a bad file before writing anything.
#[test]
fn eval_runs_under_a_shift_and_refuses_a_bad_one() {
    let tmp = std::env::temp_dir();
    let pid = std::process::id();
    let shift = tmp.join(format!("tenon-eval-shift-{pid}.toml"));
    std::fs::write(
        &shift,
        "[sim.contact]\nfriction = 0.6\n[camera]\nexposure_gain = 1.4\n",
    )
    .unwrap();
    let eval = |shift: Option<&std::path::Path>, out: &std::path::Path| {
        let mut cmd = tenon();
        cmd.args([
            "eval",
            "--policy",
            "spiral",
            "--rows",
            "FT",
            "--episodes",
            "2",
            "--out",
        ])
        .arg(out);
        if let Some(s) = shift {
            cmd.arg("--shift").arg(s);
        }
        cmd.output().unwrap()
    };
    let (plain, shifted) = (
        tmp.join(format!("tenon-eval-unshifted-{pid}")),
        tmp.join(format!("tenon-eval-shifted-{pid}")),
    );
    let _ = std::fs::remove_dir_all(&plain);
    let _ = std::fs::remove_dir_all(&shifted);
    assert!(eval(None, &plain).status.success());
    let out = eval(Some(&shift), &shifted);
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        stdout.contains("sim.contact.friction = 0.6")
            && stdout.contains("camera.exposure_gain = 1.4"),
        "{stdout}"
    );
    let report = std::fs::read_to_string(shifted.join("report.json")).unwrap();
    assert!(
        report.contains("\"shift\"") && report.contains("\"sim.contact.friction\": \"0.6\""),
        "{report}"
    );
    // The same seeds under other conditions: other episodes.
    assert_ne!(
        std::fs::read_to_string(plain.join("episodes.csv")).unwrap(),
        std::fs::read_to_string(shifted.join("episodes.csv")).unwrap()
    );
    assert!(
        !std::fs::read_to_string(plain.join("report.json"))
            .unwrap()
            .contains("\"shift\"")
    );

    std::fs::write(&shift, "[sim.contact]\nfriciton = 0.6\n").unwrap();
    let refused = tmp.join(format!("tenon-eval-refused-{pid}"));
    let _ = std::fs::remove_dir_all(&refused);
    let out = eval(Some(&shift), &refused);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success() && err.contains("friciton"), "{err}");
    assert!(!refused.join("episodes.csv").exists(), "nothing written");
    for d in [plain, shifted, refused] {
        let _ = std::fs::remove_dir_all(d);
    }
    let _ = std::fs::remove_file(&shift);
}

/// Issue 27 items 2 and 7: a shift that sets a list without bound, a stiffness matrix out of
/// range or a region of interest off the frame is refused before an episode runs, and every
/// refusal says the real value once, on one line, in the section it was written in.
#[test]
fn shift_refusals_say_the_real_value_once_in_the_right_section() {
    let dir = std::env::temp_dir().join(format!("tenon-eval-refusals-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let angles: Vec<String> = (0..10_000).map(|i| format!("{}.0", i % 90)).collect();
    let identity_but = |v: &str| {
        let rows: Vec<String> = (0..6)
            .map(|i| {
                let row: Vec<&str> = (0..6)
                    .map(|j| match (i, j) {
                        (0, 0) => v,
                        _ if i == j => "1e4",
                        _ => "0",
                    })
                    .collect();
                format!("[{}]", row.join(", "))
            })
            .collect();
        format!("[sim.compliance]\nmatrix_si = [{}]\n", rows.join(", "))
    };
    for (i, (text, says)) in [
        (
            "[camera]\nblur_px = 1e9\n".to_owned(),
            "camera.blur_px = 1e9 is outside [0, 10] px",
        ),
        (
            "[sim.contact]\nfrictionx = 0.3\n".to_owned(),
            "in [sim.contact]: unknown field `frictionx`",
        ),
        (
            format!("[env]\naasm_angles_deg = [{}]\n", angles.join(", ")),
            "len(env.aasm_angles_deg) = 10000 is outside [0, 16] entries",
        ),
        (
            identity_but("-1"),
            "compliance.matrix_si[0][0] = -1 is outside [100, 1e9] N/m",
        ),
        (
            identity_but("1e-300"),
            "compliance.matrix_si[0][0] = 1e-300 is outside [100, 1e9] N/m",
        ),
        (
            identity_but("1e300"),
            "compliance.matrix_si[0][0] = 1e300 is outside [100, 1e9] N/m",
        ),
        (
            "[camera]\nroi_px = [[0, 0], [1e9, 0], [1e9, 1e9], [0, 1e9]]\n".to_owned(),
            "camera.roi_px[1][0] = 1e9 is invalid: a corner must lie in the 640x480 frame",
        ),
    ]
    .into_iter()
    .enumerate()
    {
        let shift = dir.join(format!("shift-{i}.toml"));
        std::fs::write(&shift, &text).unwrap();
        let out = tenon()
            .args(["eval", "--policy", "spiral", "--episodes", "1", "--shift"])
            .arg(&shift)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{says}: accepted");
        assert!(err.contains(says), "{says}: {err}");
        assert_eq!(
            err.trim_end().lines().count(),
            1,
            "{says}: not one line: {err}"
        );
        let head = &says[..says.find(" = ").unwrap_or(says.len())];
        assert_eq!(err.matches(head).count(), 1, "{says}: said twice: {err}");
        assert!(!err.contains("NaN"), "{says}: {err}");
    }
}

/// Every shift file in `examples/` is one `tenon eval --shift` takes, and it says what it
/// changes.
#[test]
fn the_example_shift_files_run() {
    let examples = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../examples");
    let mut shifts: Vec<_> = std::fs::read_dir(&examples)
        .unwrap()
        .flatten()
        .map(|e| e.path())
        .filter(|p| {
            p.file_name()
                .and_then(|n| n.to_str())
                .is_some_and(|n| n.starts_with("shift-") && n.ends_with(".toml"))
        })
        .collect();
    shifts.sort();
    assert!(shifts.len() >= 3, "{shifts:?}");
    for shift in &shifts {
        let out = tenon()
            .args([
                "eval",
                "--policy",
                "random",
                "--episodes",
                "1",
                "--rows",
                "RT",
            ])
            .args(["--max-steps", "3", "--shift"])
            .arg(shift)
            .output()
            .unwrap();
        let (stdout, stderr) = (
            String::from_utf8_lossy(&out.stdout),
            String::from_utf8_lossy(&out.stderr),
        );
        assert!(out.status.success(), "{}: {stderr}", shift.display());
        assert!(
            stdout.contains("Under the shift of") && stdout.contains("| RT |"),
            "{}: {stdout}",
            shift.display()
        );
    }
}

/// An agent that stalls takes the stall escape's random moves, the same ones at every run of
/// the same seed; `--no-stall-escape` runs it purely greedily, and the baselines never escape.
#[test]
fn an_agent_escapes_its_stalls_unless_told_not_to() {
    let dir = std::env::temp_dir().join(format!("tenon-eval-stall-{}", std::process::id()));
    let ckpt = std::path::PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/main-job-agent.ckpt");
    let traces = |name: &str, extra: &[&str]| {
        let out = dir.join(name);
        run_ok(
            tenon()
                .args([
                    "eval",
                    "--rows",
                    "FNT",
                    "--episodes",
                    "1",
                    "--max-steps",
                    "300",
                ])
                .args(["--seed", "10000"])
                .args(extra)
                .args(["--traces", "--out"])
                .arg(&out),
        );
        std::fs::read_to_string(out.join("traces.csv")).unwrap()
    };
    // The untrained network of the main job's architecture, seed 10 000: it presses on the
    // plate for the whole episode, purely greedy.
    let agent = ckpt.to_str().unwrap();
    let escaping = traces("on", &["--checkpoint", agent]);
    let greedy = traces("off", &["--checkpoint", agent, "--no-stall-escape"]);
    assert_eq!(escaping, traces("on-again", &["--checkpoint", agent]));
    assert_ne!(escaping, greedy);
    // The purely greedy untrained agent repeats itself: few distinct actions.
    let actions = |t: &str| {
        t.lines()
            .skip(1)
            .map(|l| l.split(',').nth(3).unwrap().to_owned())
            .collect::<std::collections::BTreeSet<_>>()
            .len()
    };
    assert!(actions(&escaping) > actions(&greedy), "{escaping}");
    // episodes.csv counts the escapes, and report.json sums them for the row.
    let escapes = |name: &str| {
        let text = std::fs::read_to_string(dir.join(name).join("episodes.csv")).unwrap();
        let mut csv = csv::Reader::from_reader(text.as_bytes());
        let col = csv.headers().unwrap().iter().position(|h| h == "escapes");
        let col = col.unwrap();
        let report = std::fs::read_to_string(dir.join(name).join("report.json")).unwrap();
        let report: serde_json::Value = serde_json::from_str(&report).unwrap();
        let rows = report["table3"].as_array().unwrap();
        let summed: u64 = rows.iter().map(|r| r["escapes"].as_u64().unwrap()).sum();
        let counted: u64 = csv
            .records()
            .map(|r| r.unwrap()[col].parse::<u64>().unwrap())
            .sum();
        assert_eq!(summed, counted, "{name}: report.json against episodes.csv");
        counted
    };
    // 300 steps pressing on the plate: a stall judged over 50 steps, five random moves, and
    // again, several times.
    assert!(escapes("on") >= 2, "{}", escapes("on"));
    assert_eq!(escapes("off"), 0);
    // A baseline is the same with or without the flag, and never escapes.
    let spiral = ["--policy", "spiral", "--rows", "RT"];
    let spiral_off = ["--policy", "spiral", "--rows", "RT", "--no-stall-escape"];
    assert_eq!(
        traces("s-on", &spiral[..]),
        traces("s-off", &spiral_off[..])
    );
    assert_eq!(escapes("s-on"), 0);
    let _ = std::fs::remove_dir_all(&dir);
}
