//! The two recipes resolved from a config file, field by field, with explicit fields overriding
//! them; T_0 of half an epoch; `train --print-config`; and the crop and flip augmentation inside a
//! training step.

mod common;
use common::*;
use dino_sd::config::DataSource;
use dino_sd::data::source::{InMemory, TrainSample};
use dino_sd::model::mdpt::AttentionMode;
use dino_sd::train::{Recipe, StepOutcome, TrainConfig, Trainer};
use std::path::PathBuf;

fn file(name: &str, text: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("dino-sd-recipes-{}-{name}", std::process::id()));
    std::fs::write(&p, text).unwrap();
    p
}

const DATA: &str = "[data]\nkind = \"dir\"\npath = \"R\"\n";

#[test]
fn the_reference_recipe_sets_what_the_authors_code_sets() {
    let c = TrainConfig::from_file(&file(
        "ref.toml",
        &format!("recipe = \"reference\"\n{DATA}"),
    ))
    .unwrap();
    assert_eq!(c.recipe, Recipe::Reference);
    let m = &c.model;
    assert_eq!(m.encoder, "vitb14");
    assert_eq!(m.attention, AttentionMode::Reference);
    assert_eq!(m.attention_heads, 8);
    assert!(m.batch_norm);
    assert!(!m.normalize, "the authors feed raw [0, 1] pixels");
    assert_eq!(m.neck, [256, 512, 1024, 1024]);
    assert_eq!(m.features, 256);
    assert_eq!((c.lr_encoder, c.lr_decoder()), (5e-6, 5e-5));
    assert_eq!((c.samples_per_step, c.grad_accum), (1, 4));
    assert_eq!(
        c.restart_steps, None,
        "half an epoch, resolved from the data"
    );
    assert!(c.augmix && c.augment_crop && c.augment_flip);
}

#[test]
fn the_paper_recipe_sets_what_the_paper_states() {
    for text in [DATA.to_string(), format!("recipe = \"paper\"\n{DATA}")] {
        let c = TrainConfig::from_file(&file("paper.toml", &text)).unwrap();
        assert_eq!(c.recipe, Recipe::Paper);
        let m = &c.model;
        assert_eq!(m.attention, AttentionMode::Adjacent, "Eq. 2");
        assert_eq!(m.attention_heads, 8);
        assert!(!m.batch_norm && m.normalize);
        assert_eq!((c.lr_encoder, c.lr_decoder()), (5e-6, 2e-5));
        assert_eq!(c.grad_accum, 4, "4 GPUs x 1 sample, by accumulation");
        assert!(c.init.is_none(), "DINOv2 weights are the user's to name");
        assert!(c.augmix && c.augment_crop && c.augment_flip);
    }
}

#[test]
fn explicit_fields_override_the_recipe() {
    let text = format!(
        "recipe = \"reference\"\ngrad_accum = 2\naugment_flip = false\nlr_decoder = 1e-4\n{DATA}[model]\nbatch_norm = false\nattention_heads = 4\n"
    );
    let c = TrainConfig::from_file(&file("override.toml", &text)).unwrap();
    assert_eq!(c.grad_accum, 2);
    assert!(!c.augment_flip && c.augment_crop);
    assert_eq!(c.lr_decoder(), 1e-4);
    assert!(!c.model.batch_norm);
    assert_eq!(c.model.attention_heads, 4);
    // What the file leaves alone stays the recipe's.
    assert_eq!(c.model.attention, AttentionMode::Reference);
    assert!(!c.model.normalize);
    // JSON files resolve the same way.
    let json = file(
        "override.json",
        r#"{"recipe": "reference", "grad_accum": 2, "data": {"kind": "dir", "path": "R"}, "model": {"batch_norm": false}}"#,
    );
    let j = TrainConfig::from_file(&json).unwrap();
    assert_eq!((j.grad_accum, j.model.batch_norm), (2, false));
    assert_eq!(j.model.attention, AttentionMode::Reference);
    // Unknown keys are still refused, inside sections too.
    let e = TrainConfig::from_file(&file(
        "typo.toml",
        &format!("{DATA}[model]\nbatchnorm = true\n"),
    ))
    .unwrap_err()
    .to_string();
    assert!(e.contains("batchnorm"), "{e}");
}

