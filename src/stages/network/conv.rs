//! Convolution with BatchNorm folded in (SPEC 3): conv2d (PyTorch
//! semantics) followed by an eval-mode BatchNorm (eps 1e-5), folded into the
//! weights and a bias, with the residual add and ReLU fused.
//!
//! Layout: one sample at a time, channels-first (`C x H x W`, row-major).
//! A convolution is the GEMM `out[Cout, Ho*Wo] = W[Cout, Cin*k*k] *
//! cols[Cin*k*k, Ho*Wo]` on faer: a 1x1 stride-1 conv uses the input itself
//! as `cols` (no copy), a 1x1 stride-2 conv a subsampled copy, other convs
//! an im2col built in chunks of output rows (about [`IM2COL_LIMIT`]
//! elements at once, so memory stays bounded for large inputs).
//!
//! Parallelism and determinism (SPEC 0): a convolution with enough output
//! pixels is split into fixed column tiles ([`TILE_COLS`] pixels for 1x1,
//! whole im2col chunks otherwise) whose boundaries depend only on the layer
//! shape; each tile is one task (its own im2col chunk, kept in cache, then
//! a sequential faer GEMM into its disjoint output columns; the tile is
//! set to the bias before its GEMM, or, when the reduction is one faer
//! block, gets it after with the same bits (`ConvBn::bias_after`),
//! and gets residual + ReLU right after, while in cache;
//! the im2col chunk lives in a reused per-thread buffer). Smaller
//! convolutions run one faer GEMM with faer's parallelism, which splits
//! over output blocks only. Either way each output's reduction order is
//! fixed, so the bits do not depend on the thread count (checked by the
//! tests); every other loop is parallel over outputs with a sequential
//! reduction, and nothing depends on the batch.

use super::gemm::{gemm_raw, par, SharedOut, KC};
use super::pool;
use super::winograd::{Conv3x3, Winograd};
use crate::Real;
use rayon::prelude::*;
use std::sync::OnceLock;

/// Target number of elements of one im2col chunk (about 1 MiB in f32).
pub const IM2COL_LIMIT: usize = 1 << 18;

/// Minimum number of output columns (pixels) per im2col chunk; a chunk
/// holds at most `max(IM2COL_LIMIT, kk * (IM2COL_MIN_COLS + wo))` elements.
pub const IM2COL_MIN_COLS: usize = 256;

/// BatchNorm epsilon (PyTorch default).
pub const BN_EPS: f64 = 1e-5;

/// Output columns per tile of a 1x1 convolution run as independent tasks.
pub const TILE_COLS: usize = 512;

/// Minimum number of tiles for the task-parallel path; below it one GEMM
/// uses faer's own (output-block) parallelism.
pub const MIN_TASKS: usize = 4;

/// A convolution (no bias in the checkpoint) followed by an eval-mode
/// BatchNorm, folded: `w' = w * g`, `b' = beta - mean * g` with
/// `g = gamma / sqrt(var + eps)`, all computed in `T` from the f32
/// checkpoint values.
#[derive(Debug, Clone)]
pub struct ConvBn<T> {
    /// Input channels.
    pub cin: usize,
    /// Output channels.
    pub cout: usize,
    /// Square kernel size.
    pub k: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub pad: usize,
    /// Folded weights, `cout x (cin * k * k)` row-major.
    pub w: Vec<T>,
    /// Folded bias, `cout`.
    pub b: Vec<T>,
    /// How this convolution runs if it is 3x3 / stride 1 / pad 1 (opt-in
    /// Winograd, [`ConvBn::set_conv3x3`]).
    conv3x3: Conv3x3,
    /// Transformed weights of `F(2x2, 3x3)` and `F(4x4, 3x3)`: built by
    /// `set_conv3x3` for the fixed modes, on first use (per output size)
    /// for [`Conv3x3::Winograd`].
    winograd2: OnceLock<Winograd<T>>,
    winograd4: OnceLock<Winograd<T>>,
}

