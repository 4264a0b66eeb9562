//! tenon's own learner: the network of [`crate::network`] with its forward pass, backward pass
//! and Nadam written for this one architecture, on the host, with faer's matrix products.
//!
//! Why by hand: profiled on the 2-core machine, burn-flex spent most of an update outside its
//! matrix products (im2col into NHWC and back, autodiff bookkeeping, zero-filling), which left
//! it 2.5-3.7 times slower than PyTorch. The architecture is fixed (convolutions without padding,
//! ReLU, flatten, one FC, concatenation, an MLP, the dueling heads), so every pass is a handful
//! of matrix products with no graph to record:
//!
//! - activations of the convolutions live channel-major over the whole batch (`[C, n, H, W]`),
//!   so a convolution is one product `W [O, C k k] . cols [C k k, n P]` whose result is already
//!   the next layer's input, and its weight gradient is one product with the same `cols`, kept
//!   from the forward pass;
//! - the products are faer's ([`faer::linalg::matmul::matmul`]), a safe API over runtime-
//!   dispatched SIMD kernels, on both cores. Its results do not depend on the thread count
//!   (a test below compares 1, 2 and 3 threads bit for bit): same seed, same bits;
//! - the parameters, their shapes and their order are burn's ([`QNet::export`]: conv weights
//!   `[out, in, k, k]`, linear weights `[in, out]`), so checkpoints are shared with
//!   [`crate::learner::BurnLearner`] and a seed gives the same initial network on both.
//!
//! Nadam is the update of the crate's `nadam` module (burn's), element by element on the host,
//! with its state in the same [`NadamState`].

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;
use tenon_core::NUM_ACTIONS;

use crate::error::AgentError;
use crate::learner::{
    LearnerConfig, LearnerState, Loss, ObsBatch, QLearner, TrainBatch, UpdateStats,
};
use crate::nadam::{NadamConfig, NadamState, StepCoefficients};
use crate::network::{HostParams, IMAGE_PIXELS, IMAGE_SIDE, QNet, VECTOR_LEN};

/// One convolution as it runs: on `[in_ch, n, side, side]`, giving `[out_ch, n, out, out]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct ConvShape {
    in_ch: usize,
    side: usize,
    kernel: usize,
    stride: usize,
    out_ch: usize,
    out: usize,
}

impl ConvShape {
    /// Rows of the im2col matrix (`C k k`).
    fn patch(&self) -> usize {
        self.in_ch * self.kernel * self.kernel
    }
    /// Output positions per sample.
    fn positions(&self) -> usize {
        self.out * self.out
    }
}

/// The sizes of every layer, from the configuration.
#[derive(Debug, Clone, PartialEq)]
struct Geometry {
    block: usize,
    conv: Vec<ConvShape>,
    /// Length of the flattened convolution output.
    flat: usize,
    image_features: usize,
    /// Network vector inputs: `(index into the stored vector, factor)`.
    taken: Vec<(usize, f32)>,
    /// `(in, out)` of the hidden layers.
    hidden: Vec<(usize, usize)>,
    /// Width of the last hidden layer (the heads' input).
    width: usize,
}

