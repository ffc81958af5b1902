//! Reader for `torch.save` checkpoints (SPEC 3: `checkpoint.pth.tar`, a zip
//! holding `<prefix>/data.pkl` and raw storages `<prefix>/data/<key>`).
//!
//! The pickle is never executed. A small opcode interpreter builds plain
//! data (ints, floats, strings, tuples, lists, dicts); the only callables
//! it understands are treated as data constructors: `collections.OrderedDict`
//! (an empty dict), `torch._utils._rebuild_tensor_v2` and
//! `torch._utils._rebuild_parameter` (a tensor reference), and persistent
//! ids `('storage', torch.<T>Storage, key, location, numel)`. Any other
//! global, opcode or call is an error. Nesting depth, stack size, memo size
//! and the total number of built values are bounded, and every storage read
//! is checked against its declared element count before allocation.

use super::checkpoint::AnyTensor;
use crate::base::limits::Limits;
use crate::{Error, Result, Tensor};
use std::collections::HashMap;
use std::io::Read;

/// Maximum nesting depth of pickle containers.
pub const MAX_DEPTH: u32 = 64;
/// Maximum number of values built (including copies from the memo).
pub const MAX_VALUES: u64 = 1 << 22;
/// Maximum size of `data.pkl` in bytes.
pub const MAX_PICKLE_BYTES: u64 = 1 << 28;

/// The pickle opcodes the interpreter accepts (names as in CPython's
/// `pickletools`); every other byte is an error.
mod op {
    /// `PROTO n`: protocol version.
    pub const PROTO: u8 = 0x80;
    /// `FRAME n`: 8-byte frame length hint.
    pub const FRAME: u8 = 0x95;
    /// End of the pickle: the top of the stack is the result.
    pub const STOP: u8 = b'.';
    /// Push a mark.
    pub const MARK: u8 = b'(';
    /// Push `{}`.
    pub const EMPTY_DICT: u8 = b'}';
    /// Push `[]`.
    pub const EMPTY_LIST: u8 = b']';
    /// Push `()`.
    pub const EMPTY_TUPLE: u8 = b')';
    /// Push `None`.
    pub const NONE: u8 = b'N';
    /// Push `True`.
    pub const NEWTRUE: u8 = 0x88;
    /// Push `False`.
    pub const NEWFALSE: u8 = 0x89;
    /// Tuple of the items above the mark.
    pub const TUPLE: u8 = b't';
    /// Tuple of the top item.
    pub const TUPLE1: u8 = 0x85;
    /// Tuple of the top two items.
    pub const TUPLE2: u8 = 0x86;
    /// Tuple of the top three items.
    pub const TUPLE3: u8 = 0x87;
    /// Dict of the key/value pairs above the mark.
    pub const DICT: u8 = b'd';
    /// List of the items above the mark.
    pub const LIST: u8 = b'l';
    /// Store the top in the memo (1-byte index).
    pub const BINPUT: u8 = b'q';
    /// Store the top in the memo (4-byte index).
    pub const LONG_BINPUT: u8 = b'r';
    /// Store the top in the memo at the next index.
    pub const MEMOIZE: u8 = 0x94;
    /// Push a memo entry (1-byte index).
    pub const BINGET: u8 = b'h';
    /// Push a memo entry (4-byte index).
    pub const LONG_BINGET: u8 = b'j';
    /// UTF-8 string, 4-byte length.
    pub const BINUNICODE: u8 = b'X';
    /// UTF-8 string, 1-byte length.
    pub const SHORT_BINUNICODE: u8 = 0x8c;
    /// `module\nname\n` global.
    pub const GLOBAL: u8 = b'c';
    /// Global from the two strings on the stack.
    pub const STACK_GLOBAL: u8 = 0x93;
    /// Unsigned 1-byte integer.
    pub const BININT1: u8 = b'K';
    /// Unsigned 2-byte integer.
    pub const BININT2: u8 = b'M';
    /// Signed 4-byte integer.
    pub const BININT: u8 = b'J';
    /// Little-endian two's complement integer of `n <= 8` bytes.
    pub const LONG1: u8 = 0x8a;
    /// Big-endian `f64`.
    pub const BINFLOAT: u8 = b'G';
    /// Persistent id from the stack (a storage).
    pub const BINPERSID: u8 = b'Q';
    /// Call the callable below the top with the top tuple.
    pub const REDUCE: u8 = b'R';
    /// Set an object's state (accepted, ignored).
    pub const BUILD: u8 = b'b';
    /// `d[k] = v`.
    pub const SETITEM: u8 = b's';
    /// `d[k] = v` for the pairs above the mark.
    pub const SETITEMS: u8 = b'u';
    /// `l.append(v)`.
    pub const APPEND: u8 = b'a';
    /// `l.extend(items above the mark)`.
    pub const APPENDS: u8 = b'e';
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum StorageType {
    F32,
    F64,
    I64,
}

impl StorageType {
    fn bytes(self) -> u64 {
        match self {
            StorageType::F32 => 4,
            StorageType::F64 | StorageType::I64 => 8,
        }
    }
}

#[derive(Debug, Clone)]
struct TensorRef {
    dtype: StorageType,
    key: String,
    numel: u64,
    offset: u64,
    size: Vec<u64>,
    stride: Vec<u64>,
}

/// A pickle value (data only). Scalar payloads are kept for completeness
/// of the model even where the reader does not inspect them.
#[allow(dead_code)]
#[derive(Debug, Clone)]
enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Global(String, String),
    Tuple(Vec<Value>, u32),
    List(Vec<Value>, u32),
    Dict(Vec<(Value, Value)>, u32),
    Storage(StorageType, String, u64),
    Tensor(Box<TensorRef>),
}

