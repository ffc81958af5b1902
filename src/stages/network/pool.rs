//! Reused activation buffers (issue 14, performance). Large `Vec`s are
//! `mmap`ed by the allocator and returned to the system on free, so every
//! layer output of every forward would page-fault its memory in again
//! (about 6% of a ResNet-50 forward). The layers take their outputs and
//! scratch from this pool and the forward gives them back when done.
//!
//! Only storage is reused: every taker writes each element before it reads
//! it ([`take`] and [`rows`] hand out length-0 or freshly written buffers;
//! [`scratch`] hands out stale values to im2col, which overwrites every
//! element), so no value depends on the pool and the bits are unchanged.

use crate::Real;
use std::any::TypeId;
use std::sync::Mutex;

/// Most buffers kept per precision.
const MAX_POOLED: usize = 8;
/// Smaller buffers are not worth keeping (the allocator reuses them).
const MIN_POOLED: usize = 1 << 14;

static POOL_F32: Mutex<Vec<Vec<f32>>> = Mutex::new(Vec::new());
static POOL_F64: Mutex<Vec<Vec<f64>>> = Mutex::new(Vec::new());

/// Reinterpret `Vec<A>` as `Vec<B>` when `A` and `B` are the same type.
fn cast_vec<A: 'static, B: 'static>(v: Vec<A>) -> Vec<B> {
    assert_eq!(TypeId::of::<A>(), TypeId::of::<B>());
    let mut v = std::mem::ManuallyDrop::new(v);
    // SAFETY: A and B are the same type (checked above).
    unsafe { Vec::from_raw_parts(v.as_mut_ptr() as *mut B, v.len(), v.capacity()) }
}

fn take_from<E: 'static>(pool: &Mutex<Vec<Vec<E>>>, len: usize) -> Option<Vec<E>> {
    let mut v = take_stale(pool, len)?;
    v.clear();
    Some(v)
}

/// A pooled buffer of capacity `>= len`, its length and (initialised,
/// stale) contents kept.
fn take_stale<E: 'static>(pool: &Mutex<Vec<Vec<E>>>, len: usize) -> Option<Vec<E>> {
    let mut p = pool.lock().unwrap_or_else(|e| e.into_inner());
    let i = (0..p.len())
        .filter(|&i| p[i].capacity() >= len)
        .min_by_key(|&i| p[i].capacity())?;
    Some(p.swap_remove(i))
}

fn give_to<E>(pool: &Mutex<Vec<Vec<E>>>, v: Vec<E>) {
    if v.capacity() < MIN_POOLED {
        return;
    }
    let mut p = pool.lock().unwrap_or_else(|e| e.into_inner());
    p.push(v);
    if p.len() > MAX_POOLED {
        let i = (0..p.len())
            .min_by_key(|&i| p[i].capacity())
            .expect("non-empty");
        p.swap_remove(i);
    }
}

/// An empty buffer with capacity for at least `len` elements.
pub(super) fn take<T: Real>(len: usize) -> Vec<T> {
    let found = if TypeId::of::<T>() == TypeId::of::<f32>() {
        take_from(&POOL_F32, len).map(cast_vec::<f32, T>)
    } else if TypeId::of::<T>() == TypeId::of::<f64>() {
        take_from(&POOL_F64, len).map(cast_vec::<f64, T>)
    } else {
        None
    };
    found.unwrap_or_else(|| Vec::with_capacity(len))
}

/// A buffer of `len` initialised elements with unspecified (stale) values,
/// for a caller that overwrites every element before reading it: only the
/// part beyond a reused buffer's old length is zero-filled.
pub(super) fn scratch<T: Real>(len: usize) -> Vec<T> {
    let found = if TypeId::of::<T>() == TypeId::of::<f32>() {
        take_stale(&POOL_F32, len).map(cast_vec::<f32, T>)
    } else if TypeId::of::<T>() == TypeId::of::<f64>() {
        take_stale(&POOL_F64, len).map(cast_vec::<f64, T>)
    } else {
        None
    };
    let mut v = found.unwrap_or_else(|| Vec::with_capacity(len));
    v.truncate(len);
    v.resize(len, T::zero());
    v
}

/// Give a buffer back for reuse.
pub(super) fn give<T: Real>(v: Vec<T>) {
    if TypeId::of::<T>() == TypeId::of::<f32>() {
        give_to(&POOL_F32, cast_vec::<T, f32>(v));
    } else if TypeId::of::<T>() == TypeId::of::<f64>() {
        give_to(&POOL_F64, cast_vec::<T, f64>(v));
    }
}

/// A buffer of `rows * row_len` elements built row by row in parallel:
/// `fill(r, row)` must write every element of `row` (row `r`); the rows are
/// not zeroed first.
pub(super) fn rows<T: Real>(
    rows: usize,
    row_len: usize,
    fill: impl Fn(usize, &mut [std::mem::MaybeUninit<T>]) + Sync,
) -> Vec<T> {
    use rayon::prelude::*;
    let len = rows * row_len;
    let mut v = take::<T>(len);
    if len > 0 {
        v.spare_capacity_mut()[..len]
            .par_chunks_mut(row_len)
            .enumerate()
            .for_each(|(r, row)| fill(r, row));
    }
    // SAFETY: `fill` wrote every element of each of the `rows` rows.
    unsafe { v.set_len(len) };
    v
}
