//! `focalpose run`: the FocalPose loop on one image (SPEC 4).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use super::args::parse_numbers;
use crate::base::config::{Config, DatasetKind, Profile};
use crate::dump::{Dump, DumpWriter, IntoDumpData};
use crate::eval::predictor::PredictorChoice;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::pipeline::frames::{oracle_target, result_json, to_processed_frame, Processed};
use crate::pipeline::inputs::{RecordedRun, RunInputs};
use crate::pipeline::{DumpLevel, Observation, Pipeline, Predictor, Step};
use crate::stages::network::{Conv3x3, ResNetConfig};
use crate::stages::render::Renderer;
use crate::synth::overlay::prediction_panel;
use crate::{BBox, Error, Intrinsics, Pose, Real, Result};

/// Network architectures `--arch` accepts.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Arch {
    Resnet50,
    Resnet34,
    Resnet18,
}

impl Arch {
    /// The layout, reduced in width by `divisor` (1 = full width).
    pub fn config(self, divisor: usize) -> ResNetConfig {
        let c = match self {
            Arch::Resnet50 => ResNetConfig::resnet50(),
            Arch::Resnet34 => ResNetConfig::resnet34(),
            Arch::Resnet18 => ResNetConfig::resnet18(),
        };
        if divisor > 1 {
            c.scaled(divisor)
        } else {
            c
        }
    }
}

/// `--conv3x3` values: how the network's 3x3 / stride 1 convolutions are
/// computed (docs/spec.md 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Conv3x3Arg {
    /// im2col + GEMM, the reference (the goldens' bits).
    #[default]
    Direct,
    /// Winograd F(2x2, 3x3): faster, rounds differently.
    Winograd2,
    /// Winograd F(4x4, 3x3): rounds differently.
    Winograd4,
    /// Winograd per layer: F(4x4) on outputs of at least 16 x 16 with at
    /// least 64 of its tiles, else F(2x2) with at least 64 tiles, else
    /// direct (the fastest of the three on ResNet-50).
    Winograd,
}

impl From<Conv3x3Arg> for Conv3x3 {
    fn from(a: Conv3x3Arg) -> Self {
        match a {
            Conv3x3Arg::Direct => Conv3x3::Direct,
            Conv3x3Arg::Winograd2 => Conv3x3::Winograd2,
            Conv3x3Arg::Winograd4 => Conv3x3::Winograd4,
            Conv3x3Arg::Winograd => Conv3x3::Winograd,
        }
    }
}

/// `--dump-level` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DumpLevelArg {
    Geometry,
    Images,
    Full,
}

impl From<DumpLevelArg> for DumpLevel {
    fn from(a: DumpLevelArg) -> Self {
        match a {
            DumpLevelArg::Geometry => DumpLevel::Geometry,
            DumpLevelArg::Images => DumpLevel::Images,
            DumpLevelArg::Full => DumpLevel::Full,
        }
    }
}

/// `--box-format` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum BoxFormat {
    /// Corners `x1,y1,x2,y2` (Pix3D annotations, the released code).
    Xyxy,
    /// Corner and size `x,y,w,h` (COCO style).
    Xywh,
}

