//! The forward pass, keeping what the backward pass needs.

use faer::Par;
use rayon::prelude::*;
use tenon_core::NUM_ACTIONS;

use super::kernels::{Pool, add_bias, gemm, im2col, relu};
use super::layout::Geometry;
use crate::learner::ObsBatch;
use crate::network::{IMAGE_PIXELS, IMAGE_SIDE, VECTOR_LEN};

/// What the forward pass keeps for the backward pass.
#[derive(Debug, Default)]
pub(super) struct Cache {
    /// im2col of each convolution's input but the first (the caller keeps that).
    pub(super) cols: Vec<Vec<f32>>,
    /// Each convolution's output after ReLU, `[n, out, out, O]`.
    pub(super) conv_out: Vec<Vec<f32>>,
    /// Input of each linear layer of the MLP (the concatenation first), `[n, in]`.
    pub(super) mlp_in: Vec<Vec<f32>>,
    /// Input of the heads, `[n, width]`.
    pub(super) head_in: Vec<f32>,
}

/// The network's inputs from stored observations: the im2col matrix of the first convolution
/// on the images (eq. 13, cut into `block` x `block` blocks, channel `dy block + dx`, as
/// [`crate::network::image_tensor`]) and the scaled vectors `[n, inputs]`. It depends on the
/// observations alone, so the target and online networks share it.
pub(super) fn inputs(
    g: &Geometry,
    obs: &ObsBatch,
    n: usize,
    pool: &mut Pool,
) -> (Vec<f32>, Vec<f32>) {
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

/// The forward pass from [`inputs`]: Q values `[n, 33]`, and the cache when `cache` is given.
/// `p` is in the learner's layout ([`to_internal`]).
pub(super) fn forward(
    g: &Geometry,
    p: &[Vec<f32>],
    (cols0, vectors): (&[f32], &[f32]),
    n: usize,
    (par, pool): (Par, &mut Pool),
    cache: Option<&mut Cache>,
) -> Vec<f32> {
    let (all_cols, outs) = convs(g, p, cols0, n, (par, pool));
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
    let q = dueling_heads(g, p, &z, n, par);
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

/// The convolutions on the first one's im2col `cols0`: each later one's im2col, and every
/// convolution's output (channels last, through its ReLU).
fn convs(
    g: &Geometry,
    p: &[Vec<f32>],
    cols0: &[f32],
    n: usize,
    (par, pool): (Par, &mut Pool),
) -> (Vec<Vec<f32>>, Vec<Vec<f32>>) {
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
    (all_cols, outs)
}

/// The dueling heads on the MLP's output `z`: `Q = V + A - mean(A)` (eq. 8), `[n, 33]`.
fn dueling_heads(g: &Geometry, p: &[Vec<f32>], z: &[f32], n: usize, par: Par) -> Vec<f32> {
    let (vi, ai) = (g.value_index(), g.advantage_index());
    let mut v = vec![0.0_f32; n];
    gemm(&mut v, z, false, &p[vi], false, (n, g.width, 1), false, par);
    let mut q = vec![0.0_f32; n * NUM_ACTIONS];
    gemm(
        &mut q,
        z,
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
    q
}
