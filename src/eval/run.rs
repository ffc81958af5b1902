//! Running the pipeline over a dataset (SPEC 7 with the loop of SPEC 4):
//! one image per rayon task, results in dataset order, each final and
//! per-iteration estimate scored. The detection box fed to the pipeline is
//! the GT box, and `Acc_D` scores it, as the released code scores its
//! detector's box.

use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;

use crate::base::config::MeshPointsSource;
use crate::base::geometry::Vec3;
use crate::dump::IntoDumpData;
use crate::eval::datasets::{Dataset, Sample};
use crate::eval::meshes::MeshDb;
use crate::eval::metrics::{image_errors, EvalCase};
use crate::eval::predictor::{PredictorChoice, PredictorKind};
use crate::eval::progress::Progress;
use crate::eval::scoring::{
    check_nonempty, split_results, EvalResults, FailureReason, ImageFailure, ImageResult,
};
use crate::eval::shard::shard_indices;
use crate::io::picture::Picture;
use crate::pipeline::MeshPoints;
use crate::pipeline::{DumpLevel, Observation, Pipeline};
use crate::stages::network::{Conv3x3, ResNetConfig};
use crate::stages::render::Renderer;
use crate::{BBox, Config, DatasetKind, Error, Intrinsics, Pose, Profile, Real, Result};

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

/// The pipeline's estimate for sample `s` (index `index`) on `renderer`,
/// scored after each iteration and at the end.
fn run_one<T: Real + IntoDumpData>(
    s: &Sample,
    index: usize,
    renderer: Arc<Renderer>,
    meshes: &MeshDb,
    opts: &RunOptions<T>,
) -> Result<ImageResult> {
    let target = opts.config.full_image_size();
    let (pic, k_gt, box_gt) = load_observation(s, target)?;
    let hw = (pic.height, pic.width);
    let mesh = renderer.mesh_arc();
    // The metric points follow the run's points (SPEC 7): the padded
    // release points in float32 with release-trimesh, else the mesh's
    // vertex list.
    let (mut pipe, release_points) = match opts.config.mesh_points {
        MeshPointsSource::MeshVertices => {
            (Pipeline::<T>::new(opts.config.clone(), renderer, hw)?, None)
        }
        MeshPointsSource::ReleaseTrimesh => {
            let padded = meshes.release_padded(&s.mesh_id).map_err(|e| {
                Error::invalid(
                    format!("release mesh points of {}", s.mesh_id),
                    e.to_string(),
                )
            })?;
            let points = MeshPoints::<T>::from_padded(&opts.config, &padded)?;
            let metric: Vec<Vec3<f64>> =
                padded.iter().map(|p| p.map(|v| v as f32 as f64)).collect();
            (
                Pipeline::<T>::with_points(opts.config.clone(), renderer, hw, points)?,
                Some(metric),
            )
        }
    };
    let points: &[Vec3<f64>] = match &release_points {
        Some(p) => p,
        None => mesh.vertices(),
    };
    pipe.dump_level = DumpLevel::Geometry;
    let obs = Observation {
        image: pic.to_tensor::<T>(),
        bbox: box_gt.cast(),
        k: k_gt.cast(),
    };
    let mut pred = opts.predictor.make(Some((s.pose, k_gt)), index)?;
    let run = pipe.run(&obs, pred.as_mut())?;
    let errs = |pose: &Pose<T>, k: &Intrinsics<T>| {
        image_errors(&EvalCase {
            pose_gt: s.pose,
            k_gt,
            pose_pred: pose.cast(),
            k_pred: k.cast(),
            points,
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
    meshes: &MeshDb,
    opts: &RunOptions<T>,
) -> Result<EvalResults>
where
    RunOptions<T>: Sync,
{
    check_nonempty(ds)?;
    crate::base::limits::Limits::check(
        "refiner iterations",
        crate::base::limits::Limits::global().max_iterations,
        opts.config.n_refiner as u64,
    )?;
    let sel = shard_indices(ds.samples.len(), opts.shard)?;
    let bar = Progress::new("eval", sel.len(), opts.progress);
    let out: Vec<_> = sel
        .par_iter()
        .map(|&i| {
            let s = &ds.samples[i];
            if crate::eval::outdir::interrupted() {
                return Err(ImageFailure {
                    index: i,
                    id: s.id.clone(),
                    reason: FailureReason::Recorded("interrupted".into()),
                });
            }
            let r = meshes
                .get_renderer(&s.mesh_id)
                .map_err(|error| FailureReason::Mesh {
                    id: s.mesh_id.clone(),
                    error,
                })
                .and_then(|rend| {
                    run_one(s, i, rend, meshes, opts).map_err(|e| FailureReason::Image(Arc::new(e)))
                })
                .map_err(|reason| ImageFailure {
                    index: i,
                    id: s.id.clone(),
                    reason,
                });
            bar.tick();
            r
        })
        .collect();
    crate::eval::outdir::check_interrupted("eval")?;
    Ok(split_results(&ds.name, out))
}

/// The configuration of an evaluation run with `profile` on a `dataset`
/// family: the profile's preset, except that evaluation takes each mesh's
/// own vertex list (the released `MeshDataBase` points are not wired into
/// eval yet).
pub fn eval_config(profile: Profile, dataset: DatasetKind) -> Config {
    Config {
        mesh_points: crate::base::config::MeshPointsSource::MeshVertices,
        ..Config::new(profile, dataset)
    }
}

/// A predictor named by its kind, before its precision is chosen (see
/// [`run_dataset_as`]).
#[derive(Debug, Clone)]
pub struct PredictorSpec<'a> {
    /// Which predictor.
    pub kind: PredictorKind,
    /// Noise std of the noisy predictor.
    pub sigma: f64,
    /// Seed of the noisy predictor.
    pub seed: u64,
    /// Coarse and refiner weight files (the network predictor).
    pub weights: Option<(&'a Path, &'a Path)>,
    /// Their network layout.
    pub net: ResNetConfig,
    /// How the networks compute their 3x3 / stride 1 convolutions.
    pub conv3x3: Conv3x3,
}

/// [`run_dataset`] with the predictor `spec` names, in its precision: the
/// network in float32, like the released code; the oracle and the noisy
/// predictor in float64.
pub fn run_dataset_as(
    ds: &Dataset,
    meshes: &MeshDb,
    config: Config,
    spec: &PredictorSpec<'_>,
    shard: Option<(usize, usize)>,
    progress: bool,
) -> Result<EvalResults> {
    fn run_in<T: Real + crate::dump::IntoDumpData>(
        ds: &Dataset,
        meshes: &MeshDb,
        config: Config,
        spec: &PredictorSpec<'_>,
        shard: Option<(usize, usize)>,
        progress: bool,
    ) -> Result<EvalResults> {
        let predictor = PredictorChoice::<T>::from_kind(
            spec.kind,
            spec.sigma,
            spec.seed,
            spec.weights,
            &spec.net,
        )?
        .with_conv3x3(spec.conv3x3);
        let opts = RunOptions {
            config,
            predictor,
            shard,
            progress,
        };
        run_dataset::<T>(ds, meshes, &opts)
    }
    if spec.kind == PredictorKind::Network {
        return run_in::<f32>(ds, meshes, config, spec, shard, progress);
    }
    run_in::<f64>(ds, meshes, config, spec, shard, progress)
}