/// Estimate pose and focal length of a known object in one image.
///
/// Frames: every K, pose and box given here is in the frame of `--image` as
/// it is on disk. When the image is not at the dataset's full size it is
/// preprocessed (SPEC 6) and all of them are mapped into that frame; results
/// are reported in the input frame (`--json` also gives the processed
/// frame's values under `*_processed` keys), and the overlay is drawn on the
/// input image.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Observed image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// Object mesh (OBJ, with MTL and textures).
    #[arg(long)]
    pub mesh: PathBuf,
    /// Detection box in image pixels, x1,y1,x2,y2 (or x,y,w,h with
    /// `--box-format xywh`).
    #[arg(long = "box", value_name = "X1,Y1,X2,Y2", allow_hyphen_values = true)]
    pub bbox: String,
    /// How `--box` is laid out.
    #[arg(long, value_enum, default_value = "xyxy")]
    pub box_format: BoxFormat,
    /// Given intrinsics fx,fy,cx,cy (release: its principal point is used);
    /// default: the image centre.
    #[arg(long = "K", value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    pub k: Option<String>,
    /// Profile (SPEC 1); default paper, or the replayed dump's.
    #[arg(long, value_enum)]
    pub profile: Option<ProfileArg>,
    /// Dataset family: decides the full-image size and default iterations;
    /// default pix3d, or the replayed dump's.
    #[arg(long, value_enum)]
    pub dataset: Option<DatasetArg>,
    /// Refiner iterations (default 15 Pix3D, 55 cars, or the replayed
    /// dump's); coarse + refiner at most `max_iterations` (docs/limits.md).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Coarse network weights (.safetensors or checkpoint.pth.tar).
    #[arg(long, requires = "refiner")]
    pub coarse: Option<PathBuf>,
    /// Refiner network weights (.safetensors or checkpoint.pth.tar).
    #[arg(long, requires = "coarse")]
    pub refiner: Option<PathBuf>,
    /// Run the embedded trained networks (issue 16: ResNet-18 at 1/4
    /// width, 120 x 160 input, trained on synthetic scenes of the demo
    /// chair only; profile release with mesh-vertices points by default,
    /// as they were trained).
    #[arg(long, conflicts_with_all = ["coarse", "refiner", "replay", "oracle_pose"])]
    pub trained: bool,
    /// How the networks compute their 3x3 / stride 1 convolutions
    /// (`direct`: the reference; `winograd2` / `winograd4` / `winograd`
    /// (per layer): faster, rounds differently; docs/performance.md).
    #[arg(long, value_enum, default_value = "direct")]
    pub conv3x3: Conv3x3Arg,
    /// Network layout of the weights.
    #[arg(long, value_enum, default_value = "resnet50")]
    pub arch: Arch,
    /// Width divisor of a reduced-width network.
    #[arg(long, default_value_t = 1)]
    pub width_divisor: usize,
    /// Use the oracle predictor towards this TCO (12 numbers: R row-major,
    /// then t; R must be a rotation).
    #[arg(
        long,
        value_name = "R00,..,R22,TX,TY,TZ",
        allow_hyphen_values = true,
        requires = "oracle_k",
        conflicts_with_all = ["replay", "coarse", "refiner"]
    )]
    pub oracle_pose: Option<String>,
    /// The oracle's target intrinsics fx,fy,cx,cy (input frame; the loop
    /// keeps the run's principal point and fy/fx, so they must match).
    #[arg(
        long = "oracle-K",
        value_name = "FX,FY,CX,CY",
        allow_hyphen_values = true,
        requires = "oracle_pose"
    )]
    pub oracle_k: Option<String>,
    /// Replay the network outputs recorded in this dump (its profile,
    /// dataset and iteration count are used; its image and mesh must match).
    #[arg(long, conflicts_with_all = ["coarse", "refiner"])]
    pub replay: Option<PathBuf>,
    /// Run the float64 oracle path instead of float32.
    #[arg(long)]
    pub f64: bool,
    /// Write every stage tensor to this safetensors file (also when the run
    /// fails: then the iterations done so far, marked incomplete).
    #[arg(long)]
    pub dump: Option<PathBuf>,
    /// How much the dump holds.
    #[arg(long, value_enum, default_value = "images")]
    pub dump_level: DumpLevelArg,
    /// Write an overlay picture (the final render over the image).
    #[arg(long)]
    pub overlay: Option<PathBuf>,
    /// Ground-truth TCO for the overlay panel (input | ground truth |
    /// prediction); defaults to the oracle target when given.
    #[arg(
        long,
        value_name = "R00,..,R22,TX,TY,TZ",
        allow_hyphen_values = true,
        requires = "gt_k"
    )]
    pub gt_pose: Option<String>,
    /// Ground-truth intrinsics fx,fy,cx,cy for the overlay panel (input
    /// frame).
    #[arg(
        long = "gt-K",
        value_name = "FX,FY,CX,CY",
        allow_hyphen_values = true,
        requires = "gt_pose"
    )]
    pub gt_k: Option<String>,
    /// A missing MTL file or a missing or unusable texture (of --mesh, or
    /// an MTL file or texture of a --mesh-db mesh) is an error (exit 2)
    /// naming the file. Without it (the default, as PyBullet and trimesh
    /// load such meshes) the mesh renders with the material's Kd, else
    /// white, and one warning names the file.
    #[arg(long)]
    pub strict_materials: bool,
    /// No effect, kept so that older command lines still run: missing MTL
    /// files and textures fall back to the default colour by default (see
    /// --strict-materials).
    #[arg(long, conflicts_with = "strict_materials")]
    pub texture_fallback: bool,
    /// Where the mesh points come from (docs/spec.md 2; default: the
    /// profile's, release-trimesh for the release profiles, mesh-vertices
    /// for paper).
    #[arg(long, value_enum, conflicts_with_all = ["replay", "points"])]
    pub mesh_points: Option<MeshPointsArg>,
    /// The meshes of the release's mesh database, for release-trimesh
    /// padding: a folder (its `.obj` files, recursively, sorted by path) or
    /// a text file listing OBJ paths in database order (one per line,
    /// relative to the file). Must contain `--mesh`. Default: the mesh alone.
    #[arg(long, value_name = "DIR|LIST", conflicts_with_all = ["replay", "points"])]
    pub mesh_db: Option<PathBuf>,
    /// Take the mesh points from this file: `.npy` (`N x 3`, used for the
    /// initialisation and the crop) or safetensors with `points/init` and
    /// `points/crop` (as every dump records them).
    #[arg(long, value_name = "FILE")]
    pub points: Option<PathBuf>,
    /// Print the result as JSON.
    #[arg(long)]
    pub json: bool,
    /// Overwrite existing output files.
    #[arg(long)]
    pub force: bool,
}

