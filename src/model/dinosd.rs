//! DINO-SD (paper `dino-sd.tex`; the authors' code): a DINOv2 encoder, the Depth Anything DPT neck with
//! M-DPT cross-view attention on chosen levels (by default the resample x1 and x0.5 levels, fed by
//! the two deepest blocks), DPT fusion and a sigmoid disparity head.
//!
//! Shapes: B samples, V = 6 views in ring order, 3 x H x W pixels (multiples of 14), the views of a
//! sample consecutive on the batch axis (B*V, ...). Checkpoint keys: `backbone.*` (DINOv2 hub names),
//! `neck.*` and `head.*` (Depth Anything names), `mdpt.<level>.*` (the attention blocks).

use super::config::{Dinov2Config, DptConfig};
use super::dinov2::check_input_size;
use super::dpt::{DepthAnything, HeadOutput};
use super::mdpt::{AttentionMode, CrossView};
use crate::data::sample::VIEWS;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::nn::vars::Record;
use crate::nn::{Named, Vars};
use crate::tensor::Tensor;
use crate::weights::WeightStore;
use serde::{Deserialize, Serialize};

/// ImageNet statistics (dinov2/data/transforms.py).
pub const IMAGENET_MEAN: [f32; 3] = [0.485, 0.456, 0.406];
pub const IMAGENET_STD: [f32; 3] = [0.229, 0.224, 0.225];

#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
#[serde(deny_unknown_fields, default)]
pub struct DinoSdConfig {
    /// Encoder preset (vits14, vitb14, vitl14, vitg14, with `_reg`), or "custom" with the fields below.
    pub encoder: String,
    pub hidden_size: usize,
    pub layers: usize,
    pub heads: usize,
    pub image_size: usize,
    /// Neck widths per level (DINO-SD dpt_decoder_adj.py hard-codes [256, 512, 1024, 1024]).
    pub neck: Vec<usize>,
    pub features: usize,
    pub head_hidden: usize,
    /// Levels (0 = x4, 1 = x2, 2 = x1, 3 = x0.5) that get cross-view attention.
    pub attention_levels: Vec<usize>,
    pub attention: AttentionMode,
    pub attention_heads: usize,
    pub min_depth: f32,
    pub max_depth: f32,
    /// BatchNorm in the fusion residual units (the authors' code).
    pub batch_norm: bool,
    /// ImageNet normalisation of the [0, 1] input (the paper); the authors' code feeds raw [0, 1].
    pub normalize: bool,
    /// Activation checkpointing of every encoder block while training: about a third more encoder
    /// FLOPs for keeping one activation per block instead of about twenty.
    pub checkpoint_blocks: bool,
    /// While training, store the activations the backward pass reads as IEEE f16 (half the bytes;
    /// the forward, parameters, gradients and optimizer state stay f32).
    pub f16_saved: bool,
    /// Images per pass of the parts that treat images independently: the encoder, and the
    /// decoder's levels finer than the first with cross-view attention with the head. 0: as many
    /// as keep each part's largest tensor within one storage binding of the adapter (all of them
    /// where they fit). Fewer per pass hold less memory at once.
    pub views_per_pass: usize,
}

/// The paper recipe's model (`Recipe::Paper.defaults().model` is this).
impl Default for DinoSdConfig {
    fn default() -> Self {
        DinoSdConfig {
            encoder: "vitb14".into(),
            hidden_size: 768,
            layers: 12,
            heads: 12,
            image_size: 518,
            neck: vec![256, 512, 1024, 1024],
            features: 256,
            head_hidden: 32,
            attention_levels: vec![2, 3],
            attention: AttentionMode::Adjacent,
            attention_heads: 8,
            min_depth: 0.1,
            max_depth: 80.0,
            batch_norm: false,
            normalize: true,
            checkpoint_blocks: false,
            f16_saved: false,
            views_per_pass: 0,
        }
    }
}

