//! `focalpose run`: the FocalPose loop on one image (SPEC 4).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{json, Value};

use super::args::parse_numbers;
use crate::base::config::{Config, DatasetKind, Profile};
use crate::dump::names::{iter_name, IterTensor};
use crate::dump::{Dump, DumpWriter, IntoDumpData};
use crate::eval::predictor::PredictorChoice;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::pipeline::{DumpLevel, Observation, Pipeline, Predictor, RunResult, Step};
use crate::stages::network::ResNetConfig;
use crate::stages::render::Renderer;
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
    /// A missing MTL file or texture renders with the default colour (Kd,
    /// else white) and prints one warning naming the file.
    #[arg(long)]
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
    o.insert(
        "frames".into(),
        json!({
            "input_hw": [map.input_hw.0, map.input_hw.1],
            "processed_hw": [map.processed_hw.0, map.processed_hw.1],
        }),
    );
    o.insert("init".into(), Value::Object(init));
    o.insert("iterations".into(), Value::Array(iters));
    o.insert("TCO".into(), pose(&r.pose));
    put_k(&mut o, &r.k, true);
    Value::Object(o)
}

/// Mesh loading options of `run` (`--texture-fallback`).
pub fn load_options(texture_fallback: bool) -> LoadOptions {
    LoadOptions {
        texture_fallback_to_kd: texture_fallback,
        ..LoadOptions::default()
    }
}

/// Load the mesh with `opts` and build its renderer.
pub fn load_renderer_with(path: &Path, opts: &LoadOptions) -> Result<Arc<Renderer>> {
    let mesh = Mesh::load_obj(path, opts)?;
    Ok(Arc::new(Renderer::new(Arc::new(mesh))?))
}

/// The final render blended over the picture, everything in the picture's
/// frame: the panel input | prediction, or input | ground truth |
/// prediction when a ground truth is given.
pub fn write_overlay(
    path: &Path,
    picture: &Picture,
    renderer: &Renderer,
    pred: (Pose<f64>, Intrinsics<f64>),
    bbox: &BBox<f64>,
    offset: [f64; 2],
    gt: Option<(Pose<f64>, Intrinsics<f64>)>,
) -> Result<()> {
    let draw = |pose: Pose<f64>, k: Intrinsics<f64>| -> Result<Picture> {
        let rend = renderer.render(&crate::stages::render::RenderParams {
            height: picture.height,
            width: picture.width,
            k,
            pose,
            offset,
            supersample: 1,
        })?;
        crate::synth::overlay::overlay(
            picture,
            &rend,
            0.6,
            &[(*bbox, crate::synth::overlay::colors::BOX_INPUT)],
        )
    };
    let mut panels = vec![picture.clone()];
    if let Some((p, k)) = gt {
        panels.push(draw(p, k)?);
    }
    panels.push(draw(pred.0, pred.1)?);
    crate::synth::overlay::panel(&panels)?.save_png(path)
}

/// FNV-1a 64 of a picture's size and RGB bytes, as 16 hex digits (what a
/// dump records as `image_fnv1a64`).
pub fn picture_hash(p: &Picture) -> String {
    let mut bytes = Vec::with_capacity(16 + p.rgb.len());
    bytes.extend_from_slice(&(p.width as u64).to_le_bytes());
    bytes.extend_from_slice(&(p.height as u64).to_le_bytes());
    bytes.extend_from_slice(&p.rgb);
    format!("{:016x}", crate::base::rng::fnv1a64(&bytes))
}

/// FNV-1a 64 of a file's bytes, as 16 hex digits (`mesh_fnv1a64`: the OBJ).
pub fn file_hash(path: &Path) -> Result<String> {
    let b = crate::io::fs::read_file_bounded_by(
        path,
        crate::base::limits::Limits::global().max_file_bytes,
    )?;
    Ok(format!("{:016x}", crate::base::rng::fnv1a64(&b)))
}

/// What `run` takes from a replayed dump's metadata.
struct ReplaySource {
    dump: Dump,
    config: Config,
    dtype_f64: bool,
    /// Iterations (coarse + refiner) whose outputs the dump holds.
    recorded: usize,
}

/// The OBJ files of `--mesh-db`: a folder's `.obj` files (recursively,
/// sorted by path) or a list file's lines (relative to the list's folder).
fn mesh_database(path: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    if path.is_dir() {
        fn walk(d: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
            for e in std::fs::read_dir(d).map_err(|e| Error::io(d, e))? {
                let p = e.map_err(|e| Error::io(d, e))?.path();
                if p.is_dir() {
                    walk(&p, out)?;
                } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("obj")) {
                    out.push(p);
                }
            }
            Ok(())
        }
        walk(path, &mut out)?;
        out.sort();
    } else {
        let text = crate::io::fs::read_text(path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        out = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|l| base.join(l))
            .collect();
    }
    if out.is_empty() {
        return Err(Error::invalid(
            "--mesh-db",
            format!("{}: no OBJ files", path.display()),
        ));
    }
    let max = crate::base::limits::Limits::global().max_dataset_samples;
    crate::base::limits::Limits::check(
        format!("--mesh-db {}: meshes", path.display()),
        max,
        out.len() as u64,
    )?;
    Ok(out)
}

