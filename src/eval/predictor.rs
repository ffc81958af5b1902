//! Predictor selection, written once for the command line and the library:
//! [`PredictorKind`] is what a user names (`--predictor`), [`PredictorChoice`]
//! the loaded choice, and [`PredictorChoice::make`] the per-image predictor.
//! [`NoisyPredictor`] is the oracle perturbed by seeded noise.

use std::path::Path;
use std::sync::Arc;

use crate::base::nprandom::RandomState;
use crate::dump::Dump;
use crate::pipeline::{
    IterationInput, NetworkPredictor, OraclePredictor, Prediction, Predictor, ReplayPredictor,
    RunGeometry,
};
use crate::stages::network::{Conv3x3, FocalPoseNet, ResNetConfig, StateDict};
use crate::{Error, Intrinsics, Pose, Real, Result};

/// The oracle's inverse update perturbed by seeded Gaussian noise: each of
/// the 10 outputs gets `sigma * N(0, 1)` (Box-Muller on numpy's
/// `RandomState` uniforms, seeded per image), so the loop lands near, not
/// on, the target: a non-trivial table from a known answer.
pub struct NoisyPredictor<T> {
    /// The exact predictor.
    pub oracle: OraclePredictor<T>,
    /// Noise standard deviation.
    pub sigma: f64,
    rng: RandomState,
}

impl<T: Real> NoisyPredictor<T> {
    /// Noise for image `index` of a run seeded with `seed`.
    pub fn new(oracle: OraclePredictor<T>, sigma: f64, seed: u64, index: usize) -> Self {
        // Mix seed and index into a 32-bit RandomState seed (SplitMix64
        // finaliser), so images are independent of the processing order.
        let z = crate::base::rng::mix64(
            seed ^ (index as u64).wrapping_mul(crate::base::rng::GOLDEN_GAMMA),
        );
        NoisyPredictor {
            oracle,
            sigma,
            rng: RandomState::new((z >> 32) as u32),
        }
    }

    fn normal(&mut self) -> f64 {
        let u = |r: &mut RandomState| (r.next_u64() >> 11) as f64 * (1.0 / (1u64 << 53) as f64);
        let u1 = 1.0 - u(&mut self.rng);
        let u2 = u(&mut self.rng);
        libm::sqrt(-2.0 * libm::log(u1)) * libm::cos(2.0 * std::f64::consts::PI * u2)
    }
}

impl<T: Real> Predictor<T> for NoisyPredictor<T> {
    fn predict(
        &mut self,
        geo: &RunGeometry<T>,
        input: &IterationInput<T>,
    ) -> Result<Prediction<T>> {
        let mut p = self.oracle.predict(geo, input)?;
        for o in p.outputs.iter_mut() {
            *o += T::from_f64(self.sigma * self.normal());
        }
        Ok(p)
    }
}

/// The predictor a user names (`--predictor`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PredictorKind {
    /// The exact inverse update towards the ground truth.
    Oracle,
    /// The oracle plus seeded Gaussian noise ([`NoisyPredictor`]).
    Noisy,
    /// The coarse and refiner networks (weights files).
    Network,
}

/// Which predictor a pipeline run uses, loaded.
pub enum PredictorChoice<T> {
    /// [`OraclePredictor`] towards the target (errors ~0).
    Oracle,
    /// [`NoisyPredictor`] with this noise std and seed.
    Noisy {
        /// Noise standard deviation of each output.
        sigma: f64,
        /// Seed of the run.
        seed: u64,
    },
    /// The networks, loaded once and shared by every image.
    Network {
        /// The coarse network.
        coarse: Arc<FocalPoseNet<T>>,
        /// The refiner network.
        refiner: Arc<FocalPoseNet<T>>,
    },
    /// The outputs recorded in a dump.
    Replay(Arc<Dump>),
    /// A predictor made per image by the caller.
    Custom(Arc<dyn Fn() -> Box<dyn Predictor<T>> + Send + Sync>),
}

