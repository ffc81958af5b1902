//! The render-and-compare loop (SPEC 4, section 1 for focal propagation).
//!
//! One iteration from `theta^k = (TCO^k, K^k)`:
//! project points -> DeepIM crop box (4.2) -> `K_crop` and roi_align crop
//! (4.3) -> render at `K_crop` (4.4) -> network or other [`Predictor`] ->
//! `K_out` (4.5) -> `K_crop_out` (4.2-4.3 with `K_out`) -> pose update
//! (eqs. 4-7). The coarse network runs `n_coarse` times from `theta^0`
//! (4.1), the refiner `n_refiner` times from the coarse output. With
//! [`FocalPropagation::CoarseOnly`] (release) every refiner iteration crops
//! and renders with the coarse K and `f_out = exp(v_f) f_coarse`.
//!
//! Every intermediate goes into a [`Dump`] under the names of SPEC 9.
//!
//! Architecture invariant: data flows one way; an iteration reads only the
//! previous iteration's `(TCO, K)` and the fixed inputs.

use std::sync::Arc;

use serde_json::Value;

use crate::base::config::{Config, FocalPropagation};
use crate::stages::crop::{deepim_crop_box, k_crop, roi_align, CropBox};
use crate::dump::{Dump, IntoDumpData};
use crate::base::geometry::{project_points_robust, Vec3};
use crate::stages::init::initial_theta;
use crate::stages::render::{RenderParams, Renderer};
use crate::stages::network::FocalPoseNet;
use crate::stages::update::{inverse_update, update_focal, update_pose, NetOutput};
use crate::{BBox, Error, Intrinsics, Pose, Real, Result, Tensor};

/// roi_align sampling ratio of the released code (SPEC 4.3).
pub const SAMPLING_RATIO: usize = 4;

/// Which network an iteration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    Coarse,
    Refiner,
}

/// How much a run writes into its dump.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord)]
pub enum DumpLevel {
    /// Poses, intrinsics, boxes, points, network outputs and features.
    Geometry,
    /// Also the image crop and the render of every iteration.
    Images,
    /// Also the network input and the layer1..layer4 activation taps.
    Full,
}

/// The observation: a full image, a detection box and the given intrinsics.
#[derive(Debug, Clone)]
pub struct Observation<T> {
    /// `3 x H x W`, RGB in [0, 1] (u8 / 255).
    pub image: Tensor<T>,
    /// Detection box in full-image pixels.
    pub bbox: BBox<T>,
    /// The given K: its principal point is used by the release profile.
    pub k: Intrinsics<T>,
}

impl<T: Real> Observation<T> {
    /// Full-image size `(H, W)`.
    pub fn size(&self) -> (usize, usize) {
        let s = self.image.shape();
        (s[1], s[2])
    }
}

/// What a predictor sees at one iteration.
pub struct IterationInput<'a, T> {
    pub stage: StageKind,
    /// 1-based iteration number over the whole run.
    pub index: usize,
    /// `1 x 6 x H_net x W_net`: crop RGB then render RGB.
    pub net_input: &'a Tensor<T>,
    /// `TCO^k`.
    pub pose: &'a Pose<T>,
    /// The K this iteration crops and renders with (multiplied by exp(vf)).
    pub k_in: &'a Intrinsics<T>,
    /// Whether activation taps are wanted.
    pub taps: bool,
}

/// What a predictor returns.
#[derive(Debug, Clone)]
pub struct Prediction<T> {
    /// `[a1, a2, vx, vy, vz, vf]` (SPEC 3).
    pub outputs: [T; 10],
    /// Pooled features, if the predictor has them.
    pub features: Option<Tensor<T>>,
    /// Named activation taps (`layer1`..`layer4`).
    pub taps: Vec<(String, Tensor<T>)>,
}

/// The source of `(a1, a2, vx, vy, vz, vf)` at every iteration.
pub trait Predictor<T: Real> {
    /// Predict the update for one iteration. `geo` recomputes crop
    /// intrinsics the way the loop does (for predictors that need it).
    fn predict(&mut self, geo: &Geometry<T>, input: &IterationInput<T>) -> Result<Prediction<T>>;
}

/// The coarse and refiner networks (SPEC 3).
pub struct NetworkPredictor<T> {
    pub coarse: Arc<FocalPoseNet<T>>,
    pub refiner: Arc<FocalPoseNet<T>>,
}

impl<T: Real> Predictor<T> for NetworkPredictor<T> {
    fn predict(&mut self, _geo: &Geometry<T>, input: &IterationInput<T>) -> Result<Prediction<T>> {
        let net = match input.stage {
            StageKind::Coarse => &self.coarse,
            StageKind::Refiner => &self.refiner,
        };
        let out = net.forward(input.net_input, input.taps)?;
        let o = out.outputs.data();
        if o.len() != 10 {
            return Err(Error::shape(
                "network outputs",
                "1 x 10",
                format!("{:?}", out.outputs.shape()),
            ));
        }
        let mut outputs = [T::zero(); 10];
        outputs.copy_from_slice(o);
        Ok(Prediction {
            outputs,
            features: Some(out.features),
            taps: out.taps,
        })
    }
}

