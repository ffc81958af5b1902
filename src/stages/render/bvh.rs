//! The BVH of the renderer (docs/spec.md 4.4): obvhs PLOC on `f32` boxes for
//! the topology only, `f64` node bounds refit from the exact vertex
//! coordinates, collapsed into a 4-wide tree ([`Node4`]: each node holds the
//! boxes of up to four children side by side, tested together), and the
//! rigorous traversal whose result equals the brute force loop bit for bit.
//! The argument ("Why the BVH equals brute force") is in the doc of
//! [`super`]; the per-triangle test is [`super::ray`]. The tree's shape only
//! decides which triangles are tested, never a result: the box test is the
//! same rigorous bound for every lane.

use rayon::prelude::*;

use super::ray::{better, dispatch_axes, intersect, Hit, Ray};
use super::{Renderer, FAR, NEAR};
use crate::io::mesh::Mesh;

/// A BVH node with `f64` bounds refit from the exact vertex coordinates.
#[derive(Debug, Clone, Copy)]
pub(super) struct Node {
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
pub(super) struct Tri {
    pub(super) v: [[f64; 3]; 3],
    pub(super) id: u32,
}

/// Lanes of a [`Node4`].
pub(super) const LANES: usize = 4;

/// `Node4::count` of an unused lane.
const EMPTY: u32 = u32::MAX;

/// A node of the 4-wide BVH: the `f64` boxes of up to four children, one
/// lane each (structure of arrays, so the four box tests vectorise).
#[derive(Debug, Clone, Copy)]
pub(super) struct Node4 {
    /// `min[axis][lane]`.
    pub(super) min: [[f64; LANES]; 3],
    /// `max[axis][lane]`.
    pub(super) max: [[f64; LANES]; 3],
    /// Inner lane: index of the child `Node4`. Leaf lane: first entry in
    /// `Renderer::tris`.
    pub(super) child: [u32; LANES],
    /// 0 for an inner lane, [`EMPTY`] for an unused one, else the number of
    /// triangles of the leaf.
    pub(super) count: [u32; LANES],
    /// Bit `l` set iff lane `l` is used.
    pub(super) used: u32,
}

/// The three vertices of `tri`, in the file's order.
pub(super) fn tri_vertices(mesh: &Mesh, tri: &[u32; 3]) -> [[f64; 3]; 3] {
    [
        mesh.positions[tri[0] as usize],
        mesh.positions[tri[1] as usize],
        mesh.positions[tri[2] as usize],
    ]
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
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { bvh_k_avx2::<KX, KY, KZ>(this, ray, stack) };
    }
    this.closest_bvh_k::<KX, KY, KZ>(ray, stack)
}

/// [`bvh_k`] compiled for AVX2, so that the four lanes of a box test run as
/// one vector. The same IEEE operations either way (Rust never fuses a
/// multiply and an add on its own), so the bits do not depend on it.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn bvh_k_avx2<const KX: usize, const KY: usize, const KZ: usize>(
    this: &Renderer,
    ray: &Ray,
    stack: &mut Vec<(u32, f64)>,
) -> Option<Hit> {
    this.closest_bvh_k::<KX, KY, KZ>(ray, stack)
}

/// Rays traced together by [`Renderer::closest_bvh_packet`].
pub(super) const PACKET: usize = 4;

fn packet_k<const KX: usize, const KY: usize, const KZ: usize>(
    this: &Renderer,
    rays: &[Ray; PACKET],
    stack: &mut Vec<(u32, f64)>,
) -> [Option<Hit>; PACKET] {
    #[cfg(target_arch = "x86_64")]
    if std::arch::is_x86_feature_detected!("avx2") {
        // SAFETY: the CPU has AVX2 (checked just above).
        return unsafe { packet_k_avx2::<KX, KY, KZ>(this, rays, stack) };
    }
    this.closest_packet_k::<KX, KY, KZ>(rays, stack)
}

