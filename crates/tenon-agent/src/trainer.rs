//! The training loop, read top to bottom as cleanrl's `dqn.py`: act epsilon-greedily (eq. 11),
//! log the experience, store it, learn from n-step batches after the warm-up, copy the target
//! network every 1000 steps, evaluate greedily now and then and keep the best checkpoint.
//!
//! Robot time is precious, so nothing is ever lost:
//! - every reset and step goes to the append-only experience log before anything uses it;
//! - the step counter behind epsilon lives in the checkpoint, with the RNG states, the optimizer
//!   and the episode in progress;
//! - a stop (SIGINT, or the step budget) saves a checkpoint; [`Trainer::resume`] then goes on
//!   bit for bit as if never stopped. On the simulator an episode depends on its seed alone, so
//!   an episode interrupted mid-way is rebuilt by resetting with its seed and replaying its
//!   logged actions, each observation checked against the log;
//! - after a crash, the experience logged since the last checkpoint is added to the replay
//!   buffer and counted (only the gradient steps since that checkpoint are redone).
//!
//! Run folder: `config.toml` (the resolved configuration, written before step 0),
//! `experience.log`, `checkpoint.ckpt`, `best.ckpt`, `metrics.csv`, `events.out.tfevents.*`.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

use serde::{Deserialize, Serialize};
use tenon_core::geometry::ShapeKind;
use tenon_core::{Action, NUM_ACTIONS, Rng};
use tenon_task::cell::Cell;
use tenon_task::cell::SimCellConfig;
use tenon_task::env::{EnvConfig, StartMode};
use tenon_task::{Observation, PegInHoleEnv, Policy, SimCell, SpiralPolicy, TaskError};

use crate::checkpoint;
use crate::error::AgentError;
use crate::explog::ExperienceLog;
use crate::learner::{BurnLearner, LearnerConfig, Loss, QLearner};
use crate::metrics::MetricsSink;
use crate::nadam::NadamConfig;
use crate::network::NetworkConfig;
use crate::replay::{Experience, ReplayBuffer, ReplayConfig, StoredObs};
use burn::tensor::Device;
use tenon_core::check::{Limit, check_all};

/// Epsilon of eq. 11: `max(end, end + (start - end) (1 - steps / decay_steps))`.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EpsilonConfig {
    /// At step 0. Paper 1.0.
    pub start: f64,
    /// The floor. Paper 0.1.
    pub end: f64,
    /// Steps of the linear decay. Paper 30 000.
    pub decay_steps: u64,
}

impl EpsilonConfig {
    /// Epsilon after `steps` environment steps.
    pub fn at(&self, steps: u64) -> f64 {
        #[allow(clippy::cast_precision_loss)]
        let frac = steps as f64 / self.decay_steps.max(1) as f64;
        (self.end + (self.start - self.end) * (1.0 - frac)).max(self.end)
    }
}

/// The teacher of the demonstration episodes ([`TrainConfig::demo_policy`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum DemoPolicy {
    /// The blind spiral search, centred where it starts.
    #[default]
    Spiral,
    /// The spiral search told where the hole is: over it first, then down.
    Guided,
}

impl DemoPolicy {
    /// The teacher, for a tool whose TCP is `plate_tcp_height_m` above the plate when the
    /// peg touches it.
    fn teacher(self, plate_tcp_height_m: f64) -> SpiralPolicy {
        match self {
            DemoPolicy::Spiral => SpiralPolicy::with_plate_height(plate_tcp_height_m),
            DemoPolicy::Guided => SpiralPolicy::guided(plate_tcp_height_m),
        }
    }
}

/// Everything a training run is; written resolved into the run folder and the checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this started from (`paper` or `fast`), for the record.
    pub preset: String,
    /// Seed of everything random: network init, exploration, sampling, episodes.
    pub seed: u64,
    /// Environment steps to train for.
    pub total_steps: u64,
    /// Steps of pure experience before the first update (the warm-up).
    pub learning_starts: u64,
    /// Batch size. Paper 32.
    pub batch_size: usize,
    /// Environment steps between gradient phases.
    pub train_every: u64,
    /// Gradient steps per phase; with `train_every` the update-to-data ratio.
    pub gradient_steps: u32,
    /// Environment steps between target-network copies. Paper 1000.
    pub target_update_steps: u64,
    /// Training episodes are cut after this many steps, as a time limit (truncated, so the
    /// return bootstraps through it); 0 leaves only the environment's own limit (`Step_max`,
    /// which also scales `r_suc`, stays as configured in `env`).
    pub train_max_steps: u32,
    /// Episodes of the spiral-search baseline run first, through the same environment and
    /// TCS, their experience logged and replayed like the agent's own (a scripted search is
    /// what a cell's integrator would run anyway). 0 in the paper.
    pub demo_episodes: u32,
    /// Who runs the demonstration episodes: `spiral`, the blind spiral search (the default),
    /// or `guided`, the spiral search told where the taught hole centre is
    /// ([`SpiralPolicy::guided`]: exact in the simulator; on a robot, the integrator's taught
    /// hole pose). The agent sees neither; it learns from the moves they make.
    #[serde(default)]
    pub demo_policy: DemoPolicy,
    /// In the agent's own episodes, the fraction of steps on which the teacher
    /// (`demo_policy`) acts instead, its step marked as a demonstration for the large-margin
    /// loss: demonstrations on the states the agent itself reaches (as DAgger labels them),
    /// where the demonstration episodes alone show only the teacher's states. 0 (the default,
    /// and the paper) never.
    #[serde(default)]
    pub teacher_step_fraction: f64,
    /// Exploration.
    pub epsilon: EpsilonConfig,
    /// Temporally extended exploration (ez-greedy, Dabney et al. 2021): an exploring step
    /// repeats its random action for a duration drawn from a zeta distribution with this
    /// exponent (durations 1..=100), so random moves add up to millimetres instead of
    /// jittering in place. `None` is plain epsilon-greedy (the paper).
    pub explore_repeat_exponent: Option<f64>,
    /// Longest ez-greedy repeat, steps (longer walks carry the peg out of the 10 mm zone).
    pub explore_repeat_max: u32,
    /// Replay buffer and return horizon.
    pub replay: ReplayConfig,
    /// Network, optimizer, loss.
    pub learner: LearnerConfig,
    /// The task (start mode, truncation, TCS, randomisation).
    pub env: EnvConfig,
    /// The peg and hole of the simulated cell: `round` (the default; the paper's main task)
    /// or `rectangular` (table 4's second row).
    #[serde(default)]
    pub peg_shape: ShapeKind,
    /// Environment steps between checkpoints (and log syncs).
    pub checkpoint_every_steps: u64,
    /// Environment steps between greedy evaluations; 0 for none.
    pub eval_every_steps: u64,
    /// Episodes per greedy evaluation (random starts, as RT).
    pub eval_episodes: u32,
    /// Step limit of an evaluation episode (a greedy policy can stall).
    pub eval_max_steps: u32,
}

