//! Network training inputs (issue 16; SPEC 8 distributions, docs/spec.md
//! 4.2-4.4 for the inputs): seeded scenes of one mesh, each giving one
//! coarse and one refiner sample, built by the loop's own crop and render
//! ([`Pipeline::network_input`]), so that a network trained on them sees at
//! inference exactly what it saw in training.
//!
//! Per scene `i` (the scenes of [`sample_scenes`] for `seed`):
//! - the observation is rendered as the synthetic dataset stores it
//!   ([`compose_scene`]: checker background, offset (0.5, 0.5)) and read as
//!   `u8 / 255`; its box is the mask's inclusive box;
//! - **coarse**: the box perturbed as the release perturbs detections
//!   ([`perturb_box`]), `theta^0` from it ([`initial_theta`], the given K
//!   the ground truth's);
//! - **refiner**: `(TCO, K)` of the ground truth with the SPEC 8 refiner
//!   noise, its standard deviations multiplied by `noise_scales[i mod
//!   len]` (default `[1, 2]`: the refiner then also learns the coarse
//!   network's larger errors; smaller scales teach it to stay put near the
//!   truth); with a focal/depth standard deviation `sigma > 0`
//!   ([`RefinerNoise`]), the focal length and the depth of that draw are
//!   then both multiplied by `exp(scale sigma n)` ([`focal_depth_noise`],
//!   one more normal), so that the refiner also learns the focal/depth
//!   errors the coarse network leaves, which keep the object's apparent
//!   size; a draw whose crop fails (a focal at or below 0, the object
//!   behind the camera) is redrawn from the same stream, up to 100 times.
//!
//!
//! With [`RefinerInit::TrainedIterates`] the refiner sample instead starts
//! where the embedded trained networks' own loop is
//! ([`crate::pipeline::trained`], f32, the configuration given): the loop
//! runs from the coarse sample's `theta^0`, and the refiner sample is the
//! input of its refiner iteration `j` (`j` uniform in `first..=n_refiner`,
//! `first` 1 unless given, drawn after the coarse draws), rebuilt in f64
//! from that iteration's `TCO_in` and `K_in` (with `coarse_only`
//! propagation the coarse `K_out`).
//! A refiner trained on such samples learns the states it meets at
//! inference (a DAgger-style round); a loop that fails falls back to the
//! noise draws. With `mirror`, the iterate of every odd scene is then
//! mirrored through the ground truth along the focal/depth direction
//! ([`mirror_focal_depth`]), so that the set's shared focal/depth error has
//! no sign the loop's bias gave it.
//!
//! Noise stream of scene `i`: `Rng::stream(seed ^ 0xD1B54A32D192ED03, i)`,
//! coarse draws first.
//!
//! Files, `shard_size` scenes each: `coarse_NNNN.safetensors` and
//! `refiner_NNNN.safetensors`, with `input` (u8, `B x 6 x H x W`, the
//! network input times 255 rounded to nearest: the render half is exact,
//! the crop half quantised), `K_in`, `K_crop_in`, `K_gt` (f64 `B x 3 x 3`),
//! `TCO_in`, `TCO_gt` (f64 `B x 4 x 4`), `scene` (u32 `B`, the scene
//! index) and `points` (f64 `N x 3`, the crop points: the 2000-point subset
//! of the mesh vertices the configuration takes); the metadata key
//! `focalpose` holds a JSON object with `config` (the loop configuration),
//! `seed`, `mesh` and `noise_scales`. Bytes are a pure function of the
//! arguments, for any thread count.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use rayon::prelude::*;

use crate::base::config::Config;
use crate::io::mesh::{LoadOptions, Mesh};
use crate::io::safetensors::{serialize, Data, NamedTensor};
use crate::pipeline::{MeshPoints, NetworkInput, Observation, Pipeline};
use crate::stages::init::initial_theta;
use crate::stages::render::Renderer;
use crate::synth::samplers::{
    focal_depth_noise, perturb_box, refiner_noise_scaled, scale_focal_depth, Rng,
};
use crate::synth::writer::{compose_scene, sample_scenes, Scene, SynthMesh};
use crate::{BBox, Error, Intrinsics, Pose, Result, Tensor};

