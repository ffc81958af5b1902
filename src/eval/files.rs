//! The files of an evaluation: `errors.csv`, `failures.csv`,
//! `iterations.csv`, `meta.json`, `table.md`, `table.json`, written into an
//! output folder, and read back for a shard merge. Per-image results carry
//! the sample's index in the full dataset, so a merge sorts them back into
//! dataset order and recomputes exactly the single-run table (errors are
//! stored with Rust's shortest round-trip float formatting).

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use serde_json::{json, Value};

use crate::eval::metrics::PoseErrors;
use crate::eval::scoring::{EvalResults, FailureReason, ImageFailure, ImageResult};
use crate::eval::tables::{table, table_json, table_markdown, Table};
use crate::{Error, Result};

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// Split CSV text into records of fields (RFC 4180 quoting: a quoted
/// field may hold commas, doubled quotes and line breaks). Each record comes
/// with the 1-based line it starts on.
fn csv_records(text: &str) -> Vec<(usize, Vec<String>)> {
    let mut out = Vec::new();
    let mut rec = Vec::new();
    let mut cur = String::new();
    let mut quoted = false;
    let mut line = 1;
    let mut start = 1;
    let mut chars = text.chars().peekable();
    while let Some(c) = chars.next() {
        match (c, quoted) {
            ('"', true) if chars.peek() == Some(&'"') => {
                cur.push('"');
                chars.next();
            }
            ('"', _) => quoted = !quoted,
            (',', false) => rec.push(std::mem::take(&mut cur)),
            ('\n', false) => {
                rec.push(std::mem::take(&mut cur));
                out.push((start, std::mem::take(&mut rec)));
                line += 1;
                start = line;
            }
            ('\r', false) if chars.peek() == Some(&'\n') => {}
            _ => {
                if c == '\n' {
                    line += 1;
                }
                cur.push(c);
            }
        }
    }
    if !cur.is_empty() || !rec.is_empty() {
        rec.push(cur);
        out.push((start, rec));
    }
    out
}

/// Header of the per-image errors CSV.
pub const ERRORS_HEADER: &str = "index,id,category,e_r,e_t,e_rt,e_f,e_p,iou";

fn errors_fields(e: &PoseErrors<f64>) -> String {
    format!(
        "{:?},{:?},{:?},{:?},{:?},{:?}",
        e.e_r, e.e_t, e.e_rt, e.e_f, e.e_p, e.iou
    )
}

/// Per-image errors as CSV (full precision).
pub fn errors_csv(res: &EvalResults) -> String {
    let mut s = format!("{ERRORS_HEADER}\n");
    for r in &res.images {
        s.push_str(&format!(
            "{},{},{},{}\n",
            r.index,
            csv_field(&r.id),
            csv_field(&r.category),
            errors_fields(&r.errors)
        ));
    }
    s
}

/// Per-iteration errors as CSV (`index,id,iteration,...`).
pub fn iterations_csv(res: &EvalResults) -> String {
    let mut s = String::from("index,id,iteration,e_r,e_t,e_rt,e_f,e_p,iou\n");
    for r in &res.images {
        for (k, e) in r.per_iteration.iter().enumerate() {
            s.push_str(&format!(
                "{},{},{},{}\n",
                r.index,
                csv_field(&r.id),
                k + 1,
                errors_fields(e)
            ));
        }
    }
    s
}

/// Failures as CSV (`index,id,reason`).
pub fn failures_csv(res: &EvalResults) -> String {
    let mut s = String::from("index,id,reason\n");
    for f in &res.failures {
        s.push_str(&format!(
            "{},{},{}\n",
            f.index,
            csv_field(&f.id),
            csv_field(&f.reason.to_string())
        ));
    }
    s
}

fn parse_f(file: &str, ln: usize, col: &str, s: &str) -> Result<f64> {
    let v: f64 = s.parse().map_err(|_| {
        Error::format(
            file,
            format!("line {ln} column {col}: '{s}' is not a number"),
        )
    })?;
    if !v.is_finite() {
        return Err(Error::non_finite(format!("{file} line {ln} column {col}")));
    }
    Ok(v)
}

fn parse_index(file: &str, ln: usize, s: &str) -> Result<usize> {
    s.parse()
        .map_err(|_| Error::format(file, format!("line {ln}: bad index '{s}'")))
}

