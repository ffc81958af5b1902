//! `compare`: where two stage dumps diverge (SPEC 9).
//!
//! Every tensor present in both dumps is compared in pipeline order (the
//! first dump's order) with: max |a-b|, max |a-b| relative to the tensor's
//! magnitude (`max(max|a|, max|b|)`), max ULP distance, and the count of
//! elements over the stage tolerance. An element is over tolerance when
//! `|a-b| > atol + rtol * magnitude`; a tensor fails when more than
//! `max_fraction` of its elements are over (0 for every stage but the
//! rasterised ones, where a silhouette pixel may flip).

use serde::Serialize;

use crate::dump::{Dump, DumpData, DumpTensor};

pub use crate::dump::names::Stage;

/// Tolerance of one stage.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerance {
    pub atol: f64,
    pub rtol: f64,
    /// Share of elements allowed over tolerance.
    pub max_fraction: f64,
}

/// Default tolerances per stage, for a float32 port against this oracle.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct Tolerances {
    pub geometry: Tolerance,
    pub crop: Tolerance,
    pub render: Tolerance,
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
    pub name: String,
    pub stage: Stage,
    pub dtype_a: String,
    pub dtype_b: String,
    pub shape: Vec<usize>,
    /// Shapes differ (the tensor fails; no statistics).
    pub shape_mismatch: bool,
    pub max_abs: f64,
    /// `max_abs / magnitude` (0 when both are zero).
    pub max_rel: f64,
    pub magnitude: f64,
    /// Max ULP distance in the narrower float type of the two (integer
    /// difference for integer tensors).
    pub max_ulp: u64,
    /// Flat index of the worst element.
    pub worst_index: usize,
    pub count_over: usize,
    pub len: usize,
    /// NaN in either tensor (always a failure).
    pub non_finite: bool,
    pub tolerance: Tolerance,
    pub pass: bool,
}

/// The whole comparison.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Report {
    pub tensors: Vec<TensorDiff>,
    pub only_in_a: Vec<String>,
    pub only_in_b: Vec<String>,
    /// The first tensor over tolerance, in pipeline order.
    pub first_failure: Option<String>,
    pub n_failed: usize,
}

impl Report {
    /// True when every shared tensor is within tolerance.
    pub fn passed(&self) -> bool {
        self.n_failed == 0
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
        if !self.only_in_a.is_empty() {
            s.push_str(&format!("only in A: {}\n", self.only_in_a.join(", ")));
        }
        if !self.only_in_b.is_empty() {
            s.push_str(&format!("only in B: {}\n", self.only_in_b.join(", ")));
        }
        match &self.first_failure {
            Some(n) => s.push_str(&format!(
                "{} tensor(s) over tolerance; first divergence: {n}\n",
                self.n_failed
            )),
            None => s.push_str(&format!(
                "all {} shared tensors within tolerance\n",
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

/// Compare every tensor present in both dumps, in `a`'s order.
pub fn compare(a: &Dump, b: &Dump, tol: &Tolerances) -> Report {
    let mut tensors = Vec::new();
    let mut only_in_a = Vec::new();
    for ta in a.tensors() {
        match b.get(&ta.name) {
            Some(tb) => tensors.push(compare_tensor(
                ta,
                tb,
                tol.of(crate::dump::names::stage_of(&ta.name)),
            )),
            None => only_in_a.push(ta.name.clone()),
        }
    }
    let only_in_b = b
        .tensors()
        .iter()
        .filter(|t| a.get(&t.name).is_none())
        .map(|t| t.name.clone())
        .collect();
    let first_failure = tensors.iter().find(|t| !t.pass).map(|t| t.name.clone());
    let n_failed = tensors.iter().filter(|t| !t.pass).count();
    Report {
        tensors,
        only_in_a,
        only_in_b,
        first_failure,
        n_failed,
    }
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
