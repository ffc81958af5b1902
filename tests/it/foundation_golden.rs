//! Issue 2: every geometry stage against the committed torch / torchvision /
//! numpy goldens (`golden/foundation/`, generator `generate.py`).
//! f64 is compared with torch float64, f32 with torch float32 (bitwise where
//! the release's operation order is reproduced, else a stated ULP bound).
//! A missing golden file fails the test.

use crate::support::root;
use focalpose::config::{Config, DatasetKind, PoseLossReduction};
use focalpose::crop::{deepim_crop_box, k_crop, roi_align};
use focalpose::eval::metrics::{aggregate, image_errors, median, EvalCase, PoseErrors};
use focalpose::geometry::{
    bbox_from_points, project_points, project_points_robust, transform_points, Vec3,
};
use focalpose::init::initial_theta;
use focalpose::losses::{
    batch_losses, huber_focal, huber_focal_broadcast, loss_dr, pose_loss, LossSample,
};
use focalpose::nprandom::{release_padding_ids, release_subset_ids, RandomState};
use focalpose::update::{gram_schmidt, update_focal, update_pose, NetOutput};
use focalpose::{BBox, Intrinsics, Pose, Real, Tensor};
use safetensors::SafeTensors;

// ------------------------------------------------------------- helpers

fn golden_path(name: &str) -> String {
    format!("{}/golden/foundation/{name}", root().display())
}

fn load(name: &str) -> Vec<u8> {
    let p = golden_path(name);
    std::fs::read(&p).unwrap_or_else(|e| {
        panic!("missing golden file {p}: {e} (run golden/foundation/generate.py)")
    })
}

struct G<'a>(SafeTensors<'a>);

impl<'a> G<'a> {
    fn raw(&self, name: &str) -> (safetensors::Dtype, Vec<usize>, &'a [u8]) {
        let t = self
            .0
            .tensor(name)
            .unwrap_or_else(|e| panic!("golden tensor {name}: {e}"));
        (t.dtype(), t.shape().to_vec(), t.data())
    }
    /// An input stored as F64, cast to T (round to nearest, like torch `.float()`).
    fn input<T: Real>(&self, name: &str) -> Vec<T> {
        let (dt, _, d) = self.raw(name);
        assert_eq!(dt, safetensors::Dtype::F64, "{name}");
        d.chunks(8).map(|c| T::from_f64(f64::read_le(c))).collect()
    }
    /// An output of the torch dtype matching T (`f32/name` or `f64/name`).
    fn out<T: Real>(&self, name: &str) -> Vec<T> {
        let full = format!("{}/{name}", if T::BYTES == 4 { "f32" } else { "f64" });
        let (dt, _, d) = self.raw(&full);
        let want = if T::BYTES == 4 {
            safetensors::Dtype::F32
        } else {
            safetensors::Dtype::F64
        };
        assert_eq!(dt, want, "{full}");
        d.chunks(T::BYTES).map(T::read_le).collect()
    }
    fn i64s(&self, name: &str) -> Vec<i64> {
        let (dt, _, d) = self.raw(name);
        assert_eq!(dt, safetensors::Dtype::I64, "{name}");
        d.chunks(8)
            .map(|c| i64::from_le_bytes(c.try_into().unwrap()))
            .collect()
    }
    fn u8s<T: Real>(&self, name: &str) -> Vec<u8> {
        let full = format!("{}/{name}", if T::BYTES == 4 { "f32" } else { "f64" });
        self.raw(&full).2.to_vec()
    }
    fn shape(&self, name: &str) -> Vec<usize> {
        self.raw(name).1
    }
}

