//! The DPT decoder of Depth Anything V1/V2 (transformers `DepthAnythingForDepthEstimation` in
//! modeling_depth_anything.py, Depth-Anything's dpt.py): reassemble (1x1 projection, then x4 / x2
//! transposed conv, identity, or a stride-2 3x3 conv), 3x3 `convs` to the fusion width, four
//! fusion layers (residual conv units,
//! bilinear align_corners=True upsampling, 1x1 projection), and the head.
//!
//! Shapes: B batch, ph x pw patch grid, D backbone width, C_i neck widths, F fusion width.

use super::config::{Dinov2Config, DptConfig};
use super::dinov2::Dinov2;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::nn::vars::Record;
use crate::nn::{BatchNorm2d, Conv2d, ConvShape, ConvTranspose2d, Named, Vars};
use crate::ops::resample::{Interp, Resize};
use crate::tensor::Tensor;
use crate::weights::WeightStore;

pub enum Resample {
    Up(ConvTranspose2d),
    Identity,
    Down(Conv2d),
}

pub struct ReassembleLayer {
    pub projection: Conv2d,
    pub resize: Resample,
}

/// Pre-activation residual unit: x + conv2(relu(conv1(relu(x)))), with a BatchNorm after each conv
/// when `bn` (original DPT `use_bn=True`, as the DINO-SD code uses).
pub struct ResidualUnit {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    pub bn: Option<(BatchNorm2d, BatchNorm2d)>,
}

pub struct FusionLayer {
    pub projection: Conv2d,
    pub residual1: ResidualUnit,
    pub residual2: ResidualUnit,
}

/// The head's last activation.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum HeadOutput {
    /// Depth Anything's relative head.
    Relu,
    /// Depth Anything's metric head, and DINO-SD's disparity in (0, 1).
    Sigmoid,
}

pub struct Head {
    pub conv1: Conv2d,
    pub conv2: Conv2d,
    pub conv3: Conv2d,
    pub metric: bool,
    pub max_depth: f32,
    pub patch: usize,
}

pub struct DepthAnything {
    pub backbone: Dinov2,
    pub cfg: DptConfig,
    pub reassemble: Vec<ReassembleLayer>,
    pub convs: Vec<Conv2d>,
    pub fusion: Vec<FusionLayer>,
    pub head: Head,
    /// What the load took: parameters and BatchNorm buffers under their checkpoint keys.
    record: Record,
}

impl ResidualUnit {
    pub fn load(vars: &Vars, f: usize, bn: bool) -> Result<Self> {
        let bn = match bn {
            true => Some((
                BatchNorm2d::load(&vars.pp("batch_norm1"), f)?,
                BatchNorm2d::load(&vars.pp("batch_norm2"), f)?,
            )),
            false => None,
        };
        Ok(ResidualUnit {
            conv1: Conv2d::load(&vars.pp("convolution1"), ConvShape::same3(f, f))?,
            conv2: Conv2d::load(&vars.pp("convolution2"), ConvShape::same3(f, f))?,
            bn,
        })
    }
    pub fn forward(&self, x: &Tensor, training: bool) -> Tensor {
        let Some((b1, b2)) = &self.bn else {
            // Without BatchNorm the inner ReLU and the residual add are the convolutions' epilogues.
            let h = self.conv1.forward_relu(&x.relu());
            return self.conv2.forward_residual(&h, x);
        };
        let h = b1.forward(&self.conv1.forward(&x.relu()), training);
        x.add(&b2.forward(&self.conv2.forward(&h.relu()), training))
    }
}

impl FusionLayer {
    pub fn load(vars: &Vars, f: usize, bn: bool) -> Result<Self> {
        Ok(FusionLayer {
            projection: Conv2d::load(&vars.pp("projection"), ConvShape::point(f, f))?,
            residual1: ResidualUnit::load(&vars.pp("residual_layer1"), f, bn)?,
            residual2: ResidualUnit::load(&vars.pp("residual_layer2"), f, bn)?,
        })
    }

