//! Resource limits for every reader of untrusted input (SPEC 1 "bad input is
//! a typed error"; issue 7, "Hostile input"). See `docs/limits.md`.
//!
//! The oracle reads files it did not write: meshes, textures, observation
//! images, checkpoints (a pickle inside a zip), safetensors, stage dumps and
//! dataset JSON. Each reader checks the sizes a file *declares* (image
//! header dimensions, zip entry sizes, tensor shapes, pickle nesting) against
//! a [`Limits`] value before it allocates for them, and answers with
//! [`crate::Error::Limit`] naming the file and the quantity.
//!
//! The limits are configurable: [`Limits::default`] holds the documented
//! defaults, [`Limits::from_env`] applies overrides from the environment
//! variable [`ENV_VAR`] (`FOCALPOSE_LIMITS="max_triangles=1000000,max_image_pixels=4194304"`),
//! and [`Limits::global`] is what the readers without an explicit `Limits`
//! argument use (the defaults with the environment's overrides applied; the
//! CLI validates the variable first and exits 2 on a bad value).

use std::sync::OnceLock;

use crate::{Error, Result};

/// The environment variable holding limit overrides: comma-separated
/// `name=value` pairs, `name` one of [`Limits::NAMES`], `value` a
/// non-negative integer (decimal, `_` separators allowed).
pub const ENV_VAR: &str = "FOCALPOSE_LIMITS";

/// Every resource limit of the readers. All counts are inclusive maxima.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest file read into memory whole (checkpoints, safetensors,
    /// dumps read whole, OBJ, MTL, images, points files), in bytes. Default
    /// 512 MiB: a whole read holds the bytes and what is parsed from them
    /// (an OBJ of nothing but `v 0 0 0` lines peaks at ~2.5x its size).
    pub max_file_bytes: u64,
    /// Largest JSON document or JSON-lines file (datasets, predictions,
    /// shard `meta.json`, a dump's metadata), in bytes: a parsed JSON value
    /// takes up to ~16x its text. Default 64 MiB.
    pub max_json_bytes: u64,
    /// Largest dump read tensor by tensor (`compare`, `run --replay`), in
    /// bytes: their memory follows the tensors held at once, not the file
    /// size. Default 4 GiB.
    pub max_dump_bytes: u64,
    /// Largest observation image, in pixels (`W * H` from the header,
    /// checked before decoding). Default 2^26 (64 Mpx).
    pub max_image_pixels: u64,
    /// Largest `map_Kd` texture, in texels (from the header, checked before
    /// decoding). Default 64 Mi texels.
    pub max_texture_pixels: u64,
    /// Largest number of bytes the image decoder may allocate for one image
    /// (`image::Limits::max_alloc`). Default 1 GiB.
    pub max_decode_bytes: u64,
    /// Largest triangle count of one mesh (after triangulation). Default 5 M
    /// (a mesh at the limit peaks near 1.5 GB with its BVH).
    pub max_triangles: u64,
    /// Largest element count of one tensor read from a checkpoint,
    /// safetensors file or dump (checked from the declared shape, before the
    /// tensor is gathered). Default 2^25 (32 Mi elements: `compare` holds
    /// a pair of them and their f64 copies, 1 GiB at f64).
    pub max_tensor_elements: u64,
    /// Largest uncompressed size of one zip entry of a `torch.save`
    /// checkpoint (checked from the zip directory before inflating). Default
    /// 512 MiB.
    pub max_zip_entry_bytes: u64,
    /// Largest total uncompressed size of the storages of one `torch.save`
    /// checkpoint (a zip may compress gigabytes of zeros into kilobytes),
    /// checked before each storage is inflated. Default 384 MiB (a
    /// checkpoint at both this and `max_file_bytes` peaks at 1.5 GiB).
    pub max_checkpoint_bytes: u64,
    /// Largest `data.pkl` of a checkpoint, in bytes. Default 2^28.
    pub max_pickle_bytes: u64,
    /// Largest nesting depth of pickle containers. Default 64.
    pub max_pickle_depth: u64,
    /// Largest number of pickle values built (memo copies included).
    /// Default 2^22.
    pub max_pickle_values: u64,
    /// Largest side (H or W) accepted by the CLI's `--size` before any
    /// rendering parameter is built. Default 65536 (the pixel count is
    /// bounded separately by the renderer).
    pub max_render_side: u64,
    /// Largest number of loop iterations (coarse + refiner) of one run, the
    /// bound on `--iterations` (and on a replayed dump's count), checked
    /// before the loop starts. Default 1000 (float32 rotation drift over
    /// 10 000 updates stays inside the renderer's rotation tolerance,
    /// docs/spec.md 4.4).
    pub max_iterations: u64,
    /// Largest number of samples of one dataset (Pix3D entries, cars
    /// lines, `eval --demo N`), checked before the samples are built.
    /// Default 100,000 (10x Pix3D's 10,069 entries): a `pix3d.json` of
    /// 100,000 entries peaks at 0.4 GB, one of 1,000,000 at 3.9 GB
    /// (docs/limits.md).
    pub max_dataset_samples: u64,
    /// Largest number of scenes of one `synth` run (`--n`) and of
    /// `eval --demo N`, checked before any scene is drawn. Default 100,000.
    pub max_synth_scenes: u64,
    /// Largest network input (`--net-size H x W`), in pixels, checked
    /// before any buffer is sized from it. Default 2^22 (4 Mpx, 2048 x
    /// 2048).
    pub max_net_pixels: u64,
    /// Largest render of the CLI's `render --size H x W`, in pixels
    /// (`H * W * supersample^2`), checked before any buffer is sized.
    /// Default 2^24 (16 Mpx, 4096 x 4096).
    pub max_render_pixels: u64,
}

