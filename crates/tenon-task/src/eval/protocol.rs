//! The paper's protocol: its five rows ([`Row`]), where they run ([`Bench`]: the simulator or
//! one robot cell), and the one loop that runs them and fills tables 3 and 4
//! ([`run_protocol`]). The simulator and a cell run the same rows with the same seeds; only
//! how a row's environments are built differs.

use std::sync::atomic::AtomicBool;

use tenon_core::geometry::ShapeKind;

use super::report::{ProtocolReport, summarize};
use super::runner::{EpisodeRecord, Hooks, MakePolicy, OnStep, StepTrace};
use super::runner::{run_episodes_into, run_episodes_parallel};
use crate::cell::{Cell, SimCell, SimCellConfig};
use crate::env::{EnvConfig, PegInHoleEnv, StartMode, TaskGeometry};
use crate::error::TaskError;

/// Which table a row belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Table {
    /// Table 3: FNT, RT, FT.
    Three,
    /// Table 4: the circular and the rectangular peg.
    Four,
}

/// One row of the paper's evaluation, as the simulator and a robot cell both run it: where its
/// episodes start, on which peg, with which policy, from which seeds. Its text form is its name
/// in the tables (`FNT`, `RT`, `FT`, `circular`, `rectangular`), which `tenon eval --rows`
/// reads.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum Row {
    /// The agent without training (a freshly initialised network), fixed start.
    Fnt,
    /// The policy under test from random starts.
    Rt,
    /// The policy under test from the fixed start.
    Ft,
    /// Table 4's round peg, random starts.
    Circular,
    /// Table 4's rectangular peg, random starts.
    Rectangular,
}

impl Row {
    /// Every row, in the protocol's order (the order they run and print in).
    pub const ALL: [Row; 5] = [Row::Fnt, Row::Rt, Row::Ft, Row::Circular, Row::Rectangular];

    /// Its name in the tables.
    pub const fn name(self) -> &'static str {
        match self {
            Row::Fnt => "FNT",
            Row::Rt => "RT",
            Row::Ft => "FT",
            Row::Circular => "circular",
            Row::Rectangular => "rectangular",
        }
    }

    /// Its place in the protocol: episode `i` of the row uses seed `base + 1000 * index + i`.
    pub const fn index(self) -> u64 {
        self as u64
    }

    /// The seed of the row's first episode, from the protocol's base seed.
    pub const fn seed(self, base: u64) -> u64 {
        base.wrapping_add(1000 * self.index())
    }

    /// Fixed or random starts.
    pub const fn start_mode(self) -> StartMode {
        match self {
            Row::Fnt | Row::Ft => StartMode::Fixed,
            Row::Rt | Row::Circular | Row::Rectangular => StartMode::Random,
        }
    }

    /// The peg it runs on; `None` keeps the cell's (a robot cell runs only these rows: its
    /// peg is the one in the gripper).
    pub const fn shape(self) -> Option<ShapeKind> {
        match self {
            Row::Circular => Some(ShapeKind::Round),
            Row::Rectangular => Some(ShapeKind::Rectangular),
            Row::Fnt | Row::Rt | Row::Ft => None,
        }
    }

    /// The row of the agent without training (FNT).
    pub const fn untrained(self) -> bool {
        matches!(self, Row::Fnt)
    }

    /// The table it is printed in.
    pub const fn table(self) -> Table {
        match self {
            Row::Fnt | Row::Rt | Row::Ft => Table::Three,
            Row::Circular | Row::Rectangular => Table::Four,
        }
    }
}

impl std::fmt::Display for Row {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl std::str::FromStr for Row {
    type Err = TaskError;