impl Value {
    fn depth(&self) -> u32 {
        match self {
            Value::Tuple(_, d) | Value::List(_, d) | Value::Dict(_, d) => *d,
            _ => 0,
        }
    }
    fn count(&self) -> u64 {
        match self {
            Value::Tuple(v, _) | Value::List(v, _) => 1 + v.iter().map(|x| x.count()).sum::<u64>(),
            Value::Dict(v, _) => 1 + v.iter().map(|(a, b)| a.count() + b.count()).sum::<u64>(),
            _ => 1,
        }
    }
    fn kind(&self) -> &'static str {
        match self {
            Value::None => "None",
            Value::Bool(_) => "bool",
            Value::Int(_) => "int",
            Value::Float(_) => "float",
            Value::Str(_) => "str",
            Value::Global(..) => "global",
            Value::Tuple(..) => "tuple",
            Value::List(..) => "list",
            Value::Dict(..) => "dict",
            Value::Storage(..) => "storage",
            Value::Tensor(_) => "tensor",
        }
    }
}

struct Machine<'a> {
    data: &'a [u8],
    pos: usize,
    origin: &'a str,
    stack: Vec<Value>,
    marks: Vec<usize>,
    memo: HashMap<u32, Value>,
    built: u64,
    max_depth: u32,
    max_values: u64,
}

