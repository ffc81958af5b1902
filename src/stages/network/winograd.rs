//! Winograd convolution for the 3x3 / stride 1 / pad 1 layers (SPEC 3,
//! opt-in: [`Conv3x3`]): Lavin & Gray's minimal filtering `F(m x m, 3 x 3)`,
//! `Y = A^T [ (G g G^T) (.) (B^T d B) ] A` per `m x m` output tile, with
//! the element-wise products summed over input channels as `(m + 2)^2`
//! GEMMs on faer. `F(2x2, 3x3)` needs 16 multiplies per 4 outputs and
//! channel pair (direct: 36), `F(4x4, 3x3)` 36 per 16 (direct: 144).
//!
//! Numerics: a different summation (and rounding) from the direct
//! convolution, so an opt-in: the default [`Conv3x3::Direct`] stays the
//! reference path whose bits the committed dumps hold. The weight
//! transform `G g G^T` is computed in f64 from the folded weights and
//! rounded once to `T`; the input and output transforms have small
//! integer coefficients and run in `T`. The error against the f64 direct
//! forward is measured by `tests/it/network_winograd.rs` and reported in
//! docs/performance.md.
//!
//! Determinism (SPEC 0): every output is the same fixed sequence of
//! operations for any thread count and batch: the tile blocks depend only
//! on the layer shape, each transform is element-wise in a fixed order,
//! and each GEMM is a sequential faer call (whose reduction order does not
//! depend on the thread count) into its own block.

use super::conv::finish_row;
use super::gemm::{gemm_raw, SharedOut};
use super::pool;
use crate::Real;
use rayon::prelude::*;

/// How the 3x3 / stride 1 / pad 1 convolutions are computed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Conv3x3 {
    /// im2col + GEMM, the reference (the committed dumps' bits).
    #[default]
    Direct,
    /// Winograd `F(2x2, 3x3)`.
    Winograd2,
    /// Winograd `F(4x4, 3x3)`.
    Winograd4,
    /// Winograd chosen per layer from its output size (shape only):
    /// `F(4x4, 3x3)` when the output has at least [`WINOGRAD4_MIN_SIDE`]
    /// rows and columns and at least [`WINOGRAD_MIN_TILES`] 4x4 tiles,
    /// else `F(2x2, 3x3)` (few 4x4 tiles make small GEMMs and, on a side
    /// that is not a multiple of 4, padded tiles) when that makes at least
    /// [`WINOGRAD_MIN_TILES`] tiles, else the direct convolution.
    Winograd,
}

/// Least output side for which [`Conv3x3::Winograd`] takes `F(4x4, 3x3)`.
/// Measured per layer (docs/performance.md): on ResNet-50's 8 x 10 layer4
/// output `F(4x4)` takes twice as long as `F(2x2)`, on 15 x 20 they are
/// level, from 20 x 20 up `F(4x4)` is as fast or faster on a 2-core EPYC
/// (on a 2-core Xeon layer4's 20 x 20 takes twice as long in `F(4x4)`:
/// [`WINOGRAD_MIN_TILES`] decides there).
pub const WINOGRAD4_MIN_SIDE: usize = 16;

/// Least number of tiles for which [`Conv3x3::Winograd`] takes `F(4x4)`,
/// and then `F(2x2)`. Each transformed weight is used once per tile,
/// against once per output pixel by the direct convolution, so with few
/// tiles a layer streams more weight bytes (16 / 9 as many for `F(2x2)`,
/// 36 / 9 for `F(4x4)`) with a quarter (a sixteenth) of the reuse.
/// Measured (docs/performance.md), ResNet-50's layer4, 1 thread: at
/// 240x320 (8 x 10, 20 `F(2x2)` tiles) 23-26 ms in `F(2x2)` against 11 ms
/// direct on a 2-core Xeon (AVX-512) VM, where its weights do not stay in
/// cache (8.3 against 10.4 ms on a 2-core EPYC); at 640x640 (20 x 20, 25
/// `F(4x4)` tiles) 74-75 ms in `F(4x4)`, 36-39 in `F(2x2)`, 47 direct on
/// the Xeon (26.4 and 25.9 in `F(4x4)` and `F(2x2)` on the EPYC).
pub const WINOGRAD_MIN_TILES: usize = 64;