/// `--profile` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum ProfileArg {
    /// The paper's equations.
    Paper,
    /// The released code's evaluation path.
    Release,
    /// The released single-image script (`K_init = [f0, H/2, W/2]`).
    ReleaseSingleImage,
}

/// `--mesh-points` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum MeshPointsArg {
    /// The loaded mesh's vertex list (tobj order).
    MeshVertices,
    /// The released MeshDataBase's vertex array (trimesh 3.5.16 rules).
    ReleaseTrimesh,
}

/// `--focal-propagation` values (docs/spec.md 1, `focal_propagation`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum FocalPropagationArg {
    /// Iteration k+1 crops and renders with iteration k's `K_out` (paper).
    Propagated,
    /// Every refiner iteration crops and renders with the coarse `K_out`
    /// (release).
    CoarseOnly,
}

impl From<FocalPropagationArg> for crate::base::config::FocalPropagation {
    fn from(a: FocalPropagationArg) -> Self {
        match a {
            FocalPropagationArg::Propagated => Self::Propagated,
            FocalPropagationArg::CoarseOnly => Self::CoarseOnly,
        }
    }
}

/// `--dataset` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetArg {
    Pix3d,
    Cars,
}

/// Largest `max |R R^T - I|` of a pose given on the command line (a
/// rotation typed with 6 significant digits is within 1e-6).
pub const INPUT_ROTATION_TOLERANCE: f64 = 1e-5;

fn rotation_error(r: &[[f64; 3]; 3]) -> f64 {
    let mut err = 0.0f64;
    for i in 0..3 {
        for j in 0..3 {
            let g: f64 =
                (0..3).map(|k| r[i][k] * r[j][k]).sum::<f64>() - if i == j { 1.0 } else { 0.0 };
            err = err.max(g.abs());
        }
    }
    err
}

fn is_rotation(r: &[[f64; 3]; 3]) -> bool {
    rotation_error(r) <= INPUT_ROTATION_TOLERANCE && crate::base::geometry::det(r) > 0.0
}

