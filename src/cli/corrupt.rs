//! `dino-sd corrupt --kind K --severity S [--seed N] IN OUT`: one RoboDepth corruption of one image.

use crate::data::{corrupt, io};
use anyhow::{bail, Context, Result};
use std::path::PathBuf;

#[derive(clap::Args)]
pub struct CorruptArgs {
    /// One of the 18 RoboDepth names (brightness, dark, fog, frost, snow, contrast, defocus_blur,
    /// glass_blur, motion_blur, zoom_blur, elastic_transform, color_quant, gaussian_noise,
    /// impulse_noise, shot_noise, iso_noise, pixelate, jpeg_compression).
    #[arg(long)]
    pub kind: String,
    /// 1 (mildest) to 5 (strongest).
    #[arg(long)]
    pub severity: u8,
    /// Seed of the NumPy-compatible stream (as `np.random.seed(N)`; RoboDepth uses 42).
    #[arg(long, default_value_t = 42)]
    pub seed: u64,
    /// Input image (PNG or JPEG).
    pub input: PathBuf,
    /// Output image; the format follows the extension (.png, .jpg). Written atomically.
    pub output: PathBuf,
}

pub fn run(args: CorruptArgs) -> Result<()> {
    let kind = corrupt::Kind::from_name(&args.kind)?;
    corrupt::check_severity(args.severity)?;
    let parent = args
        .output
        .parent()
        .filter(|p| !p.as_os_str().is_empty())
        .unwrap_or(std::path::Path::new("."));
    if !parent.is_dir() {
        bail!(
            "{}: the output directory does not exist; create it first",
            parent.display()
        );
    }
    image::ImageFormat::from_path(&args.output).with_context(|| {
        format!(
            "{}: unknown output format; use a .png or .jpg name",
            args.output.display()
        )
    })?;
    let img = io::read_rgb(&args.input)?;
    // Fog's plasma fractal is a square of the next power of two of the longer side: bounded here,
    // before it is allocated.
    let side = img.width().max(img.height());
    if side > super::eval::MAX_SIDE {
        bail!(
            "{}: {}x{} pixels; the corruptions take images up to {} pixels on a side (fog \
             builds a map of the longer side squared): resize it first",
            args.input.display(),
            img.width(),
            img.height(),
            super::eval::MAX_SIDE
        );
    }
    let out = corrupt::corrupt(&img, kind, args.severity, args.seed)?;
    io::save_image(&args.output, &image::DynamicImage::ImageRgb8(out))?;
    Ok(())
}
