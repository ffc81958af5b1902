//! Shading v1 and texture sampling (SPEC 4.4) against hand-computed values:
//! bilinear `map_Kd` lookup (texel centres, v flip, repeat), perspective-correct
//! barycentrics / UVs from the ray hit, the `0.5 + 0.5 |n . d|` factor, the
//! u8 quantisation, supersampling, and the `u8 / 255` tensor.

use std::sync::Arc;

use focalpose::mesh::{Material, Mesh};
use focalpose::picture::Picture;
use focalpose::render::{quantize, sample_bilinear, RenderParams, Renderer, NO_HIT};
use focalpose::{Intrinsics, Pose};

fn tex2x2() -> Picture {
    // row 0 (top): red, green; row 1: blue, white
    Picture::new(2, 2, vec![255, 0, 0, 0, 255, 0, 0, 0, 255, 255, 255, 255]).unwrap()
}

#[test]
fn bilinear_sampling_hand_values() {
    let t = tex2x2();
    // u = 0.25, v = 0.75 -> x = 0, y = 0: exactly the top-left texel centre
    assert_eq!(sample_bilinear(&t, 0.25, 0.75), [1.0, 0.0, 0.0]);
    // top-right texel (u = 0.75, v = 0.75), bottom-left (u = 0.25, v = 0.25)
    assert_eq!(sample_bilinear(&t, 0.75, 0.75), [0.0, 1.0, 0.0]);
    assert_eq!(sample_bilinear(&t, 0.25, 0.25), [0.0, 0.0, 1.0]);
    // centre: the mean of the four texels
    assert_eq!(sample_bilinear(&t, 0.5, 0.5), [0.5, 0.5, 0.5]);
    // u = 0 lies between the last and first column (repeat wrap): half red,
    // half green on the top row
    assert_eq!(sample_bilinear(&t, 0.0, 0.75), [0.5, 0.5, 0.0]);
    // wrap by whole periods and negative coordinates
    assert_eq!(sample_bilinear(&t, 1.25, 0.75), [1.0, 0.0, 0.0]);
    assert_eq!(sample_bilinear(&t, -0.75, -0.25), [1.0, 0.0, 0.0]);
    // quarter weights: x = 0.25 (u = 0.375), y = 0 (v = 0.75):
    // 0.75 red + 0.25 green
    assert_eq!(sample_bilinear(&t, 0.375, 0.75), [0.75, 0.25, 0.0]);
    // y = 0.5 between rows: (1 - 0.5)((1-0) red) + 0.5 (blue) at u = 0.25, v = 0.5
    assert_eq!(sample_bilinear(&t, 0.25, 0.5), [0.5, 0.0, 0.5]);
}

#[test]
fn quantisation_rule() {
    assert_eq!(quantize(0.0), 0);
    assert_eq!(quantize(-3.0), 0);
    assert_eq!(quantize(1.0), 255);
    assert_eq!(quantize(7.0), 255);
    assert_eq!(quantize(0.5), 128); // floor(127.5 + 0.5)
    assert_eq!(quantize(0.75), 191); // floor(191.25 + 0.5)
    assert_eq!(quantize(1.0 / 255.0), 1);
    assert_eq!(quantize(0.5 / 255.0), 1); // exactly half rounds up
    assert_eq!(quantize(0.49 / 255.0), 0);
}

/// A big quad in the plane z = 0 (object) with UVs u = x + 0.5, v = y + 0.5.
fn quad(material: Material) -> Mesh {
    let pos = vec![
        [-0.5, -0.5, 0.0],
        [0.5, -0.5, 0.0],
        [0.5, 0.5, 0.0],
        [-0.5, 0.5, 0.0],
    ];
    let uvs = vec![[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]];
    Mesh::from_parts(
        pos,
        uvs,
        vec![[0, 1, 2], [0, 2, 3]],
        vec![Some(0), Some(0)],
        vec![material],
    )
    .unwrap()
}

fn params(h: usize, w: usize, k: Intrinsics<f64>, pose: Pose<f64>) -> RenderParams {
    RenderParams::new(h, w, k, pose, [0.0, 0.0])
}

