//! `compare --report DIR`: an HTML page showing where two stage dumps
//! diverge (SPEC 9, issue 8).
//!
//! The page (`DIR/index.html`) lists every shared tensor in pipeline order
//! (the [`Report`]'s order) with the statistics of [`crate::dump::compare`],
//! highlights the first tensor over its stage tolerance, and shows, for
//! every image-like tensor (`crop`, `render`, `net_input`, `net/layerN`), the
//! A picture, the B picture and a heatmap of `|A - B|` as PNG files under
//! `DIR/img/`. Everything is local (inline CSS, relative `<img>` links, no
//! network access); an image that cannot be loaded is replaced by a message
//! (`onerror` handler, and the `alt` text without JavaScript), so the page
//! stays readable with the PNG files missing. Every file is written
//! atomically (temporary file + rename).
//!
//! Pictures: 3-channel tensors are shown as RGB (floats in [0, 1], `u8`
//! renders as `u8`); `net_input` (6 channels) as its crop half and render
//! half side by side; other tensors with a leading channel axis (activation
//! maps) as the per-pixel mean over channels, mapped linearly from the
//! common min/max of A and B to grey. The heatmap is the per-pixel maximum
//! over channels of `|A - B|`, divided by its maximum (printed beside it),
//! through a black-red-yellow-white colour ramp; an all-black heatmap means
//! the tensors are identical there.

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::dump::compare::{Report, Stage, TensorDiff, TensorSource};
use crate::dump::{Dump, DumpData, DumpTensor};
use crate::io::fs::write_atomic;
use crate::io::picture::Picture;
use crate::{Error, Result};

/// Largest picture side written (larger tensors are subsampled by an
/// integer stride, nearest pixel).
pub const MAX_SIDE: usize = 640;

/// Labels shown on the page.
#[derive(Debug, Clone)]
pub struct ReportLabels {
    /// Name of dump A (e.g. its path).
    pub a: String,
    /// Name of dump B.
    pub b: String,
}

/// What [`write_report`] wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportFiles {
    /// `DIR/index.html`.
    pub index: PathBuf,
    /// Every PNG written, relative to `DIR`.
    pub images: Vec<String>,
}

/// True for the tensors the page shows as pictures.
pub fn is_image_like(name: &str) -> bool {
    let last = name.rsplit('/').next().unwrap_or(name);
    matches!(last, "crop" | "render" | "net_input") || name.contains("/net/layer")
}

fn esc(s: &str) -> String {
    s.replace('&', "&amp;")
        .replace('<', "&lt;")
        .replace('>', "&gt;")
        .replace('"', "&quot;")
        .replace('\'', "&#39;")
}

/// A file-name-safe version of a tensor name (`iter01/net/layer1` ->
/// `iter01_net_layer1`).
pub fn file_stem(name: &str) -> String {
    name.chars()
        .map(|c| {
            if c.is_ascii_alphanumeric() || c == '-' {
                c
            } else {
                '_'
            }
        })
        .collect()
}

/// A tensor as planes: `(channels, h, w, values in f64, is_u8)`.
fn planes(t: &DumpTensor) -> Option<(usize, usize, usize, Vec<f64>, bool)> {
    let (c, h, w) = match t.shape.as_slice() {
        [c, h, w] => (*c, *h, *w),
        [1, c, h, w] => (*c, *h, *w),
        [h, w] => (1, *h, *w),
        _ => return None,
    };
    if c == 0 || h == 0 || w == 0 || c * h * w != t.data.len() {
        return None;
    }
    Some((c, h, w, t.data.to_f64(), matches!(t.data, DumpData::U8(_))))
}

fn stride_for(h: usize, w: usize) -> usize {
    h.max(w).div_ceil(MAX_SIDE).max(1)
}

fn to_u8(x: f64) -> u8 {
    if x.is_nan() {
        0
    } else {
        (255.0 * x.clamp(0.0, 1.0) + 0.5).floor() as u8
    }
}

