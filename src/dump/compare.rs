//! `compare`: where two stage dumps diverge (SPEC 9).
//!
//! Every tensor present in both dumps is compared in pipeline order (the
//! first dump's order) with: max |a-b|, max |a-b| relative to the tensor's
//! magnitude (`max(max|a|, max|b|)`), max ULP distance, and the count of
//! elements over the stage tolerance. An element is over tolerance when
//! `|a-b| > atol + rtol * magnitude`; a tensor fails when more than
//! `max_fraction` of its elements are over (0 for every stage but the
//! rasterised ones, where a silhouette pixel may flip).
//!
//! Coverage (docs/dumps.md, "What compare requires"): the comparison fails
//! when no tensor is shared, and when a tensor of the reference dump `b`
//! that a run at `a`'s dump level writes is missing from `a` (`a`'s level is
//! the highest level of its interface names; [`crate::dump::names`]).
//! Names matching an allowed pattern (`*` matches any run of characters)
//! are not required.

use serde::Serialize;

use crate::dump::names::{DumpLevel, Name};
use crate::dump::{Dump, DumpData, DumpIndex, DumpTensor};

pub use crate::dump::names::Stage;

/// Where a comparison reads its tensors: a [`Dump`] in memory, or a
/// [`DumpIndex`] on disk (the CLI: one tensor pair in memory at a time).
pub trait TensorSource {
    /// Why a tensor could not be read ([`std::convert::Infallible`] for a
    /// dump in memory).
    type Error: Into<crate::Error>;
    /// Tensor names in pipeline order.
    fn tensor_names(&self) -> Vec<&str>;
    /// True when tensor `name` is present.
    fn has(&self, name: &str) -> bool;
    /// Tensor `name`, `None` when absent.
    fn tensor(
        &self,
        name: &str,
    ) -> std::result::Result<Option<std::borrow::Cow<'_, DumpTensor>>, Self::Error>;
}

impl TensorSource for Dump {
    type Error = std::convert::Infallible;
    fn tensor_names(&self) -> Vec<&str> {
        self.tensors().iter().map(|t| t.name.as_str()).collect()
    }
    fn has(&self, name: &str) -> bool {
        self.get(name).is_some()
    }
    fn tensor(
        &self,
        name: &str,
    ) -> std::result::Result<Option<std::borrow::Cow<'_, DumpTensor>>, Self::Error> {
        Ok(self.get(name).map(std::borrow::Cow::Borrowed))
    }
}

impl TensorSource for DumpIndex {
    type Error = crate::Error;
    fn tensor_names(&self) -> Vec<&str> {
        self.names().iter().map(String::as_str).collect()
    }
    fn has(&self, name: &str) -> bool {
        self.contains(name)
    }
    fn tensor(
        &self,
        name: &str,
    ) -> std::result::Result<Option<std::borrow::Cow<'_, DumpTensor>>, Self::Error> {
        Ok(self.load(name)?.map(std::borrow::Cow::Owned))
    }
}

/// Tolerance of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerance {
    /// Absolute tolerance.
    pub atol: f64,
    /// Tolerance relative to the tensor's magnitude.
    pub rtol: f64,
    /// Share of elements allowed over tolerance.
    pub max_fraction: f64,
}

/// Default tolerances per stage, for a float32 port against this oracle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerances {
    /// Poses, intrinsics, boxes, points.
    pub geometry: Tolerance,
    /// The roi_align crop.
    pub crop: Tolerance,
    /// Rasterised outputs.
    pub render: Tolerance,
    /// Network activations and outputs.
    pub network: Tolerance,
}

impl Default for Tolerances {
    /// geometry `rtol 1e-4`; crop `atol 1e-3` (values in [0, 1]); render
    /// `atol 1/255 + 1e-6` with 1% of the pixels allowed to differ more
    /// (silhouette flips); network `rtol 1e-3` of the tensor's magnitude.
    fn default() -> Self {
        Tolerances {
            geometry: Tolerance {
                atol: 0.0,
                rtol: 1e-4,
                max_fraction: 0.0,
            },
            crop: Tolerance {
                atol: 1e-3,
                rtol: 0.0,
                max_fraction: 0.0,
            },
            render: Tolerance {
                atol: 1.0 / 255.0 + 1e-6,
                rtol: 1e-6,
                max_fraction: 0.01,
            },
            network: Tolerance {
                atol: 0.0,
                rtol: 1e-3,
                max_fraction: 0.0,
            },
        }
    }
}

