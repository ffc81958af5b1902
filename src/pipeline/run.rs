//! The loop itself (docs/spec.md 4): `theta^0`, then per iteration crop,
//! render, predict, update, with every intermediate written to the dump.

use std::sync::Arc;

use serde_json::Value;

use crate::base::config::{Config, FocalPropagation};
use crate::base::geometry::{project_points_robust, Vec3};
use crate::dump::names::{iter_name, DumpLevel, IterTensor, Name};
use crate::dump::{Dump, DumpWriter, IntoDumpData};
use crate::stages::crop::{crop_for_iteration, roi_align, CropBox};
use crate::stages::init::initial_theta;
use crate::stages::render::{RenderParams, Renderer};
use crate::stages::update::{update_focal, update_pose, NetOutput};
use crate::{BBox, Error, Intrinsics, Pose, Real, Result, Tensor};

use super::points::MeshPoints;
use super::predictors::{IterationInput, Predictor};
use super::results::{IterationRecord, RunResult};

/// roi_align sampling ratio of the released code (SPEC 4.3).
pub const SAMPLING_RATIO: usize = 4;

/// Which network an iteration uses.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StageKind {
    /// The coarse network (from `theta^0`).
    Coarse,
    /// The refiner network.
    Refiner,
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

/// The fixed geometry of a run: configuration, crop points, image size.
pub struct RunGeometry<T> {
    /// The run's configuration.
    pub config: Config,
    /// Points used for crop boxes (release: the 2000-point subset).
    pub crop_points: Vec<Vec3<T>>,
    /// Full-image size `(H, W)`.
    pub image_size: (usize, usize),
}

impl<T: Real> RunGeometry<T> {
    /// DeepIM crop box and crop intrinsics for `(k, pose)` (SPEC 4.2-4.3).
    pub fn crop(&self, k: &Intrinsics<T>, pose: &Pose<T>) -> Result<(CropBox<T>, Intrinsics<T>)> {
        crop_for_iteration(&self.config, k, pose, &self.crop_points, self.image_size)
    }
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

/// Where tensors go: the run's in-memory dump, a [`DumpWriter`] streaming
/// them to disk, both (`init/*`, `final/*` of a streamed run: the result
/// keeps them too), or nowhere ([`Pipeline::keep_dump`] false and no
/// writer: the loop then holds no per-iteration tensors at all).
struct Sink<'a> {
    mem: Option<&'a mut Dump>,
    stream: Option<&'a mut DumpWriter>,
}

impl Sink<'_> {
    fn on(&self) -> bool {
        self.mem.is_some() || self.stream.is_some()
    }

    fn push<E: IntoDumpData>(
        &mut self,
        name: &str,
        shape: &[usize],
        data: impl FnOnce() -> Vec<E>,
    ) {
        match (self.mem.as_deref_mut(), self.stream.as_deref_mut()) {
            (None, None) => {}
            (Some(d), None) => d.push(name, shape, data()),
            (None, Some(w)) => w.push(name, shape, data()),
            (Some(d), Some(w)) => {
                let v = data();
                d.push(name, shape, v.clone());
                w.push(name, shape, v);
            }
        }
    }

    fn pose<T: Real + IntoDumpData>(&mut self, name: Name, p: &Pose<T>) {
        let m = p.to_matrix4();
        self.push(&name.to_string(), &[4, 4], || {
            m.iter().flatten().copied().collect()
        });
    }

    fn k<T: Real + IntoDumpData>(&mut self, name: Name, k: &Intrinsics<T>) {
        let m = k.to_matrix();
        self.push(&name.to_string(), &[3, 3], || {
            m.iter().flatten().copied().collect()
        });
    }

    fn bbox<T: Real + IntoDumpData>(&mut self, name: Name, b: &BBox<T>) {
        self.push(&name.to_string(), &[4], || b.to_array().to_vec());
    }
}

/// The step of an iteration that failed ([`RunFailure::step`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Step {
    /// Projection, crop box, crop intrinsics and roi_align (4.2-4.3).
    Crop,
    /// The render at the crop intrinsics (4.4).
    Render,
    /// The predictor (network, oracle or replay).
    Predict,
    /// Focal and pose update (4.5).
    Update,
    /// Writing the iteration's tensors to a streamed dump
    /// ([`Pipeline::run_partial_streaming`]; e.g. a full disk).
    Dump,
}

