//! N-step replay with stable-baselines3's semantics.
//!
//! One-step transitions are stored; the k-step return is built when a batch is sampled, from
//! the sampled transition forward, stopping at the first terminal *or* truncation, with a
//! discount per sample (`g^m` for an `m`-step window, `0` after a terminal). A truncated
//! window bootstraps from the state the episode was cut in: a time limit is not a terminal.
//!
//! Every observation is stored once, as `u8` pixels plus 12 floats, in a ring of states; a
//! transition refers to its state and next state by id. An episode of `T` steps takes `T + 1`
//! states, so the state ring holds `capacity + capacity / 8` (enough for episodes of 8 steps
//! or more on average; shorter ones make the state ring, not the transition count, the limit).
//! 1e5 transitions take about 1.13 GB ([`ReplayBuffer::bytes_for`]).
//!
//! The buffer is a pure function of the sequence of [`Experience`] records pushed into it, so
//! the experience log rebuilds it exactly on resume.

use serde::{Deserialize, Serialize};
use tenon_core::action::same_place;
use tenon_core::{Action, Rng};

use crate::error::AgentError;
use crate::learner::{ObsBatch, TrainBatch};
use crate::network::{IMAGE_PIXELS, VECTOR_LEN};
use tenon_core::check::Limit;

/// An observation as stored: pixels and the pose/wrench vector (SI).
#[derive(Debug, Clone, PartialEq)]
pub struct StoredObs {
    /// 100x100 pixels, row-major.
    pub image: Vec<u8>,
    /// `[x, y, z, rx, ry, rz, Fx, Fy, Fz, Mx, My, Mz]`.
    pub vector: [f32; VECTOR_LEN],
}

impl StoredObs {
    /// From the task's observation; an error when it has no image or one of the wrong size, or
    /// a value that is not finite.
    pub fn from_observation(obs: &tenon_task::Observation) -> Result<Self, AgentError> {
        let image = obs.image.as_ref().ok_or_else(|| {
            AgentError::Observation("the agent needs a camera image; the cell gave none".into())
        })?;
        if image.len() != IMAGE_PIXELS {
            return Err(AgentError::Observation(format!(
                "image of {} pixels, the network takes {IMAGE_PIXELS}",
                image.len()
            )));
        }
        let mut vector = [0.0_f32; VECTOR_LEN];
        for (v, x) in vector.iter_mut().zip(obs.pose.iter().chain(&obs.wrench)) {
            if !x.is_finite() {
                return Err(AgentError::Observation(format!(
                    "pose/wrench value {x} is not finite"
                )));
            }
            let x32 = *x as f32;
            *v = x32;
        }
        Ok(Self {
            image: image.clone(),
            vector,
        })
    }

    /// A batch of one.
    pub fn to_batch(&self) -> ObsBatch {
        ObsBatch {
            images: self.image.clone(),
            vectors: self.vector.to_vec(),
        }
    }
}

/// What the buffer is fed, one record per environment event.
#[derive(Debug, Clone, PartialEq)]
pub enum Experience {
    /// An episode starts in this observation.
    Reset(StoredObs),
    /// A step of the open episode.
    Step {
        /// The action.
        action: Action,
        /// The step's reward.
        reward: f32,
        /// The episode ended in a terminal state (success, failure, TCS abort).
        terminated: bool,
        /// The episode was cut (step limit, or an interruption).
        truncated: bool,
        /// The episode ended in success (the peg in the hole; only on a terminated step): what
        /// a cell knows from the TCP's depth, and what self-imitation reads.
        success: bool,
        /// The action came from the teacher (`TrainConfig::demo_policy`): a demonstration
        /// episode, or a teacher step inside the agent's own (`teacher_step_fraction`).
        demo: bool,
        /// The teacher's action in this step's state when the agent acted instead: its
        /// label for the large-margin loss (`TrainConfig::teacher_labels`, as DAgger labels
        /// the states the learner reaches). `None` when the teacher did not label it, and on
        /// demonstrations (their label is the action).
        taught: Option<Action>,
        /// The observation after the step.
        next: StoredObs,
    },
}

/// Size and return horizon.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ReplayConfig {
    /// Transitions kept. Default 1e5 (table 1).
    pub capacity: usize,
    /// Steps `k` of the return. Default 4 (table 1).
    pub n_step: usize,
    /// Discount `g`. Default 0.95 (table 1).
    pub gamma: f64,
    /// Self-imitation: when an episode ends in success, the agent's own actions in it become
    /// their steps' labels for the large-margin loss, as a teacher's would (a step the
    /// teacher took or labelled keeps the teacher's), except the steps of its loops: a run of
    /// steps that brought the TCP back to where it was (a dither, a press that moved
    /// nothing) is not taught, since it achieved nothing. What a run without a teacher, on a
    /// cell, learns its greedy policy from besides the returns. Default off (and then not
    /// written out).
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub self_imitation: bool,
    /// Hindsight aim, millimetres: when an episode ends in success, where its peg went in is
    /// where the hole was (the pose of the step that inserted it, in the frame every pose of
    /// the episode is in), and each of its steps that was farther from there than this along
    /// either axis takes the move over that place as its label ([`tenon_task::policy::aim_at`],
    /// the guided search's move). The cell learns it by inserting, so a run without a teacher
    /// can use it; what a shifted camera makes the agent misjudge is the aim, and this labels
    /// exactly that. Steps within it fall to `self_imitation`, if on. Default off (and then not
    /// written out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hindsight_aim_mm: Option<f64>,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        Self {
            capacity: 100_000,
            n_step: 4,
            gamma: 0.95,
            self_imitation: false,
            hindsight_aim_mm: None,
        }
    }
}

