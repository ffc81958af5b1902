//! The embedded demo (`focalpose demo`): a committed textured mesh, an
//! observation rendered at a known pose and focal length, and two runs of
//! the release profile: the oracle predictor (converges to the ground truth
//! in one iteration), the embedded trained networks
//! ([`crate::pipeline::trained`], an estimate), and the network predictor
//! with deterministic seeded, untrained weights (a numeric reference, not
//! an estimate: the stress case). The untrained network run's dump is
//! checked against the committed golden dump
//! `golden/demo/network_dump.safetensors`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use serde_json::{json, Value};

use crate::base::config::{Config, DatasetKind};
use crate::base::geometry::{mat_mul, transpose};
use crate::dump::compare::{compare, Report, Tolerances};
use crate::dump::Dump;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::pipeline::{
    DumpLevel, NetworkPredictor, Observation, OraclePredictor, Pipeline, Predictor, RunResult,
};
use crate::stages::network::{generate_weights, FocalPoseNet, ResNetConfig, StateDict};
use crate::stages::render::{RenderParams, Renderer};
use crate::{BBox, Error, Intrinsics, Pose, Real, Result};

/// The demo chair's OBJ, embedded in the binary (committed as
/// `golden/meshes/toy_chair/chair.obj`), so that an installed binary runs
/// the demo from any folder.
pub const DEMO_OBJ: &[u8] = include_bytes!("../../golden/meshes/toy_chair/chair.obj");
/// Its MTL file (`chair.mtl`).
pub const DEMO_MTL: &[u8] = include_bytes!("../../golden/meshes/toy_chair/chair.mtl");
/// Its texture (`chair_wood.png`).
pub const DEMO_TEXTURE: &[u8] = include_bytes!("../../golden/meshes/toy_chair/chair_wood.png");
/// The golden dump of the demo's network run, embedded for the demo's
/// check (committed as `golden/demo/network_dump.safetensors`).
pub const DEMO_GOLDEN_DUMP: &[u8] = include_bytes!("../../golden/demo/network_dump.safetensors");

/// The embedded demo mesh, loaded from memory.
pub fn demo_mesh() -> Result<Mesh> {
    Mesh::load_obj_from_bytes(
        DEMO_OBJ,
        &[("chair.mtl", DEMO_MTL)],
        &[("chair_wood.png", DEMO_TEXTURE)],
        &LoadOptions::default(),
        "embedded demo chair.obj",
    )
}

/// The demo mesh as files, for the commands that copy a mesh into a
/// dataset (`synth` without `--mesh`, `eval --demo`): the embedded bytes
/// written once into the user's cache folder
/// (`$XDG_CACHE_HOME/focalpose/demo-<hash>/`, else `~/.cache/...`, else the
/// system temporary folder), checked byte for byte on every call and
/// rewritten atomically when they differ.
pub fn demo_mesh_path() -> PathBuf {
    match demo_mesh_files() {
        Ok(p) => p,
        // Last resort: the committed copy the binary was built from.
        Err(_) => Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/meshes/toy_chair/chair.obj"),
    }
}

fn demo_mesh_files() -> Result<PathBuf> {
    let files: [(&str, &[u8]); 3] = [
        ("chair.obj", DEMO_OBJ),
        ("chair.mtl", DEMO_MTL),
        ("chair_wood.png", DEMO_TEXTURE),
    ];
    let mut h = 0u64;
    for (n, b) in files {
        h ^= crate::base::rng::fnv1a64(n.as_bytes()).rotate_left(7) ^ crate::base::rng::fnv1a64(b);
    }
    let base = std::env::var_os("XDG_CACHE_HOME")
        .map(PathBuf::from)
        .or_else(|| std::env::var_os("HOME").map(|h| PathBuf::from(h).join(".cache")))
        .unwrap_or_else(std::env::temp_dir);
    let dir = base.join("focalpose").join(format!("demo-{h:016x}"));
    std::fs::create_dir_all(&dir).map_err(|e| Error::io(&dir, e))?;
    let meta = std::fs::symlink_metadata(&dir).map_err(|e| Error::io(&dir, e))?;
    if !meta.file_type().is_dir() {
        return Err(Error::invalid(
            "demo cache",
            format!("{} is not a folder", dir.display()),
        ));
    }
    for (n, b) in files {
        let p = dir.join(n);
        let same = std::fs::symlink_metadata(&p).is_ok_and(|m| m.file_type().is_file())
            && crate::io::fs::read_file_bounded_by(&p, b.len() as u64).is_ok_and(|got| got == b);
        if !same {
            crate::io::fs::write_atomic(&p, b)?;
        }
    }
    Ok(dir.join("chair.obj"))
}

