//! `.npy` files (format versions 1.0-3.0): little-endian `f4`/`f8` arrays
//! in C order are read; `f8` arrays are written (format 1.0).

use crate::io::safetensors::{from_le, to_le};
use crate::{Error, Result};

/// `.npy` (format 1.0) bytes of a little-endian f64 array of `shape`.
pub fn f64_bytes(shape: &[usize], data: &[f64]) -> Vec<u8> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header = format!("{{'descr': '<f8', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let mut out = b"\x93NUMPY\x01\x00".to_vec();
    out.extend_from_slice(&(header.len() as u16).to_le_bytes());
    out.extend_from_slice(header.as_bytes());
    out.extend_from_slice(&to_le(data, f64::to_le_bytes));
    out
}

fn header_value<'a>(header: &'a str, key: &str) -> Option<&'a str> {
    let i = header.find(&format!("'{key}'"))?;
    let rest = header[i + key.len() + 2..]
        .trim_start()
        .strip_prefix(':')?
        .trim_start();
    Some(rest)
}

/// Parse an `.npy` array of float32 or float64 (little-endian, C order) as
/// f64 values with its shape. Other dtypes, Fortran order, a truncated or
/// oversized payload are format errors naming `origin`.
pub fn parse_f64(bytes: &[u8], origin: &str) -> Result<(Vec<usize>, Vec<f64>)> {
    let bad = |d: &str| Error::format(origin, format!("not a readable .npy array: {d}"));
    if bytes.len() < 10 || !bytes.starts_with(b"\x93NUMPY") {
        return Err(bad("missing magic"));
    }
    let (hlen, start): (usize, usize) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("truncated header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        v => return Err(bad(&format!("format version {v}"))),
    };
    let end = start
        .checked_add(hlen)
        .filter(|&e| e <= bytes.len())
        .ok_or_else(|| bad("truncated header"))?;
    let header = std::str::from_utf8(&bytes[start..end]).map_err(|_| bad("header is not text"))?;
    let descr = header_value(header, "descr").ok_or_else(|| bad("no descr"))?;
    let width = if descr.starts_with("'<f8'") {
        8
    } else if descr.starts_with("'<f4'") {
        4
    } else {
        return Err(bad(&format!(
            "dtype {} (expected '<f4' or '<f8')",
            descr.split(',').next().unwrap_or("")
        )));
    };
    if !header_value(header, "fortran_order").is_some_and(|v| v.starts_with("False")) {
        return Err(bad("Fortran order or no fortran_order key"));
    }
    let shape_txt = header_value(header, "shape").ok_or_else(|| bad("no shape"))?;
    let inner = shape_txt
        .strip_prefix('(')
        .and_then(|s| s.split(')').next())
        .ok_or_else(|| bad("shape is not a tuple"))?;
    let shape = inner
        .split(',')
        .map(str::trim)
        .filter(|s| !s.is_empty())
        .map(|s| {
            s.parse::<usize>()
                .map_err(|_| bad(&format!("shape entry {s:?}")))
        })
        .collect::<Result<Vec<usize>>>()?;
    let n = shape
        .iter()
        .try_fold(1usize, |a, &d| a.checked_mul(d))
        .ok_or_else(|| bad("shape overflows"))?;
    let payload = &bytes[end..];
    if Some(payload.len()) != n.checked_mul(width) {
        return Err(bad(&format!(
            "{} payload bytes for {n} elements of {width} bytes",
            payload.len()
        )));
    }
    let data = if width == 8 {
        from_le(payload, f64::from_le_bytes)
    } else {
        from_le(payload, f32::from_le_bytes)
            .into_iter()
            .map(f64::from)
            .collect()
    };
    Ok((shape, data))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_and_errors() {
        let b = f64_bytes(&[2, 3], &[1.0, -2.5, 3.0, 0.0, f64::MIN_POSITIVE, 7.0]);
        assert_eq!(b.len() % 16, 0);
        let (s, d) = parse_f64(&b, "x.npy").unwrap();
        assert_eq!(s, vec![2, 3]);
        assert_eq!(d[4], f64::MIN_POSITIVE);
        assert!(parse_f64(&b[..b.len() - 1], "x.npy").is_err());
        assert!(parse_f64(b"junk", "x.npy")
            .unwrap_err()
            .to_string()
            .contains("x.npy"));
        let one = f64_bytes(&[4], &[1.0, 2.0, 3.0, 4.0]);
        assert_eq!(parse_f64(&one, "y").unwrap().0, vec![4]);
    }
}
