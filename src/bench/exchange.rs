//! `dino-sd bench exchange` under `mpirun -np N`: the cost of one training step's gradient
//! exchange at a model's real parameter count. Each rank builds the model, gives every parameter a
//! gradient of its rank + 1, and times the trainer's own exchange (the readback of every gradient,
//! the MPI all-reduce, the upload of the sum); the sum is checked against N (N + 1) / 2.

use super::median;
use crate::device::Device;
use crate::error::{Error, Result};
use crate::model::dinosd::{DinoSd, DinoSdConfig};
use crate::tensor::Tensor;
use crate::train::{TrainConfig, Trainer};

/// What one exchange cost, median over the timed runs.
#[derive(Clone, Debug, serde::Serialize)]
pub struct ExchangeResult {
    pub ranks: usize,
    pub parameters: usize,
    pub bytes: usize,
    /// Readback, all-reduce and upload.
    pub total_ms: f64,
    /// The all-reduce alone.
    pub all_reduce_ms: f64,
}

pub fn run(
    dev: &Device,
    cfg: &DinoSdConfig,
    warmup: usize,
    iters: usize,
) -> Result<ExchangeResult> {
    let comm = dev.collective();
    let model = DinoSd::fresh(dev, cfg, 0)?;
    let tc = TrainConfig {
        model: cfg.clone(),
        ..TrainConfig::default()
    };
    let tr = Trainer::new(dev, tc, model)?;
    let value = (comm.rank() + 1) as f32;
    let want = (comm.size() * (comm.size() + 1) / 2) as f32;
    let (mut total, mut reduce) = (Vec::new(), Vec::new());
    let mut parameters = 0;
    for i in 0..warmup + iters.max(1) {
        parameters = 0;
        for s in tr.optimizer().states() {
            parameters += s.param().numel();
            s.param()
                .set_grad(Some(Tensor::full(dev, value, s.param().shape())?));
        }
        let [t, r] = tr.all_reduce_grads(comm.as_ref(), &mut [0.0; 4])?;
        let last = tr
            .optimizer()
            .states()
            .last()
            .and_then(|s| s.param().grad());
        let got = last.map_or(Ok(want), |g| g.reshape(&[g.numel()]).slice(0, 0, 1).item())?;
        if got != want {
            return Err(Error::Training(format!(
                "the exchanged gradient is {got}, not {want} (the sum of 1..={})",
                comm.size()
            )));
        }
        if i >= warmup {
            total.push(t * 1e3);
            reduce.push(r * 1e3);
        }
    }
    Ok(ExchangeResult {
        ranks: comm.size(),
        parameters,
        bytes: parameters * 4,
        total_ms: median(total),
        all_reduce_ms: median(reduce),
    })
}
