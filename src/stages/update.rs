//! The update rules (SPEC 4.5, paper eqs. 1-7) and their inverse (the
//! paper's `v-hat`).
//!
//! - focal: `fx, fy <- exp(vf) fx, exp(vf) fy` (eq. 3);
//! - translation (eqs. 4-6): `z' = vz z`, `x' = (vx / fx_crop + x / z) z'`,
//!   `y' = (vy / fy_crop + y / z) z'`, with the crop intrinsics of the
//!   UPDATED `K` (release `apply_imagespace_predictions`);
//! - rotation (eq. 7): `R' = dR R`, `dR` from the 6D Gram-Schmidt of
//!   `(a1, a2)` (release `compute_rotation_matrix_from_ortho6d`).

use crate::base::error::{ensure_finite, Error, Result};
use crate::base::geometry::{check_intrinsics, check_pose, mat_mul, transpose, Mat3, Vec3};
use crate::{Intrinsics, Pose, Real};

/// The network's 10 outputs (SPEC 3): `[a1 (3), a2 (3), vx, vy, vz, vf]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NetOutput<T> {
    /// First 6D rotation vector.
    pub a1: Vec3<T>,
    /// Second 6D rotation vector.
    pub a2: Vec3<T>,
    /// `(vx, vy, vz)`: crop-pixel shifts and the depth ratio.
    pub v: Vec3<T>,
    /// Log focal update.
    pub vf: T,
}

impl<T: Real> NetOutput<T> {
    /// From `[a1, a2, vx, vy, vz, vf]` (SPEC 3 order).
    pub fn from_array(a: [T; 10]) -> Self {
        NetOutput {
            a1: [a[0], a[1], a[2]],
            a2: [a[3], a[4], a[5]],
            v: [a[6], a[7], a[8]],
            vf: a[9],
        }
    }
    /// To `[a1, a2, vx, vy, vz, vf]` (SPEC 3 order).
    pub fn to_array(&self) -> [T; 10] {
        let (a, b, v) = (self.a1, self.a2, self.v);
        [
            a[0], a[1], a[2], b[0], b[1], b[2], v[0], v[1], v[2], self.vf,
        ]
    }
}

/// Fused multiply-add `a * b + c` with a single rounding (IEEE 754 fma,
/// `f32::mul_add` / `f64::mul_add`; correctly rounded on every platform).
#[inline]
pub(crate) fn fma<T: Real>(a: T, b: T, c: T) -> T {
    if T::BYTES == 4 {
        let (a, b, c) = (a.to_f64() as f32, b.to_f64() as f32, c.to_f64() as f32);
        T::from_f64(a.mul_add(b, c) as f64)
    } else {
        T::from_f64(a.to_f64().mul_add(b.to_f64(), c.to_f64()))
    }
}

/// Euclidean norm in torch's CPU order: `sqrt(fma(z, z, fma(y, y, x x)))`.
#[inline]
pub(crate) fn norm_fma<T: Real>(v: &Vec3<T>) -> T {
    fma(v[2], v[2], fma(v[1], v[1], v[0] * v[0])).sqrt()
}

/// Cross product in torch's CPU order: each component `fma(a, b, -(c d))`.
#[inline]
pub(crate) fn cross_fma<T: Real>(a: &Vec3<T>, b: &Vec3<T>) -> Vec3<T> {
    [
        fma(a[1], b[2], -(a[2] * b[1])),
        fma(a[2], b[0], -(a[0] * b[2])),
        fma(a[0], b[1], -(a[1] * b[0])),
    ]
}

/// `a b == c d` exactly (in real arithmetic), via error-free products.
fn products_equal<T: Real>(a: T, b: T, c: T, d: T) -> bool {
    let (a, b, c, d) = (a.to_f64(), b.to_f64(), c.to_f64(), d.to_f64());
    let (p, q) = (a * b, c * d);
    // two-product: x = p + fma(a, b, -p) exactly (exact already for f32 inputs)
    p == q && a.mul_add(b, -p) == c.mul_add(d, -q)
}