/// Tolerance: an element passes if within `ulp` units in the last place, or
/// `|a - b| <= rel * max(|b|, floor)`.
#[derive(Clone, Copy)]
struct Tol {
    ulp: u64,
    rel: f64,
    floor: f64,
}
const BITWISE: Tol = Tol {
    ulp: 0,
    rel: 0.0,
    floor: 0.0,
};
const F64REL: Tol = Tol {
    ulp: 0,
    rel: 1e-12,
    floor: 0.0,
};
fn ulp(n: u64) -> Tol {
    Tol {
        ulp: n,
        rel: 0.0,
        floor: 0.0,
    }
}
fn rel(r: f64, floor: f64) -> Tol {
    Tol {
        ulp: 0,
        rel: r,
        floor,
    }
}

/// Compare, print the measured max ULP / relative error, and fail naming the
/// worst element (index and both values).
fn check<T: Real>(name: &str, got: &[T], want: &[T], tol: Tol) {
    assert_eq!(got.len(), want.len(), "{name}: length");
    let (mut max_ulp, mut max_rel, mut max_abs) = (0u64, 0f64, 0f64);
    let mut worst: Option<(usize, f64, f64, u64)> = None;
    let mut nbad = 0usize;
    for (i, (&a, &b)) in got.iter().zip(want).enumerate() {
        let (af, bf) = (a.to_f64(), b.to_f64());
        let u = if a.is_finite() && b.is_finite() {
            a.ulp_distance(b)
        } else if af.to_bits() == bf.to_bits() {
            0
        } else {
            u64::MAX
        };
        let d = (af - bf).abs();
        let r = if d == 0.0 {
            0.0
        } else {
            d / bf.abs().max(tol.floor).max(f64::MIN_POSITIVE)
        };
        max_ulp = max_ulp.max(u);
        max_rel = max_rel.max(r);
        max_abs = max_abs.max(d);
        let ok = u <= tol.ulp || (tol.rel > 0.0 && d <= tol.rel * bf.abs().max(tol.floor));
        if !ok {
            nbad += 1;
            if worst.is_none_or(|(_, _, _, wu)| u > wu) {
                worst = Some((i, af, bf, u));
            }
        }
    }
    println!(
        "[{}] {name}: n={} max_ulp={max_ulp} max_rel={max_rel:.3e} max_abs={max_abs:.3e}",
        T::DTYPE,
        got.len()
    );
    if let Some((i, a, b, u)) = worst {
        panic!(
            "[{}] {name}: {nbad} elements over tolerance; worst index {i}: got {a:e} want {b:e} ({u} ulp)",
            T::DTYPE
        );
    }
}

fn pose_at<T: Real>(m: &[T], b: usize) -> Pose<T> {
    let o = &m[b * 16..b * 16 + 16];
    Pose::new(
        [[o[0], o[1], o[2]], [o[4], o[5], o[6]], [o[8], o[9], o[10]]],
        [o[3], o[7], o[11]],
    )
}
fn k_at<T: Real>(m: &[T], b: usize) -> Intrinsics<T> {
    let o = &m[b * 9..b * 9 + 9];
    Intrinsics::new(o[0], o[4], o[2], o[5])
}
fn pts_at<T: Real>(p: &[T], b: usize, n: usize) -> Vec<Vec3<T>> {
    (0..n)
        .map(|i| {
            let o = &p[(b * n + i) * 3..(b * n + i) * 3 + 3];
            [o[0], o[1], o[2]]
        })
        .collect()
}
fn box_at<T: Real>(m: &[T], b: usize) -> BBox<T> {
    BBox::new(m[4 * b], m[4 * b + 1], m[4 * b + 2], m[4 * b + 3])
}
fn k_vals<T: Real>(k: &Intrinsics<T>) -> [T; 4] {
    [k.fx, k.fy, k.cx, k.cy]
}
fn gold_k<T: Real>(m: &[T], b: usize) -> [T; 4] {
    k_vals(&k_at(m, b))
}
fn pose16<T: Real>(p: &Pose<T>) -> Vec<T> {
    p.to_matrix4().iter().flatten().copied().collect()
}

// --------------------------------------------------------------- stages

