//! Training on small synthetic surround samples built here: the tiny DINO-SD learns (SILog falls 5x
//! within 200 steps), checkpoints resume exactly, non-finite steps are skipped and stop the run after
//! K in a row, and a failed checkpoint write leaves the previous checkpoint loadable.

mod common;
use common::*;
use dino_sd::data::source::{InMemory, TrainSample};
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::model::mdpt::AttentionMode;
use dino_sd::train::{Recipe, StepOutcome, TrainConfig, Trainer};

const H: usize = 28;
const W: usize = 42;

/// Six views of a scene whose depth grows towards the top of each view; the colour encodes depth
/// with a texture, so depth is learnable from appearance. Sparse ground truth on every other pixel.
fn sample(seed: u64) -> TrainSample {
    let mut views = Vec::new();
    let mut gt = Vec::new();
    for v in 0..6u64 {
        let far = 20.0 + 10.0 * ((seed * 7 + v) % 5) as f32;
        let noise = rand_range(seed * 100 + v, H * W, 0.0, 1.0);
        let mut img = image::RgbImage::new(W as u32, H as u32);
        for y in 0..H {
            for x in 0..W {
                let t = y as f32 / (H - 1) as f32; // 0 at the top, 1 at the bottom
                let depth = 2.0 + far * (1.0 - t).powi(2);
                let c = (1.0 / depth).sqrt();
                let tex = 0.15 * noise[y * W + x] * (1.0 - t);
                let px = |k: f32| (((c * k + tex).clamp(0.0, 1.0)) * 255.0) as u8;
                img.put_pixel(x as u32, y as u32, image::Rgb([px(1.0), px(0.8), px(0.6)]));
                gt.push(if (x + y) % 2 == 0 { depth } else { 0.0 });
            }
        }
        views.push(img);
    }
    TrainSample {
        views,
        gt,
        gt_h: H,
        gt_w: W,
    }
}

fn config(steps: u64, augmix: bool) -> TrainConfig {
    TrainConfig {
        model: DinoSdConfig {
            attention: AttentionMode::Adjacent,
            ..DinoSdConfig::tiny()
        },
        recipe: Recipe::Paper,
        steps,
        lr_encoder: 1e-3,
        lr_decoder: Some(3e-3),
        restart_steps: Some(steps),
        augmix,
        seed: 5,
        ..TrainConfig::default()
    }
}

fn trainer(dev: &dino_sd::Device, cfg: TrainConfig) -> Trainer {
    let model = DinoSd::fresh(dev, &cfg.model, 1).unwrap();
    Trainer::new(dev, cfg, model).unwrap()
}

fn applied(o: StepOutcome) -> dino_sd::train::StepLoss {
    match o {
        StepOutcome::Applied(l) => l,
        StepOutcome::Skipped => panic!("unexpected skipped step"),
    }
}

#[test]
fn tiny_model_cuts_silog_five_times_within_200_steps() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(1), sample(2)]);
    let mut tr = trainer(dev, config(200, false));
    let first = applied(tr.step(&data).unwrap()).silog;
    let mut best = first;
    for _ in 1..200 {
        best = best.min(applied(tr.step(&data).unwrap()).silog);
        if best * 5.0 <= first {
            break;
        }
    }
    println!(
        "SILog {first:.4} -> {best:.4} after {} steps",
        tr.steps_taken()
    );
    assert!(
        best * 5.0 <= first,
        "SILog only went from {first} to {best} in {} steps",
        tr.steps_taken()
    );
}

