//! Byte-level entry points for the fuzz targets (`fuzz/`) and their replay
//! test (`tests/fuzz_corpus_replay.rs`); issue 7 "Hostile input", SPEC 1
//! (bad input is a typed error, never a panic).
//!
//! Each function takes one fuzzer input, feeds it to the same library
//! reader a user's file would reach, and returns that reader's `Result`
//! (an `Err` is a correct answer to hostile input; only a panic, an abort,
//! a hang or an unbounded allocation is a finding). Every function runs
//! under [`fuzz_limits`], smaller than the defaults so that an input that
//! passes a limit still fits the fuzzer's 2 GiB RSS cap.
//!
//! Inputs made of several files (OBJ + MTL + texture, two dumps, dataset
//! JSON + test list) are split on [`SEP`].

use std::path::Path;

use crate::base::limits::Limits;
use crate::dump::compare::{compare, Tolerances};
use crate::dump::Dump;
use crate::io::checkpoint::parse_safetensors_limited;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::io::pth::read_torch_zip_limited;
use crate::stages::network::StateDict;
use crate::{Error, Result};

/// Separator between the files of a multi-file fuzz input.
pub const SEP: &[u8] = b"\n%%%%\n";

/// The limits every entry point runs under: the defaults with the pixel,
/// texel, triangle, tensor and pickle limits lowered (a few hundred MiB of
/// RSS at most).
pub fn fuzz_limits() -> Limits {
    Limits {
        max_image_pixels: 1 << 22,
        max_texture_pixels: 1 << 22,
        max_decode_bytes: 1 << 28,
        max_triangles: 1 << 20,
        max_tensor_elements: 1 << 22,
        max_zip_entry_bytes: 1 << 26,
        max_pickle_bytes: 1 << 24,
        max_pickle_depth: 64,
        max_pickle_values: 1 << 18,
        ..Limits::default()
    }
}

fn split(data: &[u8], n: usize) -> Vec<&[u8]> {
    let mut out = Vec::with_capacity(n);
    let mut rest = data;
    while out.len() + 1 < n {
        match rest.windows(SEP.len()).position(|w| w == SEP) {
            Some(i) => {
                out.push(&rest[..i]);
                rest = &rest[i + SEP.len()..];
            }
            None => break,
        }
    }
    out.push(rest);
    out
}

/// OBJ loading: `OBJ [SEP MTL [SEP TEXTURE]]`; the MTL is offered under the
/// names `m.mtl` and `model.mtl`, the texture under `t.png`, `t.jpg` and
/// `texture.png`. Runs [`Mesh::load_obj_from_bytes`] (strict materials,
/// then the default lenient ones) and, on success, re-validates the mesh.
pub fn obj(data: &[u8]) -> Result<()> {
    let parts = split(data, 3);
    let mtl = parts.get(1).copied().unwrap_or(b"");
    let tex = parts.get(2).copied().unwrap_or(b"");
    let mtls = [("m.mtl", mtl), ("model.mtl", mtl)];
    let texs = [("t.png", tex), ("t.jpg", tex), ("texture.png", tex)];
    let l = fuzz_limits();
    let mut opts = LoadOptions {
        strict_materials: true,
        max_triangles: l.max_triangles as usize,
        max_texture_pixels: l.max_texture_pixels,
    };
    let first = Mesh::load_obj_from_bytes(parts[0], &mtls, &texs, &opts, "fuzz.obj");
    opts.strict_materials = false;
    let m = Mesh::load_obj_from_bytes(parts[0], &mtls, &texs, &opts, "fuzz.obj")?;
    m.validate()?;
    first.map(|_| ())
}

/// Image decoding as the pipeline does it (observations and textures):
/// [`Picture::from_bytes_limited`], then the `3 x H x W` tensor.
pub fn image(data: &[u8]) -> Result<()> {
    let l = fuzz_limits();
    let p = Picture::from_bytes_limited(data, "fuzz.img", l.max_image_pixels, &l)?;
    let t = p.to_tensor::<f32>();
    debug_assert_eq!(t.len(), 3 * p.width * p.height);
    crate::io::mesh::decode_texture(data, "fuzz.tex", l.max_texture_pixels)?;
    Ok(())
}

/// safetensors reading: [`parse_safetensors_limited`] and the state dict
/// built from it (the `forward --input` and `--weights` paths).
///
/// Also differential: the tensor-by-tensor reader of dumps
/// ([`crate::io::safetensors::LazyFile`], on a temporary file holding the
/// same bytes) accepts exactly the files the whole-buffer parser accepts
/// and reads the same tensors; a disagreement panics (a finding).
pub fn safetensors(data: &[u8]) -> Result<()> {
    let l = fuzz_limits();
    lazy_agrees(data, &l);
    let tensors = parse_safetensors_limited(data, "fuzz.safetensors", &l)?;
    StateDict::from_any(tensors, "fuzz.safetensors")?;
    Ok(())
}

