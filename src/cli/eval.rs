//! `focalpose eval` (issue 6; SPEC 7): score a predictions file or run the
//! pipeline over a dataset, or merge shard outputs; writes `errors.csv`,
//! `failures.csv`, `table.md`, `table.json` (and plots) into `--out`.
//! Exit status: 0 all images scored, 1 some failed, 2 bad input, 130
//! interrupted. `--out` is written as a fresh temporary folder renamed into
//! place ([`crate::eval::outdir`]): a non-empty folder is refused unless
//! `--force`, and then only an earlier focalpose output is replaced.

use std::path::PathBuf;

use clap::Args;

use super::run::{Arch, MeshPointsArg, ProfileArg};
use crate::base::config::MeshPointsSource;
use crate::base::config::{Config, DatasetKind as DsKind};
use crate::eval::datasets::{cars, pix3d, Dataset};
use crate::eval::files::{merge_shards, write_outputs};
use crate::eval::meshes::{MeshDb, MeshLocator};
use crate::eval::outdir::OutDir;
use crate::eval::predictions::read_predictions;
use crate::eval::predictor::PredictorKind;
use crate::eval::release_points::ReleasePoints;
use crate::eval::run::{run_dataset_as, PredictorSpec};
use crate::eval::scoring::{score_predictions, score_predictions_with, EvalResults, Scoring};
use crate::eval::shard::parse_shard;
use crate::eval::tables::table_markdown;
use crate::{Error, Result};

/// Arguments of `focalpose eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Pix3D root (reads ROOT/pix3d.json, meshes under ROOT/model/).
    #[arg(long, conflicts_with = "cars")]
    pub pix3d: Option<PathBuf>,
    /// Pix3D classes (comma-separated; default all four).
    #[arg(long, value_delimiter = ',')]
    pub classes: Vec<String>,
    /// Pix3D test list (the released split).
    #[arg(long)]
    pub test_list: Option<PathBuf>,
    /// Cars annotations (JSON lines), with --cars-root and --meshes.
    #[arg(long)]
    pub cars: Option<PathBuf>,
    /// Root of the cars images.
    #[arg(long)]
    pub cars_root: Option<PathBuf>,
    /// Cars dataset name (stanfordcars3d, compcars3d).
    #[arg(long, default_value = "stanfordcars3d")]
    pub cars_name: String,
    /// Mesh directory (`<mesh_id>.obj` or `<mesh_id>/model.obj`).
    #[arg(long)]
    pub meshes: Option<PathBuf>,
    /// Score this predictions file (JSON lines) instead of running. With
    /// `--profile paper` (the default here) the file is in the frame of the
    /// dataset's annotation and is scored by the paper's definitions; with
    /// `--profile release` it is in the released evaluation's frame (after
    /// its preprocessing to 640 x 640, cars 200 x 300: what the released
    /// networks and detector return) and is scored as the released
    /// `run_pose_evaluation.py` scores (docs/spec.md 7).
    #[arg(long, conflicts_with_all = ["predictor", "net_size", "iterations", "coarse", "refiner", "sigma", "seed", "mesh_points", "focal_propagation"])]
    pub predictions: Option<PathBuf>,
    /// Coarse network weights (with --predictor network; without
    /// --coarse/--refiner it runs the embedded trained networks, issue 16).
    #[arg(long, requires = "refiner")]
    pub coarse: Option<PathBuf>,
    /// Refiner network weights (with --predictor network).
    #[arg(long, requires = "coarse")]
    pub refiner: Option<PathBuf>,
    /// Network layout of the weights.
    #[arg(long, value_enum, default_value = "resnet50")]
    pub arch: Arch,
    /// Width divisor of a reduced-width network (1 = full width).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub width_divisor: u32,
    /// How the networks compute their 3x3 / stride 1 convolutions
    /// (`direct`: the reference; `winograd2` / `winograd4` / `winograd`
    /// (per layer): faster, rounds differently; docs/performance.md).
    #[arg(long, value_enum, default_value = "direct")]
    pub conv3x3: super::run::Conv3x3Arg,
    /// Predictor of a pipeline run (network: float32, like the released
    /// code).
    #[arg(long, value_enum, default_value = "oracle")]
    pub predictor: PredictorKind,
    /// Noise std of the noisy predictor.
    #[arg(long, default_value_t = 0.02)]
    pub sigma: f64,
    /// Seed of the noisy predictor.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Profile: of a pipeline run (default release), or the scoring of
    /// --predictions (default paper; release-single-image scores as
    /// release).
    #[arg(long, value_enum)]
    pub profile: Option<ProfileArg>,
    /// Mesh points of a pipeline run, also the points its errors average
    /// over (default: the profile's, release-trimesh for the release
    /// profiles over each class's mesh database; the embedded demo's chair
    /// has fewer release vertices than the released sample_points' 2000, so
    /// --demo defaults to mesh-vertices).
    #[arg(long, value_enum)]
    pub mesh_points: Option<MeshPointsArg>,
    /// Focal length across the refiner iterations of a pipeline run
    /// (default: the profile's; release: coarse-only).
    #[arg(long, value_enum)]
    pub focal_propagation: Option<super::run::FocalPropagationArg>,
    /// The release's mesh database, named explicitly (as `run --mesh-db`):
    /// a folder (its `.obj` files, recursively, sorted by path) or a text
    /// file listing OBJ paths in database order (one per line, relative to
    /// the file). One database for every image; each image's mesh must be in
    /// it. Only where release-trimesh points are used: a release-profile
    /// pipeline run, or `--predictions` with `--profile release`. Default:
    /// each class's database (Pix3D: the class's model folders; cars: the
    /// `--meshes` folder).
    #[arg(long, value_name = "DIR|LIST", conflicts_with = "merge")]
    pub mesh_db: Option<PathBuf>,
    /// Refiner iterations (default: the profile's).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Network input size HxW (default: the profile's).
    #[arg(long)]
    pub net_size: Option<String>,
    /// Shard K/N of the dataset (0-based).
    #[arg(long)]
    pub shard: Option<String>,
    /// Merge these shard output directories (recomputes the table).
    #[arg(long, num_args = 1.., conflicts_with_all = ["demo", "pix3d", "cars", "predictions", "shard"])]
    pub merge: Vec<PathBuf>,
    /// Embedded default (also when no dataset is given, with 8 images): a
    /// synthetic dataset of N images of the demo chair drawn from the SPEC
    /// 8 distributions with --demo-seed, written under OUT/demo_dataset.
    #[arg(long, conflicts_with_all = ["pix3d", "cars"], value_parser = clap::value_parser!(u64).range(1..))]
    pub demo: Option<u64>,
    /// Seed of the demo dataset (default 1000: held out, the trained
    /// networks were trained on seeds 1 and 2).
    #[arg(long, default_value_t = DEFAULT_DEMO_SEED, conflicts_with_all = ["pix3d", "cars", "merge"])]
    pub demo_seed: u64,
    /// A mesh whose MTL file or texture is missing or unusable is an error
    /// (exit 2) naming the file. Without it (the default, as PyBullet and
    /// trimesh load such meshes) it renders with the material's Kd, else
    /// white, and one warning names the file.
    #[arg(long)]
    pub strict_materials: bool,
    /// No effect, kept so that older command lines still run: missing MTL
    /// files and textures fall back to the default colour by default (see
    /// --strict-materials).
    #[arg(long, conflicts_with = "strict_materials")]
    pub texture_fallback: bool,
    /// Write SVG plots into OUT/plots.
    #[arg(long)]
    pub plots: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Output directory (missing or empty; with --force, an earlier
    /// focalpose output to replace).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an earlier focalpose output folder at --out (only the files
    /// its manifest lists may be there).
    #[arg(long)]
    pub force: bool,
}

