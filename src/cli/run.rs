//! `focalpose run`: the FocalPose loop on one image (SPEC 4).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{json, Value};

use super::args::{check_output, parse_numbers};
use crate::base::config::{Config, DatasetKind, Profile};
use crate::dump::{Dump, IntoDumpData};
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::pipeline::{
    DumpLevel, NetworkPredictor, Observation, OraclePredictor, Pipeline, Predictor,
    ReplayPredictor, RunResult, StageKind,
};
use crate::stages::network::{FocalPoseNet, ResNetConfig, StateDict};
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

/// Estimate pose and focal length of a known object in one image.
#[derive(Debug, clap::Args)]
pub struct RunArgs {
    /// Observed image (PNG or JPEG).
    #[arg(long)]
    pub image: PathBuf,
    /// Object mesh (OBJ, with MTL and textures).
    #[arg(long)]
    pub mesh: PathBuf,
    /// Detection box in image pixels: x1,y1,x2,y2.
    #[arg(long = "box", value_name = "X1,Y1,X2,Y2", allow_hyphen_values = true)]
    pub bbox: String,
    /// Given intrinsics fx,fy,cx,cy (release: its principal point is used);
    /// default: the image centre.
    #[arg(long = "K", value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    pub k: Option<String>,
    /// Profile (SPEC 1).
    #[arg(long, value_enum, default_value = "paper")]
    pub profile: ProfileArg,
    /// Dataset family: decides the full-image size and default iterations.
    #[arg(long, value_enum, default_value = "pix3d")]
    pub dataset: DatasetArg,
    /// Refiner iterations (default 15 Pix3D, 55 cars).
    #[arg(long)]
    pub iterations: Option<usize>,
    /// Coarse network weights (.safetensors or checkpoint.pth.tar).
    #[arg(long)]
    pub coarse: Option<PathBuf>,
    /// Refiner network weights (.safetensors or checkpoint.pth.tar).
    #[arg(long)]
    pub refiner: Option<PathBuf>,
    /// Network layout of the weights.
    #[arg(long, value_enum, default_value = "resnet50")]
    pub arch: Arch,
    /// Width divisor of a reduced-width network.
    #[arg(long, default_value_t = 1)]
    pub width_divisor: usize,
    /// Use the oracle predictor towards this TCO (12 numbers: R row-major, t).
    #[arg(long, value_name = "R00,..,R22,TX,TY,TZ", allow_hyphen_values = true)]
    pub oracle_pose: Option<String>,
    /// The oracle's target intrinsics fx,fy,cx,cy.
    #[arg(
        long = "oracle-K",
        value_name = "FX,FY,CX,CY",
        allow_hyphen_values = true
    )]
    pub oracle_k: Option<String>,
    /// Replay the network outputs recorded in this dump.
    #[arg(long)]
    pub replay: Option<PathBuf>,
    /// Run the float64 oracle path instead of float32.
    #[arg(long)]
    pub f64: bool,
    /// Write every stage tensor to this safetensors file.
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
    #[arg(long, value_name = "R00,..,R22,TX,TY,TZ", allow_hyphen_values = true)]
    pub gt_pose: Option<String>,
    /// Ground-truth intrinsics fx,fy,cx,cy for the overlay panel.
    #[arg(long = "gt-K", value_name = "FX,FY,CX,CY", allow_hyphen_values = true)]
    pub gt_k: Option<String>,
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
    Paper,
    Release,
}

/// `--dataset` values.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum DatasetArg {
    Pix3d,
    Cars,
}

/// Parse 12 numbers into a pose.
pub fn parse_pose(flag: &str, s: &str) -> Result<Pose<f64>> {
    let v = parse_numbers(flag, s, 12)?;
    Ok(Pose::new(
        [[v[0], v[1], v[2]], [v[3], v[4], v[5]], [v[6], v[7], v[8]]],
        [v[9], v[10], v[11]],
    ))
}

/// Parse fx,fy,cx,cy.
pub fn parse_k(flag: &str, s: &str) -> Result<Intrinsics<f64>> {
    let v = parse_numbers(flag, s, 4)?;
    if v[0] <= 0.0 || v[1] <= 0.0 {
        return Err(Error::invalid(flag, "focal lengths must be > 0"));
    }
    Ok(Intrinsics::new(v[0], v[1], v[2], v[3]))
}