impl<'a> Machine<'a> {
    fn err(&self, detail: impl Into<String>) -> Error {
        Error::format(
            self.origin,
            format!("data.pkl at byte {}: {}", self.pos, detail.into()),
        )
    }
    fn take(&mut self, n: usize) -> Result<&'a [u8]> {
        if self.data.len() - self.pos < n {
            return Err(self.err("truncated pickle"));
        }
        let s = &self.data[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }
    fn u8(&mut self) -> Result<u8> {
        Ok(self.take(1)?[0])
    }
    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.take(4)?.try_into().expect("4")))
    }
    fn line(&mut self) -> Result<String> {
        let rest = &self.data[self.pos..];
        let end = rest
            .iter()
            .take(256)
            .position(|&b| b == b'\n')
            .ok_or_else(|| self.err("unterminated GLOBAL line"))?;
        let s = std::str::from_utf8(&rest[..end])
            .map_err(|_| self.err("GLOBAL name is not UTF-8"))?
            .to_string();
        self.pos += end + 1;
        Ok(s)
    }
    fn pop(&mut self) -> Result<Value> {
        let floor = self.marks.last().copied().unwrap_or(0);
        if self.stack.len() <= floor {
            return Err(self.err("stack underflow"));
        }
        Ok(self.stack.pop().expect("non-empty"))
    }
    fn push(&mut self, v: Value) -> Result<()> {
        self.built += 1;
        if self.built > self.max_values || self.stack.len() as u64 >= self.max_values {
            return Err(Error::Limit {
                what: format!("{}: pickle values", self.origin),
                limit: self.max_values,
                got: self.built,
            });
        }
        if v.depth() > self.max_depth {
            return Err(Error::Limit {
                what: format!("{}: pickle nesting depth", self.origin),
                limit: self.max_depth as u64,
                got: v.depth() as u64,
            });
        }
        self.stack.push(v);
        Ok(())
    }
    fn pop_mark(&mut self) -> Result<Vec<Value>> {
        let m = self
            .marks
            .pop()
            .ok_or_else(|| self.err("no MARK on the stack"))?;
        Ok(self.stack.split_off(m))
    }
    fn container_depth(items: &[Value]) -> u32 {
        1 + items.iter().map(|v| v.depth()).max().unwrap_or(0)
    }
    fn tuple(&mut self, items: Vec<Value>) -> Result<()> {
        let d = Self::container_depth(&items);
        self.push(Value::Tuple(items, d))
    }
    fn memo_get(&mut self, i: u32) -> Result<()> {
        let v = self
            .memo
            .get(&i)
            .cloned()
            .ok_or_else(|| self.err(format!("memo key {i} not defined")))?;
        self.built += v.count();
        self.push(v)
    }
    fn memo_put(&mut self, i: u32) -> Result<()> {
        let v = self
            .stack
            .last()
            .cloned()
            .ok_or_else(|| self.err("memo put on empty stack"))?;
        self.built += v.count();
        if self.memo.len() >= 1 << 20 {
            return Err(self.err("memo too large"));
        }
        self.memo.insert(i, v);
        Ok(())
    }
    fn set_items(&mut self, pairs: Vec<Value>) -> Result<()> {
        if !pairs.len().is_multiple_of(2) {
            return Err(self.err("SETITEMS with an odd number of items"));
        }
        let top = self.stack.last_mut();
        let Some(Value::Dict(items, depth)) = top else {
            let k = top.map(|v| v.kind()).unwrap_or("nothing");
            return Err(self.err(format!("SETITEM(S) on {k}, expected dict")));
        };
        let mut it = pairs.into_iter();
        while let (Some(k), Some(v)) = (it.next(), it.next()) {
            *depth = (*depth).max(1 + k.depth().max(v.depth()));
            if let Some(slot) = items.iter_mut().find(|(ek, _)| same_key(ek, &k)) {
                slot.1 = v;
            } else {
                items.push((k, v));
            }
        }
        if *depth > self.max_depth {
            return Err(Error::Limit {
                what: format!("{}: pickle nesting depth", self.origin),
                limit: self.max_depth as u64,
                got: *depth as u64,
            });
        }
        Ok(())
    }
    fn append(&mut self, vals: Vec<Value>) -> Result<()> {
        let top = self.stack.last_mut();
        let Some(Value::List(items, depth)) = top else {
            let k = top.map(|v| v.kind()).unwrap_or("nothing");
            return Err(self.err(format!("APPEND(S) on {k}, expected list")));
        };
        for v in vals {
            *depth = (*depth).max(1 + v.depth());
            items.push(v);
        }
        if *depth > self.max_depth {
            return Err(self.err("nesting too deep"));
        }
        Ok(())
    }
    fn global(&self, module: &str, name: &str) -> Result<Value> {
        let ok = matches!(
            (module, name),
            ("collections", "OrderedDict")
                | ("torch._utils", "_rebuild_tensor_v2")
                | ("torch._utils", "_rebuild_parameter")
                | ("torch", "FloatStorage")
                | ("torch", "DoubleStorage")
                | ("torch", "LongStorage")
        );
        if !ok {
            return Err(self.err(format!("unexpected global {module}.{name}")));
        }
        Ok(Value::Global(module.into(), name.into()))
    }
    fn persistent(&self, pid: Value) -> Result<Value> {
        let bad = || self.err("persistent id is not ('storage', type, key, location, numel)");
        let Value::Tuple(items, _) = pid else {
            return Err(bad());
        };
        match items.as_slice() {
            [Value::Str(tag), Value::Global(m, n), Value::Str(key), Value::Str(_), Value::Int(numel)]
                if tag == "storage" && m == "torch" && *numel >= 0 =>
            {
                let dt = match n.as_str() {
                    "FloatStorage" => StorageType::F32,
                    "DoubleStorage" => StorageType::F64,
                    "LongStorage" => StorageType::I64,
                    other => return Err(self.err(format!("unsupported storage {other}"))),
                };
                if key.is_empty() || !key.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'_') {
                    return Err(self.err(format!("bad storage key {key:?}")));
                }
                Ok(Value::Storage(dt, key.clone(), *numel as u64))
            }
            _ => Err(bad()),
        }
    }
    fn reduce(&self, f: Value, args: Value) -> Result<Value> {
        let Value::Global(m, n) = &f else {
            return Err(self.err(format!("REDUCE on a {}", f.kind())));
        };
        let Value::Tuple(args, _) = args else {
            return Err(self.err("REDUCE arguments are not a tuple"));
        };
        match (m.as_str(), n.as_str()) {
            ("collections", "OrderedDict") if args.is_empty() => Ok(Value::Dict(Vec::new(), 1)),
            ("torch._utils", "_rebuild_parameter") => match args.into_iter().next() {
                Some(Value::Tensor(t)) => Ok(Value::Tensor(t)),
                _ => Err(self.err("_rebuild_parameter without a tensor")),
            },
            ("torch._utils", "_rebuild_tensor_v2") if args.len() >= 4 => {
                let ints = |v: &Value| -> Result<Vec<u64>> {
                    match v {
                        Value::Tuple(xs, _) => xs
                            .iter()
                            .map(|x| match x {
                                Value::Int(i) if *i >= 0 => Ok(*i as u64),
                                _ => {
                                    Err(self.err("tensor size/stride is not a tuple of ints >= 0"))
                                }
                            })
                            .collect(),
                        _ => Err(self.err("tensor size/stride is not a tuple")),
                    }
                };
                let Value::Storage(dtype, key, numel) = &args[0] else {
                    return Err(self.err("_rebuild_tensor_v2 without a storage"));
                };
                let Value::Int(offset) = args[1] else {
                    return Err(self.err("tensor storage offset is not an int"));
                };
                if offset < 0 {
                    return Err(self.err("negative storage offset"));
                }
                let size = ints(&args[2])?;
                let stride = ints(&args[3])?;
                if size.len() != stride.len() {
                    return Err(self.err("tensor size and stride lengths differ"));
                }
                Ok(Value::Tensor(Box::new(TensorRef {
                    dtype: *dtype,
                    key: key.clone(),
                    numel: *numel,
                    offset: offset as u64,
                    size,
                    stride,
                })))
            }
            _ => Err(self.err(format!("unsupported call {m}.{n}"))),
        }
    }

    /// Run the pickle to its `STOP`; the value left on the stack.
    fn run(&mut self) -> Result<Value> {
        loop {
            let code = self.u8()?;
            if let Some(v) = self.step(code)? {
                return Ok(v);
            }
        }
    }

    /// One opcode; `Some(value)` at `STOP`.
    fn step(&mut self, code: u8) -> Result<Option<Value>> {
        match code {
            op::STOP => return self.pop().map(Some),
            op::PROTO | op::FRAME => self.header(code)?,
            op::MARK
            | op::EMPTY_DICT
            | op::EMPTY_LIST
            | op::EMPTY_TUPLE
            | op::TUPLE
            | op::TUPLE1
            | op::TUPLE2
            | op::TUPLE3
            | op::DICT
            | op::LIST
            | op::SETITEM
            | op::SETITEMS
            | op::APPEND
            | op::APPENDS
            | op::BUILD => self.container(code)?,
            op::BINPUT | op::LONG_BINPUT | op::MEMOIZE | op::BINGET | op::LONG_BINGET => {
                self.memo_op(code)?
            }
            op::NONE
            | op::NEWTRUE
            | op::NEWFALSE
            | op::BININT1
            | op::BININT2
            | op::BININT
            | op::LONG1
            | op::BINFLOAT
            | op::BINUNICODE
            | op::SHORT_BINUNICODE => self.scalar(code)?,
            op::GLOBAL | op::STACK_GLOBAL | op::BINPERSID | op::REDUCE => self.object(code)?,
            other => return Err(self.err(format!("unsupported pickle opcode 0x{other:02x}"))),
        }
        Ok(None)
    }

    /// `PROTO` (protocol <= 5) and `FRAME` (a length hint, skipped).
    fn header(&mut self, code: u8) -> Result<()> {
        if code == op::PROTO {
            let p = self.u8()?;
            if p > 5 {
                return Err(self.err(format!("pickle protocol {p}")));
            }
        } else {
            self.take(8)?;
        }
        Ok(())
    }

    /// Marks, containers and their filling (`BUILD` keeps the object).
    fn container(&mut self, code: u8) -> Result<()> {
        match code {
            op::MARK => {
                if self.marks.len() as u64 > self.max_depth as u64 * 4 {
                    return Err(self.err("too many MARKs"));
                }
                self.marks.push(self.stack.len());
            }
            op::EMPTY_DICT => self.push(Value::Dict(Vec::new(), 1))?,
            op::EMPTY_LIST => self.push(Value::List(Vec::new(), 1))?,
            op::EMPTY_TUPLE => self.push(Value::Tuple(Vec::new(), 1))?,
            op::TUPLE => {
                let items = self.pop_mark()?;
                self.tuple(items)?;
            }
            op::TUPLE1 | op::TUPLE2 | op::TUPLE3 => {
                let n = (code - op::TUPLE1 + 1) as usize;
                let mut items = Vec::with_capacity(n);
                for _ in 0..n {
                    items.push(self.pop()?);
                }
                items.reverse();
                self.tuple(items)?;
            }
            op::DICT => {
                let items = self.pop_mark()?;
                self.push(Value::Dict(Vec::new(), 1))?;
                self.set_items(items)?;
            }
            op::LIST => {
                let items = self.pop_mark()?;
                self.push(Value::List(Vec::new(), 1))?;
                self.append(items)?;
            }
            op::BUILD => {
                let _state = self.pop()?;
                match self.stack.last() {
                    Some(Value::Dict(..)) | Some(Value::Tensor(_)) => {}
                    _ => return Err(self.err("BUILD on an unexpected object")),
                }
            }
            op::SETITEM => {
                let v = self.pop()?;
                let k = self.pop()?;
                self.set_items(vec![k, v])?;
            }
            op::SETITEMS => {
                let items = self.pop_mark()?;
                self.set_items(items)?;
            }
            op::APPEND => {
                let v = self.pop()?;
                self.append(vec![v])?;
            }
            op::APPENDS => {
                let items = self.pop_mark()?;
                self.append(items)?;
            }
            _ => unreachable!("container opcodes only"),
        }
        Ok(())
    }

    /// Memo stores (`BINPUT`, `LONG_BINPUT`, `MEMOIZE`) and loads
    /// (`BINGET`, `LONG_BINGET`).
    fn memo_op(&mut self, code: u8) -> Result<()> {
        match code {
            op::BINPUT => {
                let i = self.u8()? as u32;
                self.memo_put(i)
            }
            op::LONG_BINPUT => {
                let i = self.u32()?;
                self.memo_put(i)
            }
            op::MEMOIZE => {
                let i = self.memo.len() as u32;
                self.memo_put(i)
            }
            op::BINGET => {
                let i = self.u8()? as u32;
                self.memo_get(i)
            }
            op::LONG_BINGET => {
                let i = self.u32()?;
                self.memo_get(i)
            }
            _ => unreachable!("memo opcodes only"),
        }
    }

    /// `None`, booleans, integers, floats and strings.
    fn scalar(&mut self, code: u8) -> Result<()> {
        let v = match code {
            op::NONE => Value::None,
            op::NEWTRUE => Value::Bool(true),
            op::NEWFALSE => Value::Bool(false),
            op::BININT1 => Value::Int(self.u8()? as i64),
            op::BININT2 => {
                let b = self.take(2)?;
                Value::Int(u16::from_le_bytes([b[0], b[1]]) as i64)
            }
            op::BININT => Value::Int(self.u32()? as i32 as i64),
            op::LONG1 => {
                let n = self.u8()? as usize;
                if n > 8 {
                    return Err(self.err("LONG1 integer wider than 64 bits"));
                }
                let b = self.take(n)?;
                let mut buf = if b.last().is_some_and(|&x| x & 0x80 != 0) {
                    [0xffu8; 8]
                } else {
                    [0u8; 8]
                };
                buf[..n].copy_from_slice(b);
                Value::Int(i64::from_le_bytes(buf))
            }
            op::BINFLOAT => {
                let b = self.take(8)?;
                Value::Float(f64::from_be_bytes(b.try_into().expect("8")))
            }
            op::BINUNICODE | op::SHORT_BINUNICODE => {
                let n = if code == op::BINUNICODE {
                    self.u32()? as usize
                } else {
                    self.u8()? as usize
                };
                let b = self.take(n)?;
                let s = std::str::from_utf8(b).map_err(|_| self.err("string is not UTF-8"))?;
                Value::Str(s.to_string())
            }
            _ => unreachable!("scalar opcodes only"),
        };
        self.push(v)
    }

    /// Globals (`GLOBAL`, `STACK_GLOBAL`), persistent ids (`BINPERSID`) and
    /// calls (`REDUCE`), all restricted to the known data constructors.
    fn object(&mut self, code: u8) -> Result<()> {
        let v = match code {
            op::GLOBAL => {
                let m = self.line()?;
                let n = self.line()?;
                self.global(&m, &n)?
            }
            op::STACK_GLOBAL => {
                let n = self.pop()?;
                let m = self.pop()?;
                let (Value::Str(m), Value::Str(n)) = (m, n) else {
                    return Err(self.err("STACK_GLOBAL needs two strings"));
                };
                self.global(&m, &n)?
            }
            op::BINPERSID => {
                let pid = self.pop()?;
                self.persistent(pid)?
            }
            op::REDUCE => {
                let args = self.pop()?;
                let f = self.pop()?;
                self.reduce(f, args)?
            }
            _ => unreachable!("object opcodes only"),
        };
        self.push(v)
    }
}

