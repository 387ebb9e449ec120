//! Sensor and movement: defocus_blur, glass_blur, motion_blur, zoom_blur and elastic_transform
//! from imagecorruptions 1.1.2 `corruptions.py` (with its helpers `disk`, `clipped_zoom`,
//! `_motion_blur`; elastic_transform is its mod of erniejunior's gist).
//!
//! Shapes: images H x W x 3 (HWC); the defocus kernel and the elastic displacement fields are
//! single planes.

use super::filters::{
    clipped_zoom, cv_gaussian_blur, filter2d, gaussian, motion_blur as shift_blur, sample_reflect,
    Border,
};
use super::rng::Rng;
use super::Img;
use image::RgbImage;

/// imagecorruptions `defocus_blur`: (disk radius, alias blur sigma).
pub const DEFOCUS: [(i64, f64); 5] = [(3, 0.1), (4, 0.5), (6, 0.5), (8, 0.5), (10, 0.5)];
/// imagecorruptions `glass_blur`: (sigma, max delta, iterations).
pub const GLASS: [(f64, i64, usize); 5] = [
    (0.7, 1, 2),
    (0.9, 2, 1),
    (1.0, 2, 3),
    (1.1, 3, 2),
    (1.5, 4, 2),
];
/// imagecorruptions `motion_blur`: (radius, sigma).
pub const MOTION: [(usize, f64); 5] = [(10, 3.0), (15, 5.0), (15, 8.0), (15, 12.0), (20, 15.0)];
/// imagecorruptions `zoom_blur`: `np.arange(1, stop, step)` zoom factors.
pub const ZOOM: [(f64, f64); 5] = [
    (1.11, 0.01),
    (1.16, 0.01),
    (1.21, 0.02),
    (1.26, 0.02),
    (1.31, 0.03),
];
/// imagecorruptions `elastic_transform`: displacement gain 250 x [.05, .065, .085, .1, .12].
pub const ELASTIC_ALPHA: [f64; 5] = [
    250.0 * 0.05,
    250.0 * 0.065,
    250.0 * 0.085,
    250.0 * 0.1,
    250.0 * 0.12,
];

/// imagecorruptions `disk`: a float32 aliased disk on a 17 x 17 grid (wider above radius 8),
/// normalised, then OpenCV-Gaussian-blurred (3 x 3, or 5 x 5 above radius 8) to antialias it.
pub fn disk(radius: i64, alias_blur: f64) -> Img {
    let (half, ksize) = if radius <= 8 { (8, 3) } else { (radius, 5) };
    let n = (2 * half + 1) as usize;
    let inside: Vec<bool> = (0..n * n)
        .map(|i| {
            let (y, x) = ((i / n) as i64 - half, (i % n) as i64 - half);
            x * x + y * y <= radius * radius
        })
        .collect();
    let count = inside.iter().filter(|&&b| b).count() as f32;
    let v = inside
        .iter()
        .map(|&b| if b { (1.0f32 / count) as f64 } else { 0.0 })
        .collect();
    cv_gaussian_blur(
        &Img {
            h: n,
            w: n,
            c: 1,
            v,
        },
        ksize,
        alias_blur,
    )
}

/// imagecorruptions `defocus_blur`: each channel correlated with the antialiased disk.
pub fn defocus_blur(img: &RgbImage, s: usize) -> RgbImage {
    let (radius, alias) = DEFOCUS[s];
    filter2d(&Img::from_rgb(img, 255.0), &disk(radius, alias)).to_rgb(255.0, 1.0)
}

/// imagecorruptions `glass_blur`: blur, locally scramble, blur again. The reference's "swap"
/// `x[h, w], x[h', w'] = x[h', w'], x[h, w]` acts on NumPy views and so only copies
/// `x[h', w']` into `x[h, w]`; reproduced as such.
pub fn glass_blur(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let (sigma, d, iterations) = GLASS[s];
    let first = gaussian(
        &Img::from_rgb(img, 255.0),
        sigma,
        sigma,
        Border::Nearest,
        4.0,
    );
    let mut x = first.map(|v| (v * 255.0).clamp(0.0, 255.0) as u8 as f64);
    let (h, w) = (x.h as i64, x.w as i64);
    for _ in 0..iterations {
        for yy in (d + 1..=h - d).rev() {
            for xx in (d + 1..=w - d).rev() {
                let dx = rng.randint(-d, d);
                let dy = rng.randint(-d, d);
                for ch in 0..3 {
                    let v = x.get((yy + dy) as usize, (xx + dx) as usize, ch);
                    x.set(yy as usize, xx as usize, ch, v);
                }
            }
        }
    }
    gaussian(&x.map(|v| v / 255.0), sigma, sigma, Border::Nearest, 4.0).to_rgb(255.0, 1.0)
}

