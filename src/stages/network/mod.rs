//! The network F (SPEC 3): torchvision ResNet v1.5 with the FocalPose
//! 6-channel stem, children up to `layer4`, global average pool and the two
//! linear heads `pose_fc` (9) and `focal_length_fc` (1).
//!
//! - [`ResNetConfig`]: layouts (ResNet-18/34/50) and reduced widths.
//! - [`StateDict`]: checkpoints from safetensors or `torch.save`
//!   zip files ([`pth`], a data-only pickle reader).
//! - [`generate::generate_weights`]: the counter-based generator the
//!   goldens use.
//! - [`FocalPoseNet`]: the forward pass, generic over f32/f64, bitwise
//!   reproducible for any thread count and batch composition (SPEC 0).
//!
//! BatchNorm folding: in both the f32 and the f64 path each eval-mode
//! BatchNorm is folded into the preceding convolution (weights scaled by
//! `gamma / sqrt(var + eps)`, bias `beta - mean * scale`), computed in the
//! path's precision; the tolerances of the tests hold with it.

pub mod conv;
pub mod gemm;
pub mod generate;
pub mod layers;
mod pool;
pub mod winograd;

pub use crate::io::checkpoint::StateDict;
pub use generate::{generate_input, generate_weights};
pub use winograd::Conv3x3;

use crate::{Error, Real, Result, Tensor};
use layers::{global_avg_pool, maxpool3s2, ConvBn, Linear};

/// Residual block type.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BlockKind {
    /// Two 3x3 convolutions (ResNet-18/34), expansion 1.
    Basic,
    /// 1x1, 3x3 (strided), 1x1 convolutions (ResNet-50 v1.5), expansion 4.
    Bottleneck,
}

impl BlockKind {
    /// Output channels per `width` (1 for basic, 4 for bottleneck).
    pub fn expansion(self) -> usize {
        match self {
            BlockKind::Basic => 1,
            BlockKind::Bottleneck => 4,
        }
    }
}

/// Network layout and widths.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ResNetConfig {
    /// Input channels (6: observed RGB + rendered RGB).
    pub in_channels: usize,
    /// Output channels of the 7x7 stem conv (64).
    pub stem_width: usize,
    /// Block type.
    pub block: BlockKind,
    /// Blocks per stage (layer1..layer4).
    pub layers: [usize; 4],
    /// Inner width (`planes`) per stage (64, 128, 256, 512).
    pub widths: [usize; 4],
    /// Outputs of `pose_fc` (9).
    pub n_outputs_pose: usize,
}

impl ResNetConfig {
    /// ResNet-50 v1.5 with the FocalPose stem and heads.
    pub fn resnet50() -> Self {
        ResNetConfig {
            in_channels: 6,
            stem_width: 64,
            block: BlockKind::Bottleneck,
            layers: [3, 4, 6, 3],
            widths: [64, 128, 256, 512],
            n_outputs_pose: 9,
        }
    }
    /// ResNet-18 layout.
    pub fn resnet18() -> Self {
        ResNetConfig {
            block: BlockKind::Basic,
            layers: [2, 2, 2, 2],
            ..Self::resnet50()
        }
    }
    /// ResNet-34 layout.
    pub fn resnet34() -> Self {
        ResNetConfig {
            block: BlockKind::Basic,
            layers: [3, 4, 6, 3],
            ..Self::resnet50()
        }
    }
    /// The same layout with the stem and every stage width divided by
    /// `width_divisor` (at least 1 channel each; divisor 0 acts as 1).
    pub fn scaled(&self, width_divisor: usize) -> Self {
        let d = width_divisor.max(1);
        ResNetConfig {
            stem_width: (self.stem_width / d).max(1),
            widths: self.widths.map(|w| (w / d).max(1)),
            ..self.clone()
        }
    }
    /// Features after the global average pool (2048 for ResNet-50).
    pub fn feature_dim(&self) -> usize {
        self.widths[3] * self.block.expansion()
    }
    /// Total outputs per sample (`n_outputs_pose + 1`).
    pub fn n_outputs(&self) -> usize {
        self.n_outputs_pose + 1
    }
}