/// Parse 12 numbers into a pose `TCO`: `R` row-major, then `t`. `R` must be
/// a rotation (`|R R^T - I| <= 1e-5`, `det R > 0`; it is never
/// orthonormalised) and the object in front of the camera (`t_z > 0`);
/// errors name `flag`, and say so when the numbers look like a 3x4 `[R|t]`
/// written row by row.
pub fn parse_pose(flag: &str, s: &str) -> Result<Pose<f64>> {
    let v = parse_numbers(flag, s, 12)?;
    let r = [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]];
    let t = [v[9], v[10], v[11]];
    if !is_rotation(&r) {
        let r34 = [[v[0], v[1], v[2]], [v[4], v[5], v[6]], [v[8], v[9], v[10]]];
        let hint = if is_rotation(&r34) {
            format!(
                "; these look like a 3x4 [R|t] written row by row: give \
                 R00,R01,R02,R10,R11,R12,R20,R21,R22,TX,TY,TZ, here {}",
                [r34[0], r34[1], r34[2], [v[3], v[7], v[11]]]
                    .iter()
                    .flatten()
                    .map(|x| x.to_string())
                    .collect::<Vec<_>>()
                    .join(",")
            )
        } else {
            String::new()
        };
        return Err(Error::invalid(
            flag,
            format!(
                "the first 9 numbers (R, row-major) are not a rotation: {r:?} has \
                 |R R^T - I| = {:e}, det R = {} (need <= {INPUT_ROTATION_TOLERANCE:e} and > 0){hint}",
                rotation_error(&r),
                crate::base::geometry::det(&r)
            ),
        ));
    }
    if !(t[2] > 0.0) {
        return Err(Error::invalid(
            flag,
            format!(
                "translation {t:?}: TZ = {} puts the object behind the camera (need TZ > 0)",
                t[2]
            ),
        ));
    }
    Ok(Pose::new(r, t))
}

/// Parse fx,fy,cx,cy.
pub fn parse_k(flag: &str, s: &str) -> Result<Intrinsics<f64>> {
    let v = parse_numbers(flag, s, 4)?;
    if v[0] <= 0.0 || v[1] <= 0.0 {
        return Err(Error::invalid(flag, "focal lengths must be > 0"));
    }
    Ok(Intrinsics::new(v[0], v[1], v[2], v[3]))
}

/// Load the mesh with `opts` and build its renderer.
pub fn load_renderer_with(path: &Path, opts: &LoadOptions) -> Result<Arc<Renderer>> {
    let mesh = Mesh::load_obj(path, opts)?;
    Ok(Arc::new(Renderer::new(Arc::new(mesh))?))
}

/// What `run` takes from a replayed dump's metadata.
struct ReplaySource {
    run: RecordedRun,
    config: Config,
    dtype_f64: bool,
}

fn replay_source(path: &Path, args: &RunArgs) -> Result<ReplaySource> {
    let run = RecordedRun::read(path)?;
    let shown = path.display().to_string();
    let config = match run.config()? {
        Some(c) => c,
        None => match (args.profile, args.dataset) {
            (Some(p), Some(d)) => Config::new(p.into(), d.into()),
            _ => {
                return Err(Error::invalid(
                    "--replay",
                    format!(
                        "{shown} records no run config in its metadata: give --profile and \
                         --dataset of the run that wrote it"
                    ),
                ))
            }
        },
    };
    if let Some(p) = args.profile {
        let p: Profile = p.into();
        if p != config.profile {
            return Err(Error::invalid(
                "--profile",
                format!(
                    "{:?} differs from the {:?} profile {shown} was run with (leave --profile out \
                     to use the dump's)",
                    p, config.profile
                ),
            ));
        }
    }
    if let Some(d) = args.dataset {
        let d: DatasetKind = d.into();
        if d != config.dataset {
            return Err(Error::invalid(
                "--dataset",
                format!(
                    "{:?} differs from the {:?} dataset {shown} was run with (leave --dataset out \
                     to use the dump's)",
                    d, config.dataset
                ),
            ));
        }
    }
    let dtype_f64 = run.dtype_f64()?;
    if args.f64 && !dtype_f64 {
        return Err(Error::invalid(
            "--f64",
            format!("{shown} is a float32 run: replay it without --f64"),
        ));
    }
    Ok(ReplaySource {
        run,
        config,
        dtype_f64,
    })
}

