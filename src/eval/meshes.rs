//! The mesh database of an evaluation: each mesh loaded once by id and its
//! renderer (with its BVH) built once and shared across images and threads.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::io::mesh::{LoadOptions, Mesh};
use crate::stages::render::Renderer;
use crate::{Error, Result};

/// A database of meshes keyed by id: each mesh is loaded once and its
/// [`Renderer`] (with its BVH) built once and shared.
#[derive(Debug)]
pub struct MeshDb {
    opts: LoadOptions,
    renderers: HashMap<String, Arc<Renderer>>,
    paths: HashMap<String, PathBuf>,
}

impl MeshDb {
    /// An empty database; `opts` applies to every [`MeshDb::load`].
    pub fn new(opts: LoadOptions) -> Self {
        MeshDb {
            opts,
            renderers: HashMap::new(),
            paths: HashMap::new(),
        }
    }

    /// Insert an in-memory mesh under `id` (building its BVH). An existing id
    /// is an error.
    pub fn insert(&mut self, id: &str, mesh: Mesh) -> Result<()> {
        if self.renderers.contains_key(id) {
            return Err(Error::invalid(
                "mesh id",
                format!("{id:?} already in the database"),
            ));
        }
        let r = Renderer::new(Arc::new(mesh))?;
        self.renderers.insert(id.to_string(), Arc::new(r));
        Ok(())
    }

    /// Load the OBJ at `path` under `id`. Loading the same id from the same
    /// path again is a no-op (the cached mesh is kept); a different path for an
    /// existing id is an error.
    pub fn load(&mut self, id: &str, path: &Path) -> Result<()> {
        if let Some(p) = self.paths.get(id) {
            if p == path {
                return Ok(());
            }
            return Err(Error::invalid(
                "mesh id",
                format!("{id:?} already loaded from {}", p.display()),
            ));
        }
        let mesh = Mesh::load_obj(path, &self.opts)?;
        self.insert(id, mesh)?;
        self.paths.insert(id.to_string(), path.to_path_buf());
        Ok(())
    }

    /// The shared renderer of mesh `id` ([`Error::Missing`] if absent).
    pub fn renderer(&self, id: &str) -> Result<Arc<Renderer>> {
        self.renderers
            .get(id)
            .cloned()
            .ok_or_else(|| Error::Missing {
                what: format!("mesh {id:?} in the mesh database"),
            })
    }

    /// The mesh `id` ([`Error::Missing`] if absent).
    pub fn mesh(&self, id: &str) -> Result<Arc<Mesh>> {
        Ok(self.renderer(id)?.mesh_arc())
    }

    /// Ids in the database, sorted.
    pub fn ids(&self) -> Vec<String> {
        let mut v: Vec<String> = self.renderers.keys().cloned().collect();
        v.sort();
        v
    }
}