impl DinoSdConfig {
    /// A tiny configuration for tests and the demo (2-layer, 32-wide encoder).
    pub fn tiny() -> Self {
        DinoSdConfig {
            encoder: "custom".into(),
            hidden_size: 32,
            layers: 4,
            heads: 2,
            image_size: 56,
            neck: vec![8, 16, 32, 32],
            features: 16,
            head_hidden: 8,
            attention_heads: 2,
            ..Default::default()
        }
    }

    pub fn encoder_config(&self) -> Result<Dinov2Config> {
        let mut c = if self.encoder == "custom" {
            let mut c = Dinov2Config::vits14();
            c.hidden_size = self.hidden_size;
            c.num_hidden_layers = self.layers;
            c.num_attention_heads = self.heads;
            c.image_size = self.image_size;
            c
        } else {
            Dinov2Config::by_name(&self.encoder)?
        };
        if c.num_attention_heads == 0 || c.hidden_size % c.num_attention_heads != 0 {
            return Err(Error::Config(format!(
                "hidden_size {} not divisible by heads {}",
                c.hidden_size, c.num_attention_heads
            )));
        }
        // get_intermediate_layers(x, 4): the last four blocks (hidden_states indices L-3..=L).
        let l = c.num_hidden_layers;
        if l < 4 {
            return Err(Error::Config(format!(
                "DINO-SD decodes the last 4 encoder blocks; the encoder has only {l} layers"
            )));
        }
        c.out_indices = (l - 3..=l).collect();
        Ok(c)
    }

    pub fn dpt_config(&self, hidden: usize) -> DptConfig {
        DptConfig {
            reassemble_hidden_size: hidden,
            reassemble_factors: vec![4.0, 2.0, 1.0, 0.5],
            neck_hidden_sizes: self.neck.clone(),
            fusion_hidden_size: self.features,
            head_hidden_size: self.head_hidden,
            head_in_index: -1,
            metric: false,
            max_depth: 1.0,
            patch_size: 14,
            use_bn: self.batch_norm,
        }
    }

    pub fn validate(&self) -> Result<()> {
        if self.neck.len() != 4 {
            return Err(Error::Config(format!(
                "neck needs 4 widths (x4, x2, x1, x0.5 levels), got {:?}",
                self.neck
            )));
        }
        if let Some(l) = self.attention_levels.iter().find(|&&l| l > 3) {
            return Err(Error::Config(format!(
                "attention level {l} does not exist (levels are 0..=3)"
            )));
        }
        if self.attention != AttentionMode::None
            && (self.attention_heads == 0 || self.features % self.attention_heads != 0)
        {
            return Err(Error::Config(format!(
                "features {} not divisible by attention_heads {}",
                self.features, self.attention_heads
            )));
        }
        if !(self.min_depth > 0.0 && self.max_depth > self.min_depth) {
            return Err(Error::Config(format!(
                "need 0 < min_depth < max_depth, got {} and {}",
                self.min_depth, self.max_depth
            )));
        }
        Ok(())
    }
}

/// (N, 3, H, W) in [0, 1] -> ImageNet-normalised, the statistics uploaded once per device.
pub fn imagenet_normalize(pixels: &Tensor) -> Result<Tensor> {
    let dev = pixels.device();
    let stat = |name: &str, v: [f32; 3]| {
        Tensor::constant(dev, name, || Tensor::from_slice(dev, &v, &[1, 3, 1, 1]))
    };
    let mean = stat("imagenet mean", IMAGENET_MEAN)?;
    let std = stat("imagenet std", IMAGENET_STD)?;
    Ok(pixels.sub(&mean).div(&std))
}

pub struct DinoSd {
    pub cfg: DinoSdConfig,
    pub dpt: DepthAnything,
    /// Per level, its cross-view block.
    pub mdpt: Vec<Option<CrossView>>,
    /// What the load took: parameters and buffers under their checkpoint keys.
    record: Record,
}

