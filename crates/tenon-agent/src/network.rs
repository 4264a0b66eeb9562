//! The MS-Dueling-DQN of the paper's fig. 5, in burn.
//!
//! ```text
//! image 1x100x100 -> conv -> conv -> conv -> flatten -> FC ─┐
//!                                          pose (6) ─────────┼─ concat -> MLP -> value (1)
//!                                 wrench (5 or 6) ─────────┘                -> advantage (33)
//! Q = V + A - mean(A)                                                           (eq. 8)
//! ```
//!
//! The paper gives no sizes; [`NetworkConfig::paper`] takes those of the measurement in
//! `docs/research/learning-stack.md` (an Atari-style CNN, 256-wide layers), [`NetworkConfig::fast`]
//! a network about a fifth of its cost per sample. Weights are initialised from our own seeded
//! RNG (uniform in `±1/sqrt(fan_in)`, PyTorch's default for these layers), so a seed gives the
//! same network on every backend.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{Linear, LinearConfig};
use burn::tensor::activation::relu;
use burn::tensor::{Device, Tensor, TensorData};
use serde::{Deserialize, Serialize};
use tenon_core::{NUM_ACTIONS, Rng};

use crate::error::AgentError;
use tenon_core::check::{Limit, check_all, check_each};

/// Side of the square image the network takes (the task's ROI crop).
pub const IMAGE_SIDE: usize = 100;
/// Pixels of one image.
pub const IMAGE_PIXELS: usize = IMAGE_SIDE * IMAGE_SIDE;
/// Length of the stored vector of an observation: pose (6) then wrench (6, with `Mz`).
pub const VECTOR_LEN: usize = 12;
/// Length of the network's vector input without `Mz`: the paper's P and F (eq. 1).
pub const PAPER_VECTOR_INPUTS: usize = 11;

/// One convolution layer, without padding.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ConvLayer {
    /// Output channels.
    pub channels: usize,
    /// Square kernel side, pixels.
    pub kernel: usize,
    /// Stride, pixels.
    pub stride: usize,
}

/// Sizes of the network and the scaling of its vector inputs.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct NetworkConfig {
    /// The convolutions on the image, in order (ReLU after each).
    pub conv: Vec<ConvLayer>,
    /// Width of the FC layer after the flattened convolutions.
    pub image_features: usize,
    /// Widths of the MLP after the concatenation (ReLU after each).
    pub hidden: Vec<usize>,
    /// Multiplies `[x, y, z, rx, ry, rz]` of the pose (metres, radians) before the network.
    /// The paper's preset feeds SI values (1.0); `fast` feeds millimetres and degrees.
    pub pose_scale: [f64; 6],
    /// Multiplies `[Fx, Fy, Fz, Mx, My]` (N, N m) before the network.
    pub wrench_scale: [f64; 5],
    /// `Some(s)`: the network also takes the moment about the tool axis, `Mz` (N m), times
    /// `s`. The paper's F leaves `Mz` out (eq. 1); a rectangular peg's yaw error shows only
    /// there, as the twist its pocket's chamfer gives it. `None` (the default): the paper's
    /// five values.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub mz_scale: Option<f64>,
}

impl NetworkConfig {
    /// The sizes of the measurement in learning-stack.md: conv 8x8/4 32, 4x4/2 64, 3x3/1 64,
    /// FC 256, MLP 256; raw SI inputs as eq. 12-14 define them.
    pub fn paper() -> Self {
        Self {
            conv: vec![
                ConvLayer {
                    channels: 32,
                    kernel: 8,
                    stride: 4,
                },
                ConvLayer {
                    channels: 64,
                    kernel: 4,
                    stride: 2,
                },
                ConvLayer {
                    channels: 64,
                    kernel: 3,
                    stride: 1,
                },
            ],
            image_features: 256,
            hidden: vec![256],
            pose_scale: [1.0; 6],
            wrench_scale: [1.0; 5],
            mz_scale: None,
        }
    }

