//! The main job: synthesise a small surround dataset, train a small DINO-SD (paper recipe), evaluate
//! the untrained and the trained model on clean data and the 18 RoboDepth corruptions (severity 3)
//! with and without the test-time pipeline, and write `report.html` / `report.md` and the trained
//! checkpoint `model.safetensors` (which `infer`, `eval` and `train --resume` accept).
//! Deterministic under a seed; every file is written atomically.

use crate::config::DataSource;
use crate::data::corrupt::{corrupt, Kind};
use crate::data::dataset::SurroundDataset;
use crate::data::preprocess::Pipeline;
use crate::data::synth::{write_dataset, SynthConfig, WriteOptions};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::eval::metrics::EvalOptions;
use crate::eval::protocol::{
    parse_conditions, pipeline_name, run_suite, Condition, ProtocolOptions, SuiteReport,
};
use crate::eval::report::{error_map, Grid, Report};
use crate::infer::{InputSize, Predictor};
use crate::model::dinosd::DinoSdConfig;
use crate::progress::Progress;
use crate::train::{build_model, run_steps, Recipe, StepLoss, TrainConfig, Trainer};
use crate::viz::chart::Series;
use crate::viz::{auto_range, colorize};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(Clone, Debug)]
pub struct DemoOptions {
    pub out: PathBuf,
    pub seed: u64,
    /// Synthetic samples to write (the last fifth is the validation split).
    pub samples: usize,
    /// Synthetic image size (width, height), multiples of 14.
    pub size: (u32, u32),
    /// Training steps: a fixed, deterministic run. `None` sizes the run to `train_budget_s`.
    pub steps: Option<u64>,
    /// Seconds of training when `steps` is `None`: the step time is measured on a throwaway copy
    /// of the model first, and the run takes as many steps as fit (between `BUDGET_STEPS`).
    pub train_budget_s: f64,
    /// `tiny` or an encoder preset (vits14, vitb14, ...).
    pub preset: String,
    /// A DINOv2 or Depth Anything checkpoint to start from.
    pub weights: Option<PathBuf>,
    /// An existing SurroundDepth-layout dataset instead of synthetic data.
    pub data: Option<PathBuf>,
    /// Validation samples evaluated (at most the split's size).
    pub eval_samples: usize,
}

impl Default for DemoOptions {
    fn default() -> Self {
        DemoOptions {
            out: PathBuf::from("out/demo"),
            seed: 0,
            samples: 10,
            size: (112, 56),
            steps: None,
            train_budget_s: DEFAULT_TRAIN_BUDGET_S,
            preset: "tiny".into(),
            weights: None,
            data: None,
            eval_samples: 2,
        }
    }
}

/// The training budget of a default demo: with data, evaluation (about 25 s) and report it keeps
/// the whole run within 10 minutes on a 2-core machine of the slow kind (README), where 200 steps
/// take about 380 s.
pub const DEFAULT_TRAIN_BUDGET_S: f64 = 400.0;

/// The fewest and the most steps a budget-sized run takes (the default demo's 200 at most).
pub const BUDGET_STEPS: (u64, u64) = (20, 200);

/// How the number of training steps was chosen.
#[derive(Clone, Copy, Debug)]
pub enum StepsChosen {
    /// Given with `--steps`.
    Fixed(u64),
    /// Sized to a budget from a measured step time.
    Budget {
        steps: u64,
        budget_s: f64,
        step_s: f64,
    },
}

impl StepsChosen {
    /// As many steps of `step_s` seconds as fit in `budget_s`, within `BUDGET_STEPS`.
    pub fn from_budget(budget_s: f64, step_s: f64) -> StepsChosen {
        let fit = (budget_s / step_s.max(1e-9)).floor() as u64;
        StepsChosen::Budget {
            steps: fit.clamp(BUDGET_STEPS.0, BUDGET_STEPS.1),
            budget_s,
            step_s,
        }
    }

    pub fn steps(&self) -> u64 {
        match *self {
            StepsChosen::Fixed(n) | StepsChosen::Budget { steps: n, .. } => n,
        }
    }