/// The refiner samples' noise (module doc).
#[derive(Debug, Clone, PartialEq)]
pub struct RefinerNoise {
    /// Scene `i`'s SPEC 8 standard deviations are multiplied by
    /// `scales[i mod len]`.
    pub scales: Vec<f64>,
    /// Standard deviation of the log of the shared focal/depth factor
    /// (also multiplied by the scene's scale); 0: no such draw.
    pub focal_depth_std: f64,
}

/// Where the refiner samples start (module doc).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum RefinerInit {
    /// The ground truth with the scaled SPEC 8 refiner noise.
    Noise,
    /// An iterate of the embedded trained networks' loop: refiner
    /// iteration `j` uniform in `first..=n_refiner` (`first = 1`: any).
    TrainedIterates {
        /// The first refiner iteration that may be drawn (at least 1).
        first: usize,
        /// Mirror the iterates of odd scenes through the ground truth along
        /// the focal/depth direction ([`mirror_focal_depth`]).
        mirror: bool,
        /// Whose loop: the embedded networks or two weight files.
        weights: crate::pipeline::trained::IterateWeights,
    },
}

/// The f32 loop of the embedded trained networks (for
/// [`RefinerInit::TrainedIterates`]).
struct TrainedLoop {
    pipe: Pipeline<f32>,
    first: usize,
    mirror: bool,
    predictor: crate::pipeline::NetworkPredictor<f32>,
    /// [`crate::pipeline::trained::weights_hash`] of the predictor's bytes.
    weights_hash: String,
}

/// One sample: the network input and its geometry.
struct Sample {
    input: Vec<u8>,
    k_in: Intrinsics<f64>,
    k_crop: Intrinsics<f64>,
    tco_in: Pose<f64>,
}

/// Both samples of one scene.
struct SceneSamples {
    index: usize,
    scene: Scene,
    coarse: Sample,
    refiner: Sample,
}

fn sample(ni: NetworkInput<f64>, k_in: Intrinsics<f64>, tco_in: Pose<f64>) -> Sample {
    Sample {
        input: quantise_tensor(&ni.input),
        k_in,
        k_crop: ni.k_crop,
        tco_in,
    }
}