fn replay_source(path: &Path, args: &RunArgs) -> Result<ReplaySource> {
    let dump = Dump::read(path)?;
    let shown = path.display().to_string();
    let recorded = (1..)
        .take_while(|&i| dump.get(&iter_name(i, IterTensor::Outputs)).is_some())
        .count();
    if recorded == 0 {
        return Err(Error::format(
            &shown,
            "holds no network outputs (iter01/outputs): not a run dump",
        ));
    }
    let config = match dump.meta.get("config") {
        Some(v) => serde_json::from_value::<Config>(v.clone()).map_err(|e| {
            Error::format(
                &shown,
                format!("metadata `config` is not a run config: {e}"),
            )
        })?,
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
    let dtype = dump
        .meta
        .get("dtype")
        .and_then(Value::as_str)
        .map(str::to_ascii_lowercase);
    let dtype_f64 = match dtype.as_deref() {
        Some("f64") => true,
        Some("f32") | None => false,
        Some(other) => {
            return Err(Error::format(
                &shown,
                format!("unknown dtype {other:?} in metadata"),
            ))
        }
    };
    if args.f64 && !dtype_f64 {
        return Err(Error::invalid(
            "--f64",
            format!("{shown} is a float32 run: replay it without --f64"),
        ));
    }
    Ok(ReplaySource {
        dump,
        config,
        dtype_f64,
        recorded,
    })
}

fn check_replay_inputs(
    src: &ReplaySource,
    path: &Path,
    image_hash: &str,
    mesh_hash: &str,
) -> Result<()> {
    for (flag, key, got) in [
        ("--image", "image_fnv1a64", image_hash),
        ("--mesh", "mesh_fnv1a64", mesh_hash),
    ] {
        match src.dump.meta.get(key).and_then(Value::as_str) {
            Some(want) if want != got => {
                let was = src
                    .dump
                    .meta
                    .get(&flag[2..])
                    .and_then(Value::as_str)
                    .unwrap_or("?");
                return Err(Error::invalid(
                    flag,
                    format!(
                        "its content (FNV-1a {got}) differs from the one {} was run on \
                         ({was}, FNV-1a {want})",
                        path.display()
                    ),
                ));
            }
            Some(_) => {}
            None => eprintln!(
                "warning: {} records no {key}: cannot check that {flag} is the one it was run on",
                path.display()
            ),
        }
    }
    Ok(())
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
fn check_oracle_k(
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

/// Everything resolved from the command line before the loop runs.
struct Prepared {
    cfg: Config,
    dtype_f64: bool,
    original: Picture,
    picture: Picture,
    map: FrameMap,
    k_given: Intrinsics<f64>,
    bbox_input: BBox<f64>,
    bbox: BBox<f64>,
    replay: Option<ReplaySource>,
    image_hash: String,
    mesh_hash: String,
}

fn run_typed<T: Real + IntoDumpData>(args: &RunArgs, prep: Prepared) -> Result<i32> {
    let Prepared {
        cfg,
        original,
        picture,
        map,
        k_given,
        bbox_input,
        bbox,
        replay,
        image_hash,
        mesh_hash,
        ..
    } = prep;
    let gt_input = match (&args.gt_pose, &args.gt_k, &args.oracle_pose, &args.oracle_k) {
        (Some(p), Some(k), _, _) => Some((parse_pose("--gt-pose", p)?, parse_k("--gt-K", k)?)),
        (None, None, Some(p), Some(k)) => {
            Some((parse_pose("--oracle-pose", p)?, parse_k("--oracle-K", k)?))
        }
        _ => None,
    };
    let renderer = load_renderer_with(&args.mesh, &load_options(args.texture_fallback)).map_err(
        |e| match e {
            Error::Format { path, mut detail }
                if !args.texture_fallback && detail.contains("MTL file") =>
            {
                detail.push_str(
                    " (--texture-fallback loads the mesh with the default colour, as PyBullet \
                     and trimesh do)",
                );
                Error::Format { path, detail }
            }
            e => e,
        },
    )?;
    // The points (docs/spec.md 2): from --points, from the replayed dump
    // when it records them, else by the configuration's rule.
    let recorded = match (&args.points, &replay) {
        (Some(p), _) => Some(crate::pipeline::MeshPoints::<T>::from_file(p)?),
        (None, Some(src)) => {
            let origin = args
                .replay
                .as_deref()
                .unwrap_or(Path::new("--replay"))
                .display()
                .to_string();
            crate::pipeline::MeshPoints::<T>::from_dump(&src.dump, &origin)?
        }
        _ => None,
    };
    let points = match recorded {
        Some(p) => p,
        None => {
            let db = match &args.mesh_db {
                Some(d) => mesh_database(d)?,
                None => Vec::new(),
            };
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
        let target_k = map.k(&target_k_input);
        let (_, k0) = crate::stages::init::initial_theta::<T>(
            &cfg,
            &obs.bbox,
            &obs.k,
            (picture.height, picture.width),
            &pipe.init_points,
        )?;
        check_oracle_k(&target_k_input, &map.k_inv(&k0.cast()), map.input_hw)?;
        (
            PredictorChoice::Oracle,
            Some((target_pose.cast(), target_k.cast())),
        )
    } else if let Some(src) = replay {
        (PredictorChoice::Replay(Arc::new(src.dump)), None)
    } else {
        let (Some(c), Some(r)) = (&args.coarse, &args.refiner) else {
            return Err(Error::invalid(
                "predictor",
                "give --coarse and --refiner weights, --oracle-pose with --oracle-K, or --replay",
            ));
        };
        (
            PredictorChoice::network(&args.arch.config(args.width_divisor), c, r)?,
            None,
        )
    };
    let mut predictor: Box<dyn Predictor<T>> = choice.make(target, 0)?;
    let annotate = |dump: &mut Dump| {
        for (key, v) in [
            ("image", json!(args.image.display().to_string())),
            ("mesh", json!(args.mesh.display().to_string())),
            ("image_fnv1a64", json!(image_hash)),
            ("mesh_fnv1a64", json!(mesh_hash)),
            (
                "frames",
                json!({
                    "input_hw": [map.input_hw.0, map.input_hw.1],
                    "processed_hw": [map.processed_hw.0, map.processed_hw.1],
                    "note": "every tensor is in the processed frame",
                }),
            ),
        ] {
            dump.meta.insert(key.into(), v);
        }
    };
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
        write_overlay(
            o,
            &original,
            &renderer,
            pred_input,
            &bbox_input,
            cfg.render_offset,
            gt_input,
        )?;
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

fn prepare(args: &RunArgs) -> Result<Prepared> {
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
            let mut cfg = Config::new(
                args.profile.unwrap_or(ProfileArg::Paper).into(),
                args.dataset.unwrap_or(DatasetArg::Pix3d).into(),
            );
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
            if n + cfg.n_coarse > src.recorded {
                return Err(Error::invalid(
                    "--iterations",
                    format!(
                        "{n} refiner iterations, but {} holds network outputs for {} iterations \
                         ({} coarse + {} refiner): give --iterations {} or fewer, or leave it out",
                        p.display(),
                        src.recorded,
                        cfg.n_coarse.min(src.recorded),
                        src.recorded.saturating_sub(cfg.n_coarse),
                        src.recorded.saturating_sub(cfg.n_coarse)
                    ),
                ));
            }
        }
        cfg.n_refiner = n;
    } else if let Some(src) = &replay {
        if src.recorded < cfg.n_coarse + cfg.n_refiner {
            // A dump of a run that stopped early: replay what it has.
            eprintln!(
                "warning: {} holds outputs for {} of its {} iterations; replaying those",
                args.replay.as_deref().unwrap_or(Path::new("?")).display(),
                src.recorded,
                cfg.n_coarse + cfg.n_refiner
            );
            cfg.n_refiner = src.recorded.saturating_sub(cfg.n_coarse);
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
    let image_hash = picture_hash(&original);
    let mesh_hash = file_hash(&args.mesh)?;
    if let (Some(src), Some(p)) = (&replay, &args.replay) {
        check_replay_inputs(src, p, &image_hash, &mesh_hash)?;
    }
    let target = cfg.full_image_size();
    let (picture, map, k_given) = if (h0, w0) != target {
        // SPEC 6 preprocessing to the dataset's full-image size; boxes and
        // the other intrinsics follow the same affine map as K.
        let pre = crate::stages::preprocess::release_preprocess(&original, None, &k_input, target)?;
        let map = FrameMap::from_k(&k_input, &pre.k, (h0, w0), target);
        // --K itself takes the preprocessing's own (float32) values.
        (pre.image, map, pre.k)
    } else {
        (original.clone(), FrameMap::identity((h0, w0)), k_input)
    };
    let bbox = map.bbox(&bbox_input);
    Ok(Prepared {
        cfg,
        dtype_f64,
        original,
        picture,
        map,
        k_given,
        bbox_input,
        bbox,
        replay,
        image_hash,
        mesh_hash,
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
