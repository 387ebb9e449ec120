//! Getting an image of any size into a multiple-of-14 model input and the prediction back out:
//! the model input size, the region of the image it shows (all of it, or a centred crop), the
//! resampling both ways, and PackNet's flip test-time fusion.
//!
//! Resampling choices. Into the model: Lanczos-3 (`image::imageops::FilterType::Lanczos3`), because
//! the reference pipeline resizes with PIL LANCZOS (DINO-SD's runner_dinosd.py, augmentation/,
//! corruption_dataset.py and denoise.py: 1600x900 -> 532x294) and, when shrinking, a windowed sinc
//! is the filter that neither aliases nor blurs much. Out of the model: bilinear with half-pixel
//! centres (cv2 `INTER_LINEAR`, what SurroundDepth's evaluation resizes the predicted depth
//! with), because Lanczos overshoots at depth
//! edges and would invent depths between a car and the wall behind it (even negative ones).

use crate::error::{Error, Result};
use crate::model::dinov2::check_input_size;
use crate::tensor::Tensor;
use image::RgbImage;

/// DINOv2's patch size: model inputs are multiples of it.
pub const PATCH: usize = 14;

/// The model input size.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum InputSize {
    /// From the image: the nearest multiple of 14 of each side when resizing, the largest multiple
    /// of 14 that fits when cropping (so a crop is a plain cut, no resampling).
    Auto,
    /// This many pixels, both multiples of 14.
    Fixed { height: usize, width: usize },
}

impl InputSize {
    /// A fixed size, checked to be made of whole patches.
    pub fn fixed(height: usize, width: usize) -> Result<InputSize> {
        check_input_size(height, width, PATCH)?;
        Ok(InputSize::Fixed { height, width })
    }

    /// The (height, width) the model sees for a `width` x `height` image.
    pub fn resolve(self, width: usize, height: usize, fit: Fit) -> Result<(usize, usize)> {
        match self {
            InputSize::Fixed { height, width } => Ok((height, width)),
            InputSize::Auto => {
                let side = |x: usize| match fit {
                    Fit::Resize => ((x as f64 / PATCH as f64).round() as usize).max(1) * PATCH,
                    Fit::CentreCrop => (x / PATCH) * PATCH,
                };
                let (h, w) = (side(height), side(width));
                if h == 0 || w == 0 {
                    return Err(Error::Config(format!(
                        "a {width}x{height} image is smaller than one {PATCH}x{PATCH} patch; centre-cropping needs at least {PATCH} pixels a side (resize instead)"
                    )));
                }
                Ok((h, w))
            }
        }
    }
}

/// How an image is fitted to the model input.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum Fit {
    /// Scale the whole image to the input size (the aspect ratio may change slightly, as the
    /// reference's 1600x900 -> 532x294 does); every output pixel gets a depth.
    #[default]
    Resize,
    /// Cut a centred region, then scale it: an input within one patch of the image size is cut
    /// out exactly (no resampling), a larger or smaller one shows the largest centred region with
    /// its aspect ratio. Pixels outside the region get depth 0 (invalid).
    CentreCrop,
}

/// The part of an image shown to the model: top-left corner and size, in image pixels.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Region {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl Region {
    /// The region of a `width` x `height` image shown at model size (`mh`, `mw`).
    pub fn new(width: u32, height: u32, (mh, mw): (usize, usize), fit: Fit) -> Region {
        match fit {
            Fit::Resize => Region {
                x: 0,
                y: 0,
                width,
                height,
            },
            Fit::CentreCrop => {
                let (w, h, mw, mh) = (width as u64, height as u64, mw as u64, mh as u64);
                if mw <= w && mh <= h && w - mw < PATCH as u64 && h - mh < PATCH as u64 {
                    let (cw, ch) = (mw as u32, mh as u32);
                    return Region {
                        x: (width - cw) / 2,
                        y: (height - ch) / 2,
                        width: cw,
                        height: ch,
                    };
                }
                // The largest mw:mh rectangle inside w x h.
                let (cw, ch) = if w * mh > h * mw {
                    ((h * mw + mh / 2) / mh, h)
                } else {
                    (w, (w * mh + mw / 2) / mw)
                };
                let (cw, ch) = (cw.clamp(1, w) as u32, ch.clamp(1, h) as u32);
                Region {
                    x: (width - cw) / 2,
                    y: (height - ch) / 2,
                    width: cw,
                    height: ch,
                }
            }
        }
    }
}

/// The model input for one view: the region cut out and Lanczos-3 resized to (`mh`, `mw`).
pub fn to_model_input(img: &RgbImage, region: Region, (mh, mw): (usize, usize)) -> RgbImage {
    let cut =
        image::imageops::crop_imm(img, region.x, region.y, region.width, region.height).to_image();
    if (cut.width() as usize, cut.height() as usize) == (mw, mh) {
        return cut;
    }
    image::imageops::resize(
        &cut,
        mw as u32,
        mh as u32,
        image::imageops::FilterType::Lanczos3,
    )
}

