//! A tiny complete DINO-SD: shapes for every attention mode, the ring neighbours, and finite
//! differences of the training loss with respect to sampled parameters of every part.

mod common;
use common::*;
use dino_sd::loss::{augmix_jsd, silog, smooth_loss, SilogForm, JSD_WEIGHT, SMOOTH_WEIGHT};
use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
use dino_sd::model::mdpt::AttentionMode;
use dino_sd::{no_grad, Tensor};

const H: usize = 28;
const W: usize = 42;

fn pixels(dev: &dino_sd::Device, seed: u64) -> Tensor {
    Tensor::from_slice(
        dev,
        &rand_range(seed, 6 * 3 * H * W, 0.0, 1.0),
        &[6, 3, H, W],
    )
    .unwrap()
}

#[test]
fn every_attention_mode_runs_and_keeps_shapes() {
    let Some(dev) = dev() else { return };
    let px = pixels(dev, 1);
    for mode in [
        AttentionMode::None,
        AttentionMode::SelfJoint,
        AttentionMode::Adjacent,
        AttentionMode::Reference,
    ] {
        let cfg = DinoSdConfig {
            attention: mode,
            ..DinoSdConfig::tiny()
        };
        let model = DinoSd::fresh(dev, &cfg, 3).unwrap();
        let _g = no_grad();
        let disp = model.forward(&px, false).unwrap();
        assert_eq!(disp.shape(), [6, 1, H, W], "{mode:?}");
        let v = disp.to_vec().unwrap();
        assert!(
            v.iter().all(|&x| x > 0.0 && x < 1.0),
            "{mode:?}: sigmoid disparity out of (0, 1)"
        );
        let depth = model.depth(&disp).to_vec().unwrap();
        assert!(
            depth.iter().all(|&d| (0.1..=80.0).contains(&d)),
            "{mode:?}: depth outside [min, max]"
        );
    }
}

#[test]
fn adjacent_attention_mixes_only_ring_neighbours() {
    let Some(dev) = dev() else { return };
    // Changing view 3 changes views 2, 3 and 4 of the attention level's output, not 0 (two steps away
    // only through the attention's single hop: the coarse levels see neighbours, fusion is per view).
    let cfg = DinoSdConfig {
        attention: AttentionMode::Adjacent,
        attention_levels: vec![3],
        ..DinoSdConfig::tiny()
    };
    let model = DinoSd::fresh(dev, &cfg, 5).unwrap();
    let _g = no_grad();
    let a = pixels(dev, 7);
    let mut data = a.to_vec().unwrap();
    for v in &mut data[3 * 3 * H * W..4 * 3 * H * W] {
        *v = 1.0 - *v;
    }
    let b = Tensor::from_slice(dev, &data, &[6, 3, H, W]).unwrap();
    let da = model.forward(&a, false).unwrap().to_vec().unwrap();
    let db = model.forward(&b, false).unwrap().to_vec().unwrap();
    let per = H * W;
    let changed: Vec<bool> = (0..6)
        .map(|v| {
            da[v * per..(v + 1) * per]
                .iter()
                .zip(&db[v * per..(v + 1) * per])
                .any(|(x, y)| (x - y).abs() > 1e-6)
        })
        .collect();
    assert_eq!(changed, [false, false, true, true, true, false]);
}

/// The full training loss of the paper recipe for fixed inputs.
fn loss(model: &DinoSd, px: &[Tensor; 3], gt: &Tensor) -> Tensor {
    let disp: Vec<Tensor> = px
        .iter()
        .map(|p| model.forward(p, false).unwrap())
        .collect();
    let depth: Vec<Tensor> = disp.iter().map(|d| model.depth(d)).collect();
    let s = silog(&depth[0], gt, 0.1, 80.0, SilogForm::PAPER).unwrap();
    let sm = smooth_loss(&disp[0], &px[0]);
    let j = augmix_jsd([&depth[0], &depth[1], &depth[2]]);
    s.add(&sm.scale(SMOOTH_WEIGHT)).add(&j.scale(JSD_WEIGHT))
}

