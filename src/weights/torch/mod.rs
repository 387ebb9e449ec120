//! PyTorch checkpoints in torch's zip format (`torch.save` since 1.6: `.pth`, `.pt`, `.bin`), read
//! through a restricted unpickler that rebuilds tensors and plain containers only: the globals that
//! `torch.load(weights_only=True)` allows for them (`_get_allowed_globals` in
//! torch/_weights_only_unpickler.py) and no others. Nothing named in the file is imported or run.
//!
//! The archive (torch/serialization.py, `_save`) keeps every entry under one folder, the archive
//! name: the file stem when `torch.save` is given a path (`small/` for `small.pth`), `archive/` for
//! a file object. In it:
//! - `data.pkl`: the object tree, pickled with protocol 2 unless `pickle_protocol` says otherwise;
//! - `data/<key>`: one stored (uncompressed) entry per storage, its raw elements;
//! - `byteorder`: `little` or `big` (absent before torch 2.1, meaning little).
//!
//! A tensor is the call `_rebuild_tensor_v2(storage, offset, size, stride, requires_grad, hooks
//! [, metadata])` whose storage is the persistent id `('storage', torch.FloatStorage, key,
//! location, numel)` (`persistent_id` in `_save`); its elements are gathered, honouring offset and
//! strides, into a row-major [`TorchTensor`].
//!
//! Hostile input gives an error, never a panic nor an allocation out of proportion to the file:
//! the memo, stack and nesting are bounded, every length is checked against the bytes left, the
//! elements gathered into tensors against the storage bytes the archive holds, and the tree built
//! from the pickle (where the memo shares one object from many places) against the pickle's size.

use crate::error::{Error, Result};
use std::collections::HashMap;
use std::io::Cursor;
use std::path::Path;
use std::sync::Arc;

/// Deepest nesting of containers, and of open MARKs, accepted (state dicts nest 3 or 4 deep).
const MAX_DEPTH: usize = 1000;
/// Largest data.pkl read (a state dict's pickle is a few MB even for billions of parameters).
const MAX_PICKLE_BYTES: usize = 1 << 30;
/// Most values on the pickle stack at once (the pickler writes items in batches of 1000).
const MAX_STACK: usize = 1 << 22;
/// Most dimensions of a tensor.
const MAX_DIMS: usize = 64;
/// The tensors may gather this many times the storage bytes the pickle references (views that
/// overlap, a tensor and its slice saved side by side), plus `GATHER_SLACK` bytes (small expanded
/// tensors, whose stride 0 repeats one element).
const GATHER_FACTOR: u64 = 4;
const GATHER_SLACK: u64 = 4 << 20;
/// The tree built from the pickle may take this many bytes per pickle byte (a memo reference of 2
/// bytes copies a whole subtree), plus `TREE_SLACK`.
const TREE_FACTOR: usize = 64;
const TREE_SLACK: usize = 1 << 20;

const CORRUPT: &str =
    "the file is truncated or corrupt: download it again, or save it again with torch.save";
const RESAVE: &str = "save the weights alone instead, e.g. torch.save(model.state_dict(), f)";

/// A value of the unpickled object tree.
#[derive(Clone, Debug, PartialEq)]
pub enum Value {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    /// `bytes` and `bytearray`.
    Bytes(Vec<u8>),
    /// A list; also a `set` or `frozenset`, in pickle order.
    List(Vec<Value>),
    /// A tuple; also a `torch.Size`.
    Tuple(Vec<Value>),
    /// A dict or `collections.OrderedDict`, in insertion order. The `_metadata` attribute that
    /// `state_dict()` attaches to its OrderedDict is dropped.
    Dict(Vec<(Value, Value)>),
    /// A tensor or `nn.Parameter`.
    Tensor(TorchTensor),
}

impl Value {
    /// The value under the string key `key` when this is a dict.
    pub fn get(&self, key: &str) -> Option<&Value> {
        match self {
            Value::Dict(items) => items.iter().find_map(|(k, v)| match k {
                Value::Str(s) if s == key => Some(v),
                _ => None,
            }),
            _ => None,
        }
    }
}