/// The committed golden dump of the network run.
pub fn golden_dump_path() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("golden/demo/network_dump.safetensors")
}

/// Seed of the demo's generated network weights.
pub const WEIGHT_SEED_COARSE: u64 = 2022;
/// Seed of the refiner's generated weights.
pub const WEIGHT_SEED_REFINER: u64 = 2023;
/// Refiner iterations of the network run (kept short; the oracle run uses
/// the profile's 15).
pub const NETWORK_REFINER_ITERATIONS: usize = 2;

/// The demo's fixed inputs.
pub struct DemoCase {
    /// Run configuration (release profile, Pix3D).
    pub config: Config,
    /// Renderer of the demo mesh.
    pub renderer: Arc<Renderer>,
    /// The observed picture (640 x 640).
    pub picture: Picture,
    /// Ground-truth pose.
    pub gt_pose: Pose<f64>,
    /// Ground-truth intrinsics.
    pub gt_k: Intrinsics<f64>,
    /// Detection box: the inclusive min/max of the ground-truth mask.
    pub bbox: BBox<f64>,
}

/// Build the demo case: load the mesh, render the observation.
pub fn demo_case() -> Result<DemoCase> {
    // The demo chair has 1923 vertices as the released loader reads it
    // (trimesh 3.5.16), under the release's 2000-point sample: the released
    // code cannot run it, so the demo takes the mesh's own vertex list.
    let config = Config {
        mesh_points: crate::base::config::MeshPointsSource::MeshVertices,
        ..Config::release(DatasetKind::Pix3d)
    };
    let mesh = demo_mesh()?;
    let renderer = Arc::new(Renderer::new(Arc::new(mesh))?);
    // Ground truth: the y-up chair upright, seen from slightly above, 1.8 m
    // away (object y maps to camera -y, image up).
    let flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    let r = mat_mul(
        &crate::base::geometry::rot_x(0.4),
        &mat_mul(&crate::base::geometry::rot_y(0.7), &flip),
    );
    let gt_pose = Pose::new(r, [0.06, -0.04, 1.8]);
    let gt_k = Intrinsics::new(720.0, 720.0, 320.0, 320.0);
    let (h, w) = config.full_image_size();
    let rend = renderer.render(&RenderParams {
        height: h,
        width: w,
        k: gt_k,
        pose: gt_pose,
        offset: config.render_offset,
        supersample: 1,
    })?;
    // Observation: the render over a deterministic checker background.
    let mut rgb = vec![0u8; 3 * h * w];
    let (mut x1, mut y1, mut x2, mut y2) = (usize::MAX, usize::MAX, 0usize, 0usize);
    for row in 0..h {
        for col in 0..w {
            let i = row * w + col;
            if rend.mask[i] {
                rgb[3 * i..3 * i + 3].copy_from_slice(&rend.image.rgb[3 * i..3 * i + 3]);
                x1 = x1.min(col);
                y1 = y1.min(row);
                x2 = x2.max(col);
                y2 = y2.max(row);
            } else {
                let checker = ((row / 40) + (col / 40)) % 2 == 0;
                let g = if checker { 170 } else { 120 } as u8;
                rgb[3 * i..3 * i + 3].copy_from_slice(&[
                    g,
                    g.saturating_add(10),
                    g.saturating_add(25),
                ]);
            }
        }
    }
    if x1 == usize::MAX {
        return Err(Error::invalid("demo", "the ground-truth render is empty"));
    }
    let bbox = BBox::new(x1 as f64, y1 as f64, x2 as f64, y2 as f64);
    Ok(DemoCase {
        config,
        renderer,
        picture: Picture::new(w, h, rgb)?,
        gt_pose,
        gt_k,
        bbox,
    })
}

/// The demo's generated weights: the documented counter-based generator
/// (`resnet::generate_weights`), with the pose head scaled by 1e-3 and its
/// bias set to the identity update (`a1 = e1, a2 = e2, vx = vy = 0,
/// vz = 1`) and the focal head scaled by 1e-3, so that untrained weights
/// give small, well-defined updates.
pub fn demo_weights(cfg: &ResNetConfig, seed: u64) -> Result<StateDict> {
    let mut sd = generate_weights(cfg, seed);
    let ident = [1.0f32, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0];
    let mut scale = |name: &str, bias: Option<&[f32]>| -> Result<()> {
        let t = sd.get_mut(name).ok_or_else(|| Error::Missing {
            what: format!("generated tensor {name}"),
        })?;
        for (i, x) in t.data_mut().iter_mut().enumerate() {
            *x = bias.and_then(|b| b.get(i).copied()).unwrap_or(0.0) + *x * 1e-3;
        }
        Ok(())
    };
    scale("pose_fc.weight", None)?;
    scale("pose_fc.bias", Some(&ident))?;
    scale("focal_length_fc.weight", None)?;
    scale("focal_length_fc.bias", None)?;
    Ok(sd)
}

