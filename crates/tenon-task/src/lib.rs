//! The paper's peg-in-hole task on any cell.
//!
//! Owns: turning one of the 33 actions into a target TCP pose ([`motion`]), the three-layer
//! cushioning structure that keeps contact gentle ([`tcs`], table 2 of the paper), the cell
//! interface a robot or the simulator implements ([`cell`]) with the simulator's cell, and the
//! episode logic: reward, termination and observation preprocessing ([`mod@env`]); the
//! non-learned policies ([`policy`]: random, spiral search) and the paper's evaluation protocol
//! ([`eval`]: tables 3 and 4), and its changed conditions ([`shift`]); several environments
//! stepped together on threads ([`vec_env`]).
//!
//! Must not do: learning (that is `tenon-agent`), or talk to hardware directly (cells do).

pub mod cell;
pub mod env;
pub mod error;
pub mod eval;
pub mod motion;
pub mod policy;
pub mod settings;
pub mod shift;
pub mod sight;
pub mod stall;
pub mod tcs;
pub mod vec_env;

pub use cell::{Cell, FullFrame, PollAction, Randomization, SimCell, SimTruth};
pub use env::{EnvConfig, Observation, PegInHoleEnv, StartMode, StepResult};
pub use error::TaskError;
pub use policy::{Guidance, Policy, RandomPolicy, SpiralPolicy};
pub use tcs::{Decision, Level, Tcs, TcsThresholds};
pub use vec_env::{VecEnv, VecStep};
