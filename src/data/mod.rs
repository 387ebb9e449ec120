//! Data: images and their files, surround samples, datasets, corruptions and test-time preprocessing.
//! CPU code; `image::RgbImage` (8-bit RGB, row-major HWC) is the interchange type between them.

pub mod io;
pub mod preprocess;
