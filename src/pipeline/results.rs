//! What a run returns: per-iteration records and the final estimate.

use crate::dump::Dump;
use crate::{BBox, Intrinsics, Pose};

use super::run::StageKind;

/// One iteration's record.
#[derive(Debug, Clone)]
pub struct IterationRecord<T> {
    pub stage: StageKind,
    pub pose_in: Pose<T>,
    pub k_in: Intrinsics<T>,
    pub box_crop: BBox<T>,
    pub k_crop_in: Intrinsics<T>,
    pub outputs: [T; 10],
    pub k_out: Intrinsics<T>,
    pub k_crop_out: Intrinsics<T>,
    pub pose_out: Pose<T>,
}

/// The result of a run.
#[derive(Debug, Clone)]
pub struct RunResult<T> {
    pub init_pose: Pose<T>,
    pub init_k: Intrinsics<T>,
    pub iterations: Vec<IterationRecord<T>>,
    /// Final `TCO`.
    pub pose: Pose<T>,
    /// Final K (the last iteration's `K_out`).
    pub k: Intrinsics<T>,
    pub dump: Dump,
}
