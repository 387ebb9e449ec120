//! The AugMix image ops with Pillow's exact semantics (Pillow 13.0.0, the version in tools/requirements.txt).
//!
//! Each function is the Pillow call that google-research/augmix `augmentations.py` makes, re-derived from
//! Pillow's sources so that the integer and floating-point steps happen in the same order and precision:
//!
//! * LUT ops (`PIL/ImageOps.py`): [`equalize`], [`autocontrast`], [`posterize`], [`solarize`]. Per channel
//!   look-up tables built from the histogram exactly as the Python code builds them; `Image.point` clamps LUT
//!   entries to 0..=255.
//! * Geometry (`libImaging/Geometry.c`): [`affine`] is `Image.transform(size, AFFINE, a, BILINEAR)`, i.e.
//!   `ImagingGenericTransform` with `affine_transform` (output pixel centres `x + 0.5` mapped through `a`) and
//!   `bilinear_filter32RGB` (double precision, edge-clamped neighbours, truncation to u8, black outside the
//!   source). [`rotate`] is `Image.rotate(deg, BILINEAR)`: the same transform with the matrix that
//!   `Image.rotate` builds (`angle % 360`, `round(cos, 15)`, centre `(w / 2, h / 2)`), and its fast paths.
//! * [`sharpness`] is `ImageEnhance.Sharpness(img).enhance(f)`: `Image.blend(img.filter(SMOOTH), img, f)`,
//!   with `ImagingFilter3x3` (`libImaging/Filter.c`: float32 kernel `k / 13`, `+ 0.5` then truncation, border
//!   rows and columns copied unfiltered) and `ImagingBlend` (`libImaging/Blend.c`: float32 alpha, truncation,
//!   clamping only when extrapolating).
//!
//! Images are `image::RgbImage`: H x W pixels, 3 channels, row-major HWC u8.

use image::{Rgb, RgbImage};

/// `ImageFilter.SMOOTH.filterargs`: 3x3 kernel (1 1 1 / 1 5 1 / 1 1 1) with divisor 13 (PIL/ImageFilter.py).
const SMOOTH_KERNEL: [f32; 9] = [1.0, 1.0, 1.0, 1.0, 5.0, 1.0, 1.0, 1.0, 1.0];
const SMOOTH_DIVISOR: f32 = 13.0;

use crate::data::preprocess::equalize::apply_luts;

/// The same table for every channel.
fn apply_lut(img: &RgbImage, lut: &[u8; 256]) -> RgbImage {
    apply_luts(img, &[*lut; 3])
}

/// Per-channel histograms (`Image.histogram()`, 3 x 256 counts).
fn histograms(img: &RgbImage) -> [[u64; 256]; 3] {
    let mut h = [[0u64; 256]; 3];
    for p in img.pixels() {
        for c in 0..3 {
            h[c][p.0[c] as usize] += 1;
        }
    }
    h
}

fn identity_lut() -> [u8; 256] {
    std::array::from_fn(|i| i as u8)
}

/// `ImageOps.equalize(img)`: the Pillow equaliser shared with the test-time pipeline.
pub fn equalize(img: &RgbImage) -> RgbImage {
    crate::data::preprocess::equalize::pil_equalize(img)
}

/// One channel of `ImageOps.autocontrast` (cutoff 0, no ignore): stretch [lo, hi] linearly onto [0, 255].
fn autocontrast_lut(h: &[u64; 256]) -> [u8; 256] {
    let lo = h.iter().position(|&c| c != 0).unwrap_or(255);
    let hi = h.iter().rposition(|&c| c != 0).unwrap_or(0);
    if hi <= lo {
        return identity_lut();
    }
    let scale = 255.0 / (hi - lo) as f64;
    let offset = -(lo as f64) * scale;
    std::array::from_fn(|ix| ((ix as f64 * scale + offset) as i64).clamp(0, 255) as u8)
}

/// `ImageOps.autocontrast(img)`.
pub fn autocontrast(img: &RgbImage) -> RgbImage {
    let h = histograms(img);
    apply_luts(
        img,
        &[
            autocontrast_lut(&h[0]),
            autocontrast_lut(&h[1]),
            autocontrast_lut(&h[2]),
        ],
    )
}