#[test]
fn finite_differences_through_the_whole_model() {
    let Some(dev) = dev() else { return };
    let cfg = DinoSdConfig {
        attention: AttentionMode::Adjacent,
        ..DinoSdConfig::tiny()
    };
    let model = DinoSd::fresh(dev, &cfg, 11).unwrap();
    let px = [pixels(dev, 21), pixels(dev, 22), pixels(dev, 23)];
    let gtv: Vec<f32> = rand_range(24, 6 * H * W, -20.0, 60.0)
        .into_iter()
        .map(|v| if v < 2.0 { 0.0 } else { v })
        .collect();
    let gt = Tensor::from_slice(dev, &gtv, &[6, 1, H, W]).unwrap();
    let params = model.params();
    let chosen = [
        "backbone.embeddings.patch_embeddings.projection.weight",
        "backbone.encoder.layer.3.attention.attention.key.weight",
        "neck.convs.3.weight",
        "mdpt.2.block.attn.q.weight",
        "neck.fusion_stage.layers.1.residual_layer2.convolution1.bias",
        "head.conv3.weight",
    ];
    for (_, name, p) in &params {
        p.set_requires_grad(chosen.contains(&name.as_str()));
    }
    let l = loss(&model, &px, &gt);
    l.backward().unwrap();
    let eps = 1e-2f32;
    for (_, name, p) in params
        .iter()
        .filter(|(_, n, _)| chosen.contains(&n.as_str()))
    {
        let grad = p
            .grad()
            .unwrap_or_else(|| panic!("{name}: no gradient"))
            .to_vec()
            .unwrap();
        let orig = p.to_vec().unwrap();
        let n = orig.len();
        for s in 0..3 {
            let i = (s * 7919 + 17) % n;
            let f = |delta: f32| -> f64 {
                let mut v = orig.clone();
                v[i] += delta;
                p.write(&v).unwrap();
                let _g = no_grad();
                loss(&model, &px, &gt).item().unwrap() as f64
            };
            let num = (f(eps) - f(-eps)) / (2.0 * eps as f64);
            p.write(&orig).unwrap();
            let ana = grad[i] as f64;
            let err = (num - ana).abs();
            assert!(
                err <= 2e-3 + 5e-2 * num.abs().max(ana.abs()),
                "{name}[{i}]: analytic {ana:.6e}, finite difference {num:.6e}"
            );
        }
    }
}

/// Gradients of every parameter with and without activation checkpointing of the encoder blocks
/// agree (the recomputation runs the same kernels), and the checkpointed tape keeps less.
#[test]
fn checkpointed_encoder_blocks_give_the_same_gradients() {
    let Some(dev) = dev() else { return };
    let px = pixels(dev, 11);
    let gt = Tensor::from_slice(dev, &rand_range(12, 6 * H * W, 2.0, 30.0), &[6, 1, H, W]).unwrap();
    let run = |checkpoint_blocks: bool| {
        let cfg = DinoSdConfig {
            checkpoint_blocks,
            ..DinoSdConfig::tiny()
        };
        let model = DinoSd::fresh(dev, &cfg, 4).unwrap();
        let params = model.params();
        for (_, _, p) in &params {
            p.set_requires_grad(true);
        }
        let depth = model.depth(&model.forward(&px, true).unwrap());
        let loss = silog(&depth, &gt, 0.1, 80.0, SilogForm::PAPER).unwrap();
        let tape = loss.tape_bytes();
        loss.backward().unwrap();
        // (Parameters the loss does not reach, such as the unused final encoder norm, get none.)
        let grads: Vec<Option<Vec<f32>>> = params
            .iter()
            .map(|(_, _, p)| p.grad().map(|g| g.to_vec().unwrap()))
            .collect();
        (grads, tape)
    };
    let (plain, plain_tape) = run(false);
    let (ckpt, ckpt_tape) = run(true);
    assert!(plain.iter().filter(|g| g.is_some()).count() > 20);
    for (k, (a, b)) in plain.iter().zip(&ckpt).enumerate() {
        let (Some(a), Some(b)) = (a, b) else {
            assert_eq!(
                a.is_some(),
                b.is_some(),
                "parameter {k}: gradient in one run only"
            );
            continue;
        };
        let scale = a.iter().fold(0f32, |m, v| m.max(v.abs())).max(1e-30);
        let diff = a.iter().zip(b).fold(0f32, |m, (x, y)| m.max((x - y).abs()));
        assert!(
            diff <= 1e-6 * scale,
            "parameter {k}: checkpointed gradient differs by {diff:e} (max |g| {scale:e})"
        );
    }
    assert!(
        ckpt_tape.saved < plain_tape.saved,
        "checkpointing saved {} B, without {} B",
        ckpt_tape.saved,
        plain_tape.saved
    );
}