/// The picture of one tensor. `range` maps grey pictures (activations).
fn picture_of(
    c: usize,
    h: usize,
    w: usize,
    v: &[f64],
    is_u8: bool,
    range: (f64, f64),
) -> Result<Picture> {
    let s = stride_for(h, w);
    let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
    let plane = h * w;
    let scale = if is_u8 { 1.0 / 255.0 } else { 1.0 };
    let groups: Vec<usize> = if c == 3 || c == 6 {
        (0..c / 3).collect()
    } else {
        vec![0]
    };
    let panel_w = ow * groups.len() + (groups.len() - 1) * 4;
    let mut rgb = vec![40u8; 3 * panel_w * oh];
    for (gi, g) in groups.iter().enumerate() {
        let x0 = gi * (ow + 4);
        for r in 0..oh {
            for q in 0..ow {
                let i = (r * s) * w + q * s;
                let px = 3 * (r * panel_w + x0 + q);
                if c == 3 || c == 6 {
                    for k in 0..3 {
                        rgb[px + k] = to_u8(v[(3 * g + k) * plane + i] * scale);
                    }
                } else {
                    let m = (0..c).map(|k| v[k * plane + i]).sum::<f64>() / c as f64;
                    let (lo, hi) = range;
                    let t = if hi > lo { (m - lo) / (hi - lo) } else { 0.5 };
                    let g = to_u8(t);
                    rgb[px..px + 3].copy_from_slice(&[g, g, g]);
                }
            }
        }
    }
    Picture::new(panel_w, oh, rgb)
}

/// The channel-mean range of a tensor (for grey pictures).
fn mean_range(c: usize, h: usize, w: usize, v: &[f64]) -> (f64, f64) {
    let plane = h * w;
    let mut lo = f64::INFINITY;
    let mut hi = f64::NEG_INFINITY;
    for i in 0..plane {
        let m = (0..c).map(|k| v[k * plane + i]).sum::<f64>() / c as f64;
        if m.is_finite() {
            lo = lo.min(m);
            hi = hi.max(m);
        }
    }
    (lo, hi)
}

/// Black -> red -> yellow -> white.
fn ramp(t: f64) -> [u8; 3] {
    let t = if t.is_nan() { 1.0 } else { t.clamp(0.0, 1.0) };
    let r = (3.0 * t).min(1.0);
    let g = (3.0 * t - 1.0).clamp(0.0, 1.0);
    let b = (3.0 * t - 2.0).clamp(0.0, 1.0);
    [to_u8(r), to_u8(g), to_u8(b)]
}

/// `|A - B|` heatmap (max over channels per pixel) and its maximum.
fn heatmap(
    c: usize,
    h: usize,
    w: usize,
    a: &[f64],
    b: &[f64],
    is_u8: bool,
) -> Result<(Picture, f64)> {
    let plane = h * w;
    let scale = if is_u8 { 1.0 / 255.0 } else { 1.0 };
    let mut e = vec![0.0f64; plane];
    let mut emax = 0.0f64;
    for (i, ei) in e.iter_mut().enumerate() {
        let mut m = 0.0f64;
        for k in 0..c {
            let d = ((a[k * plane + i] - b[k * plane + i]) * scale).abs();
            if d > m || d.is_nan() {
                m = d;
            }
        }
        *ei = m;
        if m > emax || m.is_nan() {
            emax = m;
        }
    }
    let s = stride_for(h, w);
    let (oh, ow) = (h.div_ceil(s), w.div_ceil(s));
    let mut rgb = vec![0u8; 3 * ow * oh];
    for r in 0..oh {
        for q in 0..ow {
            // the worst pixel of the stride x stride block, so small
            // differences are not lost by subsampling
            let mut m = 0.0f64;
            for rr in r * s..((r + 1) * s).min(h) {
                for qq in q * s..((q + 1) * s).min(w) {
                    let d = e[rr * w + qq];
                    if d > m || d.is_nan() {
                        m = d;
                    }
                }
            }
            let t = if emax > 0.0 { m / emax } else { 0.0 };
            let px = 3 * (r * ow + q);
            rgb[px..px + 3].copy_from_slice(&ramp(t));
        }
    }
    Ok((Picture::new(ow, oh, rgb)?, emax))
}

