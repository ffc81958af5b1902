//! A deliberately perturbed torch stage is caught by `compare` at exactly
//! that stage (issue 8). The committed pair: the Rust f32 dump of case
//! `paper_cars_toycar` (`dumps/rust_paper_cars_toycar_f32.safetensors`)
//! and two torch runs of the same case with one stage changed:
//! - `aligned`: `roi_align(aligned=True)` (a half-pixel shift of the crop):
//!   everything before `iter01/crop` agrees, `iter01/crop` fails;
//! - `no_focal_propagation`: the paper profile's refiners crop with the
//!   coarse K: identical through iteration 2 (whose K_in is the coarse K
//!   either way), first failure `iter03/K_in`.
//!
//! The unperturbed torch dump of the case passes against the same Rust
//! dump (so the failures come from the perturbation). The same pair
//! against a fresh Rust run: `torch_reference_e2e.rs`.

use crate::support::root;
use std::path::{Path, PathBuf};

use focalpose::dump::compare::{compare, Report, Tolerances};
use focalpose::dump::Dump;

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

const CASE: &str = "paper_cars_toycar";

fn perturbed(kind: &str) -> Dump {
    common::read_dump(&common::golden(&format!(
        "dumps/perturbed_{kind}_{CASE}_f32.safetensors"
    )))
}

fn assert_caught_at(r: &Report, expected: &str) {
    assert_eq!(
        r.first_failure.as_deref(),
        Some(expected),
        "first divergence:\n{}",
        r.to_text()
    );
    // every tensor before the perturbed one is within tolerance
    for t in &r.tensors {
        if t.name == expected {
            break;
        }
        assert!(t.pass, "{} fails before {expected}", t.name);
    }
}

#[test]
fn committed_pair_caught_at_the_perturbed_stage() {
    let rust = common::read_dump(&common::golden(&format!(
        "dumps/rust_{CASE}_f32.safetensors"
    )));
    let r = compare(&perturbed("aligned"), &rust, &Tolerances::default());
    assert_caught_at(&r, "iter01/crop");
    let crop = r.tensors.iter().find(|t| t.name == "iter01/crop").unwrap();
    assert!(
        crop.max_abs > 0.05,
        "aligned=True should move sharp edges: {}",
        crop.max_abs
    );
    let r = compare(
        &perturbed("no_focal_propagation"),
        &rust,
        &Tolerances::default(),
    );
    assert_caught_at(&r, "iter03/K_in");
    // the unperturbed torch run of the case passes against the same dump
    let clean = common::read_dump(&common::golden(&format!(
        "dumps/torch_{CASE}_f32.safetensors"
    )));
    let r = compare(&clean, &rust, &Tolerances::default());
    assert!(r.passed(), "{}", r.to_text());
}
