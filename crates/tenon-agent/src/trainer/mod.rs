//! The training loop, read top to bottom as cleanrl's `dqn.py`: act epsilon-greedily (eq. 11),
//! log the experience, store it, learn from n-step batches after the warm-up, copy the target
//! network every 1000 steps, evaluate greedily now and then and keep the best checkpoint.
//!
//! Robot time is precious, so nothing is ever lost:
//! - every reset and step goes to the append-only experience log before anything uses it;
//! - the step counter behind epsilon lives in the checkpoint, with the RNG states, the optimizer
//!   and the episode in progress;
//! - a stop (SIGINT, or the step budget) saves a checkpoint; [`TrainerBuilder::resume`] then goes on
//!   bit for bit as if never stopped. On the simulator an episode depends on its seed alone, so
//!   an episode interrupted mid-way is rebuilt by resetting with its seed and replaying its
//!   logged actions, each observation checked against the log;
//! - after a crash, the experience logged since the last checkpoint is added to the replay
//!   buffer and counted (only the gradient steps since that checkpoint are redone).
//!
//! Run folder: `config.toml` (the resolved configuration, written before step 0),
//! `experience.log`, `checkpoint.ckpt`, `best.ckpt`, `metrics.csv`, `events.out.tfevents.*`.
//!
//! The loop's parts, one module each:
//! - `build`: [`TrainerBuilder`], every way a run begins (new, warm, resumed; on the simulator
//!   or a cell), its configuration validated once;
//! - `config`: [`TrainConfig`], its presets and validation;
//! - `state`: what a checkpoint holds ([`CheckpointMeta`], [`Counters`]) and the run's id;
//! - `step`: one environment step in named phases (begin the episode, choose the action, act
//!   and log, close the episode; then learn, copy the target, evaluate, checkpoint);
//! - `evaluate`: the periodic greedy evaluation, through [`tenon_task::eval`] like
//!   `tenon eval`;
//! - `resume`: the saved run read and checked, and the repairs of a resume;
//! - `warm`: [`WarmStart`], a new run from another run's weights (`tenon train --init`).
//!
//! The trainer is generic over the cell (the simulator by default, or a robot) and over the
//! learner ([`QLearner`]; tenon's own CPU learner by default, burn's with `--device flex`).

mod build;
mod config;
mod evaluate;
mod resume;
mod state;
mod step;
mod warm;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use tenon_core::Rng;
use tenon_task::cell::{Cell, SimCellConfig};
use tenon_task::env::{EnvConfig, StartMode};
use tenon_task::{Observation, PegInHoleEnv, SimCell, SpiralPolicy, TaskError};

use crate::backend::Learner;
use crate::checkpoint;
use crate::error::AgentError;
use crate::explog::ExperienceLog;
use crate::learner::QLearner;
use crate::metrics::MetricsSink;
use crate::replay::{Experience, ReplayBuffer};

pub use crate::learner::greedy;
pub use build::TrainerBuilder;
pub use config::{DemoPolicy, EpsilonConfig, TrainConfig};
pub use evaluate::Greedy;
pub use state::{CheckpointMeta, Counters, EpisodeProgress, EvalSummary, run_id};
pub use warm::{InitSource, WarmStart};

/// Why [`Trainer::run`] returned.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stop {
    /// The step budget is spent.
    Finished,
    /// The stop flag was raised (SIGINT); a checkpoint was saved.
    Interrupted,
}

/// What the progress display shows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Progress {
    /// Environment steps.
    pub env_steps: u64,
    /// Of the budget.
    pub total_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Success rate over the last 20 episodes.
    pub success_rate: f64,
    /// Epsilon now.
    pub epsilon: f64,
    /// Latest loss.
    pub loss: f64,
    /// Environment steps per second in this process.
    pub steps_per_s: f64,
}

