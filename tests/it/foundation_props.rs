//! Issue 2: property tests (inverse update round trip, Gram-Schmidt
//! orthonormality, zero errors for identical poses), determinism across
//! rayon thread counts, and a typed error for every bad-input case.

use focalpose::config::{Config, DatasetKind, InitDepth, PoseLossReduction};
use focalpose::crop::{deepim_crop_box, k_crop, roi_align};
use focalpose::eval::metrics::{aggregate, image_errors, median, rotation_error, EvalCase};
use focalpose::geometry::{
    bbox_from_points, det, mat_mul, project_points, project_points_robust, transpose, Vec3,
};
use focalpose::init::initial_theta;
use focalpose::losses::{huber_focal, huber_focal_broadcast, pose_loss, proj_l1};
use focalpose::nprandom::{
    gather_points, release_choice_ids, release_padding_ids, release_point_subset,
    release_subset_ids, RandomState,
};
use focalpose::update::{gram_schmidt, inverse_update, update_focal, update_pose, NetOutput};
use focalpose::{BBox, Error, Intrinsics, Pose, Tensor};

/// A tiny deterministic generator for test inputs (splitmix64).
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> f64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    }
    fn uni(&mut self, a: f64, b: f64) -> f64 {
        a + (b - a) * self.next()
    }
    fn vec(&mut self) -> Vec3<f64> {
        [self.uni(-1., 1.), self.uni(-1., 1.), self.uni(-1., 1.)]
    }
    fn rotation(&mut self) -> [[f64; 3]; 3] {
        gram_schmidt(&self.vec(), &self.vec()).unwrap()
    }
    fn pose(&mut self) -> Pose<f64> {
        let z = self.uni(0.05f64.ln(), 50f64.ln()).exp();
        Pose::new(
            self.rotation(),
            [self.uni(-0.3, 0.3) * z, self.uni(-0.3, 0.3) * z, z],
        )
    }
    fn k(&mut self) -> Intrinsics<f64> {
        let f = self.uni(50f64.ln(), 5000f64.ln()).exp();
        Intrinsics::new(
            f,
            f * self.uni(0.8, 1.2),
            self.uni(300., 340.),
            self.uni(300., 340.),
        )
    }
}

fn cube() -> Vec<Vec3<f64>> {
    let mut v = vec![];
    for x in [-0.2, 0.2] {
        for y in [-0.1, 0.15] {
            for z in [-0.3, 0.25] {
                v.push([x, y, z]);
            }
        }
    }
    v
}

fn is_err<T: std::fmt::Debug>(r: focalpose::Result<T>, what: &str) -> Error {
    match r {
        Ok(v) => panic!("{what}: expected a typed error, got {v:?}"),
        Err(e) => {
            assert!(!e.to_string().is_empty());
            e
        }
    }
}

// ------------------------------------------------------------ properties

#[test]
fn inverse_update_then_update_returns_target() {
    let mut rng = Rng(1);
    let pts = cube();
    let mut worst = 0f64;
    for _ in 0..300 {
        let (pose, k) = (rng.pose(), rng.k());
        let target = rng.pose();
        let e = rng.uni(-0.7, 0.7).exp();
        let tk = Intrinsics::new(k.fx * e, k.fy * e, k.cx, k.cy);
        // the crop K of the UPDATED focal at the input pose (SPEC 4.5)
        let c = deepim_crop_box(&tk, &pose, &pts, 1.4, 4.0 / 3.0).unwrap();
        let kco = k_crop(&tk, &c.crop_box, 240, 320).unwrap();
        let out = inverse_update(&pose, &k, &target, &tk, &kco).unwrap();
        let k2 = update_focal(&k, out.vf).unwrap();
        let p2 = update_pose(&pose, &out, &kco).unwrap();
        for (a, b) in [(k2.fx, tk.fx), (k2.fy, tk.fy)] {
            worst = worst.max((a - b).abs() / b);
        }
        assert_eq!((k2.cx, k2.cy), (tk.cx, tk.cy));
        for (a, b) in p2.values().iter().zip(target.values()) {
            let d = (a - b).abs() / b.abs().max(1.0);
            worst = worst.max(d);
        }
        // the f32 path round-trips too, to float32 precision
        let out32 = inverse_update(
            &pose.cast::<f32>(),
            &k.cast(),
            &target.cast(),
            &tk.cast(),
            &kco.cast(),
        )
        .unwrap();
        let p32 = update_pose(&pose.cast::<f32>(), &out32, &kco.cast()).unwrap();
        for (a, b) in p32.values().iter().zip(target.values()) {
            assert!(
                ((*a as f64) - b).abs() <= 1e-4 * b.abs().max(1.0),
                "f32 round trip"
            );
        }
    }
    println!("inverse/update round trip worst relative error {worst:e}");
    assert!(worst < 1e-12, "round trip error {worst}");
}

