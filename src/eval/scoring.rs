//! Per-image results and the scoring of a predictions file (SPEC 7):
//! errors in f64 by one of two definitions ([`Scoring`]): the paper's (the
//! points = all vertices of the GT mesh, `d_img` the diagonal of the image
//! the GT K refers to) or the released evaluation's (the padded
//! `MeshDataBase` points, the preprocessed frame); `Acc_D` from the IoU of
//! the predicted box. Images run in parallel (rayon, one image per task),
//! results collected in dataset order: identical bits for any thread count.

use std::collections::HashMap;
use std::fmt;
use std::sync::Arc;

use rayon::prelude::*;

use crate::eval::datasets::{Dataset, Sample};
use crate::eval::meshes::MeshDb;
use crate::eval::metrics::{image_errors, EvalCase, PoseErrors};
use crate::eval::predictions::PredictionEntry;
use crate::eval::progress::Progress;
use crate::eval::shard::shard_indices;
use crate::{BBox, Error, Intrinsics, Result};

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

/// Why an image could not be scored: the crate's typed error, kept.
#[derive(Debug, Clone)]
pub enum FailureReason {
    /// The predictions file has no line for the image.
    NoPrediction,
    /// The image's mesh is unavailable (its load error).
    Mesh {
        /// Mesh id.
        id: String,
        /// Why.
        error: Arc<Error>,
    },
    /// Scoring or running the image failed.
    Image(Arc<Error>),
    /// A reason read back from a `failures.csv` (shard merge).
    Recorded(String),
}

impl FailureReason {
    /// The typed error, when there is one.
    pub fn error(&self) -> Option<&Error> {
        match self {
            FailureReason::Mesh { error, .. } | FailureReason::Image(error) => Some(error),
            _ => None,
        }
    }
}

impl fmt::Display for FailureReason {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            FailureReason::NoPrediction => f.write_str("no prediction for this id"),
            FailureReason::Mesh { id, error } => write!(f, "mesh '{id}': {error}"),
            FailureReason::Image(e) => write!(f, "{e}"),
            FailureReason::Recorded(s) => f.write_str(s),
        }
    }
}

impl PartialEq for FailureReason {
    /// Two reasons are equal when they print the same (a merged shard's
    /// recorded reason equals the single run's typed one).
    fn eq(&self, other: &Self) -> bool {
        self.to_string() == other.to_string()
    }
}

/// An image that could not be scored.
#[derive(Debug, Clone, PartialEq)]
pub struct ImageFailure {
    /// Index of the sample in the full dataset.
    pub index: usize,
    /// Sample id.
    pub id: String,
    /// What went wrong.
    pub reason: FailureReason,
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

/// An error for an empty dataset.
pub fn check_nonempty(ds: &Dataset) -> Result<()> {
    if ds.samples.is_empty() {
        return Err(Error::invalid(
            format!("dataset '{}'", ds.name),
            format!("is empty (root {})", ds.root.display()),
        ));
    }
    Ok(())
}

/// Successes and failures of per-image results (in order).
pub fn split_results(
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

/// Map every prediction to its sample index; an id outside `ds` is an error
/// naming it.
fn index_predictions<'a>(
    ds: &Dataset,
    preds: &'a [PredictionEntry],
) -> Result<HashMap<usize, &'a PredictionEntry>> {
    let ids: HashMap<&str, usize> = ds
        .samples
        .iter()
        .enumerate()
        .map(|(i, s)| (s.id.as_str(), i))
        .collect();
    let mut by_index = HashMap::new();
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
    Ok(by_index)
}

/// How a predictions file is scored (SPEC 7, the two definitions side by
/// side).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Scoring {
    /// The paper's definitions (today's `eval --predictions`): the
    /// predictions, the GT K and the annotation box in the frame of the
    /// dataset's annotation (the sample's `image_size`), `d_img` that
    /// image's diagonal, the points = the GT mesh's vertex list (tobj).
    Paper,
    /// What the released `run_pose_evaluation.py:evaluate` computes: the
    /// frame after `CropResizeToAspectAugmentation` to `target_hw` (Pix3D
    /// 640 x 640, cars 200 x 300): the GT K and the GT box of the released
    /// preprocessing (the box recomputed from the resized mask), `d_img =
    /// sqrt(H^2 + W^2)` of `target_hw`, the predictions taken as given in
    /// that frame (what the released networks and detector return), and the
    /// points = the GT mesh's padded `MeshDataBase` points in float32
    /// ([`crate::eval::release_points`]).
    Release {
        /// The preprocessed image size `(H, W)`.
        target_hw: (usize, usize),
    },
}

impl Scoring {
    /// The release scoring for a dataset kind (its full image size).
    pub fn release(dataset: crate::base::config::DatasetKind) -> Scoring {
        Scoring::Release {
            target_hw: crate::base::config::Config::release(dataset).full_image_size(),
        }
    }
}

