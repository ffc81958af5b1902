//! `focalpose`: a deterministic CPU reference implementation (an oracle) of
//! FocalPose, "Focal Length and Object Pose Estimation via Render and
//! Compare" (CVPR 2022). The contract is `docs/spec.md`; `ARCHITECTURE.md`
//! has the code map, the dependency rule and the invariants.
//!
//! Data flows one way: mesh + image -> [`crop`] -> [`render`] -> [`resnet`]
//! -> [`update`] -> next iteration.
//!
//! # Render a mesh
//!
//! ```
//! use std::sync::Arc;
//! use focalpose::mesh::{LoadOptions, Mesh};
//! use focalpose::render::{RenderParams, Renderer};
//! use focalpose::{Intrinsics, Pose};
//!
//! let obj = concat!(env!("CARGO_MANIFEST_DIR"), "/golden/meshes/toy_chair/chair.obj");
//! let mesh = Mesh::load_obj(obj.as_ref(), &LoadOptions::default())?;
//! let renderer = Renderer::new(Arc::new(mesh))?;
//! let flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
//! let params = RenderParams::new(
//!     120,
//!     160,
//!     Intrinsics::new(150.0, 150.0, 80.0, 60.0),
//!     Pose::new(flip, [0.0, 0.0, 2.0]),
//!     [0.5, 0.5],
//! );
//! let out = renderer.render(&params)?;
//! assert!(out.hit_count() > 500);
//! // The BVH is an accelerator only: the brute-force definition agrees.
//! assert_eq!(out, renderer.render_brute_force(&params)?);
//! # Ok::<(), focalpose::Error>(())
//! ```
//!
//! # Run the loop and compare two dumps
//!
//! The oracle predictor feeds the exact inverse update towards a known
//! pose and focal length, so the loop lands on them; every intermediate is
//! in the run's dump, which [`dump::compare`] checks against another run.
//!
//! ```
//! use std::sync::Arc;
//! use focalpose::dump::compare::{compare, Tolerances};
//! use focalpose::mesh::{LoadOptions, Mesh};
//! use focalpose::pipeline::{Observation, OraclePredictor, Pipeline};
//! use focalpose::render::{RenderParams, Renderer};
//! use focalpose::{BBox, Config, DatasetKind, Intrinsics, Pose};
//!
//! let obj = concat!(env!("CARGO_MANIFEST_DIR"), "/golden/meshes/toy_chair/chair.obj");
//! let renderer = Arc::new(Renderer::new(Arc::new(Mesh::load_obj(obj.as_ref(), &LoadOptions::default())?))?);
//! let config = Config { n_refiner: 2, ..Config::paper(DatasetKind::Cars) };
//! let (h, w) = config.full_image_size();
//! // An observation rendered at a known pose and focal length.
//! let flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
//! let gt_pose = Pose::new(flip, [0.05, 0.0, 2.5]);
//! let gt_k = Intrinsics::new(400.0, 400.0, 150.0, 100.0);
//! let obs = renderer.render(&RenderParams::new(h, w, gt_k, gt_pose, [0.0, 0.0]))?;
//! let (mut x1, mut y1, mut x2, mut y2) = (w, h, 0, 0);
//! for (i, _) in obs.mask.iter().enumerate().filter(|(_, m)| **m) {
//!     let (r, c) = (i / w, i % w);
//!     (x1, y1, x2, y2) = (x1.min(c), y1.min(r), x2.max(c), y2.max(r));
//! }
//! let observation = Observation {
//!     image: obs.image.to_tensor::<f64>(),
//!     bbox: BBox::new(x1 as f64, y1 as f64, x2 as f64, y2 as f64),
//!     k: Intrinsics::new(600.0, 600.0, 150.0, 100.0),
//! };
//! let pipeline = Pipeline::<f64>::new(config, renderer, (h, w))?;
//! let mut oracle = OraclePredictor { target_pose: gt_pose, target_k: gt_k };
//! let run = pipeline.run(&observation, &mut oracle)?;
//! assert!((run.k.fx - 400.0).abs() < 1e-9 && (run.pose.t[2] - 2.5).abs() < 1e-9);
//!
//! // The same run again is bitwise the same dump.
//! let again = pipeline.run(&observation, &mut oracle)?;
//! let report = compare(&again.dump, &run.dump, &Tolerances::exact());
//! assert!(report.passed() && report.tensors.len() > 30);
//! # Ok::<(), focalpose::Error>(())
//! ```

#![warn(missing_docs)]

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
