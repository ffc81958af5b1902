//! Meshes: OBJ + MTL + textures, loaded with `tobj` (SPEC 2 "Mesh": triangulate,
//! single index, triangle id = file order after triangulation) and a mesh
//! database that loads each mesh once and caches its renderer (its BVH),
//! SPEC 4.4.
//!
//! Positions and UVs are parsed by `tobj` as `f32` and widened exactly to
//! `f64`; every later stage works on these `f64` values.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use crate::base::limits::Limits;
use crate::io::fs::read_file_bounded_by;
use crate::io::picture::Picture;
use crate::{Error, Result};

/// A material: diffuse colour `Kd` and/or diffuse texture `map_Kd`.
#[derive(Debug, Clone, PartialEq)]
pub struct Material {
    /// Material name (from the MTL file).
    pub name: String,
    /// `Kd`, linear RGB in [0, 1] (not clamped here; shading clamps).
    pub kd: Option<[f64; 3]>,
    /// Decoded `map_Kd` texture (texels used as `u8 / 255`, no sRGB
    /// conversion).
    pub texture: Option<Arc<Picture>>,
}

/// A triangle mesh in object space (metres).
#[derive(Debug, Clone, PartialEq)]
pub struct Mesh {
    /// Vertex positions.
    pub positions: Vec<[f64; 3]>,
    /// Per-vertex texture coordinates (OBJ convention, v up); empty if none.
    pub uvs: Vec<[f64; 2]>,
    /// Vertex indices per triangle; the index in this list is the triangle id.
    pub triangles: Vec<[u32; 3]>,
    /// Material index per triangle (`None`: no material, rendered white).
    pub triangle_material: Vec<Option<u32>>,
    /// Materials referenced by `triangle_material`.
    pub materials: Vec<Material>,
}

/// Options and resource limits for [`Mesh::load_obj`].
#[derive(Debug, Clone, PartialEq)]
pub struct LoadOptions {
    /// Materials as real loaders (PyBullet, trimesh) handle them, the
    /// default (`false`): a missing MTL file leaves its materials undefined
    /// (their triangles render white, SPEC 4.4) and a missing or
    /// undecodable `map_Kd` texture falls back to the material's `Kd` (else
    /// white), each with one warning on stderr naming the file
    /// ([`warn_material_once`]). `true` (`--strict-materials`) makes either
    /// an [`Error::Material`] naming the file. Resource limits are errors
    /// either way.
    pub strict_materials: bool,
    /// Largest accepted triangle count (after triangulation).
    pub max_triangles: usize,
    /// Largest accepted texture size, in texels (checked before decoding).
    pub max_texture_pixels: u64,
}

impl Default for LoadOptions {
    /// Lenient materials (warnings, not errors); triangle and texel limits
    /// from [`Limits::global`] (defaults 20 M triangles, 64 M texels).
    fn default() -> Self {
        let l = Limits::global();
        LoadOptions {
            strict_materials: false,
            max_triangles: usize::try_from(l.max_triangles).unwrap_or(usize::MAX),
            max_texture_pixels: l.max_texture_pixels,
        }
    }
}

impl LoadOptions {
    /// The defaults with `strict_materials` set as given.
    pub fn with_strict_materials(strict: bool) -> Self {
        LoadOptions {
            strict_materials: strict,
            ..LoadOptions::default()
        }
    }
}

/// The key under which a material warning is printed once: the file as
/// the file system resolves it (a missing file: its resolved folder and its
/// name), so that `a/../b/x.mtl` and `b/x.mtl` are one file.
fn warning_key(p: &Path) -> PathBuf {
    if let Ok(c) = std::fs::canonicalize(p) {
        return c;
    }
    match (p.parent(), p.file_name()) {
        (Some(d), Some(n)) => {
            let d = if d.as_os_str().is_empty() {
                Path::new(".")
            } else {
                d
            };
            std::fs::canonicalize(d)
                .map(|d| d.join(n))
                .unwrap_or_else(|_| p.to_path_buf())
        }
        _ => p.to_path_buf(),
    }
}

