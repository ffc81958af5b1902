//! The mesh points of a run (docs/spec.md 2): the points the
//! initialisation uses and the points the crop boxes project, chosen by two
//! switches of the configuration:
//!
//! - [`MeshPointsSource`]: the loaded mesh's vertex list (tobj order), or
//!   the vertex array the released `MeshDataBase` builds with trimesh
//!   3.5.16 ([`crate::io::release_obj`], docs/release_points.md), padded
//!   to the largest mesh of the database with one shared `RandomState(0)`
//!   (`batched()`).
//! - [`CropPoints`]: all points, or `sample_points(n, deterministic=True)`
//!   (`RandomState(0).choice(N, n, replace=False)` of the padded points).
//!
//! The initialisation takes every (padded) point, as the released
//! evaluation runner does (`mesh_db.select(labels).points`). Points can
//! also come from a file ([`MeshPoints::from_file`]), so that a port with
//! another loader can be compared stage by stage; every dump records the
//! points it used (`points/init`, `points/crop`).

use std::path::{Path, PathBuf};

use crate::base::config::{Config, CropPoints, MeshPointsSource};
use crate::base::geometry::Vec3;
use crate::base::nprandom::{
    gather_points, release_choice_ids, release_padding_ids, release_point_subset,
};
use crate::dump::names::Name;
use crate::dump::Dump;
use crate::io::mesh::Mesh;
use crate::io::safetensors::{Data, NamedTensor};
use crate::{Error, Real, Result};

/// The points of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshPoints<T> {
    /// Points of the initialisation (docs/spec.md 4.1), `N x 3`.
    pub init: Vec<Vec3<T>>,
    /// Points of the crop boxes (docs/spec.md 4.2), `M x 3`.
    pub crop: Vec<Vec3<T>>,
}

fn cast<T: Real>(v: &[Vec3<f64>]) -> Vec<Vec3<T>> {
    v.iter().map(|p| p.map(T::from_f64)).collect()
}

fn check_nonempty(what: &str, v: &[Vec3<f64>]) -> Result<()> {
    if v.is_empty() {
        return Err(Error::invalid(what.to_string(), "has no vertices"));
    }
    crate::base::geometry::check_points(what, v)
}

impl<T: Real> MeshPoints<T> {
    /// From a vertex list taken as is (the [`MeshPointsSource::MeshVertices`]
    /// rule): init = every vertex; crop = all of them or the release subset
    /// (`n_pad = N`, `k = min(N, n)`: a mesh under `n` vertices uses all).
    pub fn from_vertices(config: &Config, verts: &[Vec3<f64>]) -> Result<Self> {
        check_nonempty("mesh", verts)?;
        let init: Vec<Vec3<T>> = cast(verts);
        let crop = match config.crop_points {
            CropPoints::All => init.clone(),
            CropPoints::Subset(k) => {
                let n = init.len();
                release_point_subset(&init, n, n.min(k))?
            }
        };
        Ok(MeshPoints { init, crop })
    }

    /// The released `MeshDataBase` rule for the mesh at `index` of a
    /// database of vertex arrays (database order): every mesh padded to
    /// the largest with one shared `RandomState(0)`, then
    /// `sample_points(n)` for the crop. A database whose largest mesh has
    /// fewer than `n` points is the release's assertion, reported as an
    /// error that names the counts.
    pub fn release_database(
        config: &Config,
        database: &[Vec<Vec3<f64>>],
        index: usize,
    ) -> Result<Self> {
        for (i, v) in database.iter().enumerate() {
            check_nonempty(&format!("mesh database entry {i}"), v)?;
        }
        let sizes: Vec<usize> = database.iter().map(Vec::len).collect();
        let pads = release_padding_ids(&sizes)?;
        let verts = database.get(index).ok_or_else(|| {
            Error::invalid(
                "mesh database index",
                format!("{index} of {}", database.len()),
            )
        })?;
        let padded = gather_points(verts, &pads[index])?;
        Self::from_padded(config, &padded)
    }

    /// The released rule on one mesh's points already padded to its
    /// database's largest mesh (`mesh_db.select(labels).points`): init =
    /// all of them, crop = `sample_points(n)` of them (the release's
    /// assertion when there are fewer than `n`).
    pub fn from_padded(config: &Config, padded: &[Vec3<f64>]) -> Result<Self> {
        check_nonempty("padded mesh points", padded)?;
        let n_max = padded.len();
        let crop = match config.crop_points {
            CropPoints::All => padded.to_vec(),
            CropPoints::Subset(k) => {
                if k > n_max {
                    return Err(Error::invalid(
                        "release mesh points",
                        format!(
                            "sample_points({k}) needs at least {k} points but the largest mesh of the \
                             database has {n_max} (trimesh 3.5.16 vertices): the released code stops \
                             here (`assert n_points <= N`); name more meshes with --mesh-db, or use \
                             --mesh-points mesh-vertices"
                        ),
                    ));
                }
                gather_points(padded, &release_choice_ids(n_max, k)?)?
            }
        };
        Ok(MeshPoints {
            init: cast(padded),
            crop: cast(&crop),
        })
    }

