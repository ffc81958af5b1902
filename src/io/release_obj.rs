//! The release's mesh points: the vertex array that the released FocalPose
//! code (trimesh 3.5.16 `load`, then its scene-to-mesh step) gets from an OBJ
//! file, reproduced bit for bit (docs/spec.md 2). The rules are in
//! `docs/release_points.md`;
//! the goldens in `golden/release_points/`.
//!
//! In short: only lines that start exactly with `v `, `vt `, `vn `, `f `,
//! `usemtl ` count; faces are grouped by material (first appearance), each
//! group becomes a mesh whose vertices are split by (v, vt[, vn]) or
//! (v, vn) index pairs, then merged by rounded keys (position * 1e8, plus
//! UV * 1e4 when the group's material is defined in the MTL, plus
//! normal * 1e2 for `v//vn` faces without UVs) and reordered by the sorted
//! key hashes. With several groups, each group is merged again by position
//! alone and the groups are concatenated in reverse order of appearance.
//!
//! Inputs the release cannot load give [`ObjError::Rejected`]; inputs whose
//! outcome depends on parser details this module does not reproduce (inline
//! comments on data lines, non-ASCII whitespace, non-finite numbers, ...)
//! give [`ObjError::Unsupported`] rather than a guess. Nothing panics on bad
//! input; work is bounded by [`ObjLimits`].

use std::collections::{HashMap, HashSet};
use std::fmt;
use std::path::{Path, PathBuf};

/// Caller-given bounds on the input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ObjLimits {
    /// Largest OBJ (and MTL) file size in bytes.
    pub max_bytes: u64,
    /// Largest number of `v` (and of `vt`, and of `vn`) lines.
    pub max_vertices: usize,
    /// Largest number of `f` lines.
    pub max_faces: usize,
}

/// Why no vertex array came out. `line` is 1-based in the OBJ file (0: the
/// file as a whole).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ObjError {
    /// The OBJ file could not be read.
    Io {
        /// The file.
        path: PathBuf,
        /// The reader's message.
        message: String,
    },
    /// The input exceeds a bound of [`ObjLimits`].
    Limit {
        /// The file.
        path: PathBuf,
        /// 1-based line (0: the whole file).
        line: usize,
        /// The bounded quantity.
        what: &'static str,
        /// The bound.
        limit: u64,
    },
    /// The released loader fails here too (or yields no mesh).
    Rejected {
        /// The file.
        path: PathBuf,
        /// 1-based line (0: the whole file).
        line: usize,
        /// What the released loader trips on.
        message: String,
    },
    /// The released loader's result here depends on behaviour this module
    /// does not reproduce.
    Unsupported {
        /// The file.
        path: PathBuf,
        /// 1-based line (0: the whole file).
        line: usize,
        /// The construct that is not reproduced.
        message: String,
    },
}

impl fmt::Display for ObjError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            ObjError::Io { path, message } => write!(f, "{}: {}", path.display(), message),
            ObjError::Limit {
                path,
                line,
                what,
                limit,
            } => write!(
                f,
                "{}:{}: {} exceeds the limit {}",
                path.display(),
                line,
                what,
                limit
            ),
            ObjError::Rejected {
                path,
                line,
                message,
            } => write!(
                f,
                "{}:{}: {} (the release cannot load this file)",
                path.display(),
                line,
                message
            ),
            ObjError::Unsupported {
                path,
                line,
                message,
            } => write!(
                f,
                "{}:{}: {} (not reproduced by the release point loader)",
                path.display(),
                line,
                message
            ),
        }
    }
}

impl std::error::Error for ObjError {}

/// The release's vertex array (float64) of an OBJ file.
pub fn release_vertices(obj_path: &Path, limits: &ObjLimits) -> Result<Vec<[f64; 3]>, ObjError> {
    let bytes = read_limited(obj_path, limits.max_bytes).map_err(|e| match e {
        ReadError::TooLarge => ObjError::Limit {
            path: obj_path.to_path_buf(),
            line: 0,
            what: "file size",
            limit: limits.max_bytes,
        },
        ReadError::Io(m) => ObjError::Io {
            path: obj_path.to_path_buf(),
            message: m,
        },
    })?;
    let dir = match obj_path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let max_bytes = limits.max_bytes;
    let read_mtl = move |name: &str| -> Result<Option<Vec<u8>>, ()> {
        match read_limited(&dir.join(name), max_bytes) {
            Ok(b) => Ok(Some(b)),
            Err(ReadError::Io(_)) => Ok(None), // the release logs and goes on
            Err(ReadError::TooLarge) => Err(()),
        }
    };
    Loader {
        path: obj_path,
        limits,
    }
    .run(&bytes, &read_mtl)
}