fn parse_errs(file: &str, ln: usize, f: &[String]) -> Result<PoseErrors<f64>> {
    let names = ["e_r", "e_t", "e_rt", "e_f", "e_p", "iou"];
    let mut v = [0.0; 6];
    for (j, n) in names.iter().enumerate() {
        v[j] = parse_f(file, ln, n, &f[j])?;
    }
    Ok(PoseErrors {
        e_r: v[0],
        e_t: v[1],
        e_rt: v[2],
        e_f: v[3],
        e_p: v[4],
        iou: v[5],
    })
}

fn read_csv_rows(path: &Path, header: &str, ncol: usize) -> Result<Vec<(usize, Vec<String>)>> {
    let file = path.display().to_string();
    let text = crate::io::fs::read_json_text(path)?;
    let mut records = csv_records(&text).into_iter();
    match records.next() {
        Some((_, h)) if h.join(",") == header => {}
        _ => return Err(Error::format(&file, format!("expected header '{header}'"))),
    }
    let mut out = Vec::new();
    for (ln, f) in records {
        if f.len() == 1 && f[0].is_empty() {
            continue;
        }
        if f.len() != ncol {
            return Err(Error::format(
                &file,
                format!("line {ln}: {} fields, expected {ncol}", f.len()),
            ));
        }
        out.push((ln, f));
    }
    Ok(out)
}

/// Named files in memory: `(file name, bytes)`.
pub type NamedFiles = Vec<(String, Vec<u8>)>;

/// An evaluation's outputs, encoded: `errors.csv`, `failures.csv`,
/// `iterations.csv` (when there are per-iteration errors), `meta.json`
/// (dataset, shard, dataset size) and, when something was scored,
/// `table.md` and `table.json`; with the table if any.
pub fn output_files(
    res: &EvalResults,
    shard: Option<(usize, usize)>,
    dataset_len: usize,
) -> Result<(NamedFiles, Option<Table>)> {
    let mut files: NamedFiles = vec![
        ("errors.csv".into(), errors_csv(res).into_bytes()),
        ("failures.csv".into(), failures_csv(res).into_bytes()),
    ];
    if res.images.iter().any(|r| !r.per_iteration.is_empty()) {
        files.push(("iterations.csv".into(), iterations_csv(res).into_bytes()));
    }
    let (k, n) = shard.unwrap_or((0, 1));
    let meta = json!({
        "dataset": res.dataset,
        "shard": [k, n],
        "dataset_len": dataset_len,
    });
    files.push(("meta.json".into(), format!("{:#}\n", meta).into_bytes()));
    if res.images.is_empty() {
        return Ok((files, None));
    }
    let t = table(res)?;
    files.push(("table.md".into(), table_markdown(&t).into_bytes()));
    files.push((
        "table.json".into(),
        format!("{:#}\n", table_json(&t)).into_bytes(),
    ));
    Ok((files, Some(t)))
}

/// Write an evaluation's outputs ([`output_files`]) into `dir` (created if
/// missing), each file atomically. Returns the table if any.
pub fn write_outputs(
    dir: &Path,
    res: &EvalResults,
    shard: Option<(usize, usize)>,
    dataset_len: usize,
) -> Result<Option<Table>> {
    let (files, t) = output_files(res, shard, dataset_len)?;
    std::fs::create_dir_all(dir).map_err(|e| Error::io(dir, e))?;
    let files: Vec<(PathBuf, Vec<u8>)> = files.into_iter().map(|(n, b)| (dir.join(n), b)).collect();
    crate::io::fs::write_files_atomic(&files)?;
    Ok(t)
}

/// Read one output directory written by [`write_outputs`]: the results and
/// `(shard k, n, dataset_len)`.
pub fn read_outputs(dir: &Path) -> Result<(EvalResults, (usize, usize, usize))> {
    let (dataset, shard) = read_meta(dir)?;
    let (images, failures) = read_results(dir)?;
    Ok((
        EvalResults {
            dataset,
            images,
            failures,
        },
        shard,
    ))
}

