//! `focalpose`: a deterministic CPU reference implementation (an oracle) of
//! FocalPose, "Focal Length and Object Pose Estimation via Render and
//! Compare" (CVPR 2022). The contract is `SPEC.md` (shared with the project);
//! see `ARCHITECTURE.md` for the code map and invariants.
//!
//! Data flows one way: mesh + image -> [`crop`] -> [`render`] -> [`resnet`]
//! -> [`update`] -> next iteration.

pub mod cli;
pub mod compare;
pub mod config;
pub mod crop;
pub mod dataset;
pub mod demo;
pub mod dump;
pub mod error;
pub mod eval;
pub mod fuzzing;
pub mod geometry;
pub mod init;
pub mod limits;
pub mod losses;
pub mod mesh;
pub mod metrics;
pub mod nprandom;
pub mod overlay;
pub mod picture;
pub mod pipeline;
pub mod plots;
pub mod preprocess;
pub mod real;
pub mod render;
pub mod report;
pub mod resnet;
pub mod synth_dataset;
pub mod tensor;
pub mod update;

pub use config::{Config, Dataset, Profile};
pub use error::{Error, Result};
pub use geometry::{BBox, Intrinsics, Pose};
pub use real::Real;
pub use tensor::Tensor;
