//! The learning agent of the paper: an MS-Dueling-DQN (fig. 5) trained by N-step Q-learning
//! (section 2.1, table 1) with Nadam.
//!
//! The public surface is what a user trains, resumes, evaluates and inspects:
//! - [`trainer`]: the training loop ([`trainer::Trainer`]) with its configuration and presets,
//!   on any cell and any [`learner::QLearner`];
//! - [`policy`]: a trained network as a task policy (`tenon eval --checkpoint`);
//! - [`learner`]: [`learner::QLearner`], the seam between the algorithm and the tensor library,
//!   and the burn implementation; [`backend`]: which learner runs ([`backend::Backend`],
//!   `--device`); [`native`]: tenon's
//!   own CPU learner, the default; [`network`]: the network in burn, its sizes as
//!   configuration;
//! - [`replay`]: the n-step replay buffer and the experience records;
//! - [`explog`], [`checkpoint`], [`metrics`]: the run folder's files (the append-only experience
//!   log, the checkpoints, metrics.csv and TensorBoard events), readable by other tools;
//!   [`export`]: a checkpoint's network as safetensors, for PyTorch (`tenon export`);
//! - `nadam` (internal): the optimizer, written here (burn ships none); its [`NadamConfig`]
//!   and [`NadamState`] are public, as parts of the learner's configuration and state.
//!
//! The agent trains against the task's environment only; it does no I/O of its own beyond the
//! run folder it is given.

pub mod backend;
pub mod burn_learner;
pub mod checkpoint;
pub mod dqn;
pub mod error;
pub mod explog;
pub mod export;
pub mod learner;
pub mod metrics;
mod nadam;
pub mod native;
pub mod network;
pub mod policy;
pub mod replay;
pub mod trainer;

pub use error::AgentError;
pub use nadam::{NadamConfig, NadamState};
