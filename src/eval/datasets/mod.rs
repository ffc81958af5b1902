//! Dataset readers (SPEC 6, "Datasets and preprocessing"): Pix3D
//! ([`pix3d`]) and the cars datasets StanfordCars3D / CompCars3D ([`cars`]),
//! each producing a [`Dataset`] of [`Sample`]s with the ground-truth K, TCO
//! and box of the released code, plus a deterministic shard split
//! ([`Dataset::shard`], the CLI's `--shard K/N`). [`synth`] samples the
//! training-data distributions (SPEC 8).
//!
//! Bad input (unreadable or malformed JSON, a missing or mistyped key, a
//! non-finite number, an unknown class, nothing left after filtering) is a
//! typed [`crate::Error`] naming the file, the entry (index and id) and the key.

#![warn(missing_docs)]

pub mod cars;
pub mod pix3d;

use std::path::PathBuf;

use crate::{BBox, Intrinsics, Pose, Result};

/// One annotated image.
#[derive(Debug, Clone, PartialEq)]
pub struct Sample {
    /// Stable identifier (Pix3D: the `img` path; cars: the `img` name).
    pub id: String,
    /// Image file (absolute or relative to the working directory).
    pub image_path: PathBuf,
    /// Mask file, when the dataset has one (Pix3D).
    pub mask_path: Option<PathBuf>,
    /// Mesh id as the released code names it (Pix3D `IKEA_MALM_2_BED`,
    /// cars the annotation's `model_id`).
    pub mesh_id: String,
    /// Class (`bed`, `chair`, `sofa`, `table`, `car`).
    pub category: String,
    /// Ground-truth intrinsics (pixels of the image at `image_size`).
    pub k: Intrinsics<f64>,
    /// Ground-truth object-to-camera pose.
    pub pose: Pose<f64>,
    /// Ground-truth box `[x1, y1, x2, y2]` in pixels of the image at
    /// `image_size`.
    pub bbox: BBox<f64>,
    /// `(H, W)` of the image K refers to, before the release preprocessing
    /// (Pix3D: the file; cars: after the resize to width 300).
    pub image_size: (usize, usize),
}

/// A list of samples from one dataset.
#[derive(Debug, Clone, PartialEq)]
pub struct Dataset {
    /// Dataset name (`pix3d`, `stanfordcars3d`, `compcars3d`, ...).
    pub name: String,
    /// Root directory the sample paths were resolved against.
    pub root: PathBuf,
    /// Samples in the released code's order.
    pub samples: Vec<Sample>,
}

impl Dataset {
    /// Shard `k` of `n` (0-based, `k < n`): sample `i` goes to shard
    /// `i % n`, order kept. A shard may be empty when `n` exceeds the number
    /// of samples.
    pub fn shard(&self, k: usize, n: usize) -> Result<Dataset> {
        crate::eval::shard::check_shard("shard", k, n)?;
        let idx = crate::eval::shard::shard_indices(self.samples.len(), Some((k, n)))?;
        Ok(Dataset {
            name: self.name.clone(),
            root: self.root.clone(),
            samples: idx.into_iter().map(|i| self.samples[i].clone()).collect(),
        })
    }
}

pub(crate) use crate::io::fs::read_json_text as read_text;
pub(crate) use crate::io::json::Ctx;

/// `Rz(pi) M` with the exact `Rz(pi) = diag(-1, -1, 1)` (the released code
/// uses SciPy's, whose off-diagonal entries are `±1.2e-16`: a difference of
/// one part in 1e16).
pub(crate) fn rz_pi_mat(m: &[[f64; 3]; 3]) -> [[f64; 3]; 3] {
    [
        [-m[0][0], -m[0][1], -m[0][2]],
        [-m[1][0], -m[1][1], -m[1][2]],
        m[2],
    ]
}

/// `Rz(pi) v` (exact).
pub(crate) fn rz_pi_vec(v: &[f64; 3]) -> [f64; 3] {
    [-v[0], -v[1], v[2]]
}