/// The element types read. Float tensors are held as f32 (f64 is rounded), integer and bool
/// tensors as i64 (exact).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum TorchDtype {
    F32,
    F16,
    BF16,
    F64,
    I64,
    I32,
    I16,
    I8,
    U8,
    Bool,
}

impl TorchDtype {
    const ALL: [TorchDtype; 10] = [
        TorchDtype::F32,
        TorchDtype::F16,
        TorchDtype::BF16,
        TorchDtype::F64,
        TorchDtype::I64,
        TorchDtype::I32,
        TorchDtype::I16,
        TorchDtype::I8,
        TorchDtype::U8,
        TorchDtype::Bool,
    ];

    /// torch's name: `float32`, `bfloat16`, `int64`, `bool`, ...
    pub fn name(self) -> &'static str {
        self.names().0
    }

    /// Bytes per element in a storage.
    pub fn size(self) -> usize {
        match self {
            TorchDtype::F64 | TorchDtype::I64 => 8,
            TorchDtype::F32 | TorchDtype::I32 => 4,
            TorchDtype::F16 | TorchDtype::BF16 | TorchDtype::I16 => 2,
            TorchDtype::I8 | TorchDtype::U8 | TorchDtype::Bool => 1,
        }
    }

    /// Whether tensors of this dtype read as f32 ([`TorchTensor::to_f32`]) rather than i64.
    pub fn is_float(self) -> bool {
        matches!(
            self,
            TorchDtype::F32 | TorchDtype::F16 | TorchDtype::BF16 | TorchDtype::F64
        )
    }

    /// (dtype name, legacy storage class) as in `torch.storage._dtype_to_storage_type_map`.
    fn names(self) -> (&'static str, &'static str) {
        match self {
            TorchDtype::F32 => ("float32", "FloatStorage"),
            TorchDtype::F16 => ("float16", "HalfStorage"),
            TorchDtype::BF16 => ("bfloat16", "BFloat16Storage"),
            TorchDtype::F64 => ("float64", "DoubleStorage"),
            TorchDtype::I64 => ("int64", "LongStorage"),
            TorchDtype::I32 => ("int32", "IntStorage"),
            TorchDtype::I16 => ("int16", "ShortStorage"),
            TorchDtype::I8 => ("int8", "CharStorage"),
            TorchDtype::U8 => ("uint8", "ByteStorage"),
            TorchDtype::Bool => ("bool", "BoolStorage"),
        }
    }
}

/// A tensor gathered into row-major order.
#[derive(Clone, Debug, PartialEq)]
pub struct TorchTensor {
    pub dtype: TorchDtype,
    pub shape: Vec<usize>,
    /// Shared: a tensor the pickle references twice (tied weights) is held once.
    data: Data,
}

#[derive(Clone, PartialEq)]
enum Data {
    F32(Arc<Vec<f32>>),
    I64(Arc<Vec<i64>>),
}

impl std::fmt::Debug for Data {
    fn fmt(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
        match self {
            Data::F32(v) => write!(f, "F32({} values)", v.len()),
            Data::I64(v) => write!(f, "I64({} values)", v.len()),
        }
    }
}

impl TorchTensor {
    /// The elements as f32 for the float dtypes; None for integer and bool tensors.
    pub fn to_f32(&self) -> Option<Vec<f32>> {
        match &self.data {
            Data::F32(v) => Some(v.to_vec()),
            Data::I64(_) => None,
        }
    }

    /// The elements as i64 for the integer and bool dtypes; None for float tensors.
    pub fn to_i64(&self) -> Option<Vec<i64>> {
        match &self.data {
            Data::I64(v) => Some(v.to_vec()),
            Data::F32(_) => None,
        }
    }

    /// [`Self::to_f32`] by value: no copy unless the pickle shares the tensor's data.
    pub fn into_f32(self) -> Option<Vec<f32>> {
        match self.data {
            Data::F32(v) => Some(Arc::try_unwrap(v).unwrap_or_else(|shared| (*shared).clone())),
            Data::I64(_) => None,
        }
    }

    /// [`Self::to_f32`] without the copy.
    pub fn as_f32(&self) -> Option<&[f32]> {
        match &self.data {
            Data::F32(v) => Some(v),
            Data::I64(_) => None,
        }
    }

