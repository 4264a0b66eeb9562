//! A checkpoint's network as a safetensors file (`tenon export`), with named tensors in
//! PyTorch's layouts, so that other tools run tenon's agent: the `tenon` Python package's
//! `tenon.qnet.QNet` loads it and gives tenon's Q values.
//!
//! Tensors (f32), for `conv` and `hidden` one pair per layer:
//!
//! ```text
//! conv.{i}.weight   [out, in, k, k]   conv.{i}.bias   [out]   (no padding, ReLU after each)
//! image_fc.weight   [out, in]         image_fc.bias   [out]   (ReLU)
//! hidden.{i}.weight [out, in]         hidden.{i}.bias [out]   (ReLU; `in` = image_fc's out
//!                                                              + the vector inputs)
//! value.weight      [1, in]           value.bias      [1]
//! advantage.weight  [33, in]          advantage.bias  [33]    Q = V + A - mean(A)
//! ```
//!
//! The first convolution is written as configured, a k x k kernel of stride s on the
//! 1 x 100 x 100 image `1 - I/256`, though tenon runs it on the image cut into s x s blocks
//! ([`NetworkConfig::input_block`]); linear weights are `[out, in]` (tenon keeps `[in, out]`).
//! The metadata has one key, `tenon`, a JSON object: `format` (`"tenon-qnet-1"`), `network`
//! (the [`NetworkConfig`], with the input scales the vector takes), `inputs` (which stored
//! values the vector takes, in order: index into `[x y z rx ry rz Fx Fy Fz Mx My Mz]` and
//! factor) and `source` (the run's id, its preset and steps, the weights' CRC-32; not the
//! checkpoint's path). One key, and no path, keep the file the same bytes on every export.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use serde_json::json;

use crate::error::AgentError;
use crate::network::{HostParams, NetworkConfig};
use crate::trainer::WarmStart;
use tenon_core::NUM_ACTIONS;

/// The `format` of the metadata.
pub const FORMAT: &str = "tenon-qnet-1";

