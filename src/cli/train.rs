//! `dino-sd train --config FILE [--resume CKPT]`: trains DINO-SD with a progress bar (loss terms,
//! samples/s, ETA), a JSONL metrics log and periodic atomic checkpoints.

use crate::config::DataSource;
use crate::data::dataset::SurroundDataset;
use crate::data::source::SurroundSource;
use crate::train::{build_model, TrainConfig, Trainer};
use crate::Device;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct TrainArgs {
    /// Training configuration (TOML or JSON).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Continue from a checkpoint written by a previous run (its config is used).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Print the resolved configuration (the recipe's settings under the file's own) as TOML and
    /// stop.
    #[arg(long)]
    pub print_config: bool,
    /// Under mpirun: stop the whole job when a rank waits longer than this for the others in an
    /// exchange (a rank died or hangs).
    #[arg(long, default_value_t = crate::dist::DEFAULT_TIMEOUT_S, value_name = "SECONDS")]
    pub collective_timeout: f64,
    /// The run's folder (checkpoint, log, model). Default: the config's `out`; when resuming, the
    /// checkpoint's own folder (never a path recorded inside it).
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Under mpirun: compare the ranks' weights every this many steps (0: never).
    #[arg(long, default_value_t = crate::train::DEFAULT_CHECK_EVERY, value_name = "STEPS")]
    pub check_every: u64,
}

/// The training samples: at the model input size, or at their stored size when the crop
/// augmentation cuts them first (it resizes its crop to the input size itself).
pub fn open_source(cfg: &TrainConfig) -> Result<SurroundDataset> {
    match &cfg.data {
        Some(DataSource::Dir { path, split, size }) => {
            let size = if cfg.augment_crop { None } else { *size };
            Ok(SurroundDataset::open(path, split, size)?)
        }
        None => bail!("the config has no [data] section; set data = {{ kind = \"dir\", path = \"...\" }} (dino-sd synth writes a dataset)"),
    }
}

pub fn run(args: TrainArgs) -> Result<()> {
    if args.print_config {
        let cfg = match (&args.config, &args.resume) {
            (Some(cfg), _) => TrainConfig::from_file(cfg)?,
            (None, Some(_)) => bail!("--print-config reads --config FILE"),
            (None, None) => bail!("give --config FILE (TOML or JSON) to print"),
        };
        print!("{}", toml::to_string_pretty(&cfg)?);
        return Ok(());
    }
    let dev = super::ranks::device(args.collective_timeout)?;
    if dev.collective().size() == 1 {
        stop_on_signals()?;
    }
    super::ranks::or_abort(&dev, || train(&dev, &args))
}

/// SIGINT and SIGTERM ask the run to stop after its step, save and say how to resume
/// (`train::STOP_SIGNAL`); a second one exits at once (130 / 143), leaving the last whole
/// checkpoint.
fn stop_on_signals() -> Result<()> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let seen = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    for sig in [SIGINT, SIGTERM] {
        signal_hook::flag::register_conditional_shutdown(sig, 128 + sig, seen.clone())?;
        signal_hook::flag::register(sig, seen.clone())?;
        // SAFETY: the action only stores into an atomic, which is async-signal-safe.
        unsafe {
            signal_hook::low_level::register(sig, move || crate::train::request_stop(sig))?;
        }
    }
    Ok(())
}

fn train(dev: &Device, args: &TrainArgs) -> Result<()> {
    let dev = dev.clone();
    let comm = dev.collective();
    let lead = comm.rank() == 0;
    let mut tr = match (&args.resume, &args.config) {
        (Some(ck), _) => {
            Trainer::resume(&dev, ck).with_context(|| format!("resuming from {}", ck.display()))?
        }
        (None, Some(cfg)) => {
            let cfg = TrainConfig::from_file(cfg)?;
            let model = build_model(&dev, &cfg)?;
            Trainer::new(&dev, cfg, model)?
        }
        (None, None) => bail!("give --config FILE (TOML or JSON) or --resume CHECKPOINT"),
    };
    let src = open_source(tr.config())?;
    if let Some(epochs) = tr.config().epochs {
        // An epoch is one pass over the samples, samples_per_step x grad_accum of them a step.
        let per_step = tr.config().samples_per_step * tr.config().grad_accum;
        tr.set_total_steps(epochs * src.len().div_ceil(per_step) as u64);
    }
    tr.set_check_every(args.check_every);
    let out = match (&args.out, &args.resume) {
        (Some(o), _) => o.clone(),
        (None, Some(ck)) => ck
            .parent()
            .filter(|p| !p.as_os_str().is_empty())
            .map_or_else(|| PathBuf::from("."), Path::to_path_buf),
        (None, None) => tr.config().out.clone(),
    };
    tr.set_out(&out);
    // Rank 0 alone writes into the output folder.
    let _lock = match lead {
        true => Some(crate::data::outdir::lock(&out, "train")?),
        false => None,
    };
    let ckpt = out.join("checkpoint.safetensors");
    if lead {
        let ranks = match comm.size() {
            1 => String::new(),
            n => format!(" over {n} ranks"),
        };
        println!(
            "training {} steps from step {} on {} samples{ranks}; checkpoints to {}",
            tr.config().steps,
            tr.steps_taken(),
            src.len(),
            ckpt.display()
        );
    }
    crate::train::run_steps(
        &mut tr,
        &src,
        &out.join("metrics.jsonl"),
        &ckpt,
        &super::progress::Bars::default(),
    )?;
    if !lead {
        return Ok(());
    }
    let model = out.join("model.safetensors");
    tr.save(&model)?;
    println!(
        "saved {} (step {}, {} skipped steps)",
        model.display(),
        tr.steps_taken(),
        tr.skipped().0
    );
    Ok(())
}
