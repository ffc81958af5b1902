//! SVG plots of an evaluation (paper supplementary Fig. 7-10), drawn with
//! `plotters` (SVG backend, its built-in text metrics, no font files):
//!
//! - [`iteration_plot`]: median errors versus refiner iteration (Fig. 7),
//!   one panel per error (rotation in degrees, relative translation, focal
//!   and projection errors);
//! - [`histogram_plot`]: histogram of an error with a logarithmic count
//!   axis (Fig. 8 projection, Fig. 9 rotation);
//! - [`accuracy_plot`]: share of images under a threshold versus the
//!   threshold (Fig. 10).
//!
//! Output is a pure function of the inputs (no timestamps).

use std::path::{Path, PathBuf};

use plotters::prelude::*;

use crate::eval::scoring::{accuracy_curve, median_per_iteration, EvalResults};
use crate::{Error, Result};

fn perr(path: &Path, e: impl std::fmt::Display) -> Error {
    Error::format(path.display().to_string(), format!("plot: {e}"))
}

fn check(what: &str, v: &[f64]) -> Result<()> {
    if v.is_empty() {
        return Err(Error::invalid(what, "no values to plot"));
    }
    crate::base::error::ensure_finite(what, v)
}

/// Median errors versus iteration (Fig. 7): `medians[k] = [e_R (rad),
/// e_t, e_Rt, e_f, e_P]` after iteration `k + 1`.
pub fn iteration_plot(medians: &[[f64; 5]], path: &Path) -> Result<()> {
    if medians.is_empty() {
        return Err(Error::invalid("iteration_plot", "no iterations"));
    }
    let flat: Vec<f64> = medians.iter().flatten().copied().collect();
    check("iteration_plot", &flat)?;
    let root = SVGBackend::new(path, (900, 600)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| perr(path, e))?;
    let panels = root.split_evenly((2, 2));
    let series: [(&str, usize, f64); 4] = [
        ("MedErr_R (deg)", 0, 180.0 / std::f64::consts::PI),
        ("MedErr_t", 1, 1.0),
        ("MedErr_f", 3, 1.0),
        ("MedErr_P", 4, 1.0),
    ];
    let n = medians.len();
    for (area, (name, j, s)) in panels.iter().zip(series) {
        let ys: Vec<f64> = medians.iter().map(|m| m[j] * s).collect();
        let ymax = ys.iter().cloned().fold(0.0f64, f64::max).max(1e-12) * 1.1;
        let mut chart = ChartBuilder::on(area)
            .caption(name, ("sans-serif", 18))
            .margin(10)
            .x_label_area_size(30)
            .y_label_area_size(60)
            .build_cartesian_2d(1f64..(n.max(2) as f64), 0f64..ymax)
            .map_err(|e| perr(path, e))?;
        chart
            .configure_mesh()
            .x_desc("iteration")
            .draw()
            .map_err(|e| perr(path, e))?;
        chart
            .draw_series(LineSeries::new(
                ys.iter().enumerate().map(|(k, &y)| ((k + 1) as f64, y)),
                &BLUE,
            ))
            .map_err(|e| perr(path, e))?;
    }
    root.present().map_err(|e| perr(path, e))
}

/// Histogram of `values` over `[0, max]` in `bins` bins (values above `max`
/// go into the last bin), counts on a log axis (Fig. 8, 9).
pub fn histogram_plot(
    values: &[f64],
    max: f64,
    bins: usize,
    title: &str,
    xlabel: &str,
    path: &Path,
) -> Result<()> {
    check(title, values)?;
    if !(max > 0.0 && max.is_finite()) || bins == 0 {
        return Err(Error::invalid(
            title,
            format!("histogram range {max} / bins {bins}"),
        ));
    }
    let mut counts = vec![0usize; bins];
    for &v in values {
        let b = ((v.max(0.0) / max) * bins as f64) as usize;
        counts[b.min(bins - 1)] += 1;
    }
    let cmax = *counts.iter().max().unwrap_or(&1) as f64;
    let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| perr(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..max, (0.5f64..(cmax * 2.0).max(2.0)).log_scale())
        .map_err(|e| perr(path, e))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc("images (log)")
        .draw()
        .map_err(|e| perr(path, e))?;
    let w = max / bins as f64;
    chart
        .draw_series(
            counts
                .iter()
                .enumerate()
                .filter(|(_, &c)| c > 0)
                .map(|(i, &c)| {
                    Rectangle::new(
                        [(i as f64 * w, 0.5), ((i + 1) as f64 * w, c as f64)],
                        BLUE.mix(0.6).filled(),
                    )
                }),
        )
        .map_err(|e| perr(path, e))?;
    root.present().map_err(|e| perr(path, e))
}

/// Accuracy (percent of `values <= t`) versus threshold `t` in `[0, max]`
/// (Fig. 10), 200 steps.
pub fn accuracy_plot(
    values: &[f64],
    max: f64,
    title: &str,
    xlabel: &str,
    path: &Path,
) -> Result<()> {
    check(title, values)?;
    if !(max > 0.0 && max.is_finite()) {
        return Err(Error::invalid(title, format!("threshold range {max}")));
    }
    let th: Vec<f64> = (0..=200).map(|i| max * i as f64 / 200.0).collect();
    let acc = accuracy_curve(values, &th);
    let root = SVGBackend::new(path, (800, 500)).into_drawing_area();
    root.fill(&WHITE).map_err(|e| perr(path, e))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 20))
        .margin(10)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(0f64..max, 0f64..100f64)
        .map_err(|e| perr(path, e))?;
    chart
        .configure_mesh()
        .x_desc(xlabel)
        .y_desc("accuracy (%)")
        .draw()
        .map_err(|e| perr(path, e))?;
    chart
        .draw_series(LineSeries::new(
            th.iter().zip(&acc).map(|(&t, &a)| (t, 100.0 * a)),
            &RED,
        ))
        .map_err(|e| perr(path, e))?;
    root.present().map_err(|e| perr(path, e))
}

/// Write every plot of `res` into `dir`: `hist_proj.svg`, `hist_rot.svg`,
/// `acc_proj.svg`, `acc_rot.svg`, and `iterations.svg` when the results
/// have per-iteration errors. Returns the written paths.
pub fn write_all(res: &EvalResults, dir: &Path) -> Result<Vec<PathBuf>> {
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let ep: Vec<f64> = res.images.iter().map(|r| r.errors.e_p).collect();
    let er: Vec<f64> = res
        .images
        .iter()
        .map(|r| r.errors.e_r.to_degrees())
        .collect();
    let mut out = Vec::new();
    let mut go = |name: &str, f: &dyn Fn(&Path) -> Result<()>| -> Result<()> {
        let p = dir.join(name);
        f(&p)?;
        out.push(p);
        Ok(())
    };
    go("hist_proj.svg", &|p| {
        histogram_plot(&ep, 1.0, 50, "Projection error e_P", "e_P", p)
    })?;
    go("hist_rot.svg", &|p| {
        histogram_plot(&er, 180.0, 60, "Rotation error e_R", "e_R (deg)", p)
    })?;
    go("acc_proj.svg", &|p| {
        accuracy_plot(&ep, 0.5, "Acc_P versus threshold", "threshold on e_P", p)
    })?;
    go("acc_rot.svg", &|p| {
        accuracy_plot(
            &er,
            90.0,
            "Acc_R versus threshold",
            "threshold on e_R (deg)",
            p,
        )
    })?;
    let med = median_per_iteration(res)?;
    if !med.is_empty() {
        go("iterations.svg", &|p| iteration_plot(&med, p))?;
    }
    Ok(out)
}
