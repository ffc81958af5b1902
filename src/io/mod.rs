//! Layer 1: reading and writing files. Bounded reads, atomic writes,
//! safetensors, pictures (the one RGB image type), OBJ/MTL meshes,
//! checkpoints. Depends on `base` only.

pub mod checkpoint;
pub mod fs;
pub mod json;
pub mod mesh;
pub mod npy;
pub mod picture;
pub mod pth;
pub mod release_obj;
pub mod safetensors;
