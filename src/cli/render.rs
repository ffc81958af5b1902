//! `focalpose render`: render a mesh with the reference renderer (SPEC 4.4)
//! and write the colour PNG plus optional depth, mask and id outputs. Every
//! output goes to a temporary file first and is renamed into place.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use clap::Args;

use crate::base::geometry::{Intrinsics, Pose};
use crate::io::fs::{check_outputs, write_files_atomic};
use crate::io::mesh::{LoadOptions, Mesh};
use crate::stages::render::{RenderOutput, RenderParams, Renderer};
use crate::{Error, Result};

/// Arguments of `focalpose render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// OBJ mesh (with its MTL and textures next to it).
    #[arg(long)]
    pub mesh: PathBuf,
    /// Intrinsics `fx,fy,cx,cy` in pixels.
    #[arg(long = "K", allow_hyphen_values = true)]
    pub k: String,
    /// TCO as 12 numbers: `r00,r01,...,r22,tx,ty,tz` (row-major R, then t).
    #[arg(long, allow_hyphen_values = true)]
    pub pose: String,
    /// Image size `HxW` (height first).
    #[arg(long)]
    pub size: String,
    /// Pixel offset `ox,oy` (SPEC 1: paper 0,0; release 0.5,0.5).
    #[arg(long, default_value = "0,0", allow_hyphen_values = true)]
    pub offset: String,
    /// Rays per pixel per axis (1 = the oracle).
    #[arg(long, default_value_t = 1)]
    pub supersample: usize,
    /// Output colour PNG.
    #[arg(short = 'o', long = "output")]
    pub output: PathBuf,
    /// Depth output (metres, 0 where empty): `.npy` or `.safetensors` (f64).
    #[arg(long)]
    pub depth: Option<PathBuf>,
    /// Mask output PNG (255 = object).
    #[arg(long)]
    pub mask: Option<PathBuf>,
    /// Triangle ids (u32, 4294967295 = empty) and barycentrics, `.safetensors`.
    #[arg(long)]
    pub ids: Option<PathBuf>,
    /// Overwrite existing outputs.
    #[arg(long)]
    pub force: bool,
    /// A missing MTL file or a missing or unusable texture is an error
    /// (exit 2) naming the file. Without it (the default, as PyBullet and
    /// trimesh load such meshes) the mesh renders with the material's Kd,
    /// else white, and one warning names the file.
    #[arg(long)]
    pub strict_materials: bool,
    /// No effect, kept so that older command lines still run: missing MTL
    /// files and textures fall back to the default colour by default (see
    /// --strict-materials).
    #[arg(long, conflicts_with = "strict_materials")]
    pub texture_fallback: bool,
    /// Also time the render (BVH built once, outside the timing): one
    /// warm-up then this many timed renders; prints `render_ms min=..
    /// median=..` to stderr (threads: RAYON_NUM_THREADS).
    #[arg(long, default_value_t = 0)]
    pub repeat: usize,
}

pub fn numbers(what: &str, s: &str, n: usize) -> Result<Vec<f64>> {
    let v: std::result::Result<Vec<f64>, _> =
        s.split(',').map(|x| x.trim().parse::<f64>()).collect();
    let v = v.map_err(|e| Error::invalid(what, format!("{s:?}: {e}")))?;
    if v.len() != n {
        return Err(Error::shape(
            what,
            format!("{n} comma-separated numbers"),
            format!("{} in {s:?}", v.len()),
        ));
    }
    crate::base::error::ensure_finite(what, &v)?;
    Ok(v)
}

pub fn size(s: &str) -> Result<(usize, usize)> {
    let bad = || Error::invalid("--size", format!("{s:?} (expected HxW, e.g. 240x320)"));
    let (h, w) = s.split_once(['x', 'X']).ok_or_else(bad)?;
    let h = h.trim().parse::<usize>().map_err(|_| bad())?;
    let w = w.trim().parse::<usize>().map_err(|_| bad())?;
    // Bound each side before anything multiplies them (limits.rs).
    let max = crate::base::limits::Limits::global().max_render_side;
    for (name, v) in [("H", h), ("W", w)] {
        crate::base::limits::Limits::check(format!("--size {name}"), max, v as u64)?;
    }
    Ok((h, w))
}