impl Geometry {
    fn new(cfg: &LearnerConfig) -> Result<Self, AgentError> {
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
    fn shapes(&self) -> Vec<Vec<usize>> {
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

    fn fc_index(&self) -> usize {
        2 * self.conv.len()
    }
    fn hidden_index(&self, j: usize) -> usize {
        self.fc_index() + 2 + 2 * j
    }
    fn value_index(&self) -> usize {
        self.hidden_index(self.hidden.len())
    }
    fn advantage_index(&self) -> usize {
        self.value_index() + 2
    }
}

/// `c = a . b` (or `c += a . b`), all row-major: `a` is `[m, k]` (stored `[k, m]` when
/// `ta`), `b` is `[k, n]` (stored `[n, k]` when `tb`), `c` is `[m, n]`.
#[allow(clippy::too_many_arguments)]
fn gemm(
    c: &mut [f32],
    a: &[f32],
    ta: bool,
    b: &[f32],
    tb: bool,
    (m, k, n): (usize, usize, usize),
    accumulate: bool,
    par: Par,
) {
    let a = if ta {
        MatRef::from_row_major_slice(a, k, m).transpose()
    } else {
        MatRef::from_row_major_slice(a, m, k)
    };
    let b = if tb {
        MatRef::from_row_major_slice(b, n, k).transpose()
    } else {
        MatRef::from_row_major_slice(b, k, n)
    };
    let c = MatMut::from_row_major_slice_mut(c, m, n);
    // Below about a million multiply-adds, waking the second thread costs more than it saves.
    let par = if m * k * n < 1 << 20 { Par::Seq } else { par };
    let beta = if accumulate {
        Accum::Add
    } else {
        Accum::Replace
    };
    matmul(c, beta, a, b, 1.0_f32, par);
}

/// The im2col matrix `[n P, k k C]` of `x` (`[n, side, side, C]`, channels last): row
/// `(b out + oy) out + ox`, column `(ky k + kx) C + c`. For one `ky` the `k` pixels of a
/// kernel row are adjacent in `x`, so a patch is `k` copies of `k C` values.
fn im2col(x: &[f32], s: &ConvShape, n: usize, cols: &mut Vec<f32>) {
    let (k, side, out, ch) = (s.kernel, s.side, s.out, s.in_ch);
    let patch = s.patch();
    let run = k * ch;
    cols.resize(n * s.positions() * patch, 0.0);
    cols.par_chunks_mut(s.positions() * patch)
        .enumerate()
        .for_each(|(b, dst)| {
            let img = &x[b * side * side * ch..(b + 1) * side * side * ch];
            for (pos, row) in dst.chunks_exact_mut(patch).enumerate() {
                let (oy, ox) = (pos / out, pos % out);
                for (ky, part) in row.chunks_exact_mut(run).enumerate() {
                    let start = ((oy * s.stride + ky) * side + ox * s.stride) * ch;
                    part.copy_from_slice(&img[start..start + run]);
                }
            }
        });
}

/// The adjoint of [`im2col`]: sums the rows of `cols` back into `dx` (`[n, side, side, C]`).
fn col2im(cols: &[f32], s: &ConvShape, n: usize, dx: &mut Vec<f32>) {
    let (k, side, out, ch) = (s.kernel, s.side, s.out, s.in_ch);
    let patch = s.patch();
    let run = k * ch;
    dx.clear();
    dx.resize(n * side * side * ch, 0.0);
    dx.par_chunks_mut(side * side * ch)
        .enumerate()
        .for_each(|(b, img)| {
            let src = &cols[b * s.positions() * patch..(b + 1) * s.positions() * patch];
            for (pos, row) in src.chunks_exact(patch).enumerate() {
                let (oy, ox) = (pos / out, pos % out);
                for (ky, part) in row.chunks_exact(run).enumerate() {
                    let start = ((oy * s.stride + ky) * side + ox * s.stride) * ch;
                    img[start..start + run]
                        .iter_mut()
                        .zip(part)
                        .for_each(|(d, v)| *d += *v);
                }
            }
        });
}

/// Buffers kept between updates. An update needs a few megabytes of temporaries; fresh ones
/// each time cost more in page faults and zero-filling than many of the products (measured:
/// the fast network's update p50 went from 28.2 to 13.6 ms with buffers reused, two bench runs
/// minutes apart on this noisy 2-core machine). Every user overwrites what it takes, so the
/// stale contents of a reused buffer are never read.
#[derive(Debug, Default)]
struct Pool(Vec<Vec<f32>>);

/// A clone starts with no buffers of its own.
impl Clone for Pool {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Pool {
    /// The most buffers kept: an update of an 8-convolution network takes fewer.
    const MAX: usize = 64;

    /// A buffer of `len` values with unspecified contents: the smallest kept one that is large
    /// enough, or a new one.
    fn take(&mut self, len: usize) -> Vec<f32> {
        let pick = self
            .0
            .iter()
            .enumerate()
            .filter(|(_, v)| v.capacity() >= len)
            .min_by_key(|(_, v)| v.capacity())
            .map(|(i, _)| i);
        let mut v = pick.map_or_else(|| Vec::with_capacity(len), |i| self.0.swap_remove(i));
        v.resize(len, 0.0);
        v
    }

    /// Keeps `v` for a later [`Pool::take`]. An update returns what it took, so the pool stops
    /// growing after the first one; it also never holds more than [`Pool::MAX`] buffers
    /// (the smallest go first), whatever it is given.
    fn give(&mut self, v: Vec<f32>) {
        if v.capacity() == 0 {
            return;
        }
        self.0.push(v);
        if self.0.len() > Self::MAX
            && let Some(i) = self
                .0
                .iter()
                .enumerate()
                .min_by_key(|(_, v)| v.capacity())
                .map(|(i, _)| i)
        {
            self.0.swap_remove(i);
        }
    }

    /// Values held, for tests of the bound.
    #[cfg(test)]
    fn held(&self) -> usize {
        self.0.iter().map(Vec::capacity).sum()
    }

    fn give_all(&mut self, vs: impl IntoIterator<Item = Vec<f32>>) {
        vs.into_iter().for_each(|v| self.give(v));
    }
}

/// What the forward pass keeps for the backward pass.
#[derive(Debug, Default)]
struct Cache {
    /// im2col of each convolution's input but the first (the caller keeps that).
    cols: Vec<Vec<f32>>,
    /// Each convolution's output after ReLU, `[n, out, out, O]`.
    conv_out: Vec<Vec<f32>>,
    /// Input of each linear layer of the MLP (the concatenation first), `[n, in]`.
    mlp_in: Vec<Vec<f32>>,
    /// Input of the heads, `[n, width]`.
    head_in: Vec<f32>,
}

/// The network's inputs from stored observations: the im2col matrix of the first convolution
/// on the images (eq. 13, cut into `block` x `block` blocks, channel `dy block + dx`, as
/// [`crate::network::image_tensor`]) and the scaled vectors `[n, inputs]`. It depends on the
/// observations alone, so the target and online networks share it.
fn inputs(g: &Geometry, obs: &ObsBatch, n: usize, pool: &mut Pool) -> (Vec<f32>, Vec<f32>) {
    let block = g.block;
    let side = IMAGE_SIDE / block;
    let bb = block * block;
    let mut img = pool.take(n * IMAGE_PIXELS);
    img.par_chunks_mut(IMAGE_PIXELS)
        .zip(obs.images.par_chunks_exact(IMAGE_PIXELS))
        .for_each(|(dst, pixels)| {
            for (row, line) in pixels.chunks_exact(IMAGE_SIDE).enumerate() {
                let (by, dy) = (row / block, row % block);
                let out = &mut dst[by * side * bb..(by + 1) * side * bb];
                for (cell, src) in out.chunks_exact_mut(bb).zip(line.chunks_exact(block)) {
                    for (d, p) in cell[dy * block..(dy + 1) * block].iter_mut().zip(src) {
                        *d = 1.0 - f32::from(*p) / 256.0;
                    }
                }
            }
        });
    let mut cols = Vec::new();
    if let Some(first) = g.conv.first() {
        cols = pool.take(n * first.positions() * first.patch());
        im2col(&img, first, n, &mut cols);
    }
    pool.give(img);
    let vectors = obs
        .vectors
        .chunks_exact(VECTOR_LEN)
        .take(n)
        .flat_map(|row| g.taken.iter().map(|&(i, s)| row[i] * s))
        .collect();
    (cols, vectors)
}

/// `y[r][c] += bias[c]` for every row of `[.., bias.len()]`.
fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += *b);
    }
}

