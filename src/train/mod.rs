//! The DINO-SD training loop (the authors' runner_dinosd.py): batches of surround samples, two
//! AugMix copies of every view, one forward pass over clean and augmented views, the recipe's
//! loss, AdamW with encoder and decoder learning-rate groups under CosineAnnealingWarmRestarts,
//! non-finite steps skipped and counted, checkpoints written atomically, exact resumption.
//!
//! Determinism: the samples and augmentations of step t come from an RNG seeded by (seed, t), so a
//! run resumed at step t sees exactly what the uninterrupted run saw.

pub mod augment;

use crate::checkpoint;
pub use crate::config::{DataSource, Recipe, TrainConfig};
use crate::data::augmix::AugMix;
use crate::data::sample::{rgb_f32, to_planar};
use crate::data::source::{SurroundSource, TrainSample};
use crate::device::Device;
use crate::dist;
use crate::error::{Error, Result};
use crate::loss::{augmix_jsd, silog, smooth_loss, SilogForm, JSD_WEIGHT, SMOOTH_WEIGHT};
use crate::model::dinosd::DinoSd;
use crate::nn::optim::{cosine_warm_restarts, AdamW, AdamWConfig};
use crate::rng::Rng;
use crate::tensor::{realize_all, Tensor};

use std::io::Write;
use std::path::Path;

/// How often ranks compare their weights by default (`Trainer::set_check_every`).
pub const DEFAULT_CHECK_EVERY: u64 = 50;

/// The loss terms of one step.
#[derive(Clone, Copy, Debug, Default, serde::Serialize)]
pub struct StepLoss {
    pub total: f32,
    pub silog: f32,
    pub smooth: f32,
    pub jsd: f32,
}

/// What one call to `Trainer::step` did.
#[derive(Clone, Copy, Debug)]
pub enum StepOutcome {
    Applied(StepLoss),
    /// The loss or a gradient was NaN or infinite; parameters were left unchanged.
    Skipped,
}

pub struct Trainer {
    cfg: TrainConfig,
    model: DinoSd,
    opt: AdamW,
    augmix: Option<AugMix>,
    /// Steps applied or skipped so far (the next step's index).
    step: u64,
    skipped_total: u64,
    skipped_in_row: u32,
    /// (height, width) of the views of the latest batch, saved so that inference can default to
    /// the size the model was trained at.
    input_size: Option<[usize; 2]>,
    /// In a data-parallel group: compare the ranks' weights every this many steps (0: never).
    check_every: u64,
    /// In a data-parallel group: the seconds the latest step's gradient exchange took.
    last_exchange_s: Option<f64>,
    dev: Device,
}

/// What a trainer holds, read-only, and the few settings that may change between steps.
impl Trainer {
    pub fn config(&self) -> &TrainConfig {
        &self.cfg
    }

    /// Sets the run's length in optimizer steps (the learning-rate schedule does not depend on
    /// it): to extend a resumed run, or to size a run from a count of epochs.
    pub fn set_total_steps(&mut self, steps: u64) {
        self.cfg.steps = steps;
    }

    pub fn model(&self) -> &DinoSd {
        &self.model
    }

    /// The trained model, for a [`crate::Predictor`].
    pub fn into_model(self) -> DinoSd {
        self.model
    }

    pub fn optimizer(&self) -> &AdamW {
        &self.opt
    }

    /// The AugMix augmentation the steps draw from (`None` when the config turns it off).
    pub fn augmix(&self) -> Option<&AugMix> {
        self.augmix.as_ref()
    }

    /// Steps applied or skipped so far: the index of the next step.
    pub fn steps_taken(&self) -> u64 {
        self.step
    }

    /// Steps skipped for a non-finite loss or gradient, in all and in a row up to now.
    pub fn skipped(&self) -> (u64, u32) {
        (self.skipped_total, self.skipped_in_row)
    }

    /// (height, width) of the latest batch's views: the size inference defaults to.
    pub fn input_size(&self) -> Option<[usize; 2]> {
        self.input_size
    }

    /// In a data-parallel group: compare the ranks' weights every `steps` steps (0: never;
    /// default [`DEFAULT_CHECK_EVERY`]).
    /// The folder the run writes its checkpoints, log and model into (a resumed run's is the
    /// one the user names, not the one recorded in the checkpoint).
    pub fn set_out(&mut self, out: &Path) {
        self.cfg.out = out.to_path_buf();
    }