/// Everything resolved from the command line before the loop runs.
struct Prepared<'a> {
    cfg: Config,
    dtype_f64: bool,
    original: Picture,
    processed: Processed,
    bbox_input: BBox<f64>,
    bbox: BBox<f64>,
    replay: Option<ReplaySource>,
    inputs: RunInputs<'a>,
}

fn run_typed<T: Real + IntoDumpData>(args: &RunArgs, prep: Prepared<'_>) -> Result<i32> {
    let Prepared {
        cfg,
        original,
        processed:
            Processed {
                picture,
                k: k_given,
                map,
            },
        bbox_input,
        bbox,
        replay,
        inputs,
        ..
    } = prep;
    let gt_input = match (&args.gt_pose, &args.gt_k, &args.oracle_pose, &args.oracle_k) {
        (Some(p), Some(k), _, _) => Some((parse_pose("--gt-pose", p)?, parse_k("--gt-K", k)?)),
        (None, None, Some(p), Some(k)) => {
            Some((parse_pose("--oracle-pose", p)?, parse_k("--oracle-K", k)?))
        }
        _ => None,
    };
    let load_opts = LoadOptions::with_strict_materials(args.strict_materials);
    let renderer = load_renderer_with(&args.mesh, &load_opts)?;
    // The points (docs/spec.md 2): from --points, from the replayed dump
    // when it records them, else by the configuration's rule.
    let recorded = match (&args.points, &replay) {
        (Some(p), _) => Some(crate::pipeline::MeshPoints::<T>::from_file(p)?),
        (None, Some(src)) => {
            crate::pipeline::MeshPoints::<T>::from_dump(&src.run.dump, &src.run.origin)?
        }
        _ => None,
    };
    let points = match recorded {
        Some(p) => p,
        None => {
            let db = match &args.mesh_db {
                Some(d) => crate::pipeline::mesh_database(d)?,
                None => Vec::new(),
            };
            // The database's other meshes follow the same material policy
            // (their points are read by the release's rules, which skip a
            // missing MTL file).
            let uses_db = cfg.mesh_points == crate::base::config::MeshPointsSource::ReleaseTrimesh;
            for p in db.iter().filter(|_| uses_db) {
                if !(p == &args.mesh || crate::io::fs::same_file(p, &args.mesh)) {
                    Mesh::check_materials(p, &load_opts)?;
                }
            }
            crate::pipeline::MeshPoints::<T>::for_run(
                &cfg,
                renderer.mesh(),
                Some(args.mesh.as_path()),
                &db,
            )?
        }
    };
    let mut pipe = Pipeline::<T>::with_points(
        cfg.clone(),
        renderer.clone(),
        (picture.height, picture.width),
        points,
    )?;
    pipe.dump_level = args.dump_level.into();
    // --dump streams the tensors to the file's scratch file as the run
    // goes (DumpWriter); nothing per iteration is kept in memory.
    pipe.keep_dump = false;
    let obs = Observation {
        image: picture.to_tensor::<T>(),
        bbox: bbox.cast(),
        k: k_given.cast(),
    };
    // One predictor choice for run and eval (crate::eval::predictor).
    let (choice, target) = if let Some(p) = &args.oracle_pose {
        let target_pose = parse_pose("--oracle-pose", p)?;
        let target_k_input = match &args.oracle_k {
            Some(s) => parse_k("--oracle-K", s)?,
            None => return Err(Error::invalid("--oracle-K", "required with --oracle-pose")),
        };
        (
            PredictorChoice::Oracle,
            Some(oracle_target(
                &pipe,
                &obs,
                &map,
                target_pose,
                target_k_input,
            )?),
        )
    } else if let Some(src) = replay {
        (PredictorChoice::Replay(Arc::new(src.run.dump)), None)
    } else if args.trained {
        (PredictorChoice::trained()?, None)
    } else {
        let (Some(c), Some(r)) = (&args.coarse, &args.refiner) else {
            return Err(Error::invalid(
                "predictor",
                "give --coarse and --refiner weights, --trained, --oracle-pose with --oracle-K, \
                 or --replay",
            ));
        };
        (
            PredictorChoice::network(&args.arch.config(args.width_divisor), c, r)?,
            None,
        )
    };
    let choice = choice.with_conv3x3(args.conv3x3.into());
    let mut predictor: Box<dyn Predictor<T>> = choice.make(target, 0)?;
    let annotate = |dump: &mut Dump| inputs.annotate(dump, &map);
    let mut writer = args.dump.as_deref().map(DumpWriter::create).transpose()?;
    let outcome = match writer.as_mut() {
        Some(w) => pipe.run_partial_streaming(&obs, predictor.as_mut(), w),
        None => pipe.run_partial(&obs, predictor.as_mut()),
    };
    let mut result = match outcome {
        Ok(r) => r,
        Err(failure) => {
            let mut e = failure.located_error();
            if failure.step == Some(Step::Dump) {
                // The dump itself could not be written: nothing to keep.
                return Err(e);
            }
            if let (Some(d), Some(w)) = (&args.dump, writer) {
                let mut dump = failure.dump;
                annotate(&mut dump);
                w.finish(&dump.meta)?;
                if let Error::Invalid { detail, .. } = &mut e {
                    detail.push_str(&format!(
                        " (the dump of the run up to this failure, marked incomplete, is in {})",
                        d.display()
                    ));
                }
            } else if let Error::Invalid { detail, .. } = &mut e {
                detail.push_str(" (give --dump FILE to keep the run up to the failure)");
            }
            return Err(e);
        }
    };
    if let Some(w) = writer {
        // The tensors are on disk already; the metadata completes them.
        annotate(&mut result.dump);
        w.finish(&result.dump.meta)?;
    }
    let pred_input = (result.pose.cast::<f64>(), map.k_inv(&result.k.cast()));
    if let Some(o) = &args.overlay {
        prediction_panel(
            &original,
            &renderer,
            cfg.render_offset,
            &bbox_input,
            gt_input,
            pred_input,
        )?
        .save_png(o)?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&result_json(&result, &map)).unwrap_or_default()
        );
    } else {
        let m = result.pose.to_matrix4();
        let k = pred_input.1;
        println!("f = {:.6} px (input image frame)", k.fx);
        println!("K = {:?}", k.to_matrix());
        if !map.is_identity() {
            println!(
                "    (processed {}x{} frame: f = {:.6} px)",
                map.processed_hw.1,
                map.processed_hw.0,
                result.k.fx.to_f64()
            );
        }
        println!("TCO =");
        for row in m {
            println!("  {:?}", row.map(|x| x.to_f64()));
        }
    }
    Ok(0)
}

