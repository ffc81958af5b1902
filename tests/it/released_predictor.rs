//! Fresh `focalpose run` against the released FocalPose code's own dumps
//! (issue 11): golden/released/predictor.py built the released coarse and
//! refiner `PosePredictor`s (ponimatkin/focalpose: `load_pose_model`,
//! `MeshDataBase(...).batched()` with trimesh 3.5.16, the evaluation's
//! `TCO_init_from_boxes_zup_autodepth`, coarse 1 iteration + refiner n)
//! with generated full-width ResNet-50 weights, took the renders from a Rust
//! dump and wrote the stages through golden/torch_reference/hook.py, for
//! every case of golden/released/predictor_cases.json and both refiner
//! iteration counts. Each test runs the binary on the same inputs with the
//! same weights (generated here by the Rust generator and the same head
//! transform), release profile, release-trimesh points (`--mesh-db` as the
//! case names it), and asserts:
//! - `compare` passes at the default tolerances, every tensor of the
//!   released dump present in the fresh one (the first divergence is named
//!   otherwise);
//! - everything the first iteration computes before the network (the
//!   release's points, the initialisation, boxes, crop intrinsics, the
//!   roi_align crop) is bit for bit the released values, as recorded in
//!   golden/released/predictor.json; the full list of bitwise tensors is
//!   printed per case;
//! - the fresh run's points are bit for bit those of golden/release_points
//!   (trimesh 3.5.16 run by its own generator): `two_tone` (2462 release
//!   vertices), `quad_torus` (2303) and the toycar (2522) alone, the chair
//!   (1923) padded in the `batched_pair` database;
//! - the weights move the pose visibly: every iteration of the released
//!   dump rotates by more than half a degree and changes the focal length
//!   by more than 0.3 %.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::OnceLock;

use focalpose::dump::compare::{compare_with, Tolerances};
use focalpose::dump::Dump;
use focalpose::resnet::{generate_weights, ResNetConfig};
use serde_json::Value;

use crate::support::{root, EXE};

fn golden(rel: &str) -> PathBuf {
    root().join("golden/released").join(rel)
}

fn read_json(p: &Path) -> Value {
    let s = std::fs::read_to_string(p).unwrap_or_else(|e| {
        panic!(
            "missing golden {} ({e}): run golden/released/predictor.py",
            p.display()
        )
    });
    serde_json::from_str(&s).unwrap_or_else(|e| panic!("bad JSON {}: {e}", p.display()))
}

fn spec() -> Value {
    read_json(&golden("predictor_cases.json"))
}

fn case(name: &str) -> Value {
    spec()["cases"]
        .as_array()
        .expect("cases")
        .iter()
        .find(|c| c["name"] == name)
        .unwrap_or_else(|| panic!("predictor_cases.json has no case {name}"))
        .clone()
}

/// The head transform `visible` of golden/torch_reference/weights.py:
/// pose head weights x 1/8 (exact), focal head weights as generated, biases
/// the identity update.
fn visible_weights(seed: u64, path: &Path) {
    let mut sd = generate_weights(&ResNetConfig::resnet50(), seed);
    for x in sd.get_mut("pose_fc.weight").expect("pose_fc").data_mut() {
        *x *= 0.125;
    }
    sd.get_mut("pose_fc.bias")
        .expect("pose_fc.bias")
        .data_mut()
        .copy_from_slice(&[1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]);
    sd.get_mut("focal_length_fc.bias")
        .expect("focal bias")
        .data_mut()[0] = 0.0;
    sd.save_safetensors(path).expect("write weights");
}