impl Tolerances {
    /// All stages exact (bitwise equality up to the sign of zero).
    pub fn exact() -> Self {
        let z = Tolerance {
            atol: 0.0,
            rtol: 0.0,
            max_fraction: 0.0,
        };
        Tolerances {
            geometry: z,
            crop: z,
            render: z,
            network: z,
        }
    }
    /// The tolerance of a stage.
    pub fn of(&self, stage: Stage) -> Tolerance {
        match stage {
            Stage::Geometry => self.geometry,
            Stage::Crop => self.crop,
            Stage::Render => self.render,
            Stage::Network => self.network,
        }
    }
    /// Mutable access to a stage's tolerance.
    pub fn of_mut(&mut self, stage: Stage) -> &mut Tolerance {
        match stage {
            Stage::Geometry => &mut self.geometry,
            Stage::Crop => &mut self.crop,
            Stage::Render => &mut self.render,
            Stage::Network => &mut self.network,
        }
    }
}

/// The comparison of one tensor present in both dumps.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TensorDiff {
    /// Dump name.
    pub name: String,
    /// Stage whose tolerance applies.
    pub stage: Stage,
    /// dtype in the first dump.
    pub dtype_a: String,
    /// dtype in the second dump.
    pub dtype_b: String,
    /// Shape in the first dump.
    pub shape: Vec<usize>,
    /// Shapes differ (the tensor fails; no statistics).
    pub shape_mismatch: bool,
    /// Largest `|a - b|`.
    pub max_abs: f64,
    /// `max_abs / magnitude` (0 when both are zero).
    pub max_rel: f64,
    /// `max(max|a|, max|b|)`.
    pub magnitude: f64,
    /// Max ULP distance in the narrower float type of the two (integer
    /// difference for integer tensors).
    pub max_ulp: u64,
    /// Flat index of the worst element.
    pub worst_index: usize,
    /// Elements over tolerance.
    pub count_over: usize,
    /// Elements.
    pub len: usize,
    /// NaN in either tensor (always a failure).
    pub non_finite: bool,
    /// The tolerance applied.
    pub tolerance: Tolerance,
    /// Within tolerance.
    pub pass: bool,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    /// The shared tensors, in the first dump's order.
    pub tensors: Vec<TensorDiff>,
    /// Names only in the first dump.
    pub only_in_a: Vec<String>,
    /// Names only in the second (reference) dump.
    pub only_in_b: Vec<String>,
    /// The first tensor over tolerance, in pipeline order.
    pub first_failure: Option<String>,
    /// Shared tensors over tolerance.
    pub n_failed: usize,
    /// The first dump's level: the highest level of its interface names
    /// (`None` when it holds none).
    pub level_a: Option<DumpLevel>,
    /// Names of the reference that a run at `level_a` writes (Geometry when
    /// `level_a` is `None`) and the first dump lacks, less the allowed ones:
    /// each fails the comparison.
    pub missing: Vec<String>,
    /// Names of the reference missing from the first dump but allowed by an
    /// `--allow-missing` pattern (or above the first dump's level).
    pub missing_allowed: Vec<String>,
    /// Names of the first dump that the reference lacks (reported, not a
    /// failure).
    pub extra: Vec<String>,
}

impl Report {
    /// True when at least one tensor is shared, every shared tensor is
    /// within tolerance and no required tensor is missing.
    pub fn passed(&self) -> bool {
        self.n_failed == 0 && !self.tensors.is_empty() && self.missing.is_empty()
    }

    /// The coverage failures in words (empty when none).
    pub fn missing_lines(&self) -> Vec<String> {
        let mut v = Vec::new();
        if self.tensors.is_empty() {
            v.push("FAIL: the dumps share no tensor (nothing was compared)".to_string());
        }
        if !self.missing.is_empty() {
            v.push(format!(
                "FAIL: {} tensor(s) of the reference missing from A at its level {}: {}",
                self.missing.len(),
                self.level_a
                    .map(|l| format!("{l:?}").to_lowercase())
                    .unwrap_or_else(|| "geometry (A holds no interface name)".into()),
                self.missing.join(", ")
            ));
        }
        v
    }
    /// Human-readable table.
    pub fn to_text(&self) -> String {
        let mut s = String::new();
        s.push_str(&format!(
            "{:<28} {:>9} {:>11} {:>11} {:>10} {:>10}  status\n",
            "tensor", "stage", "max_abs", "max_rel", "max_ulp", "over"
        ));
        for t in &self.tensors {
            let status = if t.pass { "ok" } else { "FAIL" };
            if t.shape_mismatch {
                s.push_str(&format!(
                    "{:<28} {:>9} shape mismatch ({} vs {})  FAIL\n",
                    t.name,
                    format!("{:?}", t.stage).to_lowercase(),
                    t.dtype_a,
                    t.dtype_b
                ));
                continue;
            }
            s.push_str(&format!(
                "{:<28} {:>9} {:>11.3e} {:>11.3e} {:>10} {:>10}  {}\n",
                t.name,
                format!("{:?}", t.stage).to_lowercase(),
                t.max_abs,
                t.max_rel,
                t.max_ulp,
                format!("{}/{}", t.count_over, t.len),
                status
            ));
        }
        if !self.extra.is_empty() {
            s.push_str(&format!("only in A (extra): {}\n", self.extra.join(", ")));
        }
        if !self.only_in_b.is_empty() {
            s.push_str(&format!("only in B: {}\n", self.only_in_b.join(", ")));
        }
        if !self.missing_allowed.is_empty() {
            s.push_str(&format!(
                "missing from A, not required: {}\n",
                self.missing_allowed.join(", ")
            ));
        }
        for l in self.missing_lines() {
            s.push_str(&l);
            s.push('\n');
        }
        match &self.first_failure {
            Some(n) => s.push_str(&format!(
                "{} tensor(s) over tolerance; first divergence: {n}\n",
                self.n_failed
            )),
            None if self.passed() => s.push_str(&format!(
                "all {} shared tensors within tolerance\n",
                self.tensors.len()
            )),
            None => s.push_str(&format!(
                "{} shared tensors within tolerance, but the comparison FAILS (see above)\n",
                self.tensors.len()
            )),
        }
        s
    }
}

