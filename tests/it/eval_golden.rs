//! Evaluation against the numpy/scipy golden (golden/eval/generate.py, the
//! released run_pose_evaluation.py's operations): per-image errors, the
//! aggregate table (exact accuracies, medians 1e-12 relative), shard merge,
//! thread independence, and bad input.

use std::path::{Path, PathBuf};

use focalpose::eval::datasets::pix3d;
use focalpose::eval::*;
use serde_json::Value;

fn root() -> PathBuf {
    crate::support::root().join("golden/eval/fixture")
}

fn expected() -> Value {
    let p = crate::support::root().join("golden/eval/expected.json");
    serde_json::from_str(&std::fs::read_to_string(&p).expect("golden/eval/expected.json missing"))
        .unwrap()
}

fn dataset() -> focalpose::eval::datasets::Dataset {
    let r = root();
    pix3d::load(&r, &r.join("pix3d.json"), &[], None).unwrap()
}

fn score(shard: Option<(usize, usize)>) -> EvalResults {
    let ds = dataset();
    let preds = read_predictions(&root().join("predictions.jsonl")).unwrap();
    let meshes = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Pix3d,
        &focalpose::mesh::LoadOptions::default(),
    )
    .unwrap();
    score_predictions(&ds, &preds, &meshes, shard, false).unwrap()
}

fn close(a: f64, b: f64, rel: f64, what: &str) {
    assert!(
        (a - b).abs() <= rel * b.abs().max(1e-300),
        "{what}: {a:?} vs golden {b:?}"
    );
}

#[test]
fn per_image_errors_match_golden() {
    let res = score(None);
    let exp = expected();
    let imgs = exp["images"].as_array().unwrap();
    assert_eq!(res.images.len(), imgs.len());
    for (r, e) in res.images.iter().zip(imgs) {
        assert_eq!(r.id, e["id"].as_str().unwrap());
        assert_eq!(r.category, e["category"].as_str().unwrap());
        let g = |k: &str| e[k].as_f64().unwrap();
        // e_R: scipy logm vs the robust atan2 form (both ~1e-15 absolute).
        assert!((r.errors.e_r - g("e_r")).abs() < 1e-12, "{} e_r", r.id);
        close(r.errors.e_t, g("e_t"), 1e-12, "e_t");
        close(r.errors.e_rt, g("e_rt"), 1e-12, "e_rt");
        close(r.errors.e_f, g("e_f"), 1e-12, "e_f");
        close(r.errors.e_p, g("e_p"), 1e-12, "e_p");
        close(r.errors.iou, g("iou"), 1e-12, "iou");
    }
    // The image without a prediction is a failure naming its id.
    assert_eq!(res.failures.len(), 1);
    assert_eq!(res.failures[0].id, exp["missing"].as_str().unwrap());
    assert!(res.failures[0].reason.to_string().contains("no prediction"));
}

fn check_table(t: &Table, exp: &Value) {
    let raw = exp["raw"].as_object().unwrap();
    assert_eq!(t.raw.len(), raw.len());
    for (label, a) in &t.raw {
        let e = &raw[label];
        assert_eq!(a.n as u64, e["n"].as_u64().unwrap(), "{label} n");
        // Accuracies: exact.
        assert_eq!(a.acc_r, e["acc_r"].as_f64().unwrap(), "{label} acc_r");
        assert_eq!(a.acc_p, e["acc_p"].as_f64().unwrap(), "{label} acc_p");
        assert_eq!(a.acc_d, e["acc_d"].as_f64().unwrap(), "{label} acc_d");
        for k in [
            "median_e_r",
            "median_e_t",
            "median_e_rt",
            "median_e_f",
            "median_e_p",
        ] {
            let v = match k {
                "median_e_r" => a.median_e_r,
                "median_e_t" => a.median_e_t,
                "median_e_rt" => a.median_e_rt,
                "median_e_f" => a.median_e_f,
                _ => a.median_e_p,
            };
            close(v, e[k].as_f64().unwrap(), 1e-12, &format!("{label} {k}"));
        }
    }
    let rows = exp["rows"].as_array().unwrap();
    assert_eq!(t.rows.len(), rows.len());
    for (r, e) in t.rows.iter().zip(rows) {
        assert_eq!(r.label, e["label"].as_str().unwrap());
        let j = serde_json::to_value(r).unwrap();
        for k in [
            "acc_d",
            "med_r_deg",
            "acc_r",
            "med_t_x10",
            "med_rt_x10",
            "med_f_x10",
            "med_p_x100",
            "acc_p",
        ] {
            close(
                j[k].as_f64().unwrap(),
                e[k].as_f64().unwrap(),
                1e-12,
                &format!("{} {k}", r.label),
            );
        }
    }
}

