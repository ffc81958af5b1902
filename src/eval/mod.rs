//! Dataset evaluation (SPEC 7; paper Table 2 and supplementary Table 5):
//! score a predictions file or run the pipeline over a dataset, write the
//! per-image errors and the aggregate table, merge shard outputs.
//!
//! Choices (following the released `scripts/run_pose_evaluation.py`):
//!
//! - Per-image errors are [`crate::eval::metrics::image_errors`] in f64, with the
//!   points = all vertices of the GT mesh, `d_img` the diagonal of the image
//!   the GT K refers to, and `Acc_D` from the IoU of the predicted box
//!   (predictions file: its `box`; pipeline run: the detection box fed to the
//!   pipeline, as the released code scores its detector's box).
//! - Aggregates: numpy medians and shares ([`crate::eval::metrics::aggregate`]).
//!   Table scalings (the paper's column headers): `MedErr_R` in degrees
//!   (`x 180/pi`, "·1"), `MedErr_t`, `MedErr_Rt`, `MedErr_f` times 10,
//!   `MedErr_P` times 100, accuracies in percent.
//! - Rows: one per class (order of first appearance in the dataset), then
//!   `all` (pooled over every scored image) and, with more than one class,
//!   `mean` (unweighted mean of the class rows' scaled values).
//! - Predictions file: JSON lines `{"id": .., "TCO": 4x4, "K": 3x3,
//!   "box": [x1, y1, x2, y2]}` in the frame of the dataset's annotation (the
//!   sample's `image_size`); blank lines are skipped.
//! - Per-image results carry the sample's index in the full dataset, so a
//!   merge of shard outputs ([`merge_shards`]) sorts them back into dataset
//!   order and recomputes exactly the single-run table (errors are stored
//!   with Rust's shortest round-trip float formatting).
//! - Images run in parallel (rayon, one image per task), results collected
//!   in dataset order: identical bits for any thread count. A failing image
//!   is recorded with its id and reason; the others go on.

pub mod datasets;
pub mod meshes;
pub mod metrics;
pub mod plots;

use std::collections::HashMap;
use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::Arc;

use rayon::prelude::*;
use serde_json::{json, Value};

use crate::base::geometry::Vec3;
use crate::base::nprandom::RandomState;
use crate::dump::IntoDumpData;
use crate::eval::datasets::{Dataset, Sample};
use crate::eval::metrics::{aggregate, image_errors, Aggregates, EvalCase, PoseErrors};
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::pipeline::{
    DumpLevel, IterationInput, Observation, OraclePredictor, Pipeline, Prediction, Predictor,
    RunGeometry,
};
use crate::stages::render::Renderer;
use crate::{BBox, Config, Error, Intrinsics, Pose, Real, Result};

/// One line of a predictions file.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionEntry {
    /// Image id (the dataset sample's `id`).
    pub id: String,
    /// Predicted object-to-camera pose.
    pub pose: Pose<f64>,
    /// Predicted intrinsics.
    pub k: Intrinsics<f64>,
    /// Predicted (detection) box.
    pub bbox: BBox<f64>,
}

use crate::io::json::json_matrix;

/// Parse a predictions file's text (`file` names it in errors). Errors:
/// malformed JSON, a missing or mistyped key, a non-finite number, a
/// duplicate id, no entries; each names the file, the line and the id.
pub fn parse_predictions(text: &str, file: &str) -> Result<Vec<PredictionEntry>> {
    let mut out = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let v: Value = serde_json::from_str(line)
            .map_err(|e| Error::format(file, format!("line {ln}: malformed JSON: {e}")))?;
        let id = v
            .get("id")
            .ok_or_else(|| Error::Missing {
                what: format!("{file} line {ln} key 'id'"),
            })?
            .as_str()
            .ok_or_else(|| {
                Error::invalid(format!("{file} line {ln} key 'id'"), "expected a string")
            })?
            .to_string();
        let at = |key: &str| format!("{file} line {ln} ({id}) key '{key}'");
        let get = |key: &str| -> Result<&Value> {
            v.get(key).ok_or_else(|| Error::Missing { what: at(key) })
        };
        let t = json_matrix(get("TCO")?, 4, 4, &at("TCO"))?;
        let r = [
            [t[0][0], t[0][1], t[0][2]],
            [t[1][0], t[1][1], t[1][2]],
            [t[2][0], t[2][1], t[2][2]],
        ];
        if t[3] != [0.0, 0.0, 0.0, 1.0] {
            return Err(Error::invalid(at("TCO"), "last row must be [0, 0, 0, 1]"));
        }
        let km = json_matrix(get("K")?, 3, 3, &at("K"))?;
        if km[2] != [0.0, 0.0, 1.0] || km[0][1] != 0.0 || km[1][0] != 0.0 {
            return Err(Error::invalid(
                at("K"),
                "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
            ));
        }
        let k = Intrinsics::new(km[0][0], km[1][1], km[0][2], km[1][2]);
        let b = json_matrix(&Value::Array(vec![get("box")?.clone()]), 1, 4, &at("box"))?;
        let b = &b[0];
        if let Some(prev) = seen.insert(id.clone(), ln) {
            return Err(Error::invalid(
                format!("{file} line {ln} key 'id'"),
                format!("duplicate id '{id}' (first on line {prev})"),
            ));
        }
        out.push(PredictionEntry {
            id,
            pose: Pose::new(r, [t[0][3], t[1][3], t[2][3]]),
            k,
            bbox: BBox::new(b[0], b[1], b[2], b[3]),
        });
    }
    if out.is_empty() {
        return Err(Error::format(file, "no predictions (empty file)"));
    }
    Ok(out)
}