/// The release's crop-point dtype: [`release_vertices`] cast to float32
/// (round to nearest, as torch's `.float()`).
pub fn release_vertices_f32(
    obj_path: &Path,
    limits: &ObjLimits,
) -> Result<Vec<[f32; 3]>, ObjError> {
    Ok(release_vertices(obj_path, limits)?
        .into_iter()
        .map(|p| [p[0] as f32, p[1] as f32, p[2] as f32])
        .collect())
}

// ------------------------------------------------------------ file access

enum ReadError {
    TooLarge,
    Io(String),
}

/// Through the crate's bounded reader (regular files only, size checked
/// from the metadata first).
fn read_limited(path: &Path, max: u64) -> Result<Vec<u8>, ReadError> {
    match crate::io::fs::read_file_bounded_by(path, max) {
        Ok(b) => Ok(b),
        Err(crate::Error::Limit { .. }) => Err(ReadError::TooLarge),
        Err(e) => Err(ReadError::Io(e.to_string())),
    }
}

fn py_space(c: char) -> bool {
    matches!(
        c,
        '\t' | '\n' | '\x0b' | '\x0c' | '\r' | '\x1c'..='\x1f' | ' ' | '\u{85}' | '\u{a0}'
            | '\u{1680}' | '\u{2000}'..='\u{200a}' | '\u{2028}' | '\u{2029}' | '\u{202f}'
            | '\u{205f}' | '\u{3000}'
    )
}

/// The whitespace numpy's text parser skips (C `isspace`).
fn c_space(c: char) -> bool {
    matches!(c, ' ' | '\t' | '\n' | '\x0b' | '\x0c' | '\r')
}

fn py_strip(s: &str) -> &str {
    s.trim_matches(py_space)
}

fn py_split(s: &str) -> Vec<&str> {
    s.split(py_space).filter(|t| !t.is_empty()).collect()
}

/// Python whitespace that numpy would not skip: the two tokenisations
/// could disagree, so such lines are not reproduced.
fn has_exotic_space(s: &str) -> bool {
    s.chars().any(|c| py_space(c) && !c_space(c))
}

/// `str.splitlines()` (universal newlines).
fn py_splitlines(s: &str) -> Vec<&str> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut it = s.char_indices().peekable();
    while let Some((i, c)) = it.next() {
        let brk = matches!(
            c,
            '\n' | '\r'
                | '\x0b'
                | '\x0c'
                | '\x1c'
                | '\x1d'
                | '\x1e'
                | '\u{85}'
                | '\u{2028}'
                | '\u{2029}'
        );
        if brk {
            out.push(&s[start..i]);
            let mut end = i + c.len_utf8();
            if c == '\r' {
                if let Some(&(j, '\n')) = it.peek() {
                    it.next();
                    end = j + 1;
                }
            }
            start = end;
        }
    }
    if start < s.len() {
        out.push(&s[start..]);
    }
    out
}

/// A float token as numpy / Python read it; `None` for anything else.
/// Tokens with `_` or non-ASCII characters are refused by the caller.
fn float_token(t: &str) -> Option<f64> {
    t.parse::<f64>().ok()
}

/// A plain decimal integer `[+-]?[0-9]+` that fits in i64.
fn int_token(t: &str) -> Option<i64> {
    let digits = t.strip_prefix(['+', '-']).unwrap_or(t);
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    t.parse::<i64>().ok()
}

// ------------------------------------------------------------ MTL