impl Step {
    /// Lower-case name, as written in errors and the dump metadata.
    pub fn as_str(self) -> &'static str {
        match self {
            Step::Crop => "crop",
            Step::Render => "render",
            Step::Predict => "predict",
            Step::Update => "update",
            Step::Dump => "dump",
        }
    }
}

impl StageKind {
    /// `"coarse"` or `"refiner"`.
    pub fn as_str(self) -> &'static str {
        match self {
            StageKind::Coarse => "coarse",
            StageKind::Refiner => "refiner",
        }
    }
}

/// A run that stopped at an iteration: the error, where it happened and the
/// dump of everything computed before (docs/spec.md 9, "incomplete dumps").
#[derive(Debug)]
pub struct RunFailure {
    /// What failed.
    pub error: Error,
    /// 1-based iteration number over the whole run (0: before the loop).
    pub iteration: usize,
    /// Total iterations the run was configured for.
    pub iterations: usize,
    /// Coarse or refiner (`None` before the loop).
    pub stage: Option<StageKind>,
    /// The step of the iteration that failed (`None` before the loop).
    pub step: Option<Step>,
    /// The tensors up to the failure (those of the failing iteration that
    /// were computed included); its metadata has `incomplete` =
    /// `{"iteration", "iterations", "stage", "step", "error"}`.
    pub dump: Dump,
}

impl RunFailure {
    /// The error with the place of the failure in its message: `invalid
    /// iteration 2 of 16 (refiner, update): <error>`.
    pub fn located_error(&self) -> Error {
        match (self.stage, self.step) {
            (Some(stage), Some(step)) => Error::invalid(
                format!(
                    "iteration {} of {} ({}, {})",
                    self.iteration,
                    self.iterations,
                    stage.as_str(),
                    step.as_str()
                ),
                self.error.to_string(),
            ),
            _ => Error::invalid("initialisation (SPEC 4.1)", self.error.to_string()),
        }
    }
}

/// The crop stage of one iteration (docs/spec.md 4.2-4.3): projected
/// points, boxes, `K_crop` and the roi_align crop.
struct CropStage<T> {
    points_uv: Vec<[T; 2]>,
    crop_box: CropBox<T>,
    k_crop: Intrinsics<T>,
    crop: Tensor<T>,
}

/// The network input of one iteration ([`Pipeline::network_input`]).
pub struct NetworkInput<T> {
    /// The iteration's crop and render boxes.
    pub crop_box: CropBox<T>,
    /// `K_crop` of the input K.
    pub k_crop: Intrinsics<T>,
    /// `3 x H_net x W_net` crop of the observation.
    pub crop: Tensor<T>,
    /// The render at `K_crop`.
    pub render: crate::stages::render::RenderOutput,
    /// `1 x 6 x H_net x W_net`: crop RGB then render RGB.
    pub input: Tensor<T>,
}

/// The `1 x 6 x H x W` network input: the crop's 3 planes, then the
/// render's colour as `u8 / 255` planes (docs/spec.md 3).
fn stack_input<T: Real>(
    crop: &Tensor<T>,
    render: &crate::stages::render::RenderOutput,
) -> Result<Tensor<T>> {
    let (h, w) = (render.height, render.width);
    let render_chw = render.image.to_tensor::<T>();
    let mut input = Vec::with_capacity(6 * h * w);
    input.extend_from_slice(crop.data());
    input.extend_from_slice(render_chw.data());
    Tensor::from_vec(&[1, 6, h, w], input)
}

/// A configured render-and-compare run over one mesh.
pub struct Pipeline<T> {
    /// Configuration, crop points and image size.
    pub geometry: RunGeometry<T>,
    /// Points used by the initialisation (release: all mesh points).
    pub init_points: Vec<Vec3<T>>,
    /// The mesh's renderer.
    pub renderer: Arc<Renderer>,
    /// What the dump holds per iteration (when [`Pipeline::keep_dump`]).
    pub dump_level: DumpLevel,
    /// Record the iterations' tensors (default true). False: the result's
    /// dump holds only the metadata, `init/*` and `final/*`, and the loop
    /// keeps no per-iteration tensors (memory independent of the count).
    pub keep_dump: bool,
}