/// With `f16_saved` the tape keeps the large activations at half the bytes.
#[test]
fn f16_saved_activations_halve_the_tape() {
    let Some(dev) = dev() else { return };
    let px = pixels(dev, 13);
    let saved = |f16_saved: bool| {
        let cfg = DinoSdConfig {
            f16_saved,
            ..DinoSdConfig::tiny()
        };
        let model = DinoSd::fresh(dev, &cfg, 5).unwrap();
        for (_, _, p) in model.params() {
            p.set_requires_grad(true);
        }
        let disp = model.forward(&px, true).unwrap();
        disp.mul(&disp).mean_all().tape_bytes().saved
    };
    let (full, half) = (saved(false), saved(true));
    eprintln!("tape: {full} B saved in f32, {half} B with f16 storage");
    assert!(
        (half as f64) < 0.75 * full as f64,
        "saved {half} B with f16 storage, {full} B without"
    );
}

/// A run's disparity and every parameter's gradient (None where the loss does not reach it).
type Run = (Vec<f32>, Vec<Option<Vec<f32>>>);

/// The disparity of `px` through a fresh model of `cfg` (weights from `seed`) and the gradients
/// of the paper's SILog of its depth against `gt`.
fn disparity_and_gradients(
    dev: &dino_sd::Device,
    cfg: &DinoSdConfig,
    seed: u64,
    px: &Tensor,
    gt: &Tensor,
) -> Run {
    let model = DinoSd::fresh(dev, cfg, seed).unwrap();
    let params = model.params();
    for (_, _, p) in &params {
        p.set_requires_grad(true);
    }
    let disp = model.forward(px, true).unwrap();
    let loss = silog(&model.depth(&disp), gt, 0.1, 80.0, SilogForm::PAPER).unwrap();
    loss.backward().unwrap();
    let grads = params
        .iter()
        .map(|(_, _, p)| p.grad().map(|g| g.to_vec().unwrap()))
        .collect();
    (disp.to_vec().unwrap(), grads)
}

/// `got` gives `want`'s disparity, and gradients for the same parameters with the same values,
/// within `Tol::ACCUM`.
fn assert_same_run(tag: &str, want: &Run, got: &Run) {
    let as_f64 = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    assert_close(
        &format!("disparity, {tag}"),
        &got.0,
        &as_f64(&want.0),
        Tol::ACCUM,
    );
    assert!(want.1.iter().filter(|g| g.is_some()).count() > 20);
    for (k, (a, b)) in want.1.iter().zip(&got.1).enumerate() {
        assert_eq!(
            a.is_some(),
            b.is_some(),
            "parameter {k}: gradient in one run only"
        );
        if let (Some(a), Some(b)) = (a, b) {
            assert_close(&format!("parameter {k}, {tag}"), b, &as_f64(a), Tol::ACCUM);
        }
    }
}

/// The encoder and the decoder's per-view part in passes of fewer images (what a small binding
/// limit forces) give the same disparity and the same gradients as one pass over all of them.
#[test]
fn passes_over_fewer_images_change_nothing() {
    let Some(dev) = dev() else { return };
    let px = pixels(dev, 21);
    let gt = Tensor::from_slice(dev, &rand_range(22, 6 * H * W, 2.0, 30.0), &[6, 1, H, W]).unwrap();
    let run = |views_per_pass: usize| {
        let cfg = DinoSdConfig {
            views_per_pass,
            ..DinoSdConfig::tiny()
        };
        disparity_and_gradients(dev, &cfg, 5, &px, &gt)
    };
    let all = run(0);
    for views in [1, 4] {
        assert_same_run(&format!("{views} views per pass"), &all, &run(views));
    }
}

/// The GPUs' kernel shapes (attention on workgroup tiles, 16-row matmul blocks, 16-channel
/// convolution blocks, ...), run here on the same adapter, give the CPU adapters' disparity and
/// gradients through the whole model, with the attention backward GPUs take by default (products
/// on the matmul kernels) and with the fused one on tiles (its log-sum-exp saved by the forward).
#[test]
fn gpu_kernel_shapes_give_the_same_values_and_gradients() {
    let Some(dev) = dev() else { return };
    let px = pixels(dev, 31);
    let gt = Tensor::from_slice(dev, &rand_range(32, 6 * H * W, 2.0, 30.0), &[6, 1, H, W]).unwrap();
    let run = |cpu_shapes: bool, fused: Option<bool>| {
        dev.set_cpu_shapes(cpu_shapes);
        dino_sd::tensor::set_attention_backward(fused);
        let out = disparity_and_gradients(dev, &DinoSdConfig::tiny(), 6, &px, &gt);
        dev.set_cpu_shapes(dev.is_cpu());
        dino_sd::tensor::set_attention_backward(None);
        out
    };
    let cpu = run(true, None);
    for fused in [None, Some(true)] {
        let tag = format!("GPU shapes, fused backward {fused:?}");
        assert_same_run(&tag, &cpu, &run(false, fused));
    }
}

