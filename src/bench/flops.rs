//! Analytic forward FLOP counts (2 per multiply-add) of the DINOv2 encoder and the DINO-SD decoder,
//! for the throughput and %-of-peak figures of `bench model`. Counted: matmuls, attention (Q K^T and
//! A V), convolutions; left out: norms, softmax, activations, resampling, the elementwise rest (a
//! few percent). A training step is counted as 3 forwards (backward = 2 forwards, the usual rule).
//!
//! Shapes: V views, H x W pixels, P patch, ph x pw = H/P x W/P patch grid, N = ph*pw patches,
//! T = 1 + R + N tokens, D width, Hm MLP width, C_i neck widths, F fusion width, s_i level sizes.

use crate::model::config::Dinov2Config;
use crate::model::dinosd::DinoSdConfig;
use crate::model::mdpt::AttentionMode;

/// A k x k convolution from `cin` to `cout` channels producing an oh x ow map.
fn conv(cin: usize, cout: usize, k: usize, (oh, ow): (usize, usize)) -> f64 {
    2.0 * (cin * cout * k * k) as f64 * (oh * ow) as f64
}

/// DINOv2 forward over `views` images of h x w pixels.
pub fn encoder(c: &Dinov2Config, h: usize, w: usize, views: usize) -> f64 {
    let p = c.patch_size;
    let n = (h / p) * (w / p);
    let t = (1 + c.num_register_tokens + n) as f64;
    let (d, hm) = (c.hidden_size as f64, c.mlp_hidden() as f64);
    let mlp_mats = if c.use_swiglu_ffn { 3.0 } else { 2.0 };
    // qkv 3 D^2 + out D^2 + MLP per token, then Q K^T and A V over T x T.
    let per_layer = 2.0 * t * (4.0 * d * d + mlp_mats * d * hm) + 4.0 * t * t * d;
    let patch = conv(c.num_channels, c.hidden_size, p, (h / p, w / p));
    views as f64 * (patch + c.num_hidden_layers as f64 * per_layer)
}

/// The four neck level sizes (x4, x2, x1, x0.5 of the patch grid), finest first.
fn level_sizes(ph: usize, pw: usize) -> [(usize, usize); 4] {
    // The x0.5 level is a 3x3 stride-2 conv with padding 1: (s - 1) / 2 + 1.
    [
        (4 * ph, 4 * pw),
        (2 * ph, 2 * pw),
        (ph, pw),
        ((ph - 1) / 2 + 1, (pw - 1) / 2 + 1),
    ]
}

/// One cross-view block per view on a level of `t` tokens and `c` channels.
fn cross_view(mode: AttentionMode, t: f64, c: f64) -> f64 {
    // Per query token: q and proj C^2 each, MLP 8 C^2 (4x hidden, two matrices).
    // k, v 2 C^2 per projected token; Q K^T and A V over the attended keys.
    let block = |kv_proj: f64, keys: f64| {
        2.0 * t * 10.0 * c * c + 2.0 * kv_proj * 2.0 * c * c + 4.0 * t * keys * c
    };
    match mode {
        AttentionMode::None => 0.0,
        // k, v projected from both neighbours (2T tokens per view).
        AttentionMode::Adjacent => block(2.0 * t, 2.0 * t),
        // The 6 views' tokens attend jointly: per view T queries over 6T keys, T projected.
        AttentionMode::SelfJoint => block(t, 6.0 * t),
        // The self block plus the shared cross block applied to both neighbours.
        AttentionMode::Reference => 3.0 * block(t, t),
    }
}

/// The DINO-SD decoder (reassemble, convs, M-DPT blocks, fusion, head) over `views` images, for a
/// backbone of width `d`.
pub fn decoder(cfg: &DinoSdConfig, d: usize, h: usize, w: usize, views: usize) -> f64 {
    let (ph, pw) = (h / 14, w / 14);
    let s = level_sizes(ph, pw);
    let f = cfg.features;
    let factors = [4, 2, 1, 0];
    let mut total = 0.0;
    for (i, (&c, &k)) in cfg.neck.iter().zip(&factors).enumerate() {
        total += conv(d, c, 1, (ph, pw)); // 1x1 projection
        total += match k {
            0 => conv(c, c, 3, s[3]),
            1 => 0.0,
            // Transposed conv, kernel = stride = k: C^2 per output pixel.
            _ => conv(c, c, 1, s[i]),
        };
        total += conv(c, f, 3, s[i]); // neck.convs
        if cfg.attention_levels.contains(&i) {
            total += cross_view(cfg.attention, (s[i].0 * s[i].1) as f64, f as f64);
        }
    }
    for j in 0..4 {
        let r = 3 - j;
        let units = if j == 0 { 1 } else { 2 };
        total += (2 * units) as f64 * conv(f, f, 3, s[r]);
        let out = if r > 0 {
            s[r - 1]
        } else {
            (2 * s[0].0, 2 * s[0].1)
        };
        total += conv(f, f, 1, out); // projection after the upsampling
    }
    let fused = (2 * s[0].0, 2 * s[0].1);
    total += conv(f, f / 2, 3, fused)
        + conv(f / 2, cfg.head_hidden, 3, (h, w))
        + conv(cfg.head_hidden, 1, 1, (h, w));
    views as f64 * total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn vits14_at_518_is_about_93_gflop() {
        // GPU-NOTES.md: a ViT-S/14 forward at 518x518 is about 93 GFLOP (fvcore-style count).
        let g = encoder(&Dinov2Config::vits14(), 518, 518, 1) / 1e9;
        assert!((85.0..100.0).contains(&g), "{g}");
    }

    #[test]
    fn conv_counts_multiply_adds_twice() {
        assert_eq!(conv(2, 3, 3, (4, 5)), 2.0 * 2.0 * 3.0 * 9.0 * 20.0);
    }
}
