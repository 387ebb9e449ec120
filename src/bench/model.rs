//! `dino-sd bench model`: inference latency and training-step time of the DINOv2 encoder alone or
//! of the whole DINO-SD (encoder + M-DPT decoder + head) with fresh weights, plus the peak bytes the
//! buffer pool handed out while the measured runs ran. `tools/torch_peer.py` measures the same
//! configuration in PyTorch and prints the same JSON fields.
//!
//! Shapes: V views (a multiple of 6 for the whole model: B = V / 6 samples), 3 x H x W pixels in
//! [0, 1], H and W multiples of 14.

use super::{flops, median};
use crate::data::sample::VIEWS;
use crate::data::source::{InMemory, TrainSample};
use crate::device::Device;
use crate::error::{Error, Result};
use crate::model::config::Dinov2Config;
use crate::model::dinosd::{DinoSd, DinoSdConfig};
use crate::model::dinov2::{check_input_size, Dinov2};
use crate::nn::optim::{AdamW, AdamWConfig};
use crate::rng::Rng;
use crate::tensor::{no_grad, Tensor};
use crate::train::{TrainConfig, Trainer};
use crate::weights::WeightStore;
use serde::Serialize;
use std::time::Instant;

/// What is timed.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Mode {
    /// The DINOv2 forward on V x 3 x H x W (`last_hidden_state`).
    Encoder,
    /// DINO-SD: encoder, neck, cross-view attention, fusion and head.
    Model,
}

impl Mode {
    pub fn name(self) -> &'static str {
        match self {
            Mode::Encoder => "encoder",
            Mode::Model => "model",
        }
    }
}

/// Decoder widths for a preset.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Decoder {
    /// The Depth Anything decoder of the encoder's size (transformers' depth-anything-{small,base,
    /// large}-hf configs; V2 giant): vits14 neck [48, 96, 192, 384] / 64 features, vitb14 [96, 192,
    /// 384, 768] / 128, vitl14 [256, 512, 1024, 1024] / 256, vitg14 [1536; 4] / 384.
    DepthAnything,
    /// DINO-SD's hard-coded neck [256, 512, 1024, 1024] / 256 features (DINO-SD dpt_decoder_adj.py).
    DinoSd,
}

#[derive(Clone, Debug)]
pub struct ModelBench {
    /// tiny, vits14, vitb14, vitl14, vitg14 (optionally with `_reg`).
    pub preset: String,
    pub h: usize,
    pub w: usize,
    pub views: usize,
    pub iters: usize,
    pub warmup: usize,
    pub mode: Mode,
    pub train: bool,
    /// Training steps see the views plus two AugMix copies.
    pub augmix: bool,
    /// Activation checkpointing of the encoder blocks.
    pub checkpoint: bool,
    /// Saved activations stored as f16.
    pub f16_saved: bool,
    /// After timing, profile one more inference (and training step) per op (printed to stderr).
    pub profile: bool,
    pub decoder: Decoder,
    pub seed: u64,
    /// The adapter's peak GFLOP/s for the % of peak; None: not reported.
    pub peak_gflops: Option<f64>,
}

