//! Digital: pixelate and jpeg_compression from imagecorruptions 1.1.2 `corruptions.py`,
//! color_quant from RoboDepth `corruptions/utils.py` (`PIL.ImageOps.posterize`).
//!
//! pixelate reproduces Pillow's `Image.resize` exactly: BOX with its 8-bit fixed-point
//! coefficients (`libImaging/Resample.c`, PRECISION_BITS 22, horizontal pass then vertical) and
//! NEAREST through `ImagingScaleAffine` (`libImaging/Geometry.c`, accumulated source position).
//! jpeg_compression reproduces libjpeg's lossy steps in the pixel domain ([`super::jpeg`]).
//!
//! Shapes: H x W x 3 (HWC) bytes.

use image::RgbImage;

/// RoboDepth `color_quant`: bits kept by posterize, `5 - severity + 1`.
pub const COLOR_QUANT_BITS: [u8; 5] = [5, 4, 3, 2, 1];
/// imagecorruptions `pixelate`: downscale factor.
pub const PIXELATE: [f64; 5] = [0.6, 0.5, 0.4, 0.3, 0.25];
/// imagecorruptions `jpeg_compression`: JPEG quality.
pub const JPEG_QUALITY: [u8; 5] = [25, 18, 15, 10, 7];

/// Pillow's `Resample.c` fixed-point precision for 8-bit images.
const PRECISION_BITS: u32 = 32 - 8 - 2;

/// RoboDepth `color_quant`: `ImageOps.posterize`, keeping the top bits of every value.
pub fn color_quant(img: &RgbImage, s: usize) -> RgbImage {
    let mask = !((1u16 << (8 - COLOR_QUANT_BITS[s])) - 1) as u8;
    let mut out = img.clone();
    out.iter_mut().for_each(|v| *v &= mask);
    out
}

/// Pillow `precompute_coeffs` for the BOX filter (support 0.5) and `normalize_coeffs_8bpc`:
/// per output index, the first source index and the fixed-point weights.
fn box_coeffs(n_in: usize, n_out: usize) -> Vec<(usize, Vec<i64>)> {
    let scale = n_in as f64 / n_out as f64;
    let filterscale = scale.max(1.0);
    let support = 0.5 * filterscale;
    (0..n_out)
        .map(|xx| {
            let center = (xx as f64 + 0.5) * scale;
            let ss = 1.0 / filterscale;
            let xmin = ((center - support + 0.5) as i64).max(0) as usize;
            let xmax = ((center + support + 0.5) as i64).min(n_in as i64) as usize;
            let w: Vec<f64> = (xmin..xmax)
                .map(|x| {
                    let t = (x as f64 - center + 0.5) * ss;
                    if t > -0.5 && t <= 0.5 {
                        1.0
                    } else {
                        0.0
                    }
                })
                .collect();
            let ww: f64 = w.iter().sum();
            let fixed = w.iter().map(|&k| {
                let k = if ww != 0.0 { k / ww } else { k };
                (0.5 + k * (1u64 << PRECISION_BITS) as f64) as i64
            });
            (xmin, fixed.collect())
        })
        .collect()
}

/// Pillow `clip8`.
fn clip8(v: i64) -> u8 {
    (v >> PRECISION_BITS).clamp(0, 255) as u8
}

/// Pillow `Image.resize((w, h), Image.BOX)` of 8-bit RGB.
pub fn resize_box(img: &RgbImage, out_w: u32, out_h: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    let horiz = box_coeffs(w as usize, out_w as usize);
    let mut tmp = RgbImage::new(out_w, h);
    for y in 0..h {
        for (xx, (xmin, k)) in horiz.iter().enumerate() {
            for ch in 0..3 {
                let acc = k
                    .iter()
                    .enumerate()
                    .fold(1i64 << (PRECISION_BITS - 1), |a, (i, &kk)| {
                        a + img.get_pixel((xmin + i) as u32, y)[ch] as i64 * kk
                    });
                tmp.get_pixel_mut(xx as u32, y)[ch] = clip8(acc);
            }
        }
    }
    let vert = box_coeffs(h as usize, out_h as usize);
    let mut out = RgbImage::new(out_w, out_h);
    for (yy, (ymin, k)) in vert.iter().enumerate() {
        for x in 0..out_w {
            for ch in 0..3 {
                let acc = k
                    .iter()
                    .enumerate()
                    .fold(1i64 << (PRECISION_BITS - 1), |a, (i, &kk)| {
                        a + tmp.get_pixel(x, (ymin + i) as u32)[ch] as i64 * kk
                    });
                out.get_pixel_mut(x, yy as u32)[ch] = clip8(acc);
            }
        }
    }
    out
}

/// Source indices of Pillow's NEAREST resize along one axis (`ImagingScaleAffine`).
fn nearest_taps(n_in: u32, n_out: u32) -> Vec<u32> {
    let a = n_in as f64 / n_out as f64;
    let mut pos = a * 0.5;
    (0..n_out)
        .map(|_| {
            let i = (pos as u32).min(n_in - 1);
            pos += a;
            i
        })
        .collect()
}

/// Pillow `Image.resize((w, h), Image.NEAREST)`.
pub fn resize_nearest(img: &RgbImage, out_w: u32, out_h: u32) -> RgbImage {
    let (w, h) = img.dimensions();
    let (tx, ty) = (nearest_taps(w, out_w), nearest_taps(h, out_h));
    RgbImage::from_fn(out_w, out_h, |x, y| {
        *img.get_pixel(tx[x as usize], ty[y as usize])
    })
}

/// imagecorruptions `pixelate`: BOX down to `int(side * c)`, NEAREST back up.
pub fn pixelate(img: &RgbImage, s: usize) -> RgbImage {
    let (w, h) = img.dimensions();
    let c = PIXELATE[s];
    let small = resize_box(img, (w as f64 * c) as u32, (h as f64 * c) as u32);
    resize_nearest(&small, w, h)
}

/// imagecorruptions `jpeg_compression`: libjpeg's lossy steps at the reference quality
/// ([`super::jpeg::round_trip`]).
pub fn jpeg_compression(img: &RgbImage, s: usize) -> RgbImage {
    super::jpeg::round_trip(img, JPEG_QUALITY[s])
}