impl ReplayConfig {
    /// States the buffer holds: an episode of `T` steps takes `T + 1` (the module doc).
    pub fn states(&self) -> usize {
        self.capacity + self.capacity / 8 + 1
    }

    /// Checks the values.
    pub fn validate(&self) -> Result<(), AgentError> {
        tenon_core::check::check_all(&[
            (
                "replay.capacity",
                self.capacity as f64,
                Limit::closed(
                    2.0,
                    2e6,
                    "transitions",
                    "a state is about 10 kB: 2e6 is 20 GB",
                ),
            ),
            (
                "replay.n_step",
                self.n_step as f64,
                Limit::closed(1.0, 1000.0, "steps", "an n-step return's horizon"),
            ),
            (
                "replay.gamma",
                self.gamma,
                Limit::closed(0.0, 1.0, "", "a discount"),
            ),
        ])
        .map_err(|e| AgentError::Config(e.to_string()))?;
        if let Some(aim) = self.hindsight_aim_mm {
            tenon_core::check::check_all(&[(
                "replay.hindsight_aim_mm",
                aim,
                Limit::closed(
                    0.05,
                    5.0,
                    "mm",
                    "an aim tolerance between the smallest step and the start disc",
                ),
            )])
            .map_err(|e| AgentError::Config(e.to_string()))?;
        }
        Ok(())
    }
}

const TERMINATED: u8 = 1;
const TRUNCATED: u8 = 2;
const DEMO: u8 = 4;
/// `t_taught` of a transition the teacher did not label.
const UNTAUGHT: u8 = u8::MAX;

/// The buffer.
#[derive(Debug, Clone)]
pub struct ReplayBuffer {
    cfg: ReplayConfig,
    state_capacity: usize,
    images: Vec<u8>,
    vectors: Vec<f32>,
    /// Id of the next state written; state `s` lives in slot `s % state_capacity`.
    states_written: u64,
    t_state: Vec<u64>,
    t_next: Vec<u64>,
    t_action: Vec<u8>,
    t_reward: Vec<f32>,
    t_flags: Vec<u8>,
    /// The teacher's label of each transition ([`UNTAUGHT`]: none).
    t_taught: Vec<u8>,
    /// Id of the next transition written.
    transitions_written: u64,
    /// Oldest transition still whole (its states not overwritten).
    oldest: u64,
    /// The state the open episode is in.
    current: Option<u64>,
    /// Id of the open episode's first transition (self-imitation labels the episode from it).
    episode_first: u64,
}

fn slot(id: u64, cap: usize) -> usize {
    // cap fits usize, so the remainder does too.
    (id % cap as u64) as usize
}

impl ReplayBuffer {
    /// An empty buffer; memory grows as it fills.
    pub fn new(cfg: ReplayConfig) -> Result<Self, AgentError> {
        cfg.validate()?;
        Ok(Self {
            cfg,
            state_capacity: cfg.states(),
            images: Vec::new(),
            vectors: Vec::new(),
            states_written: 0,
            t_state: Vec::new(),
            t_next: Vec::new(),
            t_action: Vec::new(),
            t_reward: Vec::new(),
            t_flags: Vec::new(),
            t_taught: Vec::new(),
            transitions_written: 0,
            oldest: 0,
            current: None,
            episode_first: 0,
        })
    }

    /// The buffer as it is after `states` states (records) and `transitions` steps were
    /// pushed, holding none of them: pushing the records that follow, from an episode's reset
    /// on, leaves it as pushing every record would have, in everything it samples and labels,
    /// once the states before that reset are gone from it. What a resume reads the log's tail
    /// into ([`crate::explog::LogSurvey::restore_window`]). The slots the records before would
    /// have filled are zero, as long as a full history's would be.
    pub fn starting_at(
        cfg: ReplayConfig,
        states: u64,
        transitions: u64,
    ) -> Result<Self, AgentError> {
        let mut b = Self::new(cfg)?;
        if transitions > states {
            return Err(AgentError::ExperienceLog(format!(
                "{transitions} steps among {states} records"
            )));
        }
        let held_states =
            usize::try_from(states).map_or(b.state_capacity, |s| s.min(b.state_capacity));
        let held = usize::try_from(transitions).map_or(cfg.capacity, |t| t.min(cfg.capacity));
        b.images = vec![0; held_states * IMAGE_PIXELS];
        b.vectors = vec![0.0; held_states * VECTOR_LEN];
        b.t_state = vec![0; held];
        b.t_next = vec![0; held];
        b.t_action = vec![0; held];
        b.t_reward = vec![0.0; held];
        b.t_flags = vec![0; held];
        b.t_taught = vec![UNTAUGHT; held];
        b.states_written = states;
        b.transitions_written = transitions;
        b.oldest = transitions;
        b.episode_first = transitions;
        Ok(b)
    }

