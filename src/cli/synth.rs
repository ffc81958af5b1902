//! `focalpose synth` (issue 6; SPEC 8 distributions, SPEC 6 format):
//! render seeded synthetic scenes of the given meshes into a Pix3D-format
//! dataset (images, masks, pix3d.json). Same seed, same bytes; `--shard
//! K/N` draws and writes only scenes `i mod N == K`. `--out` is written as
//! a fresh temporary folder renamed into place ([`crate::eval::outdir`]);
//! SIGINT/SIGTERM remove it (exit 130) and a rerun starts clean.

use std::path::PathBuf;

use clap::Args;

use crate::eval::outdir::OutDir;
use crate::synth::writer::{sample_scenes, write_pix3d_indexed, SynthMesh};
use crate::{Error, Result};

/// Arguments of `focalpose synth`.
#[derive(Debug, Args)]
pub struct SynthArgs {
    /// Mesh as PATH:CLASS[:NAME] (repeatable; default: the demo chair).
    #[arg(long)]
    pub mesh: Vec<String>,
    /// Number of scenes (at least 1, at most the `max_synth_scenes` limit).
    #[arg(long, default_value_t = 8, value_parser = clap::value_parser!(u64).range(1..))]
    pub n: u64,
    /// Seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Shard K/N (0-based).
    #[arg(long)]
    pub shard: Option<String>,
    /// Output dataset root (missing or empty; with --force, an earlier
    /// focalpose output to replace).
    #[arg(long)]
    pub out: PathBuf,
    /// Replace an earlier focalpose output folder at --out.
    #[arg(long)]
    pub force: bool,
    /// A missing MTL file or a missing or unusable texture is an error
    /// (exit 2) naming the file. Without it (the default) the mesh renders
    /// with the material's Kd, else white, the missing file is not copied,
    /// and one warning names it.
    #[arg(long)]
    pub strict_materials: bool,
    /// No effect, kept so that older command lines still run: missing MTL
    /// files and textures fall back to the default colour by default (see
    /// --strict-materials).
    #[arg(long, conflicts_with = "strict_materials")]
    pub texture_fallback: bool,
    /// Write network training inputs instead of a dataset (issue 16,
    /// `synth::training`): one coarse and one refiner sample per scene,
    /// as safetensors shards `coarse_NNNN` / `refiner_NNNN` under --out.
    /// Takes exactly one --mesh (default: the demo chair).
    #[arg(long, conflicts_with = "shard")]
    pub network_inputs: bool,
    /// Network input size HxW of --network-inputs.
    #[arg(long, default_value = "120x160", requires = "network_inputs")]
    pub net_size: String,
    /// Refiner noise scales of --network-inputs: scene i's SPEC 8 refiner
    /// noise is multiplied by the (i mod count)-th.
    #[arg(long, value_delimiter = ',', default_values_t = crate::synth::training::DEFAULT_NOISE_SCALES, requires = "network_inputs")]
    pub noise_scales: Vec<f64>,
    /// Refiner noise of --network-inputs along the focal/depth ambiguity:
    /// after the SPEC 8 draws, f and the depth z both multiplied by
    /// exp(scale * STD * n), n ~ N(0, 1) (the object's apparent size stays,
    /// as after the coarse network). 0 (the default): no such draw.
    #[arg(
        long,
        default_value_t = 0.0,
        value_name = "STD",
        requires = "network_inputs"
    )]
    pub focal_depth_noise: f64,
    /// Refiner samples of --network-inputs start at an iterate of the
    /// embedded trained networks' own loop (a uniformly drawn refiner
    /// iteration) instead of the noisy ground truth (`synth::training`).
    #[arg(long, requires = "network_inputs")]
    pub from_trained_iterates: bool,
    /// With --from-trained-iterates: draw the refiner iteration uniformly
    /// from J to the last (15) instead of from 1, i.e. only the late
    /// states of the loop.
    #[arg(long, value_name = "J", default_value_t = 1, requires = "from_trained_iterates",
          value_parser = clap::value_parser!(u64).range(1..))]
    pub iterates_from: u64,
    /// With --from-trained-iterates: mirror the iterate of every odd scene
    /// through the ground truth along the focal/depth direction (f and z
    /// both scaled so that their shared log error changes sign; the rest of
    /// the pose stays), so the set carries no sign of the loop's own bias
    /// along that direction.
    #[arg(long, requires = "from_trained_iterates")]
    pub mirror_focal_depth: bool,
    /// With --from-trained-iterates: the loop's coarse network from this
    /// safetensors file (the trained layout, e.g. a `golden/train/train.py`
    /// round's weights) instead of the embedded one; needs
    /// --iterates-refiner.
    #[arg(long, value_name = "PATH", requires_all = ["from_trained_iterates", "iterates_refiner"])]
    pub iterates_coarse: Option<PathBuf>,
    /// With --from-trained-iterates: the loop's refiner network from this
    /// safetensors file instead of the embedded one; needs
    /// --iterates-coarse.
    #[arg(long, value_name = "PATH", requires_all = ["from_trained_iterates", "iterates_coarse"])]
    pub iterates_refiner: Option<PathBuf>,
    /// Scenes per shard file of --network-inputs.
    #[arg(long, default_value_t = 500, requires = "network_inputs",
          value_parser = clap::value_parser!(u64).range(1..))]
    pub shard_size: u64,
}

