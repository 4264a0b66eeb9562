//! The baselines through the environment and the TCS: the spiral search finds and inserts the
//! round peg from the paper's 3 mm fixed start; the random policy does not.
#![allow(clippy::unwrap_used, missing_docs)]

use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode, TareMode};
use tenon_task::eval::{run_episodes, summarize};
use tenon_task::{PegInHoleEnv, RandomPolicy, SpiralPolicy};

#[test]
fn spiral_search_inserts_from_the_fixed_and_random_starts() {
    for mode in [StartMode::Fixed, StartMode::Random] {
        let cfg = EnvConfig {
            start_mode: mode,
            ..Default::default()
        };
        let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 3).unwrap();
        let mut spiral = SpiralPolicy::with_plate_height(env.geometry().action.z_peg_m);
        let records = run_episodes(&mut env, &mut spiral, "row", 4, 100).unwrap();
        let s = summarize(&records);
        assert_eq!(s.successes, 4, "{mode:?}: {records:?}");
        assert!(records.iter().all(|r| !r.aborted));
        assert!(s.mean_completion_steps.unwrap() < 400.0, "{s:?}");
        assert!(s.mean_reward > 0.5, "{s:?}");
    }
}

/// The guided teacher (told where the hole is) inserts from both starts, and in fewer steps
/// than the blind search, which has to find the hole first.
#[test]
fn the_guided_teacher_inserts_sooner_than_the_blind_search() {
    for mode in [StartMode::Fixed, StartMode::Random] {
        let cfg = EnvConfig {
            start_mode: mode,
            ..Default::default()
        };
        let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 3).unwrap();
        let z_peg = env.geometry().action.z_peg_m;
        let guided = summarize(
            &run_episodes(&mut env, &mut SpiralPolicy::guided(z_peg), "row", 6, 100).unwrap(),
        );
        let blind = summarize(
            &run_episodes(
                &mut env,
                &mut SpiralPolicy::with_plate_height(z_peg),
                "row",
                6,
                100,
            )
            .unwrap(),
        );
        assert_eq!(guided.successes, 6, "{mode:?}: {guided:?}");
        let (g, b) = (
            guided.mean_completion_steps.unwrap(),
            blind.mean_completion_steps.unwrap(),
        );
        assert!(g < 0.6 * b, "{mode:?}: guided {g} steps, blind {b}");
    }
}

#[test]
fn random_policy_rarely_succeeds() {
    let cfg = EnvConfig {
        max_steps: 400,
        ..Default::default()
    };
    let mut env = PegInHoleEnv::simulated(cfg, &SimCellConfig::default(), 3).unwrap();
    let records = run_episodes(&mut env, &mut RandomPolicy::default(), "FNT", 3, 7).unwrap();
    assert_eq!(summarize(&records).successes, 0, "{records:?}");
}

#[test]
fn the_paper_protocol_fills_both_tables() {
    use tenon_task::eval::{ProtocolRun, Row, SimBench, format_table3, format_table4};
    let mut bench = SimBench {
        env: EnvConfig {
            max_steps: 300,
            ..Default::default()
        },
        cell: SimCellConfig::default(),
    };
    let make = |g: &tenon_task::env::TaskGeometry| -> Box<dyn tenon_task::Policy> {
        Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m))
    };
    let random = |_: &tenon_task::env::TaskGeometry| -> Box<dyn tenon_task::Policy> {
        Box::new(RandomPolicy::default())
    };
    let run = ProtocolRun {
        episodes: 2,
        seed: 5,
        with_traces: true,
        jobs: 1,
    };
    let (report, ended) = tenon_task::eval::run_protocol(
        &mut bench,
        (&make, &random),
        run,
        &Row::ALL,
        &mut |_| {},
        None,
    );
    ended.unwrap();
    // One trace row per step of every episode.
    let steps: u32 = report.records.iter().map(|r| r.steps).sum();
    assert_eq!(report.traces.len() as u32, steps);
    let csv = tenon_task::eval::traces_csv(&report.traces).unwrap();
    assert_eq!(csv.lines().count() as u32, steps + 1);
    let rows: Vec<&str> = report
        .table3
        .iter()
        .chain(&report.table4)
        .map(|r| r.row.as_str())
        .collect();
    assert_eq!(rows, ["FNT", "RT", "FT", "circular", "rectangular"]);
    assert_eq!(report.records.len(), 10);
    assert_eq!(report.table3[0].policy, "random");
    assert_eq!(report.table3[2].policy, "spiral");
    assert_eq!(report.table3[2].successes, 2, "{:?}", report.table3[2]);
    assert!(format_table3(&report.table3).contains("| FT | spiral |"));
    assert!(format_table4(&report.table4).contains("| rectangular | spiral |"));
}

#[test]
fn a_protocol_run_on_several_threads_writes_what_a_serial_run_writes() {
    // A short step limit makes the random FNT row end in truncations and the others mostly in
    // successes: both kinds of episode, different lengths, so workers finish out of order.
    // With the paper's tare (once, at the first reset) a worker must tare as the serial run.
    for tare in [TareMode::EachEpisode, TareMode::Once] {
        let cfg = EnvConfig {
            max_steps: 150,
            tare,
            ..Default::default()
        };
        protocol_runs_agree(&cfg);
    }
}

fn protocol_runs_agree(cfg: &EnvConfig) {
    use tenon_task::eval::{ProtocolRun, Row, SimBench, records_csv, run_protocol, traces_csv};
    let make = |g: &tenon_task::env::TaskGeometry| -> Box<dyn tenon_task::Policy> {
        Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m))
    };
    let random = |_: &tenon_task::env::TaskGeometry| -> Box<dyn tenon_task::Policy> {
        Box::new(RandomPolicy::default())
    };
    let run = |jobs: usize| {
        let mut seen = Vec::new();
        let mut bench = SimBench {
            env: cfg.clone(),
            cell: SimCellConfig::default(),
        };
        let (report, ended) = run_protocol(
            &mut bench,
            (&make, &random),
            ProtocolRun {
                episodes: 5,
                seed: 40,
                with_traces: true,
                jobs,
            },
            &Row::ALL,
            &mut |r| seen.push((r.row.clone(), r.episode)),
            None,
        );
        ended.unwrap();
        seen.sort();
        (
            records_csv(&report.records).unwrap(),
            traces_csv(&report.traces).unwrap(),
            seen,
        )
    };
    let serial = run(1);
    assert_eq!(serial.0.lines().count(), 1 + 25);
    for jobs in [2, 3, 8] {
        let parallel = run(jobs);
        assert!(
            parallel.0 == serial.0,
            "episodes.csv differs with {jobs} jobs"
        );
        assert!(
            parallel.1 == serial.1,
            "traces.csv differs with {jobs} jobs"
        );
        assert_eq!(parallel.2, serial.2, "every episode reported once");
    }
}
