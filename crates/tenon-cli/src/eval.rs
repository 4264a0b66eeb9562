//! `tenon eval [--cell FILE]`: a policy through the paper's protocol (tables 3 and 4) on the
//! simulator (the default cell), or its table-3 rows on a UR cell (a robot or the emulator)
//! with the same episode seeds. One policy argument serves both.

use std::path::{Path, PathBuf};

use anyhow::{Context, Result, bail};
use tenon_task::cell::PegVariant;
use tenon_task::env::{EnvConfig, TaskGeometry};
use tenon_task::eval::{
    Bench, CellBench, EpisodeRecord, ProtocolReport, ProtocolRun, Row, SimBench, StepView,
    format_table3, format_table4, records_csv, run_protocol,
};
use tenon_task::shift::Shift;
use tenon_task::stall::{Escaping, StallEscape};
use tenon_task::{Policy, RandomPolicy, SpiralPolicy};
use tenon_ur::UrCellConfig;

use crate::record::Recorder;

/// What `tenon eval` runs.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Evaluate on this cell (a cell file, TOML: a UR robot or the emulator; see
    /// examples/cell-ursim.toml) instead of the simulator. A cell runs the rows FT, RT and FNT
    /// (its peg is the one in the gripper), with the task settings of its `[env]`.
    #[arg(long)]
    cell: Option<PathBuf>,
    /// The baseline to run; ignored with --checkpoint.
    #[arg(long, default_value = "spiral")]
    policy: PolicyArg,
    /// A trained agent's checkpoint (a run's best.ckpt or checkpoint.ckpt), run greedily.
    #[arg(long)]
    checkpoint: Option<PathBuf>,
    /// The agent for the rectangular-peg row (one trained with `peg_shape = "rectangular"`);
    /// without it that row runs --checkpoint's agent. The simulator's only.
    #[arg(long, requires = "checkpoint", conflicts_with = "cell")]
    rect_checkpoint: Option<PathBuf>,
    /// Evaluation protocol; `paper` is tables 3 and 4.
    #[arg(long, default_value = "paper")]
    protocol: ProtocolArg,
    /// Episodes per row (default 24, the paper's; 4 on a cell).
    #[arg(long)]
    episodes: Option<u32>,
    /// Base seed of the episodes.
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Step limit per episode (default the paper's Step_max, 5000; a cell file's
    /// `env.max_steps` on a cell).
    #[arg(long)]
    max_steps: Option<u32>,
    /// Folder for episodes.csv and report.json (created if missing).
    #[arg(long)]
    out: Option<PathBuf>,
    /// Also write traces.csv (every step: action, reward, TCS level, pose, wrench) to --out.
    #[arg(long, requires = "out")]
    traces: bool,
    /// Only these rows (FNT, RT, FT, circular, rectangular), comma-separated; each keeps
    /// its seeds. Default all five; FT on a cell.
    #[arg(long, value_delimiter = ',')]
    rows: Option<Vec<Row>>,
    /// The simulator's peg (and its hole, 0.05 mm larger a side) instead of the default 20 mm
    /// round and 20 x 12 mm rectangular ones: `round:16` or `rectangular:16x10` (a size
    /// breakdown); the shape rows keep their shape and take this size for it.
    #[arg(long, value_parser = parse_peg, conflicts_with = "cell")]
    peg: Option<PegVariant>,
    /// The rectangular pocket's lead-in chamfer width on the simulator, mm (0: sharp edges;
    /// default 1, as the round hole's).
    #[arg(long, conflicts_with = "cell", allow_hyphen_values = true)]
    rect_chamfer_mm: Option<f64>,
    /// Threads a row's episodes run on, on the simulator (default: one per core). The results
    /// are the same, bit for bit, for any number.
    #[arg(long, conflicts_with = "cell", value_parser = clap::value_parser!(u16).range(1..=256))]
    jobs: Option<u16>,
    /// Evaluate under changed conditions on the simulator: a TOML file of `[env]`,
    /// `[sim.geometry]`, `[sim.compliance]`, `[sim.contact]`, `[sim.grasp]`, `[sensor]` and
    /// `[camera]` keys that replace the defaults (see the README's "Under changed conditions").
    #[arg(long, conflicts_with = "cell")]
    shift: Option<PathBuf>,
    /// Run the agent purely greedily: no random moves when it stalls (by default a trained or
    /// untrained agent that has moved less than 0.3 mm and 0.3 deg in 50 steps, or gone round
    /// a loop of at most 4 places, takes 5 random moves, `tenon_task::stall`; baselines never
    /// do).
    #[arg(long)]
    no_stall_escape: bool,
    #[command(flatten)]
    rerun: crate::record::RerunArgs,
}