/// The loop configuration of `--network-inputs`: the release profile's
/// Pix3D configuration at `--net-size`, with the mesh's own vertices as
/// points (what `eval --demo` runs).
fn training_config(a: &SynthArgs) -> Result<crate::base::config::Config> {
    let (h, w) = super::args::parse_hw("--net-size", &a.net_size)?;
    let l = crate::base::limits::Limits::global();
    crate::base::limits::Limits::check("--net-size pixels", l.max_net_pixels, (h * w) as u64)?;
    // The loop of the trained networks (its focal propagation matters to
    // --from-trained-iterates only), at --net-size.
    Ok(crate::base::config::Config {
        net_h: h,
        net_w: w,
        ..crate::pipeline::trained::loop_config(crate::base::config::Config::release(
            crate::base::config::DatasetKind::Pix3d,
        ))
    })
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
    // CLASS and NAME become folders under --out.
    crate::io::fs::check_name(&format!("--mesh {s} CLASS"), class)?;
    crate::io::fs::check_name(&format!("--mesh {s} NAME"), &name)?;
    let obj = PathBuf::from(path);
    crate::io::fs::check_input_file("--mesh", &obj)?;
    Ok(SynthMesh {
        obj,
        category: class.to_string(),
        name,
    })
}

/// Run `focalpose synth`.
pub fn run(a: SynthArgs) -> Result<i32> {
    let meshes: Vec<SynthMesh> = if a.mesh.is_empty() {
        vec![SynthMesh::demo()]
    } else {
        a.mesh
            .iter()
            .enumerate()
            .map(|(i, s)| parse_mesh(s, i))
            .collect::<Result<_>>()?
    };
    SynthMesh::check_distinct(&meshes)?;
    let l = crate::base::limits::Limits::global();
    crate::base::limits::Limits::check("synth --n", l.max_synth_scenes, a.n)?;
    let shard = a
        .shard
        .as_deref()
        .map(crate::eval::shard::parse_shard)
        .transpose()?;
    let inputs: Vec<&std::path::Path> = meshes.iter().map(|m| m.obj.as_path()).collect();
    let out = OutDir::prepare("--out", &a.out, a.force, &inputs)?;
    let opts = crate::io::mesh::LoadOptions::with_strict_materials(a.strict_materials);
    if a.network_inputs {
        if meshes.len() != 1 {
            return Err(Error::invalid(
                "--network-inputs",
                format!("takes one --mesh, got {}", meshes.len()),
            ));
        }
        let config = training_config(&a)?;
        let init = if a.from_trained_iterates {
            let trained = crate::pipeline::trained::NET_SIZE;
            if (config.net_h, config.net_w) != trained {
                return Err(Error::invalid(
                    "--from-trained-iterates",
                    format!(
                        "the embedded trained networks run at {}x{}, not --net-size {}",
                        trained.0, trained.1, a.net_size
                    ),
                ));
            }
            crate::synth::training::RefinerInit::TrainedIterates {
                first: a.iterates_from as usize,
                mirror: a.mirror_focal_depth,
                weights: match (&a.iterates_coarse, &a.iterates_refiner) {
                    (Some(coarse), Some(refiner)) => {
                        crate::io::fs::check_input_file("--iterates-coarse", coarse)?;
                        crate::io::fs::check_input_file("--iterates-refiner", refiner)?;
                        crate::pipeline::trained::IterateWeights::Files {
                            coarse: coarse.clone(),
                            refiner: refiner.clone(),
                        }
                    }
                    _ => crate::pipeline::trained::IterateWeights::Embedded,
                },
            }
        } else {
            crate::synth::training::RefinerInit::Noise
        };
        let files = crate::synth::training::write_training_inputs(
            &meshes[0],
            &config,
            a.n as usize,
            a.seed,
            &crate::synth::training::RefinerNoise {
                scales: a.noise_scales.clone(),
                focal_depth_std: a.focal_depth_noise,
            },
            init,
            a.shard_size as usize,
            out.path(),
            &opts,
        )?;
        out.commit()?;
        println!(
            "wrote {} training shards under {}",
            files.len(),
            a.out.display()
        );
        return Ok(0);
    }
    let scenes = sample_scenes(&meshes, a.n as usize, a.seed, shard, &opts)?;
    if scenes.is_empty() {
        eprintln!("shard has no scenes");
        return Ok(0);
    }
    write_pix3d_indexed(&meshes, &scenes, out.path(), &opts)?;
    out.commit()?;
    println!(
        "wrote {} scenes: {}",
        scenes.len(),
        a.out.join("pix3d.json").display()
    );
    Ok(0)
}