impl TrainConfig {
    /// Table 1 of the paper, exactly; never changes meaning. Random starts within 4 mm.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            seed: 0,
            total_steps: 60_000,
            learning_starts: 1_000,
            batch_size: 32,
            train_every: 1,
            gradient_steps: 1,
            target_update_steps: 1_000,
            train_max_steps: 0,
            explore_repeat_exponent: None,
            explore_repeat_max: 10,
            demo_episodes: 0,
            demo_policy: DemoPolicy::Spiral,
            teacher_step_fraction: 0.0,
            epsilon: EpsilonConfig {
                start: 1.0,
                end: 0.1,
                decay_steps: 30_000,
            },
            replay: ReplayConfig::default(),
            learner: LearnerConfig {
                network: NetworkConfig::paper(),
                nadam: NadamConfig::default(),
                double_dqn: false,
                loss: Loss::HalfSquared,
                demo_loss_weight: 0.0,
                demo_margin: 0.8,
            },
            env: EnvConfig {
                start_mode: StartMode::Random,
                ..EnvConfig::default()
            },
            peg_shape: ShapeKind::Round,
            checkpoint_every_steps: 5_000,
            eval_every_steps: 5_000,
            eval_episodes: 20,
            eval_max_steps: 300,
        }
    }

    /// What reaches the goal quickest on a 2-core CPU. Departures from `paper`, each measured
    /// or reasoned in the README: the smaller network of [`NetworkConfig::fast`] with inputs
    /// scaled to order one; Double DQN and the Huber loss (steadier targets); a learning rate
    /// of 2.5e-4; one gradient step every 2 environment steps; epsilon decayed over 10 000
    /// steps to 0.05; target copies every 500 steps; training episodes cut at 300 steps (a
    /// random walk's 5000-step episodes would spend the budget on a few episodes); the first
    /// 100 episodes run the spiral-search baseline, so that the replay holds successes from the
    /// start (epsilon-greedy alone found one success in 48 episodes, and none with ez-greedy),
    /// with DQfD's large-margin loss on them (weight 1, margin 0.8): on Q-learning alone the
    /// actions the demonstrations never took kept arbitrary values, and the greedy policy
    /// turned the wrist in free space. The teacher is the guided search (told where the hole
    /// is), whose moves the camera can explain, and it also takes a quarter of the steps of
    /// the agent's own episodes, marked as demonstrations: the blind spiral's demonstrations
    /// left the agent at 70.5% (RT) and 62% (FT).
    pub fn fast() -> Self {
        let mut c = Self::paper();
        c.preset = "fast".into();
        c.total_steps = 40_000;
        c.learning_starts = 1_000;
        c.train_every = 2;
        c.target_update_steps = 500;
        c.train_max_steps = 300;
        c.demo_episodes = 100;
        c.demo_policy = DemoPolicy::Guided;
        c.teacher_step_fraction = 0.25;
        c.epsilon.decay_steps = 10_000;
        c.epsilon.end = 0.05;
        c.learner = LearnerConfig {
            network: NetworkConfig::fast(),
            nadam: NadamConfig {
                learning_rate: 2.5e-4,
                ..NadamConfig::default()
            },
            double_dqn: true,
            loss: Loss::Huber,
            demo_loss_weight: 1.0,
            demo_margin: 0.8,
        };
        c.replay.capacity = 50_000;
        c.checkpoint_every_steps = 2_000;
        c.eval_every_steps = 2_500;
        c
    }

    /// The named preset.
    pub fn preset(name: &str) -> Result<Self, AgentError> {
        match name {
            "paper" => Ok(Self::paper()),
            "fast" => Ok(Self::fast()),
            other => Err(AgentError::Config(format!(
                "unknown preset {other:?}; the presets are paper and fast"
            ))),
        }
    }

    /// This configuration with the fields of the TOML text `overrides` replaced (tables merge
    /// key by key, so a file names only what it changes). Unknown keys are errors.
    pub fn with_overrides(&self, overrides: &str) -> Result<Self, AgentError> {
        fn merge(base: &mut toml::Table, over: toml::Table) {
            for (k, v) in over {
                match (base.get_mut(&k), v) {
                    (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
                    (_, v) => {
                        base.insert(k, v);
                    }
                }
            }
        }
        let over: toml::Table = toml::from_str(overrides)
            .map_err(|e| AgentError::Config(format!("reading the configuration: {e}")))?;
        let mut base = toml::Table::try_from(self)
            .map_err(|e| AgentError::Config(format!("encoding the preset: {e}")))?;
        merge(&mut base, over);
        let cfg: Self = base
            .try_into()
            .map_err(|e| AgentError::Config(format!("in the configuration: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// Checks every part.
    pub fn validate(&self) -> Result<(), AgentError> {
        self.replay.validate()?;
        self.learner.network.validate()?;
        self.learner.nadam.validate()?;
        self.env.validate()?;
        let (e, l) = (&self.epsilon, &self.learner);
        let count = |max: f64, why: &'static str| Limit::closed(1.0, max, "", why);
        let mut rows = vec![
            (
                "total_steps",
                self.total_steps as f64,
                count(1e9, "a run of at least one step"),
            ),
            (
                "learning_starts",
                self.learning_starts as f64,
                Limit::closed(0.0, 1e9, "steps", "a warm-up"),
            ),
            (
                "batch_size",
                self.batch_size as f64,
                count(4096.0, "a minibatch that fits in memory"),
            ),
            (
                "train_every",
                self.train_every as f64,
                count(1e6, "steps between gradient phases"),
            ),
            (
                "gradient_steps",
                f64::from(self.gradient_steps),
                count(1000.0, "updates per phase; 0 would never learn"),
            ),
            (
                "target_update_steps",
                self.target_update_steps as f64,
                count(1e7, "steps between target copies"),
            ),
            (
                "train_max_steps",
                f64::from(self.train_max_steps),
                Limit::closed(0.0, 1e6, "steps", "0 = the environment's own limit"),
            ),
            (
                "demo_episodes",
                f64::from(self.demo_episodes),
                Limit::closed(0.0, 1e6, "", "teacher episodes first"),
            ),
            (
                "teacher_step_fraction",
                self.teacher_step_fraction,
                Limit::closed(0.0, 1.0, "", "a fraction of the agent's steps"),
            ),
            (
                "epsilon.start",
                e.start,
                Limit::closed(0.0, 1.0, "", "a probability"),
            ),
            (
                "epsilon.end",
                e.end,
                Limit::closed(
                    0.0,
                    e.start.clamp(0.0, 1.0),
                    "",
                    "a probability no larger than epsilon.start",
                ),
            ),
            (
                "epsilon.decay_steps",
                e.decay_steps as f64,
                Limit::closed(0.0, 1e9, "steps", "the decay's length"),
            ),
            (
                "explore_repeat_max",
                f64::from(self.explore_repeat_max),
                count(1000.0, "steps one random action repeats"),
            ),
            (
                "checkpoint_every_steps",
                self.checkpoint_every_steps as f64,
                count(1e7, "steps between checkpoints"),
            ),
            (
                "eval_every_steps",
                self.eval_every_steps as f64,
                Limit::closed(0.0, 1e9, "steps", "0 = no evaluation"),
            ),
            (
                "eval_max_steps",
                f64::from(self.eval_max_steps),
                count(1e6, "an evaluation episode's limit"),
            ),
            (
                "learner.demo_loss_weight",
                l.demo_loss_weight,
                Limit::closed(0.0, 100.0, "", "the large-margin loss's weight"),
            ),
            (
                "learner.demo_margin",
                l.demo_margin,
                Limit::closed(0.0, 100.0, "", "the large-margin loss's margin"),
            ),
        ];
        if self.eval_every_steps > 0 {
            rows.push((
                "eval_episodes",
                f64::from(self.eval_episodes),
                count(
                    10_000.0,
                    "episodes per greedy evaluation (0 scores nothing)",
                ),
            ));
        }
        if let Some(mu) = self.explore_repeat_exponent {
            rows.push((
                "explore_repeat_exponent",
                mu,
                Limit::above(1.0, 100.0, "", "a zeta distribution's exponent"),
            ));
        }
        check_all(&rows).map_err(|e| AgentError::Config(e.to_string()))?;
        Ok(())
    }
}

/// Counters that survive every interruption.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Environment steps taken (epsilon's clock).
    pub env_steps: u64,
    /// Episodes finished.
    pub episodes: u64,
    /// Gradient steps taken.
    pub updates: u64,
    /// Successes among the last 20 finished episodes.
    pub recent: VecDeque<bool>,
    /// The random action being repeated and the steps of it left (ez-greedy).
    pub repeat: Option<(u8, u32)>,
    /// The latest step's work after the environment moved is not done: `Some(n)` gradient
    /// updates of its phase are left (then the target copy, evaluation and checkpoint that
    /// are due). Ctrl-C interrupts between two updates; a resume finishes the phase first,
    /// so it goes on bit for bit. `None` between steps.
    #[serde(default)]
    pub unfinished: Option<u32>,
}

/// The episode in progress.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpisodeProgress {
    /// Its seed.
    pub seed: u64,
    /// Steps taken in it.
    pub steps: u32,
    /// Reward so far.
    pub reward: f64,
    /// Index of its reset record in the experience log.
    pub log_start: u64,
    /// A demonstration (spiral-search) episode.
    pub demo: bool,
}

/// A greedy evaluation's outcome.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalSummary {
    /// Environment steps when it ran.
    pub at_step: u64,
    /// Success rate.
    pub success_rate: f64,
    /// Mean episode reward.
    pub mean_reward: f64,
    /// Mean steps of successful episodes (none without a success; JSON has no NaN).
    pub mean_success_steps: Option<f64>,
}

impl EvalSummary {
    fn better_than(&self, other: &Self) -> bool {
        (self.success_rate, self.mean_reward) > (other.success_rate, other.mean_reward)
    }
}

/// What a checkpoint holds besides the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct CheckpointMeta {
    /// The resolved configuration.
    pub config: TrainConfig,
    /// Counters.
    pub counters: Counters,
    /// Exploration draws.
    pub explore_rng: Rng,
    /// Replay sampling.
    pub sample_rng: Rng,
    /// Episode seeds.
    pub episode_rng: Rng,
    /// Records of the experience log the replay buffer holds (the log's length then).
    pub log_records: u64,
    /// The episode in progress.
    pub episode: Option<EpisodeProgress>,
    /// The best evaluation so far.
    pub best: Option<EvalSummary>,
    /// The run's id, as in its experience log's header ([`run_id`]); 0 in checkpoints from
    /// before it existed.
    #[serde(default)]
    pub run_id: u64,
    /// The digest of the `log_records` records this checkpoint covers
    /// ([`crate::explog::LogContents::digest`]); absent in checkpoints from before it existed.
    #[serde(default)]
    pub log_digest: Option<u32>,
}

