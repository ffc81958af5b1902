//! `compare --report DIR` (issue 8): the HTML page of the committed
//! perturbed pair (`aligned` torch crop vs the Rust dump) and of the
//! released-code hook's dump.
//! - the table lists the shared tensors in pipeline order, the first
//!   divergence (`iter01/crop`) is the highlighted row;
//! - every image-like tensor has A, B and |A-B| PNGs that decode, with the
//!   heatmap non-black exactly where the crops differ;
//! - the page degrades to a message when images are missing (`onerror` +
//!   `alt` text) and needs no network (no `http` reference);
//! - writing twice gives identical bytes (any thread count);
//! - a DIR that is a file is a typed I/O error naming it;
//! - `focalpose compare A B --report DIR` exits 1 over tolerance and writes
//!   the page; a DIR that is a file exits 2 naming it;
//! - the hook dump (hook.py wrapped around the torch reference's
//!   PosePredictor-like model) equals the reference's own dump bitwise.

use crate::support::{root, Scratch, ScratchFile};
use std::path::{Path, PathBuf};

use focalpose::dump::compare::{compare, compare_with, Tolerances};
use focalpose::dump::report::{file_stem, is_image_like, write_report, ReportLabels};
use focalpose::dump::Dump;
use focalpose::Error;

mod common {
    use super::*;
    /// `golden/torch_reference/<rel>`.
    pub fn golden(rel: &str) -> PathBuf {
        root().join("golden/torch_reference").join(rel)
    }
    /// A committed dump (missing: the test fails).
    pub fn read_dump(path: &Path) -> Dump {
        Dump::read(path).unwrap_or_else(|e| panic!("missing or bad golden dump: {e}"))
    }
}

/// A path that does not exist yet, in a fresh scratch folder.
fn tmpdir(tag: &str) -> ScratchFile {
    Scratch::new(&format!("report-{tag}")).file("out")
}

fn pair() -> (Dump, Dump) {
    (
        common::read_dump(&common::golden(
            "dumps/perturbed_aligned_paper_cars_toycar_f32.safetensors",
        )),
        common::read_dump(&common::golden(
            "dumps/rust_paper_cars_toycar_f32.safetensors",
        )),
    )
}

fn labels() -> ReportLabels {
    ReportLabels {
        a: "torch <aligned=True>".into(),
        b: "rust".into(),
    }
}

