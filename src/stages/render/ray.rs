//! The watertight ray-triangle test of SPEC 4.4 (docs/spec.md 4.4; Woop,
//! Benthin, Wald 2013), in `f64` in object space, two-sided, `near <= t <= far`.
//! The exact definition (what a port implements) is in the doc of
//! [`super`] ("Exact definition"): axis permutation `kx, ky, kz`, the shear
//! `Sx, Sy, Sz`, the edge functions `U, V, W` with exact signs (Dekker's
//! TwoProduct when the rounded difference is `0`), `det = (U + V) + W`,
//! `t = ((U Az + V Bz) + W Cz) / det`.

use super::{FAR, NEAR};

/// Per-ray constants of the Woop test.
#[derive(Debug, Clone, Copy)]
pub(super) struct Ray {
    pub(super) o: [f64; 3],
    pub(super) d: [f64; 3],
    pub(super) kx: usize,
    pub(super) ky: usize,
    pub(super) kz: usize,
    pub(super) sx: f64,
    pub(super) sy: f64,
    pub(super) sz: f64,
}

impl Ray {
    /// The ray `o + t d` with its Woop constants.
    pub(super) fn new(o: [f64; 3], d: [f64; 3]) -> Ray {
        let a = [d[0].abs(), d[1].abs(), d[2].abs()];
        let mut kz = 0;
        if a[1] > a[kz] {
            kz = 1;
        }
        if a[2] > a[kz] {
            kz = 2;
        }
        let mut kx = (kz + 1) % 3;
        let mut ky = (kx + 1) % 3;
        if d[kz] < 0.0 {
            std::mem::swap(&mut kx, &mut ky);
        }
        Ray {
            o,
            d,
            kx,
            ky,
            kz,
            sx: d[kx] / d[kz],
            sy: d[ky] / d[kz],
            sz: 1.0 / d[kz],
        }
    }
}

/// The primary rays of a render: pixel `(r, c)` with sub-sample offset
/// `(sx, sy)` casts `Ray::new(o, R^T d_cam)` with `d_cam = ((x - cx) / fx,
/// (y - cy) / fy, 1)`, `x = (c + ox) + sx`, `y = (r + oy) + sy`.
#[derive(Debug, Clone, Copy)]
pub(super) struct RayGen {
    pub(super) o: [f64; 3],
    pub(super) r: [[f64; 3]; 3],
    pub(super) k: crate::base::geometry::Intrinsics<f64>,
    pub(super) offset: [f64; 2],
}

impl RayGen {
    /// The ray through image point `(x, y)`.
    #[inline]
    pub(super) fn at(&self, x: f64, y: f64) -> Ray {
        let k = &self.k;
        let dc = [(x - k.cx) / k.fx, (y - k.cy) / k.fy, 1.0];
        Ray::new(self.o, crate::base::geometry::mat_t_vec(&self.r, &dc))
    }

    /// The primary ray of pixel `(row, col)`.
    #[inline]
    pub(super) fn pixel(&self, row: usize, col: usize) -> Ray {
        self.at(col as f64 + self.offset[0], row as f64 + self.offset[1])
    }
}

/// The primary rays of a band of pixels, built when first needed and kept
/// (the rasteriser builds only the rays it tests, a few bytes per pixel for
/// the rest).
#[derive(Debug)]
pub(super) struct BandRays {
    /// Per pixel: index in `rays`, or `u32::MAX` while not built.
    slot: Vec<u32>,
    rays: Vec<Ray>,
}

impl BandRays {
    /// `n` pixels, no ray built.
    pub(super) fn new(n: usize) -> Self {
        BandRays {
            slot: vec![u32::MAX; n],
            rays: Vec::new(),
        }
    }

    /// Every ray of the `n` pixels, `ray(i)`.
    pub(super) fn all(n: usize, ray: impl Fn(usize) -> Ray) -> Self {
        BandRays {
            slot: (0..n as u32).collect(),
            rays: (0..n).map(ray).collect(),
        }
    }

    /// Pixel `i`'s ray if built.
    #[inline]
    pub(super) fn get(&self, i: usize) -> Option<&Ray> {
        self.rays.get(self.slot[i] as usize)
    }

    /// Pixel `i`'s ray, built by `ray` if not yet.
    #[inline]
    pub(super) fn get_or_build(&mut self, i: usize, ray: impl FnOnce() -> Ray) -> &Ray {
        if self.slot[i] == u32::MAX {
            self.slot[i] = self.rays.len() as u32;
            self.rays.push(ray());
        }
        &self.rays[self.slot[i] as usize]
    }

    /// The built rays in pixel order when all are built.
    pub(super) fn as_slice(&self) -> &[Ray] {
        &self.rays
    }
}

/// A hit: `t`, the edge functions and their sum.
#[derive(Debug, Clone, Copy)]
pub(super) struct Hit {
    pub(super) t: f64,
    pub(super) u: f64,
    pub(super) v: f64,
    pub(super) w: f64,
    pub(super) det: f64,
    pub(super) id: u32,
}