/// The material names trimesh keeps from an MTL text, or an empty set when
/// it drops them all (bad UTF-8, or a material object that fails to build).
/// `Err(())` when the outcome depends on Python number parsing we do not
/// reproduce.
fn mtl_materials(bytes: &[u8]) -> Result<HashSet<String>, ()> {
    let text = match std::str::from_utf8(bytes) {
        Ok(t) => t,
        Err(_) => return Ok(HashSet::new()),
    };
    #[derive(Clone)]
    enum Colour {
        Unset,
        Scalar,
        Floats(Vec<f64>),
        Strings,
    }
    #[derive(Clone)]
    struct Mat {
        colours: [Colour; 3], // ambient, diffuse, specular
        bad_key: bool,
    }
    let fresh = || Mat {
        colours: [Colour::Unset, Colour::Unset, Colour::Unset],
        bad_key: false,
    };
    let mut materials: HashMap<String, Mat> = HashMap::new();
    let mut current: Option<(String, Mat)> = None;
    for line in py_splitlines(py_strip(text)) {
        let split = py_split(line);
        if split.len() <= 1 {
            continue;
        }
        let key = split[0];
        if key == "newmtl" {
            if let Some((name, m)) = current.take() {
                materials.insert(name, m);
            }
            current = Some((split[1..].join(" "), fresh()));
        } else if key == "map_Kd" {
            // texture image: failures are caught, no effect on the names
        } else if matches!(key, "Kd" | "Ka" | "Ks" | "Ns") {
            let mut vals = Vec::new();
            let mut ok = true;
            for t in &split[1..] {
                if t.contains('_') || !t.is_ascii() {
                    return Err(());
                }
                match float_token(t) {
                    Some(v) => vals.push(v),
                    None => {
                        ok = false;
                        break;
                    }
                }
            }
            if !ok {
                continue;
            }
            if let Some((_, m)) = current.as_mut() {
                let slot = match key {
                    "Ka" => 0,
                    "Kd" => 1,
                    "Ks" => 2,
                    _ => continue,
                };
                m.colours[slot] = if vals.len() == 1 {
                    Colour::Scalar
                } else {
                    Colour::Floats(vals)
                };
            }
        } else if let Some((_, m)) = current.as_mut() {
            match key {
                "ambient" => m.colours[0] = Colour::Strings,
                "diffuse" => m.colours[1] = Colour::Strings,
                "specular" => m.colours[2] = Colour::Strings,
                "self" => m.bad_key = true,
                _ => {}
            }
        }
    }
    if let Some((name, m)) = current.take() {
        materials.insert(name, m);
    }
    let valid = |c: &Colour| match c {
        Colour::Unset | Colour::Scalar => true,
        Colour::Strings => false,
        Colour::Floats(v) => {
            if v.iter().any(|x| x.is_nan()) {
                return false;
            }
            let max = v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
            (max < 1.0 + 1e-8 || max <= 255.0) && (v.len() == 3 || v.len() == 4)
        }
    };
    if materials
        .values()
        .all(|m| !m.bad_key && m.colours.iter().all(valid))
    {
        Ok(materials.into_keys().collect())
    } else {
        Ok(HashSet::new())
    }
}

// ------------------------------------------------------------ merge keys

/// One rounded key column: `round_half_even(x * scale)` as int64, then
/// wrapped to int32 (the hashing step's cast).
fn key_col(x: f64, scale: f64) -> Option<i32> {
    let y = (x * scale).round_ties_even();
    if !y.is_finite() || y.abs() >= 9.223_372_036_854_776e18
    /* 2^63 */
    {
        return None;
    }
    Some((y as i64) as i32)
}

#[derive(PartialEq, Eq, PartialOrd, Ord)]
enum Hash {
    Xor(i64),
    Bytes(Vec<u8>),
}

/// Rows kept by trimesh's row dedup (`unique_rows`): one per distinct key
/// (its first occurrence), ordered by the sorted hash (signed int64 of the
/// xor packing when every |value| fits, else the rows' little-endian int32
/// bytes compared as unsigned bytes).
fn unique_rows(keys: &[Vec<i32>], ncols: usize) -> Vec<usize> {
    let packed = ncols <= 4 && {
        let precision = 64 / ncols as u32;
        let maxabs = keys
            .iter()
            .flat_map(|r| r.iter())
            .map(|v| v.wrapping_abs())
            .max()
            .unwrap_or(0);
        (maxabs as i64) < (1i64 << (precision - 1))
    };
    let hashes: Vec<Hash> = keys
        .iter()
        .map(|r| {
            if packed {
                let precision = 64 / ncols as u32;
                let mut h: u64 = 0;
                for (k, &c) in r.iter().enumerate() {
                    h ^= ((c as i64) as u64).wrapping_shl(k as u32 * precision);
                }
                Hash::Xor(h as i64)
            } else {
                Hash::Bytes(r.iter().flat_map(|c| c.to_le_bytes()).collect())
            }
        })
        .collect();
    let mut order: Vec<usize> = (0..keys.len()).collect();
    order.sort_by(|&a, &b| hashes[a].cmp(&hashes[b])); // stable: first occurrence leads
    let mut out: Vec<usize> = Vec::with_capacity(order.len());
    for i in order {
        match out.last() {
            Some(&j) if hashes[j] == hashes[i] => {}
            _ => out.push(i),
        }
    }
    out
}

// ------------------------------------------------------------ loader