#[test]
fn facing_textured_quad_hits_expected_texels() {
    let tex = Arc::new(tex2x2());
    let m = Material {
        name: "t".into(),
        kd: Some([0.1, 0.1, 0.1]),
        texture: Some(tex),
    };
    let r = Renderer::new(Arc::new(quad(m))).unwrap();
    // camera 1 m in front, f = 100, principal point (50, 50): pixel (r, c)
    // hits x = (c - 50)/100, y = (r - 50)/100 (camera y down = object y here
    // since R = I), u = x + 0.5, v = y + 0.5.
    let id = focalpose::geometry::identity::<f64>();
    let p = params(
        101,
        101,
        Intrinsics::new(100.0, 100.0, 50.0, 50.0),
        Pose::new(id, [0.0, 0.0, 1.0]),
    );
    let out = r.render(&p).unwrap();
    let px = |r: usize, c: usize| {
        let i = 3 * (r * 101 + c);
        [out.image.rgb[i], out.image.rgb[i + 1], out.image.rgb[i + 2]]
    };
    // pixel (75, 25): x = -0.25, y = 0.25 -> u = 0.25, v = 0.75 -> top-left
    // texel (red). Shading: |n.d_hat| = 1/sqrt(1 + 0.125) for d = (-.25,.25,1).
    let s = 0.5 + 0.5 / (1.0f64 + 0.0625 + 0.0625).sqrt();
    assert_eq!(px(75, 25), [quantize(s), 0, 0]);
    // pixel (25, 75): u = 0.75, v = 0.25 -> bottom-right texel (white)
    assert_eq!(px(25, 75), [quantize(s); 3]);
    // centre pixel (50, 50): ray along the normal, s = 1, mean of four texels
    assert_eq!(px(50, 50), [128, 128, 128]);
    assert!((out.depth[50 * 101 + 50] - 1.0).abs() < 1e-15);
    // outside the quad (|x| > 0.5): background 0 and the empty markers
    let i = 50 * 101; // column 0, x = -0.5: on the edge, hit
    assert!(out.mask[i]);
    let p2 = params(
        11,
        11,
        Intrinsics::new(5.0, 5.0, 5.0, 5.0),
        Pose::new(id, [0.0, 0.0, 1.0]),
    );
    let o2 = r.render(&p2).unwrap();
    assert_eq!(o2.triangle_id[0], NO_HIT); // x = -1: outside
    assert_eq!(o2.depth[0], 0.0);
    assert_eq!(&o2.image.rgb[0..3], &[0, 0, 0]);
    assert_eq!(o2.barycentric[0], [0.0, 0.0]);
}