#[test]
fn t0_is_half_an_epoch() {
    let mut c = TrainConfig {
        grad_accum: 4,
        ..TrainConfig::default()
    };
    assert_eq!(c.steps_per_epoch(16), 4);
    assert_eq!(c.steps_per_epoch(17), 5);
    c.resolve_schedule(16);
    assert_eq!((c.restart_steps, c.t0()), (Some(2), 2));
    c.resolve_schedule(1000);
    assert_eq!(
        c.restart_steps,
        Some(2),
        "resolved once, then kept (and checkpointed)"
    );
    let mut tiny = TrainConfig::default();
    tiny.resolve_schedule(1);
    assert_eq!(tiny.t0(), 1);
}

#[test]
fn print_config_prints_the_resolved_configuration() {
    let path = file(
        "print.toml",
        &format!("recipe = \"reference\"\n{DATA}[model]\nfeatures = 128\n"),
    );
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_dino-sd"))
        .args(["train", "--print-config", "--config"])
        .arg(&path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let text = String::from_utf8_lossy(&o.stdout);
    let printed: TrainConfig = toml::from_str(&text).unwrap();
    assert_eq!(printed, TrainConfig::from_file(&path).unwrap());
    assert!(
        text.contains("attention = \"reference\"") && text.contains("features = 128"),
        "{text}"
    );
}

/// A 6-view sample of 84 x 56 with depth rising towards the top.
fn sample(seed: u64) -> TrainSample {
    let (w, h) = (84usize, 56usize);
    let noise = rand_range(seed, 6 * w * h, 0.0, 1.0);
    let views = (0..6)
        .map(|v| {
            image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let n = noise[v * w * h + y as usize * w + x as usize];
                let c = (255.0 * (0.3 + 0.5 * y as f32 / h as f32 + 0.2 * n)) as u8;
                image::Rgb([c, c / 2, 255 - c])
            })
        })
        .collect();
    let gt = (0..6 * h * w)
        .map(|i| 2.0 + 30.0 * (1.0 - (i / w % h) as f32 / h as f32))
        .collect();
    TrainSample {
        views,
        gt,
        gt_h: h,
        gt_w: w,
    }
}

/// With crop and flip on, a step trains at the configured input size from larger views, and the
/// same seed gives the same step.
#[test]
fn crop_and_flip_run_inside_training_steps() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(1), sample(2), sample(3)]);
    let cfg = TrainConfig {
        data: Some(DataSource::Dir {
            path: "unused".into(),
            split: "train".into(),
            size: Some((42, 28)),
        }),
        model: dino_sd::model::dinosd::DinoSdConfig::tiny(),
        augmix: false,
        augment_crop: true,
        augment_flip: true,
        seed: 4,
        ..TrainConfig::default()
    };
    let loss = |cfg: &TrainConfig| {
        let model = dino_sd::model::dinosd::DinoSd::fresh(dev, &cfg.model, 1).unwrap();
        let mut tr = Trainer::new(dev, cfg.clone(), model).unwrap();
        let l: Vec<f32> = (0..3)
            .map(|_| match tr.step(&data).unwrap() {
                StepOutcome::Applied(l) => l.total,
                StepOutcome::Skipped => panic!("skipped step"),
            })
            .collect();
        (l, tr)
    };
    let (a, tr) = loss(&cfg);
    let (b, _) = loss(&cfg);
    assert_eq!(a, b, "the same seed must give the same augmented steps");
    assert_eq!(
        tr.config().restart_steps,
        Some(1),
        "half an epoch of 3 samples"
    );
    let (plain, _) = loss(&TrainConfig {
        augment_crop: false,
        augment_flip: false,
        ..cfg.clone()
    });
    assert_ne!(a, plain, "the augmentation changed nothing");
}