fn scene_samples(
    pipe: &Pipeline<f64>,
    trained: Option<&TrainedLoop>,
    renderer: &Renderer,
    seed: u64,
    noise: &RefinerNoise,
    index: usize,
    scene: &Scene,
) -> Result<SceneSamples> {
    let label = format!("training scene {index}");
    let (rgb, b, _) = compose_scene(renderer, scene, &label)?;
    let (h, w) = scene.image_hw;
    let image = crate::io::picture::hwc_u8_to_chw::<f64>(&rgb, h, w, 3);
    let gt_box = BBox {
        x1: b[0] as f64,
        y1: b[1] as f64,
        x2: b[2] as f64,
        y2: b[3] as f64,
    };
    let obs = Observation {
        image,
        bbox: gt_box,
        k: scene.k,
    };
    let mut rng = Rng::stream(seed ^ 0xD1B5_4A32_D192_ED03, index as u64);
    let cfg = &pipe.geometry.config;
    let bx = perturb_box(&mut rng, &gt_box, (h, w))?;
    let (pose0, k0) = initial_theta(cfg, &bx, &scene.k, (h, w), &pipe.init_points)?;
    let coarse = sample(pipe.network_input(&obs, &k0, &pose0)?, k0, pose0);
    if let Some(tl) = trained {
        let j = rng.int_range(
            tl.first as i64,
            tl.pipe.geometry.config.n_refiner as i64 + 1,
        ) as usize;
        let obs32 = Observation {
            image: crate::io::picture::hwc_u8_to_chw::<f32>(&rgb, h, w, 3),
            bbox: gt_box.cast(),
            k: scene.k.cast(),
        };
        let mut pred = crate::pipeline::NetworkPredictor {
            coarse: tl.predictor.coarse.clone(),
            refiner: tl.predictor.refiner.clone(),
        };
        if let Ok(run) = tl.pipe.run_from(&obs32, pose0.cast(), k0.cast(), &mut pred) {
            if let Some(it) = run.iterations.get(j) {
                let (mut pose_j, mut k_j): (Pose<f64>, Intrinsics<f64>) =
                    (it.pose_in.cast(), it.k_in.cast());
                if tl.mirror && index % 2 == 1 {
                    (pose_j, k_j) = mirror_focal_depth(&pose_j, &k_j, &scene.pose, &scene.k);
                }
                if let Ok(ni) = pipe.network_input(&obs, &k_j, &pose_j) {
                    return Ok(SceneSamples {
                        index,
                        scene: scene.clone(),
                        coarse,
                        refiner: sample(ni, k_j, pose_j),
                    });
                }
            }
        }
    }
    let scale = noise.scales[index % noise.scales.len()];
    let mut last = None;
    for _ in 0..100 {
        let (mut pose_n, mut k_n) = refiner_noise_scaled(&mut rng, &scene.pose, &scene.k, scale)?;
        if noise.focal_depth_std > 0.0 {
            (pose_n, k_n) =
                focal_depth_noise(&mut rng, &pose_n, &k_n, scale * noise.focal_depth_std)?;
        }
        if !(k_n.fx > 0.0 && pose_n.t[2] > 0.0) {
            continue;
        }
        match pipe.network_input(&obs, &k_n, &pose_n) {
            Ok(ni) => {
                return Ok(SceneSamples {
                    index,
                    scene: scene.clone(),
                    coarse,
                    refiner: sample(ni, k_n, pose_n),
                })
            }
            Err(e) => last = Some(e),
        }
    }
    Err(Error::invalid(
        label,
        format!(
            "no valid refiner input in 100 draws (last error: {})",
            last.map(|e| e.to_string())
                .unwrap_or_else(|| "f <= 0 or z <= 0".into())
        ),
    ))
}

/// `(TCO, K)` mirrored through the ground truth `(TCO*, K*)` along the
/// focal/depth direction: with `a = (ln(f/f*) + ln(z/z*)) / 2` (the error
/// both share, which keeps the object's apparent size), `f` and `z` are
/// both multiplied by `exp(-2a)`, so the shared error becomes `-a` and
/// everything else (rotation, `x`, `y`, the difference of the two log
/// errors) stays. The image barely tells the two apart; a refiner trained
/// on both learns no bias along that direction from its own loop's.
pub fn mirror_focal_depth(
    tco: &Pose<f64>,
    k: &Intrinsics<f64>,
    tco_gt: &Pose<f64>,
    k_gt: &Intrinsics<f64>,
) -> (Pose<f64>, Intrinsics<f64>) {
    let a = 0.5 * (libm::log(k.fx / k_gt.fx) + libm::log(tco.t[2] / tco_gt.t[2]));
    scale_focal_depth(tco, k, libm::exp(-2.0 * a))
}

fn k_flat(k: &Intrinsics<f64>) -> [f64; 9] {
    [k.fx, 0.0, k.cx, 0.0, k.fy, k.cy, 0.0, 0.0, 1.0]
}

fn pose_flat(p: &Pose<f64>) -> [f64; 16] {
    let (r, t) = (p.r, p.t);
    [
        r[0][0], r[0][1], r[0][2], t[0], r[1][0], r[1][1], r[1][2], t[1], r[2][0], r[2][1],
        r[2][2], t[2], 0.0, 0.0, 0.0, 1.0,
    ]
}

