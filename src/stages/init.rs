//! Initialisation `theta^0 = (TCO^0, K^0)` (SPEC 4.1).
//!
//! `paper`: `R0 = I`, `z0 = 1`, principal point at the image centre.
//! `release` (`TCO_init_from_boxes_zup_autodepth`): z-up `R0`, depth from the
//! box size and the mesh extent, principal point of the given K. Each
//! switch of [`Config`] is honoured independently. Operation order follows
//! the release: `xy = ((c - cxcy) z) / fxfy`,
//! `z = (fy dY / (y2-y1+1) + fx dX / (x2-x1+1)) / 2`.

use crate::base::config::{InitDepth, InitPrincipalPoint, InitRotation};
use crate::base::error::{ensure_finite, Error, Result};
use crate::base::geometry::{check_bbox, check_intrinsics, check_points, identity, Mat3, Vec3};
use crate::{BBox, Config, Intrinsics, Pose, Real};

/// The release's z-up initial rotation `[[0,1,0],[0,0,-1],[-1,0,0]]`.
pub fn zup_rotation<T: Real>() -> Mat3<T> {
    let (z, o) = (T::zero(), T::one());
    [[z, o, z], [z, z, -o], [-o, z, z]]
}

/// `theta^0` (SPEC 4.1): returns `(TCO^0, K^0)` with `fx = fy = cfg.f0`.
///
/// `k_given` supplies the principal point when
/// `cfg.init_principal_point == GivenK`; `img_hw = (H, W)` gives the image
/// centre `(W/2, H/2)` otherwise. `points` (object frame) are needed only for
/// auto-depth. Errors: non-finite input, `f0 <= 0`, a zero-area box, an empty
/// point set (auto-depth), a non-positive fixed or automatic depth, a zero
/// image size.
pub fn initial_theta<T: Real>(
    cfg: &Config,
    bbox: &BBox<T>,
    k_given: &Intrinsics<T>,
    img_hw: (usize, usize),
    points: &[Vec3<T>],
) -> Result<(Pose<T>, Intrinsics<T>)> {
    check_bbox("initial_theta: box", bbox)?;
    let f0 = T::from_f64(cfg.f0);
    if !(cfg.f0.is_finite() && f0 > T::zero()) {
        return Err(Error::invalid(
            "initial_theta: f0",
            format!("{} must be > 0", cfg.f0),
        ));
    }
    let (cx, cy) = match cfg.init_principal_point {
        InitPrincipalPoint::GivenK => {
            ensure_finite("initial_theta: K_given", &[k_given.cx, k_given.cy])?;
            (k_given.cx, k_given.cy)
        }
        InitPrincipalPoint::SwappedHalfSize => {
            if img_hw.0 == 0 || img_hw.1 == 0 {
                return Err(Error::invalid(
                    "initial_theta: image size",
                    format!("{img_hw:?} has a zero side"),
                ));
            }
            let two = T::from_f64(2.0);
            (T::from_usize(img_hw.0) / two, T::from_usize(img_hw.1) / two)
        }
        InitPrincipalPoint::ImageCentre => {
            if img_hw.0 == 0 || img_hw.1 == 0 {
                return Err(Error::invalid(
                    "initial_theta: image size",
                    format!("{img_hw:?} has a zero side"),
                ));
            }
            let two = T::from_f64(2.0);
            (T::from_usize(img_hw.1) / two, T::from_usize(img_hw.0) / two)
        }
    };
    let k0 = Intrinsics::new(f0, f0, cx, cy);
    check_intrinsics("initial_theta: K0", &k0)?;
    let r0 = match cfg.init_rotation {
        InitRotation::Identity => identity(),
        InitRotation::ZUp => zup_rotation(),
    };
    let two = T::from_f64(2.0);
    let uc = (bbox.x1 + bbox.x2) / two;
    let vc = (bbox.y1 + bbox.y2) / two;
    let xy = |z: T| [((uc - cx) * z) / f0, ((vc - cy) * z) / f0];
    let z = match cfg.init_depth {
        InitDepth::Fixed(z0) => {
            let z = T::from_f64(z0);
            if !(z0.is_finite() && z > T::zero()) {
                return Err(Error::invalid(
                    "initial_theta: z0",
                    format!("{z0} must be > 0"),
                ));
            }
            z
        }
        InitDepth::Auto => {
            check_points("initial_theta: points", points)?;
            let one = T::one();
            let [x, y] = xy(one);
            let pose = Pose::new(r0, [x, y, one]);
            let c0 = pose.transform(&points[0]);
            let (mut xmin, mut xmax, mut ymin, mut ymax) = (c0[0], c0[0], c0[1], c0[1]);
            for p in &points[1..] {
                let c = pose.transform(p);
                xmin = xmin.min(c[0]);
                xmax = xmax.max(c[0]);
                ymin = ymin.min(c[1]);
                ymax = ymax.max(c[1]);
            }
            let dx = xmax - xmin;
            let dy = ymax - ymin;
            let bdx = (bbox.x2 - bbox.x1) + one;
            let bdy = (bbox.y2 - bbox.y1) + one;
            let z = (f0 * dy / bdy + f0 * dx / bdx) / two;
            if !(z.is_finite() && z > T::zero()) {
                return Err(Error::invalid(
                    "initial_theta: auto depth",
                    format!("depth {z} from mesh extent dX={dx} dY={dy} is not > 0"),
                ));
            }
            z
        }
    };
    let [x, y] = xy(z);
    let pose = Pose::new(r0, [x, y, z]);
    ensure_finite("initial_theta: TCO0", &pose.values())?;
    Ok((pose, k0))
}