/// Checkpoint name of stage `li` (0..4), block `b`.
fn block_prefix(li: usize, b: usize) -> String {
    format!("backbone.backbone.{}.{}", li + 4, b)
}

/// (in, out, stride) of each block, in order, with its stage index.
fn block_plan(cfg: &ResNetConfig) -> Vec<(usize, usize, usize, usize, usize)> {
    let mut v = Vec::new();
    let mut cin = cfg.stem_width;
    for li in 0..4 {
        let planes = cfg.widths[li];
        let cout = planes * cfg.block.expansion();
        for b in 0..cfg.layers[li] {
            let stride = if b == 0 && li > 0 { 2 } else { 1 };
            v.push((li, b, cin, planes, stride));
            cin = cout;
        }
    }
    v
}

fn bn_keys(out: &mut Vec<(String, Vec<usize>)>, p: &str, c: usize) {
    for leaf in ["weight", "bias", "running_mean", "running_var"] {
        out.push((format!("{p}.{leaf}"), vec![c]));
    }
    out.push((format!("{p}.num_batches_tracked"), vec![]));
}

/// Every tensor of the FocalPose state dict for `cfg` (SPEC 3 names),
/// with its shape, in module order.
pub fn expected_tensors(cfg: &ResNetConfig) -> Vec<(String, Vec<usize>)> {
    let mut v = Vec::new();
    let s = cfg.stem_width;
    v.push((
        "backbone.backbone.0.weight".to_string(),
        vec![s, cfg.in_channels, 7, 7],
    ));
    bn_keys(&mut v, "backbone.backbone.1", s);
    let e = cfg.block.expansion();
    for (li, b, cin, planes, stride) in block_plan(cfg) {
        let p = block_prefix(li, b);
        let cout = planes * e;
        match cfg.block {
            BlockKind::Bottleneck => {
                v.push((format!("{p}.conv1.weight"), vec![planes, cin, 1, 1]));
                bn_keys(&mut v, &format!("{p}.bn1"), planes);
                v.push((format!("{p}.conv2.weight"), vec![planes, planes, 3, 3]));
                bn_keys(&mut v, &format!("{p}.bn2"), planes);
                v.push((format!("{p}.conv3.weight"), vec![cout, planes, 1, 1]));
                bn_keys(&mut v, &format!("{p}.bn3"), cout);
            }
            BlockKind::Basic => {
                v.push((format!("{p}.conv1.weight"), vec![planes, cin, 3, 3]));
                bn_keys(&mut v, &format!("{p}.bn1"), planes);
                v.push((format!("{p}.conv2.weight"), vec![planes, planes, 3, 3]));
                bn_keys(&mut v, &format!("{p}.bn2"), planes);
            }
        }
        if stride != 1 || cin != cout {
            v.push((format!("{p}.downsample.0.weight"), vec![cout, cin, 1, 1]));
            bn_keys(&mut v, &format!("{p}.downsample.1"), cout);
        }
    }
    let f = cfg.feature_dim();
    v.push(("pose_fc.weight".into(), vec![cfg.n_outputs_pose, f]));
    v.push(("pose_fc.bias".into(), vec![cfg.n_outputs_pose]));
    v.push(("focal_length_fc.weight".into(), vec![1, f]));
    v.push(("focal_length_fc.bias".into(), vec![1]));
    v
}