    /// (fused, residual feature, output size) -> the next fused map; size None upsamples x2.
    pub fn forward(
        &self,
        h: &Tensor,
        residual: Option<&Tensor>,
        size: Option<(usize, usize)>,
        training: bool,
    ) -> Result<Tensor> {
        let mut h = h.clone();
        if let Some(r) = residual {
            let r = if r.shape() != h.shape() {
                // transformers resizes the residual when shapes differ (align_corners False).
                r.interpolate(
                    Interp::Bilinear {
                        align_corners: false,
                    },
                    Resize::Size(h.dim(2), h.dim(3)),
                )?
            } else {
                r.clone()
            };
            h = h.add(&self.residual1.forward(&r, training));
        }
        let h = self.residual2.forward(&h, training);
        let resize = size.map_or(Resize::Scale(2.0, 2.0), |(a, b)| Resize::Size(a, b));
        Ok(self.projection.forward(&h.interpolate(
            Interp::Bilinear {
                align_corners: true,
            },
            resize,
        )?))
    }
}

impl Head {
    /// conv1 3x3 F -> F/2, conv2 3x3 -> the head width, conv3 1x1 -> 1.
    pub fn load(vars: &Vars, cfg: &DptConfig) -> Result<Self> {
        let (f, hh) = (cfg.fusion_hidden_size, cfg.head_hidden_size);
        Ok(Head {
            conv1: Conv2d::load(&vars.pp("conv1"), ConvShape::same3(f, f / 2))?,
            conv2: Conv2d::load(&vars.pp("conv2"), ConvShape::same3(f / 2, hh))?,
            conv3: Conv2d::load(&vars.pp("conv3"), ConvShape::point(hh, 1))?,
            metric: cfg.metric,
            max_depth: cfg.max_depth,
            patch: cfg.patch_size,
        })
    }

    /// fused (B, F, h, w) -> (B, 1, H, W) at `size` = (H, W): conv1, a bilinear resize
    /// (align_corners), conv2 with ReLU, conv3, then `out` (the ReLU fused into conv3).
    pub fn run(&self, x: &Tensor, size: (usize, usize), out: HeadOutput) -> Result<Tensor> {
        let y = self.conv1.forward(x).interpolate(
            Interp::Bilinear {
                align_corners: true,
            },
            Resize::Size(size.0, size.1),
        )?;
        let y = self.conv2.forward_relu(&y);
        Ok(match out {
            HeadOutput::Relu => self.conv3.forward_relu(&y),
            HeadOutput::Sigmoid => self.conv3.forward(&y).sigmoid(),
        })
    }

    /// fused (B, F, h, w) -> depth (B, ph*P, pw*P): Depth Anything's relative (ReLU) or metric
    /// (sigmoid) output times `max_depth`.
    pub fn forward(&self, x: &Tensor, ph: usize, pw: usize) -> Result<Tensor> {
        let out = match self.metric {
            true => HeadOutput::Sigmoid,
            false => HeadOutput::Relu,
        };
        let size = (ph * self.patch, pw * self.patch);
        Ok(self.run(x, size, out)?.scale(self.max_depth).squeeze(1))
    }
}

fn out_indices(bc: &serde_json::Value) -> Result<Vec<usize>> {
    if let Some(a) = bc.get("out_indices").and_then(|v| v.as_array()) {
        return a
            .iter()
            .map(|x| x.as_u64().map(|n| n as usize))
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| Error::Config("out_indices must be integers".into()));
    }
    if let Some(a) = bc.get("out_features").and_then(|v| v.as_array()) {
        return a
            .iter()
            .map(|x| {
                x.as_str()
                    .and_then(|s| s.strip_prefix("stage"))
                    .and_then(|n| n.parse().ok())
            })
            .collect::<Option<Vec<_>>>()
            .ok_or_else(|| {
                Error::Config("out_features must be stage names like \"stage9\"".into())
            });
    }
    Err(Error::Config(
        "backbone_config has neither out_indices nor out_features".into(),
    ))
}