    /// [`Self::to_i64`] without the copy.
    pub fn as_i64(&self) -> Option<&[i64]> {
        match &self.data {
            Data::I64(v) => Some(v),
            Data::F32(_) => None,
        }
    }

    /// The element count: the product of the shape.
    pub fn numel(&self) -> usize {
        match &self.data {
            Data::F32(v) => v.len(),
            Data::I64(v) => v.len(),
        }
    }
}

/// Whether a file starting with these bytes is a zip archive, as `torch.save` writes since 1.6.
pub fn is_torch_zip(bytes_prefix: &[u8]) -> bool {
    bytes_prefix.starts_with(b"PK\x03\x04")
}

/// Reads a whole checkpoint file.
pub fn read(path: &Path) -> Result<Value> {
    let bytes = std::fs::read(path).map_err(|e| bad(path, format!("cannot read: {e}")))?;
    read_bytes(path, &bytes)
}

/// Reads a checkpoint held in memory; `path_for_errors` names it in errors.
pub fn read_bytes(path_for_errors: &Path, bytes: &[u8]) -> Result<Value> {
    let path = path_for_errors;
    if !is_torch_zip(bytes) {
        return Err(bad(path, not_zip_message(bytes)));
    }
    let mut archive = Archive::open(path, bytes)?;
    let pickle = archive.entry("data.pkl")?.ok_or_else(|| {
        let what = format!("no {}/data.pkl entry", archive.prefix);
        bad(
            path,
            format!("{what}: not a torch.save checkpoint; {RESAVE}"),
        )
    })?;
    if pickle.len() > MAX_PICKLE_BYTES {
        return Err(bad(
            path,
            format!(
                "{}/data.pkl is {} bytes, more than the {MAX_PICKLE_BYTES} this reader accepts; \
                 {RESAVE}",
                archive.prefix,
                pickle.len()
            ),
        ));
    }
    unpickle::run(pickle, &mut archive)
}

fn bad(path: &Path, message: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.into(),
    }
}

fn not_zip_message(bytes: &[u8]) -> String {
    let head: Vec<u8> = bytes.iter().take(4).copied().collect();
    if head.first() == Some(&op::PROTO) && head.get(1).is_some_and(|p| (2..=5).contains(p)) {
        "a raw pickle: the legacy PyTorch format (torch.save before 1.6, or \
         _use_new_zipfile_serialization=False), which is not read. Save it again with torch >= 1.6 \
         in the zip format, `torch.save(torch.load(f), f2)`, or as safetensors \
         (`safetensors.torch.save_file(torch.load(f), f2)`)"
            .to_string()
    } else {
        format!(
            "not a PyTorch checkpoint: torch.save (since 1.6) writes a zip archive starting with \
             PK\\x03\\x04, this file starts with {head:02x?}; check the path, or convert the \
             weights to safetensors"
        )
    }
}

// ---------------------------------------------------------------------------------------------
// The zip container
// ---------------------------------------------------------------------------------------------

/// The archive's entries under its folder, and the storages the pickle has referenced so far.
struct Archive<'z> {
    path: &'z Path,
    bytes: &'z [u8],
    zip: zip::ZipArchive<Cursor<&'z [u8]>>,
    /// The folder every entry sits in (torch: the file stem, or `archive`).
    prefix: String,
    big_endian: bool,
    storages: HashMap<String, &'z [u8]>,
    /// Bytes of the distinct storages referenced, the base of the gathering budget.
    storage_bytes: u64,
}