#[test]
fn perspective_correct_barycentrics_and_uv() {
    // One triangle tilted in depth: A = (0,0,1), B = (1,0,2), C = (0,1,1) in
    // camera coordinates (identity pose). The ray through (x, y, 1) hits the
    // plane z = 1 + X at t = 1/(1 - x) (for y-independent tilt), point
    // P = t (x, y, 1); barycentrics P = A + b1 (B - A) + b2 (C - A):
    // X = b1, Y = b2  ->  b1 = t x, b2 = t y.
    let pos = vec![[0.0, 0.0, 1.0], [1.0, 0.0, 2.0], [0.0, 1.0, 1.0]];
    let uvs = vec![[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]];
    // texture: 4 columns, 1 row, distinct reds
    let tex = Picture::new(4, 1, vec![0, 0, 0, 80, 0, 0, 160, 0, 0, 240, 0, 0]).unwrap();
    let m = Material {
        name: "m".into(),
        kd: None,
        texture: Some(Arc::new(tex)),
    };
    let mesh = Mesh::from_parts(pos, uvs, vec![[0, 1, 2]], vec![Some(0)], vec![m]).unwrap();
    let r = Renderer::new(Arc::new(mesh)).unwrap();
    let id = focalpose::geometry::identity::<f64>();
    let k = Intrinsics::new(100.0, 100.0, 0.0, 0.0);
    let p = params(40, 60, k, Pose::new(id, [0.0, 0.0, 0.0]));
    let out = r.render(&p).unwrap();
    let mut checked = 0;
    for row in 0..40 {
        for col in 0..60 {
            let (x, y) = (col as f64 / 100.0, row as f64 / 100.0);
            let t = 1.0 / (1.0 - x);
            let (b1, b2) = (t * x, t * y);
            let i = row * 60 + col;
            let inside = b1 > 1e-9 && b2 > 1e-9 && b1 + b2 < 1.0 - 1e-9;
            if !inside {
                continue;
            }
            assert!(out.mask[i], "({row},{col}) should hit");
            assert!((out.depth[i] - t).abs() < 1e-13, "depth ({row},{col})");
            let [o1, o2] = out.barycentric[i];
            assert!(
                (o1 - b1).abs() < 1e-13 && (o2 - b2).abs() < 1e-13,
                "bary ({row},{col})"
            );
            // u = b1 (perspective-correct; an affine screen-space
            // interpolation would give a different value), v = b2.
            // texel column x = 4u - 0.5; 1-row texture so v is irrelevant.
            let xt = 4.0 * b1 - 0.5;
            let x0 = xt.floor();
            let f = xt - x0;
            let texel = |c: f64| [0.0, 80.0, 160.0, 240.0][c.rem_euclid(4.0) as usize] / 255.0;
            let albedo = (1.0 - f) * texel(x0) + f * texel(x0 + 1.0);
            // n = (B-A) x (C-A) = (1,0,1) x (0,1,0) = (-1, 0, 1)/sqrt2
            let d = [x, y, 1.0];
            let dl = (x * x + y * y + 1.0f64).sqrt();
            let cos = ((-d[0] + d[2]) / 2f64.sqrt() / dl).abs();
            let expect = albedo * (0.5 + 0.5 * cos);
            let got = out.image.rgb[3 * i] as f64 / 255.0;
            assert!(
                (got - expect).abs() <= 0.5 / 255.0 + 1e-9,
                "colour ({row},{col}) {got} vs {expect}"
            );
            checked += 1;
        }
    }
    assert!(checked > 300, "{checked}");
}

#[test]
fn shading_factor_and_material_fallbacks() {
    // plane tilted 60 degrees from the view ray: |n . d_hat| = 1/2 -> s = 0.75
    let a = std::f64::consts::FRAC_PI_3;
    let (c, s) = (a.cos(), a.sin());
    let pos = vec![[-c, -1.0, -s], [1.0 * c, -1.0, 1.0 * s], [0.0, 1.0, 0.0]];
    let kd = Material {
        name: "kd".into(),
        kd: Some([1.0, 0.5, 0.2]),
        texture: None,
    };
    let tex_no_uv = Material {
        name: "t".into(),
        kd: Some([0.2, 0.4, 0.6]),
        texture: Some(Arc::new(tex2x2())),
    };
    let id = focalpose::geometry::identity::<f64>();
    let p = params(
        1,
        1,
        Intrinsics::new(100.0, 100.0, 0.0, 0.0),
        Pose::new(id, [0.0, 0.0, 2.0]),
    );
    let cases: Vec<(Option<Material>, [u8; 3])> = vec![
        (None, [191, 191, 191]),          // white * 0.75 = 191.25
        (Some(kd), [191, 96, 38]),        // (1, .5, .2) * .75 * 255 = 191.25, 95.6, 38.25
        (Some(tex_no_uv), [38, 77, 115]), // no UVs in the mesh: Kd
    ];
    for (m, expect) in cases {
        let (tm, mats) = match m {
            Some(m) => (vec![Some(0)], vec![m]),
            None => (vec![None], vec![]),
        };
        let mesh = Mesh::from_parts(pos.clone(), vec![], vec![[0, 1, 2]], tm, mats).unwrap();
        let out = Renderer::new(Arc::new(mesh)).unwrap().render(&p).unwrap();
        assert_eq!(&out.image.rgb[..], &expect[..]);
        assert!((out.depth[0] - 2.0).abs() < 1e-15);
    }
}

