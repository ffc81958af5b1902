//! The integration tests, one binary (one link of the crate): each module
//! is one area, its goldens under `golden/`. Shared helpers are in
//! `support.rs`.

mod support;
mod torch_reference_common;

mod architecture;
mod cli_hostile;
mod cli_pipeline;
mod dataset_readers;
mod dataset_synth;
mod eval_demo;
mod eval_golden;
mod eval_mesh_db;
mod foundation_golden;
mod foundation_props;
mod fuzz_corpus_replay;
mod isa_bitwise;
mod materials_cli;
mod peak_rss;
mod pipeline_loop;
mod pix3d_mini;
mod preprocess_release;
mod readme;
mod release_points;
mod released_eval;
mod released_predictor;
mod render_bvh;
mod render_cli;
mod render_errors;
mod render_golden;
mod render_shading;
mod resnet_checkpoint;
mod resnet_cli;
mod resnet_determinism;
mod resnet_golden;
mod robust_runs;
mod security;
mod switch_pairs;
mod synth_cli;
mod torch_reference_e2e;
mod torch_reference_perturbed;
mod torch_reference_report;
mod train_inputs;
mod trained_network;
