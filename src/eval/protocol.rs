//! The evaluation protocol (SurroundDepth `runner.py::val`, DINO-SD's test-time pipeline,
//! DINO-SD corruption_dataset.py and denoise.py; RoboDepth and the RoboDrive toolkit): for each sample of a split, optionally corrupt every view (RoboDepth kind
//! and severity, seeded per sample and view) or read a RoboDrive corruption folder, run the
//! test-time pipeline (denoise, equalise), predict with optional flip test-time augmentation
//! (PackNet `post_process_inv_depth` on the disparity) through the [`Predictor`], and score each
//! view against its sparse ground truth; metrics are averaged per camera, then over the six cameras.

use super::metrics::{evaluate, DepthMetrics, EvalOptions};
use crate::data::corrupt::{corrupt, Kind};
use crate::data::dataset::SurroundDataset;
use crate::data::preprocess::Pipeline;
use crate::data::sample::{Camera, SurroundSample};
use crate::error::{Error, Result};
use crate::infer::Predictor;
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

/// The protocol's settings; the test-time pipeline and flip TTA are the predictor's.
#[derive(Clone, Copy, Debug)]
pub struct ProtocolOptions {
    pub metrics: EvalOptions,
    /// Scale depth by fx / focal_scale (DINO-SD `focal=True, focal_scale=500`).
    pub focal_scale: Option<f32>,
    pub seed: u64,
}

#[derive(Clone, Debug, Serialize)]
pub struct ConditionResult {
    pub condition: String,
    pub severity: Option<u8>,
    pub pipeline: String,
    /// Which protocol `metrics` follows: "relative" (per-image median scaling) or "scale-aware".
    pub protocol: String,
    /// Mean over the six cameras of the per-camera means, in the chosen protocol.
    pub metrics: DepthMetrics,
    pub dee: f64,
    /// The same predictions scored with both protocols.
    pub relative: DepthMetrics,
    pub scale_aware: DepthMetrics,
    pub per_camera: Vec<(String, DepthMetrics)>,
    pub images: usize,
    /// How the prediction met the ground truth (resolution handling), for the report.
    pub resolution_note: String,
}

/// A per-view seed for the corruption streams.
fn view_seed(seed: u64, sample: usize, view: usize) -> u64 {
    seed.wrapping_mul(1_000_003)
        .wrapping_add((sample * 6 + view) as u64)
        & 0xffff_ffff
}

/// Sample `i` and its six views under `cond`, at their stored resolution.
pub fn prepare_views(
    data: &SurroundDataset,
    i: usize,
    cond: &Condition,
    opts: &ProtocolOptions,
) -> Result<(SurroundSample, Vec<RgbImage>)> {
    let sample = match cond {
        Condition::Folder(_, root) => data.sample_from(i, root)?,
        _ => data.sample(i)?,
    };
    let mut views = Vec::with_capacity(6);
    for (v, view) in sample.views.iter().enumerate() {
        let img = match cond {
            Condition::Corrupt(kind, sev) => {
                corrupt(&view.image, *kind, *sev, view_seed(opts.seed, i, v))?
            }
            _ => view.image.clone(),
        };
        views.push(img);
    }
    Ok((sample, views))
}

/// The factor `fx / F` of the authors' focal scaling, with fx the focal length at the network
/// input: the stored image's `fx` times the input width over the width of the region shown to the
/// model (`region_width` pixels resized to `input_width`).
pub fn focal_factor(fx: f64, region_width: u32, input_width: usize, focal_scale: f32) -> f32 {
    (fx * input_width as f64 / region_width as f64 / focal_scale as f64) as f32
}

/// "relative" or "scale-aware".
fn protocol_name(m: &EvalOptions) -> &'static str {
    match m.median_scaling {
        true => "relative",
        false => "scale-aware",
    }
}

