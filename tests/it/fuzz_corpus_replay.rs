//! Replays every committed fuzz corpus file and crash regression through the
//! same entry points the fuzz targets call (`focalpose::fuzzing`), so CI
//! catches a regression without running the fuzzer (issue 7, "Hostile
//! input"). A panic fails the test; so does a missing corpus folder.
//!
//! Layout: `fuzz/corpus/<target>/*` (seeds and the minimised corpus) and
//! `fuzz/regressions/<target>/*` (every crash, timeout or OOM input the
//! fuzzer found, committed with its fix).

use std::path::{Path, PathBuf};

use focalpose::fuzzing::{self, TARGETS};
use focalpose::Error;

fn root() -> PathBuf {
    crate::support::root().join("fuzz")
}

fn files(dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<PathBuf> = match std::fs::read_dir(dir) {
        Ok(rd) => rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.is_file())
            .filter(|p| {
                let n = p.file_name().unwrap().to_string_lossy();
                !n.starts_with('.') && n != "README.md"
            })
            .collect(),
        Err(_) => Vec::new(),
    };
    v.sort();
    v
}

fn run(target: &str, name: &str) -> focalpose::Result<()> {
    let f = TARGETS
        .iter()
        .find(|(n, _)| *n == target)
        .unwrap_or_else(|| panic!("no fuzz target {target}"))
        .1;
    let p = root().join("corpus").join(target).join(name);
    let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
    f(&bytes)
}

#[test]
fn every_corpus_and_regression_file_replays_without_panic() {
    let t0 = std::time::Instant::now();
    let mut total = 0;
    for (target, f) in TARGETS {
        let corpus = files(&root().join("corpus").join(target));
        assert!(
            corpus.len() >= 3,
            "fuzz/corpus/{target} has {} files; the seed corpus is missing",
            corpus.len()
        );
        let regressions = files(&root().join("regressions").join(target));
        for p in corpus.iter().chain(&regressions) {
            let bytes = std::fs::read(p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
            // Err is a correct answer to hostile input; a panic is the bug.
            let _ = f(&bytes);
            total += 1;
        }
    }
    assert!(total >= 30, "only {total} inputs replayed");
    assert!(
        t0.elapsed().as_secs_f64() < 30.0,
        "replay took {:?}",
        t0.elapsed()
    );
}

#[test]
fn valid_seeds_are_accepted() {
    // Files written by torch.save, the safetensors library, Pillow and json
    // (fuzz/seeds/make_seeds.py): the readers must accept them.
    for (t, n) in [
        ("image", "seed_rgb_5x3.png"),
        ("image", "seed_rgba_4x4.png"),
        ("image", "seed_grey_7x2.png"),
        ("image", "seed_rgb_8x8.jpg"),
        ("obj", "seed_textured"),
        ("obj", "seed_no_mtl"),
        ("obj", "seed_polygon"),
        ("safetensors", "seed_weights"),
        ("pth_zip", "seed_state_dict"),
        ("pth_zip", "seed_flat"),
        ("pth_pickle", "seed_one_tensor"),
        ("pth_pickle", "seed_nested"),
        ("pth_pickle", "seed_view"),
        ("dump", "seed_pair"),
        ("dump", "seed_single"),
        ("dataset", "seed_pix3d_all"),
        ("dataset", "seed_cars_lines"),
        ("cli_numbers", "seed_render"),
    ] {
        if let Err(e) = run(t, n) {
            panic!("{t}/{n} rejected: {e}");
        }
    }
}

#[test]
fn hostile_seeds_get_the_right_typed_error() {
    let limit = |t: &str, n: &str, what: &str| match run(t, n) {
        Err(Error::Limit { what: w, .. }) => assert!(w.contains(what), "{t}/{n}: {w}"),
        other => panic!("{t}/{n}: expected a limit error on {what}, got {other:?}"),
    };
    limit("image", "seed_huge_header.png", "image pixels");
    limit("cli_numbers", "seed_huge_size", "--size");
    limit("cli_numbers", "seed_overflow_size", "--size");
    let format = |t: &str, n: &str, needle: &str| match run(t, n) {
        Err(e @ Error::Format { .. }) => assert!(e.to_string().contains(needle), "{t}/{n}: {e}"),
        other => panic!("{t}/{n}: expected a format error with {needle:?}, got {other:?}"),
    };
    format(
        "pth_pickle",
        "seed_os_system",
        "unexpected global os.system",
    );
    format("obj", "seed_bad_index", "fuzz.obj");
    // The fuzz target loads with strict materials first: an unusable
    // texture is the strict-materials error naming it.
    match run("obj", "seed_missing_texture") {
        Err(e @ Error::Material { .. }) => assert!(e.to_string().contains("t.png"), "{e}"),
        other => panic!("obj/seed_missing_texture: expected a material error, got {other:?}"),
    }
    format("safetensors", "seed_huge_shape", "fuzz.safetensors");
    format("dataset", "seed_deep", "pix3d.json");
}

#[test]
fn tensor_element_limit_is_checked_before_gathering() {
    // A checkpoint whose tensor views one float with stride 0 as 2^20 x
    // 2^20 elements: 4 bytes of storage, 4 TiB if gathered. The element
    // limit must refuse it before allocating.
    let pickle: &[u8] = b"\x80\x02}q\x00X\x01\x00\x00\x00wctorch._utils\n_rebuild_tensor_v2\n\
((X\x07\x00\x00\x00storagectorch\nFloatStorage\nX\x01\x00\x00\x000X\x03\x00\x00\x00cpuK\x01tQK\x00\
J\x00\x00\x10\x00J\x00\x00\x10\x00\x86K\x00K\x00\x86\x89)tRs.";
    let mut input = pickle.to_vec();
    input.extend_from_slice(fuzzing::SEP);
    input.extend_from_slice(&1.0f32.to_le_bytes());
    match fuzzing::pth_pickle(&input) {
        Err(Error::Limit { what, got, .. }) => {
            assert!(what.contains("elements of tensor w"), "{what}");
            assert_eq!(got, 1 << 40);
        }
        other => panic!("expected a tensor element limit, got {other:?}"),
    }
}

#[test]
fn fuzzer_crashes_are_now_typed_errors() {
    // The inputs that crashed tobj 4.0.5 inside `obj` (fuzz/CAMPAIGN.md):
    // each must now be a format error naming the input.
    for (name, needle) in [
        ("tobj_kd_one_value", "fuzz.obj"),
        (
            "tobj_relative_index_overflow",
            "index \"-999\" out of range",
        ),
    ] {
        let p = root().join("regressions/obj").join(name);
        let bytes = std::fs::read(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()));
        match fuzzing::obj(&bytes) {
            Err(e @ Error::Format { .. }) => assert!(e.to_string().contains(needle), "{name}: {e}"),
            other => panic!("{name}: expected a format error, got {other:?}"),
        }
    }
}

#[test]
fn short_mtl_colour_is_rejected_before_tobj() {
    // The MTL half of the first crash, on a valid OBJ: tobj would panic.
    let mut input = b"mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl a\nf 1 2 3\n".to_vec();
    input.extend_from_slice(fuzzing::SEP);
    input.extend_from_slice(b"newmtl a\nKd 0.7\n");
    let e = fuzzing::obj(&input).unwrap_err().to_string();
    assert!(
        e.contains("m.mtl") && e.contains("Kd needs 3 values"),
        "{e}"
    );
}
