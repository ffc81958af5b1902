//! Layer 0: the vocabulary every stage shares. Imports nothing else of the
//! crate (ARCHITECTURE.md, "Dependency rule").

pub mod config;
pub mod error;
pub mod geometry;
pub mod limits;
pub mod nprandom;
pub mod real;
pub mod rng;
pub mod tensor;
