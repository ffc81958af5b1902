//! The aggregate table (paper Table 2 and supplementary Table 5): rows per
//! class (order of first appearance), then `all` (pooled over every scored
//! image) and, with more than one class, `mean` (unweighted mean of the
//! class rows' scaled values). Scalings (the paper's column headers):
//! `MedErr_R` in degrees, `MedErr_t`, `MedErr_Rt`, `MedErr_f` times 10,
//! `MedErr_P` times 100, accuracies in percent.

use serde_json::{json, Value};

use crate::eval::metrics::{aggregate, Aggregates, PoseErrors};
use crate::eval::scoring::EvalResults;
use crate::{Error, Result};

/// One row of the table, in the paper's scalings (module doc).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct TableRow {
    /// Class name, `all` or `mean`.
    pub label: String,
    /// Images in the row (for `mean`: the sum over classes).
    pub n: usize,
    /// `Acc_D0.5` in percent.
    pub acc_d: f64,
    /// `MedErr_R` in degrees.
    pub med_r_deg: f64,
    /// `Acc_R(pi/6)` in percent.
    pub acc_r: f64,
    /// `MedErr_t * 10`.
    pub med_t_x10: f64,
    /// `MedErr_Rt * 10`.
    pub med_rt_x10: f64,
    /// `MedErr_f * 10`.
    pub med_f_x10: f64,
    /// `MedErr_P * 100`.
    pub med_p_x100: f64,
    /// `Acc_P0.1` in percent.
    pub acc_p: f64,
}

impl TableRow {
    /// Scale raw aggregates into a row.
    pub fn from_aggregates(label: &str, a: &Aggregates<f64>) -> TableRow {
        TableRow {
            label: label.to_string(),
            n: a.n,
            acc_d: 100.0 * a.acc_d,
            med_r_deg: a.median_e_r.to_degrees(),
            acc_r: 100.0 * a.acc_r,
            med_t_x10: 10.0 * a.median_e_t,
            med_rt_x10: 10.0 * a.median_e_rt,
            med_f_x10: 10.0 * a.median_e_f,
            med_p_x100: 100.0 * a.median_e_p,
            acc_p: 100.0 * a.acc_p,
        }
    }

    fn values(&self) -> [f64; 8] {
        [
            self.acc_d,
            self.med_r_deg,
            self.acc_r,
            self.med_t_x10,
            self.med_rt_x10,
            self.med_f_x10,
            self.med_p_x100,
            self.acc_p,
        ]
    }
}

/// The aggregate table: raw aggregates and scaled rows.
#[derive(Debug, Clone, PartialEq)]
pub struct Table {
    /// Dataset name.
    pub dataset: String,
    /// `(label, raw aggregates)` per class then `all` (no `mean`).
    pub raw: Vec<(String, Aggregates<f64>)>,
    /// Scaled rows: classes, `all`, and `mean` when there are several
    /// classes.
    pub rows: Vec<TableRow>,
    /// Images that failed.
    pub n_failed: usize,
}

/// Build the table from scored images. Errors when nothing was scored.
pub fn table(res: &EvalResults) -> Result<Table> {
    if res.images.is_empty() {
        return Err(Error::invalid(
            format!("evaluation of '{}'", res.dataset),
            format!("no image was scored ({} failed)", res.failures.len()),
        ));
    }
    let mut classes: Vec<String> = Vec::new();
    for r in &res.images {
        if !classes.contains(&r.category) {
            classes.push(r.category.clone());
        }
    }
    let mut raw = Vec::new();
    for c in &classes {
        let e: Vec<PoseErrors<f64>> = res
            .images
            .iter()
            .filter(|r| &r.category == c)
            .map(|r| r.errors)
            .collect();
        raw.push((c.clone(), aggregate(&e)?));
    }
    let all: Vec<PoseErrors<f64>> = res.images.iter().map(|r| r.errors).collect();
    raw.push(("all".to_string(), aggregate(&all)?));
    let mut rows: Vec<TableRow> = raw
        .iter()
        .map(|(l, a)| TableRow::from_aggregates(l, a))
        .collect();
    if classes.len() > 1 {
        let nc = classes.len() as f64;
        let mut m = [0.0f64; 8];
        for r in &rows[..classes.len()] {
            for (acc, v) in m.iter_mut().zip(r.values()) {
                *acc += v;
            }
        }
        for v in m.iter_mut() {
            *v /= nc;
        }
        rows.push(TableRow {
            label: "mean".into(),
            n: res.images.len(),
            acc_d: m[0],
            med_r_deg: m[1],
            acc_r: m[2],
            med_t_x10: m[3],
            med_rt_x10: m[4],
            med_f_x10: m[5],
            med_p_x100: m[6],
            acc_p: m[7],
        });
    }
    Ok(Table {
        dataset: res.dataset.clone(),
        raw,
        rows,
        n_failed: res.failures.len(),
    })
}

/// The table as Markdown in the paper's column order and scalings.
pub fn table_markdown(t: &Table) -> String {
    let mut s = String::new();
    s.push_str("| Dataset | Class | N | Acc_D0.5 | MedErr_R (deg) | Acc_R pi/6 | MedErr_t ·10 | MedErr_Rt ·10 | MedErr_f ·10 | MedErr_P ·10^2 | Acc_P0.1 |\n");
    s.push_str("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
    for r in &t.rows {
        s.push_str(&format!(
            "| {} | {} | {} | {:.1}% | {:.2} | {:.1}% | {:.2} | {:.2} | {:.2} | {:.2} | {:.1}% |\n",
            t.dataset,
            r.label,
            r.n,
            r.acc_d,
            r.med_r_deg,
            r.acc_r,
            r.med_t_x10,
            r.med_rt_x10,
            r.med_f_x10,
            r.med_p_x100,
            r.acc_p
        ));
    }
    if t.n_failed > 0 {
        s.push_str(&format!(
            "\n{} image(s) failed (see failures.csv).\n",
            t.n_failed
        ));
    }
    s
}

fn aggregates_json(a: &Aggregates<f64>) -> Value {
    json!({
        "n": a.n,
        "median_e_r": a.median_e_r,
        "median_e_t": a.median_e_t,
        "median_e_rt": a.median_e_rt,
        "median_e_f": a.median_e_f,
        "median_e_p": a.median_e_p,
        "acc_r": a.acc_r,
        "acc_p": a.acc_p,
        "acc_d": a.acc_d,
    })
}

/// The table as JSON: `{"dataset", "n_failed", "raw": {label: {...}},
/// "rows": [...]}` (raw = unscaled aggregates).
pub fn table_json(t: &Table) -> Value {
    let raw: serde_json::Map<String, Value> = t
        .raw
        .iter()
        .map(|(l, a)| (l.clone(), aggregates_json(a)))
        .collect();
    json!({
        "dataset": t.dataset,
        "n_failed": t.n_failed,
        "raw": raw,
        "rows": t.rows,
    })
}