/// Reads the MTL named in the OBJ: `Ok(None)` when it cannot be read,
/// `Err(())` when it is over the size limit.
type MtlReader<'r> = &'r dyn Fn(&str) -> Result<Option<Vec<u8>>, ()>;
/// Face lines of one material group: (material, [(file line, text after `f `)]).
type Group<'t> = (Option<String>, Vec<(usize, &'t str)>);

struct Block {
    vals: Vec<f64>,
    per_row: usize,
    line: usize,
}

impl Block {
    fn rows(&self) -> usize {
        self.vals.len().checked_div(self.per_row).unwrap_or(0)
    }
    fn get(&self, r: usize, c: usize) -> f64 {
        self.vals[r * self.per_row + c]
    }
}

struct Faces {
    width: usize,
    rows: usize,
    v: Vec<i64>,
    vt: Option<Vec<i64>>,
    vn: Option<Vec<i64>>,
    row_line: Vec<usize>,
}

struct Loader<'a> {
    path: &'a Path,
    limits: &'a ObjLimits,
}

impl<'a> Loader<'a> {
    fn rejected(&self, line: usize, m: impl Into<String>) -> ObjError {
        ObjError::Rejected {
            path: self.path.to_path_buf(),
            line,
            message: m.into(),
        }
    }
    fn unsupported(&self, line: usize, m: impl Into<String>) -> ObjError {
        ObjError::Unsupported {
            path: self.path.to_path_buf(),
            line,
            message: m.into(),
        }
    }
    fn limit(&self, line: usize, what: &'static str, limit: usize) -> ObjError {
        ObjError::Limit {
            path: self.path.to_path_buf(),
            line,
            what,
            limit: limit as u64,
        }
    }

    fn run(&self, bytes: &[u8], read_mtl: MtlReader<'_>) -> Result<Vec<[f64; 3]>, ObjError> {
        let text = std::str::from_utf8(bytes).map_err(|e| {
            let line = 1 + bytes[..e.valid_up_to()]
                .iter()
                .filter(|&&b| b == b'\n')
                .count();
            self.unsupported(line, "not UTF-8 (the release would guess an encoding)")
        })?;
        let stripped = py_strip(text);
        let start = stripped.as_ptr() as usize - text.as_ptr() as usize;
        let lead = text[..start].matches('\n').count();
        let norm = format!("\n{}\n", stripped.replace("\r\n", "\n"));
        // line i of `norm` (0: the added empty line) is file line lead + i
        let lines: Vec<(usize, &str)> = norm
            .split('\n')
            .enumerate()
            .map(|(i, l)| (lead + i, l))
            .collect();

        // materials: the first `mtllib` substring anywhere, rest of its line
        let materials = match norm.find("mtllib") {
            None => HashSet::new(),
            Some(pos) => {
                let rest = &norm[pos + 6..];
                let end = rest.find('\n').unwrap_or(rest.len());
                let name = py_strip(&rest[..end]);
                let line = lead + norm[..pos].matches('\n').count();
                let mtl = read_mtl(name).map_err(|_| ObjError::Limit {
                    path: self.path.to_path_buf(),
                    line,
                    what: "MTL file size",
                    limit: self.limits.max_bytes,
                })?;
                match mtl {
                    None => HashSet::new(),
                    Some(b) => mtl_materials(&b)
                        .map_err(|_| self.unsupported(line, "MTL number syntax Python-specific"))?,
                }
            }
        };

        // vertex data
        let mut rows: [Vec<(usize, &str)>; 3] = [Vec::new(), Vec::new(), Vec::new()];
        let mut groups: Vec<Group<'_>> = Vec::new();
        let mut group_of: HashMap<Option<String>, usize> = HashMap::new();
        let mut current: Option<String> = None;
        let mut n_faces = 0usize;
        for &(ln, l) in &lines {
            let (slot, rest) = if let Some(r) = l.strip_prefix("v ") {
                (0, r)
            } else if let Some(r) = l.strip_prefix("vt ") {
                (1, r)
            } else if let Some(r) = l.strip_prefix("vn ") {
                (2, r)
            } else if let Some(r) = l.strip_prefix("usemtl ") {
                current = if r.is_empty() {
                    None
                } else {
                    Some(py_split(r).join(" "))
                };
                continue;
            } else if let Some(r) = l.strip_prefix("f ") {
                n_faces += 1;
                if n_faces > self.limits.max_faces {
                    return Err(self.limit(ln, "face lines", self.limits.max_faces));
                }
                match group_of.get(&current) {
                    Some(&g) => groups[g].1.push((ln, r)),
                    None => {
                        group_of.insert(current.clone(), groups.len());
                        groups.push((current.clone(), vec![(ln, r)]));
                    }
                }
                continue;
            } else {
                continue;
            };
            rows[slot].push((ln, rest));
            if rows[slot].len() > self.limits.max_vertices {
                return Err(self.limit(
                    ln,
                    ["v lines", "vt lines", "vn lines"][slot],
                    self.limits.max_vertices,
                ));
            }
        }
        let v = self.block(&rows[0])?;
        let vt = self.block(&rows[1])?;
        let vn = self.block(&rows[2])?;
        if groups.is_empty() {
            return Err(self.rejected(0, "no faces: the release gets no mesh"));
        }
        let v = match v {
            Some(b) => b,
            None => {
                let line = rows[0].first().map(|r| r.0).unwrap_or(0);
                return Err(self.rejected(line, "no usable v lines (missing or ragged)"));
            }
        };
        if v.per_row < 3 {
            return Err(self.unsupported(v.line, "v lines with fewer than three values"));
        }
        for r in 0..v.rows() {
            for c in 0..3 {
                if !v.get(r, c).is_finite() {
                    return Err(self
                        .unsupported(rows[0][r.min(rows[0].len() - 1)].0, "non-finite position"));
                }
            }
        }

        let mut parts: Vec<(Vec<[f64; 3]>, usize, usize, usize)> = Vec::new();
        for (material, flines) in groups.iter().rev() {
            let faces = self.faces(flines)?;
            let defined = material.as_ref().is_some_and(|m| materials.contains(m));
            let line0 = flines[0].0;
            let (verts, width, n_pre) =
                self.part(&faces, &v, vt.as_ref(), vn.as_ref(), defined, line0)?;
            parts.push((verts, width, n_pre, line0));
        }
        let out = if parts.len() == 1 {
            parts.pop().map(|p| p.0).unwrap_or_default()
        } else {
            self.concat(parts)?
        };
        if out.is_empty() {
            return Err(self.rejected(0, "no vertices: every face was skipped"));
        }
        Ok(out)
    }

