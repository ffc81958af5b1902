//! State dicts (SPEC 3 checkpoint layout) and safetensors I/O.
//!
//! A [`StateDict`] maps tensor names to f32 tensors. It loads by content
//! from either a safetensors file or a `torch.save` zip checkpoint
//! (`checkpoint.pth.tar`, read by [`super::pth`] without executing any
//! pickle code). A `module.` prefix (DataParallel) is stripped.
//! `num_batches_tracked` (int64 in PyTorch) is stored as f32.

use crate::io::safetensors::{Data, NamedTensor};
use crate::{Error, Result, Tensor};
use std::collections::BTreeMap;
use std::path::Path;

/// A tensor read from a file, in its stored element type.
#[derive(Debug, Clone, PartialEq)]
pub enum AnyTensor {
    /// float32.
    F32(Tensor<f32>),
    /// float64.
    F64(Tensor<f64>),
    /// int64 (e.g. `num_batches_tracked`).
    I64(Tensor<i64>),
}

impl AnyTensor {
    /// The shape.
    pub fn shape(&self) -> &[usize] {
        match self {
            AnyTensor::F32(t) => t.shape(),
            AnyTensor::F64(t) => t.shape(),
            AnyTensor::I64(t) => t.shape(),
        }
    }
}

/// Parse safetensors bytes (`origin` names the source in errors). Accepts
/// F32, F64 and I64 tensors; other dtypes are a format error naming the
/// tensor. Returns the tensors sorted by name.
pub fn parse_safetensors(bytes: &[u8], origin: &str) -> Result<Vec<(String, AnyTensor)>> {
    parse_safetensors_limited(bytes, origin, crate::base::limits::Limits::global())
}

/// [`parse_safetensors`] with each tensor's element count bounded by
/// `limits.max_tensor_elements` (checked from the header).
pub fn parse_safetensors_limited(
    bytes: &[u8],
    origin: &str,
    limits: &crate::base::limits::Limits,
) -> Result<Vec<(String, AnyTensor)>> {
    let parsed = crate::io::safetensors::parse(bytes, origin, limits)?;
    let mut out = Vec::with_capacity(parsed.tensors.len());
    for NamedTensor { name, shape, data } in parsed.tensors {
        let t = match data {
            Data::F32(v) => AnyTensor::F32(Tensor::from_vec(&shape, v)?),
            Data::F64(v) => AnyTensor::F64(Tensor::from_vec(&shape, v)?),
            Data::I64(v) => AnyTensor::I64(Tensor::from_vec(&shape, v)?),
            other => {
                return Err(Error::format(
                    origin,
                    format!(
                        "tensor {name}: unsupported dtype {} (F32, F64, I64)",
                        other.dtype_name()
                    ),
                ))
            }
        };
        out.push((name, t));
    }
    Ok(out)
}

/// Read a safetensors file (see [`parse_safetensors`]).
pub fn read_safetensors(path: &Path) -> Result<Vec<(String, AnyTensor)>> {
    let bytes = crate::io::fs::read_file_bounded(path)?;
    parse_safetensors(&bytes, &path.display().to_string())
}

/// Serialize named tensors to safetensors bytes.
pub fn safetensors_bytes(tensors: &[(String, AnyTensor)]) -> Result<Vec<u8>> {
    let named: Vec<NamedTensor> = tensors
        .iter()
        .map(|(name, t)| NamedTensor {
            name: name.clone(),
            shape: t.shape().to_vec(),
            data: match t {
                AnyTensor::F32(t) => Data::F32(t.data().to_vec()),
                AnyTensor::F64(t) => Data::F64(t.data().to_vec()),
                AnyTensor::I64(t) => Data::I64(t.data().to_vec()),
            },
        })
        .collect();
    crate::io::safetensors::serialize(&named, None)
}

/// Write named tensors to a safetensors file.
pub fn write_safetensors(path: &Path, tensors: &[(String, AnyTensor)]) -> Result<()> {
    let bytes = safetensors_bytes(tensors)?;
    // Atomic (temporary file + rename): never a partial output.
    crate::io::fs::write_atomic(path, &bytes)
}

/// Named f32 tensors of a checkpoint, sorted by name.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct StateDict {
    tensors: BTreeMap<String, Tensor<f32>>,
}

/// Strip one leading `module.` (DataParallel) from a key.
fn strip_module(name: &str) -> &str {
    name.strip_prefix("module.").unwrap_or(name)
}

impl StateDict {
    /// An empty state dict.
    pub fn new() -> Self {
        Self::default()
    }

    /// Insert (or replace) a tensor.
    pub fn insert(&mut self, name: &str, t: Tensor<f32>) {
        self.tensors.insert(name.to_string(), t);
    }

    /// Remove a tensor, returning it.
    pub fn remove(&mut self, name: &str) -> Option<Tensor<f32>> {
        self.tensors.remove(name)
    }

    /// A tensor by name.
    pub fn get(&self, name: &str) -> Option<&Tensor<f32>> {
        self.tensors.get(name)
    }

    /// A tensor by name, mutable.
    pub fn get_mut(&mut self, name: &str) -> Option<&mut Tensor<f32>> {
        self.tensors.get_mut(name)
    }

