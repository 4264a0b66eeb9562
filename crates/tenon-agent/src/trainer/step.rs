//! One environment step of the loop, in named phases:
//!
//! 1. [`Trainer::begin_episode`]: a new episode when none is open (its seed, the teacher's
//!    reset, the reset record);
//! 2. [`Trainer::choose_action`]: the teacher, an ez-greedy repeat, a random draw (eq. 11) or
//!    the greedy action, in that order of precedence;
//! 3. [`Trainer::act`]: the move, the training time limit, the step record;
//! 4. [`Trainer::close_episode`]: the counters and the episode metrics when it ended;
//! 5. [`Trainer::finish_step`]: the gradient updates that fall on the step, the target copy,
//!    the evaluation and the checkpoint that are due; interruptible between two updates.
//!
//! The random draws happen in the order they always did, so that a run is bit for bit the
//! run a resume rebuilds.
//!
//! **Overlap.** When a step's gradient updates are due and the next step's action needs no
//! network (the teacher's, an ez-greedy repeat or a random draw), the next move runs on one
//! core while the updates run on the other ([`Trainer::step`]): the move does not depend on
//! the updates, nor the updates on the move, so the run is the same bits as one step after the
//! other (a test compares both). The next action is chosen first on copies of what choosing
//! changes (the exploration stream, the repeat, the teacher), kept only when it needs no
//! network; a greedy step waits for the updates as before. Not overlapped: a step that ends
//! an episode (the next one begins with a reset), a step with an evaluation or a checkpoint
//! due, a phase of more than [`MAX_OVERLAPPED_UPDATES`] updates (overlapped updates are not
//! interrupted by the stop flag, so Ctrl-C waits for at most that many), and the last step of
//! the budget.

use std::sync::atomic::Ordering;

use tenon_core::{Action, Rng};
use tenon_task::cell::Cell;
use tenon_task::eval::StepView;
use tenon_task::{Observation, Policy, StepResult, TaskError};

use super::{CELL_CHECKPOINT_S, CELL_CHECKPOINT_STEPS, EpisodeProgress, Trainer};
use crate::error::AgentError;
use crate::learner::{QLearner, UpdateStats, greedy};
use crate::replay::{Experience, StoredObs};

/// The most gradient updates a step may run beside the next move (see the module doc).
const MAX_OVERLAPPED_UPDATES: u32 = 4;

/// What choosing an action found: the action, or that it is the online network's greedy one.
enum Decision {
    Chosen(Choice),
    Greedy {
        demo: bool,
        taught: Option<Action>,
        epsilon: f64,
    },
}

/// Whom the step's action came from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Choice {
    pub(crate) action: Action,
    /// The teacher's: a demonstration for the large-margin loss.
    pub(crate) demo: bool,
    /// The teacher's action in the state, when the agent acted and the teacher labels its
    /// steps (`teacher_labels`).
    pub(crate) taught: Option<Action>,
    /// Epsilon at this step (for the episode metrics).
    pub(crate) epsilon: f64,
}

