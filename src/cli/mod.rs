//! One module per command group of the `dino-sd` binary: clap argument structs and their `run`.

pub mod ablate;
pub mod bench;
pub mod conform;
pub mod corrupt;
pub mod demo;
pub mod eval;
pub mod infer;
pub mod info;
pub mod metrics;
pub mod nuscenes_gt;
pub mod preprocess;
pub mod progress;
pub mod ranks;
pub mod submit;
pub mod synth;
pub mod train;
