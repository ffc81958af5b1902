//! Layers of the network F with PyTorch semantics (SPEC 3): max-pool 3x3 /
//! stride 2 / pad 1, global average pool and linear layers. Convolutions
//! with folded BatchNorm are in [`super::conv`], the GEMM in
//! [`super::gemm`].
//!
//! Determinism (SPEC 0): every loop is parallel over outputs with a
//! sequential reduction; nothing depends on the batch.

pub use super::conv::{ConvBn, BN_EPS, IM2COL_LIMIT, IM2COL_MIN_COLS, MIN_TASKS, TILE_COLS};
pub use super::gemm::gemm;
use crate::Real;

/// Max-pool 3x3, stride 2, padding 1 over one sample (`c x h x w`):
/// padded positions never win (only in-bounds inputs are compared).
///
/// Each output is the fold `m = if v > m { v } else { m }` over its window
/// in row-major order, starting from the window's first element (so the
/// first of equal values wins, and a NaN there stays). The loops run one
/// (window row, window column) pair at a time over a whole output row, so
/// they vectorise; every output sees the same values in the same order as
/// a per-window scan.
pub fn maxpool3s2<T: Real>(x: &[T], c: usize, h: usize, w: usize) -> (Vec<T>, usize, usize) {
    let ho = (h + 2 - 3) / 2 + 1;
    let wo = (w + 2 - 3) / 2 + 1;
    // Outputs 1..wi have all three window columns 2 ox - 1 ..= 2 ox + 1
    // inside the row; output 0 and those from wi on are clipped.
    let wi = (w / 2).clamp(1, wo);
    let sel = |v: T, m: T| if v > m { v } else { m };
    let out = super::pool::rows(c, ho * wo, |ci, dst| {
        let src = &x[ci * h * w..(ci + 1) * h * w];
        let mut m = vec![T::zero(); wo];
        // One input row split into its even and odd columns.
        let (mut ev, mut od) = (vec![T::zero(); w.div_ceil(2)], vec![T::zero(); w / 2]);
        for oy in 0..ho {
            let y0 = (oy * 2).saturating_sub(1);
            let y1 = (oy * 2 + 2).min(h);
            let first = &src[y0 * w..(y0 + 1) * w];
            m[0] = first[0];
            for (ox, mo) in m.iter_mut().enumerate().skip(1) {
                *mo = first[ox * 2 - 1];
            }
            for yy in y0..y1 {
                let r = &src[yy * w..(yy + 1) * w];
                for &v in &r[..w.min(2)] {
                    m[0] = sel(v, m[0]);
                }
                for ((e, o), pair) in ev.iter_mut().zip(od.iter_mut()).zip(r.chunks_exact(2)) {
                    (*e, *o) = (pair[0], pair[1]);
                }
                if w % 2 == 1 {
                    ev[w / 2] = r[w - 1];
                }
                // Outputs 1..wi: columns 2 ox - 1, 2 ox, 2 ox + 1 in turn,
                // each a contiguous pass (odd[ox - 1], even[ox], odd[ox]).
                let mi = &mut m[1..wi];
                for (mo, &v) in mi.iter_mut().zip(&od) {
                    *mo = sel(v, *mo);
                }
                for (mo, &v) in mi.iter_mut().zip(&ev[1..]) {
                    *mo = sel(v, *mo);
                }
                for (mo, &v) in mi.iter_mut().zip(od.get(1..).unwrap_or(&[])) {
                    *mo = sel(v, *mo);
                }
                for (ox, mo) in m.iter_mut().enumerate().skip(wi) {
                    for &v in &r[ox * 2 - 1..(ox * 2 + 2).min(w)] {
                        *mo = sel(v, *mo);
                    }
                }
            }
            for (d, &v) in dst[oy * wo..(oy + 1) * wo].iter_mut().zip(&m) {
                d.write(v);
            }
        }
    });
    (out, ho, wo)
}

/// Global average over `h*w` of each channel: sequential sum in index
/// order, divided by `h*w`.
pub fn global_avg_pool<T: Real>(x: &[T], c: usize, hw: usize) -> Vec<T> {
    let n = T::from_usize(hw);
    (0..c)
        .map(|ci| {
            let mut s = T::zero();
            for &v in &x[ci * hw..(ci + 1) * hw] {
                s += v;
            }
            s / n
        })
        .collect()
}

/// A linear layer `y = W x + b` (`W` is `out x in`, row-major), computed
/// with explicit sequential loops (no threaded mat-vec, SPEC 0).
#[derive(Debug, Clone)]
pub struct Linear<T> {
    /// Input features.
    pub fin: usize,
    /// Output features.
    pub fout: usize,
    /// Weights `fout x fin`.
    pub w: Vec<T>,
    /// Bias `fout`.
    pub b: Vec<T>,
}