/// True when `a1` and `a2` are exactly parallel (or one is zero): every
/// component of `a1 x a2` vanishes in exact arithmetic.
pub fn exactly_parallel<T: Real>(a1: &Vec3<T>, a2: &Vec3<T>) -> bool {
    products_equal(a1[1], a2[2], a1[2], a2[1])
        && products_equal(a1[2], a2[0], a1[0], a2[2])
        && products_equal(a1[0], a2[1], a1[1], a2[0])
}

fn normalise<T: Real>(what: &str, v: &Vec3<T>) -> Result<Vec3<T>> {
    let n = norm_fma(v);
    if !(n > T::zero()) || !n.is_finite() {
        return Err(Error::invalid(
            what,
            format!("cannot normalise {v:?} (norm {n})"),
        ));
    }
    Ok([v[0] / n, v[1] / n, v[2] / n])
}

/// 6D Gram-Schmidt (SPEC 4.5): `e1 = a1/|a1|`, `e3 = normalise(e1 x a2)`,
/// `e2 = e3 x e1`; returns `[e1 e2 e3]` as COLUMNS. Norms and cross products
/// use fused multiply-adds in the order PyTorch's CPU kernels (x86 AVX2 /
/// AVX-512 builds) evaluate `torch.norm` (`sqrt(fma(z, z, fma(y, y, x x)))`)
/// and `torch.cross` (each component `fma(a, b, -(c d))`); this makes f32 equal torch float32 bit for bit (near-parallel
/// `a1, a2` amplify any rounding difference by `1 / sin(angle)`). No epsilon:
/// errors when `a1 = 0`, when `a1` and `a2` are exactly parallel (or `a2 = 0`,
/// [`exactly_parallel`]), when the rounded `e1 x a2` still vanishes, or on
/// non-finite input; nearly parallel inputs are computed as torch does.
pub fn gram_schmidt<T: Real>(a1: &Vec3<T>, a2: &Vec3<T>) -> Result<Mat3<T>> {
    ensure_finite("gram_schmidt: a1", a1)?;
    ensure_finite("gram_schmidt: a2", a2)?;
    let e1 = normalise("gram_schmidt: a1", a1)?;
    if exactly_parallel(a1, a2) {
        return Err(Error::invalid(
            "gram_schmidt: a2",
            format!("a1 {a1:?} and a2 {a2:?} are parallel (a1 x a2 = 0)"),
        ));
    }
    let e3 = normalise(
        "gram_schmidt: a1 x a2 (a1 parallel to a2)",
        &cross_fma(&e1, a2),
    )?;
    let e2 = cross_fma(&e3, &e1);
    Ok([
        [e1[0], e2[0], e3[0]],
        [e1[1], e2[1], e3[1]],
        [e1[2], e2[2], e3[2]],
    ])
}

/// `exp(vf)` as used by the focal update: the f64 `libm::exp` of `vf`,
/// rounded to `T`. For f32 this is the correctly rounded `expf` (except in
/// double-rounding cases, probability ~2^-29), a definition any port with an
/// accurate f64 exp reproduces. PyTorch's CPU `torch.exp` (MKL VML) is not
/// correctly rounded: it differs by 1 ulp on ~1% of inputs (measured: 41 of
/// 4008 in [-3, 3], f32; f64 also within 1 ulp).
pub(crate) fn focal_exp<T: Real>(vf: T) -> T {
    T::from_f64(libm::exp(vf.to_f64()))
}

/// Focal update (SPEC 4.5, eq. 3): `fx, fy` each multiplied by `exp(vf)`,
/// `cx, cy` unchanged. `exp(vf)` is the f64 `libm::exp` rounded to `T`: for
/// f32 the correctly rounded `expf` (torch's MKL-VML `exp` is within 1 ulp of
/// it; measured 41 of 4008 values differ). Errors on non-finite input, `f <= 0`,
/// or an overflow.
pub fn update_focal<T: Real>(k: &Intrinsics<T>, vf: T) -> Result<Intrinsics<T>> {
    check_intrinsics("update_focal: K", k)?;
    ensure_finite("update_focal: vf", &[vf])?;
    let e = focal_exp(vf);
    let out = Intrinsics::new(e * k.fx, e * k.fy, k.cx, k.cy);
    check_intrinsics("update_focal: output K", &out)?;
    Ok(out)
}