/// Read a predictions file (JSON lines, see [`parse_predictions`]).
pub fn read_predictions(path: &Path) -> Result<Vec<PredictionEntry>> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    parse_predictions(&text, &path.display().to_string())
}

/// One prediction as a JSON line (the format [`parse_predictions`] reads,
/// floats in shortest round-trip form).
pub fn prediction_line(p: &PredictionEntry) -> String {
    let m = p.pose.to_matrix4();
    let k = p.k.to_matrix();
    json!({
        "id": p.id,
        "TCO": m,
        "K": k,
        "box": p.bbox.to_array(),
    })
    .to_string()
}

/// Where a sample's mesh file is.
#[derive(Debug, Clone, PartialEq)]
pub enum MeshLocator {
    /// Pix3D layout under the dataset root:
    /// `root/model/<category>/<name>/model.obj`, `name` = the mesh id
    /// without its `_<CATEGORY>` suffix.
    Pix3d,
    /// A directory holding `<mesh_id>.obj` or `<mesh_id>/model.obj`.
    Dir(PathBuf),
}

impl MeshLocator {
    /// The mesh file of `sample` in a dataset rooted at `root`.
    pub fn path(&self, root: &Path, sample: &Sample) -> PathBuf {
        match self {
            MeshLocator::Pix3d => {
                let suffix = format!("_{}", sample.category.to_ascii_uppercase());
                let name = sample
                    .mesh_id
                    .strip_suffix(&suffix)
                    .unwrap_or(&sample.mesh_id);
                root.join("model")
                    .join(&sample.category)
                    .join(name)
                    .join("model.obj")
            }
            MeshLocator::Dir(d) => {
                let flat = d.join(format!("{}.obj", sample.mesh_id));
                if flat.exists() {
                    flat
                } else {
                    d.join(&sample.mesh_id).join("model.obj")
                }
            }
        }
    }
}

/// Meshes of a dataset, loaded once per mesh id; a mesh that fails to load
/// keeps its error (the images using it fail with that reason).
pub struct MeshCache {
    meshes: HashMap<String, std::result::Result<Arc<Mesh>, String>>,
}

impl MeshCache {
    /// Load every mesh `samples` use (in parallel over distinct meshes).
    pub fn load(root: &Path, samples: &[Sample], locator: &MeshLocator) -> MeshCache {
        let mut ids: Vec<(String, PathBuf)> = Vec::new();
        let mut seen = std::collections::HashSet::new();
        for s in samples {
            if seen.insert(s.mesh_id.clone()) {
                ids.push((s.mesh_id.clone(), locator.path(root, s)));
            }
        }
        let opts = LoadOptions {
            texture_fallback_to_kd: true,
            ..LoadOptions::default()
        };
        let loaded: Vec<_> = ids
            .par_iter()
            .map(|(id, p)| {
                let m = if p.exists() {
                    Mesh::load_obj(p, &opts)
                        .map(Arc::new)
                        .map_err(|e| format!("mesh '{id}': {e}"))
                } else {
                    Err(format!("mesh '{id}': missing file {}", p.display()))
                };
                (id.clone(), m)
            })
            .collect();
        MeshCache {
            meshes: loaded.into_iter().collect(),
        }
    }

    /// From already loaded meshes.
    pub fn from_meshes(meshes: Vec<(String, Arc<Mesh>)>) -> MeshCache {
        MeshCache {
            meshes: meshes.into_iter().map(|(k, v)| (k, Ok(v))).collect(),
        }
    }

    /// The mesh of `id`, or the reason it is unavailable.
    pub fn get(&self, id: &str) -> std::result::Result<Arc<Mesh>, String> {
        match self.meshes.get(id) {
            Some(r) => r.clone(),
            None => Err(format!("mesh '{id}': not loaded")),
        }
    }
}

/// Errors of one scored image.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageResult {
    /// Index of the sample in the full (unsharded) dataset.
    pub index: usize,
    /// Sample id.
    pub id: String,
    /// Class.
    pub category: String,
    /// Errors of the final estimate.
    pub errors: PoseErrors<f64>,
    /// Errors after each pipeline iteration (empty when scoring a file).
    pub per_iteration: Vec<PoseErrors<f64>>,
}

/// An image that could not be scored.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageFailure {
    /// Index of the sample in the full dataset.
    pub index: usize,
    /// Sample id.
    pub id: String,
    /// What went wrong.
    pub reason: String,
}

