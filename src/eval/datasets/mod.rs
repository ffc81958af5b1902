//! Dataset readers (SPEC 6, "Datasets and preprocessing"): Pix3D
//! ([`pix3d`]) and the cars datasets StanfordCars3D / CompCars3D ([`cars`]),
//! each producing a [`Dataset`] of [`Sample`]s with the ground-truth K, TCO
//! and box of the released code, plus a deterministic shard split
//! ([`Dataset::shard`], the CLI's `--shard K/N`). [`synth`] samples the
//! training-data distributions (SPEC 8).
//!
//! Bad input (unreadable or malformed JSON, a missing or mistyped key, a
//! non-finite number, an unknown class, nothing left after filtering) is a
//! typed [`Error`] naming the file, the entry (index and id) and the key.

#![warn(missing_docs)]

pub mod cars;
pub mod pix3d;

use std::path::{Path, PathBuf};

use serde_json::Value;

use crate::{BBox, Error, Intrinsics, Pose, Result};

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
        if n == 0 || k >= n {
            return Err(Error::invalid(
                "shard",
                format!("{k}/{n}: need N > 0 and 0 <= K < N"),
            ));
        }
        Ok(Dataset {
            name: self.name.clone(),
            root: self.root.clone(),
            samples: self
                .samples
                .iter()
                .enumerate()
                .filter(|(i, _)| i % n == k)
                .map(|(_, s)| s.clone())
                .collect(),
        })
    }
}

/// Where a JSON value came from, for error messages.
pub(crate) struct Ctx<'a> {
    /// File name.
    pub file: &'a str,
    /// Entry index in the file (0-based).
    pub index: usize,
    /// Entry id when known.
    pub id: Option<&'a str>,
}

impl Ctx<'_> {
    pub(crate) fn at(&self, key: &str) -> String {
        match self.id {
            Some(id) => format!("{} entry {} ({id}) key '{key}'", self.file, self.index),
            None => format!("{} entry {} key '{key}'", self.file, self.index),
        }
    }

    pub(crate) fn get<'v>(&self, v: &'v Value, key: &str) -> Result<&'v Value> {
        v.get(key)
            .ok_or_else(|| Error::Missing { what: self.at(key) })
    }

    pub(crate) fn str<'v>(&self, v: &'v Value, key: &str) -> Result<&'v str> {
        self.get(v, key)?
            .as_str()
            .ok_or_else(|| Error::invalid(self.at(key), "expected a string"))
    }

    pub(crate) fn bool(&self, v: &Value, key: &str) -> Result<bool> {
        self.get(v, key)?
            .as_bool()
            .ok_or_else(|| Error::invalid(self.at(key), "expected true or false"))
    }

    fn num_of(&self, v: &Value, what: &str) -> Result<f64> {
        json_number(v, what)
    }

    pub(crate) fn num(&self, v: &Value, key: &str) -> Result<f64> {
        self.num_of(self.get(v, key)?, &self.at(key))
    }

    /// A flat array of exactly `n` finite numbers.
    pub(crate) fn nums(&self, v: &Value, key: &str, n: usize) -> Result<Vec<f64>> {
        let a = self
            .get(v, key)?
            .as_array()
            .ok_or_else(|| Error::invalid(self.at(key), "expected an array"))?;
        if a.len() != n {
            return Err(Error::shape(
                self.at(key),
                n.to_string(),
                a.len().to_string(),
            ));
        }
        a.iter().map(|x| self.num_of(x, &self.at(key))).collect()
    }

    /// A 3 x 3 array of finite numbers (row-major).
    pub(crate) fn mat3(&self, v: &Value, key: &str) -> Result<[[f64; 3]; 3]> {
        let a = self
            .get(v, key)?
            .as_array()
            .ok_or_else(|| Error::invalid(self.at(key), "expected a 3 x 3 array"))?;
        if a.len() != 3 {
            return Err(Error::shape(
                self.at(key),
                "3 x 3",
                format!("{} rows", a.len()),
            ));
        }
        let mut m = [[0.0; 3]; 3];
        for (r, row) in a.iter().enumerate() {
            let row = row
                .as_array()
                .ok_or_else(|| Error::invalid(self.at(key), "expected a 3 x 3 array"))?;
            if row.len() != 3 {
                return Err(Error::shape(
                    self.at(key),
                    "3 x 3",
                    format!("row {r} of length {}", row.len()),
                ));
            }
            for c in 0..3 {
                m[r][c] = self.num_of(&row[c], &self.at(key))?;
            }
        }
        Ok(m)
    }

    /// A positive integer (JSON integer, or a float with integral value).
    pub(crate) fn dim(&self, x: &Value, key: &str) -> Result<usize> {
        let f = self.num_of(x, &self.at(key))?;
        if f < 1.0 || f.fract() != 0.0 || f > (1u64 << 31) as f64 {
            return Err(Error::invalid(
                self.at(key),
                format!("{f} is not a positive integer size"),
            ));
        }
        Ok(f as usize)
    }
}

/// Read a whole text file with a typed error.
pub(crate) fn read_text(path: &Path) -> Result<String> {
    let bytes = crate::io::checkpoint::read_file_bounded_by(
        path,
        crate::base::limits::Limits::global().max_file_bytes,
    )?;
    String::from_utf8(bytes)
        .map_err(|_| Error::format(path.display().to_string(), "not UTF-8 text"))
}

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

/// A finite JSON number; `"NaN"`/`"inf"` strings (serde_json cannot hold
/// NaN or infinity) are reported as non-finite so the message says what is
/// wrong. `what` names the entry and key.
pub(crate) fn json_number(v: &Value, what: &str) -> Result<f64> {
    match v {
        Value::Number(n) => n
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::non_finite(what.to_string())),
        Value::String(s)
            if matches!(
                s.to_ascii_lowercase().as_str(),
                "nan" | "inf" | "-inf" | "infinity" | "-infinity"
            ) =>
        {
            Err(Error::non_finite(what.to_string()))
        }
        _ => Err(Error::invalid(what.to_string(), "expected a number")),
    }
}
