//! Checkpoint layouts: a transformers checkpoint re-written as shards with an index, and under the
//! original DINOv2 / timm key names (fused qkv, ls1.gamma, pos_embed, ...), must give the same outputs;
//! a checkpoint written by training keeps the names and layouts of the one it started from.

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

#[test]
fn sharded_checkpoint_with_index() {
    if dev().is_none() {
        return;
    }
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
    assert_conforms(&dir);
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
    if dev().is_none() {
        return;
    }
    let src = case("dinov2_nonsquare");
    let dir = scratch(&src, "original");
    let orig = to_original(&read(&src.join("model.safetensors")));
    assert!(
        orig.contains_key("blocks.0.attn.qkv.weight") && orig.contains_key("blocks.2.ls2.gamma")
    );
    write(&dir.join("model.safetensors"), &orig);
    assert_conforms(&dir);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Names and shapes in a checkpoint's header, without reading its data as f32.
fn header(path: &Path) -> BTreeMap<String, Vec<usize>> {
    let bytes = std::fs::read(path).unwrap();
    let st = SafeTensors::deserialize(&bytes).unwrap();
    st.tensors()
        .into_iter()
        .map(|(n, v)| (n, v.shape().to_vec()))
        .collect()
}

/// A checkpoint written by `Trainer::save` keeps the key names and layouts of the transformers or
/// original DINOv2 checkpoint it was initialised from for every part the two share (no `^T`, no
/// fused or split projections), and save -> resume -> save writes the same bytes.
#[test]
fn train_checkpoints_keep_the_published_names_and_layouts() {
    use dino_sd::model::dinosd::DinoSdConfig;
    use dino_sd::train::{build_model, TrainConfig, Trainer};
    let Some(dev) = dev() else { return };
    let tmp = std::env::temp_dir().join(format!("dino-sd-names-{}", std::process::id()));
    std::fs::create_dir_all(&tmp).unwrap();
    // (fixture, the prefix its keys take in DINO-SD, the model that matches it)
    let cases = [
        (
            "depth_anything_relative",
            "",
            DinoSdConfig {
                neck: vec![8, 16, 24, 32],
                ..DinoSdConfig::tiny()
            },
        ),
        // A Dinov2Model checkpoint: the fixture's backbone under Dinov2Model's own names (the
        // Dinov2Model fixtures have fewer than the 4 blocks DINO-SD decodes).
        ("dinov2", "backbone.", DinoSdConfig::tiny()),
        // The same backbone in facebookresearch/dinov2's names, with the fused qkv.
        ("original", "backbone.", DinoSdConfig::tiny()),
    ];
    let da = read(&case("depth_anything_relative").join("model.safetensors"));
    let dinov2: Tensors = da
        .iter()
        .filter_map(|(k, v)| Some((k.strip_prefix("backbone.")?.to_string(), v.clone())))
        .collect();
    write(&tmp.join("dinov2-init.safetensors"), &dinov2);
    write(
        &tmp.join("original-init.safetensors"),
        &to_original(&dinov2),
    );
    for (name, prefix, model) in cases {
        let init = match name {
            "dinov2" | "original" => tmp.join(format!("{name}-init.safetensors")),
            _ => case(name).join("model.safetensors"),
        };
        let cfg = TrainConfig {
            init: Some(init.clone()),
            model,
            ..TrainConfig::default()
        };
        let tr = Trainer::new(dev, cfg.clone(), build_model(dev, &cfg).unwrap()).unwrap();
        let saved = tmp.join(format!("{name}.safetensors"));
        tr.save(&saved).unwrap();
        let (want, got) = (header(&init), header(&saved));
        let mut shared = 0;
        for (key, shape) in &want {
            // The masked-image-modelling token is not part of depth estimation.
            if key.ends_with("mask_token") {
                continue;
            }
            let ours = format!("{prefix}{key}");
            assert_eq!(
                got.get(&ours),
                Some(shape),
                "{name}: {ours} (the fixture's {key} {shape:?})"
            );
            shared += 1;
        }
        assert!(shared >= 30, "{name}: only {shared} shared tensors");
        if name == "original" {
            assert!(
                got.contains_key("backbone.blocks.0.attn.qkv.weight"),
                "{name}: qkv"
            );
        }
        assert!(
            got.keys().all(|k| !k.contains('^')),
            "{name}: engine-only names in {:?}",
            got.keys().filter(|k| k.contains('^')).collect::<Vec<_>>()
        );

        // The engine's own parameter names and shapes are the checkpoint's: nothing converts.
        for (_, pname, t) in tr.model().params() {
            assert_eq!(
                got.get(&pname),
                Some(&t.shape().to_vec()),
                "{name}: parameter {pname}"
            );
        }

        let again = tmp.join(format!("{name}-again.safetensors"));
        Trainer::resume(dev, &saved).unwrap().save(&again).unwrap();
        assert!(
            std::fs::read(&saved).unwrap() == std::fs::read(&again).unwrap(),
            "{name}: save -> resume -> save changed the file"
        );
    }
    let _ = std::fs::remove_dir_all(&tmp);
}
