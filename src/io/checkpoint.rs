//! State dicts (SPEC 3 checkpoint layout) and safetensors I/O.
//!
//! A [`StateDict`] maps tensor names to f32 tensors. It loads by content
//! from either a safetensors file or a `torch.save` zip checkpoint
//! (`checkpoint.pth.tar`, read by [`super::pth`] without executing any
//! pickle code). A `module.` prefix (DataParallel) is stripped.
//! `num_batches_tracked` (int64 in PyTorch) is stored as f32.

use crate::{Error, Result, Tensor};
use safetensors::{Dtype, SafeTensors};
use std::collections::BTreeMap;
use std::path::Path;

/// Largest file this module reads into memory (4 GiB).
pub const MAX_FILE_BYTES: u64 = 1 << 32;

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

/// Read a whole file, refusing files over [`MAX_FILE_BYTES`].
pub fn read_file_bounded(path: &Path) -> Result<Vec<u8>> {
    read_file_bounded_by(path, crate::base::limits::Limits::global().max_file_bytes)
}

/// Read a whole file, refusing files over `limit` bytes (checked from the
/// file's metadata before reading; a file that grows while being read is
/// cut at `limit + 1` bytes and refused).
pub fn read_file_bounded_by(path: &Path, limit: u64) -> Result<Vec<u8>> {
    use std::io::Read;
    let meta = std::fs::metadata(path).map_err(|e| Error::io(path, e))?;
    let too_big = |got: u64| Error::Limit {
        what: format!("file size of {}", path.display()),
        limit,
        got,
    };
    if meta.len() > limit {
        return Err(too_big(meta.len()));
    }
    let f = std::fs::File::open(path).map_err(|e| Error::io(path, e))?;
    let mut buf = Vec::with_capacity(meta.len() as usize);
    f.take(limit.saturating_add(1))
        .read_to_end(&mut buf)
        .map_err(|e| Error::io(path, e))?;
    if buf.len() as u64 > limit {
        return Err(too_big(buf.len() as u64));
    }
    Ok(buf)
}

fn le_vec<T: Copy, const N: usize>(bytes: &[u8], f: impl Fn([u8; N]) -> T) -> Vec<T> {
    bytes
        .chunks_exact(N)
        .map(|c| f(c.try_into().expect("chunk size")))
        .collect()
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
    let st = SafeTensors::deserialize(bytes)
        .map_err(|e| Error::format(origin, format!("invalid safetensors: {e}")))?;
    let mut out = Vec::new();
    let mut names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
    names.sort();
    for name in names {
        let v = st
            .tensor(&name)
            .map_err(|e| Error::format(origin, format!("tensor {name}: {e}")))?;
        let shape = v.shape().to_vec();
        let numel = shape
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d as u64))
            .unwrap_or(u64::MAX);
        crate::base::limits::Limits::check(
            format!("{origin}: elements of tensor {name}"),
            limits.max_tensor_elements,
            numel,
        )?;
        let d = v.data();
        let t = match v.dtype() {
            Dtype::F32 => AnyTensor::F32(Tensor::from_vec(&shape, le_vec(d, f32::from_le_bytes))?),
            Dtype::F64 => AnyTensor::F64(Tensor::from_vec(&shape, le_vec(d, f64::from_le_bytes))?),
            Dtype::I64 => AnyTensor::I64(Tensor::from_vec(&shape, le_vec(d, i64::from_le_bytes))?),
            other => {
                return Err(Error::format(
                    origin,
                    format!("tensor {name}: unsupported dtype {other:?}"),
                ))
            }
        };
        out.push((name, t));
    }
    Ok(out)
}

/// Read a safetensors file (see [`parse_safetensors`]).
pub fn read_safetensors(path: &Path) -> Result<Vec<(String, AnyTensor)>> {
    let bytes = read_file_bounded(path)?;
    parse_safetensors(&bytes, &path.display().to_string())
}

/// Serialize named tensors to safetensors bytes.
pub fn safetensors_bytes(tensors: &[(String, AnyTensor)]) -> Result<Vec<u8>> {
    let mut raw: Vec<(String, Dtype, Vec<usize>, Vec<u8>)> = Vec::new();
    for (name, t) in tensors {
        let (dt, bytes): (Dtype, Vec<u8>) = match t {
            AnyTensor::F32(t) => (
                Dtype::F32,
                t.data().iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            AnyTensor::F64(t) => (
                Dtype::F64,
                t.data().iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
            AnyTensor::I64(t) => (
                Dtype::I64,
                t.data().iter().flat_map(|v| v.to_le_bytes()).collect(),
            ),
        };
        raw.push((name.clone(), dt, t.shape().to_vec(), bytes));
    }
    let views = raw
        .iter()
        .map(|(n, dt, s, b)| {
            safetensors::tensor::TensorView::new(*dt, s.clone(), b)
                .map(|v| (n.clone(), v))
                .map_err(|e| Error::invalid("safetensors tensor", format!("{n}: {e}")))
        })
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, None)
        .map_err(|e| Error::invalid("safetensors serialization", e.to_string()))
}

/// Write named tensors to a safetensors file.
pub fn write_safetensors(path: &Path, tensors: &[(String, AnyTensor)]) -> Result<()> {
    let bytes = safetensors_bytes(tensors)?;
    // Atomic (temporary file + rename): never a partial output.
    crate::dump::write_atomic(path, &bytes)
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
        let bytes = read_file_bounded(path)?;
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
            Self::from_any(parse_safetensors_limited(bytes, origin, limits)?, origin)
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
