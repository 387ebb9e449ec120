//! The key maps from the published layouts to the names this crate loads (the Hugging Face hub
//! names of transformers' `Dinov2Model` and `DepthAnythingForDepthEstimation`, and `mdpt.<level>.*`
//! for the cross-view blocks). The maps only rename; every tensor keeps its stored layout.
//!
//! | stored name (after an optional `module.` of a DDP save) | canonical name |
//! | --- | --- |
//! | `pretrained.` / `backbone.` (the encoder's prefix) | `backbone.` |
//! | `cls_token`, `pos_embed`, `register_tokens`, `mask_token` | `embeddings.cls_token`, `.position_embeddings`, `.register_tokens`, `.mask_token` |
//! | `patch_embed.proj.*`, `norm.*` | `embeddings.patch_embeddings.projection.*`, `layernorm.*` |
//! | `blocks.N.attn.qkv.*` (fused, kept fused), `attn.proj.*`, `ls1.gamma`, `ls2.gamma`, `mlp.w12/w3` | `encoder.layer.N.attention.attention.qkv.*`, `attention.output.dense.*`, `layer_scale1.lambda1`, `layer_scale2.lambda1`, `mlp.weights_in/out` |
//! | `depth_head.` (original Depth Anything) or nothing (the authors' `DPT_decoder_ADJ`), then: | |
//! | `projects.I.*` | `neck.reassemble_stage.layers.I.projection.*` |
//! | `resize_layers.I.*` (I = 0, 1, 3; 2 is an identity) | `neck.reassemble_stage.layers.I.resize.*` |
//! | `scratch.layerK_rn.weight` | `neck.convs.(K-1).weight` |
//! | `scratch.refinenetK.out_conv.*` | `neck.fusion_stage.layers.(4-K).projection.*` |
//! | `scratch.refinenetK.resConfUnitU.convC.*` / `.bnC.*` | `neck.fusion_stage.layers.(4-K).residual_layerU.convolutionC.*` / `.batch_normC.*` |
//! | `scratch.output_conv1.*`, `scratch.output_conv2.0.*`, `scratch.output_conv2.2.*` | `head.conv1.*`, `head.conv2.*`, `head.conv3.*` |
//! | `decoder_cross.J.decoder.0.*` (SimpleAdj's self block) | `mdpt.(2+J).self_block.*` |
//! | `decoder_cross.J.decoder.4.*` (its cross block; `norm_self` is `norm1`) | `mdpt.(2+J).cross_block.*` |
//! | `…attn.{q,k,v}_linear.*` | `…attn.{q,k,v}.*` |
//!
//! Keys no module reads, by layout (a load reports any other unused key):
//! `embeddings.mask_token` (DINOv2's masked-image-modelling token, used only in its pretraining);
//! `decoder_cross.J.decoder.{1,2,3,5,6,7}` (SimpleAdj's iterations 2 to 4, built but never run:
//! its forward returns inside the first iteration); `num_batches_tracked` (the BatchNorm step
//! counter, not read in eval mode or with a fixed momentum); `optim.*` in dino-sd checkpoints (the
//! AdamW moments, read by `--resume` only).