    fn from_str(name: &str) -> Result<Self, TaskError> {
        Row::ALL
            .into_iter()
            .find(|r| r.name() == name)
            .ok_or_else(|| TaskError::UnknownRow(name.to_owned()))
    }
}

/// The policies of a protocol run: the policy under test (RT, FT and table 4), and the agent
/// without training (FNT), each built for a row's task geometry.
pub type RowPolicies<'a> = (MakePolicy<'a>, MakePolicy<'a>);

/// How a protocol run goes: `episodes` per row from the base `seed`, every step traced or not,
/// and, on the simulator, the episodes of a row spread over `jobs` threads
/// ([`run_episodes_parallel`]: the results do not depend on it).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ProtocolRun {
    /// Episodes per row.
    pub episodes: u32,
    /// The base seed: row `k` uses seeds from `seed + 1000 k`.
    pub seed: u64,
    /// Keep every step ([`ProtocolReport::traces`]).
    pub with_traces: bool,
    /// Threads a row's episodes run on (the simulator's; a cell is one robot).
    pub jobs: usize,
}

/// What a row's episodes are run with, besides the bench.
pub struct RowRun<'a, 'b> {
    /// The row.
    pub row: Row,
    /// Its policy, built for the row's task geometry.
    pub make_policy: MakePolicy<'a>,
    /// Episodes, seeds, traces and threads.
    pub run: ProtocolRun,
    /// Every step is appended here, when given.
    pub traces: Option<&'b mut Vec<StepTrace>>,
    /// Called with each finished episode (a progress display).
    pub on_episode: &'b mut dyn FnMut(&EpisodeRecord),
    /// Called after every reset and step (a recording): the row then runs on one thread.
    pub on_step: Option<OnStep<'b>>,
}

/// Where the protocol's rows run: the simulator ([`SimBench`]) or one robot cell
/// ([`CellBench`]).
pub trait Bench {
    /// Refuses a row this bench cannot run, before any episode runs.
    fn check(&self, row: Row) -> Result<(), TaskError>;

    /// Runs a row's episodes, pushing each finished one onto `out` (what ran before an error
    /// or a stop is kept there).
    fn run_row(
        &mut self,
        run: RowRun<'_, '_>,
        out: &mut Vec<EpisodeRecord>,
    ) -> Result<(), TaskError>;
}

/// The paper's protocol on the built-in simulator: each row's episodes on a simulated cell
/// built anew from each episode's seed, with the row's start mode and peg shape.
#[derive(Debug, Clone)]
pub struct SimBench {
    /// The task's settings; each row sets its start mode.
    pub env: EnvConfig,
    /// The simulated cell; the table-4 rows set its peg shape.
    pub cell: SimCellConfig,
}

impl SimBench {
    /// The task and cell settings `row` runs its episodes with: the row's start mode, and its
    /// peg shape for the table-4 rows.
    pub fn row_settings(&self, row: Row) -> (EnvConfig, SimCellConfig) {
        let cfg = EnvConfig {
            start_mode: row.start_mode(),
            ..self.env.clone()
        };
        let mut cell = self.cell.clone();
        if let Some(shape) = row.shape() {
            cell.sim.geometry.shape = shape;
        }
        (cfg, cell)
    }

    /// A fresh environment of `row`, for a run from the protocol's base seed `base`: the
    /// one each of the row's workers starts with ([`crate::eval::watch_episode`] plays an
    /// episode of the row on it).
    pub fn row_env(&self, row: Row, base: u64) -> Result<PegInHoleEnv<SimCell>, TaskError> {
        let (cfg, cell) = self.row_settings(row);
        PegInHoleEnv::simulated(cfg, &cell, row.seed(base))
    }
}

impl Bench for SimBench {
    fn check(&self, _row: Row) -> Result<(), TaskError> {
        Ok(())
    }

