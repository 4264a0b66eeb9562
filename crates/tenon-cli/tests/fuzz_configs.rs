//! Every configuration a user writes, mutated, through its whole validation; and every one
//! that validates, run for an episode: none may panic or hang (issue 27 item 8).
//!
//! The targets are a training config over the `fast` preset (`tenon train --config`), a shift
//! file over the evaluation's settings (`tenon eval --shift`), the task settings of the Python
//! package (`gym.make(..., **settings)`, as the extension reads them), a cell file, an
//! emulator config and a probe scenario. Each starts from valid files and is fed, from a
//! seeded RNG, texts made by replacing a number with an extreme (`0`, `-1`, `1e300`, `1e-300`,
//! `nan`, `inf`, `2^64`, a string, a boolean, an empty or a 10 000-long array), lengthening
//! an array, dropping, duplicating or moving a line, and flipping, cutting or inserting
//! characters. A configuration that validates is then used: the training config's, the
//! shift's and the settings' environment is built and run for up to [`STEPS`] random steps;
//! a probe scenario's features are set up. A panic is caught, counted and reported with its
//! input; a step that never returns is reported by the watchdog with the input it was on.
//!
//! CI runs 300 inputs per target. The table in docs/reliability.md comes from
//! `TENON_FUZZ_INPUTS=1000000 cargo test --release -p tenon-cli --test fuzz_configs -- --nocapture`
//! which prints `config | inputs tried | panics | refused | ran an episode`.
#![allow(clippy::unwrap_used, missing_docs)]

use std::panic::{AssertUnwindSafe, catch_unwind};
use std::path::Path;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use tenon_core::{Action, Rng};
use tenon_task::PegInHoleEnv;
use tenon_task::cell::SimCellConfig;
use tenon_task::env::EnvConfig;

/// Steps of the episode a valid configuration runs.
const STEPS: u64 = 4;
/// A step or a validation that takes longer than this is a hang.
const HANG: Duration = Duration::from_secs(120);

/// What one input did.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Outcome {
    /// Refused with an error.
    Refused,
    /// Accepted, and nothing to run.
    Accepted,
    /// Accepted, and an episode ran (to its end or to [`STEPS`], or to an error it reported).
    Ran,
}

type Check = Box<dyn Fn(&str, u64) -> Outcome + Send + Sync>;

struct Target {
    name: &'static str,
    seeds: Vec<String>,
    check: Check,
}

/// Runs up to [`STEPS`] random steps of an episode of `env`.
fn episode(env: EnvConfig, cell: &SimCellConfig, seed: u64) -> Outcome {
    let Ok(mut e) = PegInHoleEnv::simulated(env, cell, seed) else {
        return Outcome::Refused;
    };
    if e.reset(seed).is_err() {
        return Outcome::Ran;
    }
    let mut rng = Rng::derive(seed, "fuzz-actions");
    for _ in 0..STEPS {
        let a = Action::uniform(&mut rng);
        match e.step(a) {
            Ok(r) if !(r.terminated || r.truncated) => {}
            _ => break,
        }
    }
    Outcome::Ran
}

const EXTREMES: &[&str] = &[
    "0",
    "-1",
    "1e300",
    "-1e300",
    "1e-300",
    "nan",
    "inf",
    "-inf",
    "18446744073709551615",
    "-9223372036854775808",
    "0.5",
    "1000000",
    "\"x\"",
    "true",
    "[]",
    "{}",
];

/// Byte ranges of the numbers in `text` (a digit run with its sign, point and exponent).
fn numbers(text: &str) -> Vec<(usize, usize)> {
    let b = text.as_bytes();
    let mut out = Vec::new();
    let mut i = 0;
    while i < b.len() {
        let starts =
            b[i].is_ascii_digit() || (b[i] == b'-' && i + 1 < b.len() && b[i + 1].is_ascii_digit());
        // Not inside a key or a string: the previous byte is a separator.
        let after_sep = i == 0 || matches!(b[i - 1], b' ' | b'=' | b'[' | b',' | b'\n' | b'{');
        if starts && after_sep {
            let s = i;
            i += 1;
            while i < b.len()
                && (b[i].is_ascii_alphanumeric() || matches!(b[i], b'.' | b'-' | b'+' | b'_'))
            {
                i += 1;
            }
            out.push((s, i));
        } else {
            i += 1;
        }
    }
    out
}