#[test]
fn gram_schmidt_is_orthonormal_with_det_one() {
    let mut rng = Rng(2);
    for i in 0..1000 {
        let a1 = rng.vec();
        let mut a2 = rng.vec();
        if i % 10 == 0 {
            // nearly parallel
            let eps = 10f64.powf(rng.uni(-9., -3.));
            a2 = [a1[0] * 2. + eps, a1[1] * 2., a1[2] * 2. - eps];
        }
        let r = gram_schmidt(&a1, &a2).unwrap();
        // e3 = normalise(e1 x a2) is orthogonal to e1 only up to rounding
        // amplified by 1 / sin(angle(a1, a2)) (no re-orthogonalisation, as in
        // the release): the bound is 8 eps / sin.
        let cr = focalpose::geometry::cross(&a1, &a2);
        let nrm = |v: &Vec3<f64>| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        let sin = nrm(&cr) / (nrm(&a1) * nrm(&a2));
        let tol = 8.0 * f64::EPSILON / sin;
        let rtr = mat_mul(&transpose(&r), &r);
        for (i, row) in rtr.iter().enumerate() {
            for (j, v) in row.iter().enumerate() {
                let want = if i == j { 1.0 } else { 0.0 };
                assert!((v - want).abs() < tol, "R^T R [{i}][{j}] = {v}, sin {sin}");
            }
        }
        assert!((det(&r) - 1.0).abs() < tol);
        if sin > 1e-3 {
            assert!((det(&r) - 1.0).abs() < 1e-14);
        }
        // the first column is a1 / |a1|; the second lies in span(a1, a2)
        let n = (a1[0] * a1[0] + a1[1] * a1[1] + a1[2] * a1[2]).sqrt();
        for k in 0..3 {
            assert!((r[k][0] - a1[k] / n).abs() < 1e-15);
        }
        let r32 = gram_schmidt(&a1.map(|x| x as f32), &a2.map(|x| x as f32));
        if let Ok(r32) = r32 {
            let tol32 = 8.0 * f32::EPSILON as f64 / sin;
            assert!((det(&r32) as f64 - 1.0).abs() < tol32.max(1e-5));
        }
    }
}

#[test]
fn errors_are_zero_for_identical_poses() {
    let mut rng = Rng(3);
    let pts = cube();
    for _ in 0..100 {
        let (pose, k) = (rng.pose(), rng.k());
        let b = BBox::new(10.0, 20.0, 110.0, 90.0);
        let c = EvalCase {
            pose_gt: pose,
            k_gt: k,
            pose_pred: pose,
            k_pred: k,
            points: &pts,
            box_gt: b,
            box_pred: b,
            img_hw: (640, 640),
        };
        let e = image_errors(&c).unwrap();
        assert_eq!([e.e_r, e.e_t, e.e_rt, e.e_f, e.e_p], [0.0; 5]);
        assert_eq!(e.iou, 1.0);
        assert_eq!(rotation_error(&pose.r, &pose.r).unwrap(), 0.0);
        let out = NetOutput::from_array([1., 0., 0., 0., 1., 0., 0., 0., 1., 0.]);
        let l = pose_loss(
            PoseLossReduction::MeanAllCoords,
            &pose,
            &pose,
            &out,
            &k,
            &pts,
        )
        .unwrap();
        // identity update of the GT pose: every term is (numerically) zero
        assert!(l.total.abs() < 1e-12, "{l:?}");
        assert_eq!(proj_l1(&k, &pose, &k, &pose, &pts).unwrap(), 0.0);
    }
}