fn same_key(a: &Value, b: &Value) -> bool {
    match (a, b) {
        (Value::Str(x), Value::Str(y)) => x == y,
        (Value::Int(x), Value::Int(y)) => x == y,
        _ => false,
    }
}

/// Parse a pickle of plain data and tensor references; the tensors of the
/// resulting dict (or of its `state_dict` entry) in file order.
#[cfg(test)]
fn parse_pickle(data: &[u8], origin: &str) -> Result<Vec<(String, TensorRef)>> {
    parse_pickle_limited(data, origin, &Limits::default())
}

fn parse_pickle_limited(
    data: &[u8],
    origin: &str,
    limits: &Limits,
) -> Result<Vec<(String, TensorRef)>> {
    let mut m = Machine {
        data,
        pos: 0,
        origin,
        stack: Vec::new(),
        marks: Vec::new(),
        memo: HashMap::new(),
        built: 0,
        max_depth: limits.max_pickle_depth.min(u32::MAX as u64) as u32,
        max_values: limits.max_pickle_values,
    };
    let top = m.run()?;
    let Value::Dict(items, _) = top else {
        return Err(Error::format(
            origin,
            format!("checkpoint is a {}, expected a dict", top.kind()),
        ));
    };
    let inner = items
        .iter()
        .find(|(k, _)| matches!(k, Value::Str(s) if s == "state_dict"))
        .map(|(_, v)| v.clone());
    let items = match inner {
        Some(Value::Dict(sd, _)) => sd,
        Some(other) => {
            return Err(Error::format(
                origin,
                format!("state_dict is a {}, expected a dict", other.kind()),
            ))
        }
        None => items,
    };
    let mut out = Vec::new();
    for (k, v) in items {
        let Value::Str(name) = k else {
            return Err(Error::format(
                origin,
                format!("state dict key is a {}", k.kind()),
            ));
        };
        match v {
            Value::Tensor(t) => out.push((name, *t)),
            other => {
                return Err(Error::format(
                    origin,
                    format!(
                        "state dict entry {name} is a {}, expected a tensor",
                        other.kind()
                    ),
                ))
            }
        }
    }
    Ok(out)
}

