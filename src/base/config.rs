//! Configuration: every row of SPEC section 1 as a named switch, and the two
//! profiles (`paper`, `release`) as presets of all of them.

use serde::{Deserialize, Serialize};

/// Which dataset family a configuration is for (decides the paper profile's
/// network input size and the number of refiner iterations, SPEC 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum DatasetKind {
    /// Pix3D: 640x640 full images, K = 15 refiner iterations.
    Pix3d,
    /// CompCars / Stanford Cars: W300 x H200 full images, K = 55 iterations.
    Cars,
}

/// The named presets (SPEC 1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Profile {
    /// The seed paper's equations.
    Paper,
    /// What the released PyTorch code's evaluation path runs
    /// (`run_pose_evaluation.py`).
    Release,
    /// The released single-image script (`run_single_image_inference.py`):
    /// the release profile with `K_init = [f0, H/2, W/2]`
    /// ([`InitPrincipalPoint::SwappedHalfSize`]). The script's plain
    /// `cv2.resize` of the photo is not reproduced: observations go through
    /// the release preprocessing (docs/spec.md 6).
    #[serde(rename = "release-single-image")]
    ReleaseSingleImage,
}

/// Crop aspect ratio `r` used in SPEC 4.2.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropAspect {
    /// `r = W_net / H_net` (paper; crop K stays isotropic).
    NetInput,
    /// `r = max(H_img, W_img) / min(H_img, W_img)` of the full image (release).
    FullImage,
}

/// Initial rotation `R0` (SPEC 4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitRotation {
    /// `R0 = I` (paper).
    Identity,
    /// z-up `[[0,1,0],[0,0,-1],[-1,0,0]]` (release).
    ZUp,
}

/// Initial depth (SPEC 4.1).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitDepth {
    /// A fixed `z0` in metres (paper: 1).
    Fixed(f64),
    /// Auto-depth from the box and the mesh extent (release).
    Auto,
}

/// Initial principal point (SPEC 4.1).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum InitPrincipalPoint {
    /// Image centre `(W/2, H/2)` (paper).
    ImageCentre,
    /// The given K's principal point (release: the evaluation runner
    /// takes the ground-truth K with `f = f0`).
    GivenK,
    /// `(H/2, W/2)`: the released single-image script's `K_init`, which
    /// puts `input_resize[0] / 2 = H/2` at `cx` and `W/2` at `cy` (the same
    /// as the image centre only for square images).
    SwappedHalfSize,
}

/// Where the mesh points (initialisation and crop boxes) come from
/// (docs/spec.md 2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum MeshPointsSource {
    /// The loaded mesh's vertex list (tobj, single index, in file order).
    #[default]
    MeshVertices,
    /// The vertex array the released `MeshDataBase` builds with trimesh
    /// 3.5.16 (docs/release_points.md), padded to the database's largest
    /// mesh (release).
    ReleaseTrimesh,
}

/// Which of the mesh points the crop boxes use (docs/spec.md 2, 4.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CropPoints {
    /// Every mesh point (paper).
    All,
    /// `RandomState(0).choice(N, n, replace=False)` of the (padded) points,
    /// as `sample_points(n, deterministic=True)` (release: n = 2000).
    /// With [`MeshPointsSource::ReleaseTrimesh`] a database whose largest
    /// mesh has fewer than `n` points is an error (the release asserts);
    /// with [`MeshPointsSource::MeshVertices`] such a mesh uses all its
    /// points.
    Subset(usize),
}

/// The crop-point rule of configurations written before the switch existed.
fn default_crop_points() -> CropPoints {
    CropPoints::Subset(2000)
}

/// Focal length across refiner iterations (SPEC 1, eq. 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FocalPropagation {
    /// `f^{k+1} = exp(v_f) f^k` every iteration (paper).
    Propagated,
    /// Every refiner iteration crops and renders with the coarse K and
    /// `f_out = exp(v_f) f_coarse` (release).
    CoarseOnly,
}

/// Pose-loss distance `D` (SPEC 1, SPEC 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseLossReduction {
    /// `(1/N) sum_p ||.||_1` (paper).
    MeanPointL1,
    /// Mean over all 3N coordinates (release).
    MeanAllCoords,
}

/// Huber focal-loss reduction (SPEC 1, SPEC 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FocalLossReduction {
    /// Per sample (paper).
    PerSample,
    /// The code's B x B broadcast, total divided by 2 (release).
    BroadcastHalf,
}

/// Every switch of SPEC section 1 plus the numeric constants of the method.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Config {
    /// The preset this configuration started from (informational).
    pub profile: Profile,
    /// The dataset family.
    pub dataset: DatasetKind,
    /// Network input height `H_net`.
    pub net_h: usize,
    /// Network input width `W_net`.
    pub net_w: usize,
    /// Crop aspect ratio `r` (docs/spec.md 4.2).
    pub crop_aspect: CropAspect,
    /// Rotation of `theta^0` (4.1).
    pub init_rotation: InitRotation,
    /// Depth of `theta^0` (4.1).
    pub init_depth: InitDepth,
    /// Principal point of `K^0` (4.1).
    pub init_principal_point: InitPrincipalPoint,
    /// Focal length across refiner iterations (1, eq. 3).
    pub focal_propagation: FocalPropagation,
    /// Render pixel offset `o = (ox, oy)` (SPEC 4.4).
    pub render_offset: [f64; 2],
    /// Pose-loss distance (5).
    pub pose_loss: PoseLossReduction,
    /// Focal-loss reduction (5).
    pub focal_loss: FocalLossReduction,
    /// Where the mesh points come from (absent in older dumps: mesh vertices).
    #[serde(default)]
    pub mesh_points: MeshPointsSource,
    /// Which points the crop boxes use (absent in older dumps: by profile).
    #[serde(default = "default_crop_points")]
    pub crop_points: CropPoints,
    /// Initial focal length `f0` in pixels (600).
    pub f0: f64,
    /// DeepIM crop enlargement `lambda` (1.4).
    pub lambda: f64,
    /// Coarse iterations (1).
    pub n_coarse: usize,
    /// Refiner iterations (15 Pix3D, 55 cars).
    pub n_refiner: usize,
    /// Huber weight `beta` (1).
    pub beta: f64,
    /// Focal-loss weight `alpha` (1e-2).
    pub alpha: f64,
}

