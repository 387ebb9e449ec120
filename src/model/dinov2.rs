//! DINOv2 ViT (facebookresearch/dinov2, transformers `Dinov2Model`): patch embedding, CLS token,
//! interpolated position embeddings, optional register tokens, pre-norm blocks with LayerScale, final
//! LayerNorm. One struct per checkpoint module; names follow the hub keys (facebookresearch/dinov2
//! vision_transformer.py and transformers modeling_dinov2.py).
//!
//! Shapes: B batch, 3 x H x W pixels, P patch (14), h = H/P, w = W/P, N = h*w patches,
//! T = 1 + R + N tokens (R registers), D embed dim, Hd heads, d = D/Hd head dim.

use super::config::{Dinov2Config, PosInterp};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::nn::{LayerNorm, Linear, Named, Vars};
use crate::ops::resample::{Interp, Resize};
use crate::tensor::Tensor;
use crate::weights::WeightStore;

pub struct Embeddings {
    pub cls_token: Tensor,               // (1, 1, D)
    pub register_tokens: Option<Tensor>, // (1, R, D)
    pub position_embeddings: Tensor,     // (1, 1 + M*M, D)
    pub patch_weight: Tensor,            // (D, 3, P, P)
    pub patch_bias: Tensor,              // (D)
}

#[derive(Clone)]
pub enum Mlp {
    Gelu {
        fc1: Linear,
        fc2: Linear,
    },
    /// SwiGLU: silu(x W_gate) * (x W_up), then W_out, with separate `gate_proj` / `up_proj`
    /// (transformers' newer in-memory names).
    SwiGlu {
        gate: Linear,
        up: Linear,
        out: Linear,
    },
    /// SwiGLU with the hub's fused `weights_in` [2h, d] (gate rows, then up rows), as stored.
    SwiGluFused {
        gate_up: Linear,
        out: Linear,
    },
}

/// The attention's input projections, as the checkpoint stores them.
#[derive(Clone)]
pub enum Qkv {
    /// transformers: `attention.attention.{query,key,value}`, each [D, D].
    Separate {
        query: Linear,
        key: Linear,
        value: Linear,
    },
    /// facebookresearch/dinov2: one `attn.qkv` [3D, D], rows query, key, value.
    Fused(Linear),
}

#[derive(Clone)]
pub struct Layer {
    pub norm1: LayerNorm,
    pub qkv: Qkv,
    pub out: Linear,
    pub layer_scale1: Tensor, // (D)
    pub norm2: LayerNorm,
    pub mlp: Mlp,
    pub layer_scale2: Tensor,
}

pub struct Dinov2 {
    pub cfg: Dinov2Config,
    pub embeddings: Embeddings,
    pub layers: Vec<Layer>,
    pub layernorm: LayerNorm,
    /// Activation checkpointing per block while training (`Tensor::checkpoint`): each block keeps
    /// only its input for the backward pass and is recomputed there.
    pub checkpoint_blocks: bool,
    /// The parameters under their checkpoint keys, as the load took them.
    params: Named,
}

/// What a forward pass returns (transformers' `BaseModelOutputWithPooling` with hidden states).
pub struct Dinov2Output {
    /// Final-normed tokens (B, T, D).
    pub last_hidden_state: Tensor,
    /// The normed CLS token (B, D).
    pub pooler_output: Tensor,
    /// Embeddings, then every block's output (un-normed): L + 1 tensors of (B, T, D).
    pub hidden_states: Vec<Tensor>,
}

/// Checks that a side is a multiple of the patch size, naming the nearest valid sizes otherwise.
pub fn check_input_size(h: usize, w: usize, patch: usize) -> Result<()> {
    if h % patch == 0 && w % patch == 0 && h > 0 && w > 0 {
        return Ok(());
    }
    let lo = |x: usize| (x / patch).max(1) * patch;
    let hi = |x: usize| x.div_ceil(patch).max(1) * patch;
    Err(Error::InputSize {
        h,
        w,
        patch,
        lo_h: lo(h),
        lo_w: lo(w),
        hi_h: hi(h),
        hi_w: hi(w),
    })
}

fn load_mlp(vars: &Vars, cfg: &Dinov2Config) -> Result<Mlp> {
    let (d, h) = (cfg.hidden_size, cfg.mlp_hidden());
    if !cfg.use_swiglu_ffn {
        return Ok(Mlp::Gelu {
            fc1: Linear::load(&vars.pp("fc1"), d, h, true)?,
            fc2: Linear::load(&vars.pp("fc2"), h, d, true)?,
        });
    }
    let out = Linear::load(&vars.pp("weights_out"), h, d, true)?;
    if vars.contains("gate_proj.weight") {
        let gate = Linear::load(&vars.pp("gate_proj"), d, h, true)?;
        let up = Linear::load(&vars.pp("up_proj"), d, h, true)?;
        return Ok(Mlp::SwiGlu { gate, up, out });
    }
    // transformers' fused input projection, kept as stored: [2h, d], gate rows first.
    let gate_up = Linear::load(&vars.pp("weights_in"), d, 2 * h, true)?;
    Ok(Mlp::SwiGluFused { gate_up, out })
}

