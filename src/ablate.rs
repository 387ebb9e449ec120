//! The paper's Table 1 (the ablation) in one run: DINOv2 + DPT, then self-attention in the
//! decoder, then the test-time denoiser and the equaliser on their own and together, then the
//! adjacent-view attention of M-DPT with both. Three models are trained (attention none, self and
//! adjacent, each with the same config otherwise); the rows that differ only at test time reuse
//! one trained model. Each row is scored in relative depth (per-image median scaling, the
//! RoboDrive track-4 protocol) under the chosen conditions, with flip TTA as the authors' runner,
//! and the table gives the mean over the corrupted conditions (over the clean one when no
//! corruption is chosen), as the paper's Table 1 reports RoboDrive phase-2 AbsRel.

use crate::config::DataSource;
use crate::data::dataset::SurroundDataset;
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::error::{Error, Result};
use crate::eval::metrics::{DepthMetrics, EvalOptions};
use crate::eval::protocol::{run_suite, Condition, ProtocolOptions, SuiteRow};
use crate::infer::Predictor;
use crate::model::mdpt::AttentionMode;
use crate::progress::Progress;
use crate::train::{build_model, run_steps, TrainConfig, Trainer};
use crate::Device;
use serde::Serialize;
use std::path::{Path, PathBuf};

/// One row of Table 1.
#[derive(Clone, Copy, Debug)]
pub struct RowSpec {
    pub name: &'static str,
    pub attention: AttentionMode,
    pub denoise: bool,
    pub equalize: bool,
}

/// The paper's rows, in its order (SurroundDepth, its first row, is another network).
pub const ROWS: [RowSpec; 6] = [
    RowSpec {
        name: "DINOv2 + DPT",
        attention: AttentionMode::None,
        denoise: false,
        equalize: false,
    },
    RowSpec {
        name: "+ self-attention",
        attention: AttentionMode::SelfJoint,
        denoise: false,
        equalize: false,
    },
    RowSpec {
        name: "+ self-attention + denoise",
        attention: AttentionMode::SelfJoint,
        denoise: true,
        equalize: false,
    },
    RowSpec {
        name: "+ self-attention + equalise",
        attention: AttentionMode::SelfJoint,
        denoise: false,
        equalize: true,
    },
    RowSpec {
        name: "+ self-attention + both",
        attention: AttentionMode::SelfJoint,
        denoise: true,
        equalize: true,
    },
    RowSpec {
        name: "+ adjacent-view attention + both",
        attention: AttentionMode::Adjacent,
        denoise: true,
        equalize: true,
    },
];

/// The paper's Table 1 AbsRel per row (RoboDrive phase 2), for the report beside ours.
pub const PAPER_ABS_REL: [f64; 6] = [0.2654, 0.2162, 0.2074, 0.2078, 0.2052, 0.1870];

/// What one run needs.
pub struct AblateOptions {
    /// The training configuration shared by the three models (its `model.attention` is set per
    /// row; its `out` is ignored: each model trains under `out/<attention>/`).
    pub train: TrainConfig,
    /// Where the models, `ablation.json` and `ablation.md` go.
    pub out: PathBuf,
    /// The split scored (the training config's data directory).
    pub eval_split: String,
    /// The conditions besides clean (corruptions on the fly, or RoboDrive folders).
    pub conditions: Vec<Condition>,
    pub seed: u64,
}

/// One scored row.
#[derive(Clone, Debug, Serialize)]
pub struct AblationRow {
    pub name: String,
    pub attention: AttentionMode,
    pub pipeline: String,
    /// The mean of the relative-depth metrics over the corrupted conditions (clean alone when
    /// there are none).
    pub metrics: DepthMetrics,
    pub dee: f64,
    /// The clean condition's metrics.
    pub clean: DepthMetrics,
    /// Every condition's row.
    pub conditions: Vec<SuiteRow>,
    /// The trained model the row was scored with.
    pub model: PathBuf,
    /// The paper's AbsRel for this row.
    pub paper_abs_rel: f64,
}

fn attention_key(a: AttentionMode) -> &'static str {
    match a {
        AttentionMode::None => "none",
        AttentionMode::SelfJoint => "self",
        AttentionMode::Adjacent => "adjacent",
        AttentionMode::Reference => "reference",
    }
}

