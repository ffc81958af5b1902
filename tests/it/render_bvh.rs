//! SPEC 4.4 visibility: the BVH renderer equals the brute-force definition bit
//! for bit on random and adversarial meshes (grazing rays, rays through shared
//! edges and vertices, coplanar overlaps, duplicates, camera inside the mesh);
//! closed meshes have no hole pixels (watertightness); output bits do not
//! depend on the rayon thread count.

use crate::support::root;
use std::sync::Arc;

use focalpose::geometry::{mat_mul, Mat3};
use focalpose::mesh::Mesh;
use focalpose::render::{RenderOutput, RenderParams, Renderer, NO_HIT};
use focalpose::{Intrinsics, Pose};

/// splitmix64: a tiny deterministic generator for test scenes.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E3779B97F4A7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58476D1CE4E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D049BB133111EB);
        z ^ (z >> 31)
    }
    fn unif(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn range(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.unif()
    }
}

fn rot(axis: [f64; 3], ang: f64) -> Mat3<f64> {
    let n = (axis[0] * axis[0] + axis[1] * axis[1] + axis[2] * axis[2]).sqrt();
    let (x, y, z) = (axis[0] / n, axis[1] / n, axis[2] / n);
    let (c, s) = (ang.cos(), ang.sin());
    let cc = 1.0 - c;
    [
        [c + x * x * cc, x * y * cc - z * s, x * z * cc + y * s],
        [y * x * cc + z * s, c + y * y * cc, y * z * cc - x * s],
        [z * x * cc - y * s, z * y * cc + x * s, c + z * z * cc],
    ]
}

fn random_rot(rng: &mut Rng) -> Mat3<f64> {
    let a = [
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0),
        rng.range(-1.0, 1.0) + 1e-3,
    ];
    rot(a, rng.range(-3.1, 3.1))
}

/// `n` random triangles: centres uniform in `[-half, half]^3`, vertices
/// within `s ~ U(size)` of the centre per axis.
fn random_triangles(rng: &mut Rng, n: usize, half: f64, size: (f64, f64)) -> Vec<[[f64; 3]; 3]> {
    (0..n)
        .map(|_| {
            let c = [0, 1, 2].map(|_| rng.range(-half, half));
            let s = rng.range(size.0, size.1);
            let mut t = [[0.0; 3]; 3];
            for v in &mut t {
                *v = [0, 1, 2].map(|k| c[k] + s * rng.range(-1.0, 1.0));
            }
            t
        })
        .collect()
}

/// The corners of the grid cell `[x0, x1] x [y0, y1]` in the plane `z = 0`,
/// counter-clockwise from `(x0, y0)`.
fn cell(x0: f64, x1: f64, y0: f64, y1: f64) -> [[f64; 3]; 4] {
    [[x0, y0, 0.0], [x1, y0, 0.0], [x1, y1, 0.0], [x0, y1, 0.0]]
}

fn soup(tris: &[[[f64; 3]; 3]]) -> Mesh {
    let mut pos = Vec::new();
    let mut idx = Vec::new();
    for (i, t) in tris.iter().enumerate() {
        pos.extend_from_slice(t);
        let b = 3 * i as u32;
        idx.push([b, b + 1, b + 2]);
    }
    let n = idx.len();
    Mesh::from_parts(pos, vec![], idx, vec![None; n], vec![]).unwrap()
}

fn indexed(pos: Vec<[f64; 3]>, idx: Vec<[u32; 3]>) -> Mesh {
    let n = idx.len();
    Mesh::from_parts(pos, vec![], idx, vec![None; n], vec![]).unwrap()
}

