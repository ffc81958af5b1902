//! Cars reader (SPEC 6, second bullet): StanfordCars3D / CompCars3D with
//! the 3D annotations of Wang et al., translating the released
//! `focalpose/scripts/preprocess_cars.py` and `StanfordCars3DDataset` /
//! `CompCars3DDataset` (`datasets/real_dataset.py`).
//!
//! The released annotations are pickles; they are not read here (unpickling
//! is unsafe). Instead this reader takes a documented JSON-lines file (one
//! JSON object per line, blank lines ignored; a single JSON array of the same
//! objects is accepted too), converted once with the Python snippet in
//! `golden/datasets/README.md`. Keys of each object:
//!
//! | key | meaning |
//! |---|---|
//! | `img` | image path relative to `root` (e.g. `cars_test/00001.jpg`, CompCars `data/image/<key>`) |
//! | `model_id` | mesh id |
//! | `azimuth`, `elevation`, `theta` | radians, as in the pickle (SciPy `from_euler` default) |
//! | `distance` | metres |
//! | `f`, `u`, `v` | focal length and principal-point offset, pixels of the width-300 image |
//! | `width`, `height` | size of the original image file |
//! | `bbox` | `[x1, y1, x2, y2]` in the width-300 image (the `bbox` of the released `*_anno_preprocessed.pkl`, which projects the mesh points) |
//!
//! Computed as the release does: the image is resized to `W = 300`,
//! `H = int(300 * height / width)` (the caller resizes the pixels with
//! `crate::stages::preprocess::cars_resize`, Pillow's `ANTIALIAS` as the release);
//! `K = [[f, 0, W//2 + u], [0, f, H//2 + v], [0, 0, 1]]`; `R = Rz(pi) Rz(theta) Rx(elevation)^T Ry(azimuth)`,
//! `t = Rz(pi) (0, 0, distance) = (0, 0, distance)`, with the right-handed
//! axis rotations `Rx(a) = [[1,0,0],[0,c,-s],[0,s,c]]`,
//! `Ry(a) = [[c,0,s],[0,1,0],[-s,0,c]]`, `Rz(a) = [[c,-s,0],[s,c,0],[0,0,1]]`
//! (`c = cos a`, `s = sin a`, libm). The release's mask is the box
//! (`crate::stages::preprocess::mask_from_box`), so samples have no mask file.

use std::path::Path;

use serde_json::Value;

use super::{read_text, rz_pi_mat, Ctx, Dataset, Sample};
use crate::base::geometry::{mat_mul, transpose};
use crate::{BBox, Error, Intrinsics, Pose, Result};

/// Width the released code resizes every cars image to.
pub const RESIZED_WIDTH: usize = crate::stages::preprocess::CARS_RESIZED_WIDTH;

fn rx(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

fn ry(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

fn rz(a: f64) -> [[f64; 3]; 3] {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}

/// Load the JSON-lines `annotations` (format above), resolving `img`
/// against `root`; `name` becomes [`Dataset::name`] (e.g.
/// `stanfordcars3d`).
pub fn load(root: &Path, annotations: &Path, name: &str) -> Result<Dataset> {
    let file = annotations.display().to_string();
    let text = read_text(annotations)?;
    parse(root, &text, &file, name)
}

/// [`load`] from the annotation text in memory (the fuzzing entry point);
/// `file` names it in errors.
pub fn parse(root: &Path, text: &str, file: &str, name: &str) -> Result<Dataset> {
    let file = file.to_string();
    let entries: Vec<(usize, Value)> = if text.trim_start().starts_with('[') {
        let v: Value =
            serde_json::from_str(text).map_err(|e| Error::format(&file, e.to_string()))?;
        v.as_array()
            .ok_or_else(|| Error::format(&file, "expected a JSON array of entries"))?
            .iter()
            .cloned()
            .enumerate()
            .collect()
    } else {
        let mut out = Vec::new();
        for (ln, line) in text.lines().enumerate() {
            if line.trim().is_empty() {
                continue;
            }
            crate::base::limits::Limits::check(
                format!("entries of {file}"),
                crate::base::limits::Limits::global().max_dataset_samples,
                out.len() as u64 + 1,
            )?;
            let v: Value = serde_json::from_str(line)
                .map_err(|e| Error::format(&file, format!("line {}: {e}", ln + 1)))?;
            out.push((out.len(), v));
        }
        out
    };
    crate::base::limits::Limits::check(
        format!("entries of {file}"),
        crate::base::limits::Limits::global().max_dataset_samples,
        entries.len() as u64,
    )?;
    let mut samples = Vec::with_capacity(entries.len());
    for (i, e) in &entries {
        if !e.is_object() {
            return Err(Error::format(&file, format!("entry {i} is not an object")));
        }
        let ctx = Ctx {
            file: &file,
            index: *i,
            id: e.get("img").and_then(Value::as_str),
        };
        samples.push(sample(&ctx, e, root)?);
    }
    if samples.is_empty() {
        return Err(Error::invalid(
            "cars dataset",
            format!("no sample in {file}"),
        ));
    }
    Ok(Dataset {
        name: name.to_string(),
        root: root.to_path_buf(),
        samples,
    })
}

fn sample(ctx: &Ctx, e: &Value, root: &Path) -> Result<Sample> {
    let img = ctx.str(e, "img")?;
    let model = ctx.str(e, "model_id")?;
    // The image resolves under the root, the model id names one file of
    // the mesh folder.
    crate::io::fs::check_relative_path(&ctx.at("img"), img)?;
    crate::io::fs::check_name(&ctx.at("model_id"), model)?;
    let az = ctx.num(e, "azimuth")?;
    let el = ctx.num(e, "elevation")?;
    let th = ctx.num(e, "theta")?;
    let d = ctx.num(e, "distance")?;
    let f = ctx.num(e, "f")?;
    let u = ctx.num(e, "u")?;
    let v = ctx.num(e, "v")?;
    let w0 = ctx.dim(ctx.get(e, "width")?, "width")?;
    let h0 = ctx.dim(ctx.get(e, "height")?, "height")?;
    let b = ctx.nums(e, "bbox", 4)?;
    if f <= 0.0 {
        return Err(Error::invalid(ctx.at("f"), format!("{f} <= 0")));
    }
    let w = RESIZED_WIDTH;
    // Python: int(300 * h / w), true division of integers then truncation.
    let h = ((RESIZED_WIDTH * h0) as f64 / w0 as f64) as usize;
    if h == 0 {
        return Err(Error::invalid(
            ctx.at("height"),
            format!("{w0}x{h0} resizes to zero rows"),
        ));
    }
    let r = rz_pi_mat(&mat_mul(&mat_mul(&rz(th), &transpose(&rx(el))), &ry(az)));
    Ok(Sample {
        id: img.to_string(),
        image_path: root.join(img),
        mask_path: None,
        mesh_id: model.to_string(),
        category: "car".to_string(),
        k: Intrinsics {
            fx: f,
            fy: f,
            cx: (w / 2) as f64 + u,
            cy: (h / 2) as f64 + v,
        },
        pose: Pose {
            r,
            t: [0.0, 0.0, d],
        },
        bbox: BBox {
            x1: b[0],
            y1: b[1],
            x2: b[2],
            y2: b[3],
        },
        image_size: (h, w),
    })
}
