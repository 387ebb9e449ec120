//! Checkpoint reading, whatever form the weights come in:
//! - safetensors files (single or sharded with `model.safetensors.index.json`);
//! - PyTorch files (`.pth`, `.pt`, `.bin` in torch's zip format) through a restricted unpickler
//!   ([`torch`]) that rebuilds tensors and plain containers only;
//! - folders: a transformers folder (`model.safetensors`, its index, or `pytorch_model.bin`), the
//!   authors' runner folder `weights_N/` (`encoder.pth` + `depth.pth`, or the same names as
//!   safetensors; `adam.pth` is not read), or a folder holding one `.pth`;
//! - Hugging Face repo ids `ORG/NAME[@REVISION]`, resolved in the local hub cache ([`hub`]).
//!
//! f32 / f16 / bf16 / f64 tensors are read as f32; integer and bool tensors
//! (`num_batches_tracked`) and plain values (`height`, `width`, `use_stereo` in the authors'
//! `encoder.pth`) are kept apart ([`WeightStore::plain`], [`WeightStore::ignored`]) for a layout
//! to give a meaning or list as ignored. A DDP save's `module.` prefix is removed. The names are
//! then mapped to the ones the models load ([`keys`]: the transformers hub names, for DINOv2, the
//! Depth Anything DPT, the authors' `DPT_decoder_ADJ` and their SimpleAdj blocks).
//!
//! The maps only rename: every tensor keeps its stored layout (a fused `attn.qkv` stays fused, as
//! `attention.attention.qkv`), and the store remembers each tensor's name in the file
//! ([`WeightStore::file_name`]), so a model saves its parameters under the names it was loaded from.
//! The store records which keys a load read: [`WeightStore::unused`] lists the tensors no module
//! took, apart from those a layout documents as never read.

pub mod hub;
pub mod keys;
pub mod layout;
mod st_format;
pub mod torch;

pub use keys::is_backbone_key;

use crate::device::Device;
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use keys::{canonical, Canon};
use st_format::{check_header, decode, Decoded};
use std::borrow::Cow;
use std::collections::{BTreeMap, HashMap, HashSet};
use std::path::{Path, PathBuf};
use std::sync::Mutex;

/// Host-side tensors by name, as read from one checkpoint (one or more files).
#[derive(Default)]
pub struct WeightStore {
    path: String,
    /// The files read, in order.
    files: Vec<PathBuf>,
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    metadata: HashMap<String, String>,
    /// The file's name of every tensor whose key differs from it (canonical key -> file name).
    file_names: HashMap<String, String>,
    /// Keys under these prefixes that the file lacks are freshly initialised (see `fresh_value`).
    fresh: Option<(Vec<String>, u64)>,
    /// Integer and bool tensors and plain (non-tensor) values, by their stored names: a layout
    /// reads those it gives a meaning (the authors' `height` and `width`); the rest are ignored.
    plain: BTreeMap<String, serde_json::Value>,
    /// Stored tensors a layout documents as never read, with the reason.
    documented_unused: BTreeMap<String, &'static str>,
    /// Canonical keys a load has read.
    used: Mutex<HashSet<String>>,
}