/// One measured configuration, as one JSON line.
#[derive(Clone, Debug, Serialize)]
pub struct ModelBenchResult {
    pub engine: &'static str,
    pub adapter: String,
    pub preset: String,
    pub size: String,
    pub views: usize,
    pub mode: &'static str,
    pub decoder: &'static str,
    pub iters: usize,
    pub warmup: usize,
    pub augmix: bool,
    pub checkpoint: bool,
    pub f16_saved: bool,
    /// Median wall milliseconds of graph build + realize + device sync.
    pub infer_ms: f64,
    /// Median summed GPU time of the passes (timestamp queries), where the adapter has them.
    pub infer_gpu_ms: Option<f64>,
    /// Kernel dispatches and queue submissions of one inference run.
    pub infer_dispatches: u64,
    pub infer_submissions: u64,
    /// Bind groups created by the last measured inference run (0 where it reuses those of the run
    /// before it), and host ms per run spent recording dispatches.
    pub infer_bind_groups: u64,
    pub infer_record_ms: f64,
    /// Median wall milliseconds of one training step (forward, backward, AdamW), with `--train`.
    pub train_step_ms: Option<f64>,
    pub train_gpu_ms: Option<f64>,
    /// Kernel dispatches and queue submissions of one training step.
    pub train_dispatches: Option<u64>,
    pub train_submissions: Option<u64>,
    pub train_bind_groups: Option<u64>,
    pub train_record_ms: Option<f64>,
    /// Peak bytes handed out by the pool during the measured inference runs (parameters included).
    pub peak_bytes: u64,
    /// The same during the measured training steps (parameters, moments and gradients included).
    pub train_peak_bytes: Option<u64>,
    /// `peak_bytes` and `train_peak_bytes` with the operand textures alive at the same moment.
    pub peak_with_textures_bytes: u64,
    pub train_peak_with_textures_bytes: Option<u64>,
    /// Growth of the process's peak resident set during the measured inference runs (with their
    /// warm-up), PyTorch's CPU `peak_bytes` measure: on a CPU adapter the pool, the operand
    /// textures and the driver's own memory together.
    pub rss_growth_bytes: Option<u64>,
    /// The same over the measured training steps.
    pub train_rss_growth_bytes: Option<u64>,
    /// Bytes of the parameters on the device.
    pub param_bytes: u64,
    /// Bytes of the operand textures at the end of the run (outside the pool and its peaks; one
    /// texture per operand shape, kept for reuse; see `device::TexOperand`).
    pub texture_bytes: u64,
    /// Analytic forward GFLOP (see `flops`); a training step counts 3x.
    pub gflop: f64,
    pub infer_gflops: f64,
    pub train_gflops: Option<f64>,
    pub peak_gflops: Option<f64>,
    /// Inference GFLOP/s as % of `peak_gflops`.
    pub pct_peak: Option<f64>,
}

/// Peak GFLOP/s assumed for an adapter: for a CPU adapter (lavapipe) 95 per core, the 256-bit FMA
/// peak of GPU-NOTES.md (about 190 on 2 cores); None for other adapters (pass `--peak-gflops`).
pub fn default_peak_gflops(dev: &Device) -> Option<f64> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    dev.is_cpu().then_some(95.0 * cores as f64)
}

/// The DINO-SD configuration of a bench preset.
pub fn preset_config(preset: &str, decoder: Decoder) -> Result<DinoSdConfig> {
    if preset == "tiny" {
        return Ok(DinoSdConfig::tiny());
    }
    let ec = Dinov2Config::by_name(preset).map_err(|_| Error::Config(format!("unknown preset {preset:?}; use tiny, vits14, vitb14, vitl14 or vitg14 (optionally with _reg)")))?;
    let (neck, features) = match (decoder, ec.hidden_size) {
        (Decoder::DinoSd, _) | (Decoder::DepthAnything, 1024) => (vec![256, 512, 1024, 1024], 256),
        (Decoder::DepthAnything, 384) => (vec![48, 96, 192, 384], 64),
        (Decoder::DepthAnything, 768) => (vec![96, 192, 384, 768], 128),
        (Decoder::DepthAnything, _) => (vec![1536; 4], 384),
    };
    Ok(DinoSdConfig {
        encoder: preset.into(),
        hidden_size: ec.hidden_size,
        layers: ec.num_hidden_layers,
        heads: ec.num_attention_heads,
        image_size: ec.image_size,
        neck,
        features,
        ..DinoSdConfig::default()
    })
}

/// What `time_fn` measured: medians, and launches per run.
#[derive(Clone, Copy)]
struct Timing {
    wall_ms: f64,
    gpu_ms: Option<f64>,
    dispatches: u64,
    submissions: u64,
    /// Bind groups created by the last measured run (0 where it reuses every one of the run
    /// before it).
    bind_groups: u64,
    /// Host milliseconds per run spent recording dispatches.
    record_ms: f64,
    /// Growth of the process's peak resident set over its resident set before the measured runs
    /// (the warm-up runs included), as tools/torch_peer.py measures PyTorch on a CPU; None where
    /// /proc is not there.
    rss_growth: Option<u64>,
}

