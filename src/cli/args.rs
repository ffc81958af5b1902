//! Parsing of the numeric command-line arguments (comma-separated lists).

use crate::{Error, Result};

/// Parse exactly `n` comma-separated finite numbers; `flag` names the
/// argument in the error.
pub fn parse_numbers(flag: &str, s: &str, n: usize) -> Result<Vec<f64>> {
    let parts: Vec<&str> = s.split(',').map(|p| p.trim()).collect();
    if parts.len() != n {
        return Err(Error::invalid(
            flag,
            format!(
                "expected {n} comma-separated numbers, got {} in '{s}'",
                parts.len()
            ),
        ));
    }
    parts
        .iter()
        .map(|p| {
            let v: f64 = p
                .parse()
                .map_err(|_| Error::invalid(flag, format!("'{p}' is not a number")))?;
            if v.is_finite() {
                Ok(v)
            } else {
                Err(Error::non_finite(format!("{flag} value '{p}'")))
            }
        })
        .collect()
}

/// Parse a size `HxW` of two positive integers; `flag` names the argument
/// in the error.
pub fn parse_hw(flag: &str, s: &str) -> Result<(usize, usize)> {
    s.split_once('x')
        .and_then(|(h, w)| Some((h.parse().ok()?, w.parse().ok()?)))
        .filter(|&(h, w): &(usize, usize)| h > 0 && w > 0)
        .ok_or_else(|| Error::invalid(flag, format!("'{s}' (expected HxW)")))
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn numbers() {
        assert_eq!(
            parse_numbers("--K", "1, 2,3.5,-4", 4).unwrap(),
            vec![1.0, 2.0, 3.5, -4.0]
        );
        assert!(parse_numbers("--K", "1,2,3", 4)
            .unwrap_err()
            .to_string()
            .contains("--K"));
        assert!(parse_numbers("--K", "1,nan,3,4", 4).is_err());
        assert!(parse_numbers("--K", "1,inf,3,4", 4).is_err());
        assert!(parse_numbers("--K", "1,x,3,4", 4).is_err());
    }
}
