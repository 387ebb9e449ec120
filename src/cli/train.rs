//! `dino-sd train --config FILE [--resume CKPT]`: trains DINO-SD with a progress bar (loss terms,
//! samples/s, ETA), a JSONL metrics log and periodic atomic checkpoints.

use anyhow::{bail, Context, Result};
use dino_sd::data::dataset::SurroundDataset;
use dino_sd::train::config::DataSource;
use dino_sd::train::source::SurroundSource;
use dino_sd::train::{build_model, StepOutcome, TrainConfig, Trainer};
use dino_sd::Device;
use std::io::Write;
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Training configuration (TOML or JSON).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue from a checkpoint written by a previous run (its config is used).
    #[arg(long)]
    pub resume: Option<PathBuf>,
}

pub fn open_source(cfg: &TrainConfig) -> Result<SurroundDataset> {
    match &cfg.data {
        Some(DataSource::Dir { path, split, size }) => Ok(SurroundDataset::open(path, split, *size)?),
        None => bail!("the config has no [data] section; set data = {{ kind = \"dir\", path = \"...\" }} (dino-sd synth writes a dataset)"),
    }
}

/// Runs `steps` steps of `tr` with a progress bar; logs JSONL to `log` and checkpoints to `ckpt`.
pub fn run_steps(tr: &mut Trainer, src: &dyn SurroundSource, log: &Path, ckpt: &Path, quiet: bool) -> Result<Vec<f32>> {
    let total = tr.cfg.steps;
    let bar = if quiet { indicatif::ProgressBar::hidden() } else { indicatif::ProgressBar::new(total) };
    bar.set_style(indicatif::ProgressStyle::with_template("{spinner} train [{bar:30}] {pos}/{len} {msg} ETA {eta}").unwrap().progress_chars("=> "));
    bar.set_position(tr.step);
    let mut log_file = std::fs::OpenOptions::new().create(true).append(true).open(log).with_context(|| format!("{}: cannot open the metrics log", log.display()))?;
    let mut losses = Vec::new();
    let per_step = (tr.cfg.samples_per_step * tr.cfg.grad_accum) as f64;
    while tr.step < total {
        let t0 = std::time::Instant::now();
        let step = tr.step;
        let lrs = tr.lrs(step);
        let outcome = tr.step(src)?;
        let sps = per_step / t0.elapsed().as_secs_f64();
        let line = match outcome {
            StepOutcome::Applied(l) => {
                losses.push(l.silog);
                bar.set_message(format!("loss {:.4} silog {:.4} smooth {:.4} jsd {:.4} | {sps:.2} samples/s", l.total, l.silog, l.smooth, l.jsd));
                serde_json::json!({"step": step, "loss": l.total, "silog": l.silog, "smooth": l.smooth, "jsd": l.jsd, "lr_encoder": lrs[0], "lr_decoder": lrs[1], "samples_per_s": sps})
            }
            StepOutcome::Skipped => serde_json::json!({"step": step, "skipped": true, "skipped_total": tr.skipped_total}),
        };
        writeln!(log_file, "{line}")?;
        bar.inc(1);
        if tr.cfg.checkpoint_every > 0 && tr.step % tr.cfg.checkpoint_every == 0 {
            tr.save(ckpt)?;
        }
    }
    bar.finish_and_clear();
    Ok(losses)
}

pub fn run(args: TrainArgs) -> Result<()> {
    let dev = Device::new()?;
    let mut tr = match (&args.resume, &args.config) {
        (Some(ck), _) => Trainer::resume(&dev, ck).with_context(|| format!("resuming from {}", ck.display()))?,
        (None, Some(cfg)) => {
            let cfg = TrainConfig::from_file(cfg)?;
            let model = build_model(&dev, &cfg)?;
            Trainer::new(&dev, cfg, model)?
        }
        (None, None) => bail!("give --config FILE (TOML or JSON) or --resume CHECKPOINT"),
    };
    let src = open_source(&tr.cfg)?;
    let out = tr.cfg.out.clone();
    std::fs::create_dir_all(&out).with_context(|| format!("{}: cannot create the output directory", out.display()))?;
    let ckpt = out.join("checkpoint.safetensors");
    println!("training {} steps from step {} on {} samples; checkpoints to {}", tr.cfg.steps, tr.step, src.len(), ckpt.display());
    run_steps(&mut tr, &src, &out.join("metrics.jsonl"), &ckpt, false)?;
    let model = out.join("model.safetensors");
    tr.save(&model)?;
    println!("saved {} (step {}, {} skipped steps)", model.display(), tr.step, tr.skipped_total);
    Ok(())
}