/// The pool's peak in the current window, alone and with the operand textures.
fn peaks(dev: &Device) -> (u64, u64) {
    let s = dev.pool_stats();
    (s.peak_in_use_bytes, s.peak_with_textures_bytes)
}

/// The process's resident set and its peak so far, in bytes (Linux /proc/self/status).
pub(crate) fn resident() -> Option<(u64, u64)> {
    let status = std::fs::read_to_string("/proc/self/status").ok()?;
    let kb = |key: &str| -> Option<u64> {
        let line = status.lines().find(|l| l.starts_with(key))?;
        line[key.len()..]
            .trim()
            .trim_end_matches("kB")
            .trim()
            .parse::<u64>()
            .ok()
            .map(|k| k * 1024)
    };
    Some((kb("VmRSS:")?, kb("VmHWM:")?))
}

/// Runs `f` `warmup` times, then `iters` times with the device synchronised before the clock is
/// read: median wall ms, median GPU ms where timestamps exist, dispatches and submissions per run.
fn time_fn(
    dev: &Device,
    warmup: usize,
    iters: usize,
    mut f: impl FnMut() -> Result<()>,
) -> Result<Timing> {
    for _ in 0..warmup {
        f()?;
    }
    dev.sync()?;
    dev.trim_pool();
    dev.reset_pool_peak();
    let rss_before = resident().map(|r| r.0);
    let (mut wall, mut gpu) = (Vec::new(), Vec::new());
    let before = dev.counters();
    let mut last_groups = 0;
    for _ in 0..iters.max(1) {
        let groups_before = dev.counters().bind_groups;
        let timing = dev.start_gpu_timer();
        let start = Instant::now();
        f()?;
        dev.sync()?;
        wall.push(start.elapsed().as_secs_f64() * 1e3);
        last_groups = dev.counters().bind_groups - groups_before;
        if timing {
            gpu.extend(dev.stop_gpu_timer()?);
        }
    }
    let after = dev.counters();
    let n = iters.max(1) as u64;
    let rss_growth = rss_before
        .zip(resident())
        .map(|(before, (_, peak))| peak.saturating_sub(before));
    Ok(Timing {
        wall_ms: median(wall),
        gpu_ms: (!gpu.is_empty()).then(|| median(gpu)),
        dispatches: (after.dispatches - before.dispatches) / n,
        submissions: (after.submissions - before.submissions) / n,
        bind_groups: last_groups,
        record_ms: (after.record_ns - before.record_ns) as f64 / 1e6 / n as f64,
        rss_growth,
    })
}

/// Six random views (and a smooth depth ground truth) per sample, for the training step.
fn random_samples(h: usize, w: usize, samples: usize, seed: u64) -> InMemory {
    let mut rng = Rng::new(seed);
    let sample = |rng: &mut Rng| {
        let views = (0..VIEWS)
            .map(|_| {
                image::RgbImage::from_fn(w as u32, h as u32, |_, _| {
                    image::Rgb([0; 3].map(|_: u8| rng.below(256) as u8))
                })
            })
            .collect();
        let gt = (0..VIEWS * h * w)
            .map(|i| 2.0 + 40.0 * ((i / w) % h) as f32 / h as f32)
            .collect();
        TrainSample {
            views,
            gt,
            gt_h: h,
            gt_w: w,
        }
    };
    InMemory((0..samples).map(|_| sample(&mut rng)).collect())
}

