//! Memory and error behaviour of the graph: a few-hundred-node graph (forward and backward)
//! realized 100 times keeps the pool flat, and so do 200 training steps of the tiny DINO-SD and
//! 100 predictions after a short training;
//! oversized tensors are refused with a clear error.
//! Its own test binary, so no other test shares the pool while it measures.

mod common;
use common::*;
use dino_sd::{Error, Tensor};

/// A small MLP-with-attention step: ~300 nodes including the backward pass.
fn step(params: &[Tensor], x: &Tensor) -> f32 {
    let mut h = x.clone();
    for layer in 0..6 {
        let w = &params[2 * layer];
        let b = &params[2 * layer + 1];
        let a = h.layer_norm(None, None, 1e-6).linear(w, Some(b)).gelu();
        let att = a
            .reshape(&[2, 10, 32])
            .attention(&a.reshape(&[2, 10, 32]), &a.reshape(&[2, 10, 32]), 0.2)
            .reshape(&[20, 32]);
        h = h.add(&att.softmax().mul(&a));
    }
    let loss = h.mul(&h).mean_all();
    loss.backward().unwrap();
    loss.item().unwrap()
}

/// The 6 layers' weights [32, 32] and biases [32] of `step`, trainable, from seeds `seed`...
fn mlp_params(dev: &dino_sd::Device, seed: u64) -> Vec<Tensor> {
    (0..12)
        .map(|i| {
            let shape: &[usize] = if i % 2 == 0 { &[32, 32] } else { &[32] };
            upload(
                dev,
                &Host::new(&rand_vec(seed + i, shape.iter().product()), shape).map(|v| v * 0.2),
            )
            .requires_grad()
        })
        .collect()
}

/// The flatness tests measure the shared pool one at a time.
static MEASURING: std::sync::Mutex<()> = std::sync::Mutex::new(());

#[test]
fn pool_memory_is_flat_over_100_iterations() {
    let Some(dev) = dev() else { return };
    let _one = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    let params = mlp_params(dev, 0);
    let x = upload(dev, &Host::new(&rand_vec(99, 20 * 32), &[20, 32]));
    let mut after_warmup = None;
    let mut pipelines = 0;
    let mut groups = 0;
    for it in 0..100 {
        let loss = step(&params, &x);
        assert!(loss.is_finite());
        for p in &params {
            assert!(p.grad().is_some());
        }
        if it == 4 {
            after_warmup = Some(dev.pool_stats());
            pipelines = dev.pipeline_count();
            groups = dev.counters().bind_groups;
        }
    }
    let (start, end) = (after_warmup.unwrap(), dev.pool_stats());
    assert_eq!(
        start.allocated_bytes, end.allocated_bytes,
        "pool grew from {start:?} to {end:?}"
    );
    assert_eq!(
        start.created, end.created,
        "buffers created after warm-up: {start:?} -> {end:?}"
    );
    assert_eq!(
        pipelines,
        dev.pipeline_count(),
        "pipelines compiled after warm-up"
    );
    assert_eq!(
        groups,
        dev.counters().bind_groups,
        "bind groups created after warm-up (each step binds the same buffers)"
    );
}

/// A repeated step reuses its bind groups; after the pool destroys its free buffers the cache
/// starts over (it would otherwise keep groups that hold released buffers), and with reuse off
/// every dispatch creates its own.
#[test]
fn bind_groups_are_reused_and_start_over_after_a_trim() {
    let Some(dev) = dev() else { return };
    let _one = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    let params = mlp_params(dev, 40);
    let x = upload(dev, &Host::new(&rand_vec(98, 20 * 32), &[20, 32]));
    let first = step(&params, &x);
    let second = step(&params, &x);
    let before = dev.counters();
    let third = step(&params, &x);
    let after = dev.counters();
    assert_eq!(first.to_bits(), second.to_bits());
    assert_eq!(second.to_bits(), third.to_bits());
    assert_eq!(
        after.bind_groups - before.bind_groups,
        0,
        "a repeated step created bind groups ({} dispatches)",
        after.dispatches - before.dispatches
    );
    dev.trim_pool();
    let before = dev.counters();
    let fourth = step(&params, &x);
    let after = dev.counters();
    assert_eq!(fourth.to_bits(), first.to_bits(), "after a trim");
    assert_eq!(
        dev.cached_bind_groups() as u64,
        after.bind_groups - before.bind_groups,
        "the cache kept groups from before the trim"
    );
    dev.set_reuse_bind_groups(false);
    let before = dev.counters();
    let fifth = step(&params, &x);
    let after = dev.counters();
    dev.set_reuse_bind_groups(true);
    assert_eq!(fifth.to_bits(), first.to_bits(), "without reuse");
    assert_eq!(
        after.bind_groups - before.bind_groups,
        after.dispatches - before.dispatches,
        "without reuse every dispatch creates its group"
    );
}