fn ulp_f32(a: f32, b: f32) -> u64 {
    use crate::Real;
    a.ulp_distance(b)
}

fn ulp_f64(a: f64, b: f64) -> u64 {
    use crate::Real;
    a.ulp_distance(b)
}

/// Compare one pair of tensors.
pub fn compare_tensor(a: &DumpTensor, b: &DumpTensor, tol: Tolerance) -> TensorDiff {
    let stage = crate::dump::names::stage_of(&a.name);
    let mut d = TensorDiff {
        name: a.name.clone(),
        stage,
        dtype_a: a.data.dtype_name().into(),
        dtype_b: b.data.dtype_name().into(),
        shape: a.shape.clone(),
        shape_mismatch: a.shape != b.shape || a.data.len() != b.data.len(),
        max_abs: 0.0,
        max_rel: 0.0,
        magnitude: 0.0,
        max_ulp: 0,
        worst_index: 0,
        count_over: 0,
        len: a.data.len(),
        non_finite: false,
        tolerance: tol,
        pass: false,
    };
    if d.shape_mismatch {
        return d;
    }
    let va = a.data.to_f64();
    let vb = b.data.to_f64();
    let mut mag = 0.0f64;
    for (&x, &y) in va.iter().zip(&vb) {
        if !x.is_finite() || !y.is_finite() {
            d.non_finite = true;
        }
        mag = mag.max(x.abs()).max(y.abs());
    }
    d.magnitude = mag;
    let thr = tol.atol + tol.rtol * mag;
    let narrow32 = matches!(a.data, DumpData::F32(_)) || matches!(b.data, DumpData::F32(_));
    let is_float = matches!(a.data, DumpData::F32(_) | DumpData::F64(_))
        && matches!(b.data, DumpData::F32(_) | DumpData::F64(_));
    for (i, (&x, &y)) in va.iter().zip(&vb).enumerate() {
        let e = (x - y).abs();
        if e > d.max_abs || (e.is_nan() && !d.max_abs.is_nan()) {
            d.max_abs = e;
            d.worst_index = i;
        }
        let ulp = if !is_float {
            e as u64
        } else if narrow32 {
            ulp_f32(x as f32, y as f32)
        } else {
            ulp_f64(x, y)
        };
        d.max_ulp = d.max_ulp.max(ulp);
        if e > thr || e.is_nan() {
            d.count_over += 1;
        }
    }
    d.max_rel = if mag > 0.0 { d.max_abs / mag } else { 0.0 };
    let allowed = (tol.max_fraction * d.len as f64).floor() as usize;
    d.pass = !d.non_finite && d.count_over <= allowed;
    d
}

/// Glob match: `*` matches any run of characters, everything else itself.
pub fn glob_match(pattern: &str, name: &str) -> bool {
    let p: Vec<char> = pattern.chars().collect();
    let n: Vec<char> = name.chars().collect();
    // Greedy with backtracking to the last star (linear in practice).
    let (mut i, mut j) = (0, 0);
    let mut star: Option<(usize, usize)> = None;
    while j < n.len() {
        if i < p.len() && p[i] != '*' && p[i] == n[j] {
            i += 1;
            j += 1;
        } else if i < p.len() && p[i] == '*' {
            star = Some((i, j));
            i += 1;
        } else if let Some((si, sj)) = star {
            i = si + 1;
            j = sj + 1;
            star = Some((si, sj + 1));
        } else {
            return false;
        }
    }
    p[i..].iter().all(|&c| c == '*')
}

/// The level of a dump: the highest level of its interface names.
pub fn dump_level(d: &Dump) -> Option<DumpLevel> {
    level_of(d)
}

