//! Rigid transforms, pinhole intrinsics and boxes (SPEC 4.2 notation).
//!
//! Matrices are row-major `[[T; 3]; 3]`. Every product sums its terms left to
//! right, `(a0*b0 + a1*b1) + a2*b2`, with no fused multiply-add: this is the
//! documented operation order a port reproduces to match bit for bit.

use crate::Real;

/// 3x3 matrix, row-major: `m[row][col]`.
pub type Mat3<T> = [[T; 3]; 3];
/// 3-vector.
pub type Vec3<T> = [T; 3];

/// Dot product, summed left to right.
#[inline]
pub fn dot<T: Real>(a: &Vec3<T>, b: &Vec3<T>) -> T {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Cross product `a x b`.
#[inline]
pub fn cross<T: Real>(a: &Vec3<T>, b: &Vec3<T>) -> Vec3<T> {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Euclidean norm.
#[inline]
pub fn norm<T: Real>(a: &Vec3<T>) -> T {
    dot(a, a).sqrt()
}

/// `m v`.
#[inline]
pub fn mat_vec<T: Real>(m: &Mat3<T>, v: &Vec3<T>) -> Vec3<T> {
    [dot(&m[0], v), dot(&m[1], v), dot(&m[2], v)]
}

/// `m^T v`.
#[inline]
pub fn mat_t_vec<T: Real>(m: &Mat3<T>, v: &Vec3<T>) -> Vec3<T> {
    let c = |j: usize| m[0][j] * v[0] + m[1][j] * v[1] + m[2][j] * v[2];
    [c(0), c(1), c(2)]
}

/// `a b`.
#[inline]
pub fn mat_mul<T: Real>(a: &Mat3<T>, b: &Mat3<T>) -> Mat3<T> {
    let mut out = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    out
}

/// `m^T`.
#[inline]
pub fn transpose<T: Real>(m: &Mat3<T>) -> Mat3<T> {
    let mut out = [[T::zero(); 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            out[i][j] = m[j][i];
        }
    }
    out
}

/// Identity matrix.
pub fn identity<T: Real>() -> Mat3<T> {
    let (o, z) = (T::one(), T::zero());
    [[o, z, z], [z, o, z], [z, z, o]]
}

/// Determinant (cofactor expansion along the first row).
pub fn det<T: Real>(m: &Mat3<T>) -> T {
    m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
        - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
        + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0])
}

/// Convert every element of a matrix to another scalar type.
pub fn cast_mat<T: Real, U: Real>(m: &Mat3<T>) -> Mat3<U> {
    m.map(|r| r.map(|x| U::from_f64(x.to_f64())))
}

/// Convert every element of a vector to another scalar type.
pub fn cast_vec<T: Real, U: Real>(v: &Vec3<T>) -> Vec3<U> {
    v.map(|x| U::from_f64(x.to_f64()))
}

/// A rigid transform object -> camera (`TCO`): `x_cam = R x_obj + t`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose<T> {
    /// Rotation, row-major.
    pub r: Mat3<T>,
    /// Translation in metres.
    pub t: Vec3<T>,
}