/// Read an entry of the zip fully, refusing more than `limit` bytes.
fn read_entry<R: std::io::Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    name: &str,
    expected: Option<u64>,
    limit: u64,
    origin: &str,
) -> Result<Vec<u8>> {
    let mut f = zip
        .by_name(name)
        .map_err(|e| Error::format(origin, format!("zip entry {name}: {e}")))?;
    let size = f.size();
    if let Some(exp) = expected {
        if size != exp {
            return Err(Error::format(
                origin,
                format!("zip entry {name} has {size} bytes, its tensor declares {exp}"),
            ));
        }
    }
    if size > limit {
        return Err(Error::Limit {
            what: format!("{origin}: zip entry {name}"),
            limit,
            got: size,
        });
    }
    // The declared size is not trusted for the allocation: a tiny file may
    // declare gigabytes. Grow with the data actually inflated.
    let mut buf = Vec::with_capacity(size.min(1 << 24) as usize);
    // Read up to one byte past the declared size: reaching the end lets the
    // zip reader verify the CRC, and more data than declared is an error.
    (&mut f)
        .take(size + 1)
        .read_to_end(&mut buf)
        .map_err(|e| Error::format(origin, format!("zip entry {name}: {e}")))?;
    if buf.len() as u64 != size {
        return Err(Error::format(
            origin,
            format!(
                "zip entry {name} holds {} bytes, declared {size}",
                buf.len()
            ),
        ));
    }
    Ok(buf)
}