/// imagecorruptions `motion_blur`: `_motion_blur` along `uniform(-45, 45)` degrees.
pub fn motion_blur(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let angle = rng.uniform(-45.0, 45.0);
    motion_blur_at(img, s, angle)
}

/// [`motion_blur`] at a given angle in degrees (the deterministic part, for tests and reuse).
pub fn motion_blur_at(img: &RgbImage, s: usize, angle: f64) -> RgbImage {
    let (radius, sigma) = MOTION[s];
    shift_blur(&Img::from_rgb(img, 1.0), radius, sigma, angle).to_rgb(1.0, 255.0)
}

/// `np.arange(start, stop, step)` for floats: ceil((stop - start) / step) values
/// start + i * ((start + step) - start), as NumPy's fill computes them.
pub fn arange(start: f64, stop: f64, step: f64) -> Vec<f64> {
    let n = ((stop - start) / step).ceil().max(0.0) as usize;
    let delta = (start + step) - start;
    (0..n)
        .map(|i| {
            if i == 0 {
                start
            } else {
                start + i as f64 * delta
            }
        })
        .collect()
}

/// imagecorruptions `zoom_blur`: the mean of the image and its centre zooms, in float32.
pub fn zoom_blur(img: &RgbImage, s: usize) -> RgbImage {
    let x = Img::from_rgb(img, 255.0).map(|v| v as f32 as f64);
    let factors = arange(1.0, ZOOM[s].0, ZOOM[s].1);
    let mut out = vec![0.0f32; x.v.len()];
    for &z in &factors {
        let layer = clipped_zoom(&x, z).crop(0, 0, x.h, x.w);
        out.iter_mut()
            .zip(&layer.v)
            .for_each(|(o, l)| *o += *l as f32);
    }
    let n = (factors.len() + 1) as f32;
    let bytes =
        x.v.iter()
            .zip(&out)
            .map(|(&xv, &o)| ((xv as f32 + o) / n).clamp(0.0, 1.0) * 255.0)
            .map(|v| v as u8)
            .collect();
    RgbImage::from_raw(img.width(), img.height(), bytes).expect("H x W x 3 buffer")
}

/// One elastic displacement field: `gaussian(uniform(-m, m, (H, W)), (0.01 H, 0.01 W),
/// mode='reflect', truncate=3) * alpha`, cast to float32.
fn displacement(h: usize, w: usize, alpha: f64, rng: &mut Rng) -> Vec<f64> {
    let m = h as f64 * 0.005;
    let mut field = Img::zeros(h, w, 1);
    field.v.iter_mut().for_each(|v| *v = rng.uniform(-m, m));
    let smooth = gaussian(
        &field,
        h as f64 * 0.01,
        w as f64 * 0.01,
        Border::Reflect,
        3.0,
    );
    smooth.v.iter().map(|v| (v * alpha) as f32 as f64).collect()
}

/// imagecorruptions `elastic_transform`: resample at (y + dy, x + dx), bilinear, reflected
/// borders (scipy `map_coordinates(order=1, mode='reflect')`), float32 like the reference.
pub fn elastic_transform(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    // `np.array(image, dtype=np.float32) / 255.` divides in float32.
    let x = Img::from_rgb(img, 1.0).map(|v| (v as f32 / 255.0) as f64);
    let (h, w) = (x.h, x.w);
    let dx = displacement(h, w, ELASTIC_ALPHA[s], rng);
    let dy = displacement(h, w, ELASTIC_ALPHA[s], rng);
    let mut bytes = Vec::with_capacity(h * w * 3);
    for i in 0..h * w {
        let (yy, xx) = ((i / w) as f64 + dy[i], (i % w) as f64 + dx[i]);
        for ch in 0..3 {
            let v = sample_reflect(&x, yy, xx, ch) as f32;
            bytes.push((v.clamp(0.0, 1.0) * 255.0) as u8);
        }
    }
    RgbImage::from_raw(w as u32, h as u32, bytes).expect("H x W x 3 buffer")
}