/// The differential check of [`safetensors`].
fn lazy_agrees(data: &[u8], l: &Limits) {
    use std::io::Write;
    let whole = crate::io::safetensors::parse(data, "fuzz.safetensors", l);
    let Ok(mut f) = tempfile::NamedTempFile::new() else {
        return;
    };
    if f.write_all(data).and_then(|_| f.flush()).is_err() {
        return;
    }
    let lazy = crate::io::safetensors::LazyFile::open(f.path(), u64::MAX, l).and_then(|z| {
        let names: Vec<String> = z.names().map(str::to_string).collect();
        let mut out = Vec::with_capacity(names.len());
        for n in names {
            if let Some(t) = z.load(&n)? {
                out.push(t);
            }
        }
        Ok((out, z.metadata().clone()))
    });
    match (whole, lazy) {
        (Ok(p), Ok((tensors, metadata))) => {
            // Bit for bit (NaN != NaN under PartialEq).
            let bits = |t: &[crate::io::safetensors::NamedTensor]| -> Vec<_> {
                t.iter()
                    .map(|x| {
                        (
                            x.name.clone(),
                            x.shape.clone(),
                            x.data.dtype_name(),
                            x.data.to_le_bytes(),
                        )
                    })
                    .collect()
            };
            assert!(
                bits(&p.tensors) == bits(&tensors) && p.metadata == metadata,
                "LazyFile reads other tensors than parse"
            );
        }
        (Err(_), Err(_)) => {}
        (w, z) => panic!(
            "parse and LazyFile disagree: parse {:?}, lazy {:?}",
            w.map(|p| p.tensors.len()),
            z.map(|t| t.0.len())
        ),
    }
}

/// The `.pth.tar` checkpoint reader on raw bytes (a zip):
/// [`StateDict::from_bytes_limited`] (which dispatches on the zip magic).
pub fn pth_zip(data: &[u8]) -> Result<()> {
    let l = fuzz_limits();
    StateDict::from_bytes_limited(data, "fuzz.pth.tar", &l)?;
    Ok(())
}

/// The checkpoint reader's pickle interpreter behind a valid zip: the
/// input is `PICKLE [SEP STORAGE]`; the harness stores it as
/// `archive/data.pkl` and the storage bytes as `archive/data/0` and
/// `archive/data/1` (a zip the fuzzer could not build by mutation, its CRCs
/// being checked), then runs [`read_torch_zip_limited`] on it.
pub fn pth_pickle(data: &[u8]) -> Result<()> {
    let parts = split(data, 2);
    let storage = parts.get(1).copied().unwrap_or(b"");
    let zip = torch_zip(parts[0], &[("0", storage), ("1", storage)]);
    let l = fuzz_limits();
    read_torch_zip_limited(&zip, "fuzz.pth.tar", &l)?;
    Ok(())
}

/// A `torch.save`-layout zip (stored, no compression) holding `pickle` as
/// `archive/data.pkl` and each `(key, bytes)` as `archive/data/<key>`
/// (used by [`pth_pickle`] and to build seed inputs).
pub fn torch_zip(pickle: &[u8], storages: &[(&str, &[u8])]) -> Vec<u8> {
    use std::io::Write;
    let mut w = zip::ZipWriter::new(std::io::Cursor::new(Vec::new()));
    let opts =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    let mut put = |name: &str, b: &[u8]| {
        // Writing to memory cannot fail for these sizes; a failure would
        // only drop the entry, which the reader then reports.
        if w.start_file(name, opts).is_ok() {
            let _ = w.write_all(b);
        }
    };
    put("archive/data.pkl", pickle);
    for (k, b) in storages {
        put(&format!("archive/data/{k}"), b);
    }
    w.finish().map(|c| c.into_inner()).unwrap_or_default()
}

/// Dump reading in `compare`: `DUMP_A [SEP DUMP_B]` (B defaults to A);
/// both parsed with [`Dump::from_bytes_limited`], compared with the default
/// and exact tolerances, and the report rendered as text and JSON.
pub fn dump(data: &[u8]) -> Result<()> {
    let parts = split(data, 2);
    let l = fuzz_limits();
    let a = Dump::from_bytes_limited(parts[0], "a.safetensors", &l)?;
    let b = match parts.get(1) {
        Some(p) => Dump::from_bytes_limited(p, "b.safetensors", &l)?,
        None => a.clone(),
    };
    for tol in [Tolerances::default(), Tolerances::exact()] {
        let r = compare(&a, &b, &tol);
        let _ = r.to_text();
        let _ = serde_json::to_string(&r);
    }
    let _ = a.to_bytes()?;
    Ok(())
}

