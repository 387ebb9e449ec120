//! What the tape keeps: a backward rule saves only what it reads, and the backward pass frees as it
//! walks. Measured on the pool: adding encoder blocks adds about their saved bytes to a training
//! step's peak, not every output they compute. Its own test binary, so nothing else shares the pool.

mod common;
use common::*;
use dino_sd::data::source::{InMemory, TrainSample};
use dino_sd::model::config::Dinov2Config;
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::model::dinov2::Dinov2;
use dino_sd::train::{TrainConfig, Trainer};
use dino_sd::weights::WeightStore;
use dino_sd::{TapeBytes, Tensor};

/// The tests here measure the shared pool: one at a time.
static SERIAL: std::sync::Mutex<()> = std::sync::Mutex::new(());

struct StepMemory {
    peak: u64,
    tape: TapeBytes,
    params: u64,
}

/// One forward + backward of a small ViT with `layers` blocks on 6 x 112x224 (129 tokens each),
/// after a warm-up step; the pool peak of the measured step.
fn encoder_step(layers: usize) -> StepMemory {
    let dev = dev().expect("tape tests need a GPU adapter");
    let cfg = Dinov2Config {
        hidden_size: 32,
        num_hidden_layers: layers,
        num_attention_heads: 2,
        image_size: 112,
        out_indices: vec![layers],
        ..Dinov2Config::vits14()
    };
    let enc = Dinov2::load(&WeightStore::fresh(3), dev, &cfg, "").unwrap();
    let named = enc.params();
    for (_, p) in &named {
        p.set_requires_grad(true);
    }
    let params = named.iter().map(|(_, p)| 4 * p.numel() as u64).sum();
    let px = Tensor::rand_uniform(dev, &[6, 3, 112, 224], 0.0, 1.0, 5);
    px.realize().unwrap();
    let step = || {
        let y = enc.forward(&px).unwrap().last_hidden_state;
        let loss = y.mul(&y).mean_all();
        let tape = loss.tape_bytes();
        loss.backward().unwrap();
        dev.sync().unwrap();
        tape
    };
    step();
    dev.reset_pool_peak();
    let tape = step();
    let peak = dev.pool_stats().peak_in_use_bytes;
    for (_, p) in &named {
        p.set_grad(None);
    }
    StepMemory { peak, tape, params }
}

#[test]
fn four_more_blocks_cost_their_saved_bytes_not_all_their_outputs() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let (small, large) = (encoder_step(4), encoder_step(8));
    let grown = large.peak as f64 - small.peak as f64;
    let saved = (large.tape.saved - small.tape.saved) as f64;
    let outputs = (large.tape.outputs - small.tape.outputs) as f64;
    // The four blocks' parameters and their gradients stay resident too.
    let params = 2.0 * (large.params - small.params) as f64;
    eprintln!(
        "peak 4 blocks {} B, 8 blocks {} B: +{grown} B; saved +{saved} B, outputs +{outputs} B, parameters and gradients +{params} B",
        small.peak, large.peak
    );
    // A tape that kept every node's inputs would hold every output (and the old backward, which
    // kept every gradient until it returned, about as much again). With the heads of the fused
    // qkv projection read in place, most of what a block still writes is read by some rule
    // (GELU's output, recomputed, is the largest exception), so the bound sits close to 1.
    assert!(
        grown < 0.95 * outputs,
        "4 more blocks grew the step's peak by {grown} B, about all of their {outputs} B of outputs"
    );
    // At most their saved tensors, parameters and gradients (and a margin): the peak can grow by
    // less, where the smaller model's peak is set by a transient of the backward pass (the score
    // matrices of an attention backward) rather than by the end of its forward pass.
    let expected = saved + params;
    assert!(
        grown <= 1.2 * expected,
        "4 more blocks grew the step's peak by {grown} B; their saved tensors, parameters and gradients are {expected} B"
    );
}

/// Six random 28x42 views with a smooth sparse depth.
fn sample(seed: u64) -> TrainSample {
    let (h, w) = (28, 42);
    let views = (0..6)
        .map(|v| {
            let noise = rand_range(seed * 10 + v, h * w * 3, 0.0, 255.0);
            image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
                let i = 3 * (y as usize * w + x as usize);
                image::Rgb([noise[i] as u8, noise[i + 1] as u8, noise[i + 2] as u8])
            })
        })
        .collect();
    let gt = (0..6 * h * w)
        .map(|i| {
            if i % 3 == 0 {
                2.0 + ((i / w) % h) as f32
            } else {
                0.0
            }
        })
        .collect();
    TrainSample {
        views,
        gt,
        gt_h: h,
        gt_w: w,
    }
}