impl Config {
    /// The preset for `profile` on `dataset` (SPEC 1).
    pub fn new(profile: Profile, dataset: DatasetKind) -> Self {
        match profile {
            Profile::Paper => Self::paper(dataset),
            Profile::Release => Self::release(dataset),
            Profile::ReleaseSingleImage => Self::release_single_image(dataset),
        }
    }

    /// The `paper` preset: network input 640x640 (Pix3D) or 200x300 (cars).
    pub fn paper(dataset: DatasetKind) -> Self {
        let (net_h, net_w) = match dataset {
            DatasetKind::Pix3d => (640, 640),
            DatasetKind::Cars => (200, 300),
        };
        Config {
            profile: Profile::Paper,
            dataset,
            net_h,
            net_w,
            crop_aspect: CropAspect::NetInput,
            init_rotation: InitRotation::Identity,
            init_depth: InitDepth::Fixed(1.0),
            init_principal_point: InitPrincipalPoint::ImageCentre,
            focal_propagation: FocalPropagation::Propagated,
            render_offset: [0.0, 0.0],
            pose_loss: PoseLossReduction::MeanPointL1,
            focal_loss: FocalLossReduction::PerSample,
            mesh_points: MeshPointsSource::MeshVertices,
            crop_points: CropPoints::All,
            f0: 600.0,
            lambda: 1.4,
            n_coarse: 1,
            n_refiner: Self::default_refiner_iterations(dataset),
            beta: 1.0,
            alpha: 1e-2,
        }
    }

    /// The `release` preset: network input 240x320 for every dataset.
    pub fn release(dataset: DatasetKind) -> Self {
        Config {
            profile: Profile::Release,
            net_h: 240,
            net_w: 320,
            crop_aspect: CropAspect::FullImage,
            init_rotation: InitRotation::ZUp,
            init_depth: InitDepth::Auto,
            init_principal_point: InitPrincipalPoint::GivenK,
            focal_propagation: FocalPropagation::CoarseOnly,
            render_offset: [0.5, 0.5],
            pose_loss: PoseLossReduction::MeanAllCoords,
            focal_loss: FocalLossReduction::BroadcastHalf,
            mesh_points: MeshPointsSource::ReleaseTrimesh,
            crop_points: CropPoints::Subset(2000),
            ..Self::paper(dataset)
        }
    }

    /// The `release-single-image` preset: [`Config::release`] with the
    /// single-image script's principal point.
    pub fn release_single_image(dataset: DatasetKind) -> Self {
        Config {
            profile: Profile::ReleaseSingleImage,
            init_principal_point: InitPrincipalPoint::SwappedHalfSize,
            ..Self::release(dataset)
        }
    }

    /// 15 for Pix3D, 55 for cars (SPEC 1).
    pub fn default_refiner_iterations(dataset: DatasetKind) -> usize {
        match dataset {
            DatasetKind::Pix3d => 15,
            DatasetKind::Cars => 55,
        }
    }

    /// Full-image size `(H, W)` after dataset preprocessing (SPEC 2, 6).
    pub fn full_image_size(&self) -> (usize, usize) {
        match self.dataset {
            DatasetKind::Pix3d => (640, 640),
            DatasetKind::Cars => (200, 300),
        }
    }

    /// Crop aspect ratio `r` (SPEC 4.2) for a full image of `(img_h, img_w)`.
    pub fn crop_aspect_ratio(&self, img_h: usize, img_w: usize) -> f64 {
        match self.crop_aspect {
            CropAspect::NetInput => self.net_w as f64 / self.net_h as f64,
            CropAspect::FullImage => {
                let (a, b) = (img_h.max(img_w) as f64, img_h.min(img_w) as f64);
                a / b
            }
        }
    }
}

impl Default for Config {
    /// `paper` on Pix3D (SPEC 1: default profile `paper`).
    fn default() -> Self {
        Self::paper(DatasetKind::Pix3d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn presets_match_spec_table() {
        let p = Config::paper(DatasetKind::Cars);
        assert_eq!((p.net_h, p.net_w, p.n_refiner), (200, 300, 55));
        assert_eq!(p.render_offset, [0.0, 0.0]);
        let r = Config::release(DatasetKind::Pix3d);
        assert_eq!((r.net_h, r.net_w, r.n_refiner), (240, 320, 15));
        assert_eq!(r.init_rotation, InitRotation::ZUp);
        assert_eq!(r.focal_propagation, FocalPropagation::CoarseOnly);
        assert_eq!(r.crop_aspect_ratio(200, 300), 1.5);
        assert_eq!(p.crop_aspect_ratio(200, 300), 1.5);
        assert_eq!(
            Config::paper(DatasetKind::Pix3d).crop_aspect_ratio(640, 640),
            1.0
        );
    }
}