/// The id of a run: a digest of its resolved configuration less the step budget (which a
/// resume may extend). Written into the experience log's header and every checkpoint, so a
/// checkpoint of another run (another preset, seed, network or task) is refused; a run with
/// the very same configuration on the simulator is the same run, bit for bit.
pub fn run_id(cfg: &TrainConfig) -> Result<u64, AgentError> {
    let mut c = cfg.clone();
    c.total_steps = 0;
    let text = toml::to_string(&c)
        .map_err(|e| AgentError::Config(format!("encoding the configuration: {e}")))?;
    let lo = crc32fast::hash(text.as_bytes());
    let hi = crc32fast::hash(format!("tenon run {text}").as_bytes());
    Ok((u64::from(hi) << 32) | u64::from(lo))
}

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
pub struct Trainer<C: Cell = SimCell> {
    cfg: TrainConfig,
    dir: PathBuf,
    env: PegInHoleEnv<C>,
    eval_env: Option<PegInHoleEnv<C>>,
    learner: BurnLearner,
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
}

/// The parts of a trainer that a new run and a resumed one build differently.
struct Parts<C: Cell> {
    env: PegInHoleEnv<C>,
    eval_env: Option<PegInHoleEnv<C>>,
    learner: BurnLearner,
    replay: ReplayBuffer,
    log: ExperienceLog,
    task_obs: Option<Observation>,
    demo_policy: SpiralPolicy,
}

