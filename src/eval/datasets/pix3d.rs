//! Pix3D reader (SPEC 6, first bullet), translating the released
//! `Pix3DDataset` (focalpose `datasets/real_dataset.py`):
//!
//! - `pix3d.json` is a JSON array of entries with `category, img, mask,
//!   model, focal_length` (mm, 32 mm sensor width), `img_size [W, H]`,
//!   `rot_mat` (3 x 3), `trans_mat` (3), `bbox [x1, y1, x2, y2]`,
//!   `occluded, truncated, slightly_occluded`.
//! - Per class, in file order: keep the entries of that category with all
//!   three flags false; then drop the one entry the release drops because it
//!   breaks its pipeline (0-based position in that filtered list: bed 217,
//!   chair 2563, sofa 76, table 257; [`RELEASE_DROPPED`]) when the list is
//!   that long; then, with a test list (`pix3d_test_list.txt`, one
//!   `/<category>/<name>` per line), keep the entries whose `img` equals
//!   `"img" + line` (the released test split).
//! - `f = focal_length * W / 32` px, `c = (W/2, H/2)`;
//!   `TCO = [Rz(pi) rot_mat | Rz(pi) trans_mat]` (the release goes through
//!   `inv(inv(TCO))`: identical up to rounding).
//! - Mesh id: `model` without `model/<category>/` and `/model.obj`, plus
//!   `_<CATEGORY>` (e.g. `IKEA_MALM_2_BED`). Chair entries whose model path
//!   contains one of `IKEA_JULES_1, IKEA_MARKUS, IKEA_PATRIK, IKEA_SKRUVSTA,
//!   IKEA_SNILLE_1` are mapped to `model/chair/<that>/model.obj` first (the
//!   release's fix for several models in one folder).
//! - The mask file holds 0/255; the release's label is `(v / 255) as u8`,
//!   i.e. 1 where `v == 255` ([`mask_labels`]).
//!
//! Classes are processed in the order given (empty: bed, chair, sofa,
//! table), and samples concatenated.

use std::collections::HashSet;
use std::path::Path;

use serde_json::Value;

use super::{read_text, rz_pi_mat, rz_pi_vec, Ctx, Dataset, Sample};
use crate::{BBox, Error, Intrinsics, Pose, Result};

/// The four Pix3D classes FocalPose evaluates, in the default order.
pub const CLASSES: [&str; 4] = ["bed", "chair", "sofa", "table"];

/// Per class, the 0-based position (in the class's flag-filtered list) of
/// the entry the released code drops.
pub const RELEASE_DROPPED: [(&str, usize); 4] =
    [("bed", 217), ("chair", 2563), ("sofa", 76), ("table", 257)];

const CHAIR_MULTI_MODELS: [&str; 5] = [
    "IKEA_JULES_1",
    "IKEA_MARKUS",
    "IKEA_PATRIK",
    "IKEA_SKRUVSTA",
    "IKEA_SNILLE_1",
];

/// The release's label mask from a Pix3D mask file's grey values:
/// `(v / 255.0) as u8`, i.e. 1 for 255 and 0 otherwise.
pub fn mask_labels(grey: &[u8]) -> Vec<u8> {
    grey.iter().map(|&v| u8::from(v == 255)).collect()
}

/// Read a Pix3D mask file (8-bit grey PNG) as the release's labels
/// ([`mask_labels`]): returns `(labels, H, W)`. A file with colour is
/// converted to grey first (the release would fail on it). Size-limited
/// like [`crate::io::picture::Picture::load`].
pub fn load_mask_labels(path: &Path) -> Result<(Vec<u8>, usize, usize)> {
    let name = path.display().to_string();
    let open = || {
        image::ImageReader::open(path)
            .map_err(|e| Error::io(path, e))?
            .with_guessed_format()
            .map_err(|e| Error::io(path, e))
    };
    let (w, h) = open()?
        .into_dimensions()
        .map_err(|e| Error::format(&name, format!("not a readable mask image: {e}")))?;
    let px = w as u64 * h as u64;
    if px > crate::base::limits::Limits::global().max_image_pixels {
        return Err(Error::Limit {
            what: format!("{name}: mask pixels"),
            limit: crate::base::limits::Limits::global().max_image_pixels,
            got: px,
        });
    }
    let img = open()?
        .decode()
        .map_err(|e| Error::format(&name, format!("not a readable mask image: {e}")))?;
    let grey = img.to_luma8();
    let (w, h) = (grey.width() as usize, grey.height() as usize);
    Ok((mask_labels(grey.as_raw()), h, w))
}

/// Load `json` (usually `root/pix3d.json`) for `classes` (empty = all four),
/// resolving `img`/`mask` against `root`; with `test_list` keep only the
/// released test split.
pub fn load(
    root: &Path,
    json: &Path,
    classes: &[String],
    test_list: Option<&Path>,
) -> Result<Dataset> {
    let classes = resolve_classes(classes)?;
    let file = json.display().to_string();
    let text = read_text(json)?;
    let test_text = match test_list {
        Some(p) => Some((read_text(p)?, p.display().to_string())),
        None => None,
    };
    parse(
        root,
        &text,
        &file,
        &classes,
        test_text.as_ref().map(|(t, n)| (t.as_str(), n.as_str())),
    )
}