/// Check `sd` against `cfg`: every expected tensor present with its
/// shape, finite, and no extra tensor. `num_batches_tracked` entries
/// (unused in eval mode) may be absent; if present their shape is checked.
pub fn check_state_dict(cfg: &ResNetConfig, sd: &StateDict) -> Result<()> {
    let expected = expected_tensors(cfg);
    let mut known = std::collections::BTreeSet::new();
    for (name, shape) in &expected {
        known.insert(name.as_str());
        match sd.get(name) {
            None if name.ends_with("num_batches_tracked") => {}
            None => {
                return Err(Error::Missing {
                    what: format!("state dict tensor {name}"),
                })
            }
            Some(t) => {
                let ok = t.shape() == shape.as_slice() || (shape.is_empty() && t.shape() == [1]);
                if !ok {
                    return Err(Error::shape(
                        name.clone(),
                        format!("{shape:?}"),
                        format!("{:?}", t.shape()),
                    ));
                }
                t.ensure_finite(&format!("state dict tensor {name}"))?;
            }
        }
    }
    for name in sd.names() {
        if !known.contains(name) {
            return Err(Error::invalid(
                "state dict",
                format!("unexpected tensor {name} for this layout"),
            ));
        }
    }
    Ok(())
}

/// One residual block.
#[derive(Debug, Clone)]
struct Block<T> {
    convs: Vec<ConvBn<T>>,
    downsample: Option<ConvBn<T>>,
}

/// Per-layer-type timing of one forward (see [`FocalPoseNet::profile`]).
#[derive(Debug, Clone, Default)]
pub struct LayerProfile {
    /// `(kind, multiply-accumulates, seconds)` accumulated per kind, in
    /// first-seen order. Kinds: `stem7x7`, `maxpool`, `conv1x1`,
    /// `conv3x3`, `downsample1x1`, `pool+heads`.
    pub kinds: Vec<(&'static str, u64, f64)>,
}

impl LayerProfile {
    fn add(&mut self, kind: &'static str, macs: u64, secs: f64) {
        match self.kinds.iter_mut().find(|k| k.0 == kind) {
            Some(k) => {
                k.1 += macs;
                k.2 += secs;
            }
            None => self.kinds.push((kind, macs, secs)),
        }
    }
}

type Prof<'a> = Option<&'a mut LayerProfile>;

fn timed<R>(prof: &mut Prof<'_>, kind: &'static str, macs: u64, f: impl FnOnce() -> R) -> R {
    match prof {
        Some(p) => {
            let t0 = std::time::Instant::now();
            let r = f();
            p.add(kind, macs, t0.elapsed().as_secs_f64());
            r
        }
        None => f(),
    }
}

/// The profile's name for a block convolution: `conv1x1` / `conv3x3`, or
/// with `FOCALPOSE_PROFILE_SPLIT` set, per stage (`c1_l1` .. `c1_l4`,
/// `c3x3_64` .. `c3x3_512` for stride 1, `c3x3_s2`).
fn kind_of<T>(c: &ConvBn<T>) -> &'static str {
    if std::env::var_os("FOCALPOSE_PROFILE_SPLIT").is_none() {
        return if c.k == 1 { "conv1x1" } else { "conv3x3" };
    }
    match (c.k, c.stride, c.cin.min(c.cout)) {
        (1, _, 64) => "c1_l1",
        (1, _, 128) => "c1_l2",
        (1, _, 256) => "c1_l3",
        (1, _, 512) => "c1_l4",
        (1, _, _) => "c1_other",
        (_, 1, 64) => "c3x3_64",
        (_, 1, 128) => "c3x3_128",
        (_, 1, 256) => "c3x3_256",
        (_, 1, 512) => "c3x3_512",
        (_, 1, _) => "c3x3_other",
        _ => "c3x3_s2",
    }
}

