//! Nadam (Dozat 2016, as `torch.optim.NAdam`), the optimizer of the paper's table 1.
//!
//! burn 0.22 ships no Nadam, so it is written here as a [`ModuleMapper`] over the module's float
//! parameters. Its state is a step count, the running product of the momentum schedule and the
//! first and second moments of every parameter, kept in the module's visit order, so that
//! [`Nadam::export`] and [`Nadam::import`] move it through a checkpoint without burn's record
//! format.
//!
//! For step `t = 1, 2, ...` with gradient `g`:
//! ```text
//! m_t = b1 m_{t-1} + (1 - b1) g            v_t = b2 v_{t-1} + (1 - b2) g^2
//! mu_t = b1 (1 - 0.5 * 0.96^(t psi))       mu_{t+1} = b1 (1 - 0.5 * 0.96^((t+1) psi))
//! P_t = prod_{i<=t} mu_i                   v_hat = v_t / (1 - b2^t)
//! theta -= lr [(1 - mu_t) / (1 - P_t) g + mu_{t+1} / (1 - P_t mu_{t+1}) m_t] / (sqrt(v_hat) + eps)
//! ```

use burn::module::{Module, ModuleMapper, Param};
use burn::optim::GradientsParams;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};

use rayon::prelude::*;

use crate::error::AgentError;
use tenon_core::check::Limit;

/// Nadam's hyper-parameters; the defaults are PyTorch's, the learning rate the paper's.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NadamConfig {
    /// Learning rate. Default 1e-4 (table 1).
    pub learning_rate: f64,
    /// First-moment decay `b1`. Default 0.9.
    pub beta1: f64,
    /// Second-moment decay `b2`. Default 0.999.
    pub beta2: f64,
    /// Added to the denominator. Default 1e-8.
    pub epsilon: f64,
    /// Momentum decay `psi` of the mu schedule. Default 0.004.
    pub momentum_decay: f64,
    /// Half-life of the learning rate, in optimizer steps: step `t` (from 1) takes
    /// `learning_rate * 0.5^((t - 1) / half_life)`. What fine-tuning keeps what it learned
    /// with: on a shifted cell the agent recovers within a few hundred updates and then, at a
    /// constant rate, drifts away again (docs/training.md, "Fine-tuning measured"). Default
    /// none, a constant rate (and then not written out).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub learning_rate_half_life_steps: Option<f64>,
}

impl Default for NadamConfig {
    fn default() -> Self {
        Self {
            learning_rate: 1e-4,
            beta1: 0.9,
            beta2: 0.999,
            epsilon: 1e-8,
            momentum_decay: 0.004,
            learning_rate_half_life_steps: None,
        }
    }
}

impl NadamConfig {
    /// Checks every value is in its range.
    pub fn validate(&self) -> Result<(), AgentError> {
        let open_one = |why| Limit {
            max_open: true,
            ..Limit::closed(0.0, 1.0, "", why)
        };
        tenon_core::check::check_all(&[
            (
                "learner.nadam.learning_rate",
                self.learning_rate,
                Limit::above(0.0, 1.0, "", "a step size; larger diverges at once"),
            ),
            (
                "learner.nadam.beta1",
                self.beta1,
                open_one("a moment decay"),
            ),
            (
                "learner.nadam.beta2",
                self.beta2,
                open_one("a moment decay"),
            ),
            (
                "learner.nadam.epsilon",
                self.epsilon,
                Limit::above(0.0, 1.0, "", "the denominator's guard"),
            ),
            (
                "learner.nadam.momentum_decay",
                self.momentum_decay,
                Limit::closed(0.0, 1.0, "", "Nadam's psi"),
            ),
        ])
        .map_err(|e| AgentError::Config(e.to_string()))?;
        if let Some(h) = self.learning_rate_half_life_steps {
            tenon_core::check::check_all(&[(
                "learner.nadam.learning_rate_half_life_steps",
                h,
                Limit::closed(1.0, 1e9, "steps", "a half-life of at least one update"),
            )])
            .map_err(|e| AgentError::Config(e.to_string()))?;
        }
        Ok(())
    }

