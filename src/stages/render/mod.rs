//! The reference renderer, SPEC 4.4: one ray per pixel, closest hit by a
//! watertight ray-triangle test (Woop, Benthin, Wald 2013) in `f64` in object
//! space, two-sided, ties to the lowest triangle id, `near <= t <= far`;
//! shading v1; `u8` quantisation. An `obvhs` BVH only enumerates candidate
//! triangles; the result equals [`Renderer::render_brute_force`] bit for bit.
//!
//! # Exact definition (what a port implements)
//!
//! Ray of pixel `(r, c)` with sub-sample offset `(sx, sy)` (zero unless
//! supersampling): `x = ((c + ox) + sx - cx) / fx`, `y = ((r + oy) + sy - cy) / fy`,
//! `d_cam = (x, y, 1)`; object space `d = R^T d_cam`, `o = -(R^T t)` (products
//! as [`crate::base::geometry::mat_t_vec`], no FMA).
//!
//! Woop test per triangle `(A, B, C)` (vertex order of the file): `kz` = index
//! of the largest `|d_i|` (first on ties), `kx = (kz+1)%3`, `ky = (kx+1)%3`,
//! swap `kx, ky` if `d[kz] < 0`; `Sx = d[kx]/d[kz]`, `Sy = d[ky]/d[kz]`,
//! `Sz = 1/d[kz]`. `A' = A - o` (per component), `Ax = A'[kx] - Sx A'[kz]`,
//! `Ay = A'[ky] - Sy A'[kz]`, same for B, C. Edge functions
//! `U = Cx By - Cy Bx`, `V = Ax Cy - Ay Cx`, `W = Bx Ay - By Ax`, each as
//! `fl(fl(p) - fl(q))`; when that is exactly `0`, it is replaced by the
//! correctly rounded exact value `fl(err(p) - err(q))`, `err(a b) = a b - fl(a b)`
//! (exact; Dekker's TwoProduct or an FMA), so every sign is exact. Miss if
//! signs are mixed (some `< 0` and some `> 0`), or if `det = (U + V) + W == 0`.
//! `Az = Sz A'[kz]` etc., `T = (U Az + V Bz) + W Cz`, `t = T / det`; hit iff
//! `0.01 <= t <= 10`. Triangles with `n = (B - A) x (C - A)`, `n.n == 0` are
//! degenerate and never hit. Closest hit: smallest `t`, then lowest id.
//! Barycentrics `(b0, b1, b2) = (U/det, V/det, W/det)`; output `[b1, b2]`.
//!
//! Shading v1: `n_hat = n / sqrt(n.n)`, `d_hat = d / sqrt(d.d)`,
//! `s = 0.5 + 0.5 |n_hat . d_hat|`; albedo: texture (if the material has one
//! and the mesh has UVs) at `uv = (b0 uv_A + b1 uv_B) + b2 uv_C`, bilinear:
//! `x = u W - 0.5`, `y = (1 - v) H - 0.5`, `x0 = floor(x)`, `fx = x - x0`,
//! columns `x0 mod W`, `(x0+1) mod W` (repeat), same for rows, texels `u8/255`,
//! `((1-fy)((1-fx) t00 + fx t10)) + (fy((1-fx) t01 + fx t11))`; else `Kd`; else
//! white. Colour `albedo s`, background 0; `u8 = floor(255 clamp(c,0,1) + 0.5)`.
//! Supersampling `S > 1`: sub-sample `(i, j)` at offsets `((i+0.5)/S - 0.5,
//! (j+0.5)/S - 0.5)`, colours summed in row-major `(j, i)` order, divided by
//! `S^2`, then quantised; depth, mask, id and barycentrics always come from the
//! pixel's primary ray.
//!
//! # Why the BVH equals brute force
//!
//! Node boxes are refit in `f64` from the exact vertex coordinates. Because
//! the sign of every edge function is exact, a triangle is accepted only if
//! `(0, 0)` lies in the closed triangle of its rounded sheared vertices, hence
//! in their bounding rectangle; rounding is monotone, so evaluating the same
//! formulas at a box's extreme coordinates bounds the rounded sheared
//! coordinates of every vertex inside the box exactly. `t` is a convex
//! combination of `Az, Bz, Cz` up to a few ulps, bounded by the box's `Az`
//! range widened by `1e-12` relative. A box is skipped only when these
//! rigorous bounds exclude the origin or when its lowest possible `t` is
//! strictly greater than the best `t` so far; ties are then settled by id.

