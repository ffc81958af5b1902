//! The safetensors codec of the crate: dumps, checkpoints and the renderer's
//! raw outputs all read and write through [`parse`] and [`serialize`], and
//! every little-endian conversion of the crate is here.
//!
//! Element counts are bounded from the header (`max_tensor_elements`)
//! before any element is converted. Tensors come back sorted by name;
//! callers that keep another order record it in the metadata.

use std::collections::HashMap;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use crate::base::limits::Limits;
use crate::{Error, Result};

/// Element data of one tensor, in its stored type.
#[derive(Debug, Clone, PartialEq)]
pub enum Data {
    /// float32.
    F32(Vec<f32>),
    /// float64.
    F64(Vec<f64>),
    /// uint8 (pictures, masks).
    U8(Vec<u8>),
    /// uint32 (triangle ids).
    U32(Vec<u32>),
    /// int64 (e.g. `num_batches_tracked` of a checkpoint).
    I64(Vec<i64>),
}

/// Little-endian decoding of `N`-byte elements (the tail that does not fill
/// an element is ignored; safetensors' own checks rule it out).
pub fn from_le<T, const N: usize>(bytes: &[u8], f: impl Fn([u8; N]) -> T) -> Vec<T> {
    bytes
        .chunks_exact(N)
        .map(|c| {
            let mut a = [0u8; N];
            a.copy_from_slice(c);
            f(a)
        })
        .collect()
}

/// Little-endian encoding of `N`-byte elements.
pub fn to_le<T: Copy, const N: usize>(v: &[T], f: impl Fn(T) -> [u8; N]) -> Vec<u8> {
    let mut out = Vec::with_capacity(v.len() * N);
    for &x in v {
        out.extend_from_slice(&f(x));
    }
    out
}

impl Data {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            Data::F32(v) => v.len(),
            Data::F64(v) => v.len(),
            Data::U8(v) => v.len(),
            Data::U32(v) => v.len(),
            Data::I64(v) => v.len(),
        }
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The safetensors dtype.
    pub fn dtype(&self) -> Dtype {
        match self {
            Data::F32(_) => Dtype::F32,
            Data::F64(_) => Dtype::F64,
            Data::U8(_) => Dtype::U8,
            Data::U32(_) => Dtype::U32,
            Data::I64(_) => Dtype::I64,
        }
    }
    /// The safetensors dtype name.
    pub fn dtype_name(&self) -> &'static str {
        match self {
            Data::F32(_) => "F32",
            Data::F64(_) => "F64",
            Data::U8(_) => "U8",
            Data::U32(_) => "U32",
            Data::I64(_) => "I64",
        }
    }
    /// Every element widened to f64 (exact except for `|i64| > 2^53`).
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            Data::F32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::F64(v) => v.clone(),
            Data::U8(v) => v.iter().map(|&x| x as f64).collect(),
            Data::U32(v) => v.iter().map(|&x| x as f64).collect(),
            Data::I64(v) => v.iter().map(|&x| x as f64).collect(),
        }
    }
    /// The stored bytes (little-endian).
    pub fn to_le_bytes(&self) -> Vec<u8> {
        match self {
            Data::F32(v) => to_le(v, f32::to_le_bytes),
            Data::F64(v) => to_le(v, f64::to_le_bytes),
            Data::U8(v) => v.clone(),
            Data::U32(v) => to_le(v, u32::to_le_bytes),
            Data::I64(v) => to_le(v, i64::to_le_bytes),
        }
    }
    fn from_view(v: &TensorView<'_>, origin: &str, name: &str) -> Result<Data> {
        let d = v.data();
        Ok(match v.dtype() {
            Dtype::F32 => Data::F32(from_le(d, f32::from_le_bytes)),
            Dtype::F64 => Data::F64(from_le(d, f64::from_le_bytes)),
            Dtype::U8 => Data::U8(d.to_vec()),
            Dtype::U32 => Data::U32(from_le(d, u32::from_le_bytes)),
            Dtype::I64 => Data::I64(from_le(d, i64::from_le_bytes)),
            other => {
                return Err(Error::format(
                    origin,
                    format!("tensor {name}: unsupported dtype {other:?} (F32, F64, U8, U32, I64)"),
                ))
            }
        })
    }
}