/// Bilinear resize of a row-major (h, w) map to (nh, nw), half-pixel centres, edges clamped
/// (cv2 `INTER_LINEAR`).
pub fn resize_bilinear(src: &[f32], w: usize, h: usize, nw: usize, nh: usize) -> Vec<f32> {
    assert_eq!(
        src.len(),
        w * h,
        "resize_bilinear: {} values for {h}x{w}",
        src.len()
    );
    let axis = |n: usize, nn: usize| -> Vec<(usize, usize, f32)> {
        let s = n as f64 / nn as f64;
        (0..nn)
            .map(|i| {
                let x = ((i as f64 + 0.5) * s - 0.5).clamp(0.0, (n - 1) as f64);
                let i0 = x.floor() as usize;
                (i0, (i0 + 1).min(n - 1), (x - i0 as f64) as f32)
            })
            .collect()
    };
    let (xs, ys) = (axis(w, nw), axis(h, nh));
    let mut out = Vec::with_capacity(nw * nh);
    for &(y0, y1, fy) in &ys {
        for &(x0, x1, fx) in &xs {
            let top = src[y0 * w + x0] * (1.0 - fx) + src[y0 * w + x1] * fx;
            let bottom = src[y1 * w + x0] * (1.0 - fx) + src[y1 * w + x1] * fx;
            out.push(top * (1.0 - fy) + bottom * fy);
        }
    }
    out
}

/// PackNet's border mask for width `w`: `1 - clamp(20 (x - 0.05), 0, 1)` at `x = i / (w - 1)`, so
/// the left 5 % of a map comes from the mirrored prediction.
pub fn flip_mask(w: usize) -> Vec<f32> {
    let x = |i: usize| match w > 1 {
        true => i as f32 / (w - 1) as f32,
        false => 0.0,
    };
    (0..w)
        .map(|i| 1.0 - (20.0 * (x(i) - 0.05)).clamp(0.0, 1.0))
        .collect()
}

/// PackNet `post_process_inv_depth` (DINO-SD corruption_dataset.py and denoise.py) on the device:
/// inverse depth `d` and the prediction `d_flip` of the mirrored input, both (N, 1, h, w) ->
/// `m_hat d + m d_hat + (1 - m - m_hat) (d + d_hat) / 2`, with `d_hat` = `d_flip` mirrored back,
/// `m` = [`flip_mask`] and `m_hat` the mirrored mask. The masks are uploaded once per device.
pub fn fuse_flipped(d: &Tensor, d_flip: &Tensor) -> Result<Tensor> {
    let w = d.dim(3);
    let dev = d.device();
    let mask = |mirrored: bool| {
        Tensor::constant(dev, &format!("flip mask {w} mirrored {mirrored}"), || {
            let mut m = flip_mask(w);
            if mirrored {
                m.reverse();
            }
            Tensor::from_slice(dev, &m, &[1, 1, 1, w])
        })
    };
    let (m, m_hat) = (mask(false)?, mask(true)?);
    let d_hat = d_flip.flip(3);
    let rest = m.add(&m_hat).affine(-0.5, 0.5); // (1 - m - m_hat) / 2
    Ok(m_hat
        .mul(d)
        .add(&m.mul(&d_hat))
        .add(&rest.mul(&d.add(&d_hat))))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn auto_sizes_round_for_resize_and_floor_for_crop() {
        assert_eq!(
            InputSize::Auto.resolve(100, 61, Fit::Resize).unwrap(),
            (56, 98)
        );
        assert_eq!(
            InputSize::Auto.resolve(100, 61, Fit::CentreCrop).unwrap(),
            (56, 98)
        );
        assert_eq!(
            InputSize::Auto.resolve(1600, 900, Fit::Resize).unwrap(),
            (896, 1596)
        );
        assert_eq!(
            InputSize::Auto.resolve(5, 5, Fit::Resize).unwrap(),
            (14, 14)
        );
        assert!(InputSize::Auto.resolve(5, 5, Fit::CentreCrop).is_err());
        assert!(InputSize::fixed(28, 43).is_err());
    }

    #[test]
    fn centre_crop_keeps_the_input_aspect() {
        assert_eq!(
            Region::new(100, 61, (56, 98), Fit::CentreCrop),
            Region {
                x: 1,
                y: 2,
                width: 98,
                height: 56
            }
        );
        // 1600 / 532 = 3.008 < 900 / 294 = 3.061: full width, 884.2 rows.
        assert_eq!(
            Region::new(1600, 900, (294, 532), Fit::CentreCrop),
            Region {
                x: 0,
                y: 8,
                width: 1600,
                height: 884
            }
        );
        assert_eq!(
            Region::new(100, 61, (28, 28), Fit::CentreCrop),
            Region {
                x: 19,
                y: 0,
                width: 61,
                height: 61
            }
        );
        assert_eq!(
            Region::new(100, 61, (28, 42), Fit::Resize),
            Region {
                x: 0,
                y: 0,
                width: 100,
                height: 61
            }
        );
    }

    #[test]
    fn bilinear_matches_hand_values() {
        // 2x1 -> 4x1: sample points -0.25 (clamped 0), 0.25, 0.75, 1.25 (clamped 1).
        assert_eq!(
            resize_bilinear(&[0.0, 4.0], 2, 1, 4, 1),
            [0.0, 1.0, 3.0, 4.0]
        );
        let same = resize_bilinear(&[1.0, 2.0, 3.0, 4.0, 5.0, 6.0], 3, 2, 3, 2);
        assert_eq!(same, [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]);
    }
}