impl<C: Cell, L: QLearner> Trainer<C, L>
where
    TaskError: From<C::Error>,
{
    /// One environment step (starting an episode first when none is open), and the learning
    /// that falls on it.
    ///
    /// Where it can, the next step's move runs beside this step's gradient updates, and this
    /// call makes both steps (see the module doc): the same bits as two calls.
    pub fn step(&mut self) -> Result<(), AgentError> {
        self.begin_episode()?;
        let choice = self.choose_action()?;
        let result = self.act(choice)?;
        self.close_episode(&result, choice.epsilon)?;
        let ended = result.terminated || result.truncated;
        if self.updates_due() > 0
            && !ended
            && let Some(next) = self.choose_offline_for_overlap()?
        {
            return self.overlapped(next);
        }
        // Learning, target copy, evaluation, checkpoint: see `finish_step`.
        self.finish_step()?;
        Ok(())
    }

    /// Sets `counters.unfinished` to the gradient updates that fall on the step just taken,
    /// and returns how many.
    fn updates_due(&mut self) -> u32 {
        let steps = self.counters.env_steps;
        let due = steps > self.cfg.learning_starts && steps.is_multiple_of(self.cfg.train_every);
        let n = if due { self.cfg.gradient_steps } else { 0 };
        self.counters.unfinished = Some(n);
        n
    }

    /// The next step's action, if it needs no network and the next move may run beside this
    /// step's updates (see the module doc); otherwise nothing is changed and `None`.
    fn choose_offline_for_overlap(&mut self) -> Result<Option<Choice>, AgentError> {
        let steps = self.counters.env_steps;
        let updates = self.counters.unfinished.unwrap_or(0);
        if !self.overlap
            || updates > MAX_OVERLAPPED_UPDATES
            || steps >= self.cfg.total_steps
            || self.eval_due(steps)
            || self.checkpoint_due(steps)
            || self.stopping()
        {
            return Ok(None);
        }
        let saved = (
            self.explore_rng.clone(),
            self.counters.repeat,
            self.demo_policy.clone(),
        );
        match self.decide()? {
            Decision::Chosen(c) => Ok(Some(c)),
            Decision::Greedy { .. } => {
                (self.explore_rng, self.counters.repeat, self.demo_policy) = saved;
                Ok(None)
            }
        }
    }

    /// This step's gradient updates (on batches drawn as [`Trainer::learn`] draws them) beside
    /// the next step's move with `next`, then the rest of both steps in order.
    fn overlapped(&mut self, next: Choice) -> Result<(), AgentError> {
        let steps = self.counters.env_steps;
        let updates = self.counters.unfinished.unwrap_or(0);
        // The draws of the batches do not depend on the updates (the replay has no
        // priorities), so they may come first.
        let batches = (0..updates)
            .map(|_| {
                self.replay
                    .sample(self.cfg.batch_size, &mut self.sample_rng)
            })
            .collect::<Result<Vec<_>, _>>()?;
        let (env, learner) = (&mut self.env, &mut self.learner);
        let (moved, learned) = rayon::join(
            || env.step(next.action),
            || {
                batches
                    .iter()
                    .map(|b| learner.update(b))
                    .collect::<Result<Vec<_>, _>>()
            },
        );
        for stats in learned? {
            self.after_update(steps, &stats)?;
        }
        self.overlapped_steps += 1;
        // The rest of this step's phase: eval and checkpoint were not due.
        if steps.is_multiple_of(self.cfg.target_update_steps) {
            self.learner.sync_target();
        }
        self.counters.unfinished = None;
        let result = self.record_step(next, moved?)?;
        self.close_episode(&result, next.epsilon)?;
        self.updates_due();
        self.finish_step()?;
        Ok(())
    }

    /// Phase 1: opens an episode when none is: draws its seed, resets the cell and the teacher
    /// (when it may act), and logs the reset.
    fn begin_episode(&mut self) -> Result<(), AgentError> {
        if self.episode.is_some() {
            return Ok(());
        }
        let seed = self.episode_rng.next_u64();
        let first = self.env.reset(seed)?;
        let obs = StoredObs::from_observation(&first)?;
        let demo = self.counters.episodes < u64::from(self.cfg.demo_episodes);
        if demo || self.cfg.teacher_in_agent_episodes() {
            self.demo_policy.reset(seed);
            self.demo_policy
                .set_hole_estimate_error(self.env.hole_estimate_error_m());
            self.demo_policy
                .set_camera(self.env.cell().crop_rays().as_ref());
        }
        self.episode = Some(EpisodeProgress {
            seed,
            steps: 0,
            reward: 0.0,
            log_start: self.log.records(),
            demo,
        });
        self.watch(seed, &first, None);
        self.task_obs = Some(first);
        self.record(&Experience::Reset(obs))
    }

    /// Phase 2: the action. The teacher sees every step of an episode it may act in, so that
    /// its state follows the episode (and replays identically on resume); it acts in a
    /// demonstration episode, and on `teacher_step_fraction` of the agent's own steps.
    /// Otherwise an ez-greedy repeat goes on, or epsilon (eq. 11) draws a random action, or
    /// the online network's greedy action is taken.
    fn choose_action(&mut self) -> Result<Choice, AgentError> {
        match self.decide()? {
            Decision::Chosen(c) => Ok(c),
            Decision::Greedy {
                demo,
                taught,
                epsilon,
            } => {
                let obs = self
                    .replay
                    .current_observation()
                    .ok_or_else(lost_open_state)?;
                let q = self.learner.q_values(&obs.to_batch())?;
                let action = greedy(&q);
                if self.on_step.is_some() {
                    self.last_values = Some(q);
                }
                Ok(Choice {
                    action,
                    demo,
                    taught,
                    epsilon,
                })
            }
        }
    }

    /// [`Trainer::choose_action`] up to the network: every draw and the teacher's step, and
    /// the action unless it is the greedy one.
    fn decide(&mut self) -> Result<Decision, AgentError> {
        let demo_episode = self.episode.as_ref().is_some_and(|e| e.demo);
        // Only the greedy action reads the observation; the others need the episode open.
        if !self.replay.episode_open() {
            return Err(lost_open_state());
        }
        let teacher = if demo_episode || self.cfg.teacher_in_agent_episodes() {
            let task_obs = self.task_obs.as_ref().ok_or_else(|| {
                AgentError::ExperienceLog("the episode has no observation for the teacher".into())
            })?;
            Some(self.demo_policy.act(task_obs)?)
        } else {
            None
        };
        let demo = demo_episode
            || (self.cfg.teacher_step_fraction > 0.0
                && self.explore_rng.uniform() < self.cfg.teacher_step_fraction);
        let epsilon = self.cfg.epsilon.at(self.counters.env_steps);
        // On the agent's own steps, the teacher's action is their label when it labels them.
        let taught = teacher.filter(|_| !demo && self.cfg.teacher_labels);
        let action = match (self.counters.repeat, teacher) {
            (_, Some(a)) if demo => a,
            (Some((a, left)), _) if left > 0 => {
                self.counters.repeat = Some((a, left - 1));
                a
            }
            _ if self.explore_rng.uniform() < epsilon => {
                let a = Action::uniform(&mut self.explore_rng);
                if let Some(mu) = self.cfg.explore_repeat_exponent {
                    let n = zeta_duration(mu, self.cfg.explore_repeat_max, &mut self.explore_rng);
                    self.counters.repeat = Some((a, n - 1));
                }
                a
            }
            _ => {
                return Ok(Decision::Greedy {
                    demo,
                    taught,
                    epsilon,
                });
            }
        };
        Ok(Decision::Chosen(Choice {
            action,
            demo,
            taught,
            epsilon,
        }))
    }

    /// Phase 3: the move through the TCS, cut by the training time limit (a truncation, never
    /// a terminal), and its record (log first, then replay).
    fn act(&mut self, choice: Choice) -> Result<StepResult, AgentError> {
        let result = self.env.step(choice.action)?;
        self.record_step(choice, result)
    }

    /// [`Trainer::act`] after the move: the training time limit, the record, the counters.
    fn record_step(
        &mut self,
        choice: Choice,
        mut result: StepResult,
    ) -> Result<StepResult, AgentError> {
        let steps_in_episode = self.episode.as_ref().map_or(0, |e| e.steps) + 1;
        if self.cfg.train_max_steps > 0
            && steps_in_episode >= self.cfg.train_max_steps
            && !result.terminated
        {
            result.truncated = true;
        }
        let next = StoredObs::from_observation(&result.observation)?;
        self.task_obs = Some(result.observation.clone());
        let reward = result.reward as f32;
        self.record(&Experience::Step {
            action: choice.action,
            reward,
            terminated: result.terminated,
            truncated: result.truncated,
            success: result.info.success,
            demo: choice.demo,
            taught: choice.taught,
            next,
        })?;
        self.counters.env_steps += 1;
        if let Some(ep) = self.episode.as_mut() {
            ep.steps += 1;
            ep.reward += result.reward;
        }
        if self.on_step.is_some() {
            let seed = self.episode.as_ref().map_or(0, |e| e.seed);
            self.watch(seed, &result.observation, Some((choice.action, &result)));
        }
        Ok(result)
    }

    /// Shows a reset (`step` `None`) or a step to `on_step`, if set, with the Q-values its
    /// greedy action was chosen by (none for a drawn or taught action).
    fn watch(&mut self, seed: u64, obs: &Observation, step: Option<(Action, &StepResult)>) {
        let values = self.last_values.take();
        let Some(f) = self.on_step.as_mut() else {
            return;
        };
        let episode = u32::try_from(self.counters.episodes).unwrap_or(u32::MAX);
        let view = StepView::of(
            &self.env,
            ("train", episode, seed),
            obs,
            step,
            values.as_deref().filter(|_| step.is_some()),
        );
        f(&view);
    }

    /// Phase 4: when the step ended the episode, the counters and its metrics.
    fn close_episode(&mut self, result: &StepResult, epsilon: f64) -> Result<(), AgentError> {
        if !(result.terminated || result.truncated) {
            return Ok(());
        }
        let steps = self.counters.env_steps;
        let ep = self.episode.take();
        self.counters.repeat = None;
        self.counters.episodes += 1;
        self.counters.recent.push_back(result.info.success);
        if self.counters.recent.len() > 20 {
            self.counters.recent.pop_front();
        }
        if let Some(ep) = ep {
            let flag = |b: bool| if b { 1.0 } else { 0.0 };
            self.metrics
                .scalar(steps, "charts/episode_reward", ep.reward)?;
            self.metrics
                .scalar(steps, "charts/episode_length", f64::from(ep.steps))?;
            self.metrics
                .scalar(steps, "charts/success", flag(result.info.success))?;
            self.metrics.scalar(steps, "charts/epsilon", epsilon)?;
            self.metrics.scalar(steps, "charts/demo", flag(ep.demo))?;
        }
        Ok(())
    }

    pub(crate) fn stopping(&self) -> bool {
        self.stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
    }

    /// Phase 5: the work of a step after the environment moved: the gradient updates left of
    /// its phase, the target copy, the evaluation and the checkpoint that are due. Returns
    /// false when the stop flag cut it short; `counters.unfinished` then says what is left,
    /// and the checkpoint the caller saves carries it.
    pub(crate) fn finish_step(&mut self) -> Result<bool, AgentError> {
        let Some(left) = self.counters.unfinished else {
            return Ok(true);
        };
        if !self.learn(left)? {
            return Ok(false);
        }
        let steps = self.counters.env_steps;
        // A copy is idempotent: doing it again after an interrupted evaluation changes nothing.
        if steps.is_multiple_of(self.cfg.target_update_steps) {
            self.learner.sync_target();
        }
        if self.eval_due(steps) && self.evaluate(true)?.is_none() {
            // Interrupted: the evaluation runs again, from its first episode, on resume.
            return Ok(false);
        }
        self.counters.unfinished = None;
        if self.checkpoint_due(steps) {
            self.save()?;
        }
        Ok(true)
    }

    /// `left` gradient updates on sampled n-step batches; false (with `counters.unfinished`
    /// saying how many are left) when the stop flag came first.
    fn learn(&mut self, mut left: u32) -> Result<bool, AgentError> {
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
            self.after_update(steps, &stats)?;
            left -= 1;
        }
        self.counters.unfinished = Some(0);
        Ok(true)
    }

    /// The counters and metrics of one gradient update made at step `steps`.
    fn after_update(&mut self, steps: u64, stats: &UpdateStats) -> Result<(), AgentError> {
        self.counters.updates += 1;
        self.last_loss = stats.loss;
        if self.counters.updates.is_multiple_of(100) {
            self.metrics.scalar(steps, "losses/td_loss", stats.loss)?;
            self.metrics
                .scalar(steps, "losses/q_values", stats.mean_q)?;
        }
        Ok(())
    }

    /// Whether a greedy evaluation falls on step `steps`.
    fn eval_due(&self, steps: u64) -> bool {
        self.eval_env.is_some()
            && self.cfg.eval_every_steps > 0
            && steps.is_multiple_of(self.cfg.eval_every_steps)
    }

    /// Whether a checkpoint falls on step `steps`: the configured cadence, or a cell's.
    fn checkpoint_due(&self, steps: u64) -> bool {
        steps.is_multiple_of(self.cfg.checkpoint_every_steps) || self.cell_checkpoint_due(steps)
    }

    /// On a cell that cannot replay episodes (a robot), a checkpoint at least every
    /// [`CELL_CHECKPOINT_STEPS`] steps or [`CELL_CHECKPOINT_S`] seconds, whichever comes first:
    /// robot time is what a crash would cost.
    fn cell_checkpoint_due(&self, steps: u64) -> bool {
        !self.env.cell().replays_episodes()
            && (steps.is_multiple_of(CELL_CHECKPOINT_STEPS)
                || self.last_save.elapsed().as_secs_f64() >= CELL_CHECKPOINT_S)
    }
}

/// A duration in `1..=max` with `P(n)` proportional to `n^-mu`, by inverse transform.
pub(crate) fn zeta_duration(mu: f64, max: u32, rng: &mut Rng) -> u32 {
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

/// The error of a step taken while the replay has no open episode: the trainer's own state
/// went wrong.
fn lost_open_state() -> AgentError {
    AgentError::ExperienceLog("the replay buffer lost the open episode's state".into())
}
