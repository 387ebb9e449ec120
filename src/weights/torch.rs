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
use std::collections::hash_map::RandomState;
use std::collections::HashMap;
use std::hash::{BuildHasher, Hash};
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
    let mut u = Unpickler::new(pickle, &mut archive);
    let root = u.run()?;
    u.value_tree(root)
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

/// A storage the pickle referenced: its record's bytes as numel elements of `dtype`.
struct Storage<'z> {
    key: String,
    dtype: TorchDtype,
    bytes: &'z [u8],
}

/// An object of the pickle, in an arena: the stack and memo hold indices, so that a container
/// built after it is memoized (the pickler memoizes it empty, then fills it) is one object.
enum Node<'z> {
    None,
    Bool(bool),
    Int(i64),
    Float(f64),
    Str(String),
    Bytes(Vec<u8>),
    List(Vec<Id>),
    Tuple(Vec<Id>),
    Set(Vec<Id>),
    Dict {
        items: Vec<(Id, Id)>,
        /// Key hash -> position of the first item with that hash.
        index: HashMap<u64, usize>,
        ordered: bool,
    },
    Tensor(TorchTensor),
    Storage(Storage<'z>),
    Global(Global),
}

type Id = usize;

impl Node<'_> {
    /// What the node is, with its article, for messages: "an int", "an OrderedDict", ...
    fn kind(&self) -> String {
        let s = match self {
            Node::None => "None",
            Node::Bool(_) => "a bool",
            Node::Int(_) => "an int",
            Node::Float(_) => "a float",
            Node::Str(_) => "a str",
            Node::Bytes(_) => "bytes",
            Node::List(_) => "a list",
            Node::Tuple(_) => "a tuple",
            Node::Set(_) => "a set",
            Node::Dict { ordered: true, .. } => "an OrderedDict",
            Node::Dict { .. } => "a dict",
            Node::Tensor(_) => "a tensor",
            Node::Storage(_) => "a storage",
            Node::Global(g) => return g.name(),
        };
        s.to_string()
    }

    fn dict(ordered: bool) -> Self {
        Node::Dict {
            items: Vec::new(),
            index: HashMap::new(),
            ordered,
        }
    }
}

