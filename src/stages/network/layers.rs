//! Layers of the network F with PyTorch semantics (SPEC 3): conv2d with
//! BatchNorm (eval mode, eps 1e-5) folded into the weights and a bias,
//! ReLU, max-pool 3x3 / stride 2 / pad 1, global average pool and linear
//! layers.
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
//! set to the bias before and gets residual + ReLU right after its GEMM,
//! and the im2col chunk lives in a reused per-thread buffer). Smaller
//! convolutions run one faer GEMM with faer's parallelism, which splits
//! over output blocks only. Either way each output's reduction order is
//! fixed, so the bits do not depend on the thread count (checked by the
//! tests); every other loop is parallel over outputs with a sequential
//! reduction, and nothing depends on the batch.

use crate::Real;
use rayon::prelude::*;
use std::any::TypeId;

/// Target number of elements of one im2col chunk (about 1 MiB in f32).
pub const IM2COL_LIMIT: usize = 1 << 18;

/// Minimum number of output columns (pixels) per im2col chunk; a chunk
/// holds at most `max(IM2COL_LIMIT, kk * (IM2COL_MIN_COLS + wo))` elements.
pub const IM2COL_MIN_COLS: usize = 512;

/// BatchNorm epsilon (PyTorch default).
pub const BN_EPS: f64 = 1e-5;

/// The faer parallelism for the current rayon pool.
fn par() -> faer::Par {
    let n = rayon::current_num_threads();
    if n <= 1 {
        faer::Par::Seq
    } else {
        faer::Par::rayon(n)
    }
}

/// `C += A B` on faer. SAFETY (caller): `c` points to an `m x n` row-major
/// block with row stride `ldc`, valid for writes, not aliased by `a`/`b`
/// and not written concurrently by anyone else.
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_impl<T: faer::traits::ComplexField + Copy>(
    m: usize,
    n: usize,
    k: usize,
    a: &[T],
    lda: usize,
    b: &[T],
    ldb: usize,
    c: *mut T,
    ldc: usize,
    par: faer::Par,
) {
    // Row-major C = A B is column-major C^T = B^T A^T (same memory).
    let bt = faer::MatRef::from_column_major_slice_with_stride(b, n, k, ldb);
    let at = faer::MatRef::from_column_major_slice_with_stride(a, k, m, lda);
    let ct = unsafe { faer::MatMut::from_raw_parts_mut(c, n, m, 1isize, ldc as isize) };
    // Mat-vec shapes run sequentially: faer's threaded mat-vec splits the
    // reduction axis (SPEC 0).
    let par = if m == 1 || n == 1 {
        faer::Par::Seq
    } else {
        par
    };
    faer::linalg::matmul::matmul(ct, faer::Accum::Add, bt, at, T::one_impl(), par);
}

/// Raw-pointer GEMM dispatch for `f32`/`f64`. SAFETY: as [`gemm_impl`].
#[allow(clippy::too_many_arguments)]
unsafe fn gemm_raw<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    a: &[T],
    lda: usize,
    b: &[T],
    ldb: usize,
    c: *mut T,
    ldc: usize,
    par: faer::Par,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(a.len() >= (m - 1) * lda + k && (k == 0 || b.len() >= (k - 1) * ldb + n));
    if TypeId::of::<T>() == TypeId::of::<f32>() {
        // SAFETY: T is f32 (same type, same layout).
        unsafe {
            let a = std::slice::from_raw_parts(a.as_ptr() as *const f32, a.len());
            let b = std::slice::from_raw_parts(b.as_ptr() as *const f32, b.len());
            gemm_impl::<f32>(m, n, k, a, lda, b, ldb, c as *mut f32, ldc, par);
        }
    } else if TypeId::of::<T>() == TypeId::of::<f64>() {
        // SAFETY: T is f64 (same type, same layout).
        unsafe {
            let a = std::slice::from_raw_parts(a.as_ptr() as *const f64, a.len());
            let b = std::slice::from_raw_parts(b.as_ptr() as *const f64, b.len());
            gemm_impl::<f64>(m, n, k, a, lda, b, ldb, c as *mut f64, ldc, par);
        }
    } else {
        unreachable!("Real is implemented for f32 and f64 only");
    }
}

