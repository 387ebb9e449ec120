//! Checkpoint reading: safetensors files (single or sharded with `model.safetensors.index.json`),
//! f32 / f16 / bf16 tensors, and the key maps from the published layouts to the one this crate uses
//! (the Hugging Face hub names of transformers, facebookresearch/dinov2 and Depth-Anything's dpt.py):
//! - transformers `Dinov2Model` (`embeddings.*`, `encoder.layer.N.*`, `layernorm.*`) and the newer
//!   in-memory names (`attention.q_proj`, `mlp.gate_proj`, ...);
//! - `DepthAnythingForDepthEstimation` (`backbone.` + the above, `neck.*`, `head.*`);
//! - original / torch.hub / timm DINOv2 (`blocks.N.attn.qkv`, `ls1.gamma`, `pos_embed`, ...), with an
//!   optional `pretrained.` prefix as in the original Depth Anything checkpoints.
//!
//! The maps only rename: every tensor keeps its stored layout (a fused `attn.qkv` stays fused, as
//! `attention.attention.qkv`), and the store remembers each tensor's name in the file
//! ([`WeightStore::file_name`]), so a model saves its parameters under the names it was loaded from.

use crate::device::Device;
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::borrow::Cow;
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// Host-side tensors by name, as read from one checkpoint.
#[derive(Default)]
pub struct WeightStore {
    path: String,
    tensors: HashMap<String, (Vec<usize>, Vec<f32>)>,
    metadata: HashMap<String, String>,
    /// The file's name of every tensor whose key differs from it (canonical key -> file name).
    file_names: HashMap<String, String>,
    /// Keys under these prefixes that the file lacks are freshly initialised (see `fresh_value`).
    fresh: Option<(Vec<String>, u64)>,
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

fn f16_to_f32(h: u16) -> f32 {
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

fn decode(path: &Path, name: &str, v: &safetensors::tensor::TensorView) -> Result<Vec<f32>> {
    use safetensors::Dtype;
    let d = v.data();
    Ok(match v.dtype() {
        Dtype::F32 => d
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect(),
        Dtype::F16 => d
            .chunks_exact(2)
            .map(|c| f16_to_f32(u16::from_le_bytes([c[0], c[1]])))
            .collect(),
        Dtype::BF16 => d
            .chunks_exact(2)
            .map(|c| f32::from_bits((u16::from_le_bytes([c[0], c[1]]) as u32) << 16))
            .collect(),
        Dtype::F64 => d
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes(c.try_into().unwrap()) as f32)
            .collect(),
        other => {
            return Err(bad(
                path,
                format!(
                    "tensor {name:?} has dtype {other:?}; only f32, f16, bf16 and f64 are read"
                ),
            ))
        }
    })
}

/// The largest header the safetensors format allows (`MAX_HEADER_SIZE` in the safetensors crate).
const MAX_HEADER_BYTES: u64 = 100_000_000;

/// A header entry as declared, before the safetensors crate reads the file.
#[derive(serde::Deserialize)]
struct Declared {
    dtype: safetensors::Dtype,
    shape: Vec<u64>,
    data_offsets: [u64; 2],
}

/// The header's top-level entries in file order. A key given twice is an error: a JSON map would
/// keep the last one silently.
struct Entries(Vec<(String, serde_json::Value)>);

impl<'de> serde::Deserialize<'de> for Entries {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        struct Visit;
        impl<'de> serde::de::Visitor<'de> for Visit {
            type Value = Entries;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("a JSON object with one entry per tensor")
            }
            fn visit_map<A: serde::de::MapAccess<'de>>(
                self,
                mut map: A,
            ) -> std::result::Result<Entries, A::Error> {
                let mut seen = std::collections::HashSet::new();
                let mut out = Vec::new();
                while let Some((k, v)) = map.next_entry::<String, serde_json::Value>()? {
                    if !seen.insert(k.clone()) {
                        return Err(serde::de::Error::custom(format!(
                            "the key {k:?} appears twice"
                        )));
                    }
                    out.push((k, v));
                }
                Ok(Entries(out))
            }
        }
        d.deserialize_map(Visit)
    }
}

/// Bytes of a declared tensor; None when the element count overflows or ends inside a byte.
fn declared_bytes(d: &Declared) -> Option<u128> {
    let bits = d
        .shape
        .iter()
        .try_fold(d.dtype.bitsize() as u128, |a, &n| a.checked_mul(n as u128))?;
    (bits % 8 == 0).then_some(bits / 8)
}