impl<T: Real> Pose<T> {
    /// Pose from rotation and translation.
    pub fn new(r: Mat3<T>, t: Vec3<T>) -> Self {
        Pose { r, t }
    }
    /// Identity transform.
    pub fn identity() -> Self {
        Pose {
            r: identity(),
            t: [T::zero(); 3],
        }
    }
    /// From a row-major 4x4 matrix (last row ignored).
    pub fn from_matrix4(m: &[[T; 4]; 4]) -> Self {
        Pose {
            r: [
                [m[0][0], m[0][1], m[0][2]],
                [m[1][0], m[1][1], m[1][2]],
                [m[2][0], m[2][1], m[2][2]],
            ],
            t: [m[0][3], m[1][3], m[2][3]],
        }
    }
    /// Row-major 4x4 homogeneous matrix.
    pub fn to_matrix4(&self) -> [[T; 4]; 4] {
        let (z, o) = (T::zero(), T::one());
        let r = &self.r;
        [
            [r[0][0], r[0][1], r[0][2], self.t[0]],
            [r[1][0], r[1][1], r[1][2], self.t[1]],
            [r[2][0], r[2][1], r[2][2], self.t[2]],
            [z, z, z, o],
        ]
    }
    /// `R p + t`.
    #[inline]
    pub fn transform(&self, p: &Vec3<T>) -> Vec3<T> {
        let q = mat_vec(&self.r, p);
        [q[0] + self.t[0], q[1] + self.t[1], q[2] + self.t[2]]
    }
    /// The inverse transform `(R^T, -R^T t)`.
    pub fn inverse(&self) -> Self {
        let rt = transpose(&self.r);
        let q = mat_vec(&rt, &self.t);
        Pose {
            r: rt,
            t: [-q[0], -q[1], -q[2]],
        }
    }
    /// Element-wise conversion to another scalar type.
    pub fn cast<U: Real>(&self) -> Pose<U> {
        Pose {
            r: cast_mat(&self.r),
            t: cast_vec(&self.t),
        }
    }
    /// The 12 numbers, row-major `R` then `t`, for finiteness checks.
    pub fn values(&self) -> [T; 12] {
        let r = &self.r;
        [
            r[0][0], r[0][1], r[0][2], r[1][0], r[1][1], r[1][2], r[2][0], r[2][1], r[2][2],
            self.t[0], self.t[1], self.t[2],
        ]
    }
}

/// Pinhole intrinsics `K = [[fx, 0, cx], [0, fy, cy], [0, 0, 1]]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Intrinsics<T> {
    /// Focal length along x, pixels.
    pub fx: T,
    /// Focal length along y, pixels.
    pub fy: T,
    /// Principal point x, pixels.
    pub cx: T,
    /// Principal point y, pixels.
    pub cy: T,
}

impl<T: Real> Intrinsics<T> {
    /// From the four parameters.
    pub fn new(fx: T, fy: T, cx: T, cy: T) -> Self {
        Intrinsics { fx, fy, cx, cy }
    }
    /// From a row-major 3x3 matrix (skew and last row ignored).
    pub fn from_matrix(k: &Mat3<T>) -> Self {
        Intrinsics {
            fx: k[0][0],
            fy: k[1][1],
            cx: k[0][2],
            cy: k[1][2],
        }
    }
    /// Row-major 3x3 matrix.
    pub fn to_matrix(&self) -> Mat3<T> {
        let (z, o) = (T::zero(), T::one());
        [[self.fx, z, self.cx], [z, self.fy, self.cy], [z, z, o]]
    }
    /// Element-wise conversion to another scalar type.
    pub fn cast<U: Real>(&self) -> Intrinsics<U> {
        Intrinsics {
            fx: U::from_f64(self.fx.to_f64()),
            fy: U::from_f64(self.fy.to_f64()),
            cx: U::from_f64(self.cx.to_f64()),
            cy: U::from_f64(self.cy.to_f64()),
        }
    }
}

/// Axis-aligned box `[x1, y1, x2, y2]` in pixels.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BBox<T> {
    /// Left edge.
    pub x1: T,
    /// Top edge.
    pub y1: T,
    /// Right edge.
    pub x2: T,
    /// Bottom edge.
    pub y2: T,
}

impl<T: Real> BBox<T> {
    /// From the four corners.
    pub fn new(x1: T, y1: T, x2: T, y2: T) -> Self {
        BBox { x1, y1, x2, y2 }
    }
    /// `[x1, y1, x2, y2]`.
    pub fn to_array(&self) -> [T; 4] {
        [self.x1, self.y1, self.x2, self.y2]
    }
    /// Width `x2 - x1`.
    pub fn width(&self) -> T {
        self.x2 - self.x1
    }
    /// Height `y2 - y1`.
    pub fn height(&self) -> T {
        self.y2 - self.y1
    }
    /// Element-wise conversion to another scalar type.
    pub fn cast<U: Real>(&self) -> BBox<U> {
        BBox {
            x1: U::from_f64(self.x1.to_f64()),
            y1: U::from_f64(self.y1.to_f64()),
            x2: U::from_f64(self.x2.to_f64()),
            y2: U::from_f64(self.y2.to_f64()),
        }
    }
}

