//! Visibility by rasterisation (docs/spec.md 4.4): the closest hit of every
//! primary ray of a band of rows, found triangle by triangle instead of ray
//! by ray, with the BVH culling what cannot be seen.
//!
//! The result is the brute-force definition bit for bit: every hit is still
//! the SPEC 4.4 Woop test ([`super::ray::intersect`]) of a pixel's own ray,
//! and the closest is still the least `(t, id)`, which does not depend on the
//! order the candidates come in. Rasterising only decides which
//! (pixel, triangle) pairs are tested, and it skips a pair only when the test
//! provably misses or cannot win:
//!
//! - **Where a triangle can be hit.** The test accepts a ray only if it
//!   passes within `slack` of the triangle (object and camera space), where
//!   `slack = 1e-11 (1 + max |vertex| + |o|)`: the exact edge signs are those
//!   of sheared vertices rounded by a few ulp of that scale, and the ray's
//!   own rounding is of the same size. `1e-11` is over a thousand times the
//!   worst case. A hit also needs `t >= NEAR`, so camera depth `z >= NEAR -
//!   slack > Z_CLIP`. A triangle is therefore tested only at the pixels of
//!   the projection of its camera-space region `z >= Z_CLIP`, widened by
//!   the slack's image (`fx slack (1 + |x/z|) / (z - slack)`) and by `1e-9`
//!   of the pixel coordinates (the rounding of the ray's own `(c + ox - cx) /
//!   fx` and of this projection). Camera space is `Q = M^-1 (P - o)` with
//!   `M = R^T` the matrix the rays are built with, so a drifted `R` (section
//!   4.4, "Rotation drift") is handled exactly: the ray of parameter `t`
//!   through normalised image point `(x, y)` is `Q = t (x, y, 1)`.
//! - **What cannot win.** `t` of any hit of a triangle is at least its
//!   lowest vertex depth minus `slack`; a pixel whose best `t` is strictly
//!   below that skips the test (equal `t` still tests: ties go to the lower
//!   id). A BVH lane is skipped when its camera-space box (the object box
//!   mapped through `M^-1`, widened by the slack) projects outside the band
//!   or lies entirely behind `Z_CLIP` or beyond `FAR`.
//! - When the scale is so large that `slack >= NEAR / 4` the bounds are not
//!   used: the renderer falls back to the BVH ray caster, which is rigorous
//!   at every scale.

use rayon::prelude::*;

use super::bvh::{nearest_first, LANES};
use super::ray::{better, dispatch_axes, intersect, BandRays, Hit, RayGen};
use super::{RenderParams, Renderer, FAR, NEAR};

/// Rows rendered together (one BVH traversal per band).
pub(super) const BAND: usize = 8;

/// Camera depth below which nothing can be hit (`NEAR - slack` is above it).
const Z_CLIP: f64 = NEAR / 2.0;

/// Relative rounding allowance of image coordinates.
const PIXEL_ROUNDING: f64 = 1e-9;

/// The image rectangle (half-open pixel ranges) a BVH lane's triangles can
/// be hit in, and the lowest `t` any of those hits can have.
#[derive(Debug, Clone, Copy)]
struct Rect {
    c0: u32,
    c1: u32,
    r0: u32,
    r1: u32,
    zlo: f64,
}

const EMPTY_RECT: Rect = Rect {
    c0: 0,
    c1: 0,
    r0: 0,
    r1: 0,
    zlo: f64::INFINITY,
};

/// The per-render data of the rasteriser: the camera frame of the rays and
/// every vertex's image position (lane rectangles are computed by each band
/// as it reaches them).
pub(super) struct Frame {
    minv: [[f64; 3]; 3],
    o: [f64; 3],
    slack: f64,
    fx: f64,
    fy: f64,
    /// `cx - ox`, `cy - oy`: pixel column of normalised `x` is `fx x + cxo`.
    cxo: f64,
    cyo: f64,
    /// `|cx| + |ox|`, `|cy| + |oy|` (the rounding scale of the ray's
    /// pixel arithmetic).
    pc: f64,
    pr: f64,
    /// Margins (pixels) of the projection of a triangle in front of
    /// `Z_CLIP`: the slack's image at the worst `|x/z|` and depth.
    mc: f64,
    mr: f64,
    height: usize,
    width: usize,
    /// Per vertex: column, row, camera depth (columns and rows only
    /// meaningful when the depth is at least `Z_CLIP`).
    verts: Vec<[f64; 3]>,
}

