//! Inference: six camera images of any size in, six depth maps in metres out, each at its own
//! image's resolution (DINO-SD corruption_dataset.py and denoise.py, the test-time pipeline):
//!
//! ```text
//! 6 x RgbImage (W x H, ring order)
//!  -> test-time preprocessing (Pipeline: denoise, then equalise), per view
//!  -> fit: region (whole image or centred crop), Lanczos-3 to the model input h x w (multiples of 14)
//!  -> DINO-SD forward, (6, 3, h, w) in [0, 1] -> disparity (6, 1, h, w)      [+ the 6 mirrored views]
//!  -> [flip TTA] PackNet post_process_inv_depth of plain and mirrored disparity   (on the device)
//!  -> depth = 1 / (1/max + (1/min - 1/max) disp)                                  (on the device)
//!  -> one readback, bilinear back to the region, 0 outside it
//! ```
//!
//! [`Predictor`] holds no global state; several can share one [`Device`]. It is `Send + Sync`: move
//! it into a worker thread, or share one loaded model between threads behind an `Arc` (their
//! requests run concurrently on the CPU side and take turns recording on the device).

pub mod calib;
pub mod fit;

use crate::data::preprocess::{Denoise, Equalize, Pipeline};
use crate::data::sample::{rgb_f32, to_planar, Camera, DepthMap};
use crate::device::Device;
use crate::error::Result;
use crate::model::dinosd::DinoSd;
use crate::model::published::{self, LoadOptions, Network, PerView};
use crate::tensor::{no_grad, Tensor};
pub use fit::{Fit, InputSize, Region};
use image::RgbImage;
use std::path::Path;

use crate::data::sample::VIEWS;

/// A loaded model with its test-time settings.
/// Built by [`Predictor::new`] or [`Predictor::from_checkpoint`], set with the `with_*` methods,
/// read with the getters.
pub struct Predictor {
    pub(crate) device: Device,
    pub(crate) model: Network,
    pub(crate) pipeline: Pipeline,
    pub(crate) input: InputSize,
    pub(crate) fit: Fit,
    /// Also predict the mirrored views and fuse (PackNet `post_process_inv_depth`).
    pub(crate) flip_tta: bool,
    /// The recipe the checkpoint was trained with, where it records one (its test-time pipeline
    /// is `Recipe::pipeline`).
    pub(crate) recipe: Option<crate::config::Recipe>,
}

/// Six views sharing one size, else the sample-validation errors listing every view
/// (`data::sample::check_views`), view i named `names[i]` (views past the names are numbered).
pub fn check_views<S: AsRef<str>>(names: &[S], views: &[RgbImage]) -> Result<(u32, u32)> {
    let named: Vec<(String, &RgbImage)> = views
        .iter()
        .enumerate()
        .map(|(i, v)| {
            let name = names
                .get(i)
                .map_or_else(|| format!("#{}", i + 1), |n| n.as_ref().to_string());
            (name, v)
        })
        .collect();
    crate::data::sample::check_views("input", &named, true)
}

/// Images (6, H, W) of RGB -> planar (6, 3, H, W) in [0, 1], appended to `out`.
fn to_chw(views: &[RgbImage], out: &mut Vec<f32>) {
    let (h, w) = (views[0].height() as usize, views[0].width() as usize);
    let v: Vec<Vec<f32>> = views.iter().map(rgb_f32).collect();
    to_planar(&v, h, w, out);
}

impl Predictor {
    /// `model` with no preprocessing, [`InputSize::Auto`], [`Fit::Resize`] and no flip TTA.
    pub fn new(dev: &Device, model: DinoSd) -> Predictor {
        Predictor::with_network(dev, Network::Surround(model))
    }

    /// A predictor for any network (DINO-SD, or a per-view model), with the settings of `new`.
    pub fn with_network(dev: &Device, model: Network) -> Predictor {
        let pipeline = Pipeline {
            denoise: Denoise::None,
            equalize: Equalize::None,
        };
        Predictor {
            device: dev.clone(),
            model,
            pipeline,
            input: InputSize::Auto,
            fit: Fit::Resize,
            flip_tta: false,
            recipe: None,
        }
    }

    /// Loads a checkpoint written by `Trainer::save` (or `dino-sd train`): the model config comes
    /// from its `dino_sd` metadata, the input size from the training size it records (else
    /// [`InputSize::Auto`]).
    pub fn from_checkpoint(dev: &Device, path: &Path) -> Result<Predictor> {
        Ok(Predictor::from_weights(dev, &[path.to_path_buf()], LoadOptions::default())?.0)
    }

    /// Loads any weights [`published::load`] reads (a dino-sd checkpoint, the authors' runner
    /// files, Depth Anything as a per-view model; files, folders or hub repo ids), with the input
    /// size and recipe they record or imply. Returns the load's notes for the user too.
    pub fn from_weights(
        dev: &Device,
        args: &[std::path::PathBuf],
        opts: LoadOptions,
    ) -> Result<(Predictor, Vec<String>)> {
        let loaded = published::load(dev, args, opts)?;
        let mut p = Predictor::with_network(dev, loaded.network);
        p.input = loaded
            .input_size
            .and_then(|(h, w)| InputSize::fixed(h, w).ok())
            .unwrap_or(InputSize::Auto);
        p.recipe = loaded.recipe;
        Ok((p, loaded.notes))
    }

