//! Stage dumps, the oracle interface (SPEC 9).
//!
//! A dump is one safetensors file holding every intermediate tensor of a run
//! under a stable name (`init/TCO`, `iter01/crop`, ...). safetensors stores
//! tensors sorted by dtype and name, so the pipeline order is recorded in the
//! metadata. The metadata has exactly one key, `focalpose`, whose value is a
//! JSON object `{"crate_version", "profile", "config", "order", ...}`: a
//! single key keeps the file's bytes deterministic (the format's metadata
//! map is unordered).
//!
//! Architecture invariant: a dump's bytes depend only on the run's inputs,
//! never on the thread count or the wall clock.

pub mod compare;
pub mod report;

use std::borrow::Cow;
use std::collections::HashMap;
use std::path::Path;

use safetensors::tensor::{Dtype, TensorView, View};
use serde_json::Value;

use crate::{Error, Real, Result, Tensor};

/// Element data of one dumped tensor.
#[derive(Debug, Clone, PartialEq)]
pub enum DumpData {
    F32(Vec<f32>),
    F64(Vec<f64>),
    U8(Vec<u8>),
    U32(Vec<u32>),
}

impl DumpData {
    /// Number of elements.
    pub fn len(&self) -> usize {
        match self {
            DumpData::F32(v) => v.len(),
            DumpData::F64(v) => v.len(),
            DumpData::U8(v) => v.len(),
            DumpData::U32(v) => v.len(),
        }
    }
    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// The safetensors dtype name.
    pub fn dtype_name(&self) -> &'static str {
        match self {
            DumpData::F32(_) => "F32",
            DumpData::F64(_) => "F64",
            DumpData::U8(_) => "U8",
            DumpData::U32(_) => "U32",
        }
    }
    fn dtype(&self) -> Dtype {
        match self {
            DumpData::F32(_) => Dtype::F32,
            DumpData::F64(_) => Dtype::F64,
            DumpData::U8(_) => Dtype::U8,
            DumpData::U32(_) => Dtype::U32,
        }
    }
    /// Every element widened to f64 (exact for all four types).
    pub fn to_f64(&self) -> Vec<f64> {
        match self {
            DumpData::F32(v) => v.iter().map(|&x| x as f64).collect(),
            DumpData::F64(v) => v.clone(),
            DumpData::U8(v) => v.iter().map(|&x| x as f64).collect(),
            DumpData::U32(v) => v.iter().map(|&x| x as f64).collect(),
        }
    }
    fn to_le_bytes(&self) -> Vec<u8> {
        let mut out = Vec::new();
        match self {
            DumpData::F32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            DumpData::F64(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
            DumpData::U8(v) => out.extend_from_slice(v),
            DumpData::U32(v) => v
                .iter()
                .for_each(|x| out.extend_from_slice(&x.to_le_bytes())),
        }
        out
    }
}

/// One named tensor of a dump.
#[derive(Debug, Clone, PartialEq)]
pub struct DumpTensor {
    pub name: String,
    pub shape: Vec<usize>,
    pub data: DumpData,
}

struct Bytes {
    dtype: Dtype,
    shape: Vec<usize>,
    bytes: Vec<u8>,
}

impl View for &Bytes {
    fn dtype(&self) -> Dtype {
        self.dtype
    }
    fn shape(&self) -> &[usize] {
        &self.shape
    }
    fn data(&self) -> Cow<'_, [u8]> {
        Cow::Borrowed(&self.bytes)
    }
    fn data_len(&self) -> usize {
        self.bytes.len()
    }
}

/// An ordered collection of named tensors plus run metadata (SPEC 9).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Dump {
    tensors: Vec<DumpTensor>,
    /// JSON metadata: profile, config, crate version and anything else the
    /// producer records. `order` is added on write.
    pub meta: serde_json::Map<String, Value>,
}

/// Conversion of a tensor into dump data (implemented for f32, f64, u8, u32).
pub trait IntoDumpData: Copy {
    fn into_dump(v: Vec<Self>) -> DumpData;
}
impl IntoDumpData for f32 {
    fn into_dump(v: Vec<Self>) -> DumpData {
        DumpData::F32(v)
    }
}
impl IntoDumpData for f64 {
    fn into_dump(v: Vec<Self>) -> DumpData {
        DumpData::F64(v)
    }
}
impl IntoDumpData for u8 {
    fn into_dump(v: Vec<Self>) -> DumpData {
        DumpData::U8(v)
    }
}
impl IntoDumpData for u32 {
    fn into_dump(v: Vec<Self>) -> DumpData {
        DumpData::U32(v)
    }
}