/// The inverse of a 3x3 matrix (nalgebra's; `None` if singular). Its
/// rounding is far inside the slack.
fn inverse(m: &[[f64; 3]; 3]) -> Option<[[f64; 3]; 3]> {
    let inv = nalgebra::Matrix3::from_fn(|i, j| m[i][j]).try_inverse()?;
    let out = [0, 1, 2].map(|i| [0, 1, 2].map(|j| inv[(i, j)]));
    out.iter().flatten().all(|x| x.is_finite()).then_some(out)
}

/// Pixel indices `i` in `0..n` with `lo <= i <= hi`, half-open (all of them
/// when a bound is NaN).
fn span(lo: f64, hi: f64, n: usize) -> (u32, u32) {
    if lo.is_nan() || hi.is_nan() {
        return (0, n as u32);
    }
    // `as` truncates toward zero (= floor for the non-negative values here)
    let nf = n as f64;
    let lo = lo.max(0.0);
    let a = if lo >= nf {
        n as u32
    } else {
        let t = lo as u32;
        t + ((t as f64) < lo) as u32
    };
    let b = if hi < 0.0 {
        0
    } else if hi >= nf - 1.0 {
        n as u32
    } else {
        hi as u32 + 1
    };
    (a, b.max(a))
}

impl Frame {
    /// Camera coordinates `M^-1 (p - o)` of an object point.
    #[inline]
    fn cam(&self, p: &[f64; 3]) -> [f64; 3] {
        let d = [p[0] - self.o[0], p[1] - self.o[1], p[2] - self.o[2]];
        let m = &self.minv;
        [0, 1, 2].map(|i| m[i][0] * d[0] + m[i][1] * d[1] + m[i][2] * d[2])
    }

    /// Column range of `[cl, ch]` widened by the pixel rounding.
    #[inline]
    fn cols(&self, cl: f64, ch: f64) -> (u32, u32) {
        let pm = |x: f64| PIXEL_ROUNDING * (1.0 + x.abs() + self.pc);
        span(cl - pm(cl), ch + pm(ch), self.width)
    }

    /// Row range of `[rl, rh]` widened by the pixel rounding.
    #[inline]
    fn rows(&self, rl: f64, rh: f64) -> (u32, u32) {
        let pm = |x: f64| PIXEL_ROUNDING * (1.0 + x.abs() + self.pr);
        span(rl - pm(rl), rh + pm(rh), self.height)
    }

    /// Pixel ranges of the camera-space box `[lo, hi]` (already widened by
    /// the slack) restricted to `z >= Z_CLIP`; `None` if it lies behind or
    /// its rows miss `rows` (half-open). `x / z` over the box is extreme at
    /// its corners (`z > 0`).
    fn project_box(
        &self,
        lo: &[f64; 3],
        hi: &[f64; 3],
        rows: (u32, u32),
    ) -> Option<(u32, u32, u32, u32)> {
        if !(hi[2] >= Z_CLIP) {
            return None;
        }
        // x / z through reciprocals: within an ulp or two, which the pixel
        // rounding allowance covers many times over
        let (il, ih) = (1.0 / lo[2].max(Z_CLIP), 1.0 / hi[2]);
        let yl = (lo[1] * il).min(lo[1] * ih);
        let yh = (hi[1] * il).max(hi[1] * ih);
        let (r0, r1) = self.rows(self.fy * yl + self.cyo, self.fy * yh + self.cyo);
        if r0 >= rows.1 || r1 <= rows.0 {
            return None;
        }
        let xl = (lo[0] * il).min(lo[0] * ih);
        let xh = (hi[0] * il).max(hi[0] * ih);
        let (c0, c1) = self.cols(self.fx * xl + self.cxo, self.fx * xh + self.cxo);
        Some((c0, c1, r0, r1))
    }

    /// The rectangle of a BVH lane with object box `[mn, mx]` (empty when
    /// it misses the band's `rows`).
    fn lane_rect(&self, mn: [f64; 3], mx: [f64; 3], rows: (u32, u32)) -> Rect {
        let c = [0, 1, 2].map(|k| 0.5 * (mn[k] + mx[k]));
        let e = [0, 1, 2].map(|k| 0.5 * (mx[k] - mn[k]));
        let q = self.cam(&c);
        let m = &self.minv;
        let qe =
            [0, 1, 2].map(|i| m[i][0].abs() * e[0] + m[i][1].abs() * e[1] + m[i][2].abs() * e[2]);
        let lo = [0, 1, 2].map(|i| q[i] - qe[i] - self.slack);
        let hi = [0, 1, 2].map(|i| q[i] + qe[i] + self.slack);
        let zlo = lo[2] - self.slack;
        if zlo > FAR {
            return EMPTY_RECT;
        }
        match self.project_box(&lo, &hi, rows) {
            Some((c0, c1, r0, r1)) => Rect {
                c0,
                c1,
                r0,
                r1,
                zlo,
            },
            None => EMPTY_RECT,
        }
    }
}

