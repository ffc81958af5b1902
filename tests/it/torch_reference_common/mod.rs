//! Shared helpers of the `torch_reference_*` tests (issue 8): the cases of
//! `golden/torch_reference/cases.json` run through the Rust pipeline
//! exactly as `focalpose run` does, with the generated, head-tempered
//! weights the torch reference uses.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::sync::Arc;

use focalpose::config::{Config, DatasetKind, Profile};
use focalpose::dump::compare::{Report, Stage};
use focalpose::dump::{Dump, IntoDumpData};
use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::picture::Picture;
use focalpose::pipeline::{DumpLevel, NetworkPredictor, Observation, Pipeline};
use focalpose::render::Renderer;
use focalpose::resnet::{generate_weights, FocalPoseNet, ResNetConfig, StateDict};
use focalpose::{BBox, Intrinsics, Real};
use serde_json::Value;

/// The repository root.
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}

/// `golden/torch_reference/<rel>`.
pub fn golden(rel: &str) -> PathBuf {
    root().join("golden/torch_reference").join(rel)
}

/// Read a JSON file (a missing golden fails the test).
pub fn read_json(path: &Path) -> Value {
    let s = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("missing golden {}: {e}", path.display()));
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("bad JSON {}: {e}", path.display()))
}

/// Read a committed dump (a missing golden fails the test).
pub fn read_dump(path: &Path) -> Dump {
    Dump::read(path).unwrap_or_else(|e| panic!("missing or bad golden dump: {e}"))
}

/// The case named `name` of `cases.json`.
pub fn case(name: &str) -> Value {
    let cases = read_json(&golden("cases.json"));
    cases["cases"]
        .as_array()
        .expect("cases.json: cases")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("cases.json has no case {name}"))
        .clone()
}

/// The names of all cases.
pub fn case_names() -> Vec<String> {
    let cases = read_json(&golden("cases.json"));
    cases["cases"]
        .as_array()
        .expect("cases.json: cases")
        .iter()
        .map(|c| c["name"].as_str().expect("name").to_string())
        .collect()
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// The generated weights of `weights.py` (`temper_heads` applied): head
/// weights times 1/8 (exact), biases the identity update.
pub fn tempered_weights(cfg: &ResNetConfig, seed: u64) -> StateDict {
    let mut sd = generate_weights(cfg, seed);
    for name in ["pose_fc.weight", "focal_length_fc.weight"] {
        let t = sd.get_mut(name).expect("head weight");
        for x in t.data_mut() {
            *x *= 0.125;
        }
    }
    let b = sd.get_mut("pose_fc.bias").expect("pose_fc.bias");
    b.data_mut()
        .copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    sd.get_mut("focal_length_fc.bias")
        .expect("focal bias")
        .data_mut()[0] = 0.0;
    sd
}

/// Run case `c` in the Rust pipeline with scalar `T` (what `focalpose run
/// --dump-level LEVEL` writes, without the CLI's extra metadata). Weights:
/// `tempered_weights`, or the demo's `demo_weights` for `"weights": "demo"`.
pub fn run_case<T: Real + IntoDumpData>(c: &Value, level: DumpLevel) -> Dump {
    let profile = match c["profile"].as_str().unwrap() {
        "paper" => Profile::Paper,
        _ => Profile::Release,
    };
    let dataset = match c["dataset"].as_str().unwrap() {
        "pix3d" => DatasetKind::Pix3d,
        _ => DatasetKind::Cars,
    };
    let mut cfg = Config::new(profile, dataset);
    // The torch references take the mesh's vertex list (tobj order).
    cfg.mesh_points = focalpose::config::MeshPointsSource::MeshVertices;
    cfg.n_refiner = c["iterations"].as_u64().unwrap() as usize;
    // The embedded trained networks (issue 16) run in their own loop
    // (`run --trained`: training size, mesh vertices, focal propagated).
    let trained = c["weights"].as_str() == Some("trained");
    if trained {
        cfg = focalpose::pipeline::trained::loop_config(cfg);
    }
    let mesh = Mesh::load_obj(
        &root().join(c["mesh"].as_str().unwrap()),
        &LoadOptions::default(),
    )
    .expect("case mesh");
    let renderer = Arc::new(Renderer::new(Arc::new(mesh)).expect("renderer"));
    let picture = Picture::load(&root().join(c["image"].as_str().unwrap())).expect("case image");
    let b = nums(&c["box"]);
    let k = nums(&c["K"]);
    let mut pipe =
        Pipeline::<T>::new(cfg, renderer, (picture.height, picture.width)).expect("pipeline");
    pipe.dump_level = level;
    let obs = Observation {
        image: picture.to_tensor::<T>(),
        bbox: BBox::new(b[0], b[1], b[2], b[3]).cast(),
        k: Intrinsics::new(k[0], k[1], k[2], k[3]).cast(),
    };
    if trained {
        let (coarse, refiner) = focalpose::pipeline::trained::networks::<T>().expect("trained");
        let mut pred = NetworkPredictor { coarse, refiner };
        return pipe.run(&obs, &mut pred).expect("run").dump;
    }
    let wd = c["width_divisor"].as_u64().unwrap() as usize;
    let net_cfg = ResNetConfig::resnet50().scaled(wd);
    let demo = c["weights"].as_str() == Some("demo");
    let net = |seed: u64| {
        let sd = if demo {
            focalpose::synth::demo::demo_weights(&net_cfg, seed).expect("demo weights")
        } else {
            tempered_weights(&net_cfg, seed)
        };
        Arc::new(FocalPoseNet::<T>::from_state_dict(&net_cfg, &sd).expect("network"))
    };
    let mut pred = NetworkPredictor {
        coarse: net(c["coarse"].as_u64().unwrap()),
        refiner: net(c["refiner"].as_u64().unwrap()),
    };
    pipe.run(&obs, &mut pred).expect("run").dump
}

/// Worst `(max_abs, max_rel)` per stage of a report.
pub fn stage_worst(r: &Report, stage: Stage) -> Option<(f64, f64)> {
    let mut out: Option<(f64, f64)> = None;
    for t in r.tensors.iter().filter(|t| t.stage == stage) {
        let (a, b) = out.unwrap_or((0.0, 0.0));
        out = Some((a.max(t.max_abs), b.max(t.max_rel)));
    }
    out
}

/// The stage name used in `measured_errors.json`.
pub fn stage_name(s: Stage) -> &'static str {
    match s {
        Stage::Geometry => "geometry",
        Stage::Crop => "crop",
        Stage::Render => "render",
        Stage::Network => "network",
    }
}