impl<T: Real> Block<T> {
    fn forward(&self, x: &[T], h: usize, w: usize, prof: &mut Prof<'_>) -> (Vec<T>, usize, usize) {
        let identity_owned: Option<Vec<T>> = self.downsample.as_ref().map(|d| {
            timed(prof, "downsample1x1", d.macs(h, w), || {
                d.forward(x, h, w, None, false).0
            })
        });
        let identity: &[T] = identity_owned.as_deref().unwrap_or(x);
        let n = self.convs.len();
        let mut cur: Option<(Vec<T>, usize, usize)> = None;
        for (i, c) in self.convs.iter().enumerate() {
            let (input, ih, iw) = match &cur {
                Some((v, a, b)) => (v.as_slice(), *a, *b),
                None => (x, h, w),
            };
            let res = if i + 1 == n { Some(identity) } else { None };
            let kind = if prof.is_some() { kind_of(c) } else { "" };
            let next = timed(prof, kind, c.macs(ih, iw), || {
                c.forward(input, ih, iw, res, true)
            });
            if let Some((done, _, _)) = cur.replace(next) {
                pool::give(done);
            }
        }
        if let Some(d) = identity_owned {
            pool::give(d);
        }
        cur.expect("a block has convolutions")
    }
}

/// The network F with weights loaded, in precision `T`.
#[derive(Debug, Clone)]
pub struct FocalPoseNet<T> {
    cfg: ResNetConfig,
    stem: ConvBn<T>,
    stages: [Vec<Block<T>>; 4],
    pose_fc: Linear<T>,
    focal_fc: Linear<T>,
}

/// Result of [`FocalPoseNet::forward`].
#[derive(Debug, Clone)]
pub struct ForwardOutput<T> {
    /// `N x (n_outputs_pose + 1)`: `pose_fc` outputs then `focal_length_fc`.
    pub outputs: Tensor<T>,
    /// `N x feature_dim`: the globally averaged `layer4` features.
    pub features: Tensor<T>,
    /// With taps: `("layer1", N x C x H x W)` .. `("layer4", ..)`; else empty.
    pub taps: Vec<(String, Tensor<T>)>,
}

/// Largest accepted input side (bounds memory before allocation).
pub const MAX_SIDE: usize = 4096;

impl<T: Real> FocalPoseNet<T> {
    /// Build the network from a checked state dict (see
    /// [`check_state_dict`]: missing, extra, mis-shaped or non-finite
    /// tensors are errors naming the tensor).
    pub fn from_state_dict(cfg: &ResNetConfig, sd: &StateDict) -> Result<Self> {
        if cfg.in_channels == 0 || cfg.n_outputs_pose == 0 || cfg.layers.contains(&0) {
            return Err(Error::invalid("ResNetConfig", format!("{cfg:?}")));
        }
        check_state_dict(cfg, sd)?;
        let t = |name: &str| -> &[f32] { sd.get(name).expect("checked").data() };
        let conv_bn = |conv: &str, bn: &str, cin, cout, k, stride, pad| {
            ConvBn::<T>::fold(
                cin,
                cout,
                k,
                stride,
                pad,
                t(&format!("{conv}.weight")),
                t(&format!("{bn}.weight")),
                t(&format!("{bn}.bias")),
                t(&format!("{bn}.running_mean")),
                t(&format!("{bn}.running_var")),
            )
        };
        let stem = conv_bn(
            "backbone.backbone.0",
            "backbone.backbone.1",
            cfg.in_channels,
            cfg.stem_width,
            7,
            2,
            3,
        );
        let mut stages: [Vec<Block<T>>; 4] = Default::default();
        let e = cfg.block.expansion();
        for (li, b, cin, planes, stride) in block_plan(cfg) {
            let p = block_prefix(li, b);
            let cout = planes * e;
            let c = |i: usize| format!("{p}.conv{i}");
            let n = |i: usize| format!("{p}.bn{i}");
            let convs = match cfg.block {
                BlockKind::Bottleneck => vec![
                    conv_bn(&c(1), &n(1), cin, planes, 1, 1, 0),
                    conv_bn(&c(2), &n(2), planes, planes, 3, stride, 1),
                    conv_bn(&c(3), &n(3), planes, cout, 1, 1, 0),
                ],
                BlockKind::Basic => vec![
                    conv_bn(&c(1), &n(1), cin, planes, 3, stride, 1),
                    conv_bn(&c(2), &n(2), planes, planes, 3, 1, 1),
                ],
            };
            let downsample = (stride != 1 || cin != cout).then(|| {
                conv_bn(
                    &format!("{p}.downsample.0"),
                    &format!("{p}.downsample.1"),
                    cin,
                    cout,
                    1,
                    stride,
                    0,
                )
            });
            stages[li].push(Block { convs, downsample });
        }
        let f = cfg.feature_dim();
        let pose_fc = Linear::new(
            f,
            cfg.n_outputs_pose,
            t("pose_fc.weight"),
            t("pose_fc.bias"),
        );
        let focal_fc = Linear::new(f, 1, t("focal_length_fc.weight"), t("focal_length_fc.bias"));
        Ok(FocalPoseNet {
            cfg: cfg.clone(),
            stem,
            stages,
            pose_fc,
            focal_fc,
        })
    }

