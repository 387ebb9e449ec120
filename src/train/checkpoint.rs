//! Training checkpoints in safetensors: the model weights under their published key names and in
//! their published layouts (the engine keeps both), BatchNorm running statistics, the AdamW
//! moments (`optim.m.<param>`, `optim.v.<param>`, in their parameter's layout) and, in the metadata, the step, the RNG state and the configuration as JSON. The
//! file is written to a temporary name and renamed, so an interrupted write leaves the previous one.

use crate::data::io::write_atomic;
use crate::error::{Error, Result};
use crate::model::weights::WeightStore;
use crate::nn::optim::AdamW;
use crate::tensor::Tensor;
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
pub struct Snapshot {
    pub tensors: Vec<HostTensor>,
    pub meta: serde_json::Value,
}

impl Snapshot {
    pub fn capture(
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
            for s in &opt.states {
                tensors.push((
                    format!("optim.m.{}", s.name),
                    s.m.shape().to_vec(),
                    s.m.to_vec()?,
                ));
                tensors.push((
                    format!("optim.v.{}", s.name),
                    s.v.shape().to_vec(),
                    s.v.to_vec()?,
                ));
            }
        }
        Ok(Snapshot { tensors, meta })
    }

    pub fn write(&self, path: &Path) -> Result<()> {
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

/// The JSON state of a checkpoint written by this crate.
pub fn read_meta(ws: &WeightStore) -> Result<serde_json::Value> {
    let text = ws.metadata.get(META_KEY).ok_or_else(|| Error::BadFile {
        path: ws.path.clone(),
        message: format!("no {META_KEY:?} metadata: not a dino-sd checkpoint"),
    })?;
    serde_json::from_str(text).map_err(|e| Error::BadFile {
        path: ws.path.clone(),
        message: format!("bad {META_KEY:?} metadata: {e}"),
    })
}

/// Restores the AdamW moments and step from a checkpoint.
pub fn restore_optimizer(ws: &WeightStore, opt: &mut AdamW, step: u64) -> Result<()> {
    for s in &opt.states {
        s.m.write(&ws.host(&format!("optim.m.{}", s.name), s.m.shape())?)?;
        s.v.write(&ws.host(&format!("optim.v.{}", s.name), s.v.shape())?)?;
    }
    opt.step = step;
    Ok(())
}