impl Conv3x3 {
    /// Parse `direct`, `winograd2`, `winograd4` or `winograd`.
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "direct" => Some(Conv3x3::Direct),
            "winograd" => Some(Conv3x3::Winograd),
            "winograd2" => Some(Conv3x3::Winograd2),
            "winograd4" => Some(Conv3x3::Winograd4),
            _ => None,
        }
    }

    /// The output tile side `m` of the `F(m x m, 3 x 3)` that computes an
    /// `ho x wo` output, or `None` for the direct convolution.
    pub fn tile(self, ho: usize, wo: usize) -> Option<usize> {
        match self {
            Conv3x3::Direct => None,
            Conv3x3::Winograd2 => Some(2),
            Conv3x3::Winograd4 => Some(4),
            Conv3x3::Winograd
                if ho.min(wo) >= WINOGRAD4_MIN_SIDE
                    && ho.div_ceil(4) * wo.div_ceil(4) >= WINOGRAD_MIN_TILES =>
            {
                Some(4)
            }
            Conv3x3::Winograd if ho.div_ceil(2) * wo.div_ceil(2) >= WINOGRAD_MIN_TILES => Some(2),
            Conv3x3::Winograd => None,
        }
    }
}

/// Target number of elements of one block's transformed input (per
/// block: `(m + 2)^2 x cin x tiles`), about 1 MiB in f32.
pub const BLOCK_LIMIT: usize = 1 << 18;

/// Least number of tiles of a block (unless the layer has fewer).
pub const MIN_BLOCK_TILES: usize = 256;

/// The transform matrices of `F(m x m, 3 x 3)` with `n = m + 2`.
struct Transform<const M: usize, const N: usize> {
    /// `B^T`, `n x n`.
    bt: [[f64; N]; N],
    /// `A^T`, `m x n`.
    at: [[f64; N]; M],
    /// `G`, `n x 3`.
    g: [[f64; 3]; N],
}

const F2: Transform<2, 4> = Transform {
    bt: [
        [1.0, 0.0, -1.0, 0.0],
        [0.0, 1.0, 1.0, 0.0],
        [0.0, -1.0, 1.0, 0.0],
        [0.0, 1.0, 0.0, -1.0],
    ],
    at: [[1.0, 1.0, 1.0, 0.0], [0.0, 1.0, -1.0, -1.0]],
    g: [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ],
};

