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

pub mod autodiff;
pub mod bench;
pub mod conform;
pub mod data;
pub mod device;
pub mod error;
pub mod eval;
pub mod infer;
pub mod loss;
pub mod model;
pub mod nn;
pub mod ops;
pub mod rng;
pub mod selfcheck;
pub mod tensor;
pub mod train;
pub mod viz;

pub use autodiff::Gradients;
pub use device::Device;
pub use error::{Error, Result};
pub use infer::Predictor;
pub use ops::resample::{Interp, Resize};
pub use tensor::{no_grad, realize_all, Tensor};
