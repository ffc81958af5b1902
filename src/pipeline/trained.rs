//! The trained small networks (issue 16): a coarse and a refiner FocalPose
//! network, ResNet-18 at 1/4 width, 120 x 160 input, trained on CPU by
//! `golden/train/train.py` on synthetic SPEC 8 scenes of the demo chair
//! (`focalpose synth --network-inputs`, seeds 1 and 2; held out: seed
//! 1000 and up). The weights (f32 safetensors, `golden/train/weights/`) are
//! embedded in the binary, so an installed `focalpose` runs them anywhere.
//! They are what `--predictor network` runs when no weights are given.
//!
//! An estimator for the demo chair's distribution only: not the released
//! checkpoints, and not an oracle for them.

use std::sync::Arc;

use crate::io::checkpoint::StateDict;
use crate::stages::network::{FocalPoseNet, ResNetConfig};
use crate::{Real, Result};

/// The coarse network's weights (`golden/train/weights/coarse.safetensors`).
pub const COARSE: &[u8] = include_bytes!("../../golden/train/weights/coarse.safetensors");
/// The refiner network's weights (`golden/train/weights/refiner.safetensors`).
pub const REFINER: &[u8] = include_bytes!("../../golden/train/weights/refiner.safetensors");
/// Width divisor of the trained layout.
pub const WIDTH_DIVISOR: usize = 4;
/// Network input size `(H, W)` they were trained at.
pub const NET_SIZE: (usize, usize) = (120, 160);

/// The loop the trained networks run in (and were trained on, for the
/// refiner's iterate samples): `base` at [`NET_SIZE`], the mesh's own
/// vertices as points, and the focal length propagated across the refiner
/// iterations (`focal_propagation = propagated`: iteration k+1 crops and
/// renders with iteration k's `K_out`; the released loop's `coarse_only`
/// renders every refiner iteration at the coarse focal while the depth
/// moves, which these networks were not trained for: docs/spec.md 1,
/// golden/train/README.md).
pub fn loop_config(base: crate::base::config::Config) -> crate::base::config::Config {
    crate::base::config::Config {
        net_h: NET_SIZE.0,
        net_w: NET_SIZE.1,
        mesh_points: crate::base::config::MeshPointsSource::MeshVertices,
        focal_propagation: crate::base::config::FocalPropagation::Propagated,
        ..base
    }
}

/// The trained layout: ResNet-18, 1/4 width.
pub fn layout() -> ResNetConfig {
    ResNetConfig::resnet18().scaled(WIDTH_DIVISOR)
}

/// A shared network.
pub type Net<T> = Arc<FocalPoseNet<T>>;

/// The trained coarse and refiner networks (the embedded weights).
pub fn networks<T: Real>() -> Result<(Net<T>, Net<T>)> {
    IterateWeights::Embedded
        .networks_and_hash()
        .map(|(c, r, _)| (c, r))
}

/// FNV-1a 64 of the embedded coarse then refiner weight bytes, in hex: names
/// the weights a derived artefact (training inputs from their iterates)
/// came from.
pub fn weights_hash() -> String {
    weights_hash_of(COARSE, REFINER)
}

/// FNV-1a 64 of `coarse` then `refiner`, in hex.
fn weights_hash_of(coarse: &[u8], refiner: &[u8]) -> String {
    let mut all = Vec::with_capacity(coarse.len() + refiner.len());
    all.extend_from_slice(coarse);
    all.extend_from_slice(refiner);
    format!("{:016x}", crate::base::rng::fnv1a64(&all))
}

/// A coarse and refiner pair in the trained layout ([`layout`]): the
/// embedded weights, or two safetensors files of `golden/train/train.py`
/// (a training round's networks, before they are embedded).
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum IterateWeights {
    /// [`COARSE`] and [`REFINER`].
    Embedded,
    /// Weight files, read when the networks are built.
    Files {
        /// The coarse network's safetensors file.
        coarse: std::path::PathBuf,
        /// The refiner network's safetensors file.
        refiner: std::path::PathBuf,
    },
}

impl IterateWeights {
    /// The weight bytes with their names (for errors).
    fn bytes(&self) -> Result<[(std::borrow::Cow<'static, [u8]>, String); 2]> {
        use std::borrow::Cow;
        Ok(match self {
            Self::Embedded => [
                (
                    Cow::Borrowed(COARSE),
                    "embedded golden/train/weights/coarse.safetensors".to_string(),
                ),
                (
                    Cow::Borrowed(REFINER),
                    "embedded golden/train/weights/refiner.safetensors".to_string(),
                ),
            ],
            Self::Files { coarse, refiner } => [
                (
                    Cow::Owned(crate::io::fs::read_file_bounded(coarse)?),
                    coarse.display().to_string(),
                ),
                (
                    Cow::Owned(crate::io::fs::read_file_bounded(refiner)?),
                    refiner.display().to_string(),
                ),
            ],
        })
    }

    /// The two networks, in the trained layout, and [`weights_hash`] of
    /// the bytes they were built from (each file read once).
    pub fn networks_and_hash<T: Real>(&self) -> Result<(Net<T>, Net<T>, String)> {
        let cfg = layout();
        let [(c, cn), (r, rn)] = self.bytes()?;
        let load = |bytes: &[u8], name: &str| -> Result<Net<T>> {
            let sd = StateDict::from_bytes(bytes, name)?;
            Ok(Arc::new(FocalPoseNet::from_state_dict(&cfg, &sd)?))
        };
        Ok((load(&c, &cn)?, load(&r, &rn)?, weights_hash_of(&c, &r)))
    }
}