    /// Compute every 3x3 / stride 1 / pad 1 convolution with `algo`
    /// ([`Conv3x3::Direct`], the reference, is the default).
    pub fn set_conv3x3(&mut self, algo: Conv3x3) {
        for stage in &mut self.stages {
            for b in stage {
                for c in &mut b.convs {
                    c.set_conv3x3(algo);
                }
            }
        }
    }

    /// The configuration.
    pub fn config(&self) -> &ResNetConfig {
        &self.cfg
    }

    /// Multiply-accumulates of one sample at `h x w`, per layer type:
    /// `(stem 7x7, 1x1 convs, 3x3 convs, downsample 1x1)`.
    pub fn macs_by_kind(&self, h: usize, w: usize) -> [u64; 4] {
        let mut m = [0u64; 4];
        m[0] = self.stem.macs(h, w);
        let (sh, sw) = self.stem.out_size(h, w);
        let (mut h, mut w) = ((sh + 2 - 3) / 2 + 1, (sw + 2 - 3) / 2 + 1);
        for stage in &self.stages {
            for b in stage {
                if let Some(d) = &b.downsample {
                    m[3] += d.macs(h, w);
                }
                let (mut ch, mut cw) = (h, w);
                for c in &b.convs {
                    m[if c.k == 1 { 1 } else { 2 }] += c.macs(ch, cw);
                    (ch, cw) = c.out_size(ch, cw);
                }
                (h, w) = (ch, cw);
            }
        }
        m
    }

    /// Validate an `N x C x H x W` input: 4-D, `C == in_channels`,
    /// `N >= 1`, `1 <= H, W <= MAX_SIDE`, all finite.
    pub fn check_input(&self, input: &Tensor<T>) -> Result<(usize, usize, usize)> {
        let s = input.shape();
        if s.len() != 4 || s[1] != self.cfg.in_channels {
            return Err(Error::shape(
                "network input",
                format!("N x {} x H x W", self.cfg.in_channels),
                format!("{s:?}"),
            ));
        }
        if s[0] == 0 || s[2] == 0 || s[3] == 0 {
            return Err(Error::invalid(
                "network input",
                format!("empty batch or spatial size {s:?}"),
            ));
        }
        for &d in &s[2..] {
            if d > MAX_SIDE {
                return Err(Error::Limit {
                    what: "network input side".into(),
                    limit: MAX_SIDE as u64,
                    got: d as u64,
                });
            }
        }
        input.ensure_finite("network input")?;
        Ok((s[0], s[2], s[3]))
    }

    /// One sample (`C x H x W`): outputs, features and (optionally) the
    /// four stage outputs with their shapes.
    #[allow(clippy::type_complexity)]
    pub fn forward_one(
        &self,
        x: &[T],
        h: usize,
        w: usize,
        taps: bool,
    ) -> (Vec<T>, Vec<T>, Vec<(Vec<T>, [usize; 3])>) {
        self.forward_impl(x, h, w, taps, &mut None)
    }

    /// Time one sample (`C x H x W`, unchecked) per layer type; the
    /// computed values are the same as [`FocalPoseNet::forward_one`].
    pub fn profile(&self, x: &[T], h: usize, w: usize) -> LayerProfile {
        let mut p = LayerProfile::default();
        self.forward_impl(x, h, w, false, &mut Some(&mut p));
        p
    }

