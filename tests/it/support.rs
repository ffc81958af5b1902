//! Helpers shared by every test module.
#![allow(dead_code)]

use std::path::PathBuf;

/// The `focalpose` binary built for these tests.
pub const EXE: &str = env!("CARGO_BIN_EXE_focalpose");

/// The repository root (where `golden/` lives).
pub fn root() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
}
