//! Warm start (`tenon train --init CKPT`): a new run whose networks start from the trained
//! online network of another run's checkpoint, so that an agent trained on the simulator can
//! be fine-tuned on a robot (or on shifted simulator settings).
//!
//! Only the weights come over. The new run has its own counters (epsilon's clock starts at
//! step 0: set `[epsilon]` for fine-tuning), a fresh Nadam (its moments belong to the old
//! run's loss surface and step count), an empty replay and experience log, and its own seed
//! for exploration and episodes. Its configuration records where the weights came from
//! ([`InitSource`], the `[init]` table of `config.toml`), so a warm-started run has another
//! run id than a fresh run of the same settings; a resume needs nothing but the run's own
//! checkpoint, whose step-0 copy already holds the warm weights.

use std::path::Path;

use serde::{Deserialize, Serialize};

use super::CheckpointMeta;
use crate::checkpoint;
use crate::error::AgentError;
use crate::learner::QLearner;
use crate::network::{HostParams, NetworkConfig};

/// Where a warm-started run's weights came from (for the record).
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitSource {
    /// The checkpoint file, as given.
    pub checkpoint: String,
    /// Its run's id (hexadecimal: TOML integers stop at 2^63).
    pub run_id: String,
    /// Its run's preset.
    pub preset: String,
    /// Environment steps its run had taken.
    pub env_steps: u64,
    /// CRC-32 of the online weights taken (little-endian f32, in visit order).
    pub weights_crc32: u32,
}

/// The weights a new run starts from: a checkpoint's online network and its architecture.
#[derive(Debug, Clone)]
pub struct WarmStart {
    source: InitSource,
    network: NetworkConfig,
    online: HostParams,
}

impl WarmStart {
    /// Reads the checkpoint at `path` (a run's `checkpoint.ckpt` or `best.ckpt`); a damaged,
    /// truncated or foreign file is an error here, before any run is created.
    pub fn load(path: &Path) -> Result<Self, AgentError> {
        let (meta, state): (CheckpointMeta, _) = checkpoint::load(path)?;
        let mut crc = crc32fast::Hasher::new();
        for (_, values) in &state.online {
            for v in values {
                crc.update(&v.to_le_bytes());
            }
        }
        Ok(Self {
            source: InitSource {
                checkpoint: path.display().to_string(),
                run_id: format!("{:016x}", meta.run_id),
                preset: meta.config.preset.clone(),
                env_steps: meta.counters.env_steps,
                weights_crc32: crc.finalize(),
            },
            network: meta.config.learner.network,
            online: state.online,
        })
    }

    /// Where the weights come from.
    pub fn source(&self) -> &InitSource {
        &self.source
    }

    /// The online network's parameters, in the learner's order and shapes.
    pub fn online(&self) -> &HostParams {
        &self.online
    }

    /// The architecture (and input scaling) the weights belong to; a run that starts from
    /// them must have it.
    pub fn network(&self) -> &NetworkConfig {
        &self.network
    }

    /// An error unless `network` is the weights' architecture.
    pub(crate) fn check_network(&self, network: &NetworkConfig) -> Result<(), AgentError> {
        if *network == self.network {
            return Ok(());
        }
        let (theirs, ours) = (describe(&self.network), describe(network));
        let differ = if theirs == ours {
            "its input scales are not the run's".to_owned()
        } else {
            format!("its network ({theirs}) is not the run's ({ours})")
        };
        Err(AgentError::Config(format!(
            "--init {}: {differ}; a warm start keeps the checkpoint's architecture and input \
             scaling",
            self.source.checkpoint
        )))
    }

    /// Puts the weights into `learner`'s online and target networks (of the weights' network,
    /// [`WarmStart::check_network`]; the import checks every tensor's shape); its optimizer
    /// stays as it is (fresh).
    pub(crate) fn apply<L: QLearner>(&self, learner: &mut L) -> Result<(), AgentError> {
        let mut state = learner.export()?;
        state.online.clone_from(&self.online);
        state.target.clone_from(&self.online);
        learner.import(&state)
    }
}

/// A network configuration in one line, for errors.
fn describe(n: &NetworkConfig) -> String {
    let conv: Vec<String> = n
        .conv
        .iter()
        .map(|c| format!("{}x{}/{} {}", c.kernel, c.kernel, c.stride, c.channels))
        .collect();
    let mz = n
        .mz_scale
        .map_or_else(|| "no Mz".to_owned(), |s| format!("Mz x{s}"));
    format!(
        "conv {}, image features {}, hidden {:?}, {mz}",
        conv.join(", "),
        n.image_features,
        n.hidden
    )
}