    /// A narrower CNN (16, 32, 32 channels, last stride 2) and 128-wide layers: about a fifth
    /// of the paper network's multiply-adds per sample. Inputs in millimetres, degrees, tens of
    /// newtons and newton metres, so that each is of order one.
    pub fn fast() -> Self {
        Self {
            conv: vec![
                ConvLayer {
                    channels: 16,
                    kernel: 8,
                    stride: 4,
                },
                ConvLayer {
                    channels: 32,
                    kernel: 4,
                    stride: 2,
                },
                ConvLayer {
                    channels: 32,
                    kernel: 3,
                    stride: 2,
                },
            ],
            image_features: 128,
            hidden: vec![128],
            pose_scale: [1e3, 1e3, 1e3, 57.3, 57.3, 57.3],
            wrench_scale: [0.1, 0.1, 0.1, 1.0, 1.0],
            mz_scale: None,
        }
    }

    /// Length of the network's vector input: the paper's 11, or 12 with `Mz`.
    pub fn vector_inputs(&self) -> usize {
        PAPER_VECTOR_INPUTS + usize::from(self.mz_scale.is_some())
    }

    /// The factor for each value of a stored vector ([`VECTOR_LEN`]), `None` for a value
    /// the network does not take.
    pub fn input_scales(&self) -> [Option<f64>; VECTOR_LEN] {
        let mut out = [None; VECTOR_LEN];
        for (o, s) in out
            .iter_mut()
            .zip(self.pose_scale.iter().chain(&self.wrench_scale))
        {
            *o = Some(*s);
        }
        out[VECTOR_LEN - 1] = self.mz_scale;
        out
    }

    /// The stored values the network takes, `(index into the stored vector, factor)`, in order.
    pub fn taken_inputs(&self) -> Vec<(usize, f32)> {
        self.input_scales()
            .iter()
            .enumerate()
            .filter_map(|(i, s)| s.map(|s| (i, s as f32)))
            .collect()
    }

    /// Block side of the space-to-depth input: the first convolution's stride when it divides
    /// both its kernel and the image side, else 1. A k x k convolution of stride s on the image
    /// is then run as a (k/s) x (k/s) convolution of stride 1 on the image cut into s x s
    /// blocks, one channel per pixel of a block: the same function with the same weights
    /// rearranged, which burn-flex runs 3-4x faster than a stride-4 kernel on one channel
    /// (measured on this machine: 2.6 against 8-12 ms for batch 32).
    pub fn input_block(&self) -> usize {
        match self.conv.first() {
            Some(c)
                if c.stride > 1
                    && c.kernel.is_multiple_of(c.stride)
                    && IMAGE_SIDE.is_multiple_of(c.stride) =>
            {
                c.stride
            }
            _ => 1,
        }
    }

    /// Kernel side and stride of convolution `i` as it runs: the first on the blocked input
    /// ([`NetworkConfig::input_block`]), the others as configured.
    pub fn run_shape(&self, i: usize) -> (usize, usize) {
        let c = self.conv[i];
        let block = self.input_block();
        if i == 0 {
            (c.kernel / block, c.stride / block)
        } else {
            (c.kernel, c.stride)
        }
    }

    /// Side of the last feature map, or an error when a layer does not fit.
    pub fn feature_side(&self) -> Result<usize, AgentError> {
        let mut side = IMAGE_SIDE;
        for (i, c) in self.conv.iter().enumerate() {
            if c.channels == 0 || c.kernel == 0 || c.stride == 0 || c.kernel > side {
                return Err(AgentError::Config(format!(
                    "network: conv layer {i} ({c:?}) does not fit a {side}x{side} input"
                )));
            }
            side = (side - c.kernel) / c.stride + 1;
        }
        Ok(side)
    }

