//! Depth metrics as SurroundDepth evaluates them (`runner.py::val` L333-420 and
//! `utils.py::compute_errors`, the Monodepth2 formulas), plus RoboDepth's DEE, mCE and mRR.
//!
//! Per image ([`evaluate`]), in the order of `runner.py`:
//! 1. the prediction (depth, h x w) is resized to the ground truth's H x W when they differ, with
//!    `cv2.resize(pred, (W, H))` = bilinear `INTER_LINEAR`, half-pixel centres, edge clamp
//!    ([`resize_bilinear`], the convention of SurroundDepth runner.py "Eval uses cv2.resize");
//! 2. it is multiplied by `pred_scale` (SurroundDepth's `fx / focal_scale` when `--focal`; 1 otherwise);
//! 3. only pixels with `min < gt < max` count;
//! 4. scale-ambiguous: `ratio = median(gt) / median(pred)` over those pixels, `pred *= ratio`;
//! 5. pred is clamped to [min, max] (both protocols);
//! 6. `abs_rel = mean(|gt - pred| / gt)`, `sq_rel = mean((gt - pred)^2 / gt)`,
//!    `rmse = sqrt(mean((gt - pred)^2))`, `rmse_log = sqrt(mean((ln gt - ln pred)^2))`,
//!    `a_k = mean(max(gt / pred, pred / gt) < 1.25^k)`.
//!
//! Averaging is the caller's: SurroundDepth averages per image within a camera, then over the six
//! cameras ([`DepthMetrics::mean`]). Per-pixel arithmetic is float32 as NumPy does it on the
//! float32 arrays; sums are in f64 (NumPy sums pairwise in float32; they agree to ~1e-6 relative).

use crate::data::preprocess::sigma::median;
use crate::data::sample::DepthMap;
use crate::error::{Error, Result};
use serde::Serialize;

/// nuScenes depth range of SurroundDepth `configs/nusc.txt` (`min_depth 0.1`, `max_depth 80`).
pub const NUSC_MIN_DEPTH: f32 = 0.1;
pub const NUSC_MAX_DEPTH: f32 = 80.0;
/// The delta-accuracy base of Monodepth2 `compute_errors`.
pub const DELTA: f64 = 1.25;

/// The seven SurroundDepth metrics of one image (or a mean of several).
#[derive(Clone, Copy, Debug, Default, PartialEq, Serialize, serde::Deserialize)]
pub struct DepthMetrics {
    pub abs_rel: f64,
    pub sq_rel: f64,
    pub rmse: f64,
    pub rmse_log: f64,
    pub a1: f64,
    pub a2: f64,
    pub a3: f64,
}

impl DepthMetrics {
    /// The seven metrics as Markdown table cells, "AbsRel | SqRel | RMSE | RMSElog | a1 | a2 |
    /// a3", with `digits` decimals (RMSE, in metres, with 3).
    pub fn table_cells(&self, digits: usize) -> String {
        let cells: Vec<String> = self
            .fields()
            .iter()
            .enumerate()
            .map(|(i, v)| match i {
                2 => format!("{v:.3}"),
                _ => format!("{v:.digits$}"),
            })
            .collect();
        cells.join(" | ")
    }

    /// RoboDepth's main indicator `DEE_2 = (abs_rel - a1 + 1) / 2` (RoboDepth README, "Metrics").
    pub fn dee(&self) -> f64 {
        dee(self.abs_rel, self.a1)
    }

    /// The seven metrics in table order (AbsRel, SqRel, RMSE, RMSElog, a1, a2, a3).
    pub fn fields(&self) -> [f64; 7] {
        [
            self.abs_rel,
            self.sq_rel,
            self.rmse,
            self.rmse_log,
            self.a1,
            self.a2,
            self.a3,
        ]
    }

    /// The inverse of [`DepthMetrics::fields`].
    pub fn from_fields(f: [f64; 7]) -> DepthMetrics {
        let [abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3] = f;
        DepthMetrics {
            abs_rel,
            sq_rel,
            rmse,
            rmse_log,
            a1,
            a2,
            a3,
        }
    }