/// The per-op profile of one `what`, by op name (shape classes summed), slowest first, to stderr.
fn print_profile(what: &str, rows: &[(String, f64, usize)]) {
    let mut by_op: std::collections::BTreeMap<&str, (f64, usize)> = Default::default();
    for (name, ms, n) in rows {
        let e = by_op
            .entry(name.split(' ').next().unwrap_or(name))
            .or_default();
        e.0 += ms;
        e.1 += n;
    }
    let mut v: Vec<_> = by_op.into_iter().collect();
    v.sort_by(|a, b| b.1 .0.total_cmp(&a.1 .0));
    let total: f64 = v.iter().map(|(_, (ms, _))| ms).sum();
    eprintln!("profile of one {what} (each node synchronised on its own): {total:.1} ms");
    for (op, (ms, n)) in v {
        eprintln!(
            "  {op:<20} {n:>6} nodes {ms:>10.1} ms {:>5.1}%",
            100.0 * ms / total
        );
    }
    eprintln!("slowest shape classes (op [output shape] <- first input's strides):");
    for (name, ms, n) in rows.iter().take(PROFILE_TOP) {
        eprintln!("  {ms:>10.1} ms {n:>5}x  {name}");
    }
}

/// How many shape classes the profile lists after its per-op totals.
const PROFILE_TOP: usize = 30;

fn param_bytes(params: &[Tensor]) -> u64 {
    params.iter().map(|t| 4 * t.numel() as u64).sum()
}

/// What one mode measured: (wall ms, GPU ms) pairs and pool peaks.
struct Measured {
    infer: Timing,
    /// (pool peak, pool peak with the operand textures) of each mode.
    infer_peak: (u64, u64),
    train: Option<Timing>,
    train_peak: Option<(u64, u64)>,
    param_bytes: u64,
}

fn measure_encoder(dev: &Device, b: &ModelBench, ec: &Dinov2Config) -> Result<Measured> {
    let mut enc = Dinov2::load(&WeightStore::fresh(b.seed), dev, ec, "")?;
    enc.checkpoint_blocks = b.checkpoint;
    let px = Tensor::rand_uniform(dev, &[b.views, 3, b.h, b.w], 0.0, 1.0, b.seed + 1);
    px.realize()?;
    let named = enc.params();
    let pbytes = param_bytes(&named.iter().map(|(_, t)| t.clone()).collect::<Vec<_>>());
    let infer = time_fn(dev, b.warmup, b.iters, || {
        let _g = no_grad();
        enc.forward(&px)?.last_hidden_state.realize()
    })?;
    let infer_peak = peaks(dev);
    let (mut train, mut train_peak) = (None, None);
    if b.train {
        // A stand-in loss (mean square of the tokens): the encoder's backward and AdamW are the cost.
        let mut opt = AdamW::new(
            named.into_iter().map(|(n, t)| (0, n, t)).collect(),
            vec![5e-6],
            AdamWConfig::default(),
        )?;
        train = Some(time_fn(dev, b.warmup, b.iters, || {
            let _half = b.f16_saved.then(crate::tensor::save_f16);
            let y = enc.forward(&px)?.last_hidden_state;
            y.mul(&y).mean_all().backward()?;
            opt.step(&[5e-6])?;
            opt.zero_grad();
            Ok(())
        })?);
        train_peak = Some(peaks(dev));
    }
    Ok(Measured {
        infer,
        infer_peak,
        train,
        train_peak,
        param_bytes: pbytes,
    })
}

/// A fresh model of `cfg` and its parameter bytes.
fn fresh_model(dev: &Device, b: &ModelBench, cfg: &DinoSdConfig) -> Result<(DinoSd, u64)> {
    let model = DinoSd::fresh(dev, cfg, b.seed)?;
    let params: Vec<Tensor> = model.params().into_iter().map(|(_, _, t)| t).collect();
    let bytes = param_bytes(&params);
    Ok((model, bytes))
}

/// One training step per sample of `b.views`, the paper recipe, AugMix as `b` says.
fn train_config(b: &ModelBench, cfg: &DinoSdConfig) -> TrainConfig {
    TrainConfig {
        model: cfg.clone(),
        augmix: b.augmix,
        samples_per_step: b.views / VIEWS,
        seed: b.seed,
        ..TrainConfig::default()
    }
}

