//! Dataset readers (SPEC 6) against fixtures and expected values from
//! `golden/datasets/generate.py` (numpy, release logic), plus bad input.

use crate::support::{root, Scratch, ScratchFile};
use std::path::{Path, PathBuf};

use focalpose::eval::datasets::{cars, pix3d, Dataset, Sample};
use focalpose::Error;
use serde_json::Value;

fn gdir() -> PathBuf {
    root().join("golden/datasets")
}

fn read_json(p: &Path) -> Value {
    let t = std::fs::read_to_string(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    serde_json::from_str(&t).unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

const TOL: f64 = 1e-12;

fn close(a: f64, b: f64, what: &str) {
    assert!(
        (a - b).abs() <= TOL * (1.0 + b.abs()),
        "{what}: {a} vs expected {b}"
    );
}

fn check(ds: &Dataset, root: &Path, exp: &Value, with_mask: bool) {
    let exp = exp.as_array().unwrap();
    let ids: Vec<&str> = ds.samples.iter().map(|s| s.id.as_str()).collect();
    let want: Vec<&str> = exp.iter().map(|e| e["id"].as_str().unwrap()).collect();
    assert_eq!(ids, want, "sample ids/order");
    for (s, e) in ds.samples.iter().zip(exp) {
        check_sample(s, root, e, with_mask);
    }
}

fn check_sample(s: &Sample, root: &Path, e: &Value, with_mask: bool) {
    let id = &s.id;
    assert_eq!(
        s.image_path,
        root.join(e["image"].as_str().unwrap()),
        "{id}"
    );
    if with_mask {
        assert_eq!(
            s.mask_path.as_deref(),
            Some(root.join(e["mask"].as_str().unwrap()).as_path()),
            "{id}"
        );
    } else {
        assert!(s.mask_path.is_none());
    }
    assert_eq!(s.mesh_id, e["mesh_id"].as_str().unwrap(), "{id}");
    assert_eq!(s.category, e["category"].as_str().unwrap(), "{id}");
    let k = &e["K"];
    close(s.k.fx, f(&k[0][0]), &format!("{id} fx"));
    close(s.k.fy, f(&k[1][1]), &format!("{id} fy"));
    close(s.k.cx, f(&k[0][2]), &format!("{id} cx"));
    close(s.k.cy, f(&k[1][2]), &format!("{id} cy"));
    for r in 0..3 {
        for c in 0..3 {
            close(
                s.pose.r[r][c],
                f(&e["R"][r][c]),
                &format!("{id} R[{r}][{c}]"),
            );
        }
        close(s.pose.t[r], f(&e["t"][r]), &format!("{id} t[{r}]"));
    }
    let b = [s.bbox.x1, s.bbox.y1, s.bbox.x2, s.bbox.y2];
    for i in 0..4 {
        assert_eq!(b[i], f(&e["bbox"][i]), "{id} bbox[{i}]");
    }
    let hw = &e["image_size"];
    assert_eq!(
        s.image_size,
        (
            hw[0].as_u64().unwrap() as usize,
            hw[1].as_u64().unwrap() as usize
        ),
        "{id}"
    );
}

fn mini() -> PathBuf {
    gdir().join("pix3d_reader")
}

#[test]
fn pix3d_all_classes_no_split() {
    let root = mini();
    let ds = pix3d::load(&root, &root.join("pix3d.json"), &[], None).unwrap();
    assert_eq!(ds.name, "pix3d");
    assert_eq!(ds.samples.len(), 6, "3 of 9 entries are occluded/truncated");
    check(
        &ds,
        &root,
        &read_json(&root.join("expected.json"))["all"],
        true,
    );
}

#[test]
fn pix3d_test_split_and_class_order() {
    let root = mini();
    let classes = vec!["chair".to_string(), "bed".to_string()];
    let ds = pix3d::load(
        &root,
        &root.join("pix3d.json"),
        &classes,
        Some(&root.join("pix3d_test_list.txt")),
    )
    .unwrap();
    check(
        &ds,
        &root,
        &read_json(&root.join("expected.json"))["test_chair_bed"],
        true,
    );
}

#[test]
fn pix3d_release_drops_one_entry_per_class() {
    let root = gdir().join("pix3d_drop");
    let ds = pix3d::load(&root, &root.join("pix3d.json"), &[], None).unwrap();
    let exp = read_json(&root.join("expected.json"));
    let want: Vec<&str> = exp["ids"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap())
        .collect();
    let got: Vec<&str> = ds.samples.iter().map(|s| s.id.as_str()).collect();
    assert_eq!(got, want);
    assert_eq!(got.len(), 77, "80 entries, 2 occluded, 1 dropped");
    // The 77th visible entry (file position 78) is the one dropped.
    assert!(!got.contains(&"img/sofa/0078.png"));
}

#[test]
fn pix3d_mask_labels() {
    assert_eq!(
        pix3d::mask_labels(&[0, 1, 128, 254, 255]),
        vec![0, 0, 0, 0, 1]
    );
}

#[test]
fn cars_jsonl() {
    let root = gdir();
    let ds = cars::load(&root, &root.join("cars_mini.jsonl"), "stanfordcars3d").unwrap();
    assert_eq!(ds.name, "stanfordcars3d");
    check(
        &ds,
        &root,
        &read_json(&root.join("cars_expected.json")),
        false,
    );
    // The same objects as one JSON array.
    let tmp = tmpdir("cars_array");
    let rows: Vec<Value> = std::fs::read_to_string(root.join("cars_mini.jsonl"))
        .unwrap()
        .lines()
        .map(|l| serde_json::from_str(l).unwrap())
        .collect();
    let p = tmp.join("a.json");
    std::fs::write(&p, serde_json::to_string(&rows).unwrap()).unwrap();
    let ds2 = cars::load(&root, &p, "stanfordcars3d").unwrap();
    assert_eq!(ds2, ds);
}

#[test]
fn shard_round_robin() {
    let root = mini();
    let ds = pix3d::load(&root, &root.join("pix3d.json"), &[], None).unwrap();
    let n = 4;
    let shards: Vec<Dataset> = (0..n).map(|k| ds.shard(k, n).unwrap()).collect();
    assert_eq!(
        shards.iter().map(|s| s.samples.len()).collect::<Vec<_>>(),
        vec![2, 2, 1, 1]
    );
    for (i, s) in ds.samples.iter().enumerate() {
        assert_eq!(&shards[i % n].samples[i / n], s);
    }
    assert_eq!(ds.shard(0, 1).unwrap(), ds);
    assert_eq!(ds.shard(7, 10).unwrap().samples.len(), 0);
    for (k, n) in [(4, 4), (0, 0)] {
        let e = ds.shard(k, n).unwrap_err();
        assert!(matches!(e, Error::Invalid { .. }), "{e}");
        assert!(e.to_string().contains("shard"), "{e}");
    }
}

// ---------- bad input ----------

fn tmpdir(name: &str) -> Scratch {
    Scratch::new(&format!("dataset-{name}"))
}

/// Write the mini Pix3D JSON with entry `i` edited by `edit`.
fn pix3d_edited(
    name: &str,
    i: usize,
    edit: impl FnOnce(&mut serde_json::Map<String, Value>),
) -> ScratchFile {
    let mut v = read_json(&mini().join("pix3d.json"));
    edit(v[i].as_object_mut().unwrap());
    let p = tmpdir(name).file("pix3d.json");
    std::fs::write(&p, serde_json::to_string(&v).unwrap()).unwrap();
    p
}

fn pix3d_err(p: &Path) -> Error {
    pix3d::load(&mini(), p, &[], None).unwrap_err()
}

#[test]
fn pix3d_malformed_json() {
    let p = tmpdir("malformed").file("pix3d.json");
    std::fs::write(&p, "[{\"img\": \"x\",").unwrap();
    let e = pix3d_err(&p);
    assert!(matches!(e, Error::Format { .. }), "{e}");
    assert!(e.to_string().contains("pix3d.json"), "{e}");
    std::fs::write(&p, "{\"img\": 1}").unwrap();
    assert!(matches!(pix3d_err(&p), Error::Format { .. }));
}

#[test]
fn pix3d_missing_file() {
    let e = pix3d_err(&mini().join("nope.json"));
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains("nope.json"), "{e}");
}

#[test]
fn pix3d_missing_key_names_entry_and_key() {
    let p = pix3d_edited("missing", 1, |m| {
        m.remove("rot_mat");
    });
    let e = pix3d_err(&p);
    assert!(matches!(e, Error::Missing { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("entry 1") && s.contains("img/chair/0001.png") && s.contains("rot_mat"),
        "{s}"
    );
    let p = pix3d_edited("missing_flag", 0, |m| {
        m.remove("occluded");
    });
    let s = pix3d_err(&p).to_string();
    assert!(s.contains("entry 0") && s.contains("occluded"), "{s}");
}

#[test]
fn pix3d_bad_values() {
    // Non-finite number (JSON has no NaN: written as a string).
    let p = pix3d_edited("nan", 0, |m| {
        m.insert("focal_length".into(), Value::String("NaN".into()));
    });
    let e = pix3d_err(&p);
    assert!(matches!(e, Error::NonFinite { .. }), "{e}");
    assert!(e.to_string().contains("focal_length"), "{e}");
    // Huge exponent overflows to inf in the parser: rejected as malformed.
    let p = tmpdir("inf").file("pix3d.json");
    let t = std::fs::read_to_string(mini().join("pix3d.json")).unwrap();
    let t = t.replacen("\"focal_length\": ", "\"focal_length\": 1e999", 1);
    let t = t.replacen("1e999", "1e999, \"x\": ", 1);
    std::fs::write(&p, t).unwrap();
    assert!(pix3d_err(&p).to_string().contains("pix3d.json"));
    // Wrong shapes and types.
    let p = pix3d_edited("shape", 0, |m| {
        m.insert("trans_mat".into(), serde_json::json!([1.0, 2.0]));
    });
    let e = pix3d_err(&p);
    assert!(matches!(e, Error::Shape { .. }), "{e}");
    assert!(e.to_string().contains("trans_mat"), "{e}");
    let p = pix3d_edited("rot", 0, |m| {
        m.insert(
            "rot_mat".into(),
            serde_json::json!([[1, 0, 0], [0, 1], [0, 0, 1]]),
        );
    });
    assert!(pix3d_err(&p).to_string().contains("rot_mat"));
    let p = pix3d_edited("size", 0, |m| {
        m.insert("img_size".into(), serde_json::json!([640.5, 480]));
    });
    let e = pix3d_err(&p);
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("img_size"), "{e}");
    let p = pix3d_edited("f0", 0, |m| {
        m.insert("focal_length".into(), serde_json::json!(0.0));
    });
    assert!(pix3d_err(&p).to_string().contains("focal_length"));
    let p = pix3d_edited("flagtype", 0, |m| {
        m.insert("truncated".into(), serde_json::json!("no"));
    });
    assert!(pix3d_err(&p).to_string().contains("truncated"));
}

#[test]
fn pix3d_unknown_class_and_empty() {
    let root = mini();
    let e = pix3d::load(&root, &root.join("pix3d.json"), &["lamp".to_string()], None).unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("lamp"), "{e}");
    // The only visible sofa is not in this test list: nothing left.
    let tl = tmpdir("empty").file("list.txt");
    std::fs::write(&tl, "/bed/0001.png\n").unwrap();
    let e = pix3d::load(
        &root,
        &root.join("pix3d.json"),
        &["sofa".to_string()],
        Some(&tl),
    )
    .unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("no sample"), "{e}");
}

