//! `focalpose synth` (issue 6; SPEC 8 distributions, SPEC 6 format):
//! render seeded synthetic scenes of the given meshes into a Pix3D-format
//! dataset (images, masks, pix3d.json). Same seed, same bytes; `--shard
//! K/N` draws and writes only scenes `i mod N == K`.

use std::path::PathBuf;

use clap::Args;

use crate::synth::writer::{sample_scenes, write_pix3d_indexed, SynthMesh};
use crate::{Error, Result};

/// Arguments of `focalpose synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Mesh as PATH:CLASS[:NAME] (repeatable; default: the demo chair).
    #[arg(long)]
    pub mesh: Vec<String>,
    /// Number of scenes.
    #[arg(long, default_value_t = 8)]
    pub n: usize,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shard K/N (0-based).
    #[arg(long)]
    pub shard: Option<String>,
    /// Output dataset root.
    #[arg(long)]
    pub out: PathBuf,
}

fn parse_mesh(s: &str, i: usize) -> Result<SynthMesh> {
    let parts: Vec<&str> = s.rsplitn(3, ':').collect();
    // rsplitn gives [NAME?, CLASS, PATH] from the right; accept 2 or 3 parts.
    let (path, class, name) = match parts.as_slice() {
        [class, path] => (*path, *class, format!("mesh{i}")),
        [name, class, path] if !path.is_empty() => (*path, *class, name.to_string()),
        _ => {
            return Err(Error::invalid(
                "--mesh",
                format!("'{s}' (expected PATH:CLASS[:NAME])"),
            ))
        }
    };
    Ok(SynthMesh {
        obj: PathBuf::from(path),
        category: class.to_string(),
        name,
    })
}

/// Run `focalpose synth`.
pub fn run(a: SynthArgs) -> Result<i32> {
    let meshes: Vec<SynthMesh> = if a.mesh.is_empty() {
        vec![SynthMesh {
            obj: crate::synth::demo::demo_mesh_path(),
            category: "chair".into(),
            name: "toy_chair".into(),
        }]
    } else {
        a.mesh
            .iter()
            .enumerate()
            .map(|(i, s)| parse_mesh(s, i))
            .collect::<Result<_>>()?
    };
    if a.n == 0 {
        return Err(Error::invalid("--n", "need at least one scene"));
    }
    let shard = a
        .shard
        .as_deref()
        .map(crate::eval::shard::parse_shard)
        .transpose()?;
    let scenes = sample_scenes(&meshes, a.n, a.seed, shard)?;
    if scenes.is_empty() {
        eprintln!("shard has no scenes");
        return Ok(0);
    }
    let p = write_pix3d_indexed(&meshes, &scenes, &a.out)?;
    println!("wrote {} scenes: {}", scenes.len(), p.display());
    Ok(0)
}
