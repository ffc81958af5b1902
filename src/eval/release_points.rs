//! The mesh points the released evaluation averages its errors over (SPEC
//! 7, release scoring): `MeshDataBase.from_urdf_ds(urdf_ds).batched()` of
//! the evaluated class, i.e. every mesh of the class's database read with
//! the trimesh 3.5.16 rules ([`crate::io::release_obj`],
//! docs/release_points.md), padded to the largest mesh of the database with
//! one shared `RandomState(0)` (seeded random duplicates), and cast to
//! float32; `mesh_db.select(labels_gt).points` is then the padded array of
//! the GT mesh.
//!
//! The database of a class (the released urdf dataset of the evaluated
//! class, in this order):
//!
//! - Pix3D layout ([`MeshLocator::Pix3d`]): every folder of
//!   `ROOT/model/<class>/` (the released `pix3d_to_urdf.py` makes one urdf
//!   model per folder), labelled `<folder>_<CLASS>` like the released code,
//!   each read from its `model.obj` (a folder without one: its first `.obj`
//!   file by name; a folder without any is not a model), ordered by label.
//!   The released code lists the folders in the file system's order
//!   (`Path.iterdir`), which depends on the machine; the sorted order is
//!   the one this crate fixes.
//! - A mesh folder ([`MeshLocator::Dir`], the cars datasets): every
//!   `<id>.obj` and `<id>/model.obj` of the folder, one database for all
//!   classes (the released cars database), ordered by id.
//!
//! - Named explicitly (`eval --mesh-db DIR|LIST`,
//!   [`ReleasePoints::for_database`]): one database for every image, in
//!   the folder's sorted or the list's order, as `run --mesh-db` takes it.
//!
//! A class whose database has a mesh that cannot be read fails for all its
//! images (the released code stops there), with that mesh's error.

use std::collections::{BTreeMap, HashMap};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use crate::base::geometry::Vec3;
use crate::base::nprandom::{gather_points, release_padding_ids};
use crate::eval::datasets::Sample;
use crate::{Error, Result};

/// Where a sample's mesh file is.
#[derive(Debug, Clone, PartialEq)]
pub enum MeshLocator {
    /// Pix3D layout under the dataset root:
    /// `root/model/<category>/<name>/model.obj`, `name` = the mesh id
    /// without its `_<CATEGORY>` suffix.
    Pix3d,
    /// A directory holding `<mesh_id>.obj` or `<mesh_id>/model.obj`.
    Dir(PathBuf),
}

impl MeshLocator {
    /// The mesh file of `sample` in a dataset rooted at `root`.
    pub fn path(&self, root: &Path, sample: &Sample) -> PathBuf {
        match self {
            MeshLocator::Pix3d => {
                let suffix = format!("_{}", sample.category.to_ascii_uppercase());
                let name = sample
                    .mesh_id
                    .strip_suffix(&suffix)
                    .unwrap_or(&sample.mesh_id);
                root.join("model")
                    .join(&sample.category)
                    .join(name)
                    .join("model.obj")
            }
            MeshLocator::Dir(d) => {
                let flat = d.join(format!("{}.obj", sample.mesh_id));
                if flat.exists() {
                    flat
                } else {
                    d.join(&sample.mesh_id).join("model.obj")
                }
            }
        }
    }
}

/// One mesh database: the meshes' labels and OBJ files, in database order.
#[derive(Debug, Clone, PartialEq)]
pub struct ReleaseDatabase {
    /// Database name (the class, or the mesh folder).
    pub name: String,
    /// `(label, OBJ file)` in database order.
    pub meshes: Vec<(String, PathBuf)>,
}

/// A mesh's padded points, or why they are unavailable (shared).
pub type Padded = std::result::Result<Arc<Vec<Vec3<f64>>>, Arc<Error>>;

/// A database, or the mesh ids it fails and why.
type Listed = std::result::Result<ReleaseDatabase, (Vec<String>, Arc<Error>)>;

/// The padded points of every mesh of the databases the samples use.
#[derive(Debug, Default)]
pub struct ReleasePoints {
    padded: HashMap<String, Padded>,
    databases: Vec<ReleaseDatabase>,
}

