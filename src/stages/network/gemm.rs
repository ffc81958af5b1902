//! The GEMM of every convolution and linear layer (SPEC 3), on faer:
//! row-major `C += A B` mapped onto faer's column-major matmul (the same
//! memory read as `C^T = B^T A^T`), dispatched for `f32`/`f64`.
//!
//! Determinism (SPEC 0): faer's parallel matmul splits over output blocks
//! only, except its matrix-vector path, which splits the reduction axis;
//! mat-vec shapes (`m == 1` or `n == 1`) therefore always run sequentially.

use crate::Real;
use std::any::TypeId;

/// faer's reduction block along `k` in its x86 kernels
/// (`private-gemm-x86`: `kc = min(depth, 512)`); see [`gemm_impl`].
pub(super) const KC: usize = 512;

/// The faer parallelism for the current rayon pool.
pub(super) fn par() -> faer::Par {
    let n = rayon::current_num_threads();
    if n <= 1 {
        faer::Par::Seq
    } else {
        faer::Par::rayon(n)
    }
}

/// `C += A B` (`accum` Add) or `C = A B` (Replace: `c` is only written,
/// never read, so it may be uninitialised) on faer. SAFETY (caller): `c`
/// points to an `m x n` row-major block with row stride `ldc`, valid for
/// writes, not aliased by `a`/`b` and not written concurrently by anyone
/// else.
///
/// Bits: faer's x86 kernels reduce over `k` in blocks of [`KC`] (fixed,
/// not machine-dependent), each block summed from zero in registers and
/// then stored (Replace) or added to `c` (Add). So for `k <= KC`, Replace
/// followed by `+ b` gives the same bits as Add onto `c = b`; for any `k`,
/// Replace gives the same bits as Add onto zeros (a sum from +0 is never
/// -0, and `0 + x = x`).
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
    accum: faer::Accum,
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
    faer::linalg::matmul::matmul(ct, accum, bt, at, T::one_impl(), par);
}

/// Raw-pointer GEMM dispatch for `f32`/`f64`. SAFETY: as [`gemm_impl`].
#[allow(clippy::too_many_arguments)]
pub(super) unsafe fn gemm_raw<T: Real>(
    m: usize,
    n: usize,
    k: usize,
    a: &[T],
    lda: usize,
    b: &[T],
    ldb: usize,
    c: *mut T,
    ldc: usize,
    accum: faer::Accum,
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
            gemm_impl::<f32>(m, n, k, a, lda, b, ldb, c as *mut f32, ldc, accum, par);
        }
    } else if TypeId::of::<T>() == TypeId::of::<f64>() {
        // SAFETY: T is f64 (same type, same layout).
        unsafe {
            let a = std::slice::from_raw_parts(a.as_ptr() as *const f64, a.len());
            let b = std::slice::from_raw_parts(b.as_ptr() as *const f64, b.len());
            gemm_impl::<f64>(m, n, k, a, lda, b, ldb, c as *mut f64, ldc, accum, par);
        }
    } else {
        unreachable!("Real is implemented for f32 and f64 only");
    }
}

/// A raw output pointer shared by tasks that write disjoint blocks.
#[derive(Clone, Copy)]
pub(super) struct SharedOut<T>(pub(super) *mut T);
// SAFETY: only used for disjoint writes (see `conv::ConvBn::forward`).
unsafe impl<T> Send for SharedOut<T> {}
unsafe impl<T> Sync for SharedOut<T> {}

impl<T> SharedOut<T> {
    /// The pointer offset by `i` elements (within the same allocation).
    pub(super) fn at(&self, i: usize) -> *mut T {
        // SAFETY: callers pass offsets inside the output buffer.
        unsafe { self.0.add(i) }
    }
}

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
    unsafe {
        gemm_raw(
            m,
            n,
            k,
            a,
            lda,
            b,
            ldb,
            c.as_mut_ptr(),
            ldc,
            faer::Accum::Add,
            par(),
        )
    }
}
