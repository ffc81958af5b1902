//! What a run returns: per-iteration records and the final estimate.

use crate::dump::Dump;
use crate::{BBox, Intrinsics, Pose};

use super::run::StageKind;

/// One iteration's record.
#[derive(Debug, Clone)]
pub struct IterationRecord<T> {
    /// Coarse or refiner.
    pub stage: StageKind,
    /// `TCO^k`, the pose the iteration started from.
    pub pose_in: Pose<T>,
    /// The K it cropped and rendered with.
    pub k_in: Intrinsics<T>,
    /// The crop box (full-image pixels).
    pub box_crop: BBox<T>,
    /// The crop intrinsics of `k_in`.
    pub k_crop_in: Intrinsics<T>,
    /// The predictor's `[a1, a2, vx, vy, vz, vf]`.
    pub outputs: [T; 10],
    /// The updated K.
    pub k_out: Intrinsics<T>,
    /// The crop intrinsics of `k_out` (used by the pose update).
    pub k_crop_out: Intrinsics<T>,
    /// The updated pose `TCO^{k+1}`.
    pub pose_out: Pose<T>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunResult<T> {
    /// `TCO^0` (docs/spec.md 4.1).
    pub init_pose: Pose<T>,
    /// `K^0`.
    pub init_k: Intrinsics<T>,
    /// One record per iteration (kept for every run; ~100 numbers each).
    pub iterations: Vec<IterationRecord<T>>,
    /// Final `TCO`.
    pub pose: Pose<T>,
    /// Final K (the last iteration's `K_out`).
    pub k: Intrinsics<T>,
    /// The stage tensors ([`crate::pipeline::Pipeline::keep_dump`] false:
    /// only metadata, `init/*` and `final/*`).
    pub dump: Dump,
}
