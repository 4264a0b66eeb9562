//! The seam between the algorithm and the tensor library: [`QLearner`] is what the trainer
//! needs of a Q-network (greedy values, one TD update, the target copy, a host-side state),
//! with what crosses it (observation and training batches, the learner's configuration and
//! state). Its implementations are [`crate::burn_learner::BurnLearner`] (burn) and
//! [`crate::native::NativeLearner`] (tenon's own kernels); another backend (libtorch, say) is
//! another implementation of this trait; the trainer, replay and checkpoints do not change.

use serde::{Deserialize, Serialize};
use tenon_core::{Action, NUM_ACTIONS};

use crate::error::AgentError;
use crate::nadam::{NadamConfig, NadamState};
use crate::network::{HostParams, IMAGE_PIXELS, NetworkConfig, VECTOR_LEN};

/// The greedy action of Q values (the first of equal maxima; the first action when `q` is
/// empty).
pub fn greedy(q: &[f32]) -> Action {
    Action::wrapping(argmax(&q[..q.len().min(NUM_ACTIONS)]))
}

/// The index of the largest value of a row of Q values (the first of equal maxima; 0 for an
/// empty row): the greedy action, and the bootstrap action of a TD target.
pub fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (k, v) in row.iter().enumerate() {
        if *v > row[best] {
            best = k;
        }
    }
    best
}

/// Observations packed for the network: `len` images of `u8` (as the camera gives them) and
/// `len` vectors of pose then wrench in SI units.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ObsBatch {
    /// `len * 10_000` pixels, row-major per image.
    pub images: Vec<u8>,
    /// `len * 12` values: `[x, y, z, rx, ry, rz, Fx, Fy, Fz, Mx, My, Mz]` (m, rad, N, N m).
    pub vectors: Vec<f32>,
}

impl ObsBatch {
    /// Number of observations.
    pub fn len(&self) -> usize {
        self.vectors.len() / VECTOR_LEN
    }

    /// No observation.
    pub fn is_empty(&self) -> bool {
        self.vectors.is_empty()
    }

    pub(crate) fn check(&self) -> Result<usize, AgentError> {
        let n = self.len();
        if self.vectors.len() != n * VECTOR_LEN || self.images.len() != n * IMAGE_PIXELS {
            return Err(AgentError::Observation(format!(
                "batch of {} vector values and {} pixels is not whole observations",
                self.vectors.len(),
                self.images.len()
            )));
        }
        if let Some(bad) = self.vectors.iter().position(|v| !v.is_finite()) {
            return Err(AgentError::Observation(format!(
                "value {bad} of the pose/wrench batch is not finite"
            )));
        }
        Ok(n)
    }
}

/// A batch for one TD update. The n-step return and its bootstrap discount are built by the
/// replay buffer; the target network's value of `next` is the learner's business.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TrainBatch {
    /// States `s_t`.
    pub obs: ObsBatch,
    /// Actions taken in them.
    pub actions: Vec<u32>,
    /// `sum_{i<m} g^i r_{t+i+1}`, `m <= k` steps up to the first episode end.
    pub returns: Vec<f32>,
    /// `g^m` when the window ends in a state to bootstrap from, `0` when it ends in a terminal.
    pub bootstrap_discount: Vec<f32>,
    /// The state `s_{t+m}` to bootstrap from.
    pub next: ObsBatch,
    /// The sample has a teacher's action (for the large-margin loss): a demonstration, or a
    /// step of the agent's that the teacher labelled.
    pub demo: Vec<bool>,
    /// The teacher's action of each sample, which the large-margin loss favours where `demo`
    /// is set: the action taken on a demonstration, the teacher's label on a step the agent
    /// took. Empty: the actions taken.
    pub demo_actions: Vec<u32>,
}

impl TrainBatch {
    /// The action the large-margin loss favours in sample `i`.
    pub(crate) fn demo_action(&self, i: usize) -> u32 {
        self.demo_actions
            .get(i)
            .or_else(|| self.actions.get(i))
            .copied()
            .unwrap_or(0)
    }
}

