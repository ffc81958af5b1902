//! numpy's legacy `RandomState` (MT19937), bit-exact for the calls the
//! release makes (SPEC 2): `RandomState(seed)` seeding (`init_genrand`),
//! `permutation(n)` (Fisher-Yates driven by `random_interval`, i.e. masked
//! rejection sampling), `choice(n, k, replace=False)` (= `permutation(n)[:k]`)
//! and `choice(n, k)` with replacement (= `randint(0, n, k)`, masked
//! rejection on 32-bit draws for ranges below 2^32).
//!
//! Also the release's vertex padding of a mesh database
//! (`pad_stack_tensors(fill='select_random', deterministic=True)`) and the
//! crop point subset (`sample_points(2000, deterministic=True)`).

use crate::base::error::{Error, Result};
use crate::base::geometry::Vec3;
use crate::Real;

const N: usize = 624;
const M: usize = 397;

/// numpy's legacy `np.random.RandomState` generator (MT19937 core only).
#[derive(Clone)]
pub struct RandomState {
    mt: Box<[u32; N]>,
    pos: usize,
}

impl std::fmt::Debug for RandomState {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "RandomState {{ pos: {} }}", self.pos)
    }
}

impl RandomState {
    /// `np.random.RandomState(seed)` for an integer seed (`init_genrand`).
    pub fn new(seed: u32) -> Self {
        let mut mt = Box::new([0u32; N]);
        mt[0] = seed;
        for i in 1..N {
            mt[i] = 1812433253u32
                .wrapping_mul(mt[i - 1] ^ (mt[i - 1] >> 30))
                .wrapping_add(i as u32);
        }
        RandomState { mt, pos: N }
    }

    fn generate(&mut self) {
        const UPPER: u32 = 0x8000_0000;
        const LOWER: u32 = 0x7fff_ffff;
        const MATRIX_A: u32 = 0x9908_b0df;
        let mt = &mut self.mt;
        for i in 0..N {
            let y = (mt[i] & UPPER) | (mt[(i + 1) % N] & LOWER);
            let mut v = mt[(i + M) % N] ^ (y >> 1);
            if y & 1 != 0 {
                v ^= MATRIX_A;
            }
            mt[i] = v;
        }
        self.pos = 0;
    }

    /// Next raw 32-bit output (`genrand_int32`, tempered).
    pub fn next_u32(&mut self) -> u32 {
        if self.pos >= N {
            self.generate();
        }
        let mut y = self.mt[self.pos];
        self.pos += 1;
        y ^= y >> 11;
        y ^= (y << 7) & 0x9d2c_5680;
        y ^= (y << 15) & 0xefc6_0000;
        y ^ (y >> 18)
    }

    /// Next 64-bit output: two 32-bit draws, the first one high.
    pub fn next_u64(&mut self) -> u64 {
        let hi = self.next_u32() as u64;
        let lo = self.next_u32() as u64;
        (hi << 32) | lo
    }

    /// numpy's `random_interval(max)`: uniform in `[0, max]` by masked
    /// rejection (32-bit draws when `max < 2^32`).
    pub fn interval(&mut self, max: u64) -> u64 {
        if max == 0 {
            return 0;
        }
        let mut mask = max;
        for s in [1, 2, 4, 8, 16, 32] {
            mask |= mask >> s;
        }
        if max <= 0xffff_ffff {
            loop {
                let v = (self.next_u32() as u64) & mask;
                if v <= max {
                    return v;
                }
            }
        } else {
            loop {
                let v = self.next_u64() & mask;
                if v <= max {
                    return v;
                }
            }
        }
    }

    /// `permutation(n)`: `arange(n)` shuffled in place, `i` from `n-1` down
    /// to 1 swapping with `interval(i)`.
    pub fn permutation(&mut self, n: usize) -> Vec<usize> {
        let mut a: Vec<usize> = (0..n).collect();
        for i in (1..n).rev() {
            let j = self.interval(i as u64) as usize;
            a.swap(i, j);
        }
        a
    }

    /// `choice(n, k, replace=False)` = `permutation(n)[:k]`.
    /// Errors when `k > n` or `n == 0`.
    pub fn choice_without_replacement(&mut self, n: usize, k: usize) -> Result<Vec<usize>> {
        if n == 0 {
            return Err(Error::invalid("choice: population", "n must be > 0"));
        }
        if k > n {
            return Err(Error::invalid(
                "choice: size",
                format!("cannot take {k} without replacement from {n}"),
            ));
        }
        let mut p = self.permutation(n);
        p.truncate(k);
        Ok(p)
    }

    /// `randint(0, n, size=k)` with the legacy int64 path (masked rejection;
    /// ranges below 2^32 use one 32-bit draw per attempt). Errors when `n == 0`.
    pub fn randint(&mut self, n: u64, k: usize) -> Result<Vec<u64>> {
        if n == 0 {
            return Err(Error::invalid("randint: high", "high must be > low = 0"));
        }
        let rng = n - 1;
        Ok((0..k).map(|_| self.bounded(rng)).collect())
    }