impl<'z> Archive<'z> {
    fn open(path: &'z Path, bytes: &'z [u8]) -> Result<Self> {
        let zip = zip::ZipArchive::new(Cursor::new(bytes))
            .map_err(|e| bad(path, format!("not a readable zip archive ({e}); {CORRUPT}")))?;
        let prefix = archive_folder(&zip).map_err(|m| bad(path, m))?;
        let mut a = Archive {
            path,
            bytes,
            zip,
            prefix,
            big_endian: false,
            storages: HashMap::new(),
            storage_bytes: 0,
        };
        if a.zip
            .index_for_name(&format!("{}/constants.pkl", a.prefix))
            .is_some()
        {
            return Err(bad(
                path,
                "a TorchScript archive (torch.jit.save), which is not read: load it with \
                 torch.jit.load and save model.state_dict() with torch.save",
            ));
        }
        a.big_endian = match a.entry("byteorder")?.map(|b| b.trim_ascii()) {
            None | Some(b"little") => false,
            Some(b"big") => true,
            Some(other) => {
                return Err(bad(
                    path,
                    format!(
                        "{}/byteorder says {:?}, neither \"little\" nor \"big\"; {CORRUPT}",
                        a.prefix,
                        String::from_utf8_lossy(other)
                    ),
                ))
            }
        };
        Ok(a)
    }

    /// The bytes of entry `<prefix>/<rel>`, None when absent. Only stored entries are read (torch
    /// writes no others); their CRC-32 is checked on the way.
    fn entry(&mut self, rel: &str) -> Result<Option<&'z [u8]>> {
        let name = format!("{}/{rel}", self.prefix);
        let Some(i) = self.zip.index_for_name(&name) else {
            return Ok(None);
        };
        let path = self.path;
        let fail = |m: String| bad(path, format!("entry {name}: {m}"));
        let mut f = self
            .zip
            .by_index(i)
            .map_err(|e| fail(format!("{e}; {CORRUPT}")))?;
        if f.compression() != zip::CompressionMethod::Stored {
            return Err(fail(format!(
                "compressed with {}, but torch.save stores entries uncompressed; save the \
                 checkpoint again with torch.save (or re-zip it with `zip -0`)",
                f.compression()
            )));
        }
        let (start, len) = (f.data_start(), f.compressed_size());
        std::io::copy(&mut f, &mut std::io::sink()).map_err(|e| fail(format!("{e}; {CORRUPT}")))?;
        let range = start.and_then(|s| {
            let s = usize::try_from(s).ok()?;
            Some(s..s.checked_add(usize::try_from(len).ok()?)?)
        });
        let data = range.and_then(|r| self.bytes.get(r)).ok_or_else(|| {
            fail(format!(
                "its {len} bytes lie outside the file's {} bytes; {CORRUPT}",
                self.bytes.len()
            ))
        })?;
        Ok(Some(data))
    }

    /// The record `data/<key>`, read once per key.
    fn storage(&mut self, key: &str) -> Result<std::result::Result<&'z [u8], String>> {
        if let Some(&s) = self.storages.get(key) {
            return Ok(Ok(s));
        }
        let Some(s) = self.entry(&format!("data/{key}"))? else {
            return Ok(Err(format!(
                "the pickle references storage {key:?}, but the archive has no entry \
                 {}/data/{key}; {CORRUPT}",
                self.prefix
            )));
        };
        self.storage_bytes += s.len() as u64;
        self.storages.insert(key.to_string(), s);
        Ok(Ok(s))
    }
}

/// The folder holding `data.pkl`: the first entry's folder when it has one (torch's
/// PyTorchFileReader takes the archive name from the first entry), else the only one there is.
fn archive_folder(zip: &zip::ZipArchive<Cursor<&[u8]>>) -> std::result::Result<String, String> {
    let first = zip
        .file_names()
        .map(str::as_bytes)
        .next()
        .and_then(|n| n.split(|&b| b == b'/').next());
    let found: Vec<&[u8]> = zip
        .file_names()
        .map(str::as_bytes)
        .filter_map(|n| n.strip_suffix(b"/data.pkl"))
        .filter(|p| !p.is_empty() && !p.contains(&b'/'))
        .collect();
    let folder = match (first, found.as_slice()) {
        (Some(f), _) if found.contains(&f) => f,
        (_, [only]) => only,
        (_, []) => {
            let names: Vec<String> = zip
                .file_names()
                .map(str::as_bytes)
                .take(3)
                .map(|n| format!("{:?}", String::from_utf8_lossy(n)))
                .collect();
            let more = if zip.len() > 3 { ", ..." } else { "" };
            return Err(format!(
                "no <archive>/data.pkl entry among its {} entries ({}{more}), so this zip is not \
                 a torch.save checkpoint; {RESAVE}",
                zip.len(),
                names.join(", ")
            ));
        }
        (_, many) => {
            let names: Vec<String> = many
                .iter()
                .map(|p| String::from_utf8_lossy(p).into())
                .collect();
            return Err(format!(
                "several archives in one zip ({}), and torch.save writes one; {CORRUPT}",
                names.join(", ")
            ));
        }
    };
    String::from_utf8(folder.to_vec())
        .map_err(|_| format!("the archive folder's name is not UTF-8; {CORRUPT}"))
}