#[test]
fn rotation_error_is_accurate_near_pi() {
    // rotation by pi - d about z: the error is pi - d, even for tiny d
    for d in [1e-3, 1e-6, 1e-9] {
        let a = std::f64::consts::PI - d;
        let r = [
            [a.cos(), -a.sin(), 0.],
            [a.sin(), a.cos(), 0.],
            [0., 0., 1.],
        ];
        let e = rotation_error(&focalpose::geometry::identity(), &r).unwrap();
        assert!((e - a).abs() < 1e-15, "d={d}: {e} vs {a}");
    }
}

#[test]
fn aggregates_follow_spec_thresholds() {
    let mk = |e_r: f64, e_p: f64, iou: f64| focalpose::eval::metrics::PoseErrors {
        e_r,
        e_t: e_r,
        e_rt: e_p,
        e_f: iou,
        e_p,
        iou,
    };
    let pi6 = std::f64::consts::PI / 6.0;
    let errs = [
        mk(pi6, 0.1, 0.5),
        mk(0.1, 0.05, 0.9),
        mk(1.0, 0.2, 0.2),
        mk(0.2, 0.3, 0.7),
    ];
    let a = aggregate(&errs).unwrap();
    assert_eq!(a.acc_r, 0.75); // e_R <= pi/6 counts
    assert_eq!(a.acc_p, 0.5); // e_P <= 0.1 counts
    assert_eq!(a.acc_d, 0.5); // IoU > 0.5 strictly
    assert_eq!(a.median_e_r, (0.2 + pi6) / 2.0);
    assert_eq!(median(&[3.0, 1.0, 2.0]).unwrap(), 2.0);
}

#[test]
fn crop_for_iteration_matches_the_parts() {
    let mut rng = Rng(5);
    let pts = cube();
    for (cfg, hw) in [
        (Config::release(DatasetKind::Cars), (200, 300)),
        (Config::paper(DatasetKind::Pix3d), (640, 640)),
    ] {
        let (k, pose) = (rng.k(), rng.pose());
        let (c, kc) = focalpose::crop::crop_for_iteration(&cfg, &k, &pose, &pts, hw).unwrap();
        let r = cfg.crop_aspect_ratio(hw.0, hw.1);
        let c2 = deepim_crop_box(&k, &pose, &pts, 1.4, r).unwrap();
        assert_eq!(c, c2);
        assert_eq!(kc, k_crop(&k, &c2.crop_box, cfg.net_h, cfg.net_w).unwrap());
        is_err(
            focalpose::crop::crop_for_iteration(&cfg, &k, &pose, &pts, (0, 3)),
            "zero image",
        );
    }
}

