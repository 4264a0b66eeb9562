//! A checkpoint's learner as a [`tenon_task::Policy`]: greedy on its online network, so
//! `tenon eval --checkpoint` runs it through the same evaluation as the baselines.
//! [`GreedyAgent`] owns its learner (a checkpoint's); the trainer's own evaluation borrows its
//! learner as [`crate::trainer::Greedy`], with the same greedy action.

use std::path::Path;

use tenon_core::Action;
use tenon_task::{Observation, Policy, TaskError};

use crate::backend::{Backend, Learner};
use crate::checkpoint;
use crate::error::AgentError;
use crate::learner::QLearner;
use crate::learner::greedy;
use crate::replay::StoredObs;
use crate::trainer::CheckpointMeta;

/// Greedy action of a trained network.
#[derive(Debug)]
pub struct GreedyAgent<L: QLearner = Learner> {
    learner: L,
    name: String,
    /// The Q-values of the last action chosen ([`Policy::values`]).
    last_values: Vec<f32>,
}

impl GreedyAgent<Learner> {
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
        let mut learner = Backend::Cpu.learner(meta.config.learner.clone(), meta.config.seed)?;
        learner.import(state)?;
        Ok(Self {
            learner,
            name: format!(
                "agent ({} preset, {} steps)",
                meta.config.preset, meta.counters.env_steps
            ),
            last_values: Vec::new(),
        })
    }
}

impl GreedyAgent<Learner> {
    /// The agent without training (the paper's FNT row): a freshly initialised network of
    /// `cfg`'s architecture, seeded by `seed`, acting greedily. `architecture` names it in
    /// tables (the preset it comes from).
    pub fn untrained(
        cfg: &crate::learner::LearnerConfig,
        seed: u64,
        architecture: &str,
    ) -> Result<Self, AgentError> {
        Ok(Self {
            learner: Backend::Cpu.learner(cfg.clone(), seed)?,
            name: format!("untrained agent ({architecture} network, seed {seed})"),
            last_values: Vec::new(),
        })
    }

    /// [`GreedyAgent::untrained`] of the architecture of the checkpoint in `bytes`.
    pub fn untrained_like(bytes: &[u8], seed: u64) -> Result<Self, AgentError> {
        let (meta, _): (CheckpointMeta, _) = checkpoint::decode(bytes)?;
        Self::untrained(&meta.config.learner, seed, &meta.config.preset)
    }
}

impl<L: QLearner> GreedyAgent<L> {
    /// The agent around a learner.
    pub fn new(learner: L, name: impl Into<String>) -> Self {
        Self {
            learner,
            name: name.into(),
            last_values: Vec::new(),
        }
    }

    /// The Q values of the 33 actions at `observation`, in action-index order.
    pub fn q_values(&self, observation: &Observation) -> Result<Vec<f32>, AgentError> {
        let obs = StoredObs::from_observation(observation)?;
        self.learner.q_values(&obs.to_batch())
    }
}

impl<L: QLearner> Policy for GreedyAgent<L> {
    fn reset(&mut self, _seed: u64) {
        self.last_values.clear();
    }

    fn act(&mut self, observation: &Observation) -> Result<Action, TaskError> {
        self.last_values = self
            .q_values(observation)
            .map_err(|e| TaskError::because("policy", e))?;
        Ok(greedy(&self.last_values))
    }

    fn name(&self) -> String {
        self.name.clone()
    }

    fn values(&self) -> Option<&[f32]> {
        (!self.last_values.is_empty()).then_some(self.last_values.as_slice())
    }
}
