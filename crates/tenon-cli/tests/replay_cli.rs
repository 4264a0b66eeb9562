//! `tenon replay`: an evaluated episode drawn as an animated GIF that decodes to one frame per
//! step (and the reset) at the frame size, from the evaluation's trace or from the policy
//! again; settings that differ from the evaluation's are found out at the first step that
//! differs.

mod common;

use std::path::{Path, PathBuf};

use common::{run_ok, tenon};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("tenon-replay-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap_or_else(|e| panic!("{e}"));
    d
}

/// The GIF's frame count and size.
fn frames(path: &Path) -> (usize, (u16, u16)) {
    let file = std::fs::File::open(path).unwrap_or_else(|e| panic!("{e}"));
    let mut options = gif::DecodeOptions::new();
    options.set_color_output(gif::ColorOutput::Indexed);
    let mut d = options
        .read_info(file)
        .unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let size = (d.width(), d.height());
    let mut n = 0;
    while d
        .read_next_frame()
        .unwrap_or_else(|e| panic!("{e}"))
        .is_some()
    {
        n += 1;
    }
    (n, size)
}

/// The sighted search's RT row, 2 episodes, traced, from base seed 50.
fn evaluated(d: &Path) -> PathBuf {
    let out = d.join("eval");
    run_ok(
        tenon()
            .args([
                "eval",
                "--policy",
                "sighted",
                "--rows",
                "RT",
                "--episodes",
                "2",
            ])
            .args(["--seed", "50", "--traces", "--out"])
            .arg(&out),
    );
    out
}

/// The steps episodes.csv gives episode `k`.
fn steps_of(eval: &Path, k: usize) -> usize {
    let text = std::fs::read_to_string(eval.join("episodes.csv")).unwrap_or_default();
    let header: Vec<&str> = text.lines().next().unwrap_or("").split(',').collect();
    let col = header.iter().position(|h| *h == "steps").unwrap_or(0);
    text.lines()
        .nth(1 + k)
        .and_then(|l| l.split(',').nth(col))
        .and_then(|s| s.parse().ok())
        .unwrap_or(0)
}

#[test]
fn a_traced_episode_is_drawn_frame_by_frame_and_the_policy_draws_the_same_one() {
    let d = dir("traced");
    let eval = evaluated(&d);
    let steps = steps_of(&eval, 1);
    assert!(steps > 3, "{steps} steps");
    let gif = d.join("ep1.gif");
    let out = run_ok(
        tenon()
            .args(["replay", "--row", "RT", "--episode", "1", "--traces"])
            .arg(eval.join("traces.csv"))
            .arg("--out")
            .arg(&gif),
    );
    let said = String::from_utf8_lossy(&out.stdout);
    assert!(said.contains(&format!("{steps} steps")), "{said}");
    assert_eq!(frames(&gif), (steps + 1, (1080, 440)));
    // The sighted search plays the same episode again from the base seed.
    let again = d.join("again.gif");
    run_ok(
        tenon()
            .args([
                "replay",
                "--row",
                "RT",
                "--episode",
                "1",
                "--policy",
                "sighted",
            ])
            .args(["--seed", "50", "--every", "2", "--out"])
            .arg(&again),
    );
    assert_eq!(frames(&again).0, steps / 2 + 1 + steps % 2);
}

#[test]
fn settings_that_differ_from_the_evaluations_and_bad_outputs_are_refused() {
    let d = dir("refused");
    let eval = evaluated(&d);
    let gif = d.join("x.gif");
    let out = tenon()
        .args([
            "replay",
            "--row",
            "RT",
            "--episode",
            "0",
            "--peg",
            "round:16",
            "--traces",
        ])
        .arg(eval.join("traces.csv"))
        .arg("--out")
        .arg(&gif)
        .output()
        .unwrap_or_else(|e| panic!("{e}"));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success());
    assert!(err.contains("differs from the traced episode"), "{err}");
    assert!(!gif.exists(), "nothing is written");
    for (args, says) in [
        (vec!["--out", "x.png"], "give a .gif file"),
        (vec!["--episode", "7", "--out", "y.gif"], "has no episode 7"),
    ] {
        let out = tenon()
            .args(["replay", "--row", "RT", "--traces"])
            .arg(eval.join("traces.csv"))
            .args(args)
            .current_dir(&d)
            .output()
            .unwrap_or_else(|e| panic!("{e}"));
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success() && err.contains(says), "{err}");
    }
}