fn shard_bytes(
    samples: &[SceneSamples],
    refiner: bool,
    points: &[[f64; 3]],
    net_hw: (usize, usize),
    meta: &HashMap<String, String>,
) -> Result<Vec<u8>> {
    let b = samples.len();
    fn pick(s: &SceneSamples, refiner: bool) -> &Sample {
        if refiner {
            &s.refiner
        } else {
            &s.coarse
        }
    }
    let f64s = |f: &dyn Fn(&SceneSamples) -> Vec<f64>| -> Data {
        Data::F64(samples.iter().flat_map(f).collect())
    };
    let t = |name: &str, shape: Vec<usize>, data: Data| NamedTensor {
        name: name.into(),
        shape,
        data,
    };
    let tensors = vec![
        t(
            "input",
            vec![b, 6, net_hw.0, net_hw.1],
            Data::U8(
                samples
                    .iter()
                    .flat_map(|s| pick(s, refiner).input.iter().copied())
                    .collect(),
            ),
        ),
        t(
            "K_in",
            vec![b, 3, 3],
            f64s(&|s| k_flat(&pick(s, refiner).k_in).to_vec()),
        ),
        t(
            "K_crop_in",
            vec![b, 3, 3],
            f64s(&|s| k_flat(&pick(s, refiner).k_crop).to_vec()),
        ),
        t(
            "K_gt",
            vec![b, 3, 3],
            f64s(&|s| k_flat(&s.scene.k).to_vec()),
        ),
        t(
            "TCO_in",
            vec![b, 4, 4],
            f64s(&|s| pose_flat(&pick(s, refiner).tco_in).to_vec()),
        ),
        t(
            "TCO_gt",
            vec![b, 4, 4],
            f64s(&|s| pose_flat(&s.scene.pose).to_vec()),
        ),
        t(
            "scene",
            vec![b],
            Data::U32(samples.iter().map(|s| s.index as u32).collect()),
        ),
        t(
            "points",
            vec![points.len(), 3],
            Data::F64(points.iter().flatten().copied().collect()),
        ),
    ];
    serialize(&tensors, Some(meta.clone()))
}

/// The default refiner noise scales: SPEC 8 for even scenes, twice it for
/// odd ones.
pub const DEFAULT_NOISE_SCALES: [f64; 2] = [1.0, 2.0];

