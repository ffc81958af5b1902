//! Writing a synthetic dataset in the Pix3D format (issue 6; SPEC 6 for the
//! format, SPEC 8 for the distributions): each scene is rendered with the
//! reference renderer (SPEC 4.4, offset (0.5, 0.5) like the released
//! recordings) over a deterministic checker background, and written as
//! `img/<class>/NNNN.png`, `mask/<class>/NNNN.png` (0/255), the mesh as
//! `model/<class>/<name>/model.obj` (+ its MTL and textures) and one
//! `pix3d.json` whose entries the Pix3D reader turns back into the scene:
//! `focal_length = f * 32 / W` (mm), `rot_mat = Rz(pi) R`,
//! `trans_mat = Rz(pi) t`, `bbox` = inclusive min/max of the mask, all
//! visibility flags false. Output bytes are a pure function of the scenes.
//!
//! Scenes come from the caller: [`demo_scenes`] is a fixed, documented list
//! for the embedded default; seeded SPEC 8 scenes come from
//! `dataset::synth::sample_scene` (the data engineer's samplers).

use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;
use serde_json::{json, Value};

use crate::base::geometry::mat_mul;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::picture::Picture;
use crate::stages::render::{RenderParams, Renderer};
use crate::synth::samplers::{sample_scene, Rng, SynthKind};
use crate::{Error, Intrinsics, Pose, Result};

/// A mesh of the synthetic dataset.
#[derive(Debug, Clone)]
pub struct SynthMesh {
    /// OBJ file (its MTL and texture files sit next to it).
    pub obj: PathBuf,
    /// Class (`bed`, `chair`, `sofa`, `table`).
    pub category: String,
    /// Model name (the folder under `model/<class>/`).
    pub name: String,
}

impl SynthMesh {
    /// The embedded demo chair (`chair`, `toy_chair`).
    pub fn demo() -> Self {
        SynthMesh {
            obj: crate::synth::demo::demo_mesh_path(),
            category: "chair".into(),
            name: "toy_chair".into(),
        }
    }

    /// Check that no two meshes write the same `model/<class>/<name>`
    /// folder; the error names `--mesh` and both OBJ files.
    pub fn check_distinct(meshes: &[SynthMesh]) -> Result<()> {
        for (i, m) in meshes.iter().enumerate() {
            if let Some(prev) = meshes[..i]
                .iter()
                .find(|p| p.category == m.category && p.name == m.name)
            {
                return Err(Error::invalid(
                    "--mesh",
                    format!(
                        "{} and {} both write model/{}/{}",
                        prev.obj.display(),
                        m.obj.display(),
                        m.category,
                        m.name
                    ),
                ));
            }
        }
        Ok(())
    }
}

/// One scene to render.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// Index into the mesh list.
    pub mesh: usize,
    /// Object-to-camera pose.
    pub pose: Pose<f64>,
    /// Intrinsics (`fx = fy`).
    pub k: Intrinsics<f64>,
    /// Image size `(H, W)`.
    pub image_hw: (usize, usize),
}

/// The embedded default's `n` scenes of mesh 0 at 640 x 640: the y-up
/// object upright (object y to camera -y), yaw `0.5 + 1.3 i` rad, pitch
/// `0.25 + 0.1 (i mod 3)` rad, distance `1.6 + 0.2 (i mod 4)` m, offset
/// `(0.05 (i mod 3 - 1), 0.03 (i mod 2), .)`, focal `600 + 80 (i mod 5)` px,
/// principal point the image centre.
pub fn demo_scenes(n: usize) -> Vec<Scene> {
    let flip = [[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]];
    (0..n)
        .map(|i| {
            let yaw = 0.5 + 1.3 * i as f64;
            let pitch = 0.25 + 0.1 * (i % 3) as f64;
            let r = mat_mul(
                &crate::base::geometry::rot_x(pitch),
                &mat_mul(&crate::base::geometry::rot_y(yaw), &flip),
            );
            let z = 1.6 + 0.2 * (i % 4) as f64;
            let t = [0.05 * ((i % 3) as f64 - 1.0), 0.03 * (i % 2) as f64, z];
            let f = 600.0 + 80.0 * (i % 5) as f64;
            Scene {
                mesh: 0,
                pose: Pose::new(r, t),
                k: Intrinsics::new(f, f, 320.0, 320.0),
                image_hw: (640, 640),
            }
        })
        .collect()
}