    /// The learning rate of optimizer step `t` (from 1).
    pub fn learning_rate_at(&self, t: u64) -> f64 {
        match self.learning_rate_half_life_steps {
            // t stays far below 2^53.
            Some(h) => self.learning_rate * 0.5_f64.powf(t.saturating_sub(1) as f64 / h),
            None => self.learning_rate,
        }
    }
}

/// The scalars of step `t` (the module doc's formula), shared by this optimizer and the native
/// learner's.
#[derive(Debug, Clone, Copy)]
pub(crate) struct StepCoefficients {
    /// `1 / (1 - b2^t)`.
    pub inv_bias2: f64,
    /// `lr (1 - mu_t) / (1 - P_t)`.
    pub grad_coeff: f64,
    /// `lr mu_{t+1} / (1 - P_t mu_{t+1})`.
    pub moment_coeff: f64,
}

impl StepCoefficients {
    /// The coefficients of step `t`, multiplying `mu_t` into the running product `P`.
    pub(crate) fn advance(config: &NadamConfig, t: u64, mu_product: &mut f64) -> Self {
        let mu = |t: u64| {
            // The exponent is t * psi; t stays far below 2^53.
            let t = t as f64;
            config.beta1 * (1.0 - 0.5 * 0.96_f64.powf(t * config.momentum_decay))
        };
        let (mu_t, mu_next) = (mu(t), mu(t + 1));
        *mu_product *= mu_t;
        let lr = config.learning_rate_at(t);
        let bias2 = 1.0 - config.beta2.powi(i32::try_from(t).unwrap_or(i32::MAX));
        Self {
            inv_bias2: 1.0 / bias2,
            grad_coeff: lr * (1.0 - mu_t) / (1.0 - *mu_product),
            moment_coeff: lr * mu_next / (1.0 - *mu_product * mu_next),
        }
    }
}

/// One parameter's moments, flattened.
#[derive(Debug, Clone)]
struct Moments {
    m: Tensor<1>,
    v: Tensor<1>,
}

/// The optimizer with its state.
#[derive(Debug, Clone)]
pub struct Nadam {
    config: NadamConfig,
    step: u64,
    mu_product: f64,
    moments: Vec<Option<Moments>>,
}

/// Nadam's state on the host, for checkpoints.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct NadamState {
    /// Steps taken.
    pub step: u64,
    /// `P_t`, the product of the mu schedule so far.
    pub mu_product: f64,
    /// Per parameter in visit order: `(m, v)` flattened, or `None` before its first gradient.
    pub moments: Vec<Option<(Vec<f32>, Vec<f32>)>>,
}

impl Nadam {
    /// A fresh optimizer.
    pub fn new(config: NadamConfig) -> Result<Self, AgentError> {
        config.validate()?;
        Ok(Self {
            config,
            step: 0,
            mu_product: 1.0,
            moments: Vec::new(),
        })
    }

    /// Steps taken so far.
    #[cfg(test)]
    pub fn steps(&self) -> u64 {
        self.step
    }

    /// Applies one step to every parameter of `module` that has a gradient in `grads`.
    pub fn step<M: Module>(&mut self, module: M, grads: GradientsParams) -> M {
        self.step += 1;
        let c = StepCoefficients::advance(&self.config, self.step, &mut self.mu_product);
        let mut mapper = StepMapper {
            grads,
            moments: &mut self.moments,
            index: 0,
            beta1: self.config.beta1,
            beta2: self.config.beta2,
            epsilon: self.config.epsilon,
            inv_bias2: c.inv_bias2,
            grad_coeff: c.grad_coeff,
            moment_coeff: c.moment_coeff,
        };
        module.map(&mut mapper)
    }

    /// The state, copied to the host.
    pub fn export(&self) -> Result<NadamState, AgentError> {
        let moments = self
            .moments
            .iter()
            .map(|slot| {
                slot.as_ref()
                    .map(|mo| Ok((to_host(mo.m.clone())?, to_host(mo.v.clone())?)))
                    .transpose()
            })
            .collect::<Result<Vec<_>, AgentError>>()?;
        Ok(NadamState {
            step: self.step,
            mu_product: self.mu_product,
            moments,
        })
    }