/// [`packet_k`] compiled for AVX2 (same operations, see [`bvh_k_avx2`]).
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn packet_k_avx2<const KX: usize, const KY: usize, const KZ: usize>(
    this: &Renderer,
    rays: &[Ray; PACKET],
    stack: &mut Vec<(u32, f64)>,
) -> [Option<Hit>; PACKET] {
    this.closest_packet_k::<KX, KY, KZ>(rays, stack)
}

impl Renderer {
    /// Closest hit by testing every non-degenerate triangle (the definition).
    pub(super) fn closest_brute(&self, ray: &Ray) -> Option<Hit> {
        dispatch_axes!(ray, brute_k(self, ray))
    }

    /// Closest hit through the BVH; equals [`Renderer::closest_brute`].
    pub(super) fn closest_bvh(&self, ray: &Ray, stack: &mut Vec<(u32, f64)>) -> Option<Hit> {
        dispatch_axes!(ray, bvh_k(self, ray, stack))
    }

    /// The closest hits of [`PACKET`] rays, traced together through the
    /// BVH (one node visit serves every ray whose box test passes); each
    /// equals [`Renderer::closest_bvh`] of its ray. `None` when the rays do
    /// not share one axis permutation (trace them one by one then).
    pub(super) fn closest_bvh_packet(
        &self,
        rays: &[Ray; PACKET],
        stack: &mut Vec<(u32, f64)>,
    ) -> Option<[Option<Hit>; PACKET]> {
        let axes = |r: &Ray| (r.kx, r.ky, r.kz);
        if rays.iter().any(|r| axes(r) != axes(&rays[0])) {
            return None;
        }
        Some(dispatch_axes!(rays[0], packet_k(self, rays, stack)))
    }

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

    /// The rigorous box test (module doc) of the four lanes of `n` at once:
    /// lane `l` may hold the closest hit only if bit `l` of the result is set,
    /// and then `lo[l]` is the lowest `t` any hit inside it can have. Every
    /// lane runs the same operations as a scalar test would (the choice by
    /// the ray's signs is made once, outside the lanes).
    #[inline(always)]
    fn node4_bound<const KX: usize, const KY: usize, const KZ: usize>(
        ray: &Ray,
        n: &Node4,
        best_t: f64,
        lo: &mut [f64; LANES],
    ) -> u32 {
        let (kx, ky, kz) = (KX, KY, KZ);
        let o = &ray.o;
        let pick = |s: f64| {
            if s >= 0.0 {
                (&n.min[kz], &n.max[kz])
            } else {
                (&n.max[kz], &n.min[kz])
            }
        };
        // the z extremes each product is lowest / highest at
        let (zs0, zs1) = pick(ray.sz);
        let (zx0, zx1) = pick(ray.sx);
        let (zy0, zy1) = pick(ray.sy);
        let mut mask = 0u32;
        for l in 0..LANES {
            let z0 = ray.sz * (zs0[l] - o[kz]);
            let z1 = ray.sz * (zs1[l] - o[kz]);
            let m = 1e-12 * z0.abs().max(z1.abs());
            lo[l] = z0 - m;
            let a0 = ray.sx * (zx0[l] - o[kz]);
            let a1 = ray.sx * (zx1[l] - o[kz]);
            let b0 = ray.sy * (zy0[l] - o[kz]);
            let b1 = ray.sy * (zy1[l] - o[kz]);
            let miss = (z1 + m < NEAR)
                | (lo[l] > best_t)
                | ((n.min[kx][l] - o[kx]) - a1 > 0.0)
                | ((n.max[kx][l] - o[kx]) - a0 < 0.0)
                | ((n.min[ky][l] - o[ky]) - b1 > 0.0)
                | ((n.max[ky][l] - o[ky]) - b0 < 0.0);
            mask |= ((!miss) as u32) << l;
        }
        mask & n.used
    }