fn relu(y: &mut [f32]) {
    y.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Zeroes the gradient `d` where the ReLU's output `y` is not positive.
fn relu_mask(d: &mut [f32], y: &[f32]) {
    d.iter_mut()
        .zip(y)
        .for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 });
}

/// Sums the rows of `[rows, cols]` into `out` (`cols` values).
/// The parameter gradients of a dense layer `y = x W + b` from `dy`: `dW = x^T dy`
/// (`[inputs, outputs]`, the learner's layout) and `db`, the column sums of `dy`.
fn dense_param_grads(
    (dw, db): (&mut [f32], &mut [f32]),
    x: &[f32],
    dy: &[f32],
    (inputs, n, outputs): (usize, usize, usize),
    par: Par,
) {
    gemm(dw, x, true, dy, false, (inputs, n, outputs), false, par);
    column_sums(dy, outputs, db);
}

/// The gradients of parameter `w` (a weight) and `w + 1` (its bias), both at once.
fn grads_pair(grads: &mut [Vec<f32>], w: usize) -> (&mut [f32], &mut [f32]) {
    let (weight, rest) = grads[w..].split_at_mut(1);
    (&mut weight[0], &mut rest[0])
}

fn column_sums(x: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in x.chunks_exact(cols) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += *v);
    }
}

