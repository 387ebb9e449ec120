//! `bench soak`: long runs of the tiny model that show whether memory stays flat. Training steps
//! on synthetic surround samples, then inference calls through a `Predictor` of the trained model,
//! sampling every `every` iterations the process's resident set (Linux /proc/self/status), the
//! pool's bytes in use and allocated, its peak, the buffers it has ever created and the operand
//! textures' bytes. A flat run creates no buffer and grows no pool after warm-up; the resident set
//! may still move by the allocator's slack.

use crate::data::source::{InMemory, TrainSample};
use crate::device::Device;
use crate::error::Result;
use crate::infer::Predictor;
use crate::model::dinosd::{DinoSd, DinoSdConfig};
use crate::train::{TrainConfig, Trainer};

/// One sample of a soak run.
#[derive(Clone, Debug, serde::Serialize)]
pub struct SoakSample {
    /// "train" or "infer".
    pub phase: &'static str,
    /// Iterations of the phase completed.
    pub iteration: u64,
    pub rss_bytes: Option<u64>,
    pub pool_in_use_bytes: u64,
    pub pool_allocated_bytes: u64,
    pub pool_peak_bytes: u64,
    pub buffers_created: u64,
    pub texture_bytes: u64,
}

fn sample_now(dev: &Device, phase: &'static str, iteration: u64) -> SoakSample {
    let s = dev.pool_stats();
    SoakSample {
        phase,
        iteration,
        rss_bytes: super::model::resident().map(|r| r.0),
        pool_in_use_bytes: s.in_use_bytes,
        pool_allocated_bytes: s.allocated_bytes,
        pool_peak_bytes: s.peak_in_use_bytes,
        buffers_created: s.created,
        texture_bytes: dev.texture_bytes(),
    }
}

/// Six `w` x `h` views of a deterministic pattern with a sparse depth that grows down the image.
fn synthetic(seed: u64, w: u32, h: u32) -> TrainSample {
    let views = (0..6u64)
        .map(|v| {
            image::RgbImage::from_fn(w, h, |x, y| {
                let t = (x as u64 * 7 + y as u64 * 13 + v * 31 + seed * 17) % 251;
                image::Rgb([t as u8, (t * 3 % 251) as u8, (255 - t) as u8])
            })
        })
        .collect();
    let (gw, gh) = (w as usize, h as usize);
    let gt = (0..6 * gh * gw)
        .map(|i| match i % 5 {
            0 => 2.0 + 40.0 * ((i / gw) % gh) as f32 / gh as f32,
            _ => 0.0,
        })
        .collect();
    TrainSample {
        views,
        gt,
        gt_h: gh,
        gt_w: gw,
    }
}

/// `steps` training steps of the tiny model on four synthetic samples of `size` (w, h), then
/// `infer` predictions of one sample through a `Predictor`; `on_sample` sees every `every`-th
/// iteration of each phase (and the last). Returns all samples.
pub fn soak(
    dev: &Device,
    (steps, infer, every): (u64, u64, u64),
    size: (u32, u32),
    mut on_sample: impl FnMut(&SoakSample),
) -> Result<Vec<SoakSample>> {
    let every = every.max(1);
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps,
        augmix: false,
        seed: 3,
        ..TrainConfig::default()
    };
    let model = DinoSd::fresh(dev, &cfg.model, 3)?;
    let mut tr = Trainer::new(dev, cfg, model)?;
    let data = InMemory((0..4).map(|s| synthetic(s, size.0, size.1)).collect());
    let mut out = Vec::new();
    let mut keep = |s: SoakSample, out: &mut Vec<SoakSample>| {
        on_sample(&s);
        out.push(s);
    };
    keep(sample_now(dev, "train", 0), &mut out);
    for t in 1..=steps {
        tr.step(&data)?;
        if t % every == 0 || t == steps {
            keep(sample_now(dev, "train", t), &mut out);
        }
    }
    let predictor = Predictor::new(dev, tr.into_model());
    let views = data.0[0].views.clone();
    for i in 1..=infer {
        predictor.predict(&views)?;
        if i % every == 0 || i == infer {
            keep(sample_now(dev, "infer", i), &mut out);
        }
    }
    Ok(out)
}