/// A raw output pointer shared by tasks that write disjoint blocks.
#[derive(Clone, Copy)]
struct SharedOut<T>(*mut T);
// SAFETY: only used for disjoint writes (see ConvBn::forward).
unsafe impl<T> Send for SharedOut<T> {}
unsafe impl<T> Sync for SharedOut<T> {}

impl<T> SharedOut<T> {
    /// The pointer offset by `i` elements (within the same allocation).
    fn at(&self, i: usize) -> *mut T {
        // SAFETY: callers pass offsets inside the output buffer.
        unsafe { self.0.add(i) }
    }
}

/// Output columns per tile of a 1x1 convolution run as independent tasks.
pub const TILE_COLS: usize = 1024;

/// Minimum number of tiles for the task-parallel path; below it one GEMM
/// uses faer's own (output-block) parallelism.
pub const MIN_TASKS: usize = 4;

/// `c += a * b` with row-major operands: `a` is `m x k` (row stride `lda`),
/// `b` is `k x n` (row stride `ldb`), `c` is `m x n` (row stride `ldc`).
/// Dispatches to faer for `f32`/`f64` (the only `Real` types).
#[allow(clippy::too_many_arguments)]
pub fn gemm<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    a: &[T],
    lda: usize,
    b: &[T],
    ldb: usize,
    c: &mut [T],
    ldc: usize,
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(c.len() >= (m - 1) * ldc + n, "gemm output too small");
    // SAFETY: `c` is an exclusive borrow covering the m x n block.
    unsafe { gemm_raw(m, n, k, a, lda, b, ldb, c.as_mut_ptr(), ldc, par()) }
}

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
        }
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
    /// returns the `cout x ho x wo` output and its size.
    pub fn forward(
        &self,
        x: &[T],
        h: usize,
        w: usize,
        residual: Option<&[T]>,
        relu: bool,
    ) -> (Vec<T>, usize, usize) {
        let (ho, wo) = self.out_size(h, w);
        let hw = ho * wo;
        let kk = self.cin * self.k * self.k;
        // Uninitialised storage: the task paths write every element (tile
        // by tile) before `set_len`; the whole-output path zero-fills it.
        let len = self.cout * hw;
        let mut out: Vec<T> = Vec::with_capacity(len);
        let optr = SharedOut(out.as_mut_ptr());
        // A task-parallel tile (columns c0..c0+n of every output row) is
        // set to the bias, accumulated by its GEMM, then finished (residual,
        // ReLU) while it is still in cache: the same per-element operations
        // in the same order as the whole-output path below.
        // SAFETY (callers): the tile is inside `out` and written by this
        // task only.
        let tile_init = |c0: usize, n: usize| {
            for (co, &b) in self.b.iter().enumerate() {
                let p = optr.at(co * hw + c0);
                for i in 0..n {
                    // SAFETY: see above; raw writes, so no reference to
                    // the not yet initialised elements is formed.
                    unsafe { p.add(i).write(b) };
                }
            }
        };
        let tile_finish = |c0: usize, n: usize| {
            if residual.is_none() && !relu {
                return;
            }
            for co in 0..self.cout {
                // SAFETY: see above.
                let row = unsafe { std::slice::from_raw_parts_mut(optr.at(co * hw + c0), n) };
                finish_row(
                    row,
                    residual.map(|r| &r[co * hw + c0..co * hw + c0 + n]),
                    relu,
                );
            }
        };
        let whole_init = |out: &mut Vec<T>| {
            out.resize(len, T::zero());
            out.par_chunks_mut(hw)
                .zip(self.b.par_iter())
                .for_each(|(row, &b)| row.fill(b));
        };
        if self.k == 1 && self.pad == 0 {
            let sub;
            let src: &[T] = if self.stride == 1 {
                x
            } else {
                let s = self.stride;
                let mut v = vec![T::zero(); self.cin * hw];
                v.par_chunks_mut(hw).enumerate().for_each(|(c, dst)| {
                    let src = &x[c * h * w..(c + 1) * h * w];
                    for oy in 0..ho {
                        for ox in 0..wo {
                            dst[oy * wo + ox] = src[oy * s * w + ox * s];
                        }
                    }
                });
                sub = v;
                &sub
            };
            let ntasks = hw.div_ceil(TILE_COLS);
            if ntasks >= MIN_TASKS {
                // Fixed column tiles (shape-only), each a sequential GEMM.
                (0..ntasks).into_par_iter().for_each(|t| {
                    let c0 = t * TILE_COLS;
                    let n = (hw - c0).min(TILE_COLS);
                    tile_init(c0, n);
                    // SAFETY: tile t writes only columns c0..c0+n of each
                    // output row: disjoint from every other tile; `out` is
                    // alive and not otherwise accessed during the loop.
                    unsafe {
                        gemm_raw(
                            self.cout,
                            n,
                            kk,
                            &self.w,
                            kk,
                            &src[c0..],
                            hw,
                            optr.at(c0),
                            hw,
                            faer::Par::Seq,
                        )
                    }
                    tile_finish(c0, n);
                });
                // SAFETY: the tiles cover every column of every output
                // row, so all `len` elements were written by `tile_init`.
                unsafe { out.set_len(len) };
                return (out, ho, wo);
            }
            whole_init(&mut out);
            gemm(self.cout, hw, kk, &self.w, kk, src, hw, &mut out, hw);
        } else {
            // Chunks of about IM2COL_LIMIT elements (cache-sized), but at
            // least IM2COL_MIN_COLS output columns so each GEMM stays large.
            let rows_per_chunk = (IM2COL_LIMIT / (kk * wo))
                .max(IM2COL_MIN_COLS.div_ceil(wo))
                .clamp(1, ho);
            let nchunks = ho.div_ceil(rows_per_chunk);
            if nchunks >= MIN_TASKS {
                // Each task builds its own im2col chunk (in a reused
                // per-thread buffer, kept in cache) and runs a sequential
                // GEMM into its columns.
                (0..nchunks).into_par_iter().for_each(|t| {
                    let r0 = t * rows_per_chunk;
                    let r1 = (r0 + rows_per_chunk).min(ho);
                    let n = (r1 - r0) * wo;
                    tile_init(r0 * wo, n);
                    with_scratch::<T, _>(kk * n, |cols| {
                        self.im2col(x, h, w, wo, r0, r1, cols, false);
                        // SAFETY: task t writes only columns r0*wo..r1*wo
                        // of each output row, disjoint from every other task.
                        unsafe {
                            gemm_raw(
                                self.cout,
                                n,
                                kk,
                                &self.w,
                                kk,
                                cols,
                                n,
                                optr.at(r0 * wo),
                                hw,
                                faer::Par::Seq,
                            )
                        }
                    });
                    tile_finish(r0 * wo, n);
                });
                // SAFETY: the tiles cover every column of every output
                // row, so all `len` elements were written by `tile_init`.
                unsafe { out.set_len(len) };
                return (out, ho, wo);
            }
            whole_init(&mut out);
            let mut cols = vec![T::zero(); kk * rows_per_chunk * wo];
            let mut r0 = 0;
            while r0 < ho {
                let r1 = (r0 + rows_per_chunk).min(ho);
                let n = (r1 - r0) * wo;
                self.im2col(x, h, w, wo, r0, r1, &mut cols[..kk * n], true);
                gemm(
                    self.cout,
                    n,
                    kk,
                    &self.w,
                    kk,
                    &cols[..kk * n],
                    n,
                    &mut out[r0 * wo..],
                    hw,
                );
                r0 = r1;
            }
        }
        if residual.is_some() || relu {
            epilogue(&mut out, hw, residual, relu);
        }
        (out, ho, wo)
    }

    /// im2col of output rows `r0..r1` into `cols` (`kk x (r1-r0)*wo`).
    #[allow(clippy::too_many_arguments)]
    fn im2col(
        &self,
        x: &[T],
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
            let src = &x[ci * h * w..(ci + 1) * h * w];
            for oy in r0..r1 {
                let row = &mut dst[(oy - r0) * wo..(oy - r0 + 1) * wo];
                let iy = (oy * s + ky) as isize - p as isize;
                if iy < 0 || iy >= h as isize {
                    row.fill(T::zero());
                    continue;
                }
                let srow = &src[iy as usize * w..(iy as usize + 1) * w];
                row[..lo].fill(T::zero());
                row[hi..].fill(T::zero());
                if hi > lo {
                    let x0 = lo * s + kx - p;
                    if s == 1 {
                        row[lo..hi].copy_from_slice(&srow[x0..x0 + (hi - lo)]);
                    } else if s == 2 {
                        // Pairs (even, odd) then the last even element: a
                        // bounds-check-free gather the compiler vectorises.
                        let cnt = hi - lo;
                        let src = &srow[x0..x0 + 2 * (cnt - 1) + 1];
                        let dst = &mut row[lo..hi];
                        for (d, pair) in dst[..cnt - 1].iter_mut().zip(src.chunks_exact(2)) {
                            *d = pair[0];
                        }
                        dst[cnt - 1] = src[2 * (cnt - 1)];
                    } else {
                        for (d, &v) in row[lo..hi].iter_mut().zip(srow[x0..].iter().step_by(s)) {
                            *d = v;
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

/// `row = relu?(row (+ res))`, elementwise in index order.
fn finish_row<T: Real>(row: &mut [T], res: Option<&[T]>, relu: bool) {
    if let Some(r) = res {
        for (v, &rv) in row.iter_mut().zip(r) {
            *v += rv;
        }
    }
    if relu {
        let z = T::zero();
        for v in row.iter_mut() {
            // NaN (and -0.0) pass through (as in torch.relu); validated
            // inputs never produce a NaN, and the outputs are checked
            // finite. A select, not a branch, so the loop vectorises.
            *v = if *v < z { z } else { *v };
        }
    }
}

/// `out[c, :] = relu?(out[c, :] (+ residual[c, :]))`, parallel over
/// channels.
fn epilogue<T: Real>(out: &mut [T], hw: usize, residual: Option<&[T]>, relu: bool) {
    out.par_chunks_mut(hw).enumerate().for_each(|(c, row)| {
        finish_row(row, residual.map(|r| &r[c * hw..(c + 1) * hw]), relu);
    });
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

/// Max-pool 3x3, stride 2, padding 1 over one sample (`c x h x w`):
/// padded positions never win (only in-bounds inputs are compared).
pub fn maxpool3s2<T: Real>(x: &[T], c: usize, h: usize, w: usize) -> (Vec<T>, usize, usize) {
    let ho = (h + 2 - 3) / 2 + 1;
    let wo = (w + 2 - 3) / 2 + 1;
    let mut out = vec![T::zero(); c * ho * wo];
    out.par_chunks_mut(ho * wo)
        .enumerate()
        .for_each(|(ci, dst)| {
            let src = &x[ci * h * w..(ci + 1) * h * w];
            for oy in 0..ho {
                let y0 = (oy * 2).saturating_sub(1);
                let y1 = (oy * 2 + 2).min(h);
                for ox in 0..wo {
                    let x0 = (ox * 2).saturating_sub(1);
                    let x1 = (ox * 2 + 2).min(w);
                    // Same scan order as before (row-major over the
                    // window, first element wins ties), as selects.
                    let mut m = src[y0 * w + x0];
                    for yy in y0..y1 {
                        for &v in &src[yy * w + x0..yy * w + x1] {
                            m = if v > m { v } else { m };
                        }
                    }
                    dst[oy * wo + ox] = m;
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