/// The forward pass from [`inputs`]: Q values `[n, 33]`, and the cache when `cache` is given.
/// `p` is in the learner's layout ([`to_internal`]).
fn forward(
    g: &Geometry,
    p: &[Vec<f32>],
    (cols0, vectors): (&[f32], &[f32]),
    n: usize,
    (par, pool): (Par, &mut Pool),
    cache: Option<&mut Cache>,
) -> Vec<f32> {
    let mut outs: Vec<Vec<f32>> = Vec::with_capacity(g.conv.len());
    let mut all_cols: Vec<Vec<f32>> = Vec::with_capacity(g.conv.len());
    for (l, s) in g.conv.iter().enumerate() {
        let np = n * s.positions();
        if l > 0 {
            let mut cols = pool.take(np * s.patch());
            im2col(&outs[l - 1], s, n, &mut cols);
            all_cols.push(cols);
        }
        let input: &[f32] = if l == 0 { cols0 } else { &all_cols[l - 1] };
        let mut y = pool.take(np * s.out_ch);
        gemm(
            &mut y,
            input,
            false,
            &p[2 * l],
            true,
            (np, s.patch(), s.out_ch),
            false,
            par,
        );
        add_bias(&mut y, &p[2 * l + 1]);
        relu(&mut y);
        outs.push(y);
    }
    // Channels last, the last map is already `[n, flat]` (the learner's FC rows are in that
    // order).
    let flat: &[f32] = outs.last().map_or(&[], Vec::as_slice);
    let fc = g.fc_index();
    let mut h = vec![0.0_f32; n * g.image_features];
    gemm(
        &mut h,
        flat,
        false,
        &p[fc],
        false,
        (n, g.flat, g.image_features),
        false,
        par,
    );
    add_bias(&mut h, &p[fc + 1]);
    relu(&mut h);
    let nv = g.taken.len();
    let mut mlp_in = Vec::with_capacity(g.hidden.len());
    let mut z = Vec::with_capacity(n * (g.image_features + nv));
    for b in 0..n {
        z.extend_from_slice(&h[b * g.image_features..(b + 1) * g.image_features]);
        z.extend_from_slice(&vectors[b * nv..(b + 1) * nv]);
    }
    for (j, &(i, o)) in g.hidden.iter().enumerate() {
        let w = g.hidden_index(j);
        let mut y = vec![0.0_f32; n * o];
        gemm(&mut y, &z, false, &p[w], false, (n, i, o), false, par);
        add_bias(&mut y, &p[w + 1]);
        relu(&mut y);
        mlp_in.push(std::mem::replace(&mut z, y));
    }
    let (vi, ai) = (g.value_index(), g.advantage_index());
    let mut v = vec![0.0_f32; n];
    gemm(
        &mut v,
        &z,
        false,
        &p[vi],
        false,
        (n, g.width, 1),
        false,
        par,
    );
    let mut q = vec![0.0_f32; n * NUM_ACTIONS];
    gemm(
        &mut q,
        &z,
        false,
        &p[ai],
        false,
        (n, g.width, NUM_ACTIONS),
        false,
        par,
    );
    add_bias(&mut q, &p[ai + 1]);
    let actions = NUM_ACTIONS as f32;
    for (row, v) in q.chunks_exact_mut(NUM_ACTIONS).zip(&v) {
        // Eq. 8: Q = V + A - mean(A).
        let mean = row.iter().sum::<f32>() / actions;
        let shift = *v + p[vi + 1][0] - mean;
        row.iter_mut().for_each(|a| *a += shift);
    }
    match cache {
        Some(c) => {
            pool.give_all(c.cols.drain(..).chain(c.conv_out.drain(..)));
            *c = Cache {
                cols: all_cols,
                conv_out: outs,
                mlp_in,
                head_in: z,
            };
        }
        None => pool.give_all(all_cols.into_iter().chain(outs)),
    }
    q
}

