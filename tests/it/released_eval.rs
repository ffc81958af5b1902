//! Release-profile scoring against the released evaluation itself
//! (golden/released/generate.py ran `run_pose_evaluation.py:evaluate` of
//! ponimatkin/focalpose with the detector and networks stubbed to return
//! golden/released/predictions.jsonl, on the eval fixture): per-image errors
//! within float32 rounding, the Acc decisions identical, the GT K and box of
//! the released frame, the per-class table entries; the CLI's
//! `eval --predictions --profile release`; and each ingredient of the
//! release scoring (the MeshDataBase points, the released frame) shown to
//! matter on this fixture.

use std::path::PathBuf;

use focalpose::eval::datasets::{pix3d, Dataset};
use focalpose::eval::metrics::{aggregate, image_errors, EvalCase, PoseErrors};
use focalpose::eval::*;
use serde_json::Value;

use crate::support::EXE;

fn fixture() -> PathBuf {
    crate::support::root().join("golden/eval/fixture")
}

fn golden_dir() -> PathBuf {
    crate::support::root().join("golden/released")
}

fn expected() -> Value {
    let p = golden_dir().join("expected.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| {
        panic!(
            "{} missing ({e}): run golden/released/generate.py",
            p.display()
        )
    });
    serde_json::from_str(&text).unwrap()
}

fn dataset() -> Dataset {
    let r = fixture();
    pix3d::load(
        &r,
        &r.join("pix3d.json"),
        &[],
        Some(&golden_dir().join("pix3d_test_list.txt")),
    )
    .unwrap()
}

fn release_meshes(ds: &Dataset) -> MeshDb {
    let mut m = MeshDb::new(Default::default());
    m.set_release_points(ReleasePoints::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Pix3d,
    ));
    m
}

fn predictions() -> Vec<PredictionEntry> {
    read_predictions(&golden_dir().join("predictions.jsonl")).unwrap()
}

fn score_release() -> EvalResults {
    let ds = dataset();
    let meshes = release_meshes(&ds);
    let scoring = Scoring::release(focalpose::config::DatasetKind::Pix3d);
    score_predictions_with(&ds, &predictions(), &meshes, scoring, None, false).unwrap()
}

fn num(v: &Value, k: &str) -> f64 {
    v[k].as_f64().unwrap_or_else(|| panic!("key {k} in {v}"))
}

/// Float32 rounding of the released computation: its points, poses and K
/// are float32 and its means float32 sums, so a value agrees with the f64
/// one to a few float32 ulps of the terms it is built from.
const REL: f64 = 2e-5;
const ABS: f64 = 1e-6;

fn within_f32(a: f64, b: f64) -> bool {
    (a - b).abs() <= REL * b.abs() + ABS
}

/// `np.radians(30)`, the released `R_acc_30_deg` threshold.
const ACC_R: f64 = 30.0 * std::f64::consts::PI / 180.0;

fn released(e: &Value) -> PoseErrors<f64> {
    PoseErrors {
        e_r: num(e, "e_r"),
        e_t: num(e, "e_t"),
        e_rt: num(e, "e_rt"),
        e_f: num(e, "e_f"),
        e_p: num(e, "e_p"),
        iou: num(e, "iou"),
    }
}

fn decisions(e: &PoseErrors<f64>) -> [bool; 3] {
    [e.e_r <= ACC_R, e.e_p <= 0.1, e.iou > 0.5]
}

#[test]
fn release_scoring_matches_the_released_evaluate() {
    let exp = expected();
    let gold = exp["images"].as_array().unwrap();
    let res = score_release();
    assert!(res.failures.is_empty(), "{:?}", res.failures);
    assert_eq!(res.images.len(), gold.len());
    let mut worst = 0.0f64;
    for (r, g) in res.images.iter().zip(gold) {
        assert_eq!(r.id, g["id"].as_str().unwrap());
        assert_eq!(r.category, g["category"].as_str().unwrap());
        let want = released(g);
        let got = r.errors;
        for (name, a, b) in [
            ("e_r", got.e_r, want.e_r),
            ("e_t", got.e_t, want.e_t),
            ("e_rt", got.e_rt, want.e_rt),
            ("e_f", got.e_f, want.e_f),
            ("e_p", got.e_p, want.e_p),
            ("iou", got.iou, want.iou),
        ] {
            assert!(within_f32(a, b), "{} {name}: {a:?} vs released {b:?}", r.id);
            worst = worst.max((a - b).abs() / b.abs().max(1e-12));
        }
        assert_eq!(
            decisions(&got),
            decisions(&want),
            "{}: Acc_R / Acc_P / Acc_D decisions",
            r.id
        );
    }
    eprintln!("release scoring: worst relative difference {worst:.2e}");
}

