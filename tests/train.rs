//! Training on small synthetic surround samples built here: the tiny DINO-SD learns (SILog falls 5x
//! within 200 steps), checkpoints resume exactly, non-finite steps are skipped and stop the run after
//! K in a row, and a failed checkpoint write leaves the previous checkpoint loadable.

mod common;
use common::*;
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::model::mdpt::AttentionMode;
use dino_sd::train::source::{InMemory, TrainSample};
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
    TrainSample { views, gt, gt_h: H, gt_w: W }
}

fn config(steps: u64, augmix: bool) -> TrainConfig {
    TrainConfig {
        model: DinoSdConfig { attention: AttentionMode::Adjacent, ..DinoSdConfig::tiny() },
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
    println!("SILog {first:.4} -> {best:.4} after {} steps", tr.step);
    assert!(best * 5.0 <= first, "SILog only went from {first} to {best} in {} steps", tr.step);
}

#[test]
fn resume_reproduces_the_uninterrupted_run() {
    let Some(dev) = dev() else { return };
    let data = InMemory(vec![sample(3), sample(4)]);
    let n = 3;
    let mut straight = trainer(dev, config(2 * n, true));
    let losses: Vec<f32> = (0..2 * n).map(|_| applied(straight.step(&data).unwrap()).total).collect();
    let dir = std::env::temp_dir().join(format!("dino-sd-resume-{}", std::process::id()));
    let ckpt = dir.join("ckpt.safetensors");
    let mut first = trainer(dev, config(2 * n, true));
    for _ in 0..n {
        first.step(&data).unwrap();
    }
    first.save(&ckpt).unwrap();
    drop(first);
    let mut resumed = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(resumed.step, n as u64);
    for (k, want) in losses.iter().enumerate().skip(n as usize) {
        let got = applied(resumed.step(&data).unwrap()).total;
        assert!((got - want).abs() <= 1e-5 * want.abs().max(1.0), "step {k}: resumed loss {got} vs uninterrupted {want}");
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
    assert_eq!(tr.skipped_total, 1);
    let err = tr.step(&good).unwrap_err().to_string();
    assert!(err.contains("step 2") && err.contains("2 consecutive"), "{err}");
    // The last good checkpoint still loads and trains.
    let mut again = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(again.step, 0);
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
    assert_eq!(std::fs::read(&ckpt).unwrap(), before, "the previous checkpoint changed");
    let resumed = Trainer::resume(dev, &ckpt).unwrap();
    assert_eq!(resumed.step, 1);
    std::fs::remove_dir_all(&dir).unwrap();
}