#[test]
fn resume_reproduces_the_uninterrupted_run() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(3), sample(4)]);
    let n = 3;
    let mut straight = trainer(dev, config(2 * n, true));
    let losses: Vec<f32> = (0..2 * n)
        .map(|_| applied(straight.step(&data).unwrap()).total)
        .collect();
    let dir = std::env::temp_dir().join(format!("dino-sd-resume-{}", std::process::id()));
    let ckpt = dir.join("ckpt.safetensors");
    let mut first = trainer(dev, config(2 * n, true));
    for _ in 0..n {
        first.step(&data).unwrap();
    }
    first.save(&ckpt).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(resumed.steps_taken(), n as u64);
    for (k, want) in losses.iter().enumerate().skip(n as usize) {
        let got = applied(resumed.step(&data).unwrap()).total;
        assert!(
            (got - want).abs() <= 1e-5 * want.abs().max(1.0),
            "step {k}: resumed loss {got} vs uninterrupted {want}"
        );
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn non_finite_steps_are_skipped_then_stop_the_run() {
    let Some(dev) = dev() else { return };
    let good = InMemory(vec![sample(5)]);
    let mut cfg = config(10, false);
    cfg.max_bad_steps = 2;
    cfg.lr_decoder = Some(f32::INFINITY);
    let mut tr = trainer(dev, cfg);
    let dir = std::env::temp_dir().join(format!("dino-sd-nan-{}", std::process::id()));
    let ckpt = dir.join("last-good.safetensors");
    tr.save(&ckpt).unwrap();
    // An infinite learning rate makes the first applied step produce non-finite weights, so the
    // following steps' losses are NaN: skipped, counted, then the run stops naming the step.
    let _ = tr.step(&good).unwrap();
    let second = tr.step(&good).unwrap();
    assert!(matches!(second, StepOutcome::Skipped), "{second:?}");
    assert_eq!(tr.skipped().0, 1);
    let err = tr.step(&good).unwrap_err().to_string();
    assert!(
        err.contains("step 2") && err.contains("2 consecutive"),
        "{err}"
    );
    // The last good checkpoint still loads and trains.
    let mut again = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(again.steps_taken(), 0);
    assert!(again.step(&good).is_ok());
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn failed_checkpoint_write_keeps_the_previous_checkpoint() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(7)]);
    let mut tr = trainer(dev, config(4, false));
    tr.step(&data).unwrap();
    let dir = std::env::temp_dir().join(format!("dino-sd-atomic-{}", std::process::id()));
    let ckpt = dir.join("ckpt.safetensors");
    tr.save(&ckpt).unwrap();
    let before = std::fs::read(&ckpt).unwrap();
    tr.step(&data).unwrap();
    // Simulate an interrupted write: the temporary file cannot be created (a directory is in its way).
    std::fs::create_dir_all(dino_sd::data::io::temp_path(&ckpt)).unwrap();
    assert!(tr.save(&ckpt).is_err());
    assert_eq!(
        std::fs::read(&ckpt).unwrap(),
        before,
        "the previous checkpoint changed"
    );
    let resumed = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(resumed.steps_taken(), 1);
    std::fs::remove_dir_all(&dir).unwrap();
}

fn da_fixture() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures/conform/depth_anything_relative")
}

/// DINO-SD shaped like the Depth Anything fixture (encoder 32 wide, 4 layers; neck [8, 16, 24, 32]).
fn da_shaped() -> DinoSdConfig {
    DinoSdConfig {
        neck: vec![8, 16, 24, 32],
        ..DinoSdConfig::tiny()
    }
}

#[test]
fn initialises_from_depth_anything_and_dinov2_checkpoints() {
    let Some(dev) = dev() else { return };
    use dino_sd::weights::WeightStore;
    let cfg = TrainConfig {
        model: da_shaped(),
        init: Some(da_fixture()),
        ..config(2, false)
    };
    let model = dino_sd::train::build_model(dev, &cfg).unwrap();
    // The encoder and DPT weights are the checkpoint's; the attention blocks are fresh.
    let ws = WeightStore::open(&da_fixture()).unwrap();
    let want = ws
        .host("neck.convs.2.weight", &[16, 24, 3, 3])
        .unwrap()
        .to_vec();
    let got = model
        .params()
        .into_iter()
        .find(|(_, n, _)| n == "neck.convs.2.weight")
        .unwrap()
        .2
        .to_vec()
        .unwrap();
    assert_eq!(got, want);
    assert!(model
        .params()
        .iter()
        .any(|(_, n, _)| n.starts_with("mdpt.3.")));
    // The same backbone as a bare DINOv2 checkpoint: the decoder starts fresh.
    let dir = std::env::temp_dir().join(format!("dino-sd-init-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let bytes = std::fs::read(da_fixture().join("model.safetensors")).unwrap();
    let st = safetensors::SafeTensors::deserialize(&bytes).unwrap();
    let kept: Vec<(String, safetensors::tensor::TensorView)> = st
        .tensors()
        .into_iter()
        .filter_map(|(n, v)| n.strip_prefix("backbone.").map(|s| (s.to_string(), v)))
        .collect();
    std::fs::write(
        dir.join("model.safetensors"),
        safetensors::serialize(kept, None).unwrap(),
    )
    .unwrap();
    let cfg = TrainConfig {
        model: da_shaped(),
        init: Some(dir.join("model.safetensors")),
        ..config(2, false)
    };
    let mut tr = Trainer::new(
        dev,
        cfg.clone(),
        dino_sd::train::build_model(dev, &cfg).unwrap(),
    )
    .unwrap();
    assert!(matches!(
        tr.step(&InMemory(vec![sample(8)])).unwrap(),
        StepOutcome::Applied(_)
    ));
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn reference_recipe_and_encoder_presets_train() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(9)]);
    // The authors' recipe: SimpleAdj attention, BatchNorm in the fusion units, sqrt SILog on the
    // mean of the clean and AugMix depths, raw [0, 1] input.
    let model = DinoSdConfig {
        attention: AttentionMode::Reference,
        batch_norm: true,
        normalize: false,
        ..DinoSdConfig::tiny()
    };
    let mut tr = trainer(
        dev,
        TrainConfig {
            model,
            recipe: Recipe::Reference,
            ..config(3, true)
        },
    );
    let losses: Vec<f32> = (0..3)
        .map(|_| applied(tr.step(&data).unwrap()).total)
        .collect();
    assert!(losses.iter().all(|l| l.is_finite()), "{losses:?}");
    // The ViT-S/14 preset with the Depth Anything small decoder, joint self-attention.
    let model = DinoSdConfig {
        encoder: "vits14".into(),
        neck: vec![48, 96, 192, 384],
        features: 64,
        attention: AttentionMode::SelfJoint,
        attention_heads: 4,
        ..DinoSdConfig::default()
    };
    let mut tr = trainer(
        dev,
        TrainConfig {
            model,
            ..config(1, false)
        },
    );
    assert!(applied(tr.step(&data).unwrap()).total.is_finite());
}