    /// [`Renderer::closest_bvh_k`] for a packet. A node is visited when any
    /// ray's rigorous box test passes; for each ray a leaf's triangles are
    /// tested only if that ray's test of the leaf passed, and a node is
    /// skipped only when its lowest `t` over the packet's rays is above
    /// every ray's best `t` (so above each ray's own bound). Each ray thus
    /// tests every triangle its single-ray traversal could not skip, and
    /// keeps the least `(t, id)`: the same hit.
    #[inline(always)]
    fn closest_packet_k<const KX: usize, const KY: usize, const KZ: usize>(
        &self,
        rays: &[Ray; PACKET],
        stack: &mut Vec<(u32, f64)>,
    ) -> [Option<Hit>; PACKET] {
        let mut best: [Option<Hit>; PACKET] = [None; PACKET];
        let mut best_t = [FAR; PACKET];
        if self.nodes.is_empty() {
            return best;
        }
        stack.clear();
        stack.push((0, f64::NEG_INFINITY));
        let mut lo = [[0.0; LANES]; PACKET];
        let mut masks = [0u32; PACKET];
        while let Some((ni, node_lo)) = stack.pop() {
            let worst = best_t.iter().fold(f64::NEG_INFINITY, |a, &b| a.max(b));
            if node_lo > worst {
                continue;
            }
            let n = &self.nodes[ni as usize];
            let mut any = 0u32;
            for r in 0..PACKET {
                masks[r] = Self::node4_bound::<KX, KY, KZ>(&rays[r], n, best_t[r], &mut lo[r]);
                any |= masks[r];
            }
            // the packet's lowest t per lane
            let mut plo = [f64::INFINITY; LANES];
            for (l, p) in plo.iter_mut().enumerate() {
                for r in 0..PACKET {
                    if masks[r] >> l & 1 == 1 && lo[r][l] < *p {
                        *p = lo[r][l];
                    }
                }
            }
            let (order, k) = nearest_first(any, &plo);
            let first_push = stack.len();
            for &l in &order[..k] {
                let c = n.count[l];
                if c > 0 {
                    let s = n.child[l] as usize;
                    for r in 0..PACKET {
                        if masks[r] >> l & 1 == 0 || lo[r][l] > best_t[r] {
                            continue;
                        }
                        let leaf = &self.tris[s..s + c as usize];
                        test_leaf::<KX, KY, KZ>(&rays[r], leaf, &mut best[r], &mut best_t[r]);
                    }
                } else {
                    stack.push((n.child[l], plo[l]));
                }
            }
            stack[first_push..].reverse();
        }
        best
    }

    #[inline(always)]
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
        stack.push((0, f64::NEG_INFINITY));
        let mut lo = [0.0; LANES];
        while let Some((ni, node_lo)) = stack.pop() {
            if node_lo > best_t {
                continue;
            }
            let n = &self.nodes[ni as usize];
            let mask = Self::node4_bound::<KX, KY, KZ>(ray, n, best_t, &mut lo);
            // Lanes nearest first: leaves are tested at once, inner lanes
            // pushed so that the nearest is popped first.
            let (order, k) = nearest_first(mask, &lo);
            let first_push = stack.len();
            for &l in &order[..k] {
                if lo[l] > best_t {
                    continue;
                }
                let c = n.count[l];
                if c > 0 {
                    let s = n.child[l] as usize;
                    let leaf = &self.tris[s..s + c as usize];
                    test_leaf::<KX, KY, KZ>(ray, leaf, &mut best, &mut best_t);
                } else {
                    stack.push((n.child[l], lo[l]));
                }
            }
            // nearest inner lane on top of the stack
            stack[first_push..].reverse();
        }
        best
    }
}

