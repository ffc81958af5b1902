//! Synthetic training distributions (SPEC 8): Euler / camera conventions
//! against transforms3d (`golden/datasets/synth/generate.py`), PRNG against
//! the reference SplitMix64, determinism and statistics.

use crate::support::root;

use focalpose::synth::samplers::{
    camera_spherical, euler_sxyz, perturb_box, refiner_noise, sample_scene, uniform_rotation,
    world_to_camera, Rng, SynthKind,
};
use focalpose::{BBox, Error, Intrinsics, Pose};
use serde_json::Value;

fn golden() -> Value {
    let p = root().join("golden/datasets/synth/expected.json");
    serde_json::from_str(
        &std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display())),
    )
    .unwrap()
}

fn f(v: &Value) -> f64 {
    v.as_f64().unwrap()
}

#[test]
fn splitmix64_reference_stream() {
    let g = golden();
    let want: Vec<u64> = g["splitmix64_seed_1234567"]
        .as_array()
        .unwrap()
        .iter()
        .map(|v| v.as_str().unwrap().parse().unwrap())
        .collect();
    let mut r = Rng::new(1234567);
    let got: Vec<u64> = (0..want.len()).map(|_| r.next_u64()).collect();
    assert_eq!(got, want);
}

#[test]
fn euler_and_camera_match_transforms3d() {
    let g = golden();
    for e in g["euler_sxyz"].as_array().unwrap() {
        let a = &e["angles"];
        let r = euler_sxyz(f(&a[0]), f(&a[1]), f(&a[2]));
        for i in 0..3 {
            for j in 0..3 {
                assert!((r[i][j] - f(&e["R"][i][j])).abs() < 1e-14, "{e}");
            }
        }
    }
    for c in g["cameras"].as_array().unwrap() {
        let t = camera_spherical(f(&c["rho"]), f(&c["theta"]), f(&c["phi"]), f(&c["roll"]));
        for i in 0..3 {
            assert!((t.t[i] - f(&c["centre"][i])).abs() < 1e-14);
            for j in 0..3 {
                assert!((t.r[i][j] - f(&c["R_wc"][i][j])).abs() < 1e-14, "{c}");
            }
        }
        // The camera looks at the origin: it lies on the optical axis.
        let o = world_to_camera(&t, &[0.0, 0.0, 0.0]);
        assert!(o[0].abs() < 1e-12 && o[1].abs() < 1e-12, "{o:?}");
        assert!((o[2] - f(&c["rho"])).abs() < 1e-12);
    }
}

#[test]
fn same_seed_same_bits() {
    let run = |seed| {
        let mut r = Rng::new(seed);
        let s = sample_scene(&mut r, SynthKind::Cars);
        let (p, k) = refiner_noise(&mut r, &s.tco, &s.k).unwrap();
        let b = perturb_box(
            &mut r,
            &BBox {
                x1: 10.0,
                y1: 20.0,
                x2: 200.0,
                y2: 150.0,
            },
            (200, 300),
        )
        .unwrap();
        (s, p, k, b)
    };
    assert_eq!(run(7), run(7));
    assert_ne!(run(7).0, run(8).0);
}

fn mean_std(v: &[f64]) -> (f64, f64) {
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - m) * (x - m)).sum::<f64>() / (n - 1.0);
    (m, var.sqrt())
}

#[test]
fn uniform_rotation_statistics() {
    let mut r = Rng::new(1);
    let n = 20000;
    let mut entries: Vec<Vec<_>> = (0..9).map(|_| Vec::with_capacity(n)).collect();
    let mut traces = Vec::with_capacity(n);
    for _ in 0..n {
        let m = uniform_rotation(&mut r);
        for i in 0..9 {
            entries[i].push(m[i / 3][i % 3]);
        }
        traces.push(m[0][0] + m[1][1] + m[2][2]);
        // Orthonormal with det +1.
        let det = m[0][0] * (m[1][1] * m[2][2] - m[1][2] * m[2][1])
            - m[0][1] * (m[1][0] * m[2][2] - m[1][2] * m[2][0])
            + m[0][2] * (m[1][0] * m[2][1] - m[1][1] * m[2][0]);
        assert!((det - 1.0).abs() < 1e-12);
    }
    // Haar measure: E[R_ij] = 0, Var[R_ij] = 1/3, E[trace] = 0, Var[trace] = 1.
    for e in &entries {
        let (m, s) = mean_std(e);
        assert!(m.abs() < 0.015, "mean {m}");
        assert!((s * s - 1.0 / 3.0).abs() < 0.01, "var {}", s * s);
    }
    let (m, s) = mean_std(&traces);
    assert!(m.abs() < 0.03 && (s - 1.0).abs() < 0.03, "trace {m} {s}");
}

