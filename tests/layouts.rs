//! Weights as their users have them, against the PyTorch models that wrote them
//! (tests/fixtures/weights, `tools/gen_weights_golden.py`: torch 2.15, the authors' DINO-SD
//! modules, Depth Anything V1 / V2 and the DINOv2 hub code, tiny sizes, random weights): the
//! authors' runner folder as `.pth`, as safetensors, saved from DDP and given file by file; the
//! DINOv2 hub checkpoints as `init`; Depth Anything V1, V2 and V2 metric as per-view models;
//! a hub repo id through a cache laid out on disk; `dino-sd convert`; and the refusals: a
//! foreign key, an incomplete metadata, the legacy torch format.

mod common;
use common::*;
use dino_sd::infer::fit::fuse_flipped;
use dino_sd::model::dinosd::DinoSdConfig;
use dino_sd::model::published::{self, LoadOptions, Network};
use dino_sd::tensor::{no_grad, Tensor};
use dino_sd::weights::WeightStore;
use dino_sd::Device;
use std::path::{Path, PathBuf};

fn fixture(rel: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/weights")
        .join(rel)
}

fn io(case: &str) -> WeightStore {
    WeightStore::open(&fixture(&format!("{case}/io.safetensors"))).unwrap()
}

fn values(ws: &WeightStore, key: &str) -> (Vec<usize>, Vec<f32>) {
    let shape = ws.shape(key).unwrap_or_else(|| panic!("io has no {key}"));
    let v = ws.host(key, &shape).unwrap().into_owned();
    (shape, v)
}

/// max |got - want| / max |want|.
fn rel_err(got: &[f32], want: &[f32]) -> f64 {
    assert_eq!(got.len(), want.len());
    let scale = want
        .iter()
        .fold(0f64, |m, &w| m.max(w.abs() as f64))
        .max(1e-12);
    got.iter()
        .zip(want)
        .fold(0f64, |m, (&g, &w)| m.max((g as f64 - w as f64).abs()))
        / scale
}

/// Each view mirrored left to right: (N, C, H, W) row-major.
fn hflip(v: &[f32], shape: &[usize]) -> Vec<f32> {
    let w = shape[3];
    v.chunks_exact(w)
        .flat_map(|row| row.iter().rev().copied().collect::<Vec<_>>())
        .collect()
}

fn load(dev: &Device, args: &[PathBuf]) -> published::Loaded {
    published::load(dev, args, LoadOptions::default())
        .unwrap_or_else(|e| panic!("loading {args:?}: {e}"))
}

/// The runner network's disparity, depth and flip-TTA depth against the authors' PyTorch run.
fn check_runner(dev: &Device, args: &[PathBuf]) {
    let l = load(dev, args);
    assert_eq!(
        l.input_size,
        Some((56, 112)),
        "height / width from encoder.pth"
    );
    assert_eq!(l.recipe, Some(dino_sd::config::Recipe::Reference));
    let said = match l.layout {
        dino_sd::weights::layout::Layout::Runner => "reference recipe",
        _ => "recipe Reference",
    };
    assert!(l.notes.iter().any(|n| n.contains(said)), "{:?}", l.notes);
    let Network::Surround(model) = &l.network else {
        panic!("the runner loads as DINO-SD")
    };
    let io = io("runner");
    let (shape, px) = values(&io, "pixels");
    let _g = no_grad();
    let x = Tensor::from_slice(dev, &px, &shape).unwrap();
    let disp = model.forward(&x, false).unwrap();
    let (_, want) = values(&io, "disp");
    let e = rel_err(&disp.to_vec().unwrap(), &want);
    assert!(e < 1e-4, "{args:?}: disparity {e:.2e} off the authors'");
    let (_, want) = values(&io, "depth");
    let e = rel_err(&model.depth(&disp).to_vec().unwrap(), &want);
    assert!(e < 1e-3, "{args:?}: depth {e:.2e} off the authors'");
    let xf = Tensor::from_slice(dev, &hflip(&px, &shape), &shape).unwrap();
    let fused = fuse_flipped(&disp, &model.forward(&xf, false).unwrap()).unwrap();
    let (_, want) = values(&io, "depth_tta");
    let e = rel_err(&model.depth(&fused).to_vec().unwrap(), &want);
    assert!(
        e < 1e-3,
        "{args:?}: flip-TTA depth {e:.2e} off the authors'"
    );
}