impl<C: Cell> std::fmt::Debug for Trainer<C> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Trainer")
            .field("dir", &self.dir)
            .field("counters", &self.counters)
            .finish_non_exhaustive()
    }
}

/// A run's checkpoint, read once: its configuration tells how to build the environments to
/// resume it on ([`Trainer::resume_with`]).
#[derive(Debug)]
pub struct SavedRun {
    dir: PathBuf,
    meta: CheckpointMeta,
    state: crate::learner::LearnerState,
    config: TrainConfig,
}

impl SavedRun {
    /// Reads the checkpoint of the run in `dir`; `total_steps`, when given, replaces the
    /// budget (to train on).
    pub fn open(dir: &Path, total_steps: Option<u64>) -> Result<Self, AgentError> {
        let path = dir.join(CHECKPOINT);
        if !path.exists() && dir.join(LOG).exists() {
            return Err(AgentError::Checkpoint(format!(
                "{} has an experience log but no checkpoint.ckpt: the run stopped before its \
                 first checkpoint was written (tenon writes one at step 0 since this check \
                 exists); start a new run",
                dir.display()
            )));
        }
        let (meta, state): (CheckpointMeta, _) = checkpoint::load(&path)?;
        let mut config = meta.config.clone();
        if let Some(t) = total_steps {
            if t < meta.counters.env_steps {
                return Err(AgentError::Config(format!(
                    "--steps {t} is below the {} steps the run has taken: give the new total \
                     budget (more than {})",
                    meta.counters.env_steps, meta.counters.env_steps
                )));
            }
            config.total_steps = t;
        }
        config.validate()?;
        // The run's config.toml must say what the checkpoint does: an edit would be ignored
        // silently otherwise (the budget aside, which --steps changes).
        let on_disk = dir.join(CONFIG);
        let text = std::fs::read_to_string(&on_disk)
            .map_err(|e| AgentError::io(format!("reading {}", on_disk.display()), e))?;
        let mut written: TrainConfig = toml::from_str(&text)
            .map_err(|e| AgentError::Config(format!("{}: {e}", on_disk.display())))?;
        written.total_steps = meta.config.total_steps;
        if written != meta.config {
            return Err(AgentError::Config(format!(
                "{} differs from the configuration in the checkpoint: a resumed run goes on \
                 with the settings it was trained with. Undo the edit, or start a new run \
                 (tenon train --config) to change them",
                on_disk.display()
            )));
        }
        Ok(Self {
            dir: dir.to_owned(),
            meta,
            state,
            config,
        })
    }

    /// The run's resolved configuration, budget replaced.
    pub fn config(&self) -> &TrainConfig {
        &self.config
    }
}

/// On a robot, a checkpoint at least this often, environment steps.
pub const CELL_CHECKPOINT_STEPS: u64 = 200;
/// On a robot, a checkpoint at least this often, seconds.
pub const CELL_CHECKPOINT_S: f64 = 60.0;

