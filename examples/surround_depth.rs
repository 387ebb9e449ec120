//! The embeddable API end to end, on a tiny model and synthetic data (no downloads): create the
//! engine, build a fresh DINO-SD, fine-tune it a few steps with the trainer, save a checkpoint, load
//! it back through the `Predictor` and predict six depth maps from six images of an arbitrary size.
//!
//! `cargo run --release --example surround_depth` (a few seconds on lavapipe). Pick an adapter with
//! `DINO_SD_ADAPTER=<name substring>`.

use dino_sd::data::sample::SurroundSample;
use dino_sd::data::source::{InMemory, TrainSample};
use dino_sd::data::synth::{frame, SynthConfig};
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::train::{StepOutcome, TrainConfig, Trainer};
use dino_sd::{Device, Predictor};

/// The six views of a synthetic sample with its dense depth as the ground truth.
fn train_sample(s: SurroundSample) -> TrainSample {
    let (gt_h, gt_w) = (
        s.views[0].image.height() as usize,
        s.views[0].image.width() as usize,
    );
    let gt = s
        .views
        .iter()
        .flat_map(|v| {
            v.dense_depth
                .as_ref()
                .expect("synth renders dense depth")
                .data
                .clone()
        })
        .collect();
    TrainSample {
        views: s.views.into_iter().map(|v| v.image).collect(),
        gt,
        gt_h,
        gt_w,
    }
}

/// `width` x `height` synthetic scenes, coarse LiDAR (only the dense depth is used here).
fn synth(width: u32, height: u32) -> SynthConfig {
    SynthConfig {
        width,
        height,
        azimuth_step_deg: 2.0,
        ..SynthConfig::new(7)
    }
}

fn main() -> dino_sd::Result<()> {
    // The engine: one device, no global state; None picks the best adapter (or DINO_SD_ADAPTER).
    let wanted = std::env::var("DINO_SD_ADAPTER").ok();
    let dev = Device::with_adapter(wanted.as_deref())?;
    println!("adapter: {}", dev.info().name);

    // Fine-tune a tiny fresh model on two 84x56 samples (multiples of the 14-pixel patch).
    let train = synth(84, 56);
    let data = InMemory(
        (0..2)
            .map(|i| train_sample(frame(&train, i).sample))
            .collect(),
    );
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 4,
        lr_encoder: 1e-3,
        lr_decoder: Some(3e-3),
        augmix: false,
        seed: 1,
        ..TrainConfig::default()
    };
    let model = DinoSd::fresh(&dev, &cfg.model, 0)?;
    let mut trainer = Trainer::new(&dev, cfg, model)?;
    for _ in 0..4 {
        match trainer.step(&data)? {
            StepOutcome::Applied(l) => println!(
                "step {}: loss {:.4} (SILog {:.4})",
                trainer.steps_taken(),
                l.total,
                l.silog
            ),
            StepOutcome::Skipped => {
                println!("step {}: skipped (non-finite)", trainer.steps_taken())
            }
        }
    }
    let ckpt = std::env::temp_dir()
        .join(format!("dino-sd-example-{}", std::process::id()))
        .join("model.safetensors");
    trainer.save(&ckpt)?;
    println!("saved {}", ckpt.display());

    // Load it back and predict six views of another size: resized to the 84x56 training size
    // inside, depth returned at 100x61.
    let predictor = Predictor::from_checkpoint(&dev, &ckpt)?.with_flip_tta(true);
    let test = frame(&synth(100, 61), 5).sample;
    let images: Vec<image::RgbImage> = test.views.iter().map(|v| v.image.clone()).collect();
    let depths = predictor.predict(&images)?;
    for (view, d) in test.views.iter().zip(&depths) {
        let (lo, hi) = d
            .data
            .iter()
            .fold((f32::INFINITY, 0f32), |(lo, hi), &z| (lo.min(z), hi.max(z)));
        println!(
            "{:<16} {}x{} depth {lo:6.2} .. {hi:6.2} m",
            view.camera.name(),
            d.width,
            d.height
        );
    }
    std::fs::remove_dir_all(ckpt.parent().unwrap())?;
    Ok(())
}