    #[allow(clippy::type_complexity)]
    fn forward_impl(
        &self,
        x: &[T],
        h: usize,
        w: usize,
        taps: bool,
        prof: &mut Prof<'_>,
    ) -> (Vec<T>, Vec<T>, Vec<(Vec<T>, [usize; 3])>) {
        let (y, sh, sw) = timed(prof, "stem7x7", self.stem.macs(h, w), || {
            self.stem.forward(x, h, w, None, true)
        });
        let (mut y, mut h, mut w) = timed(prof, "maxpool", 0, || {
            let pooled = maxpool3s2(&y, self.cfg.stem_width, sh, sw);
            pool::give(y);
            pooled
        });
        let mut tapped = Vec::new();
        let mut c = self.cfg.stem_width;
        for stage in &self.stages {
            for b in stage {
                let (ny, nh, nw) = b.forward(&y, h, w, prof);
                c = b.convs.last().expect("convs").cout;
                pool::give(std::mem::replace(&mut y, ny));
                (h, w) = (nh, nw);
            }
            if taps {
                tapped.push((y.clone(), [c, h, w]));
            }
        }
        let (feat, out) = timed(prof, "pool+heads", 0, || {
            let feat = global_avg_pool(&y, c, h * w);
            let mut out = self.pose_fc.forward(&feat);
            out.extend(self.focal_fc.forward(&feat));
            (feat, out)
        });
        pool::give(y);
        (out, feat, tapped)
    }

    /// Forward a batch `N x in_channels x H x W`. Samples are computed one
    /// after the other with the same code, so each sample's bits do not
    /// depend on the rest of the batch nor on the rayon thread count.
    pub fn forward(&self, input: &Tensor<T>, taps: bool) -> Result<ForwardOutput<T>> {
        // On a pool worker: called from outside the pool (a CLI's main
        // thread), every parallel loop of the forward would be injected
        // into the pool and wait for a sleeping worker to wake.
        if rayon::current_thread_index().is_none() {
            return rayon::scope(|_| self.forward_on_worker(input, taps));
        }
        self.forward_on_worker(input, taps)
    }

    fn forward_on_worker(&self, input: &Tensor<T>, taps: bool) -> Result<ForwardOutput<T>> {
        let (n, h, w) = self.check_input(input)?;
        let per = self.cfg.in_channels * h * w;
        let no = self.cfg.n_outputs();
        let nf = self.cfg.feature_dim();
        let mut outputs = Vec::with_capacity(n * no);
        let mut features = Vec::with_capacity(n * nf);
        let mut tap_data: Vec<(Vec<T>, [usize; 3])> = Vec::new();
        for i in 0..n {
            let (o, f, t) = self.forward_one(&input.data()[i * per..(i + 1) * per], h, w, taps);
            outputs.extend(o);
            features.extend(f);
            if i == 0 {
                tap_data = t
                    .into_iter()
                    .map(|(v, s)| {
                        let mut all = Vec::with_capacity(v.len() * n);
                        all.extend(v);
                        (all, s)
                    })
                    .collect();
            } else {
                for (acc, (v, _)) in tap_data.iter_mut().zip(t) {
                    acc.0.extend(v);
                }
            }
        }
        let taps = tap_data
            .into_iter()
            .enumerate()
            .map(|(i, (v, [c, th, tw]))| {
                Tensor::from_vec(&[n, c, th, tw], v).map(|t| (format!("layer{}", i + 1), t))
            })
            .collect::<Result<Vec<_>>>()?;
        let outputs = Tensor::from_vec(&[n, no], outputs)?;
        outputs.ensure_finite("network outputs")?;
        Ok(ForwardOutput {
            outputs,
            features: Tensor::from_vec(&[n, nf], features)?,
            taps,
        })
    }
}