// ---------------------------------------------------------------------------------------------
// The restricted unpickler
// ---------------------------------------------------------------------------------------------

/// Declares each opcode once: a constant in `op` and its name for messages.
macro_rules! opcodes {
    ($($name:ident = $code:expr),* $(,)?) => {
        /// Opcodes (Python's Lib/pickle.py), protocols 0 to 5; the reader runs most of them.
        #[allow(dead_code)]
        mod op {
            $(pub const $name: u8 = $code;)*
        }

        /// The name of an opcode, for messages.
        fn op_name(code: u8) -> &'static str {
            match code {
                $(op::$name => stringify!($name),)*
                _ => "unknown",
            }
        }
    };
}

opcodes! {
    MARK = b'(', STOP = b'.', POP = b'0', POP_MARK = b'1', DUP = b'2', FLOAT = b'F', INT = b'I',
    BININT = b'J', BININT1 = b'K', LONG = b'L', BININT2 = b'M', NONE = b'N', PERSID = b'P',
    BINPERSID = b'Q', REDUCE = b'R', STRING = b'S', BINSTRING = b'T', SHORT_BINSTRING = b'U',
    UNICODE = b'V', BINUNICODE = b'X', APPEND = b'a', BUILD = b'b', GLOBAL = b'c', DICT = b'd',
    EMPTY_DICT = b'}', APPENDS = b'e', GET = b'g', BINGET = b'h', INST = b'i', LONG_BINGET = b'j',
    LIST = b'l', EMPTY_LIST = b']', OBJ = b'o', PUT = b'p', BINPUT = b'q', LONG_BINPUT = b'r',
    SETITEM = b's', TUPLE = b't', EMPTY_TUPLE = b')', SETITEMS = b'u', BINFLOAT = b'G',
    // Protocol 2.
    PROTO = 0x80, NEWOBJ = 0x81, EXT1 = 0x82, EXT2 = 0x83, EXT4 = 0x84, TUPLE1 = 0x85,
    TUPLE2 = 0x86, TUPLE3 = 0x87, NEWTRUE = 0x88, NEWFALSE = 0x89, LONG1 = 0x8a, LONG4 = 0x8b,
    // Protocol 3.
    BINBYTES = b'B', SHORT_BINBYTES = b'C',
    // Protocol 4.
    SHORT_BINUNICODE = 0x8c, BINUNICODE8 = 0x8d, BINBYTES8 = 0x8e, EMPTY_SET = 0x8f,
    ADDITEMS = 0x90, FROZENSET = 0x91, NEWOBJ_EX = 0x92, STACK_GLOBAL = 0x93, MEMOIZE = 0x94,
    FRAME = 0x95,
    // Protocol 5.
    BYTEARRAY8 = 0x96, NEXT_BUFFER = 0x97, READONLY_BUFFER = 0x98,
}

/// The globals this reader resolves: torch's weights_only list, less what no state dict holds
/// (quantized, sparse, nested and subclass tensors, devices, complex numbers, Counter), plus two
/// harmless constructors that list lacks: `builtins.frozenset`, and `builtins.bytes`, which
/// protocol 2 writes for `b""`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
enum Global {
    OrderedDict,
    RebuildTensor,
    RebuildTensorV2,
    RebuildTensorV3,
    RebuildParameter,
    RebuildParameterWithState,
    RebuildFromTypeV2,
    TensorClass,
    ParameterClass,
    Size,
    Encode,
    Set,
    FrozenSet,
    ByteArray,
    Bytes,
    /// `torch.FloatStorage` etc.; None for `torch.storage.UntypedStorage` (bytes).
    StorageClass(Option<TorchDtype>),
    Dtype(TorchDtype),
}