    /// The field-wise mean (SurroundDepth averages per camera, then over cameras).
    pub fn mean(all: &[DepthMetrics]) -> DepthMetrics {
        assert!(!all.is_empty(), "mean of no metrics");
        let n = all.len() as f64;
        let sum = |f: fn(&DepthMetrics) -> f64| all.iter().map(f).sum::<f64>() / n;
        DepthMetrics {
            abs_rel: sum(|m| m.abs_rel),
            sq_rel: sum(|m| m.sq_rel),
            rmse: sum(|m| m.rmse),
            rmse_log: sum(|m| m.rmse_log),
            a1: sum(|m| m.a1),
            a2: sum(|m| m.a2),
            a3: sum(|m| m.a3),
        }
    }
}

/// `DEE_2 = (abs_rel - delta_1 + 1) / 2`.
pub fn dee(abs_rel: f64, a1: f64) -> f64 {
    (abs_rel - a1 + 1.0) / 2.0
}

/// Monodepth2 / SurroundDepth `compute_errors(gt, pred)` over already masked, clamped pairs.
/// Per-pixel terms are float32 like NumPy's on the float32 arrays (this decides ties such as
/// a clamped 20 against a ground truth of 16, exactly 1.25); the means accumulate in f64.
pub fn compute_errors(gt: &[f32], pred: &[f32]) -> DepthMetrics {
    assert!(
        !gt.is_empty() && gt.len() == pred.len(),
        "compute_errors of {} gt and {} pred values",
        gt.len(),
        pred.len()
    );
    const D1: f32 = DELTA as f32;
    let n = gt.len() as f64;
    let mut m = DepthMetrics::default();
    let (mut se, mut sle) = (0.0, 0.0);
    for (&g, &p) in gt.iter().zip(pred) {
        let thresh = (g / p).max(p / g);
        m.a1 += (thresh < D1) as u8 as f64;
        m.a2 += (thresh < D1 * D1) as u8 as f64;
        m.a3 += (thresh < D1 * D1 * D1) as u8 as f64;
        let diff = g - p;
        se += (diff * diff) as f64;
        sle += ((g.ln() - p.ln()) as f64).powi(2);
        m.abs_rel += (diff.abs() / g) as f64;
        m.sq_rel += (diff * diff / g) as f64;
    }
    DepthMetrics {
        abs_rel: m.abs_rel / n,
        sq_rel: m.sq_rel / n,
        rmse: (se / n).sqrt(),
        rmse_log: (sle / n).sqrt(),
        a1: m.a1 / n,
        a2: m.a2 / n,
        a3: m.a3 / n,
    }
}

/// The protocol's settings.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EvalOptions {
    pub min_depth: f32,
    pub max_depth: f32,
    /// Relative depth, the RoboDrive track-4 protocol (per-image median ratio, the default);
    /// false = scale-aware (metric depth as predicted).
    pub median_scaling: bool,
    /// Factor applied to the resized prediction before masking (`fx / focal_scale`), 1 for none.
    pub pred_scale: f32,
}

impl Default for EvalOptions {
    fn default() -> Self {
        EvalOptions {
            min_depth: NUSC_MIN_DEPTH,
            max_depth: NUSC_MAX_DEPTH,
            median_scaling: true,
            pred_scale: 1.0,
        }
    }
}

/// The metrics of one image and what went into them.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Evaluation {
    pub metrics: DepthMetrics,
    /// `median(gt) / median(pred)` when median scaling was on.
    pub ratio: Option<f64>,
    /// Ground-truth pixels inside (min, max).
    pub valid: usize,
}