    pub fn set_check_every(&mut self, steps: u64) {
        self.check_every = steps;
    }

    /// In a data-parallel group: the seconds the latest step's gradient exchange took.
    pub fn last_exchange_s(&self) -> Option<f64> {
        self.last_exchange_s
    }
}

impl Trainer {
    /// A trainer for `model` (its parameters become trainable).
    pub fn new(dev: &Device, cfg: TrainConfig, model: DinoSd) -> Result<Trainer> {
        cfg.validate()?;
        let params: Vec<(usize, String, Tensor)> = model
            .params()
            .into_iter()
            .map(|(enc, n, t)| (if enc { 0 } else { 1 }, n, t))
            .collect();
        let adamw = AdamWConfig {
            weight_decay: cfg.weight_decay,
            ..AdamWConfig::default()
        };
        let opt = AdamW::new(params, vec![cfg.lr_encoder, cfg.lr_decoder()], adamw)?;
        let augmix = cfg.augmix.then(|| {
            if cfg.recipe == Recipe::Reference {
                AugMix::reference()
            } else {
                AugMix::paper()
            }
        });
        Ok(Trainer {
            cfg,
            model,
            opt,
            augmix,
            step: 0,
            skipped_total: 0,
            skipped_in_row: 0,
            input_size: None,
            check_every: DEFAULT_CHECK_EVERY,
            last_exchange_s: None,
            dev: dev.clone(),
        })
    }

    /// The learning rates of step `t`: (encoder, decoder).
    pub fn lrs(&self, t: u64) -> [f32; 2] {
        let f = |base: f32| cosine_warm_restarts(base, self.cfg.eta_min, self.cfg.t0(), 2, t);
        [f(self.cfg.lr_encoder), f(self.cfg.lr_decoder())]
    }

    /// The RNG of the sample at global position `t` (its augmentations).
    pub fn step_rng(&self, t: u64) -> Rng {
        Rng::new(self.cfg.seed ^ t.wrapping_mul(crate::rng::SPLITMIX_GAMMA).rotate_left(17))
    }

    /// The crop and flip of the config, shown at `data.size` (else at the sample's own size), or
    /// None when both are off.
    fn augment(&self, s: &TrainSample) -> Option<augment::Augment> {
        if !(self.cfg.augment_crop || self.cfg.augment_flip) {
            return None;
        }
        let input_hw = match &self.cfg.data {
            Some(DataSource::Dir {
                size: Some((w, h)), ..
            }) => (*h as usize, *w as usize),
            _ => (
                s.views.first().map_or(0, |v| v.height() as usize),
                s.views.first().map_or(0, |v| v.width() as usize),
            ),
        };
        Some(augment::Augment {
            crop: self.cfg.augment_crop,
            flip: self.cfg.augment_flip,
            input_hw,
        })
    }

    /// Pixels of clean (and augmented) views and the ground truth of micro-batch `micro` of step
    /// `t`. Its samples are the run's global positions `(t * grad_accum + micro) * samples_per_step
    /// + j`, each read from its epoch's order ([`dist::sample_at`]) and augmented with an RNG of its
    /// own position: whichever rank computes a micro-batch, it sees the same samples and the same
    /// augmentations, and the ranks' augmentations differ from each other.
    fn batch(
        &self,
        src: &dyn SurroundSource,
        t: u64,
        micro: usize,
    ) -> Result<(Tensor, Tensor, usize)> {
        let mut clean = Vec::new();
        let mut aug = [Vec::new(), Vec::new()];
        let mut gts = Vec::new();
        let (mut h, mut w, mut gh, mut gw) = (0, 0, 0, 0);
        let (per, accum) = (self.cfg.samples_per_step, self.cfg.grad_accum.max(1));
        for (g, i) in dist::micro_batch(self.cfg.seed, per, accum, src.len(), t, micro) {
            let mut rng = self.step_rng(g);
            let sample = src.get(i)?;
            let sample = match self.augment(&sample) {
                Some(a) => a.apply(sample, &mut rng)?,
                None => sample,
            };
            let TrainSample {
                views,
                gt,
                gt_h,
                gt_w,
            } = sample;
            (h, w, gh, gw) = (
                views[0].height() as usize,
                views[0].width() as usize,
                gt_h,
                gt_w,
            );
            clean.extend(views.iter().map(rgb_f32));
            if let Some(am) = &self.augmix {
                for a in aug.iter_mut() {
                    for v in &views {
                        a.push(match am.reference_quirks {
                            true => rgb_f32(&am.apply(v, &mut rng)?),
                            false => am.apply_f32(v, &mut rng)?,
                        });
                    }
                }
            }
            gts.extend(gt);
        }
        let n = clean.len();
        let mut all = Vec::new();
        to_planar(&clean, h, w, &mut all);
        for a in &aug {
            to_planar(a, h, w, &mut all);
        }
        let copies = if self.augmix.is_some() { 3 } else { 1 };
        let px = Tensor::from_slice(&self.dev, &all, &[copies * n, 3, h, w])?;
        let gt = Tensor::from_slice(&self.dev, &gts, &[n, 1, gh, gw])?;
        Ok((px, gt, n))
    }