/// Trains the three models and scores the six rows; writes `ablation.json` and `ablation.md`
/// under `opts.out` and returns the rows.
pub fn run(
    dev: &Device,
    opts: &AblateOptions,
    progress: &dyn Progress,
) -> Result<Vec<AblationRow>> {
    let _lock = crate::data::outdir::lock(&opts.out, "ablate")?;
    let Some(DataSource::Dir { path, split, size }) = &opts.train.data else {
        return Err(Error::Config(
            "ablate needs a [data] section with kind = \"dir\" in the training config".into(),
        ));
    };
    // At the input size, or stored size when the crop augmentation cuts and resizes it.
    let train_set = match opts.train.augment_crop {
        true => SurroundDataset::open(path, split, None)?,
        false => SurroundDataset::open(path, split, *size)?,
    };
    let eval_set = SurroundDataset::open(path, &opts.eval_split, None)?;
    let mut models: Vec<(AttentionMode, PathBuf)> = Vec::new();
    let mut rows = Vec::new();
    for (spec, paper) in ROWS.iter().zip(PAPER_ABS_REL) {
        let model = match models.iter().find(|(a, _)| *a == spec.attention) {
            Some((_, p)) => p.clone(),
            None => {
                let p = train_one(dev, opts, spec.attention, &train_set, progress)?;
                models.push((spec.attention, p.clone()));
                p
            }
        };
        let pipeline = Pipeline {
            denoise: match spec.denoise {
                true => opts.train.recipe.pipeline().denoise,
                false => Denoise::None,
            },
            equalize: match spec.equalize {
                true => opts.train.recipe.pipeline().equalize,
                false => Equalize::None,
            },
        };
        let pred = Predictor::from_checkpoint(dev, &model)?
            .with_pipeline(pipeline)
            .with_flip_tta(true);
        rows.push(score(
            &pred, &eval_set, spec, paper, &model, opts, progress,
        )?);
    }
    write_tables(&opts.out, &rows)?;
    Ok(rows)
}

/// Trains the model of one attention mode under `out/<mode>/` and returns its checkpoint.
fn train_one(
    dev: &Device,
    opts: &AblateOptions,
    attention: AttentionMode,
    data: &SurroundDataset,
    progress: &dyn Progress,
) -> Result<PathBuf> {
    let dir = opts.out.join(attention_key(attention));
    std::fs::create_dir_all(&dir).map_err(|e| Error::BadFile {
        path: dir.display().to_string(),
        message: format!("cannot create: {e}"),
    })?;
    let mut cfg = opts.train.clone();
    cfg.model.attention = attention;
    cfg.out = dir.clone();
    let mut tr = Trainer::new(dev, cfg.clone(), build_model(dev, &cfg)?)?;
    let log = dir.join("metrics.jsonl");
    let _ = std::fs::remove_file(&log);
    run_steps(
        &mut tr,
        data,
        &log,
        &dir.join("checkpoint.safetensors"),
        progress,
    )?;
    let model = dir.join("model.safetensors");
    tr.save(&model)?;
    Ok(model)
}

fn score(
    pred: &Predictor,
    data: &SurroundDataset,
    spec: &RowSpec,
    paper: f64,
    model: &Path,
    opts: &AblateOptions,
    progress: &dyn Progress,
) -> Result<AblationRow> {
    let total = ((opts.conditions.len() + 1) * data.tokens.len()) as u64;
    progress.start(spec.name, total, 0);
    let popts = ProtocolOptions {
        metrics: EvalOptions::default(),
        focal_scale: None,
        seed: opts.seed,
    };
    let (_, report) = run_suite(pred, data, &opts.conditions, &popts, None, |l| {
        progress.step(l)
    })?;
    progress.finish();
    let clean = report.rows[0].relative;
    let corrupted: Vec<DepthMetrics> = report.rows[1..].iter().map(|r| r.relative).collect();
    let metrics = match corrupted.is_empty() {
        true => clean,
        false => DepthMetrics::mean(&corrupted),
    };
    Ok(AblationRow {
        name: spec.name.to_string(),
        attention: spec.attention,
        pipeline: crate::eval::protocol::pipeline_name(&pred.pipeline),
        dee: metrics.dee(),
        metrics,
        clean,
        conditions: report.rows,
        model: model.to_path_buf(),
        paper_abs_rel: paper,
    })
}

/// Table 1's layout in Markdown: the seven metrics of each row, and the paper's AbsRel.
pub fn markdown(rows: &[AblationRow]) -> String {
    let mut s = String::from(
        "| Method | Pipeline | AbsRel | SqRel | RMSE | RMSElog | a1 | a2 | a3 | paper AbsRel |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for r in rows {
        let m = &r.metrics;
        s.push_str(&format!(
            "| {} | {} | {} | {:.4} |\n",
            r.name,
            r.pipeline,
            m.table_cells(4),
            r.paper_abs_rel
        ));
    }
    s
}

fn write_tables(out: &Path, rows: &[AblationRow]) -> Result<()> {
    let conditions = rows
        .first()
        .map(|r| r.conditions.len().saturating_sub(1))
        .unwrap_or(0);
    let scope = match conditions {
        0 => "the clean condition".to_string(),
        n => format!("the mean over {n} corrupted conditions"),
    };
    let md = format!(
        "# Table 1 (ablation)\n\nRelative depth (per-image median scaling), flip TTA, {scope}. \
         The paper's column is RoboDrive phase 2 (its Table 1).\n\n{}",
        markdown(rows)
    );
    let json = serde_json::to_string_pretty(rows)
        .map_err(|e| Error::Eval(format!("cannot serialise the ablation: {e}")))?;
    crate::data::io::write_atomic(&out.join("ablation.json"), json.as_bytes())?;
    crate::data::io::write_atomic(&out.join("ablation.md"), md.as_bytes())
}
