//! tenon's own learner: the network of [`crate::network`] with its forward pass, backward pass
//! and Nadam written for this one architecture, on the host, with faer's matrix products.
//!
//! Why by hand: profiled on the 2-core machine, burn-flex spent most of an update outside its
//! matrix products (im2col into NHWC and back, autodiff bookkeeping, zero-filling), which left
//! it 2.5-3.7 times slower than PyTorch. The architecture is fixed (convolutions without padding,
//! ReLU, flatten, one FC, concatenation, an MLP, the dueling heads), so every pass is a handful
//! of matrix products with no graph to record:
//!
//! - activations of the convolutions live channels last over the whole batch (`[n, H, W, C]`),
//!   so a convolution is one product `cols [n P, k k C] . W [k k C, O]` whose result is already
//!   the next layer's input, and its weight gradient is one product with the same `cols`, kept
//!   from the forward pass;
//! - the products are faer's ([`faer::linalg::matmul::matmul`]), a safe API over runtime-
//!   dispatched SIMD kernels, on both cores. Its results do not depend on the thread count
//!   (a test below compares 1, 2 and 3 threads bit for bit): same seed, same bits;
//! - the parameters, their shapes and their order are burn's ([`QNet::export`]: conv weights
//!   `[out, in, k, k]`, linear weights `[in, out]`), so checkpoints are shared with
//!   [`crate::burn_learner::BurnLearner`] and a seed gives the same initial network on both.
//!
//! Nadam is the update of the crate's `nadam` module (burn's), element by element on the host
//! (`HostNadam`), with its state in the same [`crate::NadamState`].
//!
//! The parts: `layout` (each layer's shape, and parameters between burn's layout and this
//! one), `kernels` (the matrix product, im2col and its adjoint, buffers, the elementwise
//! steps), `forward` (the pass, keeping what the backward pass needs), `backward`; here, the
//! learner: its update takes its targets, loss and `dL/dQ` from [`crate::dqn`].

mod backward;
mod forward;
mod kernels;
mod layout;

use crate::dqn;
use crate::error::AgentError;
use crate::learner::{LearnerConfig, LearnerState, ObsBatch, QLearner, TrainBatch, UpdateStats};
use crate::nadam::HostNadam;
use crate::network::{HostParams, QNet};
use backward::backward;
use faer::Par;
use forward::{Cache, forward, inputs};
use kernels::Pool;
use layout::{Geometry, relayout, to_burn, to_internal};

/// [`QLearner`] by tenon's own kernels (see the module doc), the default learner.
#[derive(Debug, Clone)]
pub struct NativeLearner {
    cfg: LearnerConfig,
    geometry: Geometry,
    shapes: Vec<Vec<usize>>,
    online: Vec<Vec<f32>>,
    target: Vec<Vec<f32>>,
    optim: HostNadam,
    par: Par,
    /// Buffers of the online pass and of the bootstrap, which run side by side.
    pools: [Pool; 2],
}

impl NativeLearner {
    /// A learner with fresh weights drawn from `seed` (the same as burn's of that seed), its
    /// products on as many threads as rayon's pool has.
    pub fn new(cfg: LearnerConfig, seed: u64) -> Result<Self, AgentError> {
        cfg.nadam.validate()?;
        let geometry = Geometry::new(&cfg)?;
        let initial = QNet::new(&cfg.network, seed, &burn::tensor::Device::flex())?.export()?;
        let shapes = geometry.shapes();
        let online = to_internal(&geometry, &Self::checked(&shapes, &initial)?);
        Ok(Self {
            optim: HostNadam {
                config: cfg.nadam,
                step: 0,
                mu_product: 1.0,
                moments: Vec::new(),
            },
            cfg,
            geometry,
            shapes,
            target: online.clone(),
            online,
            par: Par::rayon(0),
            pools: [Pool::default(), Pool::default()],
        })
    }