fn cars_edited(
    name: &str,
    line: usize,
    edit: impl FnOnce(&mut serde_json::Map<String, Value>),
) -> ScratchFile {
    let t = std::fs::read_to_string(gdir().join("cars_mini.jsonl")).unwrap();
    let mut lines: Vec<String> = t.lines().map(String::from).collect();
    let mut v: Value = serde_json::from_str(&lines[line]).unwrap();
    edit(v.as_object_mut().unwrap());
    lines[line] = serde_json::to_string(&v).unwrap();
    let p = tmpdir(name).file("cars.jsonl");
    std::fs::write(&p, lines.join("\n")).unwrap();
    p
}

fn cars_err(p: &Path) -> Error {
    cars::load(&gdir(), p, "stanfordcars3d").unwrap_err()
}

#[test]
fn cars_bad_input() {
    // Malformed line.
    let p = tmpdir("cars_bad").file("cars.jsonl");
    let t = std::fs::read_to_string(gdir().join("cars_mini.jsonl")).unwrap();
    std::fs::write(&p, format!("{t}{{\"img\": \n")).unwrap();
    let e = cars_err(&p);
    assert!(matches!(e, Error::Format { .. }), "{e}");
    assert!(e.to_string().contains("line 5"), "{e}");
    // Missing key: names entry, id and key.
    let p = cars_edited("cars_missing", 2, |m| {
        m.remove("elevation");
    });
    let e = cars_err(&p);
    assert!(matches!(e, Error::Missing { .. }), "{e}");
    let s = e.to_string();
    assert!(
        s.contains("entry 2") && s.contains("cars_test/00003.jpg") && s.contains("elevation"),
        "{s}"
    );
    // Non-finite.
    let p = cars_edited("cars_nan", 0, |m| {
        m.insert("distance".into(), Value::String("inf".into()));
    });
    let e = cars_err(&p);
    assert!(matches!(e, Error::NonFinite { .. }), "{e}");
    assert!(e.to_string().contains("distance"), "{e}");
    // Wrong type, bad box, bad size.
    let p = cars_edited("cars_type", 1, |m| {
        m.insert("f".into(), serde_json::json!([1]));
    });
    assert!(cars_err(&p).to_string().contains("'f'"));
    let p = cars_edited("cars_box", 1, |m| {
        m.insert("bbox".into(), serde_json::json!([1, 2, 3]));
    });
    assert!(matches!(cars_err(&p), Error::Shape { .. }));
    let p = cars_edited("cars_w", 1, |m| {
        m.insert("width".into(), serde_json::json!(0));
    });
    assert!(cars_err(&p).to_string().contains("width"));
    // Empty file.
    let p = tmpdir("cars_empty").file("cars.jsonl");
    std::fs::write(&p, "\n\n").unwrap();
    let e = cars_err(&p);
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("no sample"), "{e}");
}

#[test]
fn pix3d_mask_file_labels() {
    let root = mini();
    let exp = read_json(&root.join("expected.json"));
    let want: Vec<Vec<u8>> = exp["mask_bed_0001_labels"]
        .as_array()
        .unwrap()
        .iter()
        .map(|r| {
            r.as_array()
                .unwrap()
                .iter()
                .map(|v| v.as_u64().unwrap() as u8)
                .collect()
        })
        .collect();
    let ds = pix3d::load(&root, &root.join("pix3d.json"), &["bed".to_string()], None).unwrap();
    let mp = ds.samples[0].mask_path.as_ref().unwrap();
    let (labels, h, w) = pix3d::load_mask_labels(mp).unwrap();
    assert_eq!((h, w), (want.len(), want[0].len()));
    assert_eq!(labels, want.concat());
    assert!(labels.contains(&1) && labels.contains(&0));
    let e = pix3d::load_mask_labels(&root.join("mask/none.png")).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    let e = pix3d::load_mask_labels(&root.join("pix3d.json")).unwrap_err();
    assert!(matches!(e, Error::Format { .. }), "{e}");
}
