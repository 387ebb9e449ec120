//! Conformance against transformers: run a checkpoint directory written by `save_pretrained` on the
//! inputs of its `io.safetensors` and compare every expected output (tools/gen_golden.py writes them).

use crate::device::Device;
use crate::error::{Error, Result};
use crate::model::config::Dinov2Config;
use crate::model::dinov2::Dinov2;
use crate::model::dpt::DepthAnything;
use crate::tensor::{no_grad, realize_all, Tensor};
use crate::weights::WeightStore;
use std::path::Path;

/// One compared tensor.
pub struct Line {
    pub name: String,
    pub max_abs_err: f64,
    pub max_rel_err: f64,
    /// max |expected|
    pub scale: f64,
    pub ok: bool,
}

impl std::fmt::Display for Line {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} {:.3e} {:.3e} (max |expected| {:.3e}) {}",
            self.name,
            self.max_abs_err,
            self.max_rel_err,
            self.scale,
            if self.ok { "ok" } else { "FAIL" }
        )
    }
}

fn read_json(path: &Path) -> Result<serde_json::Value> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::BadFile {
        path: path.display().to_string(),
        message: format!("cannot read: {e}"),
    })?;
    serde_json::from_str(&text).map_err(|e| Error::BadFile {
        path: path.display().to_string(),
        message: format!("not JSON: {e}"),
    })
}

/// Compares `got` with `want`: ok when max |got - want| <= tol * max(1, max |want|). The relative
/// error is taken elementwise against max(|want|, 1e-6 * max |want|).
pub fn compare(name: &str, got: &[f32], want: &[f32], tol: f64) -> Line {
    let scale = want.iter().fold(0f64, |m, &w| m.max((w as f64).abs()));
    let mut abs = 0f64;
    let mut rel = 0f64;
    for (&g, &w) in got.iter().zip(want) {
        let e = (g as f64 - w as f64).abs();
        let e = if e.is_nan() { f64::INFINITY } else { e };
        abs = abs.max(e);
        rel = rel.max(e / (w as f64).abs().max(1e-6 * scale).max(f64::MIN_POSITIVE));
    }
    let ok = got.len() == want.len() && abs <= tol * scale.max(1.0);
    Line {
        name: name.into(),
        max_abs_err: abs,
        max_rel_err: rel,
        scale,
        ok,
    }
}

/// Runs the case in `dir` (config.json, model.safetensors, io.safetensors).
pub fn run(dev: &Device, dir: &Path, tol: f64) -> Result<Vec<Line>> {
    let config = read_json(&dir.join("config.json"))?;
    let arch = config
        .get("architectures")
        .and_then(|a| a.get(0))
        .and_then(|a| a.as_str())
        .ok_or_else(|| {
            Error::Config(format!(
                "{}: no \"architectures\" entry",
                dir.join("config.json").display()
            ))
        })?
        .to_string();
    let ws = WeightStore::open(dir)?;
    let io = WeightStore::open(&dir.join("io.safetensors"))?;
    let px_key = "pixel_values";
    let px_shape = io_shape(&io, px_key)?;
    let pixels = io.tensor(dev, px_key, &px_shape)?;
    let _guard = no_grad();
    let mut outputs: Vec<(String, Tensor)> = Vec::new();
    match arch.as_str() {
        "Dinov2Model" | "Dinov2WithRegistersModel" => {
            let cfg = Dinov2Config::from_json(&config)?;
            let model = Dinov2::load(&ws, dev, &cfg, "")?;
            let out = model.forward(&pixels)?;
            outputs.push(("last_hidden_state".into(), out.last_hidden_state));
            outputs.push(("pooler_output".into(), out.pooler_output));
            for (i, h) in out.hidden_states.into_iter().enumerate() {
                outputs.push((format!("hidden_states.{i}"), h));
            }
        }
        "DepthAnythingForDepthEstimation" => {
            let (dc, cfg) = DepthAnything::configs(&config)?;
            let model = DepthAnything::load(&ws, dev, &dc, &cfg)?;
            outputs.push(("predicted_depth".into(), model.forward(&pixels)?));
        }
        other => return Err(Error::Config(format!("architecture {other:?} is not supported; use Dinov2Model or DepthAnythingForDepthEstimation"))),
    }
    let expected: Vec<&(String, Tensor)> = outputs.iter().filter(|(n, _)| io.contains(n)).collect();
    if expected.is_empty() {
        return Err(Error::BadFile {
            path: io.path().to_string(),
            message: "holds none of the model's outputs".into(),
        });
    }
    realize_all(&expected.iter().map(|(_, t)| t.clone()).collect::<Vec<_>>())?;
    let mut lines = Vec::new();
    for (name, t) in expected {
        let want = io.host(name, t.shape())?;
        lines.push(compare(name, &t.to_vec()?, &want, tol));
    }
    Ok(lines)
}

fn io_shape(io: &WeightStore, key: &str) -> Result<Vec<usize>> {
    io.shape(key).ok_or_else(|| Error::MissingKey {
        path: io.path().to_string(),
        key: key.into(),
        closest: io.closest(key),
    })
}
