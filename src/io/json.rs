//! JSON field accessors with errors that name the file, the entry, the id
//! and the key (datasets, predictions files): the one place JSON values are
//! checked.

use serde_json::Value;

use crate::{Error, Result};

/// Where a JSON value came from, for error messages.
pub struct Ctx<'a> {
    /// File name.
    pub file: &'a str,
    /// Entry index in the file (0-based).
    pub index: usize,
    /// Entry id when known.
    pub id: Option<&'a str>,
}

impl Ctx<'_> {
    pub fn at(&self, key: &str) -> String {
        match self.id {
            Some(id) => format!("{} entry {} ({id}) key '{key}'", self.file, self.index),
            None => format!("{} entry {} key '{key}'", self.file, self.index),
        }
    }

    pub fn get<'v>(&self, v: &'v Value, key: &str) -> Result<&'v Value> {
        v.get(key)
            .ok_or_else(|| Error::Missing { what: self.at(key) })
    }

    pub fn str<'v>(&self, v: &'v Value, key: &str) -> Result<&'v str> {
        self.get(v, key)?
            .as_str()
            .ok_or_else(|| Error::invalid(self.at(key), "expected a string"))
    }

    pub fn bool(&self, v: &Value, key: &str) -> Result<bool> {
        self.get(v, key)?
            .as_bool()
            .ok_or_else(|| Error::invalid(self.at(key), "expected true or false"))
    }

    pub fn num_of(&self, v: &Value, what: &str) -> Result<f64> {
        json_number(v, what)
    }

    pub fn num(&self, v: &Value, key: &str) -> Result<f64> {
        self.num_of(self.get(v, key)?, &self.at(key))
    }

    /// A flat array of exactly `n` finite numbers.
    pub fn nums(&self, v: &Value, key: &str, n: usize) -> Result<Vec<f64>> {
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
    pub fn mat3(&self, v: &Value, key: &str) -> Result<[[f64; 3]; 3]> {
        let m = json_matrix(self.get(v, key)?, 3, 3, &self.at(key))?;
        Ok([
            [m[0][0], m[0][1], m[0][2]],
            [m[1][0], m[1][1], m[1][2]],
            [m[2][0], m[2][1], m[2][2]],
        ])
    }

    /// A positive integer (JSON integer, or a float with integral value).
    pub fn dim(&self, x: &Value, key: &str) -> Result<usize> {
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

/// A finite JSON number; `"NaN"`/`"inf"` strings (serde_json cannot hold
/// NaN or infinity) are reported as non-finite so the message says what is
/// wrong. `what` names the entry and key.
pub fn json_number(v: &Value, what: &str) -> Result<f64> {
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

/// A `rows x cols` array of finite numbers (row-major); `what` names the
/// entry and key in errors.
pub fn json_matrix(v: &Value, rows: usize, cols: usize, what: &str) -> Result<Vec<Vec<f64>>> {
    let a = v
        .as_array()
        .ok_or_else(|| Error::invalid(what.to_string(), format!("expected {rows} x {cols}")))?;
    if a.len() != rows {
        return Err(Error::shape(
            what.to_string(),
            format!("{rows} x {cols}"),
            format!("{} rows", a.len()),
        ));
    }
    a.iter()
        .enumerate()
        .map(|(r, row)| {
            let row = row.as_array().ok_or_else(|| {
                Error::invalid(what.to_string(), format!("row {r} is not an array"))
            })?;
            if row.len() != cols {
                return Err(Error::shape(
                    what.to_string(),
                    format!("{rows} x {cols}"),
                    format!("row {r} of length {}", row.len()),
                ));
            }
            row.iter().map(|x| json_number(x, what)).collect()
        })
        .collect()
}