/// Copy one file named in `from` (an OBJ's `mtllib`, an MTL's `map_Kd`)
/// from `src_dir` to `dest`: the name must stay inside both folders, the
/// read is bounded, the write atomic.
fn copy_named(from: &Path, name: &str, src_dir: &Path, dest: &Path) -> Result<Vec<u8>> {
    crate::io::fs::check_relative_path(&format!("file named in {}", from.display()), name)?;
    let bytes = crate::io::fs::read_file_bounded(&src_dir.join(name))?;
    let out = dest.join(name);
    if let Some(parent) = out.parent() {
        std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
    }
    crate::io::fs::write_atomic(&out, &bytes)?;
    Ok(bytes)
}

/// `name` (a `map_Kd` path) joined to `folder` (its MTL file's folder,
/// relative to the OBJ's) with `.` and `..` resolved lexically: the path
/// of the texture relative to the OBJ's folder, as the loader resolves it.
fn join_lexically(folder: &Path, name: &str) -> String {
    let mut parts: Vec<String> = Vec::new();
    let joined = folder.join(name);
    for c in joined.components() {
        match c {
            std::path::Component::CurDir => {}
            std::path::Component::ParentDir => {
                if parts.last().is_some_and(|p| p != "..") {
                    parts.pop();
                } else {
                    parts.push("..".into());
                }
            }
            other => parts.push(other.as_os_str().to_string_lossy().into_owned()),
        }
    }
    parts.join("/")
}

/// A file named by the mesh that is not there: skipped with the loader's
/// one warning (already printed when the mesh was loaded), or under strict
/// materials an [`Error::Material`].
fn missing_copy(m: &SynthMesh, path: &Path, what: &str, opts: &LoadOptions) -> Result<()> {
    unusable_copy(m, path, what, "not found", opts)
}

/// [`missing_copy`] for a file that is there but unusable (`why`).
fn unusable_copy(
    m: &SynthMesh,
    path: &Path,
    what: &str,
    why: &str,
    opts: &LoadOptions,
) -> Result<()> {
    if opts.strict_materials {
        return Err(Error::Material {
            mesh: m.obj.display().to_string(),
            file: path.to_path_buf(),
            detail: format!("{what} {} {why}", path.display()),
        });
    }
    crate::io::mesh::warn_material_once(
        &m.obj,
        path,
        &format!(
            "{}: {what} {} {why}; not copied into the dataset",
            m.obj.display(),
            path.display()
        ),
    );
    Ok(())
}

fn copy_mesh_files(m: &SynthMesh, dest: &Path, opts: &LoadOptions) -> Result<()> {
    std::fs::create_dir_all(dest).map_err(|e| Error::io(dest, e))?;
    let src_dir = m.obj.parent().unwrap_or(Path::new("."));
    let text = crate::io::fs::read_text(&m.obj)?;
    crate::io::fs::write_atomic(&dest.join("model.obj"), text.as_bytes())?;
    let not_found = |e: &Error| matches!(e, Error::Io { source, .. } if source.kind() == std::io::ErrorKind::NotFound);
    // The MTL files it names, and the textures those name (resolved from
    // the MTL file's folder, as the loader does).
    for l in text.lines() {
        if let Some(mtl) = l.trim().strip_prefix("mtllib ") {
            let mt = match copy_named(&m.obj, mtl.trim(), src_dir, dest) {
                Ok(mt) => mt,
                Err(e) if not_found(&e) => {
                    missing_copy(m, &src_dir.join(mtl.trim()), "MTL file", opts)?;
                    continue;
                }
                Err(e) => return Err(e),
            };
            let mt = String::from_utf8_lossy(&mt).into_owned();
            let mp = src_dir.join(mtl.trim());
            let mtl_folder = Path::new(mtl.trim()).parent().unwrap_or(Path::new(""));
            for ml in mt.lines() {
                if let Some(tex) = ml.trim().strip_prefix("map_Kd ") {
                    let rel = join_lexically(mtl_folder, tex.trim());
                    // A texture that is there but is no regular file (a
                    // FIFO, a device, a folder) is unusable: the loader
                    // rendered without it (one warning), so it is not
                    // copied either (never opened: a FIFO would block).
                    let src = src_dir.join(&rel);
                    if std::fs::metadata(&src).is_ok_and(|md| !md.is_file()) {
                        unusable_copy(m, &src, "texture", "is not a regular file", opts)?;
                        continue;
                    }
                    match copy_named(&mp, &rel, src_dir, dest) {
                        Err(e) if not_found(&e) => {
                            missing_copy(m, &src_dir.join(&rel), "texture", opts)?;
                        }
                        r => {
                            r?;
                        }
                    }
                }
            }
        }
    }
    Ok(())
}

