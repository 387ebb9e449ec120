//! `dino-sd preprocess` (denoise, then equalise, one image) and `dino-sd estimate-sigma`.

use crate::data::io::{read_rgb, save_image};
use crate::data::preprocess::sigma::estimate_sigma_rgb;
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use anyhow::{bail, Result};
use std::path::{Path, PathBuf};

#[derive(clap::Args)]
pub struct PreprocessArgs {
    /// none | wavelet-bayes | wavelet-visu | wavelet-visu-gated | nlm (the gated ones denoise only
    /// when the mean sigma > 0.01, as DINO-SD's code does).
    #[arg(long, default_value = "none")]
    pub denoise: String,
    /// none | cv2 (cv2.equalizeHist per channel, DINO-SD's) | pil (PIL.ImageOps.equalize).
    #[arg(long, default_value = "none")]
    pub equalize: String,
    /// Input image (PNG or JPEG).
    pub input: PathBuf,
    /// Output image; the format follows the extension (.png, .jpg). Written atomically.
    pub output: PathBuf,
}

#[derive(clap::Args)]
pub struct SigmaArgs {
    /// Input image (PNG or JPEG).
    pub input: PathBuf,
}

/// Refuses an output path whose format or directory would only fail after the work.
fn check_output(path: &Path) -> Result<()> {
    match image::ImageFormat::from_path(path) {
        Ok(image::ImageFormat::Png | image::ImageFormat::Jpeg) => {}
        _ => bail!(
            "{}: the output must end in .png, .jpg or .jpeg",
            path.display()
        ),
    }
    let dir = path
        .parent()
        .filter(|d| !d.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !dir.is_dir() {
        bail!(
            "{}: the output directory {} does not exist",
            path.display(),
            dir.display()
        );
    }
    Ok(())
}

pub fn run(args: PreprocessArgs) -> Result<()> {
    let pipeline = Pipeline {
        denoise: Denoise::from_name(&args.denoise)?,
        equalize: Equalize::from_name(&args.equalize)?,
    };
    check_output(&args.output)?;
    let img = read_rgb(&args.input)?;
    let t0 = std::time::Instant::now();
    let out = pipeline.apply(&img);
    let seconds = t0.elapsed().as_secs_f64();
    save_image(&args.output, &image::DynamicImage::ImageRgb8(out))?;
    let line = serde_json::json!({
        "output": args.output.display().to_string(),
        "denoise": pipeline.denoise.name(),
        "equalize": pipeline.equalize.name(),
        "size": [img.height(), img.width()],
        "seconds": seconds,
    });
    println!("{line}");
    Ok(())
}

pub fn run_sigma(args: SigmaArgs) -> Result<()> {
    let sigma = estimate_sigma_rgb(&read_rgb(&args.input)?);
    let mean = sigma.iter().sum::<f64>() / 3.0;
    println!("{}", serde_json::json!({ "sigma": sigma, "mean": mean }));
    Ok(())
}