// ---------------------------------------------------------------------------
// Projection and boxes (SPEC 4.2), added for issue 2.
// ---------------------------------------------------------------------------

use crate::base::error::{ensure_finite, Error, Result};

/// The release's robust-projection depth clamp `z_min = 0.1` (SPEC 4.2).
pub const Z_MIN: f64 = 0.1;

/// Validate intrinsics: finite, `fx > 0`, `fy > 0`.
pub fn check_intrinsics<T: Real>(what: &str, k: &Intrinsics<T>) -> Result<()> {
    ensure_finite(what, &[k.fx, k.fy, k.cx, k.cy])?;
    if !(k.fx > T::zero() && k.fy > T::zero()) {
        return Err(Error::invalid(
            what,
            format!("focal lengths must be > 0, got fx={} fy={}", k.fx, k.fy),
        ));
    }
    Ok(())
}

/// Validate a pose: all 12 numbers finite.
pub fn check_pose<T: Real>(what: &str, pose: &Pose<T>) -> Result<()> {
    ensure_finite(what, &pose.values())
}

/// Validate a point set: non-empty and finite.
pub fn check_points<T: Real>(what: &str, pts: &[Vec3<T>]) -> Result<()> {
    if pts.is_empty() {
        return Err(Error::invalid(what, "empty point set"));
    }
    if pts
        .iter()
        .any(|p| !(p[0].is_finite() && p[1].is_finite() && p[2].is_finite()))
    {
        return Err(Error::non_finite(what));
    }
    Ok(())
}

/// Validate a box: finite with `x2 > x1` and `y2 > y1` (non-zero area).
pub fn check_bbox<T: Real>(what: &str, b: &BBox<T>) -> Result<()> {
    ensure_finite(what, &b.to_array())?;
    if !(b.x2 > b.x1 && b.y2 > b.y1) {
        return Err(Error::invalid(
            what,
            format!(
                "box must have x2 > x1 and y2 > y1, got [{}, {}, {}, {}]",
                b.x1, b.y1, b.x2, b.y2
            ),
        ));
    }
    Ok(())
}

/// The 3x4 projection matrix `P = K [R | t]`, each entry summed
/// `(K[i][0] M[0][j] + K[i][1] M[1][j]) + K[i][2] M[2][j]` like the release's
/// `K @ TCO[:, :3]` (the zero entries of `K` included, so signed zeros match).
pub(crate) fn projection_matrix<T: Real>(k: &Intrinsics<T>, pose: &Pose<T>) -> [[T; 4]; 3] {
    let km = k.to_matrix();
    let m = [
        [pose.r[0][0], pose.r[0][1], pose.r[0][2], pose.t[0]],
        [pose.r[1][0], pose.r[1][1], pose.r[1][2], pose.t[1]],
        [pose.r[2][0], pose.r[2][1], pose.r[2][2], pose.t[2]],
    ];
    let mut p = [[T::zero(); 4]; 3];
    for i in 0..3 {
        for j in 0..4 {
            p[i][j] = km[i][0] * m[0][j] + km[i][1] * m[1][j] + km[i][2] * m[2][j];
        }
    }
    p
}

/// Homogeneous `suv = P [p; 1]`, summed left to right (`((P0 x + P1 y) + P2 z) + P3`).
#[inline]
fn suv<T: Real>(p: &[[T; 4]; 3], x: &Vec3<T>) -> [T; 3] {
    let row = |r: &[T; 4]| r[0] * x[0] + r[1] * x[1] + r[2] * x[2] + r[3];
    [row(&p[0]), row(&p[1]), row(&p[2])]
}