impl TrainBatch {
    /// Number of samples, or an error when the parts do not agree, an action is out of range
    /// or a value is not finite.
    pub fn check(&self) -> Result<usize, AgentError> {
        let n = self.obs.check()?;
        if self.next.check()? != n
            || self.actions.len() != n
            || self.returns.len() != n
            || self.bootstrap_discount.len() != n
            || (!self.demo.is_empty() && self.demo.len() != n)
            || (!self.demo_actions.is_empty() && self.demo_actions.len() != n)
        {
            return Err(AgentError::Observation(format!(
                "training batch of {n} states has {} next states, {} actions, {} returns, \
                 {} discounts",
                self.next.len(),
                self.actions.len(),
                self.returns.len(),
                self.bootstrap_discount.len()
            )));
        }
        if let Some(a) = self
            .actions
            .iter()
            .chain(&self.demo_actions)
            .find(|a| **a as usize >= NUM_ACTIONS)
        {
            return Err(AgentError::Observation(format!("action {a} out of range")));
        }
        if let Some(bad) = self
            .returns
            .iter()
            .chain(&self.bootstrap_discount)
            .position(|v| !v.is_finite())
        {
            return Err(AgentError::Observation(format!(
                "return or discount {bad} of the batch is not finite"
            )));
        }
        Ok(n)
    }
}

/// What one update reports.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct UpdateStats {
    /// The loss, `mean 0.5 (Q_tar - Q)^2` (or the Huber loss).
    pub loss: f64,
    /// Mean Q of the taken actions.
    pub mean_q: f64,
}

/// The TD loss.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Loss {
    /// `0.5 (Q_tar - Q)^2` (table 1).
    HalfSquared,
    /// Huber with delta 1: quadratic as above inside, linear outside.
    Huber,
}

/// Everything that defines the learner.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LearnerConfig {
    /// Network sizes and input scaling.
    pub network: NetworkConfig,
    /// Optimizer.
    pub nadam: NadamConfig,
    /// Double DQN: the online network picks the bootstrap action, the target network values
    /// it. The paper uses the plain max (false).
    pub double_dqn: bool,
    /// The TD loss.
    pub loss: Loss,
    /// Weight of DQfD's large-margin loss on demonstration samples (Hester et al. 2018):
    /// `max_a [Q(s, a) + margin (a != a_demo)] - Q(s, a_demo)`, which makes the
    /// demonstrated action the greedy one where the data shows nothing better. 0 turns it
    /// off (the paper, which has no demonstrations).
    #[serde(default)]
    pub demo_loss_weight: f64,
    /// The margin of that loss. DQfD uses 0.8.
    #[serde(default)]
    pub demo_margin: f64,
}

/// The learner's whole state on the host, for checkpoints.
#[derive(Debug, Clone, PartialEq)]
pub struct LearnerState {
    /// Online network parameters, `(shape, values)` in visit order.
    pub online: HostParams,
    /// Target network parameters.
    pub target: HostParams,
    /// Optimizer state.
    pub optimizer: NadamState,
}

/// What the trainer needs of a Q-network.
pub trait QLearner: Send {
    /// Q values of the online network, `len * 33`, row per observation.
    fn q_values(&self, obs: &ObsBatch) -> Result<Vec<f32>, AgentError>;
    /// One gradient step on the TD loss of `batch`.
    fn update(&mut self, batch: &TrainBatch) -> Result<UpdateStats, AgentError>;
    /// Copies the online network into the target network.
    fn sync_target(&mut self);
    /// The state, on the host.
    fn export(&self) -> Result<LearnerState, AgentError>;
    /// Restores a state taken by [`QLearner::export`] of a learner of the same configuration.
    fn import(&mut self, state: &LearnerState) -> Result<(), AgentError>;
}