    /// The recipe's loss on one batch: (total, terms as tensors).
    fn loss(&self, px: &Tensor, gt: &Tensor, n: usize) -> Result<(Tensor, [Tensor; 3])> {
        let c = &self.model.cfg;
        let disp = self.model.forward(px, true)?;
        let depth = self.model.depth(&disp);
        let part = |k: usize| depth.slice(0, k * n, (k + 1) * n);
        let (d0, img0) = (part(0), px.slice(0, 0, n));
        let smooth = smooth_loss(&disp.slice(0, 0, n), &img0);
        let (sup, jsd) = if self.augmix.is_some() {
            let (d1, d2) = (part(1), part(2));
            let jsd = augmix_jsd([&d0, &d1, &d2]);
            let sup = match self.cfg.recipe {
                Recipe::Paper => silog(&d0, gt, c.min_depth, c.max_depth, SilogForm::PAPER)?,
                // The authors supervise the mean of the clean and the two augmented depths.
                Recipe::Reference => silog(
                    &d0.add(&d1).add(&d2).scale(1.0 / 3.0),
                    gt,
                    c.min_depth,
                    c.max_depth,
                    SilogForm::REFERENCE,
                )?,
            };
            (sup, jsd)
        } else {
            let form = if self.cfg.recipe == Recipe::Paper {
                SilogForm::PAPER
            } else {
                SilogForm::REFERENCE
            };
            (
                silog(&d0, gt, c.min_depth, c.max_depth, form)?,
                Tensor::scalar(&self.dev, 0.0)?,
            )
        };
        let total = sup
            .add(&smooth.scale(SMOOTH_WEIGHT))
            .add(&jsd.scale(JSD_WEIGHT));
        Ok((total, [sup, smooth, jsd]))
    }

    /// One optimisation step over `grad_accum` micro-batches. In a data-parallel group
    /// ([`Device::collective`]) each rank computes its share of the micro-batches
    /// ([`dist::rank_share`]) and the ranks sum their gradients and loss terms before the
    /// optimizer step, so every rank applies the same update: the run's weights do not depend on
    /// the number of ranks.
    pub fn step(&mut self, src: &dyn SurroundSource) -> Result<StepOutcome> {
        self.cfg.resolve_schedule(src.len());
        let t = self.step;
        let accum = self.cfg.grad_accum.max(1);
        let comm = self.dev.collective();
        if accum % comm.size() != 0 {
            return Err(Error::Config(format!(
                "grad_accum = {accum} micro-batches per step cannot be split evenly over {} ranks; \
                 set grad_accum to a multiple of {} (a step takes samples_per_step x grad_accum \
                 samples whatever the rank count)",
                comm.size(),
                comm.size()
            )));
        }
        let mut terms = [0f32; 4];
        self.opt.zero_grad();
        for micro in dist::rank_share(accum, comm.rank(), comm.size()) {
            let (px, gt, n) = self.batch(src, t, micro)?;
            self.input_size = Some([px.dim(2), px.dim(3)]);
            let (total, parts) = self.loss(&px, &gt, n)?;
            // The parameters' .grad() buffers sum the micro-batches in place.
            total.scale(1.0 / accum as f32).backward()?;
            let logged: Vec<Tensor> = [&total, &parts[0], &parts[1], &parts[2]]
                .iter()
                .map(|t| t.reshape(&[1]))
                .collect();
            let vals = Tensor::concat(&logged, 0).to_vec()?; // one readback
            for (t, v) in terms.iter_mut().zip(vals) {
                *t += v / accum as f32;
            }
        }
        if comm.size() > 1 {
            self.last_exchange_s = Some(self.all_reduce_grads(comm.as_ref(), &mut terms)?[0]);
        }
        self.step += 1;
        if !terms[0].is_finite() || !self.grads_finite()? {
            self.opt.zero_grad();
            self.skipped_total += 1;
            self.skipped_in_row += 1;
            if self.skipped_in_row >= self.cfg.max_bad_steps {
                return Err(Error::Training(format!(
                    "step {t}: {} consecutive steps had a NaN or infinite loss or gradient; stopping (lower the learning rate, check the data)",
                    self.skipped_in_row
                )));
            }
            return Ok(StepOutcome::Skipped);
        }
        self.skipped_in_row = 0;
        self.opt.step(&self.lrs(t))?;
        self.opt.zero_grad();
        let buffers: Vec<Tensor> = self.model.buffers().into_iter().map(|(_, b)| b).collect();
        realize_all(&buffers)?;
        if comm.size() > 1 && self.check_every > 0 && self.step % self.check_every == 0 {
            self.check_ranks_agree(comm.as_ref(), t)?;
        }
        Ok(StepOutcome::Applied(StepLoss {
            total: terms[0],
            silog: terms[1],
            smooth: terms[2],
            jsd: terms[3],
        }))
    }