/// disp in [0, 1] -> depth = 1 / (1/max + (1/min - 1/max) disp) (Monodepth2 disp_to_depth).
pub fn disp_to_depth(disp: &Tensor, min: f32, max: f32) -> Tensor {
    let (a, b) = (1.0 / max, 1.0 / min - 1.0 / max);
    disp.affine(b, a).powf(-1.0)
}

/// `f` over passes of at most `per` of `n` images (`f` gets the slicer of its pass), each of its
/// outputs concatenated over the passes along the batch (one pass: `f`'s outputs themselves).
fn by_passes(
    n: usize,
    per: usize,
    f: impl Fn(&dyn Fn(&Tensor) -> Tensor) -> Result<Vec<Tensor>>,
) -> Result<Vec<Tensor>> {
    let mut passes = Vec::new();
    for start in (0..n).step_by(per.max(1)) {
        let end = (start + per).min(n);
        let part = |t: &Tensor| match (start, end) == (0, n) {
            true => t.clone(),
            false => t.slice(0, start, end),
        };
        passes.push(f(&part)?);
    }
    if passes.len() == 1 {
        return Ok(passes.pop().expect("one pass"));
    }
    Ok((0..passes[0].len())
        .map(|i| {
            let outs: Vec<Tensor> = passes.iter().map(|p| p[i].clone()).collect();
            Tensor::concat(&outs, 0)
        })
        .collect())
}