    /// Checks the sizes.
    pub fn validate(&self) -> Result<(), AgentError> {
        if self.conv.is_empty() || self.conv.len() > 8 {
            return Err(AgentError::Config(format!(
                "network: {} conv layers; give 1 to 8",
                self.conv.len()
            )));
        }
        if self.hidden.len() > 8 {
            return Err(AgentError::Config(format!(
                "network: {} hidden layers; give at most 8",
                self.hidden.len()
            )));
        }
        let width = Limit::closed(1.0, 65_536.0, "", "a layer width that fits in memory");
        for (i, c) in self.conv.iter().enumerate() {
            check_all(&[
                (
                    &format!("network.conv[{i}].channels"),
                    c.channels as f64,
                    Limit::closed(1.0, 1024.0, "", "conv channels"),
                ),
                (
                    &format!("network.conv[{i}].kernel"),
                    c.kernel as f64,
                    Limit::closed(1.0, 100.0, "px", "a kernel within the 100-pixel image"),
                ),
                (
                    &format!("network.conv[{i}].stride"),
                    c.stride as f64,
                    Limit::closed(1.0, 100.0, "px", "a stride within the image"),
                ),
            ])
            .map_err(|e| AgentError::Config(e.to_string()))?;
        }
        width
            .check("network.image_features", self.image_features as f64)
            .map_err(|e| AgentError::Config(e.to_string()))?;
        check_each(
            "network.hidden",
            &self.hidden.iter().map(|&h| h as f64).collect::<Vec<_>>(),
            width,
        )
        .map_err(|e| AgentError::Config(e.to_string()))?;
        let side = self.feature_side()?;
        let conv_out = self.conv.last().map_or(0, |c| c.channels) * side * side;
        // Weights of the image FC and the MLP alone, the big ones: at most 1e8 (400 MB of f32,
        // times four with the target network and Nadam's moments).
        let mut weights = conv_out as f64 * self.image_features as f64;
        let mut prev = (self.image_features + self.vector_inputs()) as f64;
        for &h in &self.hidden {
            weights += prev * h as f64;
            prev = h as f64;
        }
        Limit::closed(
            0.0,
            1e8,
            "weights",
            "a network that fits in memory four times over",
        )
        .check("network size", weights)
        .map_err(|e| AgentError::Config(e.to_string()))?;
        let scale = Limit::above(0.0, 1e9, "", "an input's scale factor");
        check_each("network.pose_scale", &self.pose_scale, scale)
            .and_then(|()| check_each("network.wrench_scale", &self.wrench_scale, scale))
            .and_then(|()| match self.mz_scale {
                Some(s) => scale.check("network.mz_scale", s).map(|_| ()),
                None => Ok(()),
            })
            .map_err(|e| AgentError::Config(e.to_string()))
    }
}

/// Parameters on the host: `(shape, values)` per float tensor, in the module's visit order.
pub type HostParams = Vec<(Vec<usize>, Vec<f32>)>;

/// The network.
#[derive(Module, Debug)]
pub struct QNet {
    conv: Vec<Conv2d>,
    image_fc: Linear,
    hidden: Vec<Linear>,
    value: Linear,
    advantage: Linear,
}

impl QNet {
    /// A network with its weights drawn from `seed`.
    pub fn new(cfg: &NetworkConfig, seed: u64, device: &Device) -> Result<Self, AgentError> {
        cfg.validate()?;
        let side = cfg.feature_side()?;
        let block = cfg.input_block();
        let mut channels = block * block;
        let mut conv = Vec::with_capacity(cfg.conv.len());
        for (i, c) in cfg.conv.iter().enumerate() {
            let (kernel, stride) = cfg.run_shape(i);
            conv.push(
                Conv2dConfig::new([channels, c.channels], [kernel, kernel])
                    .with_stride([stride, stride])
                    .init(device),
            );
            channels = c.channels;
        }
        let flat = channels * side * side;
        let image_fc = LinearConfig::new(flat, cfg.image_features).init(device);
        let mut width = cfg.image_features + cfg.vector_inputs();
        let mut hidden = Vec::with_capacity(cfg.hidden.len());
        for h in &cfg.hidden {
            hidden.push(LinearConfig::new(width, *h).init(device));
            width = *h;
        }
        let net = Self {
            conv,
            image_fc,
            hidden,
            value: LinearConfig::new(width, 1).init(device),
            advantage: LinearConfig::new(width, NUM_ACTIONS).init(device),
        };
        let mut init = SeededInit {
            rng: Rng::derive(seed, "network-init"),
            fan_in: 1,
        };
        Ok(net.map(&mut init))
    }