fn mutate(rng: &mut Rng, seeds: &[String]) -> String {
    let pick = |rng: &mut Rng| seeds[rng.below(seeds.len() as u64) as usize].clone();
    let mut t = pick(rng);
    for _ in 0..1 + rng.below(3) {
        match rng.below(8) {
            0..=2 => {
                let nums = numbers(&t);
                if !nums.is_empty() {
                    let (s, e) = nums[rng.below(nums.len() as u64) as usize];
                    let v = EXTREMES[rng.below(EXTREMES.len() as u64) as usize];
                    t.replace_range(s..e, v);
                }
            }
            3 => {
                // An array made long: its first element many times.
                if let Some(s) = t.find('[').filter(|&s| t[s..].contains(']')) {
                    let e = s + t[s..].find(']').unwrap_or(0);
                    let first = t[s + 1..e]
                        .split(',')
                        .next()
                        .unwrap_or("0")
                        .trim()
                        .to_owned();
                    let n = [0usize, 1, 3, 17, 10_000][rng.below(5) as usize];
                    let long = vec![if first.is_empty() { "0".into() } else { first }; n];
                    t.replace_range(s..=e, &format!("[{}]", long.join(", ")));
                }
            }
            4 => {
                // A line dropped, doubled, or taken from another seed.
                let mut lines: Vec<String> = t.lines().map(str::to_owned).collect();
                if !lines.is_empty() {
                    let i = rng.below(lines.len() as u64) as usize;
                    match rng.below(3) {
                        0 => {
                            lines.remove(i);
                        }
                        1 => lines.insert(i, lines[i].clone()),
                        _ => {
                            let other = pick(rng);
                            let o: Vec<&str> = other.lines().collect();
                            if !o.is_empty() {
                                let j = rng.below(o.len() as u64) as usize;
                                lines.insert(i, o[j].to_owned());
                            }
                        }
                    }
                }
                t = lines.join("\n") + "\n";
            }
            5 if !t.is_empty() => {
                let i = floor_char(&t, rng.below(t.len() as u64) as usize);
                t.truncate(i);
            }
            6 => {
                let i = floor_char(&t, rng.below(t.len() as u64 + 1) as usize);
                let c = [b'[', b']', b'=', b'"', b'\n', b'.', b'x', b'{', b'}', b'#']
                    [rng.below(10) as usize] as char;
                t.insert(i, c);
            }
            _ if !t.is_empty() => {
                let i = floor_char(&t, rng.below(t.len() as u64) as usize);
                let len = t[i..].chars().next().map_or(0, char::len_utf8);
                t.replace_range(i..i + len, "");
            }
            _ => {}
        }
    }
    t
}

fn floor_char(t: &str, mut i: usize) -> usize {
    while i > 0 && !t.is_char_boundary(i) {
        i -= 1;
    }
    i
}

fn example(name: &str) -> String {
    std::fs::read_to_string(
        Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("../../examples")
            .join(name),
    )
    .unwrap()
}

