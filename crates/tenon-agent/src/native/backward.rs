//! The backward pass: the gradients of every parameter from the gradient of the Q values.

use faer::Par;
use tenon_core::NUM_ACTIONS;

use super::forward::Cache;
use super::kernels::{Pool, col2im, column_sums, dense_param_grads, gemm, grads_pair, relu_mask};
use super::layout::Geometry;

/// The gradient of the loss with respect to every parameter (in the learner's layout), given
/// `dq = dL/dQ` (`[n, 33]`), the first convolution's im2col and the cache of the forward pass.
pub(super) fn backward(
    g: &Geometry,
    p: &[Vec<f32>],
    (cols0, cache): (&[f32], &Cache),
    dq: &[f32],
    n: usize,
    (par, pool): (Par, &mut Pool),
) -> Vec<Vec<f32>> {
    let mut grads: Vec<Vec<f32>> = p.iter().map(|v| pool.take(v.len())).collect();
    let z = &cache.head_in;
    let dz = heads(g, p, z, dq, n, par, &mut grads);
    let dz = mlp(g, p, cache, dz, n, par, &mut grads);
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
    convs(g, p, (cols0, cache), dy, n, (par, pool), &mut grads);
    grads
}

/// The dueling heads: the gradients of the advantage and value layers from `dq`, and the
/// gradient of their input `z` (`[n, width]`), returned. `dA_k = dQ_k - mean(dQ)`,
/// `dV = sum(dQ)`.
fn heads(
    g: &Geometry,
    p: &[Vec<f32>],
    z: &[f32],
    dq: &[f32],
    n: usize,
    par: Par,
    grads: &mut [Vec<f32>],
) -> Vec<f32> {
    let (vi, ai) = (g.value_index(), g.advantage_index());
    let actions = NUM_ACTIONS as f32;
    let mut da = dq.to_vec();
    let mut dv = vec![0.0_f32; n];
    for (row, v) in da.chunks_exact_mut(NUM_ACTIONS).zip(dv.iter_mut()) {
        let sum = row.iter().sum::<f32>();
        *v = sum;
        let mean = sum / actions;
        row.iter_mut().for_each(|a| *a -= mean);
    }
    dense_param_grads(
        grads_pair(grads, ai),
        z,
        &da,
        (g.width, n, NUM_ACTIONS),
        par,
    );
    dense_param_grads(grads_pair(grads, vi), z, &dv, (g.width, n, 1), par);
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
    dz
}

/// The MLP, last layer first, from `dz`, the gradient of its output: its layers' gradients,
/// and the gradient of its input (the concatenation), returned.
fn mlp(
    g: &Geometry,
    p: &[Vec<f32>],
    cache: &Cache,
    mut dz: Vec<f32>,
    n: usize,
    par: Par,
    grads: &mut [Vec<f32>],
) -> Vec<f32> {
    let z = &cache.head_in;
    for (j, &(i, o)) in g.hidden.iter().enumerate().rev() {
        let w = g.hidden_index(j);
        let output = if j + 1 < g.hidden.len() {
            &cache.mlp_in[j + 1]
        } else {
            z
        };
        relu_mask(&mut dz, output);
        let input = &cache.mlp_in[j];
        dense_param_grads(grads_pair(grads, w), input, &dz, (i, n, o), par);
        let mut dx = vec![0.0_f32; n * i];
        gemm(&mut dx, &dz, false, &p[w], true, (n, o, i), false, par);
        dz = dx;
    }
    dz
}

/// The convolutions, last first, from `dy`, the gradient of the last one's output
/// (`[n, P, O]`): their weight and bias gradients.
fn convs(
    g: &Geometry,
    p: &[Vec<f32>],
    (cols0, cache): (&[f32], &Cache),
    mut dy: Vec<f32>,
    n: usize,
    (par, pool): (Par, &mut Pool),
    grads: &mut [Vec<f32>],
) {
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
}