const STYLE: &str = "body{font-family:sans-serif;margin:1.5em;color:#222}\
table{border-collapse:collapse;font-size:13px}\
td,th{border:1px solid #ccc;padding:2px 6px;text-align:right}\
td.name,th.name{text-align:left;font-family:monospace}\
tr.fail{background:#fde0dc}tr.first{background:#f4a6a0;font-weight:bold}\
tr.first td.name::before{content:'\\25B6  '}\
.pass{color:#1a7f37}.failtxt{color:#b42318;font-weight:bold}\
.imgs{display:flex;gap:12px;align-items:flex-start;flex-wrap:wrap}\
figure{margin:0}figcaption{font-size:12px;font-family:monospace}\
img{image-rendering:pixelated;border:1px solid #999}\
.missing{display:inline-block;padding:1em;border:1px dashed #b42318;color:#b42318;\
font-size:13px;min-width:12em}\
section.tensor{margin:1.2em 0;padding-top:.4em;border-top:1px solid #ddd}\
section.first{border-left:6px solid #b42318;padding-left:8px}";

const SCRIPT: &str = "function missing(img){var s=document.createElement('span');\
s.className='missing';s.textContent='image not available: '+img.getAttribute('src');\
img.replaceWith(s);}";

/// Small pictures (activation maps) are shown enlarged by an integer factor
/// so that their longer side is at least this many CSS pixels.
pub const MIN_DISPLAY_SIDE: usize = 240;

fn img_tag(src: &str, caption: &str, pic: &Picture) -> String {
    let side = pic.width.max(pic.height).max(1);
    let k = MIN_DISPLAY_SIDE.div_ceil(side).max(1);
    format!(
        "<figure><img src=\"{s}\" width=\"{w}\" height=\"{h}\" alt=\"image not available: {s}\" \
         onerror=\"missing(this)\"><figcaption>{c}</figcaption></figure>",
        s = esc(src),
        w = pic.width * k,
        h = pic.height * k,
        c = esc(caption)
    )
}

fn row(out: &mut String, i: usize, t: &TensorDiff, first: bool) {
    let class = if first {
        " class=\"first\""
    } else if !t.pass {
        " class=\"fail\""
    } else {
        ""
    };
    let status = if t.pass {
        "<span class=\"pass\">ok</span>"
    } else {
        "<span class=\"failtxt\">FAIL</span>"
    };
    let name = if is_image_like(&t.name) {
        format!("<a href=\"#{}\">{}</a>", file_stem(&t.name), esc(&t.name))
    } else {
        esc(&t.name)
    };
    let stage = format!("{:?}", t.stage).to_lowercase();
    if t.shape_mismatch {
        let _ = write!(
            out,
            "<tr{class}><td>{i}</td><td class=\"name\">{name}</td><td>{stage}</td>\
             <td>{} / {}</td><td colspan=\"7\">shape mismatch</td><td>{status}</td></tr>",
            esc(&t.dtype_a),
            esc(&t.dtype_b)
        );
        return;
    }
    let _ = write!(
        out,
        "<tr{class}><td>{i}</td><td class=\"name\">{name}</td><td>{stage}</td><td>{} / {}</td>\
         <td>{:?}</td><td>{:.3e}</td><td>{:.3e}</td><td>{}</td><td>{}/{}</td>\
         <td>{:.1e}, {:.1e}, {}</td><td>{}</td><td>{status}</td></tr>",
        esc(&t.dtype_a),
        esc(&t.dtype_b),
        t.shape,
        t.max_abs,
        t.max_rel,
        t.max_ulp,
        t.count_over,
        t.len,
        t.tolerance.atol,
        t.tolerance.rtol,
        t.tolerance.max_fraction,
        if t.non_finite { "NaN/inf" } else { "" },
    );
}

/// Write `DIR/index.html` and `DIR/img/*.png` for the comparison `report`
/// of dumps `a` and `b`. Creates `DIR` (and `DIR/img`) if needed.
pub fn write_report(
    dir: &Path,
    a: &Dump,
    b: &Dump,
    report: &Report,
    labels: &ReportLabels,
) -> Result<ReportFiles> {
    write_report_from(dir, a, b, report, labels)
}