#[test]
fn runner_folder_of_pth_files_gives_the_authors_depth() {
    let Some(dev) = dev() else { return };
    check_runner(dev, &[fixture("runner/weights_0")]);
    let l = load(dev, &[fixture("runner/weights_0")]);
    let notes = l.notes.join("\n");
    for word in [
        "adam.pth",
        "num_batches_tracked",
        "use_stereo",
        "SimpleAdj iterations 2-4",
    ] {
        assert!(notes.contains(word), "the notes name {word}: {notes}");
    }
}

#[test]
fn runner_files_one_by_one_as_safetensors_and_from_ddp() {
    let Some(dev) = dev() else { return };
    let dir = fixture("runner/weights_0");
    check_runner(dev, &[dir.join("encoder.pth"), dir.join("depth.pth")]);
    check_runner(dev, &[fixture("runner_safetensors/weights_0")]);
    check_runner(dev, &[fixture("runner_ddp/weights_0")]);
}

#[test]
fn a_foreign_key_is_refused_by_name_unless_allowed() {
    let Some(dev) = dev() else { return };
    let args = [fixture("runner_foreign/weights_0")];
    let e = published::load(dev, &args, LoadOptions::default())
        .err()
        .expect("a foreign key must fail the load")
        .to_string();
    assert!(e.contains("scratch.output_conv3.weight"), "{e}");
    assert!(e.contains("--allow-unused-keys"), "{e}");
    let l = published::load(dev, &args, LoadOptions { allow_unused: true }).unwrap();
    assert!(
        l.notes
            .iter()
            .any(|n| n.starts_with("warning") && n.contains("scratch.output_conv3.weight")),
        "{:?}",
        l.notes
    );
}

#[test]
fn the_encoder_or_decoder_alone_is_refused_with_what_to_give() {
    let Some(dev) = dev() else { return };
    let dir = fixture("runner/weights_0");
    let e = published::load(dev, &[dir.join("depth.pth")], LoadOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("encoder"), "{e}");
    let e = published::load(dev, &[dir.join("encoder.pth")], LoadOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("init"), "{e}");
}

/// A DINO-SD configuration around the tiny hub ViT (64 wide, 4 blocks, 1 head, 98 px grid).
fn tiny_dinov2_cfg() -> DinoSdConfig {
    DinoSdConfig {
        encoder: "custom".into(),
        hidden_size: 32,
        layers: 4,
        heads: 1,
        image_size: 98,
        neck: vec![8, 16, 32, 32],
        features: 16,
        head_hidden: 8,
        ..DinoSdConfig::default()
    }
}

#[test]
fn dinov2_hub_checkpoints_as_init_give_the_hub_models_features() {
    let Some(dev) = dev() else { return };
    let io = io("dinov2");
    let (shape, px) = values(&io, "pixels");
    // (The register variant has no custom DINO-SD encoder; its shapes load below.)
    for (file, tag) in [("dinov2_tiny14_pretrain.pth", "plain")] {
        let cfg = tiny_dinov2_cfg();
        let init = fixture(&format!("dinov2/{file}"));
        let (model, notes) = published::load_init(dev, &init, &cfg, 1).unwrap();
        assert!(notes[0].contains("DINOv2"), "{notes:?}");
        let _g = no_grad();
        let x = Tensor::from_slice(dev, &px, &shape).unwrap();
        let feats = model.dpt.features(&x).unwrap();
        for (i, f) in feats.iter().enumerate() {
            let (_, want) = values(&io, &format!("{tag}.feats.{i}"));
            let e = rel_err(&f.to_vec().unwrap(), &want);
            assert!(
                e < 1e-4,
                "{file}: block feature {i} {e:.2e} off the hub model's"
            );
        }
    }
}