/// Seed of the demo dataset: never used to train the embedded networks.
pub const DEFAULT_DEMO_SEED: u64 = 1000;

/// Images of the embedded default (no dataset given).
pub const DEFAULT_DEMO_IMAGES: u64 = 8;

/// The number of demo images (the embedded default when no dataset is
/// given), checked against the limit; `None` for a real dataset.
fn demo_count(a: &EvalArgs) -> Result<Option<usize>> {
    let demo = match (a.demo, &a.pix3d, &a.cars) {
        (None, None, None) => Some(DEFAULT_DEMO_IMAGES),
        (d, _, _) => d,
    };
    if let Some(n) = demo {
        let l = crate::base::limits::Limits::global();
        crate::base::limits::Limits::check("eval --demo N", l.max_synth_scenes, n)?;
    }
    Ok(demo.map(|n| n as usize))
}

/// The demo dataset of `n` images, written under `out` (the temporary
/// output folder).
fn load_demo(out: &std::path::Path, n: usize, seed: u64) -> Result<(Dataset, MeshLocator, DsKind)> {
    let root = out.join("demo_dataset");
    let json = crate::synth::writer::write_sampled_demo_dataset(&root, n, seed)?;
    let ds = pix3d::load(&root, &json, &[], None)?;
    Ok((ds, MeshLocator::Pix3d, DsKind::Pix3d))
}