/// Pose update (SPEC 4.5, eqs. 4-7), release operation order:
/// `z' = vz z`, `x' = ((vx / fx_crop) + (x / z)) z'`, `R' = dR R`.
/// `k_crop_out` is the crop K of the updated focal. Errors: non-finite input,
/// `z <= 0` (a division needs z > 0), `f <= 0`, Gram-Schmidt failures.
pub fn update_pose<T: Real>(
    pose: &Pose<T>,
    out: &NetOutput<T>,
    k_crop_out: &Intrinsics<T>,
) -> Result<Pose<T>> {
    check_pose("update_pose: pose", pose)?;
    check_intrinsics("update_pose: K_crop_out", k_crop_out)?;
    ensure_finite("update_pose: network output", &out.to_array())?;
    let z = pose.t[2];
    if !(z > T::zero()) {
        return Err(Error::invalid(
            "update_pose: depth",
            format!("z = {z} must be > 0"),
        ));
    }
    let dr = gram_schmidt(&out.a1, &out.a2)?;
    let zt = out.v[2] * z;
    let x = (out.v[0] / k_crop_out.fx + pose.t[0] / z) * zt;
    let y = (out.v[1] / k_crop_out.fy + pose.t[1] / z) * zt;
    let p = Pose::new(mat_mul(&dr, &pose.r), [x, y, zt]);
    ensure_finite("update_pose: output", &p.values())?;
    Ok(p)
}

/// Inverse update (the paper's `v-hat`, SPEC 4.5): the network output that
/// takes `(pose, k)` to `(target_pose, target_k)`. `a1, a2` are the first two
/// columns of `dR* = R* R^T`; `vz = z*/z`; `vx = (x*/z* - x/z) fx_crop`,
/// `vy = (y*/z* - y/z) fy_crop` with `k_crop_out` the crop K of the updated
/// (target) focal; `vf = ln(fx*/fx)`. Errors: non-finite input, `z <= 0` or
/// `z* <= 0`, `f <= 0`.
pub fn inverse_update<T: Real>(
    pose: &Pose<T>,
    k: &Intrinsics<T>,
    target_pose: &Pose<T>,
    target_k: &Intrinsics<T>,
    k_crop_out: &Intrinsics<T>,
) -> Result<NetOutput<T>> {
    check_pose("inverse_update: pose", pose)?;
    check_pose("inverse_update: target pose", target_pose)?;
    check_intrinsics("inverse_update: K", k)?;
    check_intrinsics("inverse_update: target K", target_k)?;
    check_intrinsics("inverse_update: K_crop_out", k_crop_out)?;
    let (z, zs) = (pose.t[2], target_pose.t[2]);
    if !(z > T::zero() && zs > T::zero()) {
        return Err(Error::invalid(
            "inverse_update: depth",
            format!("z = {z}, target z = {zs}: both must be > 0"),
        ));
    }
    let dr = mat_mul(&target_pose.r, &transpose(&pose.r));
    let vz = zs / z;
    let vx = (target_pose.t[0] / zs - pose.t[0] / z) * k_crop_out.fx;
    let vy = (target_pose.t[1] / zs - pose.t[1] / z) * k_crop_out.fy;
    let vf = (target_k.fx / k.fx).ln();
    let o = NetOutput {
        a1: [dr[0][0], dr[1][0], dr[2][0]],
        a2: [dr[0][1], dr[1][1], dr[2][1]],
        v: [vx, vy, vz],
        vf,
    };
    ensure_finite("inverse_update: output", &o.to_array())?;
    Ok(o)
}