    /// The tape one step's first micro-batch records (what its backward pass would keep), built
    /// without running the network: only the batch's uploads reach the device.
    /// Also the saved bytes by op and shape, largest first (`Tensor::tape_saved_by_op`).
    pub fn step_tape(
        &mut self,
        src: &dyn SurroundSource,
    ) -> Result<(crate::autodiff::TapeBytes, Vec<(String, u64, usize)>)> {
        let (px, gt, n) = self.batch(src, self.step, 0)?;
        let (total, _) = self.loss(&px, &gt, n)?;
        Ok((total.tape_bytes(), total.tape_saved_by_op()))
    }

    /// Sums the gradients and the loss terms over the ranks: one readback of every gradient, one
    /// all-reduce, one upload; each parameter's `.grad()` becomes its slice of the sum. Returns
    /// the seconds it took in all and in the all-reduce itself.
    pub(crate) fn all_reduce_grads(
        &self,
        comm: &dyn dist::Collective,
        terms: &mut [f32; 4],
    ) -> Result<[f64; 2]> {
        let start = std::time::Instant::now();
        let grads: Vec<(Tensor, Tensor)> = self
            .opt
            .states()
            .iter()
            .filter_map(|s| s.param().grad().map(|g| (s.param().clone(), g)))
            .collect();
        let gs: Vec<Tensor> = grads.iter().map(|(_, g)| g.clone()).collect();
        let groups = self.binding_groups(&gs);
        let mut v = Vec::new();
        for r in &groups {
            v.extend(read_flat(&gs[r.clone()])?);
        }
        let n = v.len();
        v.extend_from_slice(terms);
        let exchange = std::time::Instant::now();
        let what = format!("the gradient all-reduce of step {}", self.step);
        comm.all_reduce_sum(&what, &mut v)?;
        let exchange = exchange.elapsed().as_secs_f64();
        terms.copy_from_slice(&v[n..]);
        // One upload per group; each parameter's gradient is a view of its group's buffer.
        let mut off = 0;
        for r in groups {
            let len: usize = gs[r.clone()].iter().map(Tensor::numel).sum();
            let sum = Tensor::from_slice(&self.dev, &v[off..off + len], &[len])?;
            let mut at = 0;
            for (p, g) in &grads[r] {
                let k = g.numel();
                p.set_grad(Some(sum.slice(0, at, at + k).reshape(g.shape())));
                at += k;
            }
            off += len;
        }
        Ok([start.elapsed().as_secs_f64(), exchange])
    }

    /// Consecutive runs of `ts` whose values fit one storage binding together (half the adapter's
    /// limit), to be read back or uploaded as one buffer each.
    fn binding_groups(&self, ts: &[Tensor]) -> Vec<std::ops::Range<usize>> {
        let cap = (self.dev.limits().max_storage_buffer_binding_size as usize / 8).max(1);
        let mut groups = Vec::new();
        let (mut start, mut len) = (0, 0);
        for (i, t) in ts.iter().enumerate() {
            if len > 0 && len + t.numel() > cap {
                groups.push(start..i);
                (start, len) = (i, 0);
            }
            len += t.numel();
        }
        if start < ts.len() {
            groups.push(start..ts.len());
        }
        groups
    }

