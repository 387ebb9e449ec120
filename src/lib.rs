//! dino-sd: DINO-SD surround-view depth estimation on a GPU compute engine of hand-written WGSL
//! kernels dispatched through wgpu.
//!
//! The engine: a [`Device`] (adapter choice, buffer pool, pipeline cache, batched submissions), a lazy
//! [`Tensor`] graph whose every op and backward rule is a WGSL compute shader, and reverse-mode
//! autodiff ([`Tensor::backward`]).
//!
//! ```no_run
//! use dino_sd::{Device, Tensor};
//! let dev = Device::new()?;
//! let a = Tensor::from_slice(&dev, &[1.0, 2.0, 3.0, 4.0], &[2, 2])?.requires_grad();
//! let loss = a.matmul(&a).sum_all();
//! loss.backward()?;
//! println!("{:?}", a.grad().unwrap().to_vec()?);
//! # Ok::<(), dino_sd::Error>(())
//! ```
//!
//! **Features.** `cli` (on by default) builds the `dino-sd` command line (`dino_sd::cli`) and what only it
//! runs (the demo, benchmarks, self-checks, the conformance check, the ablation), with clap and
//! indicatif; an app that embeds the engine can depend on `dino-sd` with `default-features = false`.
//! `mpi` adds data-parallel training over MPI ([`dist`]).
//!
//! # Embedding DINO-SD
//!
//! Everything hangs off values you create and pass around: a [`Device`] (no global state; several
//! can coexist), a model ([`model::dinosd::DinoSd`]), a [`Predictor`] and a [`train::Trainer`].
//! Every fallible call returns the typed [`Error`], whose variants carry the offending path, key,
//! shape or view listing and whose messages say what to fix (e.g. [`Error::ViewCount`],
//! [`Error::MixedSizes`], [`Error::BadFile`], [`Error::NoAdapter`]). `examples/surround_depth.rs`
//! runs all of it on a tiny model: `cargo run --release --example surround_depth`.
//!
//! **1. The engine.** [`Device::new`] takes the best adapter (discrete GPU, then integrated, then a
//! CPU driver such as Mesa lavapipe) or the one `DINO_SD_ADAPTER` names; [`Device::with_adapter`]
//! chooses by name substring in code.
//!
//! **2. A model from a checkpoint, and six depth maps from six images.** [`Predictor::from_checkpoint`]
//! reads the model configuration and training size from the checkpoint's metadata.
//! [`Predictor::predict`] takes the six views in [`data::sample::Camera::RING`] order (front,
//! front-left, back-left, back, back-right, front-right), any size as long as all six match, and
//! returns six [`data::sample::DepthMap`]s in metres at that size ([`infer`] has the steps).
//!
//! ```no_run
//! use dino_sd::data::{io::read_rgb, preprocess::Pipeline, sample::Camera};
//! use dino_sd::infer::{Fit, InputSize};
//! use dino_sd::{viz, Device, Predictor};
//! use std::path::Path;
//!
//! let dev = Device::with_adapter(Some("llvmpipe"))?; // None: the best adapter
//! let predictor = Predictor::from_checkpoint(&dev, Path::new("out/demo/model.safetensors"))?
//!     .with_pipeline(Pipeline::dino_sd()) // NL-means denoising + cv2 equalisation
//!     .with_input(InputSize::fixed(294, 532)?) // default: the training size
//!     .with_fit(Fit::Resize)
//!     .with_flip_tta(true);
//! let images = Camera::RING
//!     .iter()
//!     .map(|c| read_rgb(Path::new(&format!("frames/{}.jpg", c.name()))))
//!     .collect::<dino_sd::Result<Vec<_>>>()?;
//! let depths = predictor.predict(&images)?;
//! for (c, d) in Camera::RING.iter().zip(&depths) {
//!     viz::save_depth_png16(Path::new(&format!("{}_depth.png", c.name())), d)?;
//! }
//! # Ok::<(), dino_sd::Error>(())
//! ```
//!
//! **Threads.** [`Device`], [`Tensor`], the models, [`Predictor`] and [`train::Trainer`] are
//! `Send + Sync` (checked at compile time). A predictor can be moved into a worker thread, or one
//! loaded model shared by several threads behind an `Arc`: each `predict` builds its own graph
//! over the shared parameters, and the threads take turns recording and submitting on the device
//! (one recorder at a time per device), so results do not depend on how calls interleave. Gradient
//! recording (`no_grad`, `save_f16`) is set per thread, as in PyTorch. Training one model from two
//! threads at once is not coordinated: give each thread its own model, or take turns.
//! `examples/worker_thread.rs` feeds a depth thread through a channel while a planner thread shares
//! the same model.
//!
//! ```no_run
//! use dino_sd::{Device, Predictor};
//! use std::sync::Arc;
//! let dev = Device::new()?;
//! let model = Arc::new(Predictor::from_checkpoint(&dev, "out/demo/model.safetensors".as_ref())?);
//! let camera = Arc::clone(&model);
//! let worker = std::thread::spawn(move || {
//!     let views: Vec<image::RgbImage> = vec![image::RgbImage::new(112, 56); 6];
//!     camera.predict(&views)
//! });
//! let depth = worker.join().expect("worker panicked")?;
//! # Ok::<(), dino_sd::Error>(())
//! ```
//!
//! **3. Fine-tuning.** A [`train::Trainer`] takes a model and a [`train::TrainConfig`]; each
//! [`train::Trainer::step`] draws samples from a [`data::source::SurroundSource`] (six views plus
//! sparse ground truth; [`data::source::InMemory`] holds them in memory) and applies one AdamW step;
//! [`train::Trainer::save`] writes a checkpoint the predictor, `dino-sd infer` and `train --resume`
//! accept.
//!
//! ```no_run
//! use dino_sd::model::dinosd::{DinoSd, DinoSdConfig};
//! use dino_sd::data::source::{InMemory, TrainSample};
//! use dino_sd::train::{TrainConfig, Trainer};
//! # let dev = dino_sd::Device::new()?;
//! # let samples: Vec<TrainSample> = Vec::new();
//! let cfg = TrainConfig { model: DinoSdConfig::tiny(), steps: 100, ..TrainConfig::default() };
//! let mut trainer = Trainer::new(&dev, cfg.clone(), DinoSd::fresh(&dev, &cfg.model, 0)?)?;
//! let data = InMemory(samples);
//! for _ in 0..cfg.steps {
//!     trainer.step(&data)?;
//! }
//! trainer.save(std::path::Path::new("out/model.safetensors"))?;
//! # Ok::<(), dino_sd::Error>(())
//! ```

