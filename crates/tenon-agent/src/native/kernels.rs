//! The kernels of both passes: faer's matrix product, im2col and its adjoint (channels last),
//! the buffers reused between updates, and the elementwise steps.

use faer::linalg::matmul::matmul;
use faer::{Accum, MatMut, MatRef, Par};
use rayon::prelude::*;

use super::layout::ConvShape;

/// `c = a . b` (or `c += a . b`), all row-major: `a` is `[m, k]` (stored `[k, m]` when
/// `ta`), `b` is `[k, n]` (stored `[n, k]` when `tb`), `c` is `[m, n]`.
#[allow(clippy::too_many_arguments)]
pub(super) fn gemm(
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
pub(super) fn im2col(x: &[f32], s: &ConvShape, n: usize, cols: &mut Vec<f32>) {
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
pub(super) fn col2im(cols: &[f32], s: &ConvShape, n: usize, dx: &mut Vec<f32>) {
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
pub(super) struct Pool(pub(super) Vec<Vec<f32>>);

/// A clone starts with no buffers of its own.
impl Clone for Pool {
    fn clone(&self) -> Self {
        Self::default()
    }
}

impl Pool {
    /// The most buffers kept: an update of an 8-convolution network takes fewer.
    pub(super) const MAX: usize = 64;

    /// A buffer of `len` values with unspecified contents: the smallest kept one that is large
    /// enough, or a new one.
    pub(super) fn take(&mut self, len: usize) -> Vec<f32> {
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
    pub(super) fn give(&mut self, v: Vec<f32>) {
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
    pub(super) fn held(&self) -> usize {
        self.0.iter().map(Vec::capacity).sum()
    }

    pub(super) fn give_all(&mut self, vs: impl IntoIterator<Item = Vec<f32>>) {
        vs.into_iter().for_each(|v| self.give(v));
    }
}

/// `y[r][c] += bias[c]` for every row of `[.., bias.len()]`.
pub(super) fn add_bias(y: &mut [f32], bias: &[f32]) {
    for row in y.chunks_exact_mut(bias.len()) {
        row.iter_mut().zip(bias).for_each(|(v, b)| *v += *b);
    }
}

pub(super) fn relu(y: &mut [f32]) {
    y.iter_mut().for_each(|v| *v = v.max(0.0));
}

/// Zeroes the gradient `d` where the ReLU's output `y` is not positive.
pub(super) fn relu_mask(d: &mut [f32], y: &[f32]) {
    d.iter_mut()
        .zip(y)
        .for_each(|(d, y)| *d = if *y > 0.0 { *d } else { 0.0 });
}

/// Sums the rows of `[rows, cols]` into `out` (`cols` values).
/// The parameter gradients of a dense layer `y = x W + b` from `dy`: `dW = x^T dy`
/// (`[inputs, outputs]`, the learner's layout) and `db`, the column sums of `dy`.
pub(super) fn dense_param_grads(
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
pub(super) fn grads_pair(grads: &mut [Vec<f32>], w: usize) -> (&mut [f32], &mut [f32]) {
    let (weight, rest) = grads[w..].split_at_mut(1);
    (&mut weight[0], &mut rest[0])
}

pub(super) fn column_sums(x: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in x.chunks_exact(cols) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += *v);
    }
}