    fn run_row(
        &mut self,
        run: RowRun<'_, '_>,
        out: &mut Vec<EpisodeRecord>,
    ) -> Result<(), TaskError> {
        let (cfg, cell) = self.row_settings(run.row);
        let row_seed = run.row.seed(run.run.seed);
        let make_env = || PegInHoleEnv::simulated(cfg.clone(), &cell, row_seed);
        out.extend(run_episodes_parallel(
            &make_env,
            run.make_policy,
            run.row.name(),
            run.run.episodes,
            row_seed,
            run.run.jobs,
            run.traces,
            run.on_episode,
            run.on_step,
        )?);
        Ok(())
    }
}

/// The paper's protocol on one robot cell (a UR arm or its emulator): the rows whose peg is
/// the one in the gripper (FNT, RT, FT), one after the other on the same cell, each episode
/// checking `stop` before every step.
#[derive(Debug)]
pub struct CellBench<C: Cell> {
    /// The cell, between rows (each row's environment holds it while the row runs).
    cell: Option<C>,
    env: EnvConfig,
    geometry: TaskGeometry,
    stop: Option<std::sync::Arc<AtomicBool>>,
}

impl<C: Cell> CellBench<C> {
    /// The protocol on `cell`, of task geometry `geometry`, with the task settings `env`
    /// (each row sets its start mode); `stop`, when raised, ends the episode in progress with
    /// [`TaskError::Interrupted`].
    pub fn new(
        cell: C,
        env: EnvConfig,
        geometry: TaskGeometry,
        stop: Option<std::sync::Arc<AtomicBool>>,
    ) -> Self {
        Self {
            cell: Some(cell),
            env,
            geometry,
            stop,
        }
    }

    /// The cell back, once the rows have run (`None` when a row could not give it back).
    pub fn into_cell(self) -> Option<C> {
        self.cell
    }
}

/// Refuses a row a robot cell cannot run (table 4's: their peg is not the one in the gripper),
/// as [`CellBench`] does; for a check before the cell is contacted.
pub fn check_on_cell(row: Row) -> Result<(), TaskError> {
    match row.shape() {
        Some(_) => Err(TaskError::RowNotOnCell(row.name())),
        None => Ok(()),
    }
}

