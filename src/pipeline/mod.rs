//! The render-and-compare loop (SPEC 4, section 1 for focal propagation).
//!
//! One iteration from `theta^k = (TCO^k, K^k)`:
//! project points -> DeepIM crop box (4.2) -> `K_crop` and roi_align crop
//! (4.3) -> render at `K_crop` (4.4) -> network or other [`Predictor`] ->
//! `K_out` (4.5) -> `K_crop_out` (4.2-4.3 with `K_out`) -> pose update
//! (eqs. 4-7). The coarse network runs `n_coarse` times from `theta^0`
//! (4.1), the refiner `n_refiner` times from the coarse output. With
//! [`FocalPropagation::CoarseOnly`] (release) every refiner iteration crops
//! and renders with the coarse K and `f_out = exp(v_f) f_coarse`.
//!
//! Every intermediate goes into a [`crate::dump::Dump`] under the names of
//! [`crate::dump::names`] (docs/spec.md 9).
//!
//! Architecture invariant: data flows one way; an iteration reads only the
//! previous iteration's `(TCO, K)` and the fixed inputs.
//!
//! A run on one image of another size than the dataset's goes through
//! [`frames`] (the input and processed frames, and the results back), and
//! records its inputs through [`inputs`] (what a replay checks).

pub mod frames;
pub mod inputs;
mod points;
mod predictors;
mod results;
mod run;
pub mod trained;

pub use crate::dump::names::DumpLevel;
pub use points::{mesh_database, MeshPoints};
pub use predictors::{
    IterationInput, NetworkPredictor, OraclePredictor, Prediction, Predictor, ReplayPredictor,
};
pub use results::{IterationRecord, RunResult};
pub use run::{
    cpu_features, NetworkInput, Observation, Pipeline, RunFailure, RunGeometry, StageKind, Step,
    SAMPLING_RATIO,
};