/// The lanes set in `mask`, ordered by `lo` (ascending, lowest lane first
/// on ties), and their number.
#[inline(always)]
pub(super) fn nearest_first(mut mask: u32, lo: &[f64; LANES]) -> ([usize; LANES], usize) {
    let mut order = [0usize; LANES];
    let mut k = 0;
    while mask != 0 {
        let l = mask.trailing_zeros() as usize;
        mask &= mask - 1;
        let mut j = k;
        while j > 0 && lo[order[j - 1]] > lo[l] {
            order[j] = order[j - 1];
            j -= 1;
        }
        order[j] = l;
        k += 1;
    }
    (order, k)
}

/// Test `ray` against every triangle of a leaf, keeping the least `(t, id)`
/// in `best` and its `t` in `best_t`.
#[inline(always)]
fn test_leaf<const KX: usize, const KY: usize, const KZ: usize>(
    ray: &Ray,
    leaf: &[Tri],
    best: &mut Option<Hit>,
    best_t: &mut f64,
) {
    for tri in leaf {
        if let Some(h) = intersect::<KX, KY, KZ>(ray, &tri.v, tri.id) {
            if better(&h, best) {
                *best_t = h.t;
                *best = Some(h);
            }
        }
    }
}

/// Build the BVH over the non-degenerate triangles `live`: obvhs PLOC on
/// `f32` boxes for the topology, then `f64` bounds refit from the vertices.
/// Falls back to one leaf if the obvhs layout does not reach every live
/// triangle exactly once.
pub(super) fn build_bvh(mesh: &Mesh, live: &[u32]) -> (Vec<Node4>, Vec<Tri>) {
    if live.is_empty() {
        return (Vec::new(), Vec::new());
    }
    let (mut nodes, tris) = if live.len() <= 4 {
        single_leaf(mesh, live)
    } else {
        obvhs_topology(mesh, live)
    };
    let order = post_order(&nodes);
    refit(&mut nodes, &tris, &order);
    if reached_once(&nodes, &tris, &order, mesh.triangles.len()) != live.len() {
        let (mut nodes, tris) = single_leaf(mesh, live);
        refit(&mut nodes, &tris, &[0]);
        return (collapse4(&nodes), tris);
    }
    (collapse4(&nodes), tris)
}

/// Half the surface area of a node's box (the collapse's choice of which
/// child to open).
fn half_area(n: &Node) -> f64 {
    let d = [
        n.max[0] - n.min[0],
        n.max[1] - n.min[1],
        n.max[2] - n.min[2],
    ];
    d[0] * d[1] + d[1] * d[2] + d[2] * d[0]
}

/// The 4-wide tree of a refit binary tree (root first): each `Node4` takes
/// a binary node's two children and opens its largest inner lane (first on
/// ties) into its two children while it has fewer than four lanes. The
/// lanes' boxes are the binary nodes' boxes, so the bounds stay the exact
/// vertex extremes. Iterative (no recursion on deep trees).
fn collapse4(nodes: &[Node]) -> Vec<Node4> {
    let empty = Node4 {
        min: [[0.0; LANES]; 3],
        max: [[0.0; LANES]; 3],
        child: [0; LANES],
        count: [EMPTY; LANES],
        used: 0,
    };
    let mut out = vec![empty];
    let mut work = vec![(0usize, 0u32)];
    while let Some((q, b)) = work.pop() {
        let bn = &nodes[b as usize];
        let mut lanes: Vec<u32> = if bn.count > 0 {
            vec![b]
        } else {
            vec![bn.first, bn.first + 1]
        };
        while lanes.len() < LANES {
            let mut pick: Option<(usize, f64)> = None;
            for (j, &c) in lanes.iter().enumerate() {
                let cn = &nodes[c as usize];
                if cn.count == 0 && pick.is_none_or(|(_, a)| half_area(cn) > a) {
                    pick = Some((j, half_area(cn)));
                }
            }
            let Some((j, _)) = pick else { break };
            let c = lanes.remove(j);
            let cn = &nodes[c as usize];
            lanes.insert(j, cn.first + 1);
            lanes.insert(j, cn.first);
        }
        let mut node = empty;
        for (l, &c) in lanes.iter().enumerate() {
            let cn = &nodes[c as usize];
            for k in 0..3 {
                node.min[k][l] = cn.min[k];
                node.max[k][l] = cn.max[k];
            }
            node.used |= 1 << l;
            if cn.count > 0 {
                node.child[l] = cn.first;
                node.count[l] = cn.count;
            } else {
                node.child[l] = out.len() as u32;
                node.count[l] = 0;
                out.push(empty);
                work.push((out.len() - 1, c));
            }
        }
        out[q] = node;
    }
    out
}