/// What an evaluation produced: successes and failures in dataset order.
#[derive(Debug, Clone, PartialEq)]
pub struct EvalResults {
    /// Dataset name.
    pub dataset: String,
    /// Scored images.
    pub images: Vec<ImageResult>,
    /// Failed images.
    pub failures: Vec<ImageFailure>,
}

/// Indices of a dataset's samples in the full dataset for shard `k/n`
/// (the same rule as [`Dataset::shard`]): `i` with `i % n == k`.
pub fn shard_indices(len: usize, shard: Option<(usize, usize)>) -> Result<Vec<usize>> {
    match shard {
        None => Ok((0..len).collect()),
        Some((k, n)) => {
            if n == 0 || k >= n {
                return Err(Error::invalid(
                    "--shard",
                    format!("{k}/{n}: need N > 0 and 0 <= K < N"),
                ));
            }
            Ok((0..len).filter(|i| i % n == k).collect())
        }
    }
}

/// Parse `K/N` (0-based shard `K` of `N`).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || Error::invalid("--shard", format!("'{s}': expected K/N with 0 <= K < N"));
    let (a, b) = s.split_once('/').ok_or_else(bad)?;
    let k: usize = a.trim().parse().map_err(|_| bad())?;
    let n: usize = b.trim().parse().map_err(|_| bad())?;
    if n == 0 || k >= n {
        return Err(bad());
    }
    Ok((k, n))
}

fn check_nonempty(ds: &Dataset) -> Result<()> {
    if ds.samples.is_empty() {
        return Err(Error::invalid(
            format!("dataset '{}'", ds.name),
            format!("is empty (root {})", ds.root.display()),
        ));
    }
    Ok(())
}

/// A tiny progress line on stderr (only when stderr is a terminal and
/// `enabled`); it never touches results.
pub struct Progress {
    total: usize,
    done: AtomicUsize,
    show: bool,
    label: String,
}

impl Progress {
    /// A progress counter over `total` items.
    pub fn new(label: &str, total: usize, enabled: bool) -> Progress {
        Progress {
            total,
            done: AtomicUsize::new(0),
            show: enabled && std::io::stderr().is_terminal(),
            label: label.to_string(),
        }
    }

    /// Count one finished item.
    pub fn tick(&self) {
        let d = self.done.fetch_add(1, Ordering::Relaxed) + 1;
        if self.show {
            let w = 30;
            let f = if self.total == 0 {
                w
            } else {
                d * w / self.total
            };
            eprint!(
                "\r{} [{}{}] {d}/{}",
                self.label,
                "#".repeat(f),
                "-".repeat(w - f),
                self.total
            );
            if d == self.total {
                eprintln!();
            }
        }
    }
}

/// Score `preds` against the samples of `ds` selected by `shard`. Every
/// prediction id must be a sample of `ds` (else an error naming it); a
/// selected sample without a prediction or whose mesh is missing is a
/// failure. Errors on an empty dataset.
pub fn score_predictions(
    ds: &Dataset,
    preds: &[PredictionEntry],
    meshes: &MeshCache,
    shard: Option<(usize, usize)>,
    progress: bool,
) -> Result<EvalResults> {
    check_nonempty(ds)?;
    let ids: HashMap<&str, usize> = ds
        .samples
        .iter()
        .enumerate()
        .map(|(i, s)| (s.id.as_str(), i))
        .collect();
    let mut by_index: HashMap<usize, &PredictionEntry> = HashMap::new();
    for p in preds {
        match ids.get(p.id.as_str()) {
            Some(&i) => {
                by_index.insert(i, p);
            }
            None => {
                return Err(Error::invalid(
                    format!("prediction id '{}'", p.id),
                    format!("is not an image of dataset '{}'", ds.name),
                ))
            }
        }
    }
    let sel = shard_indices(ds.samples.len(), shard)?;
    let bar = Progress::new("eval", sel.len(), progress);
    let out: Vec<std::result::Result<ImageResult, ImageFailure>> = sel
        .par_iter()
        .map(|&i| {
            let s = &ds.samples[i];
            let fail = |reason: String| ImageFailure {
                index: i,
                id: s.id.clone(),
                reason,
            };
            let r = (|| {
                let p = by_index
                    .get(&i)
                    .ok_or_else(|| fail("no prediction for this id".into()))?;
                let mesh = meshes.get(&s.mesh_id).map_err(fail)?;
                let e = image_errors(&EvalCase {
                    pose_gt: s.pose,
                    k_gt: s.k,
                    pose_pred: p.pose,
                    k_pred: p.k,
                    points: mesh.vertices(),
                    box_gt: s.bbox,
                    box_pred: p.bbox,
                    img_hw: s.image_size,
                })
                .map_err(|e| fail(e.to_string()))?;
                Ok(ImageResult {
                    index: i,
                    id: s.id.clone(),
                    category: s.category.clone(),
                    errors: e,
                    per_iteration: Vec::new(),
                })
            })();
            bar.tick();
            r
        })
        .collect();
    Ok(split_results(&ds.name, out))
}