impl Layer {
    fn load(vars: &Vars, cfg: &Dinov2Config) -> Result<Layer> {
        let (d, eps, qb) = (cfg.hidden_size, cfg.layer_norm_eps, cfg.qkv_bias);
        let att = vars.pp("attention.attention");
        let qkv = match att.contains("qkv.weight") {
            true => Qkv::Fused(Linear::load(&att.pp("qkv"), d, 3 * d, qb)?),
            false => Qkv::Separate {
                query: Linear::load(&att.pp("query"), d, d, qb)?,
                key: Linear::load(&att.pp("key"), d, d, qb)?,
                value: Linear::load(&att.pp("value"), d, d, qb)?,
            },
        };
        Ok(Layer {
            norm1: LayerNorm::load(&vars.pp("norm1"), d, eps)?,
            qkv,
            out: Linear::load(&vars.pp("attention.output.dense"), d, d, true)?,
            layer_scale1: vars.get("layer_scale1.lambda1", &[d])?,
            norm2: LayerNorm::load(&vars.pp("norm2"), d, eps)?,
            mlp: load_mlp(&vars.pp("mlp"), cfg)?,
            layer_scale2: vars.get("layer_scale2.lambda1", &[d])?,
        })
    }

    /// x (B, T, D) -> (B, T, D): x + ls1 * attn(norm1 x), then + ls2 * mlp(norm2 x).
    pub fn forward(&self, x: &Tensor, heads: usize) -> Tensor {
        let (b, t, d) = (x.dim(0), x.dim(1), x.dim(2));
        let hd = d / heads;
        // Query, key and value in one product (separate weights stacked by a graph node), whose
        // heads the attention kernel reads in place.
        let stacked;
        let proj = match &self.qkv {
            Qkv::Fused(l) => l,
            Qkv::Separate { query, key, value } => {
                stacked = Linear::stacked(&[query, key, value]);
                &stacked
            }
        };
        let qkv = proj
            .forward(&self.norm1.forward(x))
            .reshape(&[b, t, 3, heads, hd]); // (B, T, 3, Hd, d)
        let part = |i: usize| {
            qkv.slice(2, i, i + 1)
                .reshape(&[b, t, heads, hd])
                .permute(&[0, 2, 1, 3])
        }; // (B, Hd, T, d)
        let o = part(0).attention(&part(1), &part(2), 1.0 / (hd as f32).sqrt()); // (B, Hd, T, d)
        let o = o.permute(&[0, 2, 1, 3]).reshape(&[b, t, d]);
        // Each branch's LayerScale and residual add are folded into its last product.
        let x = self.out.forward_scaled_residual(&o, &self.layer_scale1, x);
        let y = self.norm2.forward(&x);
        let (h, last) = match &self.mlp {
            Mlp::Gelu { fc1, fc2 } => (fc1.forward_gelu(&y), fc2),
            Mlp::SwiGlu { gate, up, out } => {
                let g = gate.forward(&y);
                (g.mul(&g.sigmoid()).mul(&up.forward(&y)), out)
            }
            Mlp::SwiGluFused { gate_up, out } => {
                let gu = gate_up.forward(&y);
                let h = gu.dim(gu.rank() - 1) / 2;
                let (g, u) = (
                    gu.slice(gu.rank() - 1, 0, h),
                    gu.slice(gu.rank() - 1, h, 2 * h),
                );
                (g.mul(&g.sigmoid()).mul(&u), out)
            }
        };
        last.forward_scaled_residual(&h, &self.layer_scale2, &x)
    }
}

impl Dinov2 {
    /// Loads from `ws` with key `prefix` ("" for Dinov2Model, "backbone." for Depth Anything).
    pub fn load(
        ws: &WeightStore,
        dev: &Device,
        cfg: &Dinov2Config,
        prefix: &str,
    ) -> Result<Dinov2> {
        Dinov2::from_vars(&Vars::new(ws, dev).prefixed(prefix), cfg)
    }