/// Print `message` as a warning on stderr unless a warning about the same
/// mesh (`mesh`) and material file (`file`) was already printed by this
/// process: a mesh loaded twice (`synth` samples then renders; `run` renders
/// it and reads its `--mesh-db` points) warns once per missing file.
pub fn warn_material_once(mesh: &Path, file: &Path, message: &str) {
    use std::collections::HashSet;
    use std::sync::{Mutex, OnceLock};
    /// Bounded so that a long fuzzing session cannot grow it without end.
    const MAX_KEYS: usize = 65_536;
    static SEEN: OnceLock<Mutex<HashSet<(PathBuf, PathBuf)>>> = OnceLock::new();
    let key = (warning_key(mesh), warning_key(file));
    let first = {
        let mut seen = SEEN
            .get_or_init(|| Mutex::new(HashSet::new()))
            .lock()
            .unwrap_or_else(|e| e.into_inner());
        if seen.contains(&key) {
            false
        } else {
            if seen.len() < MAX_KEYS {
                seen.insert(key);
            }
            true
        }
    };
    if first {
        eprintln!("warning: {message}");
    }
}

/// A missing MTL file named by `mesh`: one warning (lenient) or an
/// [`Error::Material`] (strict).
fn missing_mtl(mesh: &str, mtl: &Path, source: &std::io::Error, strict: bool) -> Result<()> {
    if strict {
        return Err(Error::Material {
            mesh: mesh.to_string(),
            file: mtl.to_path_buf(),
            detail: format!("MTL file {} not found ({source})", mtl.display()),
        });
    }
    warn_material_once(
        Path::new(mesh),
        mtl,
        &format!(
            "{mesh}: MTL file {} not found ({source}); its materials render with the default \
             colour (white)",
            mtl.display()
        ),
    );
    Ok(())
}

impl Mesh {
    /// Load an OBJ file (and its MTL files, resolved relative to the OBJ's
    /// directory, and their `map_Kd` textures, resolved relative to the
    /// directory of the MTL file that names them) with `tobj` (triangulate,
    /// single index).
    ///
    /// Errors: unreadable or malformed OBJ/MTL ([`Error::Format`] naming the
    /// file), a missing MTL file or unusable texture when
    /// `opts.strict_materials` ([`Error::Material`]), NaN or
    /// infinite coordinates, out-of-range indices, no triangles, limits
    /// (file sizes are bounded by [`Limits::global`]).
    pub fn load_obj(path: &Path, opts: &LoadOptions) -> Result<Mesh> {
        let name = path.display().to_string();
        if !path.is_file() {
            return Err(Error::io(
                path,
                std::io::Error::new(std::io::ErrorKind::NotFound, "OBJ file not found"),
            ));
        }
        let max_bytes = Limits::global().max_file_bytes;
        let obj = read_file_bounded_by(path, max_bytes)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let read_mtl = |p: &Path| read_file_bounded_by(&dir.join(p), max_bytes);
        let read_tex = |t: &Path| load_texture(&dir.join(t), opts.max_texture_pixels);
        Self::load_obj_with(&obj, &name, &dir, opts, &read_mtl, &read_tex)
    }

    /// The material policy of [`Mesh::load_obj`] for an OBJ whose geometry
    /// is read elsewhere (the `--mesh-db` meshes of `run`, whose points come
    /// from [`crate::io::release_obj`]): its MTL files and `map_Kd` textures
    /// are looked up (textures are not decoded: their colours are not used),
    /// and a missing one is one warning naming it, or an [`Error::Material`]
    /// under `opts.strict_materials`. Other errors as [`Mesh::load_obj`].
    pub fn check_materials(path: &Path, opts: &LoadOptions) -> Result<()> {
        let name = path.display().to_string();
        let max_bytes = Limits::global().max_file_bytes;
        let obj = read_file_bounded_by(path, max_bytes)?;
        let dir = path.parent().map(Path::to_path_buf).unwrap_or_default();
        let read_mtl = |p: &Path| read_file_bounded_by(&dir.join(p), max_bytes);
        let (_, mats, mtl_dirs) = Self::parse_obj(&obj, &name, opts, &read_mtl)?;
        let read_tex = |t: &Path| -> Result<Picture> {
            let full = dir.join(t);
            if full.is_file() {
                // Present: a placeholder, never used.
                Picture::new(1, 1, vec![0; 3])
            } else {
                Err(Error::io(
                    full,
                    std::io::Error::new(std::io::ErrorKind::NotFound, "texture not found"),
                ))
            }
        };
        Self::load_materials(&mats, &mtl_dirs, &name, &dir, opts, &read_tex).map(|_| ())
    }