use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;

use crate::base::geometry::{dot, mat_t_vec, Intrinsics, Pose};
use crate::io::mesh::{Mesh, Texture};
use crate::{Error, Real, Result, Tensor};

/// Near limit of visible depth (metres).
pub const NEAR: f64 = 0.01;
/// Far limit of visible depth (metres).
pub const FAR: f64 = 10.0;
/// Triangle id of an empty pixel.
pub const NO_HIT: u32 = u32::MAX;
/// Largest accepted `H * W`.
pub const MAX_PIXELS: u64 = 1 << 26;
/// Largest accepted supersampling factor.
pub const MAX_SUPERSAMPLE: usize = 16;
/// Largest accepted `|coordinate|` of a vertex or of the translation (keeps
/// every product far from overflow, so the exact edge signs hold).
pub const MAX_COORD: f64 = 1e15;

/// Largest accepted `max |R R^T - I|` of a render pose (docs/spec.md 4.4,
/// "Rotation drift").
///
/// The loop multiplies rotations in the working precision without
/// re-orthonormalising, as the released code does, and renders the matrix it
/// has. In float32 each update `R' = dR R` adds a few ulp of 2^-24 to
/// `|R R^T - I|`: about 1e-8 for refiner steps near the identity, 2.7e-7
/// measured for a 0.37 rad step every iteration. Linearly extrapolated over
/// the default `max_iterations` (10 000, [`crate::base::limits::Limits`])
/// that is below 3e-3; `1e-2` leaves a factor 3 on top and still rejects
/// what is not close to a rotation (`2 I` gives 3, a 1 % scale 2e-2);
/// `det R <= 0` (a reflection) is always rejected. Poses given on the
/// command line are checked more strictly (1e-5) by `run`.
pub const ROTATION_TOLERANCE: f64 = 1e-2;

/// What to render.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RenderParams {
    /// Image height `H` (rows).
    pub height: usize,
    /// Image width `W` (columns).
    pub width: usize,
    /// Intrinsics (`1e-6 <= fx, fy <= 1e12`, `|cx|, |cy| <= 1e12`).
    pub k: Intrinsics<f64>,
    /// `TCO`, object to camera; `R` must be a rotation to
    /// [`ROTATION_TOLERANCE`] with `det R > 0`.
    pub pose: Pose<f64>,
    /// Pixel offset `o = (ox, oy)`: pixel `(r, c)` samples `(c + ox, r + oy)`
    /// (`|o| <= 1e6`).
    pub offset: [f64; 2],
    /// Rays per pixel per axis; `1` is the oracle (SPEC 4.4).
    pub supersample: usize,
}

impl RenderParams {
    /// Oracle parameters (`supersample = 1`).
    pub fn new(
        height: usize,
        width: usize,
        k: Intrinsics<f64>,
        pose: Pose<f64>,
        offset: [f64; 2],
    ) -> Self {
        RenderParams {
            height,
            width,
            k,
            pose,
            offset,
            supersample: 1,
        }
    }