impl<T: Real> Linear<T> {
    /// From f32 checkpoint tensors.
    pub fn new(fin: usize, fout: usize, w: &[f32], b: &[f32]) -> Self {
        Linear {
            fin,
            fout,
            w: w.iter().map(|&v| T::from_f32(v)).collect(),
            b: b.iter().map(|&v| T::from_f32(v)).collect(),
        }
    }
    /// `y = W x + b`, sums in index order.
    pub fn forward(&self, x: &[T]) -> Vec<T> {
        (0..self.fout)
            .map(|o| {
                let row = &self.w[o * self.fin..(o + 1) * self.fin];
                let mut s = T::zero();
                for (&a, &b) in row.iter().zip(x) {
                    s += a * b;
                }
                s + self.b[o]
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn gemm_matches_naive_many_shapes() {
        for &(m, n, k) in &[
            (4, 768, 294),
            (4, 192, 36),
            (16, 192, 4),
            (4, 4, 4),
            (16, 12, 64),
            (64, 4800, 576),
            (128, 12, 1152),
            (9, 1, 128),
            (4, 3, 16),
        ] {
            let a: Vec<f32> = (0..m * k).map(|i| ((i * 7 % 13) as f32) - 6.0).collect();
            let b: Vec<f32> = (0..k * n).map(|i| ((i * 5 % 11) as f32) - 5.0).collect();
            let mut c = vec![0f32; m * n];
            eprintln!("{m} {n} {k}");
            gemm(m, n, k, &a, k, &b, n, &mut c, n);
            for i in 0..m {
                for j in 0..n {
                    let mut s = 0f32;
                    for p in 0..k {
                        s += a[i * k + p] * b[p * n + j];
                    }
                    assert_eq!(s, c[i * n + j]);
                }
            }
        }
    }

    #[test]
    fn conv_matches_naive_for_kernels_strides_paddings() {
        for &(cin, cout, k, st, pd, h, w) in &[
            (3, 5, 7, 2, 3, 13, 10),
            (4, 3, 3, 1, 1, 7, 9),
            (4, 3, 3, 2, 1, 8, 5),
            (2, 2, 1, 2, 0, 7, 6),
            (2, 2, 1, 2, 0, 5, 7),
            (3, 2, 3, 2, 1, 9, 11),
            (2, 3, 7, 2, 3, 4, 3),
            (2, 3, 1, 1, 0, 4, 4),
            (1, 1, 5, 3, 2, 2, 11),
        ] {
            let wts: Vec<f32> = (0..cout * cin * k * k)
                .map(|i| ((i * 37 % 17) as f32) / 8.0 - 1.0)
                .collect();
            let ones = vec![1.0f32; cout];
            let zeros = vec![0.0f32; cout];
            // var = 1 - eps makes the BN scale exactly 1 in f64 up to rounding.
            let conv =
                ConvBn::<f64>::fold(cin, cout, k, st, pd, &wts, &ones, &zeros, &zeros, &ones);
            let x: Vec<f64> = (0..cin * h * w)
                .map(|i| ((i * 13 % 7) as f64) - 3.0)
                .collect();
            let (y, ho, wo) = conv.forward(&x, h, w, None, false);
            let g = 1.0 / (1.0f64 + BN_EPS).sqrt();
            for co in 0..cout {
                for oy in 0..ho {
                    for ox in 0..wo {
                        let mut acc = 0.0f64;
                        for ci in 0..cin {
                            for ky in 0..k {
                                for kx in 0..k {
                                    let iy = (oy * st + ky) as isize - pd as isize;
                                    let ix = (ox * st + kx) as isize - pd as isize;
                                    if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w
                                    {
                                        acc += wts[((co * cin + ci) * k + ky) * k + kx] as f64
                                            * g
                                            * x[(ci * h + iy as usize) * w + ix as usize];
                                    }
                                }
                            }
                        }
                        let got = y[(co * ho + oy) * wo + ox];
                        assert!(
                            (got - acc).abs() < 1e-12,
                            "k{k} s{st} p{pd}: {got} vs {acc}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn maxpool_equals_window_scan_bitwise() {
        // The per-window row-major scan the vectorised loops must equal,
        // bit for bit, including which of +0.0 / -0.0 wins a tie.
        fn scan(x: &[f32], c: usize, h: usize, w: usize) -> Vec<f32> {
            let (ho, wo) = ((h - 1) / 2 + 1, (w - 1) / 2 + 1);
            let mut out = Vec::new();
            for ci in 0..c {
                let src = &x[ci * h * w..];
                for oy in 0..ho {
                    for ox in 0..wo {
                        let (y0, y1) = ((oy * 2).saturating_sub(1), (oy * 2 + 2).min(h));
                        let (x0, x1) = ((ox * 2).saturating_sub(1), (ox * 2 + 2).min(w));
                        let mut m = src[y0 * w + x0];
                        for yy in y0..y1 {
                            for &v in &src[yy * w + x0..yy * w + x1] {
                                m = if v > m { v } else { m };
                            }
                        }
                        out.push(m);
                    }
                }
            }
            out
        }
        let vals = [0.0f32, -0.0, 1.0, -1.0, 0.5, -2.0];
        for h in 1..10 {
            for w in 1..12 {
                let x: Vec<f32> = (0..3 * h * w)
                    .map(|i| vals[(i * 7 + i / 5) % vals.len()])
                    .collect();
                let (y, ho, wo) = maxpool3s2(&x, 3, h, w);
                let want = scan(&x, 3, h, w);
                assert_eq!(y.len(), 3 * ho * wo);
                let bits = |v: &[f32]| v.iter().map(|f| f.to_bits()).collect::<Vec<_>>();
                assert_eq!(bits(&y), bits(&want), "h {h} w {w}");
            }
        }
    }

    #[test]
    fn maxpool_padding_never_wins() {
        // All-negative input: a zero pad would win if it were compared.
        let x: Vec<f32> = (0..2 * 5 * 4).map(|i| -1.0 - i as f32).collect();
        let (y, ho, wo) = maxpool3s2(&x, 2, 5, 4);
        assert_eq!((ho, wo), (3, 2));
        assert!(y.iter().all(|&v| v < 0.0));
        assert_eq!(y[0], -1.0);
        // Channel 0, output (2, 1): window rows 3..5, cols 1..4; max at (3, 1).
        assert_eq!(y[5], -(1.0 + 13.0));
    }
}