    /// [`Mesh::load_obj`] from bytes in memory (the fuzzing entry point):
    /// `mtls` maps `mtllib` names to MTL bytes and `textures` maps `map_Kd`
    /// paths to encoded PNG/JPEG bytes (the `map_Kd` name joined to the
    /// folder of its `mtllib` name, as [`Mesh::load_obj`] resolves it; for an
    /// MTL beside the OBJ simply the `map_Kd` name); a name not listed is a
    /// missing file. `source` names the OBJ in errors.
    pub fn load_obj_from_bytes(
        obj: &[u8],
        mtls: &[(&str, &[u8])],
        textures: &[(&str, &[u8])],
        opts: &LoadOptions,
        source: &str,
    ) -> Result<Mesh> {
        let missing = |what: &str| {
            std::io::Error::new(std::io::ErrorKind::NotFound, format!("{what} not provided"))
        };
        let read_mtl = |p: &Path| -> Result<Vec<u8>> {
            let key = p.to_string_lossy();
            mtls.iter()
                .find(|(n, _)| *n == key)
                .map(|(_, b)| b.to_vec())
                .ok_or_else(|| Error::io(p, missing("MTL file")))
        };
        let read_tex = |p: &Path| -> Result<Picture> {
            let t = p.to_string_lossy();
            let b = textures
                .iter()
                .find(|(n, _)| *n == t)
                .map(|(_, b)| *b)
                .ok_or_else(|| Error::io(p, missing("texture")))?;
            decode_texture(b, &t, opts.max_texture_pixels)
        };
        Self::load_obj_with(obj, source, Path::new(""), opts, &read_mtl, &read_tex)
    }

    /// The shared loader: `read_mtl` and `read_tex` resolve `mtllib` and
    /// `map_Kd` names (files or in-memory bytes) relative to `dir`, the
    /// OBJ's folder (named in warnings and errors).
    fn load_obj_with(
        obj: &[u8],
        name: &str,
        dir: &Path,
        opts: &LoadOptions,
        read_mtl: &dyn Fn(&Path) -> Result<Vec<u8>>,
        read_tex: &dyn Fn(&Path) -> Result<Picture>,
    ) -> Result<Mesh> {
        let (models, mats, mtl_dirs) = Self::parse_obj(obj, name, opts, read_mtl)?;
        let materials = Self::load_materials(&mats, &mtl_dirs, name, dir, opts, read_tex)?;
        let mut geo = Geometry {
            any_uv: models.iter().any(|m| !m.mesh.texcoords.is_empty()),
            ..Geometry::default()
        };
        for model in &models {
            geo.append(model, materials.len(), name, opts)?;
        }
        Mesh::from_parts(
            geo.positions,
            geo.uvs,
            geo.triangles,
            geo.triangle_material,
            materials,
        )
        .map_err(|e| Error::format(name, e.to_string()))
    }

    /// tobj's parse (triangulated, single index) with our MTL reader and
    /// its errors (a missing MTL file is a warning, or an error under
    /// `opts.strict_materials`); also the folder, relative to the
    /// OBJ's, of the MTL file each material came from.
    #[allow(clippy::type_complexity)]
    fn parse_obj(
        obj: &[u8],
        name: &str,
        opts: &LoadOptions,
        read_mtl: &dyn Fn(&Path) -> Result<Vec<u8>>,
    ) -> Result<(Vec<tobj::Model>, Vec<tobj::Material>, Vec<PathBuf>)> {
        let topts = tobj::LoadOptions {
            triangulate: true,
            single_index: true,
            ignore_points: true,
            ignore_lines: true,
        };
        // tobj's material loader can only answer a tobj error: keep ours.
        let mtl_error: std::cell::RefCell<Option<Error>> = std::cell::RefCell::new(None);
        // The folder of the MTL file each loaded material came from (tobj
        // appends every MTL's materials in `mtllib` order).
        let mtl_dirs: std::cell::RefCell<Vec<PathBuf>> = std::cell::RefCell::new(Vec::new());
        let loader = |p: &Path| -> tobj::MTLLoadResult {
            match read_mtl(p).and_then(|b| check_mtl(&b, p).map(|()| b)) {
                Ok(b) => {
                    let r = tobj::load_mtl_buf(&mut std::io::Cursor::new(b));
                    if let Ok((m, _)) = &r {
                        let folder = p.parent().map(Path::to_path_buf).unwrap_or_default();
                        mtl_dirs
                            .borrow_mut()
                            .extend(std::iter::repeat_n(folder, m.len()));
                    }
                    r
                }
                Err(Error::Io { path, source })
                    if source.kind() == std::io::ErrorKind::NotFound =>
                {
                    match missing_mtl(name, &path, &source, opts.strict_materials) {
                        Ok(()) => Ok((Vec::new(), Default::default())),
                        Err(e) => {
                            *mtl_error.borrow_mut() = Some(e);
                            Err(tobj::LoadError::OpenFileFailed)
                        }
                    }
                }
                Err(e) => {
                    *mtl_error.borrow_mut() = Some(e);
                    Err(tobj::LoadError::OpenFileFailed)
                }
            }
        };
        check_obj_indices(obj, name)?;
        let (models, mats) = tobj::load_obj_buf(&mut std::io::Cursor::new(obj), &topts, loader)
            .map_err(|e| Error::format(name, format!("cannot parse OBJ: {e}")))?;
        let mats = mats.map_err(|e| match mtl_error.borrow_mut().take() {
            Some(Error::Limit { what, limit, got }) => Error::Limit { what, limit, got },
            Some(m @ Error::Material { .. }) => m,
            Some(inner) => Error::format(
                name,
                format!("cannot load the MTL file(s) it references: {inner}"),
            ),
            None => Error::format(
                name,
                format!("cannot load the MTL file(s) it references: {e}"),
            ),
        })?;
        Ok((models, mats, mtl_dirs.into_inner()))
    }