/// Load one network from weights (safetensors or a `torch.save`
/// checkpoint) for layout `cfg`.
pub fn load_network<T: Real>(cfg: &ResNetConfig, path: &Path) -> Result<Arc<FocalPoseNet<T>>> {
    let sd = StateDict::load(path)?;
    let net = FocalPoseNet::from_state_dict(cfg, &sd).map_err(|e| sd.explain(path, e))?;
    Ok(Arc::new(net))
}

impl<T: Real> PredictorChoice<T> {
    /// The noisy choice, refusing a negative or non-finite `sigma`.
    pub fn noisy(sigma: f64, seed: u64) -> Result<Self> {
        if !(sigma >= 0.0 && sigma.is_finite()) {
            return Err(Error::invalid("--sigma", format!("{sigma} (need >= 0)")));
        }
        Ok(PredictorChoice::Noisy { sigma, seed })
    }

    /// The embedded trained networks ([`crate::pipeline::trained`]; run
    /// them at [`crate::pipeline::trained::NET_SIZE`]).
    pub fn trained() -> Result<Self> {
        let (coarse, refiner) = crate::pipeline::trained::networks()?;
        Ok(PredictorChoice::Network { coarse, refiner })
    }

    /// The networks of `cfg` from two weights files.
    pub fn network(cfg: &ResNetConfig, coarse: &Path, refiner: &Path) -> Result<Self> {
        Ok(PredictorChoice::Network {
            coarse: load_network(cfg, coarse)?,
            refiner: load_network(cfg, refiner)?,
        })
    }

    /// The choice a user named: `kind`, with the noise parameters and the
    /// weights it needs (`weights` = coarse and refiner files, required for
    /// [`PredictorKind::Network`], the embedded trained networks when
    /// `None`; `cfg` their layout).
    pub fn from_kind(
        kind: PredictorKind,
        sigma: f64,
        seed: u64,
        weights: Option<(&Path, &Path)>,
        cfg: &ResNetConfig,
    ) -> Result<Self> {
        match kind {
            PredictorKind::Oracle => Ok(PredictorChoice::Oracle),
            PredictorKind::Noisy => Self::noisy(sigma, seed),
            PredictorKind::Network => match weights {
                Some((c, r)) => Self::network(cfg, c, r),
                None => Self::trained(),
            },
        }
    }

    /// The same choice with the networks' 3x3 / stride 1 convolutions
    /// computed by `algo` (other choices are unchanged).
    pub fn with_conv3x3(self, algo: Conv3x3) -> Self {
        match self {
            PredictorChoice::Network { coarse, refiner } => {
                let set = |n: Arc<FocalPoseNet<T>>| {
                    let mut n = Arc::unwrap_or_clone(n);
                    n.set_conv3x3(algo);
                    Arc::new(n)
                };
                PredictorChoice::Network {
                    coarse: set(coarse),
                    refiner: set(refiner),
                }
            }
            other => other,
        }
    }

    /// Whether [`PredictorChoice::make`] needs the oracle's target.
    pub fn needs_target(&self) -> bool {
        matches!(
            self,
            PredictorChoice::Oracle | PredictorChoice::Noisy { .. }
        )
    }

    /// The predictor of image `index`; `target` is the oracle's target
    /// (pose and K), required by the oracle and the noisy predictor.
    pub fn make(
        &self,
        target: Option<(Pose<f64>, Intrinsics<f64>)>,
        index: usize,
    ) -> Result<Box<dyn Predictor<T>>> {
        let oracle = || -> Result<OraclePredictor<T>> {
            let (p, k) = target
                .ok_or_else(|| Error::invalid("oracle predictor", "needs a target pose and K"))?;
            Ok(OraclePredictor {
                target_pose: p.cast(),
                target_k: k.cast(),
            })
        };
        Ok(match self {
            PredictorChoice::Oracle => Box::new(oracle()?),
            PredictorChoice::Noisy { sigma, seed } => {
                Box::new(NoisyPredictor::new(oracle()?, *sigma, *seed, index))
            }
            PredictorChoice::Network { coarse, refiner } => Box::new(NetworkPredictor {
                coarse: coarse.clone(),
                refiner: refiner.clone(),
            }),
            PredictorChoice::Replay(d) => Box::new(ReplayPredictor {
                dump: Dump::clone(d),
            }),
            PredictorChoice::Custom(f) => f(),
        })
    }
}
