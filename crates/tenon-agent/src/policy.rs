//! A trained agent as a [`tenon_task::Policy`]: greedy on the online network of a checkpoint,
//! so `tenon eval --checkpoint` runs it through the same evaluation as the baselines.

use std::path::Path;

use tenon_core::Action;
use tenon_task::{Observation, Policy, TaskError};

use crate::checkpoint;
use crate::error::AgentError;
use crate::learner::{BurnLearner, QLearner};
use crate::replay::StoredObs;
use crate::trainer::{CheckpointMeta, greedy};

/// Greedy action of a trained network.
#[derive(Debug)]
pub struct GreedyAgent {
    learner: BurnLearner,
    name: String,
}

impl GreedyAgent {
    /// The agent of the checkpoint at `path` (a run's `checkpoint.ckpt` or `best.ckpt`).
    pub fn load(path: &Path) -> Result<Self, AgentError> {
        let (meta, state): (CheckpointMeta, _) = checkpoint::load(path)?;
        Self::from_parts(&meta, &state)
    }

    /// The agent of a checkpoint already in memory.
    pub fn from_bytes(bytes: &[u8]) -> Result<Self, AgentError> {
        let (meta, state): (CheckpointMeta, _) = checkpoint::decode(bytes)?;
        Self::from_parts(&meta, &state)
    }

    fn from_parts(
        meta: &CheckpointMeta,
        state: &crate::learner::LearnerState,
    ) -> Result<Self, AgentError> {
        let mut learner = BurnLearner::new(meta.config.learner.clone(), meta.config.seed)?;
        learner.import(state)?;
        Ok(Self {
            learner,
            name: format!(
                "agent ({} preset, {} steps)",
                meta.config.preset, meta.counters.env_steps
            ),
        })
    }

    /// The agent around a learner.
    pub fn new(learner: BurnLearner, name: impl Into<String>) -> Self {
        Self {
            learner,
            name: name.into(),
        }
    }
}

impl Policy for GreedyAgent {
    fn reset(&mut self, _seed: u64) {}

    fn act(&mut self, observation: &Observation) -> Result<Action, TaskError> {
        let obs = StoredObs::from_observation(observation)
            .map_err(|e| TaskError::Policy(e.to_string()))?;
        let q = self
            .learner
            .q_values(&obs.to_batch())
            .map_err(|e| TaskError::Policy(e.to_string()))?;
        Ok(Action::wrapping(greedy(&q)))
    }

    fn name(&self) -> String {
        self.name.clone()
    }
}