    fn bounded(&mut self, rng: u64) -> u64 {
        if rng == 0 {
            return 0;
        }
        if rng <= 0xffff_ffff {
            if rng == 0xffff_ffff {
                return self.next_u32() as u64;
            }
            let mut mask = rng as u32;
            for s in [1, 2, 4, 8, 16] {
                mask |= mask >> s;
            }
            loop {
                let v = self.next_u32() & mask;
                if v as u64 <= rng {
                    return v as u64;
                }
            }
        } else if rng == u64::MAX {
            self.next_u64()
        } else {
            let mut mask = rng;
            for s in [1, 2, 4, 8, 16, 32] {
                mask |= mask >> s;
            }
            loop {
                let v = self.next_u64() & mask;
                if v <= rng {
                    return v;
                }
            }
        }
    }

    /// `choice(n, k)` with replacement (= `randint(0, n, k)`) as indices.
    pub fn choice_with_replacement(&mut self, n: usize, k: usize) -> Result<Vec<usize>> {
        Ok(self
            .randint(n as u64, k)?
            .into_iter()
            .map(|v| v as usize)
            .collect())
    }
}

/// The release's database padding (SPEC 2): meshes in database order share
/// ONE `RandomState(0)`; each mesh with fewer than `max(sizes)` vertices gets
/// `choice(arange(n_i), max - n_i)` (with replacement) duplicate ids appended.
/// Returns, per mesh, the vertex ids of its padded array
/// (`0..n_i` followed by the duplicates). Errors on an empty list or a mesh
/// with zero vertices.
pub fn release_padding_ids(sizes: &[usize]) -> Result<Vec<Vec<usize>>> {
    let nmax = *sizes
        .iter()
        .max()
        .ok_or_else(|| Error::invalid("padding: meshes", "empty database"))?;
    let mut rs = RandomState::new(0);
    let mut out = Vec::with_capacity(sizes.len());
    for (i, &n) in sizes.iter().enumerate() {
        if n == 0 {
            return Err(Error::invalid(
                "padding: mesh",
                format!("mesh {i} has no vertices"),
            ));
        }
        let mut ids: Vec<usize> = (0..n).collect();
        if nmax > n {
            ids.extend(rs.choice_with_replacement(n, nmax - n)?);
        }
        out.push(ids);
    }
    Ok(out)
}

/// Vertex ids of the release crop subset (SPEC 2) for a single-mesh
/// database (or the first mesh needing padding): pad `0..n_vertices` to
/// `n_pad` with `RandomState(0).choice(arange(n_vertices), n_pad - n_vertices)`,
/// then take `RandomState(0).choice(n_pad, k, replace=False)` (a fresh
/// generator, as `sample_points(deterministic=True)` does).
pub fn release_subset_ids(n_vertices: usize, n_pad: usize, k: usize) -> Result<Vec<usize>> {
    if n_vertices == 0 {
        return Err(Error::invalid("point subset: points", "empty point set"));
    }
    if n_pad < n_vertices {
        return Err(Error::invalid(
            "point subset: n_pad",
            format!("n_pad {n_pad} < vertex count {n_vertices}"),
        ));
    }
    let mut ids: Vec<usize> = (0..n_vertices).collect();
    if n_pad > n_vertices {
        ids.extend(RandomState::new(0).choice_with_replacement(n_vertices, n_pad - n_vertices)?);
    }
    let sel = RandomState::new(0).choice_without_replacement(n_pad, k)?;
    Ok(sel.into_iter().map(|i| ids[i]).collect())
}

/// Subset ids from an already padded array of `n_pad` points:
/// `RandomState(0).choice(n_pad, k, replace=False)`.
pub fn release_choice_ids(n_pad: usize, k: usize) -> Result<Vec<usize>> {
    RandomState::new(0).choice_without_replacement(n_pad, k)
}

/// The release crop points (SPEC 2) of a mesh: [`release_subset_ids`]
/// applied to `points`. Errors on empty or non-finite points, `n_pad <
/// points.len()` or `k > n_pad`.
pub fn release_point_subset<T: Real>(
    points: &[Vec3<T>],
    n_pad: usize,
    k: usize,
) -> Result<Vec<Vec3<T>>> {
    crate::base::geometry::check_points("release_point_subset: points", points)?;
    let ids = release_subset_ids(points.len(), n_pad, k)?;
    Ok(ids.into_iter().map(|i| points[i]).collect())
}

/// Pick points by id (e.g. with [`release_padding_ids`] then
/// [`release_choice_ids`] for a multi-mesh database).
pub fn gather_points<T: Real>(points: &[Vec3<T>], ids: &[usize]) -> Result<Vec<Vec3<T>>> {
    ids.iter()
        .map(|&i| {
            points.get(i).copied().ok_or_else(|| {
                Error::invalid(
                    "gather_points: id",
                    format!("{i} out of range {}", points.len()),
                )
            })
        })
        .collect()
}