impl<T: Real> ConvBn<T> {
    /// Fold `conv_w` (`cout x cin x k x k`) with the BN parameters.
    #[allow(clippy::too_many_arguments)]
    pub fn fold(
        cin: usize,
        cout: usize,
        k: usize,
        stride: usize,
        pad: usize,
        conv_w: &[f32],
        gamma: &[f32],
        beta: &[f32],
        mean: &[f32],
        var: &[f32],
    ) -> Self {
        let kk = cin * k * k;
        let mut w = vec![T::zero(); cout * kk];
        let mut b = vec![T::zero(); cout];
        let eps = T::from_f64(BN_EPS);
        for c in 0..cout {
            let g = T::from_f32(gamma[c]) / (T::from_f32(var[c]) + eps).sqrt();
            b[c] = T::from_f32(beta[c]) - T::from_f32(mean[c]) * g;
            for i in 0..kk {
                w[c * kk + i] = T::from_f32(conv_w[c * kk + i]) * g;
            }
        }
        ConvBn {
            cin,
            cout,
            k,
            stride,
            pad,
            w,
            b,
            conv3x3: Conv3x3::Direct,
            winograd2: OnceLock::new(),
            winograd4: OnceLock::new(),
        }
    }

    /// Whether [`Conv3x3`] applies: 3x3, stride 1, pad 1.
    pub fn is_3x3_s1(&self) -> bool {
        self.k == 3 && self.stride == 1 && self.pad == 1
    }

    /// Compute this convolution with `algo` if it is a 3x3 / stride 1 /
    /// pad 1 convolution (others are unchanged).
    pub fn set_conv3x3(&mut self, algo: Conv3x3) {
        if !self.is_3x3_s1() {
            return;
        }
        self.conv3x3 = algo;
        self.winograd2 = OnceLock::new();
        self.winograd4 = OnceLock::new();
        match algo {
            Conv3x3::Winograd2 => {
                self.winograd(2);
            }
            Conv3x3::Winograd4 => {
                self.winograd(4);
            }
            Conv3x3::Direct | Conv3x3::Winograd => {}
        }
    }

    /// How this convolution computes a 3x3 / stride 1 / pad 1 layer
    /// ([`Conv3x3::Direct`] for any other).
    pub fn conv3x3(&self) -> Conv3x3 {
        self.conv3x3
    }

    /// The `F(m x m, 3 x 3)` transformed weights (`m` is 2 or 4), built on
    /// first use: a pure function of the folded weights.
    fn winograd(&self, m: usize) -> &Winograd<T> {
        let cell = if m == 2 {
            &self.winograd2
        } else {
            &self.winograd4
        };
        cell.get_or_init(|| Winograd::new(m, self.cin, self.cout, &self.w))
    }

    /// Output spatial size for an `h x w` input.
    pub fn out_size(&self, h: usize, w: usize) -> (usize, usize) {
        (
            (h + 2 * self.pad - self.k) / self.stride + 1,
            (w + 2 * self.pad - self.k) / self.stride + 1,
        )
    }

    /// Multiply-accumulates for an `h x w` input.
    pub fn macs(&self, h: usize, w: usize) -> u64 {
        let (ho, wo) = self.out_size(h, w);
        (self.cout * self.cin * self.k * self.k * ho * wo) as u64
    }

    /// `relu?(conv(x) + b (+ residual))` for one sample `x` (`cin x h x w`);
    /// `relu?(conv(x) + b (+ residual))` for one sample `x` (`cin x h x w`);
    /// returns the `cout x ho x wo` output and its size. Strategy (module
    /// doc): 1x1 convolutions multiply the input (or its stride-`s`
    /// subsample) directly, others go through im2col chunks; either runs as
    /// fixed output tiles when there are at least [`MIN_TASKS`] of them.
    pub fn forward(
        &self,
        x: &[T],
        h: usize,
        w: usize,
        residual: Option<&[T]>,
        relu: bool,
    ) -> (Vec<T>, usize, usize) {
        let (ho, wo) = self.out_size(h, w);
        let out = if let Some(m) = self.conv3x3.tile(ho, wo) {
            let wg = self.winograd(m);
            wg.forward(self.cin, self.cout, &self.b, x, h, w, residual, relu)
        } else if self.k == 1 && self.pad == 0 {
            if self.stride == 1 {
                self.forward_1x1(x, ho * wo, residual, relu)
            } else {
                let sub = self.subsample(x, h, w, ho, wo);
                let out = self.forward_1x1(&sub, ho * wo, residual, relu);
                pool::give(sub);
                out
            }
        } else {
            self.forward_im2col(x, h, w, ho, wo, residual, relu)
        };
        (out, ho, wo)
    }