/// Dataset JSON: `JSON [SEP TEST_LIST]` parsed as Pix3D (all classes, with
/// and without the test list) and as cars annotations (JSON lines or an
/// array); the shard split of each result is taken too. `Ok` when any
/// reader accepts the input, else the Pix3D reader's error.
/// Predictions files (`eval --predictions`, JSON lines): parse, then write
/// every entry back and parse it again; the round trip must agree.
pub fn predictions(data: &[u8]) -> Result<()> {
    let text = String::from_utf8_lossy(data);
    let entries = crate::eval::parse_predictions(&text, "predictions.jsonl")?;
    let again: String = entries
        .iter()
        .map(|e| crate::eval::prediction_line(e) + "\n")
        .collect();
    let back = crate::eval::parse_predictions(&again, "round-trip")?;
    if back.len() != entries.len() {
        return Err(Error::invalid(
            "predictions round trip",
            "entry count changed",
        ));
    }
    Ok(())
}

/// Dataset JSON (Pix3D `pix3d.json`, optionally followed by a test list
/// after the separator) and cars annotations.
pub fn dataset(data: &[u8]) -> Result<()> {
    let parts = split(data, 2);
    let text = String::from_utf8_lossy(parts[0]);
    let test = parts.get(1).map(|t| String::from_utf8_lossy(t));
    let root = Path::new("root");
    let mut results = Vec::new();
    let r = crate::eval::datasets::pix3d::parse(root, &text, "pix3d.json", &[], None);
    if let Ok(d) = &r {
        d.shard(0, 3)?;
    }
    results.push(r.map(|_| ()));
    if let Some(t) = &test {
        let r = crate::eval::datasets::pix3d::parse(
            root,
            &text,
            "pix3d.json",
            &["chair".to_string()],
            Some((t, "test.txt")),
        );
        results.push(r.map(|_| ()));
    }
    let r = crate::eval::datasets::cars::parse(root, &text, "cars.jsonl", "stanfordcars3d");
    if let Ok(d) = &r {
        d.shard(1, 2)?;
    }
    results.push(r.map(|_| ()));
    // Accepted by any reader: Ok; else the first reader's error.
    if results.iter().any(|r| r.is_ok()) {
        return Ok(());
    }
    results.remove(0)
}

/// The CLI's numeric argument parsers: the input is split into lines and
/// every line is given to every parser (`--box`/`--K` lists of 1 to 12
/// numbers, `--K`, `--pose`, render `--size`, render `--K/--pose/--offset`
/// and the full render parameter check, `compare --tol`, and the
/// `FOCALPOSE_LIMITS` syntax).
pub fn cli_numbers(data: &[u8]) -> Result<()> {
    use crate::cli::parsers as p;
    let text = String::from_utf8_lossy(data);
    let lines: Vec<&str> = text.split('\n').collect();
    for s in &lines {
        for n in [1, 2, 4, 12] {
            let _ = p::parse_numbers("--box", s, n);
            let _ = p::render_numbers("--K", s, n);
        }
        let _ = p::parse_k("--K", s);
        let _ = p::parse_pose("--oracle-pose", s);
        let _ = p::size(s);
        let mut tols = Tolerances::default();
        let _ = p::parse_tol(s, &mut tols);
        let _ = Limits::parse_overrides(s);
    }
    // Lines 0..3 as the render command's --K, --pose, --size, --offset.
    let get = |i: usize| lines.get(i).copied().unwrap_or("").to_string();
    let args = p::RenderArgs {
        mesh: "m.obj".into(),
        k: get(0),
        pose: get(1),
        size: get(2),
        offset: get(3),
        supersample: lines
            .get(4)
            .and_then(|s| s.trim().parse().ok())
            .unwrap_or(1),
        output: "o.png".into(),
        depth: None,
        mask: None,
        ids: None,
        force: false,
        strict_materials: false,
        texture_fallback: false,
        repeat: 0,
    };
    p::render_params(&args)?;
    Ok(())
}

/// A fuzz target: its input bytes to a typed result (never a panic).
pub type Target = fn(&[u8]) -> Result<()>;

/// Every target by name (the fuzz crate's binaries and the replay test
/// iterate this list).
pub const TARGETS: [(&str, Target); 9] = [
    ("obj", obj),
    ("image", image),
    ("safetensors", safetensors),
    ("pth_zip", pth_zip),
    ("pth_pickle", pth_pickle),
    ("dump", dump),
    ("dataset", dataset),
    ("predictions", predictions),
    ("cli_numbers", cli_numbers),
];