/// The trainer, on the simulator (the default) or on any other cell (a UR robot).
///
/// On a cell whose episodes cannot be replayed ([`Cell::replays_episodes`] false, a robot), a
/// resume cuts the episode that was in progress, as after a crash, instead of rebuilding it;
/// and without an evaluation environment the periodic greedy evaluation is skipped (robot time
/// is better spent training; evaluate the checkpoint afterwards).
pub struct Trainer<C: Cell = SimCell, L: QLearner = Learner> {
    cfg: TrainConfig,
    dir: PathBuf,
    env: PegInHoleEnv<C>,
    eval_env: Option<PegInHoleEnv<C>>,
    learner: L,
    replay: ReplayBuffer,
    log: ExperienceLog,
    metrics: MetricsSink,
    counters: Counters,
    explore_rng: Rng,
    sample_rng: Rng,
    episode_rng: Rng,
    episode: Option<EpisodeProgress>,
    /// The open episode's latest observation as the task gives it (for the demo policy).
    task_obs: Option<Observation>,
    demo_policy: SpiralPolicy,
    best: Option<EvalSummary>,
    last_loss: f64,
    started: Instant,
    steps_at_start: u64,
    run_id: u64,
    /// The stop flag of [`Trainer::run`], polled between gradient updates and evaluation
    /// steps so Ctrl-C is seen within one update.
    stop: Option<Arc<AtomicBool>>,
    /// When the last checkpoint was written (for the cell's time-based cadence).
    last_save: Instant,
    /// Whether a step's updates may run beside the next step's move (`step`'s module doc).
    overlap: bool,
    /// Moves that ran beside gradient updates in this process.
    overlapped_steps: u64,
    /// Sees every reset and step this process makes (a recording); `None` builds no view.
    on_step: Option<OnStepBox>,
    /// The Q-values of the step's greedy action, kept only for `on_step`.
    last_values: Option<Vec<f32>>,
}

/// What [`Trainer::set_on_step`] takes.
pub type OnStepBox = Box<dyn FnMut(&tenon_task::eval::StepView<'_>) + Send>;

/// The parts of a trainer that a new run and a resumed one build differently.
struct Parts<C: Cell, L> {
    env: PegInHoleEnv<C>,
    eval_env: Option<PegInHoleEnv<C>>,
    learner: L,
    replay: ReplayBuffer,
    log: ExperienceLog,
    task_obs: Option<Observation>,
    demo_policy: SpiralPolicy,
}

impl<C: Cell, L: QLearner> std::fmt::Debug for Trainer<C, L> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("dir", &self.dir)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// On a robot, a checkpoint at least this often, environment steps.
pub const CELL_CHECKPOINT_STEPS: u64 = 200;
/// On a robot, a checkpoint at least this often, seconds.
pub const CELL_CHECKPOINT_S: f64 = 60.0;

pub(crate) const CHECKPOINT: &str = "checkpoint.ckpt";
pub(crate) const BEST: &str = "best.ckpt";
pub(crate) const LOG: &str = "experience.log";
pub(crate) const CONFIG: &str = "config.toml";

/// A log larger than this holds records (one reset record is 10 kB), so its run is not
/// stepless, and it is not read whole to find that out.
const STEPLESS_LOG_MAX_BYTES: u64 = 64 << 10;

/// Whether `dir` holds a run that never took a step: an experience log without a record (a
/// run killed in its first milliseconds leaves one, perhaps with `config.toml`), no
/// `best.ckpt`, and no checkpoint or one at step 0. Such a run has no experience to lose.
pub(crate) fn is_stepless_run(dir: &Path) -> bool {
    let log = dir.join(LOG);
    if !std::fs::symlink_metadata(&log).is_ok_and(|m| m.is_file())
        || std::fs::symlink_metadata(dir.join(BEST)).is_ok()
    {
        return false;
    }
    if std::fs::metadata(&log).map_or(true, |m| m.len() > STEPLESS_LOG_MAX_BYTES) {
        return false;
    }
    let Ok(contents) = ExperienceLog::read(&log) else {
        return false;
    };
    if !contents.records.is_empty() {
        return false;
    }
    let ckpt = dir.join(CHECKPOINT);
    match std::fs::symlink_metadata(&ckpt) {
        Err(_) => true,
        Ok(_) => checkpoint::load::<CheckpointMeta>(&ckpt)
            .is_ok_and(|(m, _)| m.counters.env_steps == 0 && m.log_records == 0),
    }
}

/// Clears a run that never took a step out of `dir`, so that a new run starts there in place
/// (there is nothing in it to resume, and nothing lost).
fn clear_stepless_run(dir: &Path) -> Result<(), AgentError> {
    if !is_stepless_run(dir) {
        return Ok(());
    }
    tracing::warn!(
        "{} holds a run that never took a step; starting the new run in its place",
        dir.display()
    );
    for f in [LOG, CHECKPOINT, CONFIG] {
        match std::fs::remove_file(dir.join(f)) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(AgentError::io(
                    format!("clearing {}", dir.join(f).display()),
                    e,
                ));
            }
            _ => {}
        }
    }
    Ok(())
}

