//! Training losses, forward values only (SPEC 5; paper eqs. 8-12).
//!
//! - `L_H = huber_1(|ln f - ln f*|)` (per sample in `paper`; the release's
//!   B x B broadcast in `release`, [`huber_focal_broadcast`]);
//! - `L_proj(a, b)`: mean absolute difference of the robust projections over
//!   all 2N coordinates; `L_DR = 0.5 L_proj((K*,T),(K*,T*)) + 0.5 L_proj((K,T*),(K*,T*))`;
//! - `L_pose` (release `loss_refiner_CO_disentangled`): rotation, x-y and
//!   depth terms, each from the GT pose with one group replaced by the
//!   prediction, distance `D` per [`PoseLossReduction`] (SPEC 1);
//! - totals: `paper` `L_pose + alpha L_focal` per sample; `release`
//!   `(mean L_pose + mean(alpha L_focal)) / 2`.
//!
//! Sums run sequentially, left to right (no rayon reduction).

use crate::base::config::{FocalLossReduction, PoseLossReduction};
use crate::base::error::{ensure_finite, Error, Result};
use crate::base::geometry::{
    check_intrinsics, check_points, check_pose, mat_mul, project_points_robust, Vec3,
};
use crate::stages::update::{gram_schmidt, NetOutput};
use crate::{Config, Intrinsics, Pose, Real};

/// `huber_1(e)`: `0.5 e^2` if `e < 1`, else `e - 0.5` (SPEC 5). Errors on a
/// non-finite `e`.
pub fn huber<T: Real>(e: T) -> Result<T> {
    ensure_finite("huber: argument", &[e])?;
    Ok(huber_raw(e))
}

fn huber_raw<T: Real>(e: T) -> T {
    if e < T::one() {
        T::from_f64(0.5) * (e * e)
    } else {
        e - T::from_f64(0.5)
    }
}

fn check_focal<T: Real>(what: &str, f: T) -> Result<()> {
    ensure_finite(what, &[f])?;
    if !(f > T::zero()) {
        return Err(Error::invalid(what, format!("focal {f} must be > 0")));
    }
    Ok(())
}

/// Per-sample `L_H = huber_1(|ln f_pred - ln f_gt|)` (paper, SPEC 5).
pub fn huber_focal<T: Real>(f_pred: T, f_gt: T) -> Result<T> {
    check_focal("huber_focal: f_pred", f_pred)?;
    check_focal("huber_focal: f_gt", f_gt)?;
    Ok(huber_raw((f_pred.ln() - f_gt.ln()).abs()))
}

/// The release's broadcast Huber (SPEC 1): entry `i` is
/// `mean_j huber_1(|ln f_pred[j] - ln f_gt[i]|)` over the whole batch.
/// Errors: length mismatch, empty batch, non-finite or non-positive focal.
pub fn huber_focal_broadcast<T: Real>(f_pred: &[T], f_gt: &[T]) -> Result<Vec<T>> {
    if f_pred.len() != f_gt.len() || f_pred.is_empty() {
        return Err(Error::shape(
            "huber_focal_broadcast: batch",
            format!("{} (non-empty, equal lengths)", f_gt.len()),
            format!("{}", f_pred.len()),
        ));
    }
    for &f in f_pred {
        check_focal("huber_focal_broadcast: f_pred", f)?;
    }
    for &f in f_gt {
        check_focal("huber_focal_broadcast: f_gt", f)?;
    }
    let lp: Vec<T> = f_pred.iter().map(|f| f.ln()).collect();
    let n = T::from_usize(lp.len());
    Ok(f_gt
        .iter()
        .map(|g| {
            let lg = g.ln();
            let mut s = T::zero();
            for &l in &lp {
                s += huber_raw((l - lg).abs());
            }
            s / n
        })
        .collect())
}

/// `L_proj((K_a, T_a), (K_b, T_b))`: mean over the 2N coordinates of
/// `|proj_a - proj_b|`, robust projection (SPEC 5).
pub fn proj_l1<T: Real>(
    k_a: &Intrinsics<T>,
    pose_a: &Pose<T>,
    k_b: &Intrinsics<T>,
    pose_b: &Pose<T>,
    points: &[Vec3<T>],
) -> Result<T> {
    let a = project_points_robust(k_a, pose_a, points)?;
    let b = project_points_robust(k_b, pose_b, points)?;
    let mut s = T::zero();
    for (p, q) in a.iter().zip(&b) {
        s += (p[0] - q[0]).abs();
        s += (p[1] - q[1]).abs();
    }
    Ok(s / T::from_usize(2 * points.len()))
}