/// What a stored tensor name maps to.
#[derive(Clone, Debug, PartialEq)]
pub enum Canon {
    /// The canonical key a module loads.
    Key(String),
    /// A tensor the layout documents as never read, with the reason.
    Unused(&'static str),
}

pub const MASK_TOKEN: &str = "DINOv2's mask token, used only in its masked-image pretraining";
pub const DEAD_SIMPLEADJ: &str = "SimpleAdj iterations 2-4, which the authors' forward never runs \
     (its `return` sits inside the first iteration)";
pub const OPTIMIZER: &str = "AdamW moments, read by `train --resume` only";

/// Whether `name` (as stored) belongs to the DINOv2 encoder (`backbone.` in transformers' names,
/// `pretrained.` in the original Depth Anything's and the authors').
pub fn is_backbone_key(name: &str) -> bool {
    name.starts_with("backbone.") || name.starts_with("pretrained.")
}

/// The canonical name of a stored tensor's name.
pub fn canonical(key: &str) -> std::result::Result<Canon, String> {
    if key.starts_with("optim.m.") || key.starts_with("optim.v.") {
        return Ok(Canon::Unused(OPTIMIZER));
    }
    if let Some(rest) = key.strip_prefix("pretrained.") {
        return encoder(key, rest, "backbone.");
    }
    if let Some(rest) = key.strip_prefix("backbone.") {
        return encoder(key, rest, "backbone.");
    }
    let dec = key.strip_prefix("depth_head.").unwrap_or(key);
    if let Some(c) = decoder(dec)? {
        return Ok(c);
    }
    if key.starts_with("neck.") || key.starts_with("head.") || key.starts_with("mdpt.") {
        return Ok(Canon::Key(key.to_string()));
    }
    encoder(key, key, "")
}

/// A DINOv2 key `k` (original hub or transformers names) under `prefix`.
fn encoder(key: &str, k: &str, prefix: &str) -> std::result::Result<Canon, String> {
    let p = |s: &str| Canon::Key(format!("{prefix}{s}"));
    // Newer transformers in-memory names.
    for (from, to) in [
        (".attention.q_proj.", ".attention.attention.query."),
        (".attention.k_proj.", ".attention.attention.key."),
        (".attention.v_proj.", ".attention.attention.value."),
        (".attention.o_proj.", ".attention.output.dense."),
        (".mlp.down_proj.", ".mlp.weights_out."),
    ] {
        if k.contains(from) {
            return Ok(p(&k.replace(from, to)));
        }
    }
    let top = match k {
        "cls_token" => Some("embeddings.cls_token"),
        "pos_embed" => Some("embeddings.position_embeddings"),
        "mask_token" | "embeddings.mask_token" => return Ok(Canon::Unused(MASK_TOKEN)),
        "register_tokens" => Some("embeddings.register_tokens"),
        "patch_embed.proj.weight" => Some("embeddings.patch_embeddings.projection.weight"),
        "patch_embed.proj.bias" => Some("embeddings.patch_embeddings.projection.bias"),
        "norm.weight" => Some("layernorm.weight"),
        "norm.bias" => Some("layernorm.bias"),
        _ => None,
    };
    if let Some(t) = top {
        return Ok(p(t));
    }
    let Some(rest) = k.strip_prefix("blocks.") else {
        return Ok(p(k));
    };
    let (n, tail) = rest
        .split_once('.')
        .ok_or_else(|| format!("unrecognised key {key:?}"))?;
    let renamed = match tail {
        // The fused [3D, D] projection keeps its layout under the attention's path.
        "attn.qkv.weight" => "attention.attention.qkv.weight",
        "attn.qkv.bias" => "attention.attention.qkv.bias",
        "mlp.w12.weight" => "mlp.weights_in.weight",
        "mlp.w12.bias" => "mlp.weights_in.bias",
        "mlp.w3.weight" => "mlp.weights_out.weight",
        "mlp.w3.bias" => "mlp.weights_out.bias",
        "attn.proj.weight" => "attention.output.dense.weight",
        "attn.proj.bias" => "attention.output.dense.bias",
        "ls1.gamma" => "layer_scale1.lambda1",
        "ls2.gamma" => "layer_scale2.lambda1",
        other => other, // norm1.*, norm2.*, mlp.fc1.*, mlp.fc2.* keep their names
    };
    Ok(p(&format!("encoder.layer.{n}.{renamed}")))
}

/// `(index, rest)` of `"N.rest"`.
fn index(s: &str) -> Option<(usize, &str)> {
    let (n, rest) = s.split_once('.')?;
    Some((n.parse().ok()?, rest))
}

/// The DPT decoder of Depth Anything and the authors' `DPT_decoder_ADJ` (its `depth_head.`
/// prefix removed): None where `k` is not one of its keys (it then keeps its name, and a load
/// that reads no such key reports it).
fn decoder(k: &str) -> std::result::Result<Option<Canon>, String> {
    let key = |s: String| Ok(Some(Canon::Key(s)));
    if let Some((i, rest)) = k.strip_prefix("projects.").and_then(index) {
        return key(format!(
            "neck.reassemble_stage.layers.{i}.projection.{rest}"
        ));
    }
    if let Some((i, rest)) = k.strip_prefix("resize_layers.").and_then(index) {
        return key(format!("neck.reassemble_stage.layers.{i}.resize.{rest}"));
    }
    if let Some(rest) = k.strip_prefix("decoder_cross.") {
        let Some((j, rest)) = index(rest) else {
            return Ok(None);
        };
        let Some((b, rest)) = rest.strip_prefix("decoder.").and_then(index) else {
            return Ok(None);
        };
        let block = match b {
            0 => "self_block",
            4 => "cross_block",
            1..=3 | 5..=7 => return Ok(Some(Canon::Unused(DEAD_SIMPLEADJ))),
            _ => return Ok(None),
        };
        let rest = rest
            .replacen("norm_self.", "norm1.", 1)
            .replacen("attn.q_linear.", "attn.q.", 1)
            .replacen("attn.k_linear.", "attn.k.", 1)
            .replacen("attn.v_linear.", "attn.v.", 1);
        return key(format!("mdpt.{}.{block}.{rest}", 2 + j));
    }
    let Some(s) = k.strip_prefix("scratch.") else {
        return Ok(None);
    };
    if let Some(rest) = s.strip_prefix("output_conv1.") {
        return key(format!("head.conv1.{rest}"));
    }
    if let Some((i, rest)) = s.strip_prefix("output_conv2.").and_then(index) {
        return match i {
            0 => key(format!("head.conv2.{rest}")),
            2 => key(format!("head.conv3.{rest}")),
            _ => Ok(None),
        };
    }
    let level = |s: &str, tag: &str| -> Option<(usize, String)> {
        let rest = s.strip_prefix(tag)?;
        let digits = rest.chars().take_while(char::is_ascii_digit).count();
        let n: usize = rest[..digits].parse().ok()?;
        Some((n, rest[digits..].to_string()))
    };
    if let Some((n, rest)) = level(s, "layer") {
        if let (1..=4, Some(rest)) = (n, rest.strip_prefix("_rn.")) {
            return key(format!("neck.convs.{}.{rest}", n - 1));
        }
    }
    if let Some((n, rest)) = level(s, "refinenet") {
        if !(1..=4).contains(&n) {
            return Ok(None);
        }
        let layer = format!("neck.fusion_stage.layers.{}", 4 - n);
        if let Some(rest) = rest.strip_prefix(".out_conv.") {
            return key(format!("{layer}.projection.{rest}"));
        }
        if let Some(rest) = rest.strip_prefix(".resConfUnit") {
            let (Some(u), Some(rest)) = (rest.get(..1), rest.get(1..)) else {
                return Ok(None);
            };
            let part = rest
                .strip_prefix(".conv")
                .map(|r| ("convolution", r))
                .or_else(|| rest.strip_prefix(".bn").map(|r| ("batch_norm", r)));
            if let (Ok(u @ 1..=2), Some((kind, r))) = (u.parse::<usize>(), part) {
                return key(format!("{layer}.residual_layer{u}.{kind}{r}"));
            }
        }
    }
    Ok(None)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn c(k: &str) -> String {
        match canonical(k).unwrap() {
            Canon::Key(s) => s,
            Canon::Unused(why) => format!("unused: {why}"),
        }
    }

    #[test]
    fn original_names_map_to_hub_names() {
        assert_eq!(c("pos_embed"), "embeddings.position_embeddings");
        assert_eq!(
            c("blocks.3.ls1.gamma"),
            "encoder.layer.3.layer_scale1.lambda1"
        );
        assert_eq!(
            c("pretrained.blocks.0.mlp.fc1.bias"),
            "backbone.encoder.layer.0.mlp.fc1.bias"
        );
        assert_eq!(
            c("backbone.encoder.layer.1.attention.q_proj.weight"),
            "backbone.encoder.layer.1.attention.attention.query.weight"
        );
        assert_eq!(
            c("blocks.2.attn.qkv.bias"),
            "encoder.layer.2.attention.attention.qkv.bias"
        );
        assert_eq!(c("neck.convs.0.weight"), "neck.convs.0.weight");
        assert!(c("pretrained.mask_token").starts_with("unused"));
        assert!(is_backbone_key("pretrained.blocks.0.norm1.weight"));
        assert!(!is_backbone_key("neck.convs.0.weight"));
    }

    #[test]
    fn decoder_names_map_to_depth_anything_names() {
        for (from, to) in [
            (
                "projects.2.weight",
                "neck.reassemble_stage.layers.2.projection.weight",
            ),
            (
                "depth_head.resize_layers.3.bias",
                "neck.reassemble_stage.layers.3.resize.bias",
            ),
            ("scratch.layer4_rn.weight", "neck.convs.3.weight"),
            (
                "scratch.refinenet4.out_conv.bias",
                "neck.fusion_stage.layers.0.projection.bias",
            ),
            (
                "scratch.refinenet1.resConfUnit2.conv1.weight",
                "neck.fusion_stage.layers.3.residual_layer2.convolution1.weight",
            ),
            (
                "scratch.refinenet3.resConfUnit1.bn2.running_var",
                "neck.fusion_stage.layers.1.residual_layer1.batch_norm2.running_var",
            ),
            ("scratch.output_conv1.weight", "head.conv1.weight"),
            ("depth_head.scratch.output_conv2.0.bias", "head.conv2.bias"),
            ("scratch.output_conv2.2.weight", "head.conv3.weight"),
            (
                "decoder_cross.0.decoder.0.attn.q_linear.weight",
                "mdpt.2.self_block.attn.q.weight",
            ),
            (
                "decoder_cross.1.decoder.4.norm_self.bias",
                "mdpt.3.cross_block.norm1.bias",
            ),
            (
                "decoder_cross.1.decoder.4.norm_adj.weight",
                "mdpt.3.cross_block.norm_adj.weight",
            ),
            (
                "decoder_cross.0.decoder.4.mlp.fc2.weight",
                "mdpt.2.cross_block.mlp.fc2.weight",
            ),
        ] {
            assert_eq!(c(from), to, "{from}");
        }
        assert_eq!(
            canonical("decoder_cross.0.decoder.6.norm1.weight").unwrap(),
            Canon::Unused(DEAD_SIMPLEADJ)
        );
        // Keys of no known module keep their names: the load reports them as unused.
        for k in [
            "scratch.output_conv2.1.weight",
            "scratch.refinenet7.out_conv.weight",
            "scratch.x.weight",
        ] {
            assert_eq!(c(k), k);
        }
    }
}