/// Evaluates `pred` on every sample of `data` under `cond`, scoring each prediction with both
/// protocols (`opts.metrics.median_scaling` picks the one reported as `metrics`).
pub fn evaluate_condition(
    pred: &Predictor,
    data: &SurroundDataset,
    cond: &Condition,
    opts: &ProtocolOptions,
    mut progress: impl FnMut(),
) -> Result<ConditionResult> {
    // Per camera, per protocol (0: the chosen one, 1: the other).
    let mut per_cam: Vec<[Vec<DepthMetrics>; 2]> = vec![Default::default(); 6];
    let mut note = String::new();
    // In a data-parallel group each rank scores every size-th sample and the sums are reduced.
    let comm = pred.device.collective();
    for i in crate::dist::rank_share(data.tokens.len(), comm.rank(), comm.size()) {
        let (sample, views) = prepare_views(data, i, cond, opts)?;
        let depths = pred.predict(&views)?;
        let (w, h) = (depths[0].width, depths[0].height);
        let ((_, input_w), region) = pred.plan(views[0].width(), views[0].height())?;
        for (v, view) in sample.views.iter().enumerate() {
            let mut m = opts.metrics;
            if let Some(fs) = opts.focal_scale {
                // The authors scale by fx of the network input (the camera's fx resized with it).
                m.pred_scale =
                    focal_factor(view.intrinsics.x_axis.x as f64, region.width, input_w, fs);
            }
            let gt = &view.depth;
            if note.is_empty() {
                note = if (gt.height, gt.width) == (h, w) {
                    format!("prediction and ground truth both {h}x{w}")
                } else {
                    format!("prediction {h}x{w} resized bilinearly (cv2.resize convention) to the ground truth's {}x{}", gt.height, gt.width)
                };
            }
            let other = EvalOptions {
                median_scaling: !m.median_scaling,
                ..m
            };
            for (k, o) in [m, other].iter().enumerate() {
                let e = evaluate(&depths[v], gt, o)?;
                per_cam[v][k].push(e.metrics);
            }
        }
        progress();
    }
    // Per camera and protocol: the image count and the seven metric sums, summed over the ranks.
    let mut sums = Vec::with_capacity(6 * 2 * 8);
    for ms in per_cam.iter().flat_map(|c| c.iter()) {
        sums.push(ms.len() as f64);
        sums.extend((0..7).map(|f| ms.iter().map(|m| m.fields()[f]).sum::<f64>()));
    }
    comm.all_reduce_sum_f64(&format!("the metrics of {}", cond.name()), &mut sums)?;
    let count = |c: usize| sums[c * 16];
    if count(0) == 0.0 {
        return Err(Error::Eval("the split has no samples".into()));
    }
    let mean = |c: usize, k: usize| {
        let at = (c * 2 + k) * 8;
        let n = sums[at];
        DepthMetrics::from_fields(std::array::from_fn(|f| sums[at + 1 + f] / n))
    };
    let cams = |k: usize| -> Vec<DepthMetrics> { (0..6).map(|c| mean(c, k)).collect() };
    let (chosen, other) = (cams(0), cams(1));
    let metrics = DepthMetrics::mean(&chosen);
    let alternate = DepthMetrics::mean(&other);
    let (relative, scale_aware) = match opts.metrics.median_scaling {
        true => (metrics, alternate),
        false => (alternate, metrics),
    };
    Ok(ConditionResult {
        condition: cond.name(),
        severity: cond.severity(),
        pipeline: pipeline_name(&pred.pipeline),
        protocol: protocol_name(&opts.metrics).into(),
        dee: metrics.dee(),
        metrics,
        relative,
        scale_aware,
        per_camera: Camera::RING
            .iter()
            .zip(chosen)
            .map(|(c, m)| (c.name().to_string(), m))
            .collect(),
        images: (0..6).map(|c| count(c) as usize).sum(),
        resolution_note: note,
    })
}

/// "none+none", "nlm+cv2", ...
pub fn pipeline_name(p: &Pipeline) -> String {
    format!("{}+{}", p.denoise.name(), p.equalize.name())
}

/// The paper's Table 2 layout: one row per condition, the seven metrics (and DEE).
pub fn markdown_table(rows: &[SuiteRow]) -> String {
    let mut s = String::from("| Condition | Severity | Pipeline | AbsRel | SqRel | RMSE | RMSElog | a1 | a2 | a3 | DEE |\n|---|---|---|---|---|---|---|---|---|---|---|\n");
    for r in rows {
        let m = &r.metrics;
        s.push_str(&format!(
            "| {} | {} | {} | {} | {:.3} |\n",
            r.condition,
            r.severity.map_or("-".into(), |v| v.to_string()),
            r.pipeline,
            m.table_cells(3),
            r.dee
        ));
    }
    s
}

/// A whole evaluation: every condition's row and the robustness summaries.
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct SuiteReport {
    pub rows: Vec<SuiteRow>,
    /// RoboDepth mRR against this run's clean DEE (a fraction), when corruptions were run.
    pub mrr: Option<f64>,
    /// RoboDepth mCE against a baseline run's DEEs (a fraction), when one was given.
    pub mce: Option<f64>,
    pub resolution_note: String,
}

/// One row of a [`SuiteReport`] (a serialisable [`ConditionResult`] summary).
#[derive(Clone, Debug, Serialize, serde::Deserialize)]
pub struct SuiteRow {
    pub condition: String,
    pub severity: Option<u8>,
    pub pipeline: String,
    /// The protocol of `metrics` and `dee` ("relative" or "scale-aware").
    #[serde(default)]
    pub protocol: String,
    pub metrics: DepthMetrics,
    pub dee: f64,
    /// Both protocols' metrics of the same predictions.
    #[serde(default)]
    pub relative: DepthMetrics,
    #[serde(default)]
    pub scale_aware: DepthMetrics,
}

impl From<&ConditionResult> for SuiteRow {
    fn from(r: &ConditionResult) -> Self {
        SuiteRow {
            condition: r.condition.clone(),
            severity: r.severity,
            pipeline: r.pipeline.clone(),
            protocol: r.protocol.clone(),
            metrics: r.metrics,
            dee: r.dee,
            relative: r.relative,
            scale_aware: r.scale_aware,
        }
    }
}