/// Deterministic initial values for a parameter the checkpoint lacks, by the PyTorch defaults of its
/// module kind, recognised from the key: LayerNorm / BatchNorm weights and LayerScale 1, BatchNorm
/// running variance 1, biases and running means 0, token and position embeddings N(0, 0.02), linear
/// and conv weights U(-1/sqrt(fan_in), 1/sqrt(fan_in)) (kaiming_uniform with a = sqrt(5)).
pub fn fresh_value(key: &str, shape: &[usize], seed: u64) -> Vec<f32> {
    let n: usize = shape.iter().product();
    let leaf = key.rsplit('.').next().unwrap_or(key);
    let norm_like = key.contains("norm") || key.contains(".bn");
    let constant = |v: f32| vec![v; n];
    if leaf == "running_var" || leaf == "lambda1" || (norm_like && leaf == "weight") {
        return constant(1.0);
    }
    if leaf == "bias" || leaf == "running_mean" {
        return constant(0.0);
    }
    // SplitMix64 over (seed, key) so every key gets its own stream.
    let mut state = key.bytes().fold(seed ^ crate::rng::SPLITMIX_GAMMA, |h, b| {
        (h ^ b as u64).wrapping_mul(0x0100_0000_01B3)
    });
    let mut next = move || (crate::rng::splitmix64(&mut state) >> 11) as f64 / (1u64 << 53) as f64;
    if leaf.ends_with("token") || leaf == "position_embeddings" || leaf == "register_tokens" {
        return (0..n)
            .map(|_| {
                ((-2.0 * next().max(1e-300).ln()).sqrt()
                    * (std::f64::consts::TAU * next()).cos()
                    * 0.02) as f32
            })
            .collect();
    }
    let fan_in: usize = shape.iter().skip(1).product::<usize>().max(1);
    let bound = 1.0 / (fan_in as f64).sqrt();
    (0..n)
        .map(|_| ((next() * 2.0 - 1.0) * bound) as f32)
        .collect()
}

fn bad(path: &Path, message: impl Into<String>) -> Error {
    Error::BadFile {
        path: path.display().to_string(),
        message: message.into(),
    }
}

pub(crate) fn f16_to_f32(h: u16) -> f32 {
    let sign = ((h >> 15) as u32) << 31;
    let exp = ((h >> 10) & 0x1f) as u32;
    let frac = (h & 0x3ff) as u32;
    let bits = match (exp, frac) {
        (0, 0) => sign,
        (0, f) => {
            // Subnormal: normalise.
            let shift = f.leading_zeros() - 21;
            sign | ((113 - shift) << 23) | (((f << shift) & 0x3ff) << 13)
        }
        (31, f) => sign | 0x7f80_0000 | (f << 13),
        (e, f) => sign | ((e + 112) << 23) | (f << 13),
    };
    f32::from_bits(bits)
}

/// How a pre-1.6 `torch.save` file starts: pickle protocol 2, then the magic number as a LONG1.
const LEGACY_TORCH_MAGIC: &[u8] = &[0x80, 0x02, 0x8a, 0x0a];

impl WeightStore {
    /// Reads `path`: a `.safetensors` file, a `model.safetensors.index.json`, a PyTorch file, or
    /// a folder holding one of them or the authors' runner files (module docs).
    pub fn open(path: &Path) -> Result<WeightStore> {
        Self::open_all(&[path.to_path_buf()])
    }

    /// Reads several files as one checkpoint (the authors' `encoder.pth` and `depth.pth`); a key
    /// in two of them is an error.
    pub fn open_all(paths: &[PathBuf]) -> Result<WeightStore> {
        let mut files = Vec::new();
        for p in paths {
            files.extend(files_of(p)?);
        }
        let mut store = WeightStore {
            path: files
                .iter()
                .map(|f| f.display().to_string())
                .collect::<Vec<_>>()
                .join(" + "),
            ..WeightStore::default()
        };
        if files.is_empty() {
            return Err(Error::Config("no weights given".into()));
        }
        for f in &files {
            if f.extension().is_some_and(|e| e == "json") {
                for shard in shards(f)? {
                    store.read_file(&shard)?;
                }
            } else {
                store.read_file(f)?;
            }
        }
        store.files = files;
        store.canonicalize()?;
        Ok(store)
    }

