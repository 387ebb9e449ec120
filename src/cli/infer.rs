//! `dino-sd infer --weights W (--images F,FL,BL,B,BR,FR | --dir D | --data ROOT [--split S]) --out DIR [--denoise M]
//! [--equalize M] [--flip-tta] [--ply [--calib FILE]]`: depth for six camera images of any size.
//!
//! Per view it writes `<CAM>_depth.png` (16-bit, millimetres, 0 = invalid, saturating at 65.535 m),
//! `<CAM>_depth.npy` (float32 metres, (H, W)) and `<CAM>_color.png` (turbo, inverse depth), all at
//! the input resolution; with `--ply` one `points.ply` fusing the six views in the ego frame. With
//! `--data` every sample of a SurroundDepth-layout split goes through one loaded model, each into
//! `OUT/<sample token>/`, and the summary reports samples/s. Every
//! argument is checked (images exist, decode and share a size, the calibration parses, the weights
//! load, the output folder is writable) before the prediction starts, and every file is written to a
//! temporary name and renamed, so an interrupted run leaves no half-written file under a final name.

use crate::data::io::{read_rgb, save_image, write_atomic, write_npy};
use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::data::sample::{Camera, DepthMap};
use crate::infer::calib::RigCalib;
use crate::infer::{check_views, Fit, InputSize, Predictor};
use crate::viz::ply::{write_fused_ply, CloudView};
use crate::viz::{auto_range, colorize, save_depth_png16};
use anyhow::{bail, Context, Result};
use image::RgbImage;
use std::path::{Path, PathBuf};
use std::time::Instant;

#[derive(clap::Args)]
#[command(group(clap::ArgGroup::new("views").required(true).args(["images", "dir", "data"])))]
pub struct InferArgs {
    #[command(flatten)]
    pub weights: super::weights::WeightsArgs,
    /// Six images in ring order, comma separated: CAM_FRONT, CAM_FRONT_LEFT, CAM_BACK_LEFT,
    /// CAM_BACK, CAM_BACK_RIGHT, CAM_FRONT_RIGHT.
    #[arg(long, value_delimiter = ',')]
    pub images: Vec<PathBuf>,
    /// A folder holding one image per camera, named by CAM_* in the file name or in a subfolder name
    /// (nuScenes `samples/CAM_FRONT/...` style).
    #[arg(long)]
    pub dir: Option<PathBuf>,
    /// A SurroundDepth-layout dataset (what `dino-sd synth` writes, or nuScenes): every sample of
    /// --split, each written to OUT/<sample token>/, with a progress bar and samples/s.
    #[arg(long)]
    pub data: Option<PathBuf>,
    /// The split of --data: train, val, or a file listing sample tokens.
    #[arg(long, default_value = "val")]
    pub split: String,
    /// Output folder (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// none | wavelet-bayes | wavelet-visu | wavelet-visu-gated | nlm (DINO-SD's test-time denoiser).
    #[arg(long, default_value = "none")]
    pub denoise: String,
    /// none | cv2 (DINO-SD's) | pil.
    #[arg(long, default_value = "none")]
    pub equalize: String,
    /// Also predict the mirrored views and fuse them (PackNet post_process_inv_depth).
    #[arg(long)]
    pub flip_tta: bool,
    /// Model input WxH, multiples of 14. Default: the size the checkpoint was trained at, else the
    /// nearest multiple of 14 of the images.
    #[arg(long)]
    pub input_size: Option<String>,
    /// Centre-crop to the model input's aspect ratio instead of resizing the whole image; pixels
    /// outside the crop get depth 0 (invalid).
    #[arg(long)]
    pub crop: bool,
    /// Also write points.ply, the six views back-projected into one coloured cloud (ego frame).
    #[arg(long)]
    pub ply: bool,
    /// Calibration JSON for --ply: per camera a nuScenes calibrated_sensor record or
    /// {"intrinsics": 3x3, "cam_to_ego": 4x4} (see `crate::infer::calib`). Default: the nominal
    /// nuScenes layout with intrinsics scaled to the images.
    #[arg(long)]
    pub calib: Option<PathBuf>,
    /// Keep every N-th pixel in both directions in points.ply.
    #[arg(long, default_value_t = 4)]
    pub ply_stride: usize,
    /// Turbo colour range MIN,MAX in metres. Default: the 2nd to 98th percentile of all six maps.
    #[arg(long)]
    pub color_range: Option<String>,
}