/// The coarse and refiner weight files of the spec, written once per test
/// process into Cargo's scratch folder for integration tests
/// (`target/tmp`): the names depend on the seeds only, so a rerun
/// replaces them (each is written to a file of its own and renamed into
/// place) and the suite leaves no copies in the system temp directory.
pub(crate) fn weights() -> &'static (PathBuf, PathBuf) {
    static W: OnceLock<(PathBuf, PathBuf)> = OnceLock::new();
    W.get_or_init(|| {
        let s = spec();
        assert_eq!(
            s["weights"], "visible",
            "the Rust side implements `visible`"
        );
        let d = Path::new(env!("CARGO_TARGET_TMPDIR")).join("released_predictor");
        std::fs::create_dir_all(&d).unwrap();
        let mut out = Vec::new();
        for stage in ["coarse", "refiner"] {
            let seed = s[stage].as_u64().expect("seed");
            let p = d.join(format!("visible_{stage}_{seed}.safetensors"));
            let part = d.join(format!(
                "visible_{stage}_{seed}.{}.part",
                std::process::id()
            ));
            visible_weights(seed, &part);
            std::fs::rename(&part, &p).expect("move the weights into place");
            out.push(p);
        }
        (out[0].clone(), out[1].clone())
    })
}

fn join(v: &Value) -> String {
    v.as_array()
        .expect("numbers")
        .iter()
        .map(|x| format!("{:?}", x.as_f64().expect("number")))
        .collect::<Vec<_>>()
        .join(",")
}

/// `focalpose run` on the case, as predictor.py ran it.
fn fresh_run(c: &Value, n_refiner: u64) -> Dump {
    let (coarse, refiner) = weights();
    let scratch = crate::support::Scratch::new("released");
    let out = scratch.join(format!(
        "{}-n{n_refiner}.safetensors",
        c["name"].as_str().unwrap()
    ));
    let r = |k: &str| root().join(c[k].as_str().unwrap());
    let mut cmd = Command::new(EXE);
    cmd.arg("run")
        .arg("--image")
        .arg(r("image"))
        .arg("--mesh")
        .arg(r("mesh"))
        .args(["--box", &join(&c["box"]), "--K", &join(&c["K"])])
        .args([
            "--profile",
            "release",
            "--dataset",
            c["dataset"].as_str().unwrap(),
        ])
        .args(["--iterations", &n_refiner.to_string()])
        .arg("--coarse")
        .arg(coarse)
        .arg("--refiner")
        .arg(refiner)
        .args(["--arch", "resnet50", "--dump-level", "images", "--force"])
        .arg("--dump")
        .arg(&out);
    if c.get("mesh_db").is_some() {
        cmd.arg("--mesh-db").arg(r("mesh_db"));
    }
    let o = cmd.output().expect("run focalpose");
    assert!(
        o.status.success(),
        "focalpose run failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    Dump::read(&out).expect("fresh dump")
}

fn mat(d: &Dump, name: &str) -> Vec<f64> {
    d.get_f64(name)
        .unwrap_or_else(|e| panic!("released dump lacks {name}: {e}"))
}

/// Per iteration of a dump: (rotation between TCO_in and TCO_out in
/// degrees, relative focal change).
fn motion(d: &Dump) -> Vec<(f64, f64)> {
    let mut out = Vec::new();
    for i in 1.. {
        let p = format!("iter{i:02}");
        if d.get(&format!("{p}/TCO_in")).is_none() {
            break;
        }
        let a = mat(d, &format!("{p}/TCO_in"));
        let b = mat(d, &format!("{p}/TCO_out"));
        // trace(Ra^T Rb) over the 4 x 4 row-major matrices
        let mut tr = 0.0;
        for r in 0..3 {
            for k in 0..3 {
                tr += a[r * 4 + k] * b[r * 4 + k];
            }
        }
        let ang = ((tr - 1.0) / 2.0).clamp(-1.0, 1.0).acos().to_degrees();
        let f0 = mat(d, &format!("{p}/K_in"))[0];
        let f1 = mat(d, &format!("{p}/K_out"))[0];
        out.push((ang, f1 / f0 - 1.0));
    }
    out
}

/// The trimesh 3.5.16 points of golden/release_points (generate.py, run
/// apart from the released predictor) for a case: `(init, crop)` widened
/// from float32, and the release vertex count of the case's mesh. A mesh
/// alone is its own entry; the chair's database (chair, toycar) is the
/// golden's `batched_pair`.
fn release_points_golden(c: &Value) -> (Vec<f64>, Vec<f64>, u64) {
    let dir = root().join("golden/release_points");
    let idx: Value =
        serde_json::from_slice(&std::fs::read(dir.join("index.json")).expect("golden index.json"))
            .unwrap();
    let blob = std::fs::read(dir.join("release_points.safetensors")).expect("golden points");
    let st = safetensors::SafeTensors::deserialize(&blob).unwrap();
    let f32s = |k: &str, take: usize| -> Vec<f64> {
        let t = st.tensor(k).unwrap_or_else(|_| panic!("golden tensor {k}"));
        let v: Vec<f64> = t
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap()) as f64)
            .collect();
        v[..take.min(v.len())].to_vec()
    };
    let mesh = c["mesh"].as_str().unwrap();
    let (name, entry) = idx["meshes"]
        .as_object()
        .unwrap()
        .iter()
        .find(|(_, e)| e["path"] == mesh)
        .unwrap_or_else(|| panic!("{mesh} is not in golden/release_points"));
    let count = entry["vertex_count"].as_u64().unwrap();
    if c.get("mesh_db").is_none() {
        return (
            f32s(&format!("{name}.vertices_f32"), usize::MAX),
            f32s(&format!("{name}.sample_points_f32"), usize::MAX),
            count,
        );
    }
    let pair = &idx["batched"]["pair"];
    assert_eq!(
        pair["meshes"],
        serde_json::json!(["toy_chair", "toycar"]),
        "the chair case's database is the golden's batched_pair"
    );
    assert_eq!(pair["meshes"][0].as_str(), Some(name.as_str()));
    let n_pad = pair["n_pad"].as_u64().unwrap() as usize;
    (
        f32s("batched_pair.points_f32", 3 * n_pad),
        f32s("batched_pair.sample_points_f32", 3 * 2000),
        count,
    )
}