    /// Our materials from tobj's: `Kd` and the `map_Kd` texture, resolved
    /// from the folder of the MTL file that names it (`mtl_dirs[i]`); an
    /// unusable one is a warning and `Kd` (else white), or under
    /// `opts.strict_materials` an [`Error::Material`]; limits are never
    /// waived.
    fn load_materials(
        mats: &[tobj::Material],
        mtl_dirs: &[PathBuf],
        name: &str,
        dir: &Path,
        opts: &LoadOptions,
        read_tex: &dyn Fn(&Path) -> Result<Picture>,
    ) -> Result<Vec<Material>> {
        let mut materials = Vec::with_capacity(mats.len());
        for (i, m) in mats.iter().enumerate() {
            let kd = m.diffuse.map(|c| c.map(|x| x as f64));
            let mut texture = None;
            if let Some(tex) = m
                .diffuse_texture
                .as_deref()
                .filter(|s| !s.trim().is_empty())
            {
                let rel = match mtl_dirs.get(i) {
                    Some(folder) => folder.join(tex.trim()),
                    None => PathBuf::from(tex.trim()),
                };
                match read_tex(&rel) {
                    Ok(t) => texture = Some(Arc::new(t)),
                    Err(e @ Error::Limit { .. }) => return Err(e),
                    Err(e) => {
                        let what = match &e {
                            Error::Io { source, .. }
                                if source.kind() == std::io::ErrorKind::NotFound =>
                            {
                                "not found".to_string()
                            }
                            other => format!("unusable ({other})"),
                        };
                        let file = dir.join(&rel);
                        if opts.strict_materials {
                            return Err(Error::Material {
                                mesh: name.to_string(),
                                detail: format!(
                                    "material {:?}: texture {} {what}",
                                    m.name,
                                    file.display()
                                ),
                                file,
                            });
                        }
                        let colour = match kd {
                            // Kd as the file gives it (f32, widened).
                            Some(c) => format!(
                                "its Kd ({}, {}, {})",
                                c[0] as f32, c[1] as f32, c[2] as f32
                            ),
                            None => "white (it has no Kd)".to_string(),
                        };
                        warn_material_once(
                            Path::new(name),
                            &file,
                            &format!(
                                "{name}: material {:?}: texture {} {what}; it renders with {colour}",
                                m.name,
                                file.display()
                            ),
                        );
                    }
                }
            }
            materials.push(Material {
                name: m.name.clone(),
                kd,
                texture,
            });
        }
        Ok(materials)
    }
}

/// The geometry of a mesh being assembled from tobj's models.
#[derive(Default)]
struct Geometry {
    /// Some model has UVs: every model gets one per vertex (zeros if none).
    any_uv: bool,
    positions: Vec<[f64; 3]>,
    uvs: Vec<[f64; 2]>,
    triangles: Vec<[u32; 3]>,
    triangle_material: Vec<Option<u32>>,
}

