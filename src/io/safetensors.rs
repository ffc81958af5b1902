//! The safetensors codec of the crate: dumps, checkpoints and the renderer's
//! raw outputs all read and write through [`parse`] and [`serialize`], and
//! every little-endian conversion of the crate is here.
//!
//! Writers: [`serialize`] (bytes in memory) and [`StreamWriter`] (tensor
//! by tensor through a scratch file, for outputs too large to hold, such as
//! a long run's dump); both give the same bytes.
//!
//! Element counts are bounded from the header (`max_tensor_elements`)
//! before any element is converted. Tensors come back sorted by name;
//! callers that keep another order record it in the metadata.

use std::collections::HashMap;
use std::io::{Read, Seek, SeekFrom, Write};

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
        check_elements(v.shape(), origin, &name, limits)?;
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

/// Refuse a tensor of `shape` with more than `max_tensor_elements` elements
/// (an overflowing product counts as too many), from the header alone.
fn check_elements(shape: &[usize], origin: &str, name: &str, limits: &Limits) -> Result<()> {
    let numel = shape
        .iter()
        .try_fold(1u64, |a, &d| a.checked_mul(d as u64))
        .unwrap_or(u64::MAX);
    Limits::check(
        format!("{origin}: elements of tensor {name}"),
        limits.max_tensor_elements,
        numel,
    )
}

/// A safetensors file read tensor by tensor (dumps given to `compare` and
/// `run --replay`, which may be larger than memory should hold): the
/// header is read and validated as [`parse`] validates it (the crate's
/// `Metadata` checks: contiguous offsets, sizes matching shapes and dtypes,
/// the data ending at the end of the file; element counts bounded by
/// `max_tensor_elements`; only the dtypes of [`Data`]), and each tensor is
/// read from its byte range when asked for. Memory: the header plus the
/// tensors asked for.
pub struct LazyFile {
    file: std::fs::File,
    origin: String,
    data_start: u64,
    /// Sorted by name.
    entries: Vec<LazyEntry>,
    metadata: Option<HashMap<String, String>>,
}

/// One tensor of a [`LazyFile`]: `(name, dtype, shape, byte range in the
/// data section)`.
type LazyEntry = (String, Dtype, Vec<usize>, (usize, usize));

impl LazyFile {
    /// Open `path`: a regular file of at most `max_bytes` bytes (checked
    /// from its metadata, before reading), its header read and validated.
    pub fn open(path: &std::path::Path, max_bytes: u64, limits: &Limits) -> Result<Self> {
        let origin = path.display().to_string();
        let (file, len) = crate::io::fs::open_regular_bounded(path, max_bytes)?;
        let invalid = |e: String, head: &[u8]| {
            let hint = if head.starts_with(b"PK\x03\x04") {
                " (this is a zip archive: a torch.save checkpoint is read as .pth/.pth.tar weights)"
            } else {
                ""
            };
            Error::format(&origin, format!("not a valid safetensors file: {e}{hint}"))
        };
        let mut head = [0u8; 8];
        if len < 8 {
            return Err(invalid("header too small".into(), &[]));
        }
        read_at(&file, &mut head, 0).map_err(|e| Error::io(path, e))?;
        let n = u64::from_le_bytes(head);
        if n > MAX_HEADER_BYTES as u64 {
            return Err(invalid("header too large".into(), &head));
        }
        if n.checked_add(8).is_none_or(|end| end > len) {
            return Err(invalid("invalid header length".into(), &head));
        }
        let mut hbytes = vec![0u8; n as usize];
        read_at(&file, &mut hbytes, 8).map_err(|e| Error::io(path, e))?;
        let text = std::str::from_utf8(&hbytes)
            .map_err(|e| invalid(format!("invalid header: {e}"), &head))?;
        let md: safetensors::tensor::Metadata = serde_json::from_str(text)
            .map_err(|e| invalid(format!("invalid header deserialization: {e}"), &head))?;
        if md.data_len() as u64 + 8 + n != len {
            return Err(invalid("metadata incomplete buffer".into(), &head));
        }
        let mut entries = Vec::new();
        for (name, info) in md.tensors() {
            check_elements(&info.shape, &origin, &name, limits)?;
            if !matches!(
                info.dtype,
                Dtype::F32 | Dtype::F64 | Dtype::U8 | Dtype::U32 | Dtype::I64
            ) {
                return Err(Error::format(
                    &origin,
                    format!(
                        "tensor {name}: unsupported dtype {:?} (F32, F64, U8, U32, I64)",
                        info.dtype
                    ),
                ));
            }
            entries.push((name, info.dtype, info.shape.clone(), info.data_offsets));
        }
        entries.sort_by(|a, b| a.0.cmp(&b.0));
        Ok(LazyFile {
            file,
            origin,
            data_start: 8 + n,
            entries,
            metadata: md.metadata().clone(),
        })
    }