fn split_results(
    name: &str,
    out: Vec<std::result::Result<ImageResult, ImageFailure>>,
) -> EvalResults {
    let mut images = Vec::new();
    let mut failures = Vec::new();
    for r in out {
        match r {
            Ok(x) => images.push(x),
            Err(f) => failures.push(f),
        }
    }
    EvalResults {
        dataset: name.to_string(),
        images,
        failures,
    }
}

/// The oracle's inverse update perturbed by seeded Gaussian noise: each of
/// the 10 outputs gets `sigma * N(0, 1)` (Box-Muller on numpy's
/// `RandomState` uniforms, seeded per image), so the loop lands near, not
/// on, the target: a non-trivial table from a known answer.
pub struct NoisyPredictor<T> {
    /// The exact predictor.
    pub oracle: OraclePredictor<T>,
    /// Noise standard deviation.
    pub sigma: f64,
    rng: RandomState,
}

impl<T: Real> NoisyPredictor<T> {
    /// Noise for image `index` of a run seeded with `seed`.
    pub fn new(oracle: OraclePredictor<T>, sigma: f64, seed: u64, index: usize) -> Self {
        // Mix seed and index into a 32-bit RandomState seed (SplitMix64
        // finaliser), so images are independent of the processing order.
        let z = crate::base::rng::mix64(
            seed ^ (index as u64).wrapping_mul(crate::base::rng::GOLDEN_GAMMA),
        );
        NoisyPredictor {
            oracle,
            sigma,
            rng: RandomState::new((z >> 32) as u32),
        }
    }

    fn normal(&mut self) -> f64 {
        let u = |r: &mut RandomState| (r.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        let u1 = 1.0 - u(&mut self.rng);
        let u2 = u(&mut self.rng);
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)
    }
}

impl<T: Real> Predictor<T> for NoisyPredictor<T> {
    fn predict(
        &mut self,
        geo: &RunGeometry<T>,
        input: &IterationInput<T>,
    ) -> Result<Prediction<T>> {
        let mut p = self.oracle.predict(geo, input)?;
        for o in p.outputs.iter_mut() {
            *o += T::from_f64(self.sigma * self.normal());
        }
        Ok(p)
    }
}

/// Which predictor a pipeline evaluation uses.
pub enum PredictorChoice<T> {
    /// [`OraclePredictor`] towards the GT (errors ~0).
    Oracle,
    /// [`NoisyPredictor`] with this noise std and seed.
    Noisy {
        /// Noise standard deviation of each output.
        sigma: f64,
        /// Seed of the run.
        seed: u64,
    },
    /// A predictor made per image by the caller (e.g. the networks).
    Custom(Arc<dyn Fn() -> Box<dyn Predictor<T>> + Send + Sync>),
}

/// Options of [`run_dataset`].
pub struct RunOptions<T> {
    /// Pipeline configuration (profile, iterations, network input size).
    pub config: Config,
    /// The predictor.
    pub predictor: PredictorChoice<T>,
    /// Shard `K/N` of the dataset, or all of it.
    pub shard: Option<(usize, usize)>,
    /// Show a progress bar on stderr.
    pub progress: bool,
}

/// The observation of one sample: the image at the configuration's full
/// size (release preprocessing when the file has another size), the GT K
/// and box in that frame.
pub fn load_observation(
    s: &Sample,
    target_hw: (usize, usize),
) -> Result<(Picture, Intrinsics<f64>, BBox<f64>)> {
    let pic = Picture::load(&s.image_path)?;
    if (pic.height, pic.width) == target_hw {
        return Ok((pic, s.k, s.bbox));
    }
    let mask = match &s.mask_path {
        Some(m) => {
            let mp = Picture::load(m)?;
            if (mp.height, mp.width) != (pic.height, pic.width) {
                return Err(Error::shape(
                    m.display().to_string(),
                    format!("{} x {}", pic.height, pic.width),
                    format!("{} x {}", mp.height, mp.width),
                ));
            }
            let grey: Vec<u8> = mp.rgb.chunks_exact(3).map(|p| p[0]).collect();
            Some(crate::eval::datasets::pix3d::mask_labels(&grey))
        }
        None => None,
    };
    let pre =
        crate::stages::preprocess::release_preprocess(&pic, mask.as_deref(), &s.k, target_hw)?;
    let bbox = pre.bbox.unwrap_or(s.bbox);
    Ok((pre.image, pre.k, bbox))
}

