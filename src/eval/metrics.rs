//! Evaluation errors and aggregates (SPEC 7; paper supplementary section B).
//!
//! Per image: `e_R = ||log(R*^T R)||_F / sqrt(2)` (the rotation angle of
//! `R*^T R`, computed robustly as `atan2(|vee(A - A^T)| / 2, (tr A - 1) / 2)`,
//! accurate near pi), `e_t`, `e_Rt`, `e_f`, `e_P` (robust projection),
//! and the IoU of the predicted and GT boxes. Aggregates: medians (numpy's
//! rule: mean of the two middle values for an even count), `Acc_R(pi/6)`
//! (`e_R <= pi/6`), `Acc_P(0.1)` (`e_P <= 0.1`), `Acc_D(0.5)` (`IoU > 0.5`).
//! Sums run sequentially.

use crate::base::error::{ensure_finite, Error, Result};
use crate::base::geometry::{
    check_bbox, check_intrinsics, check_points, check_pose, mat_mul, project_points_robust,
    transpose, Mat3, Vec3,
};
use crate::{BBox, Intrinsics, Pose, Real};

/// Rotation angle between two rotations, `||log(R_gt^T R_pred)||_F / sqrt 2`
/// in radians, in `[0, pi]` (SPEC 7). Errors on non-finite input.
pub fn rotation_error<T: Real>(r_gt: &Mat3<T>, r_pred: &Mat3<T>) -> Result<T> {
    ensure_finite("rotation_error: R_gt", r_gt.as_flattened())?;
    ensure_finite("rotation_error: R_pred", r_pred.as_flattened())?;
    let a = mat_mul(&transpose(r_gt), r_pred);
    let two = T::from_f64(2.0);
    let c = (a[0][0] + a[1][1] + a[2][2] - T::one()) / two;
    let v = [a[2][1] - a[1][2], a[0][2] - a[2][0], a[1][0] - a[0][1]];
    let s = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt() / two;
    Ok(s.atan2(c))
}

/// IoU of two boxes with continuous coordinates (torchvision `box_iou`);
/// an empty intersection or a non-positive union gives 0. Errors on
/// non-finite corners.
pub fn iou<T: Real>(a: &BBox<T>, b: &BBox<T>) -> Result<T> {
    ensure_finite("iou: box a", &a.to_array())?;
    ensure_finite("iou: box b", &b.to_array())?;
    let z = T::zero();
    let area = |x: &BBox<T>| (x.x2 - x.x1).max(z) * (x.y2 - x.y1).max(z);
    let iw = (a.x2.min(b.x2) - a.x1.max(b.x1)).max(z);
    let ih = (a.y2.min(b.y2) - a.y1.max(b.y1)).max(z);
    let inter = iw * ih;
    let union = area(a) + area(b) - inter;
    Ok(if union > z { inter / union } else { z })
}

/// The per-image errors of SPEC 7.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseErrors<T> {
    /// Rotation error (radians).
    pub e_r: T,
    /// Relative translation error `||t - t*|| / ||t*||`.
    pub e_t: T,
    /// `(d_bbox / d_img) mean_p ||(R p + t) - (R* p + t*)|| / ||t*||`.
    pub e_rt: T,
    /// Relative focal error `|f* - f| / f*` (fx).
    pub e_f: T,
    /// `mean_p ||proj(K,T,p) - proj(K*,T*,p)|| / d_bbox`.
    pub e_p: T,
    /// IoU(predicted box, GT box).
    pub iou: T,
}

/// GT and prediction of one image for [`image_errors`].
#[derive(Debug, Clone, Copy)]
pub struct EvalCase<'a, T> {
    /// GT pose.
    pub pose_gt: Pose<T>,
    /// GT intrinsics.
    pub k_gt: Intrinsics<T>,
    /// Predicted pose.
    pub pose_pred: Pose<T>,
    /// Predicted intrinsics.
    pub k_pred: Intrinsics<T>,
    /// GT mesh points (object frame).
    pub points: &'a [Vec3<T>],
    /// GT 2D box (defines `d_bbox`).
    pub box_gt: BBox<T>,
    /// Predicted 2D box (for `Acc_D`).
    pub box_pred: BBox<T>,
    /// Full image `(H, W)` (defines `d_img`).
    pub img_hw: (usize, usize),
}

