//! `dino-sd demo`: the main job (see `crate::demo`).

use crate::demo::{run, DemoOptions};
use crate::Device;
use anyhow::Result;
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct DemoArgs {
    #[arg(long, default_value = "out/demo")]
    pub out: PathBuf,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Training steps: a fixed, deterministic run. Without it the demo measures its step time and
    /// takes as many steps (20 to 200) as fit in --train-budget seconds.
    #[arg(long)]
    pub steps: Option<u64>,
    /// Seconds of training when --steps is not given.
    #[arg(long, default_value_t = crate::demo::DEFAULT_TRAIN_BUDGET_S)]
    pub train_budget: f64,
    /// Synthetic samples (the last fifth is validation).
    #[arg(long, default_value_t = 10)]
    pub samples: usize,
    /// Synthetic image size WxH (multiples of 14).
    #[arg(long, default_value = "112x56")]
    pub size: String,
    /// Validation samples evaluated per condition.
    #[arg(long, default_value_t = 2)]
    pub eval_samples: usize,
    /// `tiny` or an encoder preset: vits14, vitb14, vitl14, vitg14 (with _reg).
    #[arg(long, default_value = "tiny")]
    pub preset: String,
    /// A DINOv2 or Depth Anything checkpoint to initialise from.
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// A SurroundDepth-layout dataset to use instead of synthetic data.
    #[arg(long)]
    pub data: Option<PathBuf>,
}

pub fn run_cli(a: DemoArgs) -> Result<()> {
    let size = super::eval::parse_size(&a.size)?;
    let opts = DemoOptions {
        out: a.out,
        seed: a.seed,
        samples: a.samples,
        size,
        steps: a.steps,
        train_budget_s: a.train_budget,
        preset: a.preset,
        weights: a.weights,
        data: a.data,
        eval_samples: a.eval_samples,
    };
    crate::demo::validate(&opts)?;
    let dev = Device::new()?;
    super::info::print_info(&dev);
    super::info::self_check(&dev)?;
    let s = run(&dev, &opts, &super::progress::Bars::default())?;
    let clean = |r: &crate::eval::protocol::SuiteReport| r.rows[0].metrics;
    let (u, t, p) = (
        clean(&s.untrained),
        clean(&s.trained),
        clean(&s.trained_pipeline),
    );
    println!("training: {}", s.steps.describe());
    println!(
        "training SILog {:.3} -> {:.3} over {} steps",
        s.losses.first().map_or(0.0, |l| l.1.silog),
        s.losses.last().map_or(0.0, |l| l.1.silog),
        s.losses.len()
    );
    println!(
        "clean AbsRel: untrained {:.3}, trained {:.3}, trained + pipeline {:.3}",
        u.abs_rel, t.abs_rel, p.abs_rel
    );
    println!(
        "mean AbsRel over the 18 corruptions (severity 3): untrained {:.3}, trained {:.3}, trained + pipeline {:.3}",
        mean_corrupt(&s.untrained),
        mean_corrupt(&s.trained),
        mean_corrupt(&s.trained_pipeline)
    );
    println!(
        "mRR: trained {:.1}%, trained + pipeline {:.1}%",
        100.0 * s.trained.mrr.unwrap_or(0.0),
        100.0 * s.trained_pipeline.mrr.unwrap_or(0.0)
    );
    println!(
        "time: {}",
        s.seconds
            .iter()
            .map(|(k, v)| format!("{k} {v:.0} s"))
            .collect::<Vec<_>>()
            .join(", ")
    );
    println!(
        "wrote {0}/report.html, {0}/report.md and {0}/model.safetensors",
        opts.out.display()
    );
    Ok(())
}

fn mean_corrupt(r: &crate::eval::protocol::SuiteReport) -> f64 {
    let rows: Vec<f64> = r.rows.iter().skip(1).map(|x| x.metrics.abs_rel).collect();
    rows.iter().sum::<f64>() / rows.len().max(1) as f64
}
