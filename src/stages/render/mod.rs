//! The reference renderer, SPEC 4.4: one ray per pixel, closest hit by a
//! watertight ray-triangle test (Woop, Benthin, Wald 2013) in `f64` in object
//! space, two-sided, ties to the lowest triangle id, `near <= t <= far`;
//! shading v1; `u8` quantisation. The primary rays' hits are found by
//! rasterising (`raster.rs`: each triangle tested at the pixels its
//! camera-space region can project to, BVH lanes culled by the band and by
//! nearer hits), sub-samples by the BVH ray caster (`bvh.rs`); both only
//! choose which (ray, triangle) pairs to test, and the result equals
//! [`Renderer::render_brute_force`] bit for bit.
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
//! Rays traced together in a packet (`bvh.rs`) keep this per ray: a node is
//! skipped only when every ray of the packet may skip it, and a ray tests a
//! leaf's triangles only when its own box test of the leaf passed, so each
//! ray tests at least the triangles its single-ray traversal tests. The
//! rasteriser's bounds and why they are rigorous are in `raster.rs`.

mod bvh;
mod raster;
mod ray;
mod shade;

pub use shade::{quantize, sample_bilinear};

use std::path::Path;
use std::sync::Arc;

use rayon::prelude::*;

use crate::base::geometry::{dot, mat_t_vec, Intrinsics, Pose};
use crate::io::mesh::Mesh;
use crate::io::picture::{png_bytes, Picture};
use crate::io::safetensors::{serialize, Data, NamedTensor};
use crate::{Error, Result};

use bvh::{build_bvh, tri_vertices, Node4, Tri};
use ray::{BandRays, Hit, Ray, RayGen};
use shade::normal_of;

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
    /// Quantised colour, `H x W` RGB (its `3 x H x W` tensor, u8 planes
    /// and PNG bytes are [`Picture`] methods).
    pub image: Picture,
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
    /// Number of pixels covered by the mesh.
    pub fn hit_count(&self) -> usize {
        self.mask.iter().filter(|&&m| m).count()
    }

    /// The mask as 8-bit grey PNG bytes (255 = hit).
    pub fn mask_png_bytes(&self) -> Result<Vec<u8>> {
        let m: Vec<u8> = self.mask.iter().map(|&b| if b { 255 } else { 0 }).collect();
        png_bytes(self.width, self.height, image::ExtendedColorType::L8, &m)
    }

    /// Write the mask as an 8-bit grey PNG (255 = hit), atomically.
    pub fn save_mask_png(&self, path: &Path) -> Result<()> {
        crate::io::fs::write_atomic(path, &self.mask_png_bytes()?)
    }

    /// The depth as an `H x W` float64 `.npy` file's bytes.
    pub fn depth_npy_bytes(&self) -> Vec<u8> {
        crate::io::npy::f64_bytes(&[self.height, self.width], &self.depth)
    }

    /// The depth as a safetensors file's bytes: `depth`, `H x W` float64.
    pub fn depth_safetensors_bytes(&self) -> Result<Vec<u8>> {
        serialize(&[self.depth_tensor()], None)
    }

    /// The geometry buffers as a safetensors file's bytes: `triangle_id`
    /// (`H x W` u32, [`NO_HIT`] where empty), `barycentric` (`H x W x 2`
    /// float64) and `depth` (`H x W` float64).
    pub fn ids_safetensors_bytes(&self) -> Result<Vec<u8>> {
        let (h, w) = (self.height, self.width);
        let bary: Vec<f64> = self
            .barycentric
            .iter()
            .flat_map(|b| b.iter().copied())
            .collect();
        serialize(
            &[
                NamedTensor {
                    name: "triangle_id".into(),
                    shape: vec![h, w],
                    data: Data::U32(self.triangle_id.clone()),
                },
                NamedTensor {
                    name: "barycentric".into(),
                    shape: vec![h, w, 2],
                    data: Data::F64(bary),
                },
                self.depth_tensor(),
            ],
            None,
        )
    }

    fn depth_tensor(&self) -> NamedTensor {
        NamedTensor {
            name: "depth".into(),
            shape: vec![self.height, self.width],
            data: Data::F64(self.depth.clone()),
        }
    }
}

