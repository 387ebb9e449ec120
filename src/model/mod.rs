//! The models: DINOv2 encoder, the Depth Anything DPT decoder, the cross-view attention, DINO-SD
//! and their configs (checkpoints are read by [`crate::weights`]).

pub mod config;
pub mod dinosd;
pub mod dinov2;
pub mod dpt;
pub mod mdpt;
pub mod published;