/// Render one scene as the dataset stores it (module doc): the object
/// over the checker background, offset (0.5, 0.5). Returns the `H x W x 3`
/// RGB bytes, the mask's inclusive box `[x1, y1, x2, y2]` and the render.
/// Error (named `label`): the object is not visible.
pub fn compose_scene(
    renderer: &Renderer,
    s: &Scene,
    label: &str,
) -> Result<(Vec<u8>, [usize; 4], crate::stages::render::RenderOutput)> {
    let (h, w) = s.image_hw;
    let rend = renderer.render(&RenderParams {
        height: h,
        width: w,
        k: s.k,
        pose: s.pose,
        offset: [0.5, 0.5],
        supersample: 1,
    })?;
    let mut rgb = vec![0u8; 3 * h * w];
    let (mut x1, mut y1, mut x2, mut y2) = (usize::MAX, usize::MAX, 0, 0);
    for r in 0..h {
        for c in 0..w {
            let j = r * w + c;
            if rend.mask[j] {
                rgb[3 * j..3 * j + 3].copy_from_slice(&rend.image.rgb[3 * j..3 * j + 3]);
                x1 = x1.min(c);
                y1 = y1.min(r);
                x2 = x2.max(c);
                y2 = y2.max(r);
            } else {
                let g: u8 = if ((r / 32) + (c / 32)) % 2 == 0 {
                    160
                } else {
                    110
                };
                rgb[3 * j..3 * j + 3].copy_from_slice(&[g, g + 8, g + 20]);
            }
        }
    }
    if x1 == usize::MAX {
        return Err(Error::invalid(
            label,
            "the object is not visible in the image",
        ));
    }
    Ok((rgb, [x1, y1, x2, y2], rend))
}

/// Render `scenes` of `meshes` into a Pix3D-format dataset at `out` (see
/// the module doc); returns the `pix3d.json` path. Scenes render in
/// parallel; files and JSON are identical for any thread count. Errors: an
/// unknown class, a missing mesh, a scene whose object is not visible.
pub fn write_pix3d(meshes: &[SynthMesh], scenes: &[Scene], out: &Path) -> Result<PathBuf> {
    let indexed: Vec<(usize, Scene)> = scenes.iter().cloned().enumerate().collect();
    write_pix3d_indexed(meshes, &indexed, out, &LoadOptions::default())
}

/// [`write_pix3d`] for scenes with their global index (file names use it,
/// so the shards of [`sample_scenes`] write disjoint files, and the
/// shards' `pix3d.json` entries, concatenated in index order, are the
/// single run's).
pub fn write_pix3d_indexed(
    meshes: &[SynthMesh],
    scenes: &[(usize, Scene)],
    out: &Path,
    opts: &LoadOptions,
) -> Result<PathBuf> {
    if scenes.is_empty() {
        return Err(Error::invalid("synth", "no scenes"));
    }
    let mut renderers = Vec::new();
    for m in meshes {
        // Class and model name become folders under `out`.
        crate::io::fs::check_name(
            &format!("synth mesh {} class", m.obj.display()),
            &m.category,
        )?;
        crate::io::fs::check_name(&format!("synth mesh {} name", m.obj.display()), &m.name)?;
        if !crate::eval::datasets::pix3d::CLASSES.contains(&m.category.as_str()) {
            return Err(Error::invalid(
                format!("synth mesh {}", m.obj.display()),
                format!("unknown class '{}'", m.category),
            ));
        }
        if !m.obj.exists() {
            return Err(Error::Missing {
                what: format!("synth mesh {}", m.obj.display()),
            });
        }
        let mesh = Mesh::load_obj(&m.obj, opts)?;
        renderers.push(Arc::new(Renderer::new(Arc::new(mesh))?));
        copy_mesh_files(m, &out.join("model").join(&m.category).join(&m.name), opts)?;
    }
    let entries: Vec<Value> = scenes
        .par_iter()
        .map(|(i, s)| -> Result<Value> {
            let i = *i;
            crate::eval::outdir::check_interrupted("synth")?;
            let m = meshes.get(s.mesh).ok_or_else(|| {
                Error::invalid(format!("synth scene {i}"), format!("mesh index {}", s.mesh))
            })?;
            let (rgb, [x1, y1, x2, y2], rend) =
                compose_scene(&renderers[s.mesh], s, &format!("synth scene {i}"))?;
            let (h, w) = s.image_hw;
            let img = format!("img/{}/{i:04}.png", m.category);
            let mask = format!("mask/{}/{i:04}.png", m.category);
            for d in [&img, &mask] {
                let p = out.join(d);
                if let Some(parent) = p.parent() {
                    std::fs::create_dir_all(parent).map_err(|e| Error::io(parent, e))?;
                }
            }
            Picture::new(w, h, rgb)?.save_png(&out.join(&img))?;
            rend.save_mask_png(&out.join(&mask))?;
            let r = s.pose.r;
            let t = s.pose.t;
            Ok(json!({
                "img": img,
                "category": m.category,
                "img_size": [w, h],
                "focal_length": s.k.fx * 32.0 / w as f64,
                "rot_mat": [[-r[0][0], -r[0][1], -r[0][2]], [-r[1][0], -r[1][1], -r[1][2]], r[2]],
                "trans_mat": [-t[0], -t[1], t[2]],
                "bbox": [x1, y1, x2, y2],
                "mask": mask,
                "model": format!("model/{}/{}/model.obj", m.category, m.name),
                "occluded": false,
                "truncated": false,
                "slightly_occluded": false,
            }))
        })
        .collect::<Result<Vec<_>>>()?;
    let p = out.join("pix3d.json");
    let text = serde_json::to_string_pretty(&Value::Array(entries))
        .map_err(|e| Error::format(p.display().to_string(), e.to_string()))?;
    crate::io::fs::write_atomic(&p, text.as_bytes())?;
    Ok(p)
}

