//! `dino-sd nuscenes-gt --root R --out O [--version V] [--min-dist D] [--pixel round|trunc] [--samples LIST]`.

use crate::data::nuscenes::{read_split, NuScenes};
use crate::data::nuscenes_gt::{export_gt, PixelRule, ProjectRule};
use anyhow::{Context, Result};

#[derive(Clone, Copy, clap::ValueEnum)]
pub enum Pixel {
    /// round(u), keep 0 <= pixel <= size-1 (SurroundDepth tools/export_gt_depth_nusc.py).
    Round,
    /// int(u), keep 1 < u < size-1 (nuscenes-devkit map_pointcloud_to_image).
    Trunc,
}

#[derive(clap::Args)]
pub struct NuscenesGtArgs {
    /// nuScenes data root (holds samples/ and the version folder).
    #[arg(long)]
    pub root: std::path::PathBuf,
    /// Output root: O/samples/CAM_*/<image name>.npy.
    #[arg(long)]
    pub out: std::path::PathBuf,
    /// Version folder (default: the single one under --root).
    #[arg(long)]
    pub version: Option<String>,
    /// Keep points with camera z strictly above this (SurroundDepth 0, devkit 1).
    #[arg(long, default_value_t = 0.0)]
    pub min_dist: f64,
    #[arg(long, value_enum, default_value = "round")]
    pub pixel: Pixel,
    /// A split list file (one sample token a line) or comma-separated tokens; default all samples.
    #[arg(long)]
    pub samples: Option<String>,
}

fn tokens(list: &str) -> Result<Vec<String>> {
    let path = std::path::Path::new(list);
    if path.is_file() {
        return Ok(read_split(path)?);
    }
    Ok(list
        .split(',')
        .map(str::trim)
        .filter(|t| !t.is_empty())
        .map(String::from)
        .collect())
}

pub fn run(args: NuscenesGtArgs) -> Result<()> {
    let ns = NuScenes::open(&args.root, args.version.as_deref())?;
    let pixel = match args.pixel {
        Pixel::Round => PixelRule::Round,
        Pixel::Trunc => PixelRule::Trunc,
    };
    let rule = ProjectRule {
        min_dist: args.min_dist,
        pixel,
    };
    let list = args.samples.as_deref().map(tokens).transpose()?;
    let n = export_gt(&ns, &args.out, rule, list.as_deref())
        .with_context(|| format!("exporting depth from {}", args.root.display()))?;
    println!(
        "{{\"version\":{:?},\"files\":{n},\"out\":{:?}}}",
        ns.version,
        args.out.display().to_string()
    );
    Ok(())
}