/// Read every tensor of a `torch.save` zip checkpoint held in `bytes`
/// (`origin` names it in errors). Returns `(name, tensor)` in file order.
pub fn read_torch_zip(bytes: &[u8], origin: &str) -> Result<Vec<(String, AnyTensor)>> {
    read_torch_zip_limited(bytes, origin, Limits::global())
}

/// [`read_torch_zip`] under explicit limits: `data.pkl` size, pickle depth
/// and value count, each zip entry's uncompressed size (from the zip
/// directory, before inflating) and each tensor's element count (from its
/// declared size, before it is gathered).
pub fn read_torch_zip_limited(
    bytes: &[u8],
    origin: &str,
    limits: &Limits,
) -> Result<Vec<(String, AnyTensor)>> {
    let mut zip = zip::ZipArchive::new(std::io::Cursor::new(bytes))
        .map_err(|e| Error::format(origin, format!("invalid zip: {e}")))?;
    let (pkl_name, prefix) = find_data_pkl(&mut zip, origin)?;
    let data = read_entry(
        &mut zip,
        &pkl_name,
        None,
        limits.max_pickle_bytes.min(limits.max_zip_entry_bytes),
        origin,
    )?;
    let refs = parse_pickle_limited(&data, origin, limits)?;
    let mut storages: HashMap<String, (StorageType, Vec<u8>)> = HashMap::new();
    let mut inflated: u64 = 0;
    let mut out = Vec::with_capacity(refs.len());
    for (name, t) in refs {
        let nbytes = t.numel.checked_mul(t.dtype.bytes()).ok_or_else(|| {
            Error::format(origin, format!("tensor {name}: storage size overflows"))
        })?;
        if !storages.contains_key(&t.key) {
            let entry = format!("{prefix}data/{}", t.key);
            // A storage whose declared size is not its entry's is a format
            // error whatever the total (the more precise message).
            let size = zip
                .by_name(&entry)
                .map_err(|e| Error::format(origin, format!("zip entry {entry}: {e}")))?
                .size();
            if size != nbytes {
                return Err(Error::format(
                    origin,
                    format!("zip entry {entry} has {size} bytes, its tensor declares {nbytes}"),
                ));
            }
            inflated = inflated.saturating_add(nbytes);
            Limits::check(
                format!("{origin}: total bytes of the checkpoint's storages"),
                limits.max_checkpoint_bytes,
                inflated,
            )?;
            let b = read_entry(
                &mut zip,
                &entry,
                Some(nbytes),
                limits.max_zip_entry_bytes,
                origin,
            )?;
            storages.insert(t.key.clone(), (t.dtype, b));
        }
        let (dt, raw) = &storages[&t.key];
        if *dt != t.dtype || raw.len() as u64 != nbytes {
            return Err(Error::format(
                origin,
                format!(
                    "tensor {name}: storage {} reused with another type or size",
                    t.key
                ),
            ));
        }
        let count = checked_count(&t, &name, origin, limits)?;
        let idx = element_indices(&t, count);
        out.push((name, gather(&t, raw, &idx)?));
    }
    Ok(out)
}