/// Disentangled reprojection loss `L_DR` (SPEC 5).
pub fn loss_dr<T: Real>(
    k_gt: &Intrinsics<T>,
    pose_gt: &Pose<T>,
    k_pred: &Intrinsics<T>,
    pose_pred: &Pose<T>,
    points: &[Vec3<T>],
) -> Result<T> {
    let a = proj_l1(k_gt, pose_pred, k_gt, pose_gt, points)?;
    let b = proj_l1(k_pred, pose_gt, k_gt, pose_gt, points)?;
    Ok(T::from_f64(0.5) * (a + b))
}

/// Point distance `D(T_a, T_b)` over `points` (SPEC 1, SPEC 5):
/// `MeanAllCoords`: mean of `|R_a p + t_a - (R_b p + t_b)|` over all 3N
/// coordinates; `MeanPointL1`: mean over points of the per-point L1 norm.
pub fn point_distance<T: Real>(
    reduction: PoseLossReduction,
    pose_a: &Pose<T>,
    pose_b: &Pose<T>,
    points: &[Vec3<T>],
) -> Result<T> {
    check_points("point_distance: points", points)?;
    check_pose("point_distance: pose a", pose_a)?;
    check_pose("point_distance: pose b", pose_b)?;
    let n = points.len();
    match reduction {
        PoseLossReduction::MeanAllCoords => {
            let mut s = T::zero();
            for p in points {
                let (a, b) = (pose_a.transform(p), pose_b.transform(p));
                for i in 0..3 {
                    s += (a[i] - b[i]).abs();
                }
            }
            Ok(s / T::from_usize(3 * n))
        }
        PoseLossReduction::MeanPointL1 => {
            let mut s = T::zero();
            for p in points {
                let (a, b) = (pose_a.transform(p), pose_b.transform(p));
                s += (a[0] - b[0]).abs() + (a[1] - b[1]).abs() + (a[2] - b[2]).abs();
            }
            Ok(s / T::from_usize(n))
        }
    }
}

/// The three disentangled pose-loss terms and their sum (SPEC 5).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PoseLoss<T> {
    /// `D((dR R_in, t*), T*)`.
    pub rotation: T,
    /// `D((R*, [(vx/fx_crop + x_in/z_in) z*, (vy/fy_crop + y_in/z_in) z*, z*]), T*)`.
    pub xy: T,
    /// `D((R*, [x*, y*, vz z_in]), T*)`.
    pub depth: T,
    /// `rotation + xy + depth`.
    pub total: T,
}

/// Disentangled pose loss (SPEC 5, release `loss_refiner_CO_disentangled`).
/// `k_crop` is the crop K used for the x-y term (release: the iteration's
/// `K_crop_input`; paper: the crop K of the GT focal). `out.vf` is unused.
/// Errors: non-finite input, `z_in <= 0`, `f <= 0`, Gram-Schmidt failures,
/// empty points.
pub fn pose_loss<T: Real>(
    reduction: PoseLossReduction,
    gt: &Pose<T>,
    input: &Pose<T>,
    out: &NetOutput<T>,
    k_crop: &Intrinsics<T>,
    points: &[Vec3<T>],
) -> Result<PoseLoss<T>> {
    check_pose("pose_loss: GT pose", gt)?;
    check_pose("pose_loss: input pose", input)?;
    check_intrinsics("pose_loss: K_crop", k_crop)?;
    ensure_finite("pose_loss: network output", &out.to_array())?;
    let zi = input.t[2];
    if !(zi > T::zero()) {
        return Err(Error::invalid(
            "pose_loss: input depth",
            format!("z = {zi} must be > 0"),
        ));
    }
    let dr = gram_schmidt(&out.a1, &out.a2)?;
    let orn = Pose::new(mat_mul(&dr, &input.r), gt.t);
    let zg = gt.t[2];
    let xy = Pose::new(
        gt.r,
        [
            (out.v[0] / k_crop.fx + input.t[0] / zi) * zg,
            (out.v[1] / k_crop.fy + input.t[1] / zi) * zg,
            zg,
        ],
    );
    let zz = Pose::new(gt.r, [gt.t[0], gt.t[1], out.v[2] * zi]);
    let rotation = point_distance(reduction, &orn, gt, points)?;
    let xy = point_distance(reduction, &xy, gt, points)?;
    let depth = point_distance(reduction, &zz, gt, points)?;
    Ok(PoseLoss {
        rotation,
        xy,
        depth,
        total: rotation + xy + depth,
    })
}