/// Over 200 training steps of the tiny model, the pool's peak and the buffers it ever created stop
/// growing after step 2.
#[test]
fn training_memory_is_flat_over_200_steps() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dev = dev().expect("tape tests need a GPU adapter");
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 200,
        augmix: false,
        seed: 9,
        ..TrainConfig::default()
    };
    let model = DinoSd::fresh(dev, &cfg.model, 2).unwrap();
    let mut tr = Trainer::new(dev, cfg, model).unwrap();
    let data = InMemory((0..4).map(sample).collect());
    for _ in 0..2 {
        tr.step(&data).unwrap();
    }
    dev.reset_pool_peak();
    let after2 = dev.pool_stats();
    for _ in 2..200 {
        tr.step(&data).unwrap();
    }
    let end = dev.pool_stats();
    eprintln!("after step 2: {after2:?}; after step 200: {end:?}");
    assert_eq!(
        (after2.created, after2.allocated_bytes),
        (end.created, end.allocated_bytes),
        "buffers were created after step 2: {after2:?} -> {end:?}"
    );
    assert!(
        end.peak_in_use_bytes <= after2.allocated_bytes,
        "peak {end:?} beyond the pool of step 2 {after2:?}"
    );
}

/// A linear layer after GELU saves its input as a view of GELU's output; the tape keeps GELU's
/// input once and recomputes the output from it, and the weight gradient still comes out right.
#[test]
fn gelu_output_behind_a_view_is_recomputed_not_saved() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dev = dev().expect("tape tests need a GPU adapter");
    let x = Tensor::rand_uniform(dev, &[2, 5, 8], -1.0, 1.0, 1);
    let w1 = Tensor::rand_uniform(dev, &[8, 12], -1.0, 1.0, 2).requires_grad();
    let w2 = Tensor::rand_uniform(dev, &[12, 4], -1.0, 1.0, 3).requires_grad();
    let h = x.matmul(&w1).gelu(); // [2, 5, 12]
    let loss = h.reshape(&[10, 12]).matmul(&w2).sum_all();
    let groups = loss.tape_saved_by_op();
    eprintln!("{groups:?}");
    assert!(
        groups.iter().any(|(what, _, _)| what == "gelu [2, 5, 12]"),
        "GELU saves its input: {groups:?}"
    );
    assert!(
        !groups
            .iter()
            .any(|(what, _, _)| what.starts_with("matmul [2, 5, 12]")),
        "the second matmul's input is GELU's output, recomputed, not saved: {groups:?}"
    );
    loss.backward().unwrap();
    // d loss / d w2 = h^T 1.
    let hv = h.to_vec().unwrap();
    let want: Vec<f64> = (0..12 * 4)
        .map(|i| (0..10).map(|r| hv[r * 12 + i / 4] as f64).sum())
        .collect();
    let got = w2.grad().unwrap().to_vec().unwrap();
    assert_close("dw2", &got, &want, Tol::ACCUM);
}

/// The same for LayerNorm: a linear layer's saved input is the normalised residual stream,
/// recomputed from the LayerNorm's own saved input, weight and bias.
#[test]
fn layer_norm_output_is_recomputed_not_saved() {
    let _one = SERIAL.lock().unwrap_or_else(|e| e.into_inner());
    let dev = dev().expect("tape tests need a GPU adapter");
    let a = Tensor::rand_uniform(dev, &[2, 5, 8], -1.0, 1.0, 4).requires_grad();
    let lw = Tensor::rand_uniform(dev, &[8], 0.5, 1.5, 5).requires_grad();
    let lb = Tensor::rand_uniform(dev, &[8], -0.5, 0.5, 6).requires_grad();
    let w = Tensor::rand_uniform(dev, &[8, 4], -1.0, 1.0, 7).requires_grad();
    let x = a.scale(2.0);
    let y = x.layer_norm(Some(&lw), Some(&lb), 1e-6);
    let loss = y.matmul(&w).sum_all();
    let groups = loss.tape_saved_by_op();
    assert!(
        groups
            .iter()
            .any(|(what, _, _)| what == "layer_norm [2, 5, 8]"),
        "LayerNorm saves its input: {groups:?}"
    );
    assert!(
        !groups
            .iter()
            .any(|(what, _, _)| what.starts_with("matmul [2, 5, 8]")),
        "the matmul's input is LayerNorm's output, recomputed, not saved: {groups:?}"
    );
    loss.backward().unwrap();
    let yv = y.to_vec().unwrap();
    let want: Vec<f64> = (0..8 * 4)
        .map(|i| (0..10).map(|r| yv[r * 8 + i / 4] as f64).sum())
        .collect();
    assert_close(
        "dw",
        &w.grad().unwrap().to_vec().unwrap(),
        &want,
        Tol::ACCUM,
    );
}