const CHECKPOINT: &str = "checkpoint.ckpt";
const BEST: &str = "best.ckpt";
const LOG: &str = "experience.log";
const CONFIG: &str = "config.toml";

fn make_envs(
    cfg: &TrainConfig,
) -> Result<(PegInHoleEnv<SimCell>, PegInHoleEnv<SimCell>), AgentError> {
    let mut cell = SimCellConfig::default();
    cell.sim.geometry.shape = cfg.peg_shape;
    let env = PegInHoleEnv::simulated(cfg.env.clone(), &cell, cfg.seed)?;
    let eval_cfg = EnvConfig {
        start_mode: StartMode::Random,
        ..cfg.env.clone()
    };
    let eval_env = PegInHoleEnv::simulated(eval_cfg, &cell, cfg.seed ^ 0x5eed)?;
    Ok((env, eval_env))
}

/// A duration in `1..=max` with `P(n)` proportional to `n^-mu`, by inverse transform.
fn zeta_duration(mu: f64, max: u32, rng: &mut Rng) -> u32 {
    let weight = |n: u32| f64::from(n).powf(-mu);
    let total: f64 = (1..=max).map(weight).sum();
    let mut u = rng.uniform() * total;
    for n in 1..=max {
        u -= weight(n);
        if u <= 0.0 {
            return n;
        }
    }
    max
}

/// The greedy action of Q values (the first of equal maxima).
pub fn greedy(q: &[f32]) -> usize {
    let mut best = 0;
    for (i, v) in q.iter().enumerate().take(NUM_ACTIONS) {
        if *v > q[best] {
            best = i;
        }
    }
    best
}

impl Trainer<SimCell> {
    /// Starts a new run in `dir` (created; an error if it already holds a run), on burn-flex.
    pub fn create(dir: &Path, cfg: TrainConfig) -> Result<Self, AgentError> {
        Self::create_on(dir, cfg, Device::flex())
    }

    /// [`Trainer::create`] with the networks on `device` (see [`crate::learner::device_by_name`]). Results
    /// are bit-exact per device, not across devices.
    pub fn create_on(dir: &Path, cfg: TrainConfig, device: Device) -> Result<Self, AgentError> {
        cfg.validate()?;
        let (env, eval_env) = make_envs(&cfg)?;
        Self::create_with(dir, cfg, device, env, Some(eval_env))
    }

    /// Resumes the run in `dir` from its checkpoint and experience log. `total_steps`, when
    /// given, replaces the budget (to train on).
    pub fn resume(dir: &Path, total_steps: Option<u64>) -> Result<Self, AgentError> {
        Self::resume_on(dir, total_steps, Device::flex())
    }

    /// [`Trainer::resume`] with the networks on `device`.
    pub fn resume_on(
        dir: &Path,
        total_steps: Option<u64>,
        device: Device,
    ) -> Result<Self, AgentError> {
        let saved = SavedRun::open(dir, total_steps)?;
        let (env, eval_env) = make_envs(saved.config())?;
        Self::resume_with(saved, device, env, Some(eval_env))
    }
}