    /// A hash of the weights and buffers (BatchNorm statistics), compared between the ranks; they
    /// apply identical updates, so any difference is a fault (a rank's device or data going wrong).
    fn check_ranks_agree(&self, comm: &dyn dist::Collective, t: u64) -> Result<()> {
        let mut all: Vec<Tensor> = self
            .opt
            .states()
            .iter()
            .map(|s| s.param().clone())
            .collect();
        all.extend(self.model.buffers().into_iter().map(|(_, b)| b));
        let mut h = dist::FNV_OFFSET;
        for r in self.binding_groups(&all) {
            h = dist::fnv1a(&read_flat(&all[r])?, h);
        }
        let by_rank = comm.all_gather_u64(&format!("the weight check of step {t}"), h)?;
        if by_rank.iter().all(|&x| x == by_rank[0]) {
            return Ok(());
        }
        let listing: Vec<String> = by_rank
            .iter()
            .enumerate()
            .map(|(r, x)| format!("rank {r}: {x:016x}"))
            .collect();
        Err(Error::Training(format!(
            "step {t}: the weights differ between the ranks ({}); a rank's device or data went wrong \
             (run `dino-sd selfcheck` on each node), resume from the last checkpoint",
            listing.join(", ")
        )))
    }

    /// True when every gradient is finite (one dispatch per gradient, one readback).
    fn grads_finite(&self) -> Result<bool> {
        let grads: Vec<Tensor> = self
            .opt
            .states()
            .iter()
            .filter_map(|s| s.param().grad())
            .collect();
        crate::tensor::all_finite(&grads)
    }

    /// What the checkpoint records besides tensors.
    fn meta(&self) -> checkpoint::Meta {
        checkpoint::Meta {
            format: checkpoint::FORMAT,
            step: self.step,
            optimizer_steps: self.opt.steps_taken(),
            skipped_total: self.skipped_total,
            rng: Some(self.step_rng(self.step).state()),
            train: self.cfg.clone(),
            model: self.model.cfg.clone(),
            input_size: self.input_size,
        }
    }

    /// Writes a checkpoint atomically.
    pub fn save(&self, path: &std::path::Path) -> Result<()> {
        let params: Vec<(String, Tensor)> = self
            .opt
            .states()
            .iter()
            .map(|s| (s.name().to_string(), s.param().clone()))
            .collect();
        let buffers = self.model.buffers();
        checkpoint::save(path, &params, &buffers, Some(&self.opt), &self.meta())
    }

    /// Resumes from a checkpoint written by `save`: weights, moments, step and counters.
    pub fn resume(dev: &Device, path: &std::path::Path) -> Result<Trainer> {
        let (ws, meta) = checkpoint::open(path)?;
        if meta.format != checkpoint::FORMAT {
            return Err(Error::BadFile {
                path: ws.path().to_string(),
                message: format!(
                    "training state of format {}, this dino-sd resumes format {} (format 1 kept \
                     the optimizer moments of linear weights transposed); its weights still load: \
                     start a new run with `init` set to this file",
                    meta.format,
                    checkpoint::FORMAT
                ),
            });
        }
        let model = DinoSd::load(&ws, dev, &meta.model)?;
        let mut tr = Trainer::new(dev, meta.train, model)?;
        checkpoint::restore_optimizer(&ws, &mut tr.opt, meta.optimizer_steps)?;
        tr.step = meta.step;
        tr.skipped_total = meta.skipped_total;
        tr.input_size = meta.input_size;
        Ok(tr)
    }
}

/// The values of `ts`, one after another, in one readback.
fn read_flat(ts: &[Tensor]) -> Result<Vec<f32>> {
    let flat: Vec<Tensor> = ts.iter().map(|t| t.reshape(&[t.numel()])).collect();
    match flat.len() {
        0 => Ok(Vec::new()),
        1 => flat[0].to_vec(),
        _ => Tensor::concat(&flat, 0).to_vec(),
    }
}

/// The signal that asked a training run to stop (0: none). A signal handler stores it (the
/// command line's, for SIGINT and SIGTERM); [`run_steps`] checks it after every step, saves the
/// checkpoint and returns [`Error::Interrupted`].
pub static STOP_SIGNAL: std::sync::atomic::AtomicI32 = std::sync::atomic::AtomicI32::new(0);

/// Asks the running [`run_steps`] to stop after its current step (what a signal handler calls).
pub fn request_stop(signal: i32) {
    STOP_SIGNAL.store(signal, std::sync::atomic::Ordering::SeqCst);
}

