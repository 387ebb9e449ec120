//! Model configurations: read from a Hugging Face `config.json` or built from presets.
//! Field names and defaults follow transformers' `Dinov2Config`, `Dinov2WithRegistersConfig` and
//! `DepthAnythingConfig` (configuration_dinov2.py, configuration_depth_anything.py); magic numbers
//! cite facebookresearch/dinov2.

use crate::error::{Error, Result};
use serde_json::Value;

/// How the position-embedding grid is resized for a new input size (dinov2 vision_transformer.py interpolate_pos_encoding).
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum PosInterp {
    /// Current transformers: bicubic to `size = (h, w)`, align_corners False.
    Size,
    /// Original DINOv2: bicubic by `scale_factor = ((h + offset) / M, (w + offset) / M)` (offset 0.1).
    ScaleOffset(f64),
    /// Register variants: antialiased bicubic to `size = (h, w)`.
    SizeAntialias,
}

#[derive(Clone, Debug)]
pub struct Dinov2Config {
    pub hidden_size: usize,
    pub num_hidden_layers: usize,
    pub num_attention_heads: usize,
    pub mlp_ratio: f64,
    pub image_size: usize,
    pub patch_size: usize,
    pub num_channels: usize,
    pub layer_norm_eps: f32,
    pub qkv_bias: bool,
    pub use_swiglu_ffn: bool,
    pub num_register_tokens: usize,
    pub pos_interp: PosInterp,
    /// Stage indices (hidden_states index: 0 = embeddings, k = output of block k-1) for backbones.
    pub out_indices: Vec<usize>,
}

fn get_usize(v: &Value, k: &str, default: usize) -> Result<usize> {
    match v.get(k) {
        None | Some(Value::Null) => Ok(default),
        Some(x) => x
            .as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| Error::Config(format!("{k} must be a non-negative integer, got {x}"))),
    }
}

fn get_f64(v: &Value, k: &str, default: f64) -> Result<f64> {
    match v.get(k) {
        None | Some(Value::Null) => Ok(default),
        Some(x) => x
            .as_f64()
            .ok_or_else(|| Error::Config(format!("{k} must be a number, got {x}"))),
    }
}

fn get_bool(v: &Value, k: &str, default: bool) -> Result<bool> {
    match v.get(k) {
        None | Some(Value::Null) => Ok(default),
        Some(x) => x
            .as_bool()
            .ok_or_else(|| Error::Config(format!("{k} must be true or false, got {x}"))),
    }
}

impl Dinov2Config {
    fn preset(d: usize, layers: usize, heads: usize) -> Self {
        // dinov2/hub/backbones.py: img_size 518, patch 14, LayerNorm eps 1e-6, qkv bias, +0.1 offset.
        Dinov2Config {
            hidden_size: d,
            num_hidden_layers: layers,
            num_attention_heads: heads,
            mlp_ratio: 4.0,
            image_size: 518,
            patch_size: 14,
            num_channels: 3,
            layer_norm_eps: 1e-6,
            qkv_bias: true,
            use_swiglu_ffn: false,
            num_register_tokens: 0,
            pos_interp: PosInterp::ScaleOffset(0.1),
            out_indices: vec![layers - 3, layers - 2, layers - 1, layers],
        }
    }
    pub fn vits14() -> Self {
        Self::preset(384, 12, 6)
    }
    pub fn vitb14() -> Self {
        Self::preset(768, 12, 12)
    }
    pub fn vitl14() -> Self {
        Self::preset(1024, 24, 16)
    }
    pub fn vitg14() -> Self {
        Dinov2Config {
            use_swiglu_ffn: true,
            ..Self::preset(1536, 40, 24)
        }
    }
    /// The `_reg` variants: 4 register tokens, antialiased interpolation without offset.
    pub fn with_registers(self) -> Self {
        Dinov2Config {
            num_register_tokens: 4,
            pos_interp: PosInterp::SizeAntialias,
            ..self
        }
    }
    pub fn by_name(name: &str) -> Result<Self> {
        let (base, reg) = match name.strip_suffix("_reg") {
            Some(b) => (b, true),
            None => (name, false),
        };
        let c = match base {
            "vits14" => Self::vits14(),
            "vitb14" => Self::vitb14(),
            "vitl14" => Self::vitl14(),
            "vitg14" => Self::vitg14(),
            _ => {
                return Err(Error::Config(format!(
                    "unknown preset {name:?}; use vits14, vitb14, vitl14, vitg14 or one with _reg"
                )))
            }
        };
        Ok(if reg { c.with_registers() } else { c })
    }