impl<C: Cell> Bench for CellBench<C>
where
    TaskError: From<C::Error>,
{
    fn check(&self, row: Row) -> Result<(), TaskError> {
        check_on_cell(row)
    }

    fn run_row(
        &mut self,
        run: RowRun<'_, '_>,
        out: &mut Vec<EpisodeRecord>,
    ) -> Result<(), TaskError> {
        self.check(run.row)?;
        let cell = self.cell.take().ok_or(TaskError::NotRunning)?;
        let cfg = EnvConfig {
            start_mode: run.row.start_mode(),
            ..self.env.clone()
        };
        let mut env = PegInHoleEnv::new(cell, cfg, self.geometry)?;
        let mut policy = (run.make_policy)(env.geometry());
        let ran = run_episodes_into(
            &mut env,
            policy.as_mut(),
            run.row.name(),
            run.run.episodes,
            run.row.seed(run.run.seed),
            Hooks {
                traces: run.traces,
                stop: self.stop.as_deref(),
                on_episode: Some(run.on_episode),
                max_steps: None,
                on_step: run.on_step.map(|f| f as OnStep<'_>),
            },
            out,
        );
        self.cell = Some(env.into_cell());
        ran
    }
}

/// The rows of `rows` as the protocol runs them: each once, in the protocol's order.
pub fn in_protocol_order(rows: &[Row]) -> Vec<Row> {
    Row::ALL.into_iter().filter(|r| rows.contains(r)).collect()
}

/// Runs the paper's protocol on `bench`: the rows asked for (each once, in the protocol's
/// order, each with its own seeds), `run.episodes` each, the FNT row with the untrained agent
/// and the others with the policy under test, calling `on_episode` with each finished episode and `on_step`, when given, after every reset
/// and step.
/// Every row is checked against the bench before any runs. Returns the report of what ran, and
/// how the run ended: after an error or a stop, the report holds every episode that finished
/// before it (a robot run keeps what it measured).
pub fn run_protocol(
    bench: &mut dyn Bench,
    (make_policy, make_untrained): RowPolicies<'_>,
    run: ProtocolRun,
    rows: &[Row],
    on_episode: &mut dyn FnMut(&EpisodeRecord),
    mut on_step: Option<OnStep<'_>>,
) -> (ProtocolReport, Result<(), TaskError>) {
    let mut report = ProtocolReport::default();
    if let Some(e) = rows.iter().find_map(|&r| bench.check(r).err()) {
        return (report, Err(e));
    }
    for row in in_protocol_order(rows) {
        let mut out = Vec::new();
        let ran = bench.run_row(
            RowRun {
                row,
                make_policy: if row.untrained() {
                    make_untrained
                } else {
                    make_policy
                },
                run,
                traces: run.with_traces.then_some(&mut report.traces),
                on_episode: &mut *on_episode,
                on_step: on_step.as_deref_mut().map(|f| f as OnStep<'_>),
            },
            &mut out,
        );
        if !out.is_empty() {
            let summary = summarize(&out);
            match row.table() {
                Table::Three => report.table3.push(summary),
                Table::Four => report.table4.push(summary),
            }
        }
        report.records.extend(out);
        if ran.is_err() {
            return (report, ran);
        }
    }
    (report, Ok(()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_rows_are_the_protocols_in_order_with_their_seeds() {
        let names: Vec<&str> = Row::ALL.iter().map(|r| r.name()).collect();
        assert_eq!(names, ["FNT", "RT", "FT", "circular", "rectangular"]);
        for (k, r) in Row::ALL.iter().enumerate() {
            assert_eq!(r.seed(7), 7 + 1000 * k as u64);
            assert_eq!(r.name().parse::<Row>().ok(), Some(*r));
            assert_eq!(r.to_string(), r.name());
        }
        assert!("XX".parse::<Row>().is_err());
        assert!("ft".parse::<Row>().is_err(), "names are exact");
        assert!(Row::ALL[0].untrained() && Row::ALL.iter().filter(|r| r.untrained()).count() == 1);
        let fours: Vec<Row> = Row::ALL
            .into_iter()
            .filter(|r| r.table() == Table::Four)
            .collect();
        assert_eq!(fours, [Row::Circular, Row::Rectangular]);
        assert!(fours.iter().all(|r| r.shape().is_some()));
    }

    #[test]
    fn a_bench_that_refuses_a_row_runs_none() {
        /// Refuses the rectangular row, counts the rows it runs.
        struct Picky(u32);
        impl Bench for Picky {
            fn check(&self, row: Row) -> Result<(), TaskError> {
                match row {
                    Row::Rectangular => Err(TaskError::RowNotOnCell(row.name())),
                    _ => Ok(()),
                }
            }
            fn run_row(
                &mut self,
                _: RowRun<'_, '_>,
                _: &mut Vec<EpisodeRecord>,
            ) -> Result<(), TaskError> {
                self.0 += 1;
                Ok(())
            }
        }
        let random = |_: &TaskGeometry| -> Box<dyn crate::Policy> {
            Box::new(crate::RandomPolicy::default())
        };
        let run = ProtocolRun {
            episodes: 1,
            seed: 0,
            with_traces: false,
            jobs: 1,
        };
        let mut bench = Picky(0);
        let (report, ended) = run_protocol(
            &mut bench,
            (&random, &random),
            run,
            &[Row::Ft, Row::Rectangular],
            &mut |_| {},
            None,
        );
        assert!(ended.is_err() && report.records.is_empty());
        assert_eq!(bench.0, 0);
        let (_, ended) = run_protocol(
            &mut bench,
            (&random, &random),
            run,
            &[Row::Ft, Row::Rt, Row::Ft],
            &mut |_| {},
            None,
        );
        assert!(ended.is_ok());
        assert_eq!(bench.0, 2, "each row once");
    }
}
