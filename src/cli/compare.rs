//! `focalpose compare A.safetensors B.safetensors` (SPEC 9). Exit status 0
//! when the dumps share at least one tensor, every shared tensor is within
//! tolerance and no tensor of B at A's dump level is missing from A (see
//! docs/dumps.md); 1 otherwise; 2 on bad input.

use std::path::PathBuf;

use crate::dump::compare::{Stage, Tolerance, Tolerances};
use crate::eval::outdir::OutDir;
use crate::{Error, Result};

/// Compare two stage dumps tensor by tensor, in pipeline order.
#[derive(Debug, clap::Args)]
pub struct CompareArgs {
    /// The first dump (its order is the pipeline order).
    pub a: PathBuf,
    /// The second dump (the reference, e.g. this oracle's).
    pub b: PathBuf,
    /// Print the report as JSON.
    #[arg(long)]
    pub json: bool,
    /// Require bitwise equality for every stage.
    #[arg(long)]
    pub exact: bool,
    /// Override a stage tolerance: `STAGE=ATOL,RTOL[,MAX_FRACTION]` with
    /// STAGE one of geometry, crop, render, network. Repeatable.
    #[arg(long = "tol", value_name = "STAGE=ATOL,RTOL[,FRAC]")]
    pub tol: Vec<String>,
    /// Do not require the reference tensors matching this pattern (`*`
    /// matches any run of characters, e.g. `iter*/net/*`). Repeatable.
    #[arg(long = "allow-missing", value_name = "PATTERN")]
    pub allow_missing: Vec<String>,
    /// Also write an HTML report (index.html + img/*.png) into this folder
    /// (missing or empty; written as a temporary folder renamed into place).
    #[arg(long, value_name = "DIR")]
    pub report: Option<PathBuf>,
    /// Replace an earlier report folder at --report.
    #[arg(long, requires = "report")]
    pub force: bool,
}

/// Apply one `--tol STAGE=ATOL,RTOL[,FRAC]` override to `tols` (FRAC, a
/// share of elements, at most 1).
pub fn parse_tol(s: &str, tols: &mut Tolerances) -> Result<()> {
    let bad = |d: &str| Error::invalid(format!("--tol {s}"), d.to_string());
    let (stage, vals) = s
        .split_once('=')
        .ok_or_else(|| bad("expected STAGE=ATOL,RTOL[,FRAC]"))?;
    let stage = match stage {
        "geometry" => Stage::Geometry,
        "crop" => Stage::Crop,
        "render" => Stage::Render,
        "network" => Stage::Network,
        other => return Err(bad(&format!("unknown stage '{other}'"))),
    };
    let nums: Vec<f64> = vals
        .split(',')
        .map(|v| {
            v.trim()
                .parse::<f64>()
                .map_err(|_| bad(&format!("'{v}' is not a number")))
        })
        .collect::<Result<_>>()?;
    if !(2..=3).contains(&nums.len()) || nums.iter().any(|x| !x.is_finite() || *x < 0.0) {
        return Err(bad("need 2 or 3 finite non-negative numbers"));
    }
    if nums.get(2).is_some_and(|f| *f > 1.0) {
        return Err(bad("the fraction FRAC is a share of elements: at most 1"));
    }
    *tols.of_mut(stage) = Tolerance {
        atol: nums[0],
        rtol: nums[1],
        max_fraction: nums.get(2).copied().unwrap_or(0.0),
    };
    Ok(())
}

/// Run; exit status 0 within tolerance, 1 over tolerance.
pub fn run(args: CompareArgs) -> Result<i32> {
    let mut tols = if args.exact {
        Tolerances::exact()
    } else {
        Tolerances::default()
    };
    for t in &args.tol {
        parse_tol(t, &mut tols)?;
    }
    for p in &args.allow_missing {
        if p.is_empty() {
            return Err(Error::invalid("--allow-missing", "empty pattern"));
        }
    }
    // The report folder is checked before the dumps are read.
    let out = match &args.report {
        Some(dir) => Some(OutDir::prepare(
            "--report",
            dir,
            args.force,
            &[args.a.as_path(), args.b.as_path()],
        )?),
        None => None,
    };
    // Read tensor by tensor: memory follows the largest tensor pair, not
    // the dumps' sizes.
    let a = crate::dump::DumpIndex::open(&args.a)?;
    let b = crate::dump::DumpIndex::open(&args.b)?;
    let report = crate::dump::compare::compare_sources(&a, &b, &tols, &args.allow_missing)?;
    if let Some(out) = out {
        let labels = crate::dump::report::ReportLabels {
            a: args.a.display().to_string(),
            b: args.b.display().to_string(),
        };
        crate::dump::report::write_report_from(out.path(), &a, &b, &report, &labels)?;
        let index = out.dest().join("index.html");
        out.commit()?;
        eprintln!("report: {}", index.display());
    }
    if args.json {
        let s = serde_json::to_string_pretty(&report)
            .map_err(|e| Error::format("report", e.to_string()))?;
        println!("{s}");
    } else {
        print!("{}", report.to_text());
    }
    Ok(if report.passed() { 0 } else { 1 })
}