/// Exact rounding error of `a * b` given `p = fl(a b)` (Dekker's TwoProduct,
/// no FMA needed; exact barring overflow/underflow).
#[inline]
fn two_prod_err(a: f64, b: f64, p: f64) -> f64 {
    const SPLIT: f64 = 134_217_729.0; // 2^27 + 1
    let ca = SPLIT * a;
    let ah = ca - (ca - a);
    let al = a - ah;
    let cb = SPLIT * b;
    let bh = cb - (cb - b);
    let bl = b - bh;
    ((ah * bh - p) + ah * bl + al * bh) + al * bl
}

/// `a b - c d` with an exact sign (see the module doc).
#[inline]
fn edge(a: f64, b: f64, c: f64, d: f64) -> f64 {
    let p = a * b;
    let q = c * d;
    let e = p - q;
    if e != 0.0 {
        e
    } else {
        two_prod_err(a, b, p) - two_prod_err(c, d, q)
    }
}

/// The Woop-Benthin-Wald watertight test (two-sided, `f64`), returning the hit
/// if `NEAR <= t <= FAR`. `KX, KY, KZ` are the ray's axis permutation (const
/// parameters so the axis selection compiles to direct loads).
#[inline(always)]
pub(super) fn intersect<const KX: usize, const KY: usize, const KZ: usize>(
    ray: &Ray,
    v: &[[f64; 3]; 3],
    id: u32,
) -> Option<Hit> {
    let o = &ray.o;
    let sh = |p: &[f64; 3]| {
        let q = [p[0] - o[0], p[1] - o[1], p[2] - o[2]];
        (q[KX] - ray.sx * q[KZ], q[KY] - ray.sy * q[KZ], q[KZ])
    };
    let (ax, ay, az) = sh(&v[0]);
    let (bx, by, bz) = sh(&v[1]);
    let (cx, cy, cz) = sh(&v[2]);
    let u = edge(cx, by, cy, bx);
    let vv = edge(ax, cy, ay, cx);
    let w = edge(bx, ay, by, ax);
    if (u < 0.0 || vv < 0.0 || w < 0.0) && (u > 0.0 || vv > 0.0 || w > 0.0) {
        return None;
    }
    let det = u + vv + w;
    if det == 0.0 {
        return None;
    }
    let (az, bz, cz) = (ray.sz * az, ray.sz * bz, ray.sz * cz);
    let tt = u * az + vv * bz + w * cz;
    let t = tt / det;
    if !(NEAR..=FAR).contains(&t) {
        return None;
    }
    Some(Hit {
        t,
        u,
        v: vv,
        w,
        det,
        id,
    })
}

/// Call `$f::<KX, KY, KZ>` for the ray's axis permutation.
macro_rules! dispatch_axes {
    ($ray:expr, $f:ident ( $($arg:expr),* )) => {
        match ($ray.kx, $ray.ky, $ray.kz) {
            (1, 2, 0) => $f::<1, 2, 0>($($arg),*),
            (2, 1, 0) => $f::<2, 1, 0>($($arg),*),
            (2, 0, 1) => $f::<2, 0, 1>($($arg),*),
            (0, 2, 1) => $f::<0, 2, 1>($($arg),*),
            (0, 1, 2) => $f::<0, 1, 2>($($arg),*),
            _ => $f::<1, 0, 2>($($arg),*),
        }
    };
}
pub(super) use dispatch_axes;

/// `(t, id)` lexicographic improvement.
#[inline]
pub(super) fn better(h: &Hit, best: &Option<Hit>) -> bool {
    match best {
        None => true,
        Some(b) => h.t < b.t || (h.t == b.t && h.id < b.id),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edge_sign_is_exact_when_products_round_equal() {
        // a b = 1 + 2^-26 + 2^-54 rounds to 1 + 2^-26 = c d exactly: the plain
        // difference is 0, the exact one 2^-54.
        let a = 1.0 + 2f64.powi(-27);
        let c = 1.0 + 2f64.powi(-26);
        assert_eq!(a * a - c * 1.0, 0.0);
        assert_eq!(edge(a, a, c, 1.0), 2f64.powi(-54));
        assert_eq!(edge(c, 1.0, a, a), -(2f64.powi(-54)));
        assert_eq!(edge(c, 1.0, c, 1.0), 0.0);
        // Dekker's error term is exact
        assert_eq!(two_prod_err(a, a, a * a), 2f64.powi(-54));
    }

    #[test]
    fn ray_axis_permutation() {
        let r = Ray::new([0.0; 3], [0.1, -0.2, 1.0]);
        assert_eq!((r.kx, r.ky, r.kz), (0, 1, 2));
        let r = Ray::new([0.0; 3], [0.1, -0.2, -1.0]);
        assert_eq!((r.kx, r.ky, r.kz), (1, 0, 2));
        let r = Ray::new([0.0; 3], [1.0, -1.0, 0.5]); // tie: first index
        assert_eq!(r.kz, 0);
    }
}