impl Geometry {
    /// Append one model (vertices, UVs, triangles with global indices),
    /// checking its counts, limits and indices.
    fn append(
        &mut self,
        model: &tobj::Model,
        n_materials: usize,
        name: &str,
        opts: &LoadOptions,
    ) -> Result<()> {
        let m = &model.mesh;
        if !m.positions.len().is_multiple_of(3) || !m.indices.len().is_multiple_of(3) {
            return Err(Error::format(name, "model with a partial vertex or face"));
        }
        let nv = m.positions.len() / 3;
        if !m.texcoords.is_empty() && m.texcoords.len() != 2 * nv {
            return Err(Error::format(
                name,
                format!("model {:?}: texcoords do not match vertices", model.name),
            ));
        }
        let base = self.positions.len();
        if (base + nv) > u32::MAX as usize {
            return Err(Error::Limit {
                what: format!("{name}: vertex count"),
                limit: u32::MAX as u64,
                got: (base + nv) as u64,
            });
        }
        let ntri = self.triangles.len() + m.indices.len() / 3;
        if ntri > opts.max_triangles {
            return Err(Error::Limit {
                what: format!("{name}: triangle count"),
                limit: opts.max_triangles as u64,
                got: ntri as u64,
            });
        }
        for p in m.positions.chunks_exact(3) {
            self.positions.push([p[0] as f64, p[1] as f64, p[2] as f64]);
        }
        if self.any_uv {
            if m.texcoords.is_empty() {
                self.uvs.extend(std::iter::repeat_n([0.0, 0.0], nv));
            } else {
                for t in m.texcoords.chunks_exact(2) {
                    self.uvs.push([t[0] as f64, t[1] as f64]);
                }
            }
        }
        let mat = match m.material_id {
            Some(id) if id < n_materials => Some(id as u32),
            Some(id) => {
                return Err(Error::format(
                    name,
                    format!("model {:?}: material index {id} out of range", model.name),
                ))
            }
            None => None,
        };
        for f in m.indices.chunks_exact(3) {
            let mut tri = [0u32; 3];
            for k in 0..3 {
                if f[k] as usize >= nv {
                    return Err(Error::format(
                        name,
                        format!("model {:?}: vertex index {} out of range", model.name, f[k]),
                    ));
                }
                tri[k] = (base + f[k] as usize) as u32;
            }
            self.triangles.push(tri);
            self.triangle_material.push(mat);
        }
        Ok(())
    }
}

impl Mesh {
    /// A validated mesh from its parts (for tests and synthetic meshes).
    ///
    /// Checks: at least one triangle, finite positions and UVs, `uvs` empty or
    /// one per vertex, vertex and material indices in range,
    /// `triangle_material.len() == triangles.len()`, finite `Kd`, well-formed
    /// textures.
    pub fn from_parts(
        positions: Vec<[f64; 3]>,
        uvs: Vec<[f64; 2]>,
        triangles: Vec<[u32; 3]>,
        triangle_material: Vec<Option<u32>>,
        materials: Vec<Material>,
    ) -> Result<Mesh> {
        let mesh = Mesh {
            positions,
            uvs,
            triangles,
            triangle_material,
            materials,
        };
        mesh.validate()?;
        Ok(mesh)
    }

    /// Check the invariants listed in [`Mesh::from_parts`] (the fields are
    /// public, so the renderer re-checks them).
    pub fn validate(&self) -> Result<()> {
        let Mesh {
            positions,
            uvs,
            triangles,
            triangle_material,
            materials,
        } = self;
        if triangles.is_empty() {
            return Err(Error::invalid("mesh", "no triangles (empty mesh)"));
        }
        for (i, p) in positions.iter().enumerate() {
            if !p.iter().all(|x| x.is_finite()) {
                return Err(Error::non_finite(format!("mesh vertex {i} position {p:?}")));
            }
        }
        if !uvs.is_empty() && uvs.len() != positions.len() {
            return Err(Error::shape(
                "mesh uvs",
                format!("{} (one per vertex) or 0", positions.len()),
                uvs.len().to_string(),
            ));
        }
        for (i, t) in uvs.iter().enumerate() {
            if !t.iter().all(|x| x.is_finite()) {
                return Err(Error::non_finite(format!("mesh vertex {i} uv {t:?}")));
            }
        }
        let nv = positions.len();
        for (i, tri) in triangles.iter().enumerate() {
            if let Some(&bad) = tri.iter().find(|&&v| v as usize >= nv) {
                return Err(Error::invalid(
                    "mesh triangle",
                    format!("triangle {i} references vertex {bad}, but there are {nv} vertices"),
                ));
            }
        }
        if triangle_material.len() != triangles.len() {
            return Err(Error::shape(
                "mesh triangle_material",
                triangles.len().to_string(),
                triangle_material.len().to_string(),
            ));
        }
        for (i, m) in triangle_material.iter().enumerate() {
            if let Some(m) = m {
                if *m as usize >= materials.len() {
                    return Err(Error::invalid(
                        "mesh triangle_material",
                        format!(
                            "triangle {i} uses material {m}, but there are {}",
                            materials.len()
                        ),
                    ));
                }
            }
        }
        for m in materials {
            if let Some(kd) = m.kd {
                if !kd.iter().all(|x| x.is_finite()) {
                    return Err(Error::non_finite(format!("Kd of material {:?}", m.name)));
                }
            }
            if let Some(t) = &m.texture {
                t.validate(&format!("texture of material {:?}", m.name))?;
            }
        }
        Ok(())
    }
    /// The vertex positions (the mesh points `P` of SPEC 2).
    pub fn vertices(&self) -> &[[f64; 3]] {
        &self.positions
    }
}