/// The embedded default dataset: `n` [`demo_scenes`] of the committed demo
/// chair (`golden/meshes/toy_chair/chair.obj`, class chair) at `out`.
pub fn write_demo_dataset(out: &Path, n: usize) -> Result<PathBuf> {
    write_pix3d(&[SynthMesh::demo()], &demo_scenes(n), out)
}

/// `n` seeded SPEC 8 scenes ([`sample_scenes`], seed `seed`) of the demo
/// chair (class chair) at `out`: the dataset of `eval --demo`.
pub fn write_sampled_demo_dataset(out: &Path, n: usize, seed: u64) -> Result<PathBuf> {
    let meshes = [SynthMesh {
        obj: crate::synth::demo::demo_mesh_path(),
        category: "chair".into(),
        name: "toy_chair".into(),
    }];
    let opts = LoadOptions::default();
    let scenes = sample_scenes(&meshes, n, seed, None, &opts)?;
    write_pix3d_indexed(&meshes, &scenes, out, &opts)
}

/// The SPEC 8 training kind of a Pix3D class (chair has its own distance
/// interval).
pub fn synth_kind(category: &str) -> SynthKind {
    if category == "chair" {
        SynthKind::Pix3dChair
    } else {
        SynthKind::Pix3d
    }
}

/// Seeded SPEC 8 scenes (the samplers of [`crate::synth::samplers`]): scene
/// `i` uses mesh `i mod meshes.len()` and its own generator
/// `Rng::stream(seed, i)`, redrawing (up to 1000 times)
/// until every mesh vertex projects inside the image with positive depth
/// (the release's "object fully inside the image"). With a shard `K/N`
/// only the scenes `i mod N == K` are drawn: identical to the same scenes
/// of a full run.
pub fn sample_scenes(
    meshes: &[SynthMesh],
    n: usize,
    seed: u64,
    shard: Option<(usize, usize)>,
    opts: &LoadOptions,
) -> Result<Vec<(usize, Scene)>> {
    if meshes.is_empty() {
        return Err(Error::invalid("synth", "no meshes"));
    }
    let mut verts = Vec::new();
    for m in meshes {
        if !m.obj.exists() {
            return Err(Error::Missing {
                what: format!("synth mesh {}", m.obj.display()),
            });
        }
        verts.push(Mesh::load_obj(&m.obj, opts)?.vertices().to_vec());
    }
    let idx = crate::eval::shard::shard_indices(n, shard)?;
    idx.into_iter()
        .map(|i| {
            let mi = i % meshes.len();
            let kind = synth_kind(&meshes[mi].category);
            let mut rng = Rng::stream(seed, i as u64);
            for _ in 0..1000 {
                let sc = sample_scene(&mut rng, kind);
                let (h, w) = sc.image_hw;
                let inside = verts[mi].iter().all(|p| {
                    let c = sc.tco.transform(p);
                    if !(c[2] > 0.0) {
                        return false;
                    }
                    let u = sc.k.fx * c[0] / c[2] + sc.k.cx;
                    let v = sc.k.fy * c[1] / c[2] + sc.k.cy;
                    u >= 0.0 && v >= 0.0 && u < w as f64 && v < h as f64
                });
                if inside {
                    return Ok((
                        i,
                        Scene {
                            mesh: mi,
                            pose: sc.tco,
                            k: sc.k,
                            image_hw: sc.image_hw,
                        },
                    ));
                }
            }
            Err(Error::invalid(
                format!("synth scene {i}"),
                "no scene with the object inside the image in 1000 draws",
            ))
        })
        .collect()
}