fn targets() -> Vec<Target> {
    let train_seeds = vec![
        "total_steps = 5000\n[replay]\ncapacity = 20000\n[learner.nadam]\nlearning_rate = 3e-4\n\
         [env]\nstart_mode = \"random\"\nmax_steps = 300\nrandom_radius_mm = 4.0\n\
         hole_estimate_error_mm = [3.0, 4.0]\naasm_angles_deg = [-90.0, 0.0, 90.0]\n\
         [env.randomization]\nfriction = [0.2, 0.4]\nstiffness_scale = [0.5, 2.0]\n\
         grasp_offset_mm = 0.2\npegs = [{ shape = \"round\", diameter_mm = 16.0 }, \
         { shape = \"rectangular\", sides_mm = [20.0, 12.0] }]\n"
            .to_owned(),
        example("finetune.toml"),
        example("finetune-rectangular.toml"),
        "[env.tcs]\nwarning_force_n = 10.0\ndangerous_force_n = 30.0\n[epsilon]\nstart = 0.5\n"
            .to_owned(),
    ];
    let shift_seeds = vec![
        "[env]\nhole_estimate_error_mm = [4.5, 5.0]\nyaw_error_deg = 2.0\naasm_angles_deg = [0.0, 45.0]\n\
         [env.randomization]\nstiffness_scale = [2.0, 2.0]\nsensor_noise_scale = [3.0, 3.0]\n\
         [sim.contact]\nfriction = 0.6\n[sim.grasp]\noffset_mm = [0.5, 0.0, 0.0]\n\
         tilt_rpy_deg = [0.0, -0.5, 0.0]\n[sim.compliance]\nlateral_n_per_mm = 10.0\n\
         [sensor]\nnoise_force_n = 0.1\n[camera]\nexposure_gain = 1.4\nnoise = 0.03\nblur_px = 1.0\n"
            .to_owned(),
        "[sim.compliance]\nmatrix_si = [[2e4, 0, 0, 0, 0, 0], [0, 2e4, 0, 0, 0, 0], \
         [0, 0, 2e4, 0, 0, 0], [0, 0, 0, 50, 0, 0], [0, 0, 0, 0, 50, 0], [0, 0, 0, 0, 0, 50]]\n\
         [camera]\nroi_px = [[200, 150], [440, 150], [440, 330], [200, 330]]\n"
            .to_owned(),
    ];
    let settings_seeds = vec![
        "start_mode = \"random\"\nmax_steps = 300\npeg = { shape = \"rectangular\", sides_mm = [16.0, 10.0] }\n\
         hole_estimate_error_mm = [3.0, 4.0]\n[randomization]\ngrasp_offset_mm = 0.2\n\
         grasp_tilt_deg = 0.5\n[sim.contact]\nfriction = 0.4\n[sim.geometry]\nchamfer_mm = 1.0\n\
         [camera]\nnoise = 0.01\n[sensor]\nbias_force_n = 0.5\n"
            .to_owned(),
        "camera = false\npeg = \"rectangular\"\nstart_mode = \"fixed\"\nfixed_offset_mm = [3.0, 0.0]\n"
            .to_owned(),
    ];
    vec![
        Target {
            name: "training config over `fast` (tenon train --config)",
            seeds: train_seeds,
            check: Box::new(|text, seed| {
                match tenon_agent::trainer::TrainConfig::fast().with_overrides(text) {
                    Err(_) => Outcome::Refused,
                    Ok(cfg) => {
                        let mut cell = SimCellConfig::default();
                        cell.sim.geometry.shape = cfg.peg_shape;
                        episode(cfg.env, &cell, seed)
                    }
                }
            }),
        },
        Target {
            name: "shift file (tenon eval --shift)",
            seeds: shift_seeds,
            check: Box::new(|text, seed| {
                let env = EnvConfig::default();
                let cell = SimCellConfig::default();
                match tenon_task::shift::Shift::apply(text, &env, &cell) {
                    Err(_) => Outcome::Refused,
                    Ok(s) => episode(s.env, &s.cell, seed),
                }
            }),
        },
        Target {
            name: "Python settings (gym.make keywords)",
            seeds: settings_seeds,
            check: Box::new(|text, seed| {
                let Ok(table) = toml::from_str::<toml::Table>(text) else {
                    return Outcome::Refused;
                };
                match tenon_task::settings::TaskSettings::from_table(&table) {
                    Err(_) => Outcome::Refused,
                    Ok(s) => episode(s.env, &s.cell, seed),
                }
            }),
        },
        Target {
            name: "cell file (tenon eval --cell, validation)",
            seeds: vec![example("cell-ursim.toml"), example("cell-ur5e-ft300.toml")],
            check: Box::new(
                |text, _| match toml::from_str::<tenon_ur::UrCellConfig>(text) {
                    Ok(c) if c.validate().is_ok() => Outcome::Accepted,
                    _ => Outcome::Refused,
                },
            ),
        },
        Target {
            name: "emulator config (tenon ursim --config, validation)",
            seeds: vec![example("ursim.toml")],
            check: Box::new(|text, _| match tenon_ursim::UrSimConfig::from_toml(text) {
                Ok(c) if c.validate().is_ok() => Outcome::Accepted,
                _ => Outcome::Refused,
            }),
        },
        Target {
            name: "probe scenario (tenon probe, set up)",
            seeds: vec![example("probe-tilted-insertion.toml")],
            check: Box::new(
                |text, _| match tenon_sim::scenario::Scenario::from_toml(text) {
                    Ok(sc) if sc.features().is_ok() => Outcome::Accepted,
                    _ => Outcome::Refused,
                },
            ),
        },
    ]
}

