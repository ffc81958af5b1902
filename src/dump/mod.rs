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
//!
//! A [`Dump`] holds its tensors in memory; a [`DumpWriter`] sends each one
//! to disk as it is pushed (the CLI's `run --dump`: memory independent of
//! the iteration count) and writes the same bytes.

pub mod compare;
pub mod names;
pub mod report;

use std::collections::HashMap;
use std::path::Path;

use serde_json::Value;

use crate::{Error, Real, Result, Tensor};

/// Element data of one dumped tensor (the crate's safetensors element type).
pub use crate::io::safetensors::Data as DumpData;
/// One named tensor of a dump.
pub use crate::io::safetensors::NamedTensor as DumpTensor;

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
    /// Wrap a vector of elements as dump data.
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
        let info = metadata_info(&self.meta, self.tensors.iter().map(|t| t.name.as_str()))?;
        crate::io::safetensors::serialize(&self.tensors, Some(info))
    }

    /// Write atomically: a temporary file in the same folder, then rename.
    pub fn write(&self, path: &Path) -> Result<()> {
        crate::io::fs::write_atomic(path, &self.to_bytes()?)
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
        let parsed = crate::io::safetensors::parse(bytes, source, limits)?;
        let names: Vec<&str> = parsed.tensors.iter().map(|t| t.name.as_str()).collect();
        let (meta, order) = meta_and_order(parsed.metadata.as_ref(), &names, source)?;
        let mut by_name: HashMap<String, DumpTensor> = parsed
            .tensors
            .into_iter()
            .map(|t| (t.name.clone(), t))
            .collect();
        let tensors = order.iter().filter_map(|n| by_name.remove(n)).collect();
        Ok(Dump { tensors, meta })
    }

    /// Read a dump file whole, bounded by `max_file_bytes` (through
    /// [`DumpIndex`]: the tensors are held once, never next to a copy of
    /// the file's bytes). Larger dumps are read tensor by tensor with
    /// [`DumpIndex::open`].
    pub fn read(path: &Path) -> Result<Self> {
        let l = crate::base::limits::Limits::global();
        DumpIndex::open_within(path, l.max_file_bytes)?.load_where(|_| true)
    }
}

/// The metadata object (key `focalpose`, its JSON bounded by
/// `max_json_bytes`) and the tensor order of a dump whose tensors are
/// `names` (sorted): the pipeline order of the metadata's `order`, then the
/// names it does not list, sorted.
fn meta_and_order(
    metadata: Option<&HashMap<String, String>>,
    names: &[&str],
    source: &str,
) -> Result<(serde_json::Map<String, Value>, Vec<String>)> {
    let mut meta = serde_json::Map::new();
    if let Some(s) = metadata.and_then(|m| m.get("focalpose")) {
        let l = crate::base::limits::Limits::global();
        crate::base::limits::Limits::check(
            format!("{source}: bytes of the metadata JSON"),
            l.max_json_bytes,
            s.len() as u64,
        )?;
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
    // (Sets keep this linear: a hostile header may list millions of names.)
    let mut left: std::collections::HashSet<&str> = names.iter().copied().collect();
    let mut order = Vec::with_capacity(names.len());
    if let Some(Value::Array(listed)) = meta.get("order") {
        for v in listed {
            if let Value::String(s) = v {
                if left.remove(s.as_str()) {
                    order.push(s.clone());
                }
            }
        }
    }
    // `names` is sorted: the rest follows in that order.
    order.extend(
        names
            .iter()
            .filter(|n| left.contains(*n))
            .map(|n| n.to_string()),
    );
    meta.remove("order");
    Ok((meta, order))
}

/// A dump file opened for reading tensor by tensor
/// ([`crate::io::safetensors::LazyFile`]): `compare` and `run --replay`
/// read dumps this way, so their memory follows the tensors they hold at
/// once, not the file's size (bounded by `max_dump_bytes`; each tensor by
/// `max_tensor_elements`).
pub struct DumpIndex {
    file: crate::io::safetensors::LazyFile,
    order: Vec<String>,
    /// The dump's JSON metadata (as [`Dump::meta`]).
    pub meta: serde_json::Map<String, Value>,
    origin: String,
}

impl DumpIndex {
    /// Open a dump file (at most `max_dump_bytes`) and read its header.
    pub fn open(path: &Path) -> Result<Self> {
        Self::open_within(path, crate::base::limits::Limits::global().max_dump_bytes)
    }

    /// [`DumpIndex::open`] for a file of at most `max_bytes`.
    pub fn open_within(path: &Path, max_bytes: u64) -> Result<Self> {
        let l = crate::base::limits::Limits::global();
        let file = crate::io::safetensors::LazyFile::open(path, max_bytes, l)?;
        let origin = path.display().to_string();
        let names: Vec<&str> = file.names().collect();
        let (meta, order) = meta_and_order(file.metadata().as_ref(), &names, &origin)?;
        Ok(DumpIndex {
            file,
            order,
            meta,
            origin,
        })
    }

    /// The tensor names in pipeline order.
    pub fn names(&self) -> &[String] {
        &self.order
    }

    /// True when the dump holds tensor `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.file.contains(name)
    }

    /// Read tensor `name` (`None` when absent).
    pub fn load(&self, name: &str) -> Result<Option<DumpTensor>> {
        self.file.load(name)
    }

    /// The file as errors name it.
    pub fn origin(&self) -> &str {
        &self.origin
    }

    /// A [`Dump`] of the tensors whose names `keep` accepts (in order) and
    /// the metadata.
    pub fn load_where(&self, keep: impl Fn(&str) -> bool) -> Result<Dump> {
        let mut tensors = Vec::new();
        for n in self.order.iter().filter(|n| keep(n)) {
            if let Some(t) = self.file.load(n)? {
                tensors.push(t);
            }
        }
        Ok(Dump {
            tensors,
            meta: self.meta.clone(),
        })
    }
}