impl Global {
    fn name(self) -> String {
        let s = match self {
            Global::OrderedDict => "collections.OrderedDict",
            Global::RebuildTensor => "torch._utils._rebuild_tensor",
            Global::RebuildTensorV2 => "torch._utils._rebuild_tensor_v2",
            Global::RebuildTensorV3 => "torch._utils._rebuild_tensor_v3",
            Global::RebuildParameter => "torch._utils._rebuild_parameter",
            Global::RebuildParameterWithState => "torch._utils._rebuild_parameter_with_state",
            Global::RebuildFromTypeV2 => "torch._tensor._rebuild_from_type_v2",
            Global::TensorClass => "torch.Tensor",
            Global::ParameterClass => "torch.nn.parameter.Parameter",
            Global::Size => "torch.Size",
            Global::Encode => "_codecs.encode",
            Global::Set => "builtins.set",
            Global::FrozenSet => "builtins.frozenset",
            Global::ByteArray => "builtins.bytearray",
            Global::Bytes => "builtins.bytes",
            Global::StorageClass(None) => "torch.storage.UntypedStorage",
            Global::StorageClass(Some(d)) => return format!("torch.{}", d.names().1),
            Global::Dtype(d) => return format!("torch.{}", d.name()),
        };
        s.to_string()
    }

    /// Resolves `module.name`, or says why not. Python 2 names (`__builtin__`) map as pickle's
    /// fix_imports does; protocol 2 writes them.
    fn resolve(module: &str, name: &str) -> std::result::Result<Global, String> {
        let module = if module == "__builtin__" {
            "builtins"
        } else {
            module
        };
        let simple = [
            Global::OrderedDict,
            Global::RebuildTensor,
            Global::RebuildTensorV2,
            Global::RebuildTensorV3,
            Global::RebuildParameter,
            Global::RebuildParameterWithState,
            Global::RebuildFromTypeV2,
            Global::TensorClass,
            Global::ParameterClass,
            Global::Size,
            Global::Encode,
            Global::Set,
            Global::FrozenSet,
            Global::ByteArray,
            Global::Bytes,
            Global::StorageClass(None),
        ];
        let full = format!("{module}.{name}");
        if let Some(g) = simple.into_iter().find(|g| g.name() == full) {
            return Ok(g);
        }
        if full == "torch.UntypedStorage" {
            return Ok(Global::StorageClass(None));
        }
        if module == "torch" {
            if let Some(&d) = TorchDtype::ALL.iter().find(|d| d.names().1 == name) {
                return Ok(Global::StorageClass(Some(d)));
            }
            if let Some(&d) = TorchDtype::ALL.iter().find(|d| d.name() == name) {
                return Ok(Global::Dtype(d));
            }
            if name.ends_with("Storage") || is_torch_dtype_name(name) {
                return Err(format!(
                    "{full:?} is a tensor type this reader does not hold: only float32, \
                     float16, bfloat16, float64, int64, int32, int16, int8, uint8 and bool tensors \
                     are read; convert the tensor (e.g. `t.float()`) before saving"
                ));
            }
        }
        let hint = if module.starts_with("__torch__") {
            "; this looks like a TorchScript archive (torch.jit.save): load it with \
             torch.jit.load and save model.state_dict() with torch.save"
        } else if module.starts_with("torch.nn.modules") {
            "; a whole module was pickled (torch.save(model)): save model.state_dict() instead"
        } else {
            "; save the weights alone, e.g. torch.save(model.state_dict(), f), or convert them to \
             safetensors"
        };
        Err(format!(
            "global {full:?} is not allowed: only tensors and plain containers are read (what \
             torch.load(weights_only=True) accepts){hint}"
        ))
    }
}

/// torch dtypes outside [`TorchDtype`] (`_new_dtypes`, complex, quantized), for a clearer message.
fn is_torch_dtype_name(name: &str) -> bool {
    ["uint", "int", "float", "complex", "qint", "quint", "bits"]
        .iter()
        .filter_map(|p| name.strip_prefix(p))
        .any(|rest| rest.starts_with(|c: char| c.is_ascii_digit()))
}