/// One named tensor in PyTorch's layout.
struct Named {
    name: String,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

fn le_bytes(values: &[f32]) -> Vec<u8> {
    values.iter().flat_map(|v| v.to_le_bytes()).collect()
}

/// A `[in, out]` matrix as `[out, in]`.
fn transposed(values: &[f32], rows: usize, cols: usize) -> Vec<f32> {
    let mut out = vec![0.0; values.len()];
    for r in 0..rows {
        for c in 0..cols {
            out[c * rows + r] = values[r * cols + c];
        }
    }
    out
}

/// The first convolution's blocked kernel `[out, b*b, k/b, k/b]` (channel `dy * b + dx`) as
/// the k x k kernel on one channel it stands for.
fn unblocked(values: &[f32], out: usize, k: usize, b: usize) -> Vec<f32> {
    let kb = k / b;
    let mut w = vec![0.0; out * k * k];
    for o in 0..out {
        for ky in 0..k {
            for kx in 0..k {
                let c = (ky % b) * b + kx % b;
                let src = ((o * b * b + c) * kb + ky / b) * kb + kx / b;
                w[(o * k + ky) * k + kx] = values[src];
            }
        }
    }
    w
}

/// The tensors of `network`'s parameters `params` (in the learner's order and shapes), named
/// and in PyTorch's layouts; an error if they are not that network's.
fn named(network: &NetworkConfig, params: &HostParams) -> Result<Vec<Named>, AgentError> {
    let bad = |m: String| AgentError::Checkpoint(format!("exporting the network: {m}"));
    let mut it = params.iter();
    let mut take = |what: &str, shape: &[usize]| -> Result<&[f32], AgentError> {
        let (dims, values) = it
            .next()
            .ok_or_else(|| bad(format!("no tensor for {what}")))?;
        if dims != shape {
            return Err(bad(format!(
                "{what} is {dims:?}, the network's is {shape:?}"
            )));
        }
        Ok(values)
    };
    let mut out = Vec::new();
    let block = network.input_block();
    let mut channels = block * block;
    for (i, c) in network.conv.iter().enumerate() {
        let (k, _) = network.run_shape(i);
        let w = take(&format!("conv {i} weight"), &[c.channels, channels, k, k])?;
        let (w, in_ch) = if i == 0 && block > 1 {
            (unblocked(w, c.channels, c.kernel, block), 1)
        } else {
            (w.to_vec(), channels)
        };
        out.push(Named {
            name: format!("conv.{i}.weight"),
            shape: vec![c.channels, in_ch, c.kernel, c.kernel],
            bytes: le_bytes(&w),
        });
        let b = take(&format!("conv {i} bias"), &[c.channels])?;
        out.push(Named {
            name: format!("conv.{i}.bias"),
            shape: vec![c.channels],
            bytes: le_bytes(b),
        });
        channels = c.channels;
    }
    let side = network.feature_side()?;
    let mut linear = |name: String, inputs: usize, outputs: usize| -> Result<(), AgentError> {
        let w = take(&format!("{name} weight"), &[inputs, outputs])?;
        out.push(Named {
            name: format!("{name}.weight"),
            shape: vec![outputs, inputs],
            bytes: le_bytes(&transposed(w, inputs, outputs)),
        });
        let b = take(&format!("{name} bias"), &[outputs])?;
        out.push(Named {
            name: format!("{name}.bias"),
            shape: vec![outputs],
            bytes: le_bytes(b),
        });
        Ok(())
    };
    linear(
        "image_fc".into(),
        channels * side * side,
        network.image_features,
    )?;
    let mut width = network.image_features + network.vector_inputs();
    for (i, &h) in network.hidden.iter().enumerate() {
        linear(format!("hidden.{i}"), width, h)?;
        width = h;
    }
    linear("value".into(), width, 1)?;
    linear("advantage".into(), width, NUM_ACTIONS)?;
    if it.next().is_some() {
        return Err(bad("more tensors than the network has".into()));
    }
    Ok(out)
}

/// The safetensors file of the checkpoint's online network `warm`.
pub fn safetensors_bytes(warm: &WarmStart) -> Result<Vec<u8>, AgentError> {
    let network = warm.network();
    let tensors = named(network, warm.online())?;
    let meta = json!({
        "format": FORMAT,
        "network": network,
        "inputs": network.taken_inputs(),
        // Not the checkpoint's path: the file is the same wherever the checkpoint lies.
        "source": {
            "run_id": warm.source().run_id,
            "preset": warm.source().preset,
            "env_steps": warm.source().env_steps,
            "weights_crc32": warm.source().weights_crc32,
        },
    });
    let metadata = HashMap::from([("tenon".to_owned(), meta.to_string())]);
    let views = tensors
        .iter()
        .map(|t| {
            TensorView::new(Dtype::F32, t.shape.clone(), &t.bytes)
                .map(|v| (t.name.clone(), v))
                .map_err(|e| AgentError::because(format!("checkpoint: exporting {}", t.name), e))
        })
        .collect::<Result<Vec<_>, _>>()?;
    safetensors::tensor::serialize(views, Some(metadata))
        .map_err(|e| AgentError::because("checkpoint: writing safetensors", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_blocked_kernel_unblocks_to_the_pixel_it_multiplies() {
        // One output, k = 4, b = 2: blocked weight index (c, ky', kx') with c = dy*2 + dx
        // multiplies pixel (2 ky' + dy, 2 kx' + dx).
        let blocked: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let w = unblocked(&blocked, 1, 4, 2);
        for ky in 0..4 {
            for kx in 0..4 {
                let c = (ky % 2) * 2 + kx % 2;
                let src = (c * 2 + ky / 2) * 2 + kx / 2;
                assert_eq!(w[ky * 4 + kx], src as f32);
            }
        }
    }

    #[test]
    fn transposing_swaps_rows_and_columns() {
        let m = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]; // 2 x 3
        assert_eq!(transposed(&m, 2, 3), vec![1.0, 4.0, 2.0, 5.0, 3.0, 6.0]);
    }

    #[test]
    fn parameters_of_another_network_are_refused() {
        let net = NetworkConfig::fast();
        assert!(named(&net, &Vec::new()).is_err());
        let wrong = vec![(vec![3, 3], vec![0.0; 9])];
        let e = named(&net, &wrong)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(e.contains("conv 0 weight"), "{e}");
    }
}
