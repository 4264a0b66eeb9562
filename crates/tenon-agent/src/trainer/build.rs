//! Every way a [`Trainer`] begins, through one builder: a new run from a configuration (fresh
//! weights, or a warm start's), or a saved run resumed; on the simulator, or on a cell; with
//! the learner of a [`Backend`] or one given. The configuration is validated once, here (a
//! resumed run's when its checkpoint is read), and the simulator and a cell take the same
//! path: only the environments differ.

use std::path::{Path, PathBuf};

use tenon_task::cell::Cell;
use tenon_task::{PegInHoleEnv, SimCell, TaskError};

use super::resume::SavedRun;
use super::{TrainConfig, Trainer, WarmStart, make_envs, refuse_hand_set_init};
use crate::backend::{Backend, Learner};
use crate::error::AgentError;
use crate::learner::QLearner;

/// How a run begins.
#[derive(Debug)]
enum Begin {
    /// A new run (boxed, as the saved run: both are large).
    New(Box<NewRun>),
    /// A saved run, its checkpoint read and checked (boxed: it holds the networks).
    Resume(Box<SavedRun>),
}

/// A new run in `dir`, from `warm`'s weights when given.
#[derive(Debug)]
struct NewRun {
    dir: PathBuf,
    cfg: TrainConfig,
    warm: Option<WarmStart>,
    /// `cfg` has been validated.
    checked: bool,
}

/// Builds a [`Trainer`]:
///
/// ```no_run
/// # fn main() -> Result<(), tenon_agent::error::AgentError> {
/// use tenon_agent::trainer::{TrainConfig, TrainerBuilder};
/// let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
/// let mut t = TrainerBuilder::new("train-run", TrainConfig::fast()).on_sim()?;
/// t.run(&stop, |_| {})?;
/// // ... and later, after a stop:
/// let mut t = TrainerBuilder::resume("train-run".as_ref(), None)?.on_sim()?;
/// t.run(&stop, |_| {})?;
/// # Ok(()) }
/// ```
#[derive(Debug)]
pub struct TrainerBuilder {
    begin: Begin,
    device: Backend,
}

impl TrainerBuilder {
    /// A new run in `dir` (created; an error if it already holds a run) with `cfg`, on tenon's
    /// own CPU learner unless [`TrainerBuilder::device`] says otherwise.
    pub fn new(dir: impl Into<PathBuf>, cfg: TrainConfig) -> Self {
        Self {
            begin: Begin::New(Box::new(NewRun {
                dir: dir.into(),
                cfg,
                warm: None,
                checked: false,
            })),
            device: Backend::Cpu,
        }
    }

    /// The run in `dir`, from its checkpoint and experience log; `total_steps`, when given,
    /// replaces the budget (to train on). The checkpoint is read and checked against the
    /// folder's configuration now; the log when the trainer is built.
    pub fn resume(dir: &Path, total_steps: Option<u64>) -> Result<Self, AgentError> {
        Ok(Self {
            begin: Begin::Resume(Box::new(SavedRun::open(dir, total_steps)?)),
            device: Backend::Cpu,
        })
    }

    /// The learner's backend (results are bit-exact per backend, not across backends; a
    /// resumed run keeps its bits on the backend it ran on).
    #[must_use]
    pub fn device(mut self, device: Backend) -> Self {
        self.device = device;
        self
    }

    /// A new run's networks start from `warm`'s weights: fresh counters, a fresh optimizer,
    /// an empty replay and log. The configuration's network must be the weights'
    /// ([`WarmStart::network`]); its `init` is set to where they came from. An error for a
    /// resumed run, which keeps its own weights.
    pub fn warm(mut self, start: WarmStart) -> Result<Self, AgentError> {
        match &mut self.begin {
            Begin::New(run) => run.warm = Some(start),
            Begin::Resume(_) => {
                return Err(AgentError::Config(
                    "a resumed run keeps its own weights: a warm start (--init) begins a new run"
                        .into(),
                ));
            }
        }
        Ok(self)
    }

    /// The run's configuration: a new run's as given, a resumed run's as saved (budget
    /// replaced). A cell's environment is built from its `env`.
    pub fn config(&self) -> &TrainConfig {
        match &self.begin {
            Begin::New(run) => &run.cfg,
            Begin::Resume(saved) => saved.config(),
        }
    }

    /// Validates a new run's configuration, once.
    fn check(&mut self) -> Result<(), AgentError> {
        match &mut self.begin {
            Begin::New(run) if !run.checked => {
                run.cfg.validate()?;
                run.checked = true;
                Ok(())
            }
            _ => Ok(()),
        }
    }

    /// The trainer on the simulator: the training environment and the evaluation one (random
    /// starts) built from the configuration, as every run on the simulator is.
    pub fn on_sim(mut self) -> Result<Trainer<SimCell>, AgentError> {
        self.check()?;
        let (env, eval_env) = make_envs(self.config())?;
        self.build(env, Some(eval_env))
    }

    /// The trainer on a cell's environment `env` (built from [`TrainerBuilder::config`]'s
    /// `env`), without a periodic evaluation (a robot's time goes to training).
    pub fn on_cell<C: Cell>(self, env: PegInHoleEnv<C>) -> Result<Trainer<C>, AgentError>
    where
        TaskError: From<C::Error>,
    {
        self.build(env, None)
    }

    /// The trainer on `env`, with its periodic greedy evaluation on `eval_env` (`None` skips
    /// it), with the learner of the builder's backend.
    pub fn build<C: Cell>(
        mut self,
        env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Trainer<C, Learner>, AgentError>
    where
        TaskError: From<C::Error>,
    {
        self.check()?;
        let cfg = self.config();
        let learner = self.device.learner(cfg.learner.clone(), cfg.seed)?;
        self.build_with(learner, env, eval_env)
    }

    /// [`TrainerBuilder::build`] with `learner`, freshly built from the configuration's
    /// `learner` and `seed` (a resumed run's checkpoint, or a warm start's weights, is
    /// imported into it).
    pub fn build_with<C: Cell, L: QLearner>(
        mut self,
        mut learner: L,
        env: PegInHoleEnv<C>,
        eval_env: Option<PegInHoleEnv<C>>,
    ) -> Result<Trainer<C, L>, AgentError>
    where
        TaskError: From<C::Error>,
    {
        self.check()?;
        match self.begin {
            Begin::Resume(saved) => Trainer::resume_with_learner(*saved, learner, env, eval_env),
            Begin::New(run) => {
                let NewRun {
                    dir, mut cfg, warm, ..
                } = *run;
                refuse_hand_set_init(&cfg)?;
                if let Some(warm) = &warm {
                    warm.check_network(&cfg.learner.network)?;
                    cfg.init = Some(warm.source().clone());
                    warm.apply(&mut learner)?;
                }
                Trainer::create_checked(&dir, cfg, learner, env, eval_env)
            }
        }
    }
}