    /// The tensor names, sorted.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.entries.iter().map(|e| e.0.as_str())
    }

    /// The `__metadata__` map, when present.
    pub fn metadata(&self) -> &Option<HashMap<String, String>> {
        &self.metadata
    }

    /// True when the file holds tensor `name`.
    pub fn contains(&self, name: &str) -> bool {
        self.entries
            .binary_search_by(|e| e.0.as_str().cmp(name))
            .is_ok()
    }

    /// Read tensor `name` (`None` when absent).
    pub fn load(&self, name: &str) -> Result<Option<NamedTensor>> {
        let Ok(i) = self.entries.binary_search_by(|e| e.0.as_str().cmp(name)) else {
            return Ok(None);
        };
        let (name, dtype, shape, (s, e)) = &self.entries[i];
        let mut bytes = vec![0u8; e - s];
        read_at(&self.file, &mut bytes, self.data_start + *s as u64)
            .map_err(|err| Error::io(std::path::Path::new(&self.origin), err))?;
        let data = match dtype {
            Dtype::F32 => Data::F32(from_le(&bytes, f32::from_le_bytes)),
            Dtype::F64 => Data::F64(from_le(&bytes, f64::from_le_bytes)),
            Dtype::U8 => Data::U8(bytes),
            Dtype::U32 => Data::U32(from_le(&bytes, u32::from_le_bytes)),
            _ => Data::I64(from_le(&bytes, i64::from_le_bytes)),
        };
        Ok(Some(NamedTensor {
            name: name.clone(),
            shape: shape.clone(),
            data,
        }))
    }
}