    /// Restores a state taken by [`Nadam::export`]; the moments go to `device`, the backend's
    /// device without autodiff (where the gradients live).
    pub fn import(&mut self, state: &NadamState, device: &Device) -> Result<(), AgentError> {
        if !(state.mu_product.is_finite() && state.mu_product > 0.0 && state.mu_product <= 1.0) {
            return Err(AgentError::Checkpoint(format!(
                "nadam state: mu_product {} is not in (0, 1]",
                state.mu_product
            )));
        }
        let mut moments = Vec::with_capacity(state.moments.len());
        for slot in &state.moments {
            moments.push(match slot {
                None => None,
                Some((m, v)) => {
                    if m.len() != v.len() {
                        return Err(AgentError::Checkpoint(format!(
                            "nadam state: first moment has {} values, second {}",
                            m.len(),
                            v.len()
                        )));
                    }
                    Some(Moments {
                        m: from_host(m, device),
                        v: from_host(v, device),
                    })
                }
            });
        }
        self.step = state.step;
        self.mu_product = state.mu_product;
        self.moments = moments;
        Ok(())
    }
}

pub(crate) fn to_host<const D: usize>(t: Tensor<D>) -> Result<Vec<f32>, AgentError> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| AgentError::Backend(format!("reading a tensor back: {e:?}")))
}

pub(crate) fn from_host(values: &[f32], device: &Device) -> Tensor<1> {
    Tensor::from_data(TensorData::new(values.to_vec(), [values.len()]), device)
}

struct StepMapper<'a> {
    grads: GradientsParams,
    moments: &'a mut Vec<Option<Moments>>,
    index: usize,
    beta1: f64,
    beta2: f64,
    epsilon: f64,
    inv_bias2: f64,
    grad_coeff: f64,
    moment_coeff: f64,
}

impl ModuleMapper for StepMapper<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let index = self.index;
        self.index += 1;
        if self.moments.len() <= index {
            self.moments.resize(index + 1, None);
        }
        let (id, tensor, mapper) = param.consume();
        let Some(grad) = self.grads.remove::<D>(id) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let require_grad = tensor.is_require_grad();
        let dims = tensor.dims();
        let n: usize = dims.iter().product();
        let g: Tensor<1> = grad.reshape([n]);
        let (m, v) = match self.moments[index].take() {
            Some(Moments { m, v }) => (
                m.mul_scalar(self.beta1)
                    .add(g.clone().mul_scalar(1.0 - self.beta1)),
                v.mul_scalar(self.beta2)
                    .add(g.clone().square().mul_scalar(1.0 - self.beta2)),
            ),
            None => (
                g.clone().mul_scalar(1.0 - self.beta1),
                g.clone().square().mul_scalar(1.0 - self.beta2),
            ),
        };
        let denom = v
            .clone()
            .mul_scalar(self.inv_bias2)
            .sqrt()
            .add_scalar(self.epsilon);
        let delta = g
            .mul_scalar(self.grad_coeff)
            .add(m.clone().mul_scalar(self.moment_coeff))
            .div(denom);
        let updated = tensor.inner().sub(delta.reshape(dims));
        self.moments[index] = Some(Moments { m, v });
        let mut updated = Tensor::from_inner(updated);
        if require_grad {
            updated = updated.require_grad();
        }
        Param::from_mapped_value(id, updated, mapper)
    }
}

/// Nadam on host vectors: the update of the `nadam` module, element by element.
#[derive(Debug, Clone)]
pub(crate) struct HostNadam {
    pub(crate) config: NadamConfig,
    pub(crate) step: u64,
    pub(crate) mu_product: f64,
    /// Per parameter `(m, v)`; empty before the first step.
    pub(crate) moments: Vec<(Vec<f32>, Vec<f32>)>,
}