/// `round:D` or `rectangular:XxY` (mm) as a peg.
pub(crate) fn parse_peg(text: &str) -> Result<PegVariant, String> {
    let bad = || format!("{text:?}: give round:DIAMETER or rectangular:XxY, in mm");
    let (shape, size) = text.split_once(':').ok_or_else(bad)?;
    let num = |t: &str| t.trim().parse::<f64>().map_err(|_| bad());
    let peg = match shape {
        "round" => PegVariant::Round {
            diameter_mm: num(size)?,
        },
        "rectangular" | "rect" => {
            let (x, y) = size.split_once('x').ok_or_else(bad)?;
            PegVariant::Rectangular {
                sides_mm: [num(x)?, num(y)?],
            }
        }
        _ => return Err(bad()),
    };
    peg.validate("--peg")
        .map_err(|e| tenon_core::error::chain(&e))?;
    Ok(peg)
}

/// The baselines: every policy that is not a trained agent.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum PolicyArg {
    /// Uniform over the 33 actions.
    Random,
    /// Spiral search under a light force.
    Spiral,
    /// The spiral search that moves over the hole the camera shows first (the presets'
    /// teacher; it reads only the observation and the camera's calibration).
    Sighted,
    /// The spiral search told where the hole is (privileged knowledge of the hole, an
    /// opt-in teacher for experiments: not a fair baseline).
    Guided,
}

impl PolicyArg {
    /// The baseline for a task of geometry `g`.
    fn policy(self, g: &TaskGeometry) -> Box<dyn Policy> {
        match self {
            PolicyArg::Random => Box::new(RandomPolicy::default()),
            PolicyArg::Spiral => Box::new(SpiralPolicy::with_plate_height(g.action.z_peg_m)),
            PolicyArg::Sighted => Box::new(SpiralPolicy::sighted(g.action.z_peg_m)),
            PolicyArg::Guided => Box::new(SpiralPolicy::guided(g.action.z_peg_m)),
        }
    }
}

/// Evaluation protocols.
#[derive(Debug, Clone, Copy, clap::ValueEnum)]
pub enum ProtocolArg {
    /// Tables 3 and 4 of the paper.
    Paper,
}

/// The most episodes `tenon eval` runs per row: a million is days of compute and hundreds of
/// megabytes of records; more is a typo.
pub(crate) const MAX_EVAL_EPISODES: u32 = 1_000_000;

/// The result files of an evaluation.
const OUTPUTS: [&str; 3] = ["episodes.csv", "traces.csv", "report.json"];