    pub fn device(&self) -> &Device {
        &self.device
    }
    /// The DINO-SD model (None for a per-view model).
    pub fn model(&self) -> Option<&DinoSd> {
        match &self.model {
            Network::Surround(m) => Some(m),
            Network::PerView(_) => None,
        }
    }
    pub fn network(&self) -> &Network {
        &self.model
    }
    /// The network, without its test-time settings.
    pub fn into_network(self) -> Network {
        self.model
    }
    /// The DINO-SD model, without its test-time settings (None for a per-view model).
    pub fn into_model(self) -> Option<DinoSd> {
        match self.model {
            Network::Surround(m) => Some(m),
            Network::PerView(_) => None,
        }
    }
    pub fn pipeline(&self) -> Pipeline {
        self.pipeline
    }
    pub fn input(&self) -> InputSize {
        self.input
    }
    pub fn fit(&self) -> Fit {
        self.fit
    }
    pub fn flip_tta(&self) -> bool {
        self.flip_tta
    }
    /// The recipe the checkpoint was trained with (None for a model built in code).
    pub fn recipe(&self) -> Option<crate::config::Recipe> {
        self.recipe
    }

    pub fn with_pipeline(mut self, pipeline: Pipeline) -> Self {
        self.pipeline = pipeline;
        self
    }

    pub fn with_input(mut self, input: InputSize) -> Self {
        self.input = input;
        self
    }

    pub fn with_fit(mut self, fit: Fit) -> Self {
        self.fit = fit;
        self
    }

    pub fn with_flip_tta(mut self, on: bool) -> Self {
        self.flip_tta = on;
        self
    }

    /// The (height, width) the model sees and the region of each image it shows, for images of
    /// `width` x `height`.
    pub fn plan(&self, width: u32, height: u32) -> Result<((usize, usize), Region)> {
        let hw = self
            .input
            .resolve(width as usize, height as usize, self.fit)?;
        Ok((hw, Region::new(width, height, hw, self.fit)))
    }

    /// Six views in [`Camera::RING`] order, all one size -> six depth maps in metres at that size.
    pub fn predict(&self, views: &[RgbImage]) -> Result<Vec<DepthMap>> {
        let names: Vec<&str> = Camera::RING.iter().map(|c| c.name()).collect();
        let (width, height) = check_views(&names, views)?;
        let ((mh, mw), region) = self.plan(width, height)?;
        let inputs: Vec<RgbImage> = views
            .iter()
            .map(|v| fit::to_model_input(&self.pipeline.apply(v), region, (mh, mw)))
            .collect();
        let depth = self.depth(&inputs)?;
        Ok(depth
            .chunks_exact(mh * mw)
            .map(|d| {
                let inside =
                    fit::resize_bilinear(d, mw, mh, region.width as usize, region.height as usize);
                paste(inside, region, width, height)
            })
            .collect())
    }

    /// Model-size views (6, h, w) -> depth in metres, six row-major (h, w) maps back to back:
    /// the disparity (fused with the mirrored views' under flip TTA) turned into depth on the
    /// device (`DinoSd::depth`), one readback.
    fn depth(&self, inputs: &[RgbImage]) -> Result<Vec<f32>> {
        let (h, w) = (inputs[0].height() as usize, inputs[0].width() as usize);
        let mut px = Vec::with_capacity(2 * VIEWS * 3 * h * w);
        to_chw(inputs, &mut px);
        if self.flip_tta {
            let flipped: Vec<RgbImage> = inputs
                .iter()
                .map(image::imageops::flip_horizontal)
                .collect();
            to_chw(&flipped, &mut px);
        }
        let n = px.len() / (3 * h * w);
        let _guard = no_grad();
        let x = Tensor::from_slice(&self.device, &px, &[n, 3, h, w])?;
        let disp = match &self.model {
            Network::Surround(m) => m.forward(&x, false)?,
            Network::PerView(m) => per_view_disparity(m, &x)?,
        };
        let disp = match self.flip_tta {
            true => fit::fuse_flipped(&disp.slice(0, 0, VIEWS), &disp.slice(0, VIEWS, 2 * VIEWS))?,
            false => disp,
        };
        match &self.model {
            Network::Surround(m) => m.depth(&disp).to_vec(),
            // Inverse depth to depth, kept finite where the relative disparity is 0.
            Network::PerView(_) => disp.clamp(1e-6, f32::MAX).powf(-1.0).to_vec(),
        }
    }
}

/// A per-view model's inverse depth (N, 1, H, W) for views (N, 3, H, W) in [0, 1]: ImageNet
/// normalisation (Depth Anything's input), the model on each view, and for a metric model the
/// reciprocal of its depth, so that flip fusion works on inverse depth for both kinds.
fn per_view_disparity(m: &PerView, x: &Tensor) -> Result<Tensor> {
    let out = m
        .model
        .forward(&crate::model::dinosd::imagenet_normalize(x)?)?;
    let (n, h, w) = (out.dim(0), out.dim(1), out.dim(2));
    let out = out.reshape(&[n, 1, h, w]);
    Ok(match m.metric {
        true => out.clamp(1e-6, f32::MAX).powf(-1.0),
        false => out,
    })
}

/// A region-sized map placed into a `width` x `height` map of zeros (invalid).
fn paste(inside: Vec<f32>, r: Region, width: u32, height: u32) -> DepthMap {
    if (r.width, r.height) == (width, height) {
        return DepthMap::from_vec(width as usize, height as usize, inside);
    }
    let mut out = DepthMap::zeros(width as usize, height as usize);
    for (row, chunk) in inside.chunks_exact(r.width as usize).enumerate() {
        let start = (r.y as usize + row) * width as usize + r.x as usize;
        out.data[start..start + chunk.len()].copy_from_slice(chunk);
    }
    out
}
