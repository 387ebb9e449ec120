//! `dino-sd synth --out DIR --samples N --seed S [--size WxH]`: the synthetic surround data set.

use crate::data::synth::{write_dataset, SynthConfig, WriteOptions};
use anyhow::{bail, Context, Result};

#[derive(clap::Args)]
pub struct SynthArgs {
    /// Data root to write (SurroundDepth nuScenes layout plus v1.0-synth/ tables).
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Number of samples (six views each).
    #[arg(long, default_value_t = 10)]
    pub samples: usize,
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Image size WxH.
    #[arg(long, default_value = "532x294")]
    pub size: String,
    /// LiDAR azimuth step in degrees.
    #[arg(long, default_value_t = 0.2)]
    pub azimuth_step: f64,
    /// Skip depth/ and depth_dense/ (images, clouds and tables only, e.g. for a small fixture).
    #[arg(long)]
    pub no_depth: bool,
}

/// "532x294" -> (532, 294).
pub fn parse_size(s: &str) -> Result<(u32, u32)> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--size {s:?}: expected WxH, e.g. 532x294"))?;
    let (w, h): (u32, u32) = (w.trim().parse()?, h.trim().parse()?);
    if w < 8 || h < 8 {
        bail!("--size {s}: both sides must be at least 8 pixels");
    }
    super::eval::check_size_limit(&format!("--size {s}"), w, h)?;
    Ok((w, h))
}

pub fn run(args: SynthArgs) -> Result<()> {
    let (width, height) = parse_size(&args.size)?;
    if !(args.azimuth_step > 0.0 && args.azimuth_step <= 10.0) {
        bail!(
            "--azimuth-step {}: must be in (0, 10] degrees",
            args.azimuth_step
        );
    }
    let cfg = SynthConfig {
        width,
        height,
        azimuth_step_deg: args.azimuth_step,
        ..SynthConfig::new(args.seed)
    };
    let opts = WriteOptions {
        depth: !args.no_depth,
        ..WriteOptions::default()
    };
    let start = std::time::Instant::now();
    let tokens = write_dataset(&cfg, &args.out, args.samples, opts)?;
    let secs = start.elapsed().as_secs_f64();
    println!(
        "{{\"out\":{:?},\"samples\":{},\"size\":[{width},{height}],\"seconds\":{secs:.3}}}",
        args.out.display().to_string(),
        tokens.len()
    );
    Ok(())
}