impl From<ProfileArg> for Profile {
    fn from(p: ProfileArg) -> Self {
        match p {
            ProfileArg::Paper => Profile::Paper,
            ProfileArg::Release => Profile::Release,
            ProfileArg::ReleaseSingleImage => Profile::ReleaseSingleImage,
        }
    }
}

impl From<DatasetArg> for DatasetKind {
    fn from(d: DatasetArg) -> Self {
        match d {
            DatasetArg::Pix3d => DatasetKind::Pix3d,
            DatasetArg::Cars => DatasetKind::Cars,
        }
    }
}

fn parse_box(args: &RunArgs) -> Result<BBox<f64>> {
    let b = parse_numbers("--box", &args.bbox, 4)?;
    let bbox = match args.box_format {
        BoxFormat::Xyxy => BBox::new(b[0], b[1], b[2], b[3]),
        BoxFormat::Xywh => {
            if !(b[2] > 0.0 && b[3] > 0.0) {
                return Err(Error::invalid(
                    "--box",
                    format!("w = {}, h = {} must be > 0 (--box-format xywh)", b[2], b[3]),
                ));
            }
            BBox::new(b[0], b[1], b[0] + b[2], b[1] + b[3])
        }
    };
    if !(bbox.x2 > bbox.x1 && bbox.y2 > bbox.y1) {
        return Err(Error::invalid(
            "--box",
            format!(
                "needs x2 > x1 and y2 > y1, got {:?} as x1,y1,x2,y2 (for x,y,w,h add \
                 --box-format xywh)",
                b
            ),
        ));
    }
    Ok(bbox)
}