    /// One line for the output and the report.
    pub fn describe(&self) -> String {
        match *self {
            StepsChosen::Fixed(n) => format!("{n} steps (--steps)"),
            StepsChosen::Budget {
                steps,
                budget_s,
                step_s,
            } => format!(
                "{steps} steps, sized to a {budget_s:.0} s training budget from a measured {step_s:.2} s per step \
                 (between {} and {}; --steps N gives a fixed run)",
                BUDGET_STEPS.0, BUDGET_STEPS.1
            ),
        }
    }
}

/// What the demo measured.
pub struct DemoSummary {
    pub steps: StepsChosen,
    pub untrained: SuiteReport,
    pub trained: SuiteReport,
    pub trained_pipeline: SuiteReport,
    /// The loss terms of each applied training step, with its step number.
    pub losses: Vec<(u64, StepLoss)>,
    pub seconds: Vec<(String, f64)>,
}

/// The loss terms over the steps, for the report's chart.
fn loss_series(losses: &[(u64, StepLoss)]) -> Vec<Series> {
    let term = |name: &str, dashed: bool, f: fn(&StepLoss) -> f32| Series {
        name: name.to_string(),
        points: losses
            .iter()
            .map(|(s, l)| (*s as f64, f(l) as f64))
            .collect(),
        dashed,
    };
    vec![
        term("SILog", false, |l| l.silog),
        term("edge-aware smoothness", false, |l| l.smooth),
        term("AugMix consistency (JSD)", false, |l| l.jsd),
        term("total (weighted sum)", true, |l| l.total),
    ]
}

fn model_config(preset: &str) -> Result<DinoSdConfig> {
    Ok(match preset {
        "tiny" => DinoSdConfig::tiny(),
        p => {
            crate::model::config::Dinov2Config::by_name(p)?;
            DinoSdConfig {
                encoder: p.into(),
                ..DinoSdConfig::default()
            }
        }
    })
}

fn train_config(o: &DemoOptions, data: &Path, steps: u64) -> Result<TrainConfig> {
    // From scratch the tiny model needs far larger steps than the paper's fine-tuning rates.
    let (lr_enc, lr_dec) = if o.weights.is_some() {
        (5e-6, None)
    } else {
        (1e-3, Some(3e-3))
    };
    Ok(TrainConfig {
        data: Some(DataSource::Dir {
            path: data.to_path_buf(),
            split: "train".into(),
            size: None,
        }),
        model: model_config(&o.preset)?,
        init: o.weights.clone(),
        recipe: Recipe::Paper,
        steps,
        checkpoint_every: 0,
        out: o.out.clone(),
        lr_encoder: lr_enc,
        lr_decoder: lr_dec,
        restart_steps: Some(steps),
        seed: o.seed,
        ..TrainConfig::default()
    })
}

/// The paper's test-time pipeline: Donoho wavelet denoising (VisuShrink) then per-channel equalisation.
pub fn paper_pipeline() -> Pipeline {
    Recipe::Paper.pipeline()
}

/// Checks what the demo needs before any long work starts.
pub fn validate(o: &DemoOptions) -> Result<()> {
    if o.size.0 % 14 != 0 || o.size.1 % 14 != 0 || o.size.0 < 56 || o.size.1 < 42 {
        return Err(Error::Config(format!(
            "size {}x{}: both sides must be multiples of 14, at least 56x42",
            o.size.0, o.size.1
        )));
    }
    if o.samples < 2 || o.steps == Some(0) {
        return Err(Error::Config(
            "the demo needs at least 2 samples and 1 step".into(),
        ));
    }
    if o.steps.is_none() && !(o.train_budget_s > 0.0 && o.train_budget_s.is_finite()) {
        return Err(Error::Config(format!(
            "training budget {} s: give a positive number of seconds, or --steps N",
            o.train_budget_s
        )));
    }
    model_config(&o.preset)?.validate()?;
    if let Some(w) = &o.weights {
        // A path, or a hub repo id in the local cache (downloaded where allowed).
        crate::weights::hub::locate(w)?;
    }
    std::fs::create_dir_all(&o.out).map_err(|e| Error::BadFile {
        path: o.out.display().to_string(),
        message: format!("cannot create the output directory: {e}"),
    })?;
    let probe = o.out.join(".write-test");
    std::fs::write(&probe, b"").map_err(|e| Error::BadFile {
        path: o.out.display().to_string(),
        message: format!("not writable: {e}"),
    })?;
    let _ = std::fs::remove_file(probe);
    Ok(())
}