/// Refuses a sighted teacher that would act on a cell without a calibrated camera: it would
/// search blind, and the run would not be what its configuration says.
fn check_teacher_sees<C: Cell>(cfg: &TrainConfig, cell: &C) -> Result<(), AgentError> {
    if cfg.teacher_acts() && cfg.demo_policy == DemoPolicy::Sighted && cell.crop_rays().is_none() {
        return Err(AgentError::Config(
            "demo_policy = \"sighted\" needs the cell's camera and its calibration (the \
             rays of the crop's pixels in the TCP frame), and this cell gives none: set \
             demo_policy = \"spiral\", or demo_episodes = 0, teacher_step_fraction = 0 and \
             teacher_labels = false"
                .into(),
        ));
    }
    Ok(())
}

/// `init` records a warm start ([`TrainerBuilder::warm`]); a configuration that sets it by
/// hand would claim weights the run does not have.
pub(super) fn refuse_hand_set_init(cfg: &TrainConfig) -> Result<(), AgentError> {
    match &cfg.init {
        None => Ok(()),
        Some(_) => Err(AgentError::Config(
            "`init` records where a warm start's weights came from; it is written by \
             `tenon train --init CKPT`, not set in a configuration"
                .into(),
        )),
    }
}

pub(crate) fn make_envs(
    cfg: &TrainConfig,
) -> Result<(PegInHoleEnv<SimCell>, PegInHoleEnv<SimCell>), AgentError> {
    let mut cell = SimCellConfig::default();
    if !cfg.cell.is_empty() {
        // The same merge and checks as an evaluation's shift file (`tenon eval --shift`).
        cell = tenon_task::shift::Shift::apply_table(&cfg.cell, &cfg.env, &cell, None)?.cell;
    }
    cell.sim.geometry.shape = cfg.peg_shape;
    let env = PegInHoleEnv::simulated(cfg.env.clone(), &cell, cfg.seed)?;
    let eval_cfg = EnvConfig {
        start_mode: StartMode::Random,
        ..cfg.env.clone()
    };
    let eval_env = PegInHoleEnv::simulated(eval_cfg, &cell, cfg.seed ^ 0x5eed)?;
    Ok((env, eval_env))
}

