//! [`QLearner`] on burn (the `flex` CPU backend, or CUDA with the `cuda` feature): the
//! network of [`crate::network`] with burn's autodiff and Nadam. Its update takes its targets
//! and its loss from [`crate::dqn`].

use burn::module::Module;
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};

use crate::error::AgentError;
use crate::learner::{LearnerConfig, LearnerState, ObsBatch, QLearner, TrainBatch, UpdateStats};
use crate::nadam::{Nadam, to_host};
use crate::network::{QNet, VECTOR_LEN, image_tensor};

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
        batch.check()?;
        // The n-step targets, without gradients, on the host (crate::dqn).
        let (next_img, next_vec) = self.tensors(&batch.next, &self.base)?;
        let q_next = to_host(self.target.forward(next_img.clone(), next_vec.clone()))?;
        let online_next = match self.cfg.double_dqn {
            true => Some(to_host(self.online.valid().forward(next_img, next_vec))?),
            false => None,
        };
        let targets = crate::dqn::td_targets(batch, &q_next, online_next.as_deref());
        let (img, vec) = self.tensors(&batch.obs, &self.device)?;
        let q_all = self.online.forward(img, vec);
        let (loss, q) = crate::dqn::tensor_loss(&self.cfg, batch, q_all, targets, &self.device);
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
    use crate::learner::Loss;
    use crate::nadam::NadamConfig;
    use crate::network::{IMAGE_PIXELS, NetworkConfig};
    use tenon_core::NUM_ACTIONS;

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
