//! End to end against PyTorch (issue 8): every case of
//! `golden/torch_reference/cases.json` runs in the Rust pipeline (f32 and
//! f64) and is compared with the committed torch dumps written by
//! `golden/torch_reference/reference.py` (torch float32 / float64 CPU,
//! renders taken from the Rust run). Asserts:
//! - torch float32 vs Rust f32 passes `compare` with the default stage
//!   tolerances (docs/dumps.md), and each stage's worst relative error is
//!   within 4x + 2e-6 of the one recorded in `measured_errors.json`;
//! - the perturbed torch dumps are caught at their stage against a fresh run;
//! - torch float64 vs Rust f64 agrees to 1e-9 (relative to the tensor's
//!   magnitude) on every shared tensor after the render, and the render
//!   (copied from the Rust run) is identical.

use crate::torch_reference_common as common;
use focalpose::dump::compare::{compare, compare_with, Stage, Tolerance, Tolerances};
use focalpose::pipeline::DumpLevel;

const STAGES: [Stage; 4] = [Stage::Geometry, Stage::Crop, Stage::Render, Stage::Network];

fn check_case(name: &str) {
    let c = common::case(name);
    let measured = common::read_json(&common::golden("measured_errors.json"));
    let rec = &measured["cases"][name];
    assert!(
        rec.is_object(),
        "measured_errors.json has no entry for {name}"
    );

    // float32
    let torch32 = common::read_dump(&common::golden(&format!(
        "dumps/torch_{name}_f32.safetensors"
    )));
    let rust32 = common::run_case::<f32>(&c, DumpLevel::Images);
    // The torch loop writes no projected points (`points_uv`), no mesh
    // points (it reads them from the OBJ itself) and the images of the
    // first iteration only.
    let no_uv = [
        "points/*".to_string(),
        "iter*/points_uv".to_string(),
        "iter*/crop".to_string(),
        "iter*/render".to_string(),
    ];
    let r = compare_with(&torch32, &rust32, &Tolerances::default(), &no_uv);
    assert!(r.passed(), "{name} f32 vs torch float32:\n{}", r.to_text());
    assert!(
        r.only_in_a.is_empty(),
        "{name}: torch tensors missing in Rust: {:?}",
        r.only_in_a
    );
    assert!(
        r.tensors.len() >= 20,
        "{name}: only {} shared tensors",
        r.tensors.len()
    );
    for s in STAGES {
        let Some((abs, rel)) = common::stage_worst(&r, s) else {
            continue;
        };
        let st = &rec["f32"]["stages"][common::stage_name(s)];
        let rr = st["max_rel"]
            .as_f64()
            .unwrap_or_else(|| panic!("{name}: no recorded {s:?}"));
        // Recorded on the generating machine. The margin (4x + 2e-6, still
        // 50x inside the tightest stage tolerance) absorbs other CPUs'
        // GEMM/FMA summation orders; a larger change means the numerics of
        // a stage changed: regenerate with golden/torch_reference/run_cases.py.
        assert!(
            rel <= 4.0 * rr + 2e-6,
            "{name} {s:?}: measured max_rel {rel:e} (max_abs {abs:e}), recorded {rr:e}"
        );
    }

    // float64
    let torch64 = common::read_dump(&common::golden(&format!(
        "dumps/torch_{name}_f64.safetensors"
    )));
    let rust64 = common::run_case::<f64>(&c, DumpLevel::Geometry);
    let tight = Tolerance {
        atol: 0.0,
        rtol: 1e-9,
        max_fraction: 0.0,
    };
    let tols = Tolerances {
        geometry: tight,
        crop: tight,
        render: Tolerance {
            atol: 0.0,
            rtol: 0.0,
            max_fraction: 0.0,
        },
        network: tight,
    };
    let r = compare_with(&torch64, &rust64, &tols, &no_uv);
    assert!(
        r.passed(),
        "{name} f64 vs torch float64 at 1e-9:\n{}",
        r.to_text()
    );
    assert!(
        r.tensors.len() >= 20,
        "{name}: only {} shared f64 tensors",
        r.tensors.len()
    );
    for t in &r.tensors {
        assert!(t.max_rel <= 1e-9, "{}: rel {:e}", t.name, t.max_rel);
    }
}

#[test]
fn every_case_is_listed_and_recorded() {
    let names = common::case_names();
    assert!(names.len() >= 4, "need the demo-like case and three others");
    let profiles: Vec<String> = names
        .iter()
        .map(|n| common::case(n)["profile"].as_str().unwrap().to_string())
        .collect();
    assert!(profiles.iter().any(|p| p == "paper") && profiles.iter().any(|p| p == "release"));
    let measured = common::read_json(&common::golden("measured_errors.json"));
    for n in &names {
        let e = &measured["cases"][n.as_str()];
        assert_eq!(
            e["f32"]["passed"], true,
            "{n}: recorded f32 run did not pass"
        );
        assert_eq!(
            e["f64"]["passed"], true,
            "{n}: recorded f64 run did not pass"
        );
    }
}

