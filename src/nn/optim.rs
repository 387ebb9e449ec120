//! AdamW with parameter groups, stepping the parameters in place six per WGSL dispatch
//! (shaders/optim.wgsl), and PyTorch's CosineAnnealingWarmRestarts schedule.

use crate::device::Recorder;
use crate::error::Result;
use crate::ops::elementwise::{dispatch_optim, optim_params};
use crate::tensor::exec::buffer;
use crate::tensor::{realize_all, Tensor};

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct AdamWConfig {
    pub betas: (f32, f32),
    pub eps: f32,
    pub weight_decay: f32,
}

impl Default for AdamWConfig {
    /// torch.optim.AdamW defaults except weight decay 0.01 (its default too).
    fn default() -> Self {
        AdamWConfig {
            betas: (0.9, 0.999),
            eps: 1e-8,
            weight_decay: 0.01,
        }
    }
}

/// One parameter and its two moments.
pub struct ParamState {
    name: String,
    group: usize,
    param: Tensor,
    m: Tensor,
    v: Tensor,
}

impl ParamState {
    /// The parameter's checkpoint key.
    pub fn name(&self) -> &str {
        &self.name
    }

    /// Its learning-rate group (an index into the `lrs` of [`AdamW::step`]).
    pub fn group(&self) -> usize {
        self.group
    }

    pub fn param(&self) -> &Tensor {
        &self.param
    }

    /// The first moment (PyTorch's `exp_avg`).
    pub fn m(&self) -> &Tensor {
        &self.m
    }

    /// The second moment (PyTorch's `exp_avg_sq`).
    pub fn v(&self) -> &Tensor {
        &self.v
    }
}

pub struct AdamW {
    cfg: AdamWConfig,
    /// Base learning rate per group.
    base_lr: Vec<f32>,
    states: Vec<ParamState>,
    /// Completed steps (bias corrections use step + 1).
    step: u64,
}

impl AdamW {
    /// `params`: (group, name, tensor); each tensor becomes trainable.
    pub fn new(
        params: Vec<(usize, String, Tensor)>,
        base_lr: Vec<f32>,
        cfg: AdamWConfig,
    ) -> Result<AdamW> {
        let mut states = Vec::with_capacity(params.len());
        for (group, name, param) in params {
            assert!(
                group < base_lr.len(),
                "parameter {name} in group {group} of {}",
                base_lr.len()
            );
            param.set_requires_grad(true);
            let dev = param.device().clone();
            states.push(ParamState {
                name,
                group,
                m: Tensor::zeros(&dev, param.shape())?,
                v: Tensor::zeros(&dev, param.shape())?,
                param,
            });
        }
        Ok(AdamW {
            cfg,
            base_lr,
            states,
            step: 0,
        })
    }

    pub fn config(&self) -> &AdamWConfig {
        &self.cfg
    }

    /// The base learning rate of each group.
    pub fn base_lr(&self) -> &[f32] {
        &self.base_lr
    }

    /// Every parameter with its moments, in the order they were given.
    pub fn states(&self) -> &[ParamState] {
        &self.states
    }

    /// Steps applied so far (the next step's bias corrections use this + 1).
    pub fn steps_taken(&self) -> u64 {
        self.step
    }

    /// Sets the count of steps applied, for a run resumed from a checkpoint whose moments were
    /// written into [`ParamState::m`] and [`ParamState::v`].
    pub(crate) fn set_steps_taken(&mut self, step: u64) {
        self.step = step;
    }

    /// One step with learning rate `lrs[group]`, from the gradients stored by `backward()`.
    /// Parameters without a gradient are left alone (their moments too).
    pub fn step(&mut self, lrs: &[f32]) -> Result<()> {
        let t = (self.step + 1) as i32;
        let (b1, b2) = self.cfg.betas;
        let bc1 = 1.0 - b1.powi(t);
        let bc2_sqrt = (1.0 - b2.powi(t)).sqrt();
        let Some(first) = self.states.first() else {
            return Ok(());
        };
        let dev = first.param.device().clone();
        let live: Vec<(&ParamState, Tensor)> = self
            .states
            .iter()
            .filter_map(|s| s.param.grad().map(|g| (s, g.contiguous())))
            .collect();
        let mut pending: Vec<Tensor> = live.iter().map(|(_, g)| g.clone()).collect();
        pending.extend(
            self.states
                .iter()
                .flat_map(|s| [s.param.clone(), s.m.clone(), s.v.clone()]),
        );
        realize_all(&pending)?;
        for (s, _) in &live {
            for t in [&s.param, &s.m, &s.v] {
                assert!(
                    t.is_contiguous() && t.layout().offset == 0,
                    "optimizer state {} must be a whole buffer",
                    s.name
                );
            }
        }
        let per = dev.optimizer_slots();
        let scalars = [b1, b2, self.cfg.eps, self.cfg.weight_decay, bc1, bc2_sqrt];
        let mut rec = Recorder::new(&dev)?;
        for chunk in live.chunks(per) {
            let ranges: Vec<(usize, usize)> = chunk
                .iter()
                .map(|(s, g)| (g.layout().offset, s.param.numel()))
                .collect();
            let mut slot_lr = [0.0; 6];
            for (l, (s, _)) in slot_lr.iter_mut().zip(chunk) {
                *l = lrs[s.group];
            }
            let Some((n, p)) = optim_params(&ranges, scalars, slot_lr) else {
                continue;
            };
            // Unused slots repeat the last gradient and take buffers of their own for the
            // parameter and moments (no element falls in them; no buffer is bound writable twice).
            let grads: Vec<wgpu::Buffer> = chunk.iter().map(|(_, g)| buffer(g)).collect();
            let mut states: Vec<wgpu::Buffer> = chunk
                .iter()
                .flat_map(|(s, _)| [buffer(&s.param), buffer(&s.m), buffer(&s.v)])
                .collect();
            for _ in 3 * chunk.len()..3 * per {
                let spare = dev.alloc(16, "optimizer spare slot")?;
                states.push(spare.buffer().clone());
                rec.hold.push(Box::new(spare));
            }
            let reads: Vec<&wgpu::Buffer> =
                (0..per).map(|i| &grads[i.min(grads.len() - 1)]).collect();
            dispatch_optim(&mut rec, false, (n, p), reads, states.iter().collect())?;
            rec.hold.push(Box::new(
                chunk.iter().map(|(_, g)| g.clone()).collect::<Vec<_>>(),
            ));
        }
        rec.flush()?;
        self.step += 1;
        Ok(())
    }

    /// Drops every stored gradient.
    pub fn zero_grad(&self) {
        for s in &self.states {
            s.param.set_grad(None);
        }
    }
}

/// torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(T_0, T_mult, eta_min), stepped per
/// iteration: the learning rate for iteration `t` (0-based).
pub fn cosine_warm_restarts(base: f32, eta_min: f32, t0: u64, t_mult: u64, t: u64) -> f32 {
    assert!(t0 >= 1 && t_mult >= 1, "T_0 >= 1 and T_mult >= 1");
    let (t_cur, t_i) = if t_mult == 1 {
        (t % t0, t0)
    } else if t < t0 {
        (t, t0)
    } else {
        // Cycle n starts at T_0 (T_mult^n - 1) / (T_mult - 1) and lasts T_0 T_mult^n; found exactly.
        let (mut start, mut len) = (0u64, t0);
        while start + len <= t {
            start += len;
            len *= t_mult;
        }
        (t - start, len)
    };
    eta_min
        + (base - eta_min) * (1.0 + (std::f64::consts::PI * t_cur as f64 / t_i as f64).cos() as f32)
            / 2.0
}