/// Plain pinhole projection `(u, v) = (s_u / s, s_v / s)` with
/// `[s_u, s_v, s] = K (R p + t)` (release `project_points`, SPEC 4.2).
/// Errors when a point has homogeneous depth `s <= 0` (behind the camera),
/// when the point set is empty, or on non-finite input.
pub fn project_points<T: Real>(
    k: &Intrinsics<T>,
    pose: &Pose<T>,
    pts: &[Vec3<T>],
) -> Result<Vec<[T; 2]>> {
    check_intrinsics("project_points: K", k)?;
    check_pose("project_points: pose", pose)?;
    check_points("project_points: points", pts)?;
    let p = projection_matrix(k, pose);
    let mut out = Vec::with_capacity(pts.len());
    for (i, x) in pts.iter().enumerate() {
        let s = suv(&p, x);
        if !(s[2] > T::zero()) {
            return Err(Error::invalid(
                "project_points: depth",
                format!("point {i} has camera depth {} <= 0", s[2]),
            ));
        }
        out.push([s[0] / s[2], s[1] / s[2]]);
    }
    ensure_finite("project_points: output", out.as_flattened())?;
    Ok(out)
}

/// Robust projection (release `project_points_robust`, SPEC 4.2): like
/// [`project_points`] but the homogeneous depth is clamped to `>= 0.1`
/// before the division, so points behind the camera still give finite
/// (meaningless but deterministic) pixels.
pub fn project_points_robust<T: Real>(
    k: &Intrinsics<T>,
    pose: &Pose<T>,
    pts: &[Vec3<T>],
) -> Result<Vec<[T; 2]>> {
    check_intrinsics("project_points_robust: K", k)?;
    check_pose("project_points_robust: pose", pose)?;
    check_points("project_points_robust: points", pts)?;
    let p = projection_matrix(k, pose);
    Ok(project_robust_with(&p, pts))
}

/// Robust projection with a precomputed [`projection_matrix`] (no checks).
pub(crate) fn project_robust_with<T: Real>(p: &[[T; 4]; 3], pts: &[Vec3<T>]) -> Vec<[T; 2]> {
    let zmin = T::from_f64(Z_MIN);
    pts.iter()
        .map(|x| {
            let s = suv(p, x);
            // torch.max(0.1, z): NaN never reaches here (inputs validated).
            let z = if s[2] > zmin { s[2] } else { zmin };
            [s[0] / z, s[1] / z]
        })
        .collect()
}

/// Axis-aligned box of projected points: `[min u, min v, max u, max v]`
/// (release `boxes_from_uv`). Errors on an empty or non-finite set.
pub fn bbox_from_points<T: Real>(uv: &[[T; 2]]) -> Result<BBox<T>> {
    if uv.is_empty() {
        return Err(Error::invalid(
            "bbox_from_points: points",
            "empty point set",
        ));
    }
    ensure_finite("bbox_from_points: points", uv.as_flattened())?;
    let mut b = BBox::new(uv[0][0], uv[0][1], uv[0][0], uv[0][1]);
    for p in &uv[1..] {
        b.x1 = b.x1.min(p[0]);
        b.y1 = b.y1.min(p[1]);
        b.x2 = b.x2.max(p[0]);
        b.y2 = b.y2.max(p[1]);
    }
    Ok(b)
}

/// Transform every point: `R p + t` (release `transform_pts`). Errors on a
/// non-finite pose or points, or an empty point set.
pub fn transform_points<T: Real>(pose: &Pose<T>, pts: &[Vec3<T>]) -> Result<Vec<Vec3<T>>> {
    check_pose("transform_points: pose", pose)?;
    check_points("transform_points: points", pts)?;
    Ok(pts.iter().map(|p| pose.transform(p)).collect())
}

/// Rotation about x by `a` radians (`[[1,0,0],[0,c,-s],[0,s,c]]`, libm
/// sine and cosine): the one axis-rotation helper of the crate.
pub fn rot_x(a: f64) -> Mat3<f64> {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]]
}

/// Rotation about y by `a` radians (`[[c,0,s],[0,1,0],[-s,0,c]]`).
pub fn rot_y(a: f64) -> Mat3<f64> {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]]
}

/// Rotation about z by `a` radians (`[[c,-s,0],[s,c,0],[0,0,1]]`).
pub fn rot_z(a: f64) -> Mat3<f64> {
    let (s, c) = (libm::sin(a), libm::cos(a));
    [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
}