impl HostNadam {
    /// One step of every parameter with its gradient.
    pub(crate) fn step(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
        self.step += 1;
        let c = StepCoefficients::advance(&self.config, self.step, &mut self.mu_product);
        let first = self.moments.is_empty();
        if first {
            self.moments = params
                .iter()
                .map(|p| (vec![0.0; p.len()], vec![0.0; p.len()]))
                .collect();
        }
        let b1 = self.config.beta1 as f32;
        let b2 = self.config.beta2 as f32;
        let (c1, c2) = (
            (1.0 - self.config.beta1) as f32,
            (1.0 - self.config.beta2) as f32,
        );
        let eps = self.config.epsilon as f32;
        let inv_bias2 = c.inv_bias2 as f32;
        let grad_coeff = c.grad_coeff as f32;
        let moment_coeff = c.moment_coeff as f32;
        params
            .par_iter_mut()
            .zip(grads.par_iter())
            .zip(self.moments.par_iter_mut())
            .for_each(|((p, g), (m, v))| {
                for (((p, g), m), v) in p.iter_mut().zip(g).zip(m.iter_mut()).zip(v.iter_mut()) {
                    if first {
                        *m = g * c1;
                        *v = g * g * c2;
                    } else {
                        *m = *m * b1 + g * c1;
                        *v = *v * b2 + g * g * c2;
                    }
                    let denom = (*v * inv_bias2).sqrt() + eps;
                    *p -= (g * grad_coeff + *m * moment_coeff) / denom;
                }
            });
    }

