//! The training configuration: every setting of a run, the two presets, TOML overrides and
//! validation. Why `fast` departs from `paper` where it does, and what each departure measured,
//! is in the README ("Presets"); this module holds only the values.

use serde::{Deserialize, Serialize};
use tenon_core::check::{Limit, check_all};
use tenon_core::geometry::ShapeKind;
use tenon_task::SpiralPolicy;
use tenon_task::env::{EnvConfig, StartMode};

use crate::error::AgentError;
use crate::learner::{LearnerConfig, Loss};
use crate::nadam::NadamConfig;
use crate::network::NetworkConfig;
use crate::replay::ReplayConfig;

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
    /// The sighted search ([`SpiralPolicy::sighted`]): over the hole the camera shows, then
    /// down; it reads only the observation and the camera's calibration.
    Sighted,
    /// The spiral search told where the hole is: over it first, then down. Privileged (no
    /// cell knows its hole so well): an opt-in teacher for experiments, which no preset uses.
    Guided,
}

impl DemoPolicy {
    /// The teacher, for a tool whose TCP is `plate_tcp_height_m` above the plate when the
    /// peg touches it.
    pub(crate) fn teacher(self, plate_tcp_height_m: f64) -> SpiralPolicy {
        match self {
            DemoPolicy::Spiral => SpiralPolicy::with_plate_height(plate_tcp_height_m),
            DemoPolicy::Sighted => SpiralPolicy::sighted(plate_tcp_height_m),
            DemoPolicy::Guided => SpiralPolicy::guided(plate_tcp_height_m),
        }
    }
}

/// Everything a training run is; written resolved into the run folder and the checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// The preset this started from (`paper`, `fast`, `versatile` or `blind`), for the
    /// record.
    pub preset: String,
    /// Where the networks' first weights came from, for a run started with `tenon train
    /// --init` (written by it; a configuration may not set it). `None`: fresh weights drawn
    /// from `seed`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<super::InitSource>,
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
    /// Who runs the demonstration episodes: `spiral`, the blind spiral search (the default);
    /// `sighted`, the search that moves over the hole the camera shows
    /// ([`SpiralPolicy::sighted`], which needs the cell's camera calibration); or `guided`,
    /// the spiral search told where the taught hole centre is ([`SpiralPolicy::guided`]:
    /// exact in the simulator, privileged, for experiments only). The agent learns from the
    /// moves they make.
    #[serde(default)]
    pub demo_policy: DemoPolicy,
    /// In the agent's own episodes, the fraction of steps on which the teacher
    /// (`demo_policy`) acts instead, its step marked as a demonstration for the large-margin
    /// loss: demonstrations on the states the agent itself reaches (as DAgger labels them),
    /// where the demonstration episodes alone show only the teacher's states. 0 (the default,
    /// and the paper) never.
    #[serde(default)]
    pub teacher_step_fraction: f64,
    /// On every step of the agent's own episodes that the agent takes, the teacher's action
    /// in that state is kept as the step's label for the large-margin loss (DAgger: the
    /// teacher labels the states the agent itself reaches, where its own mistakes lead,
    /// while the agent's action is what the step's return is learned for). Default false
    /// (and written only when true, so a configuration from before it existed identifies its
    /// run as it did).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub teacher_labels: bool,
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
    /// The simulated cell changed from the default one, as a shift file's `[sim.*]`,
    /// `[sensor]` and `[camera]` tables: `tenon train --shift FILE` writes it (the file's
    /// `[env]` merged into `env`, a relative photograph's path made absolute), standing in for
    /// a real cell to fine-tune on. Empty (the default, not written out) for the default cell.
    #[serde(default, skip_serializing_if = "toml::Table::is_empty")]
    pub cell: toml::Table,
}

impl TrainConfig {
    /// Table 1 of the paper, exactly; never changes meaning. Random starts within 4 mm.
    pub fn paper() -> Self {
        Self {
            preset: "paper".into(),
            init: None,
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
            teacher_labels: false,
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
            cell: toml::Table::new(),
        }
    }

