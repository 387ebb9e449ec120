//! Data: images and their files, surround samples, datasets, corruptions and test-time preprocessing.
//! CPU code; `image::RgbImage` (8-bit RGB, row-major HWC) is the interchange type between them.

pub mod augmix;
pub mod corrupt;
pub mod dataset;
pub mod io;
pub mod nuscenes;
pub mod nuscenes_gt;
pub mod nuscenes_write;
pub mod outdir;
pub mod preprocess;
pub mod sample;
pub mod source;
pub mod synth;
pub mod synth_layout;
pub mod synth_rig;
pub mod synth_scene;