/// The `data.pkl` entry (at the top level or one folder deep) and its
/// folder prefix (`""` or `"<prefix>/"`).
fn find_data_pkl<R: std::io::Read + std::io::Seek>(
    zip: &mut zip::ZipArchive<R>,
    origin: &str,
) -> Result<(String, String)> {
    for i in 0..zip.len() {
        let name = match zip.name_for_index(i) {
            Some(Ok(n)) => n.to_string(),
            _ => {
                return Err(Error::format(
                    origin,
                    format!("zip entry {i} has an invalid name"),
                ))
            }
        };
        if let Some(prefix) = name.strip_suffix("data.pkl") {
            if prefix.is_empty()
                || (prefix.ends_with('/') && !prefix[..prefix.len() - 1].contains('/'))
            {
                return Ok((name.clone(), prefix.to_string()));
            }
        }
    }
    Err(Error::format(
        origin,
        "zip holds no data.pkl: not a torch.save file",
    ))
}

/// The element count of `t` (within the tensor limit) after checking that
/// the last element addressed lies inside its storage.
fn checked_count(t: &TensorRef, name: &str, origin: &str, limits: &Limits) -> Result<u64> {
    let mut count: u64 = 1;
    let mut last = t.offset;
    for (&s, &st) in t.size.iter().zip(&t.stride) {
        count = count
            .checked_mul(s)
            .ok_or_else(|| Error::format(origin, format!("tensor {name}: size overflows")))?;
        if s > 0 {
            last = (s - 1)
                .checked_mul(st)
                .and_then(|x| x.checked_add(last))
                .ok_or_else(|| Error::format(origin, format!("tensor {name}: stride overflows")))?;
        }
    }
    Limits::check(
        format!("{origin}: elements of tensor {name}"),
        limits.max_tensor_elements,
        count,
    )?;
    if count > 0 && last >= t.numel {
        return Err(Error::format(
            origin,
            format!(
                "tensor {name}: addresses element {last} of a storage of {}",
                t.numel
            ),
        ));
    }
    Ok(count)
}