/// A dump written while the run goes: every pushed tensor goes to disk at
/// once ([`crate::io::safetensors::StreamWriter`]: an anonymous scratch
/// file in the destination's folder), so a run's memory does not grow with
/// its iteration count. [`DumpWriter::finish`] writes the file, with the
/// metadata given then, atomically; its bytes are those [`Dump::write`]
/// writes for the same pushes and metadata. Dropped unfinished (an error),
/// it leaves nothing on disk.
///
/// A push that fails (a full disk) is kept: later pushes are skipped,
/// [`DumpWriter::failed`] says so and `finish` returns the error (or, once
/// it was taken with [`DumpWriter::take_error`], refuses to write a dump
/// that would silently lack tensors).
pub struct DumpWriter {
    stream: crate::io::safetensors::StreamWriter,
    error: Option<Error>,
    failed: bool,
}

impl DumpWriter {
    /// Start a dump at `path` (refused at once when `path` exists and is
    /// not a regular file).
    pub fn create(path: &Path) -> Result<Self> {
        Ok(DumpWriter {
            stream: crate::io::safetensors::StreamWriter::create(path)?,
            error: None,
            failed: false,
        })
    }

    /// Append a tensor, as [`Dump::push`] (a name already present is
    /// replaced in place).
    pub fn push<E: IntoDumpData>(&mut self, name: &str, shape: &[usize], data: Vec<E>) {
        if !self.failed {
            if let Err(e) = self.stream.push(name, shape, &E::into_dump(data)) {
                self.error = Some(e);
                self.failed = true;
            }
        }
    }

    /// True once a push has failed.
    pub fn failed(&self) -> bool {
        self.failed
    }

    /// The error of the push that failed, taken out (once).
    pub fn take_error(&mut self) -> Option<Error> {
        self.error.take()
    }

    /// Write the dump with `meta` (its `order` is the push order), or
    /// return the error of a failed push.
    pub fn finish(self, meta: &serde_json::Map<String, Value>) -> Result<()> {
        if let Some(e) = self.error {
            return Err(e);
        }
        if self.failed {
            return Err(Error::invalid(
                "dump",
                "a tensor could not be written to the dump's scratch file (reported before): \
                 no dump written",
            ));
        }
        let info = metadata_info(meta, self.stream.names())?;
        self.stream.finish(Some(info))
    }
}

/// The safetensors metadata of a dump: the one key `focalpose` holding
/// `meta` plus `order`, the tensor names in pipeline order.
fn metadata_info<'a>(
    meta: &serde_json::Map<String, Value>,
    order: impl Iterator<Item = &'a str>,
) -> Result<HashMap<String, String>> {
    let mut meta = meta.clone();
    meta.insert(
        "order".into(),
        Value::Array(order.map(|n| Value::String(n.to_string())).collect()),
    );
    let meta_str = serde_json::to_string(&Value::Object(meta))
        .map_err(|e| Error::format("dump metadata", e.to_string()))?;
    let mut info = HashMap::new();
    info.insert("focalpose".to_string(), meta_str);
    Ok(info)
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

    #[test]
    fn writer_writes_the_bytes_of_write() {
        let dir = tempfile::tempdir().unwrap();
        let mut d = Dump::new();
        d.meta
            .insert("profile".into(), Value::String("paper".into()));
        let p = dir.path().join("w.safetensors");
        let mut w = DumpWriter::create(&p).unwrap();
        fn both<E: IntoDumpData>(d: &mut Dump, w: &mut DumpWriter, name: &str, v: Vec<E>) {
            d.push(name, &[v.len()], v.clone());
            w.push(name, &[v.len()], v);
        }
        both(&mut d, &mut w, "zeta", vec![1.5f32, -0.0]);
        both(&mut d, &mut w, "alpha", vec![f64::MIN_POSITIVE, 3.0]);
        both(&mut d, &mut w, "mid", vec![1u8, 2, 255]);
        // A name pushed again is replaced in place.
        both(&mut d, &mut w, "zeta", vec![2.5f32, 1.0, 7.0]);
        both(&mut d, &mut w, "ids", vec![u32::MAX, 0]);
        assert!(!w.failed());
        w.finish(&d.meta).unwrap();
        assert_eq!(std::fs::read(&p).unwrap(), d.to_bytes().unwrap());
    }

    #[test]
    fn a_failed_push_is_kept_and_finish_returns_it() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("w.safetensors");
        let mut w = DumpWriter::create(&p).unwrap();
        w.push("bad", &[3], vec![1.0f32]);
        assert!(w.failed());
        w.push("good", &[1], vec![1.0f32]);
        let e = w.take_error().unwrap();
        assert!(e.to_string().contains("bad"), "{e}");
        assert!(w.failed());
        let e = w.finish(&serde_json::Map::new()).unwrap_err();
        assert!(e.to_string().contains("no dump written"), "{e}");
        assert!(!p.exists());
        // Not taken: finish returns the push's own error.
        let mut w = DumpWriter::create(&p).unwrap();
        w.push("bad", &[3], vec![1.0f32]);
        let e = w.finish(&serde_json::Map::new()).unwrap_err();
        assert!(e.to_string().contains("bad"), "{e}");
        assert!(!p.exists());
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 0);
    }
}