    /// Several groups: each merged again by position alone, concatenated.
    fn concat(
        &self,
        parts: Vec<(Vec<[f64; 3]>, usize, usize, usize)>,
    ) -> Result<Vec<[f64; 3]>, ObjError> {
        // empty groups add no faces; the others must agree on the face width
        let mut widths = parts.iter().filter(|p| !p.0.is_empty()).map(|p| p.1);
        let w0 = widths.next();
        if widths.any(|w| Some(w) != w0) {
            let line = parts.iter().map(|p| p.3).min().unwrap_or(0);
            return Err(self.rejected(
                line,
                "material groups with faces of different widths cannot be concatenated",
            ));
        }
        let mut out = Vec::new();
        for (verts, width, n_pre, line0) in parts {
            if width != 3 && verts.len() < n_pre {
                return Err(self.rejected(
                    line0,
                    "faces wider than four lose their vertex references on merge",
                ));
            }
            let keys = self.pos_keys(&verts, line0)?;
            for i in unique_rows(&keys, 3) {
                out.push(verts[i]);
            }
        }
        Ok(out)
    }

    /// A `v` / `vt` / `vn` table: numpy reads every token; the table exists
    /// only when the count is rows x (tokens of the first row).
    fn block(&self, rows: &[(usize, &str)]) -> Result<Option<Block>, ObjError> {
        if rows.is_empty() {
            return Ok(None);
        }
        let mut vals = Vec::new();
        for &(ln, r) in rows {
            if has_exotic_space(r) {
                return Err(self.unsupported(ln, "non-ASCII whitespace in a data line"));
            }
            let r = r.replace("+e", "e").replace("-e", "e");
            for t in r.split(c_space).filter(|t| !t.is_empty()) {
                if t.contains('_') || !t.is_ascii() {
                    return Err(self.unsupported(ln, format!("number token {t:?}")));
                }
                match float_token(t) {
                    Some(x) => vals.push(x),
                    None => return Err(self.unsupported(ln, format!("number token {t:?}"))),
                }
            }
        }
        let first = rows[0].1.replace("+e", "e").replace("-e", "e");
        let per_row = py_split(&first).len();
        if per_row == 0 {
            return Err(self.unsupported(rows[0].0, "empty data line"));
        }
        if vals.len() != per_row * rows.len() {
            return Ok(None);
        }
        Ok(Some(Block {
            vals,
            per_row,
            line: rows[0].0,
        }))
    }