/// Icosphere (shared vertices, closed), radius r.
fn icosphere(r: f64, level: usize) -> Mesh {
    let t = (1.0 + 5f64.sqrt()) / 2.0;
    let mut v: Vec<[f64; 3]> = vec![
        [-1., t, 0.],
        [1., t, 0.],
        [-1., -t, 0.],
        [1., -t, 0.],
        [0., -1., t],
        [0., 1., t],
        [0., -1., -t],
        [0., 1., -t],
        [t, 0., -1.],
        [t, 0., 1.],
        [-t, 0., -1.],
        [-t, 0., 1.],
    ];
    let norm = |p: [f64; 3]| {
        let l = (p[0] * p[0] + p[1] * p[1] + p[2] * p[2]).sqrt();
        [p[0] / l, p[1] / l, p[2] / l]
    };
    v = v.into_iter().map(norm).collect();
    let mut f: Vec<[u32; 3]> = vec![
        [0, 11, 5],
        [0, 5, 1],
        [0, 1, 7],
        [0, 7, 10],
        [0, 10, 11],
        [1, 5, 9],
        [5, 11, 4],
        [11, 10, 2],
        [10, 7, 6],
        [7, 1, 8],
        [3, 9, 4],
        [3, 4, 2],
        [3, 2, 6],
        [3, 6, 8],
        [3, 8, 9],
        [4, 9, 5],
        [2, 4, 11],
        [6, 2, 10],
        [8, 6, 7],
        [9, 8, 1],
    ];
    for _ in 0..level {
        let mut cache = std::collections::HashMap::new();
        let mut mid = |a: u32, b: u32, v: &mut Vec<[f64; 3]>| {
            *cache.entry((a.min(b), a.max(b))).or_insert_with(|| {
                let (p, q) = (v[a as usize], v[b as usize]);
                v.push(norm([p[0] + q[0], p[1] + q[1], p[2] + q[2]]));
                (v.len() - 1) as u32
            })
        };
        let mut nf = Vec::new();
        for [a, b, c] in f {
            let ab = mid(a, b, &mut v);
            let bc = mid(b, c, &mut v);
            let ca = mid(c, a, &mut v);
            nf.extend([[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]);
        }
        f = nf;
    }
    indexed(v.into_iter().map(|p| p.map(|x| x * r)).collect(), f)
}

/// Axis-aligned cube [-h, h]^3, each face an n x n grid (shared vertices).
fn grid_cube(h: f64, n: usize) -> Mesh {
    let mut pos = Vec::new();
    let mut idx = Vec::new();
    let coord = |i: usize| -h + 2.0 * h * i as f64 / n as f64;
    for axis in 0..3 {
        for side in [-h, h] {
            let base = pos.len() as u32;
            for j in 0..=n {
                for i in 0..=n {
                    let mut p = [0.0; 3];
                    p[axis] = side;
                    p[(axis + 1) % 3] = coord(i);
                    p[(axis + 2) % 3] = coord(j);
                    pos.push(p);
                }
            }
            for j in 0..n as u32 {
                for i in 0..n as u32 {
                    let a = base + j * (n as u32 + 1) + i;
                    let (b, c, d) = (a + 1, a + n as u32 + 2, a + n as u32 + 1);
                    idx.push([a, b, c]);
                    idx.push([a, c, d]);
                }
            }
        }
    }
    indexed(pos, idx)
}

fn params(h: usize, w: usize, f: f64, r: Mat3<f64>, t: [f64; 3], off: [f64; 2]) -> RenderParams {
    let k = Intrinsics::new(f, f, (w as f64 - 1.0) / 2.0, (h as f64 - 1.0) / 2.0);
    RenderParams::new(h, w, k, Pose::new(r, t), off)
}

fn assert_bits_equal(a: &RenderOutput, b: &RenderOutput, what: &str) {
    assert_eq!(a.triangle_id, b.triangle_id, "{what}: ids");
    assert_eq!(a.image, b.image, "{what}: rgb");
    assert_eq!(a.mask, b.mask, "{what}: mask");
    for i in 0..a.depth.len() {
        assert_eq!(
            a.depth[i].to_bits(),
            b.depth[i].to_bits(),
            "{what}: depth px {i}"
        );
        for k in 0..2 {
            assert_eq!(
                a.barycentric[i][k].to_bits(),
                b.barycentric[i][k].to_bits(),
                "{what}: bary px {i}"
            );
        }
    }
}

fn check_bvh_eq_brute(mesh: Mesh, ps: &[RenderParams], what: &str) -> usize {
    let r = Renderer::new(Arc::new(mesh)).unwrap();
    let mut hits = 0;
    for (k, p) in ps.iter().enumerate() {
        let a = r.render(p).unwrap();
        let b = r.render_brute_force(p).unwrap();
        assert_bits_equal(&a, &b, &format!("{what} pose {k} (rasteriser)"));
        let c = r.render_ray_cast(p).unwrap();
        assert_bits_equal(&c, &b, &format!("{what} pose {k} (ray caster)"));
        hits += a.hit_count();
    }
    hits
}

#[test]
fn bvh_equals_brute_force_random_soups() {
    let mut rng = Rng(1);
    for seed in 0..8 {
        let n = 50 + 60 * seed;
        let mut tris = random_triangles(&mut rng, n, 0.3, (0.01, 0.2));
        // duplicates and shared-edge fans: exact ties resolved by id
        tris.push(tris[0]);
        tris.push([tris[1][1], tris[1][0], tris[1][2]]);
        let ps: Vec<RenderParams> = (0..3)
            .map(|_| {
                let t = [
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                    rng.range(0.6, 2.0),
                ];
                params(
                    40,
                    56,
                    rng.range(40.0, 90.0),
                    random_rot(&mut rng),
                    t,
                    [0.0, 0.0],
                )
            })
            .collect();
        let hits = check_bvh_eq_brute(soup(&tris), &ps, &format!("soup {seed}"));
        assert!(hits > 100, "soup {seed} renders something ({hits})");
    }
}

/// The renderer traces rays in packets of neighbours along a row when they
/// share one axis permutation, one by one otherwise and at the row's end:
/// odd widths and wide views (the permutation changes across the image)
/// exercise every path, which must all equal brute force.
#[test]
fn bvh_packets_equal_brute_force_odd_widths_wide_views() {
    let mut rng = Rng(7);
    for seed in 0..4 {
        let tris = random_triangles(&mut rng, 200, 0.4, (0.02, 0.15));
        let ps: Vec<RenderParams> = [(37, 53), (29, 61), (41, 47)]
            .into_iter()
            .map(|(h, w)| {
                let t = [
                    rng.range(-0.1, 0.1),
                    rng.range(-0.1, 0.1),
                    rng.range(0.9, 1.4),
                ];
                // f about half the width: rays up to ~45 degrees off axis
                params(
                    h,
                    w,
                    rng.range(18.0, 30.0),
                    random_rot(&mut rng),
                    t,
                    [0.5, 0.5],
                )
            })
            .collect();
        let hits = check_bvh_eq_brute(soup(&tris), &ps, &format!("wide soup {seed}"));
        assert!(hits > 300, "wide soup {seed} renders something ({hits})");
    }
}

#[test]
fn bvh_equals_brute_force_adversarial() {
    // 1. rays through shared edges and vertices: a grid plane whose vertices lie
    //    exactly on pixel rays (z = 1, f = 100, step 0.05 = 5 px), seen head-on
    //    and slightly rotated; duplicated coplanar overlaps.
    let n = 12;
    let c = |i: usize| -0.3 + 0.05 * i as f64;
    let mut tris = Vec::new();
    for j in 0..n {
        for i in 0..n {
            let [a, b, cc, d] = cell(c(i), c(i + 1), c(j), c(j + 1));
            tris.push([a, b, cc]);
            tris.push([a, cc, d]);
            if (i + j) % 5 == 0 {
                tris.push([a, b, d]); // coplanar overlap of the same cell
            }
        }
    }
    let k = |h: usize, w: usize| Intrinsics::new(100.0, 100.0, (w / 2) as f64, (h / 2) as f64);
    let id = focalpose::geometry::identity::<f64>();
    let mut ps = vec![
        RenderParams::new(
            48,
            64,
            k(48, 64),
            Pose::new(id, [0.0, 0.0, 1.0]),
            [0.0, 0.0],
        ),
        RenderParams::new(
            48,
            64,
            k(48, 64),
            Pose::new(id, [0.0, 0.0, 1.0]),
            [0.5, 0.5],
        ),
        RenderParams::new(
            48,
            64,
            k(48, 64),
            Pose::new(rot([0.0, 0.0, 1.0], 0.25), [0.0, 0.0, 1.0]),
            [0.0, 0.0],
        ),
    ];
    // 2. grazing: the camera centre lies in the plane (edge-on) or nearly so
    for ang in [
        std::f64::consts::FRAC_PI_2,
        std::f64::consts::FRAC_PI_2 - 1e-9,
        1.5,
    ] {
        let r = rot([1.0, 0.0, 0.0], ang);
        ps.push(RenderParams::new(
            48,
            64,
            k(48, 64),
            Pose::new(r, [0.0, 0.0, 1.0]),
            [0.0, 0.0],
        ));
        ps.push(RenderParams::new(
            48,
            64,
            k(48, 64),
            Pose::new(r, [0.0, 0.0, 1.0]),
            [0.0, 0.5],
        ));
    }
    // 3. far / near planes cutting through the mesh
    ps.push(RenderParams::new(
        48,
        64,
        k(48, 64),
        Pose::new(rot([1.0, 0.0, 0.0], 1.2), [0.0, 0.0, 0.0]),
        [0.0, 0.0],
    ));
    let hits = check_bvh_eq_brute(soup(&tris), &ps, "grid");
    assert!(hits > 1000);

    // 4. camera inside closed meshes, random poses
    let mut rng = Rng(7);
    let ps: Vec<RenderParams> = (0..6)
        .map(|_| {
            let t = [
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
                rng.range(-0.2, 0.2),
            ];
            params(
                32,
                40,
                rng.range(8.0, 40.0),
                random_rot(&mut rng),
                t,
                [0.5, 0.5],
            )
        })
        .collect();
    check_bvh_eq_brute(icosphere(0.5, 2), &ps, "inside sphere");
    check_bvh_eq_brute(grid_cube(0.4, 4), &ps, "inside cube");

    // 5. a mesh with degenerate triangles (never hit) among good ones
    let mut tris2 = tris[..40].to_vec();
    tris2.push([[0.0, 0.0, 0.0], [0.1, 0.1, 0.0], [0.2, 0.2, 0.0]]); // collinear
    tris2.push([[0.05, 0.05, 0.0]; 3]); // a point
    let ps = vec![params(48, 64, 100.0, id, [0.0, 0.0, 1.0], [0.0, 0.0])];
    check_bvh_eq_brute(soup(&tris2), &ps, "degenerate");
}

#[test]
fn watertight_closed_meshes_have_no_holes() {
    let sphere = Arc::new(Renderer::new(Arc::new(icosphere(0.5, 3))).unwrap());
    let cube = Arc::new(Renderer::new(Arc::new(grid_cube(0.25, 10))).unwrap());
    let mut rng = Rng(42);
    // inside: every ray must hit (the mesh is closed around the camera)
    for k in 0..24 {
        let t = [
            rng.range(-0.15, 0.15),
            rng.range(-0.15, 0.15),
            rng.range(-0.15, 0.15),
        ];
        let p = params(
            48,
            64,
            rng.range(10.0, 60.0),
            random_rot(&mut rng),
            t,
            [0.0, 0.0],
        );
        for (name, r) in [("sphere", &sphere), ("cube", &cube)] {
            let out = r.render(&p).unwrap();
            let holes = out.mask.iter().filter(|&&m| !m).count();
            assert_eq!(holes, 0, "{name} inside pose {k}: {holes} hole pixels");
        }
    }
    // outside: a convex silhouette is hit in one contiguous run per row and
    // per column (a hole pixel would split a run)
    let contiguous = |out: &RenderOutput, what: &str| {
        let (h, w) = (out.height, out.width);
        let runs = |it: &mut dyn Iterator<Item = bool>| {
            let mut n = 0;
            let mut prev = false;
            for m in it {
                if m && !prev {
                    n += 1;
                }
                prev = m;
            }
            n
        };
        for r in 0..h {
            let n = runs(&mut (0..w).map(|c| out.mask[r * w + c]));
            assert!(n <= 1, "{what}: row {r} has {n} runs");
        }
        for c in 0..w {
            let n = runs(&mut (0..h).map(|r| out.mask[r * w + c]));
            assert!(n <= 1, "{what}: column {c} has {n} runs");
        }
    };
    for k in 0..24 {
        let r = random_rot(&mut rng);
        let t = [
            rng.range(-0.2, 0.2),
            rng.range(-0.2, 0.2),
            rng.range(1.2, 2.5),
        ];
        let p = params(48, 64, 60.0, r, t, [0.0, 0.0]);
        for (name, rr) in [("sphere", &sphere), ("cube", &cube)] {
            let out = rr.render(&p).unwrap();
            assert!(out.hit_count() > 50);
            contiguous(&out, &format!("{name} outside pose {k}"));
        }
    }
    // pixel-aligned cube: front face z = 1, edges and grid lines on pixel rays
    let id = focalpose::geometry::identity::<f64>();
    let p = RenderParams::new(
        64,
        64,
        Intrinsics::new(100.0, 100.0, 32.0, 32.0),
        Pose::new(id, [0.0, 0.0, 1.25]),
        [0.0, 0.0],
    );
    let out = cube.render(&p).unwrap();
    for r in 8..=56 {
        for c in 8..=56 {
            // strictly inside the front square (|x|, |y| < 0.25 at z = 1)
            if r > 8 && r < 56 && c > 8 && c < 56 {
                assert!(out.mask[r * 64 + c], "front face hole at ({r}, {c})");
            }
        }
    }
    contiguous(&out, "aligned cube");
    let bf = cube.render_brute_force(&p).unwrap();
    assert_bits_equal(&out, &bf, "aligned cube");
}

#[test]
fn output_is_bitwise_independent_of_thread_count() {
    let mut rng = Rng(3);
    let r = Renderer::new(Arc::new(icosphere(0.3, 3))).unwrap();
    let rr = mat_mul(&random_rot(&mut rng), &random_rot(&mut rng));
    let mut p = params(60, 80, 90.0, rr, [0.02, 0.01, 1.0], [0.5, 0.5]);
    let mut outs = Vec::new();
    for ss in [1, 3] {
        p.supersample = ss;
        for n in [1, 2, 4] {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(n)
                .build()
                .unwrap();
            outs.push((ss, n, pool.install(|| r.render(&p).unwrap())));
        }
    }
    for (ss, n, o) in &outs {
        let base = outs.iter().find(|x| x.0 == *ss).unwrap();
        assert_bits_equal(&base.2, o, &format!("supersample {ss}, {n} threads"));
        assert!(o.hit_count() > 1000);
        assert!(o.triangle_id.contains(&NO_HIT));
    }
    // repeated runs
    let again = r.render(&p).unwrap();
    assert_bits_equal(&outs[3].2, &again, "repeat");
}

#[test]
fn bvh_equals_brute_force_on_the_demo_meshes() {
    use focalpose::mesh::LoadOptions;
    let root = root();
    let mut rng = Rng(11);
    for obj in [
        "golden/meshes/toy_chair/chair.obj",
        "golden/meshes/snowman/snowman.obj",
    ] {
        let mesh = Mesh::load_obj(&root.join(obj), &LoadOptions::default()).unwrap();
        let ps: Vec<RenderParams> = (0..2)
            .map(|k| {
                let t = [
                    rng.range(-0.05, 0.05),
                    rng.range(-0.05, 0.05),
                    rng.range(1.3, 2.0),
                ];
                let off = if k == 0 { [0.0, 0.0] } else { [0.5, 0.5] };
                params(60, 80, 70.0, random_rot(&mut rng), t, off)
            })
            .collect();
        let hits = check_bvh_eq_brute(mesh, &ps, obj);
        assert!(hits > 500, "{obj}: {hits}");
    }
}

/// The rasteriser tests a triangle only inside the image bounds of its
/// camera-space region (raster.rs): scenes at the edges of those bounds must
/// still equal brute force. A drifted rotation (the rays use `R^T`, the
/// bounds its inverse), large pixel offsets, extreme focal lengths, large
/// coordinates (wide rounding slack, and beyond it the ray-caster fallback),
/// triangles through the near plane and behind the camera, and pixel
/// centres exactly on projected vertices.
#[test]
fn rasteriser_equals_brute_force_at_its_bounds() {
    let mut rng = Rng(23);
    let tris = random_triangles(&mut rng, 150, 0.3, (0.02, 0.2));
    let mesh = soup(&tris);
    let (h, w) = (36, 52);
    let base = random_rot(&mut rng);
    // 1. drifted rotations: R (I + e S), S symmetric, |R R^T - I| ~ 8e-3
    let mut ps = Vec::new();
    for e in [4e-3, -4e-3] {
        let s = [[1.0, 0.3, -0.2], [0.3, -0.5, 0.4], [-0.2, 0.4, 0.8]];
        let d = [0, 1, 2].map(|i| [0, 1, 2].map(|j| (i == j) as u8 as f64 + e * s[i][j]));
        ps.push(params(
            h,
            w,
            45.0,
            mat_mul(&base, &d),
            [0.02, -0.01, 1.1],
            [0.0, 0.0],
        ));
    }
    // 2. large pixel offsets, the principal point moved with them
    for off in [[1e5, -3e5], [-7.25e5, 0.5]] {
        let mut p = params(h, w, 45.0, base, [0.0, 0.0, 1.0], off);
        p.k.cx += off[0];
        p.k.cy += off[1];
        ps.push(p);
    }
    // 3. extreme focal lengths: everything in view, or a sliver of a degree
    ps.push(params(h, w, 1e-6, base, [0.0, 0.0, 1.0], [0.0, 0.0]));
    ps.push(params(h, w, 2e3, base, [0.0, 0.0, 1.0], [0.0, 0.0]));
    ps.push(params(h, w, 1e9, base, [0.0, 0.0, 1.0], [0.5, 0.5]));
    // 4. the near plane through the soup, the camera inside it
    for z in [0.0, 0.01, 0.1] {
        ps.push(params(
            h,
            w,
            20.0,
            random_rot(&mut rng),
            [0.0, 0.0, z],
            [0.0, 0.0],
        ));
    }
    let hits = check_bvh_eq_brute(mesh.clone(), &ps, "raster bounds");
    assert!(hits > 3000, "raster bounds: {hits}");

    // 5. large coordinates: the soup moved 1e7 m (slack 2e-4 m) and 1e9 m
    //    (slack beyond NEAR / 4: ray-caster fallback), the camera with it
    for shift in [1e7, 1e9] {
        let moved: Vec<[[f64; 3]; 3]> = tris
            .iter()
            .map(|t| t.map(|v| [v[0] + shift, v[1] - shift, v[2] + 0.5 * shift]))
            .collect();
        let s = [shift, -shift, 0.5 * shift];
        let r = base;
        // t = t0 - R s puts the moved soup where the original was
        let rs = [0, 1, 2].map(|i| r[i][0] * s[0] + r[i][1] * s[1] + r[i][2] * s[2]);
        let t = [0.01 - rs[0], -0.02 - rs[1], 1.2 - rs[2]];
        let ps = vec![
            params(h, w, 45.0, r, t, [0.0, 0.0]),
            params(h, w, 45.0, r, t, [0.5, 0.5]),
        ];
        let hits = check_bvh_eq_brute(soup(&moved), &ps, &format!("shift {shift:e}"));
        assert!(hits > 500, "shift {shift:e}: {hits}");
    }

    // 6. a grid whose vertices project exactly onto pixel centres (z = 1,
    //    f = 64, step 1/16 = 4 px), with the pixels shifted by whole pixels
    let mut grid = Vec::new();
    let g = |i: i32| i as f64 / 16.0;
    for j in -5..5 {
        for i in -6..6 {
            let [a, b, c, d] = cell(g(i), g(i + 1), g(j), g(j + 1));
            grid.push([a, b, c]);
            grid.push([a, c, d]);
        }
    }
    let id = focalpose::geometry::identity::<f64>();
    let k = Intrinsics::new(64.0, 64.0, 26.0, 18.0);
    let ps: Vec<RenderParams> = [[0.0, 0.0], [1.0, -2.0], [0.5, 0.0]]
        .into_iter()
        .map(|off| RenderParams::new(h, w, k, Pose::new(id, [0.0, 0.0, 1.0]), off))
        .collect();
    let hits = check_bvh_eq_brute(soup(&grid), &ps, "pixel-centre grid");
    assert!(hits > 1000, "pixel-centre grid: {hits}");

    // 7. fans of triangles around vertices placed on pixel rays at random
    //    poses: the ray meets the shared vertex up to rounding, several fan
    //    triangles accept it at nearly equal t, and the projected vertex
    //    lands within rounding of the pixel centre (on either side), so
    //    bounds without their rounding margins drop the winner
    let mut fans = Vec::new();
    let mut ps = Vec::new();
    for _ in 0..6 {
        let r = random_rot(&mut rng);
        let p = params(
            h,
            w,
            rng.range(30.0, 90.0),
            r,
            [0.01, -0.02, 0.0],
            [0.0, 0.0],
        );
        let start = fans.len();
        for _ in 0..25 {
            let (row, col) = (
                (rng.next() % h as u64) as f64,
                (rng.next() % w as u64) as f64,
            );
            let dc = [(col - p.k.cx) / p.k.fx, (row - p.k.cy) / p.k.fy, 1.0];
            let tz = rng.range(0.5, 2.0);
            // object point of camera point tz dc: R^T (tz dc - t)
            let q = [tz * dc[0] - 0.01, tz * dc[1] + 0.02, tz * dc[2]];
            let v = [0, 1, 2].map(|i| r[0][i] * q[0] + r[1][i] * q[1] + r[2][i] * q[2]);
            let k = 7;
            let ring: Vec<[f64; 3]> = (0..k)
                .map(|j| {
                    let a =
                        2.0 * std::f64::consts::PI * (j as f64 + rng.range(0.0, 0.5)) / k as f64;
                    let e = [0.004 * a.cos(), 0.004 * a.sin(), rng.range(-0.002, 0.002)];
                    [0, 1, 2].map(|i| v[i] + r[0][i] * e[0] + r[1][i] * e[1] + r[2][i] * e[2])
                })
                .collect();
            for j in 0..k {
                fans.push([v, ring[j], ring[(j + 1) % k]]);
            }
        }
        ps.push((start, p));
    }
    let mut on_vertex = 0;
    for (start, p) in ps {
        let n = check_bvh_eq_brute(soup(&fans[start..start + 175]), &[p], "fans");
        on_vertex += n;
    }
    assert!(on_vertex > 100, "fans: {on_vertex}");
}