/// Triangle `i` of the mesh with its vertices.
fn leaf_tri(mesh: &Mesh, i: u32) -> Tri {
    Tri {
        v: tri_vertices(mesh, &mesh.triangles[i as usize]),
        id: i,
    }
}

/// One leaf holding every triangle of `live` (bounds not yet refit).
fn single_leaf(mesh: &Mesh, live: &[u32]) -> (Vec<Node>, Vec<Tri>) {
    let tris: Vec<Tri> = live.iter().map(|&i| leaf_tri(mesh, i)).collect();
    let node = Node {
        min: [0.0; 3],
        max: [0.0; 3],
        first: 0,
        count: tris.len() as u32,
    };
    (vec![node], tris)
}

/// The `f32` box of a triangle (obvhs input).
fn f32_box(v: &[[f64; 3]; 3]) -> obvhs::aabb::Aabb {
    let mut lo = [f32::INFINITY; 3];
    let mut hi = [f32::NEG_INFINITY; 3];
    for p in v {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k] as f32);
            hi[k] = hi[k].max(p[k] as f32);
        }
    }
    obvhs::aabb::Aabb::new(glam::Vec3A::from(lo), glam::Vec3A::from(hi))
}

/// The obvhs PLOC topology over `live`, leaves' triangles laid out in leaf
/// order (bounds not yet refit).
fn obvhs_topology(mesh: &Mesh, live: &[u32]) -> (Vec<Node>, Vec<Tri>) {
    let aabbs: Vec<obvhs::aabb::Aabb> = live
        .par_iter()
        .map(|&i| f32_box(&tri_vertices(mesh, &mesh.triangles[i as usize])))
        .collect();
    let mut t = std::time::Duration::ZERO;
    let bvh = obvhs::bvh2::builder::build_bvh2(&aabbs, obvhs::BvhBuildParams::fast_build(), &mut t);
    let mut nodes = Vec::with_capacity(bvh.nodes.len());
    let mut tris = Vec::with_capacity(live.len());
    for n in &bvh.nodes {
        if n.prim_count > 0 {
            let s = n.first_index as usize;
            let first = tris.len() as u32;
            for &pi in &bvh.primitive_indices[s..s + n.prim_count as usize] {
                tris.push(leaf_tri(mesh, live[pi as usize]));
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
    (nodes, tris)
}

/// Node indices reachable from the root, parents before children.
fn post_order(nodes: &[Node]) -> Vec<u32> {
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
    order
}

/// `f64` refit: children before parents (`order` reversed); leaf bounds are
/// the exact vertex extremes.
fn refit(nodes: &mut [Node], tris: &[Tri], order: &[u32]) {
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
}

/// Number of distinct triangle ids reached through the leaves of `order`
/// (guards against any surprise in the obvhs layout).
fn reached_once(nodes: &[Node], tris: &[Tri], order: &[u32], n_triangles: usize) -> usize {
    let mut seen = vec![false; n_triangles];
    let mut reached = 0usize;
    for &i in order {
        let n = nodes[i as usize];
        if n.count > 0 {
            for t in &tris[n.first as usize..(n.first + n.count) as usize] {
                if !std::mem::replace(&mut seen[t.id as usize], true) {
                    reached += 1;
                }
            }
        }
    }
    reached
}