    /// The same learner with its products on `threads` threads (1: on the caller's). The
    /// results do not depend on it.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.par = if threads <= 1 {
            Par::Seq
        } else {
            Par::rayon(threads)
        };
        self
    }

    /// The configuration.
    pub fn config(&self) -> &LearnerConfig {
        &self.cfg
    }

    /// Number of trainable values.
    pub fn num_params(&self) -> usize {
        self.online.iter().map(Vec::len).sum()
    }

    /// Checks `params` against the network's shapes and takes their values.
    fn checked(shapes: &[Vec<usize>], params: &HostParams) -> Result<Vec<Vec<f32>>, AgentError> {
        if params.len() != shapes.len() {
            return Err(AgentError::Checkpoint(format!(
                "network has {} parameter tensors, the checkpoint {}",
                shapes.len(),
                params.len()
            )));
        }
        let mut out = Vec::with_capacity(params.len());
        for (i, (want, (shape, values))) in shapes.iter().zip(params).enumerate() {
            let n: usize = want.iter().product();
            if shape != want || values.len() != n {
                return Err(AgentError::Checkpoint(format!(
                    "parameter {i}: the network has shape {want:?}, the checkpoint {shape:?} \
                     with {} values",
                    values.len()
                )));
            }
            if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
                return Err(AgentError::Checkpoint(format!(
                    "parameter {i}: value {bad} is not finite"
                )));
            }
            out.push(values.clone());
        }
        Ok(out)
    }

    /// Parameters in the learner's layout as burn's `(shape, values)`.
    fn host(&self, params: &[Vec<f32>]) -> HostParams {
        self.shapes
            .iter()
            .cloned()
            .zip(to_burn(&self.geometry, params))
            .collect()
    }
}

impl NativeLearner {
    /// [`QLearner::update`] on the calling thread.
    fn update_here(&mut self, batch: &TrainBatch) -> Result<UpdateStats, AgentError> {
        let n = batch.check()?;
        if n == 0 {
            return Err(AgentError::Observation("an empty training batch".into()));
        }
        let g = &self.geometry;
        let par = self.par;
        let (online, target_net, double) = (&self.online, &self.target, self.cfg.double_dqn);
        let [pool, side_pool] = &mut self.pools;
        // The bootstrap on the next states and the online pass on the states are independent:
        // they run as two tasks (each product still on every thread that is free), and each
        // gives the same bits as when run one after the other.
        let mut cache = Cache::default();
        let ((cols, vectors, q_all), (q_next, picks)) = rayon::join(
            || {
                let (cols, vectors) = inputs(g, &batch.obs, n, pool);
                let q = forward(
                    g,
                    online,
                    (&cols, &vectors),
                    n,
                    (par, &mut *pool),
                    Some(&mut cache),
                );
                (cols, vectors, q)
            },
            || {
                let (next_cols, next_vectors) = inputs(g, &batch.next, n, side_pool);
                let next = (next_cols.as_slice(), next_vectors.as_slice());
                let q_next = forward(g, target_net, next, n, (par, &mut *side_pool), None);
                let online_next =
                    double.then(|| forward(g, online, next, n, (par, &mut *side_pool), None));
                side_pool.give(next_cols);
                (q_next, online_next)
            },
        );
        let targets = dqn::td_targets(batch, &q_next, picks.as_deref());
        drop(vectors);
        let dqn::LossGradient { dq, loss, mean_q } =
            dqn::loss_gradient(&self.cfg, batch, &q_all, &targets);
        if !loss.is_finite() {
            return Err(AgentError::Backend(format!(
                "the TD loss is {loss}; refusing to step the optimizer"
            )));
        }
        let grads = backward(g, &self.online, (&cols, &cache), &dq, n, (par, pool));
        self.optim.step(&mut self.online, &grads);
        pool.give_all(grads);
        pool.give(cols);
        // The MLP's inputs are small and not the pool's: they are dropped.
        pool.give_all(cache.cols.into_iter().chain(cache.conv_out));
        Ok(UpdateStats { loss, mean_q })
    }
}

impl QLearner for NativeLearner {
    fn q_values(&self, obs: &ObsBatch) -> Result<Vec<f32>, AgentError> {
        let n = obs.check()?;
        if n == 0 {
            return Ok(Vec::new());
        }
        let mut pool = Pool::default();
        let (cols, vectors) = inputs(&self.geometry, obs, n, &mut pool);
        Ok(forward(
            &self.geometry,
            &self.online,
            (&cols, &vectors),
            n,
            (self.par, &mut pool),
            None,
        ))
    }