    /// The state, each moment laid out by `layout(parameter index, values)` (burn's layout
    /// from the learner's own).
    pub(crate) fn export(&self, layout: impl Fn(usize, &[f32]) -> Vec<f32>) -> NadamState {
        NadamState {
            step: self.step,
            mu_product: self.mu_product,
            moments: self
                .moments
                .iter()
                .enumerate()
                .map(|(i, (m, v))| Some((layout(i, m), layout(i, v))))
                .collect(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use burn::module::Module;

    #[derive(Module, Debug)]
    struct Vector {
        p: Param<Tensor<1>>,
    }

    fn device() -> Device {
        Device::flex().autodiff()
    }

    fn run_steps(values: &[f32], steps: usize, opt: &mut Nadam) -> Vec<f32> {
        let dev = device();
        let mut model = Vector {
            p: Param::from_tensor(from_host(values, &dev).require_grad()),
        };
        for _ in 0..steps {
            // Loss sum(p^2) has the gradient 2p.
            let loss = model.p.val().square().sum();
            let grads = GradientsParams::from_grads(loss.backward(), &model);
            model = opt.step(model, grads);
        }
        to_host(model.p.val()).unwrap_or_default()
    }

    /// The reference vector of learning-stack.md, computed by `torch.optim.NAdam`.
    #[test]
    fn five_steps_match_torch_nadam() {
        let mut opt = Nadam::new(NadamConfig {
            learning_rate: 0.1,
            ..NadamConfig::default()
        })
        .unwrap_or_else(|e| panic!("{e}"));
        let p = run_steps(&[1.0, -2.0, 3.0], 5, &mut opt);
        let expected = [0.623_662_95_f32, -1.608_459_7, 2.603_798_9];
        for (a, b) in p.iter().zip(expected) {
            assert!((a - b).abs() < 2e-6, "{p:?} vs {expected:?}");
        }
    }

    /// The first two steps worked by hand from the formula in the module doc.
    #[test]
    fn two_steps_match_the_hand_computed_formula() {
        let cfg = NadamConfig {
            learning_rate: 0.01,
            ..NadamConfig::default()
        };
        let mut opt = Nadam::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        let p = run_steps(&[0.5], 2, &mut opt);
        let (b1, b2, eps, lr) = (0.9_f64, 0.999_f64, 1e-8_f64, 0.01_f64);
        let mu = |t: f64| b1 * (1.0 - 0.5 * 0.96_f64.powf(t * 0.004));
        let mut theta = 0.5_f64;
        let (mut m, mut v, mut prod) = (0.0, 0.0, 1.0);
        for t in 1..=2 {
            let t = f64::from(t);
            let g = 2.0 * theta;
            m = b1 * m + (1.0 - b1) * g;
            v = b2 * v + (1.0 - b2) * g * g;
            prod *= mu(t);
            let v_hat = v / (1.0 - b2.powf(t));
            theta -= lr
                * ((1.0 - mu(t)) / (1.0 - prod) * g + mu(t + 1.0) / (1.0 - prod * mu(t + 1.0)) * m)
                / (v_hat.sqrt() + eps);
        }
        assert!(
            (f64::from(p[0]) - theta).abs() < 1e-6,
            "{} vs {theta}",
            p[0]
        );
    }

    #[test]
    fn exported_state_resumes_bit_exactly() {
        let cfg = NadamConfig {
            learning_rate: 0.05,
            ..NadamConfig::default()
        };
        let mut straight = Nadam::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        let all = run_steps(&[1.0, -2.0, 3.0], 6, &mut straight);

        let mut first = Nadam::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        let half = run_steps(&[1.0, -2.0, 3.0], 3, &mut first);
        let state = first.export().unwrap_or_else(|e| panic!("{e}"));
        let mut second = Nadam::new(cfg).unwrap_or_else(|e| panic!("{e}"));
        second
            .import(&state, &Device::flex())
            .unwrap_or_else(|e| panic!("{e}"));
        let resumed = run_steps(&half, 3, &mut second);
        let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&all), bits(&resumed));
        assert_eq!(second.steps(), 6);
    }

    #[test]
    fn bad_hyper_parameters_are_refused() {
        for cfg in [
            NadamConfig {
                learning_rate: 0.0,
                ..NadamConfig::default()
            },
            NadamConfig {
                beta1: 1.0,
                ..NadamConfig::default()
            },
            NadamConfig {
                epsilon: f64::NAN,
                ..NadamConfig::default()
            },
            NadamConfig {
                learning_rate_half_life_steps: Some(0.5),
                ..NadamConfig::default()
            },
            NadamConfig {
                learning_rate_half_life_steps: Some(f64::INFINITY),
                ..NadamConfig::default()
            },
        ] {
            assert!(Nadam::new(cfg).is_err(), "{cfg:?}");
        }
    }

    #[test]
    fn a_half_life_halves_the_rate_and_the_step() {
        let cfg = NadamConfig {
            learning_rate: 0.01,
            learning_rate_half_life_steps: Some(2.0),
            ..NadamConfig::default()
        };
        for (t, lr) in [
            (1, 0.01),
            (3, 0.005),
            (5, 0.0025),
            (2, 0.01 * 0.5_f64.sqrt()),
        ] {
            assert!((cfg.learning_rate_at(t) - lr).abs() < 1e-15, "{t}");
        }
        // Step 3's coefficients are half a constant rate's, whose moments are the same.
        let constant = NadamConfig {
            learning_rate_half_life_steps: None,
            ..cfg
        };
        let (mut p, mut q) = (1.0, 1.0);
        for t in 1..=3 {
            let (a, b) = (
                StepCoefficients::advance(&cfg, t, &mut p),
                StepCoefficients::advance(&constant, t, &mut q),
            );
            let ratio = cfg.learning_rate_at(t) / 0.01;
            assert!((a.grad_coeff - ratio * b.grad_coeff).abs() < 1e-15, "{t}");
            assert!(
                (a.moment_coeff - ratio * b.moment_coeff).abs() < 1e-15,
                "{t}"
            );
            assert_eq!(a.inv_bias2, b.inv_bias2);
        }
        // Off, it is not written out: older configurations keep their text and run id.
        let text = toml::to_string(&constant).unwrap_or_else(|e| panic!("{e}"));
        assert!(!text.contains("half_life"), "{text}");
    }

    #[test]
    fn a_corrupt_state_is_refused() {
        let mut opt = Nadam::new(NadamConfig::default()).unwrap_or_else(|e| panic!("{e}"));
        let bad = NadamState {
            step: 1,
            mu_product: 0.5,
            moments: vec![Some((vec![1.0], vec![1.0, 2.0]))],
        };
        assert!(opt.import(&bad, &Device::flex()).is_err());
        let bad = NadamState {
            step: 1,
            mu_product: f64::NAN,
            moments: vec![],
        };
        assert!(opt.import(&bad, &Device::flex()).is_err());
    }
}