/// Runs `tr` to `tr.cfg.steps`, reporting each step to `progress` (loss terms, samples/s); appends one JSON
/// line per step to `log` and checkpoints to `ckpt` every `checkpoint_every` steps (rank 0 of a
/// data-parallel group alone writes them). Returns the
/// loss terms of every applied step, with its step number.
pub fn run_steps(
    tr: &mut Trainer,
    src: &dyn SurroundSource,
    log: &Path,
    ckpt: &Path,
    progress: &dyn crate::progress::Progress,
) -> Result<Vec<(u64, StepLoss)>> {
    let total = tr.cfg.steps;
    // In a data-parallel group rank 0 alone draws progress and writes the log and checkpoints.
    let lead = tr.dev.collective().rank() == 0;
    let progress = match lead {
        true => progress,
        false => &crate::progress::Silent,
    };
    progress.start("train", total, tr.step);
    let mut log_file = match lead {
        true => Some(
            crate::data::io::open_no_follow(
                std::fs::OpenOptions::new().create(true).append(true),
                log,
            )
            .map_err(|e| Error::BadFile {
                path: log.display().to_string(),
                message: format!("cannot open the metrics log: {e}"),
            })?,
        ),
        false => None,
    };
    let mut losses = Vec::new();
    let per_step = (tr.cfg.samples_per_step * tr.cfg.grad_accum) as f64;
    tr.cfg.resolve_schedule(src.len());
    while tr.step < total {
        let t0 = std::time::Instant::now();
        let step = tr.step;
        let lrs = tr.lrs(step);
        let outcome = tr.step(src)?;
        let sps = per_step / t0.elapsed().as_secs_f64();
        let mut status = format!("step {step} skipped (not finite)");
        let line = match outcome {
            StepOutcome::Applied(l) => {
                losses.push((step, l));
                status = format!(
                    "loss {:.4} silog {:.4} smooth {:.4} jsd {:.4} | {sps:.2} samples/s",
                    l.total, l.silog, l.smooth, l.jsd
                );
                let mut line = serde_json::json!({"step": step, "loss": l.total, "silog": l.silog, "smooth": l.smooth, "jsd": l.jsd, "lr_encoder": lrs[0], "lr_decoder": lrs[1], "samples_per_s": sps});
                if let Some(x) = tr.last_exchange_s {
                    line["exchange_s"] = x.into();
                }
                line
            }
            StepOutcome::Skipped => {
                serde_json::json!({"step": step, "skipped": true, "skipped_total": tr.skipped_total})
            }
        };
        if let Some(f) = log_file.as_mut() {
            writeln!(f, "{line}").map_err(|e| Error::BadFile {
                path: log.display().to_string(),
                message: format!("cannot append: {e}"),
            })?;
        }
        progress.step(&status);
        if lead && tr.cfg.checkpoint_every > 0 && tr.step % tr.cfg.checkpoint_every == 0 {
            tr.save(ckpt)?;
        }
        let signal = STOP_SIGNAL.load(std::sync::atomic::Ordering::SeqCst);
        if signal != 0 && tr.step < total {
            progress.finish();
            let saved = match lead {
                true => {
                    tr.save(ckpt)?;
                    format!(
                        "saved {} (step {}); resume with: dino-sd train --resume {}",
                        ckpt.display(),
                        tr.step,
                        ckpt.display()
                    )
                }
                false => "rank 0 saves the checkpoint".to_string(),
            };
            return Err(Error::Interrupted {
                signal,
                step: tr.step,
                saved,
            });
        }
    }
    progress.finish();
    Ok(losses)
}

/// Builds the model a config asks for: fresh, or from `cfg.init` (a DINOv2 encoder, a Depth
/// Anything encoder and DPT, the authors' runner files or a dino-sd checkpoint; a file, folder or
/// hub repo id) with the parts it lacks fresh (`published::load_init`). The load's line on what
/// it read goes to stderr.
pub fn build_model(dev: &Device, cfg: &TrainConfig) -> Result<DinoSd> {
    let Some(init) = &cfg.init else {
        return DinoSd::fresh(dev, &cfg.model, cfg.seed);
    };
    let (model, notes) = crate::model::published::load_init(dev, init, &cfg.model, cfg.seed)?;
    for n in notes {
        eprintln!("{n}");
    }
    Ok(model)
}