impl Default for Limits {
    /// The documented defaults (see each field and `docs/limits.md`).
    fn default() -> Self {
        Limits {
            max_file_bytes: 512 << 20,
            max_json_bytes: 64 << 20,
            max_dump_bytes: 1 << 32,
            max_image_pixels: 1 << 26,
            max_texture_pixels: 64 << 20,
            max_decode_bytes: 1 << 30,
            max_triangles: 5_000_000,
            max_tensor_elements: 1 << 25,
            max_zip_entry_bytes: 512 << 20,
            max_checkpoint_bytes: 384 << 20,
            max_pickle_bytes: 1 << 28,
            max_pickle_depth: 64,
            max_pickle_values: 1 << 22,
            max_render_side: 65536,
            max_iterations: 1000,
            max_dataset_samples: 100_000,
            max_synth_scenes: 100_000,
            max_net_pixels: 1 << 22,
            max_render_pixels: 1 << 24,
        }
    }
}

static GLOBAL: OnceLock<Limits> = OnceLock::new();

impl Limits {
    /// The names accepted in [`ENV_VAR`] (the field names).
    pub const NAMES: [&'static str; 19] = [
        "max_file_bytes",
        "max_json_bytes",
        "max_dump_bytes",
        "max_image_pixels",
        "max_texture_pixels",
        "max_decode_bytes",
        "max_triangles",
        "max_tensor_elements",
        "max_zip_entry_bytes",
        "max_checkpoint_bytes",
        "max_pickle_bytes",
        "max_pickle_depth",
        "max_pickle_values",
        "max_render_side",
        "max_iterations",
        "max_dataset_samples",
        "max_synth_scenes",
        "max_net_pixels",
        "max_render_pixels",
    ];

    fn slot(&mut self, name: &str) -> Option<&mut u64> {
        Some(match name {
            "max_file_bytes" => &mut self.max_file_bytes,
            "max_json_bytes" => &mut self.max_json_bytes,
            "max_dump_bytes" => &mut self.max_dump_bytes,
            "max_image_pixels" => &mut self.max_image_pixels,
            "max_texture_pixels" => &mut self.max_texture_pixels,
            "max_decode_bytes" => &mut self.max_decode_bytes,
            "max_triangles" => &mut self.max_triangles,
            "max_tensor_elements" => &mut self.max_tensor_elements,
            "max_zip_entry_bytes" => &mut self.max_zip_entry_bytes,
            "max_checkpoint_bytes" => &mut self.max_checkpoint_bytes,
            "max_pickle_bytes" => &mut self.max_pickle_bytes,
            "max_pickle_depth" => &mut self.max_pickle_depth,
            "max_pickle_values" => &mut self.max_pickle_values,
            "max_render_side" => &mut self.max_render_side,
            "max_iterations" => &mut self.max_iterations,
            "max_dataset_samples" => &mut self.max_dataset_samples,
            "max_synth_scenes" => &mut self.max_synth_scenes,
            "max_net_pixels" => &mut self.max_net_pixels,
            "max_render_pixels" => &mut self.max_render_pixels,
            _ => return None,
        })
    }