impl DepthAnything {
    /// Configs from a transformers `DepthAnythingForDepthEstimation` config.json.
    pub fn configs(json: &serde_json::Value) -> Result<(Dinov2Config, DptConfig)> {
        let bc = json
            .get("backbone_config")
            .ok_or_else(|| Error::Config("no backbone_config".into()))?;
        let mut dc = Dinov2Config::from_json(bc)?;
        dc.out_indices = out_indices(bc)?;
        let cfg = DptConfig::from_json(json)?;
        if dc.out_indices.len() != cfg.neck_hidden_sizes.len() {
            return Err(Error::Config(format!(
                "{} backbone out_indices for {} neck levels",
                dc.out_indices.len(),
                cfg.neck_hidden_sizes.len()
            )));
        }
        Ok((dc, cfg))
    }

    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        dc: &Dinov2Config,
        cfg: &DptConfig,
    ) -> Result<Self> {
        Self::from_vars(&Vars::new(ws, dev), dc, cfg)
    }

    /// Loads from the path `vars` (transformers' `DepthAnythingForDepthEstimation` keys under it).
    pub fn from_vars(vars: &Vars, dc: &Dinov2Config, cfg: &DptConfig) -> Result<Self> {
        let backbone = Dinov2::from_vars(&vars.pp("backbone"), dc)?;
        let neck = vars.pp("neck");
        let reassemble = Self::load_reassemble(&neck.pp("reassemble_stage.layers"), cfg)?;
        let f = cfg.fusion_hidden_size;
        let convs = cfg
            .neck_hidden_sizes
            .iter()
            .enumerate()
            .map(|(i, &c)| Conv2d::load(&neck.pp("convs").pp(i), ConvShape::same3(c, f).no_bias()))
            .collect::<Result<Vec<_>>>()?;
        let fusion = (0..cfg.neck_hidden_sizes.len())
            .map(|j| FusionLayer::load(&neck.pp("fusion_stage.layers").pp(j), f, cfg.use_bn))
            .collect::<Result<Vec<_>>>()?;
        let head = Head::load(&vars.pp("head"), cfg)?;
        Ok(DepthAnything {
            backbone,
            cfg: cfg.clone(),
            reassemble,
            convs,
            fusion,
            head,
            record: vars.record(),
        })
    }

    /// The reassemble stage: per level a 1x1 projection to its width, then x4 / x2 transposed
    /// convolution, identity, or a stride-2 3x3 convolution.
    fn load_reassemble(vars: &Vars, cfg: &DptConfig) -> Result<Vec<ReassembleLayer>> {
        let levels = cfg.neck_hidden_sizes.iter().zip(&cfg.reassemble_factors);
        let mut out = Vec::new();
        for (i, (&c, &factor)) in levels.enumerate() {
            let v = vars.pp(i);
            let projection = Conv2d::load(
                &v.pp("projection"),
                ConvShape::point(cfg.reassemble_hidden_size, c),
            )?;
            let resize = if factor > 1.0 {
                Resample::Up(ConvTranspose2d::load(&v.pp("resize"), c, factor as usize)?)
            } else if factor == 1.0 {
                Resample::Identity
            } else {
                let down = ConvShape::same3(c, c).stride((1.0 / factor) as usize);
                Resample::Down(Conv2d::load(&v.pp("resize"), down)?)
            };
            out.push(ReassembleLayer { projection, resize });
        }
        Ok(out)
    }

    /// The backbone's feature maps as DPT takes them: stage outputs, final-normed, CLS dropped,
    /// as (B, D, ph, pw).
    pub fn features(&self, pixels: &Tensor) -> Result<Vec<Tensor>> {
        let out = self.backbone.forward(pixels)?;
        let (b, p) = (pixels.dim(0), self.backbone.cfg.patch_size);
        let (ph, pw) = (pixels.dim(2) / p, pixels.dim(3) / p);
        let d = self.backbone.cfg.hidden_size;
        let skip = 1 + self.backbone.cfg.num_register_tokens;
        self.backbone
            .cfg
            .out_indices
            .iter()
            .map(|&i| {
                let hs = out.hidden_states.get(i).ok_or_else(|| {
                    Error::Config(format!(
                        "out index {i} beyond {} hidden states",
                        out.hidden_states.len()
                    ))
                })?;
                let t = self.backbone.layernorm.forward(hs);
                Ok(t.slice(1, skip, skip + ph * pw)
                    .permute(&[0, 2, 1])
                    .reshape(&[b, d, ph, pw]))
            })
            .collect()
    }

    /// BatchNorm running statistics of the fusion stage, under their checkpoint keys.
    pub fn buffers(&self) -> Named {
        self.record.buffer_values()
    }

    /// Reassembled and 3x3-projected neck levels, finest first: each (B, F, h_i, w_i).
    pub fn neck_levels(&self, feats: &[Tensor]) -> Vec<Tensor> {
        (0..feats.len())
            .map(|l| self.neck_level(l, &feats[l]))
            .collect()
    }

    /// Neck level `l` (0 the finest) of the encoder feature `x` (B, D, h, w).
    pub fn neck_level(&self, l: usize, x: &Tensor) -> Tensor {
        let r = &self.reassemble[l];
        let y = r.projection.forward(x);
        let y = match &r.resize {
            Resample::Up(t) => t.forward(&y),
            Resample::Identity => y,
            Resample::Down(c) => c.forward(&y),
        };
        self.convs[l].forward(&y)
    }

    /// The (h, w) of neck level `l` for a patch grid (gh, gw): the reassemble stage's x4, x2, x1
    /// and stride-2 3x3 (padding 1) resampling.
    pub fn level_size(&self, l: usize, (gh, gw): (usize, usize)) -> (usize, usize) {
        match &self.reassemble[l].resize {
            Resample::Up(t) => (gh * t.stride, gw * t.stride),
            Resample::Identity => (gh, gw),
            Resample::Down(c) => (
                (gh + 2 * c.pad - 3) / c.stride + 1,
                (gw + 2 * c.pad - 3) / c.stride + 1,
            ),
        }
    }

    /// Fusion from the coarsest level up; returns the finest fused map.
    pub fn fuse(&self, levels: &[Tensor], training: bool) -> Result<Tensor> {
        let sizes: Vec<(usize, usize)> = levels.iter().map(|t| (t.dim(2), t.dim(3))).collect();
        let fused = self.fuse_levels(None, 0, levels, &sizes, training)?;
        Ok(fused.expect("at least one level"))
    }

    /// The fusion layers of neck levels `first ..` (`levels`, finest first) from the coarsest
    /// down, continuing from the fused map of the level above them (`above`; None where they
    /// include the coarsest). `sizes`: every level's (h, w), for the upsampling targets.
    pub fn fuse_levels(
        &self,
        above: Option<Tensor>,
        first: usize,
        levels: &[Tensor],
        sizes: &[(usize, usize)],
        training: bool,
    ) -> Result<Option<Tensor>> {
        let mut fused = above;
        for (i, x) in levels.iter().enumerate().rev() {
            let l = first + i;
            let layer = &self.fusion[self.fusion.len() - 1 - l];
            let size = l.checked_sub(1).map(|m| sizes[m]);
            fused = Some(match &fused {
                None => layer.forward(x, None, size, training)?,
                Some(f) => layer.forward(f, Some(x), size, training)?,
            });
        }
        Ok(fused)
    }

    /// pixels (B, 3, H, W) -> predicted depth (B, H, W).
    pub fn forward(&self, pixels: &Tensor) -> Result<Tensor> {
        let p = self.backbone.cfg.patch_size;
        let (ph, pw) = (pixels.dim(2) / p, pixels.dim(3) / p);
        let levels = self.neck_levels(&self.features(pixels)?);
        if self.cfg.head_in_index != -1 {
            return Err(Error::Config(format!(
                "head_in_index {} is not supported (Depth Anything uses -1)",
                self.cfg.head_in_index
            )));
        }
        self.head.forward(&self.fuse(&levels, false)?, ph, pw)
    }

    /// The parameters under their checkpoint keys, in load order.
    pub fn params(&self) -> Named {
        self.record.params.clone()
    }
}