fn suite(
    pred: &Predictor,
    data: &SurroundDataset,
    conds: &[Condition],
    o: &DemoOptions,
    what: &str,
    progress: &dyn Progress,
) -> Result<SuiteReport> {
    let total = ((conds.len() + 1) * data.tokens.len()) as u64;
    progress.start(what, total, 0);
    let opts = ProtocolOptions {
        metrics: EvalOptions::default(),
        focal_scale: None,
        seed: o.seed,
    };
    let (_, rep) = run_suite(pred, data, conds, &opts, None, |l| progress.step(l))?;
    progress.finish();
    Ok(rep)
}

/// Depth rows of one sample for the report grid.
fn sample_grid(
    title: &str,
    views: &[image::RgbImage],
    gt: &[crate::data::sample::DepthMap],
    preds: &[(&str, &Predictor)],
) -> Result<Grid> {
    let mut rows = vec![("input views".to_string(), views.to_vec())];
    let (lo, hi) = auto_range(gt);
    for (name, p) in preds {
        let depth = p.predict(views)?;
        rows.push((
            format!("{name}: depth (turbo, near red)"),
            depth.iter().map(|d| colorize(d, lo, hi)).collect(),
        ));
        rows.push((
            format!("{name}: |error| / gt (0 to 50%, black = no ground truth)"),
            depth
                .iter()
                .zip(gt)
                .map(|(d, g)| error_map(&d.data, &g.data, g.width, g.height, 0.5))
                .collect(),
        ));
    }
    Ok(Grid {
        title: title.into(),
        rows,
    })
}

/// Seconds per training step of `cfg` on a throwaway model: one step to compile the pipelines,
/// then the mean of two.
fn measure_step(dev: &Device, cfg: &TrainConfig, src: &SurroundDataset) -> Result<f64> {
    let mut tr = Trainer::new(dev, cfg.clone(), build_model(dev, cfg)?)?;
    tr.step(src)?;
    let t = Instant::now();
    tr.step(src)?;
    tr.step(src)?;
    Ok(t.elapsed().as_secs_f64() / 2.0)
}

