//! Seeded sampling of the training-data distributions (SPEC 8), as the
//! released focalpose recording scene (`recording/bop_recording_scene.py`,
//! `scripts/run_dataset_recording.py`) and training inputs
//! (`lib3d/transform_ops.py` `add_noise` / `add_noise_f`,
//! `datasets/utils.py` `perturb_detections`) draw them. Same distributions,
//! not the same random streams (the release uses numpy / torch generators).
//!
//! - Object: rotation uniform on SO(3) ([`uniform_rotation`], Shoemake's
//!   quaternion method), position `x, y ~ U(-0.15, 0.15)` m, `z = 0`
//!   (`objects_xyz_interval`).
//! - Camera: distance `rho ~ U(0.8, 2.4)` m Pix3D, `U(0.8, 3.4)` chair,
//!   `U(0.8, 3.0)` cars; polar `theta ~ U(0, pi/2)`, azimuth
//!   `phi ~ U(0, 2 pi)`, roll `~ U(-10, 10)` deg; centre
//!   `rho (sin theta cos phi, sin theta sin phi, cos theta)` around the
//!   target (the origin), orientation `R_WC = E(pi, theta, phi) E(0, 0,
//!   -pi/2 + roll)` with `E` = [`euler_sxyz`] (transforms3d `euler2mat`,
//!   static x-y-z: `Rz(ak) Ry(aj) Rx(ai)`); this camera looks at the target
//!   with OpenCV axes. `f ~ U(200, 1000)` px, `c = (W/2, H/2)`, resolution
//!   640x640 Pix3D, W300 x H200 cars. `TCO = TWC^-1 TWO`.
//!   The release also rejects scenes whose object leaves the image; that
//!   needs the mesh and is the caller's test.
//! - Refiner input noise ([`refiner_noise`]): `R_in = R* E(n)` with
//!   `n ~ N(0, 15 deg)` per Euler angle (sxyz), `t_in = t* + N(0, [0.01,
//!   0.01, 0.05])`, `f_in = f* + N(0, 0.15 f*)` (one draw for fx and fy).
//! - Coarse input box ([`perturb_box`]): per corner coordinate an integer
//!   shift `d ~ randint(-c, c)` (high exclusive, `d = 0` when `c = 0`) with
//!   `c = floor(5 size / 100)` of the box width (x) or height (y); box minus
//!   the shifts, clamped to `[0, W] x [0, H]`.
//!
//! PRNG ([`Rng`]): SplitMix64 (Steele, Lea, Flood 2014: state += 0x9E3779B97F4A7C15,
//! then the xor-shift-multiply finaliser); `uniform = (u64 >> 11) 2^-53`;
//! normals by Box-Muller with libm (`sqrt(-2 ln u1) cos(2 pi u2)`, one value
//! per two uniforms); integers in `[lo, hi)` by the high 64 bits of
//! `u64 * (hi - lo)`. Everything is a pure function of the seed.

use crate::base::geometry::{mat_mul, mat_t_vec, transpose, Mat3};
use crate::{BBox, Error, Intrinsics, Pose, Result};

/// The SplitMix64 generator of the samplers (see the module documentation).
pub use crate::base::rng::SplitMix64 as Rng;

/// transforms3d `euler2mat(ai, aj, ak, 'sxyz')` = `Rz(ak) Ry(aj) Rx(ai)`.
pub fn euler_sxyz(ai: f64, aj: f64, ak: f64) -> Mat3<f64> {
    use crate::base::geometry::{rot_x, rot_y, rot_z};
    mat_mul(&mat_mul(&rot_z(ak), &rot_y(aj)), &rot_x(ai))
}

/// Rotation uniform on SO(3) (Shoemake: unit quaternion from three
/// uniforms).
pub fn uniform_rotation(rng: &mut Rng) -> Mat3<f64> {
    let (u1, u2, u3) = (rng.uniform(), rng.uniform(), rng.uniform());
    let tau = 2.0 * std::f64::consts::PI;
    let (a, b) = (libm::sqrt(1.0 - u1), libm::sqrt(u1));
    let (x, y) = (a * libm::sin(tau * u2), a * libm::cos(tau * u2));
    let (z, w) = (b * libm::sin(tau * u3), b * libm::cos(tau * u3));
    [
        [
            1.0 - 2.0 * (y * y + z * z),
            2.0 * (x * y - z * w),
            2.0 * (x * z + y * w),
        ],
        [
            2.0 * (x * y + z * w),
            1.0 - 2.0 * (x * x + z * z),
            2.0 * (y * z - x * w),
        ],
        [
            2.0 * (x * z - y * w),
            2.0 * (y * z + x * w),
            1.0 - 2.0 * (x * x + y * y),
        ],
    ]
}