    /// The `cin x ho x wo` input of a 1x1 stride-`s` convolution: every
    /// `s`-th pixel of every `s`-th row.
    fn subsample(&self, x: &[T], h: usize, w: usize, ho: usize, wo: usize) -> Vec<T> {
        let s = self.stride;
        let hw = ho * wo;
        pool::rows(self.cin, hw, |c, dst| {
            let src = &x[c * h * w..(c + 1) * h * w];
            for (oy, drow) in dst.chunks_mut(wo).enumerate() {
                let srow = &src[oy * s * w..];
                for (d, v) in drow.iter_mut().zip(srow.chunks(s)) {
                    d.write(v[0]);
                }
            }
        })
    }

    /// A 1x1 convolution as `W * src` (`src` is `cin x hw`): fixed column
    /// tiles of [`TILE_COLS`] pixels, or one GEMM with faer's parallelism.
    fn forward_1x1(&self, src: &[T], hw: usize, residual: Option<&[T]>, relu: bool) -> Vec<T> {
        let ntasks = hw.div_ceil(TILE_COLS);
        if ntasks >= MIN_TASKS {
            return self.forward_tiles(
                hw,
                ntasks,
                residual,
                relu,
                |t| {
                    let c0 = t * TILE_COLS;
                    (c0, (hw - c0).min(TILE_COLS))
                },
                |_, c0, n, out, accum| {
                    // SAFETY: (forward_tiles) `out` is this tile's first output
                    // column; the tile writes only columns c0..c0+n of each row.
                    unsafe { self.gemm_w(n, &src[c0..], hw, out, hw, accum, faer::Par::Seq) }
                },
            );
        }
        self.forward_whole(hw, residual, relu, |out, accum| {
            // SAFETY: `out` is the whole `cout x hw` output, this call's only.
            unsafe { self.gemm_w(hw, src, hw, out.0, hw, accum, par()) }
        })
    }

    /// A `k x k` (or padded) convolution through im2col chunks of whole
    /// output rows: one task per chunk when there are at least
    /// [`MIN_TASKS`], else the chunks in turn, each one GEMM with faer's
    /// parallelism.
    #[allow(clippy::too_many_arguments)]
    fn forward_im2col(
        &self,
        x: &[T],
        h: usize,
        w: usize,
        ho: usize,
        wo: usize,
        residual: Option<&[T]>,
        relu: bool,
    ) -> Vec<T> {
        let hw = ho * wo;
        let kk = self.cin * self.k * self.k;
        // Stride 2: every input row split once into its even and odd
        // columns, so each im2col row is a contiguous copy, not a gather.
        let planes = (self.stride == 2).then(|| Phases::new(x, self.cin, h, w));
        let src = planes.as_ref().map_or(Src::Plain(x), Src::Phases);
        // Chunks of about IM2COL_LIMIT elements (cache-sized), but at
        // least IM2COL_MIN_COLS output columns so each GEMM stays large.
        let rows_per_chunk = (IM2COL_LIMIT / (kk * wo))
            .max(IM2COL_MIN_COLS.div_ceil(wo))
            .clamp(1, ho);
        let nchunks = ho.div_ceil(rows_per_chunk);
        let out = if nchunks >= MIN_TASKS {
            // Each task builds its own im2col chunk (in a reused per-thread
            // buffer, kept in cache) and runs a sequential GEMM into its
            // columns.
            self.forward_tiles(
                hw,
                nchunks,
                residual,
                relu,
                |t| {
                    let r0 = t * rows_per_chunk;
                    let r1 = (r0 + rows_per_chunk).min(ho);
                    (r0 * wo, (r1 - r0) * wo)
                },
                |_, c0, n, out, accum| {
                    let (r0, r1) = (c0 / wo, c0 / wo + n / wo);
                    with_scratch::<T, _>(kk * n, |cols| {
                        self.im2col(src, h, w, wo, r0, r1, cols, false);
                        // SAFETY: (forward_tiles) `out` is this task's first
                        // output column; it writes only columns r0*wo..r1*wo.
                        unsafe { self.gemm_w(n, cols, n, out, hw, accum, faer::Par::Seq) }
                    });
                },
            )
        } else {
            self.forward_whole(hw, residual, relu, |out, accum| {
                // im2col writes every element of each chunk before the GEMM reads it.
                let mut cols = pool::scratch(kk * rows_per_chunk * wo);
                let mut r0 = 0;
                while r0 < ho {
                    let r1 = (r0 + rows_per_chunk).min(ho);
                    let n = (r1 - r0) * wo;
                    self.im2col(src, h, w, wo, r0, r1, &mut cols[..kk * n], true);
                    // SAFETY: columns r0*wo.. of the whole output, this
                    // call's only.
                    unsafe {
                        self.gemm_w(n, &cols[..kk * n], n, out.at(r0 * wo), hw, accum, par())
                    };
                    r0 = r1;
                }
                pool::give(cols);
            })
        };
        if let Some(p) = planes {
            pool::give(p.data);
        }
        out
    }