    /// The defaults with the overrides in `spec` applied (the [`ENV_VAR`]
    /// syntax: `name=value[,name=value...]`; an empty string changes
    /// nothing). An unknown name or a value that is not a non-negative
    /// integer is an [`Error::Invalid`] naming it.
    pub fn parse_overrides(spec: &str) -> Result<Limits> {
        let mut l = Limits::default();
        for item in spec.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            let (name, value) = item
                .split_once('=')
                .ok_or_else(|| Error::invalid(ENV_VAR, format!("{item:?}: expected name=value")))?;
            let name = name.trim();
            let v: u64 = value.trim().replace('_', "").parse().map_err(|_| {
                Error::invalid(
                    ENV_VAR,
                    format!("{name}={value:?}: not a non-negative integer"),
                )
            })?;
            let slot = l.slot(name).ok_or_else(|| {
                Error::invalid(
                    ENV_VAR,
                    format!("unknown limit {name:?} (known: {})", Self::NAMES.join(", ")),
                )
            })?;
            *slot = v;
        }
        Ok(l)
    }

    /// The defaults with the overrides of the [`ENV_VAR`] environment
    /// variable (unset: the defaults).
    pub fn from_env() -> Result<Limits> {
        match std::env::var(ENV_VAR) {
            Ok(s) => Self::parse_overrides(&s),
            Err(std::env::VarError::NotPresent) => Ok(Limits::default()),
            Err(std::env::VarError::NotUnicode(_)) => {
                Err(Error::invalid(ENV_VAR, "value is not valid UTF-8"))
            }
        }
    }

    /// The process-wide limits used by the readers that take no explicit
    /// `Limits`: [`Limits::from_env`] on first use, the defaults if the
    /// variable is malformed (the CLI reports that as an error first).
    pub fn global() -> &'static Limits {
        GLOBAL.get_or_init(|| Limits::from_env().unwrap_or_default())
    }

    /// Check `got <= limit`, else an [`Error::Limit`] for `what`.
    pub fn check(what: impl Into<String>, limit: u64, got: u64) -> Result<()> {
        if got > limit {
            return Err(Error::Limit {
                what: what.into(),
                limit,
                got,
            });
        }
        Ok(())
    }

    /// The `image` crate limits for one decode: `max_side` is the largest
    /// width or height allowed (from the pixel limit) and the decoder's
    /// allocation cap is [`Limits::max_decode_bytes`].
    pub fn image_limits(&self, max_pixels: u64) -> image::Limits {
        let mut l = image::Limits::default();
        let side = max_pixels.min(u32::MAX as u64) as u32;
        l.max_image_width = Some(side);
        l.max_image_height = Some(side);
        l.max_alloc = Some(self.max_decode_bytes);
        l
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn overrides_parse_and_reject() {
        let l = Limits::parse_overrides("max_triangles=12, max_image_pixels=1_000").unwrap();
        assert_eq!(l.max_triangles, 12);
        assert_eq!(l.max_image_pixels, 1000);
        assert_eq!(l.max_file_bytes, Limits::default().max_file_bytes);
        assert_eq!(Limits::parse_overrides("").unwrap(), Limits::default());
        let e = Limits::parse_overrides("max_bogus=3")
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_bogus") && e.contains(ENV_VAR), "{e}");
        let e = Limits::parse_overrides("max_triangles=-1")
            .unwrap_err()
            .to_string();
        assert!(e.contains("max_triangles"), "{e}");
        assert!(Limits::parse_overrides("max_triangles").is_err());
        let e = Limits::check("x", 3, 4).unwrap_err();
        assert!(matches!(
            e,
            Error::Limit {
                limit: 3,
                got: 4,
                ..
            }
        ));
        assert!(Limits::check("x", 3, 3).is_ok());
    }
}