    /// Check every field; errors name the offending value.
    pub fn validate(&self) -> Result<()> {
        if self.height == 0 || self.width == 0 {
            return Err(Error::invalid(
                "render size",
                format!("{}x{} (H x W must both be > 0)", self.height, self.width),
            ));
        }
        let n = (self.height as u64).saturating_mul(self.width as u64);
        if n > MAX_PIXELS {
            return Err(Error::Limit {
                what: "render pixels H*W".into(),
                limit: MAX_PIXELS,
                got: n,
            });
        }
        let k = &self.k;
        crate::base::error::ensure_finite("render intrinsics K", &[k.fx, k.fy, k.cx, k.cy])?;
        let f_ok = |f: f64| (1e-6..=1e12).contains(&f);
        if !(f_ok(k.fx) && f_ok(k.fy)) || k.cx.abs() > 1e12 || k.cy.abs() > 1e12 {
            return Err(Error::invalid(
                "render intrinsics K",
                format!(
                    "fx = {}, fy = {}, cx = {}, cy = {} (need 1e-6 <= f <= 1e12, |c| <= 1e12)",
                    k.fx, k.fy, k.cx, k.cy
                ),
            ));
        }
        crate::base::error::ensure_finite("render pose TCO", &self.pose.values())?;
        crate::base::error::ensure_finite("render pixel offset", &self.offset)?;
        if self.offset.iter().any(|x| x.abs() > 1e6) {
            return Err(Error::invalid(
                "render pixel offset",
                format!("{:?} (|o| must be <= 1e6)", self.offset),
            ));
        }
        let r = &self.pose.r;
        let mut err = 0.0f64;
        for i in 0..3 {
            for j in 0..3 {
                let g = dot(&r[i], &r[j]) - if i == j { 1.0 } else { 0.0 };
                err = err.max(g.abs());
            }
        }
        let det = crate::base::geometry::det(r);
        if !(err <= ROTATION_TOLERANCE) || det <= 0.0 {
            return Err(Error::invalid(
                "render pose TCO",
                format!("R is not a rotation (|R R^T - I| = {err:e}, det = {det})"),
            ));
        }
        if self.pose.t.iter().any(|x| x.abs() > MAX_COORD) {
            return Err(Error::invalid(
                "render pose TCO",
                format!("translation {:?} beyond {MAX_COORD:e}", self.pose.t),
            ));
        }
        if self.supersample == 0 || self.supersample > MAX_SUPERSAMPLE {
            return Err(Error::invalid(
                "render supersample",
                format!("{} (must be 1..={MAX_SUPERSAMPLE})", self.supersample),
            ));
        }
        Ok(())
    }
}

/// A rendered image and its geometry buffers, all row-major `H x W`.
#[derive(Debug, Clone, PartialEq)]
pub struct RenderOutput {
    /// Height `H`.
    pub height: usize,
    /// Width `W`.
    pub width: usize,
    /// Quantised colour, `H * W * 3` interleaved RGB.
    pub rgb: Vec<u8>,
    /// Hit `t` = camera depth z in metres; `0` where empty.
    pub depth: Vec<f64>,
    /// True where a triangle is hit.
    pub mask: Vec<bool>,
    /// Hit triangle id; [`NO_HIT`] (`u32::MAX`) where empty.
    pub triangle_id: Vec<u32>,
    /// Barycentrics `[b1, b2]` (weights of the triangle's 2nd and 3rd
    /// vertices); `[0, 0]` where empty.
    pub barycentric: Vec<[f64; 2]>,
}

impl RenderOutput {
    /// The colour as a `3 x H x W` tensor of `u8 / 255` (the network input).
    pub fn rgb_chw<T: Real>(&self) -> Tensor<T> {
        crate::io::picture::hwc_u8_to_chw(&self.rgb, self.height, self.width, 3)
    }

    /// The colour as `3 x H x W` u8 planes (the dump's `render` layout).
    pub fn rgb_planes(&self) -> Vec<u8> {
        let plane = self.width * self.height;
        let mut chw = vec![0u8; 3 * plane];
        for (i, px) in self.rgb.chunks_exact(3).enumerate() {
            for c in 0..3 {
                chw[c * plane + i] = px[c];
            }
        }
        chw
    }