/// SPEC 4.3's measured fact, re-checked with our own roi_align and K_crop: a
/// Gaussian bump centred at pixel coordinate (u0, v0) (pixel c at coordinate
/// c) lands, after cropping, at the centroid `K_crop` predicts:
/// `u' = sx (u0 - x1) - 0.5` (the `cx'` of `k_crop` for a camera centred on it).
#[test]
fn k_crop_is_consistent_with_roi_align() {
    let (h, w) = (120usize, 160usize);
    for (u0, v0, b) in [
        (70.3, 50.7, BBox::new(40.25, 20.5, 110.75, 85.0)),
        (90.0, 60.0, BBox::new(55.0, 30.0, 125.0, 82.5)),
    ] {
        let sig = 3.0f64;
        let img: Vec<f64> = (0..h * w)
            .map(|i| {
                let (r, c) = ((i / w) as f64, (i % w) as f64);
                (-((c - u0).powi(2) + (r - v0).powi(2)) / (2.0 * sig * sig)).exp()
            })
            .collect();
        let image = Tensor::from_vec(&[1, h, w], img).unwrap();
        let (oh, ow) = (240, 320);
        let crop = roi_align(&image, &b, oh, ow, 4).unwrap();
        let (mut s, mut su, mut sv) = (0.0, 0.0, 0.0);
        for (i, &v) in crop.data().iter().enumerate() {
            s += v;
            su += v * (i % ow) as f64;
            sv += v * (i / ow) as f64;
        }
        // a camera whose principal point sits on the bump centre
        let k = Intrinsics::new(500.0, 500.0, u0, v0);
        let kc = k_crop(&k, &b, oh, ow).unwrap();
        let (du, dv) = (su / s - kc.cx, sv / s - kc.cy);
        println!("centroid offset vs K_crop: ({du:e}, {dv:e}) px");
        assert!(du.abs() < 2e-4 && dv.abs() < 2e-4, "({du}, {dv})");
    }
}

#[test]
fn release_point_subset_matches_ids() {
    let pts: Vec<Vec3<f64>> = (0..1500).map(|i| [i as f64, 0.5, -1.0]).collect();
    let sub = release_point_subset(&pts, 2600, 2000).unwrap();
    let ids = release_subset_ids(1500, 2600, 2000).unwrap();
    assert_eq!(sub, gather_points(&pts, &ids).unwrap());
    // no padding: plain choice
    let ids = release_subset_ids(2600, 2600, 2000).unwrap();
    assert_eq!(ids, release_choice_ids(2600, 2000).unwrap());
    assert_eq!(ids, RandomState::new(0).permutation(2600)[..2000].to_vec());
}

// ----------------------------------------------------------- determinism

#[test]
fn roi_align_bitwise_identical_across_thread_counts() {
    let (c, h, w) = (3, 64, 80);
    let mut rng = Rng(4);
    let img: Vec<f32> = (0..c * h * w).map(|_| rng.next() as f32).collect();
    let image = Tensor::from_vec(&[c, h, w], img).unwrap();
    let b = BBox::new(-7.3f32, 3.9, 70.2, 66.6);
    let run = |n: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(n)
            .build()
            .unwrap()
            .install(|| roi_align(&image, &b, 240, 320, 4).unwrap())
    };
    let r1 = run(1);
    for n in [2, 4] {
        let rn = run(n);
        assert!(r1
            .data()
            .iter()
            .zip(rn.data())
            .all(|(a, b)| a.to_bits() == b.to_bits()));
    }
    assert_eq!(r1.shape(), &[3, 240, 320]);
    // repeated runs identical too
    assert!(run(2)
        .data()
        .iter()
        .zip(r1.data())
        .all(|(a, b)| a.to_bits() == b.to_bits()));
}

// -------------------------------------------------------------- bad input

const NAN: f64 = f64::NAN;
const INF: f64 = f64::INFINITY;

