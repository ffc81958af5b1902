//! The scalar type every stage is generic over (SPEC section 0).
//!
//! `f32` reproduces the PyTorch float32 code path; `f64` is the high-precision
//! oracle. Transcendental functions go through the `libm` crate (a port of
//! musl's, the same algorithms as glibc >= 2.28 for `expf`/`logf`), so results
//! do not depend on the platform's C library. `sqrt` and the four basic
//! operations are IEEE 754 correctly rounded everywhere.
//!
//! Architecture invariant: stage code never calls `std`'s `f32::exp` & co.
//! directly; it calls the methods of this trait.

use std::fmt::{Debug, Display};
use std::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A floating-point scalar: implemented for `f32` and `f64` only.
pub trait Real:
    Copy
    + Clone
    + Debug
    + Display
    + Default
    + PartialEq
    + PartialOrd
    + Send
    + Sync
    + 'static
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + nalgebra::Scalar
{
    /// safetensors dtype name (`"F32"` or `"F64"`).
    const DTYPE: &'static str;
    /// Machine epsilon.
    const EPSILON: Self;
    /// Bytes per element.
    const BYTES: usize;
    /// 0.
    fn zero() -> Self;
    /// 1.
    fn one() -> Self;
    /// Round-to-nearest conversion from f64 (exact for f64).
    fn from_f64(x: f64) -> Self;
    /// Exact widening to f64.
    fn to_f64(self) -> f64;
    /// Conversion from f32 (exact).
    fn from_f32(x: f32) -> Self;
    /// `x` rounded to the type.
    fn from_usize(x: usize) -> Self {
        Self::from_f64(x as f64)
    }
    /// Square root (libm, correctly rounded).
    fn sqrt(self) -> Self;
    /// `e^x` (libm).
    fn exp(self) -> Self;
    /// Natural logarithm (libm).
    fn ln(self) -> Self;
    /// Sine (libm).
    fn sin(self) -> Self;
    /// Cosine (libm).
    fn cos(self) -> Self;
    /// Arc cosine (libm).
    fn acos(self) -> Self;
    /// `atan2(self, x)` (libm).
    fn atan2(self, x: Self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// Largest integer not above.
    fn floor(self) -> Self;
    /// Neither NaN nor infinite.
    fn is_finite(self) -> bool;
    /// IEEE maxNum-like: returns the larger; `NaN` never expected here
    /// (inputs are validated).
    fn max(self, other: Self) -> Self {
        if other > self {
            other
        } else {
            self
        }
    }
    /// The smaller: returns `other` when `other < self`, else `self`.
    fn min(self, other: Self) -> Self {
        if other < self {
            other
        } else {
            self
        }
    }
    /// Little-endian bytes, appended to `out`.
    fn write_le(self, out: &mut Vec<u8>);
    /// Read from little-endian bytes (`bytes.len() == Self::BYTES`).
    fn read_le(bytes: &[u8]) -> Self;
    /// Distance in units in the last place between two finite values of this
    /// type (0 when bitwise equal, also +0 vs -0).
    fn ulp_distance(self, other: Self) -> u64;
}

macro_rules! impl_real {
    ($t:ty, $bits:ty, $ibits:ty, $dtype:expr, $sqrt:path, $exp:path, $ln:path, $sin:path, $cos:path, $acos:path, $atan2:path, $floor:path) => {
        impl Real for $t {
            const DTYPE: &'static str = $dtype;
            const EPSILON: Self = <$t>::EPSILON;
            const BYTES: usize = std::mem::size_of::<$t>();
            #[inline]
            fn zero() -> Self {
                0.0
            }
            #[inline]
            fn one() -> Self {
                1.0
            }
            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn from_f32(x: f32) -> Self {
                x as $t
            }
            #[inline]
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
            #[inline]
            fn exp(self) -> Self {
                $exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                $ln(self)
            }
            #[inline]
            fn sin(self) -> Self {
                $sin(self)
            }
            #[inline]
            fn cos(self) -> Self {
                $cos(self)
            }
            #[inline]
            fn acos(self) -> Self {
                $acos(self)
            }
            #[inline]
            fn atan2(self, x: Self) -> Self {
                $atan2(self, x)
            }
            #[inline]
            fn abs(self) -> Self {
                <$t>::abs(self)
            }
            #[inline]
            fn floor(self) -> Self {
                $floor(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            fn write_le(self, out: &mut Vec<u8>) {
                out.extend_from_slice(&self.to_le_bytes());
            }
            fn read_le(bytes: &[u8]) -> Self {
                let mut b = [0u8; std::mem::size_of::<$t>()];
                b.copy_from_slice(bytes);
                <$t>::from_le_bytes(b)
            }
            fn ulp_distance(self, other: Self) -> u64 {
                // Map to a monotonic integer line: negative values mirrored.
                fn key(x: $t) -> i128 {
                    let b = x.to_bits() as $ibits;
                    if b < 0 {
                        -((b & <$ibits>::MAX) as i128)
                    } else {
                        b as i128
                    }
                }
                let _: $bits = 0;
                (key(self) - key(other)).unsigned_abs() as u64
            }
        }
    };
}

impl_real!(
    f32,
    u32,
    i32,
    "F32",
    libm::sqrtf,
    libm::expf,
    libm::logf,
    libm::sinf,
    libm::cosf,
    libm::acosf,
    libm::atan2f,
    libm::floorf
);
impl_real!(
    f64,
    u64,
    i64,
    "F64",
    libm::sqrt,
    libm::exp,
    libm::log,
    libm::sin,
    libm::cos,
    libm::acos,
    libm::atan2,
    libm::floor
);

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn ulp_distance_basics() {
        assert_eq!(1.0f32.ulp_distance(1.0), 0);
        assert_eq!(0.0f32.ulp_distance(-0.0), 0);
        let next = f32::from_bits(1.0f32.to_bits() + 1);
        assert_eq!(1.0f32.ulp_distance(next), 1);
        let tiny = f64::from_bits(1);
        assert_eq!(tiny.ulp_distance(-tiny), 2);
    }
}