/// Reject face/line/point indices `tobj` 4.0.5 mishandles before it sees
/// them: an index of 0, beyond `2^32` in magnitude, or relative (negative)
/// past the first element parsed so far (tobj wraps or overflows on them;
/// found by the `obj` fuzz target, regressions in `fuzz/regressions/obj/`).
fn check_obj_indices(obj: &[u8], name: &str) -> Result<()> {
    let mut counts = [0i64; 3]; // v, vt, vn seen so far
    for (ln, line) in obj.split(|&b| b == b'\n').enumerate() {
        let line = String::from_utf8_lossy(line);
        let mut words = line.split_whitespace();
        match words.next() {
            Some("v") => counts[0] += 1,
            Some("vt") => counts[1] += 1,
            Some("vn") => counts[2] += 1,
            Some("f" | "l" | "p") => {
                for w in words {
                    for (k, field) in w.split('/').enumerate().take(3) {
                        if field.is_empty() {
                            continue;
                        }
                        let Ok(x) = field.parse::<i64>() else {
                            continue; // tobj rejects it itself
                        };
                        let bad = x == 0 || x.unsigned_abs() > 1 << 32 || (x < 0 && -x > counts[k]);
                        if bad {
                            return Err(Error::format(
                                name,
                                format!("line {}: index {field:?} out of range", ln + 1),
                            ));
                        }
                    }
                }
            }
            _ => {}
        }
    }
    Ok(())
}

/// Reject MTL colour lines (`Ka`, `Kd`, `Ks`, `Ke`) with fewer than three
/// values before `tobj` sees them: tobj 4.0.5 panics on them (found by the
/// `obj` fuzz target; regression in `fuzz/regressions/obj/`).
fn check_mtl(bytes: &[u8], path: &Path) -> Result<()> {
    for (i, line) in bytes.split(|&b| b == b'\n').enumerate() {
        let line = String::from_utf8_lossy(line);
        let mut words = line.split_whitespace();
        if let Some(k @ ("Ka" | "Kd" | "Ks" | "Ke")) = words.next() {
            let n = words.take(3).count();
            if n < 3 {
                return Err(Error::format(
                    path.display().to_string(),
                    format!("line {}: {k} needs 3 values, has {n}", i + 1),
                ));
            }
        }
    }
    Ok(())
}

/// Decode an image file into an RGB texture, rejecting textures over
/// `max_pixels` texels before decoding. Errors name the file.
pub fn load_texture(path: &Path, max_pixels: u64) -> Result<Picture> {
    let bytes = read_file_bounded_by(path, Limits::global().max_file_bytes)?;
    decode_texture(&bytes, &path.display().to_string(), max_pixels)
}

/// Decode encoded PNG/JPEG bytes into an RGB texture (bounded as
/// [`Picture::from_bytes_limited`]); `source` names it.
pub fn decode_texture(bytes: &[u8], source: &str, max_pixels: u64) -> Result<Picture> {
    Picture::from_bytes_limited(bytes, source, max_pixels, Limits::global()).map_err(|e| match e {
        Error::Format { path, detail } => Error::Format {
            path,
            detail: format!("texture: {detail}"),
        },
        Error::Limit { what, limit, got } => Error::Limit {
            what: what.replace("image pixels", "texture texels"),
            limit,
            got,
        },
        other => other,
    })
}