/// `self` mode attends over all 6 x H x W tokens with the sine position encoding of the authors'
/// SimpleCVT (the same encoding for every view): swapping two views swaps their outputs, but
/// shifting a view's content along x does not shift its output, as it would without positions.
#[test]
fn self_attention_knows_where_each_token_is() {
    use dino_sd::model::mdpt::CrossView;
    use dino_sd::weights::WeightStore;
    let Some(dev) = dev() else { return };
    let (c, h, w) = (16, 3, 5);
    let store = WeightStore::fresh(9);
    let vars = dino_sd::nn::Vars::new(&store, dev).pp("m");
    let block = CrossView::load(&vars, AttentionMode::SelfJoint, c, 2)
        .unwrap()
        .unwrap();
    let x = rand_vec(4, 6 * c * h * w);
    let run = |data: &[f32]| -> Vec<f32> {
        let _g = no_grad();
        let t = dino_sd::Tensor::from_slice(dev, data, &[6, c, h, w]).unwrap();
        block.forward(&t).unwrap().to_vec().unwrap()
    };
    let plane = c * h * w;
    let view = |v: &[f32], i: usize| v[i * plane..(i + 1) * plane].to_vec();
    let y = run(&x);
    // Views 1 and 4 swapped.
    let mut xs = x.clone();
    xs[plane..2 * plane].copy_from_slice(&view(&x, 4));
    xs[4 * plane..5 * plane].copy_from_slice(&view(&x, 1));
    let ys = run(&xs);
    let diff = |a: &[f32], b: &[f32]| {
        a.iter()
            .zip(b)
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max)
    };
    assert!(diff(&view(&ys, 1), &view(&y, 4)) < 1e-5 && diff(&view(&ys, 4), &view(&y, 1)) < 1e-5);
    // Every view's content rolled by one column.
    let roll = |v: &[f32]| -> Vec<f32> {
        let mut out = v.to_vec();
        for i in 0..6 * c * h {
            for col in 0..w {
                out[i * w + (col + 1) % w] = v[i * w + col];
            }
        }
        out
    };
    let moved = run(&roll(&x));
    assert!(
        diff(&moved, &roll(&y)) > 1e-3,
        "rolled input gave the rolled output: the attention ignores positions"
    );
}

/// Training steps of the tiny DINO-SD with AugMix in the GPUs' kernel shapes, on a device of their
/// own, compile only kernels that fit a GPU, with the attention backward in both forms: each within
/// WebGPU's 16 KiB of workgroup memory and declaring at most 192 floats per lane, three quarters of
/// a 255-register file (the widest are the 16-channel weight-gradient block and the 16-row matmul
/// block: 128 accumulators each, with their counters and indices).
#[test]
fn a_training_step_in_gpu_shapes_fits_a_gpu() {
    use dino_sd::data::source::InMemory;
    use dino_sd::device::shader;
    use dino_sd::train::{TrainConfig, Trainer};
    if dev().is_none() {
        return;
    }
    let dev = dino_sd::Device::new().unwrap();
    dev.set_cpu_shapes(false);
    let data = InMemory(vec![random_train_sample(1, 28, 42)]);
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 2,
        augmix: true,
        ..TrainConfig::default()
    };
    let model = DinoSd::fresh(&dev, &cfg.model, 1).unwrap();
    let mut tr = Trainer::new(&dev, cfg, model).unwrap();
    for fused in [Some(false), Some(true)] {
        dino_sd::tensor::set_attention_backward(fused);
        tr.step(&data).unwrap();
    }
    dino_sd::tensor::set_attention_backward(None);
    let kernels = dev.compiled_kernels();
    let mut over = Vec::new();
    let mut widest = (0, String::new());
    for (file, defs) in &kernels {
        let src = shader::preprocess(file, defs).unwrap();
        let f = shader::footprint(file, &src).unwrap();
        if f.workgroup_bytes > 16 << 10 || f.lane_var_bytes > 192 * 4 {
            over.push(format!("{file} {defs:?}: {f:?}"));
        }
        if f.lane_var_bytes > widest.0 {
            widest = (f.lane_var_bytes, format!("{file} {defs:?}"));
        }
    }
    eprintln!(
        "{} kernels; the widest declares {} B per lane: {}",
        kernels.len(),
        widest.0,
        widest.1
    );
    assert!(
        over.is_empty(),
        "kernels past a GPU's budget:\n{}",
        over.join("\n")
    );
    for part in ["FWD", "GRAD_Q", "GRAD_KV"] {
        assert!(
            kernels
                .iter()
                .any(|(f, d)| *f == "attention_tiles.wgsl" && d.iter().any(|(k, _)| *k == part)),
            "no attention tile kernel {part} ran"
        );
    }
}