/// Write `n` scenes of `mesh` (seed `seed`) as training shards under `out`
/// (module doc), with the loop configuration `config` (its `net_h`,
/// `net_w` set the input size); `noise` is the refiner samples' noise;
/// `refiner_init` says where refiner samples start. Returns the files
/// written, in order.
#[allow(clippy::too_many_arguments)]
pub fn write_training_inputs(
    mesh: &SynthMesh,
    config: &Config,
    n: usize,
    seed: u64,
    noise: &RefinerNoise,
    refiner_init: RefinerInit,
    shard_size: usize,
    out: &Path,
    opts: &LoadOptions,
) -> Result<Vec<PathBuf>> {
    if shard_size == 0 {
        return Err(Error::invalid("training shard size", "0 (must be >= 1)"));
    }
    let noise_scales = &noise.scales;
    if noise_scales.is_empty() || noise_scales.iter().any(|s| !(s.is_finite() && *s > 0.0)) {
        return Err(Error::invalid(
            "refiner noise scales",
            format!("{noise_scales:?} (need at least one, each finite and > 0)"),
        ));
    }
    if !(noise.focal_depth_std.is_finite() && noise.focal_depth_std >= 0.0) {
        return Err(Error::invalid(
            "focal/depth noise",
            format!("{} (need a finite value >= 0)", noise.focal_depth_std),
        ));
    }
    let loaded = Mesh::load_obj(&mesh.obj, opts)?;
    let points = MeshPoints::<f64>::from_vertices(config, loaded.vertices())?;
    let renderer = Arc::new(Renderer::new(Arc::new(loaded))?);
    let scenes = sample_scenes(std::slice::from_ref(mesh), n, seed, None, opts)?;
    let image_hw = scenes
        .first()
        .map(|(_, s)| s.image_hw)
        .ok_or_else(|| Error::invalid("training inputs", "no scenes"))?;
    let trained = match &refiner_init {
        RefinerInit::Noise => None,
        &RefinerInit::TrainedIterates {
            first,
            mirror,
            ref weights,
        } => {
            if first == 0 || first > config.n_refiner {
                return Err(Error::invalid(
                    "first trained iterate",
                    format!(
                        "{first} (the loop has refiner iterations 1 to {})",
                        config.n_refiner
                    ),
                ));
            }
            let (coarse, refiner, hash) = weights.networks_and_hash::<f32>()?;
            let mut pipe32 = Pipeline::with_points(
                config.clone(),
                renderer.clone(),
                image_hw,
                MeshPoints::<f32>::from_vertices(config, renderer.mesh().vertices())?,
            )?;
            pipe32.keep_dump = false;
            Some(TrainedLoop {
                pipe: pipe32,
                first,
                mirror,
                predictor: crate::pipeline::NetworkPredictor { coarse, refiner },
                weights_hash: hash,
            })
        }
    };
    let pipe = Pipeline::with_points(config.clone(), renderer.clone(), image_hw, points)?;
    let crop_points: Vec<[f64; 3]> = pipe.geometry.crop_points.clone();
    // One metadata key (a JSON object), so that the header bytes do not
    // depend on a hash map's order.
    let mut info = serde_json::json!({
        "config": config,
        "seed": seed,
        "mesh": mesh.name,
        "noise_scales": noise_scales,
    });
    if noise.focal_depth_std > 0.0 {
        info["focal_depth_std"] = serde_json::json!(noise.focal_depth_std);
    }
    if let Some(TrainedLoop {
        first,
        mirror,
        weights_hash,
        ..
    }) = &trained
    {
        let (first, mirror) = (*first, *mirror);
        // The weights the iterates come from, by content.
        info["refiner_init"] = serde_json::json!({
            "trained_iterates": weights_hash,
        });
        if first > 1 {
            info["refiner_init"]["first_iterate"] = serde_json::json!(first);
        }
        if mirror {
            info["refiner_init"]["mirror_focal_depth"] = serde_json::json!("odd scenes");
        }
    }
    let mut meta = HashMap::new();
    meta.insert("focalpose".to_string(), info.to_string());
    let mut files = Vec::new();
    for (si, chunk) in scenes.chunks(shard_size).enumerate() {
        crate::eval::outdir::check_interrupted("synth")?;
        let samples: Vec<SceneSamples> = chunk
            .par_iter()
            .map(|(i, s)| scene_samples(&pipe, trained.as_ref(), &renderer, seed, noise, *i, s))
            .collect::<Result<_>>()?;
        for (stage, refiner) in [("coarse", false), ("refiner", true)] {
            let bytes = shard_bytes(
                &samples,
                refiner,
                &crop_points,
                (config.net_h, config.net_w),
                &meta,
            )?;
            let p = out.join(format!("{stage}_{si:04}.safetensors"));
            crate::io::fs::write_atomic(&p, &bytes)?;
            files.push(p);
        }
        eprintln!(
            "training inputs: {} of {} scenes",
            (si * shard_size + chunk.len()),
            n
        );
    }
    Ok(files)
}

/// Quantised network input of a tensor: `x * 255`
/// rounded, clamped to `[0, 255]`.
pub fn quantise_tensor(t: &Tensor<f64>) -> Vec<u8> {
    t.data()
        .iter()
        .map(|&x| libm::round(x.clamp(0.0, 1.0) * 255.0) as u8)
        .collect()
}