/// The label mask of a sample in its annotation frame (`image_size`): the
/// mask file (Pix3D: 1 where the grey value is 255), or, for a sample
/// without one (cars), the released cars readers' mask of the box
/// ([`crate::stages::preprocess::mask_from_box`]).
pub fn sample_mask(s: &Sample) -> Result<Vec<u8>> {
    let (h, w) = s.image_size;
    match &s.mask_path {
        Some(m) => {
            let mp = crate::io::picture::Picture::load(m)?;
            if (mp.height, mp.width) != (h, w) {
                return Err(Error::shape(
                    m.display().to_string(),
                    format!("{h} x {w} (the annotation's image size)"),
                    format!("{} x {}", mp.height, mp.width),
                ));
            }
            let grey: Vec<u8> = mp.rgb.chunks_exact(3).map(|p| p[0]).collect();
            Ok(crate::eval::datasets::pix3d::mask_labels(&grey))
        }
        None => crate::stages::preprocess::mask_from_box(&s.bbox, h, w),
    }
}

/// The GT K and box of sample `s` in the released evaluation's frame
/// `target_hw` (see [`Scoring::Release`]).
pub fn release_gt(s: &Sample, target_hw: (usize, usize)) -> Result<(Intrinsics<f64>, BBox<f64>)> {
    if s.image_size == target_hw {
        return Ok((s.k, s.bbox));
    }
    let mask = sample_mask(s)?;
    let (k, b) =
        crate::stages::preprocess::release_frame(s.image_size, Some(&mask), &s.k, target_hw)?;
    Ok((k, b.unwrap_or(s.bbox)))
}

/// Score one sample `i` against its prediction.
fn score_one(
    ds: &Dataset,
    i: usize,
    pred: Option<&PredictionEntry>,
    meshes: &MeshDb,
    scoring: Scoring,
) -> std::result::Result<ImageResult, FailureReason> {
    let s = &ds.samples[i];
    let p = pred.ok_or(FailureReason::NoPrediction)?;
    let mesh_err = |error| FailureReason::Mesh {
        id: s.mesh_id.clone(),
        error,
    };
    let image_err = |e| FailureReason::Image(Arc::new(e));
    let e = match scoring {
        Scoring::Paper => {
            let mesh = meshes.get_mesh(&s.mesh_id).map_err(mesh_err)?;
            image_errors(&EvalCase {
                pose_gt: s.pose,
                k_gt: s.k,
                pose_pred: p.pose,
                k_pred: p.k,
                points: mesh.vertices(),
                box_gt: s.bbox,
                box_pred: p.bbox,
                img_hw: s.image_size,
            })
        }
        Scoring::Release { target_hw } => {
            let points = meshes.release_metric_points(&s.mesh_id).map_err(mesh_err)?;
            let (k_gt, box_gt) = release_gt(s, target_hw).map_err(image_err)?;
            image_errors(&EvalCase {
                pose_gt: s.pose,
                k_gt,
                pose_pred: p.pose,
                k_pred: p.k,
                points: &points,
                box_gt,
                box_pred: p.bbox,
                img_hw: target_hw,
            })
        }
    }
    .map_err(image_err)?;
    Ok(ImageResult {
        index: i,
        id: s.id.clone(),
        category: s.category.clone(),
        errors: e,
        per_iteration: Vec::new(),
    })
}

/// Score `preds` against the samples of `ds` selected by `shard` with the
/// paper's definitions ([`Scoring::Paper`]); see [`score_predictions_with`].
pub fn score_predictions(
    ds: &Dataset,
    preds: &[PredictionEntry],
    meshes: &MeshDb,
    shard: Option<(usize, usize)>,
    progress: bool,
) -> Result<EvalResults> {
    score_predictions_with(ds, preds, meshes, Scoring::Paper, shard, progress)
}

/// Score `preds` against the samples of `ds` selected by `shard` by the
/// `scoring` rule ([`Scoring::Release`] needs the release mesh databases
/// attached to `meshes`, [`MeshDb::set_release_points`]). Every prediction
/// id must be a sample of `ds` (else an error naming it); a selected sample
/// without a prediction or whose mesh is missing is a failure. Errors on an
/// empty dataset.
pub fn score_predictions_with(
    ds: &Dataset,
    preds: &[PredictionEntry],
    meshes: &MeshDb,
    scoring: Scoring,
    shard: Option<(usize, usize)>,
    progress: bool,
) -> Result<EvalResults> {
    check_nonempty(ds)?;
    let by_index = index_predictions(ds, preds)?;
    let sel = shard_indices(ds.samples.len(), shard)?;
    let bar = Progress::new("eval", sel.len(), progress);
    let out: Vec<_> =
        sel.par_iter()
            .map(|&i| {
                let r = score_one(ds, i, by_index.get(&i).copied(), meshes, scoring).map_err(
                    |reason| ImageFailure {
                        index: i,
                        id: ds.samples[i].id.clone(),
                        reason,
                    },
                );
                bar.tick();
                r
            })
            .collect();
    crate::eval::outdir::check_interrupted("eval")?;
    Ok(split_results(&ds.name, out))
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
    use crate::eval::metrics::median;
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
            median(&col(|e| e.e_r))?,
            median(&col(|e| e.e_t))?,
            median(&col(|e| e.e_rt))?,
            median(&col(|e| e.e_f))?,
            median(&col(|e| e.e_p))?,
        ]);
    }
    Ok(out)
}