    pub fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads
    }
    pub fn mlp_hidden(&self) -> usize {
        let h = (self.hidden_size as f64 * self.mlp_ratio) as usize;
        if self.use_swiglu_ffn {
            // Dinov2SwiGLUFFN: (int(h * 2 / 3) + 7) // 8 * 8
            (2 * h / 3).div_ceil(8) * 8
        } else {
            h
        }
    }
    pub fn grid(&self) -> usize {
        self.image_size / self.patch_size
    }

    /// From a transformers `config.json` object (Dinov2Model or Dinov2WithRegistersModel). An extra
    /// `interpolate_offset` key selects the original DINOv2 scale-factor interpolation.
    pub fn from_json(v: &Value) -> Result<Self> {
        let model_type = v
            .get("model_type")
            .and_then(Value::as_str)
            .unwrap_or("dinov2");
        let registers = model_type == "dinov2_with_registers";
        let act = v
            .get("hidden_act")
            .and_then(Value::as_str)
            .unwrap_or("gelu");
        if act != "gelu" {
            return Err(Error::Config(format!(
                "hidden_act {act:?} is not supported (DINOv2 uses exact \"gelu\")"
            )));
        }
        let offset = get_f64(v, "interpolate_offset", 0.0)?;
        let pos_interp = if registers {
            PosInterp::SizeAntialias
        } else if offset != 0.0 {
            PosInterp::ScaleOffset(offset)
        } else {
            PosInterp::Size
        };
        let layers = get_usize(v, "num_hidden_layers", 12)?;
        let out_indices = match v.get("out_indices").and_then(Value::as_array) {
            Some(a) => a
                .iter()
                .map(|x| x.as_u64().map(|n| n as usize))
                .collect::<Option<Vec<_>>>()
                .ok_or_else(|| Error::Config("out_indices must be integers".into()))?,
            None => vec![layers],
        };
        let c = Dinov2Config {
            hidden_size: get_usize(v, "hidden_size", 768)?,
            num_hidden_layers: layers,
            num_attention_heads: get_usize(v, "num_attention_heads", 12)?,
            mlp_ratio: get_f64(v, "mlp_ratio", 4.0)?,
            image_size: get_usize(v, "image_size", 224)?,
            patch_size: get_usize(v, "patch_size", 14)?,
            num_channels: get_usize(v, "num_channels", 3)?,
            layer_norm_eps: get_f64(v, "layer_norm_eps", 1e-6)? as f32,
            qkv_bias: get_bool(v, "qkv_bias", true)?,
            use_swiglu_ffn: get_bool(v, "use_swiglu_ffn", false)?,
            num_register_tokens: if registers {
                get_usize(v, "num_register_tokens", 4)?
            } else {
                0
            },
            pos_interp,
            out_indices,
        };
        if c.num_attention_heads == 0 || c.hidden_size % c.num_attention_heads != 0 {
            return Err(Error::Config(format!(
                "hidden_size {} is not divisible by num_attention_heads {}",
                c.hidden_size, c.num_attention_heads
            )));
        }
        Ok(c)
    }
}

/// The DPT decoder of Depth Anything (V1 and V2 share it).
#[derive(Clone, Debug)]
pub struct DptConfig {
    pub reassemble_hidden_size: usize,
    pub reassemble_factors: Vec<f64>,
    pub neck_hidden_sizes: Vec<usize>,
    pub fusion_hidden_size: usize,
    pub head_hidden_size: usize,
    pub head_in_index: i64,
    /// `relative` (ReLU disparity) or `metric` (sigmoid x max_depth).
    pub metric: bool,
    pub max_depth: f32,
    pub patch_size: usize,
    /// BatchNorm after each residual-unit conv (original DPT `use_bn`; the DINO-SD code sets it).
    pub use_bn: bool,
}

impl DptConfig {
    pub fn from_json(v: &Value) -> Result<Self> {
        let list_f = |k: &str, d: Vec<f64>| -> Result<Vec<f64>> {
            match v.get(k).and_then(Value::as_array) {
                Some(a) => a
                    .iter()
                    .map(Value::as_f64)
                    .collect::<Option<Vec<_>>>()
                    .ok_or_else(|| Error::Config(format!("{k} must be numbers"))),
                None => Ok(d),
            }
        };
        let kind = v
            .get("depth_estimation_type")
            .and_then(Value::as_str)
            .unwrap_or("relative");
        let metric = match kind {
            "relative" => false,
            "metric" => true,
            k => {
                return Err(Error::Config(format!(
                    "depth_estimation_type {k:?} is neither \"relative\" nor \"metric\""
                )))
            }
        };
        let neck: Vec<usize> = list_f("neck_hidden_sizes", vec![96.0, 192.0, 384.0, 768.0])?
            .into_iter()
            .map(|x| x as usize)
            .collect();
        let factors = list_f("reassemble_factors", vec![4.0, 2.0, 1.0, 0.5])?;
        if neck.len() != factors.len() {
            return Err(Error::Config(format!(
                "{} neck_hidden_sizes but {} reassemble_factors",
                neck.len(),
                factors.len()
            )));
        }
        Ok(DptConfig {
            reassemble_hidden_size: get_usize(v, "reassemble_hidden_size", 384)?,
            reassemble_factors: factors,
            neck_hidden_sizes: neck,
            fusion_hidden_size: get_usize(v, "fusion_hidden_size", 64)?,
            head_hidden_size: get_usize(v, "head_hidden_size", 32)?,
            head_in_index: v.get("head_in_index").and_then(Value::as_i64).unwrap_or(-1),
            metric,
            max_depth: get_f64(v, "max_depth", 1.0)? as f32,
            patch_size: get_usize(v, "patch_size", 14)?,
            use_bn: get_bool(v, "use_batch_norm_in_fusion_residual", false)?,
        })
    }
}