/// [`write_report`] reading the image-like tensors from any
/// [`TensorSource`] (the CLI: [`crate::dump::DumpIndex`]).
pub fn write_report_from<S: TensorSource>(
    dir: &Path,
    a: &S,
    b: &S,
    report: &Report,
    labels: &ReportLabels,
) -> Result<ReportFiles> {
    let img_dir = dir.join("img");
    std::fs::create_dir_all(&img_dir).map_err(|e| Error::io(&img_dir, e))?;
    let mut images = Vec::new();
    let mut sections = String::new();
    for t in &report.tensors {
        let first = report.first_failure.as_deref() == Some(t.name.as_str());
        if let Some((html, files)) = image_section(dir, a, b, t, first)? {
            sections.push_str(&html);
            images.extend(files);
        }
    }
    let mut html = header_html(report, labels);
    html.push_str(&table_html(report));
    html.push_str("<h2>Images</h2>");
    if sections.is_empty() {
        html.push_str("<p>No image-like tensor is shared by both dumps.</p>");
    } else {
        html.push_str(&sections);
    }
    html.push_str("</body></html>\n");
    let index = dir.join("index.html");
    write_atomic(&index, html.as_bytes())?;
    Ok(ReportFiles { index, images })
}

/// The display range of a tensor's planes: [0, 1] for RGB and the network
/// input, else the range of the channel means of both.
fn display_range(c: usize, h: usize, w: usize, va: &[f64], vb: &[f64]) -> (f64, f64) {
    if c == 3 || c == 6 {
        (0.0, 1.0)
    } else {
        let (l1, h1) = mean_range(c, h, w, va);
        let (l2, h2) = mean_range(c, h, w, vb);
        (l1.min(l2), h1.max(h2))
    }
}

/// The pictures (A, B, heatmap) of one image-like tensor, written under
/// `dir/img`, and its HTML section; `None` for a tensor that is not drawn.
fn image_section<S: TensorSource>(
    dir: &Path,
    a: &S,
    b: &S,
    t: &TensorDiff,
    first: bool,
) -> Result<Option<(String, Vec<String>)>> {
    if !is_image_like(&t.name) || t.shape_mismatch {
        return Ok(None);
    }
    let (Some(ta), Some(tb)) = (
        a.tensor(&t.name).map_err(Into::into)?,
        b.tensor(&t.name).map_err(Into::into)?,
    ) else {
        return Ok(None);
    };
    let (Some((c, h, w, va, ua)), Some((_, _, _, vb, ub))) = (planes(&ta), planes(&tb)) else {
        return Ok(None);
    };
    let stem = file_stem(&t.name);
    let range = display_range(c, h, w, &va, &vb);
    // u8 vs float (a render against a float render): compare in [0, 1]
    let norm = |v: &[f64], is_u8: bool| -> Vec<f64> {
        if is_u8 {
            v.iter().map(|x| x / 255.0).collect()
        } else {
            v.to_vec()
        }
    };
    let (na, nb) = if ua == ub {
        (va, vb)
    } else {
        (norm(&va, ua), norm(&vb, ub))
    };
    let both_u8 = ua && ub;
    let pa = picture_of(c, h, w, &na, both_u8, range)?;
    let pb = picture_of(c, h, w, &nb, both_u8, range)?;
    let (ph, emax) = heatmap(c, h, w, &na, &nb, both_u8)?;
    let files = [
        (format!("img/{stem}_a.png"), pa),
        (format!("img/{stem}_b.png"), pb),
        (format!("img/{stem}_diff.png"), ph),
    ];
    let mut written = Vec::new();
    for (rel, pic) in &files {
        pic.save_png(&dir.join(rel))?;
        written.push(rel.clone());
    }
    let how = if c == 3 {
        "RGB".to_string()
    } else if c == 6 {
        "crop | render channels".to_string()
    } else {
        format!(
            "mean over {c} channels, grey from {:.3e} to {:.3e}",
            range.0, range.1
        )
    };
    let mut html = String::new();
    let _ = write!(
        html,
        "<section class=\"tensor{}\" id=\"{stem}\"><h3>{}{}</h3><p>{:?} ({how}); \
         max |A-B| = {:.3e}{}</p><div class=\"imgs\">{}{}{}</div></section>",
        if first { " first" } else { "" },
        esc(&t.name),
        if first {
            " &mdash; first divergence"
        } else {
            ""
        },
        t.shape,
        t.max_abs,
        if emax > 0.0 {
            format!("; heatmap white = {emax:.3e}")
        } else {
            "; identical (heatmap all black)".to_string()
        },
        img_tag(&files[0].0, "A", &files[0].1),
        img_tag(&files[1].0, "B", &files[1].1),
        img_tag(&files[2].0, "|A - B|", &files[2].1),
    );
    Ok(Some((html, written)))
}