fn run_one<T: Real + IntoDumpData>(
    s: &Sample,
    index: usize,
    mesh: Arc<Mesh>,
    opts: &RunOptions<T>,
) -> Result<ImageResult> {
    let target = opts.config.full_image_size();
    let (pic, k_gt, box_gt) = load_observation(s, target)?;
    let renderer = Arc::new(Renderer::new(mesh.clone())?);
    let hw = (pic.height, pic.width);
    let mut pipe = Pipeline::<T>::new(opts.config.clone(), renderer, hw)?;
    pipe.dump_level = DumpLevel::Geometry;
    let obs = Observation {
        image: pic.to_tensor::<T>(),
        bbox: box_gt.cast(),
        k: k_gt.cast(),
    };
    let oracle = || OraclePredictor {
        target_pose: s.pose.cast(),
        target_k: k_gt.cast(),
    };
    let mut pred: Box<dyn Predictor<T>> = match &opts.predictor {
        PredictorChoice::Oracle => Box::new(oracle()),
        PredictorChoice::Noisy { sigma, seed } => {
            Box::new(NoisyPredictor::new(oracle(), *sigma, *seed, index))
        }
        PredictorChoice::Custom(f) => f(),
    };
    let run = pipe.run(&obs, pred.as_mut())?;
    let errs = |pose: &Pose<T>, k: &Intrinsics<T>| {
        image_errors(&EvalCase {
            pose_gt: s.pose,
            k_gt,
            pose_pred: pose.cast(),
            k_pred: k.cast(),
            points: mesh.vertices(),
            box_gt,
            box_pred: box_gt,
            img_hw: hw,
        })
    };
    let per_iteration = run
        .iterations
        .iter()
        .map(|it| errs(&it.pose_out, &it.k_out))
        .collect::<Result<Vec<_>>>()?;
    Ok(ImageResult {
        index,
        id: s.id.clone(),
        category: s.category.clone(),
        errors: errs(&run.pose, &run.k)?,
        per_iteration,
    })
}

/// Run the pipeline over the samples of `ds` selected by the shard (one
/// image per rayon task, results in dataset order) and score each final
/// and per-iteration estimate. Errors on an empty dataset; per-image
/// problems (missing image or mesh, a pipeline error) are failures.
pub fn run_dataset<T: Real + IntoDumpData + Send + Sync>(
    ds: &Dataset,
    meshes: &MeshCache,
    opts: &RunOptions<T>,
) -> Result<EvalResults>
where
    RunOptions<T>: Sync,
{
    check_nonempty(ds)?;
    let sel = shard_indices(ds.samples.len(), opts.shard)?;
    let bar = Progress::new("eval", sel.len(), opts.progress);
    let out: Vec<_> = sel
        .par_iter()
        .map(|&i| {
            let s = &ds.samples[i];
            let r = meshes
                .get(&s.mesh_id)
                .and_then(|m| run_one(s, i, m, opts).map_err(|e| e.to_string()))
                .map_err(|reason| ImageFailure {
                    index: i,
                    id: s.id.clone(),
                    reason,
                });
            bar.tick();
            r
        })
        .collect();
    Ok(split_results(&ds.name, out))
}

/// One row of the table, in the paper's scalings (module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TableRow {
    /// Class name, `all` or `mean`.
    pub label: String,
    /// Images in the row (for `mean`: the sum over classes).
    pub n: usize,
    /// `Acc_D0.5` in percent.
    pub acc_d: f64,
    /// `MedErr_R` in degrees.
    pub med_r_deg: f64,
    /// `Acc_R(pi/6)` in percent.
    pub acc_r: f64,
    /// `MedErr_t * 10`.
    pub med_t_x10: f64,
    /// `MedErr_Rt * 10`.
    pub med_rt_x10: f64,
    /// `MedErr_f * 10`.
    pub med_f_x10: f64,
    /// `MedErr_P * 100`.
    pub med_p_x100: f64,
    /// `Acc_P0.1` in percent.
    pub acc_p: f64,
}

impl TableRow {
    /// Scale raw aggregates into a row.
    pub fn from_aggregates(label: &str, a: &Aggregates<f64>) -> TableRow {
        TableRow {
            label: label.to_string(),
            n: a.n,
            acc_d: 100.0 * a.acc_d,
            med_r_deg: a.median_e_r.to_degrees(),
            acc_r: 100.0 * a.acc_r,
            med_t_x10: 10.0 * a.median_e_t,
            med_rt_x10: 10.0 * a.median_e_rt,
            med_f_x10: 10.0 * a.median_e_f,
            med_p_x100: 100.0 * a.median_e_p,
            acc_p: 100.0 * a.acc_p,
        }
    }

    fn values(&self) -> [f64; 8] {
        [
            self.acc_d,
            self.med_r_deg,
            self.acc_r,
            self.med_t_x10,
            self.med_rt_x10,
            self.med_f_x10,
            self.med_p_x100,
            self.acc_p,
        ]
    }
}

/// The aggregate table: raw aggregates and scaled rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Dataset name.
    pub dataset: String,
    /// `(label, raw aggregates)` per class then `all` (no `mean`).
    pub raw: Vec<(String, Aggregates<f64>)>,
    /// Scaled rows: classes, `all`, and `mean` when there are several
    /// classes.
    pub rows: Vec<TableRow>,
    /// Images that failed.
    pub n_failed: usize,
}