    /// Bytes the buffer's states and transitions take now ([`ReplayBuffer::bytes_for`] once
    /// it is full).
    pub fn bytes(&self) -> usize {
        self.images.len()
            + self.vectors.len() * 4
            + (self.t_state.len() + self.t_next.len()) * 8
            + self.t_reward.len() * 4
            + self.t_action.len()
            + self.t_flags.len()
            + self.t_taught.len()
    }

    /// Bytes a full buffer of `capacity` transitions takes.
    pub fn bytes_for(capacity: usize) -> usize {
        let states = capacity + capacity / 8 + 1;
        states * (IMAGE_PIXELS + VECTOR_LEN * 4) + capacity * (8 + 8 + 1 + 4 + 1 + 1)
    }

    /// The configuration.
    pub fn config(&self) -> &ReplayConfig {
        &self.cfg
    }

    /// Transitions that can be sampled.
    pub fn len(&self) -> usize {
        // Bounded by the capacity.
        (self.transitions_written - self.oldest) as usize
    }

    /// Nothing to sample yet.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Transitions pushed since the buffer was made.
    pub fn transitions_written(&self) -> u64 {
        self.transitions_written
    }

    /// An episode is open (a reset without its last step yet).
    pub fn episode_open(&self) -> bool {
        self.current.is_some()
    }

    /// The observation the open episode is in.
    pub fn current_observation(&self) -> Option<StoredObs> {
        self.current.map(|s| self.state(s))
    }

    fn push_state(&mut self, obs: &StoredObs) -> u64 {
        let id = self.states_written;
        let s = slot(id, self.state_capacity);
        if self.vectors.len() < self.state_capacity * VECTOR_LEN {
            self.images.extend_from_slice(&obs.image);
            self.vectors.extend_from_slice(&obs.vector);
        } else {
            self.images[s * IMAGE_PIXELS..(s + 1) * IMAGE_PIXELS].copy_from_slice(&obs.image);
            self.vectors[s * VECTOR_LEN..(s + 1) * VECTOR_LEN].copy_from_slice(&obs.vector);
        }
        self.states_written += 1;
        // Transitions whose state has just been overwritten are gone.
        let first_state = self
            .states_written
            .saturating_sub(self.state_capacity as u64);
        while self.oldest < self.transitions_written
            && self.t_state[slot(self.oldest, self.cfg.capacity)] < first_state
        {
            self.oldest += 1;
        }
        id
    }

    fn state(&self, id: u64) -> StoredObs {
        let s = slot(id, self.state_capacity);
        let mut vector = [0.0; VECTOR_LEN];
        vector.copy_from_slice(&self.vectors[s * VECTOR_LEN..(s + 1) * VECTOR_LEN]);
        StoredObs {
            image: self.images[s * IMAGE_PIXELS..(s + 1) * IMAGE_PIXELS].to_vec(),
            vector,
        }
    }

    fn append_state(&self, id: u64, out: &mut ObsBatch) {
        let s = slot(id, self.state_capacity);
        out.images
            .extend_from_slice(&self.images[s * IMAGE_PIXELS..(s + 1) * IMAGE_PIXELS]);
        out.vectors
            .extend_from_slice(&self.vectors[s * VECTOR_LEN..(s + 1) * VECTOR_LEN]);
    }

    /// Feeds one record. A step with no open episode, or an action out of range, is an error
    /// and changes nothing.
    pub fn push(&mut self, record: &Experience) -> Result<(), AgentError> {
        match record {
            Experience::Reset(obs) => {
                check_obs(obs)?;
                let id = self.push_state(obs);
                self.current = Some(id);
                self.episode_first = self.transitions_written;
            }
            Experience::Step {
                action,
                reward,
                terminated,
                truncated,
                success,
                demo,
                taught,
                next,
            } => {
                let Some(state) = self.current else {
                    return Err(AgentError::ExperienceLog(
                        "a step with no episode open (missing reset)".into(),
                    ));
                };
                if !reward.is_finite() {
                    return Err(AgentError::ExperienceLog(format!(
                        "step with action {} and reward {reward}",
                        action.index()
                    )));
                }
                check_obs(next)?;
                let next_id = self.push_state(next);
                let t = slot(self.transitions_written, self.cfg.capacity);
                let flags = (u8::from(*terminated) * TERMINATED)
                    | (u8::from(*truncated) * TRUNCATED)
                    | (u8::from(*demo) * DEMO);
                let label = taught.map_or(UNTAUGHT, u8::from);
                if self.t_state.len() < self.cfg.capacity {
                    self.t_state.push(state);
                    self.t_next.push(next_id);
                    self.t_action.push(u8::from(*action));
                    self.t_reward.push(*reward);
                    self.t_flags.push(flags);
                    self.t_taught.push(label);
                } else {
                    self.t_state[t] = state;
                    self.t_next[t] = next_id;
                    self.t_action[t] = u8::from(*action);
                    self.t_reward[t] = *reward;
                    self.t_flags[t] = flags;
                    self.t_taught[t] = label;
                }
                self.transitions_written += 1;
                let first = self
                    .transitions_written
                    .saturating_sub(self.cfg.capacity as u64);
                self.oldest = self.oldest.max(first);
                self.current = if *terminated || *truncated {
                    None
                } else {
                    Some(next_id)
                };
                if *success && (self.cfg.self_imitation || self.cfg.hindsight_aim_mm.is_some()) {
                    self.label_successful_episode(next_id);
                }
            }
        }
        Ok(())
    }

