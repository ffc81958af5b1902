//! `eval --mesh-db` (issue 11): a release-profile pipeline evaluation names
//! its mesh database explicitly, as `run --mesh-db` does. The evaluated
//! image is the `chair` case of golden/released/predictor_cases.json put
//! into a one-image Pix3D-layout dataset (same picture, box, K = 720 px at
//! the image centre, the chair's files as its model); its class database
//! alone holds only the chair (1923 release vertices, under the released
//! sample_points' 2000), so the release's assertion stops it, while
//! `--mesh-db` naming the chair and the toycar (the case's database) runs
//! it. Checked against the released code itself: every per-iteration and
//! final error of the evaluation equals the error of the released
//! PosePredictor's own estimate (golden/released/predictor/dumps/
//! released_chair_n2.safetensors) scored over the released code's padded
//! points (that dump's `points/init`), within float32 rounding.

use std::path::{Path, PathBuf};
use std::process::Command;

use focalpose::dump::Dump;
use focalpose::eval::datasets::pix3d;
use focalpose::eval::metrics::{image_errors, EvalCase};
use focalpose::{Intrinsics, Pose};
use serde_json::Value;

use crate::support::{root, Scratch, EXE};

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("meshdb-{name}"))
}

fn case() -> Value {
    let p = root().join("golden/released/predictor_cases.json");
    let spec: Value = serde_json::from_str(&std::fs::read_to_string(&p).expect("golden cases"))
        .expect("cases JSON");
    spec["cases"]
        .as_array()
        .unwrap()
        .iter()
        .find(|c| c["name"] == "chair")
        .expect("chair case")
        .clone()
}

fn copy(from: &str, to: &Path) {
    std::fs::create_dir_all(to.parent().unwrap()).unwrap();
    std::fs::copy(root().join(from), to).unwrap_or_else(|e| panic!("copy {from}: {e}"));
}

/// The one-image dataset of the chair case, and its `--mesh-db` list (the
/// dataset's chair, then the committed toycar).
fn dataset(dir: &Path) -> (PathBuf, PathBuf) {
    let c = case();
    let ds = dir.join("pix3d");
    copy(c["image"].as_str().unwrap(), &ds.join("img/chair/0001.png"));
    copy(
        "golden/datasets/pix3d_mini/mask/chair/0001.png",
        &ds.join("mask/chair/0001.png"),
    );
    let model = ds.join("model/chair/toy_chair");
    copy(
        "golden/meshes/toy_chair/chair.obj",
        &model.join("model.obj"),
    );
    copy(
        "golden/meshes/toy_chair/chair.mtl",
        &model.join("chair.mtl"),
    );
    copy(
        "golden/meshes/toy_chair/chair_wood.png",
        &model.join("chair_wood.png"),
    );
    // The pix3d_mini chair entry with the case's picture, box and K
    // (focal_length 36 mm x 640 px / 32 mm = 720 px).
    let mini: Value = serde_json::from_str(
        &std::fs::read_to_string(root().join("golden/datasets/pix3d_mini/pix3d.json")).unwrap(),
    )
    .unwrap();
    let mut e = mini
        .as_array()
        .unwrap()
        .iter()
        .find(|e| e["category"] == "chair")
        .unwrap()
        .clone();
    e["bbox"] = c["box"].clone();
    e["focal_length"] = 36.0.into();
    std::fs::write(
        ds.join("pix3d.json"),
        serde_json::to_string(&Value::Array(vec![e])).unwrap(),
    )
    .unwrap();
    let list = dir.join("meshdb.txt");
    std::fs::write(
        &list,
        format!(
            "# the chair case's database: the chair, padded to the toycar\npix3d/model/chair/toy_chair/model.obj\n{}\n",
            root().join("golden/torch_reference/inputs/toycar.obj").display()
        ),
    )
    .unwrap();
    (ds, list)
}

fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