    /// Q values `[batch, 33]` of images as [`image_tensor`] makes them and vectors
    /// `[batch, cfg.vector_inputs()]` (already scaled).
    pub fn forward(&self, image: Tensor<4>, vector: Tensor<2>) -> Tensor<2> {
        let mut x = image;
        for c in &self.conv {
            x = relu(c.forward(x));
        }
        let x: Tensor<2> = x.flatten(1, 3);
        let x = relu(self.image_fc.forward(x));
        let mut x = Tensor::cat(vec![x, vector], 1);
        for h in &self.hidden {
            x = relu(h.forward(x));
        }
        let value = self.value.forward(x.clone());
        let advantage = self.advantage.forward(x);
        // Eq. 8: Q = V + A - mean(A).
        let mean = advantage.clone().mean_dim(1);
        advantage.sub(mean).add(value)
    }

    /// Every float parameter, in visit order, as `(shape, values)`.
    pub fn export(&self) -> Result<HostParams, AgentError> {
        let mut v = Exporter {
            out: Vec::new(),
            error: None,
        };
        self.visit(&mut v);
        match v.error {
            Some(e) => Err(e),
            None => Ok(v.out),
        }
    }

    /// Replaces every parameter with `params` (from [`QNet::export`] of a network of the same
    /// configuration).
    pub fn import(
        self,
        params: &[(Vec<usize>, Vec<f32>)],
        device: &Device,
    ) -> Result<Self, AgentError> {
        let mut m = Importer {
            params,
            index: 0,
            device: device.clone(),
            error: None,
        };
        let net = self.map(&mut m);
        if let Some(e) = m.error {
            return Err(e);
        }
        if m.index != params.len() {
            return Err(AgentError::Checkpoint(format!(
                "network has {} parameter tensors, the checkpoint {}",
                m.index,
                params.len()
            )));
        }
        Ok(net)
    }
}

/// Turns `n` images of `u8` into the network's input: `I_nor = 1 - I / 256` (eq. 13), cut
/// into `block` x `block` blocks (`[n, block^2, 100/block, 100/block]`, channel
/// `dy * block + dx`); `block` 1 gives `[n, 1, 100, 100]`.
pub fn image_tensor(pixels: &[u8], n: usize, block: usize, device: &Device) -> Tensor<4> {
    let side = IMAGE_SIDE / block;
    let mut out = vec![0.0_f32; n * IMAGE_PIXELS];
    for (b, img) in pixels.chunks_exact(IMAGE_PIXELS).enumerate().take(n) {
        let dst = &mut out[b * IMAGE_PIXELS..(b + 1) * IMAGE_PIXELS];
        for (row, line) in img.chunks_exact(IMAGE_SIDE).enumerate() {
            let (by, dy) = (row / block, row % block);
            for (col, p) in line.iter().enumerate() {
                let (bx, dx) = (col / block, col % block);
                let c = dy * block + dx;
                dst[(c * side + by) * side + bx] = 1.0 - f32::from(*p) / 256.0;
            }
        }
    }
    Tensor::from_data(TensorData::new(out, [n, block * block, side, side]), device)
}

struct SeededInit {
    rng: Rng,
    fan_in: usize,
}

