//! The evaluation protocol (SurroundDepth `runner.py::val`, DINO-SD's test-time pipeline,
//! REFERENCE.md 3.3-5): for each sample of a split, optionally corrupt every view (RoboDepth kind
//! and severity, seeded per sample and view) or read a RoboDrive corruption folder, run the
//! test-time pipeline (denoise, equalise), predict with optional flip test-time augmentation
//! (PackNet `post_process_inv_depth` on the disparity), and score each view against its sparse
//! ground truth; metrics are averaged per camera, then over the six cameras.

use super::metrics::{evaluate, DepthMap, DepthMetrics, EvalOptions};
use crate::data::corrupt::{corrupt, Kind};
use crate::data::dataset::SurroundDataset;
use crate::data::preprocess::Pipeline;
use crate::data::sample::Camera;
use crate::error::{Error, Result};
use crate::model::dinosd::DinoSd;
use crate::tensor::{no_grad, Tensor};
use image::RgbImage;
use serde::Serialize;

/// What the views go through before the model.
#[derive(Clone, Debug)]
pub enum Condition {
    Clean,
    /// Corrupt on the fly.
    Corrupt(Kind, u8),
    /// Pre-corrupted images under `<root>/<name>/samples/CAM_*` (RoboDrive layout).
    Folder(String, std::path::PathBuf),
}

impl Condition {
    pub fn name(&self) -> String {
        match self {
            Condition::Clean => "clean".into(),
            Condition::Corrupt(k, _) => k.name().into(),
            Condition::Folder(n, _) => n.clone(),
        }
    }
    pub fn severity(&self) -> Option<u8> {
        match self {
            Condition::Corrupt(_, s) => Some(*s),
            _ => None,
        }
    }
}