fn norm3<T: Real>(v: &[T; 3]) -> T {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

/// Per-image errors (SPEC 7). Errors: non-finite input, `f <= 0`, empty
/// points, a zero-area GT box, `t* = 0`, a zero image size.
pub fn image_errors<T: Real>(c: &EvalCase<'_, T>) -> Result<PoseErrors<T>> {
    check_pose("image_errors: GT pose", &c.pose_gt)?;
    check_pose("image_errors: predicted pose", &c.pose_pred)?;
    check_intrinsics("image_errors: GT K", &c.k_gt)?;
    check_intrinsics("image_errors: predicted K", &c.k_pred)?;
    check_points("image_errors: points", c.points)?;
    check_bbox("image_errors: GT box", &c.box_gt)?;
    ensure_finite("image_errors: predicted box", &c.box_pred.to_array())?;
    if c.img_hw.0 == 0 || c.img_hw.1 == 0 {
        return Err(Error::invalid(
            "image_errors: image size",
            format!("{:?}", c.img_hw),
        ));
    }
    let tg = c.pose_gt.t;
    let tp = c.pose_pred.t;
    let ntg = norm3(&tg);
    if !(ntg > T::zero()) {
        return Err(Error::invalid(
            "image_errors: GT translation",
            "||t*|| must be > 0",
        ));
    }
    let (h, w) = (T::from_usize(c.img_hw.0), T::from_usize(c.img_hw.1));
    let d_img = (w * w + h * h).sqrt();
    let (bw, bh) = (c.box_gt.width(), c.box_gt.height());
    let d_bbox = (bw * bw + bh * bh).sqrt();
    let n = T::from_usize(c.points.len());
    let e_t = norm3(&[tg[0] - tp[0], tg[1] - tp[1], tg[2] - tp[2]]) / ntg;
    let mut s = T::zero();
    for p in c.points {
        let (a, b) = (c.pose_pred.transform(p), c.pose_gt.transform(p));
        s += norm3(&[a[0] - b[0], a[1] - b[1], a[2] - b[2]]);
    }
    let e_rt = d_bbox / d_img * (s / n) / ntg;
    let up = project_points_robust(&c.k_pred, &c.pose_pred, c.points)?;
    let ug = project_points_robust(&c.k_gt, &c.pose_gt, c.points)?;
    let mut s = T::zero();
    for (a, b) in up.iter().zip(&ug) {
        let (dx, dy) = (a[0] - b[0], a[1] - b[1]);
        s += (dx * dx + dy * dy).sqrt();
    }
    let e_p = (s / n) / d_bbox;
    let e_f = (c.k_gt.fx - c.k_pred.fx).abs() / c.k_gt.fx.abs();
    let out = PoseErrors {
        e_r: rotation_error(&c.pose_gt.r, &c.pose_pred.r)?,
        e_t,
        e_rt,
        e_f,
        e_p,
        iou: iou(&c.box_pred, &c.box_gt)?,
    };
    ensure_finite(
        "image_errors: output",
        &[out.e_r, out.e_t, out.e_rt, out.e_f, out.e_p, out.iou],
    )?;
    Ok(out)
}

/// Median with numpy's rule (even count: mean of the two middle values).
/// Errors on an empty or non-finite input.
pub fn median<T: Real>(v: &[T]) -> Result<T> {
    if v.is_empty() {
        return Err(Error::invalid("median", "empty input"));
    }
    ensure_finite("median", v)?;
    let mut s = v.to_vec();
    s.sort_by(|a, b| a.partial_cmp(b).expect("finite"));
    let m = s.len() / 2;
    Ok(if s.len() % 2 == 1 {
        s[m]
    } else {
        (s[m - 1] + s[m]) / T::from_f64(2.0)
    })
}

/// Share of values satisfying `pred` (count / total).
fn share<T: Real>(v: impl Iterator<Item = bool>, n: usize) -> T {
    T::from_usize(v.filter(|&b| b).count()) / T::from_usize(n)
}

/// Aggregates over a set of images (SPEC 7, paper Table 2 columns).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Aggregates<T> {
    /// Number of images.
    pub n: usize,
    /// Median `e_R` (radians).
    pub median_e_r: T,
    /// Median `e_t`.
    pub median_e_t: T,
    /// Median `e_Rt`.
    pub median_e_rt: T,
    /// Median `e_f`.
    pub median_e_f: T,
    /// Median `e_P`.
    pub median_e_p: T,
    /// `Acc_R(pi/6)`: share with `e_R <= pi/6`.
    pub acc_r: T,
    /// `Acc_P(0.1)`: share with `e_P <= 0.1`.
    pub acc_p: T,
    /// `Acc_D(0.5)`: share with `IoU > 0.5`.
    pub acc_d: T,
}

/// Aggregate per-image errors (SPEC 7). Errors on an empty set.
pub fn aggregate<T: Real>(errors: &[PoseErrors<T>]) -> Result<Aggregates<T>> {
    let n = errors.len();
    if n == 0 {
        return Err(Error::invalid("aggregate", "no images"));
    }
    let col = |f: fn(&PoseErrors<T>) -> T| -> Vec<T> { errors.iter().map(f).collect() };
    let pi6 = T::from_f64(std::f64::consts::PI / 6.0);
    let (p01, d05) = (T::from_f64(0.1), T::from_f64(0.5));
    Ok(Aggregates {
        n,
        median_e_r: median(&col(|e| e.e_r))?,
        median_e_t: median(&col(|e| e.e_t))?,
        median_e_rt: median(&col(|e| e.e_rt))?,
        median_e_f: median(&col(|e| e.e_f))?,
        median_e_p: median(&col(|e| e.e_p))?,
        acc_r: share(errors.iter().map(|e| e.e_r <= pi6), n),
        acc_p: share(errors.iter().map(|e| e.e_p <= p01), n),
        acc_d: share(errors.iter().map(|e| e.iou > d05), n),
    })
}