impl ModuleMapper for SeededInit {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let (id, tensor, mapper) = param.consume();
        let dims = tensor.dims();
        // Visit order is weight then bias in each layer: a weight sets the fan-in its bias uses.
        // burn keeps a Linear weight as [in, out] and a conv weight as [out, in, k, k].
        match D {
            2 => self.fan_in = dims[0],
            4 => self.fan_in = dims[1] * dims[2] * dims[3],
            _ => {}
        }
        let bound = 1.0 / (self.fan_in.max(1) as f64).sqrt();
        let n: usize = dims.iter().product();
        let values: Vec<f32> = (0..n)
            .map(|_| self.rng.uniform_range(-bound, bound) as f32)
            .collect();
        let require_grad = tensor.is_require_grad();
        let mut fresh = Tensor::<D>::from_data(TensorData::new(values, dims), &tensor.device());
        if require_grad {
            fresh = fresh.require_grad();
        }
        Param::from_mapped_value(id, fresh, mapper)
    }
}

struct Exporter {
    out: HostParams,
    error: Option<AgentError>,
}

impl ModuleVisitor for Exporter {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let t = param.val();
        let dims = t.dims().to_vec();
        match crate::nadam::to_host(t) {
            Ok(v) => self.out.push((dims, v)),
            Err(e) => {
                self.error.get_or_insert(e);
            }
        }
    }
}

struct Importer<'a> {
    params: &'a [(Vec<usize>, Vec<f32>)],
    index: usize,
    device: Device,
    error: Option<AgentError>,
}