/// `ImageOps.posterize(img, bits)`: keep the top `bits` bits of every channel.
pub fn posterize(img: &RgbImage, bits: u32) -> RgbImage {
    assert!(
        (1..=8).contains(&bits),
        "posterize: bits {bits} must be in 1..=8 (Pillow raises ValueError)"
    );
    let mask = !((1u32 << (8 - bits)) - 1) as u8;
    apply_lut(img, &std::array::from_fn(|i| i as u8 & mask))
}

/// `ImageOps.solarize(img, threshold)`: invert every value `>= threshold`.
pub fn solarize(img: &RgbImage, threshold: i32) -> RgbImage {
    apply_lut(
        img,
        &std::array::from_fn(|i| {
            if (i as i32) < threshold {
                i as u8
            } else {
                255 - i as u8
            }
        }),
    )
}

/// `bilinear_filter32RGB`: the pixel at source position (xin, yin), or None outside the source image.
fn bilinear(img: &RgbImage, xin: f64, yin: f64) -> Option<[u8; 3]> {
    let (w, h) = (img.width() as i64, img.height() as i64);
    if xin < 0.0 || xin >= w as f64 || yin < 0.0 || yin >= h as f64 {
        return None;
    }
    let (xs, ys) = (xin - 0.5, yin - 0.5);
    let (x, y) = (xs.floor() as i64, ys.floor() as i64);
    let (dx, dy) = (xs - x as f64, ys - y as f64);
    let (x0, x1) = (x.clamp(0, w - 1) as u32, (x + 1).clamp(0, w - 1) as u32);
    let row0 = y.clamp(0, h - 1) as u32;
    let row1 = (y + 1 < h).then_some((y + 1) as u32); // y + 1 >= 0 always: y >= -1
    let lerp = |a: u8, b: u8, d: f64| a as f64 + (b as i32 - a as i32) as f64 * d;
    Some(std::array::from_fn(|c| {
        let v1 = lerp(
            img.get_pixel(x0, row0).0[c],
            img.get_pixel(x1, row0).0[c],
            dx,
        );
        let v2 = match row1 {
            Some(r) => lerp(img.get_pixel(x0, r).0[c], img.get_pixel(x1, r).0[c], dx),
            None => v1,
        };
        (v1 + (v2 - v1) * dy) as u8
    }))
}

/// `img.transform(img.size, Image.AFFINE, a, resample=Image.BILINEAR)`: output pixel (x, y) samples the source
/// at `(a0 X + a1 Y + a2, a3 X + a4 Y + a5)` with `X = x + 0.5`, `Y = y + 0.5`; black where that falls outside.
pub fn affine(img: &RgbImage, a: [f64; 6]) -> RgbImage {
    let mut out = RgbImage::new(img.width(), img.height());
    for (x, y, p) in out.enumerate_pixels_mut() {
        let (xin, yin) = (x as f64 + 0.5, y as f64 + 0.5);
        let xx = a[0] * xin + a[1] * yin + a[2];
        let yy = a[3] * xin + a[4] * yin + a[5];
        if let Some(v) = bilinear(img, xx, yy) {
            *p = Rgb(v);
        }
    }
    out
}

/// Python's `round(x, 15)` (correctly rounded to 15 decimals, then parsed back).
fn round15(x: f64) -> f64 {
    format!("{x:.15}").parse().expect("a formatted f64 parses")
}

/// The inverse (output to source) matrix that `Image.rotate(angle)` builds for rotation about the centre.
fn rotate_matrix(angle_mod_360: f64, w: u32, h: u32) -> [f64; 6] {
    let rad = -angle_mod_360.to_radians();
    let (cos, sin) = (round15(rad.cos()), round15(rad.sin()));
    let mut m = [cos, sin, 0.0, round15(-rad.sin()), cos, 0.0];
    let (cx, cy) = (w as f64 / 2.0, h as f64 / 2.0);
    m[2] = m[0] * -cx + m[1] * -cy + m[2] + cx;
    m[5] = m[3] * -cx + m[4] * -cy + m[5] + cy;
    m
}

/// `img.rotate(degrees, resample=Image.BILINEAR)`: counter-clockwise about the centre, same size, black fill.
pub fn rotate(img: &RgbImage, degrees: f64) -> RgbImage {
    let angle = degrees.rem_euclid(360.0); // Python's float `%`: the sign of the divisor
    let square = img.width() == img.height();
    if angle == 0.0 {
        return img.clone();
    } else if angle == 180.0 {
        return image::imageops::rotate180(img);
    } else if angle == 90.0 && square {
        return image::imageops::rotate270(img); // PIL ROTATE_90 is counter-clockwise
    } else if angle == 270.0 && square {
        return image::imageops::rotate90(img);
    }
    affine(img, rotate_matrix(angle, img.width(), img.height()))
}