/// The dataset the arguments name, its mesh locator and kind.
fn load_dataset(a: &EvalArgs) -> Result<(Dataset, MeshLocator, DsKind)> {
    match (&a.pix3d, &a.cars) {
        (Some(root), None) => {
            let ds = pix3d::load(
                root,
                &root.join("pix3d.json"),
                &a.classes,
                a.test_list.as_deref(),
            )?;
            let loc = a
                .meshes
                .clone()
                .map(MeshLocator::Dir)
                .unwrap_or(MeshLocator::Pix3d);
            Ok((ds, loc, DsKind::Pix3d))
        }
        (None, Some(ann)) => {
            let root = a.cars_root.clone().unwrap_or_else(|| PathBuf::from("."));
            let ds = cars::load(&root, ann, &a.cars_name)?;
            let m = a.meshes.clone().ok_or_else(|| {
                Error::invalid(
                    "--meshes",
                    "needed with --cars (directory of <model_id>.obj)",
                )
            })?;
            Ok((ds, MeshLocator::Dir(m), DsKind::Cars))
        }
        _ => Err(Error::invalid(
            "eval",
            "give one of --pix3d ROOT, --cars ANNOTATIONS, --demo N (the default), or --merge DIRS",
        )),
    }
}

fn finish(
    a: &EvalArgs,
    out: OutDir,
    res: &EvalResults,
    shard: Option<(usize, usize)>,
    len: usize,
) -> Result<i32> {
    let t = write_outputs(out.path(), res, shard, len)?;
    if t.is_some() && a.plots {
        crate::eval::plots::write_all(res, &out.path().join("plots"))?;
    }
    out.commit()?;
    if let Some(t) = &t {
        print!("{}", table_markdown(t));
    }
    for f in &res.failures {
        eprintln!("failed: image {} ({}): {}", f.index, f.id, f.reason);
    }
    Ok(if res.failures.is_empty() { 0 } else { 1 })
}

/// The configuration of a pipeline run from the arguments.
fn run_config(a: &EvalArgs, kind: DsKind) -> Result<Config> {
    use crate::base::config::MeshPointsSource;
    let profile = a.profile.unwrap_or(ProfileArg::Release);
    let mut config = Config::new(profile.into(), kind);
    match a.mesh_points {
        Some(MeshPointsArg::MeshVertices) => config.mesh_points = MeshPointsSource::MeshVertices,
        Some(MeshPointsArg::ReleaseTrimesh) => {
            config.mesh_points = MeshPointsSource::ReleaseTrimesh
        }
        None if demo_count(a)?.is_some() => config.mesh_points = MeshPointsSource::MeshVertices,
        None => {}
    }
    if let Some(n) = a.iterations {
        config.n_refiner = n;
    }
    if a.predictor == PredictorKind::Network && a.coarse.is_none() {
        // The embedded trained networks run in the loop they were trained
        // for (size, points, focal propagation); explicit flags override.
        let points = config.mesh_points;
        config = crate::pipeline::trained::loop_config(config);
        if a.mesh_points.is_some() {
            config.mesh_points = points;
        }
    }
    if let Some(f) = a.focal_propagation {
        config.focal_propagation = f.into();
    }
    if let Some(s) = &a.net_size {
        let (h, w) = super::args::parse_hw("--net-size", s)?;
        config.net_h = h;
        config.net_w = w;
    }
    let l = crate::base::limits::Limits::global();
    crate::base::limits::Limits::check("--iterations", l.max_iterations, config.n_refiner as u64)?;
    crate::base::limits::Limits::check(
        "--net-size H x W",
        l.max_net_pixels,
        (config.net_h as u64).saturating_mul(config.net_w as u64),
    )?;
    Ok(config)
}

/// Run the pipeline over `ds` with the predictor the arguments name.
fn run_pipeline(
    a: &EvalArgs,
    ds: &Dataset,
    meshes: &MeshDb,
    kind: DsKind,
    shard: Option<(usize, usize)>,
) -> Result<EvalResults> {
    let config = run_config(a, kind)?;
    let spec = PredictorSpec {
        kind: a.predictor,
        sigma: a.sigma,
        seed: a.seed,
        weights: match (&a.coarse, &a.refiner) {
            (Some(c), Some(r)) => Some((c.as_path(), r.as_path())),
            _ => None,
        },
        net: a.arch.config(a.width_divisor as usize),
        conv3x3: a.conv3x3.into(),
    };
    run_dataset_as(ds, meshes, config, &spec, shard, !a.quiet)
}

/// The files the run reads (an output folder may not be or hold one).
fn inputs(a: &EvalArgs) -> Vec<&std::path::Path> {
    let mut v: Vec<&std::path::Path> = Vec::new();
    for p in [
        &a.pix3d,
        &a.test_list,
        &a.cars,
        &a.cars_root,
        &a.meshes,
        &a.predictions,
        &a.coarse,
        &a.refiner,
        &a.mesh_db,
    ]
    .into_iter()
    .flatten()
    {
        v.push(p);
    }
    v.extend(a.merge.iter().map(|p| p.as_path()));
    v
}

