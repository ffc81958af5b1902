//! `focalpose forward`: run the network F (SPEC 3) on a safetensors input
//! for scripted checks; writes `outputs`, `features` and, with `--taps`,
//! `net/layer1` .. `net/layer4` (SPEC 9 names) in the input's precision.

use crate::io::checkpoint::{read_safetensors, write_safetensors, AnyTensor};
use crate::stages::network::{Conv3x3, FocalPoseNet, ResNetConfig, StateDict};
use crate::{Error, Real, Result, Tensor};
use std::path::PathBuf;

/// Arguments of `focalpose forward`.
#[derive(Debug, clap::Args)]
pub struct ForwardArgs {
    /// Weights: safetensors or a `torch.save` checkpoint (.pth.tar).
    #[arg(long)]
    pub weights: PathBuf,
    /// Input safetensors holding one `N x 6 x H x W` tensor (F32 or F64),
    /// named `input` or the only tensor in the file.
    #[arg(long)]
    pub input: PathBuf,
    /// Output safetensors.
    #[arg(short = 'o', long)]
    pub output: PathBuf,
    /// Layout: resnet50, resnet34 or resnet18.
    #[arg(long, default_value = "resnet50")]
    pub arch: String,
    /// Divide the stem and stage widths by this (reduced-width checkpoints).
    #[arg(long, default_value_t = 1, value_parser = clap::value_parser!(u32).range(1..=64))]
    pub width_divisor: u32,
    /// Also write the layer1..layer4 activations.
    #[arg(long)]
    pub taps: bool,
    /// Compute in f64 even for an F32 input.
    #[arg(long)]
    pub f64: bool,
    /// Require this input size `HxW` (e.g. `240x320`); a different size is
    /// a shape error.
    #[arg(long)]
    pub size: Option<String>,
    /// Also time the forward: one warm-up then this many timed runs; prints
    /// `forward_ms min=.. median=..` to stderr (threads: RAYON_NUM_THREADS).
    #[arg(long, default_value_t = 0)]
    pub repeat: usize,
    /// How the 3x3 / stride 1 convolutions are computed: `direct` (the
    /// reference, whose bits the goldens hold), `winograd2` (Winograd
    /// F(2x2, 3x3)), `winograd4` (F(4x4, 3x3)) or `winograd` (per layer:
    /// F(4x4) on outputs of at least 16 x 16 with at least 64 of its tiles,
    /// else F(2x2) with at least 64 tiles, else direct); the Winograd
    /// modes are faster and round differently (docs/performance.md gives
    /// their error).
    #[arg(long, value_enum, default_value = "direct")]
    pub conv3x3: super::run::Conv3x3Arg,
    /// Replace an existing regular file at -o.
    #[arg(long)]
    pub force: bool,
}

fn config(args: &ForwardArgs) -> Result<ResNetConfig> {
    let base = match args.arch.as_str() {
        "resnet50" => ResNetConfig::resnet50(),
        "resnet34" => ResNetConfig::resnet34(),
        "resnet18" => ResNetConfig::resnet18(),
        other => {
            return Err(Error::invalid(
                "--arch",
                format!("{other:?} (expected resnet50, resnet34 or resnet18)"),
            ))
        }
    };
    Ok(base.scaled(args.width_divisor as usize))
}

#[allow(clippy::too_many_arguments)]
fn run_net<T: Real>(
    cfg: &ResNetConfig,
    algo: Conv3x3,
    sd: &StateDict,
    weights: &std::path::Path,
    x: &Tensor<T>,
    taps: bool,
    repeat: usize,
    wrap: fn(Tensor<T>) -> AnyTensor,
) -> Result<Vec<(String, AnyTensor)>> {
    let mut net =
        FocalPoseNet::<T>::from_state_dict(cfg, sd).map_err(|e| sd.explain(weights, e))?;
    net.set_conv3x3(algo);
    let out = net.forward(x, taps)?;
    super::print_timing("forward_ms", repeat, || {
        let _ = net.forward(x, false);
    });
    let mut v = vec![
        ("outputs".to_string(), wrap(out.outputs)),
        ("features".to_string(), wrap(out.features)),
    ];
    for (name, t) in out.taps {
        v.push((format!("net/{name}"), wrap(t)));
    }
    Ok(v)
}

/// Run the subcommand.
pub fn run(args: &ForwardArgs) -> Result<()> {
    let cfg = config(args)?;
    let algo: Conv3x3 = args.conv3x3.into();
    crate::io::fs::check_input_file("--weights", &args.weights)?;
    crate::io::fs::check_input_file("--input", &args.input)?;
    crate::io::fs::check_outputs(
        &[("-o", args.output.as_path())],
        &[
            ("--weights", args.weights.as_path()),
            ("--input", args.input.as_path()),
        ],
        args.force,
    )?;
    let sd = StateDict::load(&args.weights)?;
    let tensors = read_safetensors(&args.input)?;
    let origin = args.input.display().to_string();
    let input = if tensors.len() == 1 {
        tensors.into_iter().next().map(|(_, t)| t)
    } else {
        tensors
            .into_iter()
            .find(|(n, _)| n == "input")
            .map(|(_, t)| t)
    }
    .ok_or_else(|| Error::Missing {
        what: format!("tensor `input` in {origin}"),
    })?;
    if let Some(sz) = &args.size {
        let parsed = sz
            .split_once('x')
            .and_then(|(h, w)| Some((h.parse::<usize>().ok()?, w.parse::<usize>().ok()?)))
            .ok_or_else(|| Error::invalid("--size", format!("{sz:?} (expected HxW)")))?;
        let s = input.shape();
        if s.len() != 4 || (s[2], s[3]) != parsed {
            return Err(Error::shape(
                format!("input of {origin}"),
                format!("N x C x {} x {}", parsed.0, parsed.1),
                format!("{s:?}"),
            ));
        }
    }
    let out = match input {
        AnyTensor::F32(x) if !args.f64 => run_net(
            &cfg,
            algo,
            &sd,
            &args.weights,
            &x,
            args.taps,
            args.repeat,
            AnyTensor::F32,
        )?,
        AnyTensor::F32(x) => run_net(
            &cfg,
            algo,
            &sd,
            &args.weights,
            &x.cast::<f64>(),
            args.taps,
            args.repeat,
            AnyTensor::F64,
        )?,
        AnyTensor::F64(x) => run_net(
            &cfg,
            algo,
            &sd,
            &args.weights,
            &x,
            args.taps,
            args.repeat,
            AnyTensor::F64,
        )?,
        AnyTensor::I64(_) => {
            return Err(Error::format(origin, "input tensor must be F32 or F64"));
        }
    };
    write_safetensors(&args.output, &out)
}
