//! The algorithm, written once: the n-step (double) DQN target, the TD losses and DQfD's
//! large-margin loss, for both learners.
//!
//! With `Q` the online network, `Q'` the target network and a sample's n-step window of `m`
//! steps (`m <= n`, fewer when the episode ended):
//!
//! - the **target** is `y = R + g^m Q'(s', a*)`, `R` the discounted sum of the window's
//!   rewards and `g^m` zero when the window ends in a terminal state; `a*` is
//!   `argmax_a Q(s', a)` with double DQN, `argmax_a Q'(s', a)` without ([`td_targets`]);
//! - the **TD loss** is the batch mean of `L(y - Q(s, a))`, `L` half the square or Huber's
//!   (quadratic within 1, linear beyond: [`td_loss`]);
//! - the **margin loss** (DQfD's `J_E`), over the samples with a teacher's action `a_E`, is
//!   `max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)`, `l` the margin for every action but `a_E`,
//!   added with `demo_loss_weight` over the number of such samples ([`margin_loss`]).
//!
//! Both learners take their targets from [`td_targets`], on the host. tenon's own learner
//! ([`crate::native`]) takes its loss and `dL/dQ` from [`loss_gradient`]; burn's
//! ([`crate::burn_learner::BurnLearner`]) needs the same loss as a tensor expression for its autodiff,
//! which [`tensor_loss`] writes beside the host form, term for term, from the same
//! [`DemoMargins`]; a test below holds the two to each other.

use burn::tensor::{Device, Int, Tensor, TensorData};
use tenon_core::NUM_ACTIONS;

use crate::learner::{LearnerConfig, Loss, TrainBatch, argmax};

/// The n-step targets `y_i = R_i + g^m_i Q'(s'_i, a*_i)` of a batch, from the target
/// network's values on the next states `q_next_target` (`n * 33`, row-major) and, for double
/// DQN, the online network's `q_next_online` that picks `a*` (`None`: the target network picks
/// its own maximum).
pub fn td_targets(
    batch: &TrainBatch,
    q_next_target: &[f32],
    q_next_online: Option<&[f32]>,
) -> Vec<f32> {
    let picks = q_next_online.unwrap_or(q_next_target);
    batch
        .returns
        .iter()
        .zip(&batch.bootstrap_discount)
        .zip(q_next_target.chunks_exact(NUM_ACTIONS))
        .zip(picks.chunks_exact(NUM_ACTIONS))
        .map(|(((r, g), q), pick)| r + g * q[argmax(pick)])
        .collect()
}

/// One sample's TD loss `L(diff)`, `diff = y - Q(s, a)`, and `dL/d diff`.
pub fn td_loss(loss: Loss, diff: f32) -> (f64, f32) {
    match loss {
        Loss::HalfSquared => (0.5 * f64::from(diff).powi(2), diff),
        Loss::Huber => {
            let abs = f64::from(diff.abs());
            let quad = abs.min(1.0);
            (0.5 * quad * quad + (abs - quad), diff.clamp(-1.0, 1.0))
        }
    }
}

/// One demonstration sample's margin loss `max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E)` on its row
/// of Q values, and the action `a` that attains the maximum.
pub fn margin_loss(row: &[f32], taught: usize, margin: f32) -> (f64, usize) {
    let (mut best, mut best_k) = (f32::NEG_INFINITY, 0);
    for (k, q) in row.iter().enumerate() {
        let v = q + if k == taught { 0.0 } else { margin };
        if v > best {
            best = v;
            best_k = k;
        }
    }
    (f64::from(best - row[taught]), best_k)
}

/// The weight of each demonstration sample's margin loss: `demo_loss_weight` over the number of
/// demonstration samples, or `None` when the margin loss is off or the batch has none.
pub fn margin_scale(cfg: &LearnerConfig, batch: &TrainBatch) -> Option<f64> {
    let demos = batch.demo.iter().filter(|d| **d).count();
    (cfg.demo_loss_weight > 0.0 && demos > 0).then(|| cfg.demo_loss_weight / demos as f64)
}

/// The loss's value and gradient in the online network's outputs, on the host.
#[derive(Debug, Clone, PartialEq)]
pub struct LossGradient {
    /// `dL/dQ(s, a)` for every sample and action (`n * 33`, row-major).
    pub dq: Vec<f32>,
    /// The TD loss plus the weighted margin loss.
    pub loss: f64,
    /// The mean of `Q(s, a)` over the batch.
    pub mean_q: f64,
}

