//! Release preprocessing (SPEC 6) against torch/torchvision goldens from
//! `golden/preprocess/generate.py`.

use crate::support::root;
use std::path::{Path, PathBuf};

use focalpose::picture::Picture;
use focalpose::preprocess::{
    preprocess, release_preprocess, CropRule, PreprocessOptions, Preprocessed,
};
use focalpose::{Error, Intrinsics};

fn dir() -> PathBuf {
    root().join("golden/preprocess")
}

fn load_mask(p: &Path) -> (Vec<u8>, usize, usize) {
    let im = image::open(p)
        .unwrap_or_else(|e| panic!("golden mask {}: {e}", p.display()))
        .to_luma8();
    let (w, h) = im.dimensions();
    (im.into_raw(), h as usize, w as usize)
}

struct Case {
    name: String,
    input: String,
    rule: CropRule,
    threads: u64,
    target: (usize, usize),
    k_in: Intrinsics<f64>,
    k_out: [f64; 4],
    bbox: Option<[f64; 4]>,
}

fn cases() -> Vec<Case> {
    let p = dir().join("cases.json");
    let text = std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    let v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["cases"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| {
            let k = c["k_in"].as_array().unwrap();
            let ki = |r: usize, col: usize| k[r].as_array().unwrap()[col].as_f64().unwrap();
            let ko: Vec<f64> = c["k_out"]
                .as_array()
                .unwrap()
                .iter()
                .map(|x| x.as_f64().unwrap())
                .collect();
            Case {
                name: c["case"].as_str().unwrap().to_string(),
                input: c["input"].as_str().unwrap().to_string(),
                rule: match c["rule"].as_str().unwrap() {
                    "aspect" => CropRule::ToAspect,
                    "centercrop" => CropRule::TargetSize,
                    r => panic!("rule {r}"),
                },
                threads: c["torch_threads"].as_u64().unwrap(),
                target: (
                    c["target_hw"][0].as_u64().unwrap() as usize,
                    c["target_hw"][1].as_u64().unwrap() as usize,
                ),
                k_in: Intrinsics {
                    fx: ki(0, 0),
                    fy: ki(1, 1),
                    cx: ki(0, 2),
                    cy: ki(1, 2),
                },
                k_out: [ko[0], ko[4], ko[2], ko[5]],
                bbox: c["bbox"].as_array().map(|b| {
                    let f = |i: usize| b[i].as_f64().unwrap();
                    [f(0), f(1), f(2), f(3)]
                }),
            }
        })
        .collect()
}

fn run(c: &Case) -> Preprocessed {
    let img = Picture::load(&dir().join(format!("in_{}.png", c.input))).unwrap();
    let (mask, mh, mw) = load_mask(&dir().join(format!("in_{}_mask.png", c.input)));
    assert_eq!((mh, mw), (img.height, img.width));
    let opts = PreprocessOptions {
        rule: c.rule,
        torch_single_thread: c.threads == 1,
    };
    if opts == PreprocessOptions::default() {
        release_preprocess(&img, Some(&mask), &c.k_in, c.target).unwrap()
    } else {
        preprocess(&opts, &img, Some(&mask), &c.k_in, c.target).unwrap()
    }
}

#[test]
fn matches_torch_bitwise() {
    let cs = cases();
    assert_eq!(cs.len(), 13, "golden case count");
    for c in &cs {
        let out = run(c);
        let want = Picture::load(&dir().join(format!("out_{}.png", c.name))).unwrap();
        assert_eq!(
            (out.image.height, out.image.width),
            (want.height, want.width),
            "{}",
            c.name
        );
        let diff = out
            .image
            .rgb
            .iter()
            .zip(&want.rgb)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(diff, 0, "{}: {diff} differing u8 values vs torch", c.name);
        let (wm, _, _) = load_mask(&dir().join(format!("out_{}_mask.png", c.name)));
        assert_eq!(out.mask.as_deref(), Some(&wm[..]), "{} mask", c.name);
        let k = [out.k.fx, out.k.fy, out.k.cx, out.k.cy];
        for i in 0..4 {
            let rel = (k[i] - c.k_out[i]).abs() / c.k_out[i].abs();
            assert!(
                rel <= 1e-6,
                "{} K[{i}] {} vs torch {}",
                c.name,
                k[i],
                c.k_out[i]
            );
            // Same float32 op order: expected exact. (Compared as f32:
            // serde_json's default float parser may be 1 f64-ulp off.)
            if c.name != "d20x30_aspect_20x30_t1" {
                assert_eq!(k[i] as f32 as f64, k[i], "{} K[{i}] not a float32", c.name);
                assert_eq!(
                    (k[i] as f32).to_bits(),
                    (c.k_out[i] as f32).to_bits(),
                    "{} K[{i}] not bit-identical",
                    c.name
                );
            }
        }
        let b = out.bbox.map(|b| [b.x1, b.y1, b.x2, b.y2]);
        assert_eq!(b, c.bbox, "{} bbox", c.name);
    }
}