    fn read_file(&mut self, file: &Path) -> Result<()> {
        let bytes = std::fs::read(file).map_err(|e| bad(file, format!("cannot read: {e}")))?;
        let mut tensors = Vec::new();
        if torch::is_torch_zip(&bytes) || bytes.starts_with(LEGACY_TORCH_MAGIC) {
            let value = torch::read_bytes(file, &bytes)?;
            drop(bytes);
            flatten(file, value, &mut tensors, &mut self.plain)?;
        } else {
            check_header(file, &bytes)?;
            let st = safetensors::SafeTensors::deserialize(&bytes)
                .map_err(|e| bad(file, format!("not a safetensors file: {e}")))?;
            if let Ok((_, meta)) = safetensors::SafeTensors::read_metadata(&bytes) {
                if let Some(m) = meta.metadata() {
                    self.metadata
                        .extend(m.iter().map(|(k, v)| (k.clone(), v.clone())));
                }
            }
            for (name, view) in st.tensors() {
                match decode(file, &name, &view)? {
                    Decoded::Float(data) => tensors.push((name, view.shape().to_vec(), data)),
                    Decoded::Int(v) => {
                        self.plain.insert(name, int_value(view.shape(), v));
                    }
                }
            }
        }
        // A DDP save names every key `module.<key>`.
        if !tensors.is_empty() && tensors.iter().all(|(k, _, _)| k.starts_with("module.")) {
            for t in &mut tensors {
                t.0 = t.0["module.".len()..].to_string();
            }
            self.plain = std::mem::take(&mut self.plain)
                .into_iter()
                .map(|(k, v)| match k.strip_prefix("module.") {
                    Some(s) => (s.to_string(), v),
                    None => (k, v),
                })
                .collect();
        }
        for (name, shape, data) in tensors {
            if let Some(i) = data.iter().position(|x| !x.is_finite()) {
                let n = data.iter().filter(|x| !x.is_finite()).count();
                return Err(bad(
                    file,
                    format!(
                        "tensor {name:?} holds {n} non-finite value(s) (the first, {}, at flat index \
                         {i}): the weights are corrupt or diverged; use an earlier checkpoint",
                        data[i]
                    ),
                ));
            }
            if self.tensors.contains_key(&name) {
                return Err(bad(
                    file,
                    format!("tensor {name:?} is also in an earlier file of this checkpoint; give each file once"),
                ));
            }
            self.tensors.insert(name, (shape, data));
        }
        Ok(())
    }

    /// The files the store was read from.
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Integer / bool tensors and plain values by stored name (module docs).
    pub fn plain(&self) -> &BTreeMap<String, serde_json::Value> {
        &self.plain
    }

    /// A plain integer entry (`height`, `width`), if the file has one.
    pub fn plain_int(&self, name: &str) -> Option<i64> {
        self.plain.get(name).and_then(serde_json::Value::as_i64)
    }