/// One training sample's inputs for [`batch_losses`].
#[derive(Debug, Clone)]
pub struct LossSample<'a, T> {
    /// GT pose `T*`.
    pub pose_gt: Pose<T>,
    /// GT intrinsics `K*`.
    pub k_gt: Intrinsics<T>,
    /// The iteration's input pose `T^k`.
    pub pose_input: Pose<T>,
    /// Crop K for the x-y term (see [`pose_loss`]).
    pub k_crop: Intrinsics<T>,
    /// Network output.
    pub out: NetOutput<T>,
    /// Predicted pose (after the update).
    pub pose_pred: Pose<T>,
    /// Predicted intrinsics (after the focal update).
    pub k_pred: Intrinsics<T>,
    /// Object points `P`.
    pub points: &'a [Vec3<T>],
}

/// Per-sample losses of a batch and the total (SPEC 5).
#[derive(Debug, Clone, PartialEq)]
pub struct BatchLosses<T> {
    /// `L_pose` per sample.
    pub pose: Vec<PoseLoss<T>>,
    /// `L_H` per sample (release: the broadcast row mean).
    pub huber: Vec<T>,
    /// `L_DR` per sample.
    pub dr: Vec<T>,
    /// `L_focal` per sample: paper `beta L_H + L_DR`; release
    /// `(L_H + L_DR) alpha` (the code folds alpha in; `beta = 1`).
    pub focal: Vec<T>,
    /// Paper: per-sample `L_pose + alpha L_focal` (mean over the batch in
    /// [`BatchLosses::total`]); release: empty.
    pub per_sample_total: Vec<T>,
    /// Paper: mean of `per_sample_total`; release:
    /// `(mean L_pose + mean L_focal) / 2`.
    pub total: T,
}

/// All SPEC 5 losses of one batch, per `cfg.pose_loss` and `cfg.focal_loss`.
pub fn batch_losses<T: Real>(cfg: &Config, batch: &[LossSample<'_, T>]) -> Result<BatchLosses<T>> {
    if batch.is_empty() {
        return Err(Error::invalid("batch_losses: batch", "empty batch"));
    }
    let alpha = T::from_f64(cfg.alpha);
    let beta = T::from_f64(cfg.beta);
    let mut pose = Vec::with_capacity(batch.len());
    let mut dr = Vec::with_capacity(batch.len());
    for s in batch {
        pose.push(pose_loss(
            cfg.pose_loss,
            &s.pose_gt,
            &s.pose_input,
            &s.out,
            &s.k_crop,
            s.points,
        )?);
        dr.push(loss_dr(
            &s.k_gt,
            &s.pose_gt,
            &s.k_pred,
            &s.pose_pred,
            s.points,
        )?);
    }
    let n = T::from_usize(batch.len());
    let mean = |v: &mut dyn Iterator<Item = T>| {
        let mut s = T::zero();
        for x in v {
            s += x;
        }
        s / n
    };
    match cfg.focal_loss {
        FocalLossReduction::BroadcastHalf => {
            let fp: Vec<T> = batch.iter().map(|s| s.k_pred.fx).collect();
            let fg: Vec<T> = batch.iter().map(|s| s.k_gt.fx).collect();
            let huber = huber_focal_broadcast(&fp, &fg)?;
            let focal: Vec<T> = huber
                .iter()
                .zip(&dr)
                .map(|(&h, &d)| (h + d) * alpha)
                .collect();
            let mp = mean(&mut pose.iter().map(|p| p.total));
            let mf = mean(&mut focal.iter().copied());
            let total = (mp + mf) / T::from_f64(2.0);
            Ok(BatchLosses {
                pose,
                huber,
                dr,
                focal,
                per_sample_total: Vec::new(),
                total,
            })
        }
        FocalLossReduction::PerSample => {
            let huber = batch
                .iter()
                .map(|s| huber_focal(s.k_pred.fx, s.k_gt.fx))
                .collect::<Result<Vec<T>>>()?;
            let focal: Vec<T> = huber.iter().zip(&dr).map(|(&h, &d)| beta * h + d).collect();
            let per: Vec<T> = pose
                .iter()
                .zip(&focal)
                .map(|(p, &f)| p.total + alpha * f)
                .collect();
            let total = mean(&mut per.iter().copied());
            Ok(BatchLosses {
                pose,
                huber,
                dr,
                focal,
                per_sample_total: per,
                total,
            })
        }
    }
}