fn eval(args: &[&str]) -> (i32, String, String) {
    let o = Command::new(EXE).arg("eval").args(args).output().unwrap();
    (
        o.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

/// CSV rows (header skipped) as fields.
fn rows(path: &Path) -> Vec<Vec<String>> {
    let t = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    t.lines()
        .skip(1)
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect()
}

fn pose_of(m: &[f64]) -> Pose<f64> {
    Pose::new(
        [[m[0], m[1], m[2]], [m[4], m[5], m[6]], [m[8], m[9], m[10]]],
        [m[3], m[7], m[11]],
    )
}

#[test]
fn eval_mesh_db_runs_the_released_database_and_matches_the_released_code() {
    let dir = tmpdir("chair");
    let (ds, list) = dataset(&dir);
    let (coarse, refiner) = crate::released_predictor::weights();
    let ds_s = ds.to_str().unwrap();
    let base = |out: &Path| -> Vec<String> {
        [
            "--pix3d",
            ds_s,
            "--profile",
            "release",
            "--predictor",
            "network",
            "--coarse",
            coarse.to_str().unwrap(),
            "--refiner",
            refiner.to_str().unwrap(),
            "--iterations",
            "2",
            "--quiet",
            "--out",
            out.to_str().unwrap(),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };

    // The class database alone: the release's assertion, named.
    let out0 = dir.join("out_class_db");
    let (code, _, err) = eval(&strs(&base(&out0)));
    assert_eq!(code, 1, "{err}");
    let f = std::fs::read_to_string(out0.join("failures.csv")).unwrap();
    assert!(
        f.contains("2000") && f.contains("1923") && f.contains("assert"),
        "{f}"
    );

    // --mesh-db: the chair padded to the toycar, as the released database.
    let out1 = dir.join("out_mesh_db");
    let mut a = base(&out1);
    a.extend(["--mesh-db".to_string(), list.display().to_string()]);
    let (code, _, err) = eval(&strs(&a));
    assert_eq!(code, 0, "{err}");

    // The released code's estimate of the same case, scored over its points.
    let released =
        Dump::read(&root().join("golden/released/predictor/dumps/released_chair_n2.safetensors"))
            .expect("released dump (golden/released/predictor.py)");
    let p = released.get_f64("points/init").unwrap();
    let points: Vec<[f64; 3]> = p.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    assert_eq!(points.len(), 2522, "the chair padded to the toycar");
    let data = pix3d::load(&ds, &ds.join("pix3d.json"), &[], None).unwrap();
    let s = &data.samples[0];
    assert_eq!(
        [s.k.fx, s.k.fy, s.k.cx, s.k.cy],
        [720.0, 720.0, 320.0, 320.0]
    );
    assert_eq!(s.bbox.to_array(), [188.0, 118.0, 482.0, 533.0]);
    let expected = |it: &str| {
        let t = released.get_f64(&format!("{it}/TCO_out")).unwrap();
        let k = released.get_f64(&format!("{it}/K_out")).unwrap();
        image_errors(&EvalCase {
            pose_gt: s.pose,
            k_gt: s.k,
            pose_pred: pose_of(&t),
            k_pred: Intrinsics::new(k[0], k[4], k[2], k[5]),
            points: &points,
            box_gt: s.bbox,
            box_pred: s.bbox,
            img_hw: (640, 640),
        })
        .unwrap()
    };
    let close = |what: &str, got: &str, want: f64| {
        let g: f64 = got.parse().unwrap();
        assert!(
            (g - want).abs() <= 1e-4 * want.abs() + 1e-6,
            "{what}: eval {g} vs released {want}"
        );
    };
    let check = |what: &str, fields: &[String], e: &focalpose::eval::metrics::PoseErrors<f64>| {
        let n = fields.len();
        // ..., e_r, e_t, e_rt, e_f, e_p, iou
        for (j, (name, v)) in [
            ("e_r", e.e_r),
            ("e_t", e.e_t),
            ("e_rt", e.e_rt),
            ("e_f", e.e_f),
            ("e_p", e.e_p),
        ]
        .into_iter()
        .enumerate()
        {
            close(&format!("{what} {name}"), &fields[n - 6 + j], v);
        }
    };
    let iters = rows(&out1.join("iterations.csv"));
    assert_eq!(iters.len(), 3, "1 coarse + 2 refiner iterations");
    for (i, r) in iters.iter().enumerate() {
        check(
            &format!("iteration {}", i + 1),
            r,
            &expected(&format!("iter{:02}", i + 1)),
        );
    }
    let fin = rows(&out1.join("errors.csv"));
    assert_eq!(fin.len(), 1);
    check("final", &fin[0], &expected("iter03"));
    // Not vacuous: the estimate is far from the GT, and the padding
    // matters for e_p (the chair's own 1923 points give another mean).
    let e = expected("iter03");
    assert!(e.e_r > 0.1 && e.e_p > 0.01, "{e:?}");
    let own: Vec<[f64; 3]> = points[..1923].to_vec();
    let t = released.get_f64("iter03/TCO_out").unwrap();
    let k = released.get_f64("iter03/K_out").unwrap();
    let e_own = image_errors(&EvalCase {
        pose_gt: s.pose,
        k_gt: s.k,
        pose_pred: pose_of(&t),
        k_pred: Intrinsics::new(k[0], k[4], k[2], k[5]),
        points: &own,
        box_gt: s.bbox,
        box_pred: s.bbox,
        img_hw: (640, 640),
    })
    .unwrap();
    // (0.09 % here: over 5 times the comparison's tolerance above)
    assert!(
        (e_own.e_p - e.e_p).abs() > 5.0 * (1e-4 * e.e_p + 1e-6),
        "padding changes e_p: {} vs {}",
        e_own.e_p,
        e.e_p
    );
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn eval_mesh_db_bad_input() {
    let dir = tmpdir("bad");
    let (ds, list) = dataset(&dir);
    let ds_s = ds.to_str().unwrap();
    let out = dir.join("out");
    let out_s = out.to_str().unwrap();
    let list_s = list.to_str().unwrap();
    // Unused by mesh-vertices points: refused before anything is written.
    let (code, _, err) = eval(&[
        "--pix3d",
        ds_s,
        "--profile",
        "release",
        "--mesh-points",
        "mesh-vertices",
        "--mesh-db",
        list_s,
        "--iterations",
        "1",
        "--quiet",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--mesh-db") && err.contains("release-trimesh"),
        "{err}"
    );
    assert!(!out.exists());
    // The paper scoring of predictions neither.
    let preds = dir.join("preds.jsonl");
    std::fs::write(&preds, "").unwrap();
    let (code, _, err) = eval(&[
        "--pix3d",
        ds_s,
        "--predictions",
        preds.to_str().unwrap(),
        "--mesh-db",
        list_s,
        "--quiet",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--mesh-db"), "{err}");
    // A missing list file.
    let (code, _, err) = eval(&[
        "--pix3d",
        ds_s,
        "--profile",
        "release",
        "--mesh-db",
        dir.join("nope.txt").to_str().unwrap(),
        "--iterations",
        "1",
        "--quiet",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("nope.txt"), "{err}");
    // A database without the image's mesh: that image fails, named.
    let other = dir.join("other.txt");
    std::fs::write(
        &other,
        format!(
            "{}\n",
            root()
                .join("golden/torch_reference/inputs/toycar.obj")
                .display()
        ),
    )
    .unwrap();
    let (code, _, err) = eval(&[
        "--pix3d",
        ds_s,
        "--profile",
        "release",
        "--predictor",
        "oracle",
        "--mesh-db",
        other.to_str().unwrap(),
        "--iterations",
        "1",
        "--quiet",
        "--out",
        out_s,
    ]);
    assert_eq!(code, 1, "{err}");
    let f = std::fs::read_to_string(out.join("failures.csv")).unwrap();
    assert!(f.contains("does not contain mesh"), "{f}");
    let _ = std::fs::remove_dir_all(&dir);
}
