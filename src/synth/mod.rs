//! Layer 6: synthetic data (docs/spec.md section 8), the embedded demo and
//! overlay pictures. Depends on every layer below except `cli`.

pub mod demo;
pub mod overlay;
pub mod samplers;
pub mod training;
pub mod writer;