    /// The tensors a layout documents as never read, with the reason, by stored name.
    pub fn documented_unused(&self) -> &BTreeMap<String, &'static str> {
        &self.documented_unused
    }

    /// Stored names of the tensors no load has read so far, apart from the documented ones:
    /// after a model's load, keys of no module (`load_state_dict(strict=True)`'s unexpected keys).
    pub fn unused(&self) -> Vec<String> {
        let used = self
            .used
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        let mut out: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| !used.contains(*k) && !self.documented_unused.contains_key(*k))
            .map(|k| self.file_name(k).to_string())
            .collect();
        out.sort();
        out
    }

    /// The entries a load does not use, one line each, for a note: integer and plain entries no
    /// layout read (`read`: those it did) and the documented unused tensors, grouped by reason.
    pub fn ignored(&self, read: &[&str]) -> Vec<String> {
        let mut lines = Vec::new();
        let plain: Vec<&String> = self
            .plain
            .keys()
            .filter(|k| !read.contains(&k.as_str()))
            .collect();
        let counters = plain
            .iter()
            .filter(|k| k.ends_with("num_batches_tracked"))
            .count();
        if counters > 0 {
            lines.push(format!(
                "{counters} BatchNorm num_batches_tracked counters (not read in eval mode)"
            ));
        }
        for k in plain.iter().filter(|k| !k.ends_with("num_batches_tracked")) {
            lines.push(format!("{k} = {}", self.plain[*k]));
        }
        let mut by_reason: BTreeMap<&str, usize> = BTreeMap::new();
        for why in self.documented_unused.values() {
            *by_reason.entry(why).or_default() += 1;
        }
        for (why, n) in by_reason {
            lines.push(format!("{n} tensors: {why}"));
        }
        lines
    }

    /// Fails when some tensor was not read (`allow`: returns them for a warning instead), naming
    /// every such key.
    pub fn check_all_used(&self, allow: bool) -> Result<Vec<String>> {
        let unused = self.unused();
        if unused.is_empty() || allow {
            return Ok(unused);
        }
        let shown: Vec<&str> = unused.iter().take(20).map(String::as_str).collect();
        let more = match unused.len() > shown.len() {
            true => format!(" and {} more", unused.len() - shown.len()),
            false => String::new(),
        };
        Err(Error::BadFile {
            path: self.path.clone(),
            message: format!(
                "{} tensor(s) that no module of this model uses: {}{more}. The checkpoint is not of this model (or of a variant this loader does not know); pass --allow-unused-keys to load it anyway with a warning",
                unused.len(),
                shown.join(", ")
            ),
        })
    }

    /// Builds a store from host tensors (tests, checkpoints written by this crate).
    pub fn from_map(path: &str, tensors: HashMap<String, (Vec<usize>, Vec<f32>)>) -> WeightStore {
        WeightStore {
            path: path.into(),
            tensors,
            ..WeightStore::default()
        }
    }

    /// A store with no file: every key is freshly initialised from `seed`.
    pub fn fresh(seed: u64) -> WeightStore {
        WeightStore {
            path: "(fresh initialisation)".into(),
            fresh: Some((vec![String::new()], seed)),
            ..WeightStore::default()
        }
    }

    /// Puts every key under `prefix` (a bare DINOv2 checkpoint used as a backbone).
    pub fn with_prefix(mut self, prefix: &str) -> WeightStore {
        self.tensors = self
            .tensors
            .into_iter()
            .map(|(k, v)| (format!("{prefix}{k}"), v))
            .collect();
        self.file_names = self
            .file_names
            .into_iter()
            .map(|(k, f)| (format!("{prefix}{k}"), format!("{prefix}{f}")))
            .collect();
        self.documented_unused = std::mem::take(&mut self.documented_unused)
            .into_iter()
            .map(|(k, why)| (format!("{prefix}{k}"), why))
            .collect();
        self
    }

    /// The name the file gives the tensor of canonical key `key` (the key itself where the two
    /// agree, and for keys the file lacks).
    pub fn file_name<'a>(&'a self, key: &'a str) -> &'a str {
        self.file_names.get(key).map_or(key, String::as_str)
    }

    /// Initialises keys under `prefixes` that the file lacks (new modules on top of a checkpoint).
    pub fn with_fresh(mut self, prefixes: &[&str], seed: u64) -> WeightStore {
        self.fresh = Some((prefixes.iter().map(|p| p.to_string()).collect(), seed));
        self
    }

    fn fresh_for(&self, key: &str) -> Option<u64> {
        self.fresh.as_ref().and_then(|(ps, seed)| {
            ps.iter()
                .any(|p| key.starts_with(p.as_str()))
                .then_some(*seed)
        })
    }

    /// The file (or the index of shards) the store was read from, as error messages name it.
    pub fn path(&self) -> &str {
        &self.path
    }

    /// The safetensors header's `__metadata__` (every shard's, merged).
    pub fn metadata(&self) -> &HashMap<String, String> {
        &self.metadata
    }

    pub fn keys(&self) -> impl Iterator<Item = &String> {
        self.tensors.keys()
    }

    pub fn shape(&self, key: &str) -> Option<Vec<usize>> {
        self.tensors.get(key).map(|(s, _)| s.clone())
    }

    pub fn contains(&self, key: &str) -> bool {
        self.tensors.contains_key(key)
    }

    /// The host values of `key`, which must have `shape`.
    pub fn host(&self, key: &str, shape: &[usize]) -> Result<Cow<'_, [f32]>> {
        match self.tensors.get(key) {
            Some((s, v)) if s == shape => {
                self.used
                    .lock()
                    .unwrap_or_else(std::sync::PoisonError::into_inner)
                    .insert(key.to_string());
                Ok(Cow::Borrowed(v))
            }
            Some((s, _)) => Err(Error::ShapeMismatch {
                path: self.path.clone(),
                key: key.into(),
                expected: shape.to_vec(),
                found: s.clone(),
            }),
            None => match self.fresh_for(key) {
                Some(seed) => Ok(Cow::Owned(fresh_value(key, shape, seed))),
                None => Err(Error::MissingKey {
                    path: self.path.clone(),
                    key: key.into(),
                    closest: self.closest(key),
                }),
            },
        }
    }

    /// Uploads `key` as a tensor of `shape`.
    pub fn tensor(&self, dev: &Device, key: &str, shape: &[usize]) -> Result<Tensor> {
        Tensor::from_slice(dev, &self.host(key, shape)?, shape)
    }

    /// The present key nearest to `key` by edit distance.
    pub fn closest(&self, key: &str) -> String {
        self.tensors
            .keys()
            .min_by_key(|k| (edit_distance(k, key), k.len()))
            .cloned()
            .unwrap_or_else(|| "(file has no tensors)".into())
    }

    /// Renames known alternative layouts to the hub names (see [`keys`]).
    fn canonicalize(&mut self) -> Result<()> {
        let old = std::mem::take(&mut self.tensors);
        let mut names: Vec<String> = old.keys().cloned().collect();
        names.sort();
        let mut old = old;
        for k in names {
            let v = old.remove(&k).expect("a listed key");
            let bad = |m: String| Error::BadFile {
                path: self.path.clone(),
                message: m,
            };
            // A documented unused tensor stays readable under its stored name (`--resume` reads
            // the optimizer moments) and is left out of the unused report.
            let key = match canonical(&k).map_err(bad)? {
                Canon::Key(key) => key,
                Canon::Unused(why) => {
                    self.documented_unused.insert(k.clone(), why);
                    k.clone()
                }
            };
            check_fused_qkv(&k, &v.0).map_err(bad)?;
            if let Some(other) = self
                .file_names
                .get(&key)
                .or(self.tensors.contains_key(&key).then_some(&key))
            {
                return Err(Error::BadFile {
                    path: self.path.clone(),
                    message: format!(
                        "{k:?} and {other:?} are the same tensor ({key}) in two layouts; keep one"
                    ),
                });
            }
            if key != k {
                self.file_names.insert(key.clone(), k);
            }
            self.tensors.insert(key, v);
        }
        Ok(())
    }
}