fn measure_model(dev: &Device, b: &ModelBench, cfg: &DinoSdConfig) -> Result<Measured> {
    if !b.views.is_multiple_of(VIEWS) {
        return Err(Error::Config(format!("the whole model takes {VIEWS} views per sample; got --views {} (use a multiple of 6, or --encoder-only)", b.views)));
    }
    let (model, pbytes) = fresh_model(dev, b, cfg)?;
    let px = Tensor::rand_uniform(dev, &[b.views, 3, b.h, b.w], 0.0, 1.0, b.seed + 1);
    px.realize()?;
    let infer = time_fn(dev, b.warmup, b.iters, || {
        let _g = no_grad();
        model.forward(&px, false)?.realize()
    })?;
    let infer_peak = peaks(dev);
    if b.profile {
        let _g = no_grad();
        crate::tensor::profile_start();
        model.forward(&px, false)?.realize()?;
        print_profile("inference", &crate::tensor::profile_report());
    }
    drop(px);
    let (mut train, mut train_peak) = (None, None);
    if b.train {
        let samples = b.views / VIEWS;
        let mut tr = Trainer::new(dev, train_config(b, cfg), model)?;
        let src = random_samples(b.h, b.w, samples, b.seed + 2);
        train = Some(time_fn(dev, b.warmup, b.iters, || {
            tr.step(&src).map(|_| ())
        })?);
        train_peak = Some(peaks(dev));
        if b.profile {
            crate::tensor::profile_start();
            tr.step(&src)?;
            print_profile("training step", &crate::tensor::profile_report());
        }
    }
    Ok(Measured {
        infer,
        infer_peak,
        train,
        train_peak,
        param_bytes: pbytes,
    })
}

/// What a training step of the whole model would hold, from its tape alone (nothing runs).
#[derive(Clone, Debug, Serialize)]
pub struct TapeEstimate {
    pub engine: &'static str,
    pub preset: String,
    pub decoder: &'static str,
    pub size: String,
    pub views: usize,
    pub augmix: bool,
    pub checkpoint: bool,
    pub f16_saved: bool,
    /// Pool bytes of the tensors the backward rules save.
    pub saved_bytes: u64,
    pub tape_nodes: usize,
    pub param_bytes: u64,
    /// saved + 4 x parameters (the parameters, their gradients and AdamW's two moments): the
    /// resident part of a step's peak; the measured peak adds one chunk's working set.
    pub resident_bytes: u64,
    /// The largest groups of saved tensors (by the op that saved them and their shape).
    pub largest_saved: Vec<SavedGroup>,
}

/// Saved tensors of one op and shape on a step's tape.
#[derive(Debug, Clone, serde::Serialize)]
pub struct SavedGroup {
    /// `"op [shape]"`.
    pub what: String,
    pub bytes: u64,
    pub count: usize,
}

/// How many groups of saved tensors `--tape-only` lists.
const TAPE_TOP: usize = 15;

/// Builds the configuration's training graph for one step and measures its tape.
pub fn tape_estimate(dev: &Device, b: &ModelBench) -> Result<TapeEstimate> {
    check_input_size(b.h, b.w, 14)?;
    if b.views == 0 || !b.views.is_multiple_of(VIEWS) {
        return Err(Error::Config(format!(
            "--tape-only builds the whole model on samples of {VIEWS} views; got --views {}",
            b.views
        )));
    }
    let mut cfg = preset_config(&b.preset, b.decoder)?;
    cfg.checkpoint_blocks = b.checkpoint;
    cfg.f16_saved = b.f16_saved;
    let (model, pbytes) = fresh_model(dev, b, &cfg)?;
    let samples = b.views / VIEWS;
    let mut tr = Trainer::new(dev, train_config(b, &cfg), model)?;
    let (tape, by_op) = tr.step_tape(&random_samples(b.h, b.w, samples, b.seed + 2))?;
    Ok(TapeEstimate {
        engine: "dino-sd",
        preset: b.preset.clone(),
        decoder: if b.preset == "tiny" {
            "tiny"
        } else {
            decoder_name(b.decoder)
        },
        size: format!("{}x{}", b.h, b.w),
        views: b.views,
        augmix: b.augmix,
        checkpoint: b.checkpoint,
        f16_saved: b.f16_saved,
        saved_bytes: tape.saved,
        tape_nodes: tape.nodes,
        param_bytes: pbytes,
        resident_bytes: tape.saved + 4 * pbytes,
        largest_saved: by_op
            .into_iter()
            .take(TAPE_TOP)
            .map(|(what, bytes, count)| SavedGroup { what, bytes, count })
            .collect(),
    })
}