    /// Labels the episode that just succeeded, in state `inserted`: each of its transitions
    /// still held, neither the teacher's nor labelled by it, takes the move over where the peg
    /// went in (hindsight aim) when it was off by more than the tolerance, and otherwise its
    /// own action (self-imitation) when it lies on the episode's loop-erased path
    /// ([`Self::loop_free`]), as configured.
    fn label_successful_episode(&mut self, inserted: u64) {
        let hole = self.pose(inserted);
        let hole = [hole[0], hole[1]];
        let first = self.episode_first.max(self.oldest);
        // The path is only for self-imitation: hindsight aim alone labels by pose.
        let on_path = if self.cfg.self_imitation {
            self.loop_free(first, inserted)
        } else {
            Vec::new()
        };
        for (i, g) in (first..self.transitions_written).enumerate() {
            let on_path = on_path.get(i).copied().unwrap_or(false);
            let t = slot(g, self.cfg.capacity);
            if self.t_flags[t] & DEMO != 0 || self.t_taught[t] != UNTAUGHT {
                continue;
            }
            let aim = self.cfg.hindsight_aim_mm.and_then(|tolerance_mm| {
                tenon_task::policy::aim_at(&self.pose(self.t_state[t]), hole, tolerance_mm * 1e-3)
            });
            match aim {
                Some(a) => self.t_taught[t] = u8::from(a),
                None if self.cfg.self_imitation && on_path => self.t_taught[t] = self.t_action[t],
                None => {}
            }
        }
    }

    /// The TCP pose (m, rad) of state `id`: the first six values of its vector.
    fn pose(&self, id: u64) -> [f64; 6] {
        let v = slot(id, self.state_capacity) * VECTOR_LEN;
        let mut pose = [0.0; 6];
        for (p, x) in pose.iter_mut().zip(&self.vectors[v..v + 6]) {
            *p = f64::from(*x);
        }
        pose
    }

    /// Which of the transitions from `first` to the last written lie on the episode's path
    /// with its loops erased: a run of steps that brings the TCP back to where it was (a
    /// dither, +y then -y; a stall pressing on the plate; a turn and its undoing) achieved
    /// nothing, so self-imitation does not teach it. Of a place visited more than once, the
    /// step that left it last is the one kept. Two poses are one place when every coordinate
    /// is within half the smallest move ([`same_place`]: 0.05 mm, 0.025 deg).
    fn loop_free(&self, first: u64, end: u64) -> Vec<bool> {
        let poses: Vec<[f64; 6]> = (first..self.transitions_written)
            .map(|g| self.pose(self.t_state[slot(g, self.cfg.capacity)]))
            .chain(std::iter::once(self.pose(end)))
            .collect();
        // The loop-erased path as indices into `poses`; its last is always the pose just
        // taken, so each entry but the last is left by the step of its own index. Each pose
        // is compared with the path so far: quadratic in the episode's length at worst, once
        // per successful episode.
        let mut path: Vec<usize> = Vec::with_capacity(poses.len());
        for (i, pose) in poses.iter().enumerate() {
            match path.iter().rposition(|&j| same_place(&poses[j], pose)) {
                Some(k) => {
                    path.truncate(k);
                    path.push(i);
                }
                None => path.push(i),
            }
        }
        let mut on_path = vec![false; poses.len() - 1];
        for &j in &path[..path.len() - 1] {
            on_path[j] = true;
        }
        on_path
    }

    /// The n-step window from transition `g`: (return, bootstrap discount, bootstrap state).
    fn window(&self, g: u64) -> (f64, f64, u64) {
        let cap = self.cfg.capacity;
        let mut ret = 0.0;
        let mut discount = 1.0;
        let mut j = g;
        loop {
            let t = slot(j, cap);
            ret += discount * f64::from(self.t_reward[t]);
            discount *= self.cfg.gamma;
            let flags = self.t_flags[t];
            if flags & TERMINATED != 0 {
                return (ret, 0.0, self.t_next[t]);
            }
            let last = j + 1 >= self.transitions_written
                || j + 1 - g >= self.cfg.n_step as u64
                || flags & TRUNCATED != 0
                // The next transition starts elsewhere: an episode end the flags do not show.
                || self.t_state[slot(j + 1, cap)] != self.t_next[t];
            if last {
                return (ret, discount, self.t_next[t]);
            }
            j += 1;
        }
    }