/// The files a weights path stands for: a file itself; in a folder, `model.safetensors`, its
/// index, `pytorch_model.bin`, the authors' `encoder` + `depth` files (`.pth` or
/// `.safetensors`), or its one `.pth` / `.pt` file.
pub fn files_of(path: &Path) -> Result<Vec<PathBuf>> {
    if !path.is_dir() {
        if !path.exists() {
            return Err(bad(
                path,
                "no such file or folder (a checkpoint file, a weights folder, or a hub repo id ORG/NAME)",
            ));
        }
        return Ok(vec![path.to_path_buf()]);
    }
    for name in [
        "model.safetensors",
        "model.safetensors.index.json",
        "pytorch_model.bin",
    ] {
        if path.join(name).is_file() {
            return Ok(vec![path.join(name)]);
        }
    }
    for ext in ["pth", "safetensors"] {
        let (e, d) = (
            path.join(format!("encoder.{ext}")),
            path.join(format!("depth.{ext}")),
        );
        if e.is_file() && d.is_file() {
            return Ok(vec![e, d]);
        }
    }
    let mut pth: Vec<PathBuf> = std::fs::read_dir(path)
        .map_err(|e| bad(path, format!("cannot list: {e}")))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| {
            p.is_file()
                && p.extension().is_some_and(|e| e == "pth" || e == "pt")
                && p.file_stem().is_some_and(|s| s != "adam")
        })
        .collect();
    pth.sort();
    match pth.len() {
        1 => Ok(pth),
        0 => Err(bad(
            path,
            "the folder holds no weights: neither model.safetensors (or its index), pytorch_model.bin, the authors' encoder.pth + depth.pth, nor a .pth file",
        )),
        _ => Err(bad(
            path,
            format!(
                "the folder holds several .pth files ({}); name the one to load",
                pth.iter()
                    .filter_map(|p| p.file_name().map(|n| n.to_string_lossy().into_owned()))
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        )),
    }
}