fn check_box_in_image(bbox: &BBox<f64>, w: usize, h: usize) -> Result<()> {
    let (wf, hf) = (w as f64, h as f64);
    if bbox.x2 <= 0.0 || bbox.y2 <= 0.0 || bbox.x1 >= wf || bbox.y1 >= hf {
        return Err(Error::invalid(
            "--box",
            format!(
                "[{}, {}, {}, {}] lies outside the {}x{} image",
                bbox.x1, bbox.y1, bbox.x2, bbox.y2, w, h
            ),
        ));
    }
    let inside = (bbox.x2.min(wf) - bbox.x1.max(0.0)) * (bbox.y2.min(hf) - bbox.y1.max(0.0));
    let area = (bbox.x2 - bbox.x1) * (bbox.y2 - bbox.y1);
    if inside < 0.5 * area {
        eprintln!(
            "warning: --box [{}, {}, {}, {}]: only {:.0} % of it lies inside the {w}x{h} image \
             (is it x1,y1,x2,y2 in this image's pixels?)",
            bbox.x1,
            bbox.y1,
            bbox.x2,
            bbox.y2,
            100.0 * inside / area
        );
    }
    Ok(())
}

fn prepare(args: &RunArgs) -> Result<Prepared<'_>> {
    let mut inputs: Vec<(&str, &Path)> = vec![("--image", &args.image), ("--mesh", &args.mesh)];
    for (flag, p) in [
        ("--replay", &args.replay),
        ("--coarse", &args.coarse),
        ("--refiner", &args.refiner),
    ] {
        if let Some(p) = p {
            inputs.push((flag, p));
        }
    }
    let mut outputs: Vec<(&str, &Path)> = Vec::new();
    for (flag, p) in [("--dump", &args.dump), ("--overlay", &args.overlay)] {
        if let Some(p) = p {
            outputs.push((flag, p));
        }
    }
    crate::io::fs::check_outputs(&outputs, &inputs, args.force)?;
    let replay = match &args.replay {
        Some(p) => Some(replay_source(p, args)?),
        None => None,
    };
    let (mut cfg, dtype_f64) = match &replay {
        Some(src) => (src.config.clone(), src.dtype_f64),
        None => {
            let default_profile = if args.trained {
                ProfileArg::Release
            } else {
                ProfileArg::Paper
            };
            let mut cfg = Config::new(
                args.profile.unwrap_or(default_profile).into(),
                args.dataset.unwrap_or(DatasetArg::Pix3d).into(),
            );
            if args.trained {
                // The loop the embedded networks were trained for.
                cfg = crate::pipeline::trained::loop_config(cfg);
            }
            if let Some(m) = args.mesh_points {
                cfg.mesh_points = match m {
                    MeshPointsArg::MeshVertices => {
                        crate::base::config::MeshPointsSource::MeshVertices
                    }
                    MeshPointsArg::ReleaseTrimesh => {
                        crate::base::config::MeshPointsSource::ReleaseTrimesh
                    }
                };
            }
            (cfg, args.f64)
        }
    };
    let max_iter = crate::base::limits::Limits::global().max_iterations;
    if let Some(n) = args.iterations {
        let total = (n as u64).saturating_add(cfg.n_coarse as u64);
        if total > max_iter {
            return Err(Error::invalid(
                "--iterations",
                format!(
                    "{n} refiner + {} coarse iterations exceed max_iterations = {max_iter} \
                     (docs/limits.md; FOCALPOSE_LIMITS=max_iterations=N raises it)",
                    cfg.n_coarse
                ),
            ));
        }
        if let (Some(src), Some(p)) = (&replay, &args.replay) {
            if n + cfg.n_coarse > src.run.recorded {
                return Err(Error::invalid(
                    "--iterations",
                    format!(
                        "{n} refiner iterations, but {} holds network outputs for {} iterations \
                         ({} coarse + {} refiner): give --iterations {} or fewer, or leave it out",
                        p.display(),
                        src.run.recorded,
                        cfg.n_coarse.min(src.run.recorded),
                        src.run.recorded.saturating_sub(cfg.n_coarse),
                        src.run.recorded.saturating_sub(cfg.n_coarse)
                    ),
                ));
            }
        }
        cfg.n_refiner = n;
    } else if let Some(src) = &replay {
        if src.run.recorded < cfg.n_coarse + cfg.n_refiner {
            // A dump of a run that stopped early: replay what it has.
            eprintln!(
                "warning: {} holds outputs for {} of its {} iterations; replaying those",
                args.replay.as_deref().unwrap_or(Path::new("?")).display(),
                src.run.recorded,
                cfg.n_coarse + cfg.n_refiner
            );
            cfg.n_refiner = src.run.recorded.saturating_sub(cfg.n_coarse);
        }
    }
    if (cfg.n_coarse + cfg.n_refiner) as u64 > max_iter {
        return Err(Error::invalid(
            "iterations",
            format!(
                "{} iterations exceed max_iterations = {max_iter}",
                cfg.n_coarse + cfg.n_refiner
            ),
        ));
    }
    let bbox_input = parse_box(args)?;
    let original = Picture::load(&args.image)?;
    let (h0, w0) = (original.height, original.width);
    let k_input = match &args.k {
        Some(s) => {
            let k = parse_k("--K", s)?;
            if !(0.0..=w0 as f64).contains(&k.cx) || !(0.0..=h0 as f64).contains(&k.cy) {
                eprintln!(
                    "warning: --K principal point ({}, {}) lies outside the {w0}x{h0} image",
                    k.cx, k.cy
                );
            }
            k
        }
        None => Intrinsics::new(cfg.f0, cfg.f0, w0 as f64 / 2.0, h0 as f64 / 2.0),
    };
    check_box_in_image(&bbox_input, w0, h0)?;
    let inputs = RunInputs {
        image: &args.image,
        mesh: &args.mesh,
        image_hash: original.fnv1a64_hex(),
        mesh_hash: crate::io::fs::file_fnv1a64_hex(&args.mesh)?,
    };
    if let (Some(src), Some(p)) = (&replay, &args.replay) {
        inputs.check_recorded(&src.run.dump, p)?;
    }
    // SPEC 6 preprocessing to the dataset's full-image size; --K takes the
    // preprocessing's own (float32) values, the boxes and other intrinsics
    // the same affine map.
    let processed = to_processed_frame(&original, &k_input, cfg.full_image_size())?;
    let bbox = processed.map.bbox(&bbox_input);
    Ok(Prepared {
        cfg,
        dtype_f64,
        original,
        processed,
        bbox_input,
        bbox,
        replay,
        inputs,
    })
}

/// Run; exit status 0, or 2 through the error on bad input (or a run that
/// fails mid-loop: the error names the iteration and step).
pub fn run(args: RunArgs) -> Result<i32> {
    let prep = prepare(&args)?;
    if prep.dtype_f64 {
        run_typed::<f64>(&args, prep)
    } else {
        run_typed::<f32>(&args, prep)
    }
}
