//! `dino-sd submit --weights W --data ROOT [--split S] [--tables T] --out pred.npz`: a RoboDrive
//! track-4 submission (`crate::eval::submit`, tools/NOTES-submit.md), with the challenge entry's
//! test-time settings (NL-means + cv2 equalisation, flip TTA, depth x fx/500) unless switched off.
//!
//! `--data` is either a SurroundDepth-layout root (`samples/CAM_*`, v1.0 tables, split lists),
//! written under the key `clean`, or a RoboDrive root of pre-corrupted folders
//! (`<root>/<corruption>/samples/CAM_*`, the layout `eval --robodrive` reads), one key per folder,
//! with the metadata tables from `--tables`.

use crate::data::dataset::SurroundDataset;
use crate::data::nuscenes::{robodrive_corruptions, NuScenes};
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::eval::submit::{predict_sample, robodrive_parts, Part, SubmissionWriter, SubmitOptions};
use crate::infer::{InputSize, Predictor};
use crate::Device;
use anyhow::{bail, Context, Result};
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
pub struct SubmitArgs {
    #[command(flatten)]
    pub weights: super::weights::WeightsArgs,
    /// A SurroundDepth-layout root (written under the key "clean") or a RoboDrive root
    /// `<root>/<corruption>/samples/CAM_*` (one key per corruption folder).
    #[arg(long)]
    pub data: PathBuf,
    /// SurroundDepth root: train, val (default) or a token list file. RoboDrive root: a folder of
    /// `<corruption>.txt` lists (the authors' datasets/robodrive-phase2/) or one list for every
    /// folder; default: every sample of the tables whose six images the folder holds.
    #[arg(long)]
    pub split: Option<String>,
    /// RoboDrive root: the folder holding the metadata version folder (robodrive-v1.0-test/);
    /// default --data.
    #[arg(long)]
    pub tables: Option<PathBuf>,
    /// RoboDrive root: the version folder under --tables, when there are several.
    #[arg(long)]
    pub version: Option<String>,
    /// The submission file (the server takes it only as pred.npz).
    #[arg(long, default_value = "pred.npz")]
    pub out: PathBuf,
    /// Test-time denoising: nlm (the challenge entry's), wavelet-bayes, wavelet-visu or none.
    #[arg(long, default_value = "nlm")]
    pub denoise: String,
    /// Test-time histogram equalisation: cv2 (the challenge entry's), pil or none.
    #[arg(long, default_value = "cv2")]
    pub equalize: String,
    /// Predict without flip test-time augmentation (the challenge entry used it).
    #[arg(long)]
    pub no_flip_tta: bool,
    /// Multiply depth by fx / F, fx at the model input (the authors' F = 500).
    #[arg(long, default_value_t = 500.0)]
    pub focal_scale: f32,
    /// Submit the depth as predicted, without the focal scaling.
    #[arg(long)]
    pub no_focal_scale: bool,
    /// Model input WxH (multiples of 14); default: the checkpoint's training size.
    #[arg(long)]
    pub input_size: Option<String>,
}

/// The tables and the parts (keys) of `--data`.
fn open_parts(a: &SubmitArgs) -> Result<(NuScenes, Vec<Part>)> {
    let root = &a.data;
    let layouts = "pass a SurroundDepth-layout root (samples/CAM_*/, v1.0-*/ tables, \
                   datasets/nusc/<split>.txt; `dino-sd synth` writes one) or a RoboDrive root \
                   (<root>/<corruption>/samples/CAM_*/)";
    if !root.is_dir() {
        bail!("--data {}: no such directory; {layouts}", root.display());
    }
    if root.join("samples").is_dir() {
        if a.tables.is_some() || a.version.is_some() {
            bail!(
                "--data {}: a SurroundDepth-layout root has its own tables; --tables and --version \
                 are for a RoboDrive root",
                root.display()
            );
        }
        let split = a.split.as_deref().unwrap_or("val");
        let ds = SurroundDataset::open(root, split, None)?;
        let part = Part {
            key: "clean".into(),
            image_root: root.clone(),
            tokens: ds.tokens,
        };
        return Ok((ds.nusc, vec![part]));
    }
    if robodrive_corruptions(root)?.is_empty() {
        bail!(
            "--data {}: neither samples/ nor <corruption>/samples/ folders here; {layouts}",
            root.display()
        );
    }
    let tables = a.tables.as_deref().unwrap_or(root);
    let nusc = NuScenes::open(tables, a.version.as_deref()).with_context(|| {
        format!(
            "--tables {}: pass the folder holding robodrive-v1.0-test/, the RoboDrive images' \
             tables (or --version to choose one of several)",
            tables.display()
        )
    })?;
    let lists = a.split.as_deref().map(Path::new);
    let parts = robodrive_parts(root, &nusc, lists)?;
    Ok((nusc, parts))
}

