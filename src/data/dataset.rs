//! A SurroundDepth-layout dataset on disk (what `dino-sd synth` writes, or nuScenes with
//! `nuscenes-gt` ground truth): the v1.0 tables, a split list `datasets/nusc/<split>.txt`, images
//! under the root (or under a RoboDrive corruption folder) and sparse depth under `depth/`.
//! Views are resized (Lanczos, as the DINO-SD loader does with PIL LANCZOS) to the model input size
//! when they differ from it; the ground truth keeps its own resolution (the losses and metrics
//! resize the prediction to it).

use super::nuscenes::{read_split, NuScenes};
use super::sample::SurroundSample;
use crate::data::source::{SurroundSource, TrainSample};
use crate::error::{Error, Result};
use std::path::{Path, PathBuf};

/// The largest model input side accepted (256 patches of 14 pixels).
pub const MAX_INPUT_SIDE: u32 = 14 * 256;

/// A model input size (width, height): both sides multiples of 14, from 14 to [`MAX_INPUT_SIDE`].
pub fn check_input_size(w: u32, h: u32) -> std::result::Result<(), String> {
    let ok = |s: u32| s % 14 == 0 && (14..=MAX_INPUT_SIDE).contains(&s);
    if ok(w) && ok(h) {
        return Ok(());
    }
    let near = |s: u32| s.clamp(14, MAX_INPUT_SIDE) / 14 * 14;
    Err(format!(
        "input size {w}x{h}: both sides must be multiples of 14 (the patch size) from 14 to \
         {MAX_INPUT_SIDE}; the nearest valid size is {}x{}",
        near(w),
        near(h)
    ))
}

pub struct SurroundDataset {
    pub nusc: NuScenes,
    pub tokens: Vec<String>,
    pub image_root: PathBuf,
    pub depth_root: PathBuf,
    /// Model input (width, height); None keeps the stored size.
    pub input: Option<(u32, u32)>,
}

impl SurroundDataset {
    /// Opens `root` with its `split` list (`train`, `val`, or a path to a list file).
    pub fn open(root: &Path, split: &str, input: Option<(u32, u32)>) -> Result<SurroundDataset> {
        if !root.is_dir() {
            return Err(Error::BadFile { path: root.display().to_string(), message: "not a directory; expected a SurroundDepth nuScenes layout (dino-sd synth writes one)".into() });
        }
        let nusc = NuScenes::open(root, None)?;
        let list = if Path::new(split).is_file() {
            PathBuf::from(split)
        } else {
            root.join("datasets")
                .join("nusc")
                .join(format!("{split}.txt"))
        };
        let tokens = read_split(&list)?;
        if tokens.is_empty() {
            return Err(Error::BadFile {
                path: list.display().to_string(),
                message: "the split list is empty".into(),
            });
        }
        if let Some(t) = tokens.iter().find(|t| !nusc.has_sample(t)) {
            return Err(Error::BadFile {
                path: list.display().to_string(),
                message: format!(
                    "sample {t:?} has no key frames in the tables under {}; the split list and the \
                     tables are from different data sets",
                    root.display()
                ),
            });
        }
        if let Some((w, h)) = input {
            check_input_size(w, h).map_err(Error::Config)?;
        }
        Ok(SurroundDataset {
            nusc,
            tokens,
            image_root: root.to_path_buf(),
            depth_root: root.join("depth"),
            input,
        })
    }

    /// Reads the images from a corruption folder of the same layout instead (RoboDrive).
    pub fn with_image_root(mut self, root: &Path) -> Self {
        self.image_root = root.to_path_buf();
        self
    }

    /// Sample `i` with its stored images, calibration and ground truth.
    pub fn sample(&self, i: usize) -> Result<SurroundSample> {
        self.sample_from(i, &self.image_root)
    }

    /// Sample `i` with the images of another root of the same layout (a corruption folder).
    pub fn sample_from(&self, i: usize, image_root: &Path) -> Result<SurroundSample> {
        let dense = self.nusc.root.join("depth_dense");
        let dense = dense.is_dir().then_some(dense);
        self.nusc.load_sample(
            &self.tokens[i],
            image_root,
            Some(&self.depth_root),
            dense.as_deref(),
        )
    }

    /// Resizes a view to the model input size if needed.
    pub fn to_input(&self, img: &image::RgbImage) -> image::RgbImage {
        match self.input {
            Some((w, h)) if (img.width(), img.height()) != (w, h) => {
                image::imageops::resize(img, w, h, image::imageops::FilterType::Lanczos3)
            }
            _ => img.clone(),
        }
    }
}

impl SurroundSource for SurroundDataset {
    fn len(&self) -> usize {
        self.tokens.len()
    }

    fn get(&self, i: usize) -> Result<TrainSample> {
        let s = self.sample(i)?;
        let (gt_w, gt_h) = (s.views[0].depth.width, s.views[0].depth.height);
        let mut gt = Vec::with_capacity(6 * gt_w * gt_h);
        for v in &s.views {
            if (v.depth.width, v.depth.height) != (gt_w, gt_h) {
                return Err(Error::BadFile {
                    path: self.depth_root.display().to_string(),
                    message: format!("sample {}: ground-truth maps of different sizes", s.token),
                });
            }
            gt.extend_from_slice(&v.depth.data);
        }
        let views = s.views.iter().map(|v| self.to_input(&v.image)).collect();
        Ok(TrainSample {
            views,
            gt,
            gt_h,
            gt_w,
        })
    }
}
