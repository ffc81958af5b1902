//! Dataset evaluation (SPEC 7; paper Table 2 and supplementary Table 5):
//! score a predictions file or run the pipeline over a dataset, write the
//! per-image errors and the aggregate table, merge shard outputs.
//!
//! Choices (following the released `scripts/run_pose_evaluation.py`):
//!
//! - Per-image errors are [`crate::eval::metrics::image_errors`] in f64, by
//!   one of two definitions ([`scoring::Scoring`], SPEC 7): the paper's (the
//!   points = all vertices of the GT mesh, `d_img` the diagonal of the image
//!   the GT K refers to, the annotation's box) or the released evaluation's
//!   (the padded `MeshDataBase` points of [`release_points`], the frame
//!   after the released preprocessing, the box of the resized mask); `Acc_D`
//!   from the IoU of the predicted box (predictions file: its `box`;
//!   pipeline run: the detection box fed to the pipeline, as the released
//!   code scores its detector's box). A pipeline run's points follow its
//!   `mesh_points`.
//! - Aggregates: numpy medians and shares ([`crate::eval::metrics::aggregate`]).
//!   Table scalings and rows: [`tables`].
//! - Predictions file: [`predictions`].
//! - Per-image results carry the sample's index in the full dataset, so a
//!   merge of shard outputs ([`files::merge_shards`]) sorts them back into
//!   dataset order and recomputes exactly the single-run table.
//! - Images run in parallel (rayon, one image per task), results collected
//!   in dataset order: identical bits for any thread count. A failing image
//!   is recorded with its id and typed reason ([`scoring::FailureReason`]);
//!   the others go on.
//!
//! Modules: [`predictions`] (the predictions file), [`meshes`] (the mesh
//! database: each mesh and its renderer built once), [`release_points`]
//! (the released per-class mesh databases and their padded points), [`shard`] (the one
//! shard rule), [`progress`], [`scoring`] (per-image results, scoring a
//! predictions file), [`predictor`] (predictor selection, the noisy
//! predictor), [`run`] (the pipeline over a dataset), [`tables`],
//! [`files`] (output files and merge), [`outdir`] (output folders written
//! safely, signals), [`datasets`], [`metrics`], [`plots`].

pub mod datasets;
pub mod files;
pub mod meshes;
pub mod metrics;
pub mod outdir;
pub mod plots;
pub mod predictions;
pub mod predictor;
pub mod progress;
pub mod release_points;
pub mod run;
pub mod scoring;
pub mod shard;
pub mod tables;

pub use crate::eval::files::{
    errors_csv, failures_csv, iterations_csv, merge_shards, output_files, read_outputs,
    write_outputs, ERRORS_HEADER,
};
pub use crate::eval::meshes::{MeshDb, MeshLocator};
pub use crate::eval::predictions::{
    parse_predictions, prediction_line, read_predictions, PredictionEntry,
};
pub use crate::eval::predictor::{load_network, NoisyPredictor, PredictorChoice, PredictorKind};
pub use crate::eval::progress::Progress;
pub use crate::eval::release_points::{ReleaseDatabase, ReleasePoints};
pub use crate::eval::run::{load_observation, run_dataset, RunOptions};
pub use crate::eval::scoring::{
    accuracy_curve, median_per_iteration, release_gt, sample_mask, score_predictions,
    score_predictions_with, EvalResults, FailureReason, ImageFailure, ImageResult, Scoring,
};
pub use crate::eval::shard::{parse_shard, shard_indices};
pub use crate::eval::tables::{table, table_json, table_markdown, Table, TableRow};