/// Checks the output path and creates its folder.
fn check_out(out: &Path) -> Result<()> {
    if out.is_dir() {
        bail!(
            "--out {}: is a directory; pass the file to write, such as {}",
            out.display(),
            out.join("pred.npz").display()
        );
    }
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir)
            .with_context(|| format!("{}: cannot create the output folder", dir.display()))?;
    }
    if out.file_name().is_some_and(|n| n != "pred.npz") {
        eprintln!(
            "note: the RoboDrive server takes the file only under the name pred.npz; rename {} before uploading",
            out.display()
        );
    }
    Ok(())
}

fn load_predictor(a: &SubmitArgs) -> Result<Predictor> {
    let dev = Device::new()?;
    let mut pred = a.weights.predictor(&dev)?.with_flip_tta(!a.no_flip_tta);
    if let Some(s) = &a.input_size {
        let (w, h) = super::eval::parse_size(s)?;
        pred = pred.with_input(InputSize::fixed(h as usize, w as usize)?);
    }
    Ok(pred)
}

pub fn run(a: SubmitArgs) -> Result<()> {
    a.weights.check()?;
    let focal_scale = match a.no_focal_scale {
        true => None,
        false if a.focal_scale > 0.0 && a.focal_scale.is_finite() => Some(a.focal_scale),
        false => bail!(
            "--focal-scale {}: must be a positive number (the authors' is 500); --no-focal-scale turns the scaling off",
            a.focal_scale
        ),
    };
    let opts = SubmitOptions {
        pipeline: Pipeline {
            denoise: Denoise::from_name(&a.denoise)?,
            equalize: Equalize::from_name(&a.equalize)?,
        },
        focal_scale,
    };
    let (nusc, parts) = open_parts(&a)?;
    check_out(&a.out)?;
    let pred = load_predictor(&a)?;
    let total: usize = parts.iter().map(|p| p.tokens.len()).sum();
    let bar = super::progress::bar(total as u64, "submit", true);
    let mut out = SubmissionWriter::create(&a.out)?;
    let t0 = Instant::now();
    let mut shape = (0, 0);
    for part in &parts {
        bar.set_message(part.key.clone());
        out.begin(&part.key, part.tokens.len())?;
        for token in &part.tokens {
            let sample = nusc.load_sample(token, &part.image_root, None, None)?;
            let maps = predict_sample(&pred, &sample, &opts)?;
            shape = (maps[0].height, maps[0].width);
            out.push(token, &maps)?;
            bar.inc(1);
        }
        out.end()?;
    }
    let path = out.finish()?;
    bar.finish_and_clear();
    let secs = t0.elapsed().as_secs_f64();
    let keys: Vec<&str> = parts.iter().map(|p| p.key.as_str()).collect();
    println!(
        "wrote {}: {} key(s) [{}], {total} samples, {} float16 depth maps of {}x{} (H x W); \
         {:.2} samples/s over {secs:.1} s",
        path.display(),
        keys.len(),
        keys.join(", "),
        6 * total,
        shape.0,
        shape.1,
        total as f64 / secs,
    );
    Ok(())
}