#[test]
fn oversized_tensor_is_refused_with_name_size_and_limit() {
    let Some(dev) = dev() else { return };
    let limit = dev.max_binding_bytes() as usize;
    let n = limit / 4 + 1024;
    let big = Tensor::rand_uniform(dev, &[n], 0.0, 1.0, 1);
    let err = big.realize().unwrap_err();
    assert!(matches!(err, Error::TooLarge { .. }), "{err}");
    let msg = err.to_string();
    assert!(
        msg.contains("rand")
            && msg.contains(&(n * 4).to_string())
            && msg.contains(&limit.to_string()),
        "{msg}"
    );
    // A failed realize leaves the graph usable.
    let ok = Tensor::from_slice(dev, &[1.0, 2.0], &[2])
        .unwrap()
        .exp()
        .to_vec()
        .unwrap();
    assert!((ok[1] - 2f32.exp()).abs() < 1e-6);
}

/// 200 training steps of the tiny DINO-SD (forward, backward, AdamW): after step 2 the pool's peak
/// bytes, its bytes allocated, the count of buffers ever created and the operand textures stop
/// growing.
#[test]
fn tiny_model_training_is_flat_over_200_steps() {
    use dino_sd::data::source::InMemory;
    use dino_sd::model::dinosd::DinoSdConfig;
    use dino_sd::train::{TrainConfig, Trainer};
    let Some(dev) = dev() else { return };
    let _one = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    let data = InMemory(vec![
        random_train_sample(1, 28, 42),
        random_train_sample(2, 28, 42),
    ]);
    let cfg = TrainConfig {
        model: DinoSdConfig::tiny(),
        steps: 200,
        ..TrainConfig::default()
    };
    let model = dino_sd::model::dinosd::DinoSd::fresh(dev, &cfg.model, 1).unwrap();
    let mut tr = Trainer::new(dev, cfg, model).unwrap();
    let mut after2 = None;
    for step in 0..200 {
        tr.step(&data).unwrap();
        if step == 1 {
            after2 = Some((dev.pool_stats(), dev.texture_bytes()));
        }
    }
    let ((start, tex0), end) = (after2.unwrap(), dev.pool_stats());
    assert_eq!(
        (
            start.peak_in_use_bytes,
            start.allocated_bytes,
            start.created
        ),
        (end.peak_in_use_bytes, end.allocated_bytes, end.created),
        "the pool grew after step 2: {start:?} -> {end:?}"
    );
    assert_eq!(
        tex0,
        dev.texture_bytes(),
        "operand textures grew after step 2"
    );
}

/// `dino-sd bench soak` in short: after a few training steps, 100 predictions through a
/// `Predictor` create no buffer and grow neither the pool nor the operand textures after the
/// first sample.
#[test]
fn predictor_calls_are_flat_after_the_first() {
    if dev().is_none() {
        return;
    }
    let out = dino_sd(&[
        "bench", "soak", "--steps", "3", "--infer", "100", "--every", "10", "--size", "28x42",
        "--json",
    ]);
    let samples: Vec<serde_json::Value> = out
        .lines()
        .filter_map(|l| serde_json::from_str(l).ok())
        .collect();
    let infer: Vec<_> = samples.iter().filter(|s| s["phase"] == "infer").collect();
    assert_eq!(infer.len(), 10, "{out}");
    let memory = |s: &serde_json::Value| {
        ["buffers_created", "pool_allocated_bytes", "texture_bytes"].map(|k| s[k].as_u64())
    };
    let (first, last) = (infer[0], infer[infer.len() - 1]);
    assert!(memory(first).iter().all(Option::is_some), "{first}");
    assert_eq!(
        memory(first),
        memory(last),
        "predictions 10 -> 100 grew the pool: {first} -> {last}"
    );
}

/// Within one batch of dispatches a node's input is freed as soon as the node is recorded, and
/// a later kernel of the same batch writes its output there: a chain of 20 scalings of a 4 MiB
/// tensor (one batch) peaks at the input and two links of the chain, not at all 20, and every
/// value comes out right.
#[test]
fn a_chain_within_one_batch_reuses_its_buffers_as_it_goes() {
    let Some(dev) = dev() else { return };
    let _one = MEASURING.lock().unwrap_or_else(|e| e.into_inner());
    let n = 1 << 20;
    let data = rand_vec(7, n);
    let x = Tensor::from_slice(dev, &data, &[n]).unwrap();
    dino_sd::realize_all(std::slice::from_ref(&x)).unwrap();
    dev.reset_pool_peak();
    let base = dev.pool_stats().in_use_bytes;
    let mut y = x.clone();
    for i in 0..20 {
        y = y.scale(if i % 2 == 0 { 2.0 } else { 0.75 });
    }
    let got = y.to_vec().unwrap();
    let factor = (2.0f64 * 0.75).powi(10);
    let want: Vec<f64> = data.iter().map(|&v| v as f64 * factor).collect();
    assert_close(
        "20 scalings",
        &got,
        &want,
        Tol {
            abs: 1e-5,
            rel: 1e-5,
        },
    );
    let peak = dev.pool_stats().peak_in_use_bytes - base;
    let tensor = (4 * n) as u64;
    assert!(
        peak <= 3 * tensor,
        "the chain peaked at {} MiB over its input, {} tensors of 4 MiB",
        peak >> 20,
        peak as f64 / tensor as f64
    );
}