#[derive(Clone, Copy, Debug)]
pub struct ProtocolOptions {
    pub metrics: EvalOptions,
    pub pipeline: Pipeline,
    pub flip_tta: bool,
    /// Scale depth by fx / focal_scale (DINO-SD `focal=True, focal_scale=500`).
    pub focal_scale: Option<f32>,
    pub seed: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ConditionResult {
    pub condition: String,
    pub severity: Option<u8>,
    pub pipeline: String,
    /// Mean over the six cameras of the per-camera means.
    pub metrics: DepthMetrics,
    pub dee: f64,
    pub per_camera: Vec<(String, DepthMetrics)>,
    pub images: usize,
    /// How the prediction met the ground truth (resolution handling), for the report.
    pub resolution_note: String,
}

/// Six views -> (6, 3, H, W) in [0, 1].
pub fn to_pixels(dev: &crate::device::Device, views: &[RgbImage]) -> Result<Tensor> {
    let (w, h) = views[0].dimensions();
    let mut data = Vec::with_capacity(views.len() * 3 * (w * h) as usize);
    for v in views {
        let raw = v.as_raw();
        for c in 0..3 {
            data.extend((0..(w * h) as usize).map(|i| raw[i * 3 + c] as f32 / 255.0));
        }
    }
    Tensor::from_slice(dev, &data, &[views.len(), 3, h as usize, w as usize])
}

/// PackNet `post_process_inv_depth`: blends a disparity row with its flipped twin, keeping each
/// side's un-flipped estimate near the image borders. `d` and `d_flip_back` are (H, W).
pub fn fuse_flip(d: &[f32], d_flip_back: &[f32], h: usize, w: usize) -> Vec<f32> {
    let mut out = vec![0f32; h * w];
    for x in 0..w {
        let xs = if w > 1 { x as f32 / (w - 1) as f32 } else { 0.0 };
        let mask = 1.0 - (20.0 * (xs - 0.05)).clamp(0.0, 1.0);
        let xh = if w > 1 { (w - 1 - x) as f32 / (w - 1) as f32 } else { 0.0 };
        let mask_hat = 1.0 - (20.0 * (xh - 0.05)).clamp(0.0, 1.0);
        for y in 0..h {
            let i = y * w + x;
            let mean = 0.5 * (d[i] + d_flip_back[i]);
            out[i] = mask_hat * d[i] + mask * d_flip_back[i] + (1.0 - mask - mask_hat) * mean;
        }
    }
    out
}

/// Depth (metres) of six views at the model input size: (H, W, six maps).
pub fn predict_depth(model: &DinoSd, views: &[RgbImage], flip_tta: bool) -> Result<(usize, usize, Vec<Vec<f32>>)> {
    let _g = no_grad();
    let dev = model.dpt.head.conv1.weight.device().clone();
    let (w, h) = (views[0].width() as usize, views[0].height() as usize);
    let px = to_pixels(&dev, views)?;
    let disp = if flip_tta {
        let both = Tensor::concat(&[px.clone(), px.flip(3)], 0);
        let d = model.forward(&both, false)?;
        let plain = d.slice(0, 0, 6).to_vec()?;
        let back = d.slice(0, 6, 12).flip(3).to_vec()?;
        let fused: Vec<f32> = (0..6).flat_map(|v| fuse_flip(&plain[v * h * w..(v + 1) * h * w], &back[v * h * w..(v + 1) * h * w], h, w)).collect();
        Tensor::from_slice(&dev, &fused, &[6, 1, h, w])?
    } else {
        model.forward(&px, false)?
    };
    let depth = model.depth(&disp).to_vec()?;
    Ok((h, w, depth.chunks(h * w).map(|c| c.to_vec()).collect()))
}

/// A per-view seed for the corruption streams.
fn view_seed(seed: u64, sample: usize, view: usize) -> u64 {
    seed.wrapping_mul(1_000_003).wrapping_add((sample * 6 + view) as u64) & 0xffff_ffff
}

/// The six input views of sample `i` under `cond` and the pipeline, at the model input size.
pub fn prepare_views(data: &SurroundDataset, i: usize, cond: &Condition, opts: &ProtocolOptions) -> Result<(crate::data::sample::SurroundSample, Vec<RgbImage>)> {
    let sample = match cond {
        Condition::Folder(_, root) => data.sample_from(i, root)?,
        _ => data.sample(i)?,
    };
    let mut views = Vec::with_capacity(6);
    for (v, view) in sample.views.iter().enumerate() {
        let img = match cond {
            Condition::Corrupt(kind, sev) => corrupt(&view.image, *kind, *sev, view_seed(opts.seed, i, v))?,
            _ => view.image.clone(),
        };
        views.push(data.to_input(&opts.pipeline.apply(&img)));
    }
    Ok((sample, views))
}

/// Evaluates `model` on every sample of `data` under `cond`.
pub fn evaluate_condition(model: &DinoSd, data: &SurroundDataset, cond: &Condition, opts: &ProtocolOptions, mut progress: impl FnMut()) -> Result<ConditionResult> {
    let mut per_cam: Vec<Vec<DepthMetrics>> = vec![Vec::new(); 6];
    let mut note = String::new();
    for i in 0..data.tokens.len() {
        let (sample, views) = prepare_views(data, i, cond, opts)?;
        let (h, w, depths) = predict_depth(model, &views, opts.flip_tta)?;
        for (v, view) in sample.views.iter().enumerate() {
            let mut m = opts.metrics;
            if let Some(fs) = opts.focal_scale {
                // fx of the stored image, as the authors scale by the camera's focal length.
                m.pred_scale = (view.intrinsics.x_axis.x as f32) / fs;
            }
            let gt = &view.depth;
            if note.is_empty() {
                note = if (gt.height, gt.width) == (h, w) {
                    format!("prediction and ground truth both {h}x{w}")
                } else {
                    format!("prediction {h}x{w} resized bilinearly (cv2.resize convention) to the ground truth's {}x{}", gt.height, gt.width)
                };
            }
            let e = evaluate(DepthMap { h, w, data: &depths[v] }, DepthMap { h: gt.height, w: gt.width, data: &gt.data }, &m)?;
            per_cam[v].push(e.metrics);
        }
        progress();
    }
    if per_cam[0].is_empty() {
        return Err(Error::Eval("the split has no samples".into()));
    }
    let cams: Vec<DepthMetrics> = per_cam.iter().map(|c| DepthMetrics::mean(c)).collect();
    let metrics = DepthMetrics::mean(&cams);
    Ok(ConditionResult {
        condition: cond.name(),
        severity: cond.severity(),
        pipeline: format!("{}+{}", opts.pipeline.denoise.name(), opts.pipeline.equalize.name()),
        dee: metrics.dee(),
        metrics,
        per_camera: Camera::RING.iter().zip(cams).map(|(c, m)| (c.name().to_string(), m)).collect(),
        images: per_cam.iter().map(Vec::len).sum(),
        resolution_note: note,
    })
}

/// The paper's Table 2 layout: one row per condition, the seven metrics (and DEE).
pub fn markdown_table(rows: &[ConditionResult]) -> String {
    let mut s = String::from("| Condition | Severity | Pipeline | AbsRel | SqRel | RMSE | RMSElog | a1 | a2 | a3 | DEE |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let m = &r.metrics;
        s.push_str(&format!(
            "| {} | {} | {} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} | {:.3} |\n",
            r.condition,
            r.severity.map_or("-".into(), |v| v.to_string()),
            r.pipeline,
            m.abs_rel,
            m.sq_rel,
            m.rmse,
            m.rmse_log,
            m.a1,
            m.a2,
            m.a3,
            r.dee
        ));
    }
    s
}
