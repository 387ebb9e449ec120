//! The published layouts, recognised from a checkpoint's keys (after [`super::keys`]' renames),
//! its metadata and, where the keys cannot tell two layouts apart, the published file names.
//!
//! | layout | recognised by | loads as |
//! | --- | --- | --- |
//! | dino-sd | `dino_sd` metadata | DINO-SD, its recorded configuration |
//! | the authors' runner | `decoder_cross.*` (SimpleAdj) keys, or files named `encoder` + `depth` | DINO-SD, `reference` recipe |
//! | Depth Anything V1 / V2 / V2 metric (original) | `pretrained.*` + `depth_head.*`; the version from the published name (`depth_anything_vits14.pth`, `depth_anything_v2_vits.pth`, `depth_anything_v2_metric_{hypersim,vkitti}_vits.pth`) | a per-view model, or `init` |
//! | Depth Anything (transformers) | `backbone.*` + `neck.*` + `head.*` and a `config.json` | a per-view model, or `init` |
//! | DINOv2 (hub `.pth`, transformers, or the authors' `encoder.pth` alone) | encoder keys only | `init` (the encoder) |

use super::WeightStore;
use crate::error::{Error, Result};
use std::path::Path;

/// Which Depth Anything: the version picks the blocks its DPT reads and the head's output.
#[derive(Clone, Debug, PartialEq)]
pub enum DepthAnythingKind {
    /// V1 (LiheYoung/Depth-Anything): the last four blocks, relative disparity (ReLU).
    V1,
    /// V2 (Depth-Anything-V2): blocks [2, 5, 8, 11] of ViT-S/B (by depth), relative disparity.
    V2,
    /// V2 metric (metric_depth/): the V2 blocks, sigmoid x `max_depth` metres.
    V2Metric { max_depth: f32 },
    /// A transformers folder: its config.json says everything.
    Transformers,
}

#[derive(Clone, Debug, PartialEq)]
pub enum Layout {
    DinoSd,
    Runner,
    DepthAnything(DepthAnythingKind),
    Dinov2,
}

impl Layout {
    /// The layout in words, for the line a load prints.
    pub fn describe(&self) -> String {
        match self {
            Layout::DinoSd => "a dino-sd checkpoint".into(),
            Layout::Runner => {
                "the DINO-SD authors' runner files (DINO_Encoder + DPT_decoder_ADJ)".into()
            }
            Layout::DepthAnything(k) => match k {
                DepthAnythingKind::V1 => "Depth Anything V1 (original checkpoint)".into(),
                DepthAnythingKind::V2 => "Depth Anything V2, relative (original checkpoint)".into(),
                DepthAnythingKind::V2Metric { max_depth } => {
                    format!("Depth Anything V2, metric to {max_depth} m (original checkpoint)")
                }
                DepthAnythingKind::Transformers => "Depth Anything (transformers folder)".into(),
            },
            Layout::Dinov2 => "a DINOv2 encoder".into(),
        }
    }
}

/// The Depth Anything version a published file name states (the keys of V1, V2 and V2 metric
/// are the same).
pub fn depth_anything_kind_from_name(name: &str) -> Option<DepthAnythingKind> {
    let n = name.to_ascii_lowercase();
    if n.contains("metric") && n.contains("v2") {
        let max_depth = match (n.contains("hypersim"), n.contains("vkitti")) {
            (true, false) => 20.0,
            (false, true) => 80.0,
            _ => return None,
        };
        return Some(DepthAnythingKind::V2Metric { max_depth });
    }
    if n.contains("depth_anything_v2") || n.contains("depth-anything-v2") {
        return Some(DepthAnythingKind::V2);
    }
    if n.contains("depth_anything") || n.contains("depth-anything") {
        return Some(DepthAnythingKind::V1);
    }
    None
}

/// The per-view metadata `dino-sd convert` writes for a Depth Anything model.
pub fn per_view_json(kind: &DepthAnythingKind) -> serde_json::Value {
    match kind {
        DepthAnythingKind::V1 => serde_json::json!({"kind": "v1"}),
        DepthAnythingKind::V2 | DepthAnythingKind::Transformers => {
            serde_json::json!({"kind": "v2"})
        }
        DepthAnythingKind::V2Metric { max_depth } => {
            serde_json::json!({"kind": "v2_metric", "max_depth": max_depth})
        }
    }
}