/// The gradient of the loss with respect to every parameter (in the learner's layout), given
/// `dq = dL/dQ` (`[n, 33]`), the first convolution's im2col and the cache of the forward pass.
fn backward(
    g: &Geometry,
    p: &[Vec<f32>],
    (cols0, cache): (&[f32], &Cache),
    dq: &[f32],
    n: usize,
    (par, pool): (Par, &mut Pool),
) -> Vec<Vec<f32>> {
    let mut grads: Vec<Vec<f32>> = p.iter().map(|v| pool.take(v.len())).collect();
    let (vi, ai) = (g.value_index(), g.advantage_index());
    // Heads: dA_k = dQ_k - mean(dQ), dV = sum(dQ).
    let actions = NUM_ACTIONS as f32;
    let mut da = dq.to_vec();
    let mut dv = vec![0.0_f32; n];
    for (row, v) in da.chunks_exact_mut(NUM_ACTIONS).zip(dv.iter_mut()) {
        let sum = row.iter().sum::<f32>();
        *v = sum;
        let mean = sum / actions;
        row.iter_mut().for_each(|a| *a -= mean);
    }
    let z = &cache.head_in;
    dense_param_grads(
        grads_pair(&mut grads, ai),
        z,
        &da,
        (g.width, n, NUM_ACTIONS),
        par,
    );
    dense_param_grads(grads_pair(&mut grads, vi), z, &dv, (g.width, n, 1), par);
    let mut dz = vec![0.0_f32; n * g.width];
    gemm(
        &mut dz,
        &da,
        false,
        &p[ai],
        true,
        (n, NUM_ACTIONS, g.width),
        false,
        par,
    );
    gemm(
        &mut dz,
        &dv,
        false,
        &p[vi],
        true,
        (n, 1, g.width),
        true,
        par,
    );
    // The MLP, last layer first; `dz` is the gradient of the layer's output.
    for (j, &(i, o)) in g.hidden.iter().enumerate().rev() {
        let w = g.hidden_index(j);
        let output = if j + 1 < g.hidden.len() {
            &cache.mlp_in[j + 1]
        } else {
            z
        };
        relu_mask(&mut dz, output);
        let input = &cache.mlp_in[j];
        dense_param_grads(grads_pair(&mut grads, w), input, &dz, (i, n, o), par);
        let mut dx = vec![0.0_f32; n * i];
        gemm(&mut dx, &dz, false, &p[w], true, (n, o, i), false, par);
        dz = dx;
    }
    // The concatenation: keep the image features' part, through the FC's ReLU.
    let concat = g.hidden.first().map_or(g.width, |h| h.0);
    let feats = g.image_features;
    let mut dh = vec![0.0_f32; n * feats];
    let h_out = cache.mlp_in.first().unwrap_or(z);
    for b in 0..n {
        for f in 0..feats {
            let y = h_out[b * concat + f];
            dh[b * feats + f] = if y > 0.0 { dz[b * concat + f] } else { 0.0 };
        }
    }
    let fc = g.fc_index();
    let Some(last) = cache.conv_out.last() else {
        return grads;
    };
    dense_param_grads(
        grads_pair(&mut grads, fc),
        last,
        &dh,
        (g.flat, n, feats),
        par,
    );
    // The gradient of the flattened map is that of the last convolution's output, `[n, P, O]`.
    let mut dy = pool.take(n * g.flat);
    gemm(
        &mut dy,
        &dh,
        false,
        &p[fc],
        true,
        (n, feats, g.flat),
        false,
        par,
    );
    for (l, s) in g.conv.iter().enumerate().rev() {
        relu_mask(&mut dy, &cache.conv_out[l]);
        let np = n * s.positions();
        let (patch, out_ch) = (s.patch(), s.out_ch);
        let cols: &[f32] = if l == 0 { cols0 } else { &cache.cols[l - 1] };
        // dW^T [k k C, O] = cols^T dY: the long dimension n P is the sum's.
        let mut dw = pool.take(patch * out_ch);
        gemm(
            &mut dw,
            cols,
            true,
            &dy,
            false,
            (patch, np, out_ch),
            false,
            par,
        );
        for (o, row) in grads[2 * l].chunks_exact_mut(patch).enumerate() {
            for (r, v) in row.iter_mut().enumerate() {
                *v = dw[r * out_ch + o];
            }
        }
        pool.give(dw);
        column_sums(&dy, out_ch, &mut grads[2 * l + 1]);
        if l == 0 {
            break;
        }
        let mut dcols = pool.take(np * patch);
        gemm(
            &mut dcols,
            &dy,
            false,
            &p[2 * l],
            false,
            (np, out_ch, patch),
            false,
            par,
        );
        let mut dx = pool.take(n * s.side * s.side * s.in_ch);
        col2im(&dcols, s, n, &mut dx);
        pool.give(dcols);
        pool.give(std::mem::replace(&mut dy, dx));
    }
    pool.give(dy);
    grads
}