/// [`load`] from the JSON text in memory (the fuzzing entry point): `file`
/// names it in errors and `test_list` is the released test list's
/// `(text, name)`.
pub fn parse(
    root: &Path,
    text: &str,
    file: &str,
    classes: &[String],
    test_list: Option<(&str, &str)>,
) -> Result<Dataset> {
    let classes = resolve_classes(classes)?;
    let file = file.to_string();
    let v: Value = serde_json::from_str(text).map_err(|e| Error::format(&file, e.to_string()))?;
    let entries = v
        .as_array()
        .ok_or_else(|| Error::format(&file, "expected a JSON array of entries"))?;
    crate::base::limits::Limits::check(
        format!("entries of {file}"),
        crate::base::limits::Limits::global().max_dataset_samples,
        entries.len() as u64,
    )?;

    // The release strips only '\n'; a '\r' of a CRLF file is dropped too
    // here.
    let test_ids: Option<HashSet<String>> = test_list.map(|(t, _)| {
        t.split('\n')
            .map(|l| format!("img{}", l.strip_suffix('\r').unwrap_or(l)))
            .collect()
    });

    let mut samples = Vec::new();
    for class in &classes {
        // Flag filter, in file order (only entries of this class are read).
        let mut kept: Vec<(usize, &Value)> = Vec::new();
        for (i, e) in entries.iter().enumerate() {
            let ctx = Ctx {
                file: &file,
                index: i,
                id: e.get("img").and_then(Value::as_str),
            };
            if !e.is_object() {
                return Err(Error::format(&file, format!("entry {i} is not an object")));
            }
            if ctx.str(e, "category")? != class {
                continue;
            }
            let visible = !ctx.bool(e, "occluded")?
                && !ctx.bool(e, "truncated")?
                && !ctx.bool(e, "slightly_occluded")?;
            if visible {
                kept.push((i, e));
            }
        }
        let drop_at = RELEASE_DROPPED
            .iter()
            .find(|(c, _)| c == class)
            .map(|&(_, d)| d)
            .expect("class checked above");
        if drop_at < kept.len() {
            kept.remove(drop_at);
        }
        for (i, e) in kept {
            let ctx = Ctx {
                file: &file,
                index: i,
                id: e.get("img").and_then(Value::as_str),
            };
            let img = ctx.str(e, "img")?;
            if let Some(ids) = &test_ids {
                if !ids.contains(img) {
                    continue;
                }
            }
            samples.push(sample(&ctx, e, root, class)?);
        }
    }
    if samples.is_empty() {
        return Err(Error::invalid(
            "pix3d dataset",
            format!(
                "no sample left in {file} after filtering (classes {}, test list {})",
                classes.join(","),
                test_list.map_or("none", |(_, n)| n)
            ),
        ));
    }
    Ok(Dataset {
        name: "pix3d".to_string(),
        root: root.to_path_buf(),
        samples,
    })
}

fn sample(ctx: &Ctx, e: &Value, root: &Path, class: &str) -> Result<Sample> {
    let img = ctx.str(e, "img")?;
    let mask = ctx.str(e, "mask")?;
    let mut model = ctx.str(e, "model")?.to_string();
    // Paths resolved under the root stay under it.
    for (key, p) in [("img", img), ("mask", mask), ("model", model.as_str())] {
        crate::io::fs::check_relative_path(&ctx.at(key), p)?;
    }
    if class == "chair" {
        if let Some(m) = CHAIR_MULTI_MODELS.iter().find(|m| model.contains(*m)) {
            model = format!("model/chair/{m}/model.obj");
        }
    }
    let mesh_id = format!(
        "{}_{}",
        model
            .replace(&format!("model/{class}/"), "")
            .replace("/model.obj", ""),
        class.to_uppercase()
    );
    let size = ctx
        .get(e, "img_size")?
        .as_array()
        .ok_or_else(|| Error::invalid(ctx.at("img_size"), "expected [W, H]"))?;
    if size.len() != 2 {
        return Err(Error::shape(
            ctx.at("img_size"),
            "[W, H]",
            size.len().to_string(),
        ));
    }
    let w = ctx.dim(&size[0], "img_size")?;
    let h = ctx.dim(&size[1], "img_size")?;
    let fmm = ctx.num(e, "focal_length")?;
    if fmm <= 0.0 {
        return Err(Error::invalid(
            ctx.at("focal_length"),
            format!("{fmm} <= 0"),
        ));
    }
    let f = fmm * w as f64 / 32.0;
    let r = ctx.mat3(e, "rot_mat")?;
    let t = ctx.nums(e, "trans_mat", 3)?;
    let b = ctx.nums(e, "bbox", 4)?;
    Ok(Sample {
        id: img.to_string(),
        image_path: root.join(img),
        mask_path: Some(root.join(mask)),
        mesh_id,
        category: class.to_string(),
        k: Intrinsics {
            fx: f,
            fy: f,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        },
        pose: Pose {
            r: rz_pi_mat(&r),
            t: rz_pi_vec(&[t[0], t[1], t[2]]),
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

/// The requested classes (empty = all four), each checked against
/// [`CLASSES`].
fn resolve_classes(classes: &[String]) -> Result<Vec<String>> {
    let classes: Vec<String> = if classes.is_empty() {
        CLASSES.iter().map(|s| s.to_string()).collect()
    } else {
        classes.to_vec()
    };
    for c in &classes {
        if !CLASSES.contains(&c.as_str()) {
            return Err(Error::invalid(
                "pix3d class",
                format!("'{c}' (known: {})", CLASSES.join(", ")),
            ));
        }
    }
    Ok(classes)
}