/// DEE per severity of each corruption (clean excluded), in first-seen order.
fn dee_by_corruption(rows: &[SuiteRow]) -> Vec<(String, Vec<(Option<u8>, f64)>)> {
    let mut out: Vec<(String, Vec<(Option<u8>, f64)>)> = Vec::new();
    for r in rows.iter().filter(|r| r.condition != "clean") {
        match out.iter_mut().find(|(n, _)| *n == r.condition) {
            Some((_, v)) => v.push((r.severity, r.dee)),
            None => out.push((r.condition.clone(), vec![(r.severity, r.dee)])),
        }
    }
    out
}

/// Runs the clean condition and then `conditions`, and summarises them.
pub fn run_suite(
    pred: &Predictor,
    data: &SurroundDataset,
    conditions: &[Condition],
    opts: &ProtocolOptions,
    baseline: Option<&SuiteReport>,
    mut progress: impl FnMut(&str),
) -> Result<(Vec<ConditionResult>, SuiteReport)> {
    let mut results = Vec::new();
    for cond in std::iter::once(&Condition::Clean).chain(conditions) {
        let label = match cond.severity() {
            Some(s) => format!("{} s{s}", cond.name()),
            None => cond.name(),
        };
        results.push(evaluate_condition(pred, data, cond, opts, || {
            progress(&label)
        })?);
    }
    let rows: Vec<SuiteRow> = results.iter().map(SuiteRow::from).collect();
    let clean_dee = rows[0].dee;
    let per = dee_by_corruption(&rows);
    let mrr = (!per.is_empty()).then(|| {
        super::metrics::mrr(
            &per.iter()
                .map(|(_, v)| v.iter().map(|x| x.1).collect())
                .collect::<Vec<_>>(),
            clean_dee,
        )
    });
    let mce = match baseline {
        Some(b) => {
            let base = dee_by_corruption(&b.rows);
            let mut pairs = Vec::new();
            for (name, levels) in &per {
                let Some((_, bl)) = base.iter().find(|(n, _)| n == name) else {
                    return Err(Error::Eval(format!(
                        "the baseline run has no {name} rows; run it with the same corruptions"
                    )));
                };
                let mut m = Vec::new();
                let mut bv = Vec::new();
                for (sev, d) in levels {
                    let Some((_, bd)) = bl.iter().find(|(s, _)| s == sev) else {
                        return Err(Error::Eval(format!(
                            "the baseline run has no {name} at severity {sev:?}"
                        )));
                    };
                    m.push(*d);
                    bv.push(*bd);
                }
                pairs.push((m, bv));
            }
            (!pairs.is_empty()).then(|| super::metrics::mce(&pairs))
        }
        None => None,
    };
    let resolution_note = results[0].resolution_note.clone();
    Ok((
        results,
        SuiteReport {
            rows,
            mrr,
            mce,
            resolution_note,
        },
    ))
}

/// The conditions of an evaluation besides clean: the corruption folders of a RoboDrive root
/// (`<root>/<corruption>/samples/CAM_*`) when one is given, else `corruptions` x `severities` on
/// the fly (`parse_conditions`).
pub fn conditions(
    robodrive: Option<&std::path::Path>,
    corruptions: &str,
    severities: &[u8],
) -> Result<Vec<Condition>> {
    match robodrive {
        Some(root) => Ok(crate::data::nuscenes::robodrive_corruptions(root)?
            .into_iter()
            .map(|n| Condition::Folder(n.clone(), root.join(n)))
            .collect()),
        None => parse_conditions(corruptions, severities),
    }
}

/// `--corruptions all|none|a,b,c` x `--severity 1,3,5` -> conditions.
pub fn parse_conditions(corruptions: &str, severities: &[u8]) -> Result<Vec<Condition>> {
    let kinds: Vec<Kind> = match corruptions {
        "none" | "" => vec![],
        "all" => Kind::ALL.to_vec(),
        list => list
            .split(',')
            .map(|n| Kind::from_name(n.trim()))
            .collect::<Result<_>>()?,
    };
    for &s in severities {
        crate::data::corrupt::check_severity(s)?;
    }
    Ok(kinds
        .iter()
        .flat_map(|&k| severities.iter().map(move |&s| Condition::Corrupt(k, s)))
        .collect())
}

#[cfg(test)]
mod tests {
    use super::focal_factor;

    /// nuScenes CAM_FRONT (fx 1266.417 at 1600 wide) resized whole to the 532-wide network input:
    /// fx there is 1266.417 * 532 / 1600 = 421.0837, over F = 500 that is 0.842167; a centre crop
    /// 1064 wide resized to 532 halves fx instead.
    #[test]
    fn focal_scale_uses_fx_at_the_network_input() {
        let f = focal_factor(1266.417, 1600, 532, 500.0);
        assert!((f - 0.842_167_3).abs() < 1e-6, "{f}");
        let f = focal_factor(1266.417, 1064, 532, 500.0);
        assert!((f - 1.266_417).abs() < 1e-6, "{f}");
        // The stored image's own fx would have given 2.53: about 3x the network's.
        assert!(
            (1266.417 / 500.0 / focal_factor(1266.417, 1600, 532, 500.0) - 3.0075).abs() < 1e-3
        );
    }
}