impl Renderer {
    /// The rasteriser's frame for `p` with ray origin `o`; `None` when the
    /// scene's scale makes the bounds unusable (the caller ray casts then).
    pub(super) fn raster_frame(&self, p: &RenderParams, o: [f64; 3]) -> Option<Frame> {
        let r = &p.pose.r;
        let m = [0, 1, 2].map(|i| [r[0][i], r[1][i], r[2][i]]);
        let minv = inverse(&m)?;
        let scale = self.max_abs_coord + o.iter().fold(0.0f64, |a, x| a.max(x.abs()));
        let slack = 1e-11 * (1.0 + scale);
        if !(slack < NEAR / 4.0) {
            return None;
        }
        let k = &p.k;
        let mut f = Frame {
            minv,
            o,
            slack,
            fx: k.fx,
            fy: k.fy,
            cxo: k.cx - p.offset[0],
            cyo: k.cy - p.offset[1],
            pc: k.cx.abs() + p.offset[0].abs(),
            pr: k.cy.abs() + p.offset[1].abs(),
            mc: 0.0,
            mr: 0.0,
            height: p.height,
            width: p.width,
            verts: Vec::new(),
        };
        // column, row and depth of every vertex, and its |x/z|, |y/z| (0
        // behind Z_CLIP, where the margins below do not apply)
        let (verts, xy): (Vec<[f64; 3]>, Vec<[f64; 2]>) = self
            .mesh
            .positions
            .par_iter()
            .map(|v| {
                let q = f.cam(v);
                if q[2] >= Z_CLIP {
                    // through the reciprocal: within an ulp or two of the
                    // quotients, covered by the pixel rounding allowance
                    let iz = 1.0 / q[2];
                    let (x, y) = (q[0] * iz, q[1] * iz);
                    (
                        [f.fx * x + f.cxo, f.fy * y + f.cyo, q[2]],
                        [x.abs(), y.abs()],
                    )
                } else {
                    ([0.0, 0.0, q[2]], [0.0, 0.0])
                }
            })
            .unzip();
        let (xmax, ymax) = xy
            .iter()
            .fold((0.0f64, 0.0f64), |(a, b), v| (a.max(v[0]), b.max(v[1])));
        // the image of a slack-sized move at depth >= Z_CLIP, |x/z| <= xmax
        let den = Z_CLIP - slack;
        f.mc = f.fx * slack * (1.0 + xmax) / den * (1.0 + 1e-6);
        f.mr = f.fy * slack * (1.0 + ymax) / den * (1.0 + 1e-6);
        if !(f.mc.is_finite() && f.mr.is_finite()) {
            return None;
        }
        f.verts = verts;
        Some(f)
    }

    /// The closest hits of the primary rays of rows `r0 .. r0 + best.len() /
    /// width` (row-major), written into `best` (all `None` on entry); the
    /// rays tested are built into `rays`.
    /// Depth first, nearest lane first; a lane is skipped when its
    /// rectangle misses the band or when every tile of the band it covers
    /// already holds hits strictly nearer than any of its own.
    pub(super) fn raster_band(
        &self,
        f: &Frame,
        gen: &RayGen,
        r0: usize,
        rays: &mut BandRays,
        best: &mut [Option<Hit>],
    ) {
        if self.nodes.is_empty() {
            return;
        }
        let mut stack: Vec<u32> = Vec::with_capacity(64);
        let w = f.width;
        let (b0, b1) = (r0 as u32, (r0 + best.len() / w) as u32);
        let tiles = w.div_ceil(TILE);
        let n = best.len();
        let mut band = Band {
            frame: f,
            gen,
            b0,
            b1,
            rays,
            best,
            best_t: vec![FAR; n],
            tile_max: vec![FAR; tiles],
            dirty: vec![false; tiles],
        };
        stack.push(0);
        let mut lo = [0.0; LANES];
        let mut rects = [EMPTY_RECT; LANES];
        while let Some(ni) = stack.pop() {
            let n = &self.nodes[ni as usize];
            let mut mask = 0u32;
            for l in 0..LANES {
                if n.used >> l & 1 == 0 {
                    continue;
                }
                let mn = [n.min[0][l], n.min[1][l], n.min[2][l]];
                let mx = [n.max[0][l], n.max[1][l], n.max[2][l]];
                let r = f.lane_rect(mn, mx, (b0, b1));
                lo[l] = r.zlo;
                rects[l] = r;
                let live = r.c0 < r.c1 && r.r0 < b1 && r.r1 > b0;
                mask |= (live as u32) << l;
            }
            let (order, k) = nearest_first(mask, &lo);
            let first_push = stack.len();
            for &l in &order[..k] {
                let r = &rects[l];
                if band.occluded(r.c0, r.c1, r.zlo) {
                    continue;
                }
                let c = n.count[l];
                if c > 0 {
                    let s = n.child[l] as usize;
                    for j in s..s + c as usize {
                        band.raster_tri(self, j);
                    }
                } else {
                    stack.push(n.child[l]);
                }
            }
            // nearest inner lane on top of the stack
            stack[first_push..].reverse();
        }
    }
}