/// The names the first iteration computes before the network.
const PRE_NETWORK: [&str; 9] = [
    "points/init",
    "points/crop",
    "init/TCO",
    "init/K",
    "iter01/TCO_in",
    "iter01/K_in",
    "iter01/box_render",
    "iter01/box_crop",
    "iter01/K_crop_in",
];

fn check(name: &str) {
    let c = case(name);
    let s = spec();
    let summary = read_json(&golden("predictor.json"));
    let rec = &summary["cases"][name];
    assert!(rec.is_object(), "predictor.json has no case {name}");
    let counts: Vec<u64> = s["n_refiner"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_u64().unwrap())
        .collect();
    assert!(counts.len() >= 2, "two iteration counts per case");
    let mut lines = Vec::new();
    for &n in &counts {
        let released = Dump::read(&golden(&format!(
            "predictor/dumps/released_{name}_n{n}.safetensors"
        )))
        .unwrap_or_else(|e| {
            panic!("missing released dump ({e}): run golden/released/predictor.py")
        });
        assert_eq!(
            released.meta.get("producer").and_then(Value::as_str),
            Some("golden/released/predictor.py")
        );
        assert_eq!(
            released.meta.get("n_refiner").and_then(Value::as_u64),
            Some(n)
        );
        let fresh = fresh_run(&c, n);
        // The points of the fresh run are trimesh's own (the release_points
        // golden, a second, separate run of the released loader), bit for
        // bit; every mesh alone has at least the released 2000 points.
        let (init, crop, count) = release_points_golden(&c);
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        for (tname, want) in [("points/init", &init), ("points/crop", &crop)] {
            let got = fresh.get_f64(tname).expect("fresh points");
            assert_eq!(got.len(), want.len(), "{name}: {tname}");
            assert!(
                bits(&got) == bits(want),
                "{name}: {tname} differs from trimesh"
            );
        }
        assert_eq!(crop.len(), 3 * 2000);
        if c.get("mesh_db").is_none() {
            assert!(count >= 2000, "{name}: {count} release vertices");
            assert_eq!(init.len() as u64, 3 * count);
        } else {
            assert!(count < 2000, "{name}: the padded case");
            assert!(init.len() as u64 > 3 * count);
        }
        // The hook records no projected points; the committed dumps keep the
        // images of the first iteration of the smaller count only.
        let allowed = [
            "iter*/points_uv".to_string(),
            "iter*/crop".to_string(),
            "iter*/render".to_string(),
        ];
        let r = compare_with(&released, &fresh, &Tolerances::default(), &allowed);
        assert!(
            r.passed(),
            "{name} n_refiner={n}: the fresh run diverges from the released code at {:?}\n{}",
            r.first_failure,
            r.to_text()
        );
        assert!(
            r.only_in_a.is_empty(),
            "{name} n_refiner={n}: released tensors missing in the fresh run: {:?}",
            r.only_in_a
        );
        let iters = 1 + n as usize;
        assert_eq!(
            r.tensors.len(),
            released.tensors().len(),
            "{name}: every released tensor compared"
        );
        // points 2 + init 2 + 11 per iteration + final 2 (+ crop, render)
        assert!(
            r.tensors.len() >= 6 + 11 * iters,
            "{name}: {}",
            r.tensors.len()
        );
        let with_images = n == *counts.iter().min().unwrap();
        for img in ["iter01/crop", "iter01/render"] {
            assert_eq!(
                r.tensors.iter().any(|t| t.name == img),
                with_images,
                "{name} n={n}: {img}"
            );
        }
        let bitwise: Vec<&str> = r
            .tensors
            .iter()
            .filter(|t| t.max_abs == 0.0 && !t.shape_mismatch)
            .map(|t| t.name.as_str())
            .collect();
        let mut must = PRE_NETWORK.to_vec();
        if with_images {
            must.push("iter01/crop");
        }
        let recorded: Vec<&str> = rec["dumps"][format!("n{n}")]["bitwise"]
            .as_array()
            .expect("recorded bitwise list")
            .iter()
            .map(|v| v.as_str().unwrap())
            .collect();
        for m in &must {
            assert!(
                recorded.contains(m),
                "{name}: {m} was not bitwise when recorded"
            );
            assert!(
                bitwise.contains(m),
                "{name} n={n}: {m} is no longer bit for bit the released value"
            );
        }
        // The weights move the pose: degrees and percent per iteration.
        let mv = motion(&released);
        assert_eq!(mv.len(), iters, "{name}: iterations in the released dump");
        for (i, (deg, df)) in mv.iter().enumerate() {
            assert!(
                *deg > 0.5 && df.abs() > 0.003,
                "{name} iteration {}: rotation {deg:.3} deg, focal {:.3} %",
                i + 1,
                100.0 * df
            );
        }
        let worst = r.tensors.iter().map(|t| t.max_rel).fold(0.0f64, f64::max);
        lines.push(format!(
            "{name} n_refiner={n}: pass, {}/{} bitwise (worst rel {worst:.2e}): {}",
            bitwise.len(),
            r.tensors.len(),
            bitwise.join(" ")
        ));
    }
    eprintln!("{}", lines.join("\n"));
}

#[test]
fn every_case_is_recorded_and_passed() {
    let s = spec();
    let summary = read_json(&golden("predictor.json"));
    let names: Vec<&str> = s["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["name"].as_str().unwrap())
        .collect();
    assert_eq!(names, ["chair", "two_tone", "quad_torus", "cars_toycar"]);
    assert!(summary["release_commit"]
        .as_str()
        .is_some_and(|c| c.len() == 40));
    assert_eq!(summary["versions"]["trimesh"], "3.5.16");
    for n in names {
        for (k, d) in summary["cases"][n]["dumps"].as_object().unwrap() {
            assert_eq!(d["passed"], true, "{n} {k}: recorded run did not pass");
        }
    }
}

/// The demo chair (1923 release vertices) in a database with the toycar:
/// padded to 2522 points by the release's seeded duplicates.
#[test]
fn chair() {
    check("chair");
}

/// Two materials, shared positions with distinct UVs.
#[test]
fn two_tone() {
    check("two_tone");
}

/// All quads, absolute and relative indices.
#[test]
fn quad_torus() {
    check("quad_torus");
}

/// The cars setting: 300 x 200 input, crop aspect 1.5, 240 x 320 network.
#[test]
fn cars_toycar() {
    check("cars_toycar");
}
