//! `focalpose`: a deterministic CPU reference implementation (an oracle) of
//! FocalPose, "Focal Length and Object Pose Estimation via Render and
//! Compare" (CVPR 2022). The contract is `docs/spec.md`; `ARCHITECTURE.md`
//! has the code map, the dependency rule and the invariants.
//!
//! Data flows one way: mesh + image -> [`crop`] -> [`render`] -> [`resnet`]
//! -> [`update`] -> next iteration.

mod base;
mod io;
mod stages;

pub mod dump;
pub mod eval;
pub mod pipeline;
pub mod synth;

#[doc(hidden)]
pub mod cli;
#[doc(hidden)]
pub mod fuzzing;

pub use base::config::{Config, DatasetKind, Profile};
pub use base::error::{Error, Result};
pub use base::geometry::{BBox, Intrinsics, Pose};
pub use base::real::Real;
pub use base::tensor::Tensor;

// The public surface, one module per stage (named after what it computes),
// re-exporting the layer that implements it.

/// Run configuration: profiles and every switch (docs/spec.md section 1).
pub mod config {
    pub use crate::base::config::*;
}
/// Typed errors.
pub mod error {
    pub use crate::base::error::*;
}
/// Poses, intrinsics, boxes, 3x3 algebra and projection (docs/spec.md 4.2).
pub mod geometry {
    pub use crate::base::geometry::*;
}
/// numpy's legacy `RandomState` and the release point subset (docs/spec.md 2).
pub mod nprandom {
    pub use crate::base::nprandom::*;
}
/// Resource limits for untrusted input (`FOCALPOSE_LIMITS`).
pub mod limits {
    pub use crate::base::limits::*;
}
/// The scalar trait (f32, f64).
pub mod real {
    pub use crate::base::real::*;
}
/// Dense row-major tensors.
pub mod tensor {
    pub use crate::base::tensor::*;
}
/// Image files (PNG, JPEG) and RGB pictures.
pub mod picture {
    pub use crate::io::picture::*;
}
/// OBJ/MTL meshes and textures.
pub mod mesh {
    pub use crate::io::mesh::*;
    /// The vertex array the released code builds from an OBJ (trimesh
    /// 3.5.16 rules, docs/release_points.md).
    pub mod release {
        pub use crate::io::release_obj::*;
    }
}
/// `.npy` arrays.
pub mod npy {
    pub use crate::io::npy::*;
}
/// Initialisation `theta^0` (docs/spec.md 4.1).
pub mod init {
    pub use crate::stages::init::*;
}
/// DeepIM crop box, crop intrinsics, roi_align (docs/spec.md 4.2-4.3).
pub mod crop {
    pub use crate::stages::crop::*;
}
/// The reference renderer (docs/spec.md 4.4).
pub mod render {
    pub use crate::stages::render::*;
}
/// The ResNet forward pass on faer and its weights (docs/spec.md 3).
pub mod resnet {
    pub use crate::stages::network::*;
    /// Checkpoints and safetensors files.
    pub mod weights {
        pub use crate::io::checkpoint::*;
    }
    /// `torch.save` checkpoints (zip + pickle, never executed).
    pub mod pth {
        pub use crate::io::pth::*;
    }
}
/// The update rules and their inverse (docs/spec.md 4.5).
pub mod update {
    pub use crate::stages::update::*;
}
/// Training-loss forward values (docs/spec.md 5).
pub mod losses {
    pub use crate::stages::losses::*;
}
/// Release preprocessing to the dataset's full size (docs/spec.md 6).
pub mod preprocess {
    pub use crate::stages::preprocess::*;
}