fn per_view_meta(text: &str) -> Option<DepthAnythingKind> {
    let v: serde_json::Value = serde_json::from_str(text).ok()?;
    match v.get("kind")?.as_str()? {
        "v1" => Some(DepthAnythingKind::V1),
        "v2" => Some(DepthAnythingKind::V2),
        "v2_metric" => Some(DepthAnythingKind::V2Metric {
            max_depth: v.get("max_depth")?.as_f64().filter(|m| *m > 0.0)? as f32,
        }),
        _ => None,
    }
}

/// Recognises the layout of `ws` (module docs).
pub fn recognise(ws: &WeightStore) -> Result<Layout> {
    if ws.metadata().contains_key(crate::checkpoint::META_KEY) {
        return Ok(Layout::DinoSd);
    }
    if let Some(text) = ws.metadata().get(crate::checkpoint::PER_VIEW_KEY) {
        return per_view_meta(text).map(Layout::DepthAnything).ok_or_else(|| Error::BadFile {
            path: ws.path().to_string(),
            message: format!(
                "bad {:?} metadata {text:?}: want {{\"kind\": \"v1\" | \"v2\" | \"v2_metric\", \"max_depth\": M}}",
                crate::checkpoint::PER_VIEW_KEY
            ),
        });
    }
    let stored = |p: &str| ws.keys().any(|k| ws.file_name(k).starts_with(p));
    let canonical = |p: &str| ws.keys().any(|k| k.starts_with(p));
    let names: Vec<String> = ws
        .files()
        .iter()
        .filter_map(|f| f.file_stem().map(|s| s.to_string_lossy().into_owned()))
        .collect();
    let runner_names = names.iter().any(|n| n == "depth");
    if canonical("mdpt.") || (runner_names && canonical("neck.")) {
        return Ok(Layout::Runner);
    }
    let has_encoder = canonical("backbone.") || canonical("embeddings.");
    if !has_encoder {
        return Err(Error::BadFile {
            path: ws.path().to_string(),
            message: "no DINOv2 encoder keys (pretrained.* / backbone.* / blocks.* / \
                      embeddings.*) and no dino_sd metadata: not a dino-sd checkpoint, nor a \
                      DINOv2, Depth Anything or DINO-SD authors' one. For the \
                      authors' runner files give the folder weights_N/ or both encoder.pth and \
                      depth.pth"
                .into(),
        });
    }
    if !canonical("neck.") {
        return Ok(Layout::Dinov2);
    }
    if stored("depth_head.") {
        let folder = ws
            .files()
            .first()
            .and_then(|f| f.parent())
            .and_then(Path::file_name)
            .map(|s| s.to_string_lossy().into_owned());
        let kind = names
            .iter()
            .chain(folder.iter())
            .find_map(|n| depth_anything_kind_from_name(n));
        return match kind {
            Some(k) => Ok(Layout::DepthAnything(k)),
            None => Err(Error::BadFile {
                path: ws.path().to_string(),
                message: "an original Depth Anything checkpoint, but V1, V2 and V2 metric share \
                          their keys and the file name does not say which: name it as published \
                          (depth_anything_vits14.pth for V1, depth_anything_v2_vits.pth for V2, \
                          depth_anything_v2_metric_vkitti_vits.pth or ..._hypersim_... for metric)"
                    .into(),
            }),
        };
    }
    Ok(Layout::DepthAnything(DepthAnythingKind::Transformers))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn depth_anything_versions_from_published_names() {
        use DepthAnythingKind::*;
        let k = depth_anything_kind_from_name;
        assert_eq!(k("depth_anything_vits14"), Some(V1));
        assert_eq!(k("depth_anything_v2_vitb"), Some(V2));
        assert_eq!(
            k("depth_anything_v2_metric_vkitti_vits"),
            Some(V2Metric { max_depth: 80.0 })
        );
        assert_eq!(
            k("depth_anything_v2_metric_hypersim_vitl"),
            Some(V2Metric { max_depth: 20.0 })
        );
        assert_eq!(k("model"), None);
    }
}