/// One target's counts: panics, refused, ran, first panicking input.
#[derive(Debug, Default)]
struct Counts {
    panics: u64,
    refused: u64,
    ran: u64,
    first: Option<String>,
}

#[test]
fn no_config_panics_or_hangs_and_every_valid_one_runs_an_episode() {
    let n: u64 = std::env::var("TENON_FUZZ_INPUTS")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(300);
    let progress = Arc::new(AtomicU64::new(0));
    let current = Arc::new(Mutex::new(String::new()));
    let (p, c) = (progress.clone(), current.clone());
    let worker = std::thread::spawn(move || {
        let hook = std::panic::take_hook();
        std::panic::set_hook(Box::new(|_| {}));
        let mut rows = Vec::new();
        for t in targets() {
            let mut rng = Rng::derive(23, t.name);
            let mut k = Counts::default();
            for i in 0..n {
                let input = match t.seeds.get(i as usize) {
                    Some(s) => s.clone(),
                    None => mutate(&mut rng, &t.seeds),
                };
                *c.lock().unwrap_or_else(|e| e.into_inner()) = format!("{}: {input}", t.name);
                match catch_unwind(AssertUnwindSafe(|| (t.check)(&input, i))) {
                    Ok(Outcome::Refused) => k.refused += 1,
                    Ok(Outcome::Ran) => k.ran += 1,
                    Ok(Outcome::Accepted) => {}
                    Err(_) => {
                        k.panics += 1;
                        k.first.get_or_insert(input);
                    }
                }
                p.fetch_add(1, Ordering::Relaxed);
            }
            rows.push((t.name, k));
        }
        std::panic::set_hook(hook);
        rows
    });
    // The watchdog: an input that does not finish is a hang, reported with the input.
    let mut seen = 0;
    let mut since = Instant::now();
    while !worker.is_finished() {
        std::thread::sleep(Duration::from_millis(200));
        let now = progress.load(Ordering::Relaxed);
        if now != seen {
            (seen, since) = (now, Instant::now());
        }
        assert!(
            since.elapsed() < HANG,
            "hung for {HANG:?} on {}",
            current.lock().unwrap_or_else(|e| e.into_inner())
        );
    }
    let rows = worker.join().unwrap();
    println!("| config | inputs tried | panics | refused | ran an episode |");
    println!("|---|---:|---:|---:|---:|");
    for (name, k) in &rows {
        println!(
            "| {name} | {n} | {} | {} | {} |",
            k.panics, k.refused, k.ran
        );
    }
    for (name, k) in &rows {
        assert_eq!(k.panics, 0, "{name} panicked on {:?}", k.first);
    }
    // The mutations reach the validation and past it, not only the TOML parser.
    for (name, k) in &rows {
        assert!(
            k.refused > 0 && k.refused < n,
            "{name}: {} of {n} refused",
            k.refused
        );
    }
    for (name, k) in rows.iter().take(3) {
        assert!(k.ran > 0, "{name}: no input ran an episode");
    }
}