/// Builds the configuration with fresh weights and measures it.
pub fn run(dev: &Device, b: &ModelBench) -> Result<ModelBenchResult> {
    check_input_size(b.h, b.w, 14)?;
    if b.views == 0 {
        return Err(Error::Config("--views must be at least 1".into()));
    }
    let mut cfg = preset_config(&b.preset, b.decoder)?;
    cfg.checkpoint_blocks = b.checkpoint;
    cfg.f16_saved = b.f16_saved;
    let ec = cfg.encoder_config()?;
    let enc_flops = flops::encoder(&ec, b.h, b.w, b.views);
    let (m, flop) = match b.mode {
        Mode::Encoder => (measure_encoder(dev, b, &ec)?, enc_flops),
        Mode::Model => (
            measure_model(dev, b, &cfg)?,
            enc_flops + flops::decoder(&cfg, ec.hidden_size, b.h, b.w, b.views),
        ),
    };
    let gflop = flop / 1e9;
    let infer_gflops = gflop / (m.infer.wall_ms / 1e3);
    Ok(ModelBenchResult {
        engine: "dino-sd",
        adapter: dev.info().name.clone(),
        preset: b.preset.clone(),
        size: format!("{}x{}", b.h, b.w),
        views: b.views,
        mode: b.mode.name(),
        decoder: match b.mode {
            Mode::Encoder => "none",
            Mode::Model if b.preset == "tiny" => "tiny",
            Mode::Model => decoder_name(b.decoder),
        },
        iters: b.iters.max(1),
        warmup: b.warmup,
        augmix: b.augmix,
        checkpoint: b.checkpoint,
        f16_saved: b.f16_saved,
        infer_ms: m.infer.wall_ms,
        infer_gpu_ms: m.infer.gpu_ms,
        infer_dispatches: m.infer.dispatches,
        infer_submissions: m.infer.submissions,
        infer_bind_groups: m.infer.bind_groups,
        infer_record_ms: m.infer.record_ms,
        train_step_ms: m.train.map(|t| t.wall_ms),
        train_gpu_ms: m.train.and_then(|t| t.gpu_ms),
        train_dispatches: m.train.map(|t| t.dispatches),
        train_submissions: m.train.map(|t| t.submissions),
        train_bind_groups: m.train.map(|t| t.bind_groups),
        train_record_ms: m.train.map(|t| t.record_ms),
        peak_bytes: m.infer_peak.0,
        train_peak_bytes: m.train_peak.map(|p| p.0),
        peak_with_textures_bytes: m.infer_peak.1,
        train_peak_with_textures_bytes: m.train_peak.map(|p| p.1),
        rss_growth_bytes: m.infer.rss_growth,
        train_rss_growth_bytes: m.train.and_then(|t| t.rss_growth),
        param_bytes: m.param_bytes,
        texture_bytes: dev.texture_bytes(),
        gflop,
        infer_gflops,
        train_gflops: m.train.map(|t| 3.0 * gflop / (t.wall_ms / 1e3)),
        peak_gflops: b.peak_gflops,
        pct_peak: b.peak_gflops.map(|p| 100.0 * infer_gflops / p),
    })
}

pub fn decoder_name(d: Decoder) -> &'static str {
    match d {
        Decoder::DepthAnything => "depth-anything",
        Decoder::DinoSd => "dino-sd",
    }
}