/// Storage element indices of `t` in row-major order of its `size`
/// (`count` elements, already checked to lie inside the storage).
fn element_indices(t: &TensorRef, count: u64) -> Vec<usize> {
    let mut idx = Vec::with_capacity(count as usize);
    if count == 0 {
        return idx;
    }
    let nd = t.size.len();
    let mut cur = vec![0u64; nd];
    loop {
        let off = t.offset + cur.iter().zip(&t.stride).map(|(a, b)| a * b).sum::<u64>();
        idx.push(off as usize);
        // Odometer increment, last axis fastest; done when it wraps.
        let mut d = nd;
        loop {
            if d == 0 {
                return idx;
            }
            d -= 1;
            cur[d] += 1;
            if cur[d] < t.size[d] {
                break;
            }
            cur[d] = 0;
        }
    }
}

/// Decode the little-endian elements `idx` of `raw` into a tensor of
/// `t`'s shape and type.
fn gather(t: &TensorRef, raw: &[u8], idx: &[usize]) -> Result<AnyTensor> {
    let shape: Vec<usize> = t.size.iter().map(|&s| s as usize).collect();
    let eb = t.dtype.bytes() as usize;
    let at = |i: usize| &raw[i * eb..(i + 1) * eb];
    Ok(match t.dtype {
        StorageType::F32 => AnyTensor::F32(Tensor::from_vec(
            &shape,
            idx.iter()
                .map(|&i| f32::from_le_bytes(at(i).try_into().expect("4")))
                .collect(),
        )?),
        StorageType::F64 => AnyTensor::F64(Tensor::from_vec(
            &shape,
            idx.iter()
                .map(|&i| f64::from_le_bytes(at(i).try_into().expect("8")))
                .collect(),
        )?),
        StorageType::I64 => AnyTensor::I64(Tensor::from_vec(
            &shape,
            idx.iter()
                .map(|&i| i64::from_le_bytes(at(i).try_into().expect("8")))
                .collect(),
        )?),
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn rejects_arbitrary_global() {
        let p = b"\x80\x02cos\nsystem\n.";
        let e = parse_pickle(p, "t").unwrap_err();
        assert!(e.to_string().contains("unexpected global os.system"), "{e}");
    }
    #[test]
    fn rejects_unknown_opcode_and_truncation() {
        let e = parse_pickle(b"\x80\x02}\xff", "t").unwrap_err();
        assert!(e.to_string().contains("opcode 0xff"), "{e}");
        let e = parse_pickle(b"\x80\x02X\x10\x00\x00\x00ab", "t").unwrap_err();
        assert!(e.to_string().contains("truncated"), "{e}");
    }
    #[test]
    fn bounds_nesting_depth() {
        let mut p = b"\x80\x02".to_vec();
        p.extend(std::iter::repeat_n(b']', 100));
        p.extend(std::iter::repeat_n(b'a', 99));
        p.push(b'.');
        let e = parse_pickle(&p, "t").unwrap_err();
        assert!(
            matches!(e, Error::Limit { .. } | Error::Format { .. }),
            "{e}"
        );
    }
}