/// Build the table from scored images. Errors when nothing was scored.
pub fn table(res: &EvalResults) -> Result<Table> {
    if res.images.is_empty() {
        return Err(Error::invalid(
            format!("evaluation of '{}'", res.dataset),
            format!("no image was scored ({} failed)", res.failures.len()),
        ));
    }
    let mut classes: Vec<String> = Vec::new();
    for r in &res.images {
        if !classes.contains(&r.category) {
            classes.push(r.category.clone());
        }
    }
    let mut raw = Vec::new();
    for c in &classes {
        let e: Vec<PoseErrors<f64>> = res
            .images
            .iter()
            .filter(|r| &r.category == c)
            .map(|r| r.errors)
            .collect();
        raw.push((c.clone(), aggregate(&e)?));
    }
    let all: Vec<PoseErrors<f64>> = res.images.iter().map(|r| r.errors).collect();
    raw.push(("all".to_string(), aggregate(&all)?));
    let mut rows: Vec<TableRow> = raw
        .iter()
        .map(|(l, a)| TableRow::from_aggregates(l, a))
        .collect();
    if classes.len() > 1 {
        let nc = classes.len() as f64;
        let mut m = [0.0f64; 8];
        for r in &rows[..classes.len()] {
            for (acc, v) in m.iter_mut().zip(r.values()) {
                *acc += v;
            }
        }
        for v in m.iter_mut() {
            *v /= nc;
        }
        rows.push(TableRow {
            label: "mean".into(),
            n: res.images.len(),
            acc_d: m[0],
            med_r_deg: m[1],
            acc_r: m[2],
            med_t_x10: m[3],
            med_rt_x10: m[4],
            med_f_x10: m[5],
            med_p_x100: m[6],
            acc_p: m[7],
        });
    }
    Ok(Table {
        dataset: res.dataset.clone(),
        raw,
        rows,
        n_failed: res.failures.len(),
    })
}

/// The table as Markdown in the paper's column order and scalings.
pub fn table_markdown(t: &Table) -> String {
    let mut s = String::new();
    s.push_str("| Dataset | Class | N | Acc_D0.5 | MedErr_R (deg) | Acc_R pi/6 | MedErr_t ·10 | MedErr_Rt ·10 | MedErr_f ·10 | MedErr_P ·10^2 | Acc_P0.1 |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &t.rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.1}% | {:.2} | {:.1}% | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}% |\n",
            t.dataset,
            r.label,
            r.n,
            r.acc_d,
            r.med_r_deg,
            r.acc_r,
            r.med_t_x10,
            r.med_rt_x10,
            r.med_f_x10,
            r.med_p_x100,
            r.acc_p
        ));
    }
    if t.n_failed > 0 {
        s.push_str(&format!(
            "\n{} image(s) failed (see failures.csv).\n",
            t.n_failed
        ));
    }
    s
}

fn aggregates_json(a: &Aggregates<f64>) -> Value {
    json!({
        "n": a.n,
        "median_e_r": a.median_e_r,
        "median_e_t": a.median_e_t,
        "median_e_rt": a.median_e_rt,
        "median_e_f": a.median_e_f,
        "median_e_p": a.median_e_p,
        "acc_r": a.acc_r,
        "acc_p": a.acc_p,
        "acc_d": a.acc_d,
    })
}

/// The table as JSON: `{"dataset", "n_failed", "raw": {label: {...}},
/// "rows": [...]}` (raw = unscaled aggregates).
pub fn table_json(t: &Table) -> Value {
    let raw: serde_json::Map<String, Value> = t
        .raw
        .iter()
        .map(|(l, a)| (l.clone(), aggregates_json(a)))
        .collect();
    json!({
        "dataset": t.dataset,
        "n_failed": t.n_failed,
        "raw": raw,
        "rows": t.rows,
    })
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

fn csv_split(line: &str) -> Vec<String> {
    let mut out = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut chars = line.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => out.push(std::mem::take(&mut cur)),
            _ => cur.push(c),
        }
    }
    out.push(cur);
    out
}

/// Header of the per-image errors CSV.
pub const ERRORS_HEADER: &str = "index,id,category,e_r,e_t,e_rt,e_f,e_p,iou";

fn errors_fields(e: &PoseErrors<f64>) -> String {
    format!(
        "{:?},{:?},{:?},{:?},{:?},{:?}",
        e.e_r, e.e_t, e.e_rt, e.e_f, e.e_p, e.iou
    )
}

/// Per-image errors as CSV (full precision).
pub fn errors_csv(res: &EvalResults) -> String {
    let mut s = format!("{ERRORS_HEADER}\n");
    for r in &res.images {
        s.push_str(&format!(
            "{},{},{},{}\n",
            r.index,
            csv_field(&r.id),
            csv_field(&r.category),
            errors_fields(&r.errors)
        ));
    }
    s
}

/// Per-iteration errors as CSV (`index,id,iteration,...`).
pub fn iterations_csv(res: &EvalResults) -> String {
    let mut s = String::from("index,id,iteration,e_r,e_t,e_rt,e_f,e_p,iou\n");
    for r in &res.images {
        for (k, e) in r.per_iteration.iter().enumerate() {
            s.push_str(&format!(
                "{},{},{},{}\n",
                r.index,
                csv_field(&r.id),
                k + 1,
                errors_fields(e)
            ));
        }
    }
    s
}