/// Which training distribution (camera distance interval, resolution).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SynthKind {
    /// Pix3D bed / sofa / table: distance U(0.8, 2.4), 640 x 640.
    Pix3d,
    /// Pix3D chair: distance U(0.8, 3.4), 640 x 640.
    Pix3dChair,
    /// StanfordCars3D / CompCars3D: distance U(0.8, 3.0), W300 x H200.
    Cars,
}

impl SynthKind {
    /// Camera distance interval (metres).
    pub fn distance_interval(self) -> (f64, f64) {
        match self {
            SynthKind::Pix3d => (0.8, 2.4),
            SynthKind::Pix3dChair => (0.8, 3.4),
            SynthKind::Cars => (0.8, 3.0),
        }
    }

    /// Rendered image size `(H, W)`.
    pub fn image_hw(self) -> (usize, usize) {
        match self {
            SynthKind::Pix3d | SynthKind::Pix3dChair => (640, 640),
            SynthKind::Cars => (200, 300),
        }
    }
}

/// One synthetic scene: object pose in the camera, intrinsics, and the
/// drawn camera parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSample {
    /// Object-to-camera transform.
    pub tco: Pose<f64>,
    /// Intrinsics (`fx = fy = f`, centre of the image).
    pub k: Intrinsics<f64>,
    /// Image size `(H, W)`.
    pub image_hw: (usize, usize),
    /// Camera-to-world transform (camera centre `twc.t`).
    pub twc: Pose<f64>,
    /// Object-to-world transform.
    pub two: Pose<f64>,
}

/// The released camera placement (`Camera.set_extrinsic_spherical` around
/// the origin): camera-to-world transform with centre
/// `rho (sin theta cos phi, sin theta sin phi, cos theta)` and rotation
/// `E(pi, theta, phi) E(0, 0, -pi/2 + roll)` (angles in radians).
pub fn camera_spherical(rho: f64, theta: f64, phi: f64, roll: f64) -> Pose<f64> {
    Pose {
        r: mat_mul(
            &euler_sxyz(std::f64::consts::PI, theta, phi),
            &euler_sxyz(0.0, 0.0, -std::f64::consts::FRAC_PI_2 + roll),
        ),
        t: [
            rho * libm::sin(theta) * libm::cos(phi),
            rho * libm::sin(theta) * libm::sin(phi),
            rho * libm::cos(theta),
        ],
    }
}

/// Draw one scene of `kind` (draw order: object position x, y; object
/// rotation; f; rho; theta; phi; roll).
pub fn sample_scene(rng: &mut Rng, kind: SynthKind) -> SceneSample {
    let px = rng.uniform_range(-0.15, 0.15);
    let py = rng.uniform_range(-0.15, 0.15);
    let ro = uniform_rotation(rng);
    let f = rng.uniform_range(200.0, 1000.0);
    let (d0, d1) = kind.distance_interval();
    let rho = rng.uniform_range(d0, d1);
    let theta = rng.uniform_range(0.0, std::f64::consts::FRAC_PI_2);
    let phi = rng.uniform_range(0.0, 2.0 * std::f64::consts::PI);
    let roll = rng.uniform_range(-10.0, 10.0) * std::f64::consts::PI / 180.0;
    let twc = camera_spherical(rho, theta, phi, roll);
    let (r_wc, centre) = (twc.r, twc.t);
    let two = Pose {
        r: ro,
        t: [px, py, 0.0],
    };
    // TCO = TWC^-1 TWO: R = R_wc^T R_o, t = R_wc^T (p - C).
    let rel = [px - centre[0], py - centre[1], -centre[2]];
    let tco = Pose {
        r: mat_mul(&transpose(&r_wc), &ro),
        t: mat_t_vec(&r_wc, &rel),
    };
    let (h, w) = kind.image_hw();
    SceneSample {
        tco,
        k: Intrinsics {
            fx: f,
            fy: f,
            cx: w as f64 / 2.0,
            cy: h as f64 / 2.0,
        },
        image_hw: (h, w),
        twc,
        two,
    }
}

/// Refiner training input from the ground truth (SPEC 8; draw order: the
/// three Euler angles, the three translation offsets, the focal offset).
pub fn refiner_noise(
    rng: &mut Rng,
    tco: &Pose<f64>,
    k: &Intrinsics<f64>,
) -> Result<(Pose<f64>, Intrinsics<f64>)> {
    refiner_noise_scaled(rng, tco, k, 1.0)
}