    /// `out (+)= W B` for `n` output columns (`accum`): `b` is the
    /// `cin k^2 x n` input (row stride `ldb`), `out` the first of those
    /// columns in the `cout x hw` output. SAFETY: as [`gemm_raw`]: the
    /// columns are valid for writes and written by this call only.
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_w(
        &self,
        n: usize,
        b: &[T],
        ldb: usize,
        out: *mut T,
        hw: usize,
        accum: faer::Accum,
        par: faer::Par,
    ) {
        let kk = self.cin * self.k * self.k;
        // SAFETY: the caller's.
        unsafe { gemm_raw(self.cout, n, kk, &self.w, kk, b, ldb, out, hw, accum, par) }
    }

    /// Whether the bias is added after the GEMM (faer writes `C = A B`
    /// into uninitialised storage, the finishing pass adds the bias) rather
    /// than the GEMM accumulating onto a bias-filled output: the same bits
    /// when the reduction is one faer block (`cin k^2 <= KC`, see
    /// [`super::gemm`]), one pass over the output fewer.
    fn bias_after(&self) -> bool {
        self.cin * self.k * self.k <= KC
    }

    /// The task-parallel path: `ntasks` disjoint column tiles
    /// (`tile(t) = (c0, n)`, shape-only boundaries covering `0..hw`), each
    /// computed by `gemm(t, c0, n, out + c0, accum)` (onto the bias, or
    /// into fresh storage with the bias added after: [`Self::bias_after`])
    /// then finished (bias, residual, ReLU) while still in cache: the same
    /// per-element operations in the same order as
    /// [`ConvBn::forward_whole`].
    #[allow(clippy::too_many_arguments)]
    fn forward_tiles(
        &self,
        hw: usize,
        ntasks: usize,
        residual: Option<&[T]>,
        relu: bool,
        tile: impl Fn(usize) -> (usize, usize) + Sync,
        gemm: impl Fn(usize, usize, usize, *mut T, faer::Accum) + Sync,
    ) -> Vec<T> {
        // Uninitialised storage: every element is written (tile by tile,
        // by `tile_init` or by a Replace GEMM) before `set_len`.
        let len = self.cout * hw;
        let mut out: Vec<T> = pool::take(len);
        let optr = SharedOut(out.as_mut_ptr());
        let after = self.bias_after();
        (0..ntasks).into_par_iter().for_each(|t| {
            let (c0, n) = tile(t);
            if after {
                gemm(t, c0, n, optr.at(c0), faer::Accum::Replace);
            } else {
                self.tile_init(optr, hw, c0, n);
                gemm(t, c0, n, optr.at(c0), faer::Accum::Add);
            }
            self.tile_finish(optr, hw, c0, n, after, residual, relu);
        });
        // SAFETY: the tiles cover every column of every output row, so all
        // `len` elements were written.
        unsafe { out.set_len(len) };
        out
    }

    /// Set columns `c0..c0+n` of every output row to the bias. The tile is
    /// inside the output and written by this task only.
    fn tile_init(&self, optr: SharedOut<T>, hw: usize, c0: usize, n: usize) {
        for (co, &b) in self.b.iter().enumerate() {
            let p = optr.at(co * hw + c0);
            for i in 0..n {
                // SAFETY: see above; raw writes, so no reference to the not
                // yet initialised elements is formed.
                unsafe { p.add(i).write(b) };
            }
        }
    }

    /// Bias (when `bias`), residual and ReLU on columns `c0..c0+n` of every
    /// (initialised) output row; the tile is written by this task only.
    #[allow(clippy::too_many_arguments)]
    fn tile_finish(
        &self,
        optr: SharedOut<T>,
        hw: usize,
        c0: usize,
        n: usize,
        bias: bool,
        residual: Option<&[T]>,
        relu: bool,
    ) {
        if !bias && residual.is_none() && !relu {
            return;
        }
        for co in 0..self.cout {
            // SAFETY: see above.
            let row = unsafe { std::slice::from_raw_parts_mut(optr.at(co * hw + c0), n) };
            finish_row_bias(
                row,
                bias.then(|| self.b[co]),
                residual.map(|r| &r[co * hw + c0..co * hw + c0 + n]),
                relu,
            );
        }
    }