/// Runs `tenon eval`.
pub fn eval(args: &EvalArgs) -> Result<()> {
    let ProtocolArg::Paper = args.protocol;
    let episodes = args
        .episodes
        .unwrap_or(if args.cell.is_some() { 4 } else { 24 });
    if !(1..=MAX_EVAL_EPISODES).contains(&episodes) {
        bail!("--episodes {episodes} must be in [1, {MAX_EVAL_EPISODES}] per row");
    }
    if let Some(dir) = &args.out {
        crate::files::check_out_dir(dir, &OUTPUTS)?;
    }
    // Read and check the checkpoints once, before any episode runs; each row builds its
    // agent from these bytes.
    let checkpoint = read_checkpoint(args.checkpoint.as_deref())?;
    let rect_checkpoint = read_checkpoint(args.rect_checkpoint.as_deref())?;
    let mut changes = Vec::new();
    let (report, interrupted) = match &args.cell {
        Some(path) => on_cell(args, path, episodes, checkpoint.as_deref())?,
        None => {
            let (report, shifted) = on_sim(args, episodes, checkpoint, rect_checkpoint)?;
            changes = shifted;
            (report, None)
        }
    };
    if !report.table3.is_empty() {
        println!(
            "Table 3 (FNT: the agent without training, fixed start; RT: random starts within \
             the start radius; FT: fixed start)\n"
        );
        println!("{}", format_table3(&report.table3));
    }
    if !report.table4.is_empty() {
        println!("Table 4 (random starts)\n");
        println!("{}", format_table4(&report.table4));
    }
    let escaped: Vec<String> = report
        .table3
        .iter()
        .chain(&report.table4)
        .filter(|r| r.escapes > 0)
        .map(|r| {
            format!(
                "{} in {} of {} episodes ({} escapes)",
                r.row, r.escaped_episodes, r.attempts, r.escapes
            )
        })
        .collect();
    if !escaped.is_empty() {
        println!(
            "Stall escapes (a few random moves where the agent had stopped moving; \
             --no-stall-escape runs it purely greedy): {}\n",
            escaped.join(", ")
        );
    }
    if let Some(dir) = &args.out {
        write_report(dir, &report, args.traces, &changes)?;
    }
    if let Some(planned) = interrupted {
        return Err(crate::stop::Interrupted(format!(
            "interrupted after {} of {planned} episodes; the robot was sent stopL",
            report.records.len()
        ))
        .into());
    }
    Ok(())
}

/// A checkpoint's bytes, checked to load.
pub(crate) fn read_checkpoint(path: Option<&Path>) -> Result<Option<Vec<u8>>> {
    let Some(path) = path else { return Ok(None) };
    let bytes =
        tenon_core::input::read_input(path, "checkpoint", tenon_core::input::MAX_CHECKPOINT_BYTES)?;
    tenon_agent::policy::GreedyAgent::from_bytes(&bytes)
        .with_context(|| format!("loading {}", path.display()))?;
    Ok(Some(bytes))
}

/// The agent of checkpoint bytes already checked by [`read_checkpoint`], escaping its
/// stalls as `escape` says (never, for `None`).
fn agent(bytes: &[u8], escape: Option<StallEscape>) -> Box<dyn Policy> {
    match tenon_agent::policy::GreedyAgent::from_bytes(bytes) {
        Ok(agent) => escaping(agent, escape),
        // Decoded once already; should it ever fail, every action reports it.
        Err(e) => Box::new(Broken(tenon_core::error::chain(&e))),
    }
}

/// `agent`, escaping its stalls as `escape` says.
fn escaping<P: Policy + 'static>(agent: P, escape: Option<StallEscape>) -> Box<dyn Policy> {
    let Some(cfg) = escape else {
        return Box::new(agent);
    };
    match Escaping::new(agent, cfg) {
        Ok(p) => Box::new(p),
        // The settings are the built-in ones or checked by the caller; should they ever be
        // refused, every action reports it.
        Err(e) => Box::new(Broken(tenon_core::error::chain(&e))),
    }
}

/// The stall escape `tenon eval`'s arguments ask for.
pub(crate) fn stall_escape(off: bool) -> Option<StallEscape> {
    (!off).then(StallEscape::default)
}

/// The agent without training of the FNT row: a freshly initialised network of the evaluated
/// checkpoint's architecture (the `fast` preset's when a baseline is evaluated), seeded by the
/// evaluation's base seed, acting greedily.
fn untrained(checkpoint: Option<&[u8]>, seed: u64, escape: Option<StallEscape>) -> Box<dyn Policy> {
    use tenon_agent::policy::GreedyAgent;
    let agent = match checkpoint {
        Some(bytes) => GreedyAgent::untrained_like(bytes, seed),
        None => GreedyAgent::untrained(
            &tenon_agent::trainer::TrainConfig::fast().learner,
            seed,
            "fast",
        ),
    };
    match agent {
        Ok(agent) => escaping(agent, escape),
        Err(e) => Box::new(Broken(tenon_core::error::chain(&e))),
    }
}