    /// `batch` transitions drawn uniformly, with their n-step returns; an error when empty.
    pub fn sample(&self, batch: usize, rng: &mut Rng) -> Result<TrainBatch, AgentError> {
        if self.is_empty() {
            return Err(AgentError::Config("sampling an empty replay buffer".into()));
        }
        let mut out = TrainBatch::default();
        out.obs.images.reserve(batch * IMAGE_PIXELS);
        out.next.images.reserve(batch * IMAGE_PIXELS);
        for _ in 0..batch {
            let g = self.oldest + rng.below(self.len() as u64);
            let (ret, discount, next) = self.window(g);
            let t = slot(g, self.cfg.capacity);
            self.append_state(self.t_state[t], &mut out.obs);
            self.append_state(next, &mut out.next);
            out.actions.push(u32::from(self.t_action[t]));
            // The large-margin loss favours the teacher's action: the one taken on a
            // demonstration, its label on a step the agent took.
            let (demo, label) = if self.t_flags[t] & DEMO != 0 {
                (true, self.t_action[t])
            } else if self.t_taught[t] != UNTAUGHT {
                (true, self.t_taught[t])
            } else {
                (false, self.t_action[t])
            };
            out.demo.push(demo);
            out.demo_actions.push(u32::from(label));
            {
                out.returns.push(ret as f32);
                out.bootstrap_discount.push(discount as f32);
            }
        }
        Ok(out)
    }
}

/// What a buffer holds, in the terms it samples and labels in: the counters, the open
/// episode, and each transition still whole with its states, label and n-step window. Two
/// buffers that agree on it sample the same batches from the same draws, now and after any
/// further pushes.
#[cfg(test)]
#[derive(Debug, PartialEq)]
pub(crate) struct HeldView {
    counters: (u64, u64, u64),
    open: Option<(StoredObs, u64)>,
    transitions: Vec<HeldTransition>,
}

/// A transition as [`HeldView`] has it: state, next state, action, reward bits, flags, label,
/// and its window's return and discount bits with the state it bootstraps from.
#[cfg(test)]
type HeldTransition = (StoredObs, StoredObs, u8, u32, u8, u8, (u64, u64, StoredObs));

#[cfg(test)]
impl ReplayBuffer {
    /// The buffer's [`HeldView`].
    pub(crate) fn held_view(&self) -> HeldView {
        let transitions = (self.oldest..self.transitions_written)
            .map(|g| {
                let t = slot(g, self.cfg.capacity);
                let (ret, discount, next) = self.window(g);
                (
                    self.state(self.t_state[t]),
                    self.state(self.t_next[t]),
                    self.t_action[t],
                    self.t_reward[t].to_bits(),
                    self.t_flags[t],
                    self.t_taught[t],
                    (ret.to_bits(), discount.to_bits(), self.state(next)),
                )
            })
            .collect();
        HeldView {
            counters: (self.states_written, self.transitions_written, self.oldest),
            open: self.current.map(|s| (self.state(s), self.episode_first)),
            transitions,
        }
    }
}

/// Episodes of 1 to `max_len` steps, some ending in success, some cut by the time limit, the
/// last left open; distinct observations; every label kind.
#[cfg(test)]
pub(crate) fn test_history(records: usize, seed: u64, max_len: u64) -> Vec<Experience> {
    let mut rng = Rng::seed_from_u64(seed);
    let mut out = Vec::new();
    let mut tag = 0u8;
    let mut next_obs = |rng: &mut Rng| {
        tag = tag.wrapping_add(1);
        StoredObs {
            image: vec![tag; IMAGE_PIXELS],
            vector: [rng.uniform() as f32; VECTOR_LEN],
        }
    };
    while out.len() < records {
        out.push(Experience::Reset(next_obs(&mut rng)));
        let len = 1 + rng.below(max_len);
        for k in 0..len {
            if out.len() >= records {
                break;
            }
            let last = k + 1 == len;
            let terminated = last && rng.below(2) == 0;
            let demo = rng.below(4) == 0;
            out.push(Experience::Step {
                action: Action::wrapping(rng.below(33) as usize),
                reward: rng.uniform_range(-1.0, 1.0) as f32,
                terminated,
                truncated: last && !terminated,
                success: terminated && rng.below(3) > 0,
                demo,
                taught: (!demo && rng.below(5) == 0)
                    .then(|| Action::wrapping(rng.below(33) as usize)),
                next: next_obs(&mut rng),
            });
        }
    }
    out
}