/// Predicts the exact inverse update towards a known target (the paper's
/// v-hat, SPEC 4.5): the loop lands on the target in one iteration.
pub struct OraclePredictor<T> {
    pub target_pose: Pose<T>,
    pub target_k: Intrinsics<T>,
}

impl<T: Real> Predictor<T> for OraclePredictor<T> {
    fn predict(&mut self, geo: &Geometry<T>, input: &IterationInput<T>) -> Result<Prediction<T>> {
        let vf = (self.target_k.fx / input.k_in.fx).ln();
        let k_out = update_focal(input.k_in, vf)?;
        let (_, k_crop_out) = geo.crop(&k_out, input.pose)?;
        let v = inverse_update(
            input.pose,
            input.k_in,
            &self.target_pose,
            &self.target_k,
            &k_crop_out,
        )?;
        Ok(Prediction {
            outputs: v.to_array(),
            features: None,
            taps: Vec::new(),
        })
    }
}

/// Feeds the outputs (and features, taps) recorded in another run's dump.
pub struct ReplayPredictor {
    pub dump: Dump,
}

impl<T: Real> Predictor<T> for ReplayPredictor {
    fn predict(&mut self, _geo: &Geometry<T>, input: &IterationInput<T>) -> Result<Prediction<T>> {
        let p = iter_prefix(input.index);
        let v = self.dump.get_f64(&format!("{p}/outputs"))?;
        if v.len() != 10 {
            return Err(Error::shape(
                format!("{p}/outputs"),
                "10 values",
                v.len().to_string(),
            ));
        }
        let mut outputs = [T::zero(); 10];
        for (o, x) in outputs.iter_mut().zip(&v) {
            *o = T::from_f64(*x);
        }
        let get = |name: &str| -> Option<Tensor<T>> {
            let t = self.dump.get(name)?;
            let d: Vec<T> = t.data.to_f64().into_iter().map(T::from_f64).collect();
            Tensor::from_vec(&t.shape, d).ok()
        };
        let features = get(&format!("{p}/features"));
        let mut taps = Vec::new();
        if input.taps {
            for l in 1..=4 {
                if let Some(t) = get(&format!("{p}/net/layer{l}")) {
                    taps.push((format!("layer{l}"), t));
                }
            }
        }
        Ok(Prediction {
            outputs,
            features,
            taps,
        })
    }
}

/// The fixed geometry of a run: configuration, crop points, image size.
pub struct Geometry<T> {
    pub config: Config,
    /// Points used for crop boxes (release: the 2000-point subset).
    pub crop_points: Vec<Vec3<T>>,
    /// Full-image size `(H, W)`.
    pub image_size: (usize, usize),
}

impl<T: Real> Geometry<T> {
    /// DeepIM crop box and crop intrinsics for `(k, pose)` (SPEC 4.2-4.3).
    pub fn crop(&self, k: &Intrinsics<T>, pose: &Pose<T>) -> Result<(CropBox<T>, Intrinsics<T>)> {
        let (h, w) = self.image_size;
        let r = T::from_f64(self.config.crop_aspect_ratio(h, w));
        let cb = deepim_crop_box(
            k,
            pose,
            &self.crop_points,
            T::from_f64(self.config.lambda),
            r,
        )?;
        let kc = k_crop(k, &cb.crop_box, self.config.net_h, self.config.net_w)?;
        Ok((cb, kc))
    }
}

