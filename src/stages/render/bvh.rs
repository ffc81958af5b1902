//! The BVH of the renderer (docs/spec.md 4.4): obvhs PLOC on `f32` boxes for
//! the topology only, `f64` node bounds refit from the exact vertex
//! coordinates, and the rigorous traversal whose result equals the brute
//! force loop bit for bit. The argument ("Why the BVH equals brute force") is
//! in the doc of [`super`]; the per-triangle test is [`super::ray`].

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
    v: [[f64; 3]; 3],
    id: u32,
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
    this.closest_bvh_k::<KX, KY, KZ>(ray, stack)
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
}

/// Build the BVH over the non-degenerate triangles `live`: obvhs PLOC on
/// `f32` boxes for the topology, then `f64` bounds refit from the vertices.
/// Falls back to one leaf if the obvhs layout does not reach every live
/// triangle exactly once.
pub(super) fn build_bvh(mesh: &Mesh, live: &[u32]) -> (Vec<Node>, Vec<Tri>) {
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
        return (nodes, tris);
    }
    (nodes, tris)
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