impl Dump {
    /// An empty dump with the crate version recorded.
    pub fn new() -> Self {
        let mut meta = serde_json::Map::new();
        meta.insert(
            "crate_version".into(),
            Value::String(env!("CARGO_PKG_VERSION").into()),
        );
        Dump {
            tensors: Vec::new(),
            meta,
        }
    }

    /// Append a tensor; a name already present is replaced in place.
    pub fn push<E: IntoDumpData>(&mut self, name: &str, shape: &[usize], data: Vec<E>) {
        let t = DumpTensor {
            name: name.to_string(),
            shape: shape.to_vec(),
            data: E::into_dump(data),
        };
        if let Some(slot) = self.tensors.iter_mut().find(|x| x.name == name) {
            *slot = t;
        } else {
            self.tensors.push(t);
        }
    }

    /// Append a [`Tensor`].
    pub fn push_tensor<E: IntoDumpData>(&mut self, name: &str, t: &Tensor<E>) {
        self.push(name, t.shape(), t.data().to_vec());
    }

    /// Append a scalar-typed slice as a 1-D tensor.
    pub fn push_values<T: Real + IntoDumpData>(&mut self, name: &str, v: &[T]) {
        self.push(name, &[v.len()], v.to_vec());
    }

    /// The tensors in pipeline order.
    pub fn tensors(&self) -> &[DumpTensor] {
        &self.tensors
    }

    /// A tensor by name.
    pub fn get(&self, name: &str) -> Option<&DumpTensor> {
        self.tensors.iter().find(|t| t.name == name)
    }

    /// A float tensor by name as f64 values, or an error naming it.
    pub fn get_f64(&self, name: &str) -> Result<Vec<f64>> {
        self.get(name)
            .map(|t| t.data.to_f64())
            .ok_or_else(|| Error::Missing {
                what: format!("dump tensor {name}"),
            })
    }

    /// Serialise to safetensors bytes (deterministic).
    pub fn to_bytes(&self) -> Result<Vec<u8>> {
        let mut meta = self.meta.clone();
        meta.insert(
            "order".into(),
            Value::Array(
                self.tensors
                    .iter()
                    .map(|t| Value::String(t.name.clone()))
                    .collect(),
            ),
        );
        let meta_str = serde_json::to_string(&Value::Object(meta))
            .map_err(|e| Error::format("dump metadata", e.to_string()))?;
        let mut info = HashMap::new();
        info.insert("focalpose".to_string(), meta_str);
        let bytes: Vec<(String, Bytes)> = self
            .tensors
            .iter()
            .map(|t| {
                (
                    t.name.clone(),
                    Bytes {
                        dtype: t.data.dtype(),
                        shape: t.shape.clone(),
                        bytes: t.data.to_le_bytes(),
                    },
                )
            })
            .collect();
        safetensors::serialize(bytes.iter().map(|(n, b)| (n.as_str(), b)), Some(info))
            .map_err(|e| Error::format("dump", e.to_string()))
    }

    /// Write atomically: a temporary file in the same folder, then rename.
    pub fn write(&self, path: &Path) -> Result<()> {
        write_atomic(path, &self.to_bytes()?)
    }

    /// Parse safetensors bytes; `source` names the input in errors.
    pub fn from_bytes(bytes: &[u8], source: &str) -> Result<Self> {
        Self::from_bytes_limited(bytes, source, crate::base::limits::Limits::global())
    }