/// The TD loss of the online values `q_all` (`n * 33`) against `targets`, plus the margin loss,
/// with its gradient in `q_all`.
pub fn loss_gradient(
    cfg: &LearnerConfig,
    batch: &TrainBatch,
    q_all: &[f32],
    targets: &[f32],
) -> LossGradient {
    let n = targets.len();
    let mut dq = vec![0.0_f32; n * NUM_ACTIONS];
    let inv_n = 1.0 / n as f32;
    let (mut loss, mut mean_q) = (0.0_f64, 0.0_f64);
    for (i, y) in targets.iter().enumerate() {
        let a = batch.actions[i] as usize;
        let q = q_all[i * NUM_ACTIONS + a];
        mean_q += f64::from(q);
        let (l, d) = td_loss(cfg.loss, y - q);
        loss += l;
        dq[i * NUM_ACTIONS + a] = -d * inv_n;
    }
    let nf = n as f64;
    loss /= nf;
    mean_q /= nf;
    if let Some(scale) = margin_scale(cfg, batch) {
        let (margin, scale_f) = (cfg.demo_margin as f32, scale as f32);
        let mut j_e = 0.0_f64;
        for (i, d) in batch.demo.iter().enumerate().take(n) {
            if !*d {
                continue;
            }
            let a = batch.demo_action(i) as usize;
            let row = &q_all[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            let (l, best_k) = margin_loss(row, a, margin);
            j_e += l;
            dq[i * NUM_ACTIONS + best_k] += scale_f;
            dq[i * NUM_ACTIONS + a] -= scale_f;
        }
        loss += scale * j_e;
    }
    LossGradient { dq, loss, mean_q }
}

/// The margin loss's terms as tables, for a tensor backend: `l(a_E, a)` for every sample and
/// action (0 where the sample has no teacher's action), which samples count, and `a_E`.
#[derive(Debug, Clone, PartialEq)]
pub struct DemoMargins {
    /// `n * 33`: the margin for every action but the taught one, on demonstration samples.
    pub margins: Vec<f32>,
    /// `n`: 1 for a demonstration sample, 0 otherwise.
    pub mask: Vec<f32>,
    /// `n`: the taught action (the sample's own where it has none; masked out).
    pub taught: Vec<i64>,
}

impl DemoMargins {
    /// The tables of `batch`'s `n` samples with margin `margin`.
    pub fn new(batch: &TrainBatch, n: usize, margin: f32) -> Self {
        let mut margins = vec![0.0_f32; n * NUM_ACTIONS];
        let mut mask = vec![0.0_f32; n];
        let mut taught = Vec::with_capacity(n);
        for (i, d) in batch.demo.iter().enumerate().take(n) {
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
        Self {
            margins,
            mask,
            taught,
        }
    }
}

/// The loss of [`loss_gradient`] as a tensor expression of the online values `q_all`
/// (`[n, 33]`, on an autodiff device), against `targets`: the scalar loss and the taken
/// `Q(s, a)` (`[n]`), for burn's autodiff.
pub fn tensor_loss(
    cfg: &LearnerConfig,
    batch: &TrainBatch,
    q_all: Tensor<2>,
    targets: Vec<f32>,
    device: &Device,
) -> (Tensor<1>, Tensor<1>) {
    let n = targets.len();
    let target = Tensor::<1>::from_data(TensorData::new(targets, [n]), device);
    let actions: Vec<i64> = batch.actions.iter().map(|a| i64::from(*a)).collect();
    let actions = Tensor::<2, Int>::from_data(TensorData::new(actions, [n, 1]), device);
    let q = q_all.clone().gather(1, actions).reshape([n]);
    let diff = target.sub(q.clone());
    let loss = match cfg.loss {
        Loss::HalfSquared => diff.square().mul_scalar(0.5).mean(),
        Loss::Huber => {
            let abs = diff.clone().abs();
            let quad = abs.clone().clamp_max(1.0);
            let lin = abs.sub(quad.clone());
            quad.square().mul_scalar(0.5).add(lin).mean()
        }
    };
    let Some(scale) = margin_scale(cfg, batch) else {
        return (loss, q);
    };
    let d = DemoMargins::new(batch, n, cfg.demo_margin as f32);
    let margins = Tensor::<2>::from_data(TensorData::new(d.margins, [n, NUM_ACTIONS]), device);
    let mask = Tensor::<1>::from_data(TensorData::new(d.mask, [n]), device);
    let taught = Tensor::<2, Int>::from_data(TensorData::new(d.taught, [n, 1]), device);
    let q_taught = q_all.clone().gather(1, taught).reshape([n]);
    let j_e = q_all
        .add(margins)
        .max_dim(1)
        .reshape([n])
        .sub(q_taught)
        .mul(mask)
        .sum();
    (loss.add(j_e.mul_scalar(scale)), q)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::learner::ObsBatch;

    /// A batch of `n` samples with only what the losses read.
    fn batch(n: usize, demo: &[bool]) -> TrainBatch {
        TrainBatch {
            obs: ObsBatch::default(),
            actions: (0..n as u32).map(|i| (i * 7) % 33).collect(),
            returns: (0..n).map(|i| 0.5 - 0.3 * i as f32).collect(),
            bootstrap_discount: (0..n).map(|i| if i == 1 { 0.0 } else { 0.9 }).collect(),
            next: ObsBatch::default(),
            demo: demo.to_vec(),
            demo_actions: (0..n as u32).map(|i| (i * 5 + 2) % 33).collect(),
        }
    }

    fn q(n: usize, salt: f32) -> Vec<f32> {
        (0..n * NUM_ACTIONS)
            .map(|k| (k as f32 * 0.37 + salt).sin() * 2.5)
            .collect()
    }

    #[test]
    fn targets_bootstrap_on_the_picked_action_and_stop_at_a_terminal() {
        let b = batch(3, &[false; 3]);
        let (target_q, online_q) = (q(3, 0.1), q(3, 2.0));
        let double = td_targets(&b, &target_q, Some(&online_q));
        let single = td_targets(&b, &target_q, None);
        for i in 0..3 {
            let t = &target_q[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            let o = &online_q[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            let max = t.iter().copied().fold(f32::NEG_INFINITY, f32::max);
            let g = b.bootstrap_discount[i];
            assert_eq!(single[i], b.returns[i] + g * max);
            assert_eq!(double[i], b.returns[i] + g * t[argmax(o)]);
        }
        assert_eq!(
            double[1], b.returns[1],
            "a terminal window does not bootstrap"
        );
        assert_ne!(
            double[0], single[0],
            "the online network picks a* with double DQN"
        );
    }

    #[test]
    fn huber_is_quadratic_within_one_and_linear_beyond() {
        assert_eq!(td_loss(Loss::Huber, 0.5), (0.125, 0.5));
        assert_eq!(td_loss(Loss::Huber, -3.0), (2.5, -1.0));
        assert_eq!(td_loss(Loss::HalfSquared, -3.0), (4.5, -3.0));
    }

    #[test]
    fn the_margin_loss_is_zero_once_the_taught_action_leads_by_the_margin() {
        let mut row = vec![0.0_f32; NUM_ACTIONS];
        row[4] = 1.0;
        assert_eq!(margin_loss(&row, 4, 0.8), (0.0, 4));
        let (l, k) = margin_loss(&row, 4, 1.5);
        assert!((l - 0.5).abs() < 1e-7 && k != 4, "{l} {k}");
    }

    #[test]
    fn the_gradient_is_the_losss_and_the_tensor_form_agrees() {
        use burn::tensor::Device;
        let device = Device::flex().autodiff();
        let n = 4;
        let b = batch(n, &[true, false, true, false]);
        for (loss, weight) in [
            (Loss::Huber, 1.0),
            (Loss::HalfSquared, 0.5),
            (Loss::Huber, 0.0),
        ] {
            let cfg = LearnerConfig {
                loss,
                demo_loss_weight: weight,
                ..crate::trainer::TrainConfig::fast().learner
            };
            let q_all = q(n, 0.7);
            let targets = td_targets(&b, &q(n, 0.1), Some(&q(n, 2.0)));
            let host = loss_gradient(&cfg, &b, &q_all, &targets);
            // Finite differences of the host loss match its gradient.
            for k in [0, 7, 40, 33 * 2 + 12, 33 * 3 + 30] {
                let h = 1e-3_f32;
                let mut up = q_all.clone();
                up[k] += h;
                let mut down = q_all.clone();
                down[k] -= h;
                let fd = (loss_gradient(&cfg, &b, &up, &targets).loss
                    - loss_gradient(&cfg, &b, &down, &targets).loss)
                    / (2.0 * f64::from(h));
                assert!(
                    (fd - f64::from(host.dq[k])).abs() < 2e-3,
                    "{k}: {fd} {}",
                    host.dq[k]
                );
            }
            // The tensor form: the same loss, and autodiff's gradient is the host one.
            let qt = Tensor::<2>::from_data(TensorData::new(q_all, [n, NUM_ACTIONS]), &device)
                .require_grad();
            let (l, _) = tensor_loss(&cfg, &b, qt.clone(), targets, &device);
            let value = l
                .clone()
                .into_data()
                .try_to_vec::<f32>()
                .unwrap_or_default()[0];
            assert!(
                (f64::from(value) - host.loss).abs() < 1e-5,
                "{value} {}",
                host.loss
            );
            let grads = l.backward();
            let g = qt
                .grad(&grads)
                .map(|g| g.into_data().try_to_vec::<f32>().unwrap_or_default())
                .unwrap_or_default();
            assert_eq!(g.len(), host.dq.len());
            for (a, b) in g.iter().zip(&host.dq) {
                assert!((a - b).abs() < 1e-6, "{a} {b}");
            }
        }
    }
}