/// Parse the arguments into render parameters (no file access).
pub fn params(a: &RenderArgs) -> Result<RenderParams> {
    let k = numbers("--K", &a.k, 4)?;
    let p = numbers("--pose", &a.pose, 12)?;
    let o = numbers("--offset", &a.offset, 2)?;
    let (h, w) = size(&a.size)?;
    let r = [[p[0], p[1], p[2]], [p[3], p[4], p[5]], [p[6], p[7], p[8]]];
    let mut rp = RenderParams::new(
        h,
        w,
        Intrinsics::new(k[0], k[1], k[2], k[3]),
        Pose::new(r, [p[9], p[10], p[11]]),
        [o[0], o[1]],
    );
    rp.supersample = a.supersample;
    let ss = (a.supersample as u64).saturating_mul(a.supersample as u64);
    crate::base::limits::Limits::check(
        "--size H x W (x supersample^2) pixels",
        crate::base::limits::Limits::global().max_render_pixels,
        (h as u64).saturating_mul(w as u64).saturating_mul(ss),
    )?;
    rp.validate()?;
    Ok(rp)
}

fn ext(p: &Path) -> String {
    p.extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default()
}

/// Every output encoded in memory first, then written together: a bad
/// output path leaves no other output behind.
fn write_outputs(a: &RenderArgs, out: &RenderOutput) -> Result<()> {
    let mut files: Vec<(PathBuf, Vec<u8>)> = vec![(a.output.clone(), out.image.png_bytes()?)];
    if let Some(p) = &a.depth {
        let bytes = match ext(p).as_str() {
            "npy" => out.depth_npy_bytes(),
            _ => out.depth_safetensors_bytes()?,
        };
        files.push((p.clone(), bytes));
    }
    if let Some(p) = &a.mask {
        files.push((p.clone(), out.mask_png_bytes()?));
    }
    if let Some(p) = &a.ids {
        files.push((p.clone(), out.ids_safetensors_bytes()?));
    }
    write_files_atomic(&files)
}

fn execute(a: &RenderArgs) -> Result<RenderOutput> {
    let rp = params(a)?;
    if let Some(p) = &a.depth {
        if !matches!(ext(p).as_str(), "npy" | "safetensors") {
            return Err(Error::invalid(
                "--depth",
                format!("{}: use .npy or .safetensors", p.display()),
            ));
        }
    }
    if let Some(p) = &a.ids {
        if ext(p) != "safetensors" {
            return Err(Error::invalid(
                "--ids",
                format!("{}: use .safetensors", p.display()),
            ));
        }
    }
    let names = ["-o", "--depth", "--mask", "--ids"];
    let named: Vec<(&str, &Path)> = names
        .iter()
        .zip([
            Some(&a.output),
            a.depth.as_ref(),
            a.mask.as_ref(),
            a.ids.as_ref(),
        ])
        .filter_map(|(n, p)| p.map(|p| (*n, p.as_path())))
        .collect();
    crate::io::fs::check_input_file("--mesh", &a.mesh)?;
    check_outputs(&named, &[("--mesh", a.mesh.as_path())], a.force)?;
    let opts = LoadOptions::with_strict_materials(a.strict_materials);
    let mesh = Mesh::load_obj(&a.mesh, &opts)?;
    let r = Renderer::new(Arc::new(mesh))?;
    let out = r.render(&rp)?;
    // the parameters were validated by the first render: these cannot fail
    super::print_timing("render_ms", a.repeat, || {
        std::hint::black_box(r.render(&rp).ok());
    });
    write_outputs(a, &out)?;
    Ok(out)
}

/// Run the subcommand: 0 on success, 2 on bad input (message on stderr).
pub fn run(a: &RenderArgs) -> i32 {
    match execute(a) {
        Ok(out) => {
            println!(
                "rendered {}x{}: {} object pixels -> {}",
                out.height,
                out.width,
                out.hit_count(),
                a.output.display()
            );
            0
        }
        Err(e) => {
            eprintln!("error: {e}");
            2
        }
    }
}
