//! Predictions files: JSON lines `{"id": .., "TCO": 4x4, "K": 3x3, "box":
//! [x1, y1, x2, y2]}`; blank lines are skipped. For the paper scoring they
//! are in the frame of the dataset's annotation (the sample's
//! `image_size`), for the release scoring in the released evaluation's
//! preprocessed frame (SPEC 7, [`crate::eval::scoring::Scoring`]).

use std::collections::HashMap;
use std::path::Path;

use serde_json::{json, Value};

use crate::io::json::json_matrix;
use crate::{BBox, Error, Intrinsics, Pose, Result};

/// One line of a predictions file.
#[derive(Debug, Clone, PartialEq)]
pub struct PredictionEntry {
    /// Image id (the dataset sample's `id`).
    pub id: String,
    /// Predicted object-to-camera pose.
    pub pose: Pose<f64>,
    /// Predicted intrinsics.
    pub k: Intrinsics<f64>,
    /// Predicted (detection) box.
    pub bbox: BBox<f64>,
}

/// The id of line `ln` (an error names the file, the line and the key).
fn line_id(v: &Value, file: &str, ln: usize) -> Result<String> {
    Ok(v.get("id")
        .ok_or_else(|| Error::Missing {
            what: format!("{file} line {ln} key 'id'"),
        })?
        .as_str()
        .ok_or_else(|| Error::invalid(format!("{file} line {ln} key 'id'"), "expected a string"))?
        .to_string())
}

/// Parse one non-blank line `ln` of `file`.
fn parse_line(line: &str, file: &str, ln: usize) -> Result<PredictionEntry> {
    let v: Value = serde_json::from_str(line)
        .map_err(|e| Error::format(file, format!("line {ln}: malformed JSON: {e}")))?;
    let id = line_id(&v, file, ln)?;
    let at = |key: &str| format!("{file} line {ln} ({id}) key '{key}'");
    let get = |key: &str| -> Result<&Value> {
        v.get(key).ok_or_else(|| Error::Missing { what: at(key) })
    };
    let t = json_matrix(get("TCO")?, 4, 4, &at("TCO"))?;
    let r = [
        [t[0][0], t[0][1], t[0][2]],
        [t[1][0], t[1][1], t[1][2]],
        [t[2][0], t[2][1], t[2][2]],
    ];
    if t[3] != [0.0, 0.0, 0.0, 1.0] {
        return Err(Error::invalid(at("TCO"), "last row must be [0, 0, 0, 1]"));
    }
    let km = json_matrix(get("K")?, 3, 3, &at("K"))?;
    if km[2] != [0.0, 0.0, 1.0] || km[0][1] != 0.0 || km[1][0] != 0.0 {
        return Err(Error::invalid(
            at("K"),
            "expected [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]",
        ));
    }
    let k = Intrinsics::new(km[0][0], km[1][1], km[0][2], km[1][2]);
    let b = json_matrix(&Value::Array(vec![get("box")?.clone()]), 1, 4, &at("box"))?;
    let b = &b[0];
    Ok(PredictionEntry {
        id,
        pose: Pose::new(r, [t[0][3], t[1][3], t[2][3]]),
        k,
        bbox: BBox::new(b[0], b[1], b[2], b[3]),
    })
}

/// Parse a predictions file's text (`file` names it in errors). Errors:
/// malformed JSON, a missing or mistyped key, a non-finite number, a
/// duplicate id, no entries; each names the file, the line and the id.
pub fn parse_predictions(text: &str, file: &str) -> Result<Vec<PredictionEntry>> {
    let mut out = Vec::new();
    let mut seen: HashMap<String, usize> = HashMap::new();
    for (i, line) in text.lines().enumerate() {
        let ln = i + 1;
        if line.trim().is_empty() {
            continue;
        }
        let p = parse_line(line, file, ln)?;
        if let Some(prev) = seen.insert(p.id.clone(), ln) {
            return Err(Error::invalid(
                format!("{file} line {ln} key 'id'"),
                format!("duplicate id '{}' (first on line {prev})", p.id),
            ));
        }
        out.push(p);
    }
    if out.is_empty() {
        return Err(Error::format(file, "no predictions (empty file)"));
    }
    Ok(out)
}

/// Read a predictions file (JSON lines, see [`parse_predictions`]) through
/// the bounded reader: a FIFO, a device or a directory is refused, and so
/// is a file over `max_file_bytes`.
pub fn read_predictions(path: &Path) -> Result<Vec<PredictionEntry>> {
    let text = crate::io::fs::read_json_text(path)?;
    parse_predictions(&text, &path.display().to_string())
}

/// One prediction as a JSON line (the format [`parse_predictions`] reads,
/// floats in shortest round-trip form).
pub fn prediction_line(p: &PredictionEntry) -> String {
    let m = p.pose.to_matrix4();
    let k = p.k.to_matrix();
    json!({
        "id": p.id,
        "TCO": m,
        "K": k,
        "box": p.bbox.to_array(),
    })
    .to_string()
}