/// Evaluates one prediction against one ground-truth map with the SurroundDepth protocol.
pub fn evaluate(pred: &DepthMap, gt: &DepthMap, opts: &EvalOptions) -> Result<Evaluation> {
    check_map("prediction", pred)?;
    check_map("ground truth", gt)?;
    if !(opts.min_depth > 0.0 && opts.min_depth < opts.max_depth) {
        return Err(Error::Eval(format!(
            "depth range ({}, {}) must satisfy 0 < min < max",
            opts.min_depth, opts.max_depth
        )));
    }
    let resized;
    let pred_full = if (pred.height, pred.width) == (gt.height, gt.width) {
        &pred.data
    } else {
        resized = resize_bilinear(&pred.data, (pred.height, pred.width), (gt.height, gt.width));
        &resized
    };
    let (lo, hi) = (opts.min_depth, opts.max_depth);
    let (g, mut p): (Vec<f32>, Vec<f32>) = gt
        .data
        .iter()
        .zip(pred_full)
        .filter(|(&g, _)| g > lo && g < hi)
        .map(|(&g, &p)| (g, p * opts.pred_scale))
        .unzip();
    if g.is_empty() {
        return Err(Error::Eval(format!("no ground-truth pixel lies in ({lo}, {hi}); is this a depth map in metres, with 0 for no data?")));
    }
    if let Some(bad) = p.iter().find(|v| !v.is_finite()) {
        return Err(Error::Eval(format!(
            "the prediction holds a non-finite depth ({bad}) on a valid pixel"
        )));
    }
    let ratio = if opts.median_scaling {
        Some(median_ratio(&g, &p)?)
    } else {
        None
    };
    for v in p.iter_mut() {
        *v = (*v * ratio.unwrap_or(1.0)).clamp(lo, hi);
    }
    Ok(Evaluation {
        metrics: compute_errors(&g, &p),
        ratio: ratio.map(f64::from),
        valid: g.len(),
    })
}

fn check_map(what: &str, m: &DepthMap) -> Result<()> {
    if m.height == 0 || m.width == 0 || m.data.len() != m.height * m.width {
        return Err(Error::Eval(format!(
            "{what}: {} values do not make a non-empty {}x{} map",
            m.data.len(),
            m.height,
            m.width
        )));
    }
    Ok(())
}

/// `np.median(gt) / np.median(pred)` over the valid pixels, in float32 like NumPy's.
fn median_ratio(gt: &[f32], pred: &[f32]) -> Result<f32> {
    let med = |v: &[f32]| median(&mut v.iter().map(|&x| x as f64).collect::<Vec<_>>()) as f32;
    let mp = med(pred);
    if !(mp > 0.0) {
        return Err(Error::Eval(format!(
            "median predicted depth is {mp}; median scaling needs positive depths"
        )));
    }
    Ok(med(gt) / mp)
}

/// One axis of OpenCV `INTER_LINEAR` (`resize.cpp`, generic path): for each destination index,
/// the left source index and the right weight, from `fx = (dx + 0.5) * scale - 0.5` in float32,
/// clamped to the edges (weight 0 at both ends).
fn linear_taps(src: usize, dst: usize) -> Vec<(usize, usize, f32)> {
    let scale = src as f64 / dst as f64;
    (0..dst)
        .map(|dx| {
            let fx = ((dx as f64 + 0.5) * scale - 0.5) as f32;
            let sx = fx.floor();
            let (mut i, mut f) = (sx as isize, fx - sx);
            if i < 0 {
                (i, f) = (0, 0.0);
            }
            if i >= src as isize - 1 {
                (i, f) = (src as isize - 1, 0.0);
            }
            let i = i as usize;
            (i, (i + 1).min(src - 1), f)
        })
        .collect()
}

/// `cv2.resize(src, (dw, dh), interpolation=INTER_LINEAR)` of a float32 map: horizontal then
/// vertical interpolation with float32 weights.
pub fn resize_bilinear(
    src: &[f32],
    (sh, sw): (usize, usize),
    (dh, dw): (usize, usize),
) -> Vec<f32> {
    assert_eq!(
        src.len(),
        sh * sw,
        "resize of {} values as {sh}x{sw}",
        src.len()
    );
    let (xs, ys) = (linear_taps(sw, dw), linear_taps(sh, dh));
    let row = |r: usize| -> Vec<f32> {
        xs.iter()
            .map(|&(a, b, f)| src[r * sw + a] * (1.0 - f) + src[r * sw + b] * f)
            .collect()
    };
    let mut out = Vec::with_capacity(dh * dw);
    for &(a, b, f) in &ys {
        let (ra, rb) = (row(a), row(b));
        out.extend(ra.iter().zip(&rb).map(|(x, y)| x * (1.0 - f) + y * f));
    }
    out
}