/// Whether the run uses the release's mesh points (the padded
/// `MeshDataBase` points): a pipeline run with release-trimesh points, or
/// predictions scored by the release.
fn uses_release_points(a: &EvalArgs, kind: DsKind) -> Result<bool> {
    Ok(match &a.predictions {
        Some(_) => !matches!(a.profile.unwrap_or(ProfileArg::Paper), ProfileArg::Paper),
        None => run_config(a, kind)?.mesh_points == MeshPointsSource::ReleaseTrimesh,
    })
}

/// Checks of the arguments before anything is read or written.
fn check_args(a: &EvalArgs) -> Result<Option<(usize, usize)>> {
    if a.predictions.is_none() && a.merge.is_empty() {
        run_config(a, DsKind::Pix3d)?;
    }
    if let Some(p) = &a.predictions {
        crate::io::fs::check_input_file("--predictions", p)?;
    }
    if let Some(d) = &a.mesh_db {
        if !uses_release_points(a, DsKind::Pix3d)? {
            return Err(Error::invalid(
                "--mesh-db",
                "names the release's mesh database, which only release-trimesh points use (a \
                 release-profile pipeline run, or --predictions with --profile release); this run \
                 uses the meshes' vertex lists",
            ));
        }
        crate::pipeline::mesh_database(d)?;
    }
    a.shard.as_deref().map(parse_shard).transpose()
}

/// The release's padded mesh points of the samples: the `--mesh-db`
/// database (its meshes' materials checked under `--strict-materials`, as
/// `run` checks them), else each class's database.
fn release_points(
    a: &EvalArgs,
    ds: &Dataset,
    loc: &MeshLocator,
    opts: &crate::io::mesh::LoadOptions,
) -> Result<ReleasePoints> {
    match &a.mesh_db {
        None => Ok(ReleasePoints::for_samples(&ds.root, &ds.samples, loc)),
        Some(d) => {
            let paths = crate::pipeline::mesh_database(d)?;
            if opts.strict_materials {
                for p in &paths {
                    crate::io::mesh::Mesh::check_materials(p, opts)?;
                }
            }
            Ok(ReleasePoints::for_database(
                &ds.root,
                &ds.samples,
                loc,
                &d.display().to_string(),
                &paths,
            ))
        }
    }
}

/// Run `focalpose eval`.
pub fn run(a: EvalArgs) -> Result<i32> {
    let shard = check_args(&a)?;
    let prepare = || OutDir::prepare("--out", &a.out, a.force, &inputs(&a));
    if !a.merge.is_empty() {
        let res = merge_shards(&a.merge)?;
        let len = res.images.len() + res.failures.len();
        return finish(&a, prepare()?, &res, None, len);
    }
    // Inputs are read and checked before the output folder is touched; the
    // demo dataset is written inside it.
    let (out, (ds, loc, kind)) = match demo_count(&a)? {
        Some(n) => {
            let out = prepare()?;
            let d = load_demo(out.path(), n, a.demo_seed)?;
            (out, d)
        }
        None => {
            let d = load_dataset(&a)?;
            (prepare()?, d)
        }
    };
    let opts = crate::io::mesh::LoadOptions::with_strict_materials(a.strict_materials);
    let res = match &a.predictions {
        Some(p) => {
            let preds = read_predictions(p)?;
            match a.profile.unwrap_or(ProfileArg::Paper) {
                ProfileArg::Paper => {
                    let meshes = MeshDb::for_samples(&ds.root, &ds.samples, &loc, &opts)?;
                    score_predictions(&ds, &preds, &meshes, shard, !a.quiet)?
                }
                ProfileArg::Release | ProfileArg::ReleaseSingleImage => {
                    let mut meshes = MeshDb::new(Default::default());
                    meshes.set_release_points(release_points(&a, &ds, &loc, &opts)?);
                    let scoring = Scoring::release(kind);
                    score_predictions_with(&ds, &preds, &meshes, scoring, shard, !a.quiet)?
                }
            }
        }
        None => {
            let mut meshes = MeshDb::for_samples(&ds.root, &ds.samples, &loc, &opts)?;
            if uses_release_points(&a, kind)? {
                meshes.set_release_points(release_points(&a, &ds, &loc, &opts)?);
            }
            run_pipeline(&a, &ds, &meshes, kind, shard)?
        }
    };
    finish(&a, out, &res, shard, ds.samples.len())
}