impl<C: Cell, L: QLearner> Trainer<C, L>
where
    TaskError: From<C::Error>,
{
    /// Starts a new run in `dir` with `learner` on the given environments (`eval_env`: where
    /// the periodic greedy evaluation runs; `None` skips it), `cfg` validated by the
    /// [`TrainerBuilder`].
    pub(super) fn create_checked(
        dir: &Path,
        cfg: TrainConfig,
        learner: L,
        env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Self, AgentError> {
        check_teacher_sees(&cfg, env.cell())?;
        std::fs::create_dir_all(dir)
            .map_err(|e| AgentError::io(format!("creating {}", dir.display()), e))?;
        clear_stepless_run(dir)?;
        if let Some(f) = [LOG, CHECKPOINT, CONFIG, BEST]
            .iter()
            .find(|f| std::fs::symlink_metadata(dir.join(f)).is_ok())
        {
            return Err(AgentError::Config(format!(
                "{} already holds a run's {f}; resume it with --resume, or pick another folder",
                dir.display()
            )));
        }
        let id = run_id(&cfg)?;
        let toml = toml::to_string_pretty(&cfg).map_err(|e| {
            AgentError::because("invalid agent configuration: writing the configuration", e)
        })?;
        let replay = ReplayBuffer::new(cfg.replay)?;
        let log = ExperienceLog::create(&dir.join(LOG), id)?;
        checkpoint::write_atomic(&dir.join(CONFIG), toml.as_bytes())?;
        let demo_policy = cfg.demo_policy.teacher(env.geometry().action.z_peg_m);
        let meta = CheckpointMeta {
            explore_rng: Rng::derive(cfg.seed, "explore"),
            sample_rng: Rng::derive(cfg.seed, "replay-sample"),
            episode_rng: Rng::derive(cfg.seed, "episode-seeds"),
            config: cfg,
            counters: Counters::default(),
            log_records: 0,
            episode: None,
            best: None,
            run_id: id,
            log_digest: None,
        };
        let parts = Parts {
            env,
            eval_env,
            learner,
            replay,
            log,
            task_obs: None,
            demo_policy,
        };
        let mut t = Self::assemble(dir, meta, parts)?;
        // A checkpoint at step 0: a run killed before its first periodic checkpoint resumes
        // from here, keeping every step it logged.
        t.save()?;
        Ok(t)
    }

    /// The trainer of the run in `dir` at the state `meta` (a fresh run's, or a checkpoint's
    /// with the counters and open episode as the log left them).
    fn assemble(dir: &Path, meta: CheckpointMeta, parts: Parts<C, L>) -> Result<Self, AgentError> {
        let metrics = MetricsSink::open(dir)?;
        let Parts {
            env,
            eval_env,
            learner,
            replay,
            log,
            task_obs,
            demo_policy,
        } = parts;
        Ok(Self {
            cfg: meta.config,
            dir: dir.to_owned(),
            env,
            eval_env,
            learner,
            replay,
            log,
            metrics,
            steps_at_start: meta.counters.env_steps,
            counters: meta.counters,
            explore_rng: meta.explore_rng,
            task_obs,
            demo_policy,
            sample_rng: meta.sample_rng,
            episode_rng: meta.episode_rng,
            episode: meta.episode,
            best: meta.best,
            last_loss: f64::NAN,
            started: Instant::now(),
            run_id: meta.run_id,
            stop: None,
            last_save: Instant::now(),
            overlap: true,
            overlapped_steps: 0,
            on_step: None,
            last_values: None,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// The counters.
    pub fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The learner.
    pub fn learner(&self) -> &L {
        &self.learner
    }

    /// The best evaluation so far.
    pub fn best(&self) -> Option<EvalSummary> {
        self.best
    }

    fn meta(&self) -> CheckpointMeta {
        CheckpointMeta {
            config: self.cfg.clone(),
            counters: self.counters.clone(),
            explore_rng: self.explore_rng.clone(),
            sample_rng: self.sample_rng.clone(),
            episode_rng: self.episode_rng.clone(),
            log_records: self.log.records(),
            episode: self.episode.clone(),
            best: self.best,
            run_id: self.run_id,
            log_digest: Some(self.log.digest()),
        }
    }

    /// Syncs the log and writes the checkpoint (atomically).
    pub fn save(&mut self) -> Result<(), AgentError> {
        self.log.sync()?;
        let state = self.learner.export()?;
        checkpoint::save(&self.dir.join(CHECKPOINT), &self.meta(), &state)?;
        self.last_save = Instant::now();
        self.metrics.flush()
    }

    fn record(&mut self, r: &Experience) -> Result<(), AgentError> {
        // The log first: experience is never lost, even if what follows fails.
        self.log.append(r)?;
        self.replay.push(r)
    }

    /// What the progress display shows now.
    pub fn progress(&self) -> Progress {
        let recent = &self.counters.recent;
        let success_rate = if recent.is_empty() {
            0.0
        } else {
            recent.iter().filter(|s| **s).count() as f64 / recent.len() as f64
        };
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        let steps_per_s = (self.counters.env_steps - self.steps_at_start) as f64 / secs;
        Progress {
            env_steps: self.counters.env_steps,
            total_steps: self.cfg.total_steps,
            episodes: self.counters.episodes,
            success_rate,
            epsilon: self.cfg.epsilon.at(self.counters.env_steps),
            loss: self.last_loss,
            steps_per_s,
        }
    }

    /// Whether a step's gradient updates may run beside the next step's move, on the other
    /// core (on by default). Either way the run is the same bits; off, every step waits for
    /// its updates (for profiling, or to compare).
    pub fn set_overlap(&mut self, on: bool) {
        self.overlap = on;
    }

    /// Calls `f` after every reset and every step this process makes, with what the step
    /// chose by (a recording: `tenon train --rerun`). It changes nothing the run does.
    pub fn set_on_step(&mut self, f: OnStepBox) {
        self.on_step = Some(f);
    }

    /// Takes back what [`Trainer::set_on_step`] gave.
    pub fn take_on_step(&mut self) -> Option<OnStepBox> {
        self.on_step.take()
    }

    /// How many moves ran beside gradient updates in this process (not kept by checkpoints).
    pub fn overlapped_steps(&self) -> u64 {
        self.overlapped_steps
    }

    /// Trains until the budget is spent or `stop` is raised; either way a checkpoint is saved.
    /// `on_progress` is called about every 200 steps.
    pub fn run(
        &mut self,
        stop: &Arc<AtomicBool>,
        mut on_progress: impl FnMut(&Progress),
    ) -> Result<Stop, AgentError> {
        self.stop = Some(stop.clone());
        loop {
            if stop.load(Ordering::Relaxed) {
                self.save()?;
                return Ok(Stop::Interrupted);
            }
            if self.counters.unfinished.is_some() {
                // A phase that a stop cut short (in this process or before a resume).
                self.finish_step()?;
                continue;
            }
            if self.counters.env_steps >= self.cfg.total_steps {
                break;
            }
            // A step may make two (an overlapped one): report on crossing every 200th.
            let before = self.counters.env_steps;
            match self.step() {
                Ok(()) => {}
                // A robot cell stops its move on the same flag (stopL) and fails the step;
                // nothing of it was logged, and a resume on a robot cuts that episode.
                Err(e) if stop.load(Ordering::Relaxed) => {
                    tracing::warn!(
                        "the step in progress was stopped: {}",
                        tenon_core::error::chain(&e)
                    );
                    self.save()?;
                    return Ok(Stop::Interrupted);
                }
                Err(e) => return Err(e),
            }
            if self.counters.env_steps / 200 != before / 200 {
                on_progress(&self.progress());
            }
        }
        self.save()?;
        on_progress(&self.progress());
        Ok(Stop::Finished)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::Loss;
    use step::zeta_duration;
    use tenon_core::Rng;

    #[test]
    fn epsilon_follows_eq_11() {
        let e = TrainConfig::paper().epsilon;
        assert!((e.at(0) - 1.0).abs() < 1e-12);
        assert!((e.at(15_000) - 0.55).abs() < 1e-12);
        assert!((e.at(30_000) - 0.1).abs() < 1e-12);
        assert!((e.at(90_000) - 0.1).abs() < 1e-12);
    }

    #[test]
    fn the_paper_preset_is_table_1() {
        let c = TrainConfig::paper();
        assert_eq!(c.replay.n_step, 4);
        assert!((c.replay.gamma - 0.95).abs() < 1e-12);
        assert!((c.learner.nadam.learning_rate - 1e-4).abs() < 1e-18);
        assert_eq!(c.batch_size, 32);
        assert_eq!(c.replay.capacity, 100_000);
        assert_eq!(c.target_update_steps, 1000);
        assert_eq!(c.learner.loss, Loss::HalfSquared);
        assert!(!c.learner.double_dqn);
        c.validate().unwrap_or_else(|e| panic!("{e}"));
        TrainConfig::fast()
            .validate()
            .unwrap_or_else(|e| panic!("{e}"));
        let v = TrainConfig::versatile();
        v.validate().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(v.env.randomization.pegs.len(), 5);
        assert_eq!(TrainConfig::preset("versatile").ok(), Some(v));
    }

    #[test]
    fn no_preset_uses_privileged_state() {
        let b = TrainConfig::blind();
        b.validate().unwrap_or_else(|e| panic!("{e}"));
        assert!(!b.uses_privileged_teacher());
        assert_eq!(b.demo_policy, DemoPolicy::Spiral);
        assert!(b.teacher_step_fraction == 0.0 && b.demo_episodes > 0);
        // Its only departures from `fast` are the teacher's.
        let f = TrainConfig::fast();
        assert_eq!(
            (b.learner.clone(), b.env.clone()),
            (f.learner.clone(), f.env.clone())
        );
        assert_eq!(TrainConfig::preset("blind").ok(), Some(b));
        // `fast` and `versatile` learn from the sighted search; the guided one is opt-in.
        for p in ["paper", "fast", "versatile", "blind"] {
            let c = TrainConfig::preset(p).unwrap_or_else(|e| panic!("{e}"));
            assert!(!c.uses_privileged_teacher(), "{p}");
            assert_ne!(c.demo_policy, DemoPolicy::Guided, "{p}");
        }
        assert_eq!(f.demo_policy, DemoPolicy::Sighted);
        assert_eq!(TrainConfig::versatile().demo_policy, DemoPolicy::Sighted);
        let told = f
            .with_overrides("demo_policy = \"guided\"")
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(told.uses_privileged_teacher());
    }

    #[test]
    fn a_config_file_overrides_only_what_it_names() {
        let c = TrainConfig::paper()
            .with_overrides("total_steps = 123\n[replay]\ncapacity = 500\n")
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c.total_steps, 123);
        assert_eq!(c.replay.capacity, 500);
        assert_eq!(c.replay.n_step, 4);
        assert_eq!(c.learner, TrainConfig::paper().learner);
        let err = TrainConfig::paper()
            .with_overrides("[replay]\ncapacty = 5\n")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains("capacty"), "{err}");
        assert!(
            TrainConfig::paper()
                .with_overrides("batch_size = 0")
                .is_err()
        );
        assert!(TrainConfig::paper().with_overrides("not toml [").is_err());
    }

    #[test]
    fn ez_greedy_durations_follow_the_zeta_law() {
        let mut rng = Rng::seed_from_u64(1);
        let draws: Vec<u32> = (0..20_000)
            .map(|_| zeta_duration(2.0, 100, &mut rng))
            .collect();
        assert!(draws.iter().all(|n| (1..=100).contains(n)));
        let frac = |k: u32| draws.iter().filter(|n| **n == k).count() as f64 / 20_000.0;
        // P(1) = 1 / H(100, 2) = 1 / 1.6350 = 0.6116, P(2) = P(1) / 4.
        assert!((frac(1) - 0.6116).abs() < 0.015, "{}", frac(1));
        assert!((frac(2) - 0.1529).abs() < 0.01, "{}", frac(2));
    }

    #[test]
    fn training_can_run_on_the_rectangular_peg() {
        let c = TrainConfig::fast()
            .with_overrides("peg_shape = \"rectangular\"")
            .unwrap_or_else(|e| panic!("{e}"));
        let (env, eval_env) = make_envs(&c).unwrap_or_else(|e| panic!("{e}"));
        assert!(
            env.geometry().symmetry == tenon_core::PegSymmetry::Turns(2)
                && eval_env.geometry().symmetry == tenon_core::PegSymmetry::Turns(2)
        );
        let (env, _) = make_envs(&TrainConfig::fast()).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(env.geometry().symmetry, tenon_core::PegSymmetry::Round);
        assert!(
            TrainConfig::fast()
                .with_overrides("peg_shape = \"oval\"")
                .is_err()
        );
    }

    #[test]
    fn training_runs_on_the_cell_its_configuration_names() {
        use tenon_task::Cell;
        let origin = |c: &TrainConfig| {
            let (env, eval_env) = make_envs(c).unwrap_or_else(|e| panic!("{e}"));
            let rays = |e: &PegInHoleEnv<SimCell>| {
                e.cell()
                    .crop_rays()
                    .map(|r| r.origin_in_tcp())
                    .unwrap_or_else(|| panic!("no camera"))
            };
            // The evaluation runs on the same cell as the training.
            assert_eq!(rays(&env), rays(&eval_env));
            rays(&env)
        };
        let plain = TrainConfig::fast();
        let moved = plain
            .with_overrides("[cell.camera]\nposition_in_tcp_mm = [5.0, -60.0, 5.0]\n")
            .unwrap_or_else(|e| panic!("{e}"));
        moved.validate().unwrap_or_else(|e| panic!("{e}"));
        let (a, b) = (origin(&plain), origin(&moved));
        assert!(
            (a[0] - 0.0).abs() < 1e-12 && (b[0] - 5e-3).abs() < 1e-12,
            "{a:?} {b:?}"
        );
        // It is kept in the configuration a run writes, and read back the same.
        let text = toml::to_string_pretty(&moved).unwrap_or_else(|e| panic!("{e}"));
        let back: TrainConfig = toml::from_str(&text).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(back, moved);
        // The default cell writes nothing, as before `cell` existed.
        let text = toml::to_string_pretty(&plain).unwrap_or_else(|e| panic!("{e}"));
        assert!(!text.contains("[cell"), "{text}");
        // A section that is not the cell's, and a bad value, are refused.
        let err = plain
            .with_overrides("[cell.env]\nmax_steps = 3\n")
            .unwrap_err();
        assert!(tenon_core::error::chain(&err).contains("[env]"), "{err}");
        let c = plain
            .with_overrides("[cell.sim.contact]\nfriction = -1.0\n")
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(make_envs(&c).is_err());
    }

    #[test]
    fn greedy_takes_the_first_maximum() {
        let mut q = vec![0.0_f32; 33];
        q[5] = 2.0;
        q[9] = 2.0;
        assert_eq!(greedy(&q).index(), 5);
    }

    #[test]
    fn bad_configurations_are_refused() {
        let mut c = TrainConfig::fast();
        c.epsilon.end = 0.5;
        c.epsilon.start = 0.2;
        assert!(c.validate().is_err());
        let mut c = TrainConfig::fast();
        c.batch_size = 0;
        assert!(c.validate().is_err());
        assert!(TrainConfig::preset("nope").is_err());
        for bad in [
            "teacher_step_fraction = 1.5",
            "teacher_step_fraction = -0.1",
        ] {
            let err = TrainConfig::fast()
                .with_overrides(bad)
                .map(|_| ())
                .unwrap_err()
                .to_string();
            assert!(err.contains("teacher_step_fraction"), "{err}");
        }
        let err = TrainConfig::fast()
            .with_overrides("demo_policy = \"oracle\"")
            .map(|_| ())
            .unwrap_err()
            .to_string();
        assert!(err.contains("oracle"), "{err}");
    }

    #[test]
    fn nonsense_in_a_config_file_is_refused_before_the_run_starts() {
        // Issue 17 item 11: each of these was accepted, or failed only after the run began.
        for (bad, field) in [
            ("[learner]\ndemo_loss_weight = nan", "demo_loss_weight"),
            ("gradient_steps = 0", "gradient_steps"),
            ("eval_episodes = 0", "eval_episodes"),
            ("[replay]\ncapacity = 100000000000", "replay.capacity"),
            ("[replay]\nn_step = 1000000", "replay.n_step"),
            ("[env]\naasm_angles_deg = []", "aasm_angles_deg"),
            ("total_steps = 0", "total_steps"),
            ("[env]\nstep_reward = nan", "step_reward"),
            ("[learner.nadam]\nlearning_rate = 1e30", "learning_rate"),
            ("batch_size = 100000", "batch_size"),
            (
                "[learner.network]\nimage_features = 100000000",
                "image_features",
            ),
            ("[env]\nstart_height_mm = 30.0", "success_depth_mm"),
        ] {
            let err = TrainConfig::fast()
                .with_overrides(bad)
                .map(|_| ())
                .unwrap_err();
            let err = tenon_core::error::chain(&err);
            assert!(err.contains(field), "{bad}: {err}");
        }
        // No evaluation: eval_episodes is not used and not checked.
        TrainConfig::fast()
            .with_overrides("eval_every_steps = 0\neval_episodes = 0")
            .unwrap_or_else(|e| panic!("{e}"));
    }

    /// A configuration written before the teacher settings existed still reads, with the
    /// blind spiral and no teacher steps: old runs resume as they were.
    #[test]
    fn configurations_without_the_teacher_settings_keep_their_meaning() {
        let mut table =
            toml::Table::try_from(TrainConfig::paper()).unwrap_or_else(|e| panic!("{e}"));
        table.remove("demo_policy");
        table.remove("teacher_step_fraction");
        let c: TrainConfig = table.try_into().unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(c, TrainConfig::paper());
        let fast = TrainConfig::fast();
        assert_eq!(fast.demo_policy, DemoPolicy::Sighted);
        assert!((fast.teacher_step_fraction - 0.25).abs() < 1e-12);
    }
}