/// The paper's protocol on the simulator.
/// Returns the report and the values `--shift` changed.
fn on_sim(
    args: &EvalArgs,
    episodes: u32,
    checkpoint: Option<Vec<u8>>,
    rect_checkpoint: Option<Vec<u8>>,
) -> Result<(ProtocolReport, Vec<(String, String)>)> {
    let mut setup = sim_setup(SimSettings {
        checkpoint,
        rect_checkpoint,
        policy: args.policy,
        peg: args.peg.as_ref(),
        rect_chamfer_mm: args.rect_chamfer_mm,
        shift: args.shift.as_deref(),
        max_steps: args.max_steps,
        seed: args.seed,
        stall_escape: stall_escape(args.no_stall_escape),
    })?;
    let rows = args.rows.clone().unwrap_or_else(|| Row::ALL.to_vec());
    let jobs = args.jobs.map_or_else(
        || std::thread::available_parallelism().map_or(1, usize::from),
        usize::from,
    );
    let recorder = Recorder::open(&args.rerun, "tenon eval", &setup.bench.env.tcs)?;
    let (report, ended) = run_rows(
        args,
        &mut setup.bench,
        (&*setup.make, &*setup.make_untrained),
        (episodes, jobs),
        &rows,
        recorder.as_ref(),
    );
    ended.context("running the evaluation")?;
    if let Some(r) = recorder {
        r.finish()?;
    }
    Ok((report, setup.changes))
}

/// What the simulator runs an evaluation's rows with, as `tenon eval`'s arguments give it
/// (`tenon replay` gives the same).
pub(crate) struct SimSettings<'a> {
    /// The agent's checkpoint bytes, checked by [`read_checkpoint`]; `None` runs `policy`.
    pub checkpoint: Option<Vec<u8>>,
    /// The rectangular row's agent, if another.
    pub rect_checkpoint: Option<Vec<u8>>,
    /// The baseline without a checkpoint.
    pub policy: PolicyArg,
    /// `--peg`.
    pub peg: Option<&'a PegVariant>,
    /// `--rect-chamfer-mm`.
    pub rect_chamfer_mm: Option<f64>,
    /// `--shift`.
    pub shift: Option<&'a Path>,
    /// `--max-steps`.
    pub max_steps: Option<u32>,
    /// The protocol's base seed (the FNT row's untrained agent is seeded by it).
    pub seed: u64,
    /// How the agents (trained and untrained) escape their stalls; `None`: never.
    pub stall_escape: Option<StallEscape>,
}

/// Builds a policy for a row's task geometry.
pub(crate) type PolicyMaker = Box<dyn Fn(&TaskGeometry) -> Box<dyn Policy> + Sync>;

/// The simulator's bench and the policies of its rows.
pub(crate) struct SimSetup {
    /// The task and the simulated cell, shifted.
    pub bench: SimBench,
    /// The values `--shift` changed.
    pub changes: Vec<(String, String)>,
    /// The policy under test.
    pub make: PolicyMaker,
    /// The agent without training (the FNT row).
    pub make_untrained: PolicyMaker,
}

impl SimSetup {
    /// The policy `row` runs.
    pub fn policy_for(&self, row: Row, g: &TaskGeometry) -> Box<dyn Policy> {
        if row.untrained() {
            (self.make_untrained)(g)
        } else {
            (self.make)(g)
        }
    }
}

