//! Checkpoint layouts: a transformers checkpoint re-written as shards with an index, and under the
//! original DINOv2 / timm key names (fused qkv, ls1.gamma, pos_embed, ...), must give the same outputs.

mod common;
use common::*;
use safetensors::tensor::TensorView;
use safetensors::{Dtype, SafeTensors};
use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

type Tensors = BTreeMap<String, (Vec<usize>, Vec<f32>)>;

fn case(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/conform")
        .join(name)
}

fn read(path: &Path) -> Tensors {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| {
            (
                n,
                (v.shape().to_vec(), bytemuck::pod_collect_to_vec(v.data())),
            )
        })
        .collect()
}

fn write(path: &Path, t: &Tensors) {
    let bytes: Vec<(String, Vec<u8>, Vec<usize>)> = t
        .iter()
        .map(|(n, (s, v))| (n.clone(), bytemuck::cast_slice(v).to_vec(), s.clone()))
        .collect();
    let views: Vec<(String, TensorView)> = bytes
        .iter()
        .map(|(n, b, s)| {
            (
                n.clone(),
                TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        })
        .collect();
    std::fs::write(path, safetensors::serialize(views, None).unwrap()).unwrap();
}

/// A scratch case directory with the fixture's config and io files.
fn scratch(from: &Path, tag: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("dino-sd-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    for f in ["config.json", "io.safetensors"] {
        std::fs::copy(from.join(f), dir.join(f)).unwrap();
    }
    dir
}

fn assert_conforms(dev: &dino_sd::Device, dir: &Path) {
    for l in dino_sd::conform::run(dev, dir, 1e-4).unwrap() {
        assert!(l.ok, "{}: {l}", dir.display());
    }
}

#[test]
fn sharded_checkpoint_with_index() {
    let Some(dev) = dev() else { return };
    let src = case("depth_anything_relative");
    let dir = scratch(&src, "sharded");
    let all = read(&src.join("model.safetensors"));
    let (mut a, mut b) = (Tensors::new(), Tensors::new());
    let mut map = serde_json::Map::new();
    for (i, (k, v)) in all.into_iter().enumerate() {
        let file = if i % 2 == 0 {
            "model-00001-of-00002.safetensors"
        } else {
            "model-00002-of-00002.safetensors"
        };
        map.insert(k.clone(), file.into());
        if i % 2 == 0 {
            a.insert(k, v)
        } else {
            b.insert(k, v)
        };
    }
    write(&dir.join("model-00001-of-00002.safetensors"), &a);
    write(&dir.join("model-00002-of-00002.safetensors"), &b);
    let index = serde_json::json!({ "metadata": {}, "weight_map": map });
    std::fs::write(dir.join("model.safetensors.index.json"), index.to_string()).unwrap();
    assert_conforms(dev, &dir);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Hub names -> original facebookresearch/dinov2 names, fusing q, k, v into one qkv.
fn to_original(hub: &Tensors) -> Tensors {
    let mut out = Tensors::new();
    let mut qkv: BTreeMap<String, [Option<(Vec<usize>, Vec<f32>)>; 3]> = BTreeMap::new();
    for (k, v) in hub {
        let simple = match k.as_str() {
            "embeddings.cls_token" => Some("cls_token".to_string()),
            "embeddings.position_embeddings" => Some("pos_embed".into()),
            "embeddings.mask_token" => Some("mask_token".into()),
            "embeddings.patch_embeddings.projection.weight" => {
                Some("patch_embed.proj.weight".into())
            }
            "embeddings.patch_embeddings.projection.bias" => Some("patch_embed.proj.bias".into()),
            "layernorm.weight" => Some("norm.weight".into()),
            "layernorm.bias" => Some("norm.bias".into()),
            _ => None,
        };
        if let Some(n) = simple {
            out.insert(n, v.clone());
            continue;
        }
        let rest = k
            .strip_prefix("encoder.layer.")
            .unwrap_or_else(|| panic!("unexpected key {k}"));
        let (n, tail) = rest.split_once('.').unwrap();
        if let Some(t) = tail.strip_prefix("attention.attention.") {
            let (which, kind) = t.split_once('.').unwrap();
            let slot = ["query", "key", "value"]
                .iter()
                .position(|w| *w == which)
                .unwrap();
            qkv.entry(format!("blocks.{n}.attn.qkv.{kind}"))
                .or_default()[slot] = Some(v.clone());
            continue;
        }
        let t = tail
            .replace("attention.output.dense", "attn.proj")
            .replace("layer_scale1.lambda1", "ls1.gamma")
            .replace("layer_scale2.lambda1", "ls2.gamma");
        out.insert(format!("blocks.{n}.{t}"), v.clone());
    }
    for (k, parts) in qkv {
        let parts: Vec<(Vec<usize>, Vec<f32>)> = parts.into_iter().map(Option::unwrap).collect();
        let mut shape = parts[0].0.clone();
        shape[0] *= 3;
        out.insert(k, (shape, parts.into_iter().flat_map(|p| p.1).collect()));
    }
    out
}

#[test]
fn original_dinov2_key_names() {
    let Some(dev) = dev() else { return };
    let src = case("dinov2_nonsquare");
    let dir = scratch(&src, "original");
    let orig = to_original(&read(&src.join("model.safetensors")));
    assert!(
        orig.contains_key("blocks.0.attn.qkv.weight") && orig.contains_key("blocks.2.ls2.gamma")
    );
    write(&dir.join("model.safetensors"), &orig);
    assert_conforms(dev, &dir);
    std::fs::remove_dir_all(&dir).unwrap();
}