#[test]
fn table_matches_golden() {
    let res = score(None);
    let t = table(&res).unwrap();
    check_table(&t, &expected());
    assert_eq!(t.n_failed, 1);
    let md = table_markdown(&t);
    assert!(md.contains("| pix3d | chair |"));
    assert!(md.contains("MedErr_P ·10^2"));
    assert!(md.contains("1 image(s) failed"));
}

#[test]
fn shard_merge_gives_the_single_run_table() {
    let dir = crate::support::Scratch::new("eval-merge");
    let ds = dataset();
    let full = score(None);
    let n = 3;
    let mut dirs = Vec::new();
    for k in 0..n {
        let r = score(Some((k, n)));
        let d = dir.join(format!("shard{k}"));
        write_outputs(&d, &r, Some((k, n)), ds.samples.len()).unwrap();
        dirs.push(d);
    }
    let merged = merge_shards(&dirs).unwrap();
    assert_eq!(merged, full);
    assert_eq!(table(&merged).unwrap(), table(&full).unwrap());
    // Written table of a single run vs merged: identical bytes.
    let single = dir.join("single");
    write_outputs(&single, &full, None, ds.samples.len()).unwrap();
    let again = dir.join("merged");
    write_outputs(&again, &merged, None, ds.samples.len()).unwrap();
    for f in ["errors.csv", "failures.csv", "table.md", "table.json"] {
        assert_eq!(
            std::fs::read(single.join(f)).unwrap(),
            std::fs::read(again.join(f)).unwrap(),
            "{f}"
        );
    }
    // A missing or duplicated shard is an error naming it.
    let e = merge_shards(&dirs[..2]).unwrap_err().to_string();
    assert!(e.contains("shard 2/3 is missing"), "{e}");
    let e = merge_shards(&[dirs[0].clone(), dirs[0].clone(), dirs[1].clone()])
        .unwrap_err()
        .to_string();
    assert!(e.contains("shard 0/3 also in"), "{e}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn results_independent_of_thread_count() {
    let mut outs = Vec::new();
    for n in [1, 2, 4] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        outs.push(pool.install(|| errors_csv(&score(None))));
    }
    assert_eq!(outs[0], outs[1]);
    assert_eq!(outs[0], outs[2]);
}

#[test]
fn predictions_roundtrip() {
    let preds = read_predictions(&root().join("predictions.jsonl")).unwrap();
    let text: String = preds.iter().map(|p| prediction_line(p) + "\n").collect();
    assert_eq!(parse_predictions(&text, "x").unwrap(), preds);
}

#[test]
fn bad_predictions_name_the_entry() {
    let good = std::fs::read_to_string(root().join("predictions.jsonl")).unwrap();
    let first = good.lines().next().unwrap();
    // Malformed JSON.
    let e = parse_predictions(&format!("{first}\n{{not json\n"), "p.jsonl")
        .unwrap_err()
        .to_string();
    assert!(e.contains("p.jsonl") && e.contains("line 2"), "{e}");
    // Missing key.
    let mut v: Value = serde_json::from_str(first).unwrap();
    v.as_object_mut().unwrap().remove("K");
    let e = parse_predictions(&v.to_string(), "p.jsonl")
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("line 1") && e.contains("'K'") && e.contains("img/bed/0000.png"),
        "{e}"
    );
    // Non-finite value and bad shape.
    let mut v: Value = serde_json::from_str(first).unwrap();
    v["box"][2] = Value::String("NaN".into());
    assert!(parse_predictions(&v.to_string(), "p.jsonl").is_err());
    let mut v: Value = serde_json::from_str(first).unwrap();
    v["TCO"] = serde_json::json!([[1, 0, 0], [0, 1, 0], [0, 0, 1]]);
    let e = parse_predictions(&v.to_string(), "p.jsonl")
        .unwrap_err()
        .to_string();
    assert!(e.contains("'TCO'"), "{e}");
    // A K that is not a pinhole matrix.
    let mut v: Value = serde_json::from_str(first).unwrap();
    v["K"][2][2] = serde_json::json!(2.0);
    let e = parse_predictions(&v.to_string(), "p.jsonl")
        .unwrap_err()
        .to_string();
    assert!(e.contains("'K'"), "{e}");
    // Duplicate id, empty file.
    let e = parse_predictions(&format!("{first}\n{first}\n"), "p.jsonl")
        .unwrap_err()
        .to_string();
    assert!(e.contains("duplicate"), "{e}");
    assert!(parse_predictions("\n\n", "p.jsonl").is_err());
}