    fn update(&mut self, batch: &TrainBatch) -> Result<UpdateStats, AgentError> {
        // The whole update runs on a thread of rayon's pool, so that its parallel products
        // split from a worker, whose idle partner steals the other half, instead of each being
        // injected into the pool from outside and waited for (a wake-up of a sleeping thread,
        // slow on a virtual machine, per product). Where it is already on a pool thread (the
        // trainer's overlapped steps, a test's own pool) or single-threaded, it runs in place.
        if matches!(self.par, Par::Seq) || rayon::current_thread_index().is_some() {
            self.update_here(batch)
        } else {
            rayon::scope(|_| self.update_here(batch))
        }
    }

    fn sync_target(&mut self) {
        self.target.clone_from(&self.online);
    }

    fn export(&self) -> Result<LearnerState, AgentError> {
        Ok(LearnerState {
            online: self.host(&self.online),
            target: self.host(&self.target),
            optimizer: self
                .optim
                .export(|i, v| relayout(&self.geometry, i, v, false)),
        })
    }

    fn import(&mut self, state: &LearnerState) -> Result<(), AgentError> {
        let online = Self::checked(&self.shapes, &state.online)?;
        let target = Self::checked(&self.shapes, &state.target)?;
        let opt = &state.optimizer;
        if !(opt.mu_product.is_finite() && opt.mu_product > 0.0 && opt.mu_product <= 1.0) {
            return Err(AgentError::Checkpoint(format!(
                "nadam state: mu_product {} is not in (0, 1]",
                opt.mu_product
            )));
        }
        let moments = if opt.moments.is_empty() {
            Vec::new()
        } else {
            if opt.moments.len() != self.shapes.len() {
                return Err(AgentError::Checkpoint(format!(
                    "nadam state has moments of {} parameters, the network {}",
                    opt.moments.len(),
                    self.shapes.len()
                )));
            }
            let mut out = Vec::with_capacity(opt.moments.len());
            for (i, (slot, p)) in opt.moments.iter().zip(&online).enumerate() {
                match slot {
                    Some((m, v)) if m.len() == p.len() && v.len() == p.len() => {
                        out.push((
                            relayout(&self.geometry, i, m, true),
                            relayout(&self.geometry, i, v, true),
                        ));
                    }
                    Some((m, v)) => {
                        return Err(AgentError::Checkpoint(format!(
                            "nadam state: parameter {i} has {} values, its moments {} and {}",
                            p.len(),
                            m.len(),
                            v.len()
                        )));
                    }
                    None => {
                        return Err(AgentError::Checkpoint(format!(
                            "nadam state: parameter {i} has no moments while others have"
                        )));
                    }
                }
            }
            out
        };
        self.online = to_internal(&self.geometry, &online);
        self.target = to_internal(&self.geometry, &target);
        self.optim = HostNadam {
            config: self.cfg.nadam,
            step: opt.step,
            mu_product: opt.mu_product,
            moments,
        };
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::burn_learner::BurnLearner;
    use crate::learner::Loss;
    use crate::nadam::NadamConfig;
    use crate::network::{ConvLayer, IMAGE_PIXELS, NetworkConfig, VECTOR_LEN};
    use tenon_core::NUM_ACTIONS;

    /// A small network unlike the presets: a first stride that does not divide its kernel (no
    /// blocks), two hidden layers, `Mz` taken.
    fn odd_network() -> NetworkConfig {
        NetworkConfig {
            conv: vec![
                ConvLayer {
                    channels: 4,
                    kernel: 5,
                    stride: 3,
                },
                ConvLayer {
                    channels: 6,
                    kernel: 3,
                    stride: 2,
                },
            ],
            image_features: 16,
            hidden: vec![12, 10],
            pose_scale: [1e3, 1e3, 1e3, 57.3, 57.3, 57.3],
            wrench_scale: [0.1, 0.1, 0.1, 1.0, 1.0],
            mz_scale: Some(10.0),
        }
    }

    fn config(network: NetworkConfig, loss: Loss, double_dqn: bool, demo: f64) -> LearnerConfig {
        LearnerConfig {
            network,
            nadam: NadamConfig {
                learning_rate: 1e-3,
                ..NadamConfig::default()
            },
            double_dqn,
            loss,
            demo_loss_weight: demo,
            demo_margin: 0.8,
        }
    }

    fn obs(n: usize, salt: u32) -> ObsBatch {
        let mut rng = tenon_core::Rng::seed_from_u64(u64::from(salt));
        ObsBatch {
            images: (0..n * IMAGE_PIXELS)
                .map(|_| rng.below(256) as u8)
                .collect(),
            vectors: (0..n * VECTOR_LEN)
                .map(|_| rng.uniform_range(-0.02, 0.02) as f32)
                .collect(),
        }
    }

    fn batch(n: usize, demo: bool) -> TrainBatch {
        TrainBatch {
            obs: obs(n, 1),
            actions: (0..n as u32).map(|i| (i * 7) % 33).collect(),
            returns: (0..n).map(|i| 0.1 * i as f32 - 0.3).collect(),
            bootstrap_discount: (0..n).map(|i| if i % 3 == 0 { 0.0 } else { 0.9 }).collect(),
            next: obs(n, 2),
            demo: if demo {
                (0..n).map(|i| i % 2 == 0).collect()
            } else {
                Vec::new()
            },
            // Labels that differ from the actions taken on some samples (a teacher's on the
            // agent's steps): both learners must favour the label, not the action.
            demo_actions: if demo {
                (0..n as u32).map(|i| (i * 11 + 3) % 33).collect()
            } else {
                Vec::new()
            },
        }
    }

    fn bits(p: &HostParams) -> Vec<u32> {
        p.iter()
            .flat_map(|(_, v)| v.iter().map(|x| x.to_bits()))
            .collect()
    }

    fn ok<T>(r: Result<T, AgentError>) -> T {
        r.unwrap_or_else(|e| panic!("{e}"))
    }

    /// The same seed gives burn's network, and the forward pass computes burn's Q values.
    #[test]
    fn q_values_are_burns() {
        for network in [NetworkConfig::fast(), NetworkConfig::paper(), odd_network()] {
            let cfg = config(network, Loss::HalfSquared, false, 0.0);
            let native = ok(NativeLearner::new(cfg.clone(), 17));
            let burn = ok(BurnLearner::new(cfg, 17));
            assert_eq!(ok(native.export()).online, ok(burn.export()).online);
            let o = obs(5, 9);
            let a = ok(native.q_values(&o));
            let b = ok(burn.q_values(&o));
            assert_eq!(a.len(), 5 * NUM_ACTIONS);
            let scale = b.iter().fold(1e-3_f32, |m, v| m.max(v.abs()));
            for (x, y) in a.iter().zip(&b) {
                assert!((x - y).abs() <= 1e-4 * scale, "{x} vs {y}");
            }
        }
    }

    /// The loss of `batch` at `params`, with the bootstrap targets held fixed.
    fn loss_at(l: &NativeLearner, params: &[Vec<f32>], b: &TrainBatch, target: &[f32]) -> f64 {
        let n = b.actions.len();
        let mut pool = Pool::default();
        let (cols, vectors) = inputs(&l.geometry, &b.obs, n, &mut pool);
        let input = (cols.as_slice(), vectors.as_slice());
        let q = forward(&l.geometry, params, input, n, (Par::Seq, &mut pool), None);
        dqn::loss_gradient(&l.cfg, b, &q, target).loss
    }

    /// The backward pass against central differences of the loss, on every kind of layer and
    /// every loss term.
    #[test]
    fn gradients_match_finite_differences() {
        for (loss, demo) in [(Loss::HalfSquared, 0.0), (Loss::Huber, 1.0)] {
            let cfg = config(odd_network(), loss, false, demo);
            let l = ok(NativeLearner::new(cfg, 3));
            let b = batch(6, demo > 0.0);
            let n = 6;
            let target: Vec<f32> = b.returns.iter().map(|r| r * 4.0).collect();
            let mut cache = Cache::default();
            let mut pool = Pool::default();
            let (cols, vectors) = inputs(&l.geometry, &b.obs, n, &mut pool);
            let input = (cols.as_slice(), vectors.as_slice());
            let par = (Par::Seq, &mut pool);
            let q = forward(&l.geometry, &l.online, input, n, par, Some(&mut cache));
            let dq = dqn::loss_gradient(&l.cfg, &b, &q, &target).dq;
            let par = (Par::Seq, &mut pool);
            let grads = backward(&l.geometry, &l.online, (&cols, &cache), &dq, n, par);
            let mut rng = tenon_core::Rng::seed_from_u64(5);
            let mut checked = 0;
            for (t, g) in grads.iter().enumerate() {
                for _ in 0..6 {
                    let i = rng.below(g.len() as u64) as usize;
                    let h = 1e-3_f32;
                    let mut p = l.online.clone();
                    p[t][i] += h;
                    let up = loss_at(&l, &p, &b, &target);
                    p[t][i] -= 2.0 * h;
                    let down = loss_at(&l, &p, &b, &target);
                    let numeric = (up - down) / (2.0 * f64::from(h));
                    let analytic = f64::from(g[i]);
                    assert!(
                        (numeric - analytic).abs() <= 2e-3 + 0.03 * analytic.abs(),
                        "{loss:?} parameter {t}[{i}]: analytic {analytic}, numeric {numeric}"
                    );
                    checked += usize::from(analytic.abs() > 1e-3);
                }
            }
            assert!(checked > 20, "only {checked} gradients were not ~0");
        }
    }

    /// Whole updates (bootstrap, loss, gradients, Nadam) follow burn's, within float rounding.
    #[test]
    fn updates_follow_burns() {
        for (network, loss, double_dqn, demo) in [
            (NetworkConfig::fast(), Loss::HalfSquared, true, 0.0),
            (odd_network(), Loss::Huber, false, 1.0),
        ] {
            let cfg = config(network, loss, double_dqn, demo);
            let mut native = ok(NativeLearner::new(cfg.clone(), 8));
            let mut burn = ok(BurnLearner::new(cfg, 8));
            let b = batch(8, demo > 0.0);
            for k in 0..12 {
                let x = ok(native.update(&b));
                let y = ok(burn.update(&b));
                let tol = 1e-3 * y.loss.abs().max(1e-2);
                assert!((x.loss - y.loss).abs() <= tol, "update {k}: {x:?} vs {y:?}");
                assert!(
                    (x.mean_q - y.mean_q).abs() <= 1e-3,
                    "update {k}: {x:?} vs {y:?}"
                );
                if k == 5 {
                    native.sync_target();
                    burn.sync_target();
                }
            }
            let (a, c) = (ok(native.export()), ok(burn.export()));
            assert_eq!(a.optimizer.step, c.optimizer.step);
            assert!((a.optimizer.mu_product - c.optimizer.mu_product).abs() < 1e-12);
        }
    }

    /// The products split over output blocks only: one thread or two give the same bits.
    #[test]
    fn the_thread_count_does_not_change_the_bits() {
        let pool = |threads| {
            rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .unwrap_or_else(|e| panic!("{e}"))
        };
        let run = |threads: usize| {
            pool(threads).install(|| {
                let cfg = config(NetworkConfig::paper(), Loss::HalfSquared, false, 0.0);
                let mut l = ok(NativeLearner::new(cfg, 2)).with_threads(threads);
                let b = batch(16, false);
                for _ in 0..2 {
                    ok(l.update(&b));
                }
                bits(&ok(l.export()).online)
            })
        };
        assert_eq!(run(1), run(2));
        assert_eq!(run(2), run(3));
    }

    /// An update called from outside rayon's pool moves onto one of its threads; called on a
    /// pool thread it runs in place: the same bits either way.
    #[test]
    fn an_update_gives_the_same_bits_on_and_off_the_pool() {
        let run = |on_pool: bool| {
            let cfg = config(NetworkConfig::fast(), Loss::Huber, true, 0.0);
            let mut l = ok(NativeLearner::new(cfg, 5));
            let b = batch(16, false);
            for _ in 0..2 {
                if on_pool {
                    rayon::scope(|_| {
                        assert!(rayon::current_thread_index().is_some());
                        ok(l.update(&b))
                    });
                } else {
                    assert!(rayon::current_thread_index().is_none());
                    ok(l.update(&b));
                }
            }
            bits(&ok(l.export()).online)
        };
        assert_eq!(run(true), run(false));
    }

    /// What an update takes from the pools it gives back: their size stops at the first one's.
    #[test]
    fn the_buffer_pools_do_not_grow() {
        for network in [NetworkConfig::fast(), odd_network()] {
            let cfg = config(network, Loss::HalfSquared, true, 0.0);
            let mut l = ok(NativeLearner::new(cfg, 4));
            let b = batch(8, false);
            let held = |l: &NativeLearner| l.pools.iter().map(Pool::held).sum::<usize>();
            ok(l.update(&b));
            ok(l.update(&b));
            let after_two = held(&l);
            assert!(after_two > 0);
            for _ in 0..20 {
                ok(l.update(&b));
            }
            assert_eq!(held(&l), after_two);
            assert!(l.pools.iter().all(|p| p.0.len() <= Pool::MAX));
        }
    }

    #[test]
    fn export_import_resumes_bit_exactly() {
        let cfg = config(NetworkConfig::fast(), Loss::HalfSquared, true, 0.0);
        let b = batch(4, false);
        let mut a = ok(NativeLearner::new(cfg.clone(), 9));
        for _ in 0..3 {
            ok(a.update(&b));
        }
        a.sync_target();
        let mid = ok(a.export());
        for _ in 0..3 {
            ok(a.update(&b));
        }
        let mut c = ok(NativeLearner::new(cfg.clone(), 1234));
        ok(c.import(&mid));
        for _ in 0..3 {
            ok(c.update(&b));
        }
        let (ea, ec) = (ok(a.export()), ok(c.export()));
        assert_eq!(bits(&ea.online), bits(&ec.online));
        assert_eq!(bits(&ea.target), bits(&ec.target));
        assert_eq!(ea.optimizer, ec.optimizer);
        // A burn learner continues from the same state.
        let mut burn = ok(BurnLearner::new(cfg, 0));
        ok(burn.import(&mid));
        assert_eq!(ok(burn.export()).online, mid.online);
    }

    #[test]
    fn malformed_batches_and_states_are_errors() {
        let cfg = config(NetworkConfig::fast(), Loss::HalfSquared, false, 0.0);
        let mut l = ok(NativeLearner::new(cfg.clone(), 5));
        let mut b = batch(4, false);
        b.actions[0] = 33;
        assert!(l.update(&b).is_err());
        let mut b = batch(4, false);
        b.returns.pop();
        assert!(l.update(&b).is_err());
        let mut b = batch(4, false);
        b.bootstrap_discount[1] = f32::INFINITY;
        assert!(l.update(&b).is_err());
        let mut o = obs(2, 0);
        o.images.pop();
        assert!(l.q_values(&o).is_err());
        assert!(l.q_values(&ObsBatch::default()).is_ok_and(|q| q.is_empty()));

        ok(l.update(&batch(4, false)));
        let good = ok(l.export());
        let paper = ok(NativeLearner::new(
            config(NetworkConfig::paper(), Loss::HalfSquared, false, 0.0),
            5,
        ));
        let mut wrong = ok(paper.export());
        assert!(l.import(&wrong).is_err(), "another network's weights");
        wrong = good.clone();
        wrong.online[3].1[0] = f32::NAN;
        assert!(l.import(&wrong).is_err(), "a weight that is not finite");
        wrong = good.clone();
        if let Some(Some((m, _))) = wrong.optimizer.moments.get_mut(2) {
            m.pop();
        }
        assert!(l.import(&wrong).is_err(), "a moment of the wrong length");
        wrong = good.clone();
        wrong.optimizer.mu_product = 0.0;
        assert!(l.import(&wrong).is_err());
        // Nothing was taken from the refused states.
        assert_eq!(bits(&ok(l.export()).online), bits(&good.online));
    }
}
