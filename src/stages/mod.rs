//! Layer 2: the stages of one iteration, each implementing a section of
//! `docs/spec.md`: initialisation (4.1), crop (4.2-4.3), render (4.4), the
//! network (3), the update (4.5), the losses (5) and the release
//! preprocessing (6). Depends on `base` and `io`.

pub mod crop;
pub mod init;
pub mod losses;
pub mod network;
pub mod preprocess;
pub mod render;
pub mod update;