/// `meta.json` of an output folder: the dataset name and `(k, n, len)`.
fn read_meta(dir: &Path) -> Result<(String, (usize, usize, usize))> {
    let mp = dir.join("meta.json");
    let text = crate::io::fs::read_json_text(&mp)?;
    let mfile = mp.display().to_string();
    let meta: Value =
        serde_json::from_str(&text).map_err(|e| Error::format(&mfile, e.to_string()))?;
    let dataset = meta
        .get("dataset")
        .and_then(Value::as_str)
        .ok_or_else(|| Error::format(&mfile, "missing 'dataset'"))?
        .to_string();
    let sh = meta
        .get("shard")
        .and_then(Value::as_array)
        .filter(|a| a.len() == 2)
        .and_then(|a| Some((a[0].as_u64()? as usize, a[1].as_u64()? as usize)))
        .ok_or_else(|| Error::format(&mfile, "missing or bad 'shard' [k, n]"))?;
    let len = meta
        .get("dataset_len")
        .and_then(Value::as_u64)
        .ok_or_else(|| Error::format(&mfile, "missing 'dataset_len'"))? as usize;
    Ok((dataset, (sh.0, sh.1, len)))
}

/// The per-image results and failures of an output folder.
fn read_results(dir: &Path) -> Result<(Vec<ImageResult>, Vec<ImageFailure>)> {
    let ep = dir.join("errors.csv");
    let efile = ep.display().to_string();
    let mut images = Vec::new();
    let mut pos: HashMap<usize, usize> = HashMap::new();
    for (ln, f) in read_csv_rows(&ep, ERRORS_HEADER, 9)? {
        let index = parse_index(&efile, ln, &f[0])?;
        pos.insert(index, images.len());
        images.push(ImageResult {
            index,
            id: f[1].clone(),
            category: f[2].clone(),
            errors: parse_errs(&efile, ln, &f[3..])?,
            per_iteration: Vec::new(),
        });
    }
    let ip = dir.join("iterations.csv");
    if ip.exists() {
        let ifile = ip.display().to_string();
        for (ln, f) in read_csv_rows(&ip, "index,id,iteration,e_r,e_t,e_rt,e_f,e_p,iou", 9)? {
            let index = parse_index(&ifile, ln, &f[0])?;
            let j = *pos.get(&index).ok_or_else(|| {
                Error::format(
                    &ifile,
                    format!("line {ln}: index {index} not in errors.csv"),
                )
            })?;
            images[j]
                .per_iteration
                .push(parse_errs(&ifile, ln, &f[3..])?);
        }
    }
    let fp = dir.join("failures.csv");
    let ffile = fp.display().to_string();
    let mut failures = Vec::new();
    for (ln, f) in read_csv_rows(&fp, "index,id,reason", 3)? {
        failures.push(ImageFailure {
            index: parse_index(&ffile, ln, &f[0])?,
            id: f[1].clone(),
            reason: FailureReason::Recorded(f[2].clone()),
        });
    }
    Ok((images, failures))
}

/// Merge shard output directories: every shard `0..N` exactly once, same
/// dataset and size; results sorted into dataset order (so [`table`] gives
/// exactly the single-run table).
pub fn merge_shards(dirs: &[PathBuf]) -> Result<EvalResults> {
    if dirs.is_empty() {
        return Err(Error::invalid("--merge", "no shard directories given"));
    }
    let mut parts = Vec::new();
    for d in dirs {
        parts.push((d, read_outputs(d)?));
    }
    let (name, n, len) = {
        let (r, (_, n, len)) = &parts[0].1;
        (r.dataset.clone(), *n, *len)
    };
    // A map, not a vector of N: N comes from a file.
    let mut seen: HashMap<usize, &PathBuf> = HashMap::new();
    for (d, (r, (k, nn, l))) in &parts {
        if r.dataset != name || *nn != n || *l != len {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!(
                    "shard of '{}' {k}/{nn} (size {l}) does not match '{name}' of {n} shards (size {len})",
                    r.dataset
                ),
            ));
        }
        if *k >= n {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!("shard {k}/{nn}"),
            ));
        }
        if let Some(prev) = seen.get(k) {
            return Err(Error::invalid(
                format!("--merge {}", d.display()),
                format!("shard {k}/{n} also in {}", prev.display()),
            ));
        }
        seen.insert(*k, d);
    }
    // At most `dirs.len()` shards are present: the first gap is found fast.
    if let Some(k) = (0..n).find(|k| !seen.contains_key(k)) {
        return Err(Error::invalid(
            "--merge",
            format!("shard {k}/{n} is missing"),
        ));
    }
    let mut images = Vec::new();
    let mut failures = Vec::new();
    for (_, (r, _)) in parts {
        images.extend(r.images);
        failures.extend(r.failures);
    }
    images.sort_by_key(|r| r.index);
    failures.sort_by_key(|f| f.index);
    Ok(EvalResults {
        dataset: name,
        images,
        failures,
    })
}