    /// [`Dump::from_bytes`] with each tensor's element count bounded by
    /// `limits.max_tensor_elements` (checked from the header).
    pub fn from_bytes_limited(
        bytes: &[u8],
        source: &str,
        limits: &crate::base::limits::Limits,
    ) -> Result<Self> {
        let st = safetensors::SafeTensors::deserialize(bytes)
            .map_err(|e| Error::format(source, format!("not a valid safetensors file: {e}")))?;
        let (_, header) = safetensors::SafeTensors::read_metadata(bytes)
            .map_err(|e| Error::format(source, e.to_string()))?;
        let mut meta = serde_json::Map::new();
        if let Some(m) = header.metadata() {
            if let Some(s) = m.get("focalpose") {
                match serde_json::from_str::<Value>(s) {
                    Ok(Value::Object(o)) => meta = o,
                    _ => {
                        return Err(Error::format(
                            source,
                            "metadata key 'focalpose' is not a JSON object",
                        ))
                    }
                }
            }
        }
        // Pipeline order from the metadata; names it does not list follow,
        // sorted.
        // (Sets keep this linear: a hostile header may list millions of
        // names.)
        let present: std::collections::HashSet<&str> = st.names().into_iter().collect();
        let mut names: Vec<String> = Vec::new();
        let mut seen: std::collections::HashSet<&str> = std::collections::HashSet::new();
        if let Some(Value::Array(order)) = meta.get("order") {
            for v in order {
                if let Value::String(s) = v {
                    if present.contains(s.as_str()) && seen.insert(s.as_str()) {
                        names.push(s.clone());
                    }
                }
            }
        }
        let mut rest: Vec<String> = present
            .iter()
            .filter(|n| !seen.contains(*n))
            .map(|s| s.to_string())
            .collect();
        rest.sort();
        names.extend(rest);
        meta.remove("order");
        let mut tensors = Vec::with_capacity(names.len());
        for name in names {
            let view: TensorView = st
                .tensor(&name)
                .map_err(|e| Error::format(source, format!("tensor {name}: {e}")))?;
            let numel = view
                .shape()
                .iter()
                .try_fold(1u64, |a, &d| a.checked_mul(d as u64))
                .unwrap_or(u64::MAX);
            crate::base::limits::Limits::check(
                format!("{source}: elements of tensor {name}"),
                limits.max_tensor_elements,
                numel,
            )?;
            let raw = view.data();
            let data = match view.dtype() {
                Dtype::F32 => DumpData::F32(
                    raw.chunks_exact(4)
                        .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
                Dtype::F64 => DumpData::F64(
                    raw.chunks_exact(8)
                        .map(|c| f64::from_le_bytes(c.try_into().unwrap_or([0; 8])))
                        .collect(),
                ),
                Dtype::U8 => DumpData::U8(raw.to_vec()),
                Dtype::U32 => DumpData::U32(
                    raw.chunks_exact(4)
                        .map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]]))
                        .collect(),
                ),
                other => {
                    return Err(Error::format(
                        source,
                        format!("tensor {name}: unsupported dtype {other:?} (F32, F64, U8, U32)"),
                    ))
                }
            };
            tensors.push(DumpTensor {
                name,
                shape: view.shape().to_vec(),
                data,
            });
        }
        Ok(Dump { tensors, meta })
    }

    /// Read a dump file.
    pub fn read(path: &Path) -> Result<Self> {
        let l = crate::base::limits::Limits::global();
        let bytes = crate::io::checkpoint::read_file_bounded_by(path, l.max_file_bytes)?;
        Self::from_bytes_limited(&bytes, &path.display().to_string(), l)
    }
}

/// Write `bytes` to `path` through a temporary file in the same folder and a
/// rename, so no half-written output is ever left at `path`.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<()> {
    use std::io::Write;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => std::path::PathBuf::from("."),
    };
    let name = path.file_name().ok_or_else(|| {
        Error::invalid(
            "output path",
            format!("{} has no file name", path.display()),
        )
    })?;
    let tmp = dir.join(format!(
        ".{}.tmp{}",
        name.to_string_lossy(),
        std::process::id()
    ));
    let result = (|| {
        let mut f = std::fs::File::create(&tmp)?;
        f.write_all(bytes)?;
        f.sync_all()?;
        std::fs::rename(&tmp, path)
    })();
    if let Err(e) = result {
        let _ = std::fs::remove_file(&tmp);
        return Err(Error::io(path, e));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn round_trip_keeps_order_and_bits() {
        let mut d = Dump::new();
        d.meta
            .insert("profile".into(), Value::String("paper".into()));
        d.push("zeta", &[2], vec![1.5f32, -0.0]);
        d.push("alpha", &[1, 2], vec![f64::MIN_POSITIVE, 3.0]);
        d.push("mid", &[3], vec![1u8, 2, 255]);
        d.push("ids", &[1], vec![u32::MAX]);
        let b = d.to_bytes().unwrap();
        assert_eq!(b, d.to_bytes().unwrap());
        let r = Dump::from_bytes(&b, "mem").unwrap();
        assert_eq!(r.tensors(), d.tensors());
        assert_eq!(r.meta.get("profile"), d.meta.get("profile"));
    }
    #[test]
    fn garbage_is_a_format_error() {
        let e = Dump::from_bytes(b"\x05\0\0\0\0\0\0\0{}", "x.safetensors").unwrap_err();
        assert!(matches!(e, Error::Format { .. }), "{e}");
        let e = Dump::from_bytes(b"", "x.safetensors").unwrap_err();
        assert!(e.to_string().contains("x.safetensors"));
    }
}
