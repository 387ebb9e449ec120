//! One module per command group of the `dino-sd` binary: clap argument structs and their `run`.

pub mod bench;
pub mod conform;
pub mod info;
pub mod metrics;
pub mod preprocess;