fn level_of<S: TensorSource + ?Sized>(d: &S) -> Option<DumpLevel> {
    d.tensor_names()
        .into_iter()
        .filter_map(Name::parse)
        .map(|n| n.level())
        .max()
}

/// Compare every tensor present in both dumps, in `a`'s order; no missing
/// tensor is allowed ([`compare_with`]).
pub fn compare(a: &Dump, b: &Dump, tol: &Tolerances) -> Report {
    compare_with(a, b, tol, &[])
}

/// Compare every tensor present in both dumps, in `a`'s order, and check
/// coverage (module doc): `allow_missing` are glob patterns of reference
/// names `a` need not hold.
pub fn compare_with(a: &Dump, b: &Dump, tol: &Tolerances, allow_missing: &[String]) -> Report {
    match compare_sources(a, b, tol, allow_missing) {
        Ok(r) => r,
        Err(e) => match e {},
    }
}

/// [`compare_with`] on any [`TensorSource`]s; one tensor of each is held
/// at a time (besides what the sources hold).
pub fn compare_sources<S: TensorSource>(
    a: &S,
    b: &S,
    tol: &Tolerances,
    allow_missing: &[String],
) -> std::result::Result<Report, S::Error> {
    let mut tensors = Vec::new();
    let mut only_in_a = Vec::new();
    for name in a.tensor_names() {
        match b.tensor(name)? {
            Some(tb) => {
                let Some(ta) = a.tensor(name)? else {
                    continue;
                };
                tensors.push(compare_tensor(
                    &ta,
                    &tb,
                    tol.of(crate::dump::names::stage_of(name)),
                ))
            }
            None => only_in_a.push(name.to_string()),
        }
    }
    let only_in_b: Vec<String> = b
        .tensor_names()
        .into_iter()
        .filter(|n| !a.has(n))
        .map(str::to_string)
        .collect();
    let level_a = level_of(a);
    let required = level_a.unwrap_or(DumpLevel::Geometry);
    let (mut missing, mut missing_allowed) = (Vec::new(), Vec::new());
    for name in &only_in_b {
        let needed = Name::parse(name).is_some_and(|n| n.level() <= required)
            && !allow_missing.iter().any(|p| glob_match(p, name));
        if needed {
            missing.push(name.clone());
        } else {
            missing_allowed.push(name.clone());
        }
    }
    let first_failure = tensors.iter().find(|t| !t.pass).map(|t| t.name.clone());
    let n_failed = tensors.iter().filter(|t| !t.pass).count();
    Ok(Report {
        tensors,
        extra: only_in_a.clone(),
        only_in_a,
        only_in_b,
        first_failure,
        n_failed,
        level_a,
        missing,
        missing_allowed,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn stage_of_names() {
        assert_eq!(
            crate::dump::names::stage_of("iter01/net/layer3"),
            Stage::Network
        );
        assert_eq!(
            crate::dump::names::stage_of("iter01/outputs"),
            Stage::Network
        );
        assert_eq!(crate::dump::names::stage_of("iter12/crop"), Stage::Crop);
        assert_eq!(crate::dump::names::stage_of("iter12/render"), Stage::Render);
        assert_eq!(crate::dump::names::stage_of("init/TCO"), Stage::Geometry);
    }
    #[test]
    fn flags_only_the_perturbed_tensor() {
        let mut a = Dump::new();
        a.push("init/TCO", &[2], vec![1.0f32, 2.0]);
        a.push("iter01/crop", &[3], vec![0.5f32, 0.25, 0.0]);
        let mut b = a.clone();
        b.push("iter01/crop", &[3], vec![0.5f32, 0.26, 0.0]);
        let r = compare(&a, &b, &Tolerances::default());
        assert_eq!(r.n_failed, 1);
        assert_eq!(r.first_failure.as_deref(), Some("iter01/crop"));
        let c = &r.tensors[1];
        assert_eq!(c.worst_index, 1);
        assert_eq!(c.count_over, 1);
        assert!((c.max_abs - 0.01).abs() < 1e-7);
        assert!(r.tensors[0].pass && r.tensors[0].max_ulp == 0);
    }
    #[test]
    fn ulp_and_shape_mismatch() {
        let mut a = Dump::new();
        a.push("x", &[1], vec![1.0f32]);
        a.push("y", &[2], vec![1.0f64, 2.0]);
        let mut b = Dump::new();
        b.push("x", &[1], vec![f32::from_bits(1.0f32.to_bits() + 3)]);
        b.push("y", &[1, 2], vec![1.0f64, 2.0]);
        let r = compare(&a, &b, &Tolerances::exact());
        assert_eq!(r.tensors[0].max_ulp, 3);
        assert!(r.tensors[1].shape_mismatch && !r.tensors[1].pass);
    }
}