/// Columns per tile of a band's coarse depth buffer.
const TILE: usize = 8;

/// One band's rays and best hits so far.
struct Band<'a> {
    frame: &'a Frame,
    gen: &'a RayGen,
    b0: u32,
    b1: u32,
    /// Built when first tested.
    rays: &'a mut BandRays,
    best: &'a mut [Option<Hit>],
    /// `t` of `best` (`FAR` where empty).
    best_t: Vec<f64>,
    /// Per tile of `TILE` columns: at least the largest `best_t` of its
    /// pixels (exact unless `dirty`; `best_t` only decreases).
    tile_max: Vec<f64>,
    dirty: Vec<bool>,
}

impl Band<'_> {
    /// Whether every pixel of columns `c0..c1` of the band already holds a
    /// hit with `t < zlo` (then nothing with `t >= zlo` can be seen there).
    #[inline]
    fn occluded(&mut self, c0: u32, c1: u32, zlo: f64) -> bool {
        let w = self.frame.width;
        for t in c0 as usize / TILE..=(c1 as usize - 1) / TILE {
            if self.tile_max[t] < zlo {
                continue;
            }
            if !self.dirty[t] {
                return false;
            }
            let (a, b) = (t * TILE, ((t + 1) * TILE).min(w));
            let m = self
                .best_t
                .chunks(w)
                .flat_map(|row| &row[a..b])
                .fold(f64::NEG_INFINITY, |m, &x| m.max(x));
            self.tile_max[t] = m;
            self.dirty[t] = false;
            if !(m < zlo) {
                return false;
            }
        }
        true
    }

    /// Test entry `j` of `Renderer::tris` against the band's rays it can be
    /// hit by.
    #[inline]
    fn raster_tri(&mut self, rd: &Renderer, j: usize) {
        let f = self.frame;
        let [ia, ib, ic, id] = rd.leaf_ix[j];
        let [a, b, c] = [ia, ib, ic].map(|i| &f.verts[i as usize]);
        let (c0, c1, r0, r1, zlo);
        if a[2] >= Z_CLIP && b[2] >= Z_CLIP && c[2] >= Z_CLIP {
            zlo = a[2].min(b[2]).min(c[2]) - f.slack;
            (r0, r1) = f.rows(
                a[1].min(b[1]).min(c[1]) - f.mr,
                a[1].max(b[1]).max(c[1]) + f.mr,
            );
            if r0 >= self.b1 || r1 <= self.b0 {
                return;
            }
            (c0, c1) = f.cols(
                a[0].min(b[0]).min(c[0]) - f.mc,
                a[0].max(b[0]).max(c[0]) + f.mc,
            );
        } else {
            // a vertex behind Z_CLIP: the camera-space box of the triangle
            let q = [ia, ib, ic].map(|i| f.cam(&rd.mesh.positions[i as usize]));
            let lo = [0, 1, 2].map(|k| q[0][k].min(q[1][k]).min(q[2][k]) - f.slack);
            let hi = [0, 1, 2].map(|k| q[0][k].max(q[1][k]).max(q[2][k]) + f.slack);
            zlo = lo[2] - f.slack;
            match f.project_box(&lo, &hi, (self.b0, self.b1)) {
                Some(s) => (c0, c1, r0, r1) = s,
                None => return,
            }
        }
        if zlo > FAR {
            return;
        }
        let w = f.width;
        // the vertices as `Tri::v` holds them (read from the mesh: three
        // shared 24-byte entries instead of an 80-byte leaf record)
        let pos = &rd.mesh.positions;
        let v = &[pos[ia as usize], pos[ib as usize], pos[ic as usize]];
        for r in r0.max(self.b0)..r1.min(self.b1) {
            let base = (r - self.b0) as usize * w;
            for col in c0 as usize..c1 as usize {
                let i = base + col;
                if self.best_t[i] < zlo {
                    continue;
                }
                let gen = self.gen;
                let ray = self.rays.get_or_build(i, || gen.pixel(r as usize, col));
                if let Some(h) = dispatch_axes!(ray, intersect(ray, v, id)) {
                    if better(&h, &self.best[i]) {
                        self.best_t[i] = h.t;
                        self.best[i] = Some(h);
                        self.dirty[col / TILE] = true;
                    }
                }
            }
        }
    }
}