#[test]
fn bad_input_projection_and_boxes() {
    let pose = Pose::new(focalpose::geometry::identity(), [0., 0., 1.]);
    let k = Intrinsics::new(600., 600., 320., 240.);
    let pts = cube();
    for bad_k in [
        Intrinsics::new(NAN, 600., 320., 240.),
        Intrinsics::new(600., INF, 320., 240.),
        Intrinsics::new(0., 600., 320., 240.),
        Intrinsics::new(600., -1., 320., 240.),
    ] {
        is_err(project_points(&bad_k, &pose, &pts), "project_points bad K");
        is_err(project_points_robust(&bad_k, &pose, &pts), "robust bad K");
        is_err(deepim_crop_box(&bad_k, &pose, &pts, 1.4, 1.0), "crop bad K");
        is_err(
            k_crop(&bad_k, &BBox::new(0., 0., 10., 10.), 240, 320),
            "k_crop bad K",
        );
    }
    let mut bad_pose = pose;
    bad_pose.r[1][2] = NAN;
    is_err(project_points_robust(&k, &bad_pose, &pts), "NaN pose");
    bad_pose = pose;
    bad_pose.t[0] = INF;
    is_err(project_points(&k, &bad_pose, &pts), "inf pose");
    is_err(
        project_points_robust(&k, &pose, &[[0., NAN, 0.]]),
        "NaN point",
    );
    is_err(project_points_robust(&k, &pose, &[]), "empty points");
    is_err(project_points(&k, &pose, &[]), "empty points");
    // plain projection needs z > 0
    is_err(project_points(&k, &pose, &[[0., 0., -1.]]), "z = 0");
    is_err(project_points(&k, &pose, &[[0., 0., -2.]]), "z < 0");
    // robust projection clamps instead: finite output
    let uv = project_points_robust(&k, &pose, &[[0.1, 0., -2.]]).unwrap();
    assert!(uv[0][0].is_finite());
    is_err(bbox_from_points::<f64>(&[]), "empty uv");
    is_err(bbox_from_points(&[[1.0, NAN]]), "NaN uv");
    // zero-area boxes
    for b in [
        BBox::new(5., 5., 5., 10.),
        BBox::new(5., 5., 10., 5.),
        BBox::new(5., 5., 4., 10.),
    ] {
        is_err(k_crop(&k, &b, 240, 320), "k_crop zero-area box");
    }
    is_err(
        k_crop(&k, &BBox::new(0., 0., NAN, 10.), 240, 320),
        "k_crop NaN box",
    );
    is_err(
        k_crop(&k, &BBox::new(0., 0., 10., 10.), 0, 320),
        "k_crop zero size",
    );
    is_err(deepim_crop_box(&k, &pose, &pts, 0.0, 1.0), "lambda 0");
    is_err(deepim_crop_box(&k, &pose, &pts, 1.4, NAN), "aspect NaN");
    is_err(
        deepim_crop_box(&k, &pose, &[], 1.4, 1.0),
        "crop empty points",
    );
    // a single point gives a zero-area render box around the origin: the
    // crop box is degenerate only if the origin coincides with it
    is_err(
        deepim_crop_box(&k, &pose, &[[0., 0., 0.]], 1.4, 1.0),
        "degenerate crop",
    );
}

#[test]
fn bad_input_roi_align() {
    let img = Tensor::from_vec(&[1, 4, 4], vec![0.5f32; 16]).unwrap();
    let b = BBox::new(0f32, 0., 3., 3.);
    is_err(
        roi_align(&img, &BBox::new(0., NAN as f32, 3., 3.), 2, 2, 4),
        "NaN box",
    );
    is_err(roi_align(&img, &b, 0, 2, 4), "zero output");
    let flat = Tensor::from_vec(&[16], vec![0.5f32; 16]).unwrap();
    is_err(roi_align(&flat, &b, 2, 2, 4), "not CxHxW");
    let empty = Tensor::from_vec(&[1, 0, 4], vec![]).unwrap();
    is_err(roi_align(&empty, &b, 2, 2, 4), "empty image");
    let mut d = vec![0.5f32; 16];
    d[5] = f32::INFINITY;
    is_err(
        roi_align(&Tensor::from_vec(&[1, 4, 4], d).unwrap(), &b, 2, 2, 4),
        "inf image",
    );
    // adaptive sampling (sampling_ratio = 0) on a gigantic box: typed limit error
    let e = is_err(
        roi_align(&img, &BBox::new(0., 0., 1e9, 1e9), 2, 2, 0),
        "huge adaptive grid",
    );
    assert!(matches!(e, Error::Limit { .. }), "{e}");
}