#[test]
fn short_synthetic_run_lowers_validation_absrel() {
    let Some(dev) = dev() else { return };
    use dino_sd::data::dataset::SurroundDataset;
    use dino_sd::eval::protocol::{evaluate_condition, Condition, ProtocolOptions};
    let dir = std::env::temp_dir().join(format!("dino-sd-val-{}", std::process::id()));
    let mut sc = dino_sd::data::synth::SynthConfig::new(11);
    (sc.width, sc.height) = (56, 42);
    dino_sd::data::synth::write_dataset(&sc, &dir, 6, Default::default()).unwrap();
    let train = SurroundDataset::open(&dir, "train", None).unwrap();
    let val = SurroundDataset::open(&dir, "val", None).unwrap();
    let opts = ProtocolOptions {
        metrics: Default::default(),
        focal_scale: None,
        seed: 0,
    };
    let absrel = |m: DinoSd| {
        let p = dino_sd::infer::Predictor::new(dev, m);
        evaluate_condition(&p, &val, &Condition::Clean, &opts, || {})
            .unwrap()
            .metrics
            .abs_rel
    };
    let cfg = config(40, true);
    let before = absrel(DinoSd::fresh(dev, &cfg.model, 1).unwrap());
    let mut tr = trainer(dev, cfg);
    for _ in 0..40 {
        tr.step(&train).unwrap();
    }
    let ckpt = dir.join("m.safetensors");
    tr.save(&ckpt).unwrap();
    let after = absrel(
        dino_sd::infer::Predictor::from_checkpoint(dev, &ckpt)
            .unwrap()
            .into_model()
            .expect("a DINO-SD checkpoint"),
    );
    println!("validation AbsRel {before:.3} -> {after:.3}");
    assert!(
        after < before,
        "validation AbsRel went from {before} to {after}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Saved activations stored as f16 keep a 20-step training loss curve within 1e-2 (relative) of
/// the f32 run.
#[test]
fn f16_saved_activations_follow_the_f32_loss_curve() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(7), sample(8)]);
    let curve = |f16_saved: bool| -> Vec<f32> {
        let mut cfg = config(20, false);
        cfg.model.f16_saved = f16_saved;
        let mut tr = trainer(dev, cfg);
        (0..20)
            .map(|_| applied(tr.step(&data).unwrap()).total)
            .collect()
    };
    let (full, half) = (curve(false), curve(true));
    for (k, (a, b)) in full.iter().zip(&half).enumerate() {
        assert!(
            (a - b).abs() <= 1e-2 * a.abs(),
            "step {k}: loss {b} with f16 saved activations, {a} with f32"
        );
    }
    assert_ne!(
        full, half,
        "f16 storage changed nothing: nothing was stored at half size"
    );
}