    /// The whole-output path: `gemm(out, accum)` onto the bias (or into
    /// fresh storage, [`Self::bias_after`]), then bias, residual and ReLU.
    fn forward_whole(
        &self,
        hw: usize,
        residual: Option<&[T]>,
        relu: bool,
        gemm: impl FnOnce(SharedOut<T>, faer::Accum),
    ) -> Vec<T> {
        let len = self.cout * hw;
        let after = self.bias_after();
        let mut out = if after {
            let mut out = pool::take::<T>(len);
            gemm(SharedOut(out.as_mut_ptr()), faer::Accum::Replace);
            // SAFETY: the Replace GEMM(s) wrote every element.
            unsafe { out.set_len(len) };
            out
        } else {
            let mut out = pool::rows(self.cout, hw, |co, row| {
                for v in row {
                    v.write(self.b[co]);
                }
            });
            gemm(SharedOut(out.as_mut_ptr()), faer::Accum::Add);
            out
        };
        if after || residual.is_some() || relu {
            let b = &self.b;
            out.par_chunks_mut(hw).enumerate().for_each(|(c, row)| {
                finish_row_bias(
                    row,
                    after.then(|| b[c]),
                    residual.map(|r| &r[c * hw..(c + 1) * hw]),
                    relu,
                );
            });
        }
        out
    }

    /// im2col of output rows `r0..r1` into `cols` (`kk x (r1-r0)*wo`).
    #[allow(clippy::too_many_arguments)]
    fn im2col(
        &self,
        x: Src<'_, T>,
        h: usize,
        w: usize,
        wo: usize,
        r0: usize,
        r1: usize,
        cols: &mut [T],
        parallel: bool,
    ) {
        let n = (r1 - r0) * wo;
        let (k, s, p) = (self.k, self.stride, self.pad);
        // Valid output columns for kernel column kx: 0 <= ox*s + kx - p < w.
        let col_range = |kx: usize| -> (usize, usize) {
            let lo = if p > kx { (p - kx).div_ceil(s) } else { 0 };
            let hi = if w + p > kx {
                ((w - 1 + p - kx) / s + 1).min(wo)
            } else {
                0
            };
            (lo.min(wo), hi.max(lo.min(wo)))
        };
        let fill = |(r, dst): (usize, &mut [T])| {
            let ci = r / (k * k);
            let ky = (r / k) % k;
            let kx = r % k;
            let (lo, hi) = col_range(kx);
            for oy in r0..r1 {
                let row = &mut dst[(oy - r0) * wo..(oy - r0 + 1) * wo];
                let iy = (oy * s + ky) as isize - p as isize;
                if iy < 0 || iy >= h as isize {
                    row.fill(T::zero());
                    continue;
                }
                let iy = iy as usize;
                row[..lo].fill(T::zero());
                row[hi..].fill(T::zero());
                if hi > lo {
                    // Input columns x0, x0 + s, ... for outputs lo..hi.
                    let x0 = lo * s + kx - p;
                    let cnt = hi - lo;
                    match x {
                        Src::Plain(x) => {
                            let srow = &x[(ci * h + iy) * w..(ci * h + iy + 1) * w];
                            if s == 1 {
                                row[lo..hi].copy_from_slice(&srow[x0..x0 + cnt]);
                            } else {
                                for (d, &v) in
                                    row[lo..hi].iter_mut().zip(srow[x0..].iter().step_by(s))
                                {
                                    *d = v;
                                }
                            }
                        }
                        // Stride 2: the same inputs, contiguous in the
                        // columns of x0's parity.
                        Src::Phases(ph) => {
                            let prow = ph.row(ci, iy, x0 & 1);
                            row[lo..hi].copy_from_slice(&prow[x0 / 2..x0 / 2 + cnt]);
                        }
                    }
                }
            }
        };
        if parallel {
            cols.par_chunks_mut(n).enumerate().for_each(fill);
        } else {
            cols.chunks_mut(n).enumerate().for_each(fill);
        }
    }
}