/// augmentations.py `shear_x`: AFFINE (1, level, 0, 0, 1, 0).
pub fn shear_x(img: &RgbImage, level: f64) -> RgbImage {
    affine(img, [1.0, level, 0.0, 0.0, 1.0, 0.0])
}

/// augmentations.py `shear_y`: AFFINE (1, 0, 0, level, 1, 0).
pub fn shear_y(img: &RgbImage, level: f64) -> RgbImage {
    affine(img, [1.0, 0.0, 0.0, level, 1.0, 0.0])
}

/// augmentations.py `translate_x`: AFFINE (1, 0, pixels, 0, 1, 0); the content moves left for pixels > 0.
pub fn translate_x(img: &RgbImage, pixels: i32) -> RgbImage {
    affine(img, [1.0, 0.0, pixels as f64, 0.0, 1.0, 0.0])
}

/// augmentations.py `translate_y`: AFFINE (1, 0, 0, 0, 1, pixels); the content moves up for pixels > 0.
pub fn translate_y(img: &RgbImage, pixels: i32) -> RgbImage {
    affine(img, [1.0, 0.0, 0.0, 0.0, 1.0, pixels as f64])
}

/// `ImagingFilter3x3` for 8-bit RGB; the first and last rows and columns are copied unfiltered.
fn filter3x3(img: &RgbImage, kernel: &[f32; 9]) -> RgbImage {
    let (w, h) = (img.width(), img.height());
    let mut out = img.clone();
    if w < 3 || h < 3 {
        return out; // ImagingFilter returns a copy when the image is smaller than the kernel
    }
    let px = |x: u32, y: u32, c: usize| img.get_pixel(x, y).0[c] as f32;
    // KERNEL1x3: (left * k0 + centre * k1) + right * k2, all float32.
    let row = |y: u32, x: u32, c: usize, k: &[f32]| {
        px(x - 1, y, c) * k[0] + px(x, y, c) * k[1] + px(x + 1, y, c) * k[2]
    };
    for y in 1..h - 1 {
        for x in 1..w - 1 {
            let v: [u8; 3] = std::array::from_fn(|c| {
                let mut ss = 0.5f32; // "Add one time for rounding"
                ss += row(y + 1, x, c, &kernel[0..3]);
                ss += row(y, x, c, &kernel[3..6]);
                ss += row(y - 1, x, c, &kernel[6..9]);
                ss.clamp(0.0, 255.0) as u8 // clip8: truncation
            });
            out.put_pixel(x, y, Rgb(v));
        }
    }
    out
}

/// `img.filter(ImageFilter.SMOOTH)`.
pub fn smooth(img: &RgbImage) -> RgbImage {
    let kernel = SMOOTH_KERNEL.map(|k| k / SMOOTH_DIVISOR); // _imaging.c _filter divides in float32
    filter3x3(img, &kernel)
}

/// `Image.blend(a, b, alpha)`: `a + alpha (b - a)` in float32, truncated; clamped only outside [0, 1].
pub fn blend(a: &RgbImage, b: &RgbImage, alpha: f32) -> RgbImage {
    assert_eq!(a.dimensions(), b.dimensions(), "blend: image sizes differ");
    if alpha == 0.0 {
        return a.clone();
    } else if alpha == 1.0 {
        return b.clone();
    }
    let interpolate = (0.0..=1.0).contains(&alpha);
    let mut out = a.clone();
    for (o, &q) in out.iter_mut().zip(b.iter()) {
        let v = *o as f32 + alpha * (q as i32 - *o as i32) as f32;
        *o = if interpolate {
            v as u8
        } else {
            v.clamp(0.0, 255.0) as u8
        };
    }
    out
}

/// `ImageEnhance.Sharpness(img).enhance(factor)`: 0 gives SMOOTH, 1 the image, > 1 sharpens.
pub fn sharpness(img: &RgbImage, factor: f64) -> RgbImage {
    blend(&smooth(img), img, factor as f32)
}