#[test]
fn dinov2_hub_checkpoints_with_and_without_registers_load_by_their_shapes() {
    let Some(dev) = dev() else { return };
    let io = io("dinov2");
    let (shape, px) = values(&io, "pixels");
    for (file, tag) in [
        ("dinov2_tiny14_pretrain.pth", "plain"),
        ("dinov2_tiny14_reg4_pretrain.pth", "reg"),
    ] {
        let ws = WeightStore::open(&fixture(&format!("dinov2/{file}"))).unwrap();
        let cfg = published::encoder_from_shapes(&ws, "").unwrap();
        assert_eq!(
            (cfg.hidden_size, cfg.num_hidden_layers, cfg.image_size),
            (32, 4, 98)
        );
        assert_eq!(cfg.num_register_tokens, if tag == "reg" { 4 } else { 0 });
        let enc = dino_sd::model::dinov2::Dinov2::load(&ws, dev, &cfg, "").unwrap();
        assert!(ws.unused().is_empty(), "unused: {:?}", ws.unused());
        let _g = no_grad();
        let x = Tensor::from_slice(dev, &px, &shape).unwrap();
        let out = enc.forward(&x).unwrap();
        let skip = 1 + cfg.num_register_tokens;
        for (i, hs) in out.hidden_states[1..].iter().enumerate() {
            let t = enc.layernorm.forward(hs).slice(1, skip, skip + 24);
            let got = t.permute(&[0, 2, 1]).to_vec().unwrap();
            let (_, want) = values(&io, &format!("{tag}.feats.{i}"));
            let e = rel_err(&got, &want);
            assert!(e < 1e-4, "{file}: block {i} {e:.2e} off the hub model's");
        }
    }
}

#[test]
fn depth_anything_originals_run_per_view_as_their_pytorch_models() {
    let Some(dev) = dev() else { return };
    for (case, file, metric) in [
        ("depth_anything_v1", "depth_anything_vits14.pth", false),
        ("depth_anything_v2", "depth_anything_v2_vits.pth", false),
        (
            "depth_anything_v2_metric",
            "depth_anything_v2_metric_vkitti_vits.pth",
            true,
        ),
    ] {
        let l = load(dev, &[fixture(&format!("{case}/{file}"))]);
        let Network::PerView(pv) = &l.network else {
            panic!("{case} loads as a per-view model")
        };
        assert_eq!(pv.metric, metric, "{case}");
        let io = io(case);
        let (shape, px) = values(&io, "pixel_values");
        let _g = no_grad();
        let x = Tensor::from_slice(dev, &px, &shape).unwrap();
        let got = pv.model.forward(&x).unwrap().to_vec().unwrap();
        let (_, want) = values(&io, "depth");
        let e = rel_err(&got, &want);
        assert!(e < 1e-3, "{case}: {e:.2e} off the PyTorch model");
    }
}

#[test]
fn the_legacy_torch_format_says_how_to_resave() {
    let e = WeightStore::open(&fixture("legacy/legacy.pth"))
        .err()
        .expect("the legacy format is refused")
        .to_string();
    assert!(e.contains("legacy.pth"), "{e}");
    assert!(e.contains("torch.save"), "{e}");
}

/// A hub cache holding the runner folder as a snapshot of `org/runner` (blobs, refs/main,
/// snapshots/<commit> with links), under a fresh root.
fn hub_cache(name: &str) -> PathBuf {
    let root = scratch_dir("layouts", name);
    let repo = root.join("models--org--runner");
    let commit = "0123456789abcdef0123456789abcdef01234567";
    let snap = repo.join("snapshots").join(commit);
    std::fs::create_dir_all(&snap).unwrap();
    std::fs::create_dir_all(repo.join("blobs")).unwrap();
    std::fs::create_dir_all(repo.join("refs")).unwrap();
    std::fs::write(repo.join("refs/main"), commit).unwrap();
    for (i, name) in ["encoder.pth", "depth.pth"].iter().enumerate() {
        let blob = repo.join("blobs").join(format!("blob{i}"));
        std::fs::copy(fixture("runner/weights_0").join(name), &blob).unwrap();
        let link = snap.join(name);
        let _ = std::fs::remove_file(&link);
        std::os::unix::fs::symlink(format!("../../blobs/blob{i}"), &link).unwrap();
    }
    root
}

