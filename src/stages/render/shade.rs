//! Shading v1, texture sampling and `u8` quantisation (docs/spec.md 4.4; the
//! exact formulas are in the doc of [`super`], "Exact definition"):
//! `s = 0.5 + 0.5 |n_hat . d_hat|`, albedo from the bilinear `map_Kd` lookup,
//! `Kd` or white, `u8 = floor(255 clamp(c, 0, 1) + 0.5)`.

use super::ray::{Hit, Ray};
use super::Renderer;
use crate::base::geometry::dot;
use crate::io::picture::Picture;

/// Unit geometric normal `n / sqrt(n.n)`, `n = (B - A) x (C - A)`; `None`
/// when degenerate (`n.n == 0` or not finite).
pub(super) fn normal_of(v: &[[f64; 3]; 3]) -> Option<[f64; 3]> {
    let e1 = [v[1][0] - v[0][0], v[1][1] - v[0][1], v[1][2] - v[0][2]];
    let e2 = [v[2][0] - v[0][0], v[2][1] - v[0][1], v[2][2] - v[0][2]];
    let n = crate::base::geometry::cross(&e1, &e2);
    let nn = dot(&n, &n);
    if nn > 0.0 && nn.is_finite() {
        let l = nn.sqrt();
        Some([n[0] / l, n[1] / l, n[2] / l])
    } else {
        None
    }
}

impl Renderer {
    /// Albedo of the hit (texture, `Kd` or white).
    fn albedo(&self, h: &Hit) -> [f64; 3] {
        let id = h.id as usize;
        let mat = match self.mesh.triangle_material[id] {
            Some(m) => &self.mesh.materials[m as usize],
            None => return [1.0; 3],
        };
        if let (Some(tex), false) = (&mat.texture, self.mesh.uvs.is_empty()) {
            let tri = &self.mesh.triangles[id];
            let b0 = h.u / h.det;
            let b1 = h.v / h.det;
            let b2 = h.w / h.det;
            let uv0 = self.mesh.uvs[tri[0] as usize];
            let uv1 = self.mesh.uvs[tri[1] as usize];
            let uv2 = self.mesh.uvs[tri[2] as usize];
            let u = b0 * uv0[0] + b1 * uv1[0] + b2 * uv2[0];
            let v = b0 * uv0[1] + b1 * uv1[1] + b2 * uv2[1];
            return sample_bilinear(tex, u, v);
        }
        mat.kd.unwrap_or([1.0; 3])
    }

    /// Colour (before quantisation) of one ray; 0 for background.
    pub(super) fn shade(&self, ray: &Ray, h: &Option<Hit>) -> [f64; 3] {
        let h = match h {
            Some(h) => h,
            None => return [0.0; 3],
        };
        let n = self.normals[h.id as usize].expect("hit triangles are not degenerate");
        let d = &ray.d;
        let l = dot(d, d).sqrt();
        let dh = [d[0] / l, d[1] / l, d[2] / l];
        let s = 0.5 + 0.5 * dot(&n, &dh).abs();
        let a = self.albedo(h);
        [a[0] * s, a[1] * s, a[2] * s]
    }
}

/// SPEC 4.4 quantisation: `floor(255 clamp(c, 0, 1) + 0.5)`.
#[inline]
pub fn quantize(c: f64) -> u8 {
    let c = if c > 1.0 {
        1.0
    } else if c >= 0.0 {
        c
    } else {
        0.0
    };
    // `as` truncates toward zero: the floor of this non-negative value
    (255.0 * c + 0.5) as u8
}

/// `x.floor()` (the same value, sign of zero included), without a libm call
/// in the common range.
#[inline]
fn floor(x: f64) -> f64 {
    if x.abs() < 4503599627370496.0 {
        // |x| < 2^52: the truncation is exact in i64 and back
        let t = x as i64 as f64;
        if t > x {
            t - 1.0
        } else if t == x {
            x
        } else {
            t
        }
    } else {
        x.floor()
    }
}

/// `x.rem_euclid(n)` of an integer-valued `x` (as the texture wrap uses it),
/// by integer arithmetic in the common range (the same value: both are
/// exact).
#[inline]
fn wrap(x: f64, n: usize) -> usize {
    if x >= 0.0 && x < n as f64 {
        // already in range (the common case: no division at all)
        x as usize
    } else if x.abs() < 4503599627370496.0 {
        (x as i64).rem_euclid(n as i64) as usize
    } else {
        x.rem_euclid(n as f64) as usize
    }
}

/// `b as f64 / 255.0` for every byte `b` (the same quotients, looked up).
static BYTE_UNIT: [f64; 256] = {
    let mut t = [0.0; 256];
    let mut b = 0;
    while b < 256 {
        t[b] = b as f64 / 255.0;
        b += 1;
    }
    t
};

/// Bilinear `map_Kd` lookup at OBJ texture coordinates `(u, v)` (module doc:
/// texel centres at half-integers, `v` flipped, repeat wrap, `u8 / 255`).
pub fn sample_bilinear(tex: &Picture, u: f64, v: f64) -> [f64; 3] {
    let (tw, th) = (tex.width as f64, tex.height as f64);
    let x = u * tw - 0.5;
    let y = (1.0 - v) * th - 0.5;
    let x0 = floor(x);
    let y0 = floor(y);
    let fx = x - x0;
    let fy = y - y0;
    let c0 = wrap(x0, tex.width);
    let c1 = wrap(x0 + 1.0, tex.width);
    let r0 = wrap(y0, tex.height);
    let r1 = wrap(y0 + 1.0, tex.height);
    let t =
        |r: usize, c: usize, ch: usize| BYTE_UNIT[tex.rgb[3 * (r * tex.width + c) + ch] as usize];
    let mut out = [0.0; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let top = (1.0 - fx) * t(r0, c0, ch) + fx * t(r0, c1, ch);
        let bot = (1.0 - fx) * t(r1, c0, ch) + fx * t(r1, c1, ch);
        *o = (1.0 - fy) * top + fy * bot;
    }
    out
}