/// Everything checked before the prediction.
struct Job {
    views: Vec<RgbImage>,
    calib: Option<RigCalib>,
    range: Option<(f32, f32)>,
}

const IMAGE_EXTENSIONS: [&str; 3] = ["png", "jpg", "jpeg"];

fn is_image(p: &Path) -> bool {
    p.is_file()
        && p.extension()
            .and_then(|e| e.to_str())
            .is_some_and(|e| IMAGE_EXTENSIONS.contains(&e.to_ascii_lowercase().as_str()))
}

/// The camera a file or folder name names. Longest names first: CAM_FRONT is part of CAM_FRONT_LEFT.
fn camera_in(name: &str) -> Option<Camera> {
    let upper = name.to_ascii_uppercase();
    let mut cams = Camera::RING;
    cams.sort_by_key(|c| std::cmp::Reverse(c.name().len()));
    cams.into_iter().find(|c| upper.contains(c.name()))
}

fn sorted_entries(dir: &Path) -> Result<Vec<PathBuf>> {
    let mut v: Vec<PathBuf> = std::fs::read_dir(dir)
        .with_context(|| format!("{}: cannot list the folder", dir.display()))?
        .filter_map(|e| e.ok().map(|e| e.path()))
        .collect();
    v.sort();
    Ok(v)
}

fn file_name(p: &Path) -> String {
    p.file_name()
        .map(|n| n.to_string_lossy().to_string())
        .unwrap_or_default()
}

/// One image per camera from `dir`: image files named after a camera, directly in `dir` or in a
/// subfolder (a subfolder named after a camera lends its name to the files in it).
fn find_in_dir(dir: &Path) -> Result<Vec<PathBuf>> {
    if !dir.is_dir() {
        bail!("--dir {}: not a folder", dir.display());
    }
    let mut found: Vec<Vec<PathBuf>> = vec![Vec::new(); 6];
    for entry in sorted_entries(dir)? {
        if is_image(&entry) {
            if let Some(c) = camera_in(&file_name(&entry)) {
                found[c.index()].push(entry);
            }
        } else if entry.is_dir() {
            let folder_cam = camera_in(&file_name(&entry));
            for f in sorted_entries(&entry)?.into_iter().filter(|f| is_image(f)) {
                if let Some(c) = camera_in(&file_name(&f)).or(folder_cam) {
                    found[c.index()].push(f);
                }
            }
        }
    }
    let problems: Vec<String> = Camera::RING
        .iter()
        .zip(&found)
        .filter(|(_, f)| f.len() != 1)
        .map(|(c, f)| match f.len() {
            0 => format!("{}: no image", c.name()),
            _ => format!(
                "{}: {} images ({})",
                c.name(),
                f.len(),
                f.iter()
                    .map(|p| p.display().to_string())
                    .collect::<Vec<_>>()
                    .join(", ")
            ),
        })
        .collect();
    if !problems.is_empty() {
        bail!(
            "--dir {}: needs exactly one .png/.jpg per camera, with CAM_FRONT, CAM_FRONT_LEFT, CAM_BACK_LEFT, CAM_BACK, CAM_BACK_RIGHT or CAM_FRONT_RIGHT in its file or subfolder name; {}",
            dir.display(),
            problems.join("; ")
        );
    }
    Ok(found.into_iter().map(|mut f| f.remove(0)).collect())
}

fn image_paths(args: &InferArgs) -> Result<Vec<PathBuf>> {
    if let Some(dir) = &args.dir {
        return find_in_dir(dir);
    }
    if args.images.len() != 6 {
        let given: Vec<String> = args
            .images
            .iter()
            .map(|p| p.display().to_string())
            .collect();
        bail!("--images needs 6 comma-separated paths in ring order (CAM_FRONT, CAM_FRONT_LEFT, CAM_BACK_LEFT, CAM_BACK, CAM_BACK_RIGHT, CAM_FRONT_RIGHT); got {}: [{}]", given.len(), given.join(", "));
    }
    Ok(args.images.clone())
}