/// RoboDepth corruption error of one corruption: `sum_l DEE(model, l) / sum_l DEE(baseline, l)`
/// over the severity levels l (RoboDepth paper §4; Robo3D `docs/GET_STARTED.md` states the same
/// form for its metric).
pub fn corruption_error(model_dee: &[f64], baseline_dee: &[f64]) -> f64 {
    assert!(
        !model_dee.is_empty() && model_dee.len() == baseline_dee.len(),
        "CE of {} model and {} baseline levels",
        model_dee.len(),
        baseline_dee.len()
    );
    model_dee.iter().sum::<f64>() / baseline_dee.iter().sum::<f64>()
}

/// RoboDepth resilience rate of one corruption: `sum_l (1 - DEE(l)) / (L * (1 - DEE(clean)))`.
pub fn resilience_rate(model_dee: &[f64], clean_dee: f64) -> f64 {
    assert!(!model_dee.is_empty(), "RR of no severity levels");
    model_dee.iter().map(|d| 1.0 - d).sum::<f64>() / (model_dee.len() as f64 * (1.0 - clean_dee))
}

/// mCE: the mean corruption error over corruptions; each item is (model DEEs, baseline DEEs)
/// per severity. A fraction: multiply by 100 for RoboDepth's percentages.
pub fn mce(per_corruption: &[(Vec<f64>, Vec<f64>)]) -> f64 {
    assert!(!per_corruption.is_empty(), "mCE of no corruptions");
    per_corruption
        .iter()
        .map(|(m, b)| corruption_error(m, b))
        .sum::<f64>()
        / per_corruption.len() as f64
}

/// mRR: the mean resilience rate over corruptions (model DEEs per severity, each corruption).
pub fn mrr(per_corruption: &[Vec<f64>], clean_dee: f64) -> f64 {
    assert!(!per_corruption.is_empty(), "mRR of no corruptions");
    per_corruption
        .iter()
        .map(|m| resilience_rate(m, clean_dee))
        .sum::<f64>()
        / per_corruption.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn robodepth_kitti_c_mrr_of_monodepth2() {
        // RoboDepth README, KITTI-C table: MonoDepth2 R18 clean DEE 0.119, the 18 corruption DEEs
        // (means over the 5 severities), mRR 84.46 %.
        let dees = [
            0.130, 0.280, 0.155, 0.277, 0.511, 0.187, 0.244, 0.242, 0.216, 0.201, 0.129, 0.193,
            0.384, 0.389, 0.340, 0.388, 0.145, 0.196,
        ];
        let per: Vec<Vec<f64>> = dees.iter().map(|&d| vec![d]).collect();
        assert!((mrr(&per, 0.119) * 100.0 - 84.46).abs() < 0.01);
        // The baseline's own mCE is 100 %.
        let pairs: Vec<(Vec<f64>, Vec<f64>)> = per.iter().map(|d| (d.clone(), d.clone())).collect();
        assert!((mce(&pairs) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn perfect_prediction() {
        let gt = [0.0, 5.0, 10.0, 90.0];
        let e = evaluate(
            &DepthMap {
                width: 2,
                height: 2,
                data: gt.to_vec(),
            },
            &DepthMap {
                width: 2,
                height: 2,
                data: gt.to_vec(),
            },
            &EvalOptions {
                median_scaling: true,
                ..Default::default()
            },
        )
        .unwrap();
        assert_eq!(e.valid, 2);
        assert_eq!(e.ratio, Some(1.0));
        assert_eq!(
            (e.metrics.abs_rel, e.metrics.a1, e.metrics.dee()),
            (0.0, 1.0, 0.0)
        );
    }

    #[test]
    fn identity_resize_and_edges() {
        let src = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(resize_bilinear(&src, (2, 2), (2, 2)), src);
        // Upsampling 1x2 -> 1x4: half-pixel centres 0.25 -> clamp, 0.75 -> ... as cv2 gives.
        assert_eq!(
            resize_bilinear(&[0.0, 4.0], (1, 2), (1, 4)),
            [0.0, 1.0, 3.0, 4.0]
        );
    }
}