/// Failures as CSV (`index,id,reason`).
pub fn failures_csv(res: &EvalResults) -> String {
    let mut s = String::from("index,id,reason\n");
    for f in &res.failures {
        s.push_str(&format!(
            "{},{},{}\n",
            f.index,
            csv_field(&f.id),
            csv_field(&f.reason.replace('\n', " "))
        ));
    }
    s
}

fn parse_f(file: &str, ln: usize, col: &str, s: &str) -> Result<f64> {
    let v: f64 = s.parse().map_err(|_| {
        Error::format(
            file,
            format!("line {ln} column {col}: '{s}' is not a number"),
        )
    })?;
    if !v.is_finite() {
        return Err(Error::non_finite(format!("{file} line {ln} column {col}")));
    }
    Ok(v)
}

fn parse_index(file: &str, ln: usize, s: &str) -> Result<usize> {
    s.parse()
        .map_err(|_| Error::format(file, format!("line {ln}: bad index '{s}'")))
}

fn parse_errs(file: &str, ln: usize, f: &[String]) -> Result<PoseErrors<f64>> {
    let names = ["e_r", "e_t", "e_rt", "e_f", "e_p", "iou"];
    let mut v = [0.0; 6];
    for (j, n) in names.iter().enumerate() {
        v[j] = parse_f(file, ln, n, &f[j])?;
    }
    Ok(PoseErrors {
        e_r: v[0],
        e_t: v[1],
        e_rt: v[2],
        e_f: v[3],
        e_p: v[4],
        iou: v[5],
    })
}

fn read_csv_rows(path: &Path, header: &str, ncol: usize) -> Result<Vec<(usize, Vec<String>)>> {
    let file = path.display().to_string();
    let text = std::fs::read_to_string(path).map_err(|e| Error::io(path, e))?;
    let mut lines = text.lines().enumerate();
    match lines.next() {
        Some((_, h)) if h == header => {}
        _ => return Err(Error::format(&file, format!("expected header '{header}'"))),
    }
    let mut out = Vec::new();
    for (i, l) in lines {
        if l.is_empty() {
            continue;
        }
        let f = csv_split(l);
        if f.len() != ncol {
            return Err(Error::format(
                &file,
                format!("line {}: {} fields, expected {ncol}", i + 1, f.len()),
            ));
        }
        out.push((i + 1, f));
    }
    Ok(out)
}

/// Write an evaluation's outputs into `dir`: `errors.csv`,
/// `failures.csv`, `iterations.csv` (when there are per-iteration errors),
/// `meta.json` (dataset, shard, dataset size) and, when something was
/// scored, `table.md` and `table.json`. Returns the table if any.
pub fn write_outputs(
    dir: &Path,
    res: &EvalResults,
    shard: Option<(usize, usize)>,
    dataset_len: usize,
) -> Result<Option<Table>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let w = |name: &str, s: &str| -> Result<()> {
        let p = dir.join(name);
        std::fs::write(&p, s).map_err(|e| Error::io(&p, e))
    };
    w("errors.csv", &errors_csv(res))?;
    w("failures.csv", &failures_csv(res))?;
    if res.images.iter().any(|r| !r.per_iteration.is_empty()) {
        w("iterations.csv", &iterations_csv(res))?;
    }
    let (k, n) = shard.unwrap_or((0, 1));
    let meta = json!({
        "dataset": res.dataset,
        "shard": [k, n],
        "dataset_len": dataset_len,
    });
    w("meta.json", &format!("{:#}\n", meta))?;
    if res.images.is_empty() {
        return Ok(None);
    }
    let t = table(res)?;
    w("table.md", &table_markdown(&t))?;
    w("table.json", &format!("{:#}\n", table_json(&t)))?;
    Ok(Some(t))
}