/// `read_exact` at an offset (no shared cursor).
fn read_at(f: &std::fs::File, buf: &mut [u8], offset: u64) -> std::io::Result<()> {
    use std::os::unix::fs::FileExt;
    f.read_exact_at(buf, offset)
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

/// The header of a safetensors file (the 8-byte length, the JSON header
/// padded with spaces to a multiple of 8) for tensors given as
/// `(name, dtype, shape)` in any order, and the order their data follows
/// it in: indices into `tensors`, sorted by descending dtype alignment, then
/// by name. This is the layout `safetensors::serialize` writes (version
/// 0.8, `prepare`), rebuilt from the shapes alone so that the data can be
/// streamed; `stream_writer_matches_serialize` checks the bytes.
fn header_and_order(
    tensors: &[(&str, Dtype, &[usize])],
    metadata: Option<HashMap<String, String>>,
) -> Result<(Vec<u8>, Vec<usize>)> {
    let mut order: Vec<usize> = (0..tensors.len()).collect();
    order.sort_by(|&a, &b| {
        let (an, ad, _) = tensors[a];
        let (bn, bd, _) = tensors[b];
        bd.cmp(&ad).then(an.cmp(bn))
    });
    let mut infos = Vec::with_capacity(order.len());
    let mut offset = 0usize;
    for &i in &order {
        let (name, dtype, shape) = tensors[i];
        let bits = shape
            .iter()
            .try_fold(dtype.bitsize(), |a, &d| a.checked_mul(d))
            .filter(|b| b % 8 == 0)
            .ok_or_else(|| {
                Error::invalid(
                    "safetensors tensor",
                    format!("{name}: size overflows or is not whole bytes"),
                )
            })?;
        let bytes = bits / 8;
        let end = offset.checked_add(bytes).ok_or_else(|| {
            Error::invalid("safetensors tensor", format!("{name}: offset overflows"))
        })?;
        infos.push((
            name.to_string(),
            safetensors::tensor::TensorInfo {
                dtype,
                shape: shape.to_vec(),
                data_offsets: (offset, end),
            },
        ));
        offset = end;
    }
    let meta = safetensors::tensor::Metadata::new(metadata, infos)
        .map_err(|e| Error::invalid("safetensors serialization", e.to_string()))?;
    let mut json = serde_json::to_string(&meta)
        .map_err(|e| Error::invalid("safetensors serialization", e.to_string()))?
        .into_bytes();
    json.resize(json.len().next_multiple_of(8), b' ');
    if json.len() > MAX_HEADER_BYTES {
        return Err(Error::invalid(
            "safetensors serialization",
            format!(
                "header of {} bytes over the format's {MAX_HEADER_BYTES}",
                json.len()
            ),
        ));
    }
    let mut header = Vec::with_capacity(8 + json.len());
    header.extend_from_slice(&(json.len() as u64).to_le_bytes());
    header.extend_from_slice(&json);
    Ok((header, order))
}

/// The safetensors crate's bound on the JSON header (100 MB).
const MAX_HEADER_BYTES: usize = 100_000_000;

/// Where a [`StreamWriter`] keeps one tensor: its bytes lie in the spool
/// file at `offset..offset + len`.
struct Spooled {
    name: String,
    dtype: Dtype,
    shape: Vec<usize>,
    offset: u64,
    len: u64,
}

/// A safetensors file written tensor by tensor, in memory independent of
/// the number and size of the tensors: each pushed tensor's bytes go at
/// once to an anonymous scratch file in the destination's folder
/// ([`crate::io::fs::scratch_file_for`]); [`StreamWriter::finish`] writes
/// the header (the format puts it first) and copies the data in the
/// format's order into the destination through
/// [`crate::io::fs::AtomicFile`]. The bytes are those of [`serialize`] for
/// the same tensors and metadata. Dropped without `finish`, nothing is
/// left on disk.
pub struct StreamWriter {
    dest: std::path::PathBuf,
    spool: std::io::BufWriter<std::fs::File>,
    spool_len: u64,
    tensors: Vec<Spooled>,
    index: HashMap<String, usize>,
}

impl StreamWriter {
    /// A writer for `dest` (refused at once when it exists and is not a
    /// regular file).
    pub fn create(dest: &std::path::Path) -> Result<Self> {
        crate::io::fs::check_output_target(dest)?;
        let spool = crate::io::fs::scratch_file_for(dest)?;
        Ok(StreamWriter {
            dest: dest.to_path_buf(),
            spool: std::io::BufWriter::with_capacity(1 << 20, spool),
            spool_len: 0,
            tensors: Vec::new(),
            index: HashMap::new(),
        })
    }

    /// Append a tensor; a name already present is replaced, keeping its
    /// place in [`StreamWriter::names`].
    pub fn push(&mut self, name: &str, shape: &[usize], data: &Data) -> Result<()> {
        let numel = shape.iter().try_fold(1usize, |a, &d| a.checked_mul(d));
        if numel != Some(data.len()) {
            return Err(Error::invalid(
                "safetensors tensor",
                format!(
                    "{name}: shape {shape:?} does not hold {} elements",
                    data.len()
                ),
            ));
        }
        let bytes = data.to_le_bytes();
        self.spool
            .write_all(&bytes)
            .map_err(|e| Error::io(&self.dest, e))?;
        let t = Spooled {
            name: name.to_string(),
            dtype: data.dtype(),
            shape: shape.to_vec(),
            offset: self.spool_len,
            len: bytes.len() as u64,
        };
        self.spool_len += t.len;
        match self.index.get(name) {
            Some(&i) => self.tensors[i] = t,
            None => {
                self.index.insert(t.name.clone(), self.tensors.len());
                self.tensors.push(t);
            }
        }
        Ok(())
    }

    /// The names pushed so far, in the order they were first pushed.
    pub fn names(&self) -> impl Iterator<Item = &str> {
        self.tensors.iter().map(|t| t.name.as_str())
    }

    /// Write the file: header, then each tensor's bytes copied from the
    /// spool in the format's order; atomically renamed into place.
    pub fn finish(self, metadata: Option<HashMap<String, String>>) -> Result<()> {
        let dest = self.dest;
        let list: Vec<(&str, Dtype, &[usize])> = self
            .tensors
            .iter()
            .map(|t| (t.name.as_str(), t.dtype, t.shape.as_slice()))
            .collect();
        let (header, order) = header_and_order(&list, metadata)?;
        let spool = self
            .spool
            .into_inner()
            .map_err(|e| Error::io(&dest, e.into_error()))?;
        let mut out = crate::io::fs::AtomicFile::create(&dest)?;
        out.write_all(&header)?;
        for i in order {
            let t = &self.tensors[i];
            let mut src = &spool;
            src.seek(SeekFrom::Start(t.offset))
                .map_err(|e| Error::io(&dest, e))?;
            let copied = out.copy_from(&mut src.take(t.len))?;
            if copied != t.len {
                return Err(Error::io(
                    &dest,
                    std::io::Error::new(
                        std::io::ErrorKind::UnexpectedEof,
                        format!("tensor {}: scratch file shorter than written", t.name),
                    ),
                ));
            }
        }
        out.commit()
    }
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

    fn stream_bytes(ts: &[NamedTensor], meta: Option<HashMap<String, String>>) -> Vec<u8> {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.safetensors");
        let mut w = StreamWriter::create(&p).unwrap();
        for t in ts {
            w.push(&t.name, &t.shape, &t.data).unwrap();
        }
        w.finish(meta).unwrap();
        let b = std::fs::read(&p).unwrap();
        // Nothing else left in the folder (the scratch file is anonymous).
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
        b
    }

    #[test]
    fn stream_writer_matches_serialize() {
        let t = |name: &str, shape: Vec<usize>, data: Data| NamedTensor {
            name: name.into(),
            shape,
            data,
        };
        // Every dtype, names out of order, an empty tensor, a scalar shape,
        // headers of several lengths (the padding to 8 bytes).
        let mut ts = vec![
            t(
                "iter01/render",
                vec![3, 1, 2],
                Data::U8(vec![0, 1, 2, 3, 4, 255]),
            ),
            t("b", vec![1], Data::F64(vec![f64::MAX])),
            t(
                "a",
                vec![2, 2],
                Data::F32(vec![1.5, -0.0, f32::MIN_POSITIVE, 7.0]),
            ),
            t("ids", vec![1], Data::U32(vec![u32::MAX])),
            t("n", vec![2], Data::I64(vec![i64::MIN, 7])),
            t("empty", vec![0, 3], Data::F32(vec![])),
            t("scalar", vec![], Data::F64(vec![2.5])),
        ];
        for k in 0..9 {
            ts.push(t(&"x".repeat(k + 1), vec![k], Data::F32(vec![k as f32; k])));
            let mut meta = HashMap::new();
            meta.insert("focalpose".to_string(), "{\"order\":[]}".repeat(k));
            for m in [None, Some(meta)] {
                let want = serialize(&ts, m.clone()).unwrap();
                assert_eq!(stream_bytes(&ts, m), want, "{k}");
            }
        }
        assert_eq!(stream_bytes(&[], None), serialize(&[], None).unwrap());
    }

    #[test]
    fn stream_writer_replaces_a_name_in_place_and_checks_shapes() {
        let d = tempfile::tempdir().unwrap();
        let p = d.path().join("s.safetensors");
        let mut w = StreamWriter::create(&p).unwrap();
        w.push("a", &[1], &Data::F32(vec![1.0])).unwrap();
        w.push("b", &[1], &Data::F32(vec![2.0])).unwrap();
        w.push("a", &[2], &Data::F64(vec![3.0, 4.0])).unwrap();
        assert_eq!(w.names().collect::<Vec<_>>(), ["a", "b"]);
        let e = w.push("c", &[3], &Data::U8(vec![1])).unwrap_err();
        assert!(e.to_string().contains("does not hold 1 elements"), "{e}");
        w.finish(None).unwrap();
        let p2 = parse(&std::fs::read(&p).unwrap(), "s", &Limits::default()).unwrap();
        assert_eq!(p2.tensors.len(), 2);
        assert_eq!(p2.tensors[0].data, Data::F64(vec![3.0, 4.0]));
        // An unfinished writer leaves nothing.
        let q = d.path().join("q.safetensors");
        let mut w = StreamWriter::create(&q).unwrap();
        w.push("a", &[1], &Data::F32(vec![1.0])).unwrap();
        drop(w);
        assert!(!q.exists());
        assert_eq!(std::fs::read_dir(d.path()).unwrap().count(), 1);
    }
}