const F4: Transform<4, 6> = Transform {
    bt: [
        [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
        [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
        [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
        [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
        [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
        [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
    ],
    at: [
        [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
        [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
        [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
        [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
    ],
    g: [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
        [0.0, 0.0, 1.0],
    ],
};

/// `dst[x] = sum_k c[k] src(k)[x]` over the non-zero `c[k]`, in index
/// order, for every `x`: `((c0 s0 + c1 s1) + c2 s2) + ..`, one fused pass
/// over `dst`. A `+-1` coefficient multiplies exactly, so this is the
/// same value as the adds and subtracts written out.
#[inline(always)]
fn combine<'a, T: Real + 'a>(c: &[f64], src: impl Fn(usize) -> &'a [T], dst: &mut [T]) {
    let n = dst.len();
    let mut cs = [T::zero(); 8];
    let mut ss: [&[T]; 8] = [&[]; 8];
    let mut m = 0;
    for (k, &ck) in c.iter().enumerate() {
        if ck != 0.0 {
            cs[m] = T::from_f64(ck);
            ss[m] = &src(k)[..n];
            m += 1;
        }
    }
    match m {
        0 => dst.fill(T::zero()),
        1 => {
            let (c0, s0) = (cs[0], ss[0]);
            for x in 0..n {
                dst[x] = s0[x] * c0;
            }
        }
        2 => {
            let (c0, c1, s0, s1) = (cs[0], cs[1], ss[0], ss[1]);
            for x in 0..n {
                dst[x] = s0[x] * c0 + s1[x] * c1;
            }
        }
        3 => {
            let (c0, c1, c2) = (cs[0], cs[1], cs[2]);
            let (s0, s1, s2) = (ss[0], ss[1], ss[2]);
            for x in 0..n {
                dst[x] = s0[x] * c0 + s1[x] * c1 + s2[x] * c2;
            }
        }
        4 => {
            let (c0, c1, c2, c3) = (cs[0], cs[1], cs[2], cs[3]);
            let (s0, s1, s2, s3) = (ss[0], ss[1], ss[2], ss[3]);
            for x in 0..n {
                dst[x] = s0[x] * c0 + s1[x] * c1 + s2[x] * c2 + s3[x] * c3;
            }
        }
        _ => {
            let (c0, c1, c2, c3) = (cs[0], cs[1], cs[2], cs[3]);
            let (s0, s1, s2, s3) = (ss[0], ss[1], ss[2], ss[3]);
            for x in 0..n {
                dst[x] = s0[x] * c0 + s1[x] * c1 + s2[x] * c2 + s3[x] * c3;
            }
            for k in 4..m {
                let (ck, sk) = (cs[k], ss[k]);
                for x in 0..n {
                    dst[x] += sk[x] * ck;
                }
            }
        }
    }
}

/// The transformed weights of one 3x3 convolution.
#[derive(Debug, Clone)]
pub struct Winograd<T> {
    /// Output tile side `m` (2 or 4).
    m: usize,
    /// `(m + 2)^2 x cout x cin`, row-major: `U_xi = (G g G^T)_xi`.
    u: Vec<T>,
}

impl<T: Real> Winograd<T> {
    /// Transform the folded `cout x cin x 3 x 3` weights for tile side `m`
    /// (2 or 4): `G g G^T` in f64, rounded once to `T`.
    pub fn new(m: usize, cin: usize, cout: usize, w: &[T]) -> Self {
        match m {
            2 => Self::build(&F2, cin, cout, w),
            4 => Self::build(&F4, cin, cout, w),
            _ => panic!("Winograd tile side must be 2 or 4, got {m}"),
        }
    }

    fn build<const M: usize, const N: usize>(
        t: &Transform<M, N>,
        cin: usize,
        cout: usize,
        w: &[T],
    ) -> Self {
        assert_eq!(w.len(), cout * cin * 9);
        let mut u = vec![T::zero(); N * N * cout * cin];
        for co in 0..cout {
            for ci in 0..cin {
                let g = &w[(co * cin + ci) * 9..(co * cin + ci + 1) * 9];
                // tmp = G g (N x 3), then U = tmp G^T (N x N).
                let mut tmp = [[0f64; 3]; N];
                for (i, row) in tmp.iter_mut().enumerate() {
                    for (j, v) in row.iter_mut().enumerate() {
                        *v = (0..3).map(|k| t.g[i][k] * g[k * 3 + j].to_f64()).sum();
                    }
                }
                for i in 0..N {
                    for j in 0..N {
                        let v: f64 = (0..3).map(|k| tmp[i][k] * t.g[j][k]).sum();
                        u[((i * N + j) * cout + co) * cin + ci] = T::from_f64(v);
                    }
                }
            }
        }
        Winograd { m: M, u }
    }

    /// `relu?(conv3x3(x) + b (+ residual))` for one sample `x`
    /// (`cin x h x w`, stride 1, pad 1): `cout x h x w`.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        cin: usize,
        cout: usize,
        bias: &[T],
        x: &[T],
        h: usize,
        w: usize,
        residual: Option<&[T]>,
        relu: bool,
    ) -> Vec<T> {
        let p = Plan {
            cin,
            cout,
            h,
            w,
            bias,
            u: &self.u,
            residual,
            relu,
        };
        match self.m {
            2 => p.run(&F2, x),
            _ => p.run(&F4, x),
        }
    }
}

/// One Winograd convolution call.
struct Plan<'a, T> {
    cin: usize,
    cout: usize,
    h: usize,
    w: usize,
    bias: &'a [T],
    u: &'a [T],
    residual: Option<&'a [T]>,
    relu: bool,
}

impl<T: Real> Plan<'_, T> {
    fn run<const M: usize, const N: usize>(&self, t: &Transform<M, N>, x: &[T]) -> Vec<T> {
        let (h, w, cin, cout) = (self.h, self.w, self.cin, self.cout);
        let th = h.div_ceil(M);
        let tw = w.div_ceil(M);
        // Blocks of whole tile rows: about BLOCK_LIMIT transformed inputs
        // but at least MIN_BLOCK_TILES tiles (so each GEMM stays large),
        // balanced; boundaries depend on the layer shape only.
        let rows = (BLOCK_LIMIT / (N * N * cin * tw))
            .max(MIN_BLOCK_TILES.div_ceil(tw))
            .clamp(1, th);
        let rows_per_block = th.div_ceil(th.div_ceil(rows));
        let nblocks = th.div_ceil(rows_per_block);
        let len = cout * h * w;
        let mut out: Vec<T> = pool::take(len);
        let optr = SharedOut(out.as_mut_ptr());
        (0..nblocks).into_par_iter().for_each(|b| {
            let r0 = b * rows_per_block;
            let r1 = (r0 + rows_per_block).min(th);
            self.block(t, x, tw, r0, r1, optr);
        });
        // SAFETY: the blocks cover every tile row, and each block writes
        // every output element of its rows (`block`).
        unsafe { out.set_len(len) };
        out
    }

    /// Tile rows `r0..r1`: input transform, `N^2` GEMMs, output transform
    /// into output rows `r0*M .. min(r1*M, h)`.
    fn block<const M: usize, const N: usize>(
        &self,
        t: &Transform<M, N>,
        x: &[T],
        tw: usize,
        r0: usize,
        r1: usize,
        optr: SharedOut<T>,
    ) {
        let (h, w, cin, cout) = (self.h, self.w, self.cin, self.cout);
        let nb = (r1 - r0) * tw;
        // Padded row length: a zero column on the left, zeros after the
        // image up to whole tiles plus one (tw + 1 groups of M columns).
        let wp = (tw + 1) * M;
        let nty = r1 - r0;
        // Padded input rows r0*M - 1 .. (r1 + 1)*M - 1, phase-major: row
        // q*M + p of the block is row q of phase p (nty + 1 rows each), so
        // that padded row tyl*M + k is row tyl + k / M of phase k % M.
        let prow = (nty + 1) * wp;
        // Columns likewise: column tx*M + l of a row is element tx + l / M of
        // its phase l % M (tw + 1 per row).
        let q = tw + 1;
        let lh = nty * q;
        let mut v = pool::scratch::<T>(N * N * cin * nb);
        {
            let vptr = SharedOut(v.as_mut_ptr());
            (0..cin).into_par_iter().for_each_init(
                || vec![T::zero(); M * prow + nty * wp + M * lh + lh],
                |buf, ci| {
                    let src = &x[ci * h * w..(ci + 1) * h * w];
                    let (pl, rest) = buf.split_at_mut(M * prow);
                    let (tr, rest) = rest.split_at_mut(nty * wp);
                    let (ph, bh) = rest.split_at_mut(M * lh);
                    for r in 0..(nty + 1) * M {
                        let row = &mut pl[(r % M) * prow + (r / M) * wp..][..wp];
                        let iy = (r0 * M + r) as isize - 1;
                        if iy < 0 || iy >= h as isize {
                            row.fill(T::zero());
                        } else {
                            let s = &src[iy as usize * w..(iy as usize + 1) * w];
                            row[0] = T::zero();
                            row[1..=w].copy_from_slice(s);
                            row[w + 1..].fill(T::zero());
                        }
                    }
                    let pl = &*pl;
                    for i in 0..N {
                        // Down the columns, the nty kept rows at once:
                        // tr[tyl][x] = sum_k BT[i][k] padded[tyl*M + k][x].
                        combine(
                            &t.bt[i],
                            |k| &pl[(k % M) * prow + (k / M) * wp..][..nty * wp],
                            tr,
                        );
                        // Column phases: ph[p][tyl][g] = tr[tyl][g*M + p].
                        for (tyl, row) in tr.chunks_exact(wp).enumerate() {
                            for (g, c) in row.chunks_exact(M).enumerate() {
                                for (p, &val) in c.iter().enumerate() {
                                    ph[p * lh + tyl * q + g] = val;
                                }
                            }
                        }
                        let ph = &*ph;
                        for j in 0..N {
                            // Along the rows, every tile of the block at once
                            // (the last element of each row of q is unused):
                            // bh[tyl][tx] = sum_l BT[j][l] tr[tyl][tx*M + l].
                            let n = lh - 1;
                            combine(&t.bt[j], |l| &ph[(l % M) * lh + l / M..][..n], &mut bh[..n]);
                            let off = ((i * N + j) * cin + ci) * nb;
                            // SAFETY: elements (xi, ci, 0..nb) of V, written by
                            // this task only (its channel ci); V holds
                            // initialised (stale) values.
                            let dst = unsafe { std::slice::from_raw_parts_mut(vptr.at(off), nb) };
                            for (tyl, d) in dst.chunks_exact_mut(tw).enumerate() {
                                d.copy_from_slice(&bh[tyl * q..tyl * q + tw]);
                            }
                        }
                    }
                },
            );
        }
        // M_xi = U_xi V_xi, N^2 independent GEMMs.
        // Uninitialised storage: the Replace GEMMs write every element
        // (the same bits as accumulating onto zeros, see super::gemm).
        let mut mm = pool::take::<T>(N * N * cout * nb);
        {
            let mptr = SharedOut(mm.as_mut_ptr());
            let v = &v;
            (0..N * N).into_par_iter().for_each(|xi| {
                // SAFETY: the xi-th `cout x nb` block of `mm`, written by this
                // task only.
                unsafe {
                    gemm_raw(
                        cout,
                        nb,
                        cin,
                        &self.u[xi * cout * cin..(xi + 1) * cout * cin],
                        cin,
                        &v[xi * cin * nb..(xi + 1) * cin * nb],
                        nb,
                        mptr.at(xi * cout * nb),
                        nb,
                        faer::Accum::Replace,
                        faer::Par::Seq,
                    )
                }
            });
            // SAFETY: the N^2 blocks of cout x nb cover `mm`.
            unsafe { mm.set_len(N * N * cout * nb) };
        }
        pool::give(v);
        // Output transform, bias, residual, ReLU.
        let mmr = &mm;
        (0..cout).into_par_iter().for_each_init(
            || vec![T::zero(); (N * M + M * M) * nb + tw * M],
            |buf, co| {
                let bias = self.bias[co];
                let (s, rest) = buf.split_at_mut(N * M * nb);
                let (ya, yrow) = rest.split_at_mut(M * M * nb);
                for i in 0..N {
                    for a in 0..M {
                        // s[i][a] = sum_j AT[a][j] M[i*N+j][co], all tiles.
                        combine(
                            &t.at[a],
                            |j| {
                                let o = ((i * N + j) * cout + co) * nb;
                                &mmr[o..o + nb]
                            },
                            &mut s[(i * M + a) * nb..(i * M + a + 1) * nb],
                        );
                    }
                }
                let s = &*s;
                for bb in 0..M {
                    for a in 0..M {
                        // ya[bb][a] = sum_i AT[bb][i] s[i][a]: output
                        // (ty * M + bb, tx * M + a) of every tile.
                        combine(
                            &t.at[bb],
                            |i| &s[(i * M + a) * nb..(i * M + a + 1) * nb],
                            &mut ya[(bb * M + a) * nb..(bb * M + a + 1) * nb],
                        );
                    }
                }
                for tyl in 0..(r1 - r0) {
                    for bb in 0..M {
                        let oy = (r0 + tyl) * M + bb;
                        if oy >= h {
                            break;
                        }
                        for (tx, chunk) in yrow.chunks_exact_mut(M).enumerate() {
                            for (a, d) in chunk.iter_mut().enumerate() {
                                *d = ya[(bb * M + a) * nb + tyl * tw + tx];
                            }
                        }
                        let orow = co * h * w + oy * w;
                        for (ox, &y) in yrow[..w].iter().enumerate() {
                            // SAFETY: output (co, oy, ox), written by this task
                            // only (channel co of this block's rows).
                            unsafe { optr.at(orow + ox).write(y + bias) };
                        }
                        // SAFETY: the row's w elements were just written, by
                        // this task only.
                        let row = unsafe { std::slice::from_raw_parts_mut(optr.at(orow), w) };
                        let res = self.residual.map(|r| &r[orow..orow + w]);
                        finish_row(row, res, self.relu);
                    }
                }
            },
        );
        pool::give(mm);
    }
}

#[cfg(test)]
mod tests {
    use super::super::conv::ConvBn;
    use super::*;

    /// The per-layer choice of `Winograd` on ResNet-50's 3x3 outputs at
    /// 240x320 (60x80, 30x40, 15x20, 8x10), 200x300 (50x75, 25x38, 13x19,
    /// 7x10) and 640x640 (160, 80, 40, 20).
    #[test]
    fn per_layer_choice_of_winograd() {
        let t = |h, w| Conv3x3::Winograd.tile(h, w);
        assert_eq!(
            [t(60, 80), t(30, 40), t(15, 20), t(8, 10)],
            [Some(4), Some(4), Some(2), None]
        );
        assert_eq!(
            [t(50, 75), t(25, 38), t(13, 19), t(7, 10)],
            [Some(4), Some(4), Some(2), None]
        );
        assert_eq!(
            [t(160, 160), t(80, 80), t(40, 40), t(20, 20)],
            [Some(4), Some(4), Some(4), Some(2)]
        );
        // The boundaries: 64 F(4x4) tiles, then 64 F(2x2) tiles.
        assert_eq!(
            [t(32, 32), t(29, 32), t(16, 64), t(16, 60)],
            [Some(4), Some(4), Some(4), Some(2)]
        );
        assert_eq!(
            [t(16, 15), t(15, 15), t(13, 20), t(14, 18)],
            [Some(2), Some(2), Some(2), None]
        );
        assert_eq!(Conv3x3::Winograd2.tile(8, 10), Some(2));
        assert_eq!(Conv3x3::Winograd4.tile(8, 10), Some(4));
        assert_eq!(Conv3x3::Direct.tile(60, 80), None);
    }

    /// Winograd against the direct convolution in f64, at sizes that are
    /// and are not multiples of the tile, with and without the residual
    /// and the ReLU, in one block and in several (the last two shapes: two
    /// blocks for F(2x2), several for F(4x4)).
    #[test]
    fn winograd_matches_direct_in_f64() {
        for &(cin, cout, h, w) in &[
            (3, 5, 7, 9),
            (4, 2, 1, 1),
            (2, 3, 2, 3),
            (5, 4, 8, 8),
            (1, 1, 5, 2),
            (8, 6, 13, 17),
            (64, 8, 40, 30),
            (64, 4, 48, 120),
        ] {
            let wts: Vec<f32> = (0..cout * cin * 9)
                .map(|i| ((i * 37 % 17) as f32) / 8.0 - 1.0)
                .collect();
            let g: Vec<f32> = (0..cout).map(|c| 0.5 + c as f32 * 0.1).collect();
            let bt: Vec<f32> = (0..cout).map(|c| c as f32 * 0.3 - 0.5).collect();
            let mean = vec![0.1f32; cout];
            let var = vec![0.9f32; cout];
            let direct = ConvBn::<f64>::fold(cin, cout, 3, 1, 1, &wts, &g, &bt, &mean, &var);
            let x: Vec<f64> = (0..cin * h * w)
                .map(|i| ((i * 13 % 7) as f64) - 3.0 + (i % 3) as f64 * 0.25)
                .collect();
            let res: Vec<f64> = (0..cout * h * w).map(|i| ((i % 5) as f64) - 2.0).collect();
            for (residual, relu) in [(None, false), (Some(res.as_slice()), true)] {
                let (want, _, _) = direct.forward(&x, h, w, residual, relu);
                for algo in [Conv3x3::Winograd2, Conv3x3::Winograd4, Conv3x3::Winograd] {
                    let mut c = direct.clone();
                    c.set_conv3x3(algo);
                    assert_eq!(c.conv3x3(), algo);
                    let (got, ho, wo) = c.forward(&x, h, w, residual, relu);
                    assert_eq!((ho, wo), (h, w));
                    assert_eq!(got.len(), want.len());
                    let scale = want.iter().fold(1f64, |m, v| m.max(v.abs()));
                    let worst = got
                        .iter()
                        .zip(&want)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0f64, f64::max);
                    assert!(
                        worst <= 1e-12 * scale,
                        "{algo:?} cin {cin} cout {cout} {h}x{w}: worst {worst:e} (scale {scale})"
                    );
                }
            }
        }
    }
}
