//! DINO-SD checkpoints, the one place that reads and writes them (training, inference,
//! evaluation, the demo and the library all come here): safetensors holding the model's weights
//! under their published key names and in their published layouts, BatchNorm running statistics,
//! the AdamW moments (`optim.m.<param>`, `optim.v.<param>`, in their parameter's layout) and, in
//! the metadata, [`Meta`] as JSON: the step, the RNG state, the training and model configurations
//! and the training size. The file is written to a temporary name and renamed, so an interrupted
//! write leaves the previous one.

use crate::config::TrainConfig;
use crate::data::io::write_atomic;
use crate::error::{Error, Result};
use crate::model::dinosd::DinoSdConfig;
use crate::nn::optim::AdamW;
use crate::tensor::Tensor;
use crate::weights::WeightStore;
use safetensors::tensor::TensorView;
use safetensors::Dtype;
use std::collections::HashMap;
use std::path::Path;

/// Metadata key holding the JSON state.
pub const META_KEY: &str = "dino_sd";

type HostTensor = (String, Vec<usize>, Vec<f32>);

/// One parameter or buffer as the checkpoint stores it: its name, shape and values, in the layout
/// the engine keeps (PyTorch's).
fn export(name: &str, t: &Tensor) -> Result<Vec<HostTensor>> {
    Ok(vec![(name.to_string(), t.shape().to_vec(), t.to_vec()?)])
}

/// Everything a checkpoint holds, ready to write.
struct Snapshot {
    pub tensors: Vec<HostTensor>,
    pub meta: serde_json::Value,
}

impl Snapshot {
    fn capture(
        params: &[(String, Tensor)],
        buffers: &[(String, Tensor)],
        opt: Option<&AdamW>,
        meta: serde_json::Value,
    ) -> Result<Snapshot> {
        let mut tensors = Vec::new();
        for (n, t) in params.iter().chain(buffers) {
            tensors.extend(export(n, t)?);
        }
        // A checkpoint never holds non-finite weights: the previous file stays instead.
        for (n, _, v) in &tensors {
            if let Some(x) = v.iter().find(|x| !x.is_finite()) {
                return Err(Error::Config(format!(
                    "tensor {n:?} holds a non-finite value ({x}); no checkpoint is written of \
                     such weights (the training diverged: lower the learning rate, or resume \
                     from the last checkpoint)"
                )));
            }
        }
        if let Some(opt) = opt {
            for s in opt.states() {
                tensors.push((
                    format!("optim.m.{}", s.name()),
                    s.m().shape().to_vec(),
                    s.m().to_vec()?,
                ));
                tensors.push((
                    format!("optim.v.{}", s.name()),
                    s.v().shape().to_vec(),
                    s.v().to_vec()?,
                ));
            }
        }
        Ok(Snapshot { tensors, meta })
    }

    fn write(&self, path: &Path) -> Result<()> {
        self.write_as(path, META_KEY, false)
    }

    /// Writes the tensors (as IEEE f16 where `half`) with the metadata under `key`.
    fn write_as(&self, path: &Path, key: &str, half: bool) -> Result<()> {
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(n, s, v)| {
                let b = match half {
                    true => v
                        .iter()
                        .flat_map(|&x| crate::eval::submit::f16_bits(x).to_le_bytes())
                        .collect(),
                    false => bytemuck::cast_slice(v).to_vec(),
                };
                (n.clone(), b, s.clone())
            })
            .collect();
        let dtype = if half { Dtype::F16 } else { Dtype::F32 };
        let views = bytes
            .iter()
            .map(|(n, b, s)| TensorView::new(dtype, s.clone(), b).map(|v| (n.clone(), v)))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| Error::BadFile {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        let meta: HashMap<String, String> = [(key.to_string(), self.meta.to_string())].into();
        let data = safetensors::serialize(views, Some(meta)).map_err(|e| Error::BadFile {
            path: path.display().to_string(),
            message: e.to_string(),
        })?;
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            std::fs::create_dir_all(dir).map_err(|e| Error::BadFile {
                path: dir.display().to_string(),
                message: format!("cannot create: {e}"),
            })?;
        }
        write_atomic(path, &data)
    }
}

/// The layout version of the training state: 2 keeps every parameter and its AdamW moments in
/// PyTorch's layout under the published key names. Format 1 kept the moments of linear weights
/// transposed; its weights load for inference and as `init`, but it cannot be resumed.
pub const FORMAT: u64 = 2;

/// What a checkpoint records besides tensors (its `dino_sd` metadata).
#[derive(Clone, Debug, serde::Serialize, serde::Deserialize)]
pub struct Meta {
    pub format: u64,
    /// Training steps taken, applied or skipped (the next step's index).
    pub step: u64,
    /// AdamW steps applied (its bias corrections use this + 1).
    pub optimizer_steps: u64,
    #[serde(default)]
    pub skipped_total: u64,
    /// The state of the next step's RNG (informational; steps reseed from `train.seed`).
    #[serde(default)]
    pub rng: Option<[u64; 4]>,
    pub train: TrainConfig,
    pub model: DinoSdConfig,
    /// (height, width) of the training batches: inference defaults to it.
    #[serde(default)]
    pub input_size: Option<[usize; 2]>,
}