pub fn run(dev: &Device, o: &DemoOptions, progress: &dyn Progress) -> Result<DemoSummary> {
    validate(o)?;
    // One demo per output directory at a time (a second one stops here with an error).
    let _lock = crate::data::outdir::lock(&o.out, "demo")?;
    let mut seconds = Vec::new();
    let t = Instant::now();
    let data_dir = prepare_data(o, progress)?;
    seconds.push(("data".to_string(), t.elapsed().as_secs_f64()));
    let train_set = SurroundDataset::open(&data_dir, "train", None)?;
    let mut val = SurroundDataset::open(&data_dir, "val", None)?;
    val.tokens.truncate(o.eval_samples.max(1));
    let steps = choose_steps(dev, o, &data_dir, &train_set, progress)?;
    let cfg = train_config(o, &data_dir, steps.steps())?;
    let conds = parse_conditions("all", &[3])?;
    let input = InputSize::fixed(o.size.1 as usize, o.size.0 as usize)?;

    let t = Instant::now();
    let untrained = Predictor::new(dev, build_model(dev, &cfg)?).with_input(input);
    let untrained_rep = suite(&untrained, &val, &conds, o, "eval untrained", progress)?;
    seconds.push(("eval untrained".to_string(), t.elapsed().as_secs_f64()));

    let t = Instant::now();
    let (model_path, losses) = train(dev, o, &cfg, &train_set, progress)?;
    seconds.push(("train".to_string(), t.elapsed().as_secs_f64()));

    let t = Instant::now();
    let trained = Predictor::from_checkpoint(dev, &model_path)?.with_input(input);
    let trained_rep = suite(&trained, &val, &conds, o, "eval trained", progress)?;
    let with_pipe = Predictor::from_checkpoint(dev, &model_path)?
        .with_input(input)
        .with_pipeline(paper_pipeline());
    let what = "eval trained + pipeline";
    let pipe_rep = suite(&with_pipe, &val, &conds, o, what, progress)?;
    seconds.push(("eval trained".to_string(), t.elapsed().as_secs_f64()));

    let t = Instant::now();
    let grids = sample_grids(o, &val, [&untrained, &trained, &with_pipe])?;
    let pipe = pipeline_name(&paper_pipeline());
    let facts = RunFacts {
        data_dir: &data_dir,
        train_samples: train_set.tokens.len(),
        val_samples: val.tokens.len(),
        cfg: &cfg,
        steps: &steps,
        model_path: &model_path,
    };
    let report = Report {
        title: "DINO-SD demo".into(),
        summary: summary_lines(dev, o, &facts, &pipe, &seconds),
        grids,
        loss_terms: &loss_series(&losses),
        tables: vec![
            ("Trained, no test-time pipeline".into(), &trained_rep),
            (format!("Trained, test-time pipeline {pipe}"), &pipe_rep),
            ("Untrained".into(), &untrained_rep),
        ],
        comparison: vec![
            ("untrained", &untrained_rep),
            ("trained", &trained_rep),
            ("trained+pipeline", &pipe_rep),
        ],
    };
    report.write(&o.out)?;
    seconds.push(("report".to_string(), t.elapsed().as_secs_f64()));
    Ok(DemoSummary {
        steps,
        untrained: untrained_rep,
        trained: trained_rep,
        trained_pipeline: pipe_rep,
        losses,
        seconds,
    })
}

/// The dataset to train and evaluate on: the one given, or a synthetic one written under `out`.
fn prepare_data(o: &DemoOptions, progress: &dyn Progress) -> Result<PathBuf> {
    if let Some(d) = &o.data {
        return Ok(d.clone());
    }
    let dir = o.out.join("data");
    let label = format!(
        "synthesising {} surround samples at {}x{}",
        o.samples, o.size.0, o.size.1
    );
    progress.start(&label, 0, 0);
    let mut sc = SynthConfig::new(o.seed);
    (sc.width, sc.height) = o.size;
    write_dataset(&sc, &dir, o.samples, WriteOptions::default())?;
    progress.finish();
    Ok(dir)
}

/// The training run's length: `--steps`, or as many steps as fit the budget at a measured step
/// time.
fn choose_steps(
    dev: &Device,
    o: &DemoOptions,
    data_dir: &Path,
    train_set: &SurroundDataset,
    progress: &dyn Progress,
) -> Result<StepsChosen> {
    if let Some(n) = o.steps {
        return Ok(StepsChosen::Fixed(n));
    }
    progress.start("measuring the training step time", 0, 0);
    let probe = train_config(o, data_dir, 3)?;
    let step_s = measure_step(dev, &probe, train_set)?;
    progress.finish();
    Ok(StepsChosen::from_budget(o.train_budget_s, step_s))
}

/// Trains the demo model and saves it: its path and the loss terms of every step.
fn train(
    dev: &Device,
    o: &DemoOptions,
    cfg: &TrainConfig,
    train_set: &SurroundDataset,
    progress: &dyn Progress,
) -> Result<(PathBuf, Vec<(u64, StepLoss)>)> {
    let mut tr = Trainer::new(dev, cfg.clone(), build_model(dev, cfg)?)?;
    let log = o.out.join("metrics.jsonl");
    let _ = std::fs::remove_file(&log);
    let ckpt = o.out.join("checkpoint.safetensors");
    let losses = run_steps(&mut tr, train_set, &log, &ckpt, progress)?;
    let model_path = o.out.join("model.safetensors");
    tr.save(&model_path)?;
    Ok((model_path, losses))
}

