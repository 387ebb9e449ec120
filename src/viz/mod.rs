//! Pictures and files of predicted depth: the turbo colour map, a colourised depth image, a 16-bit
//! PNG of depth in millimetres, and (in [`ply`]) a fused, coloured point cloud of the six views;
//! the report's charts ([`chart`], SVG through plotters); and the commands' one style of terminal
//!
//!
//! Glossary: H x W pixels; depth maps are [`DepthMap`]s, row-major (H, W) float32 z-depth in metres,
//! 0 (or any value that is not finite and positive) = invalid.

pub mod chart;
pub mod ply;
pub mod turbo;

use crate::data::io::save_image;
use crate::data::sample::DepthMap;
use crate::error::Result;
use image::{ImageBuffer, Luma, RgbImage};
use std::path::Path;
pub use turbo::TURBO;

/// Largest depth a millimetre PNG holds: 65535 mm = 65.535 m; deeper pixels saturate to it.
pub const PNG16_MAX_MM: u16 = u16::MAX;

fn valid(z: f32) -> bool {
    z.is_finite() && z > 0.0
}

/// The turbo colour of `x` in [0, 1] (clamped), as 8-bit sRGB: linear interpolation between the
/// two nearest of the 256 table entries, then rounding (the gist's `interpolate`; its own byte
/// table `turbo_srgb_bytes` is the float table rounded, so `turbo(k / 255)` reproduces it).
pub fn turbo(x: f32) -> [u8; 3] {
    let x = if x.is_nan() { 0.0 } else { x.clamp(0.0, 1.0) } * 255.0;
    let a = (x.floor() as usize).min(255);
    let b = (a + 1).min(255);
    let f = x - a as f32;
    let (ca, cb) = (TURBO[a], TURBO[b]);
    std::array::from_fn(|c| {
        ((ca[c] + (cb[c] - ca[c]) * f) * 255.0)
            .round()
            .clamp(0.0, 255.0) as u8
    })
}

/// Colours a depth map with turbo on an inverse-depth scale: `min` (near) is the red end, `max`
/// (far) the dark blue end, invalid pixels are black. Inverse depth is what the network predicts
/// (a sigmoid disparity) and it spends the colours on the near range where depth detail is, as the
/// Monodepth2 / SurroundDepth disparity pictures do; a linear scale would paint everything closer
/// than a third of `max` in nearly one colour.
pub fn colorize(depth: &DepthMap, min: f32, max: f32) -> RgbImage {
    assert!(
        min > 0.0 && max > min,
        "colorize range must satisfy 0 < min < max, got {min}..{max}"
    );
    let (near, far) = (1.0 / min, 1.0 / max);
    RgbImage::from_fn(depth.width as u32, depth.height as u32, |u, v| {
        let z = depth.get(u as usize, v as usize);
        if !valid(z) {
            return image::Rgb([0, 0, 0]);
        }
        image::Rgb(turbo((1.0 / z - far) / (near - far)))
    })
}

/// A shared colour range for several maps: the 2nd and 98th percentiles of all valid depths (robust
/// to a few extreme pixels), widened to a usable interval; (1, 2) when nothing is valid.
pub fn auto_range(maps: &[DepthMap]) -> (f32, f32) {
    let mut all: Vec<f32> = maps
        .iter()
        .flat_map(|m| m.data.iter().copied().filter(|&z| valid(z)))
        .collect();
    if all.is_empty() {
        return (1.0, 2.0);
    }
    all.sort_by(f32::total_cmp);
    let at = |q: f64| all[((all.len() - 1) as f64 * q).round() as usize];
    let (lo, hi) = (at(0.02), at(0.98));
    (lo, hi.max(lo * 1.01))
}

/// Depth in millimetres: round(1000 z), valid depths clamped to [1, 65535] so that a valid pixel
/// never reads as the invalid 0; invalid pixels are 0.
pub fn depth_to_mm(z: f32) -> u16 {
    if !valid(z) {
        return 0;
    }
    (z as f64 * 1000.0).round().clamp(1.0, PNG16_MAX_MM as f64) as u16
}

/// The single-channel 16-bit image of [`depth_to_mm`] values.
pub fn depth_png16(depth: &DepthMap) -> ImageBuffer<Luma<u16>, Vec<u16>> {
    ImageBuffer::from_fn(depth.width as u32, depth.height as u32, |u, v| {
        Luma([depth_to_mm(depth.get(u as usize, v as usize))])
    })
}

/// Writes [`depth_png16`] as a 16-bit greyscale PNG, atomically.
pub fn save_depth_png16(path: &Path, depth: &DepthMap) -> Result<()> {
    save_image(path, &image::DynamicImage::ImageLuma16(depth_png16(depth)))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn turbo_reproduces_the_published_byte_table_ends() {
        // turbo_srgb_bytes[0], [128] and [255] of the gist.
        assert_eq!(turbo(0.0), [48, 18, 59]);
        assert_eq!(turbo(128.0 / 255.0), [164, 252, 60]);
        assert_eq!(turbo(1.0), [122, 4, 3]);
        assert_eq!(turbo(-1.0), turbo(0.0));
        assert_eq!(turbo(f32::NAN), turbo(0.0));
    }

    #[test]
    fn millimetres_round_clamp_and_mark_invalid() {
        assert_eq!(depth_to_mm(1.2344), 1234);
        assert_eq!(depth_to_mm(1.2346), 1235);
        assert_eq!(depth_to_mm(1e-5), 1);
        assert_eq!(depth_to_mm(80.0), 65535);
        assert_eq!(depth_to_mm(0.0), 0);
        assert_eq!(depth_to_mm(f32::NAN), 0);
        assert_eq!(depth_to_mm(-3.0), 0);
    }
}