// ---------------------------------------------------------------------------------------------
// Element decoding
// ---------------------------------------------------------------------------------------------

/// `N` bytes of an element in little-endian order.
fn le<const N: usize>(c: &[u8], big: bool) -> [u8; N] {
    let mut a = [0u8; N];
    a.iter_mut().zip(c).for_each(|(d, s)| *d = *s);
    if big {
        a.reverse();
    }
    a
}

/// The tensor's elements from its storage bytes; None if any lies outside (checked before).
fn decode(
    bytes: &[u8],
    dtype: TorchDtype,
    big: bool,
    offset: usize,
    shape: &[usize],
    stride: &[usize],
) -> Option<Data> {
    let w = dtype.size();
    let float = |f: fn(&[u8], bool) -> f32| {
        let v = gather(bytes, w, offset, shape, stride, |c| f(c, big))?;
        Some(Data::F32(Arc::new(v)))
    };
    let int = |f: fn(&[u8], bool) -> i64| {
        let v = gather(bytes, w, offset, shape, stride, |c| f(c, big))?;
        Some(Data::I64(Arc::new(v)))
    };
    match dtype {
        TorchDtype::F32 => float(|c, b| f32::from_le_bytes(le(c, b))),
        TorchDtype::F16 => float(|c, b| super::f16_to_f32(u16::from_le_bytes(le(c, b)))),
        TorchDtype::BF16 => {
            float(|c, b| f32::from_bits((u16::from_le_bytes(le(c, b)) as u32) << 16))
        }
        TorchDtype::F64 => float(|c, b| f64::from_le_bytes(le(c, b)) as f32),
        TorchDtype::I64 => int(|c, b| i64::from_le_bytes(le(c, b))),
        TorchDtype::I32 => int(|c, b| i32::from_le_bytes(le(c, b)) as i64),
        TorchDtype::I16 => int(|c, b| i16::from_le_bytes(le(c, b)) as i64),
        TorchDtype::I8 => int(|c, _| i8::from_le_bytes(le(c, false)) as i64),
        TorchDtype::U8 => int(|c, _| u8::from_le_bytes(le(c, false)) as i64),
        TorchDtype::Bool => int(|c, _| (c.first() != Some(&0)) as i64),
    }
}

/// Gathers elements of `w` bytes at storage positions offset + sum(index * stride) in row-major
/// order of `shape`. The caller has checked that the last position lies inside `bytes` and set the
/// stride of every size-1 dimension to 0, so no sum below overflows.
fn gather<T>(
    bytes: &[u8],
    w: usize,
    offset: usize,
    shape: &[usize],
    stride: &[usize],
    decode: impl Fn(&[u8]) -> T,
) -> Option<Vec<T>> {
    let numel: usize = shape.iter().product();
    if numel == 0 {
        return Some(Vec::new());
    }
    let at = |e: usize| bytes.get(e * w..e * w + w).map(&decode);
    // Row-major contiguous (what state dicts hold): one slice.
    let mut expect = 1;
    let contiguous = shape.iter().zip(stride).rev().all(|(&n, &s)| {
        let ok = n == 1 || s == expect;
        expect *= n;
        ok
    });
    if contiguous {
        let b = bytes.get(offset * w..(offset + numel) * w)?;
        return Some(b.chunks_exact(w).map(&decode).collect());
    }
    let (Some(&inner), Some(&step)) = (shape.last(), stride.last()) else {
        return at(offset).map(|v| vec![v]);
    };
    let outer = shape.len() - 1;
    let mut out = Vec::with_capacity(numel);
    let mut index = vec![0usize; outer];
    let mut base = offset;
    loop {
        for j in 0..inner {
            out.push(at(base + j * step)?);
        }
        // Advance the odometer over the outer dimensions.
        let mut d = outer;
        loop {
            if d == 0 {
                return Some(out);
            }
            d -= 1;
            index[d] += 1;
            base += stride[d];
            if index[d] < shape[d] {
                break;
            }
            base -= stride[d] * shape[d];
            index[d] = 0;
        }
    }
}

mod unpickle;

#[cfg(test)]
mod tests;
