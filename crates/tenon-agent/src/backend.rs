//! Which learner runs the networks: [`Backend`] names one (`--device cpu|flex|cuda`) and
//! [`Learner`] is either, as the trainer's and the greedy agent's default [`QLearner`].

use burn::tensor::Device;

use crate::burn_learner::BurnLearner;
use crate::error::AgentError;
use crate::learner::{LearnerConfig, LearnerState, ObsBatch, QLearner, TrainBatch, UpdateStats};
use crate::native::NativeLearner;

/// Where the networks run.
#[derive(Debug, Clone)]
pub enum Backend {
    /// tenon's own CPU kernels ([`NativeLearner`]), the default: `cpu`.
    Cpu,
    /// burn on a device: `flex` (its pure-Rust CPU backend) or `cuda` (GPU 0; needs the
    /// crate's `cuda` feature).
    Burn(Device),
}

impl Backend {
    /// A learner with fresh weights drawn from `seed` on this backend.
    pub fn learner(&self, cfg: LearnerConfig, seed: u64) -> Result<Learner, AgentError> {
        Ok(match self {
            Self::Cpu => Learner::Native(Box::new(NativeLearner::new(cfg, seed)?)),
            Self::Burn(device) => {
                Learner::Burn(Box::new(BurnLearner::on_device(cfg, seed, device.clone())?))
            }
        })
    }
}

/// The backend called `name`: `cpu` (tenon's own kernels, the default), `flex` (burn's
/// pure-Rust CPU backend) or `cuda` (burn on GPU 0; needs the crate's `cuda` feature).
pub fn device_by_name(name: &str) -> Result<Backend, AgentError> {
    match name {
        "cpu" => Ok(Backend::Cpu),
        "flex" => Ok(Backend::Burn(Device::flex())),
        #[cfg(feature = "cuda")]
        "cuda" => Ok(Backend::Burn(Device::cuda(0))),
        #[cfg(not(feature = "cuda"))]
        "cuda" => Err(AgentError::Config(
            "this tenon was built without CUDA; rebuild with `--features cuda`".into(),
        )),
        other => Err(AgentError::Config(format!(
            "unknown device {other:?}; the devices are cpu, flex and cuda"
        ))),
    }
}

/// The learner of a [`Backend`]: the trainer's and the greedy agent's default.
#[derive(Debug)]
pub enum Learner {
    /// tenon's own kernels.
    Native(Box<NativeLearner>),
    /// burn.
    Burn(Box<BurnLearner>),
}

impl Learner {
    /// Number of trainable values.
    pub fn num_params(&self) -> usize {
        match self {
            Self::Native(l) => l.num_params(),
            Self::Burn(l) => l.num_params(),
        }
    }
}

impl QLearner for Learner {
    fn q_values(&self, obs: &ObsBatch) -> Result<Vec<f32>, AgentError> {
        match self {
            Self::Native(l) => l.q_values(obs),
            Self::Burn(l) => l.q_values(obs),
        }
    }
    fn update(&mut self, batch: &TrainBatch) -> Result<UpdateStats, AgentError> {
        match self {
            Self::Native(l) => l.update(batch),
            Self::Burn(l) => l.update(batch),
        }
    }
    fn sync_target(&mut self) {
        match self {
            Self::Native(l) => l.sync_target(),
            Self::Burn(l) => l.sync_target(),
        }
    }
    fn export(&self) -> Result<LearnerState, AgentError> {
        match self {
            Self::Native(l) => l.export(),
            Self::Burn(l) => l.export(),
        }
    }
    fn import(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        match self {
            Self::Native(l) => l.import(state),
            Self::Burn(l) => l.import(state),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn devices_by_name() {
        assert!(device_by_name("cpu").is_ok());
        assert!(device_by_name("flex").is_ok());
        assert!(device_by_name("tpu").is_err());
        #[cfg(not(feature = "cuda"))]
        assert!(
            device_by_name("cuda")
                .map(|_| ())
                .unwrap_err()
                .to_string()
                .contains("--features cuda")
        );
    }
}