pub mod autodiff;
pub mod checkpoint;
pub mod config;
pub mod data;
pub mod device;
pub mod dist;
pub mod error;
pub mod eval;
pub mod infer;
pub mod layout;
pub mod loss;
pub mod model;
pub mod nn;
pub mod ops;
pub mod progress;
pub mod rng;
pub mod tensor;
pub mod train;
pub mod viz;
pub mod weights;

// What only the command line runs: its commands and their engines (the demo, the Table 1
// ablation, the conformance check, the benchmarks, the kernel self-checks).
#[cfg(feature = "cli")]
mod ablate;
#[cfg(feature = "cli")]
mod bench;
#[cfg(feature = "cli")]
pub mod cli;
#[cfg(feature = "cli")]
mod conform;
#[cfg(feature = "cli")]
mod demo;
#[cfg(feature = "cli")]
mod selfcheck;

pub use autodiff::{Gradients, TapeBytes};
pub use device::Device;
pub use error::{Error, Result};
pub use infer::Predictor;
pub use ops::resample::{Interp, Resize};
pub use tensor::{all_finite, no_grad, realize_all, save_f16, Tensor};

/// What the crate docs promise of threads, checked by the compiler: the device, tensors, models,
/// predictors and trainers may be moved to and shared between threads.
const _: () = {
    const fn send_sync<T: Send + Sync>() {}
    send_sync::<Device>();
    send_sync::<Tensor>();
    send_sync::<Predictor>();
    send_sync::<model::dinosd::DinoSd>();
    send_sync::<train::Trainer>();
};