/// Errors of a pose/focal estimate against the ground truth: rotation
/// angle (rad), relative translation, relative focal.
pub fn simple_errors<T: Real>(
    pose: &Pose<T>,
    k: &Intrinsics<T>,
    gt: &Pose<f64>,
    gt_k: &Intrinsics<f64>,
) -> [f64; 3] {
    let p: Pose<f64> = pose.cast();
    let d = mat_mul(&transpose(&gt.r), &p.r);
    let tr = d[0][0] + d[1][1] + d[2][2];
    let angle = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos();
    let dt = [p.t[0] - gt.t[0], p.t[1] - gt.t[1], p.t[2] - gt.t[2]];
    let n = |v: &[f64; 3]| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
    [
        angle,
        n(&dt) / n(&gt.t),
        (k.fx.to_f64() - gt_k.fx).abs() / gt_k.fx,
    ]
}

/// Run the network predictor of the demo in f32 at the given dump level.
pub fn network_run(case: &DemoCase, level: DumpLevel) -> Result<RunResult<f32>> {
    let net_cfg = ResNetConfig::resnet50();
    let coarse = FocalPoseNet::<f32>::from_state_dict(
        &net_cfg,
        &demo_weights(&net_cfg, WEIGHT_SEED_COARSE)?,
    )?;
    let refiner = FocalPoseNet::<f32>::from_state_dict(
        &net_cfg,
        &demo_weights(&net_cfg, WEIGHT_SEED_REFINER)?,
    )?;
    let mut cfg = case.config.clone();
    cfg.n_refiner = NETWORK_REFINER_ITERATIONS;
    let mut pipe = Pipeline::<f32>::new(
        cfg,
        case.renderer.clone(),
        (case.picture.height, case.picture.width),
    )?;
    pipe.dump_level = level;
    let obs = observation::<f32>(case);
    let mut pred = NetworkPredictor {
        coarse: Arc::new(coarse),
        refiner: Arc::new(refiner),
    };
    pipe.run(&obs, &mut pred)
}

/// Run the embedded trained networks ([`crate::pipeline::trained`]) on the
/// demo in f32: the release profile at their 120 x 160 input, 1 coarse +
/// the profile's 15 refiner iterations.
pub fn trained_run(case: &DemoCase, level: DumpLevel) -> Result<RunResult<f32>> {
    let (coarse, refiner) = crate::pipeline::trained::networks::<f32>()?;
    let cfg = crate::pipeline::trained::loop_config(case.config.clone());
    let mut pipe = Pipeline::<f32>::new(
        cfg,
        case.renderer.clone(),
        (case.picture.height, case.picture.width),
    )?;
    pipe.dump_level = level;
    let obs = observation::<f32>(case);
    let mut pred = NetworkPredictor { coarse, refiner };
    pipe.run(&obs, &mut pred)
}

/// Run the oracle predictor of the demo.
pub fn oracle_run<T: Real + crate::dump::IntoDumpData>(
    case: &DemoCase,
    level: DumpLevel,
) -> Result<RunResult<T>> {
    let mut pipe = Pipeline::<T>::new(
        case.config.clone(),
        case.renderer.clone(),
        (case.picture.height, case.picture.width),
    )?;
    pipe.dump_level = level;
    let obs = observation::<T>(case);
    let mut pred = OraclePredictor {
        target_pose: case.gt_pose.cast(),
        target_k: case.gt_k.cast(),
    };
    pipe.run(&obs, &mut pred as &mut dyn Predictor<T>)
}

/// The demo's observation in scalar type `T`.
pub fn observation<T: Real>(case: &DemoCase) -> Observation<T> {
    Observation {
        image: case.picture.to_tensor::<T>(),
        bbox: case.bbox.cast(),
        k: case.gt_k.cast(),
    }
}

