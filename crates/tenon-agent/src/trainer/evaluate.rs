//! The periodic greedy evaluation during training: the online network acting greedily from
//! random starts on the evaluation environment, run by [`tenon_task::eval`] exactly as
//! `tenon eval` runs a checkpoint, and the best of these kept as `best.ckpt`.

use tenon_core::Action;
use tenon_task::cell::Cell;
use tenon_task::eval::{EpisodeRecord, Hooks, run_episodes_into};
use tenon_task::{Observation, Policy, TaskError};

use super::{BEST, EvalSummary, Trainer};
use crate::checkpoint;
use crate::error::AgentError;
use crate::learner::QLearner;
use crate::learner::greedy;
use crate::replay::StoredObs;

/// Seed of the first evaluation episode; episode `k` uses this plus `k`, at every evaluation,
/// so that evaluations compare like with like.
pub(crate) const EVAL_SEED: u64 = 0xe7a1_0000;

/// Greedy action of a borrowed learner's online network.
#[derive(Debug)]
pub struct Greedy<'a, L: QLearner> {
    learner: &'a L,
    name: &'a str,
}

impl<'a, L: QLearner> Greedy<'a, L> {
    /// The greedy policy of `learner`, called `name` in tables.
    pub fn new(learner: &'a L, name: &'a str) -> Self {
        Self { learner, name }
    }
}

/// The greedy action of `learner` on `observation`.
fn greedy_action<L: QLearner>(learner: &L, observation: &Observation) -> Result<Action, TaskError> {
    let obs =
        StoredObs::from_observation(observation).map_err(|e| TaskError::because("policy", e))?;
    let q = learner
        .q_values(&obs.to_batch())
        .map_err(|e| TaskError::because("policy", e))?;
    Ok(greedy(&q))
}

impl<L: QLearner> Policy for Greedy<'_, L> {
    fn reset(&mut self, _seed: u64) {}

    fn act(&mut self, observation: &Observation) -> Result<Action, TaskError> {
        greedy_action(self.learner, observation)
    }

    fn name(&self) -> String {
        self.name.to_owned()
    }
}

impl<C: Cell, L: QLearner> Trainer<C, L>
where
    TaskError: From<C::Error>,
{
    /// Greedy episodes on the evaluation environment (random starts); keeps `best.ckpt`.
    /// An error without an evaluation environment.
    pub fn evaluate_and_keep_best(&mut self) -> Result<EvalSummary, AgentError> {
        self.evaluate(false)?
            .ok_or_else(|| AgentError::Config("the evaluation was interrupted".into()))
    }

    /// [`Trainer::evaluate_and_keep_best`]; with `interruptible`, `None` when the stop flag
    /// was raised (checked before every episode step; nothing is recorded then).
    pub(crate) fn evaluate(
        &mut self,
        interruptible: bool,
    ) -> Result<Option<EvalSummary>, AgentError> {
        let steps = self.counters.env_steps;
        let stop = self.stop.clone().filter(|_| interruptible);
        let Some(eval_env) = self.eval_env.as_mut() else {
            return Err(AgentError::Config(
                "this run has no evaluation environment; evaluate its checkpoint instead".into(),
            ));
        };
        let mut records = Vec::with_capacity(self.cfg.eval_episodes as usize);
        // Every step's reward, in order: the mean reward is their sum over the episodes, added
        // step by step as the trainer always has (the same bits, so the same best.ckpt).
        let mut steps_taken = Vec::new();
        let hooks = Hooks {
            traces: Some(&mut steps_taken),
            stop: stop.as_deref(),
            max_steps: Some(self.cfg.eval_max_steps),
            ..Hooks::default()
        };
        let mut policy = Greedy::new(&self.learner, "training evaluation");
        match run_episodes_into(
            eval_env,
            &mut policy,
            "eval",
            self.cfg.eval_episodes,
            EVAL_SEED,
            hooks,
            &mut records,
        ) {
            Ok(()) => {}
            Err(TaskError::Interrupted) => return Ok(None),
            Err(e) => return Err(e.into()),
        }
        let total_reward = steps_taken.iter().fold(0.0, |sum, t| sum + t.reward);
        let summary = summarize(steps, &records, total_reward);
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
}

/// The summary of an evaluation's episodes, at `at_step`, whose rewards sum to
/// `total_reward`: the success rate and completion steps of `tenon eval`'s report
/// ([`tenon_task::eval::summarize`]); the mean reward is the sum of every step's reward in
/// order over the episodes, as the trainer always added it (the same bits, so the same
/// `best.ckpt`), where the report adds up whole episodes.
fn summarize(at_step: u64, records: &[EpisodeRecord], total_reward: f64) -> EvalSummary {
    let row = tenon_task::eval::summarize(records);
    EvalSummary {
        at_step,
        success_rate: row.success_rate,
        mean_reward: total_reward / f64::from(row.attempts.max(1)),
        mean_success_steps: row.mean_completion_steps,
    }
}