/// The renderer of one mesh: its BVH (built once) and per-triangle normals.
pub struct Renderer {
    mesh: Arc<Mesh>,
    nodes: Vec<Node4>,
    tris: Vec<Tri>,
    /// Unit geometric normal per triangle id (`None`: degenerate).
    normals: Vec<Option<[f64; 3]>>,
    /// Largest `|coordinate|` of a vertex (the rasteriser's rounding scale).
    max_abs_coord: f64,
    /// Per entry of `tris`: its vertex indices and triangle id (what the
    /// rasteriser reads per triangle: 16 bytes, not the 80 of a `Tri`).
    leaf_ix: Vec<[u32; 4]>,
}

/// How the primary rays' hits are found (all give the same bits).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Visibility {
    /// Rasterised with BVH culling (`raster.rs`).
    Raster,
    /// The BVH ray caster (`bvh.rs`).
    RayCast,
    /// Every triangle for every ray (the definition).
    BruteForce,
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
        let max_abs_coord = mesh
            .positions
            .iter()
            .flatten()
            .fold(0.0f64, |a, x| a.max(x.abs()));
        let leaf_ix = tris
            .iter()
            .map(|t| {
                let [a, b, c] = mesh.triangles[t.id as usize];
                [a, b, c, t.id]
            })
            .collect();
        Ok(Renderer {
            mesh,
            nodes,
            tris,
            normals,
            max_abs_coord,
            leaf_ix,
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

    /// Render (parallel over bands of rows; bitwise independent of the
    /// thread count). The primary rays' hits come from the rasteriser
    /// (`raster.rs`: triangle by triangle, the BVH culling), sub-samples
    /// from the BVH ray caster; both equal [`Renderer::render_brute_force`].
    pub fn render(&self, p: &RenderParams) -> Result<RenderOutput> {
        self.render_with(p, Visibility::Raster)
    }

    /// Render with the BVH ray caster for every ray (the renderer before
    /// the rasteriser; the same bits; for cross-checks and benchmarks).
    pub fn render_ray_cast(&self, p: &RenderParams) -> Result<RenderOutput> {
        self.render_with(p, Visibility::RayCast)
    }

    /// Render by testing every triangle for every ray: the definition the
    /// BVH path must equal bit for bit (slow; for tests).
    pub fn render_brute_force(&self, p: &RenderParams) -> Result<RenderOutput> {
        self.render_with(p, Visibility::BruteForce)
    }

    /// The closest hits of one row's primary rays by the BVH ray caster,
    /// traced in packets of `PACKET` neighbours (the same hits, bvh.rs).
    fn ray_cast_row(&self, rays: &[Ray], hits: &mut Vec<Option<Hit>>, stack: &mut Vec<(u32, f64)>) {
        let mut col = 0;
        while col < rays.len() {
            if let Some(packet) = rays.get(col..col + bvh::PACKET) {
                let packet: &[Ray; bvh::PACKET] = packet.try_into().expect("PACKET rays");
                if let Some(hs) = self.closest_bvh_packet(packet, stack) {
                    hits.extend(hs);
                    col += bvh::PACKET;
                    continue;
                }
            }
            hits.push(self.closest_bvh(&rays[col], stack));
            col += 1;
        }
    }

    fn render_with(&self, p: &RenderParams, vis: Visibility) -> Result<RenderOutput> {
        p.validate()?;
        let (h, w) = (p.height, p.width);
        let r = &p.pose.r;
        let q = mat_t_vec(r, &p.pose.t);
        let o = [-q[0], -q[1], -q[2]];
        let s = p.supersample;
        let sub: Vec<f64> = (0..s).map(|i| (i as f64 + 0.5) / s as f64 - 0.5).collect();
        let gen = RayGen {
            o,
            r: *r,
            k: p.k,
            offset: p.offset,
        };
        // the rasteriser's frame (None: ray cast, see raster.rs)
        let frame = match vis {
            Visibility::Raster => self.raster_frame(p, o),
            _ => None,
        };
        let brute = vis == Visibility::BruteForce;
        // Every output array written in place, band by band (no per-pixel
        // staging buffer to fill and copy).
        let band = raster::BAND;
        let mut rgb = vec![0u8; 3 * h * w];
        let mut depth = vec![0.0f64; h * w];
        let mut triangle_id = vec![NO_HIT; h * w];
        let mut barycentric = vec![[0.0f64; 2]; h * w];
        rgb.par_chunks_mut(3 * w * band)
            .zip(depth.par_chunks_mut(w * band))
            .zip(triangle_id.par_chunks_mut(w * band))
            .zip(barycentric.par_chunks_mut(w * band))
            .enumerate()
            .for_each(|(b, (((rgb, depth), ids), bary))| {
                let r0 = b * band;
                let n = depth.len();
                let mut stack = Vec::with_capacity(64);
                // The band's primary rays (row-major; the rasteriser builds
                // those it tests, which include every hit pixel's), then
                // their hits.
                let mut hits: Vec<Option<Hit>> = Vec::with_capacity(n);
                let rays = if let (Some(f), false) = (&frame, brute) {
                    let mut rays = BandRays::new(n);
                    hits.resize(n, None);
                    self.raster_band(f, &gen, r0, &mut rays, &mut hits);
                    rays
                } else {
                    let rays = BandRays::all(n, |i| gen.pixel(r0 + i / w, i % w));
                    let all = rays.as_slice();
                    if brute {
                        hits.extend(all.iter().map(|ray| self.closest_brute(ray)));
                    } else {
                        for row in all.chunks(w) {
                            self.ray_cast_row(row, &mut hits, &mut stack);
                        }
                    }
                    rays
                };
                let closest = |ray: &Ray, stack: &mut Vec<(u32, f64)>| {
                    if brute {
                        self.closest_brute(ray)
                    } else {
                        self.closest_bvh(ray, stack)
                    }
                };
                for (i, hit) in hits.iter().enumerate() {
                    let c = if s == 1 {
                        match (hit, rays.get(i)) {
                            (Some(_), Some(ray)) => self.shade(ray, hit),
                            _ => [0.0; 3],
                        }
                    } else {
                        let x = (i % w) as f64 + p.offset[0];
                        let y = (r0 + i / w) as f64 + p.offset[1];
                        let mut acc = [0.0f64; 3];
                        for &sj in &sub {
                            for &si in &sub {
                                let sray = gen.at(x + si, y + sj);
                                let sh = closest(&sray, &mut stack);
                                let c = self.shade(&sray, &sh);
                                acc = [acc[0] + c[0], acc[1] + c[1], acc[2] + c[2]];
                            }
                        }
                        let n = (s * s) as f64;
                        [acc[0] / n, acc[1] / n, acc[2] / n]
                    };
                    if c != [0.0; 3] {
                        // (the buffer is 0 already: quantize(0) = 0)
                        rgb[3 * i..3 * i + 3].copy_from_slice(&c.map(quantize));
                    }
                    // empty pixels keep depth 0, NO_HIT and [0, 0]
                    if let Some(hh) = hit {
                        depth[i] = hh.t;
                        ids[i] = hh.id;
                        bary[i] = [hh.v / hh.det, hh.w / hh.det];
                    }
                }
            });
        let mask = triangle_id.iter().map(|&id| id != NO_HIT).collect();
        let out = RenderOutput {
            height: h,
            width: w,
            image: Picture {
                width: w,
                height: h,
                rgb,
            },
            depth,
            mask,
            triangle_id,
            barycentric,
        };
        Ok(out)
    }
}