/// An integer tensor as a plain value: a 0-dim tensor as its number, else the list.
fn int_value(shape: &[usize], v: Vec<i64>) -> serde_json::Value {
    match (shape.is_empty(), v.as_slice()) {
        (true, [x]) => serde_json::Value::from(*x),
        _ => serde_json::Value::from(v),
    }
}

/// The tensors and plain values of an unpickled checkpoint, under dotted names: a state dict (an
/// OrderedDict of tensors, plus plain entries), or a dict holding one under `state_dict` or
/// `model` (a training script's checkpoint), whose other entries are then ignored.
fn flatten(
    file: &Path,
    value: torch::Value,
    tensors: &mut Vec<(String, Vec<usize>, Vec<f32>)>,
    plain: &mut BTreeMap<String, serde_json::Value>,
) -> Result<()> {
    use torch::Value as V;
    let V::Dict(mut items) = value else {
        return Err(bad(
            file,
            "the pickle holds no dict of tensors (a state dict); save `model.state_dict()`, not the model object",
        ));
    };
    let has_tensor = items.iter().any(|(_, v)| matches!(v, V::Tensor(_)));
    if !has_tensor {
        for wrapper in ["state_dict", "model", "module"] {
            if let Some(i) = items.iter().position(|(k, v)| {
                matches!(k, V::Str(s) if s == wrapper) && matches!(v, V::Dict(_))
            }) {
                return flatten(file, items.swap_remove(i).1, tensors, plain);
            }
        }
    }
    fn walk(
        file: &Path,
        prefix: &str,
        items: Vec<(torch::Value, torch::Value)>,
        depth: usize,
        tensors: &mut Vec<(String, Vec<usize>, Vec<f32>)>,
        plain: &mut BTreeMap<String, serde_json::Value>,
    ) -> Result<()> {
        for (k, v) in items {
            let key = match k {
                V::Str(s) => s,
                V::Int(i) => i.to_string(),
                other => format!("{other:?}"),
            };
            let name = match prefix.is_empty() {
                true => key,
                false => format!("{prefix}.{key}"),
            };
            match v {
                V::Tensor(t) => match t.as_f32().is_some() {
                    true => {
                        let shape = t.shape.clone();
                        let data = t.into_f32().expect("float data");
                        tensors.push((name, shape, data));
                    }
                    false => {
                        let ints = t.to_i64().unwrap_or_default();
                        plain.insert(name, int_value(&t.shape, ints));
                    }
                },
                V::Dict(inner) if depth < 8 => walk(file, &name, inner, depth + 1, tensors, plain)?,
                V::None => {
                    plain.insert(name, serde_json::Value::Null);
                }
                V::Bool(b) => {
                    plain.insert(name, b.into());
                }
                V::Int(i) => {
                    plain.insert(name, i.into());
                }
                V::Float(f) => {
                    plain.insert(name, f.into());
                }
                V::Str(s) => {
                    plain.insert(name, s.into());
                }
                other => {
                    plain.insert(name, format!("{}", short_kind(&other)).into());
                }
            }
        }
        let _ = file;
        Ok(())
    }
    walk(file, "", items, 0, tensors, plain)
}

/// A short description of a non-tensor value for the ignored list.
fn short_kind(v: &torch::Value) -> &'static str {
    use torch::Value as V;
    match v {
        V::List(_) => "(a list)",
        V::Tuple(_) => "(a tuple)",
        V::Dict(_) => "(a nested dict)",
        V::Bytes(_) => "(bytes)",
        _ => "(a value)",
    }
}