/// The `.obj` files of folder `d` sorted by name.
fn obj_files(d: &Path) -> Result<Vec<PathBuf>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).map_err(|e| Error::io(d, e))? {
        let p = e.map_err(|e| Error::io(d, e))?.path();
        if p.is_file() && p.extension().is_some_and(|x| x == "obj") {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

/// The subfolders of `d` (sorted by name).
fn subdirs(d: &Path) -> Result<Vec<PathBuf>> {
    let mut v = Vec::new();
    for e in std::fs::read_dir(d).map_err(|e| Error::io(d, e))? {
        let p = e.map_err(|e| Error::io(d, e))?.path();
        if p.is_dir() {
            v.push(p);
        }
    }
    v.sort();
    Ok(v)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default()
}

/// The database of Pix3D class `class` under `root` (see the module
/// documentation).
pub fn pix3d_database(root: &Path, class: &str) -> Result<ReleaseDatabase> {
    let dir = root.join("model").join(class);
    let mut meshes = Vec::new();
    for d in subdirs(&dir)? {
        let model = d.join("model.obj");
        let obj = if model.is_file() {
            Some(model)
        } else {
            obj_files(&d)?.into_iter().next()
        };
        if let Some(obj) = obj {
            meshes.push((
                format!("{}_{}", file_name(&d), class.to_ascii_uppercase()),
                obj,
            ));
        }
    }
    meshes.sort_by(|a, b| a.0.cmp(&b.0));
    Ok(ReleaseDatabase {
        name: class.to_string(),
        meshes,
    })
}

/// The database of a mesh folder: every `<id>.obj` and `<id>/model.obj`,
/// ordered by id (an id present both ways takes `<id>.obj`, as
/// [`MeshLocator::Dir`] does).
pub fn folder_database(dir: &Path) -> Result<ReleaseDatabase> {
    let mut by_id: BTreeMap<String, PathBuf> = BTreeMap::new();
    for d in subdirs(dir)? {
        let m = d.join("model.obj");
        if m.is_file() {
            by_id.insert(file_name(&d), m);
        }
    }
    for f in obj_files(dir)? {
        let id = f
            .file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default();
        by_id.insert(id, f);
    }
    Ok(ReleaseDatabase {
        name: dir.display().to_string(),
        meshes: by_id.into_iter().collect(),
    })
}

impl ReleasePoints {
    /// The databases of the classes of `samples` (Pix3D layout: one per
    /// class, in order of first appearance; a mesh folder: one), read and
    /// padded. A database that cannot be listed or read is recorded as the
    /// failure of its meshes (and of the samples' meshes it lacks).
    pub fn for_samples(root: &Path, samples: &[Sample], locator: &MeshLocator) -> ReleasePoints {
        let mut dbs: Vec<Listed> = Vec::new();
        match locator {
            MeshLocator::Pix3d => {
                let mut classes: Vec<&str> = Vec::new();
                for s in samples {
                    if !classes.contains(&s.category.as_str()) {
                        classes.push(&s.category);
                    }
                }
                for c in classes {
                    dbs.push(pix3d_database(root, c).map_err(|e| {
                        let ids = samples
                            .iter()
                            .filter(|s| s.category == c)
                            .map(|s| s.mesh_id.clone())
                            .collect();
                        (ids, Arc::new(e))
                    }));
                }
            }
            MeshLocator::Dir(d) => dbs.push(folder_database(d).map_err(|e| {
                let ids = samples.iter().map(|s| s.mesh_id.clone()).collect();
                (ids, Arc::new(e))
            })),
        }
        let mut out = ReleasePoints::default();
        for db in dbs {
            match db {
                Ok(db) => {
                    out.insert_database(&db);
                    out.databases.push(db);
                }
                Err((ids, e)) => {
                    for id in ids {
                        out.padded.insert(id, Err(e.clone()));
                    }
                }
            }
        }
        out
    }

    /// One database named explicitly (`eval --mesh-db`, the OBJ files of
    /// [`crate::pipeline::mesh_database`] in that order) for every sample:
    /// each mesh of the database is padded as `batched()` pads it, and a
    /// sample's mesh (its `locator` path under `root`) is found in it by
    /// file (the same file under another spelling counts). A database entry
    /// no sample uses is labelled by its path; a sample whose mesh is not in
    /// the database fails with an error naming both.
    pub fn for_database(
        root: &Path,
        samples: &[Sample],
        locator: &MeshLocator,
        name: &str,
        paths: &[PathBuf],
    ) -> ReleasePoints {
        let key = |p: &Path| p.canonicalize().unwrap_or_else(|_| p.to_path_buf());
        let mut entry_of: HashMap<PathBuf, usize> = HashMap::new();
        for (i, p) in paths.iter().enumerate() {
            entry_of.entry(key(p)).or_insert(i);
        }
        // Each distinct sample mesh id: its database entry, or none.
        let mut ids_of: Vec<Vec<String>> = vec![Vec::new(); paths.len()];
        let mut missing: Vec<(String, PathBuf)> = Vec::new();
        let mut seen: HashMap<&str, ()> = HashMap::new();
        for s in samples {
            if seen.insert(s.mesh_id.as_str(), ()).is_some() {
                continue;
            }
            let p = locator.path(root, s);
            match entry_of.get(&key(&p)) {
                Some(&i) => ids_of[i].push(s.mesh_id.clone()),
                None => missing.push((s.mesh_id.clone(), p)),
            }
        }
        let db = ReleaseDatabase {
            name: name.to_string(),
            meshes: paths
                .iter()
                .zip(&ids_of)
                .map(|(p, ids)| {
                    let label = ids
                        .first()
                        .cloned()
                        .unwrap_or_else(|| p.display().to_string());
                    (label, p.clone())
                })
                .collect(),
        };
        let mut out = ReleasePoints::default();
        out.insert_database(&db);
        // Further ids of the same file share its points.
        for ((label, _), ids) in db.meshes.iter().zip(&ids_of) {
            let padded = out.padded(label);
            for id in ids.iter().skip(1) {
                out.padded.insert(id.clone(), padded.clone());
            }
        }
        for (id, p) in missing {
            out.padded.insert(
                id.clone(),
                Err(Arc::new(Error::invalid(
                    "--mesh-db",
                    format!(
                        "the mesh database {name} does not contain mesh {id} ({})",
                        p.display()
                    ),
                ))),
            );
        }
        out.databases.push(db);
        out
    }

    /// Read and pad the meshes of `db` (in parallel over meshes) and record
    /// their padded points, or the database's failure for each of them.
    fn insert_database(&mut self, db: &ReleaseDatabase) {
        let limits = crate::base::limits::Limits::global();
        let check = crate::base::limits::Limits::check(
            format!("release mesh database {}: meshes", db.name),
            limits.max_dataset_samples,
            db.meshes.len() as u64,
        );
        let loaded: Result<Vec<Vec<Vec3<f64>>>> = check.and_then(|()| {
            db.meshes
                .par_iter()
                .map(|(label, p)| {
                    crate::io::release_obj::load_release_vertices(p).map_err(|e| {
                        Error::invalid(
                            format!("release mesh database {}", db.name),
                            format!("mesh {label} ({}): {e}", p.display()),
                        )
                    })
                })
                .collect()
        });
        let padded = loaded.and_then(|verts| {
            for (v, (label, _)) in verts.iter().zip(&db.meshes) {
                crate::base::geometry::check_points(&format!("release mesh {label}"), v)?;
                if v.is_empty() {
                    return Err(Error::invalid(
                        format!("release mesh {label}"),
                        "has no vertices",
                    ));
                }
            }
            let sizes: Vec<usize> = verts.iter().map(Vec::len).collect();
            let pads = release_padding_ids(&sizes)?;
            verts
                .iter()
                .zip(&pads)
                .map(|(v, ids)| gather_points(v, ids).map(Arc::new))
                .collect::<Result<Vec<_>>>()
        });
        match padded {
            Ok(p) => {
                for ((label, _), pts) in db.meshes.iter().zip(p) {
                    self.padded.insert(label.clone(), Ok(pts));
                }
            }
            Err(e) => {
                let e = Arc::new(e);
                for (label, _) in &db.meshes {
                    self.padded.insert(label.clone(), Err(e.clone()));
                }
            }
        }
    }

    /// The padded float64 points of mesh `id` (its trimesh vertices, then
    /// its padding duplicates), or why they are unavailable.
    pub fn padded(&self, id: &str) -> Padded {
        self.padded.get(id).cloned().unwrap_or_else(|| {
            Err(Arc::new(Error::Missing {
                what: format!("mesh {id:?} in the release mesh database of its class"),
            }))
        })
    }

    /// The points the released evaluation scores mesh `id` with: the padded
    /// points cast to float32 (`batched().float()`), widened exactly.
    pub fn metric_points(&self, id: &str) -> std::result::Result<Vec<Vec3<f64>>, Arc<Error>> {
        Ok(self
            .padded(id)?
            .iter()
            .map(|p| p.map(|v| v as f32 as f64))
            .collect())
    }

    /// The databases read, in order.
    pub fn databases(&self) -> &[ReleaseDatabase] {
        &self.databases
    }
}