fn projection<T: Real>(tol_uv: Tol, tol_cam: Tol) {
    let bytes = load("projection.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let b_n = g.shape("points")[0];
    let (kk, tt, pp) = (
        g.input::<T>("K"),
        g.input::<T>("TCO"),
        g.input::<T>("points"),
    );
    let front = g.u8s::<T>("front");
    let (mut rob, mut plain, mut plain_w, mut boxes, mut cam) =
        (vec![], vec![], vec![], vec![], vec![]);
    let (w_rob, w_plain, w_box, w_cam) = (
        g.out::<T>("uv_robust"),
        g.out::<T>("uv_plain"),
        g.out::<T>("box"),
        g.out::<T>("cam"),
    );
    let mut n_behind = 0;
    for b in 0..b_n {
        let (k, pose, pts) = (k_at(&kk, b), pose_at(&tt, b), pts_at(&pp, b, n));
        let uv = project_points_robust(&k, &pose, &pts).unwrap();
        rob.extend(uv.iter().flatten());
        boxes.extend(bbox_from_points(&uv).unwrap().to_array());
        cam.extend(transform_points(&pose, &pts).unwrap().iter().flatten());
        match project_points(&k, &pose, &pts) {
            Ok(uvp) => {
                assert_eq!(
                    front[b], 1,
                    "case {b}: plain projection accepted a point behind the camera"
                );
                plain.extend(uvp.iter().flatten());
                plain_w.extend_from_slice(&w_plain[b * n * 2..(b + 1) * n * 2]);
            }
            Err(_) => {
                assert_eq!(
                    front[b], 0,
                    "case {b}: plain projection rejected a valid case"
                );
                n_behind += 1;
            }
        }
    }
    assert!(n_behind >= 10, "edge cases behind the camera present");
    check("projection/uv_robust", &rob, &w_rob, tol_uv);
    check("projection/uv_plain", &plain, &plain_w, tol_uv);
    check("projection/box", &boxes, &w_box, tol_uv);
    check("projection/transform", &cam, &w_cam, tol_cam);
}

#[test]
fn projection_f64() {
    projection::<f64>(F64REL, rel(1e-12, 1e-3));
}
#[test]
fn projection_f32() {
    projection::<f32>(BITWISE, BITWISE);
}

fn init<T: Real>(tol: Tol) {
    let bytes = load("init.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let bn = g.shape("points")[0];
    let (kg, bx, hw, pp) = (
        g.input::<T>("K_given"),
        g.input::<T>("boxes"),
        g.input::<f64>("img_hw"),
        g.input::<T>("points"),
    );
    let rel_cfg = Config::release(DatasetKind::Pix3d);
    let pap_cfg = Config::paper(DatasetKind::Pix3d);
    let (mut r, mut p) = (vec![], vec![]);
    for b in 0..bn {
        let imhw = (hw[2 * b] as usize, hw[2 * b + 1] as usize);
        let kgb = k_at(&kg, b);
        let (pose, k0) =
            initial_theta(&rel_cfg, &box_at(&bx, b), &kgb, imhw, &pts_at(&pp, b, n)).unwrap();
        let f0 = T::from_f64(600.0);
        assert_eq!(k_vals(&k0), [f0, f0, kgb.cx, kgb.cy]);
        r.extend(pose16(&pose));
        let (pose, k0) = initial_theta(&pap_cfg, &box_at(&bx, b), &kgb, imhw, &[]).unwrap();
        assert_eq!(k0.cx.to_f64(), imhw.1 as f64 / 2.0);
        p.extend(pose16(&pose));
    }
    check("init/release_TCO", &r, &g.out::<T>("release_TCO"), tol);
    check("init/paper_TCO", &p, &g.out::<T>("paper_TCO"), tol);
}

#[test]
fn init_f64() {
    init::<f64>(F64REL);
}
#[test]
fn init_f32() {
    init::<f32>(BITWISE);
}

const ASPECTS: [f64; 4] = [1.0, 320.0 / 240.0, 300.0 / 200.0, 1.0];
const NETS: [(usize, usize); 4] = [(240, 320), (200, 300), (640, 640), (240, 320)];

fn crop<T: Real>(tol: Tol, tol_k: Tol) {
    let bytes = load("crop.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let bn = g.shape("points")[0];
    let (kk, tt, pp) = (
        g.input::<T>("K"),
        g.input::<T>("TCO"),
        g.input::<T>("points"),
    );
    let group = g.i64s("group");
    assert_eq!(g.input::<f64>("aspects"), ASPECTS.to_vec());
    let (mut rb, mut oc, mut cb, mut kc) = (vec![], vec![], vec![], vec![]);
    let wk = g.out::<T>("K_crop");
    let mut wkc = vec![];
    for b in 0..bn {
        let gi = group[b] as usize;
        let c = deepim_crop_box(
            &k_at(&kk, b),
            &pose_at(&tt, b),
            &pts_at(&pp, b, n),
            T::from_f64(1.4),
            T::from_f64(ASPECTS[gi]),
        )
        .unwrap();
        rb.extend(c.render_box.to_array());
        oc.extend(c.origin_uv);
        cb.extend(c.crop_box.to_array());
        kc.extend(k_vals(
            &k_crop(&k_at(&kk, b), &c.crop_box, NETS[gi].0, NETS[gi].1).unwrap(),
        ));
        wkc.extend(gold_k(&wk, b));
    }
    check("crop/render_box", &rb, &g.out::<T>("render_box"), tol);
    check("crop/origin_uv", &oc, &g.out::<T>("origin_uv"), tol);
    check("crop/crop_box", &cb, &g.out::<T>("crop_box"), tol);
    check("crop/K_crop(chain)", &kc, &wkc, tol_k);
    // standalone K_crop on random and edge-case boxes
    let (k2, b2, w2) = (
        g.input::<T>("kc_K"),
        g.input::<T>("kc_boxes"),
        g.out::<T>("kc_K_crop"),
    );
    let (mut got, mut want) = (vec![], vec![]);
    for b in 0..bn {
        let gi = b % 4;
        got.extend(k_vals(
            &k_crop(&k_at(&k2, b), &box_at(&b2, b), NETS[gi].0, NETS[gi].1).unwrap(),
        ));
        want.extend(gold_k(&w2, b));
    }
    check("crop/K_crop", &got, &want, tol_k);
}

#[test]
fn crop_f64() {
    crop::<f64>(F64REL, rel(1e-12, 1.0));
}
#[test]
fn crop_f32() {
    crop::<f32>(BITWISE, BITWISE);
}

fn roi<T: Real>(tol: Tol) {
    let bytes = load("roi_align.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    for (group, img) in [("a", "a"), ("b", "a"), ("c", "a"), ("big", "big")] {
        let shape = g.shape(&format!("{img}/image"));
        let image = Tensor::from_vec(&shape, g.input::<T>(&format!("{img}/image"))).unwrap();
        let boxes = g.input::<T>(&format!("{img}/boxes"));
        let meta = g.i64s(&format!("{group}/meta"));
        let (oh, ow, sr) = (meta[0] as usize, meta[1] as usize, meta[2] as usize);
        let mut got = vec![];
        for b in 0..boxes.len() / 4 {
            got.extend_from_slice(
                roi_align(&image, &box_at(&boxes, b), oh, ow, sr)
                    .unwrap()
                    .data(),
            );
        }
        check(
            &format!("roi_align/{group} ({oh}x{ow}, sr={sr})"),
            &got,
            &g.out::<T>(&format!("{group}/out")),
            tol,
        );
    }
}

#[test]
fn roi_align_f64() {
    roi::<f64>(rel(1e-12, 1e-3));
}
#[test]
fn roi_align_f32() {
    roi::<f32>(BITWISE);
}

/// `tol_exp`: exp and K_out (our exp vs torch's MKL-VML exp: 1 ulp apart at
/// most, K_out 2 ulp); `tol_chain`: K_crop_out recomputed from our K_out.
fn update<T: Real>(tol_exp: Tol, tol_chain: Tol, tol_exact: Tol) {
    let bytes = load("update.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let bn = g.shape("points")[0];
    let (kk, tt, pp) = (
        g.input::<T>("K"),
        g.input::<T>("TCO"),
        g.input::<T>("points"),
    );
    let (a, v, vf) = (g.input::<T>("a"), g.input::<T>("v"), g.input::<T>("vf"));
    let group = g.i64s("group");
    let (mut dr, mut ko, mut kco, mut tout) = (vec![], vec![], vec![], vec![]);
    let mut kco_iso = vec![];
    let (wko, wkco) = (g.out::<T>("K_out"), g.out::<T>("K_crop_out"));
    let (mut wko4, mut wkco4) = (vec![], vec![]);
    for b in 0..bn {
        let gi = group[b] as usize;
        let mut arr = [T::zero(); 10];
        arr[..6].copy_from_slice(&a[6 * b..6 * b + 6]);
        arr[6..9].copy_from_slice(&v[3 * b..3 * b + 3]);
        arr[9] = vf[b];
        let o = NetOutput::from_array(arr);
        assert_eq!(o.to_array(), arr);
        let m = gram_schmidt(&o.a1, &o.a2).unwrap();
        dr.extend(m.iter().flatten());
        let k = k_at(&kk, b);
        let pose = pose_at(&tt, b);
        let kout = update_focal(&k, o.vf).unwrap();
        ko.extend(k_vals(&kout));
        wko4.extend(gold_k(&wko, b));
        let c = deepim_crop_box(
            &kout,
            &pose,
            &pts_at(&pp, b, n),
            T::from_f64(1.4),
            T::from_f64(ASPECTS[gi]),
        )
        .unwrap();
        let kc = k_crop(&kout, &c.crop_box, NETS[gi].0, NETS[gi].1).unwrap();
        kco.extend(k_vals(&kc));
        wkco4.extend(gold_k(&wkco, b));
        // K_crop_out from the golden K_out isolates crop box + K_crop
        let gk = k_at(&wko, b);
        let c = deepim_crop_box(
            &gk,
            &pose,
            &pts_at(&pp, b, n),
            T::from_f64(1.4),
            T::from_f64(ASPECTS[gi]),
        )
        .unwrap();
        kco_iso.extend(k_vals(
            &k_crop(&gk, &c.crop_box, NETS[gi].0, NETS[gi].1).unwrap(),
        ));
        // the pose update itself, fed the golden K_crop_out to isolate it
        let p = update_pose(&pose, &o, &k_at(&wkco, b)).unwrap();
        tout.extend(pose16(&p));
    }
    check(
        "update/dR (Gram-Schmidt)",
        &dr,
        &g.out::<T>("dR"),
        tol_exact,
    );
    check("update/K_out (exp)", &ko, &wko4, tol_exp);
    check(
        "update/K_crop_out (chain from own K_out)",
        &kco,
        &wkco4,
        tol_chain,
    );
    check(
        "update/K_crop_out (from golden K_out)",
        &kco_iso,
        &wkco4,
        tol_exact,
    );
    check("update/TCO_out", &tout, &g.out::<T>("TCO_out"), tol_exact);
    let ex = g.input::<T>("exp_x");
    let unit = Intrinsics::new(T::one(), T::one(), T::zero(), T::zero());
    let e: Vec<T> = ex
        .iter()
        .map(|&x| update_focal(&unit, x).unwrap().fx)
        .collect();
    check(
        "update/exp (4008 values in [-3, 3])",
        &e,
        &g.out::<T>("exp"),
        tol_exp,
    );
}

#[test]
fn update_f64() {
    update::<f64>(ulp(2), rel(1e-12, 1.0), BITWISE);
}
#[test]
fn update_f32() {
    // torch's float32 exp (MKL VML) is not correctly rounded: 41 of 4008
    // golden values differ by 1 ulp from ours (correctly rounded); K_out then
    // within 2 ulp and the K_crop_out chain within 1e-5 relative.
    update::<f32>(ulp(2), rel(1e-5, 1.0), BITWISE);
}

fn losses<T: Real>(tol: Tol) {
    let bytes = load("losses.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let bn = g.shape("points")[0];
    let (kg, tg, ti, kc, outs, kp, tp, pp) = (
        g.input::<T>("K_gt"),
        g.input::<T>("TCO_gt"),
        g.input::<T>("TCO_input"),
        g.input::<T>("K_crop"),
        g.input::<T>("outputs"),
        g.input::<T>("K_pred"),
        g.input::<T>("TCO_pred"),
        g.input::<T>("points"),
    );
    let pts: Vec<Vec<Vec3<T>>> = (0..bn).map(|b| pts_at(&pp, b, n)).collect();
    let mut samples = vec![];
    let (mut tr, mut tpap, mut lr, mut lpap, mut ldr, mut hs) =
        (vec![], vec![], vec![], vec![], vec![], vec![]);
    for b in 0..bn {
        let mut arr = [T::zero(); 10];
        arr[..9].copy_from_slice(&outs[9 * b..9 * b + 9]);
        let o = NetOutput::from_array(arr);
        let s = LossSample {
            pose_gt: pose_at(&tg, b),
            k_gt: k_at(&kg, b),
            pose_input: pose_at(&ti, b),
            k_crop: k_at(&kc, b),
            out: o,
            pose_pred: pose_at(&tp, b),
            k_pred: k_at(&kp, b),
            points: &pts[b],
        };
        let l = pose_loss(
            PoseLossReduction::MeanAllCoords,
            &s.pose_gt,
            &s.pose_input,
            &o,
            &s.k_crop,
            s.points,
        )
        .unwrap();
        tr.extend([l.rotation, l.xy, l.depth]);
        lr.push(l.total);
        let l = pose_loss(
            PoseLossReduction::MeanPointL1,
            &s.pose_gt,
            &s.pose_input,
            &o,
            &s.k_crop,
            s.points,
        )
        .unwrap();
        tpap.extend([l.rotation, l.xy, l.depth]);
        lpap.push(l.total);
        ldr.push(loss_dr(&s.k_gt, &s.pose_gt, &s.k_pred, &s.pose_pred, s.points).unwrap());
        hs.push(huber_focal(s.k_pred.fx, s.k_gt.fx).unwrap());
        samples.push(s);
    }
    check(
        "losses/pose_terms_release",
        &tr,
        &g.out::<T>("pose_terms_release"),
        tol,
    );
    check(
        "losses/pose_terms_paper",
        &tpap,
        &g.out::<T>("pose_terms_paper"),
        tol,
    );
    check(
        "losses/L_pose_release",
        &lr,
        &g.out::<T>("L_pose_release"),
        tol,
    );
    check(
        "losses/L_pose_paper",
        &lpap,
        &g.out::<T>("L_pose_paper"),
        tol,
    );
    check("losses/L_DR", &ldr, &g.out::<T>("L_DR"), tol);
    check("losses/L_H_paper", &hs, &g.out::<T>("L_H_paper"), tol);
    let fp: Vec<T> = samples.iter().map(|s| s.k_pred.fx).collect();
    let fg: Vec<T> = samples.iter().map(|s| s.k_gt.fx).collect();
    check(
        "losses/L_H_release",
        &huber_focal_broadcast(&fp, &fg).unwrap(),
        &g.out::<T>("L_H_release"),
        tol,
    );
    let rel_l = batch_losses(&Config::release(DatasetKind::Pix3d), &samples).unwrap();
    check(
        "losses/L_focal_release",
        &rel_l.focal,
        &g.out::<T>("L_focal_release"),
        tol,
    );
    check(
        "losses/total_release",
        &[rel_l.total],
        &g.out::<T>("total_release"),
        tol,
    );
    let pap_l = batch_losses(&Config::paper(DatasetKind::Pix3d), &samples).unwrap();
    check(
        "losses/L_focal_paper",
        &pap_l.focal,
        &g.out::<T>("L_focal_paper"),
        tol,
    );
    check(
        "losses/total_paper",
        &pap_l.per_sample_total,
        &g.out::<T>("total_paper"),
        tol,
    );
}

#[test]
fn losses_f64() {
    losses::<f64>(F64REL);
}
#[test]
fn losses_f32() {
    losses::<f32>(rel(2e-6, 0.0));
}

fn metrics<T: Real>(tol: Tol, tol_er: Tol) {
    let bytes = load("metrics.safetensors");
    let g = G(SafeTensors::deserialize(&bytes).unwrap());
    let n = g.shape("points")[1];
    let bn = g.shape("points")[0];
    let (kg, tg, kp, tp, pp, bg, bp) = (
        g.input::<T>("K_gt"),
        g.input::<T>("TCO_gt"),
        g.input::<T>("K_pred"),
        g.input::<T>("TCO_pred"),
        g.input::<T>("points"),
        g.input::<T>("box_gt"),
        g.input::<T>("box_pred"),
    );
    let mut errs = vec![];
    for b in 0..bn {
        let pts = pts_at(&pp, b, n);
        let c = EvalCase {
            pose_gt: pose_at(&tg, b),
            k_gt: k_at(&kg, b),
            pose_pred: pose_at(&tp, b),
            k_pred: k_at(&kp, b),
            points: &pts,
            box_gt: box_at(&bg, b),
            box_pred: box_at(&bp, b),
            img_hw: (640, 640),
        };
        errs.push(image_errors(&c).unwrap());
    }
    // identical poses (cases 12, 13): the pose errors are exactly zero
    for e in &errs[12..14] {
        assert_eq!([e.e_t, e.e_rt, e.e_f, e.e_p].map(|x| x.to_f64()), [0.0; 4]);
        let bound = if T::BYTES == 4 { 1e-3 } else { 1e-7 };
        assert!(e.e_r.to_f64() < bound, "e_R of identical poses {}", e.e_r);
    }
    let col = |f: fn(&PoseErrors<T>) -> T| -> Vec<T> { errs.iter().map(f).collect() };
    check("metrics/e_t", &col(|e| e.e_t), &g.out::<T>("e_t"), tol);
    check("metrics/e_Rt", &col(|e| e.e_rt), &g.out::<T>("e_Rt"), tol);
    check("metrics/e_f", &col(|e| e.e_f), &g.out::<T>("e_f"), tol);
    check("metrics/e_P", &col(|e| e.e_p), &g.out::<T>("e_P"), tol);
    check("metrics/iou", &col(|e| e.iou), &g.out::<T>("iou"), tol);
    let er_logm: Vec<T> = g
        .raw("f64/e_R_eig")
        .2
        .chunks(8)
        .map(|c| T::from_f64(f64::read_le(c)))
        .collect();
    check(
        "metrics/e_R vs numpy eig(logm)",
        &col(|e| e.e_r),
        &er_logm,
        tol_er,
    );
    if T::BYTES == 8 {
        let a = aggregate(&errs).unwrap();
        let want: Vec<f64> = g
            .raw("f64/aggregates")
            .2
            .chunks(8)
            .map(f64::read_le)
            .collect();
        let got = [
            a.median_e_r,
            a.median_e_t,
            a.median_e_rt,
            a.median_e_f,
            a.median_e_p,
            a.acc_r,
            a.acc_p,
            a.acc_d,
        ]
        .map(|x| x.to_f64());
        check("metrics/aggregates", &got, &want, rel(1e-12, 1e-6));
        let m = median(&col(|e| e.e_t)[..255]).unwrap().to_f64();
        check(
            "metrics/median(255)",
            &[m],
            &[f64::read_le(g.raw("f64/median_first255_e_t").2)],
            F64REL,
        );
        assert_eq!(a.n, bn);
    }
}

#[test]
fn metrics_f64() {
    // e_R: absolute 1e-12 rad (x max(e_R, 1)) against numpy's eigenvalue angle
    metrics::<f64>(F64REL, rel(1e-12, 1.0));
}
#[test]
fn metrics_f32() {
    metrics::<f32>(rel(2e-6, 0.0), rel(2e-3, 1.0));
}

// ------------------------------------------------------------ nprandom

fn json() -> serde_json::Value {
    serde_json::from_slice(&load("nprandom.json")).unwrap()
}

fn as_usizes(v: &serde_json::Value) -> Vec<usize> {
    v.as_array()
        .unwrap()
        .iter()
        .map(|x| x.as_u64().unwrap() as usize)
        .collect()
}

#[test]
fn numpy_choice_indices_identical() {
    let j = json();
    let cases = j["choice"].as_array().unwrap();
    assert!(cases.len() >= 15);
    for c in cases {
        let seed = c["seed"].as_u64().unwrap() as u32;
        let n = c["n"].as_u64().unwrap() as usize;
        let k = c["k"].as_u64().unwrap() as usize;
        let got = RandomState::new(seed)
            .choice_without_replacement(n, k)
            .unwrap();
        assert_eq!(got, as_usizes(&c["indices"]), "choice seed={seed} n={n}");
    }
}

#[test]
fn numpy_permutation_identical() {
    let j = json();
    for c in j["permutation"].as_array().unwrap() {
        let n = c["n"].as_u64().unwrap() as usize;
        let p = RandomState::new(0).permutation(n);
        assert_eq!(p[..50].to_vec(), as_usizes(&c["first50"]), "n={n}");
        assert_eq!(p[n - 50..].to_vec(), as_usizes(&c["last50"]), "n={n}");
        let ws = p.iter().enumerate().fold(0u64, |s, (i, &v)| {
            s.wrapping_add((v as u64).wrapping_mul(i as u64 + 1))
        });
        assert_eq!(ws, c["weighted_sum_u64"].as_u64().unwrap(), "n={n}");
        let mut sorted = p.clone();
        sorted.sort();
        assert!(sorted.iter().enumerate().all(|(i, &v)| i == v));
    }
}

#[test]
fn numpy_randint_and_release_padding_identical() {
    let j = json();
    for c in j["randint"].as_array().unwrap() {
        let n = c["n"].as_u64().unwrap();
        let k = c["k"].as_u64().unwrap() as usize;
        let got: Vec<usize> = RandomState::new(0)
            .randint(n, k)
            .unwrap()
            .into_iter()
            .map(|v| v as usize)
            .collect();
        assert_eq!(got, as_usizes(&c["values"]), "randint n={n}");
    }
    let pad = &j["pad"];
    let sizes = as_usizes(&pad["sizes"]);
    let ids = release_padding_ids(&sizes).unwrap();
    for (i, (s, want)) in sizes
        .iter()
        .zip(pad["pad_ids"].as_array().unwrap())
        .enumerate()
    {
        assert_eq!(ids[i][..*s].to_vec(), (0..*s).collect::<Vec<_>>());
        assert_eq!(ids[i][*s..].to_vec(), as_usizes(want), "mesh {i}");
    }
    let s = &j["subset"];
    let got = release_subset_ids(
        s["n_vertices"].as_u64().unwrap() as usize,
        s["n_pad"].as_u64().unwrap() as usize,
        s["k"].as_u64().unwrap() as usize,
    )
    .unwrap();
    assert_eq!(got, as_usizes(&s["vertex_ids"]));
}