/// "532x294" -> InputSize (width x height, multiples of 14).
fn parse_input_size(s: &str) -> Result<InputSize> {
    let (w, h) = s
        .split_once(['x', 'X'])
        .with_context(|| format!("--input-size {s:?}: expected WxH, e.g. 532x294"))?;
    let (w, h): (usize, usize) = (
        w.trim().parse().context("--input-size width")?,
        h.trim().parse().context("--input-size height")?,
    );
    Ok(InputSize::fixed(h, w)?)
}

fn parse_range(s: &str) -> Result<(f32, f32)> {
    let (a, b) = s
        .split_once(',')
        .with_context(|| format!("--color-range {s:?}: expected MIN,MAX in metres, e.g. 2,60"))?;
    let (a, b): (f32, f32) = (a.trim().parse()?, b.trim().parse()?);
    if !(a > 0.0 && b > a) {
        bail!("--color-range {s}: need 0 < MIN < MAX");
    }
    Ok((a, b))
}

/// Creates and locks `out` (one process per output folder), and proves a file can be written and
/// renamed in it.
fn check_out_dir(out: &Path) -> Result<crate::data::outdir::OutputLock> {
    let lock = crate::data::outdir::lock(out, "infer")
        .with_context(|| format!("--out {}", out.display()))?;
    let probe = out.join(".dino-sd-write-probe");
    write_atomic(&probe, b"ok")
        .with_context(|| format!("--out {}: the output folder is not writable", out.display()))?;
    std::fs::remove_file(&probe).ok();
    Ok(lock)
}

/// Reads and checks the images and the calibration.
fn prepare(args: &InferArgs) -> Result<Job> {
    check_options(args)?;
    let paths = image_paths(args)?;
    let views = paths
        .iter()
        .map(|p| read_rgb(p))
        .collect::<crate::Result<Vec<_>>>()?;
    let names: Vec<String> = Camera::RING
        .iter()
        .zip(&paths)
        .map(|(c, p)| format!("{} ({})", c.name(), p.display()))
        .collect();
    check_views(&names, &views)?;
    let file_calib = args
        .calib
        .as_ref()
        .map(|f| RigCalib::from_file(f))
        .transpose()?;
    let calib = rig_calib(file_calib.as_ref(), args.ply, &views);
    let range = args.color_range.as_deref().map(parse_range).transpose()?;
    Ok(Job {
        views,
        calib,
        range,
    })
}

fn load_predictor(args: &InferArgs) -> Result<Predictor> {
    let pipeline = Pipeline {
        denoise: Denoise::from_name(&args.denoise)?,
        equalize: Equalize::from_name(&args.equalize)?,
    };
    let input = args
        .input_size
        .as_deref()
        .map(parse_input_size)
        .transpose()?;
    let dev = crate::Device::new()?;
    let mut p = args
        .weights
        .predictor(&dev)?
        .with_pipeline(pipeline)
        .with_flip_tta(args.flip_tta)
        .with_fit(if args.crop {
            Fit::CentreCrop
        } else {
            Fit::Resize
        });
    if let Some(i) = input {
        p = p.with_input(i);
    }
    Ok(p)
}

/// Writes the three files of every view, then the cloud; returns the point count.
fn write_outputs(
    out: &Path,
    job: &Job,
    depths: &[DepthMap],
    stride: usize,
) -> Result<Option<usize>> {
    let (lo, hi) = job.range.unwrap_or_else(|| auto_range(depths));
    for (cam, d) in Camera::RING.iter().zip(depths) {
        let file = |kind: &str| out.join(format!("{}_{kind}", cam.name()));
        save_depth_png16(&file("depth.png"), d)?;
        write_npy(&file("depth.npy"), &d.data, &[d.height, d.width])?;
        save_image(
            &file("color.png"),
            &image::DynamicImage::ImageRgb8(colorize(d, lo, hi)),
        )?;
    }
    let Some(calib) = &job.calib else {
        return Ok(None);
    };
    let views: Vec<CloudView> = calib
        .cameras
        .iter()
        .zip(depths.iter().zip(&job.views))
        .map(|(c, (d, img))| CloudView {
            depth: d,
            image: img,
            intrinsics: c.intrinsics_for(img.width(), img.height()),
            cam_to_ego: c.cam_to_ego,
        })
        .collect();
    Ok(Some(write_fused_ply(
        &out.join("points.ply"),
        &views,
        stride,
    )?))
}