/// The simulator's bench and policies from `s`; the peg, the chamfer and the shift are checked
/// before anything runs (the shift's changes are printed).
pub(crate) fn sim_setup(s: SimSettings<'_>) -> Result<SimSetup> {
    use tenon_task::cell::SimCellConfig;
    let mut cell = SimCellConfig::default();
    if let Some(peg) = s.peg {
        peg.apply(
            &mut cell.sim.geometry,
            tenon_task::Randomization::default().peg_clearance_mm,
        );
    }
    if let Some(w) = s.rect_chamfer_mm {
        cell.sim.geometry.rect_chamfer_width_mm = w;
    }
    // A bad geometry (a chamfer wider than the plate allows) is refused before any episode.
    for shape in [
        tenon_core::geometry::ShapeKind::Round,
        tenon_core::geometry::ShapeKind::Rectangular,
    ] {
        let mut c = cell.sim.clone();
        c.geometry.shape = shape;
        c.to_params().context("--peg / --rect-chamfer-mm")?;
    }
    let mut env = EnvConfig {
        max_steps: s.max_steps.unwrap_or(EnvConfig::default().max_steps),
        ..EnvConfig::default()
    };
    let mut changes = Vec::new();
    if let Some(path) = s.shift {
        let text = tenon_core::input::read_input_text(
            path,
            "shift file",
            tenon_core::input::MAX_CONFIG_BYTES,
        )?;
        let shift = Shift::apply_in(&text, &env, &cell, path.parent())
            .with_context(|| format!("--shift {}", path.display()))?;
        println!("Under the shift of {}:", path.display());
        for (key, value) in &shift.changes {
            println!("  {key} = {value}");
        }
        println!();
        (env, cell, changes) = (shift.env, shift.cell, shift.changes);
    }
    let (policy, seed, escape) = (s.policy, s.seed, s.stall_escape);
    let fresh = s.checkpoint.clone();
    let make_untrained = move |_: &TaskGeometry| untrained(fresh.as_deref(), seed, escape);
    let (checkpoint, rect_checkpoint) = (s.checkpoint, s.rect_checkpoint);
    let make = move |g: &TaskGeometry| -> Box<dyn Policy> {
        // The rectangular row runs the rectangular-peg agent when one is given.
        let bytes = match &rect_checkpoint {
            Some(rect) if g.symmetry != tenon_core::PegSymmetry::Round => Some(rect),
            _ => checkpoint.as_ref(),
        };
        match bytes {
            Some(bytes) => agent(bytes, escape),
            None => policy.policy(g),
        }
    };
    Ok(SimSetup {
        bench: SimBench { env, cell },
        changes,
        make: Box::new(make),
        make_untrained: Box::new(make_untrained),
    })
}