#[test]
fn supersampling_averages_fixed_subsamples() {
    // white quad covering x >= 0 (object = camera frame, z = 1); pixel 0 of a
    // 1x2 image with f = 1, cx = 0.5 samples x = -0.5 +- 0.25 (supersample 2):
    // no sub-ray hits; pixel 1 samples 0.5 +- 0.25: all hit.
    // A 1x1 image with cx = 0: sub-rays at x = -0.25, +0.25 (and y = +-0.25):
    // half hit -> colour 0.5 * s, with s per sub-ray.
    let pos = vec![
        [0.0, -5.0, 0.0],
        [5.0, -5.0, 0.0],
        [5.0, 5.0, 0.0],
        [0.0, 5.0, 0.0],
    ];
    let mesh = Mesh::from_parts(
        pos,
        vec![],
        vec![[0, 1, 2], [0, 2, 3]],
        vec![None, None],
        vec![],
    )
    .unwrap();
    let r = Renderer::new(Arc::new(mesh)).unwrap();
    let id = focalpose::geometry::identity::<f64>();
    let mut p = params(
        1,
        1,
        Intrinsics::new(1.0, 1.0, 0.0, 0.0),
        Pose::new(id, [0.0, 0.0, 1.0]),
    );
    p.supersample = 2;
    let out = r.render(&p).unwrap();
    let s = 0.5 + 0.5 / (1.0f64 + 0.0625 + 0.0625).sqrt(); // d = (.25, +-.25, 1)
    let expect = quantize((0.0 + s + 0.0 + s) / 4.0);
    assert_eq!(&out.image.rgb[..], &[expect; 3]);
    // geometry outputs come from the primary ray (x = 0: on the edge, hit)
    assert!(out.mask[0]);
    p.supersample = 1;
    assert_eq!(&r.render(&p).unwrap().image.rgb[..], &[255; 3]);
}

#[test]
fn rgb_chw_is_u8_over_255() {
    let pos = vec![[-1.0, -1.0, 0.0], [1.0, -1.0, 0.0], [0.0, 1.0, 0.0]];
    let kd = Material {
        name: "kd".into(),
        kd: Some([0.3, 0.6, 0.9]),
        texture: None,
    };
    let mesh = Mesh::from_parts(pos, vec![], vec![[0, 1, 2]], vec![Some(0)], vec![kd]).unwrap();
    let r = Renderer::new(Arc::new(mesh)).unwrap();
    let id = focalpose::geometry::identity::<f64>();
    let p = params(
        6,
        8,
        Intrinsics::new(4.0, 4.0, 3.5, 2.5),
        Pose::new(id, [0.0, 0.0, 2.0]),
    );
    let out = r.render(&p).unwrap();
    let t32 = out.image.to_tensor::<f32>();
    let t64 = out.image.to_tensor::<f64>();
    assert_eq!(t32.shape(), &[3, 6, 8]);
    for ch in 0..3 {
        for q in 0..48 {
            let u = out.image.rgb[3 * q + ch];
            assert_eq!(t32.data()[ch * 48 + q], u as f32 / 255.0f32);
            assert_eq!(t64.data()[ch * 48 + q], u as f64 / 255.0);
        }
    }
    assert!(out.hit_count() > 5);
}

#[test]
fn rgb_chw_f32_equals_float32_division_for_every_byte() {
    // torch: uint8 tensor .float() / 255 in float32; we go through f64, which
    // must give the same f32 for every byte value.
    let rgb: Vec<u8> = (0..=255u8).flat_map(|v| [v, 255 - v, v / 2]).collect();
    let n = 256;
    let out = focalpose::render::RenderOutput {
        height: 16,
        width: 16,
        image: Picture::new(16, 16, rgb.clone()).unwrap(),
        depth: vec![0.0; n],
        mask: vec![false; n],
        triangle_id: vec![NO_HIT; n],
        barycentric: vec![[0.0; 2]; n],
    };
    let t = out.image.to_tensor::<f32>();
    for p in 0..n {
        for ch in 0..3 {
            let want = rgb[3 * p + ch] as f32 / 255.0f32;
            assert_eq!(t.data()[ch * n + p].to_bits(), want.to_bits());
        }
    }
}
