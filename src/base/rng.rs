//! Counter-based and sequential pseudo-random numbers that a port
//! reproduces exactly (docs/spec.md 3 for the weight generator, 8 for the
//! synthetic data): SplitMix64 (Steele, Lea, Flood 2014) and FNV-1a.

/// The SplitMix64 increment (the golden-ratio constant).
pub const GOLDEN_GAMMA: u64 = 0x9E37_79B9_7F4A_7C15;

/// The SplitMix64 output finaliser (xor-shift-multiply), without the
/// increment.
pub fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// One step of the splitmix64 mixer: `mix64(x + GOLDEN_GAMMA)` (wrapping).
pub fn splitmix64(x: u64) -> u64 {
    mix64(x.wrapping_add(GOLDEN_GAMMA))
}

/// 64-bit FNV-1a hash of `bytes`.
pub fn fnv1a64(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= b as u64;
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

/// The SplitMix64 generator: `state += GOLDEN_GAMMA`, output
/// `mix64(state)`; `uniform = (u64 >> 11) 2^-53`; normals by Box-Muller
/// with libm (`sqrt(-2 ln u1) cos(2 pi u2)`, one value per two uniforms);
/// integers in `[lo, hi)` by the high 64 bits of `u64 * (hi - lo)`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct SplitMix64 {
    state: u64,
}

impl SplitMix64 {
    /// Generator seeded with `seed`.
    pub fn new(seed: u64) -> Self {
        SplitMix64 { state: seed }
    }

    /// Stream `i` of `seed`: the generator seeded with output `i`
    /// (0-based) of `SplitMix64::new(seed)`, i.e. with
    /// `splitmix64(seed + i GOLDEN_GAMMA)`. Seeding streams `seed + i
    /// GOLDEN_GAMMA` directly would put them on the generator's own state
    /// lattice: stream `i` would be stream `i + 1` one draw later, and a
    /// scene that redraws once would repeat scene `i + draws per attempt`.
    pub fn stream(seed: u64, i: u64) -> Self {
        SplitMix64::new(splitmix64(seed.wrapping_add(i.wrapping_mul(GOLDEN_GAMMA))))
    }

    /// Next 64 random bits.
    pub fn next_u64(&mut self) -> u64 {
        self.state = self.state.wrapping_add(GOLDEN_GAMMA);
        mix64(self.state)
    }

    /// Uniform in `[0, 1)` (53 random bits).
    pub fn uniform(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64)
    }

    /// Uniform in `[a, b)`: `a + (b - a) u`.
    pub fn uniform_range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.uniform()
    }

    /// Standard normal (Box-Muller, cosine branch).
    pub fn normal(&mut self) -> f64 {
        let u1 = 1.0 - self.uniform(); // (0, 1]
        let u2 = self.uniform();
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)
    }

    /// Integer uniform in `[lo, hi)`; `lo` when `hi <= lo`.
    pub fn int_range(&mut self, lo: i64, hi: i64) -> i64 {
        if hi <= lo {
            return lo;
        }
        let n = (hi - lo) as u64;
        lo + ((self.next_u64() as u128 * n as u128) >> 64) as i64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splitmix_reference_values() {
        // Vigna's public-domain C code, seeded with 0: first outputs.
        let mut g = SplitMix64::new(0);
        assert_eq!(g.next_u64(), 0xe220_a839_7b1d_cdaf);
        assert_eq!(splitmix64(0), 0xe220_a839_7b1d_cdaf);
    }

    #[test]
    fn streams_are_seeded_off_the_lattice() {
        // Reference values from the algorithm written out in Python
        // integers: stream(0, 0)'s first output, stream(1000, 3)'s first two.
        assert_eq!(SplitMix64::stream(0, 0).next_u64(), 0xa706_dd2f_4d19_7e6f);
        let mut g = SplitMix64::stream(1000, 3);
        assert_eq!(
            [g.next_u64(), g.next_u64()],
            [0x39d2_3f7b_cc69_b4de, 0x400e_0fa8_6e2e_c3c0]
        );
        // No two of 300 streams share any of their first 64 outputs (with
        // `SplitMix64::new(seed + i GOLDEN_GAMMA)` stream i + 1 would be
        // stream i one draw later).
        let mut seen = std::collections::HashSet::new();
        for i in 0..300 {
            let mut g = SplitMix64::stream(1000, i);
            for _ in 0..64 {
                assert!(
                    seen.insert(g.next_u64()),
                    "stream {i} repeats an earlier output"
                );
            }
        }
        let mut lattice = std::collections::HashSet::new();
        let repeats = (0..300u64)
            .flat_map(|i| {
                let mut g = SplitMix64::new(1000u64.wrapping_add(i.wrapping_mul(GOLDEN_GAMMA)));
                (0..64).map(move |_| g.next_u64())
            })
            .filter(|v| !lattice.insert(*v))
            .count();
        assert!(
            repeats > 0,
            "the lattice seeding the test guards against does overlap"
        );
    }
}