/// One iteration's record.
#[derive(Debug, Clone)]
pub struct IterationRecord<T> {
    pub stage: StageKind,
    pub pose_in: Pose<T>,
    pub k_in: Intrinsics<T>,
    pub box_crop: BBox<T>,
    pub k_crop_in: Intrinsics<T>,
    pub outputs: [T; 10],
    pub k_out: Intrinsics<T>,
    pub k_crop_out: Intrinsics<T>,
    pub pose_out: Pose<T>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunResult<T> {
    pub init_pose: Pose<T>,
    pub init_k: Intrinsics<T>,
    pub iterations: Vec<IterationRecord<T>>,
    /// Final `TCO`.
    pub pose: Pose<T>,
    /// Final K (the last iteration's `K_out`).
    pub k: Intrinsics<T>,
    pub dump: Dump,
}

/// The CPU features that select faer's SIMD kernels (and so the float32
/// network's summation order): dumps from machines with the same string are
/// expected to be bitwise identical.
pub fn cpu_features() -> String {
    #[allow(unused_mut)]
    let mut s = String::from(std::env::consts::ARCH);
    #[cfg(target_arch = "x86_64")]
    {
        for (name, on) in [
            ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
            ("avx2", std::arch::is_x86_feature_detected!("avx2")),
            ("fma", std::arch::is_x86_feature_detected!("fma")),
        ] {
            if on {
                s.push(' ');
                s.push_str(name);
            }
        }
    }
    s
}

/// `iterNN` (two digits at least, 1-based).
pub fn iter_prefix(index: usize) -> String {
    format!("iter{index:02}")
}

fn push_pose<T: Real + IntoDumpData>(d: &mut Dump, name: &str, p: &Pose<T>) {
    let m = p.to_matrix4();
    d.push(name, &[4, 4], m.iter().flatten().copied().collect());
}

fn push_k<T: Real + IntoDumpData>(d: &mut Dump, name: &str, k: &Intrinsics<T>) {
    let m = k.to_matrix();
    d.push(name, &[3, 3], m.iter().flatten().copied().collect());
}

fn push_box<T: Real + IntoDumpData>(d: &mut Dump, name: &str, b: &BBox<T>) {
    d.push(name, &[4], b.to_array().to_vec());
}

/// A configured render-and-compare run over one mesh.
pub struct Pipeline<T> {
    pub geometry: Geometry<T>,
    /// Points used by the initialisation (release: all mesh points).
    pub init_points: Vec<Vec3<T>>,
    pub renderer: Arc<Renderer>,
    pub dump_level: DumpLevel,
}

impl<T: Real + IntoDumpData> Pipeline<T> {
    /// A pipeline for `config` rendering with `renderer`; the points are the
    /// mesh vertices (SPEC 2): all of them for the paper profile's crop, and
    /// the release subset (`RandomState(0).choice(N, 2000)`) for the release
    /// profile's crop. Meshes with fewer than 2000 vertices use all of them
    /// (the released code asserts there).
    pub fn new(
        config: Config,
        renderer: Arc<Renderer>,
        image_size: (usize, usize),
    ) -> Result<Self> {
        let verts: Vec<Vec3<T>> = renderer
            .mesh()
            .vertices()
            .iter()
            .map(|v| v.map(T::from_f64))
            .collect();
        if verts.is_empty() {
            return Err(Error::invalid("mesh", "has no vertices"));
        }
        let crop_points = match config.profile {
            crate::Profile::Paper => verts.clone(),
            crate::Profile::Release => {
                let n = verts.len();
                crate::base::nprandom::release_point_subset(&verts, n, n.min(2000))?
            }
        };
        Ok(Pipeline {
            geometry: Geometry {
                config,
                crop_points,
                image_size,
            },
            init_points: verts,
            renderer,
            dump_level: DumpLevel::Images,
        })
    }

    /// The run's metadata recorded in the dump.
    fn meta(&self, d: &mut Dump) {
        let cfg = &self.geometry.config;
        d.meta.insert(
            "profile".into(),
            serde_json::to_value(cfg.profile).unwrap_or(Value::Null),
        );
        d.meta.insert(
            "config".into(),
            serde_json::to_value(cfg).unwrap_or(Value::Null),
        );
        d.meta
            .insert("dtype".into(), Value::String(T::DTYPE.into()));
        d.meta.insert("cpu".into(), Value::String(cpu_features()));
    }

    /// Run from `theta^0` (SPEC 4.1) for the configured iterations.
    pub fn run(
        &self,
        obs: &Observation<T>,
        predictor: &mut dyn Predictor<T>,
    ) -> Result<RunResult<T>> {
        let (h, w) = obs.size();
        if (h, w) != self.geometry.image_size || obs.image.shape()[0] != 3 {
            return Err(Error::shape(
                "observed image",
                format!(
                    "3 x {} x {}",
                    self.geometry.image_size.0, self.geometry.image_size.1
                ),
                format!("{:?}", obs.image.shape()),
            ));
        }
        obs.image.ensure_finite("observed image")?;
        let cfg = &self.geometry.config;
        let (pose0, k0) = initial_theta(cfg, &obs.bbox, &obs.k, (h, w), &self.init_points)?;
        self.run_from(obs, pose0, k0, predictor)
    }