/// What a node hashes as, Python's way: `1`, `1.0` and `True` are one key.
#[derive(Hash)]
enum HashKey<'a> {
    None,
    Int(i64),
    Float(u64),
    Str(&'a str),
    Bytes(&'a [u8]),
    Tuple(&'a [u64]),
    Global(Global),
    Identity(Id),
}

/// A float that equals an i64, as that i64.
fn integral(f: f64) -> Option<i64> {
    let two_63 = (1u64 << 63) as f64;
    (f.fract() == 0.0 && (-two_63..two_63).contains(&f)).then_some(f as i64)
}

/// Whether two hashable nodes are equal as dict keys. `work` counts the nodes compared across the
/// whole read: tuples that share subtuples through the memo would otherwise cost exponential time.
fn key_eq(
    nodes: &[Slot],
    a: Id,
    b: Id,
    depth: usize,
    work: &mut usize,
) -> std::result::Result<bool, String> {
    if a == b {
        return Ok(true);
    }
    *work = work.saturating_sub(1);
    if *work == 0 || depth > MAX_DEPTH {
        return Err(format!(
            "dict keys too costly to compare (deep or widely shared tuples); {CORRUPT}"
        ));
    }
    let num = |n: &Node| match n {
        Node::Bool(b) => Some((Some(*b as i64), *b as i64 as f64)),
        Node::Int(i) => Some((Some(*i), *i as f64)),
        Node::Float(f) => Some((integral(*f), *f)),
        _ => None,
    };
    let (x, y) = (&nodes[a].node, &nodes[b].node);
    Ok(match (x, y) {
        (Node::None, Node::None) => true,
        (Node::Str(s), Node::Str(t)) => s == t,
        (Node::Bytes(s), Node::Bytes(t)) => s == t,
        (Node::Global(g), Node::Global(h)) => g == h,
        (Node::Tuple(s), Node::Tuple(t)) => {
            if s.len() != t.len() {
                return Ok(false);
            }
            for (&i, &j) in s.iter().zip(t) {
                if !key_eq(nodes, i, j, depth + 1, work)? {
                    return Ok(false);
                }
            }
            true
        }
        _ => match (num(x), num(y)) {
            (Some((Some(i), _)), Some((Some(j), _))) => i == j,
            (Some((None, f)), Some((None, g))) => f == g,
            _ => false,
        },
    })
}

struct Slot<'z> {
    node: Node<'z>,
    /// None when unhashable (lists, dicts, sets and tuples holding them).
    hash: Option<u64>,
}

/// Reads a pickle opcode by opcode into an arena of [`Node`]s.
struct Unpickler<'p, 'z> {
    code: &'z [u8],
    pos: usize,
    /// Where the opcode being run starts, and what it is, for messages.
    at: usize,
    op: Option<u8>,
    nodes: Vec<Slot<'z>>,
    stack: Vec<Id>,
    /// Stack lengths at each open MARK; nothing below the innermost is reachable.
    marks: Vec<usize>,
    memo: HashMap<u32, Id>,
    archive: &'p mut Archive<'z>,
    hasher: RandomState,
    key_work: usize,
    /// Source bytes gathered into tensors so far.
    gathered: u64,
}

impl<'p, 'z> Unpickler<'p, 'z> {
    fn new(code: &'z [u8], archive: &'p mut Archive<'z>) -> Self {
        Unpickler {
            code,
            pos: 0,
            at: 0,
            op: None,
            nodes: Vec::new(),
            stack: Vec::new(),
            marks: Vec::new(),
            memo: HashMap::new(),
            archive,
            hasher: RandomState::new(),
            key_work: 4 * code.len() + 4096,
            gathered: 0,
        }
    }

    fn fail(&self, message: impl std::fmt::Display) -> Error {
        let opcode = self
            .op
            .map_or(String::new(), |c| format!(" (opcode {})", op_name(c)));
        bad(
            self.archive.path,
            format!(
                "{}/data.pkl byte {}{opcode}: {message}",
                self.archive.prefix, self.at
            ),
        )
    }

    // --- Reading the opcode stream ---

    fn take(&mut self, n: u64) -> Result<&'z [u8]> {
        let left = self.code.len() - self.pos;
        let Some(n) = usize::try_from(n).ok().filter(|&n| n <= left) else {
            return Err(self.fail(format!("needs {n} more bytes, {left} are left; {CORRUPT}")));
        };
        let s = &self.code[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn fixed<const N: usize>(&mut self) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.iter_mut()
            .zip(self.take(N as u64)?)
            .for_each(|(d, s)| *d = *s);
        Ok(a)
    }

    fn byte(&mut self) -> Result<u8> {
        Ok(self.fixed::<1>()?[0])
    }

    fn u32(&mut self) -> Result<u32> {
        Ok(u32::from_le_bytes(self.fixed()?))
    }

    fn u64(&mut self) -> Result<u64> {
        Ok(u64::from_le_bytes(self.fixed()?))
    }

    /// A text line without its `\n` (GLOBAL, INT, LONG), as UTF-8.
    fn line(&mut self) -> Result<&'z str> {
        let rest = &self.code[self.pos..];
        let Some(n) = rest.iter().position(|&b| b == b'\n') else {
            return Err(self.fail(format!("no end of line before the end; {CORRUPT}")));
        };
        let line = self.take(n as u64 + 1)?;
        std::str::from_utf8(&line[..n])
            .map_err(|_| self.fail(format!("a text argument is not UTF-8; {CORRUPT}")))
    }

    fn string(&mut self, n: u64) -> Result<Node<'z>> {
        let b = self.take(n)?;
        match std::str::from_utf8(b) {
            Ok(s) => Ok(Node::Str(s.to_string())),
            Err(_) => Err(self.fail(format!("a string is not valid UTF-8; {CORRUPT}"))),
        }
    }

    // --- The stack and memo ---

    fn alloc(&mut self, node: Node<'z>) -> Id {
        let id = self.nodes.len();
        let h = |k: HashKey| Some(self.hasher.hash_one(k));
        let hash = match &node {
            Node::None => h(HashKey::None),
            Node::Bool(b) => h(HashKey::Int(*b as i64)),
            Node::Int(i) => h(HashKey::Int(*i)),
            Node::Float(f) => match integral(*f) {
                Some(i) => h(HashKey::Int(i)),
                None => h(HashKey::Float(f.to_bits())),
            },
            Node::Str(s) => h(HashKey::Str(s)),
            Node::Bytes(b) => h(HashKey::Bytes(b)),
            Node::Tuple(items) => {
                let hashes: Option<Vec<u64>> = items.iter().map(|&i| self.nodes[i].hash).collect();
                hashes.and_then(|hs| h(HashKey::Tuple(&hs)))
            }
            Node::Global(g) => h(HashKey::Global(*g)),
            Node::Tensor(_) | Node::Storage(_) => h(HashKey::Identity(id)),
            Node::List(_) | Node::Set(_) | Node::Dict { .. } => None,
        };
        self.nodes.push(Slot { node, hash });
        id
    }

    fn push(&mut self, node: Node<'z>) -> Result<()> {
        let id = self.alloc(node);
        self.push_id(id)
    }

    fn push_id(&mut self, id: Id) -> Result<()> {
        if self.stack.len() >= MAX_STACK {
            return Err(self.fail(format!(
                "more than {MAX_STACK} values on the stack; {CORRUPT}"
            )));
        }
        self.stack.push(id);
        Ok(())
    }

    fn base(&self) -> usize {
        self.marks.last().copied().unwrap_or(0)
    }

    fn pop(&mut self) -> Result<Id> {
        if self.stack.len() <= self.base() {
            return Err(self.fail(format!("takes a value from an empty stack; {CORRUPT}")));
        }
        self.stack.pop().ok_or_else(|| self.fail("empty stack"))
    }

    fn top(&self) -> Result<Id> {
        match self.stack.last() {
            Some(&id) if self.stack.len() > self.base() => Ok(id),
            _ => Err(self.fail(format!("needs a value on an empty stack; {CORRUPT}"))),
        }
    }

    fn pop_mark(&mut self) -> Result<Vec<Id>> {
        let Some(m) = self.marks.pop() else {
            return Err(self.fail(format!("no MARK is open; {CORRUPT}")));
        };
        Ok(self.stack.split_off(m.min(self.stack.len())))
    }

    fn node(&self, id: Id) -> &Node<'z> {
        &self.nodes[id].node
    }

    fn memo_get(&mut self, i: u32) -> Result<()> {
        match self.memo.get(&i) {
            Some(&id) => self.push_id(id),
            None => Err(self.fail(format!("memo entry {i} was never set; {CORRUPT}"))),
        }
    }

    fn memo_put(&mut self, i: u32) -> Result<()> {
        let id = self.top()?;
        self.memo.insert(i, id);
        Ok(())
    }

    // --- Running ---

    /// Runs to STOP; returns the root object.
    fn run(&mut self) -> Result<Id> {
        loop {
            self.at = self.pos;
            self.op = None;
            let code = self.byte().map_err(|_| {
                self.fail(format!("the pickle ends without a STOP opcode; {CORRUPT}"))
            })?;
            self.op = Some(code);
            if code == op::STOP {
                return self.pop();
            }
            self.step(code)?;
        }
    }

    fn step(&mut self, code: u8) -> Result<()> {
        if let Some(node) = self.literal(code)? {
            return self.push(node);
        }
        use op::*;
        match code {
            PROTO => match self.byte()? {
                0..=5 => Ok(()),
                p => Err(self.fail(format!("pickle protocol {p} is newer than 5; {CORRUPT}"))),
            },
            FRAME => self.u64().map(drop),
            MARK if self.marks.len() >= MAX_DEPTH => {
                Err(self.fail(format!("more than {MAX_DEPTH} nested MARKs; {CORRUPT}")))
            }
            MARK => {
                self.marks.push(self.stack.len());
                Ok(())
            }
            POP if self.stack.len() > self.base() => self.pop().map(drop),
            POP | POP_MARK => self.pop_mark().map(drop),
            DUP => self.top().and_then(|t| self.push_id(t)),
            TUPLE | LIST | FROZENSET | DICT => self.collect_mark(code),
            APPEND => self.pop().and_then(|v| self.extend(&[v], false)),
            APPENDS => self.pop_mark().and_then(|v| self.extend(&v, false)),
            ADDITEMS => self.pop_mark().and_then(|v| self.extend(&v, true)),
            SETITEM => {
                let (v, k) = (self.pop()?, self.pop()?);
                self.set_items(self.top()?, &[k, v])
            }
            SETITEMS => {
                let items = self.pop_mark()?;
                self.set_items(self.top()?, &items)
            }
            BINPUT => self.byte().and_then(|i| self.memo_put(i as u32)),
            LONG_BINPUT => self.u32().and_then(|i| self.memo_put(i)),
            MEMOIZE => self.memo_put(self.memo.len() as u32),
            BINGET => self.byte().and_then(|i| self.memo_get(i as u32)),
            LONG_BINGET => self.u32().and_then(|i| self.memo_get(i)),
            GLOBAL => {
                let (module, name) = (self.line()?, self.line()?);
                self.global(module, name)
            }
            STACK_GLOBAL => self.stack_global(),
            BINPERSID => {
                let storage = self.pop().and_then(|pid| self.persistent_load(pid))?;
                self.push(Node::Storage(storage))
            }
            REDUCE => {
                let (args, f) = (self.pop()?, self.pop()?);
                let r = self.call(f, args)?;
                self.push_id(r)
            }
            BUILD => self.build(),
            NEWOBJ | NEWOBJ_EX => self.new_object(code),
            other => Err(self.fail(format!(
                "opcode 0x{other:02x} is not one that torch.save writes for tensors and plain \
                 containers; {CORRUPT}"
            ))),
        }
    }

    /// The opcodes that push a new scalar, string, bytes or empty container; None for the others.
    fn literal(&mut self, code: u8) -> Result<Option<Node<'z>>> {
        use op::*;
        Ok(Some(match code {
            NONE => Node::None,
            NEWTRUE => Node::Bool(true),
            NEWFALSE => Node::Bool(false),
            BININT => Node::Int(i32::from_le_bytes(self.fixed()?) as i64),
            BININT1 => Node::Int(self.byte()? as i64),
            BININT2 => Node::Int(u16::from_le_bytes(self.fixed()?) as i64),
            LONG1 => {
                let n = self.byte()?;
                self.long(n as i64)?
            }
            LONG4 => {
                let n = i32::from_le_bytes(self.fixed()?);
                self.long(n as i64)?
            }
            INT | LONG => self.text_int(code)?,
            BINFLOAT => Node::Float(f64::from_be_bytes(self.fixed()?)),
            SHORT_BINUNICODE | SHORT_BINSTRING => {
                let n = self.byte()?;
                self.string(n as u64)?
            }
            BINUNICODE | BINSTRING => {
                let n = self.u32()?;
                self.string(n as u64)?
            }
            BINUNICODE8 => {
                let n = self.u64()?;
                self.string(n)?
            }
            SHORT_BINBYTES => {
                let n = self.byte()?;
                Node::Bytes(self.take(n as u64)?.to_vec())
            }
            BINBYTES => {
                let n = self.u32()?;
                Node::Bytes(self.take(n as u64)?.to_vec())
            }
            BINBYTES8 | BYTEARRAY8 => {
                let n = self.u64()?;
                Node::Bytes(self.take(n)?.to_vec())
            }
            EMPTY_TUPLE => Node::Tuple(Vec::new()),
            EMPTY_LIST => Node::List(Vec::new()),
            EMPTY_DICT => Node::dict(false),
            EMPTY_SET => Node::Set(Vec::new()),
            TUPLE1 | TUPLE2 | TUPLE3 => {
                let n = (code - TUPLE1 + 1) as usize;
                let mut items = (0..n).map(|_| self.pop()).collect::<Result<Vec<_>>>()?;
                items.reverse();
                Node::Tuple(items)
            }
            _ => return Ok(None),
        }))
    }

    /// TUPLE, LIST, FROZENSET and DICT: a container of the items above the innermost MARK.
    fn collect_mark(&mut self, code: u8) -> Result<()> {
        let items = self.pop_mark()?;
        let node = match code {
            op::TUPLE => Node::Tuple(items),
            op::LIST => Node::List(items),
            op::FROZENSET => Node::Set(items),
            _ => {
                let d = self.alloc(Node::dict(false));
                self.set_items(d, &items)?;
                return self.push_id(d);
            }
        };
        self.push(node)
    }

    fn stack_global(&mut self) -> Result<()> {
        let (name, module) = (self.pop()?, self.pop()?);
        match (self.node(module), self.node(name)) {
            (Node::Str(m), Node::Str(n)) => {
                let (m, n) = (m.clone(), n.clone());
                self.global(&m, &n)
            }
            _ => Err(self.fail(format!("module and name are not strings; {CORRUPT}"))),
        }
    }

    /// LONG1 / LONG4: a little-endian two's complement integer of `n` bytes.
    fn long(&mut self, n: i64) -> Result<Node<'z>> {
        if n < 0 {
            return Err(self.fail(format!("negative byte count {n}; {CORRUPT}")));
        }
        let b = self.take(n as u64)?;
        // Strip the sign extension Python may add (e.g. 2**63 - 1 takes 8 bytes, 2**63 takes 9).
        let neg = b.last().is_some_and(|&x| x & 0x80 != 0);
        let fill = if neg { 0xff } else { 0 };
        let mut len = b.len();
        while len > 8 && b[len - 1] == fill {
            len -= 1;
        }
        let mut a = [fill; 8];
        a.iter_mut().zip(&b[..len]).for_each(|(d, s)| *d = *s);
        let v = i64::from_le_bytes(a);
        if len > 8 || (v < 0) != neg {
            return Err(self.fail(format!(
                "an integer of {n} bytes does not fit in 64 bits; such integers are not read"
            )));
        }
        Ok(Node::Int(v))
    }

    /// INT and LONG in text form (protocol 0), `I01\n` and `I00\n` being True and False.
    fn text_int(&mut self, code: u8) -> Result<Node<'z>> {
        let line = self.line()?;
        Ok(match line {
            "01" if code == op::INT => Node::Bool(true),
            "00" if code == op::INT => Node::Bool(false),
            _ => match line.trim_end_matches('L').parse::<i64>() {
                Ok(v) => Node::Int(v),
                Err(_) => {
                    return Err(self.fail(format!(
                        "{line:?} is not an integer that fits in 64 bits; {CORRUPT}"
                    )))
                }
            },
        })
    }

    fn global(&mut self, module: &str, name: &str) -> Result<()> {
        let g = Global::resolve(module, name).map_err(|m| self.fail(m))?;
        self.push(Node::Global(g))
    }

    /// APPEND, APPENDS (onto a list) and ADDITEMS (onto a set).
    fn extend(&mut self, items: &[Id], onto_set: bool) -> Result<()> {
        let target = self.top()?;
        match (&mut self.nodes[target].node, onto_set) {
            (Node::List(l), false) | (Node::Set(l), true) => {
                l.extend_from_slice(items);
                Ok(())
            }
            _ => {
                let kind = self.node(target).kind();
                Err(self.fail(format!("adds items to {kind}; {CORRUPT}")))
            }
        }
    }

    /// SETITEM, SETITEMS and DICT: `items` are key, value, key, value, ...; a key given again
    /// replaces the value, as in Python.
    fn set_items(&mut self, dict: Id, items: &[Id]) -> Result<()> {
        if !items.len().is_multiple_of(2) {
            return Err(self.fail(format!("an odd number of keys and values; {CORRUPT}")));
        }
        for kv in items.chunks_exact(2) {
            let (k, v) = (kv[0], kv[1]);
            let Some(h) = self.nodes[k].hash else {
                let kind = self.node(k).kind();
                return Err(self.fail(format!(
                    "a dict key is {kind}, which is unhashable; {CORRUPT}"
                )));
            };
            let found = self.find_key(dict, k, h).map_err(|m| self.fail(m))?;
            let Node::Dict { items, index, .. } = &mut self.nodes[dict].node else {
                let kind = self.node(dict).kind();
                return Err(self.fail(format!("sets an item on {kind}; {CORRUPT}")));
            };
            match found {
                Some(i) => items[i].1 = v,
                None => {
                    index.entry(h).or_insert(items.len());
                    items.push((k, v));
                }
            }
        }
        Ok(())
    }

    /// The position in `dict` of a key equal to `k` (whose hash is `h`).
    fn find_key(&mut self, dict: Id, k: Id, h: u64) -> std::result::Result<Option<usize>, String> {
        let Node::Dict { items, index, .. } = &self.nodes[dict].node else {
            return Ok(None);
        };
        let Some(&first) = index.get(&h) else {
            return Ok(None);
        };
        if key_eq(&self.nodes, items[first].0, k, 0, &mut self.key_work)? {
            return Ok(Some(first));
        }
        // Unequal keys of one hash: a 64-bit collision, vanishingly rare with a randomly keyed
        // hasher. Scan the items after the first.
        for (i, &(key, _)) in items.iter().enumerate().skip(first + 1) {
            if self.nodes[key].hash == Some(h)
                && key_eq(&self.nodes, key, k, 0, &mut self.key_work)?
            {
                return Ok(Some(i));
            }
        }
        Ok(None)
    }

    /// The arguments of a call, which must be a tuple.
    fn args(&self, args: Id, of: Global) -> Result<Vec<Id>> {
        match self.node(args) {
            Node::Tuple(a) => Ok(a.clone()),
            other => Err(self.fail(format!(
                "the arguments of {} are {}, not a tuple; {CORRUPT}",
                of.name(),
                other.kind()
            ))),
        }
    }

    /// REDUCE: calls one of the allowed globals.
    fn call(&mut self, f: Id, args: Id) -> Result<Id> {
        let g = match self.node(f) {
            Node::Global(g) => *g,
            other => {
                let kind = other.kind();
                return Err(self.fail(format!("calls {kind}, which is not callable; {CORRUPT}")));
            }
        };
        let a = self.args(args, g)?;
        let wrong = |u: &Self| {
            u.fail(format!(
                "{} is called with {} arguments of unexpected types; {CORRUPT}",
                g.name(),
                a.len()
            ))
        };
        let node = match g {
            Global::OrderedDict => {
                let d = self.alloc(Node::dict(true));
                match a.as_slice() {
                    [] => {}
                    [pairs] => self.insert_pairs(d, *pairs)?,
                    _ => return Err(wrong(self)),
                }
                return Ok(d);
            }
            Global::RebuildTensor
            | Global::RebuildTensorV2
            | Global::RebuildTensorV3
            | Global::RebuildParameter
            | Global::RebuildParameterWithState
            | Global::RebuildFromTypeV2 => Node::Tensor(self.rebuild(g, &a)?),
            Global::Size => match a.as_slice() {
                [] => Node::Tuple(Vec::new()),
                [t] => match self.node(*t) {
                    Node::Tuple(v) | Node::List(v) => Node::Tuple(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::Encode => self.encode(&a).ok_or_else(|| wrong(self))?,
            Global::Set | Global::FrozenSet => match a.as_slice() {
                [] => Node::Set(Vec::new()),
                [t] => match self.node(*t) {
                    Node::Tuple(v) | Node::List(v) | Node::Set(v) => Node::Set(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::ByteArray | Global::Bytes => match a.as_slice() {
                [] => Node::Bytes(Vec::new()),
                [b] => match self.node(*b) {
                    Node::Bytes(v) => Node::Bytes(v.clone()),
                    _ => return Err(wrong(self)),
                },
                _ => return Err(wrong(self)),
            },
            Global::TensorClass
            | Global::ParameterClass
            | Global::StorageClass(_)
            | Global::Dtype(_) => {
                return Err(self.fail(format!(
                    "calls {}, which torch.save never does; {CORRUPT}",
                    g.name()
                )))
            }
        };
        Ok(self.alloc(node))
    }

    /// `OrderedDict([(k, v), ...])`.
    fn insert_pairs(&mut self, d: Id, pairs: Id) -> Result<()> {
        let list = match self.node(pairs) {
            Node::List(v) | Node::Tuple(v) => v.clone(),
            _ => return Err(self.fail(format!("OrderedDict of a non-list; {CORRUPT}"))),
        };
        for p in list {
            let kv = match self.node(p) {
                Node::Tuple(kv) | Node::List(kv) if kv.len() == 2 => kv.clone(),
                _ => return Err(self.fail(format!("OrderedDict item is not a pair; {CORRUPT}"))),
            };
            self.set_items(d, &kv)?;
        }
        Ok(())
    }

    /// `_codecs.encode(text, "latin1")`: how protocol 2 writes `bytes`.
    fn encode(&self, a: &[Id]) -> Option<Node<'z>> {
        let (Node::Str(s), Node::Str(enc)) = (self.node(*a.first()?), self.node(*a.get(1)?)) else {
            return None;
        };
        match enc.to_ascii_lowercase().replace('_', "-").as_str() {
            "latin1" | "latin-1" | "iso-8859-1" => s
                .chars()
                .map(|c| u8::try_from(c as u32).ok())
                .collect::<Option<Vec<u8>>>()
                .map(Node::Bytes),
            "utf-8" | "utf8" => Some(Node::Bytes(s.as_bytes().to_vec())),
            _ => None,
        }
    }

    /// BUILD: only an OrderedDict's attributes (the `_metadata` that `state_dict()` attaches) are
    /// accepted, and dropped. (torch's unpickler also builds tensors and parameters, which only
    /// legacy formats and subclasses need.)
    fn build(&mut self) -> Result<()> {
        let state = self.pop()?;
        let inst = self.top()?;
        let plain = |n: &Node| matches!(n, Node::None | Node::Dict { .. });
        let state_ok = match self.node(state) {
            Node::Tuple(t) => t.len() == 2 && t.iter().all(|&i| plain(self.node(i))),
            n => plain(n),
        };
        match self.node(inst) {
            Node::Dict { ordered: true, .. } if state_ok => Ok(()),
            other => Err(self.fail(format!(
                "sets the state of {} from {}: only an OrderedDict's attributes are accepted \
                 (what torch.load(weights_only=True) accepts); {RESAVE}",
                other.kind(),
                self.node(state).kind()
            ))),
        }
    }

    /// NEWOBJ / NEWOBJ_EX: `cls.__new__(cls, *args)` for the allowed classes.
    fn new_object(&mut self, code: u8) -> Result<()> {
        if code == op::NEWOBJ_EX {
            let kwargs = self.pop()?;
            if !matches!(self.node(kwargs), Node::Dict { items, .. } if items.is_empty()) {
                return Err(self.fail(format!("keyword arguments are not read; {CORRUPT}")));
            }
        }
        let args = self.pop()?;
        let cls = self.pop()?;
        let node = match self.node(cls) {
            Node::Global(Global::OrderedDict) => Node::dict(true),
            Node::Global(Global::Set | Global::FrozenSet) => Node::Set(Vec::new()),
            Node::Global(g @ Global::Size) => {
                let a = self.args(args, *g)?;
                match a.first().map(|&t| self.node(t)) {
                    Some(Node::Tuple(v)) => Node::Tuple(v.clone()),
                    _ => Node::Tuple(Vec::new()),
                }
            }
            other => {
                return Err(self.fail(format!(
                    "creates an object of {}, which is not allowed: only tensors and plain \
                     containers are read (what torch.load(weights_only=True) accepts); {RESAVE}",
                    other.kind()
                )))
            }
        };
        self.push(node)
    }

    // --- Tensors ---

    /// BINPERSID: `('storage', storage class, key, location, numel)` (torch.serialization `_save`).
    fn persistent_load(&mut self, pid: Id) -> Result<Storage<'z>> {
        let shape = "a persistent id other than ('storage', <storage class>, key, location, numel)";
        let Node::Tuple(t) = self.node(pid) else {
            return Err(self.fail(format!("{shape}; {CORRUPT}")));
        };
        let parts: Vec<&Node> = t.iter().map(|&i| self.node(i)).collect();
        let tag_ok = |n: &Node| match n {
            Node::Str(s) => s == "storage",
            Node::Bytes(b) => b == b"storage",
            _ => false,
        };
        let (dtype, key, numel) = match parts.as_slice() {
            [tag, Node::Global(Global::StorageClass(d)), Node::Str(key), _, Node::Int(numel)]
                if tag_ok(tag) && *numel >= 0 =>
            {
                (d.unwrap_or(TorchDtype::U8), key.clone(), *numel as u64)
            }
            _ => return Err(self.fail(format!("{shape}; {CORRUPT}"))),
        };
        let record = self.archive.storage(&key)?.map_err(|m| self.fail(m))?;
        let nbytes = numel
            .checked_mul(dtype.size() as u64)
            .filter(|&n| n <= record.len() as u64);
        let Some(bytes) = nbytes.and_then(|n| record.get(..n as usize)) else {
            return Err(self.fail(format!(
                "storage {key:?} declares {numel} {} elements, but its entry {}/data/{key} \
                 holds {} bytes, room for {}; {CORRUPT}",
                dtype.name(),
                self.archive.prefix,
                record.len(),
                record.len() / dtype.size()
            )));
        };
        Ok(Storage { key, dtype, bytes })
    }

    fn arg(&self, a: &[Id], i: usize, g: Global) -> Result<Id> {
        a.get(i).copied().ok_or_else(|| {
            self.fail(format!(
                "{} is called with {} arguments, fewer than it takes; {CORRUPT}",
                g.name(),
                a.len()
            ))
        })
    }

    /// The rebuild functions: a tensor from (storage, offset, size, stride, ...), or the data of
    /// a parameter; requires_grad, hooks, metadata and parameter state are dropped.
    fn rebuild(&mut self, g: Global, a: &[Id]) -> Result<TorchTensor> {
        let limits = match g {
            Global::RebuildTensor => 4..=4,
            Global::RebuildTensorV2 => 6..=7,
            Global::RebuildTensorV3 => 7..=8,
            Global::RebuildParameter => 3..=3,
            // And _rebuild_from_type_v2(func, new_type, args, state).
            _ => 4..=4,
        };
        if !limits.contains(&a.len()) {
            return Err(self.fail(format!(
                "{} is called with {} arguments, it takes {} to {}; {CORRUPT}",
                g.name(),
                a.len(),
                limits.start(),
                limits.end()
            )));
        }
        match g {
            Global::RebuildParameter | Global::RebuildParameterWithState => {
                match self.node(self.arg(a, 0, g)?) {
                    Node::Tensor(t) => Ok(t.clone()),
                    other => Err(self.fail(format!(
                        "{} wraps {}, not a tensor; {CORRUPT}",
                        g.name(),
                        other.kind()
                    ))),
                }
            }
            Global::RebuildFromTypeV2 => self.rebuild_from_type(a),
            _ => {
                let dtype = match g {
                    Global::RebuildTensorV3 => match self.node(self.arg(a, 6, g)?) {
                        Node::Global(Global::Dtype(d)) => Some(*d),
                        _ => {
                            return Err(self.fail(format!(
                                "the dtype argument of {} is not a dtype; {CORRUPT}",
                                g.name()
                            )))
                        }
                    },
                    _ => None,
                };
                self.tensor(a, dtype)
            }
        }
    }

    /// `_rebuild_from_type_v2(func, new_type, args, state)`: a tensor with Python attributes.
    fn rebuild_from_type(&mut self, a: &[Id]) -> Result<TorchTensor> {
        let g = Global::RebuildFromTypeV2;
        let (f, ty, args) = (self.arg(a, 0, g)?, self.arg(a, 1, g)?, self.arg(a, 2, g)?);
        let func = match (self.node(f), self.node(ty)) {
            (
                Node::Global(
                    func @ (Global::RebuildTensor
                    | Global::RebuildTensorV2
                    | Global::RebuildTensorV3
                    | Global::RebuildParameter
                    | Global::RebuildParameterWithState),
                ),
                Node::Global(Global::TensorClass | Global::ParameterClass),
            ) => *func,
            (func, ty) => {
                let (func, ty) = (func.kind(), ty.kind());
                return Err(self.fail(format!(
                    "{} rebuilds {ty} through {func}; only tensors and parameters are read; \
                     {RESAVE}",
                    g.name()
                )));
            }
        };
        let inner = self.args(args, func)?;
        self.rebuild(func, &inner)
    }

    fn ints(&self, id: Id, what: &str) -> Result<Vec<usize>> {
        let items = match self.node(id) {
            Node::Tuple(v) | Node::List(v) => v.as_slice(),
            other => {
                return Err(self.fail(format!(
                    "the tensor's {what} is {}, not a tuple; {CORRUPT}",
                    other.kind()
                )))
            }
        };
        if items.len() > MAX_DIMS {
            return Err(self.fail(format!(
                "a tensor of {} dimensions, more than {MAX_DIMS}; {CORRUPT}",
                items.len()
            )));
        }
        items
            .iter()
            .map(|&i| match self.node(i) {
                Node::Int(v) => usize::try_from(*v).ok(),
                _ => None,
            })
            .collect::<Option<Vec<usize>>>()
            .ok_or_else(|| {
                self.fail(format!(
                    "the tensor's {what} holds a negative or non-integer value; {CORRUPT}"
                ))
            })
    }

    /// (storage, storage_offset, size, stride, ...) -> the tensor's elements gathered row-major.
    fn tensor(&mut self, a: &[Id], dtype: Option<TorchDtype>) -> Result<TorchTensor> {
        let g = Global::RebuildTensorV2;
        let (key, sdtype, bytes) = match self.node(self.arg(a, 0, g)?) {
            Node::Storage(s) => (s.key.clone(), s.dtype, s.bytes),
            other => {
                return Err(self.fail(format!("a tensor's storage is {}; {CORRUPT}", other.kind())))
            }
        };
        let dtype = dtype.unwrap_or(sdtype);
        let offset = match self.node(self.arg(a, 1, g)?) {
            Node::Int(v) => usize::try_from(*v).ok(),
            _ => None,
        };
        let Some(offset) = offset else {
            return Err(self.fail(format!(
                "a tensor's storage offset is not a non-negative integer; {CORRUPT}"
            )));
        };
        let shape = self.ints(self.arg(a, 2, g)?, "size")?;
        let mut stride = self.ints(self.arg(a, 3, g)?, "stride")?;
        if shape.len() != stride.len() {
            return Err(self.fail(format!(
                "a tensor of size {shape:?} has stride {stride:?}, of another length; {CORRUPT}"
            )));
        }
        let what = format!(
            "tensor of shape {shape:?} (stride {stride:?}, offset {offset}) on storage {key:?}"
        );
        let numel = shape.iter().try_fold(1u64, |n, &d| n.checked_mul(d as u64));
        let Some(numel) = numel.filter(|&n| n <= (isize::MAX as u64) / 8) else {
            return Err(self.fail(format!(
                "the {}: its element count overflows; {CORRUPT}",
                what
            )));
        };
        let held = (bytes.len() / dtype.size()) as u64;
        if numel > 0 {
            // The last element read: offset + sum (size - 1) * stride.
            let last = shape
                .iter()
                .zip(&stride)
                .try_fold(offset as u64, |acc, (&n, &s)| {
                    acc.checked_add((n as u64 - 1).checked_mul(s as u64)?)
                });
            let need = last.and_then(|l| l.checked_add(1));
            if need.is_none_or(|n| n > held) {
                let need = need.map_or("more than 2^64".to_string(), |n| n.to_string());
                return Err(self.fail(format!(
                    "the {} needs {need} {} elements, but the storage holds {held}; {CORRUPT}",
                    what,
                    dtype.name()
                )));
            }
        }
        let cost = numel * dtype.size() as u64;
        let limit = GATHER_FACTOR * self.archive.storage_bytes + GATHER_SLACK;
        if self.gathered + cost > limit {
            return Err(self.fail(format!(
                "the {} brings the elements gathered into tensors to {} bytes, more than \
                 {GATHER_FACTOR} times the {} storage bytes referenced: the pickle repeats views \
                 of the same data; save contiguous copies (`t.contiguous().clone()`), or the file \
                 is hostile",
                what,
                self.gathered + cost,
                self.archive.storage_bytes
            )));
        }
        self.gathered += cost;
        // A dimension of size 1 is never stepped along; its stride (possibly huge) is irrelevant.
        for (s, &n) in stride.iter_mut().zip(&shape) {
            if n == 1 {
                *s = 0;
            }
        }
        let data = decode(
            bytes,
            dtype,
            self.archive.big_endian,
            offset,
            &shape,
            &stride,
        )
        .ok_or_else(|| self.fail(format!("the {} reads outside its storage", what)))?;
        Ok(TorchTensor { dtype, shape, data })
    }

    // --- The tree ---

    /// The object tree under `root`, with containers that the memo shares copied where they
    /// appear (tensor data stays shared).
    fn value_tree(&self, root: Id) -> Result<Value> {
        let mut budget = TREE_FACTOR * self.code.len() + TREE_SLACK;
        self.value(root, 0, &mut budget).map_err(|m| {
            bad(
                self.archive.path,
                format!("{}/data.pkl: {m}", self.archive.prefix),
            )
        })
    }

    fn value(
        &self,
        id: Id,
        depth: usize,
        budget: &mut usize,
    ) -> std::result::Result<Value, String> {
        if depth > MAX_DEPTH {
            return Err(format!(
                "the object tree nests deeper than {MAX_DEPTH} levels (or a container holds \
                 itself); {CORRUPT}"
            ));
        }
        let node = self.node(id);
        let heap = match node {
            Node::Str(s) => s.len(),
            Node::Bytes(b) => b.len(),
            Node::Tensor(t) => t.shape.len() * 8,
            _ => 0,
        };
        let cost = std::mem::size_of::<Value>() + heap;
        if *budget < cost {
            return Err(format!(
                "the object tree is larger than {TREE_FACTOR} bytes per pickle byte: the pickle \
                 references shared objects from too many places; the file is hostile or corrupt"
            ));
        }
        *budget -= cost;
        let all = |ids: &[Id], budget: &mut usize| {
            ids.iter()
                .map(|&i| self.value(i, depth + 1, budget))
                .collect::<std::result::Result<Vec<_>, String>>()
        };
        Ok(match node {
            Node::None => Value::None,
            Node::Bool(b) => Value::Bool(*b),
            Node::Int(i) => Value::Int(*i),
            Node::Float(f) => Value::Float(*f),
            Node::Str(s) => Value::Str(s.clone()),
            Node::Bytes(b) => Value::Bytes(b.clone()),
            Node::List(v) | Node::Set(v) => Value::List(all(v, budget)?),
            Node::Tuple(v) => Value::Tuple(all(v, budget)?),
            Node::Dict { items, .. } => {
                let mut pairs = Vec::with_capacity(items.len());
                for &(k, v) in items {
                    let k = self.value(k, depth + 1, budget)?;
                    pairs.push((k, self.value(v, depth + 1, budget)?));
                }
                Value::Dict(pairs)
            }
            Node::Tensor(t) => Value::Tensor(t.clone()),
            // A dtype as a value (e.g. a config's {"dtype": torch.float16}) reads as its name.
            Node::Global(Global::Dtype(d)) => Value::Str(format!("torch.{}", d.name())),
            Node::Global(g) => {
                return Err(format!(
                    "{} stands where a value belongs, uncalled; the file is corrupt or not a \
                     checkpoint",
                    g.name()
                ))
            }
            Node::Storage(s) => {
                return Err(format!(
                "a bare storage ({:?}) stands where a value belongs; only tensors are read: save \
                     tensors rather than storages",
                s.key
            ))
            }
        })
    }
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

#[cfg(test)]
mod tests {
    use super::*;
    use std::io::Write;

    /// A pickle under construction: one method per opcode family, chained.
    struct P(Vec<u8>);

    impl P {
        fn new() -> P {
            P(vec![op::PROTO, 2])
        }
        fn op(mut self, code: u8) -> P {
            self.0.push(code);
            self
        }
        fn raw(mut self, b: &[u8]) -> P {
            self.0.extend_from_slice(b);
            self
        }
        fn int(self, v: i64) -> P {
            match v {
                0..=255 => self.op(op::BININT1).raw(&[v as u8]),
                256..=65535 => self.op(op::BININT2).raw(&(v as u16).to_le_bytes()),
                _ if v as i32 as i64 == v => self.op(op::BININT).raw(&(v as i32).to_le_bytes()),
                _ => self.op(op::LONG1).raw(&[8]).raw(&v.to_le_bytes()),
            }
        }
        fn float(self, v: f64) -> P {
            self.op(op::BINFLOAT).raw(&v.to_be_bytes())
        }
        fn str(self, s: &str) -> P {
            self.op(op::BINUNICODE)
                .raw(&(s.len() as u32).to_le_bytes())
                .raw(s.as_bytes())
        }
        fn global(self, module: &str, name: &str) -> P {
            self.op(op::GLOBAL)
                .raw(format!("{module}\n{name}\n").as_bytes())
        }
        fn ints(self, v: &[i64]) -> P {
            v.iter()
                .fold(self.op(op::MARK), |p, &x| p.int(x))
                .op(op::TUPLE)
        }
        /// `_rebuild_tensor_v2(('storage', torch.<class>, key, 'cpu', numel), offset, shape,
        /// stride, False, OrderedDict())`, as torch.save writes it.
        fn tensor(
            self,
            class: &str,
            key: &str,
            numel: i64,
            offset: i64,
            shape: &[i64],
            stride: &[i64],
        ) -> P {
            self.global("torch._utils", "_rebuild_tensor_v2")
                .op(op::MARK)
                .op(op::MARK)
                .str("storage")
                .global("torch", class)
                .str(key)
                .str("cpu")
                .int(numel)
                .op(op::TUPLE)
                .op(op::BINPERSID)
                .int(offset)
                .ints(shape)
                .ints(stride)
                .op(op::NEWFALSE)
                .global("collections", "OrderedDict")
                .op(op::EMPTY_TUPLE)
                .op(op::REDUCE)
                .op(op::TUPLE)
                .op(op::REDUCE)
        }
        fn stop(self) -> Vec<u8> {
            self.op(op::STOP).0
        }
    }

    /// A torch-style zip: `archive/data.pkl`, `archive/byteorder`, `archive/data/<key>`.
    fn pth(pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> Vec<u8> {
        let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let o = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        let mut put = |name: &str, b: &[u8]| {
            z.start_file(name, o).unwrap();
            z.write_all(b).unwrap();
        };
        put("archive/data.pkl", pickle);
        put("archive/byteorder", b"little");
        for (k, b) in storages {
            put(&format!("archive/data/{k}"), b);
        }
        z.finish().unwrap().into_inner()
    }

    fn path() -> &'static Path {
        Path::new("test.pth")
    }

    fn read_pickle(pickle: &[u8], storages: &[(&str, Vec<u8>)]) -> Result<Value> {
        read_bytes(path(), &pth(pickle, storages))
    }

    #[track_caller]
    fn refused(r: Result<Value>, words: &[&str]) -> String {
        let e = match r {
            Ok(v) => panic!("accepted: {v:?}"),
            Err(e) => e.to_string(),
        };
        assert!(e.starts_with("test.pth: "), "{e}");
        for w in words {
            assert!(e.contains(w), "the message lacks {w:?}: {e}");
        }
        e
    }

    fn f32s(v: &[f32]) -> Vec<u8> {
        v.iter().flat_map(|x| x.to_le_bytes()).collect()
    }

    fn tensor(v: &Value) -> &TorchTensor {
        match v {
            Value::Tensor(t) => t,
            other => panic!("not a tensor: {other:?}"),
        }
    }

    /// An OrderedDict of a transposed view and a view at an offset of one shared storage, with
    /// the `_metadata` BUILD of a state dict.
    fn two_views() -> Vec<u8> {
        P::new()
            .global("collections", "OrderedDict")
            .op(op::EMPTY_TUPLE)
            .op(op::REDUCE)
            .op(op::BINPUT)
            .raw(&[0])
            .op(op::MARK)
            .str("t")
            .tensor("FloatStorage", "0", 12, 0, &[4, 3], &[1, 4])
            .str("v")
            .tensor("FloatStorage", "0", 12, 5, &[2, 3], &[3, 1])
            .op(op::SETITEMS)
            .op(op::EMPTY_DICT)
            .str("_metadata")
            .global("collections", "OrderedDict")
            .op(op::EMPTY_TUPLE)
            .op(op::REDUCE)
            .op(op::SETITEM)
            .op(op::BUILD)
            .stop()
    }

    fn storage12() -> Vec<(&'static str, Vec<u8>)> {
        vec![("0", f32s(&(0..12).map(|i| i as f32).collect::<Vec<_>>()))]
    }

    #[test]
    fn strided_views_of_a_shared_storage_gather_row_major() {
        let v = read_pickle(&two_views(), &storage12()).unwrap();
        let Value::Dict(items) = &v else {
            panic!("{v:?}")
        };
        assert_eq!(items.len(), 2);
        let t = tensor(v.get("t").unwrap());
        assert_eq!((t.dtype, t.shape.clone()), (TorchDtype::F32, vec![4, 3]));
        // The transpose of the (3, 4) matrix 0..12: t[i][j] = 4 j + i.
        let want: Vec<f32> = (0..4)
            .flat_map(|i| (0..3).map(move |j| (4 * j + i) as f32))
            .collect();
        assert_eq!(t.to_f32().unwrap(), want);
        assert_eq!(t.as_f32(), Some(&want[..]));
        assert_eq!((t.to_i64(), t.as_i64()), (None, None));
        let u = tensor(v.get("v").unwrap());
        assert_eq!(u.to_f32().unwrap(), vec![5.0, 6.0, 7.0, 8.0, 9.0, 10.0]);
    }

    #[test]
    fn every_dtype_reads() {
        let cases: Vec<(&str, Vec<u8>, TorchDtype)> = vec![
            (
                "HalfStorage",
                [0x3c00u16, 0xc000, 0x0001]
                    .iter()
                    .flat_map(|h| h.to_le_bytes())
                    .collect(),
                TorchDtype::F16,
            ),
            (
                "BFloat16Storage",
                [0x3f80u16, 0xc040, 0x0000]
                    .iter()
                    .flat_map(|h| h.to_le_bytes())
                    .collect(),
                TorchDtype::BF16,
            ),
            (
                "DoubleStorage",
                [1.0f64, -3.0, 0.1]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
                TorchDtype::F64,
            ),
            (
                "LongStorage",
                [i64::MIN, -1, 1 << 62]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
                TorchDtype::I64,
            ),
            (
                "IntStorage",
                [i32::MIN, -1, 7]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
                TorchDtype::I32,
            ),
            (
                "ShortStorage",
                [i16::MIN, -1, 7]
                    .iter()
                    .flat_map(|x| x.to_le_bytes())
                    .collect(),
                TorchDtype::I16,
            ),
            ("CharStorage", vec![0x80, 0xff, 7], TorchDtype::I8),
            ("ByteStorage", vec![0x80, 0xff, 7], TorchDtype::U8),
            ("BoolStorage", vec![1, 0, 1], TorchDtype::Bool),
        ];
        for (class, bytes, dtype) in cases {
            let p = P::new().tensor(class, "k", 3, 0, &[3], &[1]).stop();
            let v = read_pickle(&p, &[("k", bytes)]).unwrap();
            let t = tensor(&v);
            assert_eq!((t.dtype, t.shape.as_slice()), (dtype, &[3][..]));
            assert_eq!(t.to_f32().is_some(), dtype.is_float());
            match dtype {
                TorchDtype::F16 => assert_eq!(t.to_f32().unwrap(), [1.0, -2.0, 5.960_464_5e-8]),
                TorchDtype::BF16 => assert_eq!(t.to_f32().unwrap(), [1.0, -3.0, 0.0]),
                TorchDtype::F64 => assert_eq!(t.to_f32().unwrap(), [1.0, -3.0, 0.1f64 as f32]),
                TorchDtype::I64 => assert_eq!(t.to_i64().unwrap(), [i64::MIN, -1, 1 << 62]),
                TorchDtype::I32 => assert_eq!(t.to_i64().unwrap(), [i32::MIN as i64, -1, 7]),
                TorchDtype::I16 => assert_eq!(t.to_i64().unwrap(), [i16::MIN as i64, -1, 7]),
                TorchDtype::I8 => assert_eq!(t.to_i64().unwrap(), [-128, -1, 7]),
                TorchDtype::U8 => assert_eq!(t.to_i64().unwrap(), [128, 255, 7]),
                TorchDtype::Bool => assert_eq!(t.to_i64().unwrap(), [1, 0, 1]),
                TorchDtype::F32 => unreachable!(),
            }
        }
    }

    #[test]
    fn big_endian_archives_are_byte_swapped() {
        let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let o = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        z.start_file("be/data.pkl", o).unwrap();
        z.write_all(
            &P::new()
                .tensor("FloatStorage", "0", 2, 0, &[2], &[1])
                .stop(),
        )
        .unwrap();
        z.start_file("be/byteorder", o).unwrap();
        z.write_all(b"big").unwrap();
        z.start_file("be/data/0", o).unwrap();
        z.write_all(
            &[1.5f32, -2.0]
                .iter()
                .flat_map(|x| x.to_be_bytes())
                .collect::<Vec<_>>(),
        )
        .unwrap();
        let bytes = z.finish().unwrap().into_inner();
        let v = read_bytes(path(), &bytes).unwrap();
        assert_eq!(tensor(&v).to_f32().unwrap(), [1.5, -2.0]);
    }

    #[test]
    fn plain_values_and_int_keyed_dicts_read() {
        // {"state": {0: {"step": 3, "lr": 0.5}, 1: {}}, "groups": [(0.9, 0.999), True, None, "s",
        //  b"\x00\xff", 2**40, -7]}: what an optimizer state dict holds.
        let p = P::new()
            .op(op::EMPTY_DICT)
            .str("state")
            .op(op::EMPTY_DICT)
            .int(0)
            .op(op::EMPTY_DICT)
            .op(op::MARK)
            .str("step")
            .int(3)
            .str("lr")
            .float(0.5)
            .op(op::SETITEMS)
            .op(op::SETITEM)
            .int(1)
            .op(op::EMPTY_DICT)
            .op(op::SETITEM)
            .op(op::SETITEM)
            .str("groups")
            .op(op::EMPTY_LIST)
            .op(op::BINPUT)
            .raw(&[3])
            .op(op::MARK)
            .float(0.9)
            .float(0.999)
            .op(op::TUPLE2)
            .op(op::NEWTRUE)
            .op(op::NONE)
            .op(op::SHORT_BINUNICODE)
            .raw(&[1, b's'])
            .global("_codecs", "encode")
            .str("\u{0}\u{ff}")
            .str("latin1")
            .op(op::TUPLE2)
            .op(op::REDUCE)
            .int(1 << 40)
            .int(-7)
            .op(op::APPENDS)
            .op(op::SETITEM)
            .stop();
        let v = read_pickle(&p, &[]).unwrap();
        let step = Value::Dict(vec![
            (Value::Str("step".into()), Value::Int(3)),
            (Value::Str("lr".into()), Value::Float(0.5)),
        ]);
        let want = Value::Dict(vec![
            (
                Value::Str("state".into()),
                Value::Dict(vec![
                    (Value::Int(0), step),
                    (Value::Int(1), Value::Dict(vec![])),
                ]),
            ),
            (
                Value::Str("groups".into()),
                Value::List(vec![
                    Value::Tuple(vec![Value::Float(0.9), Value::Float(0.999)]),
                    Value::Bool(true),
                    Value::None,
                    Value::Str("s".into()),
                    Value::Bytes(vec![0, 0xff]),
                    Value::Int(1 << 40),
                    Value::Int(-7),
                ]),
            ),
        ]);
        assert_eq!(v, want);
        for (p, want) in [
            (P::new().int(5).stop(), Value::Int(5)),
            (P::new().float(-2.5).stop(), Value::Float(-2.5)),
            (P::new().op(op::NEWFALSE).stop(), Value::Bool(false)),
            (P::new().str("héllo").stop(), Value::Str("héllo".into())),
            (
                P::new()
                    .op(op::LONG1)
                    .raw(&[9, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0xff, 0x7f, 0])
                    .stop(),
                Value::Int(i64::MAX),
            ),
            (
                P::new().global("torch", "float16").stop(),
                Value::Str("torch.float16".into()),
            ),
        ] {
            assert_eq!(read_pickle(&p, &[]).unwrap(), want);
        }
    }

    #[test]
    fn a_key_given_twice_keeps_its_place_and_takes_the_last_value() {
        let p = P::new()
            .op(op::EMPTY_DICT)
            .op(op::MARK)
            .int(1)
            .str("a")
            .int(2)
            .str("b")
            .op(op::NEWTRUE)
            .str("c")
            .op(op::SETITEMS)
            .stop();
        let want = Value::Dict(vec![
            (Value::Int(1), Value::Str("c".into())),
            (Value::Int(2), Value::Str("b".into())),
        ]);
        assert_eq!(read_pickle(&p, &[]).unwrap(), want);
    }

    #[test]
    fn disallowed_globals_are_named() {
        for (module, name) in [
            ("os", "system"),
            ("builtins", "eval"),
            ("__builtin__", "eval"),
            ("torch.nn.modules.linear", "Linear"),
            ("posix", "system"),
        ] {
            let p = P::new()
                .global(module, name)
                .str("echo hi")
                .op(op::TUPLE1)
                .op(op::REDUCE)
                .stop();
            let shown = if module == "__builtin__" {
                "builtins"
            } else {
                module
            };
            refused(
                read_pickle(&p, &[]),
                &[
                    &format!("global \"{shown}.{name}\" is not allowed"),
                    "weights_only=True",
                ],
            );
            // The same through STACK_GLOBAL (protocol 4).
            let p = P::new().str(module).str(name).op(op::STACK_GLOBAL).stop();
            refused(read_pickle(&p, &[]), &["is not allowed"]);
        }
        let p = P::new().global("torch", "ComplexFloatStorage").stop();
        refused(
            read_pickle(&p, &[]),
            &["torch.ComplexFloatStorage", "t.float()"],
        );
        // A tensor must be called into existence; an allowed class set up by BUILD is refused.
        let p = P::new()
            .global("torch", "Size")
            .op(op::EMPTY_TUPLE)
            .op(op::REDUCE)
            .op(op::EMPTY_DICT)
            .op(op::BUILD)
            .stop();
        refused(read_pickle(&p, &[]), &["sets the state of a tuple"]);
        let p = P::new().global("torch._utils", "_rebuild_tensor_v2").stop();
        refused(read_pickle(&p, &[]), &["uncalled"]);
    }

    #[test]
    fn hostile_structure_is_refused() {
        let cases: Vec<(Vec<u8>, &str)> = vec![
            (
                P::new()
                    .op(op::LONG_BINGET)
                    .raw(&u32::MAX.to_le_bytes())
                    .stop(),
                "memo entry 4294967295 was never set",
            ),
            (
                P::new().op(op::BINGET).raw(&[3]).stop(),
                "memo entry 3 was never set",
            ),
            (
                P::new()
                    .op(op::LONG4)
                    .raw(&0x7fff_ffffu32.to_le_bytes())
                    .stop(),
                "needs 2147483647 more bytes",
            ),
            (
                P::new().op(op::LONG4).raw(&u32::MAX.to_le_bytes()).stop(),
                "negative byte count",
            ),
            (
                P::new()
                    .op(op::LONG1)
                    .raw(&[9, 0, 0, 0, 0, 0, 0, 0, 0x80, 0])
                    .stop(),
                "does not fit in 64 bits",
            ),
            (
                P::new()
                    .op(op::BINBYTES8)
                    .raw(&(1u64 << 40).to_le_bytes())
                    .stop(),
                "needs 1099511627776 more bytes",
            ),
            (
                P::new()
                    .op(op::BINUNICODE8)
                    .raw(&u64::MAX.to_le_bytes())
                    .stop(),
                "more bytes",
            ),
            (P::new().op(op::APPEND).stop(), "empty stack"),
            (P::new().op(op::MARK).op(op::SETITEM).stop(), "empty stack"),
            (
                P::new()
                    .op(op::EMPTY_LIST)
                    .op(op::EMPTY_LIST)
                    .op(op::SETITEM)
                    .stop(),
                "empty stack",
            ),
            (
                P::new()
                    .op(op::EMPTY_DICT)
                    .op(op::EMPTY_LIST)
                    .int(1)
                    .op(op::SETITEM)
                    .stop(),
                "unhashable",
            ),
            (
                P::new().int(0).int(1).int(2).op(op::SETITEM).stop(),
                "sets an item on an int",
            ),
            (P::new().op(op::TUPLE).stop(), "no MARK"),
            (P::new().op(0x97).stop(), "0x97"),
            (P::new().op(op::PROTO).raw(&[6]).stop(), "protocol 6"),
            (
                P::new()
                    .global("collections", "OrderedDict")
                    .int(3)
                    .op(op::REDUCE)
                    .stop(),
                "not a tuple",
            ),
            (
                P::new()
                    .op(op::EMPTY_LIST)
                    .op(op::BINPUT)
                    .raw(&[0])
                    .op(op::BINGET)
                    .raw(&[0])
                    .op(op::APPEND)
                    .stop(),
                "holds itself",
            ),
            (
                P::new().int(1).op(op::EMPTY_DICT).op(op::BUILD).stop(),
                "sets the state of an int",
            ),
        ];
        for (p, words) in cases {
            refused(read_pickle(&p, &[]), &[words]);
        }
        // NEWOBJ makes allowed classes only: an empty set reads, a module is refused.
        let set = P::new()
            .global("builtins", "set")
            .op(op::EMPTY_TUPLE)
            .op(op::NEWOBJ);
        assert_eq!(read_pickle(&set.stop(), &[]).unwrap(), Value::List(vec![]));
        let p = P::new()
            .global("torch.nn.modules.linear", "Linear")
            .op(op::EMPTY_TUPLE)
            .op(op::NEWOBJ)
            .stop();
        refused(
            read_pickle(&p, &[]),
            &["torch.nn.modules.linear.Linear", "state_dict"],
        );
    }

    #[test]
    fn deep_nesting_is_refused_without_overflowing_the_stack() {
        let mut marks = P::new();
        let mut lists = P::new();
        for _ in 0..100_000 {
            marks = marks.op(op::MARK).op(op::EMPTY_LIST);
            lists = lists.op(op::EMPTY_LIST);
        }
        refused(
            read_pickle(&marks.stop(), &[]),
            &["more than 1000 nested MARKs"],
        );
        for _ in 0..99_999 {
            lists = lists.op(op::APPEND);
        }
        refused(read_pickle(&lists.stop(), &[]), &["deeper than 1000"]);
    }

    #[test]
    fn memo_sharing_cannot_blow_up_the_tree_or_the_key_comparisons() {
        // L0 = [], L(k+1) = [Lk, Lk]: 2^60 leaves from 60 levels.
        let mut p = P::new().op(op::EMPTY_LIST).op(op::BINPUT).raw(&[0]);
        for k in 0..60u8 {
            let get = |p: P| p.op(op::BINGET).raw(&[k]).op(op::APPEND);
            p = get(get(p.op(op::EMPTY_LIST))).op(op::BINPUT).raw(&[k + 1]);
        }
        refused(read_pickle(&p.stop(), &[]), &["larger than"]);
        // Two equal but distinct towers of shared tuples as keys of one dict.
        let tower = |p: P| (0..60).fold(p.op(op::EMPTY_TUPLE), |p, _| p.op(op::DUP).op(op::TUPLE2));
        let p = tower(P::new().op(op::EMPTY_DICT)).int(1).op(op::SETITEM);
        let p = tower(p).int(2).op(op::SETITEM).stop();
        let t = std::time::Instant::now();
        refused(read_pickle(&p, &[]), &["too costly"]);
        assert!(t.elapsed().as_secs() < 5);
    }

    #[test]
    fn storages_shorter_than_their_tensors_are_refused() {
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 2, &[3, 4], &[4, 1])
            .stop();
        refused(
            read_pickle(&p, &storage12()),
            &[
                "shape [3, 4]",
                "storage \"0\"",
                "needs 14 float32 elements",
                "holds 12",
            ],
        );
        let p = P::new()
            .tensor("FloatStorage", "0", 13, 0, &[13], &[1])
            .stop();
        refused(
            read_pickle(&p, &storage12()),
            &["declares 13 float32 elements", "holds 48 bytes"],
        );
        let p = P::new()
            .tensor("FloatStorage", "9", 1, 0, &[1], &[1])
            .stop();
        refused(read_pickle(&p, &storage12()), &["no entry archive/data/9"]);
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 0, &[1 << 40, 1 << 40], &[0, 0])
            .stop();
        refused(read_pickle(&p, &storage12()), &["overflows"]);
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 0, &[1 << 20, 1 << 10], &[0, 0])
            .stop();
        refused(read_pickle(&p, &storage12()), &["more than 4 times"]);
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 0, &[4], &[i64::MAX])
            .stop();
        refused(read_pickle(&p, &storage12()), &["needs more than 2^64"]);
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 0, &[-1], &[1])
            .stop();
        refused(read_pickle(&p, &storage12()), &["negative"]);
        let p = P::new()
            .tensor("FloatStorage", "0", 12, -1, &[1], &[1])
            .stop();
        refused(read_pickle(&p, &storage12()), &["offset"]);
        // Size 1 with any stride, and an empty tensor, need nothing beyond the storage.
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 11, &[1, 1], &[1 << 50, 7])
            .stop();
        assert_eq!(
            tensor(&read_pickle(&p, &storage12()).unwrap())
                .to_f32()
                .unwrap(),
            [11.0]
        );
        let p = P::new()
            .tensor("FloatStorage", "0", 12, 99, &[0, 3], &[3, 1])
            .stop();
        assert_eq!(tensor(&read_pickle(&p, &storage12()).unwrap()).numel(), 0);
        // A scalar.
        let p = P::new().tensor("FloatStorage", "0", 12, 3, &[], &[]).stop();
        let v = read_pickle(&p, &storage12()).unwrap();
        assert_eq!(
            (tensor(&v).shape.len(), tensor(&v).to_f32().unwrap()),
            (0, vec![3.0])
        );
    }

    #[test]
    fn every_truncation_is_refused() {
        let full = two_views();
        for len in 0..full.len() {
            refused(
                read_pickle(&full[..len], &storage12()),
                &["archive/data.pkl"],
            );
        }
        let zip = pth(&full, &storage12());
        for len in 0..zip.len() {
            refused(read_bytes(path(), &zip[..len]), &[]);
        }
    }

    #[test]
    fn containers_other_than_torch_zips_are_refused() {
        let mut z = zip::ZipWriter::new(Cursor::new(Vec::new()));
        let o = zip::write::SimpleFileOptions::default()
            .compression_method(zip::CompressionMethod::Stored);
        z.start_file("archive/other.txt", o).unwrap();
        z.write_all(b"hi").unwrap();
        let no_pkl = z.finish().unwrap().into_inner();
        refused(
            read_bytes(path(), &no_pkl),
            &["no <archive>/data.pkl", "state_dict"],
        );
        // The legacy format: the magic number, protocol 2.
        let legacy = P::new()
            .op(op::LONG1)
            .raw(&[
                10, 0x6c, 0xfc, 0x9c, 0x46, 0xf9, 0x20, 0x6a, 0xa8, 0x50, 0x19,
            ])
            .stop();
        refused(
            read_bytes(path(), &legacy),
            &["legacy", "torch.save(torch.load(f), f2)", "safetensors"],
        );
        refused(
            read_bytes(path(), b"\x89PNG\r\n"),
            &["not a PyTorch checkpoint", "[89, 50, 4e, 47]"],
        );
        refused(read_bytes(path(), b""), &["not a PyTorch checkpoint"]);
        assert!(is_torch_zip(b"PK\x03\x04rest") && !is_torch_zip(b"PK\x05\x06"));
        // A corrupted storage fails its CRC.
        let mut bad_crc = pth(&two_views(), &storage12());
        let at = bad_crc
            .windows(4)
            .position(|w| w == 7.0f32.to_le_bytes())
            .unwrap();
        bad_crc[at] ^= 1;
        refused(read_bytes(path(), &bad_crc), &["archive/data/0"]);
    }
}