#[test]
fn release_frame_gt_matches_the_released_augmentation() {
    let exp = expected();
    let ds = dataset();
    for g in exp["images"].as_array().unwrap() {
        let id = g["id"].as_str().unwrap();
        let s = ds.samples.iter().find(|s| s.id == id).unwrap();
        let (k, b) = release_gt(s, (640, 640)).unwrap();
        let kg = &g["K_gt"];
        let kk = |r: usize, c: usize| kg[r][c].as_f64().unwrap();
        assert_eq!(
            [k.fx, k.fy, k.cx, k.cy],
            [kk(0, 0), kk(1, 1), kk(0, 2), kk(1, 2)],
            "{id}: K"
        );
        let bg: Vec<f64> = g["bbox_gt"]
            .as_array()
            .unwrap()
            .iter()
            .map(|v| v.as_f64().unwrap())
            .collect();
        assert_eq!(
            b.to_array().to_vec(),
            bg,
            "{id}: GT box from the resized mask"
        );
        // The fixture's images are 4:3, 3:4 and 800x600: the recomputed box
        // is never the annotation box.
        assert_ne!(b, s.bbox, "{id}");
    }
}

#[test]
fn release_table_entries_match_the_released_log_dict() {
    let exp = expected();
    let res = score_release();
    let t = table(&res).unwrap();
    for (class, want) in exp["classes"].as_object().unwrap() {
        let log = &want["log_dict"];
        let (_, a) = t
            .raw
            .iter()
            .find(|(l, _)| l == class)
            .unwrap_or_else(|| panic!("class {class} in the table"));
        assert_eq!(a.n as u64, want["n"].as_u64().unwrap());
        for (name, got, key) in [
            ("MedErr_R", a.median_e_r, "R_err_median"),
            ("MedErr_t", a.median_e_t, "t_err_median"),
            ("MedErr_f", a.median_e_f, "f_err_median"),
            ("MedErr_Rt", a.median_e_rt, "Rt_err_median"),
            ("MedErr_P", a.median_e_p, "proj_err_median"),
        ] {
            let w = num(log, key);
            assert!(
                within_f32(got, w),
                "{class} {name}: {got:?} vs released {w:?}"
            );
        }
        assert_eq!(a.acc_r, num(log, "R_acc_30_deg"), "{class} Acc_R");
        assert_eq!(a.acc_p, num(log, "proj_acc_0.1"), "{class} Acc_P");
        assert_eq!(a.acc_d, num(log, "acc_0.5"), "{class} Acc_D");
        let row = t.rows.iter().find(|r| &r.label == class).unwrap();
        assert_eq!(row.acc_p, 100.0 * num(log, "proj_acc_0.1"));
        assert!(within_f32(
            row.med_r_deg,
            num(log, "R_err_median").to_degrees()
        ));
    }
}