impl ModuleMapper for Importer<'_> {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        let index = self.index;
        self.index += 1;
        let (id, tensor, mapper) = param.consume();
        let dims = tensor.dims();
        let Some((shape, values)) = self.params.get(index) else {
            return Param::from_mapped_value(id, tensor, mapper);
        };
        let n: usize = dims.iter().product();
        if shape.as_slice() != dims.as_slice() || values.len() != n {
            self.error.get_or_insert(AgentError::Checkpoint(format!(
                "parameter {index}: the network has shape {dims:?}, the checkpoint {shape:?} \
                 with {} values",
                values.len()
            )));
            return Param::from_mapped_value(id, tensor, mapper);
        }
        let require_grad = tensor.is_require_grad();
        let mut fresh = Tensor::<D>::from_data(TensorData::new(values.clone(), dims), &self.device);
        if require_grad {
            fresh = fresh.require_grad();
        }
        Param::from_mapped_value(id, fresh, mapper)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn batch(n: usize, device: &Device) -> (Tensor<4>, Tensor<2>) {
        let img: Vec<u8> = (0..n * IMAGE_PIXELS)
            .map(|i| ((i * 7919) % 256) as u8)
            .collect();
        let len = PAPER_VECTOR_INPUTS;
        let vec: Vec<f32> = (0..n * len).map(|i| (i as f32) * 0.01).collect();
        (
            image_tensor(&img, n, NetworkConfig::fast().input_block(), device),
            Tensor::from_data(TensorData::new(vec, [n, len]), device),
        )
    }

    /// The space-to-depth first layer is the plain strided convolution with its weights
    /// rearranged.
    #[test]
    fn the_blocked_first_convolution_equals_the_strided_one() {
        let dev = Device::flex();
        let img: Vec<u8> = (0..IMAGE_PIXELS)
            .map(|i| ((i * 7919 + 13) % 251) as u8)
            .collect();
        let net = QNet::new(&NetworkConfig::fast(), 4, &dev).unwrap_or_else(|e| panic!("{e}"));
        let blocked = net.conv[0].forward(image_tensor(&img, 1, 4, &dev));
        let blocked = crate::nadam::to_host(blocked).unwrap_or_default();
        // The same weights as an 8x8 stride-4 kernel on one channel: w8[o][y][x] =
        // w2[o][(y%4)*4 + x%4][y/4][x/4].
        let params = net.export().unwrap_or_default();
        let (shape, w2) = &params[0];
        let bias = &params[1].1;
        assert_eq!(shape, &vec![16, 16, 2, 2]);
        for o in 0..16 {
            for i in 0..24 {
                for j in 0..24 {
                    let mut acc = f64::from(bias[o]);
                    for y in 0..8 {
                        for x in 0..8 {
                            let c = (y % 4) * 4 + x % 4;
                            let w = w2[((o * 16 + c) * 2 + y / 4) * 2 + x / 4];
                            let p =
                                1.0 - f64::from(img[(4 * i + y) * IMAGE_SIDE + 4 * j + x]) / 256.0;
                            acc += f64::from(w) * p;
                        }
                    }
                    let got = f64::from(blocked[(o * 24 + i) * 24 + j]);
                    assert!((got - acc).abs() < 1e-4, "{o} {i} {j}: {got} vs {acc}");
                }
            }
        }
    }

    #[test]
    fn feature_sides_of_the_presets() {
        assert_eq!(NetworkConfig::paper().feature_side().ok(), Some(9));
        assert_eq!(NetworkConfig::fast().feature_side().ok(), Some(5));
    }

    #[test]
    fn a_layer_that_does_not_fit_is_refused() {
        let mut cfg = NetworkConfig::fast();
        cfg.conv.push(ConvLayer {
            channels: 8,
            kernel: 9,
            stride: 1,
        });
        assert!(QNet::new(&cfg, 0, &Device::flex()).is_err());
    }

    #[test]
    fn q_is_value_plus_centred_advantage() {
        let dev = Device::flex();
        let net = QNet::new(&NetworkConfig::fast(), 3, &dev).unwrap_or_else(|e| panic!("{e}"));
        let (img, vec) = batch(2, &dev);
        let q = net.forward(img.clone(), vec.clone());
        assert_eq!(q.dims(), [2, NUM_ACTIONS]);
        // Recompute the heads by hand from the features.
        let mut x = img;
        for c in &net.conv {
            x = relu(c.forward(x));
        }
        let x = relu(net.image_fc.forward(x.flatten(1, 3)));
        let mut x = Tensor::cat(vec![x, vec], 1);
        for h in &net.hidden {
            x = relu(h.forward(x));
        }
        let v = crate::nadam::to_host(net.value.forward(x.clone())).unwrap_or_default();
        let a = crate::nadam::to_host(net.advantage.forward(x)).unwrap_or_default();
        let q = crate::nadam::to_host(q).unwrap_or_default();
        for b in 0..2 {
            let row = &a[b * NUM_ACTIONS..(b + 1) * NUM_ACTIONS];
            let mean = row.iter().sum::<f32>() / NUM_ACTIONS as f32;
            for k in 0..NUM_ACTIONS {
                let want = v[b] + row[k] - mean;
                assert!((q[b * NUM_ACTIONS + k] - want).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn the_seed_fixes_the_weights_and_export_import_round_trips() {
        let dev = Device::flex();
        let cfg = NetworkConfig::fast();
        let a = QNet::new(&cfg, 11, &dev).unwrap_or_else(|e| panic!("{e}"));
        let b = QNet::new(&cfg, 11, &dev).unwrap_or_else(|e| panic!("{e}"));
        let c = QNet::new(&cfg, 12, &dev).unwrap_or_else(|e| panic!("{e}"));
        let pa = a.export().unwrap_or_default();
        assert_eq!(pa, b.export().unwrap_or_default());
        assert_ne!(pa, c.export().unwrap_or_default());
        let restored = c.import(&pa, &dev).unwrap_or_else(|e| panic!("{e}"));
        assert_eq!(restored.export().unwrap_or_default(), pa);
        // Bounds: every weight within 1/sqrt(fan_in) of zero.
        let (shape, w) = &pa[0];
        let fan_in = (shape[1] * shape[2] * shape[3]) as f32;
        assert!(w.iter().all(|x| x.abs() <= 1.0 / fan_in.sqrt()));
    }

    #[test]
    fn importing_another_network_is_an_error() {
        let dev = Device::flex();
        let fast = QNet::new(&NetworkConfig::fast(), 1, &dev).unwrap_or_else(|e| panic!("{e}"));
        let paper = QNet::new(&NetworkConfig::paper(), 1, &dev).unwrap_or_else(|e| panic!("{e}"));
        let p = paper.export().unwrap_or_default();
        assert!(fast.import(&p, &dev).is_err());
    }
}
