//! The two frames of a run on one image (docs/spec.md 6). Every K, pose and
//! box given with an image is in the *input* frame, the image as it is on
//! disk; the loop runs in the *processed* frame, the dataset's full-image
//! size, to which an image of another size is first preprocessed (SPEC 6).
//! [`to_processed_frame`] brings the image and its K there and returns the
//! [`FrameMap`], which maps every other K and box the same way, and the
//! results back ([`result_json`] reports a run in the input frame). Poses
//! are the same in both frames: preprocessing is a scale and shift of the
//! image plane.

use serde_json::{json, Value};

use crate::base::geometry::{BBox, Intrinsics, Pose};
use crate::dump::IntoDumpData;
use crate::io::picture::Picture;
use crate::pipeline::results::RunResult;
use crate::pipeline::run::{Observation, Pipeline};
use crate::{Error, Real, Result};

/// The map from the input image's frame to the frame the loop runs in (the
/// dataset's full-image size after SPEC 6 preprocessing): pixel
/// `u' = (u - a) s + b` per axis, `f' = s f`. Poses are the same in both
/// frames (preprocessing is a scale and shift of the image plane).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FrameMap {
    /// Scale `(sx, sy)`.
    pub scale: [f64; 2],
    /// `a` (input-frame point).
    pub from: [f64; 2],
    /// `b` (its image in the processed frame).
    pub to: [f64; 2],
    /// Input image size `(H, W)`.
    pub input_hw: (usize, usize),
    /// Processed size `(H, W)`.
    pub processed_hw: (usize, usize),
}

impl FrameMap {
    /// No preprocessing.
    pub fn identity(hw: (usize, usize)) -> Self {
        FrameMap {
            scale: [1.0, 1.0],
            from: [0.0, 0.0],
            to: [0.0, 0.0],
            input_hw: hw,
            processed_hw: hw,
        }
    }
    /// Whether this maps anything.
    pub fn is_identity(&self) -> bool {
        self.input_hw == self.processed_hw && self.scale == [1.0, 1.0] && self.from == self.to
    }
    /// The map that takes `k0` (input frame) to `k1` (processed frame).
    pub fn from_k(
        k0: &Intrinsics<f64>,
        k1: &Intrinsics<f64>,
        input_hw: (usize, usize),
        processed_hw: (usize, usize),
    ) -> Self {
        FrameMap {
            scale: [k1.fx / k0.fx, k1.fy / k0.fy],
            from: [k0.cx, k0.cy],
            to: [k1.cx, k1.cy],
            input_hw,
            processed_hw,
        }
    }
    fn u(&self, u: f64, axis: usize) -> f64 {
        (u - self.from[axis]) * self.scale[axis] + self.to[axis]
    }
    fn u_inv(&self, u: f64, axis: usize) -> f64 {
        (u - self.to[axis]) / self.scale[axis] + self.from[axis]
    }
    /// Input-frame K to the processed frame.
    pub fn k(&self, k: &Intrinsics<f64>) -> Intrinsics<f64> {
        if self.is_identity() {
            return *k;
        }
        Intrinsics::new(
            k.fx * self.scale[0],
            k.fy * self.scale[1],
            self.u(k.cx, 0),
            self.u(k.cy, 1),
        )
    }
    /// Processed-frame K back to the input frame.
    pub fn k_inv(&self, k: &Intrinsics<f64>) -> Intrinsics<f64> {
        if self.is_identity() {
            return *k;
        }
        Intrinsics::new(
            k.fx / self.scale[0],
            k.fy / self.scale[1],
            self.u_inv(k.cx, 0),
            self.u_inv(k.cy, 1),
        )
    }
    /// Input-frame box to the processed frame.
    pub fn bbox(&self, b: &BBox<f64>) -> BBox<f64> {
        if self.is_identity() {
            return *b;
        }
        BBox::new(
            self.u(b.x1, 0),
            self.u(b.y1, 1),
            self.u(b.x2, 0),
            self.u(b.y2, 1),
        )
    }
    /// Both sizes as JSON, `{"input_hw": [H, W], "processed_hw": [H, W]}`
    /// (the `frames` entry of a result and of a dump's metadata).
    pub fn sizes_json(&self) -> Value {
        json!({
            "input_hw": [self.input_hw.0, self.input_hw.1],
            "processed_hw": [self.processed_hw.0, self.processed_hw.1],
        })
    }
}

/// An image and its K brought into the processed frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Processed {
    /// The image at the processed size (the input itself when it already
    /// has that size).
    pub picture: Picture,
    /// The K in the processed frame: the preprocessing's own (float32)
    /// values, or the given K unchanged.
    pub k: Intrinsics<f64>,
    /// The map from the input frame to the processed frame.
    pub map: FrameMap,
}

/// `original`, with intrinsics `k_input` in its own frame, in the frame of
/// size `target = (H, W)`: SPEC 6 preprocessing when the sizes differ (the
/// map then takes `k_input` to the preprocessed K, and boxes and the other
/// intrinsics follow the same affine map), else the identity.
pub fn to_processed_frame(
    original: &Picture,
    k_input: &Intrinsics<f64>,
    target: (usize, usize),
) -> Result<Processed> {
    let (h0, w0) = (original.height, original.width);
    if (h0, w0) != target {
        let pre = crate::stages::preprocess::release_preprocess(original, None, k_input, target)?;
        let map = FrameMap::from_k(k_input, &pre.k, (h0, w0), target);
        Ok(Processed {
            picture: pre.image,
            k: pre.k,
            map,
        })
    } else {
        Ok(Processed {
            picture: original.clone(),
            k: *k_input,
            map: FrameMap::identity((h0, w0)),
        })
    }
}