    /// The points of a run over `mesh` loaded from `obj` (when known), in a
    /// database of the OBJ files `database` (empty: the mesh alone; else it
    /// must list `obj`).
    pub fn for_run(
        config: &Config,
        mesh: &Mesh,
        obj: Option<&Path>,
        database: &[PathBuf],
    ) -> Result<Self> {
        match config.mesh_points {
            MeshPointsSource::MeshVertices => Self::from_vertices(config, mesh.vertices()),
            MeshPointsSource::ReleaseTrimesh => {
                let obj = obj.ok_or_else(|| {
                    Error::invalid(
                        "mesh points",
                        "release-trimesh points are read from the OBJ file, and this mesh has none \
                         (use mesh-vertices points, or give the points)",
                    )
                })?;
                let (paths, index) = if database.is_empty() {
                    (vec![obj.to_path_buf()], 0)
                } else {
                    let i = database
                        .iter()
                        .position(|p| p == obj || crate::io::fs::same_file(p, obj))
                        .ok_or_else(|| {
                            Error::invalid(
                                "--mesh-db",
                                format!(
                                    "the database does not contain the run's mesh {}",
                                    obj.display()
                                ),
                            )
                        })?;
                    (database.to_vec(), i)
                };
                let db = paths
                    .iter()
                    .map(|p| crate::io::release_obj::load_release_vertices(p))
                    .collect::<Result<Vec<_>>>()?;
                Self::release_database(config, &db, index)
            }
        }
    }

    /// Points from a file: safetensors with `points/init` and `points/crop`
    /// (what every dump records, so a dump can be given), or one `N x 3`
    /// array (`.npy`, or a safetensors file holding a single tensor) used
    /// for both. Values must be finite; counts are bounded by
    /// `max_triangles`.
    pub fn from_file(path: &Path) -> Result<Self> {
        let limits = crate::base::limits::Limits::global();
        let bytes = crate::io::fs::read_file_bounded_by(path, limits.max_file_bytes)?;
        let origin = path.display().to_string();
        let tensors = if bytes.starts_with(b"\x93NUMPY") {
            let (shape, data) = crate::io::npy::parse_f64(&bytes, &origin)?;
            vec![NamedTensor {
                name: "points".into(),
                shape,
                data: Data::F64(data),
            }]
        } else {
            crate::io::safetensors::parse(&bytes, &origin, limits)?.tensors
        };
        Self::from_tensors(&tensors, &origin)
    }

    /// The points a dump records (`points/init`, `points/crop`), `None`
    /// for a dump without them; `origin` names the dump in errors.
    pub fn from_dump(dump: &Dump, origin: &str) -> Result<Option<Self>> {
        if dump.get(&Name::CropPoints.to_string()).is_none() {
            return Ok(None);
        }
        Self::from_tensors(dump.tensors(), origin).map(Some)
    }

    /// [`MeshPoints::from_file`] on tensors already read.
    fn from_tensors(tensors: &[NamedTensor], origin: &str) -> Result<Self> {
        let limits = crate::base::limits::Limits::global();
        let to_points = |t: &NamedTensor| -> Result<Vec<Vec3<f64>>> {
            let name = &t.name;
            if !matches!(t.data, Data::F32(_) | Data::F64(_)) {
                return Err(Error::format(
                    origin,
                    format!(
                        "tensor {name}: dtype {} (points are F32 or F64)",
                        t.data.dtype_name()
                    ),
                ));
            }
            let shape = &t.shape;
            if shape.len() != 2 || shape[1] != 3 || shape[0] == 0 {
                return Err(Error::shape(
                    format!("{origin}: {name}"),
                    "N x 3 with N >= 1",
                    format!("{shape:?}"),
                ));
            }
            crate::base::limits::Limits::check(
                format!("{origin}: points in {name}"),
                limits.max_triangles,
                shape[0] as u64,
            )?;
            let v = t.data.to_f64();
            let pts: Vec<Vec3<f64>> = v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
            crate::base::geometry::check_points(&format!("{origin}: {name}"), &pts)?;
            Ok(pts)
        };
        let find = |n: Name| tensors.iter().find(|t| t.name == n.to_string());
        let (init, crop) = match (find(Name::InitPoints), find(Name::CropPoints)) {
            (Some(i), Some(c)) => (to_points(i)?, to_points(c)?),
            _ if tensors.len() == 1 => {
                let p = to_points(&tensors[0])?;
                (p.clone(), p)
            }
            _ => {
                return Err(Error::format(
                    origin,
                    "expected tensors points/init and points/crop (as a dump records them), or a single N x 3 array",
                ))
            }
        };
        Ok(MeshPoints {
            init: cast(&init),
            crop: cast(&crop),
        })
    }
}

/// The OBJ files of a mesh database for [`MeshPoints::for_run`] (`--mesh-db`):
/// a folder's `.obj` files (recursively, sorted by path) or a list file's
/// lines (relative to the list's folder; blank lines and `#` comments
/// skipped). Empty is an error; the count is bounded by
/// `max_dataset_samples`.
pub fn mesh_database(path: &Path) -> Result<Vec<PathBuf>> {
    let mut out = Vec::new();
    if path.is_dir() {
        fn walk(d: &Path, out: &mut Vec<PathBuf>) -> Result<()> {
            for e in std::fs::read_dir(d).map_err(|e| Error::io(d, e))? {
                let p = e.map_err(|e| Error::io(d, e))?.path();
                if p.is_dir() {
                    walk(&p, out)?;
                } else if p.extension().is_some_and(|x| x.eq_ignore_ascii_case("obj")) {
                    out.push(p);
                }
            }
            Ok(())
        }
        walk(path, &mut out)?;
        out.sort();
    } else {
        let text = crate::io::fs::read_json_text(path)?;
        let base = path.parent().map(Path::to_path_buf).unwrap_or_default();
        out = text
            .lines()
            .map(str::trim)
            .filter(|l| !l.is_empty() && !l.starts_with('#'))
            .map(|l| base.join(l))
            .collect();
    }
    if out.is_empty() {
        return Err(Error::invalid(
            "--mesh-db",
            format!("{}: no OBJ files", path.display()),
        ));
    }
    let max = crate::base::limits::Limits::global().max_dataset_samples;
    crate::base::limits::Limits::check(
        format!("--mesh-db {}: meshes", path.display()),
        max,
        out.len() as u64,
    )?;
    Ok(out)
}
