//! `golden/datasets/pix3d_mini`: a tiny Pix3D-layout dataset whose images
//! and masks are PyBullet TinyRenderer renders of committed meshes
//! (`golden/datasets/make_pix3d_mini.py`). The reader's ground truth (K from
//! the focal length in mm, TCO through Rz(pi)) reproduces PyBullet's masks
//! with our renderer at offset (0, 1), and `eval --predictor oracle` scores
//! every image with errors ~0.

use std::path::PathBuf;
use std::process::Command;
use std::sync::Arc;

use focalpose::eval::datasets::pix3d;
use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::render::{RenderParams, Renderer};
use serde_json::Value;

use crate::support::{root, EXE};

fn mini() -> PathBuf {
    root().join("golden/datasets/pix3d_mini")
}

/// The generator's entries (pix3d.json), with its own ground truth keys.
fn entries() -> Vec<Value> {
    let t = std::fs::read_to_string(mini().join("pix3d.json")).unwrap();
    serde_json::from_str::<Value>(&t)
        .unwrap()
        .as_array()
        .unwrap()
        .clone()
}

fn nums(v: &Value) -> Vec<f64> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_f64().unwrap())
        .collect()
}

#[test]
fn reader_ground_truth_reproduces_the_pybullet_masks() {
    let root = mini();
    let ds = pix3d::load(&root, &root.join("pix3d.json"), &[], None).unwrap();
    let es = entries();
    assert_eq!(es.len(), 5);
    // Every entry is kept (all visible), in class order bed, chair, sofa,
    // table.
    assert_eq!(ds.samples.len(), es.len());
    let mut not_full = 0;
    for s in &ds.samples {
        let e = es.iter().find(|e| e["img"] == s.id.as_str()).unwrap();
        // The reader's K and TCO are the generator's (PyBullet's camera).
        let k = nums(&e["focalpose_K"]);
        let got_k = [s.k.fx, s.k.fy, s.k.cx, s.k.cy];
        for (a, b) in got_k.iter().zip(&k) {
            assert!(
                (a - b).abs() <= 1e-9 * b.abs(),
                "{}: K {got_k:?} vs {k:?}",
                s.id
            );
        }
        let tco = nums(&e["focalpose_TCO"]);
        for i in 0..3 {
            for j in 0..3 {
                assert!((s.pose.r[i][j] - tco[3 * i + j]).abs() < 1e-12, "{}", s.id);
            }
            assert!((s.pose.t[i] - tco[9 + i]).abs() < 1e-12, "{}", s.id);
        }
        let (h, w) = s.image_size;
        if (h, w) != (640, 640) {
            not_full += 1;
        }
        let img = image::open(&s.image_path).unwrap();
        assert_eq!((img.height() as usize, img.width() as usize), (h, w));
        // Our renderer at the reader's ground truth, offset (0, 1), against
        // PyBullet's segmentation mask.
        let path = focalpose::eval::MeshLocator::Pix3d.path(&root, s);
        let mesh = Mesh::load_obj(&path, &LoadOptions::with_strict_materials(true)).unwrap();
        let r = Renderer::new(Arc::new(mesh)).unwrap();
        let out = r
            .render(&RenderParams::new(h, w, s.k, s.pose, [0.0, 1.0]))
            .unwrap();
        let (labels, mh, mw) = pix3d::load_mask_labels(s.mask_path.as_ref().unwrap()).unwrap();
        assert_eq!((mh, mw), (h, w));
        let ones = labels.iter().filter(|&&l| l == 1).count();
        assert_eq!(ones as u64, e["focalpose_mask_pixels"].as_u64().unwrap());
        assert!(ones > 20_000, "{}: {ones} object pixels", s.id);
        let diff = labels
            .iter()
            .zip(&out.mask)
            .filter(|(&l, &m)| (l == 1) != m)
            .count();
        // Measured: 0 pixels differ on every image.
        assert!(
            diff * 1000 <= ones,
            "{}: {diff} of {ones} mask pixels differ",
            s.id
        );
        // The annotation box is the mask's.
        let b = nums(&e["bbox"]);
        assert_eq!(
            [s.bbox.x1, s.bbox.y1, s.bbox.x2, s.bbox.y2],
            [b[0], b[1], b[2], b[3]]
        );
    }
    assert!(not_full >= 1, "an image not at Pix3D's 640x640");
}

#[test]
fn eval_oracle_scores_every_image_with_zero_error() {
    let out = crate::support::Scratch::new("pix3d-mini").file("out");
    let o = Command::new(EXE)
        .args([
            "eval",
            "--pix3d",
            "golden/datasets/pix3d_mini",
            "--predictor",
            "oracle",
        ])
        // The meshes are under the release's 2000 points.
        .args(["--mesh-points", "mesh-vertices"])
        .args(["--strict-materials", "--quiet", "--out"])
        .arg(&out)
        .current_dir(root())
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(0), "{err}");
    assert!(err.is_empty(), "{err}");
    // Every image of pix3d.json scored, none failed.
    let want: Vec<String> = entries()
        .iter()
        .map(|e| e["img"].as_str().unwrap().to_string())
        .collect();
    let csv = std::fs::read_to_string(out.join("errors.csv")).unwrap();
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = |name: &str| header.iter().position(|h| *h == name).unwrap();
    let rows: Vec<Vec<String>> = lines
        .map(|l| l.split(',').map(str::to_string).collect())
        .collect();
    let mut ids: Vec<String> = rows.iter().map(|r| r[col("id")].clone()).collect();
    ids.sort();
    let mut want_sorted = want.clone();
    want_sorted.sort();
    assert_eq!(ids, want_sorted);
    let failures = std::fs::read_to_string(out.join("failures.csv")).unwrap();
    assert_eq!(failures.lines().count(), 1, "{failures}");
    // The oracle's errors: rotation, translation, focal, projection ~0
    // (measured <= 4.1e-16), box IoU 1.
    for r in &rows {
        for key in ["e_r", "e_t", "e_rt", "e_f", "e_p"] {
            let v: f64 = r[col(key)].parse().unwrap();
            assert!((0.0..1e-9).contains(&v), "{}: {key} = {v}", r[col("id")]);
        }
        let iou: f64 = r[col("iou")].parse().unwrap();
        assert!((iou - 1.0).abs() < 1e-9, "{}: iou = {iou}", r[col("id")]);
    }
    // The table counts them all.
    let t: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("table.json")).unwrap()).unwrap();
    let text = t.to_string();
    assert!(text.contains("\"all\""), "{text}");
    let md = std::fs::read_to_string(out.join("table.md")).unwrap();
    assert!(md.contains("| pix3d | all | 5 | 100.0% |"), "{md}");
    let _ = std::fs::remove_dir_all(&out);
}
