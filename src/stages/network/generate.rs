//! Counter-based weight generator (issue 4, golden weights; SPEC 3 layout).
//!
//! The goldens never commit the 100 MB ResNet-50 weights: Python
//! (`golden/resnet/gen_golden.py`) and Rust both compute them from this
//! definition, element by element, with no sequential RNG state:
//!
//! - `splitmix64(x)`: `z = x + 0x9E3779B97F4A7C15`;
//!   `z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9`;
//!   `z = (z ^ (z >> 27)) * 0x94D049BB133111EB`; return `z ^ (z >> 31)`
//!   (all arithmetic wrapping mod 2^64).
//! - `key = splitmix64(seed ^ fnv1a64(name))`, where `fnv1a64` is 64-bit
//!   FNV-1a over the UTF-8 bytes of the tensor name (offset basis
//!   `0xcbf29ce484222325`, prime `0x100000001b3`).
//! - element `i` (row-major): `u = (splitmix64(key + i) >> 40) / 2^24`, a
//!   24-bit dyadic in `[0, 1)`; value `= lo + (hi - lo) * u` evaluated in
//!   f64 and rounded once to f32.
//!
//! Ranges (chosen so activations stay O(1) through all 16 blocks):
//! conv weights `±sqrt(6 / fan_in)`; BatchNorm `weight` in `[0.5, 1.0]`
//! except the last BN of each block and the downsample BN, `[0.2, 0.5]`;
//! BN `bias` and `running_mean` in `[-0.1, 0.1]`; `running_var` in
//! `[0.5, 1.5]`; `num_batches_tracked` = 0; linear weight and bias
//! `±1/sqrt(feature_dim)`. Network inputs use the same stream with `[0, 1)`.

use super::{expected_tensors, ResNetConfig};
use crate::io::checkpoint::StateDict;
use crate::Tensor;

pub use crate::base::rng::{fnv1a64, splitmix64};

/// The `n` values of the stream named `name`, uniform in `[lo, hi)` (f32,
/// see the module doc for the exact definition).
pub fn uniform_stream(seed: u64, name: &str, n: usize, lo: f64, hi: f64) -> Vec<f32> {
    let key = splitmix64(seed ^ fnv1a64(name.as_bytes()));
    (0..n)
        .map(|i| {
            let u = (splitmix64(key.wrapping_add(i as u64)) >> 40) as f64 / 16_777_216.0;
            (lo + (hi - lo) * u) as f32
        })
        .collect()
}

/// The generated range `[lo, hi)` of the tensor `name` with `shape`.
fn range_for(name: &str, shape: &[usize], last_bn: &[String], feature_dim: usize) -> (f64, f64) {
    let leaf = name.rsplit('.').next().unwrap_or("");
    let module = &name[..name.len() - leaf.len()];
    let is_fc = name.starts_with("pose_fc") || name.starts_with("focal_length_fc");
    if is_fc {
        let fan_in = feature_dim;
        let b = 1.0 / (fan_in as f64).sqrt();
        return (-b, b);
    }
    if shape.len() == 4 {
        let fan_in = shape[1] * shape[2] * shape[3];
        let b = (6.0 / fan_in as f64).sqrt();
        return (-b, b);
    }
    match leaf {
        "weight" => {
            if last_bn.iter().any(|m| m == module) {
                (0.2, 0.5)
            } else {
                (0.5, 1.0)
            }
        }
        "bias" | "running_mean" => (-0.1, 0.1),
        "running_var" => (0.5, 1.5),
        _ => (0.0, 0.0),
    }
}

/// Generate the full FocalPose state dict for `cfg` from `seed` (module
/// doc). Keys and shapes are exactly those `FocalPoseNet::from_state_dict`
/// expects, including `num_batches_tracked` (0).
pub fn generate_weights(cfg: &ResNetConfig, seed: u64) -> StateDict {
    let expected = expected_tensors(cfg);
    let last_bn = last_bn_modules(cfg);
    let mut sd = StateDict::new();
    for (name, shape) in expected {
        let n: usize = shape.iter().product();
        let data = if name.ends_with("num_batches_tracked") {
            vec![0.0f32; n]
        } else {
            let (lo, hi) = range_for(&name, &shape, &last_bn, cfg.feature_dim());
            uniform_stream(seed, &name, n, lo, hi)
        };
        let t = Tensor::from_vec(&shape, data).expect("generated shape matches");
        sd.insert(&name, t);
    }
    sd
}

/// Module prefixes (with trailing dot) of the BatchNorms generated with the
/// small `[0.2, 0.5]` weight range: last BN of each block and downsample BN.
fn last_bn_modules(cfg: &ResNetConfig) -> Vec<String> {
    let mut v = Vec::new();
    let last = match cfg.block {
        super::BlockKind::Basic => "bn2",
        super::BlockKind::Bottleneck => "bn3",
    };
    for (li, &nb) in cfg.layers.iter().enumerate() {
        for b in 0..nb {
            let p = format!("backbone.backbone.{}.{}.", li + 4, b);
            v.push(format!("{p}{last}."));
            v.push(format!("{p}downsample.1."));
        }
    }
    v
}

/// A generated network input `n x c x h x w`, uniform in `[0, 1)`, from the
/// stream named `input:{tag}`.
pub fn generate_input(seed: u64, tag: &str, shape: &[usize]) -> Tensor<f32> {
    let n: usize = shape.iter().product();
    let data = uniform_stream(seed, &format!("input:{tag}"), n, 0.0, 1.0);
    Tensor::from_vec(shape, data).expect("generated shape matches")
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn splitmix_reference_values() {
        // Reference values of splitmix64 (Vigna's public-domain C code,
        // state 0 then 1 step): next() from state 0 gives 0xe220a8397b1dcdaf.
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
        assert_eq!(fnv1a64(b""), 0xcbf2_9ce4_8422_2325);
        assert_eq!(fnv1a64(b"a"), 0xaf63_dc4c_8601_ec8c);
    }
}