/// The report's sample grids: the first two validation samples clean (trained beside untrained)
/// and the first under fog (trained with and without the pipeline).
fn sample_grids(
    o: &DemoOptions,
    val: &SurroundDataset,
    [untrained, trained, with_pipe]: [&Predictor; 3],
) -> Result<Vec<Grid>> {
    let mut grids = Vec::new();
    for i in 0..val.tokens.len().min(2) {
        let s = val.sample(i)?;
        let views: Vec<image::RgbImage> = s.views.iter().map(|v| v.image.clone()).collect();
        let gt: Vec<crate::data::sample::DepthMap> = s
            .views
            .iter()
            .map(|v| v.dense_depth.clone().unwrap_or_else(|| v.depth.clone()))
            .collect();
        grids.push(sample_grid(
            &format!("validation sample {} (clean)", s.token),
            &views,
            &gt,
            &[("trained", trained), ("untrained", untrained)],
        )?);
        if i == 0 {
            let fog: Vec<image::RgbImage> = views
                .iter()
                .enumerate()
                .map(|(v, img)| corrupt(img, Kind::Fog, 3, o.seed + v as u64))
                .collect::<Result<_>>()?;
            grids.push(sample_grid(
                &format!("validation sample {} under fog (severity 3)", s.token),
                &fog,
                &gt,
                &[("trained", trained), ("trained + pipeline", with_pipe)],
            )?);
        }
    }
    Ok(grids)
}

/// What the report's summary says about a run.
struct RunFacts<'a> {
    data_dir: &'a Path,
    train_samples: usize,
    val_samples: usize,
    cfg: &'a TrainConfig,
    steps: &'a StepsChosen,
    model_path: &'a Path,
}

/// The report's summary table: adapter, data, model, training, pipeline, checkpoint, time.
fn summary_lines(
    dev: &Device,
    o: &DemoOptions,
    f: &RunFacts,
    pipe: &str,
    seconds: &[(String, f64)],
) -> Vec<(String, String)> {
    let m = &f.cfg.model;
    let time = seconds
        .iter()
        .map(|(k, v)| format!("{k} {v:.0} s"))
        .collect::<Vec<_>>()
        .join(", ");
    [
        (
            "adapter",
            format!("{} ({:?})", dev.info().name, dev.info().backend),
        ),
        (
            "data",
            format!(
                "{} ({} train, {} val samples evaluated, 6 views of {}x{})",
                f.data_dir.display(),
                f.train_samples,
                f.val_samples,
                o.size.0,
                o.size.1
            ),
        ),
        (
            "model",
            format!(
                "DINO-SD, encoder {}, attention {:?} on levels {:?}",
                m.encoder, m.attention, m.attention_levels
            ),
        ),
        (
            "training",
            format!(
                "{}, paper recipe (SILog 0.85 + 1e-3 smoothness + 1e-2 AugMix JSD), seed {}",
                f.steps.describe(),
                o.seed
            ),
        ),
        ("test-time pipeline", pipe.to_string()),
        ("checkpoint", f.model_path.display().to_string()),
        ("time", time),
    ]
    .into_iter()
    .map(|(k, v)| (k.to_string(), v))
    .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Without --steps the run is sized to the budget from the measured step time, within 20-200
    /// steps, and says so.
    #[test]
    fn budget_sizes_the_training_run() {
        assert_eq!(StepsChosen::from_budget(240.0, 1.5).steps(), 160);
        assert_eq!(StepsChosen::from_budget(240.0, 0.1).steps(), BUDGET_STEPS.1);
        assert_eq!(
            StepsChosen::from_budget(240.0, 60.0).steps(),
            BUDGET_STEPS.0
        );
        let d = StepsChosen::from_budget(240.0, 1.5).describe();
        assert!(
            d.starts_with("160 steps, sized to a 240 s training budget from a measured 1.50 s"),
            "{d}"
        );
        assert_eq!(StepsChosen::Fixed(7).describe(), "7 steps (--steps)");
        let bad = DemoOptions {
            train_budget_s: 0.0,
            ..DemoOptions::default()
        };
        let e = validate(&bad).unwrap_err().to_string();
        assert!(e.contains("training budget"), "{e}");
    }
}