fn matrix_json<const N: usize, const M: usize>(m: &[[f64; M]; N]) -> Value {
    json!(m.iter().map(|row| row.to_vec()).collect::<Vec<_>>())
}

/// The result of a run as JSON: TCO, K and f per iteration and final. `K`
/// and `f` are in the input image's frame (`"frame": "input"`); when the
/// image was preprocessed the loop's values are under `K_processed` and
/// `f_processed`, and `frames` gives both sizes.
pub fn result_json<T: Real>(r: &RunResult<T>, map: &FrameMap) -> Value {
    let pose = |p: &Pose<T>| -> Value { matrix_json(&p.cast::<f64>().to_matrix4()) };
    let put_k = |o: &mut serde_json::Map<String, Value>, k: &Intrinsics<T>, with_f: bool| {
        let kp: Intrinsics<f64> = k.cast();
        let ki = map.k_inv(&kp);
        o.insert("K".into(), matrix_json(&ki.to_matrix()));
        if with_f {
            o.insert("f".into(), json!(ki.fx));
        }
        if !map.is_identity() {
            o.insert("K_processed".into(), matrix_json(&kp.to_matrix()));
            if with_f {
                o.insert("f_processed".into(), json!(kp.fx));
            }
        }
    };
    let iters: Vec<Value> = r
        .iterations
        .iter()
        .enumerate()
        .map(|(i, it)| {
            let mut o = serde_json::Map::new();
            o.insert("iteration".into(), json!(i + 1));
            o.insert("stage".into(), json!(it.stage.as_str()));
            o.insert("TCO".into(), pose(&it.pose_out));
            put_k(&mut o, &it.k_out, true);
            Value::Object(o)
        })
        .collect();
    let mut init = serde_json::Map::new();
    init.insert("TCO".into(), pose(&r.init_pose));
    put_k(&mut init, &r.init_k, false);
    let mut o = serde_json::Map::new();
    o.insert("frame".into(), json!("input"));
    o.insert("frames".into(), map.sizes_json());
    o.insert("init".into(), Value::Object(init));
    o.insert("iterations".into(), Value::Array(iters));
    o.insert("TCO".into(), pose(&r.pose));
    put_k(&mut o, &r.k, true);
    Value::Object(o)
}

/// The oracle's target K must be reachable: the loop scales fx and fy
/// together and never moves the principal point (paper profile: the
/// processed image's centre; release: `--K`'s). Compared in the input
/// frame: a principal point more than 1 % of the image size away, or an
/// fy/fx more than 1 % off, is an error; smaller differences (the release
/// preprocessing's rounding moves the centre by up to a pixel and changes
/// fy/fx by a fraction of a percent) are a warning: the oracle reaches the
/// target pose and fx, and the final K keeps the run's principal point and
/// fy/fx.
pub fn check_oracle_k(
    k_target: &Intrinsics<f64>,
    k0_input: &Intrinsics<f64>,
    input_hw: (usize, usize),
) -> Result<()> {
    let size = input_hw.0.max(input_hw.1) as f64;
    let ratio = |k: &Intrinsics<f64>| k.fy / k.fx;
    let dr = (ratio(k_target) / ratio(k0_input) - 1.0).abs();
    let dc = (k_target.cx - k0_input.cx)
        .abs()
        .max((k_target.cy - k0_input.cy).abs());
    if dr > 0.01 {
        return Err(Error::invalid(
            "--oracle-K",
            format!(
                "fy/fx = {} differs from the run's {} by more than 1 % (fx and fy are scaled \
                 together: the oracle cannot reach it)",
                ratio(k_target),
                ratio(k0_input)
            ),
        ));
    }
    if dc > 0.01 * size {
        return Err(Error::invalid(
            "--oracle-K",
            format!(
                "principal point ({}, {}) is {dc:.3} px from the run's ({:.3}, {:.3}), which the \
                 loop never changes (paper profile: the image centre; release: --K's): the \
                 oracle cannot reach it",
                k_target.cx, k_target.cy, k0_input.cx, k0_input.cy
            ),
        ));
    }
    if dr > 1e-9 || dc > 1e-6 {
        eprintln!(
            "warning: --oracle-K ({}, {}, {}, {}) is not reachable exactly: the loop keeps its \
             principal point ({:.4}, {:.4}) and fy/fx = {:.6} (input frame); the oracle reaches \
             the target pose and fx",
            k_target.fx,
            k_target.fy,
            k_target.cx,
            k_target.cy,
            k0_input.cx,
            k0_input.cy,
            ratio(k0_input)
        );
    }
    Ok(())
}

/// The oracle's target, `pose` and `k_input` (input frame), for the run of
/// `pipe` on `obs` (processed frame): the K mapped by `map` into the
/// processed frame, after checking it against the run's initial K
/// ([`check_oracle_k`], in the input frame).
pub fn oracle_target<T: Real + IntoDumpData>(
    pipe: &Pipeline<T>,
    obs: &Observation<T>,
    map: &FrameMap,
    pose: Pose<f64>,
    k_input: Intrinsics<f64>,
) -> Result<(Pose<f64>, Intrinsics<f64>)> {
    let target_k = map.k(&k_input);
    let (_, k0) = crate::stages::init::initial_theta::<T>(
        &pipe.geometry.config,
        &obs.bbox,
        &obs.k,
        pipe.geometry.image_size,
        &pipe.init_points,
    )?;
    check_oracle_k(&k_input, &map.k_inv(&k0.cast()), map.input_hw)?;
    Ok((pose, target_k))
}
