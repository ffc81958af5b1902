//! What a run on one image records about its inputs, and what a replay
//! reads back: the image and mesh files with their FNV-1a 64 hashes and the
//! frames ([`RunInputs`], in the dump's metadata), and a recorded run's
//! network outputs, configuration and dtype ([`RecordedRun`]).

use std::path::Path;

use serde_json::{json, Value};

use crate::base::config::Config;
use crate::dump::names::{iter_name, IterTensor};
use crate::dump::Dump;
use crate::pipeline::frames::FrameMap;
use crate::{Error, Result};

/// The inputs of a run as its dump's metadata records them.
#[derive(Debug, Clone, PartialEq)]
pub struct RunInputs<'a> {
    /// The image file (metadata `image`).
    pub image: &'a Path,
    /// The OBJ file (metadata `mesh`).
    pub mesh: &'a Path,
    /// FNV-1a 64 of the decoded image
    /// ([`crate::io::picture::Picture::fnv1a64_hex`]; `image_fnv1a64`).
    pub image_hash: String,
    /// FNV-1a 64 of the OBJ file's bytes
    /// ([`crate::io::fs::file_fnv1a64_hex`]; `mesh_fnv1a64`).
    pub mesh_hash: String,
}

impl RunInputs<'_> {
    /// Record the inputs and the run's frames `map` in `dump`'s metadata
    /// (every tensor of the dump is in the processed frame, as
    /// `frames.note` says).
    pub fn annotate(&self, dump: &mut Dump, map: &FrameMap) {
        let mut frames = map.sizes_json();
        if let Value::Object(o) = &mut frames {
            o.insert(
                "note".into(),
                json!("every tensor is in the processed frame"),
            );
        }
        for (key, v) in [
            ("image", json!(self.image.display().to_string())),
            ("mesh", json!(self.mesh.display().to_string())),
            ("image_fnv1a64", json!(self.image_hash)),
            ("mesh_fnv1a64", json!(self.mesh_hash)),
            ("frames", frames),
        ] {
            dump.meta.insert(key.into(), v);
        }
    }

    /// Check that the image and mesh are the ones the recorded run at
    /// `path` was run on: a different hash is an error naming `--image` or
    /// `--mesh`; a dump that records no hash gets a warning.
    pub fn check_recorded(&self, recorded: &Dump, path: &Path) -> Result<()> {
        for (flag, key, got) in [
            ("--image", "image_fnv1a64", self.image_hash.as_str()),
            ("--mesh", "mesh_fnv1a64", self.mesh_hash.as_str()),
        ] {
            match recorded.meta.get(key).and_then(Value::as_str) {
                Some(want) if want != got => {
                    let was = recorded
                        .meta
                        .get(&flag[2..])
                        .and_then(Value::as_str)
                        .unwrap_or("?");
                    return Err(Error::invalid(
                        flag,
                        format!(
                            "its content (FNV-1a {got}) differs from the one {} was run on \
                             ({was}, FNV-1a {want})",
                            path.display()
                        ),
                    ));
                }
                Some(_) => {}
                None => eprintln!(
                    "warning: {} records no {key}: cannot check that {flag} is the one it was run on",
                    path.display()
                ),
            }
        }
        Ok(())
    }
}

/// A run's dump read back for a replay.
#[derive(Debug, Clone)]
pub struct RecordedRun {
    /// The dump.
    pub dump: Dump,
    /// Iterations (coarse + refiner) whose network outputs it holds.
    pub recorded: usize,
    /// The dump's path as errors show it.
    pub origin: String,
}

impl RecordedRun {
    /// Read the dump at `path`; one without network outputs
    /// (`iter01/outputs`) is no run dump.
    pub fn read(path: &Path) -> Result<Self> {
        // Only what a replay uses: the network outputs, features and layer
        // taps the replay predictor feeds back, and the recorded points
        // (read tensor by tensor: the images of a long run's dump never
        // come into memory).
        use crate::dump::names::Name;
        let index = crate::dump::DumpIndex::open(path)?;
        let dump = index.load_where(|n| {
            n.starts_with("points/")
                || matches!(
                    Name::parse(n),
                    Some(Name::Iter(
                        _,
                        IterTensor::Outputs | IterTensor::Features | IterTensor::Layer(_)
                    ))
                )
        })?;
        let origin = path.display().to_string();
        let recorded = (1..)
            .take_while(|&i| dump.get(&iter_name(i, IterTensor::Outputs)).is_some())
            .count();
        if recorded == 0 {
            return Err(Error::format(
                &origin,
                "holds no network outputs (iter01/outputs): not a run dump",
            ));
        }
        Ok(RecordedRun {
            dump,
            recorded,
            origin,
        })
    }

    /// The run's configuration (metadata `config`), `None` when the dump
    /// records none.
    pub fn config(&self) -> Result<Option<Config>> {
        match self.dump.meta.get("config") {
            Some(v) => serde_json::from_value::<Config>(v.clone())
                .map(Some)
                .map_err(|e| {
                    Error::format(
                        &self.origin,
                        format!("metadata `config` is not a run config: {e}"),
                    )
                }),
            None => Ok(None),
        }
    }

    /// Whether the run was float64 (metadata `dtype`, `f32` when absent).
    pub fn dtype_f64(&self) -> Result<bool> {
        let dtype = self
            .dump
            .meta
            .get("dtype")
            .and_then(Value::as_str)
            .map(str::to_ascii_lowercase);
        match dtype.as_deref() {
            Some("f64") => Ok(true),
            Some("f32") | None => Ok(false),
            Some(other) => Err(Error::format(
                &self.origin,
                format!("unknown dtype {other:?} in metadata"),
            )),
        }
    }
}