/// Compare a dump with the golden one: bitwise where possible, else within
/// the default tolerances. Returns `(bitwise, report)`.
pub fn verify_against_golden(dump: &Dump) -> Result<(bool, Report)> {
    let golden = Dump::from_bytes(
        DEMO_GOLDEN_DUMP,
        "embedded golden/demo/network_dump.safetensors",
    )?;
    let exact = compare(dump, &golden, &Tolerances::exact());
    if exact.passed() && exact.only_in_b.is_empty() {
        return Ok((true, exact));
    }
    Ok((false, compare(dump, &golden, &Tolerances::default())))
}

fn overlay_panel(case: &DemoCase, pose: &Pose<f64>, k: &Intrinsics<f64>) -> Result<Picture> {
    crate::synth::overlay::prediction_panel(
        &case.picture,
        &case.renderer,
        case.config.render_offset,
        &case.bbox,
        Some((case.gt_pose, case.gt_k)),
        (*pose, *k),
    )
}

fn errors_json(e: [f64; 3]) -> Value {
    json!({"rotation_rad": e[0], "translation_rel": e[1], "focal_rel": e[2]})
}

/// [`simple_errors`] of every iteration's output, as JSON.
fn iteration_errors<T: Real>(r: &RunResult<T>, case: &DemoCase) -> Vec<Value> {
    r.iterations
        .iter()
        .map(|it| {
            errors_json(simple_errors(
                &it.pose_out,
                &it.k_out,
                &case.gt_pose,
                &case.gt_k,
            ))
        })
        .collect()
}

/// Run the whole demo, writing into `out_dir`. Returns the summary JSON and
/// whether the network dump matched the golden dump.
pub fn run_demo(out_dir: &Path) -> Result<(Value, bool)> {
    std::fs::create_dir_all(out_dir).map_err(|e| Error::io(out_dir, e))?;
    let case = demo_case()?;
    let oracle = oracle_run::<f64>(&case, DumpLevel::Images)?;
    oracle
        .dump
        .write(&out_dir.join("oracle_dump.safetensors"))?;
    let oracle_iters = iteration_errors(&oracle, &case);
    overlay_panel(&case, &oracle.pose.cast(), &oracle.k.cast())?
        .save_png(&out_dir.join("overlay_oracle.png"))?;

    let net = network_run(&case, DumpLevel::Images)?;
    net.dump.write(&out_dir.join("network_dump.safetensors"))?;
    overlay_panel(&case, &net.pose.cast(), &net.k.cast())?
        .save_png(&out_dir.join("overlay_network.png"))?;
    let trained = trained_run(&case, DumpLevel::Images)?;
    trained
        .dump
        .write(&out_dir.join("trained_dump.safetensors"))?;
    overlay_panel(&case, &trained.pose.cast(), &trained.k.cast())?
        .save_png(&out_dir.join("overlay_trained.png"))?;
    let trained_iters = iteration_errors(&trained, &case);
    let geometry_only = network_run(&case, DumpLevel::Geometry)?;
    let (bitwise, report) = verify_against_golden(&geometry_only.dump)?;
    let ok = report.passed();
    let summary = json!({
        "case": {
            "mesh": "embedded golden/meshes/toy_chair/chair.obj",
            "profile": "release",
            "image_size": [case.picture.height, case.picture.width],
            "gt_TCO": case.gt_pose.to_matrix4(),
            "gt_K": case.gt_k.to_matrix(),
            "box": case.bbox.to_array(),
        },
        "oracle": {
            "iterations": oracle_iters,
            "final": errors_json(simple_errors(&oracle.pose, &oracle.k, &case.gt_pose, &case.gt_k)),
        },
        "network_trained": {
            "note": "the embedded trained networks (ResNet-18 at 1/4 width, 120 x 160 input, \
                     trained on synthetic scenes of this chair: golden/train)",
            "iterations": trained_iters,
            "final_f": trained.k.fx,
            "final": errors_json(simple_errors(&trained.pose, &trained.k, &case.gt_pose, &case.gt_k)),
        },
        "network_untrained": {
            "note": "seeded untrained weights: a numeric reference, not an estimate",
            "final_f": net.k.fx,
            "final": errors_json(simple_errors(&net.pose, &net.k, &case.gt_pose, &case.gt_k)),
            "golden_dump": "embedded golden/demo/network_dump.safetensors",
            "bitwise_equal_to_golden": bitwise,
            "within_tolerance_of_golden": ok,
            "first_divergence": report.first_failure,
        },
    });
    let text = serde_json::to_string_pretty(&summary)
        .map_err(|e| Error::format("summary", e.to_string()))?;
    crate::io::fs::write_atomic(&out_dir.join("summary.json"), text.as_bytes())?;
    Ok((summary, ok))
}