/// The result of a run as JSON: TCO, K and f per iteration and final.
pub fn result_json<T: Real>(r: &RunResult<T>) -> Value {
    let pose = |p: &Pose<T>| -> Value {
        let m = p.to_matrix4();
        json!(m
            .iter()
            .map(|row| row.iter().map(|x| x.to_f64()).collect::<Vec<_>>())
            .collect::<Vec<_>>())
    };
    let k = |k: &Intrinsics<T>| -> Value {
        let m = k.to_matrix();
        json!(m
            .iter()
            .map(|row| row.iter().map(|x| x.to_f64()).collect::<Vec<_>>())
            .collect::<Vec<_>>())
    };
    let iters: Vec<Value> = r
        .iterations
        .iter()
        .enumerate()
        .map(|(i, it)| {
            json!({
                "iteration": i + 1,
                "stage": if it.stage == StageKind::Coarse { "coarse" } else { "refiner" },
                "TCO": pose(&it.pose_out),
                "K": k(&it.k_out),
                "f": it.k_out.fx.to_f64(),
            })
        })
        .collect();
    json!({
        "init": {"TCO": pose(&r.init_pose), "K": k(&r.init_k)},
        "iterations": iters,
        "TCO": pose(&r.pose),
        "K": k(&r.k),
        "f": r.k.fx.to_f64(),
    })
}

/// Load the mesh and build its renderer.
pub fn load_renderer(path: &Path) -> Result<Arc<Renderer>> {
    let mesh = Mesh::load_obj(path, &LoadOptions::default())?;
    Ok(Arc::new(Renderer::new(Arc::new(mesh))?))
}

/// Load a network from weights.
pub fn load_net<T: Real>(cfg: &ResNetConfig, path: &Path) -> Result<Arc<FocalPoseNet<T>>> {
    let sd = StateDict::load(path)?;
    Ok(Arc::new(FocalPoseNet::from_state_dict(cfg, &sd)?))
}

/// The final render at full-image size blended over the image: the panel
/// input | prediction, or input | ground truth | prediction when a ground
/// truth is given.
pub fn write_overlay<T: Real>(
    path: &Path,
    picture: &Picture,
    renderer: &Renderer,
    r: &RunResult<T>,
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
    panels.push(draw(r.pose.cast(), r.k.cast())?);
    crate::synth::overlay::panel(&panels)?.save_png(path)
}

fn run_typed<T: Real + IntoDumpData>(
    args: &RunArgs,
    cfg: Config,
    picture: &Picture,
    k_given: Intrinsics<f64>,
    bbox: BBox<f64>,
) -> Result<i32> {
    let gt = match (&args.gt_pose, &args.gt_k, &args.oracle_pose, &args.oracle_k) {
        (Some(p), Some(k), _, _) => Some((parse_pose("--gt-pose", p)?, parse_k("--gt-K", k)?)),
        (Some(_), None, _, _) | (None, Some(_), _, _) => {
            return Err(Error::invalid("--gt-pose/--gt-K", "give both or neither"))
        }
        (None, None, Some(p), Some(k)) => {
            Some((parse_pose("--oracle-pose", p)?, parse_k("--oracle-K", k)?))
        }
        _ => None,
    };
    let renderer = load_renderer(&args.mesh)?;
    let mut pipe = Pipeline::<T>::new(
        cfg.clone(),
        renderer.clone(),
        (picture.height, picture.width),
    )?;
    pipe.dump_level = args.dump_level.into();
    let obs = Observation {
        image: picture.to_tensor::<T>(),
        bbox: bbox.cast(),
        k: k_given.cast(),
    };
    let mut predictor: Box<dyn Predictor<T>> = if let Some(p) = &args.oracle_pose {
        let target_pose = parse_pose("--oracle-pose", p)?;
        let target_k = match &args.oracle_k {
            Some(s) => parse_k("--oracle-K", s)?,
            None => return Err(Error::invalid("--oracle-K", "required with --oracle-pose")),
        };
        Box::new(OraclePredictor {
            target_pose: target_pose.cast(),
            target_k: target_k.cast(),
        })
    } else if let Some(d) = &args.replay {
        Box::new(ReplayPredictor {
            dump: Dump::read(d)?,
        })
    } else {
        let (Some(c), Some(r)) = (&args.coarse, &args.refiner) else {
            return Err(Error::invalid(
                "predictor",
                "give --coarse and --refiner weights, --oracle-pose with --oracle-K, or --replay",
            ));
        };
        let net_cfg = args.arch.config(args.width_divisor);
        Box::new(NetworkPredictor {
            coarse: load_net::<T>(&net_cfg, c)?,
            refiner: load_net::<T>(&net_cfg, r)?,
        })
    };
    let result = pipe.run(&obs, predictor.as_mut())?;
    if let Some(d) = &args.dump {
        let mut dump = result.dump.clone();
        dump.meta.insert(
            "image".into(),
            Value::String(args.image.display().to_string()),
        );
        dump.meta.insert(
            "mesh".into(),
            Value::String(args.mesh.display().to_string()),
        );
        dump.write(d)?;
    }
    if let Some(o) = &args.overlay {
        write_overlay(o, picture, &renderer, &result, &bbox, cfg.render_offset, gt)?;
    }
    if args.json {
        println!(
            "{}",
            serde_json::to_string_pretty(&result_json(&result)).unwrap_or_default()
        );
    } else {
        let m = result.pose.to_matrix4();
        println!("f = {:.6} px", result.k.fx.to_f64());
        println!("K = {:?}", result.k.cast::<f64>().to_matrix());
        println!("TCO =");
        for row in m {
            println!("  {:?}", row.map(|x| x.to_f64()));
        }
    }
    Ok(0)
}