    /// The names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.keys().map(|s| s.as_str())
    }

    /// Number of tensors.
    pub fn len(&self) -> usize {
        self.tensors.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.tensors.is_empty()
    }

    /// Total number of elements.
    pub fn numel(&self) -> usize {
        self.tensors.values().map(|t| t.len()).sum()
    }

    /// Build from named tensors of any stored type: F32 kept, I64 (only
    /// `num_batches_tracked`) converted to f32; a `module.` prefix is
    /// stripped; a duplicate name after stripping is an error.
    pub fn from_any(tensors: Vec<(String, AnyTensor)>, origin: &str) -> Result<Self> {
        let mut sd = StateDict::new();
        for (name, t) in tensors {
            let key = strip_module(&name).to_string();
            let t = match t {
                AnyTensor::F32(t) => t,
                AnyTensor::I64(t) if key.ends_with("num_batches_tracked") => t.map(|v| v as f32),
                other => {
                    return Err(Error::format(
                        origin,
                        format!(
                            "tensor {name}: expected float32, got {}",
                            match other {
                                AnyTensor::F64(_) => "float64",
                                _ => "int64",
                            }
                        ),
                    ))
                }
            };
            if sd.tensors.insert(key.clone(), t).is_some() {
                return Err(Error::format(origin, format!("duplicate tensor {key}")));
            }
        }
        Ok(sd)
    }

    /// Load by content: a zip file (`PK\x03\x04`) is read as a `torch.save`
    /// checkpoint (its `state_dict` entry, or the top-level dict if it holds
    /// tensors), anything else as safetensors.
    pub fn load(path: &Path) -> Result<StateDict> {
        let bytes = crate::io::fs::read_file_bounded(path)?;
        Self::from_bytes(&bytes, &path.display().to_string())
    }

    /// [`StateDict::load`] from bytes in memory.
    pub fn from_bytes(bytes: &[u8], origin: &str) -> Result<StateDict> {
        Self::from_bytes_limited(bytes, origin, crate::base::limits::Limits::global())
    }

    /// [`StateDict::from_bytes`] under explicit limits (the fuzzing entry
    /// point; see [`super::pth::read_torch_zip_limited`] and
    /// [`parse_safetensors_limited`]).
    pub fn from_bytes_limited(
        bytes: &[u8],
        origin: &str,
        limits: &crate::base::limits::Limits,
    ) -> Result<StateDict> {
        if bytes.starts_with(b"PK\x03\x04") {
            let tensors = super::pth::read_torch_zip_limited(bytes, origin, limits)?;
            Self::from_any(tensors, origin)
        } else {
            let parsed = parse_safetensors_limited(bytes, origin, limits).map_err(|e| {
                let torchy = [".pth", ".tar", ".pt", ".ckpt"]
                    .iter()
                    .any(|x| origin.ends_with(x));
                let hint = if torchy {
                    "not a zip, so not a torch.save checkpoint of torch >= 1.6 \
                     (is this a safetensors file, or a legacy torch.save? re-save it with \
                     torch.save(sd, path) or safetensors.torch.save_file)"
                } else {
                    "not a zip (read as safetensors): is this a checkpoint .pth.tar or a safetensors file?"
                };
                Error::format(origin, format!("{e}; {hint}"))
            })?;
            Self::from_any(parsed, origin)
        }
    }

    /// The layout the tensors imply, in words (`--arch` and
    /// `--width-divisor`): the stem width gives the divisor (64 / width),
    /// a `conv3` in the blocks a bottleneck (resnet50), the block count of
    /// `layer3` resnet18 (2) or resnet34 (6). `None` when the stem tensor
    /// is absent (not the FocalPose layout).
    pub fn layout_hint(&self) -> Option<String> {
        let stem = self.get("backbone.backbone.0.weight")?;
        let width = *stem.shape().first()?;
        let bottleneck = self.get("backbone.backbone.4.0.conv3.weight").is_some();
        let layer3 = (0..64)
            .take_while(|b| {
                self.get(&format!("backbone.backbone.6.{b}.conv1.weight"))
                    .is_some()
            })
            .count();
        let arch = match (bottleneck, layer3) {
            (true, _) => "resnet50",
            (false, 2) => "resnet18",
            (false, _) => "resnet34",
        };
        let div = if width > 0 && 64 % width == 0 {
            format!("--width-divisor {}", 64 / width)
        } else {
            format!("a stem width of {width} (no integer --width-divisor)")
        };
        Some(format!(
            "the checkpoint's shapes imply --arch {arch} with {div} (stem width {width}, {layer3} blocks in layer3)"
        ))
    }

    /// `e` (an error building a network from this state dict, read from
    /// `path`) with the file named and the implied layout as a hint.
    pub fn explain(&self, path: &Path, e: Error) -> Error {
        let hint = self.layout_hint().unwrap_or_else(|| {
            "no tensor backbone.backbone.0.weight: not the FocalPose layout \
             (keys backbone.backbone.N..., pose_fc, focal_length_fc)"
                .to_string()
        });
        match e {
            Error::Shape { .. } | Error::Missing { .. } => Error::invalid(
                format!("weights {}", path.display()),
                format!("{e}; {hint}"),
            ),
            other => other,
        }
    }

    /// Save as safetensors (F32 for every tensor).
    pub fn save_safetensors(&self, path: &Path) -> Result<()> {
        let v: Vec<(String, AnyTensor)> = self
            .tensors
            .iter()
            .map(|(k, t)| (k.clone(), AnyTensor::F32(t.clone())))
            .collect();
        write_safetensors(path, &v)
    }
}