fn summary(d: &DepthMap) -> serde_json::Value {
    let mut v: Vec<f32> = d
        .data
        .iter()
        .copied()
        .filter(|z| z.is_finite() && *z > 0.0)
        .collect();
    v.sort_by(f32::total_cmp);
    let at = |q: f64| v.get(((v.len().max(1) - 1) as f64 * q) as usize).copied();
    serde_json::json!({ "min": at(0.0), "median": at(0.5), "max": at(1.0), "valid": v.len() })
}

/// Whether `name` can be one folder name under --out: non-empty, no separator, not `.` or `..`.
fn is_plain_name(name: &str) -> bool {
    !name.is_empty() && name != "." && name != ".." && !name.contains(['/', '\\', '\0'])
}

/// Refuses, before anything is written, an output folder that is an image's own folder, lies in
/// or holds an input folder (`--dir`, `--data`), or holds an input image: the outputs would land
/// among the user's files and could replace them.
fn refuse_overlap(out: &Path, inputs: &[PathBuf]) -> Result<()> {
    let abs = |p: &Path| {
        std::fs::canonicalize(p).unwrap_or_else(|_| {
            // A folder still to be created: its nearest existing ancestor, made absolute.
            let mut rest = Vec::new();
            let mut cur = p.to_path_buf();
            while !cur.exists() {
                match (cur.file_name().map(|n| n.to_os_string()), cur.parent()) {
                    (Some(n), Some(parent)) => {
                        rest.push(n);
                        cur = parent.to_path_buf();
                    }
                    _ => break,
                }
            }
            let base = std::fs::canonicalize(if cur.as_os_str().is_empty() {
                Path::new(".")
            } else {
                &cur
            })
            .unwrap_or(cur);
            rest.iter().rev().fold(base, |b, n| b.join(n))
        })
    };
    let out_abs = abs(out);
    for input in inputs {
        let inp = abs(input);
        // An input folder (--dir, --data) may hold nothing of --out; an image's own folder is
        // not --out itself; and --out holds no input.
        let clash = match inp.is_dir() {
            true => out_abs.starts_with(&inp) || inp.starts_with(&out_abs),
            false => inp.parent() == Some(out_abs.as_path()) || inp.starts_with(&out_abs),
        };
        if clash {
            bail!(
                "--out {} overlaps the input {}: the outputs would be written among the inputs \
                 (and could replace them); choose an output folder outside the inputs' folders",
                out.display(),
                input.display()
            );
        }
    }
    Ok(())
}