#[test]
fn deterministic_across_thread_counts() {
    let cs = cases();
    let c = cs
        .iter()
        .find(|c| c.name == "a97x131_aspect_640x640_t1")
        .expect("case");
    let generic = cs
        .iter()
        .find(|c| c.name == "b160x120_aspect_640x640_t4")
        .expect("case");
    let img = Picture::load(&dir().join("in_a97x131.png")).unwrap();
    let all = || {
        (
            run(c),
            run(generic),
            focalpose::preprocess::cars_resize(&img).unwrap(),
            focalpose::preprocess::resize_lanczos_pil(&img, (40, 64)).unwrap(),
        )
    };
    let base = all();
    for n in [1, 2, 4] {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap();
        let o = pool.install(all);
        assert_eq!(o, base, "threads {n}");
        assert_eq!(o.0.k.fx.to_bits(), base.0.k.fx.to_bits());
    }
}

fn small() -> (Picture, Vec<u8>, Intrinsics<f64>) {
    let (h, w) = (12, 18);
    let rgb = (0..3 * h * w).map(|i| (i * 7 % 256) as u8).collect();
    let mut m = vec![0u8; h * w];
    m[5 * w + 9] = 1;
    let k = Intrinsics {
        fx: 100.0,
        fy: 100.0,
        cx: 9.0,
        cy: 6.0,
    };
    (Picture::new(w, h, rgb).unwrap(), m, k)
}

#[test]
fn bad_mask_length() {
    let (img, m, k) = small();
    let e = release_preprocess(&img, Some(&m[1..]), &k, (20, 30)).unwrap_err();
    assert!(matches!(e, Error::Shape { .. }), "{e}");
    assert!(e.to_string().contains("mask"), "{e}");
}

#[test]
fn bad_target() {
    let (img, m, k) = small();
    for t in [(30, 20), (0, 10), (10, 0)] {
        let e = release_preprocess(&img, Some(&m), &k, t).unwrap_err();
        assert!(matches!(e, Error::Invalid { .. }), "{t:?}: {e}");
        assert!(e.to_string().contains("target"), "{e}");
    }
}

#[test]
fn non_finite_k() {
    let (img, m, mut k) = small();
    k.cx = f64::NAN;
    let e = release_preprocess(&img, Some(&m), &k, (20, 30)).unwrap_err();
    assert!(matches!(e, Error::NonFinite { .. }), "{e}");
}

#[test]
fn mask_cropped_away() {
    // 12 x 18 image to a 1:2 target keeps the centre 9 rows: an object only
    // on row 0 disappears (the release would fail on a missing label).
    let (img, _, k) = small();
    let mut m = vec![0u8; 12 * 18];
    m[3] = 1;
    let e = release_preprocess(&img, Some(&m), &k, (20, 40)).unwrap_err();
    assert!(matches!(e, Error::Invalid { .. }), "{e}");
    assert!(e.to_string().contains("mask"), "{e}");
}

#[test]
fn no_mask_and_identity() {
    let (img, m, k) = small();
    let o = release_preprocess(&img, None, &k, (20, 30)).unwrap();
    assert!(o.mask.is_none() && o.bbox.is_none());
    let same = release_preprocess(&img, Some(&m), &k, (12, 18)).unwrap();
    assert_eq!(same.image, img);
    assert_eq!(same.k, k);
    assert_eq!(same.bbox, None);
}

#[test]
fn mask_from_box_matches_release() {
    let p = dir().join("cases.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let cases = v["mask_from_box"].as_array().expect("mask_from_box cases");
    assert_eq!(cases.len(), 4);
    for c in cases {
        let b: Vec<f64> = c["box"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect();
        let (h, w) = (
            c["h"].as_u64().unwrap() as usize,
            c["w"].as_u64().unwrap() as usize,
        );
        let want: Vec<u8> = c["mask"]
            .as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_u64().unwrap() as u8)
            .collect();
        let bb = focalpose::BBox {
            x1: b[0],
            y1: b[1],
            x2: b[2],
            y2: b[3],
        };
        let got = focalpose::preprocess::mask_from_box(&bb, h, w).unwrap();
        assert_eq!(got, want, "box {b:?}");
    }
    let bad = focalpose::BBox {
        x1: f64::NAN,
        y1: 0.0,
        x2: 1.0,
        y2: 1.0,
    };
    assert!(matches!(
        focalpose::preprocess::mask_from_box(&bad, 4, 4),
        Err(Error::NonFinite { .. })
    ));
}

#[test]
fn pil_lanczos_matches_pillow() {
    let p = dir().join("cases.json");
    let v: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap();
    let cases = v["pil_lanczos"].as_array().expect("pil_lanczos cases");
    assert_eq!(cases.len(), 6);
    for c in cases {
        let img =
            Picture::load(&dir().join(format!("in_{}.png", c["input"].as_str().unwrap()))).unwrap();
        let hw = (
            c["out_hw"][0].as_u64().unwrap() as usize,
            c["out_hw"][1].as_u64().unwrap() as usize,
        );
        let want = Picture::load(&dir().join(c["file"].as_str().unwrap())).unwrap();
        let got = if hw.1 == 300 {
            focalpose::preprocess::cars_resize(&img).unwrap()
        } else {
            focalpose::preprocess::resize_lanczos_pil(&img, hw).unwrap()
        };
        assert_eq!((got.height, got.width), hw, "{c}");
        let diff = got
            .rgb
            .iter()
            .zip(&want.rgb)
            .filter(|(a, b)| a != b)
            .count();
        assert_eq!(diff, 0, "{c}: {diff} u8 values differ from Pillow");
    }
    let img = Picture::new(2, 2, vec![0; 12]).unwrap();
    assert!(matches!(
        focalpose::preprocess::resize_lanczos_pil(&img, (0, 3)),
        Err(Error::Invalid { .. })
    ));
}