/// Read one output directory written by [`write_outputs`]: the results and
/// `(shard k, n, dataset_len)`.
pub fn read_outputs(dir: &Path) -> Result<(EvalResults, (usize, usize, usize))> {
    let mp = dir.join("meta.json");
    let text = std::fs::read_to_string(&mp).map_err(|e| Error::io(&mp, e))?;
    let mfile = mp.display().to_string();
    let meta: Value =
        serde_json::from_str(&text).map_err(|e| Error::format(&mfile, e.to_string()))?;
    let dataset = meta
        .get("dataset")
        .and_then(Value::as_str)
        .ok_or_else(|| Error::format(&mfile, "missing 'dataset'"))?
        .to_string();
    let sh = meta
        .get("shard")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 2)
        .and_then(|a| Some((a[0].as_u64()? as usize, a[1].as_u64()? as usize)))
        .ok_or_else(|| Error::format(&mfile, "missing or bad 'shard' [k, n]"))?;
    let len = meta
        .get("dataset_len")
        .and_then(Value::as_u64)
        .ok_or_else(|| Error::format(&mfile, "missing 'dataset_len'"))? as usize;

    let ep = dir.join("errors.csv");
    let efile = ep.display().to_string();
    let mut images = Vec::new();
    let mut pos: HashMap<usize, usize> = HashMap::new();
    for (ln, f) in read_csv_rows(&ep, ERRORS_HEADER, 9)? {
        let index = parse_index(&efile, ln, &f[0])?;
        pos.insert(index, images.len());
        images.push(ImageResult {
            index,
            id: f[1].clone(),
            category: f[2].clone(),
            errors: parse_errs(&efile, ln, &f[3..])?,
            per_iteration: Vec::new(),
        });
    }
    let ip = dir.join("iterations.csv");
    if ip.exists() {
        let ifile = ip.display().to_string();
        for (ln, f) in read_csv_rows(&ip, "index,id,iteration,e_r,e_t,e_rt,e_f,e_p,iou", 9)? {
            let index = parse_index(&ifile, ln, &f[0])?;
            let j = *pos.get(&index).ok_or_else(|| {
                Error::format(
                    &ifile,
                    format!("line {ln}: index {index} not in errors.csv"),
                )
            })?;
            images[j]
                .per_iteration
                .push(parse_errs(&ifile, ln, &f[3..])?);
        }
    }
    let fp = dir.join("failures.csv");
    let ffile = fp.display().to_string();
    let mut failures = Vec::new();
    for (ln, f) in read_csv_rows(&fp, "index,id,reason", 3)? {
        failures.push(ImageFailure {
            index: parse_index(&ffile, ln, &f[0])?,
            id: f[1].clone(),
            reason: f[2].clone(),
        });
    }
    Ok((
        EvalResults {
            dataset,
            images,
            failures,
        },
        (sh.0, sh.1, len),
    ))
}

/// Merge shard output directories: every shard `0..N` exactly once, same
/// dataset and size; results sorted into dataset order (so [`table`] gives
/// exactly the single-run table).
pub fn merge_shards(dirs: &[PathBuf]) -> Result<EvalResults> {
    if dirs.is_empty() {
        return Err(Error::invalid("--merge", "no shard directories given"));
    }
    let mut parts = Vec::new();
    for d in dirs {
        parts.push((d, read_outputs(d)?));
    }
    let (name, n, len) = {
        let (r, (_, n, len)) = &parts[0].1;
        (r.dataset.clone(), *n, *len)
    };
    let mut seen = vec![None::<&PathBuf>; n];
    for (d, (r, (k, nn, l))) in &parts {
        if r.dataset != name || *nn != n || *l != len {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!(
                    "shard of '{}' {k}/{nn} (size {l}) does not match '{name}' of {n} shards (size {len})",
                    r.dataset
                ),
            ));
        }
        if *k >= n {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!("shard {k}/{nn}"),
            ));
        }
        if let Some(prev) = seen[*k] {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!("shard {k}/{n} also in {}", prev.display()),
            ));
        }
        seen[*k] = Some(d);
    }
    if let Some(k) = seen.iter().position(|s| s.is_none()) {
        return Err(Error::invalid(
            "--merge",
            format!("shard {k}/{n} is missing"),
        ));
    }
    let mut images = Vec::new();
    let mut failures = Vec::new();
    for (_, (r, _)) in parts {
        images.extend(r.images);
        failures.extend(r.failures);
    }
    images.sort_by_key(|r| r.index);
    failures.sort_by_key(|f| f.index);
    Ok(EvalResults {
        dataset: name,
        images,
        failures,
    })
}

/// Accuracy (share of `values <= t`) at each threshold (Fig. 10 curves).
pub fn accuracy_curve(values: &[f64], thresholds: &[f64]) -> Vec<f64> {
    let n = values.len().max(1) as f64;
    thresholds
        .iter()
        .map(|&t| values.iter().filter(|&&v| v <= t).count() as f64 / n)
        .collect()
}

/// Median of each error over images after each iteration (Fig. 7):
/// `[iteration][e_r, e_t, e_rt, e_f, e_p]`, for the iterations every
/// image has.
pub fn median_per_iteration(res: &EvalResults) -> Result<Vec<[f64; 5]>> {
    let n_it = res
        .images
        .iter()
        .map(|r| r.per_iteration.len())
        .min()
        .unwrap_or(0);
    let mut out = Vec::new();
    for k in 0..n_it {
        let col = |f: fn(&PoseErrors<f64>) -> f64| -> Vec<f64> {
            res.images.iter().map(|r| f(&r.per_iteration[k])).collect()
        };
        out.push([
            crate::eval::metrics::median(&col(|e| e.e_r))?,
            crate::eval::metrics::median(&col(|e| e.e_t))?,
            crate::eval::metrics::median(&col(|e| e.e_rt))?,
            crate::eval::metrics::median(&col(|e| e.e_f))?,
            crate::eval::metrics::median(&col(|e| e.e_p))?,
        ]);
    }
    Ok(out)
}

/// Mesh vertices of a cache entry as points (helper for callers).
pub fn mesh_points(mesh: &Mesh) -> &[Vec3<f64>] {
    mesh.vertices()
}