#[test]
fn report_of_the_perturbed_pair() {
    let (a, b) = pair();
    let rep = compare(&a, &b, &Tolerances::default());
    assert_eq!(rep.first_failure.as_deref(), Some("iter01/crop"));
    let dir = tmpdir("pair");
    let files = write_report(&dir, &a, &b, &rep, &labels()).unwrap();
    let html = std::fs::read_to_string(&files.index).unwrap();
    // table in pipeline order
    let mut last = 0;
    for t in &rep.tensors {
        let key = if is_image_like(&t.name) {
            format!("<a href=\"#{}\">{}</a>", file_stem(&t.name), t.name)
        } else {
            format!("<td class=\"name\">{}</td>", t.name)
        };
        let pos = html[last..]
            .find(&key)
            .unwrap_or_else(|| panic!("{} missing or out of order", t.name));
        last += pos;
    }
    // the highlighted row is the first divergence
    let first_row = html
        .find("<tr id=\"row-first\" class=\"first\">")
        .expect("highlighted row");
    let row_end = html[first_row..].find("</tr>").unwrap() + first_row;
    assert!(html[first_row..row_end].contains("iter01/crop"));
    assert_eq!(html.matches("class=\"first\"").count(), 1);
    assert!(html.contains("first divergence"));
    // labels are escaped
    assert!(html.contains("torch &lt;aligned=True&gt;"));
    // self-contained and robust to missing images
    assert!(!html.contains("http://") && !html.contains("https://"));
    let n_img = html.matches("<img ").count();
    assert_eq!(n_img, files.images.len());
    assert_eq!(html.matches("onerror=\"missing(this)\"").count(), n_img);
    assert_eq!(html.matches("alt=\"image not available").count(), n_img);
    // images: crop A, B, diff
    let open = |rel: &str| image::open(dir.join(rel)).unwrap().to_rgb8();
    let ia = open("img/iter01_crop_a.png");
    let ib = open("img/iter01_crop_b.png");
    let id = open("img/iter01_crop_diff.png");
    assert_eq!((ia.width(), ia.height()), (300, 200));
    assert_eq!(ia.dimensions(), ib.dimensions());
    assert_eq!(ia.dimensions(), id.dimensions());
    let ta = a.get("iter01/crop").unwrap().data.to_f64();
    let tb = b.get("iter01/crop").unwrap().data.to_f64();
    let plane = 300 * 200;
    for i in 0..plane {
        let differs = (0..3).any(|c| ta[c * plane + i] != tb[c * plane + i]);
        let px = id.get_pixel((i % 300) as u32, (i / 300) as u32).0;
        if !differs {
            assert_eq!(px, [0, 0, 0], "pixel {i} identical but heatmap lit");
        }
    }
    assert!(
        id.pixels().any(|p| p.0 == [255, 255, 255]),
        "the worst pixel is white"
    );
    // the pixel values of A are the tensor (floats in [0,1] -> u8)
    let p0 = ia.get_pixel(150, 100).0;
    let i0 = 100 * 300 + 150;
    for c in 0..3 {
        let want = (255.0 * ta[c * plane + i0].clamp(0.0, 1.0) + 0.5).floor() as u8;
        assert_eq!(p0[c], want);
    }
    // missing images: the page still refers to them and carries the fallback
    std::fs::remove_dir_all(dir.join("img")).unwrap();
    let html2 = std::fs::read_to_string(&files.index).unwrap();
    assert!(html2.contains("function missing(img)"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn report_bytes_are_deterministic_across_threads() {
    let (a, b) = pair();
    let rep = compare(&a, &b, &Tolerances::default());
    let mut outs = Vec::new();
    for n in [1usize, 2, 4] {
        let dir = tmpdir(&format!("det{n}"));
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        let files = pool.install(|| write_report(&dir, &a, &b, &rep, &labels()).unwrap());
        let mut bytes = vec![std::fs::read(&files.index).unwrap()];
        for f in &files.images {
            bytes.push(std::fs::read(dir.join(f)).unwrap());
        }
        outs.push((files.images.clone(), bytes));
        let _ = std::fs::remove_dir_all(&dir);
    }
    assert!(outs.windows(2).all(|w| w[0] == w[1]));
}

#[test]
fn report_dir_that_is_a_file_is_an_io_error() {
    let (a, b) = pair();
    let rep = compare(&a, &b, &Tolerances::default());
    let f = Scratch::new("report-file").file("not_a_folder");
    std::fs::write(&f, b"not a folder").unwrap();
    let e = write_report(&f, &a, &b, &rep, &labels()).unwrap_err();
    assert!(matches!(e, Error::Io { .. }), "{e}");
    assert!(e.to_string().contains(&f.display().to_string()) || e.to_string().contains("img"));
    let _ = std::fs::remove_file(&f);
}

#[test]
fn passing_report_has_no_highlight() {
    let (_, b) = pair();
    let rep = compare(&b, &b, &Tolerances::exact());
    assert!(rep.passed());
    let dir = tmpdir("pass");
    let files = write_report(&dir, &b, &b, &rep, &labels()).unwrap();
    let html = std::fs::read_to_string(&files.index).unwrap();
    assert!(!html.contains("row-first"));
    assert!(html.contains("within tolerance"));
    assert!(html.contains("identical (heatmap all black)"));
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn hook_dump_equals_the_reference_dump() {
    let hook = common::read_dump(&common::golden(
        "dumps/hook_paper_cars_toycar_f32.safetensors",
    ));
    let reference = common::read_dump(&common::golden(
        "dumps/torch_paper_cars_toycar_f32.safetensors",
    ));
    // The hook records the images of the first iteration only, and no
    // projected points.
    let images = [
        "points/*".to_string(),
        "iter*/points_uv".to_string(),
        "iter*/crop".to_string(),
        "iter*/render".to_string(),
    ];
    let rep = compare_with(&hook, &reference, &Tolerances::exact(), &images);
    assert!(rep.passed(), "{}", rep.to_text());
    assert!(rep.only_in_a.is_empty(), "{:?}", rep.only_in_a);
    // the hook records every name but points_uv (not returned by crop_inputs)
    for n in &rep.only_in_b {
        assert!(n.ends_with("/points_uv"), "hook lacks {n}");
    }
    assert!(rep.tensors.len() >= 30, "{}", rep.tensors.len());
    for t in &rep.tensors {
        assert_eq!(t.max_ulp, 0, "{}", t.name);
    }
}

#[test]
fn cli_compare_report() {
    let bin = crate::support::EXE;
    let a = common::golden("dumps/perturbed_aligned_paper_cars_toycar_f32.safetensors");
    let b = common::golden("dumps/rust_paper_cars_toycar_f32.safetensors");
    let dir = tmpdir("cli");
    let out = std::process::Command::new(bin)
        .args(["compare"])
        .arg(&a)
        .arg(&b)
        .arg("--report")
        .arg(&dir)
        .output()
        .unwrap();
    // over tolerance: exit 1, and the page is written
    assert_eq!(
        out.status.code(),
        Some(1),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("first divergence: iter01/crop"), "{stdout}");
    let html = std::fs::read_to_string(dir.join("index.html")).unwrap();
    assert!(html.contains("<tr id=\"row-first\" class=\"first\">"));
    assert!(dir.join("img/iter01_crop_diff.png").exists());
    // a report folder that is a file: exit 2 naming it
    let f = dir.join("index.html");
    let out = std::process::Command::new(bin)
        .args(["compare"])
        .arg(&a)
        .arg(&b)
        .arg("--report")
        .arg(&f)
        .output()
        .unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("index.html"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}