#[test]
fn a_hub_repo_id_resolves_offline_to_the_same_depth() {
    let Some(dev) = dev() else { return };
    let root = hub_cache("hub_resolve");
    let snap = dino_sd::weights::hub::locate_in(&root, true, Path::new("org/runner")).unwrap();
    assert!(snap.starts_with(&root), "{}", snap.display());
    let by_id = load(dev, &[snap.clone()]);
    let by_path = load(dev, &[fixture("runner/weights_0")]);
    let (Network::Surround(a), Network::Surround(b)) = (&by_id.network, &by_path.network) else {
        panic!("both load as DINO-SD")
    };
    let io = io("runner");
    let (shape, px) = values(&io, "pixels");
    let _g = no_grad();
    let x = Tensor::from_slice(dev, &px, &shape).unwrap();
    let (da, db) = (
        a.forward(&x, false).unwrap().to_vec().unwrap(),
        b.forward(&x, false).unwrap().to_vec().unwrap(),
    );
    assert_eq!(da, db, "the repo id and the folder load the same network");
    let e = dino_sd::weights::hub::locate_in(&root, true, Path::new("org/missing"))
        .err()
        .unwrap()
        .to_string();
    assert!(
        e.contains("models--org--missing") || e.contains(&root.display().to_string()),
        "{e}"
    );
}

fn bin() -> &'static str {
    env!("CARGO_BIN_EXE_dino-sd")
}

/// `dino-sd convert` of the runner folder, through a hub id as well, writes a dino-sd checkpoint
/// that predicts the authors' depth; its metadata is complete, and a checkpoint missing a model
/// field, or holding a tensor no module reads, is refused by name.
#[test]
fn convert_writes_a_complete_checkpoint_and_loads_are_strict() {
    let Some(dev) = dev() else { return };
    let out = scratch_dir("layouts", "convert");
    let root = hub_cache("hub_convert");
    let converted = out.join("runner.safetensors");
    let _ = std::fs::remove_file(&converted);
    let run = std::process::Command::new(bin())
        .args(["convert", "--weights", "org/runner", "--out"])
        .arg(&converted)
        .env("HF_HUB_CACHE", &root)
        .env("HF_HUB_OFFLINE", "1")
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "convert failed: {}",
        String::from_utf8_lossy(&run.stderr)
    );
    check_runner(dev, &[converted.clone()]);
    let l = load(dev, &[converted.clone()]);
    assert_eq!(l.layout, dino_sd::weights::layout::Layout::DinoSd);
    let meta = l.meta.expect("a dino-sd checkpoint has metadata");
    assert_eq!(meta.model.attention_heads, 8);
    assert!(!meta.model.normalize && meta.model.batch_norm);

    // The same tensors with the model's `attention_heads` taken out of the metadata.
    let bytes = std::fs::read(&converted).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let (_, header) = safetensors::SafeTensors::read_metadata(&bytes).unwrap();
    let mut json: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["dino_sd"]).unwrap();
    json["model"]
        .as_object_mut()
        .unwrap()
        .remove("attention_heads");
    let tensors: Vec<(String, safetensors::tensor::TensorView)> = st.tensors();
    let write = |path: &Path, extra: Option<(&str, Vec<u8>)>, meta: &serde_json::Value| {
        let mut views = tensors.clone();
        let keep;
        if let Some((name, b)) = extra {
            keep = b;
            views.push((
                name.to_string(),
                safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![2], &keep)
                    .unwrap(),
            ));
            let m = [("dino_sd".to_string(), meta.to_string())]
                .into_iter()
                .collect();
            std::fs::write(path, safetensors::serialize(views, Some(m)).unwrap()).unwrap();
        } else {
            let m = [("dino_sd".to_string(), meta.to_string())]
                .into_iter()
                .collect();
            std::fs::write(path, safetensors::serialize(views, Some(m)).unwrap()).unwrap();
        }
    };
    let incomplete = out.join("incomplete.safetensors");
    write(&incomplete, None, &json);
    let e = published::load(dev, &[incomplete], LoadOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("attention_heads"), "{e}");

    let full: serde_json::Value =
        serde_json::from_str(&header.metadata().as_ref().unwrap()["dino_sd"]).unwrap();
    let extra = out.join("extra.safetensors");
    write(&extra, Some(("head.conv9.weight", vec![0u8; 8])), &full);
    let e = published::load(dev, &[extra], LoadOptions::default())
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("head.conv9.weight"), "{e}");
}

