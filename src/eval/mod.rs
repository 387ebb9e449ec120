//! Evaluation: the SurroundDepth / Monodepth2 depth metrics and the RoboDepth robustness scores
//! (SurroundDepth; RoboDepth). CPU code over plain `f32` depth maps (H x W, row-major, metres).

pub mod metrics;
pub mod protocol;
pub mod report;
pub mod submit;