#[test]
fn bad_input_init() {
    let cfg = Config::release(DatasetKind::Pix3d);
    let k = Intrinsics::new(600., 600., 320., 320.);
    let pts = cube();
    let b = BBox::new(100., 100., 200., 220.);
    assert!(initial_theta(&cfg, &b, &k, (640, 640), &pts).is_ok());
    is_err(
        initial_theta(
            &cfg,
            &BBox::new(100., 100., 100., 220.),
            &k,
            (640, 640),
            &pts,
        ),
        "zero-area box",
    );
    is_err(
        initial_theta(
            &cfg,
            &BBox::new(NAN, 100., 200., 220.),
            &k,
            (640, 640),
            &pts,
        ),
        "NaN box",
    );
    is_err(
        initial_theta(&cfg, &b, &k, (640, 640), &[]),
        "auto-depth empty points",
    );
    is_err(
        initial_theta(&cfg, &b, &k, (640, 640), &[[0.0, INF, 0.0]]),
        "inf points",
    );
    // a single point has no extent: auto depth would be 0
    is_err(
        initial_theta(&cfg, &b, &k, (640, 640), &[[0.1, 0.2, 0.3]]),
        "zero depth",
    );
    is_err(
        initial_theta(
            &cfg,
            &b,
            &Intrinsics::new(600., 600., NAN, 320.),
            (640, 640),
            &pts,
        ),
        "NaN K",
    );
    let mut c2 = cfg.clone();
    c2.f0 = 0.0;
    is_err(initial_theta(&c2, &b, &k, (640, 640), &pts), "f0 = 0");
    c2.f0 = -5.0;
    is_err(initial_theta(&c2, &b, &k, (640, 640), &pts), "f0 < 0");
    let mut p = Config::paper(DatasetKind::Pix3d);
    is_err(initial_theta(&p, &b, &k, (0, 640), &pts), "zero image size");
    p.init_depth = InitDepth::Fixed(0.0);
    is_err(initial_theta(&p, &b, &k, (640, 640), &pts), "z0 = 0");
}

#[test]
fn bad_input_update() {
    let pose = Pose::new(focalpose::geometry::identity(), [0.1, 0.0, 2.0]);
    let k = Intrinsics::new(600., 600., 320., 240.);
    let ok = NetOutput::from_array([1., 0., 0., 0., 1., 0., 1., 2., 1.1, 0.1]);
    assert!(update_pose(&pose, &ok, &k).is_ok());
    is_err(gram_schmidt(&[0., 0., 0.], &[0., 1., 0.]), "zero a1");
    is_err(gram_schmidt(&[1., 2., 3.], &[2., 4., 6.]), "a1 parallel a2");
    is_err(gram_schmidt(&[1., 2., 3.], &[0., 0., 0.]), "zero a2");
    is_err(gram_schmidt(&[NAN, 0., 1.], &[0., 1., 0.]), "NaN a1");
    is_err(gram_schmidt(&[1., 0., 1.], &[0., INF, 0.]), "inf a2");
    let mut o = ok;
    o.a1 = [0., 0., 0.];
    is_err(update_pose(&pose, &o, &k), "update zero a1");
    o = ok;
    o.v[1] = NAN;
    is_err(update_pose(&pose, &o, &k), "update NaN v");
    for z in [0.0, -1.0] {
        let mut p = pose;
        p.t[2] = z;
        is_err(update_pose(&p, &ok, &k), "update z <= 0");
        is_err(inverse_update(&p, &k, &pose, &k, &k), "inverse z <= 0");
        is_err(
            inverse_update(&pose, &k, &p, &k, &k),
            "inverse target z <= 0",
        );
    }
    is_err(
        update_pose(&pose, &ok, &Intrinsics::new(0., 600., 1., 1.)),
        "K_crop f = 0",
    );
    is_err(update_focal(&k, NAN), "vf NaN");
    is_err(update_focal(&k, 1000.0), "exp overflow");
    is_err(
        update_focal(&Intrinsics::new(-600., 600., 320., 240.), 0.1),
        "f < 0",
    );
    is_err(
        inverse_update(&pose, &Intrinsics::new(0., 1., 0., 0.), &pose, &k, &k),
        "inverse f = 0",
    );
}