impl DinoSd {
    /// Builds the model from `ws`. Keys `ws` lacks under `mdpt.` (or anywhere, for a fresh store)
    /// are initialised as the store allows.
    pub fn load(ws: &WeightStore, dev: &Device, cfg: &DinoSdConfig) -> Result<DinoSd> {
        cfg.validate()?;
        let ec = cfg.encoder_config()?;
        let vars = Vars::new(ws, dev);
        let mut dpt = DepthAnything::from_vars(&vars, &ec, &cfg.dpt_config(ec.hidden_size))?;
        dpt.backbone.checkpoint_blocks = cfg.checkpoint_blocks;
        let mdpt = (0..4)
            .map(|l| {
                let mode = match cfg.attention_levels.contains(&l) {
                    true => cfg.attention,
                    false => AttentionMode::None,
                };
                let v = vars.pp("mdpt").pp(l);
                CrossView::load(&v, mode, cfg.features, cfg.attention_heads)
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(DinoSd {
            cfg: cfg.clone(),
            dpt,
            mdpt,
            record: vars.record(),
        })
    }

    /// A freshly initialised model.
    pub fn fresh(dev: &Device, cfg: &DinoSdConfig, seed: u64) -> Result<DinoSd> {
        DinoSd::load(&WeightStore::fresh(seed), dev, cfg)
    }

    /// pixels (B*6, 3, H, W) in [0, 1] -> disparity (B*6, 1, H, W) in (0, 1).
    pub fn forward(&self, pixels: &Tensor, training: bool) -> Result<Tensor> {
        let (n, h, w) = (pixels.dim(0), pixels.dim(2), pixels.dim(3));
        if n % VIEWS != 0 {
            return Err(Error::Config(format!(
                "DINO-SD takes batches of {VIEWS} views per sample, got {n} images"
            )));
        }
        check_input_size(h, w, 14)?;
        let _half = (training && self.cfg.f16_saved).then(crate::tensor::save_f16);
        let x = match self.cfg.normalize {
            true => imagenet_normalize(pixels)?,
            false => pixels.clone(),
        };
        let feats = self.features(&x)?;
        let grid = (feats[0].dim(2), feats[0].dim(3));
        let sizes: Vec<(usize, usize)> = (0..feats.len())
            .map(|l| self.dpt.level_size(l, grid))
            .collect();
        // The levels from the finest one with cross-view attention up take all views at once; the
        // finer ones are independent per view and run in chunks of views small enough for the
        // adapter's binding limit (all at once where they fit). BatchNorm in training mode needs
        // the whole batch's statistics, so it never splits.
        let split = (0..feats.len())
            .find(|&l| self.mdpt[l].is_some())
            .unwrap_or(feats.len());
        let per = match (training && self.cfg.batch_norm, self.cfg.views_per_pass) {
            (true, _) => n,
            (false, 0) => self.decoder_views_per_pass(pixels.device(), h, w, &sizes),
            (false, v) => v,
        };
        let mut coarse = Vec::new();
        for l in split..feats.len() {
            let level = self.dpt.neck_level(l, &feats[l]);
            coarse.push(match &self.mdpt[l] {
                Some(b) => b.forward(&level)?,
                None => level,
            });
        }
        let above = self
            .dpt
            .fuse_levels(None, split, &coarse, &sizes, training)?;
        by_passes(n, per, |part| {
            let fine: Vec<Tensor> = (0..split)
                .map(|l| self.dpt.neck_level(l, &part(&feats[l])))
                .collect();
            let fused = self
                .dpt
                .fuse_levels(above.as_ref().map(part), 0, &fine, &sizes, training)?
                .expect("at least one level");
            Ok(vec![self.head_disparity(&fused, h, w)?])
        })
        .map(|mut d| d.pop().expect("the disparity"))
    }

    /// The encoder's features of (N, 3, H, W) in passes of as many images as keep its largest
    /// tensors (the MLP's hidden and the qkv activations) within one storage binding.
    fn features(&self, x: &Tensor) -> Result<Vec<Tensor>> {
        let n = x.dim(0);
        let per = match self.cfg.views_per_pass {
            0 => {
                let ec = &self.dpt.backbone.cfg;
                let p = ec.patch_size;
                let tokens = 1 + ec.num_register_tokens + (x.dim(2) / p) * (x.dim(3) / p);
                let widest = ec.mlp_hidden().max(3 * ec.hidden_size);
                let per_image = 4 * (tokens * widest) as u64;
                (x.device().max_binding_bytes() / per_image.max(1)).max(1) as usize
            }
            v => v,
        };
        // Even passes (18 images at 13 per pass run as 9 + 9).
        let per = n.div_ceil(n.div_ceil(per.min(n)));
        by_passes(n, per, |part| self.dpt.features(&part(x)))
    }

    /// The head on the finest fused map: disparity (B, 1, h, w) in (0, 1).
    fn head_disparity(&self, fused: &Tensor, h: usize, w: usize) -> Result<Tensor> {
        self.dpt.head.run(fused, (h, w), HeadOutput::Sigmoid)
    }

    /// Views per pass of the per-view part of the decoder: as many as keep its largest tensors
    /// (the head's half-width map at the input size, the fused maps at twice the finest level's
    /// size, the finest level) within one storage binding; at least one.
    fn decoder_views_per_pass(
        &self,
        dev: &Device,
        h: usize,
        w: usize,
        sizes: &[(usize, usize)],
    ) -> usize {
        let f = self.cfg.features;
        let (fh, fw) = sizes[0];
        let largest = [
            (f / 2).max(self.cfg.head_hidden) * h * w,
            f * 4 * fh * fw,
            self.cfg.neck[0].max(f) * fh * fw,
        ];
        let per_view = 4 * largest.into_iter().max().unwrap_or(1) as u64;
        (dev.max_binding_bytes() / per_view.max(1)).max(1) as usize
    }

    /// Depth in metres from a disparity.
    pub fn depth(&self, disp: &Tensor) -> Tensor {
        disp_to_depth(disp, self.cfg.min_depth, self.cfg.max_depth)
    }

    /// Trainable parameters: (is_encoder, name, tensor), in load order.
    pub fn params(&self) -> Vec<(bool, String, Tensor)> {
        self.record
            .params
            .iter()
            .map(|(n, t)| (crate::weights::is_backbone_key(n), n.clone(), t.clone()))
            .collect()
    }

    /// Non-trained state saved with checkpoints (BatchNorm running statistics).
    pub fn buffers(&self) -> Named {
        self.record.buffer_values()
    }
}
