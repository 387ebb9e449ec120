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
        let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = self
            .tensors
            .iter()
            .map(|(n, s, v)| (n.clone(), bytemuck::cast_slice(v).to_vec(), s.clone()))
            .collect();
        let views = bytes
            .iter()
            .map(|(n, b, s)| TensorView::new(Dtype::F32, s.clone(), b).map(|v| (n.clone(), v)))
            .collect::<std::result::Result<Vec<_>, _>>()
            .map_err(|e| Error::BadFile {
                path: path.display().to_string(),
                message: e.to_string(),
            })?;
        let meta: HashMap<String, String> = [(META_KEY.to_string(), self.meta.to_string())].into();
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
    let bad = |message: String| Error::BadFile {
        path: ws.path().to_string(),
        message,
    };
    let text = ws.metadata().get(META_KEY).ok_or_else(|| {
        bad(format!(
            "no {META_KEY:?} metadata: not a dino-sd checkpoint. Pass one written by `dino-sd \
             train` or `Trainer::save`; a DINOv2 or Depth Anything file is a training `init`, not a \
             model to resume or predict with"
        ))
    })?;
    let meta: Meta =
        serde_json::from_str(text).map_err(|e| bad(format!("bad {META_KEY:?} metadata: {e}")))?;
    Ok((ws, meta))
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