#[test]
fn bad_input_losses_metrics_random() {
    let pose = Pose::new(focalpose::geometry::identity(), [0.1, 0.0, 2.0]);
    let k = Intrinsics::new(600., 600., 320., 240.);
    let pts = cube();
    let out = NetOutput::from_array([1., 0., 0., 0., 1., 0., 1., 2., 1.1, 0.1]);
    is_err(huber_focal(0.0, 600.0), "huber f = 0");
    is_err(huber_focal(600.0, NAN), "huber NaN");
    is_err(huber_focal_broadcast(&[600.0], &[]), "broadcast length");
    is_err(huber_focal_broadcast::<f64>(&[], &[]), "broadcast empty");
    is_err(
        pose_loss(
            PoseLossReduction::MeanAllCoords,
            &pose,
            &pose,
            &out,
            &k,
            &[],
        ),
        "loss empty points",
    );
    let mut p0 = pose;
    p0.t[2] = 0.0;
    is_err(
        pose_loss(PoseLossReduction::MeanPointL1, &pose, &p0, &out, &k, &pts),
        "loss z_in = 0",
    );
    let b = BBox::new(10.0, 20.0, 110.0, 90.0);
    let base = EvalCase {
        pose_gt: pose,
        k_gt: k,
        pose_pred: pose,
        k_pred: k,
        points: &pts,
        box_gt: b,
        box_pred: b,
        img_hw: (640, 640),
    };
    let mut c = base;
    c.box_gt = BBox::new(10.0, 20.0, 10.0, 90.0);
    is_err(image_errors(&c), "zero-area GT box");
    c = base;
    c.points = &[];
    is_err(image_errors(&c), "metrics empty points");
    c = base;
    c.pose_gt.t = [0.0; 3];
    is_err(image_errors(&c), "t* = 0");
    c = base;
    c.k_pred.fx = -1.0;
    is_err(image_errors(&c), "metrics f <= 0");
    c = base;
    c.box_pred.x1 = NAN;
    is_err(image_errors(&c), "NaN predicted box");
    is_err(median::<f64>(&[]), "median empty");
    let mut rn = focalpose::geometry::identity::<f64>();
    rn[2][1] = NAN;
    is_err(
        rotation_error(&rn, &focalpose::geometry::identity()),
        "rotation_error NaN",
    );
    is_err(
        focalpose::eval::metrics::iou(&b, &BBox::new(0., 0., INF, 1.)),
        "iou inf",
    );
    is_err(focalpose::losses::huber(NAN), "huber NaN");
    is_err(
        focalpose::geometry::transform_points(&pose, &[[NAN, 0., 0.]]),
        "transform NaN",
    );
    is_err(median(&[1.0, NAN]), "median NaN");
    is_err(aggregate::<f64>(&[]), "aggregate empty");
    is_err(
        RandomState::new(0).choice_without_replacement(10, 11),
        "choice k > n",
    );
    is_err(
        RandomState::new(0).choice_without_replacement(0, 0),
        "choice n = 0",
    );
    is_err(RandomState::new(0).randint(0, 3), "randint high 0");
    is_err(release_padding_ids(&[]), "padding empty db");
    is_err(release_padding_ids(&[10, 0]), "padding empty mesh");
    is_err(release_subset_ids(3000, 2600, 2000), "n_pad < n");
    is_err(release_point_subset::<f64>(&[], 2600, 2000), "subset empty");
    is_err(
        release_point_subset(&[[NAN, 0., 0.]], 2600, 2000),
        "subset NaN",
    );
    is_err(gather_points(&pts, &[100]), "gather out of range");
}