    /// What reaches the goal quickest on a 2-core CPU: `paper` with the departures of the
    /// README's "Presets" table, where each is measured or reasoned (a smaller network with
    /// inputs of order one, Double DQN and Huber, 100 demonstration episodes of the sighted
    /// search with the large-margin loss, the teacher on a quarter of the agent's steps and
    /// its label on the rest).
    pub fn fast() -> Self {
        let mut c = Self::paper();
        c.preset = "fast".into();
        c.total_steps = 40_000;
        c.learning_starts = 1_000;
        c.train_every = 2;
        c.target_update_steps = 500;
        c.train_max_steps = 300;
        c.demo_episodes = 100;
        c.demo_policy = DemoPolicy::Sighted;
        c.teacher_step_fraction = 0.25;
        c.teacher_labels = true;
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

    /// One network for several shapes and sizes (section 4 of the paper, "to ensure the
    /// versatility of the model"): `fast` trained on a per-episode mix of round pegs of 16, 20
    /// and 24 mm and rectangular pegs of 20 x 12 and 16 x 10 mm, all with 0.05 mm of clearance
    /// a side, the rectangular ones with their yaw error; a longer budget and more
    /// demonstrations for the five tasks, and a replay that keeps them. The network also
    /// takes the moment about the tool axis (`Mz`, times 10), the one reading in which a
    /// rectangular peg's yaw error shows. The README's main job.
    pub fn versatile() -> Self {
        use tenon_task::cell::PegVariant;
        let mut c = Self::fast();
        c.preset = "versatile".into();
        c.total_steps = 80_000;
        c.demo_episodes = 150;
        c.replay.capacity = 80_000;
        c.checkpoint_every_steps = 4_000;
        c.eval_every_steps = 4_000;
        c.eval_episodes = 25;
        c.learner.network.mz_scale = Some(10.0);
        c.env.randomization.pegs = vec![
            PegVariant::Round { diameter_mm: 16.0 },
            PegVariant::Round { diameter_mm: 20.0 },
            PegVariant::Round { diameter_mm: 24.0 },
            PegVariant::Rectangular {
                sides_mm: [20.0, 12.0],
            },
            PegVariant::Rectangular {
                sides_mm: [16.0, 10.0],
            },
        ];
        c.env.randomization.camera = tenon_sim::camera::CameraRandomization::training();
        c
    }

    /// `fast` without a teacher that reads the image: the demonstrations are the blind
    /// spiral's (centred where it starts; it reads only the pose and the wrench), 200 of
    /// them, and no teacher acts in the agent's own episodes
    /// (the spiral's moves depend on where it started, which the agent cannot see, so its
    /// steps in the agent's episodes contradicted each other); a replay of 100 000 keeps the
    /// demonstrations until step 100 000 or so, when the agent's own steps replace them;
    /// 150 000 steps. The round peg's table-3 rows.
    pub fn blind() -> Self {
        let mut c = Self::fast();
        c.preset = "blind".into();
        c.total_steps = 150_000;
        c.demo_policy = DemoPolicy::Spiral;
        c.demo_episodes = 200;
        c.teacher_step_fraction = 0.0;
        c.teacher_labels = false;
        c.replay.capacity = 100_000;
        c
    }

    /// Whether a run of this configuration uses privileged state anywhere: a teacher told
    /// where the hole is (the guided search) that demonstrates or acts.
    pub fn uses_privileged_teacher(&self) -> bool {
        self.demo_policy == DemoPolicy::Guided && self.teacher_acts()
    }

    /// Whether the teacher takes part in the run at all: demonstrations, steps of its own in
    /// the agent's episodes, or labels of the agent's steps.
    pub fn teacher_acts(&self) -> bool {
        self.demo_episodes > 0 || self.teacher_in_agent_episodes()
    }

    /// Whether the teacher sees the agent's own episodes (to act in them, or to label them).
    pub fn teacher_in_agent_episodes(&self) -> bool {
        self.teacher_step_fraction > 0.0 || self.teacher_labels
    }

    /// The named preset.
    pub fn preset(name: &str) -> Result<Self, AgentError> {
        match name {
            "paper" => Ok(Self::paper()),
            "fast" => Ok(Self::fast()),
            "versatile" => Ok(Self::versatile()),
            "blind" => Ok(Self::blind()),
            other => Err(AgentError::Config(format!(
                "unknown preset {other:?}; the presets are paper, fast, versatile and blind"
            ))),
        }
    }

    /// This configuration with the fields of the TOML text `overrides` replaced (tables merge
    /// key by key, so a file names only what it changes). Unknown keys are errors.
    pub fn with_overrides(&self, overrides: &str) -> Result<Self, AgentError> {
        let over: toml::Table = toml::from_str(overrides).map_err(|e| {
            AgentError::because("invalid agent configuration: reading the configuration", e)
        })?;
        let cfg = tenon_core::overrides::merged(self, &over)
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
        if let Some(k) = self
            .cell
            .keys()
            .find(|k| !matches!(k.as_str(), "sim" | "sensor" | "camera"))
        {
            return Err(AgentError::Config(format!(
                "cell: [{k}] is not a section of the simulated cell (it has [sim], [sensor] \
                 and [camera]; task keys go in [env])"
            )));
        }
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