/// `--data`: every sample of the split through one predictor, outputs under OUT/<token>/.
fn run_dataset(args: &InferArgs, root: &Path) -> Result<()> {
    let t0 = Instant::now();
    check_options(args)?;
    let ds = crate::data::dataset::SurroundDataset::open(root, &args.split, None)?;
    if ds.tokens.is_empty() {
        bail!(
            "--data {}: split {:?} lists no samples",
            root.display(),
            args.split
        );
    }
    let range = args.color_range.as_deref().map(parse_range).transpose()?;
    let file_calib = args
        .calib
        .as_ref()
        .map(|f| RigCalib::from_file(f))
        .transpose()?;
    if let Some(t) = ds.tokens.iter().find(|t| !is_plain_name(t)) {
        bail!(
            "--data {}: sample token {t:?} is not a plain name (it would place its outputs \
             outside --out); tokens are used as folder names and may not hold `/`, `\\`, or be \
             `.` / `..`",
            root.display()
        );
    }
    refuse_overlap(&args.out, &[root.to_path_buf()])?;
    let predictor = load_predictor(args)?;
    let _lock = check_out_dir(&args.out)?;
    let bar = super::progress::bar(ds.tokens.len() as u64, "infer", true);
    let t_pred = Instant::now();
    for (i, token) in ds.tokens.iter().enumerate() {
        let sample = ds.sample(i)?;
        let views: Vec<RgbImage> = sample.views.into_iter().map(|v| v.image).collect();
        let calib = rig_calib(file_calib.as_ref(), args.ply, &views);
        let job = Job {
            views,
            calib,
            range,
        };
        let depths = predictor.predict(&job.views)?;
        let out = args.out.join(token);
        std::fs::create_dir_all(&out)
            .with_context(|| format!("{}: cannot create the sample's folder", out.display()))?;
        write_outputs(&out, &job, &depths, args.ply_stride)?;
        let rate = (i + 1) as f64 / t_pred.elapsed().as_secs_f64();
        bar.set_message(format!("{rate:.2} samples/s"));
        bar.inc(1);
    }
    bar.finish_and_clear();
    let secs = t_pred.elapsed().as_secs_f64();
    let line = serde_json::json!({
        "out": args.out.display().to_string(),
        "data": root.display().to_string(),
        "split": args.split,
        "samples": ds.tokens.len(),
        "samples_per_s": ds.tokens.len() as f64 / secs,
        "flip_tta": args.flip_tta,
        "seconds": t0.elapsed().as_secs_f64(),
    });
    println!("{line}");
    Ok(())
}

/// The calibration of the point cloud: the --calib file's, else with --ply the nominal layout
/// scaled to the views, else none.
fn rig_calib(file: Option<&RigCalib>, ply: bool, views: &[RgbImage]) -> Option<RigCalib> {
    match (file, ply) {
        (Some(c), _) => Some(c.clone()),
        (None, true) => Some(RigCalib::nominal(views[0].width(), views[0].height())),
        (None, false) => None,
    }
}

/// The checks shared by the single-sample and the dataset modes.
fn check_options(args: &InferArgs) -> Result<()> {
    args.weights.check()?;
    if args.calib.is_some() && !args.ply {
        bail!("--calib is only used for the point cloud; add --ply (or drop --calib)");
    }
    if args.ply_stride == 0 {
        bail!("--ply-stride must be at least 1");
    }
    Ok(())
}

pub fn run(args: InferArgs) -> Result<()> {
    if let Some(root) = args.data.clone() {
        return run_dataset(&args, &root);
    }
    let t0 = Instant::now();
    let job = prepare(&args)?;
    let mut inputs = image_paths(&args)?;
    inputs.extend(args.dir.iter().cloned());
    refuse_overlap(&args.out, &inputs)?;
    let predictor = load_predictor(&args)?;
    let (w, h) = (job.views[0].width(), job.views[0].height());
    let ((mh, mw), region) = predictor.plan(w, h)?;
    let _lock = check_out_dir(&args.out)?;
    eprintln!(
        "predicting six {w}x{h} views at {mw}x{mh} (region {}x{} at {},{}){}",
        region.width,
        region.height,
        region.x,
        region.y,
        if args.flip_tta { ", flip TTA" } else { "" }
    );
    let spinner = indicatif::ProgressBar::new_spinner().with_message("DINO-SD forward");
    spinner.enable_steady_tick(std::time::Duration::from_millis(200));
    let depths = predictor.predict(&job.views)?;
    spinner.finish_and_clear();
    let points = write_outputs(&args.out, &job, &depths, args.ply_stride)?;
    let views: serde_json::Map<String, serde_json::Value> = Camera::RING
        .iter()
        .zip(&depths)
        .map(|(c, d)| (c.name().to_string(), summary(d)))
        .collect();
    let line = serde_json::json!({
        "out": args.out.display().to_string(),
        "size": [w, h],
        "model_input": [mw, mh],
        "flip_tta": args.flip_tta,
        "points": points,
        "views": views,
        "seconds": t0.elapsed().as_secs_f64(),
    });
    println!("{line}");
    Ok(())
}