/// The page head, the labels and the verdict line.
fn header_html(report: &Report, labels: &ReportLabels) -> String {
    let mut html = String::new();
    let _ = write!(
        html,
        "<!DOCTYPE html><html lang=\"en\"><head><meta charset=\"utf-8\">\
         <title>focalpose compare</title><style>{STYLE}</style><script>{SCRIPT}</script></head><body>\
         <h1>focalpose compare</h1><p>A: <code>{}</code><br>B: <code>{}</code></p>",
        esc(&labels.a),
        esc(&labels.b)
    );
    match &report.first_failure {
        Some(f) => {
            let _ = write!(
                html,
                "<p class=\"failtxt\">{} of {} shared tensors over tolerance; first divergence: \
                 <a href=\"#row-first\">{}</a> (stage {})</p>",
                report.n_failed,
                report.tensors.len(),
                esc(f),
                format!("{:?}", Stage::of(f)).to_lowercase()
            );
        }
        None => {
            let _ = write!(
                html,
                "<p class=\"pass\">all {} shared tensors within tolerance</p>",
                report.tensors.len()
            );
        }
    }
    for line in report.missing_lines() {
        let _ = write!(html, "<p class=\"failtxt\">{}</p>", esc(&line));
    }
    html
}

/// The table of tensors in pipeline order and the lists of unshared names.
fn table_html(report: &Report) -> String {
    let mut html = String::from(
        "<h2>Tensors in pipeline order</h2><table><tr><th>#</th><th class=\"name\">tensor</th>\
         <th>stage</th><th>dtype A / B</th><th>shape</th><th>max |a-b|</th><th>max rel</th>\
         <th>max ULP</th><th>over</th><th>atol, rtol, frac</th><th>non-finite</th><th>status</th></tr>",
    );
    for (i, t) in report.tensors.iter().enumerate() {
        let first = report.first_failure.as_deref() == Some(t.name.as_str());
        let mut r = String::new();
        row(&mut r, i + 1, t, first);
        if first {
            r = r.replacen("<tr", "<tr id=\"row-first\"", 1);
        }
        html.push_str(&r);
    }
    html.push_str("</table>");
    for (title, names) in [
        ("Only in A", &report.only_in_a),
        ("Only in B", &report.only_in_b),
    ] {
        if !names.is_empty() {
            let list: Vec<String> = names.iter().map(|n| esc(n)).collect();
            let _ = write!(html, "<p>{title}: <code>{}</code></p>", list.join(", "));
        }
    }
    html
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn names_and_escaping() {
        assert!(is_image_like("iter01/crop"));
        assert!(is_image_like("iter02/net/layer3"));
        assert!(!is_image_like("iter01/K_crop_in"));
        assert_eq!(file_stem("iter01/net/layer1"), "iter01_net_layer1");
        assert_eq!(esc("<a&\"'>"), "&lt;a&amp;&quot;&#39;&gt;");
    }
    #[test]
    fn heatmap_marks_the_differing_pixel() {
        let a = vec![0.0; 3 * 4];
        let mut b = a.clone();
        b[4 + 1] = 0.5; // channel 1, pixel 1
        let (p, emax) = heatmap(3, 2, 2, &a, &b, false).unwrap();
        assert_eq!(emax, 0.5);
        assert_eq!(&p.rgb[3..6], &[255, 255, 255]);
        assert_eq!(&p.rgb[0..3], &[0, 0, 0]);
    }
}