#[test]
fn scene_statistics() {
    for (kind, (d0, d1)) in [
        (SynthKind::Pix3d, (0.8, 2.4)),
        (SynthKind::Pix3dChair, (0.8, 3.4)),
        (SynthKind::Cars, (0.8, 3.0)),
    ] {
        let mut r = Rng::new(3);
        let n = 5000;
        let (mut dist, mut fs, mut zs) = (vec![], vec![], vec![]);
        for _ in 0..n {
            let s = sample_scene(&mut r, kind);
            let (h, w) = kind.image_hw();
            assert_eq!((s.k.cx, s.k.cy), (w as f64 / 2.0, h as f64 / 2.0));
            assert_eq!(s.k.fx, s.k.fy);
            assert!((200.0..1000.0).contains(&s.k.fx));
            let c = s.twc.t;
            let rho = (c[0] * c[0] + c[1] * c[1] + c[2] * c[2]).sqrt();
            assert!(rho >= d0 - 1e-12 && rho < d1 + 1e-12 && c[2] >= -1e-12);
            dist.push(rho);
            fs.push(s.k.fx);
            // Object inside the 30 cm square around the target, z = 0.
            assert!(s.two.t[0].abs() <= 0.15 && s.two.t[1].abs() <= 0.15 && s.two.t[2] == 0.0);
            // TCO = TWC^-1 TWO.
            let oc = world_to_camera(&s.twc, &s.two.t);
            for i in 0..3 {
                assert!((oc[i] - s.tco.t[i]).abs() < 1e-12);
            }
            zs.push(s.tco.t[2]);
        }
        let (m, sd) = mean_std(&dist);
        let (um, us) = ((d0 + d1) / 2.0, (d1 - d0) / 12f64.sqrt());
        assert!(
            (m - um).abs() < 0.03 * um && (sd - us).abs() < 0.05 * us,
            "{kind:?} {m} {sd}"
        );
        let (m, sd) = mean_std(&fs);
        assert!(
            (m - 600.0).abs() < 10.0 && (sd - 800.0 / 12f64.sqrt()).abs() < 8.0,
            "{m} {sd}"
        );
        assert!(zs.iter().all(|&z| z > 0.0), "object in front of the camera");
    }
}

#[test]
fn refiner_noise_statistics() {
    let mut r = Rng::new(5);
    let tco = Pose {
        r: uniform_rotation(&mut r),
        t: [0.1, -0.2, 2.0],
    };
    let k = Intrinsics {
        fx: 500.0,
        fy: 500.0,
        cx: 150.0,
        cy: 100.0,
    };
    let n = 20000;
    let mut ang = vec![vec![]; 3];
    let mut dt = vec![vec![]; 3];
    let mut df = vec![];
    for _ in 0..n {
        let (p, kk) = refiner_noise(&mut r, &tco, &k).unwrap();
        // R_noise = R*^T R_in; sxyz angles: ai = atan2(R21, R22),
        // aj = -asin(R20), ak = atan2(R10, R00).
        let mut rn = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                rn[i][j] = (0..3).map(|l| tco.r[l][i] * p.r[l][j]).sum();
            }
        }
        ang[0].push(rn[2][1].atan2(rn[2][2]).to_degrees());
        ang[1].push((-rn[2][0]).asin().to_degrees());
        ang[2].push(rn[1][0].atan2(rn[0][0]).to_degrees());
        for i in 0..3 {
            dt[i].push(p.t[i] - tco.t[i]);
        }
        assert_eq!(kk.fx - k.fx, kk.fy - k.fy);
        assert_eq!((kk.cx, kk.cy), (k.cx, k.cy));
        df.push(kk.fx - k.fx);
    }
    for a in &ang {
        let (m, s) = mean_std(a);
        assert!(m.abs() < 0.5 && (s - 15.0).abs() < 0.5, "angle {m} {s}");
    }
    for (d, want) in dt.iter().zip([0.01, 0.01, 0.05]) {
        let (m, s) = mean_std(d);
        assert!(
            m.abs() < 0.03 * want && (s - want).abs() < 0.03 * want,
            "t {m} {s}"
        );
    }
    let (m, s) = mean_std(&df);
    assert!(m.abs() < 2.0 && (s - 75.0).abs() < 2.0, "f {m} {s}");
    let bad = Intrinsics {
        fx: f64::INFINITY,
        ..k
    };
    assert!(matches!(
        refiner_noise(&mut r, &tco, &bad),
        Err(Error::NonFinite { .. })
    ));
}

#[test]
fn perturb_box_range_and_clamp() {
    let mut r = Rng::new(9);
    let b = BBox {
        x1: 50.0,
        y1: 40.0,
        x2: 250.0,
        y2: 140.0,
    }; // c = 10 in x, 5 in y
    let mut seen = std::collections::BTreeSet::new();
    for _ in 0..4000 {
        let p = perturb_box(&mut r, &b, (200, 300)).unwrap();
        let d = [b.x1 - p.x1, b.y1 - p.y1, b.x2 - p.x2, b.y2 - p.y2];
        assert!((-10.0..=9.0).contains(&d[0]) && (-10.0..=9.0).contains(&d[2]));
        assert!((-5.0..=4.0).contains(&d[1]) && (-5.0..=4.0).contains(&d[3]));
        assert!(d.iter().all(|x| x.fract() == 0.0));
        seen.insert(d[0] as i64);
    }
    assert_eq!(seen.len(), 20, "all of -10..=9 drawn");
    // Small boxes (c = 0) are unchanged; boxes at the border are clamped.
    let small = BBox {
        x1: 3.0,
        y1: 3.0,
        x2: 20.0,
        y2: 22.0,
    };
    assert_eq!(perturb_box(&mut r, &small, (200, 300)).unwrap(), small);
    let edge = BBox {
        x1: 0.0,
        y1: 0.0,
        x2: 300.0,
        y2: 200.0,
    };
    for _ in 0..200 {
        let p = perturb_box(&mut r, &edge, (200, 300)).unwrap();
        assert!(p.x1 >= 0.0 && p.y1 >= 0.0 && p.x2 <= 300.0 && p.y2 <= 200.0);
    }
    let bad = BBox { x1: f64::NAN, ..b };
    assert!(matches!(
        perturb_box(&mut r, &bad, (200, 300)),
        Err(Error::NonFinite { .. })
    ));
    let neg = BBox { x2: 10.0, ..b };
    assert!(matches!(
        perturb_box(&mut r, &neg, (200, 300)),
        Err(Error::Invalid { .. })
    ));
}