#[test]
fn cli_scores_release_predictions_like_the_released_evaluate() {
    let exp = expected();
    let out = crate::support::Scratch::new("released-eval").file("out");
    let st = std::process::Command::new(EXE)
        .args(["eval", "--quiet", "--pix3d"])
        .arg(fixture())
        .arg("--test-list")
        .arg(golden_dir().join("pix3d_test_list.txt"))
        .arg("--predictions")
        .arg(golden_dir().join("predictions.jsonl"))
        .args(["--profile", "release", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    assert_eq!(
        st.status.code(),
        Some(0),
        "{}",
        String::from_utf8_lossy(&st.stderr)
    );
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    let rows = t["rows"].as_array().unwrap();
    for (class, want) in exp["classes"].as_object().unwrap() {
        let row = rows.iter().find(|r| r["label"] == class.as_str()).unwrap();
        let log = &want["log_dict"];
        assert_eq!(
            num(row, "acc_p"),
            100.0 * num(log, "proj_acc_0.1"),
            "{class}"
        );
        assert_eq!(
            num(row, "acc_r"),
            100.0 * num(log, "R_acc_30_deg"),
            "{class}"
        );
        assert_eq!(num(row, "acc_d"), 100.0 * num(log, "acc_0.5"), "{class}");
        assert!(within_f32(
            num(row, "med_rt_x10"),
            10.0 * num(log, "Rt_err_median")
        ));
        assert!(within_f32(
            num(row, "med_p_x100"),
            100.0 * num(log, "proj_err_median")
        ));
    }
    let _ = std::fs::remove_dir_all(&out);
}

/// Each ingredient of the release scoring changes the errors beyond the
/// float32 tolerance on this fixture: scoring with tobj's vertices instead
/// of the MeshDataBase points, or with the annotation's box and image
/// diagonal instead of the released frame's, disagrees with the released
/// evaluate.
#[test]
fn each_release_ingredient_matters() {
    let exp = expected();
    let gold = exp["images"].as_array().unwrap();
    let ds = dataset();
    let preds = predictions();
    let release = release_meshes(&ds);
    let tobj = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Pix3d,
        &Default::default(),
    )
    .unwrap();
    let mut off_points = 0;
    let mut off_frame = 0;
    let mut flips = 0;
    for g in gold {
        let id = g["id"].as_str().unwrap();
        let s = ds.samples.iter().find(|s| s.id == id).unwrap();
        let p = preds.iter().find(|p| p.id == id).unwrap();
        let want = released(g);
        let (k_gt, box_gt) = release_gt(s, (640, 640)).unwrap();
        let pts = release.release_metric_points(&s.mesh_id).unwrap();
        let mesh = tobj.mesh(&s.mesh_id).unwrap();
        let case = |points: &[[f64; 3]], box_gt, img_hw| {
            image_errors(&EvalCase {
                pose_gt: s.pose,
                k_gt,
                pose_pred: p.pose,
                k_pred: p.k,
                points,
                box_gt,
                box_pred: p.bbox,
                img_hw,
            })
            .unwrap()
        };
        let good = case(&pts, box_gt, (640, 640));
        assert!(within_f32(good.e_rt, want.e_rt), "{id}");
        let with_tobj = case(mesh.vertices(), box_gt, (640, 640));
        if !within_f32(with_tobj.e_rt, want.e_rt) || !within_f32(with_tobj.e_p, want.e_p) {
            off_points += 1;
        }
        if decisions(&with_tobj) != decisions(&want) {
            flips += 1;
        }
        let annotation = case(&pts, s.bbox, s.image_size);
        if !within_f32(annotation.e_rt, want.e_rt) {
            off_frame += 1;
        }
    }
    assert!(
        off_points > gold.len() / 2,
        "tobj points: {off_points} images off"
    );
    assert_eq!(off_frame, gold.len(), "annotation frame: every image off");
    eprintln!(
        "tobj points: {off_points}/{} images off, {flips} Acc decisions flip",
        gold.len()
    );
    // Aggregates over the class follow from the images above.
    let errs: Vec<PoseErrors<f64>> = gold.iter().map(released).collect();
    assert_eq!(aggregate(&errs).unwrap().n, gold.len());
}

/// The release databases: every folder of `model/<class>/`, labelled
/// `<folder>_<CLASS>`, padded to the largest mesh of the class (the
/// released `batched()` pads the 30-vertex meshes to 39).
#[test]
fn release_databases_are_per_class_and_padded() {
    let exp = expected();
    let ds = dataset();
    let pts = ReleasePoints::for_samples(&ds.root, &ds.samples, &MeshLocator::Pix3d);
    let names: Vec<&str> = pts.databases().iter().map(|d| d.name.as_str()).collect();
    assert_eq!(names, ["bed", "chair", "sofa"]);
    for (label, n) in exp["padded_points_bed"].as_object().unwrap() {
        assert_eq!(
            pts.padded(label).unwrap().len() as u64,
            n.as_u64().unwrap(),
            "{label}"
        );
    }
    let bed = &pts.databases()[0];
    assert_eq!(
        bed.meshes.iter().map(|m| m.0.as_str()).collect::<Vec<_>>(),
        ["TOY_BED_0_BED", "TOY_BED_1_BED"]
    );
    let e = pts.padded("NOT_A_MESH_BED").unwrap_err();
    assert!(e.to_string().contains("NOT_A_MESH_BED"), "{e}");
}