/// The protocol's `rows` on `bench`, `episodes` each, with a progress bar.
fn run_rows(
    args: &EvalArgs,
    bench: &mut dyn Bench,
    policies: tenon_task::eval::RowPolicies<'_>,
    (episodes, jobs): (u32, usize),
    rows: &[Row],
    recorder: Option<&Recorder>,
) -> (ProtocolReport, Result<(), tenon_task::TaskError>) {
    let planned = u64::from(episodes) * tenon_task::eval::in_protocol_order(rows).len() as u64;
    let mut bar = crate::progress::Progress::new("eval", planned, "episodes");
    let (mut done, mut ok) = (0_u64, 0_u64);
    let run = ProtocolRun {
        episodes,
        seed: args.seed,
        with_traces: args.traces,
        jobs,
    };
    // The sink is dropped with this call, before the caller finishes the recording.
    let mut sink = recorder.map(Recorder::sink);
    let on_step = sink
        .as_deref_mut()
        .map(|f| f as &mut dyn FnMut(&StepView<'_>));
    let out = run_protocol(
        bench,
        policies,
        run,
        rows,
        &mut |r: &EpisodeRecord| {
            done += 1;
            ok += u64::from(r.success);
            bar.set(
                done,
                &format!(
                    "row {} | {ok}/{done} successes, last {} steps",
                    r.row, r.steps
                ),
            );
        },
        on_step,
    );
    bar.finish();
    out
}

/// The table-3 rows on a UR cell, with the simulator's seeds. Ctrl-C stops the robot (stopL);
/// the episodes finished before it are kept, and `Some(planned episodes)` says it happened.
fn on_cell(
    args: &EvalArgs,
    path: &Path,
    episodes: u32,
    checkpoint: Option<&[u8]>,
) -> Result<(ProtocolReport, Option<u64>)> {
    let cfg = UrCellConfig::load(path)?;
    let rows = args.rows.clone().unwrap_or_else(|| vec![Row::Ft]);
    // A row a cell cannot run is refused before the robot is contacted.
    for &row in &rows {
        tenon_task::eval::check_on_cell(row).context("--rows")?;
    }
    let geometry = cfg.geometry()?;
    // The recording's file is made before the robot is contacted.
    let recorder = Recorder::open(&args.rerun, "tenon eval", &cfg.env.tcs)?;
    let stop = crate::stop::interrupt_flag()?;
    let mut cell = crate::ur::connect(&cfg)?;
    cell.set_interrupt(stop.clone());
    let env = EnvConfig {
        max_steps: args.max_steps.unwrap_or(cfg.env.max_steps),
        ..cfg.env.clone()
    };
    let mut bench = CellBench::new(cell, env, geometry, Some(stop));
    let (seed, escape) = (args.seed, stall_escape(args.no_stall_escape));
    let make_untrained = move |_: &TaskGeometry| untrained(checkpoint, seed, escape);
    let policy = args.policy;
    let make = move |g: &TaskGeometry| match checkpoint {
        Some(bytes) => agent(bytes, escape),
        None => policy.policy(g),
    };
    let (report, ended) = run_rows(
        args,
        &mut bench,
        (&make, &make_untrained),
        (episodes, 1),
        &rows,
        recorder.as_ref(),
    );
    // What was recorded up to a stop or a fault is written too.
    if let Some(r) = recorder {
        r.finish()?;
    }
    let planned = u64::from(episodes) * tenon_task::eval::in_protocol_order(&rows).len() as u64;
    match ended {
        Ok(()) => Ok((report, None)),
        Err(e) if crate::ur::is_interrupt(&e) => Ok((report, Some(planned))),
        Err(e) => {
            // Keep what was measured before the fault.
            if let Some(dir) = &args.out {
                write_report(dir, &report, args.traces, &[])?;
            }
            Err(e).context("running episodes on the cell")
        }
    }
}

/// Writes `episodes.csv`, `report.json` (with `shift`, the values `--shift` changed, when
/// there are any) and, with `traces`, `traces.csv` into `dir`.
fn write_report(
    dir: &Path,
    report: &ProtocolReport,
    traces: bool,
    shift: &[(String, String)],
) -> Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let csv = dir.join("episodes.csv");
    crate::files::write_output(&csv, records_csv(&report.records)?.as_bytes())?;
    if traces {
        let path = dir.join("traces.csv");
        crate::files::write_output(
            &path,
            tenon_task::eval::traces_csv(&report.traces)?.as_bytes(),
        )?;
        println!("wrote {}", path.display());
    }
    let json = dir.join("report.json");
    let mut value = serde_json::to_value(report).context("encoding the report")?;
    if let (false, Some(map)) = (shift.is_empty(), value.as_object_mut()) {
        let changed: serde_json::Map<String, serde_json::Value> = shift
            .iter()
            .map(|(k, v)| (k.clone(), serde_json::Value::String(v.clone())))
            .collect();
        map.insert("shift".into(), serde_json::Value::Object(changed));
    }
    let text = serde_json::to_string_pretty(&value).context("encoding the report")?;
    crate::files::write_output(&json, text.as_bytes())?;
    println!(
        "wrote {} ({} episodes) and {}",
        csv.display(),
        report.records.len(),
        json.display()
    );
    Ok(())
}

/// A policy that could not be built: every action is the error.
struct Broken(String);

impl Policy for Broken {
    fn reset(&mut self, _seed: u64) {}
    fn act(
        &mut self,
        _: &tenon_task::Observation,
    ) -> Result<tenon_core::Action, tenon_task::TaskError> {
        Err(tenon_task::TaskError::Policy(self.0.clone()))
    }
    fn name(&self) -> String {
        "broken".into()
    }
}
