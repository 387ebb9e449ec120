//! The models: DINOv2 encoder, the Depth Anything DPT decoder, their configs and checkpoint maps.

pub mod config;
pub mod dinosd;
pub mod dinov2;
pub mod dpt;
pub mod mdpt;
pub mod weights;