#[test]
fn unknown_id_missing_mesh_empty_dataset() {
    let ds = dataset();
    let mut preds = read_predictions(&root().join("predictions.jsonl")).unwrap();
    let meshes = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Pix3d,
        &focalpose::mesh::LoadOptions::default(),
    )
    .unwrap();
    // An id that is not in the dataset.
    preds[0].id = "img/bed/9999.png".into();
    let e = score_predictions(&ds, &preds, &meshes, None, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("img/bed/9999.png"), "{e}");
    // A missing mesh: the images using it fail, naming the mesh; the run
    // goes on.
    let preds = read_predictions(&root().join("predictions.jsonl")).unwrap();
    let empty = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Dir(std::env::temp_dir().join("no_such_mesh_dir")),
        &focalpose::mesh::LoadOptions::default(),
    )
    .unwrap();
    let r = score_predictions(&ds, &preds, &empty, None, false).unwrap();
    assert!(r.images.is_empty());
    assert_eq!(r.failures.len(), ds.samples.len());
    assert!(r.failures[0].reason.to_string().contains("missing file"));
    assert!(table(&r).is_err());
    // An empty dataset.
    let mut d0 = ds.clone();
    d0.samples.clear();
    let e = score_predictions(&d0, &preds, &meshes, None, false)
        .unwrap_err()
        .to_string();
    assert!(e.contains("empty"), "{e}");
    // Unknown class (reader) and bad shard.
    let r = root();
    let e = pix3d::load(&r, &r.join("pix3d.json"), &["lamp".into()], None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("lamp"), "{e}");
    assert!(parse_shard("3/3").is_err());
    assert!(parse_shard("x").is_err());
    assert_eq!(parse_shard("1/4").unwrap(), (1, 4));
}

#[test]
fn accuracy_curves_match_golden() {
    let res = score(None);
    let c = &expected()["curves"];
    let f = |k: &str| -> Vec<f64> {
        c[k].as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    let ep: Vec<f64> = res.images.iter().map(|r| r.errors.e_p).collect();
    let er: Vec<f64> = res.images.iter().map(|r| r.errors.e_r).collect();
    assert_eq!(accuracy_curve(&ep, &f("thresholds_p")), f("acc_p"));
    assert_eq!(accuracy_curve(&er, &f("thresholds_r")), f("acc_r"));
    // Non-trivial: both curves rise over their range.
    for k in ["acc_p", "acc_r"] {
        let v = f(k);
        assert!(v[0] < 0.2 && *v.last().unwrap() > 0.6, "{k} {v:?}");
    }
}

#[test]
fn cars_dataset_with_a_mesh_directory() {
    // The cars reader on its committed fixture; meshes from a directory of
    // <model_id>.obj. Predictions equal to the ground truth score zero.
    let ann = crate::support::root().join("golden/datasets/cars_mini.jsonl");
    let ds = focalpose::eval::datasets::cars::load(Path::new("."), &ann, "stanfordcars3d").unwrap();
    let dir = crate::support::Scratch::new("cars-meshes");
    let obj = root().join("model/bed/TOY_BED_0/model.obj");
    for s in &ds.samples {
        std::fs::copy(&obj, dir.join(format!("{}.obj", s.mesh_id))).unwrap();
    }
    let preds: Vec<PredictionEntry> = ds
        .samples
        .iter()
        .map(|s| PredictionEntry {
            id: s.id.clone(),
            pose: s.pose,
            k: s.k,
            bbox: s.bbox,
        })
        .collect();
    let meshes = MeshDb::for_samples(
        &ds.root,
        &ds.samples,
        &MeshLocator::Dir(dir.to_path_buf()),
        &focalpose::mesh::LoadOptions::default(),
    )
    .unwrap();
    let res = score_predictions(&ds, &preds, &meshes, None, false).unwrap();
    assert!(res.failures.is_empty(), "{:?}", res.failures);
    let t = table(&res).unwrap();
    let a = &t.raw.last().unwrap().1;
    assert_eq!((a.acc_r, a.acc_p, a.acc_d), (1.0, 1.0, 1.0));
    assert!(a.median_e_r < 1e-7 && a.median_e_t == 0.0 && a.median_e_p == 0.0);
    let _ = std::fs::remove_dir_all(&dir);
}