/// One declared tensor checked against the data section: offsets in order, inside it, and as many
/// bytes as its dtype and shape need. Returns its byte range.
fn check_entry(file: &Path, name: &str, v: serde_json::Value, data: u64) -> Result<(u64, u64)> {
    let d: Declared = serde_json::from_value(v).map_err(|e| {
        bad(
            file,
            format!("header entry {name:?} is not a tensor entry: {e}"),
        )
    })?;
    let what = format!("tensor {name:?} ({} of shape {:?})", d.dtype, d.shape);
    let need = declared_bytes(&d).ok_or_else(|| {
        bad(
            file,
            format!("{what}: the size overflows or does not end on a byte; the header is corrupt"),
        )
    })?;
    let [s, e] = d.data_offsets;
    let fix = "the file is truncated or corrupt; re-download or re-export it";
    if s > e || e > data {
        return Err(bad(
            file,
            format!("{what} needs {need} bytes at data_offsets [{s}, {e}], outside the {data} data bytes the file holds; {fix}"),
        ));
    }
    if (e - s) as u128 != need {
        return Err(bad(
            file,
            format!(
                "{what} needs {need} bytes but its data_offsets [{s}, {e}] hold {}; {fix}",
                e - s
            ),
        ));
    }
    Ok((s, e))
}

/// Validates a safetensors header against the file's length with messages that name the tensor
/// and the sizes involved: the length field, UTF-8 JSON without duplicate keys, each tensor's
/// dtype, shape and offsets, and tensors that tile the data section without overlap or gap.
fn check_header(file: &Path, bytes: &[u8]) -> Result<()> {
    let len = bytes.len() as u64;
    let fix = "the file is truncated or not a safetensors file";
    let Some(n) = bytes
        .get(..8)
        .map(|b| u64::from_le_bytes(b.try_into().unwrap()))
    else {
        return Err(bad(
            file,
            format!("{len} bytes, shorter than the 8-byte header length; {fix}"),
        ));
    };
    if n > len - 8 || n > MAX_HEADER_BYTES {
        return Err(bad(
            file,
            format!("the header length field declares {n} bytes; {} follow it and safetensors allows at most {MAX_HEADER_BYTES}; {fix}", len - 8),
        ));
    }
    let header = std::str::from_utf8(&bytes[8..8 + n as usize]).map_err(|e| {
        bad(
            file,
            format!("the header is not UTF-8 ({e}); tensor names must be UTF-8"),
        )
    })?;
    let entries: Entries = serde_json::from_str(header).map_err(|e| {
        bad(
            file,
            format!("the header is not a JSON object of tensors: {e}"),
        )
    })?;
    let data = len - 8 - n;
    let mut spans = Vec::new();
    for (name, v) in entries.0.into_iter().filter(|(k, _)| k != "__metadata__") {
        spans.push((check_entry(file, &name, v, data)?, name));
    }
    spans.sort();
    let mut end = (0, "the start of the data".to_string());
    for ((s, e), name) in spans {
        if s != end.0 {
            let how = if s < end.0 {
                "overlaps"
            } else {
                "leaves a gap after"
            };
            return Err(bad(
                file,
                format!(
                    "tensor {name:?} at [{s}, {e}] {how} {:?} (ending at {}); {fix}",
                    end.1, end.0
                ),
            ));
        }
        end = (e, name);
    }
    if end.0 != data {
        return Err(bad(
            file,
            format!(
                "the tensors cover {} of the {data} data bytes; {fix}",
                end.0
            ),
        ));
    }
    Ok(())
}

impl WeightStore {
    /// Reads `path`: a `.safetensors` file, a `model.safetensors.index.json`, or a directory holding
    /// either.
    pub fn open(path: &Path) -> Result<WeightStore> {
        let file = if path.is_dir() {
            let single = path.join("model.safetensors");
            let index = path.join("model.safetensors.index.json");
            if single.exists() {
                single
            } else if index.exists() {
                index
            } else {
                return Err(bad(
                    path,
                    "directory holds neither model.safetensors nor model.safetensors.index.json",
                ));
            }
        } else {
            path.to_path_buf()
        };
        let mut store = WeightStore {
            path: file.display().to_string(),
            ..WeightStore::default()
        };
        if file.extension().is_some_and(|e| e == "json") {
            for shard in shards(&file)? {
                store.read_file(&shard)?;
            }
        } else {
            store.read_file(&file)?;
        }
        store.canonicalize()?;
        Ok(store)
    }

    fn read_file(&mut self, file: &Path) -> Result<()> {
        let bytes = std::fs::read(file).map_err(|e| bad(file, format!("cannot read: {e}")))?;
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
            let data = decode(file, &name, &view)?;
            self.tensors.insert(name, (view.shape().to_vec(), data));
        }
        Ok(())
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
            Some((s, v)) if s == shape => Ok(Cow::Borrowed(v)),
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