/// burn's layout of a parameter to the learner's (`forward`) or back: a convolution's weight
/// `[O, C, k, k]` is kept as `[O, k, k, C]`, the image FC's rows `o P + p` as `p O + o`
/// (channels last); the rest as it is. Moments move with their parameters.
fn relayout(g: &Geometry, index: usize, values: &[f32], forward: bool) -> Vec<f32> {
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

fn to_internal(g: &Geometry, params: &[Vec<f32>]) -> Vec<Vec<f32>> {
    params
        .iter()
        .enumerate()
        .map(|(i, v)| relayout(g, i, v, true))
        .collect()
}

fn to_burn(g: &Geometry, params: &[Vec<f32>]) -> Vec<Vec<f32>> {
    params
        .iter()
        .enumerate()
        .map(|(i, v)| relayout(g, i, v, false))
        .collect()
}

/// Nadam on host vectors: the update of the `nadam` module, element by element.
#[derive(Debug, Clone)]
struct HostNadam {
    config: NadamConfig,
    step: u64,
    mu_product: f64,
    /// Per parameter `(m, v)`; empty before the first step.
    moments: Vec<(Vec<f32>, Vec<f32>)>,
}

impl HostNadam {
    fn step(&mut self, params: &mut [Vec<f32>], grads: &[Vec<f32>]) {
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

    /// The state in burn's layout.
    fn export(&self, g: &Geometry) -> NadamState {
        NadamState {
            step: self.step,
            mu_product: self.mu_product,
            moments: self
                .moments
                .iter()
                .enumerate()
                .map(|(i, (m, v))| Some((relayout(g, i, m, false), relayout(g, i, v, false))))
                .collect(),
        }
    }
}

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

/// `dL/dQ` for the TD loss (and the margin loss), with the loss and the mean Q taken.
fn loss_gradient(
    cfg: &LearnerConfig,
    batch: &TrainBatch,
    q_all: &[f32],
    target: &[f32],
    n: usize,
) -> (Vec<f32>, f64, f64) {
    let mut dq = vec![0.0_f32; n * NUM_ACTIONS];
    let inv_n = 1.0 / n as f32;
    let (mut loss, mut mean_q) = (0.0_f64, 0.0_f64);
    for i in 0..n {
        let a = batch.actions[i] as usize;
        let q = q_all[i * NUM_ACTIONS + a];
        let diff = target[i] - q;
        mean_q += f64::from(q);
        let (l, d) = match cfg.loss {
            Loss::HalfSquared => (0.5 * f64::from(diff).powi(2), diff),
            Loss::Huber => {
                let abs = f64::from(diff.abs());
                let quad = abs.min(1.0);
                (0.5 * quad * quad + (abs - quad), diff.clamp(-1.0, 1.0))
            }
        };
        loss += l;
        dq[i * NUM_ACTIONS + a] = -d * inv_n;
    }
    let nf = n as f64;
    loss /= nf;
    mean_q /= nf;
    let demos = batch.demo.iter().filter(|d| **d).count();
    if cfg.demo_loss_weight > 0.0 && demos > 0 {
        // J_E = max_a [Q(s, a) + l(a_E, a)] - Q(s, a_E), over the demonstration samples.
        let scale = cfg.demo_loss_weight / demos as f64;
        let (margin, scale_f) = (cfg.demo_margin as f32, scale as f32);
        let mut j_e = 0.0_f64;
        for (i, d) in batch.demo.iter().enumerate() {
            if !*d {
                continue;
            }
            let a = batch.demo_action(i) as usize;
            let row = &q_all[i * NUM_ACTIONS..(i + 1) * NUM_ACTIONS];
            let (mut best, mut best_k) = (f32::NEG_INFINITY, 0);
            for (k, q) in row.iter().enumerate() {
                let v = q + if k == a { 0.0 } else { margin };
                if v > best {
                    best = v;
                    best_k = k;
                }
            }
            j_e += f64::from(best - row[a]);
            dq[i * NUM_ACTIONS + best_k] += scale_f;
            dq[i * NUM_ACTIONS + a] -= scale_f;
        }
        loss += scale * j_e;
    }
    (dq, loss, mean_q)
}

fn argmax(row: &[f32]) -> usize {
    let mut best = 0;
    for (k, v) in row.iter().enumerate() {
        if *v > row[best] {
            best = k;
        }
    }
    best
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
                let picks: Vec<usize> = if double {
                    let online_next = forward(g, online, next, n, (par, &mut *side_pool), None);
                    online_next.chunks_exact(NUM_ACTIONS).map(argmax).collect()
                } else {
                    q_next.chunks_exact(NUM_ACTIONS).map(argmax).collect()
                };
                side_pool.give(next_cols);
                (q_next, picks)
            },
        );
        let target: Vec<f32> = (0..n)
            .map(|i| {
                batch.returns[i] + batch.bootstrap_discount[i] * q_next[i * NUM_ACTIONS + picks[i]]
            })
            .collect();
        drop(vectors);
        let (dq, loss, mean_q) = loss_gradient(&self.cfg, batch, &q_all, &target, n);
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
            optimizer: self.optim.export(&self.geometry),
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
    use crate::learner::BurnLearner;
    use crate::network::{ConvLayer, NetworkConfig};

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
        loss_gradient(&l.cfg, b, &q, target, n).1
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
            let (dq, _, _) = loss_gradient(&l.cfg, &b, &q, &target, n);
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
