//! The sources of `(a1, a2, vx, vy, vz, vf)` at every iteration: the
//! networks (docs/spec.md 3), the oracle (the exact inverse update towards
//! a ground truth, 4.5) and the replay of another run's dump (9).

use std::sync::Arc;

use crate::dump::names::{iter_name, IterTensor};
use crate::dump::Dump;
use crate::stages::network::FocalPoseNet;
use crate::stages::update::{inverse_update, update_focal};
use crate::{Error, Intrinsics, Pose, Real, Result, Tensor};

use super::run::{RunGeometry, StageKind};

/// What a predictor sees at one iteration.
pub struct IterationInput<'a, T> {
    /// Coarse or refiner.
    pub stage: StageKind,
    /// 1-based iteration number over the whole run.
    pub index: usize,
    /// `1 x 6 x H_net x W_net`: crop RGB then render RGB.
    pub net_input: &'a Tensor<T>,
    /// `TCO^k`.
    pub pose: &'a Pose<T>,
    /// The K this iteration crops and renders with (multiplied by exp(vf)).
    pub k_in: &'a Intrinsics<T>,
    /// Whether activation taps are wanted.
    pub taps: bool,
}

/// What a predictor returns.
#[derive(Debug, Clone)]
pub struct Prediction<T> {
    /// `[a1, a2, vx, vy, vz, vf]` (SPEC 3).
    pub outputs: [T; 10],
    /// Pooled features, if the predictor has them.
    pub features: Option<Tensor<T>>,
    /// Named activation taps (`layer1`..`layer4`).
    pub taps: Vec<(String, Tensor<T>)>,
}

/// The source of `(a1, a2, vx, vy, vz, vf)` at every iteration.
pub trait Predictor<T: Real> {
    /// Predict the update for one iteration. `geo` recomputes crop
    /// intrinsics the way the loop does (for predictors that need it).
    fn predict(&mut self, geo: &RunGeometry<T>, input: &IterationInput<T>)
        -> Result<Prediction<T>>;
}

/// The coarse and refiner networks (SPEC 3).
pub struct NetworkPredictor<T> {
    /// The coarse network (iteration 1).
    pub coarse: Arc<FocalPoseNet<T>>,
    /// The refiner network (every later iteration).
    pub refiner: Arc<FocalPoseNet<T>>,
}

impl<T: Real> Predictor<T> for NetworkPredictor<T> {
    fn predict(
        &mut self,
        _geo: &RunGeometry<T>,
        input: &IterationInput<T>,
    ) -> Result<Prediction<T>> {
        let net = match input.stage {
            StageKind::Coarse => &self.coarse,
            StageKind::Refiner => &self.refiner,
        };
        let out = net.forward(input.net_input, input.taps)?;
        let o = out.outputs.data();
        if o.len() != 10 {
            return Err(Error::shape(
                "network outputs",
                "1 x 10",
                format!("{:?}", out.outputs.shape()),
            ));
        }
        let mut outputs = [T::zero(); 10];
        outputs.copy_from_slice(o);
        Ok(Prediction {
            outputs,
            features: Some(out.features),
            taps: out.taps,
        })
    }
}

/// Predicts the exact inverse update towards a known target (the paper's
/// v-hat, SPEC 4.5): the loop lands on the target in one iteration.
pub struct OraclePredictor<T> {
    /// The target `TCO*` (loop frame).
    pub target_pose: Pose<T>,
    /// The target K (loop frame; only `fx` is used, SPEC 4.5).
    pub target_k: Intrinsics<T>,
}

impl<T: Real> Predictor<T> for OraclePredictor<T> {
    fn predict(
        &mut self,
        geo: &RunGeometry<T>,
        input: &IterationInput<T>,
    ) -> Result<Prediction<T>> {
        let vf = (self.target_k.fx / input.k_in.fx).ln();
        let k_out = update_focal(input.k_in, vf)?;
        let (_, k_crop_out) = geo.crop(&k_out, input.pose)?;
        let v = inverse_update(
            input.pose,
            input.k_in,
            &self.target_pose,
            &self.target_k,
            &k_crop_out,
        )?;
        Ok(Prediction {
            outputs: v.to_array(),
            features: None,
            taps: Vec::new(),
        })
    }
}

/// Feeds the outputs (and features, taps) recorded in another run's dump.
pub struct ReplayPredictor {
    /// The dump whose `iterNN/outputs` (and features, taps) are fed back.
    pub dump: Dump,
}

impl<T: Real> Predictor<T> for ReplayPredictor {
    fn predict(
        &mut self,
        _geo: &RunGeometry<T>,
        input: &IterationInput<T>,
    ) -> Result<Prediction<T>> {
        let i = input.index;
        let outputs_name = iter_name(i, IterTensor::Outputs);
        let v = self.dump.get_f64(&outputs_name)?;
        if v.len() != 10 {
            return Err(Error::shape(outputs_name, "10 values", v.len().to_string()));
        }
        let mut outputs = [T::zero(); 10];
        for (o, x) in outputs.iter_mut().zip(&v) {
            *o = T::from_f64(*x);
        }
        let get = |name: &str| -> Option<Tensor<T>> {
            let t = self.dump.get(name)?;
            let d: Vec<T> = t.data.to_f64().into_iter().map(T::from_f64).collect();
            Tensor::from_vec(&t.shape, d).ok()
        };
        let features = get(&iter_name(i, IterTensor::Features));
        let mut taps = Vec::new();
        if input.taps {
            for l in 1..=4 {
                if let Some(t) = get(&iter_name(i, IterTensor::Layer(l))) {
                    taps.push((format!("layer{l}"), t));
                }
            }
        }
        Ok(Prediction {
            outputs,
            features,
            taps,
        })
    }
}
