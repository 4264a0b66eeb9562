//! The sizes of every layer, and the parameters between burn's layout and this learner's.

use tenon_core::NUM_ACTIONS;

use crate::error::AgentError;
use crate::learner::LearnerConfig;
use crate::network::IMAGE_SIDE;

/// One convolution as it runs: on `[n, side, side, in_ch]`, giving `[n, out, out, out_ch]`
/// (channels last).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct ConvShape {
    pub(super) in_ch: usize,
    pub(super) side: usize,
    pub(super) kernel: usize,
    pub(super) stride: usize,
    pub(super) out_ch: usize,
    pub(super) out: usize,
}

impl ConvShape {
    /// Rows of the im2col matrix (`C k k`).
    pub(super) fn patch(&self) -> usize {
        self.in_ch * self.kernel * self.kernel
    }
    /// Output positions per sample.
    pub(super) fn positions(&self) -> usize {
        self.out * self.out
    }
}

/// The sizes of every layer, from the configuration.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct Geometry {
    pub(super) block: usize,
    pub(super) conv: Vec<ConvShape>,
    /// Length of the flattened convolution output.
    pub(super) flat: usize,
    pub(super) image_features: usize,
    /// Network vector inputs: `(index into the stored vector, factor)`.
    pub(super) taken: Vec<(usize, f32)>,
    /// `(in, out)` of the hidden layers.
    pub(super) hidden: Vec<(usize, usize)>,
    /// Width of the last hidden layer (the heads' input).
    pub(super) width: usize,
}

impl Geometry {
    pub(super) fn new(cfg: &LearnerConfig) -> Result<Self, AgentError> {
        let net = &cfg.network;
        net.validate()?;
        let block = net.input_block();
        let mut side = IMAGE_SIDE / block;
        let mut in_ch = block * block;
        let mut conv = Vec::with_capacity(net.conv.len());
        for (i, c) in net.conv.iter().enumerate() {
            let (kernel, stride) = net.run_shape(i);
            let out = (side - kernel) / stride + 1;
            conv.push(ConvShape {
                in_ch,
                side,
                kernel,
                stride,
                out_ch: c.channels,
                out,
            });
            side = out;
            in_ch = c.channels;
        }
        if side != net.feature_side()? {
            return Err(AgentError::Config(format!(
                "network: the blocked first convolution gives a {side}-pixel map, the plain one {}",
                net.feature_side()?
            )));
        }
        let flat = in_ch * side * side;
        let taken = net.taken_inputs();
        let mut width = net.image_features + taken.len();
        let mut hidden = Vec::with_capacity(net.hidden.len());
        for &h in &net.hidden {
            hidden.push((width, h));
            width = h;
        }
        Ok(Self {
            block,
            conv,
            flat,
            image_features: net.image_features,
            taken,
            hidden,
            width,
        })
    }

    /// The shape of every parameter, in burn's visit order.
    pub(super) fn shapes(&self) -> Vec<Vec<usize>> {
        let mut out = Vec::new();
        for c in &self.conv {
            out.push(vec![c.out_ch, c.in_ch, c.kernel, c.kernel]);
            out.push(vec![c.out_ch]);
        }
        out.push(vec![self.flat, self.image_features]);
        out.push(vec![self.image_features]);
        for &(i, o) in &self.hidden {
            out.push(vec![i, o]);
            out.push(vec![o]);
        }
        out.push(vec![self.width, 1]);
        out.push(vec![1]);
        out.push(vec![self.width, NUM_ACTIONS]);
        out.push(vec![NUM_ACTIONS]);
        out
    }

    pub(super) fn fc_index(&self) -> usize {
        2 * self.conv.len()
    }
    pub(super) fn hidden_index(&self, j: usize) -> usize {
        self.fc_index() + 2 + 2 * j
    }
    pub(super) fn value_index(&self) -> usize {
        self.hidden_index(self.hidden.len())
    }
    pub(super) fn advantage_index(&self) -> usize {
        self.value_index() + 2
    }
}

/// burn's layout of a parameter to the learner's (`forward`) or back: a convolution's weight
/// `[O, C, k, k]` is kept as `[O, k, k, C]`, the image FC's rows `o P + p` as `p O + o`
/// (channels last); the rest as it is. Moments move with their parameters.
pub(super) fn relayout(g: &Geometry, index: usize, values: &[f32], forward: bool) -> Vec<f32> {
    let mut out = values.to_vec();
    let conv = g.conv.len();
    if index < 2 * conv && index.is_multiple_of(2) {
        let s = &g.conv[index / 2];
        let (c_n, k) = (s.in_ch, s.kernel);
        for o in 0..s.out_ch {
            for c in 0..c_n {
                for ky in 0..k {
                    for kx in 0..k {
                        let burn = ((o * c_n + c) * k + ky) * k + kx;
                        let ours = ((o * k + ky) * k + kx) * c_n + c;
                        if forward {
                            out[ours] = values[burn];
                        } else {
                            out[burn] = values[ours];
                        }
                    }
                }
            }
        }
    } else if index == g.fc_index() {
        let (Some(s), feats) = (g.conv.last(), g.image_features) else {
            return out;
        };
        let positions = s.positions();
        for o in 0..s.out_ch {
            for pos in 0..positions {
                let burn = (o * positions + pos) * feats;
                let ours = (pos * s.out_ch + o) * feats;
                let (from, to) = if forward { (burn, ours) } else { (ours, burn) };
                out[to..to + feats].copy_from_slice(&values[from..from + feats]);
            }
        }
    }
    out
}

pub(super) fn to_internal(g: &Geometry, params: &[Vec<f32>]) -> Vec<Vec<f32>> {
    params
        .iter()
        .enumerate()
        .map(|(i, v)| relayout(g, i, v, true))
        .collect()
}

pub(super) fn to_burn(g: &Geometry, params: &[Vec<f32>]) -> Vec<Vec<f32>> {
    params
        .iter()
        .enumerate()
        .map(|(i, v)| relayout(g, i, v, false))
        .collect()
}