    /// Number of pixels covered by the mesh.
    pub fn hit_count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// The colour as 8-bit RGB PNG bytes.
    pub fn png_bytes(&self) -> Result<Vec<u8>> {
        png_bytes(
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
            &self.rgb,
        )
    }

    /// The mask as 8-bit grey PNG bytes (255 = hit).
    pub fn mask_png_bytes(&self) -> Result<Vec<u8>> {
        let m: Vec<u8> = self.mask.iter().map(|&b| if b { 255 } else { 0 }).collect();
        png_bytes(self.width, self.height, image::ExtendedColorType::L8, &m)
    }

    /// Write the colour as an 8-bit RGB PNG, atomically.
    pub fn save_png(&self, path: &Path) -> Result<()> {
        crate::io::fs::write_atomic(path, &self.png_bytes()?)
    }

    /// Write the mask as an 8-bit grey PNG (255 = hit), atomically.
    pub fn save_mask_png(&self, path: &Path) -> Result<()> {
        crate::io::fs::write_atomic(path, &self.mask_png_bytes()?)
    }
}

use crate::io::picture::png_bytes;

/// A BVH node with `f64` bounds refit from the exact vertex coordinates.
#[derive(Debug, Clone, Copy)]
struct Node {
    min: [f64; 3],
    max: [f64; 3],
    /// Inner: index of the first child (second is `first + 1`). Leaf: first
    /// entry in `Renderer::tris`.
    first: u32,
    /// 0 for an inner node, else the number of triangles in the leaf.
    count: u32,
}

/// A triangle in leaf order.
#[derive(Debug, Clone, Copy)]
struct Tri {
    v: [[f64; 3]; 3],
    id: u32,
}

/// Per-ray constants of the Woop test.
#[derive(Debug, Clone, Copy)]
struct Ray {
    o: [f64; 3],
    d: [f64; 3],
    kx: usize,
    ky: usize,
    kz: usize,
    sx: f64,
    sy: f64,
    sz: f64,
}

