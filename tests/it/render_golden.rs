//! Golden tests of the reference renderer (SPEC 4.4) against two independent
//! numpy implementations (golden/render/make_golden.py):
//! - the SPEC 4.4 definition in numpy: ids, depth, barycentrics and the RGB
//!   image (`<case>.png`) must be equal BIT FOR BIT;
//! - a Moller-Trumbore ray caster in camera space: only near-ties may differ
//!   (the share of differing pixels is printed).

use crate::support::root;
use std::path::Path;
use std::sync::Arc;

use focalpose::mesh::{LoadOptions, Mesh};
use focalpose::render::{RenderOutput, RenderParams, Renderer, NO_HIT};
use focalpose::{Intrinsics, Pose};
use safetensors::SafeTensors;

fn f64s(st: &SafeTensors, name: &str) -> Vec<f64> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("golden tensor {name} missing: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::F64, "{name}");
    t.data()
        .chunks_exact(8)
        .map(|b| f64::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn u32s(st: &SafeTensors, name: &str) -> Vec<u32> {
    let t = st
        .tensor(name)
        .unwrap_or_else(|e| panic!("golden tensor {name} missing: {e}"));
    assert_eq!(t.dtype(), safetensors::Dtype::U32, "{name}");
    t.data()
        .chunks_exact(4)
        .map(|b| u32::from_le_bytes(b.try_into().unwrap()))
        .collect()
}

fn params(v: &[f64]) -> RenderParams {
    let (h, w) = (v[0] as usize, v[1] as usize);
    let k = Intrinsics::new(v[2], v[3], v[4], v[5]);
    let r = [
        [v[6], v[7], v[8]],
        [v[9], v[10], v[11]],
        [v[12], v[13], v[14]],
    ];
    let pose = Pose::new(r, [v[15], v[16], v[17]]);
    let mut p = RenderParams::new(h, w, k, pose, [v[18], v[19]]);
    p.supersample = v[20] as usize;
    p
}

fn soup(tris: &[f64]) -> Mesh {
    let mut pos = Vec::new();
    let mut idx = Vec::new();
    for (i, t) in tris.chunks_exact(9).enumerate() {
        for k in 0..3 {
            pos.push([t[3 * k], t[3 * k + 1], t[3 * k + 2]]);
        }
        let b = 3 * i as u32;
        idx.push([b, b + 1, b + 2]);
    }
    let n = idx.len();
    Mesh::from_parts(pos, vec![], idx, vec![None; n], vec![]).unwrap()
}

struct Case {
    name: &'static str,
    obj: Option<&'static str>,
}

const CASES: &[Case] = &[
    Case {
        name: "chair_a",
        obj: Some("golden/meshes/toy_chair/chair.obj"),
    },
    Case {
        name: "chair_b",
        obj: Some("golden/meshes/toy_chair/chair.obj"),
    },
    Case {
        name: "snowman",
        obj: Some("golden/meshes/snowman/snowman.obj"),
    },
    Case {
        name: "chair_ss2",
        obj: Some("golden/meshes/toy_chair/chair.obj"),
    },
    Case {
        name: "grid",
        obj: None,
    },
    Case {
        name: "coplanar",
        obj: None,
    },
    Case {
        name: "inside",
        obj: None,
    },
];

fn load_png(path: &Path) -> (usize, usize, Vec<u8>) {
    let img = image::open(path)
        .unwrap_or_else(|e| panic!("golden image {} missing/unreadable: {e}", path.display()))
        .to_rgb8();
    (img.height() as usize, img.width() as usize, img.into_raw())
}

fn render_case(st: &SafeTensors, c: &Case) -> (RenderParams, RenderOutput, Arc<Renderer>) {
    let p = params(&f64s(st, &format!("{}/params", c.name)));
    let mesh = match c.obj {
        Some(o) => Mesh::load_obj(&root().join(o), &LoadOptions::default()).unwrap(),
        None => soup(&f64s(st, &format!("{}/triangles", c.name))),
    };
    let r = Arc::new(Renderer::new(Arc::new(mesh)).unwrap());
    let out = r.render(&p).unwrap();
    (p, out, r)
}

fn golden_bytes() -> Vec<u8> {
    let path = root().join("golden/render/golden.safetensors");
    std::fs::read(&path).unwrap_or_else(|e| panic!("golden file {} missing: {e}", path.display()))
}

#[test]
fn golden_images_ids_depth_bitwise_equal_numpy_definition() {
    let bytes = golden_bytes();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    for c in CASES {
        let (p, out, r) = render_case(&st, c);
        let ids = u32s(&st, &format!("{}/woop_id", c.name));
        let depth = f64s(&st, &format!("{}/woop_depth", c.name));
        let bary = f64s(&st, &format!("{}/woop_bary", c.name));
        assert_eq!(ids.len(), p.height * p.width, "{}", c.name);
        let bad_id = (0..ids.len())
            .filter(|&i| ids[i] != out.triangle_id[i])
            .count();
        assert_eq!(
            bad_id, 0,
            "{}: {bad_id} triangle ids differ from the numpy definition",
            c.name
        );
        for i in 0..ids.len() {
            assert_eq!(
                depth[i].to_bits(),
                out.depth[i].to_bits(),
                "{} depth px {i}",
                c.name
            );
            assert_eq!(
                bary[2 * i].to_bits(),
                out.barycentric[i][0].to_bits(),
                "{} b1 px {i}",
                c.name
            );
            assert_eq!(
                bary[2 * i + 1].to_bits(),
                out.barycentric[i][1].to_bits(),
                "{} b2 px {i}",
                c.name
            );
            assert_eq!(out.mask[i], ids[i] != NO_HIT);
        }
        let (h, w, rgb) = load_png(&root().join(format!("golden/render/{}.png", c.name)));
        assert_eq!((h, w), (p.height, p.width), "{}", c.name);
        let bad_rgb = (0..rgb.len())
            .filter(|&i| rgb[i] != out.image.rgb[i])
            .count();
        assert_eq!(
            bad_rgb, 0,
            "{}: {bad_rgb} RGB bytes differ from the golden PNG",
            c.name
        );
        if p.supersample == 1 && r.mesh().triangles.len() <= 4000 && p.height * p.width <= 7000 {
            let bf = r.render_brute_force(&p).unwrap();
            assert_eq!(bf, out, "{}: BVH != brute force", c.name);
        }
        assert!(
            out.hit_count() > 50,
            "{}: golden case renders something",
            c.name
        );
    }
}

#[test]
fn cross_check_moller_trumbore_only_near_ties_differ() {
    let bytes = golden_bytes();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    let mut total = 0usize;
    let mut differ = 0usize;
    for c in CASES {
        let (p, out, _) = render_case(&st, c);
        let mt_id = u32s(&st, &format!("{}/mt_id", c.name));
        let mt_depth = f64s(&st, &format!("{}/mt_depth", c.name));
        let n = p.height * p.width;
        let mt_bary = f64s(&st, &format!("{}/mt_bary", c.name));
        let mut d_case = 0;
        let mut grazing = 0;
        let mut max_rel = 0.0f64;
        for i in 0..n {
            let (a, b) = (out.triangle_id[i], mt_id[i]);
            if a == b {
                if a != NO_HIT {
                    let rel = (out.depth[i] - mt_depth[i]).abs() / mt_depth[i];
                    max_rel = max_rel.max(rel);
                    assert!(
                        rel <= 1e-12,
                        "{} px {i}: same triangle, depth rel diff {rel:e}",
                        c.name
                    );
                }
                continue;
            }
            d_case += 1;
            let near_tie = a != NO_HIT
                && b != NO_HIT
                && (out.depth[i] - mt_depth[i]).abs() <= 1e-9 * mt_depth[i];
            if near_tie {
                continue; // two triangles at the same depth: shared edge/vertex, coplanar
            }
            // Otherwise one implementation missed the nearer triangle: that
            // hit must graze an edge (a barycentric within 1e-9 of 0).
            let ours_nearer = b == NO_HIT || (a != NO_HIT && out.depth[i] < mt_depth[i]);
            let [b1, b2] = if ours_nearer {
                out.barycentric[i]
            } else {
                [mt_bary[2 * i], mt_bary[2 * i + 1]]
            };
            let m = (1.0 - b1 - b2).min(b1).min(b2);
            assert!(
                m.abs() <= 1e-9,
                "{} px {i}: ids {a} vs {b}, depths {} vs {}, nearer hit not on an edge (min bary {m:e})",
                c.name,
                out.depth[i],
                mt_depth[i]
            );
            grazing += 1;
        }
        println!(
            "{}: {}x{}, {} of {} pixels ({:.3}%) differ from Moller-Trumbore ({grazing} edge-grazing \
             rays, the rest equal-depth ties); max depth rel diff where ids agree {max_rel:e}",
            c.name,
            p.height,
            p.width,
            d_case,
            n,
            100.0 * d_case as f64 / n as f64
        );
        total += n;
        differ += d_case;
    }
    println!(
        "overall: {differ} of {total} pixels ({:.3}%) differ; only exact/near ties may differ",
        100.0 * differ as f64 / total as f64
    );
}