/// The input of an im2col: the `c x h x w` sample itself, or (stride 2)
/// its phase planes.
#[derive(Clone, Copy)]
enum Src<'a, T> {
    Plain(&'a [T]),
    Phases(&'a Phases<T>),
}

/// A `c x h x w` sample with every row split into its even and odd
/// columns: the row of parity `px` of input row `iy` of channel `ci` holds
/// `x[ci, iy, 2 j + px]` at `j`, in rows of `ceil(w / 2)` (the last element
/// of an odd-column row of an odd `w` is padding, never read). Only values
/// move: a stride-2 im2col row becomes a contiguous copy.
struct Phases<T> {
    data: Vec<T>,
    h: usize,
    wh: usize,
}

impl<T: Real> Phases<T> {
    fn new(x: &[T], c: usize, h: usize, w: usize) -> Self {
        let wh = w.div_ceil(2);
        // Rows in the order (channel, input row, column parity).
        let data = pool::rows(c * h * 2, wh, |r, dst| {
            let (row, px) = (r / 2, r % 2);
            let src = &x[row * w..(row + 1) * w];
            let n = (w - px).div_ceil(2);
            for (d, v) in dst[..n].iter_mut().zip(src[px..].chunks(2)) {
                d.write(v[0]);
            }
            for d in &mut dst[n..] {
                d.write(T::zero());
            }
        });
        Phases { data, h, wh }
    }

    /// Columns of parity `px` of input row `iy` of channel `ci`.
    fn row(&self, ci: usize, iy: usize, px: usize) -> &[T] {
        let r = (ci * self.h + iy) * 2 + px;
        &self.data[r * self.wh..(r + 1) * self.wh]
    }
}

/// `row = relu?(row (+ res))`, elementwise in index order.
pub(super) fn finish_row<T: Real>(row: &mut [T], res: Option<&[T]>, relu: bool) {
    if res.is_some() || relu {
        finish_with(row, |v| v, res, relu);
    }
}

/// `row = relu?((row (+ bias)) (+ res))`, elementwise in index order: the
/// bias added first, then as [`finish_row`].
fn finish_row_bias<T: Real>(row: &mut [T], bias: Option<T>, res: Option<&[T]>, relu: bool) {
    match bias {
        Some(b) => finish_with(row, |v| v + b, res, relu),
        None => finish_row(row, res, relu),
    }
}

/// `row = relu?(first(row) (+ res))` per element, in index order.
#[inline(always)]
fn finish_with<T: Real>(row: &mut [T], first: impl Fn(T) -> T, res: Option<&[T]>, relu: bool) {
    // NaN (and -0.0) pass through the ReLU (as in torch.relu); validated
    // inputs never produce a NaN, and the outputs are checked finite. A
    // select, not a branch, so the loops vectorise; bias, residual and ReLU
    // in one pass (the same operations per element as separate passes).
    let z = T::zero();
    let relu_of = |s: T| if relu && s < z { z } else { s };
    match res {
        Some(r) => {
            for (v, &rv) in row.iter_mut().zip(r) {
                *v = relu_of(first(*v) + rv);
            }
        }
        None => {
            for v in row.iter_mut() {
                *v = relu_of(first(*v));
            }
        }
    }
}

thread_local! {
    /// Per-thread im2col scratch (8-byte aligned storage), reused across
    /// tasks and layers so chunks are not reallocated and page-faulted.
    static SCRATCH: std::cell::RefCell<Vec<f64>> = const { std::cell::RefCell::new(Vec::new()) };
}

/// Run `f` on a scratch slice of `len` elements of `T` (stale contents:
/// the caller overwrites every element before reading). Falls back to a
/// fresh zeroed buffer if the thread's scratch is already borrowed.
fn with_scratch<T: Real, R>(len: usize, f: impl FnOnce(&mut [T]) -> R) -> R {
    const { assert!(std::mem::size_of::<T>() <= 8 && std::mem::align_of::<T>() <= 8) };
    SCRATCH.with(|cell| match cell.try_borrow_mut() {
        Ok(mut buf) => {
            let need = (len * std::mem::size_of::<T>()).div_ceil(8);
            if buf.len() < need {
                buf.resize(need, 0.0);
            }
            // SAFETY: the f64 storage is 8-aligned and covers `len` values
            // of `T` (f32 or f64: every bit pattern is a valid value).
            let s = unsafe { std::slice::from_raw_parts_mut(buf.as_mut_ptr() as *mut T, len) };
            f(s)
        }
        Err(_) => f(&mut vec![T::zero(); len]),
    })
}