impl Ray {
    fn new(o: [f64; 3], d: [f64; 3]) -> Ray {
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

/// A hit: `t`, the edge functions and their sum.
#[derive(Debug, Clone, Copy)]
struct Hit {
    t: f64,
    u: f64,
    v: f64,
    w: f64,
    det: f64,
    id: u32,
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
fn intersect<const KX: usize, const KY: usize, const KZ: usize>(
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
    if !(t >= NEAR && t <= FAR) {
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

/// `(t, id)` lexicographic improvement.
#[inline]
fn better(h: &Hit, best: &Option<Hit>) -> bool {
    match best {
        None => true,
        Some(b) => h.t < b.t || (h.t == b.t && h.id < b.id),
    }
}

/// The renderer of one mesh: its BVH (built once) and per-triangle normals.
pub struct Renderer {
    mesh: Arc<Mesh>,
    nodes: Vec<Node>,
    tris: Vec<Tri>,
    /// Unit geometric normal per triangle id (`None`: degenerate).
    normals: Vec<Option<[f64; 3]>>,
}

impl std::fmt::Debug for Renderer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Renderer")
            .field("triangles", &self.mesh.triangles.len())
            .field("bvh_nodes", &self.nodes.len())
            .field("bvh_triangles", &self.tris.len())
            .finish()
    }
}

fn tri_vertices(mesh: &Mesh, tri: &[u32; 3]) -> [[f64; 3]; 3] {
    [
        mesh.positions[tri[0] as usize],
        mesh.positions[tri[1] as usize],
        mesh.positions[tri[2] as usize],
    ]
}

fn normal_of(v: &[[f64; 3]; 3]) -> Option<[f64; 3]> {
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
    /// Validate the mesh and build its BVH (obvhs PLOC, then `f64` refit).
    pub fn new(mesh: Arc<Mesh>) -> Result<Renderer> {
        mesh.validate()?;
        if let Some((i, p)) = mesh
            .positions
            .iter()
            .enumerate()
            .find(|(_, p)| p.iter().any(|x| x.abs() > MAX_COORD))
        {
            return Err(Error::invalid(
                "mesh vertex",
                format!("vertex {i} {p:?} beyond {MAX_COORD:e}"),
            ));
        }
        let normals: Vec<Option<[f64; 3]>> = mesh
            .triangles
            .par_iter()
            .map(|t| normal_of(&tri_vertices(&mesh, t)))
            .collect();
        let live: Vec<u32> = (0..mesh.triangles.len() as u32)
            .filter(|&i| normals[i as usize].is_some())
            .collect();
        let (nodes, tris) = build_bvh(&mesh, &live);
        Ok(Renderer {
            mesh,
            nodes,
            tris,
            normals,
        })
    }

    /// The mesh.
    pub fn mesh(&self) -> &Mesh {
        &self.mesh
    }

    /// The shared mesh handle.
    pub fn mesh_arc(&self) -> Arc<Mesh> {
        self.mesh.clone()
    }

    /// Number of BVH nodes (0 when every triangle is degenerate).
    pub fn bvh_node_count(&self) -> usize {
        self.nodes.len()
    }

    /// Render with the BVH (parallel over rows; bitwise independent of the
    /// thread count).
    pub fn render(&self, p: &RenderParams) -> Result<RenderOutput> {
        self.render_with(p, false)
    }

    /// Render by testing every triangle for every ray: the definition the
    /// BVH path must equal bit for bit (slow; for tests).
    pub fn render_brute_force(&self, p: &RenderParams) -> Result<RenderOutput> {
        self.render_with(p, true)
    }

    fn closest_brute(&self, ray: &Ray) -> Option<Hit> {
        let f = |r: &Ray| dispatch_axes!(r, brute_k(self, r));
        f(ray)
    }

    fn closest_bvh(&self, ray: &Ray, stack: &mut Vec<(u32, f64)>) -> Option<Hit> {
        dispatch_axes!(ray, bvh_k(self, ray, stack))
    }
}

fn brute_k<const KX: usize, const KY: usize, const KZ: usize>(
    this: &Renderer,
    ray: &Ray,
) -> Option<Hit> {
    this.closest_brute_k::<KX, KY, KZ>(ray)
}

fn bvh_k<const KX: usize, const KY: usize, const KZ: usize>(
    this: &Renderer,
    ray: &Ray,
    stack: &mut Vec<(u32, f64)>,
) -> Option<Hit> {
    this.closest_bvh_k::<KX, KY, KZ>(ray, stack)
}

impl Renderer {
    fn closest_brute_k<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        ray: &Ray,
    ) -> Option<Hit> {
        let mut best = None;
        for (i, tri) in self.mesh.triangles.iter().enumerate() {
            if self.normals[i].is_none() {
                continue;
            }
            let v = tri_vertices(&self.mesh, tri);
            if let Some(h) = intersect::<KX, KY, KZ>(ray, &v, i as u32) {
                if better(&h, &best) {
                    best = Some(h);
                }
            }
        }
        best
    }

    /// Rigorous box test (module doc); returns the lowest possible `t`.
    #[inline(always)]
    fn node_bound<const KX: usize, const KY: usize, const KZ: usize>(
        ray: &Ray,
        n: &Node,
        best_t: f64,
    ) -> Option<f64> {
        let (kx, ky, kz) = (KX, KY, KZ);
        let o = &ray.o;
        let zl = n.min[kz] - o[kz];
        let zh = n.max[kz] - o[kz];
        let (z0, z1) = if ray.sz >= 0.0 {
            (ray.sz * zl, ray.sz * zh)
        } else {
            (ray.sz * zh, ray.sz * zl)
        };
        let m = 1e-12 * z0.abs().max(z1.abs());
        let lo = z0 - m;
        let (a0, a1) = if ray.sx >= 0.0 {
            (ray.sx * zl, ray.sx * zh)
        } else {
            (ray.sx * zh, ray.sx * zl)
        };
        let (b0, b1) = if ray.sy >= 0.0 {
            (ray.sy * zl, ray.sy * zh)
        } else {
            (ray.sy * zh, ray.sy * zl)
        };
        // evaluated without short-circuit: one unpredictable branch per box
        let miss = (z1 + m < NEAR)
            | (lo > best_t)
            | ((n.min[kx] - o[kx]) - a1 > 0.0)
            | ((n.max[kx] - o[kx]) - a0 < 0.0)
            | ((n.min[ky] - o[ky]) - b1 > 0.0)
            | ((n.max[ky] - o[ky]) - b0 < 0.0);
        if miss {
            None
        } else {
            Some(lo)
        }
    }

    fn closest_bvh_k<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        ray: &Ray,
        stack: &mut Vec<(u32, f64)>,
    ) -> Option<Hit> {
        let mut best: Option<Hit> = None;
        let mut best_t = FAR;
        if self.nodes.is_empty() {
            return None;
        }
        stack.clear();
        if let Some(lo) = Self::node_bound::<KX, KY, KZ>(ray, &self.nodes[0], best_t) {
            stack.push((0, lo));
        }
        while let Some((ni, lo)) = stack.pop() {
            if lo > best_t {
                continue;
            }
            let n = &self.nodes[ni as usize];
            if n.count > 0 {
                let s = n.first as usize;
                for tri in &self.tris[s..s + n.count as usize] {
                    if let Some(h) = intersect::<KX, KY, KZ>(ray, &tri.v, tri.id) {
                        if better(&h, &best) {
                            best_t = h.t;
                            best = Some(h);
                        }
                    }
                }
            } else {
                let c0 = n.first;
                let c1 = n.first + 1;
                let h0 = Self::node_bound::<KX, KY, KZ>(ray, &self.nodes[c0 as usize], best_t);
                let h1 = Self::node_bound::<KX, KY, KZ>(ray, &self.nodes[c1 as usize], best_t);
                match (h0, h1) {
                    (Some(l0), Some(l1)) => {
                        if l0 <= l1 {
                            stack.push((c1, l1));
                            stack.push((c0, l0));
                        } else {
                            stack.push((c0, l0));
                            stack.push((c1, l1));
                        }
                    }
                    (Some(l0), None) => stack.push((c0, l0)),
                    (None, Some(l1)) => stack.push((c1, l1)),
                    (None, None) => {}
                }
            }
        }
        best
    }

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
    fn shade(&self, ray: &Ray, h: &Option<Hit>) -> [f64; 3] {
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

    fn render_with(&self, p: &RenderParams, brute: bool) -> Result<RenderOutput> {
        p.validate()?;
        let (h, w) = (p.height, p.width);
        let r = &p.pose.r;
        let q = mat_t_vec(r, &p.pose.t);
        let o = [-q[0], -q[1], -q[2]];
        let k = p.k;
        let s = p.supersample;
        let sub: Vec<f64> = (0..s).map(|i| (i as f64 + 0.5) / s as f64 - 0.5).collect();
        let ray_at = |x: f64, y: f64| {
            let dc = [(x - k.cx) / k.fx, (y - k.cy) / k.fy, 1.0];
            Ray::new(o, mat_t_vec(r, &dc))
        };
        #[derive(Clone, Copy, Default)]
        struct Px {
            rgb: [u8; 3],
            depth: f64,
            id: u32,
            bary: [f64; 2],
        }
        let mut px = vec![Px::default(); h * w];
        px.par_chunks_mut(w).enumerate().for_each(|(row, out)| {
            let mut stack = Vec::with_capacity(64);
            let mut closest = |ray: &Ray| {
                if brute {
                    self.closest_brute(ray)
                } else {
                    self.closest_bvh(ray, &mut stack)
                }
            };
            let y = row as f64 + p.offset[1];
            for (col, o) in out.iter_mut().enumerate() {
                let x = col as f64 + p.offset[0];
                let ray = ray_at(x, y);
                let hit = closest(&ray);
                let c = if s == 1 {
                    self.shade(&ray, &hit)
                } else {
                    let mut acc = [0.0f64; 3];
                    for &sj in &sub {
                        for &si in &sub {
                            let sray = ray_at(x + si, y + sj);
                            let sh = closest(&sray);
                            let c = self.shade(&sray, &sh);
                            acc = [acc[0] + c[0], acc[1] + c[1], acc[2] + c[2]];
                        }
                    }
                    let n = (s * s) as f64;
                    [acc[0] / n, acc[1] / n, acc[2] / n]
                };
                o.rgb = c.map(quantize);
                match hit {
                    Some(hh) => {
                        o.depth = hh.t;
                        o.id = hh.id;
                        o.bary = [hh.v / hh.det, hh.w / hh.det];
                    }
                    None => {
                        o.depth = 0.0;
                        o.id = NO_HIT;
                        o.bary = [0.0; 2];
                    }
                }
            }
        });
        let mut out = RenderOutput {
            height: h,
            width: w,
            rgb: Vec::with_capacity(3 * h * w),
            depth: Vec::with_capacity(h * w),
            mask: Vec::with_capacity(h * w),
            triangle_id: Vec::with_capacity(h * w),
            barycentric: Vec::with_capacity(h * w),
        };
        for q in &px {
            out.rgb.extend_from_slice(&q.rgb);
            out.depth.push(q.depth);
            out.mask.push(q.id != NO_HIT);
            out.triangle_id.push(q.id);
            out.barycentric.push(q.bary);
        }
        Ok(out)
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
    (255.0 * c + 0.5).floor() as u8
}

/// Bilinear `map_Kd` lookup at OBJ texture coordinates `(u, v)` (module doc:
/// texel centres at half-integers, `v` flipped, repeat wrap, `u8 / 255`).
pub fn sample_bilinear(tex: &Texture, u: f64, v: f64) -> [f64; 3] {
    let (tw, th) = (tex.width as f64, tex.height as f64);
    let x = u * tw - 0.5;
    let y = (1.0 - v) * th - 0.5;
    let x0 = x.floor();
    let y0 = y.floor();
    let fx = x - x0;
    let fy = y - y0;
    let c0 = x0.rem_euclid(tw) as usize;
    let c1 = (x0 + 1.0).rem_euclid(tw) as usize;
    let r0 = y0.rem_euclid(th) as usize;
    let r1 = (y0 + 1.0).rem_euclid(th) as usize;
    let t = |r: usize, c: usize, ch: usize| tex.rgb[3 * (r * tex.width + c) + ch] as f64 / 255.0;
    let mut out = [0.0; 3];
    for (ch, o) in out.iter_mut().enumerate() {
        let top = (1.0 - fx) * t(r0, c0, ch) + fx * t(r0, c1, ch);
        let bot = (1.0 - fx) * t(r1, c0, ch) + fx * t(r1, c1, ch);
        *o = (1.0 - fy) * top + fy * bot;
    }
    out
}

/// Build the BVH over the non-degenerate triangles `live`: obvhs PLOC on
/// `f32` boxes for the topology, then `f64` bounds refit from the vertices.
fn build_bvh(mesh: &Mesh, live: &[u32]) -> (Vec<Node>, Vec<Tri>) {
    let tri = |i: u32| Tri {
        v: tri_vertices(mesh, &mesh.triangles[i as usize]),
        id: i,
    };
    if live.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let mut nodes: Vec<Node>;
    let mut tris: Vec<Tri>;
    if live.len() <= 4 {
        tris = live.iter().map(|&i| tri(i)).collect();
        nodes = vec![Node {
            min: [0.0; 3],
            max: [0.0; 3],
            first: 0,
            count: tris.len() as u32,
        }];
    } else {
        let aabbs: Vec<obvhs::aabb::Aabb> = live
            .par_iter()
            .map(|&i| {
                let v = tri_vertices(mesh, &mesh.triangles[i as usize]);
                let mut lo = [f32::INFINITY; 3];
                let mut hi = [f32::NEG_INFINITY; 3];
                for p in &v {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k] as f32);
                        hi[k] = hi[k].max(p[k] as f32);
                    }
                }
                obvhs::aabb::Aabb::new(glam::Vec3A::from(lo), glam::Vec3A::from(hi))
            })
            .collect();
        let mut t = std::time::Duration::ZERO;
        let bvh =
            obvhs::bvh2::builder::build_bvh2(&aabbs, obvhs::BvhBuildParams::fast_build(), &mut t);
        nodes = Vec::with_capacity(bvh.nodes.len());
        tris = Vec::with_capacity(live.len());
        for n in &bvh.nodes {
            if n.prim_count > 0 {
                let s = n.first_index as usize;
                let first = tris.len() as u32;
                for &pi in &bvh.primitive_indices[s..s + n.prim_count as usize] {
                    tris.push(tri(live[pi as usize]));
                }
                nodes.push(Node {
                    min: [0.0; 3],
                    max: [0.0; 3],
                    first,
                    count: n.prim_count,
                });
            } else {
                nodes.push(Node {
                    min: [0.0; 3],
                    max: [0.0; 3],
                    first: n.first_index,
                    count: 0,
                });
            }
        }
    }
    // f64 refit: children before parents via an explicit post-order.
    let mut order = Vec::with_capacity(nodes.len());
    let mut stack = vec![0u32];
    while let Some(i) = stack.pop() {
        order.push(i);
        let n = nodes[i as usize];
        if n.count == 0 {
            stack.push(n.first);
            stack.push(n.first + 1);
        }
    }
    for &i in order.iter().rev() {
        let n = nodes[i as usize];
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        if n.count > 0 {
            for t in &tris[n.first as usize..(n.first + n.count) as usize] {
                for p in &t.v {
                    for k in 0..3 {
                        lo[k] = lo[k].min(p[k]);
                        hi[k] = hi[k].max(p[k]);
                    }
                }
            }
        } else {
            for c in [n.first, n.first + 1] {
                let cn = &nodes[c as usize];
                for k in 0..3 {
                    lo[k] = lo[k].min(cn.min[k]);
                    hi[k] = hi[k].max(cn.max[k]);
                }
            }
        }
        nodes[i as usize].min = lo;
        nodes[i as usize].max = hi;
    }
    // Every live triangle must be reachable exactly once (guards against any
    // surprise in the obvhs layout); otherwise fall back to one leaf.
    let mut seen = vec![false; mesh.triangles.len()];
    let mut reached = 0usize;
    for &i in &order {
        let n = nodes[i as usize];
        if n.count > 0 {
            for t in &tris[n.first as usize..(n.first + n.count) as usize] {
                if !std::mem::replace(&mut seen[t.id as usize], true) {
                    reached += 1;
                }
            }
        }
    }
    if reached != live.len() {
        let tris: Vec<Tri> = live.iter().map(|&i| tri(i)).collect();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for t in &tris {
            for p in &t.v {
                for k in 0..3 {
                    lo[k] = lo[k].min(p[k]);
                    hi[k] = hi[k].max(p[k]);
                }
            }
        }
        let node = Node {
            min: lo,
            max: hi,
            first: 0,
            count: tris.len() as u32,
        };
        return (vec![node], tris);
    }
    (nodes, tris)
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