/// The embedded trained networks (issue 16) on the demo observation, 1
/// coarse + 15 refiner iterations: realistic update sizes.
#[test]
fn trained_demo() {
    check_case("trained_demo");
}

/// The trained networks on held-out synthetic image 0 (seed 1000).
#[test]
fn trained_heldout_0() {
    check_case("trained_heldout_0");
}

/// The trained networks on held-out synthetic image 1 (seed 1000).
#[test]
fn trained_heldout_1() {
    check_case("trained_heldout_1");
}

#[test]
fn paper_pix3d_blob() {
    check_case("paper_pix3d_blob");
}

#[test]
fn paper_cars_toycar() {
    check_case("paper_cars_toycar");
}

#[test]
fn release_cars_toycar_fullwidth() {
    check_case("release_cars_toycar_fullwidth");
}

#[test]
fn release_pix3d_blob() {
    check_case("release_pix3d_blob");
}

/// The perturbed torch dumps (see `torch_reference_perturbed.rs`) against
/// a fresh Rust run: caught at exactly the perturbed stage; the committed
/// Rust side of the pair is what the pipeline writes now.
#[test]
fn perturbed_caught_against_a_fresh_rust_run() {
    const CASE: &str = "paper_cars_toycar";
    let perturbed = |kind: &str| {
        common::read_dump(&common::golden(&format!(
            "dumps/perturbed_{kind}_{CASE}_f32.safetensors"
        )))
    };
    let rust = common::run_case::<f32>(&common::case(CASE), DumpLevel::Images);
    for (kind, at) in [
        ("aligned", "iter01/crop"),
        ("no_focal_propagation", "iter03/K_in"),
    ] {
        let r = compare(&perturbed(kind), &rust, &Tolerances::default());
        assert_eq!(
            r.first_failure.as_deref(),
            Some(at),
            "{kind}:\n{}",
            r.to_text()
        );
        for t in r.tensors.iter().take_while(|t| t.name != at) {
            assert!(t.pass, "{kind}: {} fails before {at}", t.name);
        }
    }
    let committed = common::read_dump(&common::golden(&format!(
        "dumps/rust_{CASE}_f32.safetensors"
    )));
    // The committed dump keeps the images of the first crop only.
    let images = [
        "points/*".to_string(),
        "iter*/crop".to_string(),
        "iter*/render".to_string(),
    ];
    let r = compare_with(&committed, &rust, &Tolerances::default(), &images);
    assert!(r.passed() && r.only_in_a.is_empty(), "{}", r.to_text());
}

/// The `demo` case is the embedded demo's network run: its committed
/// observation PNG is the demo's picture, its box, K, mesh, seeds,
/// iterations and weights are the demo's, and the case run in the Rust
/// pipeline is bit for bit the demo's `network_run`. With
/// `FOCALPOSE_WRITE_GOLDEN=1` the PNG is (re)written instead of checked.
#[test]
fn demo_case_is_the_demo() {
    use focalpose::synth::demo;
    let case = demo::demo_case().expect("demo case");
    let png = common::golden("inputs/demo_observation.png");
    if std::env::var("FOCALPOSE_WRITE_GOLDEN").is_ok() {
        case.picture.save_png(&png).unwrap();
        eprintln!("box {:?} K {:?}", case.bbox.to_array(), case.gt_k);
    }
    let pic = focalpose::picture::Picture::load(&png).expect("committed demo observation");
    assert!(
        pic == case.picture,
        "demo_observation.png is not the demo's picture"
    );
    let c = common::case("demo");
    let nums = |v: &serde_json::Value| -> Vec<f64> {
        v.as_array()
            .unwrap()
            .iter()
            .map(|x| x.as_f64().unwrap())
            .collect()
    };
    assert_eq!(nums(&c["box"]), case.bbox.to_array().to_vec());
    let k = case.gt_k;
    assert_eq!(nums(&c["K"]), vec![k.fx, k.fy, k.cx, k.cy]);
    // The case's mesh is the demo's (embedded) mesh, byte for byte.
    assert_eq!(
        std::fs::read(common::root().join(c["mesh"].as_str().unwrap())).unwrap(),
        demo::DEMO_OBJ
    );
    assert_eq!(c["coarse"].as_u64(), Some(demo::WEIGHT_SEED_COARSE));
    assert_eq!(c["refiner"].as_u64(), Some(demo::WEIGHT_SEED_REFINER));
    assert_eq!(
        c["iterations"].as_u64(),
        Some(demo::NETWORK_REFINER_ITERATIONS as u64)
    );
    assert_eq!(c["profile"], "release");
    let ours = common::run_case::<f32>(&c, DumpLevel::Geometry);
    let theirs = demo::network_run(&case, DumpLevel::Geometry).unwrap().dump;
    let r = compare(&ours, &theirs, &Tolerances::exact());
    assert!(
        r.passed() && r.only_in_a.is_empty() && r.only_in_b.is_empty(),
        "{}",
        r.to_text()
    );
}

#[test]
fn demo() {
    check_case("demo");
}
