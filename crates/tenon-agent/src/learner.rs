//! The seam between the algorithm and the tensor library: [`QLearner`] is what the trainer
//! needs of a Q-network (greedy values, one TD update, the target copy, a host-side state), and
//! [`BurnLearner`] is its implementation on burn. Another backend (libtorch, say) is another
//! implementation of this trait; the trainer, replay and checkpoints do not change.

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Int, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use tenon_core::{Action, NUM_ACTIONS};

use crate::error::AgentError;
use crate::nadam::{Nadam, NadamConfig, NadamState, to_host};
use crate::network::{HostParams, IMAGE_PIXELS, NetworkConfig, QNet, VECTOR_LEN, image_tensor};

/// The greedy action of Q values (the first of equal maxima; the first action when `q` is
/// empty).
pub fn greedy(q: &[f32]) -> Action {
    let mut best = 0;
    for (i, v) in q.iter().enumerate().take(NUM_ACTIONS) {
        if *v > q[best] {
            best = i;
        }
    }
    Action::wrapping(best)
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

/// [`QLearner`] on burn (the `flex` CPU backend by default).
#[derive(Debug)]
pub struct BurnLearner {
    cfg: LearnerConfig,
    /// Autodiff device of the online network.
    device: Device,
    /// The same backend without autodiff (target network, optimizer state, inference).
    base: Device,
    online: QNet,
    target: QNet,
    optim: Nadam,
}

impl BurnLearner {
    /// A learner with fresh weights drawn from `seed`, on burn's pure-Rust CPU backend.
    pub fn new(cfg: LearnerConfig, seed: u64) -> Result<Self, AgentError> {
        Self::on_device(cfg, seed, Device::flex())
    }

    /// A learner on `base` (a device without autodiff: `Device::flex()`, or `Device::cuda(0)`
    /// with the `cuda` feature).
    pub fn on_device(cfg: LearnerConfig, seed: u64, base: Device) -> Result<Self, AgentError> {
        let device = base.clone().autodiff();
        let online = QNet::new(&cfg.network, seed, &device)?;
        let target = online.valid();
        let optim = Nadam::new(cfg.nadam)?;
        Ok(Self {
            cfg,
            device,
            base,
            online,
            target,
            optim,
        })
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    /// Number of trainable values.
    pub fn num_params(&self) -> usize {
        self.online.num_params()
    }

    fn tensors(
        &self,
        obs: &ObsBatch,
        device: &Device,
    ) -> Result<(Tensor<4>, Tensor<2>), AgentError> {
        let n = obs.check()?;
        let net = &self.cfg.network;
        // The stored values the network takes, with their factors.
        let taken = net.taken_inputs();
        let vectors: Vec<f32> = obs
            .vectors
            .chunks_exact(VECTOR_LEN)
            .flat_map(|row| taken.iter().map(|&(i, s)| row[i] * s))
            .collect();
        Ok((
            image_tensor(&obs.images, n, net.input_block(), device),
            Tensor::from_data(TensorData::new(vectors, [n, taken.len()]), device),
        ))
    }
}

impl QLearner for BurnLearner {
    fn q_values(&self, obs: &ObsBatch) -> Result<Vec<f32>, AgentError> {
        if obs.is_empty() {
            return Ok(Vec::new());
        }
        let (img, vec) = self.tensors(obs, &self.base)?;
        let q = self.online.valid().forward(img, vec);
        to_host(q)
    }

    fn update(&mut self, batch: &TrainBatch) -> Result<UpdateStats, AgentError> {
        let n = batch.check()?;
        // The bootstrap value, without gradients.
        let (next_img, next_vec) = self.tensors(&batch.next, &self.base)?;
        let q_next_target = self.target.forward(next_img.clone(), next_vec.clone());
        let bootstrap: Tensor<1> = if self.cfg.double_dqn {
            let q_next_online = self.online.valid().forward(next_img, next_vec);
            let pick = q_next_online.argmax(1);
            q_next_target.gather(1, pick).reshape([n])
        } else {
            q_next_target.max_dim(1).reshape([n])
        };
        let returns =
            Tensor::<1>::from_data(TensorData::new(batch.returns.clone(), [n]), &self.base);
        let discount = Tensor::<1>::from_data(
            TensorData::new(batch.bootstrap_discount.clone(), [n]),
            &self.base,
        );
        let target = returns.add(discount.mul(bootstrap));
        let target = Tensor::from_inner(target);

        let (img, vec) = self.tensors(&batch.obs, &self.device)?;
        let actions: Vec<i64> = batch.actions.iter().map(|a| i64::from(*a)).collect();
        let actions = Tensor::<2, Int>::from_data(TensorData::new(actions, [n, 1]), &self.device);
        let q_all = self.online.forward(img, vec);
        let q = q_all.clone().gather(1, actions).reshape([n]);
        let diff = target.sub(q.clone());
        let loss = match self.cfg.loss {
            Loss::HalfSquared => diff.square().mul_scalar(0.5).mean(),
            Loss::Huber => {
                let abs = diff.clone().abs();
                let quad = abs.clone().clamp_max(1.0);
                let lin = abs.sub(quad.clone());
                quad.square().mul_scalar(0.5).add(lin).mean()
            }
        };
        let demos = batch.demo.iter().filter(|d| **d).count();
        let loss = if self.cfg.demo_loss_weight > 0.0 && demos > 0 {
            // J_E = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E), over the demonstration samples.
            let mut margins = vec![0.0_f32; n * NUM_ACTIONS];
            let mut mask = vec![0.0_f32; n];
            let margin = self.cfg.demo_margin as f32;
            let mut taught = Vec::with_capacity(n);
            for (i, d) in batch.demo.iter().enumerate() {
                let a = batch.demo_action(i);
                taught.push(i64::from(a));
                if *d {
                    mask[i] = 1.0;
                    for (k, m) in margins[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS]
                        .iter_mut()
                        .enumerate()
                    {
                        if k != a as usize {
                            *m = margin;
                        }
                    }
                }
            }
            let margins =
                Tensor::<2>::from_data(TensorData::new(margins, [n, NUM_ACTIONS]), &self.device);
            let mask = Tensor::<1>::from_data(TensorData::new(mask, [n]), &self.device);
            let taught = Tensor::<2, Int>::from_data(TensorData::new(taught, [n, 1]), &self.device);
            let q_taught = q_all.clone().gather(1, taught).reshape([n]);
            let j_e = q_all
                .add(margins)
                .max_dim(1)
                .reshape([n])
                .sub(q_taught)
                .mul(mask)
                .sum();
            let scale = self.cfg.demo_loss_weight / demos as f64;
            loss.add(j_e.mul_scalar(scale))
        } else {
            loss
        };
        let loss_value = to_host(loss.clone().inner())?
            .first()
            .copied()
            .unwrap_or(f32::NAN);
        let mean_q = to_host(q.clone().inner().mean())?
            .first()
            .copied()
            .unwrap_or(f32::NAN);
        if !loss_value.is_finite() {
            return Err(AgentError::Backend(format!(
                "the TD loss is {loss_value}; refusing to step the optimizer"
            )));
        }
        let grads = GradientsParams::from_grads(loss.backward(), &self.online);
        let online = self.online.clone();
        self.online = self.optim.step(online, grads);
        Ok(UpdateStats {
            loss: f64::from(loss_value),
            mean_q: f64::from(mean_q),
        })
    }

    fn sync_target(&mut self) {
        self.target = self.online.valid();
    }

    fn export(&self) -> Result<LearnerState, AgentError> {
        Ok(LearnerState {
            online: self.online.export()?,
            target: self.target.export()?,
            optimizer: self.optim.export()?,
        })
    }

    fn import(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        let online = self.online.clone().import(&state.online, &self.device)?;
        let target = self.target.clone().import(&state.target, &self.base)?;
        let mut optim = Nadam::new(self.cfg.nadam)?;
        optim.import(&state.optimizer, &self.base)?;
        self.online = online;
        self.target = target;
        self.optim = optim;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config() -> LearnerConfig {
        LearnerConfig {
            network: NetworkConfig::fast(),
            nadam: NadamConfig {
                learning_rate: 1e-3,
                ..NadamConfig::default()
            },
            double_dqn: false,
            loss: Loss::HalfSquared,
            demo_loss_weight: 0.0,
            demo_margin: 0.8,
        }
    }

    fn obs(n: usize, salt: u8) -> ObsBatch {
        ObsBatch {
            images: (0..n * IMAGE_PIXELS)
                .map(|i| (i as u8).wrapping_mul(31).wrapping_add(salt))
                .collect(),
            vectors: (0..n * VECTOR_LEN)
                .map(|i| 1e-3 * (i as f32) - 0.002 * f32::from(salt))
                .collect(),
        }
    }

    fn batch(n: usize) -> TrainBatch {
        TrainBatch {
            obs: obs(n, 1),
            actions: (0..n as u32).map(|i| (i * 7) % 33).collect(),
            returns: (0..n).map(|i| 0.1 * i as f32).collect(),
            bootstrap_discount: (0..n).map(|i| if i % 3 == 0 { 0.0 } else { 0.9 }).collect(),
            next: obs(n, 2),
            demo: Vec::new(),
            demo_actions: Vec::new(),
        }
    }

    #[test]
    fn updates_lower_the_loss_on_a_fixed_batch() {
        let mut l = BurnLearner::new(config(), 5).unwrap_or_else(|e| panic!("{e}"));
        let b = batch(8);
        let first = l.update(&b).unwrap_or_else(|e| panic!("{e}")).loss;
        let mut last = first;
        for _ in 0..30 {
            last = l.update(&b).unwrap_or_else(|e| panic!("{e}")).loss;
        }
        assert!(last < 0.5 * first, "loss {first} -> {last}");
    }

    #[test]
    fn the_loss_is_half_the_squared_td_error() {
        // With zero discount the target is the return alone.
        let mut l = BurnLearner::new(config(), 5).unwrap_or_else(|e| panic!("{e}"));
        let mut b = batch(4);
        b.bootstrap_discount = vec![0.0; 4];
        let q = l.q_values(&b.obs).unwrap_or_else(|e| panic!("{e}"));
        let mut want = 0.0_f64;
        for i in 0..4 {
            let qa = f64::from(q[i * NUM_ACTIONS + b.actions[i] as usize]);
            want += 0.5 * (f64::from(b.returns[i]) - qa).powi(2) / 4.0;
        }
        let got = l.update(&b).unwrap_or_else(|e| panic!("{e}")).loss;
        assert!((got - want).abs() < 1e-5, "{got} vs {want}");
    }

    #[test]
    fn export_import_resumes_bit_exactly() {
        let b = batch(4);
        let mut a = BurnLearner::new(config(), 9).unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..4 {
            a.update(&b).unwrap_or_else(|e| panic!("{e}"));
        }
        a.sync_target();
        let mid = a.export().unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..3 {
            a.update(&b).unwrap_or_else(|e| panic!("{e}"));
        }
        let mut c = BurnLearner::new(config(), 1234).unwrap_or_else(|e| panic!("{e}"));
        c.import(&mid).unwrap_or_else(|e| panic!("{e}"));
        for _ in 0..3 {
            c.update(&b).unwrap_or_else(|e| panic!("{e}"));
        }
        let ea = a.export().unwrap_or_else(|e| panic!("{e}"));
        let ec = c.export().unwrap_or_else(|e| panic!("{e}"));
        let bits = |p: &[(Vec<usize>, Vec<f32>)]| {
            p.iter()
                .flat_map(|(_, v)| v.iter().map(|x| x.to_bits()))
                .collect::<Vec<_>>()
        };
        assert_eq!(bits(&ea.online), bits(&ec.online));
        assert_eq!(bits(&ea.target), bits(&ec.target));
        assert_eq!(ea.optimizer, ec.optimizer);
    }

    #[test]
    fn malformed_batches_are_errors() {
        let mut l = BurnLearner::new(config(), 5).unwrap_or_else(|e| panic!("{e}"));
        let mut b = batch(4);
        b.actions[0] = 33;
        assert!(l.update(&b).is_err());
        let mut b = batch(4);
        b.returns.pop();
        assert!(l.update(&b).is_err());
        let mut o = obs(2, 0);
        o.images.pop();
        assert!(l.q_values(&o).is_err());
        let mut o = obs(2, 0);
        o.vectors[3] = f32::NAN;
        assert!(l.q_values(&o).is_err());
    }

    /// On a batch of demonstrations, the large-margin loss makes the demonstrated actions the
    /// greedy ones.
    #[test]
    fn the_margin_loss_makes_demonstrated_actions_greedy() {
        // Demonstrations (the label is the action taken), then the teacher's labels on
        // steps that took other actions: either way the teacher's action becomes greedy.
        for labelled in [false, true] {
            let mut cfg = config();
            cfg.demo_loss_weight = 1.0;
            let mut l = BurnLearner::new(cfg, 5).unwrap_or_else(|e| panic!("{e}"));
            let mut b = batch(6);
            b.demo = vec![true; 6];
            let teacher = vec![3, 3, 17, 17, 30, 30];
            if labelled {
                b.actions = vec![12, 5, 12, 5, 12, 5];
                b.demo_actions = teacher.clone();
            } else {
                b.actions = teacher.clone();
            }
            // Three clearly different scenes, two samples of each.
            for (i, px) in b.obs.images.chunks_exact_mut(IMAGE_PIXELS).enumerate() {
                px.fill([20_u8, 120, 220][i / 2]);
            }
            for _ in 0..60 {
                l.update(&b).unwrap_or_else(|e| panic!("{e}"));
            }
            let q = l.q_values(&b.obs).unwrap_or_else(|e| panic!("{e}"));
            for i in 0..6 {
                let row = &q[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
                let best = (0..NUM_ACTIONS)
                    .max_by(|x, y| row[*x].total_cmp(&row[*y]))
                    .unwrap_or(0);
                assert_eq!(best, teacher[i] as usize, "{labelled} sample {i}: {row:?}");
            }
        }
    }

    #[test]
    fn double_dqn_and_huber_run() {
        let mut cfg = config();
        cfg.double_dqn = true;
        cfg.loss = Loss::Huber;
        let mut l = BurnLearner::new(cfg, 5).unwrap_or_else(|e| panic!("{e}"));
        let s = l.update(&batch(4)).unwrap_or_else(|e| panic!("{e}"));
        assert!(s.loss.is_finite() && s.loss > 0.0);
    }

    #[test]
    fn the_network_takes_mz_only_when_configured_to() {
        let mut with_mz = config();
        with_mz.network.mz_scale = Some(10.0);
        let mut twisted = obs(2, 3);
        for row in twisted.vectors.chunks_exact_mut(VECTOR_LEN) {
            row[VECTOR_LEN - 1] += 0.05;
        }
        let paper = BurnLearner::new(config(), 5).unwrap_or_else(|e| panic!("{e}"));
        let mz = BurnLearner::new(with_mz, 5).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            mz.num_params(),
            paper.num_params() + 128,
            "one more input to the MLP"
        );
        let q = |l: &BurnLearner, o: &ObsBatch| l.q_values(o).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(
            q(&paper, &obs(2, 3)),
            q(&paper, &twisted),
            "the paper's F has no Mz"
        );
        assert_ne!(q(&mz, &obs(2, 3)), q(&mz, &twisted));
    }
}