    /// Face index tables of one material group (indices minus one, as read).
    fn faces(&self, flines: &[(usize, &str)]) -> Result<Faces, ObjError> {
        let mut flat = Vec::new();
        for &(ln, l) in flines {
            if has_exotic_space(l) {
                return Err(self.unsupported(ln, "non-ASCII whitespace in a face line"));
            }
            let replaced = l.replace('/', " ");
            let toks: Vec<&str> = replaced.split(c_space).filter(|t| !t.is_empty()).collect();
            if toks.len() > 4096 {
                return Err(self.limit(ln, "indices on a face line", 4096));
            }
            for t in toks {
                match int_token(t) {
                    Some(x) => flat.push(x.wrapping_sub(1)),
                    None => return Err(self.unsupported(ln, format!("face token {t:?}"))),
                }
            }
        }
        let sample = flines[0].1;
        let columns = py_split(&sample.replace('/', " ")).len();
        if columns > 0 && flat.len() == columns * flines.len() {
            let group_count = py_split(sample).len();
            if group_count == 0 {
                return Err(self.unsupported(flines[0].0, "empty face line"));
            }
            let per_ref = columns / group_count;
            let n = flines.len();
            let take = |off: usize| -> Option<Vec<i64>> {
                let mut out = Vec::with_capacity(n * group_count);
                for r in 0..n {
                    for k in 0..group_count {
                        let c = k * per_ref + off;
                        if c >= columns {
                            return None;
                        }
                        out.push(flat[r * columns + c]);
                    }
                }
                Some(out)
            };
            let bad = || self.rejected(flines[0].0, "face columns out of range");
            let fv = take(0).ok_or_else(bad)?;
            let (mut ft, mut fnm) = (None, None);
            if columns == 6 {
                let count = sample.matches('/').count();
                if count == columns {
                    fnm = Some(take(1).ok_or_else(bad)?);
                } else if count == columns / 2 {
                    ft = Some(take(1).ok_or_else(bad)?);
                }
            } else if columns == 9 {
                ft = Some(take(1).ok_or_else(bad)?);
                fnm = Some(take(2).ok_or_else(bad)?);
            }
            if group_count < 3 {
                return Err(self.unsupported(flines[0].0, "faces with fewer than three corners"));
            }
            return Ok(Faces {
                width: group_count,
                rows: n,
                v: fv,
                vt: ft,
                vn: fnm,
                row_line: flines.iter().map(|l| l.0).collect(),
            });
        }
        // per-line fallback: triangles kept, quads split (0 1 2, 2 3 0),
        // anything else skipped
        let (mut fv, mut ft, mut fnm, mut row_line) =
            (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        for &(ln, l) in flines {
            let toks = py_split(l);
            let corners: Vec<&str> = match toks.len() {
                3 => toks,
                4 => vec![toks[0], toks[1], toks[2], toks[2], toks[3], toks[0]],
                _ => continue,
            };
            row_line.extend(std::iter::repeat_n(ln, corners.len() / 3));
            for c in corners {
                let comps: Vec<&str> = c.split('/').collect();
                match int_token(comps[0]) {
                    Some(x) => fv.push(x.wrapping_sub(1)),
                    None if comps[0].is_empty() => {
                        return Err(self.rejected(ln, "face corner without a vertex index"))
                    }
                    None => return Err(self.unsupported(ln, format!("face token {c:?}"))),
                }
                for (slot, list) in [(1usize, &mut ft), (2usize, &mut fnm)] {
                    if let Some(s) = comps.get(slot) {
                        match int_token(s) {
                            Some(x) => list.push(x.wrapping_sub(1)),
                            None if s.is_empty() => {}
                            None => return Err(self.unsupported(ln, format!("face token {c:?}"))),
                        }
                    }
                }
            }
        }
        // every face skipped: empty tables (an empty mesh, or a failure
        // when the texture branch finds no vt table)
        let rows = fv.len() / 3;
        let ft = (ft.len() == fv.len()).then_some(ft);
        let fnm = (fnm.len() == fv.len()).then_some(fnm);
        Ok(Faces {
            width: 3,
            rows,
            v: fv,
            vt: ft,
            vn: fnm,
            row_line,
        })
    }

    fn resolve(&self, idx: i64, len: usize, line: usize, what: &str) -> Result<usize, ObjError> {
        let r = if idx < 0 { idx + len as i64 } else { idx };
        if r < 0 || r >= len as i64 {
            return Err(self.rejected(
                line,
                format!("{what} index {} out of range for {len}", idx + 1),
            ));
        }
        Ok(r as usize)
    }

    fn pos_keys(&self, verts: &[[f64; 3]], line: usize) -> Result<Vec<Vec<i32>>, ObjError> {
        verts
            .iter()
            .map(|p| {
                p.iter()
                    .map(|&x| {
                        key_col(x, 1e8)
                            .ok_or_else(|| self.unsupported(line, "position too large to round"))
                    })
                    .collect()
            })
            .collect()
    }

    /// One material group as a processed mesh: (vertices, face width after
    /// quad splitting, vertex count before the merge).
    fn part(
        &self,
        f: &Faces,
        v: &Block,
        vt: Option<&Block>,
        vn: Option<&Block>,
        defined: bool,
        line0: usize,
    ) -> Result<(Vec<[f64; 3]>, usize, usize), ObjError> {
        let nv = v.rows();
        let entries = f.rows * f.width;
        let line_of = |e: usize| f.row_line.get(e / f.width).copied().unwrap_or(line0);
        let pos = |r: usize| [v.get(r, 0), v.get(r, 1), v.get(r, 2)];
        // split by index tuples, kept in order of the raw vertex index
        let split = |other: &[&Vec<i64>]| -> Vec<usize> {
            let mut seen: HashSet<Vec<i64>> = HashSet::new();
            let mut firsts = Vec::new();
            for e in 0..entries {
                let mut key = vec![f.v[e]];
                key.extend(other.iter().map(|o| o[e]));
                if seen.insert(key) {
                    firsts.push(e);
                }
            }
            firsts.sort_by_key(|&e| f.v[e]);
            firsts
        };
        let mut verts = Vec::new();
        let mut keys: Vec<Vec<i32>> = Vec::new();
        let mut width = 3;
        if let Some(ft) = &f.vt {
            if !entries.is_multiple_of(3) {
                return Err(self.rejected(line0, "texture faces do not reshape to triangles"));
            }
            let mut other = vec![ft];
            if let Some(fnm) = &f.vn {
                other.push(fnm);
            }
            let vt = vt.ok_or_else(|| {
                self.rejected(line0, "faces use vt but there is no usable vt table")
            })?;
            if vt.per_row < 2 {
                return Err(self.unsupported(vt.line, "vt lines with one value"));
            }
            for e in split(&other) {
                let r = self.resolve(f.v[e], nv, line_of(e), "vertex")?;
                let t = self.resolve(ft[e], vt.rows(), line_of(e), "vt")?;
                let p = pos(r);
                let mut k = self.pos_keys(&[p], line_of(e))?.remove(0);
                if defined {
                    for c in 0..2 {
                        k.push(key_col(vt.get(t, c), 1e4).ok_or_else(|| {
                            self.unsupported(vt.line, "vt value not finite or too large")
                        })?);
                    }
                }
                verts.push(p);
                keys.push(k);
            }
        } else if let (Some(vn), Some(fnm)) = (vn, &f.vn) {
            if !entries.is_multiple_of(3) {
                return Err(self.rejected(line0, "normal faces do not reshape to triangles"));
            }
            for e in split(&[fnm]) {
                let r = self.resolve(f.v[e], nv, line_of(e), "vertex")?;
                let n = self.resolve(fnm[e], vn.rows(), line_of(e), "vn")?;
                let p = pos(r);
                let mut k = self.pos_keys(&[p], line_of(e))?.remove(0);
                if vn.per_row == 3 {
                    for c in 0..3 {
                        k.push(key_col(vn.get(n, c), 1e2).ok_or_else(|| {
                            self.unsupported(vn.line, "vn value not finite or too large")
                        })?);
                    }
                }
                verts.push(p);
                keys.push(k);
            }
        } else {
            let mut used = vec![false; nv];
            for e in 0..entries {
                used[self.resolve(f.v[e], nv, line_of(e), "vertex")?] = true;
            }
            for (r, _) in used.iter().enumerate().filter(|u| *u.1) {
                verts.push(pos(r));
            }
            keys = self.pos_keys(&verts, line0)?;
            width = if f.width == 4 { 3 } else { f.width };
        }
        let ncols = keys.first().map(|k| k.len()).unwrap_or(3);
        let n_pre = verts.len();
        let merged = unique_rows(&keys, ncols)
            .into_iter()
            .map(|i| verts[i])
            .collect();
        Ok((merged, width, n_pre))
    }
}

// ------------------------------------------------------------ crate API

impl From<ObjError> for crate::Error {
    fn from(e: ObjError) -> Self {
        match e {
            ObjError::Limit {
                path, what, limit, ..
            } => crate::Error::Limit {
                what: format!("{what} of {}", path.display()),
                limit,
                got: limit.saturating_add(1),
            },
            other => {
                let path = match &other {
                    ObjError::Io { path, .. }
                    | ObjError::Rejected { path, .. }
                    | ObjError::Unsupported { path, .. }
                    | ObjError::Limit { path, .. } => path.display().to_string(),
                };
                crate::Error::format(path, format!("release mesh points: {other}"))
            }
        }
    }
}

/// The bounds of [`release_vertices`] from the crate's [`Limits`]: the
/// file size limit, and the triangle limit for vertex and face counts.
pub fn obj_limits(l: &crate::base::limits::Limits) -> ObjLimits {
    let n = usize::try_from(l.max_triangles).unwrap_or(usize::MAX);
    ObjLimits {
        max_bytes: l.max_file_bytes,
        max_vertices: n,
        max_faces: n,
    }
}

/// [`release_vertices`] with the global limits and the crate's error type.
pub fn load_release_vertices(obj_path: &Path) -> crate::Result<Vec<[f64; 3]>> {
    Ok(release_vertices(
        obj_path,
        &obj_limits(crate::base::limits::Limits::global()),
    )?)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn python_text_rules() {
        assert_eq!(py_split(" a\u{a0}b\tc "), vec!["a", "b", "c"]);
        assert_eq!(py_strip("\u{3000} x \n"), "x");
        assert_eq!(py_splitlines("a\r\nb\rc\x0bd\n"), vec!["a", "b", "c", "d"]);
        assert_eq!(int_token("+12"), Some(12));
        assert_eq!(int_token("1.5"), None);
        assert_eq!(int_token("-"), None);
    }

    #[test]
    fn key_rounding_and_wrap() {
        assert_eq!(key_col(0.5, 1.0), Some(0)); // half to even
        assert_eq!(key_col(1.5, 1.0), Some(2));
        assert_eq!(key_col(2.5, 1.0), Some(2));
        assert_eq!(key_col(42.94967296, 1e8), Some(0)); // 2^32 wraps
        assert_eq!(key_col(f64::NAN, 1e8), None);
    }

    #[test]
    fn unique_rows_orders_by_hash() {
        // small values: signed xor packing
        let k = vec![vec![1, 0, 0], vec![-1, 0, 0], vec![1, 0, 0]];
        assert_eq!(unique_rows(&k, 3), vec![1, 0]);
        // large values: little-endian bytes, unsigned
        let k = vec![
            vec![100 << 20, 0, 0],
            vec![-(100 << 20), 0, 0],
            vec![1 << 24, 0, 0],
        ];
        assert_eq!(unique_rows(&k, 3), vec![2, 0, 1]);
    }

    #[test]
    fn mtl_validity() {
        assert!(mtl_materials(b"newmtl a\nKd 1 1 1\n")
            .unwrap()
            .contains("a"));
        assert!(mtl_materials(b"newmtl a\nKd 1 1\nnewmtl b\n")
            .unwrap()
            .is_empty());
        assert!(mtl_materials(b"newmtl a\nKd 300 1 1\n").unwrap().is_empty());
        assert!(mtl_materials(b"newmtl a\nKd 0.5\nKs 200 1 1 1\n")
            .unwrap()
            .contains("a"));
        assert!(mtl_materials(b"\xff").unwrap().is_empty());
    }

    #[test]
    fn bad_input_errors() {
        let lim = ObjLimits {
            max_bytes: 1 << 20,
            max_vertices: 100,
            max_faces: 100,
        };
        let l = Loader {
            path: Path::new("x.obj"),
            limits: &lim,
        };
        let none = |_: &str| -> Result<Option<Vec<u8>>, ()> { Ok(None) };
        for (src, want_line) in [
            (&b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n"[..], 4),
            (b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3 # c\n", 4),
            (b"v 0 0 0\n", 0),
            (b"\n\nv 0 0 nan\nv 1 0 0\nv 0 1 0\nf 1 2 3\n", 3),
            (
                b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 99999999999999999999999\n",
                4,
            ),
            (b"\xff\xfe", 1),
        ] {
            let e = l.run(src, &none).unwrap_err();
            let line = match &e {
                ObjError::Rejected { line, .. } | ObjError::Unsupported { line, .. } => *line,
                other => panic!("{other}"),
            };
            assert_eq!(line, want_line, "{e}");
            assert!(e.to_string().starts_with("x.obj:"), "{e}");
        }
        let many = "v 0 0 0\n".repeat(101);
        assert!(matches!(
            l.run(many.as_bytes(), &none),
            Err(ObjError::Limit { .. })
        ));
    }
}