impl<C: Cell> Trainer<C>
where
    TaskError: From<C::Error>,
{
    /// Starts a new run in `dir` on the given environments (`eval_env`: where the periodic
    /// greedy evaluation runs; `None` skips it).
    pub fn create_with(
        dir: &Path,
        cfg: TrainConfig,
        device: Device,
        env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Self, AgentError> {
        cfg.validate()?;
        std::fs::create_dir_all(dir)
            .map_err(|e| AgentError::io(format!("creating {}", dir.display()), e))?;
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
        let toml = toml::to_string_pretty(&cfg)
            .map_err(|e| AgentError::Config(format!("writing the configuration: {e}")))?;
        let learner = BurnLearner::on_device(cfg.learner.clone(), cfg.seed, device)?;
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
    fn assemble(dir: &Path, meta: CheckpointMeta, parts: Parts<C>) -> Result<Self, AgentError> {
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
        })
    }

    /// Resumes a run opened with [`SavedRun::open`] on the given environments (built from
    /// [`SavedRun::config`], as the run's were).
    pub fn resume_with(
        saved: SavedRun,
        device: Device,
        mut env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Self, AgentError> {
        let SavedRun {
            dir,
            meta,
            state,
            config: cfg,
        } = saved;
        let dir = dir.as_path();
        let mut learner = BurnLearner::on_device(cfg.learner.clone(), cfg.seed, device)?;
        learner.import(&state)?;
        // Read and check everything before anything is changed: only then is a torn tail
        // cut, so a refused resume leaves the folder as it found it.
        let log_path = dir.join(LOG);
        let contents = ExperienceLog::read(&log_path)?;
        let have = contents.records.len() as u64;
        if have < meta.log_records {
            return Err(AgentError::ExperienceLog(format!(
                "the checkpoint covers {} records but {} holds {have}: the log is not the \
                 one this checkpoint was written with",
                meta.log_records,
                log_path.display()
            )));
        }
        let expected_id = run_id(&cfg)?;
        for (what, id) in [
            ("the checkpoint", meta.run_id),
            ("the experience log", contents.run_id.unwrap_or(0)),
        ] {
            if id != 0 && id != expected_id {
                return Err(AgentError::Checkpoint(format!(
                    "{what} belongs to another run (id {id:016x}, this run is {expected_id:016x}): \
                     a checkpoint resumes only the run that wrote it"
                )));
            }
        }
        if let Some(d) = meta.log_digest
            && contents.digest(meta.log_records) != Some(d)
        {
            return Err(AgentError::Checkpoint(format!(
                "the checkpoint's {} experience records differ from the first {} of {}: the \
                 checkpoint and the log were not written together",
                meta.log_records,
                meta.log_records,
                log_path.display()
            )));
        }
        let log = ExperienceLog::open_for_append(&log_path, &contents)?;
        let records = contents.records;
        let mut replay = ReplayBuffer::new(cfg.replay)?;
        for r in &records {
            replay.push(r)?;
        }
        let mut counters = meta.counters.clone();
        let mut episode = meta.episode.clone();
        let mut demo_policy = cfg.demo_policy.teacher(env.geometry().action.z_peg_m);
        let mut task_obs = None;
        let extra = &records[usize::try_from(meta.log_records).unwrap_or(usize::MAX)..];
        if extra.is_empty() && env.cell().replays_episodes() {
            // A clean stop: rebuild the episode in progress exactly.
            if let Some(ep) = &episode {
                task_obs = Some(replay_episode(
                    &mut env,
                    ep,
                    &records,
                    &mut demo_policy,
                    cfg.teacher_step_fraction > 0.0,
                )?);
            }
        } else if extra.is_empty() {
            // A clean stop on a robot: the episode in progress cannot be played again. Its
            // steps are kept; the episode is cut there, as after a crash.
            if let Some(ep) = &episode {
                tracing::warn!(
                    steps = ep.steps,
                    "resuming on a cell that cannot replay episodes: the episode in progress \
                     is cut after its {} logged steps",
                    ep.steps
                );
            }
            episode = None;
        } else {
            // A crash after the checkpoint: keep and count what was experienced since; the
            // interrupted episode is cut there (the replay's windows stop at the break).
            for r in extra {
                if let Experience::Step {
                    terminated,
                    truncated,
                    ..
                } = r
                {
                    counters.env_steps += 1;
                    if *terminated || *truncated {
                        counters.episodes += 1;
                    }
                }
            }
            tracing::warn!(
                records = extra.len(),
                "resuming after a crash: {} experience records since the checkpoint were kept; \
                 the episode in progress is cut",
                extra.len()
            );
            episode = None;
            // The steps since went on past any phase the checkpoint left open.
            counters.unfinished = None;
        }
        let meta = CheckpointMeta {
            config: cfg,
            counters,
            episode,
            run_id: expected_id,
            ..meta
        };
        let parts = Parts {
            env,
            eval_env,
            learner,
            replay,
            log,
            task_obs,
            demo_policy,
        };
        Self::assemble(dir, meta, parts)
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
    pub fn learner(&self) -> &BurnLearner {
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

    /// One environment step (starting an episode first when none is open), and the learning
    /// that falls on it.
    pub fn step(&mut self) -> Result<(), AgentError> {
        if self.episode.is_none() {
            let seed = self.episode_rng.next_u64();
            let first = self.env.reset(seed)?;
            let obs = StoredObs::from_observation(&first)?;
            let demo = self.counters.episodes < u64::from(self.cfg.demo_episodes);
            if demo || self.cfg.teacher_step_fraction > 0.0 {
                self.demo_policy.reset(seed);
                self.demo_policy
                    .set_hole_estimate_error(self.env.hole_estimate_error_m());
            }
            self.episode = Some(EpisodeProgress {
                seed,
                steps: 0,
                reward: 0.0,
                log_start: self.log.records(),
                demo,
            });
            self.task_obs = Some(first);
            self.record(&Experience::Reset(obs))?;
        }
        let demo_episode = self.episode.as_ref().is_some_and(|e| e.demo);
        let obs = self.replay.current_observation().ok_or_else(|| {
            AgentError::ExperienceLog("the replay buffer lost the open episode's state".into())
        })?;
        // The teacher sees every step of an episode it may act in, so that its state follows
        // the episode (and replays identically on resume).
        let teacher = if demo_episode || self.cfg.teacher_step_fraction > 0.0 {
            let task_obs = self.task_obs.as_ref().ok_or_else(|| {
                AgentError::ExperienceLog("the episode has no observation for the teacher".into())
            })?;
            Some(self.demo_policy.act(task_obs)?.index())
        } else {
            None
        };
        let demo = demo_episode
            || (self.cfg.teacher_step_fraction > 0.0
                && self.explore_rng.uniform() < self.cfg.teacher_step_fraction);
        // Eq. 11.
        let epsilon = self.cfg.epsilon.at(self.counters.env_steps);
        let action = match (self.counters.repeat, teacher) {
            (_, Some(a)) if demo => a,
            (Some((a, left)), _) if left > 0 => {
                self.counters.repeat = Some((a, left - 1));
                usize::from(a)
            }
            _ if self.explore_rng.uniform() < epsilon => {
                // Below 33.
                #[allow(clippy::cast_possible_truncation)]
                let a = self.explore_rng.below(NUM_ACTIONS as u64) as u8;
                if let Some(mu) = self.cfg.explore_repeat_exponent {
                    let n = zeta_duration(mu, self.cfg.explore_repeat_max, &mut self.explore_rng);
                    self.counters.repeat = Some((a, n - 1));
                }
                usize::from(a)
            }
            _ => greedy(&self.learner.q_values(&obs.to_batch())?),
        };
        let mut result = self.env.step(Action::wrapping(action))?;
        let steps_in_episode = self.episode.as_ref().map_or(0, |e| e.steps) + 1;
        if self.cfg.train_max_steps > 0
            && steps_in_episode >= self.cfg.train_max_steps
            && !result.terminated
        {
            // The training time limit: a truncation, never a terminal.
            result.truncated = true;
        }
        let next = StoredObs::from_observation(&result.observation)?;
        self.task_obs = Some(result.observation.clone());
        #[allow(clippy::cast_possible_truncation)]
        let reward = result.reward as f32;
        self.record(&Experience::Step {
            // Below 33.
            #[allow(clippy::cast_possible_truncation)]
            action: action as u8,
            reward,
            terminated: result.terminated,
            truncated: result.truncated,
            demo,
            next,
        })?;
        self.counters.env_steps += 1;
        let steps = self.counters.env_steps;
        if let Some(ep) = self.episode.as_mut() {
            ep.steps += 1;
            ep.reward += result.reward;
        }
        if result.terminated || result.truncated {
            let ep = self.episode.take();
            self.counters.repeat = None;
            self.counters.episodes += 1;
            self.counters.recent.push_back(result.info.success);
            if self.counters.recent.len() > 20 {
                self.counters.recent.pop_front();
            }
            if let Some(ep) = ep {
                self.metrics
                    .scalar(steps, "charts/episode_reward", ep.reward)?;
                self.metrics
                    .scalar(steps, "charts/episode_length", f64::from(ep.steps))?;
                self.metrics.scalar(
                    steps,
                    "charts/success",
                    if result.info.success { 1.0 } else { 0.0 },
                )?;
                self.metrics.scalar(steps, "charts/epsilon", epsilon)?;
                self.metrics
                    .scalar(steps, "charts/demo", if ep.demo { 1.0 } else { 0.0 })?;
            }
        }
        // Learning, target copy, evaluation, checkpoint: see `finish_step`.
        let due = steps > self.cfg.learning_starts && steps.is_multiple_of(self.cfg.train_every);
        self.counters.unfinished = Some(if due { self.cfg.gradient_steps } else { 0 });
        self.finish_step()?;
        Ok(())
    }

    fn stopping(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }

    /// The work of a step after the environment moved: the gradient updates left of its phase,
    /// the target copy, the evaluation and the checkpoint that are due. Returns false when
    /// the stop flag cut it short; `counters.unfinished` then says what is left, and the
    /// checkpoint the caller saves carries it.
    fn finish_step(&mut self) -> Result<bool, AgentError> {
        let Some(mut left) = self.counters.unfinished else {
            return Ok(true);
        };
        let steps = self.counters.env_steps;
        while left > 0 {
            if self.stopping() {
                self.counters.unfinished = Some(left);
                return Ok(false);
            }
            let batch = self
                .replay
                .sample(self.cfg.batch_size, &mut self.sample_rng)?;
            let stats = self.learner.update(&batch)?;
            self.counters.updates += 1;
            self.last_loss = stats.loss;
            if self.counters.updates.is_multiple_of(100) {
                self.metrics.scalar(steps, "losses/td_loss", stats.loss)?;
                self.metrics
                    .scalar(steps, "losses/q_values", stats.mean_q)?;
            }
            left -= 1;
        }
        self.counters.unfinished = Some(0);
        // A copy is idempotent: doing it again after an interrupted evaluation changes nothing.
        if steps.is_multiple_of(self.cfg.target_update_steps) {
            self.learner.sync_target();
        }
        if self.eval_env.is_some()
            && self.cfg.eval_every_steps > 0
            && steps.is_multiple_of(self.cfg.eval_every_steps)
            && self.evaluate(true)?.is_none()
        {
            // Interrupted: the evaluation runs again, from its first episode, on resume.
            return Ok(false);
        }
        self.counters.unfinished = None;
        if steps.is_multiple_of(self.cfg.checkpoint_every_steps) || self.cell_checkpoint_due(steps)
        {
            self.save()?;
        }
        Ok(true)
    }

    /// On a cell that cannot replay episodes (a robot), a checkpoint at least every
    /// [`CELL_CHECKPOINT_STEPS`] steps or [`CELL_CHECKPOINT_S`] seconds, whichever comes first:
    /// robot time is what a crash would cost.
    fn cell_checkpoint_due(&self, steps: u64) -> bool {
        !self.env.cell().replays_episodes()
            && (steps.is_multiple_of(CELL_CHECKPOINT_STEPS)
                || self.last_save.elapsed().as_secs_f64() >= CELL_CHECKPOINT_S)
    }

    /// Greedy episodes on the evaluation environment (random starts); keeps `best.ckpt`.
    /// An error without an evaluation environment.
    pub fn evaluate_and_keep_best(&mut self) -> Result<EvalSummary, AgentError> {
        self.evaluate(false)?
            .ok_or_else(|| AgentError::Config("the evaluation was interrupted".into()))
    }

    /// [`Trainer::evaluate_and_keep_best`]; with `interruptible`, `None` when the stop flag
    /// was raised (checked before every episode step; nothing is recorded then).
    fn evaluate(&mut self, interruptible: bool) -> Result<Option<EvalSummary>, AgentError> {
        let steps = self.counters.env_steps;
        let stop = self.stop.clone().filter(|_| interruptible);
        let stopped = || stop.as_ref().is_some_and(|s| s.load(Ordering::Relaxed));
        let Some(eval_env) = self.eval_env.as_mut() else {
            return Err(AgentError::Config(
                "this run has no evaluation environment; evaluate its checkpoint instead".into(),
            ));
        };
        let mut successes = 0_u32;
        let mut reward = 0.0;
        let mut success_steps = 0_u64;
        for k in 0..self.cfg.eval_episodes {
            let mut obs = eval_env.reset(0xe7a1_0000 + u64::from(k))?;
            for _ in 0..self.cfg.eval_max_steps {
                if stopped() {
                    return Ok(None);
                }
                let s = StoredObs::from_observation(&obs)?;
                let a = greedy(&self.learner.q_values(&s.to_batch())?);
                let r = eval_env.step(Action::wrapping(a))?;
                reward += r.reward;
                if r.terminated || r.truncated {
                    if r.info.success {
                        successes += 1;
                        success_steps += u64::from(r.info.steps);
                    }
                    break;
                }
                obs = r.observation;
            }
        }
        let n = f64::from(self.cfg.eval_episodes.max(1));
        #[allow(clippy::cast_precision_loss)]
        let summary = EvalSummary {
            at_step: steps,
            success_rate: f64::from(successes) / n,
            mean_reward: reward / n,
            mean_success_steps: (successes > 0)
                .then(|| success_steps as f64 / f64::from(successes)),
        };
        self.metrics
            .scalar(steps, "eval/success_rate", summary.success_rate)?;
        self.metrics
            .scalar(steps, "eval/episode_reward", summary.mean_reward)?;
        if let Some(n) = summary.mean_success_steps {
            self.metrics.scalar(steps, "eval/success_steps", n)?;
        }
        let improved = self.best.is_none_or(|b| summary.better_than(&b));
        if improved {
            self.best = Some(summary);
            let state = self.learner.export()?;
            checkpoint::save(&self.dir.join(BEST), &self.meta(), &state)?;
        }
        self.metrics.flush()?;
        Ok(Some(summary))
    }

    /// What the progress display shows now.
    pub fn progress(&self) -> Progress {
        let recent = &self.counters.recent;
        #[allow(clippy::cast_precision_loss)]
        let success_rate = if recent.is_empty() {
            0.0
        } else {
            recent.iter().filter(|s| **s).count() as f64 / recent.len() as f64
        };
        let secs = self.started.elapsed().as_secs_f64().max(1e-9);
        #[allow(clippy::cast_precision_loss)]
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
            match self.step() {
                Ok(()) => {}
                // A robot cell stops its move on the same flag (stopL) and fails the step;
                // nothing of it was logged, and a resume on a robot cuts that episode.
                Err(e) if stop.load(Ordering::Relaxed) => {
                    tracing::warn!("the step in progress was stopped: {e}");
                    self.save()?;
                    return Ok(Stop::Interrupted);
                }
                Err(e) => return Err(e),
            }
            if self.counters.env_steps.is_multiple_of(200) {
                on_progress(&self.progress());
            }
        }
        self.save()?;
        on_progress(&self.progress());
        Ok(Stop::Finished)
    }
}

/// Rebuilds the episode in progress on a deterministic environment: reset with its seed, then
/// its logged actions, every observation checked against the log.
/// A demonstration episode (and any episode, when the teacher may act in the agent's own,
/// `teacher_every_episode`) also replays through the teacher, whose state it rebuilds; the
/// steps it took are checked against the log too. Returns the episode's latest observation.
fn replay_episode<C: Cell>(
    env: &mut PegInHoleEnv<C>,
    ep: &EpisodeProgress,
    records: &[Experience],
    demo_policy: &mut SpiralPolicy,
    teacher_every_episode: bool,
) -> Result<Observation, AgentError>
where
    TaskError: From<C::Error>,
{
    let start = usize::try_from(ep.log_start).unwrap_or(usize::MAX);
    let Some(Experience::Reset(first)) = records.get(start) else {
        return Err(AgentError::ExperienceLog(format!(
            "the checkpoint's episode starts at record {start}, which is not a reset"
        )));
    };
    let mismatch = |k: usize| {
        AgentError::ExperienceLog(format!(
            "the interrupted episode (seed {}) did not replay identically at step {k}: the \
             simulator or its configuration changed since the checkpoint",
            ep.seed
        ))
    };
    let mut obs = env.reset(ep.seed)?;
    if StoredObs::from_observation(&obs)? != *first {
        return Err(mismatch(0));
    }
    let teacher_sees = ep.demo || teacher_every_episode;
    if teacher_sees {
        demo_policy.reset(ep.seed);
        demo_policy.set_hole_estimate_error(env.hole_estimate_error_m());
    }
    for (k, r) in records.iter().skip(start + 1).enumerate() {
        let Experience::Step {
            action, next, demo, ..
        } = r
        else {
            return Err(mismatch(k + 1));
        };
        if teacher_sees {
            let taught = demo_policy.act(&obs)?.index();
            if *demo && taught != usize::from(*action) {
                return Err(mismatch(k + 1));
            }
        }
        let result = env.step(Action::wrapping(usize::from(*action)))?;
        if StoredObs::from_observation(&result.observation)? != *next {
            return Err(mismatch(k + 1));
        }
        obs = result.observation;
    }
    Ok(obs)
}

#[cfg(test)]
mod tests {
    use super::*;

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
        assert!(!env.geometry().round_peg && !eval_env.geometry().round_peg);
        let (env, _) = make_envs(&TrainConfig::fast()).unwrap_or_else(|e| panic!("{e}"));
        assert!(env.geometry().round_peg);
        assert!(
            TrainConfig::fast()
                .with_overrides("peg_shape = \"oval\"")
                .is_err()
        );
    }

    #[test]
    fn greedy_takes_the_first_maximum() {
        let mut q = vec![0.0_f32; 33];
        q[5] = 2.0;
        q[9] = 2.0;
        assert_eq!(greedy(&q), 5);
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
                .unwrap_err()
                .to_string();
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
        assert_eq!(fast.demo_policy, DemoPolicy::Guided);
        assert!((fast.teacher_step_fraction - 0.25).abs() < 1e-12);
    }
}
