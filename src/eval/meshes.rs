//! The mesh database of an evaluation: each mesh loaded once by id, and its
//! renderer (with its BVH) built once, on first use, and shared across
//! images and threads. [`MeshLocator`] says where a sample's mesh file is.

use std::collections::{HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::{Arc, OnceLock};

use rayon::prelude::*;

use crate::base::geometry::Vec3;
use crate::eval::datasets::Sample;
use crate::eval::release_points::ReleasePoints;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::stages::render::Renderer;
use crate::{Error, Result};

pub use crate::eval::release_points::MeshLocator;

/// One loaded mesh and its renderer, built on first use.
#[derive(Debug)]
struct Entry {
    mesh: Arc<Mesh>,
    renderer: OnceLock<std::result::Result<Arc<Renderer>, Arc<Error>>>,
}

impl Entry {
    fn new(mesh: Arc<Mesh>) -> Entry {
        Entry {
            mesh,
            renderer: OnceLock::new(),
        }
    }
}

/// A database of meshes keyed by id: each mesh is loaded once and its
/// [`Renderer`] (with its BVH) built once and shared. A mesh that failed to
/// load keeps its error: the images using it fail with that reason.
#[derive(Debug)]
pub struct MeshDb {
    opts: LoadOptions,
    entries: HashMap<String, Entry>,
    paths: HashMap<String, PathBuf>,
    failed: HashMap<String, Arc<Error>>,
    release: Option<Arc<ReleasePoints>>,
}

impl MeshDb {
    /// An empty database; `opts` applies to every [`MeshDb::load`].
    pub fn new(opts: LoadOptions) -> Self {
        MeshDb {
            opts,
            entries: HashMap::new(),
            paths: HashMap::new(),
            failed: HashMap::new(),
            release: None,
        }
    }

    /// Attach the release mesh databases (the points release-trimesh runs
    /// and release scoring use, [`ReleasePoints`]).
    pub fn set_release_points(&mut self, points: ReleasePoints) {
        self.release = Some(Arc::new(points));
    }

    /// The release mesh databases, when attached.
    pub fn release_points(&self) -> Option<&ReleasePoints> {
        self.release.as_deref()
    }

    /// The padded release points of mesh `id` (see
    /// [`ReleasePoints::padded`]); an error when no release databases are
    /// attached.
    pub fn release_padded(&self, id: &str) -> std::result::Result<Arc<Vec<Vec3<f64>>>, Arc<Error>> {
        self.release_db()?.padded(id)
    }

    /// The release metric points of mesh `id` ([`ReleasePoints::metric_points`]).
    pub fn release_metric_points(
        &self,
        id: &str,
    ) -> std::result::Result<Vec<Vec3<f64>>, Arc<Error>> {
        self.release_db()?.metric_points(id)
    }

    fn release_db(&self) -> std::result::Result<&ReleasePoints, Arc<Error>> {
        self.release.as_deref().ok_or_else(|| {
            Arc::new(Error::invalid(
                "mesh database",
                "release-trimesh points and release scoring need the release mesh databases \
                 (MeshDb::set_release_points)",
            ))
        })
    }

    /// Every mesh `samples` use, located by `locator` under `root`, loaded
    /// with `opts` in parallel over distinct meshes. A mesh that fails to
    /// load is recorded with its error (the images using it fail with it),
    /// except a material error under `opts.strict_materials`
    /// ([`Error::Material`]): that is bad input, returned (the first in
    /// sample order).
    pub fn for_samples(
        root: &Path,
        samples: &[Sample],
        locator: &MeshLocator,
        opts: &LoadOptions,
    ) -> Result<MeshDb> {
        let mut ids: Vec<(String, PathBuf)> = Vec::new();
        let mut seen = HashSet::new();
        for s in samples {
            if seen.insert(s.mesh_id.clone()) {
                ids.push((s.mesh_id.clone(), locator.path(root, s)));
            }
        }
        let loaded: Vec<(String, PathBuf, Result<Mesh>)> = ids
            .into_par_iter()
            .map(|(id, p)| {
                let m = if p.exists() {
                    Mesh::load_obj(&p, opts)
                } else {
                    Err(Error::Missing {
                        what: format!("file {}", p.display()),
                    })
                };
                (id, p, m)
            })
            .collect();
        let mut db = MeshDb::new(opts.clone());
        for (id, p, m) in loaded {
            match m {
                Ok(m) => {
                    db.entries.insert(id.clone(), Entry::new(Arc::new(m)));
                    db.paths.insert(id, p);
                }
                Err(e @ Error::Material { .. }) => return Err(e),
                Err(e) => {
                    db.failed.insert(id, Arc::new(e));
                }
            }
        }
        Ok(db)
    }

    /// From already loaded meshes (renderers built on first use).
    pub fn from_meshes(meshes: Vec<(String, Arc<Mesh>)>) -> MeshDb {
        let mut db = MeshDb::new(LoadOptions::default());
        for (id, m) in meshes {
            db.entries.insert(id, Entry::new(m));
        }
        db
    }

    /// Insert an in-memory mesh under `id`. An existing id is an error.
    pub fn insert(&mut self, id: &str, mesh: Mesh) -> Result<()> {
        if self.entries.contains_key(id) {
            return Err(Error::invalid(
                "mesh id",
                format!("{id:?} already in the database"),
            ));
        }
        self.failed.remove(id);
        self.entries
            .insert(id.to_string(), Entry::new(Arc::new(mesh)));
        Ok(())
    }

    /// Load the OBJ at `path` under `id`. Loading the same id from the same
    /// path again is a no-op (the cached mesh is kept); a different path for
    /// an existing id is an error.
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

    fn entry(&self, id: &str) -> std::result::Result<&Entry, Arc<Error>> {
        if let Some(e) = self.entries.get(id) {
            return Ok(e);
        }
        Err(self.failed.get(id).cloned().unwrap_or_else(|| {
            Arc::new(Error::Missing {
                what: format!("mesh {id:?} in the mesh database"),
            })
        }))
    }

    /// The mesh `id`, or why it is unavailable (its load error, or
    /// [`Error::Missing`]), shared.
    pub fn get_mesh(&self, id: &str) -> std::result::Result<Arc<Mesh>, Arc<Error>> {
        self.entry(id).map(|e| e.mesh.clone())
    }

    /// The shared renderer of mesh `id` (built on first use, once), or why
    /// it is unavailable, shared.
    pub fn get_renderer(&self, id: &str) -> std::result::Result<Arc<Renderer>, Arc<Error>> {
        let e = self.entry(id)?;
        e.renderer
            .get_or_init(|| {
                Renderer::new(e.mesh.clone())
                    .map(Arc::new)
                    .map_err(Arc::new)
            })
            .clone()
    }

    /// The shared renderer of mesh `id` ([`Error::Missing`] if absent; a
    /// failed load or build as [`Error::Invalid`] naming the mesh).
    pub fn renderer(&self, id: &str) -> Result<Arc<Renderer>> {
        self.get_renderer(id).map_err(|e| owned(id, &e))
    }

    /// The mesh `id` ([`Error::Missing`] if absent).
    pub fn mesh(&self, id: &str) -> Result<Arc<Mesh>> {
        self.get_mesh(id).map_err(|e| owned(id, &e))
    }

    /// Ids in the database (loaded ones), sorted.
    pub fn ids(&self) -> Vec<String> {
        let mut v: Vec<String> = self.entries.keys().cloned().collect();
        v.sort();
        v
    }
}

/// An owned error from a shared one: `Missing` stays `Missing`, anything
/// else becomes `Invalid` naming the mesh (the shared value is kept for the
/// per-image failures).
fn owned(id: &str, e: &Error) -> Error {
    match e {
        Error::Missing { what } => Error::Missing { what: what.clone() },
        other => Error::invalid(format!("mesh {id:?}"), other.to_string()),
    }
}
