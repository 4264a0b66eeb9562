//! The learning agent of the paper: an MS-Dueling-DQN (fig. 5) trained by N-step Q-learning
//! (section 2.1, table 1) with Nadam.
//!
//! - [`network`]: the network in burn, with its sizes as configuration.
//! - [`nadam`]: the optimizer, written here (burn ships none).
//! - [`learner`]: [`learner::QLearner`], the seam between the algorithm and the tensor library,
//!   and its burn implementation.
//!
//! The agent trains against the task's environment only; it does no I/O of its own beyond the
//! run folder it is given.

pub mod checkpoint;
pub mod error;
pub mod explog;
pub mod learner;
pub mod metrics;
pub mod nadam;
pub mod network;
pub mod policy;
pub mod replay;
pub mod trainer;

pub use error::AgentError;