impl<T: Real + IntoDumpData> Pipeline<T> {
    /// A pipeline for `config` rendering with `renderer`, its points taken
    /// from the renderer's mesh by the configuration's switches
    /// ([`MeshPoints::from_vertices`]). Configurations asking for
    /// release-trimesh points need the OBJ file: use
    /// [`Pipeline::with_points`] with [`MeshPoints::for_run`].
    pub fn new(
        config: Config,
        renderer: Arc<Renderer>,
        image_size: (usize, usize),
    ) -> Result<Self> {
        if config.mesh_points == crate::base::config::MeshPointsSource::ReleaseTrimesh {
            return Err(Error::invalid(
                "mesh points",
                "the configuration asks for release-trimesh points, which are read from the OBJ \
                 file: build the pipeline with Pipeline::with_points(MeshPoints::for_run(..)), or \
                 set mesh_points to mesh_vertices",
            ));
        }
        let points = MeshPoints::from_vertices(&config, renderer.mesh().vertices())?;
        Self::with_points(config, renderer, image_size, points)
    }

    /// A pipeline with explicit points (docs/spec.md 2).
    pub fn with_points(
        config: Config,
        renderer: Arc<Renderer>,
        image_size: (usize, usize),
        points: MeshPoints<T>,
    ) -> Result<Self> {
        if points.init.is_empty() || points.crop.is_empty() {
            return Err(Error::invalid("mesh points", "empty point set"));
        }
        Ok(Pipeline {
            geometry: RunGeometry {
                config,
                crop_points: points.crop,
                image_size,
            },
            init_points: points.init,
            renderer,
            dump_level: DumpLevel::Images,
            keep_dump: true,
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
        self.run_partial(obs, predictor).map_err(|f| f.error)
    }

    /// [`Pipeline::run`], but a failure keeps the dump of the iterations
    /// done so far and says where it happened ([`RunFailure`]).
    pub fn run_partial(
        &self,
        obs: &Observation<T>,
        predictor: &mut dyn Predictor<T>,
    ) -> std::result::Result<RunResult<T>, Box<RunFailure>> {
        self.run_partial_inner(obs, predictor, None)
    }

    /// [`Pipeline::run_partial`] with the dump streamed to `out` as the run
    /// goes, whatever [`Pipeline::keep_dump`] says: memory does not grow
    /// with the iteration count. The result's (or the failure's) dump then
    /// holds the metadata, `init/*` and `final/*` only; finish `out` with
    /// its metadata (`out.finish(&result.dump.meta)`, also after a
    /// failure: the partial dump, marked incomplete) to get the bytes
    /// [`Pipeline::run_partial`]'s dump would write. A failed write to `out`
    /// stops the run at that iteration with [`Step::Dump`].
    pub fn run_partial_streaming(
        &self,
        obs: &Observation<T>,
        predictor: &mut dyn Predictor<T>,
        out: &mut DumpWriter,
    ) -> std::result::Result<RunResult<T>, Box<RunFailure>> {
        self.run_partial_inner(obs, predictor, Some(out))
    }

    fn run_partial_inner(
        &self,
        obs: &Observation<T>,
        predictor: &mut dyn Predictor<T>,
        stream: Option<&mut DumpWriter>,
    ) -> std::result::Result<RunResult<T>, Box<RunFailure>> {
        let before_loop = |error: Error| {
            let mut dump = Dump::new();
            self.meta(&mut dump);
            Box::new(RunFailure {
                error,
                iteration: 0,
                iterations: self.iterations(),
                stage: None,
                step: None,
                dump,
            })
        };
        let (h, w) = obs.size();
        if (h, w) != self.geometry.image_size || obs.image.shape()[0] != 3 {
            return Err(before_loop(Error::shape(
                "observed image",
                format!(
                    "3 x {} x {}",
                    self.geometry.image_size.0, self.geometry.image_size.1
                ),
                format!("{:?}", obs.image.shape()),
            )));
        }
        obs.image
            .ensure_finite("observed image")
            .map_err(before_loop)?;
        let cfg = &self.geometry.config;
        let (pose0, k0) = initial_theta(cfg, &obs.bbox, &obs.k, (h, w), &self.init_points)
            .map_err(before_loop)?;
        self.run_from_inner(obs, pose0, k0, predictor, stream)
    }

    /// Total iterations (coarse + refiner) of the configuration.
    pub fn iterations(&self) -> usize {
        let cfg = &self.geometry.config;
        cfg.n_coarse + cfg.n_refiner
    }

    /// Run from a given `theta^0`.
    pub fn run_from(
        &self,
        obs: &Observation<T>,
        pose0: Pose<T>,
        k0: Intrinsics<T>,
        predictor: &mut dyn Predictor<T>,
    ) -> Result<RunResult<T>> {
        self.run_from_partial(obs, pose0, k0, predictor)
            .map_err(|f| f.error)
    }

    /// [`Pipeline::run_from`] keeping the partial dump on failure.
    pub fn run_from_partial(
        &self,
        obs: &Observation<T>,
        pose0: Pose<T>,
        k0: Intrinsics<T>,
        predictor: &mut dyn Predictor<T>,
    ) -> std::result::Result<RunResult<T>, Box<RunFailure>> {
        self.run_from_inner(obs, pose0, k0, predictor, None)
    }

    fn run_from_inner(
        &self,
        obs: &Observation<T>,
        pose0: Pose<T>,
        k0: Intrinsics<T>,
        predictor: &mut dyn Predictor<T>,
        mut stream: Option<&mut DumpWriter>,
    ) -> std::result::Result<RunResult<T>, Box<RunFailure>> {
        let cfg = &self.geometry.config;
        let total = self.iterations();
        let mut d = Dump::new();
        self.meta(&mut d);
        // Per-iteration tensors: to the writer when there is one, else to
        // the in-memory dump when it is kept.
        let keep = self.keep_dump && stream.is_none();
        {
            let mut sink = Sink {
                mem: if keep { Some(&mut d) } else { None },
                stream: stream.as_deref_mut(),
            };
            // The points this run used (docs/spec.md 2), so that a port with
            // another loader can be compared from the start.
            for (name, pts) in [
                (Name::InitPoints, &self.init_points),
                (Name::CropPoints, &self.geometry.crop_points),
            ] {
                sink.push(&name.to_string(), &[pts.len(), 3], || {
                    pts.iter().flatten().copied().collect()
                });
            }
        }
        {
            let mut sink = Sink {
                mem: Some(&mut d),
                stream: stream.as_deref_mut(),
            };
            sink.pose(Name::InitTco, &pose0);
            sink.k(Name::InitK, &k0);
        }
        let mut pose = pose0;
        let mut k = k0;
        let mut k_coarse: Option<Intrinsics<T>> = None;
        let mut records = Vec::with_capacity(total);
        for it in 0..total {
            let stage = if it < cfg.n_coarse {
                StageKind::Coarse
            } else {
                StageKind::Refiner
            };
            // Release: the refiner crops and renders with the coarse K.
            let k_in = match (cfg.focal_propagation, stage, k_coarse) {
                (FocalPropagation::CoarseOnly, StageKind::Refiner, Some(kc)) => kc,
                _ => k,
            };
            let sink = Sink {
                mem: if keep { Some(&mut d) } else { None },
                stream: stream.as_deref_mut(),
            };
            let done = self.iteration(obs, it + 1, stage, pose, k_in, predictor, sink);
            // A tensor that could not be written stops the run here.
            let done = match stream.as_deref_mut().and_then(DumpWriter::take_error) {
                Some(e) => Err((Step::Dump, e)),
                None => done,
            };
            let rec = match done {
                Ok(rec) => rec,
                Err((step, error)) => {
                    d.meta.insert(
                        "incomplete".into(),
                        serde_json::json!({
                            "iteration": it + 1,
                            "iterations": total,
                            "stage": stage.as_str(),
                            "step": step.as_str(),
                            "error": error.to_string(),
                        }),
                    );
                    return Err(Box::new(RunFailure {
                        error,
                        iteration: it + 1,
                        iterations: total,
                        stage: Some(stage),
                        step: Some(step),
                        dump: d,
                    }));
                }
            };
            if stage == StageKind::Coarse {
                k_coarse = Some(rec.k_out);
            }
            pose = rec.pose_out;
            k = rec.k_out;
            // A record is ~100 numbers: kept for every run.
            records.push(rec);
        }
        {
            let mut sink = Sink {
                mem: Some(&mut d),
                stream,
            };
            sink.pose(Name::FinalTco, &pose);
            sink.k(Name::FinalK, &k);
        }
        Ok(RunResult {
            init_pose: pose0,
            init_k: k0,
            iterations: records,
            pose,
            k,
            dump: d,
        })
    }

    /// The network input of one iteration at `(k_in, pose)` (docs/spec.md
    /// 4.2-4.4), exactly as the loop builds it: crop box, `K_crop`, the
    /// roi_align crop of the observation, the render at `K_crop` and their
    /// `1 x 6 x H x W` stack. Used to write training inputs
    /// ([`crate::synth::training`]).
    pub fn network_input(
        &self,
        obs: &Observation<T>,
        k_in: &Intrinsics<T>,
        pose: &Pose<T>,
    ) -> Result<NetworkInput<T>> {
        let c = self.crop_stage(obs, k_in, pose)?;
        let render = self.render_stage(&c.k_crop, pose)?;
        let input = stack_input(&c.crop, &render)?;
        Ok(NetworkInput {
            crop_box: c.crop_box,
            k_crop: c.k_crop,
            crop: c.crop,
            render,
            input,
        })
    }

    /// Crop (docs/spec.md 4.2-4.3) for `(k_in, pose)`.
    fn crop_stage(
        &self,
        obs: &Observation<T>,
        k_in: &Intrinsics<T>,
        pose: &Pose<T>,
    ) -> Result<CropStage<T>> {
        let (points_uv, crop_box, k_crop) = self.crop_geometry(k_in, pose)?;
        let crop = self.roi_crop(obs, &crop_box)?;
        Ok(CropStage {
            points_uv,
            crop_box,
            k_crop,
            crop,
        })
    }

    /// The crop's geometry (docs/spec.md 4.2): the projected points, the
    /// crop box and `K_crop`.
    #[allow(clippy::type_complexity)]
    fn crop_geometry(
        &self,
        k_in: &Intrinsics<T>,
        pose: &Pose<T>,
    ) -> Result<(Vec<[T; 2]>, CropBox<T>, Intrinsics<T>)> {
        let points_uv = project_points_robust(k_in, pose, &self.geometry.crop_points)?;
        let (crop_box, k_crop) = self.geometry.crop(k_in, pose)?;
        Ok((points_uv, crop_box, k_crop))
    }

    /// The roi_align crop of the observation (docs/spec.md 4.3).
    fn roi_crop(&self, obs: &Observation<T>, crop_box: &CropBox<T>) -> Result<Tensor<T>> {
        let cfg = &self.geometry.config;
        roi_align(
            &obs.image,
            &crop_box.crop_box,
            cfg.net_h,
            cfg.net_w,
            SAMPLING_RATIO,
        )
    }

    /// Render (docs/spec.md 4.4) at the crop intrinsics.
    fn render_stage(
        &self,
        k_crop: &Intrinsics<T>,
        pose: &Pose<T>,
    ) -> Result<crate::stages::render::RenderOutput> {
        let cfg = &self.geometry.config;
        self.renderer.render(&RenderParams {
            height: cfg.net_h,
            width: cfg.net_w,
            k: k_crop.cast(),
            pose: pose.cast(),
            offset: cfg.render_offset,
            supersample: 1,
        })
    }

    /// One iteration: crop, render, predict, update; its tensors go to
    /// `sink`. An error comes with the step that failed.
    #[allow(clippy::too_many_arguments)]
    fn iteration(
        &self,
        obs: &Observation<T>,
        index: usize,
        stage: StageKind,
        pose: Pose<T>,
        k_in: Intrinsics<T>,
        predictor: &mut dyn Predictor<T>,
        mut d: Sink<'_>,
    ) -> std::result::Result<IterationRecord<T>, (Step, Error)> {
        let cfg = &self.geometry.config;
        let (net_h, net_w) = (cfg.net_h, cfg.net_w);
        let n = |t: IterTensor| Name::Iter(index, t);
        d.pose(n(IterTensor::TcoIn), &pose);
        d.k(n(IterTensor::KIn), &k_in);
        // The crop's geometry first; then the roi_align crop and the render
        // (which needs only `K_crop`) side by side. Errors are reported as
        // in sequence: the crop's first, then the render's.
        let (points_uv, crop_box, k_crop) = self
            .crop_geometry(&k_in, &pose)
            .map_err(|e| (Step::Crop, e))?;
        let (crop, render) = rayon::join(
            || self.roi_crop(obs, &crop_box),
            || self.render_stage(&k_crop, &pose),
        );
        let c = CropStage {
            points_uv,
            crop_box,
            k_crop,
            crop: crop.map_err(|e| (Step::Crop, e))?,
        };
        d.push(
            &iter_name(index, IterTensor::PointsUv),
            &[c.points_uv.len(), 2],
            || c.points_uv.iter().flatten().copied().collect(),
        );
        d.bbox(n(IterTensor::BoxRender), &c.crop_box.render_box);
        d.bbox(n(IterTensor::BoxCrop), &c.crop_box.crop_box);
        d.k(n(IterTensor::KCropIn), &c.k_crop);
        let render = render.map_err(|e| (Step::Render, e))?;
        let net_input = stack_input(&c.crop, &render).map_err(|e| (Step::Render, e))?;
        if self.dump_level >= DumpLevel::Images {
            d.push(&iter_name(index, IterTensor::Crop), c.crop.shape(), || {
                c.crop.data().to_vec()
            });
            d.push(
                &iter_name(index, IterTensor::Render),
                &[3, net_h, net_w],
                || render.image.to_planes(),
            );
        }
        if self.dump_level >= DumpLevel::Full {
            d.push(
                &iter_name(index, IterTensor::NetInput),
                &[6, net_h, net_w],
                || net_input.data().to_vec(),
            );
        }
        let taps = d.on() && self.dump_level >= DumpLevel::Full;
        let pred = predictor
            .predict(
                &self.geometry,
                &IterationInput {
                    stage,
                    index,
                    net_input: &net_input,
                    pose: &pose,
                    k_in: &k_in,
                    taps,
                },
            )
            .map_err(|e| (Step::Predict, e))?;
        if taps {
            for (name, t) in &pred.taps {
                // Batch of one: the dump drops the batch dimension.
                let shape = match t.shape() {
                    [1, rest @ ..] => rest.to_vec(),
                    s => s.to_vec(),
                };
                let layer = name
                    .strip_prefix("layer")
                    .and_then(|l| l.parse::<u8>().ok());
                let key = match layer {
                    Some(l) => iter_name(index, IterTensor::Layer(l)),
                    None => format!("iter{index:02}/net/{name}"),
                };
                d.push(&key, &shape, || t.data().to_vec());
            }
        }
        if let Some(f) = &pred.features {
            d.push(&iter_name(index, IterTensor::Features), f.shape(), || {
                f.data().to_vec()
            });
        }
        // The outputs go to the dump before they are checked: a non-finite
        // output is then visible in the partial dump.
        d.push(&iter_name(index, IterTensor::Outputs), &[10], || {
            pred.outputs.to_vec()
        });
        crate::base::error::ensure_finite(&iter_name(index, IterTensor::Outputs), &pred.outputs)
            .map_err(|e| (Step::Predict, e))?;
        // Update (docs/spec.md 4.5): focal first, then the pose with the
        // crop intrinsics of the updated K.
        let update = |d: &mut Sink<'_>| -> Result<(Intrinsics<T>, Intrinsics<T>, Pose<T>)> {
            let out = NetOutput::from_array(pred.outputs);
            let k_out = update_focal(&k_in, out.vf)?;
            d.k(n(IterTensor::KOut), &k_out);
            let (cb_out, k_crop_out) = self.geometry.crop(&k_out, &pose)?;
            d.bbox(n(IterTensor::BoxCropOut), &cb_out.crop_box);
            d.k(n(IterTensor::KCropOut), &k_crop_out);
            let pose_out = update_pose(&pose, &out, &k_crop_out)?;
            d.pose(n(IterTensor::TcoOut), &pose_out);
            // The next crop would fail on it, and after the last iteration
            // it would be printed as the estimate: stop here.
            if !(pose_out.t[2] > T::zero()) {
                return Err(Error::invalid(
                    "pose update",
                    format!(
                        "TCO_out has depth z = {} (vz = {}): the predicted update puts the \
                         object behind the camera",
                        pose_out.t[2], out.v[2]
                    ),
                ));
            }
            Ok((k_out, k_crop_out, pose_out))
        };
        let (k_out, k_crop_out, pose_out) = update(&mut d).map_err(|e| (Step::Update, e))?;
        Ok(IterationRecord {
            stage,
            pose_in: pose,
            k_in,
            box_crop: c.crop_box.crop_box,
            k_crop_in: c.k_crop,
            outputs: pred.outputs,
            k_out,
            k_crop_out,
            pose_out,
        })
    }
}