    /// Loads from the path `vars` (the keys of transformers' `Dinov2Model` under it).
    pub fn from_vars(vars: &Vars, cfg: &Dinov2Config) -> Result<Dinov2> {
        let mark = vars.mark();
        let (d, p) = (cfg.hidden_size, cfg.patch_size);
        let m = cfg.grid();
        let e = vars.pp("embeddings");
        let embeddings = Embeddings {
            cls_token: e.get("cls_token", &[1, 1, d])?,
            register_tokens: match cfg.num_register_tokens {
                0 => None,
                n => Some(e.get("register_tokens", &[1, n, d])?),
            },
            position_embeddings: e.get("position_embeddings", &[1, 1 + m * m, d])?,
            patch_weight: e.get(
                "patch_embeddings.projection.weight",
                &[d, cfg.num_channels, p, p],
            )?,
            patch_bias: e.get("patch_embeddings.projection.bias", &[d])?,
        };
        let layers = (0..cfg.num_hidden_layers)
            .map(|i| Layer::load(&vars.pp("encoder.layer").pp(i), cfg))
            .collect::<Result<Vec<_>>>()?;
        let layernorm = LayerNorm::load(&vars.pp("layernorm"), d, cfg.layer_norm_eps)?;
        Ok(Dinov2 {
            cfg: cfg.clone(),
            embeddings,
            layers,
            layernorm,
            checkpoint_blocks: false,
            params: vars.params_since(mark),
        })
    }

    /// Position embeddings for an h x w patch grid: (1, 1 + h*w, D).
    pub fn interpolate_pos_encoding(&self, h: usize, w: usize) -> Result<Tensor> {
        let pos = &self.embeddings.position_embeddings;
        let m = self.cfg.grid();
        let d = self.cfg.hidden_size;
        if h * w == m * m && h == w {
            return Ok(pos.clone());
        }
        let cls = pos.slice(1, 0, 1);
        let grid = pos
            .slice(1, 1, 1 + m * m)
            .reshape(&[1, m, m, d])
            .permute(&[0, 3, 1, 2]); // (1, D, M, M)
        let bicubic = Interp::Bicubic {
            align_corners: false,
        };
        let resized = match self.cfg.pos_interp {
            PosInterp::Size => grid.interpolate(bicubic, Resize::Size(h, w))?,
            PosInterp::ScaleOffset(off) => {
                let r = grid.interpolate(
                    bicubic,
                    Resize::Scale((h as f64 + off) / m as f64, (w as f64 + off) / m as f64),
                )?;
                assert_eq!(
                    &r.shape()[2..],
                    [h, w],
                    "scale-factor interpolation gave {:?} for a {h}x{w} grid",
                    r.shape()
                );
                r
            }
            PosInterp::SizeAntialias => {
                grid.interpolate(Interp::BicubicAntialias, Resize::Size(h, w))?
            }
        };
        let patches = resized.permute(&[0, 2, 3, 1]).reshape(&[1, h * w, d]);
        Ok(Tensor::concat(&[cls, patches], 1))
    }

    /// pixels (B, 3, H, W) -> tokens (B, T, D) before the first block.
    pub fn embed(&self, pixels: &Tensor) -> Result<Tensor> {
        let (b, h, w) = (pixels.dim(0), pixels.dim(2), pixels.dim(3));
        let p = self.cfg.patch_size;
        check_input_size(h, w, p)?;
        let d = self.cfg.hidden_size;
        let e = &self.embeddings;
        let patches = pixels.conv2d(&e.patch_weight, Some(&e.patch_bias), (p, p), (0, 0)); // (B, D, h, w)
        let (gh, gw) = (h / p, w / p);
        let patches = patches.reshape(&[b, d, gh * gw]).permute(&[0, 2, 1]); // (B, N, D)
        let cls = e.cls_token.expand(&[b, 1, d]);
        let x = Tensor::concat(&[cls, patches], 1).add(&self.interpolate_pos_encoding(gh, gw)?);
        Ok(match &e.register_tokens {
            Some(r) => {
                let reg = r.expand(&[b, self.cfg.num_register_tokens, d]);
                Tensor::concat(&[x.slice(1, 0, 1), reg, x.slice(1, 1, 1 + gh * gw)], 1)
            }
            None => x,
        })
    }

    pub fn forward(&self, pixels: &Tensor) -> Result<Dinov2Output> {
        let mut x = self.embed(pixels)?;
        let mut hidden_states = vec![x.clone()];
        let heads = self.cfg.num_attention_heads;
        for layer in &self.layers {
            x = if self.checkpoint_blocks {
                let layer = layer.clone();
                x.checkpoint(std::sync::Arc::new(move |t: &Tensor| {
                    layer.forward(t, heads)
                }))
            } else {
                layer.forward(&x, heads)
            };
            hidden_states.push(x.clone());
        }
        let last = self.layernorm.forward(&x);
        let pooler_output = last.slice(1, 0, 1).squeeze(1);
        Ok(Dinov2Output {
            last_hidden_state: last,
            pooler_output,
            hidden_states,
        })
    }

    /// The parameters under their checkpoint keys, in load order.
    pub fn params(&self) -> Named {
        self.params.clone()
    }
}