fn shards(index: &Path) -> Result<Vec<PathBuf>> {
    let text =
        std::fs::read_to_string(index).map_err(|e| bad(index, format!("cannot read: {e}")))?;
    let json: serde_json::Value =
        serde_json::from_str(&text).map_err(|e| bad(index, format!("not JSON: {e}")))?;
    let map = json
        .get("weight_map")
        .and_then(|m| m.as_object())
        .ok_or_else(|| bad(index, "no \"weight_map\" object"))?;
    let dir = index.parent().unwrap_or(Path::new("."));
    let mut files = Vec::with_capacity(map.len());
    for (key, v) in map {
        let name = v.as_str().ok_or_else(|| {
            bad(
                index,
                format!("weight_map[{key:?}] is {v}, not a file name"),
            )
        })?;
        if !crate::data::io::stays_inside(name) {
            return Err(bad(
                index,
                format!("weight_map[{key:?}] = {name:?} is not a file beside the index (absolute paths and `..` are refused)"),
            ));
        }
        files.push(dir.join(name));
    }
    if files.is_empty() {
        return Err(bad(
            index,
            "the weight_map is empty: the index names no shard files",
        ));
    }
    files.sort();
    files.dedup();
    Ok(files)
}

/// A fused qkv projection holds query, key and value as three equal blocks of rows: [3D, D] or
/// [3D].
fn check_fused_qkv(key: &str, shape: &[usize]) -> std::result::Result<(), String> {
    if !(key.ends_with("attn.qkv.weight") || key.ends_with("attn.qkv.bias")) {
        return Ok(());
    }
    match shape.first() {
        None => Err(format!(
            "{key} is a scalar; a fused qkv projection has shape [3D, D] (weight) or [3D] (bias)"
        )),
        Some(rows) if rows % 3 != 0 => Err(format!("{key} has {rows} rows, not a multiple of 3")),
        Some(_) => Ok(()),
    }
}

/// Levenshtein distance over bytes.
pub fn edit_distance(a: &str, b: &str) -> usize {
    let (a, b) = (a.as_bytes(), b.as_bytes());
    let mut prev: Vec<usize> = (0..=b.len()).collect();
    for (i, &ca) in a.iter().enumerate() {
        let mut cur = vec![i + 1; b.len() + 1];
        for (j, &cb) in b.iter().enumerate() {
            cur[j + 1] = (prev[j] + (ca != cb) as usize)
                .min(prev[j + 1] + 1)
                .min(cur[j] + 1);
        }
        prev = cur;
    }
    prev[b.len()]
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The store answers in canonical keys and remembers the file's names, prefixes included.
    #[test]
    fn file_names_survive_canonical_keys_and_prefixes() {
        let one = || (vec![1], vec![0.0]);
        let qkv = (vec![3, 1], vec![0.0; 3]);
        let tensors = [("blocks.0.attn.qkv.weight", qkv), ("neck.x", one())]
            .into_iter()
            .map(|(k, v)| (k.to_string(), v))
            .collect();
        let mut ws = WeightStore::from_map("t", tensors);
        ws.canonicalize().unwrap();
        let ws = ws.with_prefix("backbone.");
        let key = "backbone.encoder.layer.0.attention.attention.qkv.weight";
        assert!(ws.contains(key));
        assert_eq!(ws.file_name(key), "backbone.blocks.0.attn.qkv.weight");
        assert_eq!(ws.file_name("backbone.neck.x"), "backbone.neck.x");
        let twice = [
            ("pos_embed", one()),
            ("embeddings.position_embeddings", one()),
        ]
        .into_iter()
        .map(|(k, v)| (k.to_string(), v))
        .collect();
        let e = WeightStore::from_map("t", twice)
            .canonicalize()
            .unwrap_err();
        assert!(e.to_string().contains("two layouts"), "{e}");
    }

    #[test]
    fn f16_decoding() {
        assert_eq!(f16_to_f32(0x3c00), 1.0);
        assert_eq!(f16_to_f32(0xc000), -2.0);
        assert_eq!(f16_to_f32(0x0001), 5.960_464_5e-8);
        assert!(f16_to_f32(0x7c00).is_infinite());
    }

    #[test]
    fn edit_distance_basics() {
        assert_eq!(edit_distance("kitten", "sitting"), 3);
        assert_eq!(edit_distance("", "abc"), 3);
    }
}