    /// Run from a given `theta^0`.
    pub fn run_from(
        &self,
        obs: &Observation<T>,
        pose0: Pose<T>,
        k0: Intrinsics<T>,
        predictor: &mut dyn Predictor<T>,
    ) -> Result<RunResult<T>> {
        let cfg = &self.geometry.config;
        let (net_h, net_w) = (cfg.net_h, cfg.net_w);
        let mut d = Dump::new();
        self.meta(&mut d);
        push_pose(&mut d, "init/TCO", &pose0);
        push_k(&mut d, "init/K", &k0);
        let mut pose = pose0;
        let mut k = k0;
        let mut k_coarse: Option<Intrinsics<T>> = None;
        let mut records = Vec::new();
        let n_total = cfg.n_coarse + cfg.n_refiner;
        for it in 0..n_total {
            let index = it + 1;
            let p = iter_prefix(index);
            let stage = if it < cfg.n_coarse {
                StageKind::Coarse
            } else {
                StageKind::Refiner
            };
            let k_in = match (cfg.focal_propagation, stage, k_coarse) {
                (FocalPropagation::CoarseOnly, StageKind::Refiner, Some(kc)) => kc,
                _ => k,
            };
            push_pose(&mut d, &format!("{p}/TCO_in"), &pose);
            push_k(&mut d, &format!("{p}/K_in"), &k_in);
            let uv = project_points_robust(&k_in, &pose, &self.geometry.crop_points)?;
            d.push(
                &format!("{p}/points_uv"),
                &[uv.len(), 2],
                uv.iter().flatten().copied().collect(),
            );
            let (cb, k_crop_in) = self.geometry.crop(&k_in, &pose)?;
            push_box(&mut d, &format!("{p}/box_render"), &cb.render_box);
            push_box(&mut d, &format!("{p}/box_crop"), &cb.crop_box);
            push_k(&mut d, &format!("{p}/K_crop_in"), &k_crop_in);
            let crop = roi_align(&obs.image, &cb.crop_box, net_h, net_w, SAMPLING_RATIO)?;
            let render = self.renderer.render(&RenderParams {
                height: net_h,
                width: net_w,
                k: k_crop_in.cast(),
                pose: pose.cast(),
                offset: cfg.render_offset,
                supersample: 1,
            })?;
            let render_chw = render.rgb_chw::<T>();
            let plane = net_h * net_w;
            let mut input = Vec::with_capacity(6 * plane);
            input.extend_from_slice(crop.data());
            input.extend_from_slice(render_chw.data());
            let net_input = Tensor::from_vec(&[1, 6, net_h, net_w], input)?;
            if self.dump_level >= DumpLevel::Images {
                d.push_tensor(&format!("{p}/crop"), &crop);
                let mut chw = vec![0u8; 3 * plane];
                for (i, px) in render.rgb.chunks_exact(3).enumerate() {
                    for c in 0..3 {
                        chw[c * plane + i] = px[c];
                    }
                }
                d.push(&format!("{p}/render"), &[3, net_h, net_w], chw);
            }
            if self.dump_level >= DumpLevel::Full {
                d.push(
                    &format!("{p}/net_input"),
                    &[6, net_h, net_w],
                    net_input.data().to_vec(),
                );
            }
            let taps = self.dump_level >= DumpLevel::Full;
            let pred = predictor.predict(
                &self.geometry,
                &IterationInput {
                    stage,
                    index,
                    net_input: &net_input,
                    pose: &pose,
                    k_in: &k_in,
                    taps,
                },
            )?;
            crate::base::error::ensure_finite(&format!("{p}/outputs"), &pred.outputs)?;
            if taps {
                for (name, t) in &pred.taps {
                    // Batch of one: the dump drops the batch dimension.
                    let shape = match t.shape() {
                        [1, rest @ ..] => rest.to_vec(),
                        s => s.to_vec(),
                    };
                    d.push(&format!("{p}/net/{name}"), &shape, t.data().to_vec());
                }
            }
            if let Some(f) = &pred.features {
                d.push_tensor(&format!("{p}/features"), f);
            }
            d.push(&format!("{p}/outputs"), &[10], pred.outputs.to_vec());
            let out = NetOutput::from_array(pred.outputs);
            let k_out = update_focal(&k_in, out.vf)?;
            push_k(&mut d, &format!("{p}/K_out"), &k_out);
            let (cb_out, k_crop_out) = self.geometry.crop(&k_out, &pose)?;
            push_box(&mut d, &format!("{p}/box_crop_out"), &cb_out.crop_box);
            push_k(&mut d, &format!("{p}/K_crop_out"), &k_crop_out);
            let pose_out = update_pose(&pose, &out, &k_crop_out)?;
            push_pose(&mut d, &format!("{p}/TCO_out"), &pose_out);
            records.push(IterationRecord {
                stage,
                pose_in: pose,
                k_in,
                box_crop: cb.crop_box,
                k_crop_in,
                outputs: pred.outputs,
                k_out,
                k_crop_out,
                pose_out,
            });
            if stage == StageKind::Coarse {
                k_coarse = Some(k_out);
            }
            pose = pose_out;
            k = k_out;
        }
        push_pose(&mut d, "final/TCO", &pose);
        push_k(&mut d, "final/K", &k);
        Ok(RunResult {
            init_pose: pose0,
            init_k: k0,
            iterations: records,
            pose,
            k,
            dump: d,
        })
    }
}
