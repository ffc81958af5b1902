//! The shard rule, one function for the whole crate: sample (or scene) `i`
//! of a list belongs to shard `K/N` (0-based) when `i mod N == K`. Used by
//! the evaluation, [`crate::eval::datasets::Dataset::shard`] and `synth`.

use crate::{Error, Result};

/// Check `K/N` (`N > 0`, `K < N`); `what` names the option in the error.
pub fn check_shard(what: &str, k: usize, n: usize) -> Result<()> {
    if n == 0 || k >= n {
        return Err(Error::invalid(
            what,
            format!("{k}/{n}: need N > 0 and 0 <= K < N"),
        ));
    }
    Ok(())
}

/// Indices `0..len` in shard `k/n` (all of them for `None`), in order.
pub fn shard_indices(len: usize, shard: Option<(usize, usize)>) -> Result<Vec<usize>> {
    match shard {
        None => Ok((0..len).collect()),
        Some((k, n)) => {
            check_shard("--shard", k, n)?;
            Ok((0..len).filter(|i| i % n == k).collect())
        }
    }
}

/// Parse `K/N` (0-based shard `K` of `N`).
pub fn parse_shard(s: &str) -> Result<(usize, usize)> {
    let bad = || Error::invalid("--shard", format!("'{s}': expected K/N with 0 <= K < N"));
    let (a, b) = s.split_once('/').ok_or_else(bad)?;
    let k: usize = a.trim().parse().map_err(|_| bad())?;
    let n: usize = b.trim().parse().map_err(|_| bad())?;
    if n == 0 || k >= n {
        return Err(bad());
    }
    Ok((k, n))
}