/// Opens a checkpoint written by this crate: its tensors and its metadata, parsed once.
pub fn open(path: &Path) -> Result<(WeightStore, Meta)> {
    let ws = WeightStore::open(path)?;
    let meta = meta_of(&ws)?;
    Ok((ws, meta))
}

/// The model fields a checkpoint's metadata must state: everything that changes what the network
/// computes (the rest, `checkpoint_blocks`, `f16_saved` and `views_per_pass`, only trade memory
/// for time and take their defaults).
pub const MODEL_FIELDS: [&str; 15] = [
    "encoder",
    "hidden_size",
    "layers",
    "heads",
    "image_size",
    "neck",
    "features",
    "head_hidden",
    "attention_levels",
    "attention",
    "attention_heads",
    "min_depth",
    "max_depth",
    "batch_norm",
    "normalize",
];

/// The `dino_sd` metadata of a store: present, parseable, and with a complete model
/// configuration (a missing field would silently take a default that is no recipe's).
pub fn meta_of(ws: &WeightStore) -> Result<Meta> {
    let bad = |message: String| Error::BadFile {
        path: ws.path().to_string(),
        message,
    };
    let text = ws.metadata().get(META_KEY).ok_or_else(|| {
        bad(format!(
            "no {META_KEY:?} metadata: not a dino-sd checkpoint. Pass one written by `dino-sd \
             train`, `Trainer::save` or `dino-sd convert`; a DINOv2 or Depth Anything file is a \
             training `init` or a per-view model (`infer`, `eval`, `submit` take it directly)"
        ))
    })?;
    let value: serde_json::Value =
        serde_json::from_str(text).map_err(|e| bad(format!("bad {META_KEY:?} metadata: {e}")))?;
    let model = value.get("model").and_then(serde_json::Value::as_object);
    let missing: Vec<&str> = MODEL_FIELDS
        .iter()
        .copied()
        .filter(|f| !model.is_some_and(|m| m.contains_key(*f)))
        .collect();
    if !missing.is_empty() {
        return Err(bad(format!(
            "the {META_KEY:?} metadata's model configuration lacks {}: a checkpoint states its \
             whole model (a missing field would take a default no recipe uses). Re-create it \
             with `dino-sd convert` from the original weights, or add the fields",
            missing.join(", ")
        )));
    }
    let meta: Meta = serde_json::from_value(value)
        .map_err(|e| bad(format!("bad {META_KEY:?} metadata: {e}")))?;
    let sizes = TrainConfig {
        model: meta.model.clone(),
        ..TrainConfig::default()
    };
    sizes.validate_model().map_err(|e| {
        bad(format!(
            "the {META_KEY:?} metadata's model configuration: {e}"
        ))
    })?;
    Ok(meta)
}

/// Writes a checkpoint atomically: `params` and `buffers` under their names, the optimizer's
/// moments where given, and `meta`.
pub fn save(
    path: &Path,
    params: &[(String, Tensor)],
    buffers: &[(String, Tensor)],
    opt: Option<&AdamW>,
    meta: &Meta,
) -> Result<()> {
    let meta = serde_json::to_value(meta).map_err(|e| Error::BadFile {
        path: path.display().to_string(),
        message: format!("cannot encode the metadata: {e}"),
    })?;
    Snapshot::capture(params, buffers, opt, meta)?.write(path)
}

/// Writes model weights without optimizer state, as f16 where `half`, with `meta` under the
/// metadata key `key` (`dino_sd`, or [`PER_VIEW_KEY`] for a per-view model).
pub fn save_weights(
    path: &Path,
    tensors: &[(String, Tensor)],
    key: &str,
    meta: &serde_json::Value,
    half: bool,
) -> Result<()> {
    Snapshot::capture(tensors, &[], None, meta.clone())?.write_as(path, key, half)
}

/// Metadata key of a converted per-view model (Depth Anything): `{"kind": "v1" | "v2" |
/// "v2_metric", "max_depth": m}`.
pub const PER_VIEW_KEY: &str = "dino_sd_per_view";

/// Restores the AdamW moments and step from a checkpoint.
pub fn restore_optimizer(ws: &WeightStore, opt: &mut AdamW, step: u64) -> Result<()> {
    for s in opt.states() {
        s.m()
            .write(&ws.host(&format!("optim.m.{}", s.name()), s.m().shape())?)?;
        s.v()
            .write(&ws.host(&format!("optim.v.{}", s.name()), s.v().shape())?)?;
    }
    opt.set_steps_taken(step);
    Ok(())
}