fn check_obs(obs: &StoredObs) -> Result<(), AgentError> {
    if obs.image.len() != IMAGE_PIXELS || obs.vector.iter().any(|v| !v.is_finite()) {
        return Err(AgentError::Observation(format!(
            "stored observation with {} pixels or a non-finite value",
            obs.image.len()
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn obs(tag: u8) -> StoredObs {
        StoredObs {
            image: vec![tag; IMAGE_PIXELS],
            vector: [f32::from(tag); VECTOR_LEN],
        }
    }

    /// An observation with the TCP at (x, y) mm in the plate's plane, the rest zero.
    fn at(x_mm: f32, y_mm: f32) -> StoredObs {
        let mut o = obs(1);
        o.vector = [0.0; VECTOR_LEN];
        o.vector[0] = x_mm * 1e-3;
        o.vector[1] = y_mm * 1e-3;
        o
    }

    fn step(tag: u8, reward: f32, terminated: bool, truncated: bool) -> Experience {
        Experience::Step {
            action: Action::wrapping(usize::from(tag)),
            reward,
            terminated,
            truncated,
            success: false,
            demo: tag.is_multiple_of(2),
            taught: None,
            next: obs(tag),
        }
    }

    fn buffer(capacity: usize, n_step: usize, gamma: f64) -> ReplayBuffer {
        ReplayBuffer::new(ReplayConfig {
            capacity,
            n_step,
            gamma,
            ..ReplayConfig::default()
        })
        .unwrap_or_else(|e| panic!("{e}"))
    }

    fn feed(b: &mut ReplayBuffer, records: &[Experience]) {
        for r in records {
            b.push(r).unwrap_or_else(|e| panic!("{e}"));
        }
    }

    /// Returns of every stored transition by id, oldest first, as (return, discount, next tag).
    fn windows(b: &ReplayBuffer) -> Vec<(f64, f64, u8)> {
        (b.oldest..b.transitions_written)
            .map(|g| {
                let (r, d, next) = b.window(g);
                (r, d, b.state(next).image[0])
            })
            .collect()
    }

    fn close(a: &[(f64, f64, u8)], b: &[(f64, f64, u8)]) {
        assert_eq!(a.len(), b.len(), "{a:?} vs {b:?}");
        for (x, y) in a.iter().zip(b) {
            assert!(
                (x.0 - y.0).abs() < 1e-6 && (x.1 - y.1).abs() < 1e-9 && x.2 == y.2,
                "{a:?} vs {b:?}"
            );
        }
    }

    #[test]
    fn a_buffer_started_at_a_reset_before_its_oldest_state_is_the_one_every_record_makes() {
        for (capacity, self_imitation, hindsight) in
            [(40, true, Some(0.5)), (40, false, None), (7, true, None)]
        {
            let cfg = ReplayConfig {
                capacity,
                n_step: 3,
                gamma: 0.9,
                self_imitation,
                hindsight_aim_mm: hindsight,
            };
            for records in [30, 150, 401] {
                let h = test_history(records, records as u64, 12);
                let mut whole = ReplayBuffer::new(cfg).unwrap_or_else(|e| panic!("{e}"));
                feed(&mut whole, &h);
                let oldest_state = records.saturating_sub(cfg.states());
                let mut steps = 0;
                let mut starts = 0;
                for (r, rec) in h.iter().enumerate() {
                    if r > oldest_state {
                        break;
                    }
                    if matches!(rec, Experience::Reset(_)) {
                        let mut tail = ReplayBuffer::starting_at(cfg, r as u64, steps)
                            .unwrap_or_else(|e| panic!("{e}"));
                        feed(&mut tail, &h[r..]);
                        assert_eq!(
                            tail.held_view(),
                            whole.held_view(),
                            "capacity {capacity}, {records} records, from record {r}"
                        );
                        let mut rng_a = Rng::seed_from_u64(3);
                        let mut rng_b = Rng::seed_from_u64(3);
                        assert_eq!(
                            tail.sample(16, &mut rng_a).ok(),
                            whole.sample(16, &mut rng_b).ok()
                        );
                        starts += 1;
                    } else {
                        steps += 1;
                    }
                }
                assert!(starts > 0);
            }
        }
        // Steps cannot outnumber the records they are among.
        assert!(ReplayBuffer::starting_at(ReplayConfig::default(), 3, 4).is_err());
    }

    #[test]
    fn three_step_returns_inside_an_episode_and_up_to_a_terminal() {
        let mut b = buffer(100, 3, 0.5);
        // s0 -1-> s1 -2-> s2 -3-> s3 -4-> s4 (terminal)
        feed(
            &mut b,
            &[
                Experience::Reset(obs(0)),
                step(1, 1.0, false, false),
                step(2, 2.0, false, false),
                step(3, 3.0, false, false),
                step(4, 4.0, true, false),
            ],
        );
        close(
            &windows(&b),
            &[
                (1.0 + 0.5 * 2.0 + 0.25 * 3.0, 0.125, 3),
                (2.0 + 0.5 * 3.0 + 0.25 * 4.0, 0.0, 4),
                (3.0 + 0.5 * 4.0, 0.0, 4),
                (4.0, 0.0, 4),
            ],
        );
    }

    #[test]
    fn a_truncation_bootstraps_from_the_state_it_cut_in() {
        let mut b = buffer(100, 4, 0.9);
        feed(
            &mut b,
            &[
                Experience::Reset(obs(0)),
                step(1, 1.0, false, false),
                step(2, 1.0, false, true),
                // The next episode must not leak into the windows of the first.
                Experience::Reset(obs(10)),
                step(11, 5.0, false, false),
            ],
        );
        close(
            &windows(&b),
            &[
                (1.9, 0.81, 2),
                (1.0, 0.9, 2),
                // The newest transition bootstraps from its own next state.
                (5.0, 0.9, 11),
            ],
        );
    }

    #[test]
    fn one_step_is_plain_q_learning() {
        let mut b = buffer(100, 1, 0.95);
        feed(
            &mut b,
            &[
                Experience::Reset(obs(0)),
                step(1, 0.5, false, false),
                step(2, -1.0, true, false),
            ],
        );
        close(&windows(&b), &[(0.5, 0.95, 1), (-1.0, 0.0, 2)]);
    }

    #[test]
    fn the_ring_keeps_the_newest_transitions_and_their_states() {
        let mut b = buffer(4, 2, 0.5);
        let mut records = vec![Experience::Reset(obs(0))];
        for k in 1..=9 {
            records.push(step(k, f32::from(k), false, false));
        }
        feed(&mut b, &records);
        assert_eq!(b.len(), 4);
        // Transitions 6..9 (rewards 6..9); each window sees the next reward unless newest.
        close(
            &windows(&b),
            &[
                (6.0 + 3.5, 0.25, 7),
                (7.0 + 4.0, 0.25, 8),
                (8.0 + 4.5, 0.25, 9),
                (9.0, 0.5, 9),
            ],
        );
        // And the stored states are the right ones.
        let t = slot(b.oldest, 4);
        assert_eq!(b.state(b.t_state[t]).image[0], 5);
    }

    #[test]
    fn short_episodes_make_the_state_ring_the_limit() {
        let mut b = buffer(8, 1, 0.5);
        for k in 0..40_u8 {
            feed(
                &mut b,
                &[Experience::Reset(obs(k)), step(k, 1.0, true, false)],
            );
        }
        // 10 state slots hold 5 one-step episodes.
        assert_eq!(b.len(), 5);
        for g in b.oldest..b.transitions_written {
            let t = slot(g, 8);
            let s = b.state(b.t_state[t]).image[0];
            let n = b.state(b.t_next[t]).image[0];
            assert_eq!(s, n, "state and next of one episode");
        }
    }

    #[test]
    fn self_imitation_labels_a_successful_episode_with_its_own_actions() {
        // Episode A fails (terminated, no success); episode B succeeds: an agent's step, a
        // teacher's step, a step the teacher labelled with action 32, and the last step.
        let own = |tag: u8, terminated: bool, success: bool, taught: Option<usize>| {
            let mut r = step(tag, 0.0, terminated, false);
            if let Experience::Step {
                demo,
                success: s,
                taught: t,
                ..
            } = &mut r
            {
                *demo = false;
                *s = success;
                *t = taught.map(Action::wrapping);
            }
            r
        };
        let teacher = step(4, 0.0, false, false);
        let records = vec![
            Experience::Reset(obs(1)),
            own(3, false, false, None),
            own(5, true, false, None),
            Experience::Reset(obs(7)),
            own(9, false, false, None),
            teacher,
            own(11, false, false, Some(32)),
            own(13, true, true, None),
        ];
        let labels = |on: bool| {
            let mut b = buffer(16, 3, 0.9);
            b.cfg.self_imitation = on;
            feed(&mut b, &records);
            (0..b.len()).map(|t| b.t_taught[t]).collect::<Vec<u8>>()
        };
        let u = UNTAUGHT;
        assert_eq!(labels(false), vec![u, u, u, u, 32, u]);
        // The failed episode stays unlabelled; the successful one's own steps take their
        // actions, the teacher's step keeps its flag and the teacher's label stays.
        assert_eq!(labels(true), vec![u, u, 9, u, 32, 13]);
        // A wrapped buffer labels only what it still holds.
        let mut b = buffer(2, 1, 0.9);
        b.cfg.self_imitation = true;
        feed(&mut b, &records);
        assert_eq!(b.len(), 2);
        let held: Vec<u8> = (b.oldest..b.transitions_written)
            .map(|g| b.t_taught[slot(g, 2)])
            .collect();
        assert_eq!(held, vec![32, 13]);
    }

    #[test]
    fn hindsight_aim_labels_the_moves_over_where_the_peg_went_in() {
        // The agent's steps at x = 3, 2.2, 0.8 mm then over the hole at 0.1 mm, inserted at
        // (0, 0): the first three take the move toward it that does not overshoot (-x 1 mm,
        // -x 1 mm, -x 0.5 mm); the one within 0.5 mm keeps no label, or its own action with
        // self-imitation. A failed episode is never labelled.
        let own =
            |action: usize, next: StoredObs, terminated: bool, success: bool| Experience::Step {
                action: Action::wrapping(action),
                reward: 0.0,
                terminated,
                truncated: false,
                success,
                demo: false,
                taught: None,
                next,
            };
        let episode = |success: bool| {
            vec![
                Experience::Reset(at(3.0, 0.2)),
                own(14, at(2.2, 0.2), false, false),
                own(14, at(0.8, -0.1), false, false),
                own(14, at(0.1, 0.0), false, false),
                own(13, at(0.0, 0.0), true, success),
            ]
        };
        let labels = |records: &[Experience], sil: bool| {
            let mut b = buffer(16, 1, 0.9);
            b.cfg.hindsight_aim_mm = Some(0.5);
            b.cfg.self_imitation = sil;
            feed(&mut b, records);
            (0..b.len()).map(|t| b.t_taught[t]).collect::<Vec<u8>>()
        };
        // -x (direction 1) in the large and the medium step: indices 5 and 4.
        let (u, big, mid) = (UNTAUGHT, 5, 4);
        assert_eq!(labels(&episode(true), false), vec![big, big, mid, u]);
        assert_eq!(labels(&episode(true), true), vec![big, big, mid, 13]);
        assert_eq!(labels(&episode(false), true), vec![u, u, u, u]);
        // Out of range: refused.
        for bad in [0.0, 0.01, 6.0, f64::NAN] {
            let cfg = ReplayConfig {
                hindsight_aim_mm: Some(bad),
                ..ReplayConfig::default()
            };
            assert!(cfg.validate().is_err(), "{bad}");
        }
    }

    #[test]
    fn self_imitation_skips_the_loops_of_a_successful_episode() {
        // From x = 3 mm: +y and -y back (a dither), a press that moves nothing, then -x twice
        // and a smaller -x that inserts. The dither and the press achieved nothing and keep
        // no label; of the start, held three times, the step that left it last is labelled.
        let own = |action: usize, next: StoredObs, terminated: bool| Experience::Step {
            action: Action::wrapping(action),
            reward: 0.0,
            terminated,
            truncated: false,
            success: terminated,
            demo: false,
            taught: None,
            next,
        };
        let records = vec![
            Experience::Reset(at(3.0, 0.0)),
            own(8, at(3.0, 0.5), false),
            own(7, at(3.0, 0.0), false),
            own(0, at(3.0, 0.02), false),
            own(5, at(2.0, 0.0), false),
            own(5, at(1.0, 0.0), false),
            own(4, at(0.5, 0.0), true),
        ];
        let mut b = buffer(16, 1, 0.9);
        b.cfg.self_imitation = true;
        feed(&mut b, &records);
        let labels: Vec<u8> = (0..b.len()).map(|t| b.t_taught[t]).collect();
        let u = UNTAUGHT;
        assert_eq!(labels, vec![u, u, u, 5, 5, 4]);
    }

    #[test]
    fn a_teachers_label_travels_with_its_transition() {
        // Odd tags: the agent's steps, those divisible by 3 labelled by the teacher with
        // action 32; even tags: demonstrations, whose label is their own action.
        let mut b = buffer(100, 1, 0.5);
        let mut records = vec![Experience::Reset(obs(0))];
        for k in 1..=30u8 {
            let mut r = step(k, 0.0, false, false);
            if let Experience::Step { taught, demo, .. } = &mut r
                && !*demo
                && k % 3 == 0
            {
                *taught = Some(Action::wrapping(32));
            }
            records.push(r);
        }
        feed(&mut b, &records);
        let s = b
            .sample(64, &mut Rng::seed_from_u64(5))
            .unwrap_or_else(|e| panic!("{e}"));
        let (mut labelled, mut own) = (0, 0);
        for i in 0..64 {
            // `step` makes a tag's action the tag itself (they are below 33 here).
            let (a, tag) = (s.actions[i], s.actions[i]);
            if tag.is_multiple_of(2) {
                assert!(s.demo[i] && s.demo_actions[i] == a, "{i}");
            } else if tag.is_multiple_of(3) {
                assert!(s.demo[i] && s.demo_actions[i] == 32, "{i}");
                labelled += 1;
            } else {
                assert!(!s.demo[i], "{i}");
                own += 1;
            }
        }
        assert!(labelled > 0 && own > 0);
    }

    #[test]
    fn sampling_covers_the_buffer_and_is_seeded() {
        let mut b = buffer(100, 2, 0.5);
        let mut records = vec![Experience::Reset(obs(0))];
        for k in 1..=20 {
            records.push(step(k, f32::from(k), k % 7 == 0, false));
            if k % 7 == 0 {
                records.push(Experience::Reset(obs(100 + k)));
            }
        }
        feed(&mut b, &records);
        let s1 = b
            .sample(64, &mut Rng::seed_from_u64(3))
            .unwrap_or_else(|e| panic!("{e}"));
        let s2 = b
            .sample(64, &mut Rng::seed_from_u64(3))
            .unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(s1, s2);
        assert_eq!(s1.obs.len(), 64);
        // The demo flag travels with its transition (even tags are demos here).
        for i in 0..64 {
            assert_eq!(s1.demo[i], s1.actions[i].is_multiple_of(2), "{i}");
        }
        assert_eq!(s1.next.images.len(), 64 * IMAGE_PIXELS);
        // Every sampled return is one of the buffer's windows.
        let all = windows(&b);
        for i in 0..64 {
            let r = f64::from(s1.returns[i]);
            assert!(all.iter().any(|w| (w.0 - r).abs() < 1e-5), "{r}");
        }
    }

    #[test]
    fn bad_records_are_refused_and_change_nothing() {
        let mut b = buffer(10, 2, 0.5);
        assert!(b.push(&step(1, 1.0, false, false)).is_err());
        assert!(b.sample(1, &mut Rng::seed_from_u64(0)).is_err());
        feed(&mut b, &[Experience::Reset(obs(0))]);
        let mut bad = obs(1);
        bad.image.pop();
        assert!(b.push(&Experience::Reset(bad)).is_err());
        assert!(b.push(&step(1, f32::NAN, false, false)).is_err());
        assert_eq!(b.len(), 0);
        assert_eq!(b.current_observation().map(|o| o.image[0]), Some(0));
    }

    #[test]
    fn a_full_paper_buffer_fits_in_one_and_a_half_gigabytes() {
        assert!(ReplayBuffer::bytes_for(100_000) < 1_500_000_000);
    }
}