/// Run; exit status 0, or 2 through the error on bad input.
pub fn run(args: RunArgs) -> Result<i32> {
    for (flag, p) in [("--dump", &args.dump), ("--overlay", &args.overlay)] {
        if let Some(p) = p {
            check_output(flag, p, args.force)?;
        }
    }
    let dataset = match args.dataset {
        DatasetArg::Pix3d => DatasetKind::Pix3d,
        DatasetArg::Cars => DatasetKind::Cars,
    };
    let profile = match args.profile {
        ProfileArg::Paper => Profile::Paper,
        ProfileArg::Release => Profile::Release,
    };
    let mut cfg = Config::new(profile, dataset);
    cfg.mesh_points = crate::base::config::MeshPointsSource::MeshVertices;
    if let Some(n) = args.iterations {
        cfg.n_refiner = n;
    }
    let b = parse_numbers("--box", &args.bbox, 4)?;
    let mut bbox = BBox::new(b[0], b[1], b[2], b[3]);
    let mut picture = Picture::load(&args.image)?;
    let mut k_given = match &args.k {
        Some(s) => parse_k("--K", s)?,
        None => Intrinsics::new(
            cfg.f0,
            cfg.f0,
            picture.width as f64 / 2.0,
            picture.height as f64 / 2.0,
        ),
    };
    if !(bbox.x2 > bbox.x1 && bbox.y2 > bbox.y1) {
        return Err(Error::invalid("--box", "needs x2 > x1 and y2 > y1"));
    }
    if bbox.x2 <= 0.0
        || bbox.y2 <= 0.0
        || bbox.x1 >= picture.width as f64
        || bbox.y1 >= picture.height as f64
    {
        return Err(Error::invalid(
            "--box",
            format!(
                "[{}, {}, {}, {}] lies outside the {}x{} image",
                bbox.x1, bbox.y1, bbox.x2, bbox.y2, picture.width, picture.height
            ),
        ));
    }
    let target = cfg.full_image_size();
    if (picture.height, picture.width) != target {
        // SPEC 6 preprocessing to the dataset's full-image size; the box
        // follows the same affine map as the intrinsics.
        let pre = crate::stages::preprocess::release_preprocess(&picture, None, &k_given, target)?;
        let map = |u: f64, c0: f64, f0: f64, c1: f64, f1: f64| (u - c0) * (f1 / f0) + c1;
        let k1 = pre.k;
        bbox = BBox::new(
            map(bbox.x1, k_given.cx, k_given.fx, k1.cx, k1.fx),
            map(bbox.y1, k_given.cy, k_given.fy, k1.cy, k1.fy),
            map(bbox.x2, k_given.cx, k_given.fx, k1.cx, k1.fx),
            map(bbox.y2, k_given.cy, k_given.fy, k1.cy, k1.fy),
        );
        k_given = k1;
        picture = pre.image;
    }
    if args.f64 {
        run_typed::<f64>(&args, cfg, &picture, k_given, bbox)
    } else {
        run_typed::<f32>(&args, cfg, &picture, k_given, bbox)
    }
}