/// One named tensor.
#[derive(Debug, Clone, PartialEq)]
pub struct NamedTensor {
    /// The tensor's name in the file.
    pub name: String,
    /// Its shape.
    pub shape: Vec<usize>,
    /// Its elements, row-major.
    pub data: Data,
}

/// A parsed file: tensors sorted by name and the string metadata.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Parsed {
    /// The tensors, sorted by name.
    pub tensors: Vec<NamedTensor>,
    /// The `__metadata__` map, when present.
    pub metadata: Option<HashMap<String, String>>,
}

/// Parse safetensors bytes (`origin` names the source in errors), each
/// tensor's element count bounded by `limits.max_tensor_elements`.
pub fn parse(bytes: &[u8], origin: &str, limits: &Limits) -> Result<Parsed> {
    let st = SafeTensors::deserialize(bytes).map_err(|e| {
        let hint = if bytes.starts_with(b"PK\x03\x04") {
            " (this is a zip archive: a torch.save checkpoint is read as .pth/.pth.tar weights)"
        } else {
            ""
        };
        Error::format(origin, format!("not a valid safetensors file: {e}{hint}"))
    })?;
    let (_, header) =
        SafeTensors::read_metadata(bytes).map_err(|e| Error::format(origin, e.to_string()))?;
    let mut names: Vec<String> = st.names().into_iter().map(|s| s.to_string()).collect();
    names.sort();
    let mut tensors = Vec::with_capacity(names.len());
    for name in names {
        let v = st
            .tensor(&name)
            .map_err(|e| Error::format(origin, format!("tensor {name}: {e}")))?;
        let numel = v
            .shape()
            .iter()
            .try_fold(1u64, |a, &d| a.checked_mul(d as u64))
            .unwrap_or(u64::MAX);
        Limits::check(
            format!("{origin}: elements of tensor {name}"),
            limits.max_tensor_elements,
            numel,
        )?;
        let data = Data::from_view(&v, origin, &name)?;
        tensors.push(NamedTensor {
            shape: v.shape().to_vec(),
            name,
            data,
        });
    }
    Ok(Parsed {
        tensors,
        metadata: header.metadata().clone(),
    })
}

/// Serialise named tensors (and optional string metadata) to safetensors
/// bytes. The bytes depend only on the tensors and the metadata.
pub fn serialize(
    tensors: &[NamedTensor],
    metadata: Option<HashMap<String, String>>,
) -> Result<Vec<u8>> {
    let raw: Vec<Vec<u8>> = tensors.iter().map(|t| t.data.to_le_bytes()).collect();
    let views = tensors
        .iter()
        .zip(&raw)
        .map(|(t, b)| {
            TensorView::new(t.data.dtype(), t.shape.clone(), b)
                .map(|v| (t.name.clone(), v))
                .map_err(|e| Error::invalid("safetensors tensor", format!("{}: {e}", t.name)))
        })
        .collect::<Result<Vec<_>>>()?;
    safetensors::serialize(views, metadata)
        .map_err(|e| Error::invalid("safetensors serialization", e.to_string()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_every_dtype() {
        let t = |name: &str, data: Data| NamedTensor {
            name: name.into(),
            shape: vec![data.len()],
            data,
        };
        let ts = vec![
            t("a", Data::F32(vec![1.5, -0.0, f32::MIN_POSITIVE])),
            t("b", Data::F64(vec![f64::MAX])),
            t("c", Data::U8(vec![0, 255])),
            t("d", Data::U32(vec![u32::MAX])),
            t("e", Data::I64(vec![i64::MIN, 7])),
        ];
        let b = serialize(&ts, None).unwrap();
        let p = parse(&b, "mem", &Limits::default()).unwrap();
        assert_eq!(p.tensors, ts);
    }

    #[test]
    fn zip_gets_a_hint() {
        let e = parse(b"PK\x03\x04rest", "w.safetensors", &Limits::default()).unwrap_err();
        assert!(e.to_string().contains("zip archive"), "{e}");
    }
}
