//! What a run is at a step, as a checkpoint holds it: the counters, the open episode, the best
//! evaluation, the random streams, and the run's identity (which a resume checks).

use std::collections::VecDeque;

use serde::{Deserialize, Serialize};
use tenon_core::{Action, Rng};

use super::TrainConfig;
use crate::error::AgentError;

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
    pub repeat: Option<(Action, u32)>,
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
    pub(crate) fn better_than(&self, other: &Self) -> bool {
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
    let text = toml::to_string(&c).map_err(|e| {
        AgentError::because("invalid agent configuration: encoding the configuration", e)
    })?;
    let lo = crc32fast::hash(text.as_bytes());
    let hi = crc32fast::hash(format!("tenon run {text}").as_bytes());
    Ok((u64::from(hi) << 32) | u64::from(lo))
}