    /// Renames known alternative layouts to the hub names (see the module docs).
    fn canonicalize(&mut self) -> Result<()> {
        let old = std::mem::take(&mut self.tensors);
        for (k, v) in old {
            let key = canonical(&k)
                .and_then(|key| check_fused_qkv(&k, &v.0).map(|()| key))
                .map_err(|m| Error::BadFile {
                    path: self.path.clone(),
                    message: m,
                })?;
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

/// Whether `name`, a key of a DINO-SD checkpoint as stored, belongs to the DINOv2 encoder
/// (`backbone.` in transformers' names, `pretrained.` in the original Depth Anything's).
pub fn is_backbone_key(name: &str) -> bool {
    name.starts_with("backbone.") || name.starts_with("pretrained.")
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

/// The canonical key of a stored tensor's name (a rename; the layout stays as stored).
fn canonical(key: &str) -> std::result::Result<String, String> {
    // Original Depth Anything: `pretrained.` is the backbone.
    let (prefix, k) = if let Some(rest) = key.strip_prefix("pretrained.") {
        ("backbone.", rest)
    } else if let Some(rest) = key.strip_prefix("backbone.") {
        ("backbone.", rest)
    } else {
        ("", key)
    };
    let p = |s: &str| format!("{prefix}{s}");
    // Newer transformers in-memory names.
    for (from, to) in [
        (".attention.q_proj.", ".attention.attention.query."),
        (".attention.k_proj.", ".attention.attention.key."),
        (".attention.v_proj.", ".attention.attention.value."),
        (".attention.o_proj.", ".attention.output.dense."),
        (".mlp.down_proj.", ".mlp.weights_out."),
    ] {
        if k.contains(from) {
            return Ok(p(&k.replace(from, to)));
        }
    }
    let top = match k {
        "cls_token" => Some("embeddings.cls_token"),
        "pos_embed" => Some("embeddings.position_embeddings"),
        "mask_token" => Some("embeddings.mask_token"),
        "register_tokens" => Some("embeddings.register_tokens"),
        "patch_embed.proj.weight" => Some("embeddings.patch_embeddings.projection.weight"),
        "patch_embed.proj.bias" => Some("embeddings.patch_embeddings.projection.bias"),
        "norm.weight" => Some("layernorm.weight"),
        "norm.bias" => Some("layernorm.bias"),
        _ => None,
    };
    if let Some(t) = top {
        return Ok(p(t));
    }
    let Some(rest) = k.strip_prefix("blocks.") else {
        return Ok(p(k));
    };
    let (n, tail) = rest
        .split_once('.')
        .ok_or_else(|| format!("unrecognised key {key:?}"))?;
    let renamed = match tail {
        // The fused [3D, D] projection keeps its layout under the attention's path.
        "attn.qkv.weight" => "attention.attention.qkv.weight",
        "attn.qkv.bias" => "attention.attention.qkv.bias",
        "mlp.w12.weight" => "mlp.weights_in.weight",
        "mlp.w12.bias" => "mlp.weights_in.bias",
        "mlp.w3.weight" => "mlp.weights_out.weight",
        "mlp.w3.bias" => "mlp.weights_out.bias",
        "attn.proj.weight" => "attention.output.dense.weight",
        "attn.proj.bias" => "attention.output.dense.bias",
        "ls1.gamma" => "layer_scale1.lambda1",
        "ls2.gamma" => "layer_scale2.lambda1",
        other => other, // norm1.*, norm2.*, mlp.fc1.*, mlp.fc2.* keep their names
    };
    Ok(p(&format!("encoder.layer.{n}.{renamed}")))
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

    #[test]
    fn original_names_map_to_hub_names() {
        let c = |k: &str| canonical(k).unwrap();
        assert_eq!(c("pos_embed"), "embeddings.position_embeddings");
        assert_eq!(
            c("blocks.3.ls1.gamma"),
            "encoder.layer.3.layer_scale1.lambda1"
        );
        assert_eq!(
            c("pretrained.blocks.0.mlp.fc1.bias"),
            "backbone.encoder.layer.0.mlp.fc1.bias"
        );
        assert_eq!(
            c("backbone.encoder.layer.1.attention.q_proj.weight"),
            "backbone.encoder.layer.1.attention.attention.query.weight"
        );
        assert_eq!(
            c("blocks.2.attn.qkv.bias"),
            "encoder.layer.2.attention.attention.qkv.bias"
        );
        assert_eq!(c("neck.convs.0.weight"), "neck.convs.0.weight");
        assert!(is_backbone_key("pretrained.blocks.0.norm1.weight"));
        assert!(!is_backbone_key("neck.convs.0.weight"));
    }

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
