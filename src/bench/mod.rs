//! Headless benchmarks. Every case is run `warmup` times, then `iters` timed runs, each realized and
//! followed by a device sync before the clock is read; the median is reported, with the GPU time
//! from timestamp queries where the adapter has them.
//! - `kernels`: single ops (matmul, attention, layer norm, conv) at model shapes;
//! - `model`: the DINOv2 encoder or the whole DINO-SD, inference and one training step;
//! - `soak`: long training and inference runs of the tiny model, sampling memory;
//! - `exchange`: the gradient all-reduce of data-parallel training at a model's parameter count;
//! - `flops`: the analytic FLOP counts behind the model figures.

pub mod exchange;
pub mod flops;
pub mod kernels;
pub mod model;
pub mod soak;

pub use kernels::kernels;

use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;
use std::time::Instant;

pub fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.partial_cmp(b).unwrap());
    v[v.len() / 2]
}

/// Times `build()` (a fresh graph node each run) over inputs already on the device: median wall
/// milliseconds (realize + sync) and median GPU milliseconds (timestamp queries) where available.
pub fn time_case(
    dev: &Device,
    warmup: usize,
    iters: usize,
    mut build: impl FnMut() -> Result<Tensor>,
) -> Result<(f64, Option<f64>)> {
    for _ in 0..warmup {
        build()?.realize()?;
    }
    dev.sync()?;
    let mut times = Vec::with_capacity(iters);
    let mut gpu = Vec::with_capacity(iters);
    for _ in 0..iters {
        let t = build()?;
        let timing = dev.start_gpu_timer();
        let start = Instant::now();
        t.realize()?;
        dev.sync()?;
        times.push(start.elapsed().as_secs_f64() * 1e3);
        if timing {
            gpu.extend(dev.stop_gpu_timer()?);
        }
    }
    Ok((median(times), (!gpu.is_empty()).then(|| median(gpu))))
}