/// [`refiner_noise`] with every standard deviation multiplied by `scale`
/// (1 is SPEC 8; the training writer also uses 2, so that the refiner
/// learns to correct the coarse network's larger errors).
pub fn refiner_noise_scaled(
    rng: &mut Rng,
    tco: &Pose<f64>,
    k: &Intrinsics<f64>,
    scale: f64,
) -> Result<(Pose<f64>, Intrinsics<f64>)> {
    crate::base::error::ensure_finite("refiner_noise K", &[k.fx, k.fy, k.cx, k.cy])?;
    crate::base::error::ensure_finite("refiner_noise scale", &[scale])?;
    let deg = std::f64::consts::PI / 180.0;
    let e: Vec<f64> = (0..3).map(|_| scale * 15.0 * deg * rng.normal()).collect();
    let rn = euler_sxyz(e[0], e[1], e[2]);
    let std_t = [0.01, 0.01, 0.05];
    let dt: Vec<f64> = std_t.iter().map(|s| scale * s * rng.normal()).collect();
    let df = scale * 0.15 * k.fx * rng.normal();
    let pose = Pose {
        r: mat_mul(&tco.r, &rn),
        t: [tco.t[0] + dt[0], tco.t[1] + dt[1], tco.t[2] + dt[2]],
    };
    Ok((
        pose,
        Intrinsics {
            fx: k.fx + df,
            fy: k.fy + df,
            ..*k
        },
    ))
}

/// The refiner noise along the focal / depth ambiguity (issue 16; docs/spec.md
/// 8): one normal `n` drawn after the SPEC 8 draws, and the focal length
/// (`fx`, `fy`) and the depth `t_z` of `(tco, k)` both multiplied by
/// `exp(std n)`. The projection of the object's origin is unchanged and
/// its apparent size nearly so: mostly the perspective tells the state from
/// the truth, as in the states the coarse network leaves (its focal and
/// depth errors go together).
pub fn focal_depth_noise(
    rng: &mut Rng,
    tco: &Pose<f64>,
    k: &Intrinsics<f64>,
    std: f64,
) -> Result<(Pose<f64>, Intrinsics<f64>)> {
    crate::base::error::ensure_finite("focal_depth_noise std", &[std])?;
    Ok(scale_focal_depth(tco, k, libm::exp(std * rng.normal())))
}

/// `(tco, k)` with the focal length (`fx`, `fy`) and the depth `t_z` both
/// multiplied by `s`: a move along the focal / depth ambiguity
/// ([`focal_depth_noise`], `synth::training::mirror_focal_depth`).
pub fn scale_focal_depth(
    tco: &Pose<f64>,
    k: &Intrinsics<f64>,
    s: f64,
) -> (Pose<f64>, Intrinsics<f64>) {
    let mut pose = *tco;
    pose.t[2] *= s;
    (
        pose,
        Intrinsics {
            fx: k.fx * s,
            fy: k.fy * s,
            ..*k
        },
    )
}

/// Coarse training input box (SPEC 8, release `perturb_detections`) for an
/// image of `image_hw = (H, W)`; draw order dx1, dy1, dx2, dy2.
pub fn perturb_box(rng: &mut Rng, b: &BBox<f64>, image_hw: (usize, usize)) -> Result<BBox<f64>> {
    crate::base::error::ensure_finite("perturb_box box", &[b.x1, b.y1, b.x2, b.y2])?;
    if b.x2 < b.x1 || b.y2 < b.y1 {
        return Err(Error::invalid(
            "perturb_box box",
            format!("[{}, {}, {}, {}] has negative size", b.x1, b.y1, b.x2, b.y2),
        ));
    }
    let cx = libm::floor(5.0 * (b.x2 - b.x1) / 100.0) as i64;
    let cy = libm::floor(5.0 * (b.y2 - b.y1) / 100.0) as i64;
    let mut d = |c: i64| {
        if c != 0 {
            rng.int_range(-c, c) as f64
        } else {
            0.0
        }
    };
    let (dx1, dy1, dx2, dy2) = (d(cx), d(cy), d(cx), d(cy));
    let (h, w) = (image_hw.0 as f64, image_hw.1 as f64);
    Ok(BBox {
        x1: (b.x1 - dx1).max(0.0),
        y1: (b.y1 - dy1).max(0.0),
        x2: (b.x2 - dx2).min(w),
        y2: (b.y2 - dy2).min(h),
    })
}

/// The camera-frame position of a world point (`R_wc^T (p - C)`), a helper
/// for checks such as "the camera looks at the origin".
pub fn world_to_camera(twc: &Pose<f64>, p: &[f64; 3]) -> [f64; 3] {
    let rel = [p[0] - twc.t[0], p[1] - twc.t[1], p[2] - twc.t[2]];
    mat_t_vec(&twc.r, &rel)
}