/// Depth Anything converts to a per-view checkpoint that predicts the same depth.
#[test]
fn convert_keeps_a_per_view_model_per_view() {
    let Some(dev) = dev() else { return };
    let out = scratch_dir("layouts", "convert_da");
    let converted = out.join("da.safetensors");
    let _ = std::fs::remove_file(&converted);
    let src = fixture("depth_anything_v2_metric/depth_anything_v2_metric_vkitti_vits.pth");
    let run = std::process::Command::new(bin())
        .args(["convert", "--f16", "--weights"])
        .arg(&src)
        .arg("--out")
        .arg(&converted)
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let l = load(dev, &[converted]);
    let Network::PerView(pv) = &l.network else {
        panic!("a per-view checkpoint")
    };
    assert!(pv.metric);
    let io = io("depth_anything_v2_metric");
    let (shape, px) = values(&io, "pixel_values");
    let _g = no_grad();
    let x = Tensor::from_slice(dev, &px, &shape).unwrap();
    let got = pv.model.forward(&x).unwrap().to_vec().unwrap();
    let (_, want) = values(&io, "depth");
    // bf16 weights stored as f16 round once more.
    let e = rel_err(&got, &want);
    assert!(e < 2e-2, "{e:.2e}");
}

/// `dino-sd eval` scores a Depth Anything checkpoint per view under the same protocol as
/// DINO-SD: a row of the Table 2 layout and eval.json, on a synthetic split.
#[test]
fn eval_scores_depth_anything_per_view_on_the_protocol() {
    let Some(_) = dev() else { return };
    let root = scratch_dir("layouts", "eval_da");
    let data = small_dataset(&root);
    let out = root.join("eval");
    let run = std::process::Command::new(bin())
        .args(["eval", "--split", "val", "--weights"])
        .arg(fixture("depth_anything_v2/depth_anything_v2_vits.pth"))
        .arg("--data")
        .arg(&data)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{err}");
    assert!(err.contains("run on each view alone"), "{err}");
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("eval.json")).unwrap()).unwrap();
    let text = json.to_string();
    assert!(text.contains("abs_rel"), "{text}");
}

/// A transformers Depth Anything folder (tests/fixtures/conform, written by save_pretrained)
/// loads as a per-view model through the same entry point and gives transformers' depth.
#[test]
fn transformers_depth_anything_folders_run_per_view() {
    let Some(dev) = dev() else { return };
    for case in ["depth_anything_relative", "depth_anything_metric"] {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
            .join("tests/fixtures/conform")
            .join(case);
        let l = load(dev, &[dir.clone()]);
        let Network::PerView(pv) = &l.network else {
            panic!("{case}: a per-view model")
        };
        assert_eq!(pv.metric, case.ends_with("metric"));
        let io = WeightStore::open(&dir.join("io.safetensors")).unwrap();
        let (shape, px) = values(&io, "pixel_values");
        let _g = no_grad();
        let x = Tensor::from_slice(dev, &px, &shape).unwrap();
        let got = pv.model.forward(&x).unwrap().to_vec().unwrap();
        let (_, want) = values(&io, "predicted_depth");
        let e = rel_err(&got, &want);
        assert!(e < 1e-3, "{case}: {e:.2e} off transformers'");
    }
}

/// The model configuration's default is the paper recipe's model: a field a caller leaves out
/// takes the paper's value, never a value of no recipe.
#[test]
fn the_default_model_is_the_paper_recipes() {
    assert_eq!(
        dino_sd::config::Recipe::Paper.defaults().model,
        DinoSdConfig::default()
    );
}
