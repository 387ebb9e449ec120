//! Weather and lighting: brightness, contrast, fog and snow from imagecorruptions 1.1.2
//! `corruptions.py` (functions of the same names, with `plasma_fractal` for fog), and dark from
//! RoboDepth `corruptions/utils.py` (`low_light` = `imadjust` + `poisson_gaussian_noise`).
//! Frost lives in [`super::frost`].
//!
//! Shapes: images H x W x 3 (HWC); the fog and snow layers are H x W (x 1).

use super::filters::{clipped_zoom, motion_blur};
use super::rng::Rng;
use super::Img;
use image::RgbImage;

/// imagecorruptions `brightness`: value added to HSV V.
pub const BRIGHTNESS: [f64; 5] = [0.1, 0.2, 0.3, 0.4, 0.5];
/// imagecorruptions `contrast`: factor on the distance to the channel mean.
pub const CONTRAST: [f64; 5] = [0.4, 0.3, 0.2, 0.1, 0.05];
/// imagecorruptions `fog`: (strength, wibble decay).
pub const FOG: [(f64, f64); 5] = [(1.5, 2.0), (2.0, 2.0), (2.5, 1.7), (2.5, 1.5), (3.0, 1.4)];
/// imagecorruptions `snow`: (loc, scale, zoom, threshold, blur radius, blur sigma, image weight).
pub const SNOW: [(f64, f64, f64, f64, usize, f64, f64); 5] = [
    (0.1, 0.3, 3.0, 0.5, 10, 4.0, 0.8),
    (0.2, 0.3, 2.0, 0.5, 12, 4.0, 0.7),
    (0.55, 0.3, 4.0, 0.9, 12, 8.0, 0.7),
    (0.55, 0.3, 4.5, 0.85, 12, 8.0, 0.65),
    (0.55, 0.3, 2.5, 0.85, 12, 12.0, 0.55),
];
/// RoboDepth `low_light`: the output range top of `imadjust`.
pub const DARK: [f64; 5] = [0.60, 0.50, 0.40, 0.30, 0.20];
/// RoboDepth `poisson_gaussian_noise`: photon count scale, 10 x imagecorruptions' shot noise.
pub const DARK_POISSON: [f64; 5] = [600.0, 250.0, 120.0, 50.0, 30.0];
/// RoboDepth `poisson_gaussian_noise`: Gaussian sigma, 0.1 x imagecorruptions' gaussian noise.
pub const DARK_GAUSS: [f64; 5] = [0.008, 0.012, 0.018, 0.026, 0.038];

/// skimage `rgb2hsv` of one pixel (ties: blue over green over red, as skimage assigns them).
fn rgb2hsv([r, g, b]: [f64; 3]) -> [f64; 3] {
    let v = r.max(g).max(b);
    let delta = v - r.min(g).min(b);
    let s = if delta == 0.0 { 0.0 } else { delta / v };
    let mut h = 0.0;
    if r == v {
        h = (g - b) / delta;
    }
    if g == v {
        h = 2.0 + (b - r) / delta;
    }
    if b == v {
        h = 4.0 + (r - g) / delta;
    }
    let h = if delta == 0.0 {
        0.0
    } else {
        (h / 6.0).rem_euclid(1.0)
    };
    [h, s, v]
}

/// skimage `hsv2rgb` of one pixel.
fn hsv2rgb([h, s, v]: [f64; 3]) -> [f64; 3] {
    let hi = (h * 6.0).floor();
    let f = h * 6.0 - hi;
    let p = v * (1.0 - s);
    let q = v * (1.0 - f * s);
    let t = v * (1.0 - (1.0 - f) * s);
    match (hi as i64).rem_euclid(6) {
        0 => [v, t, p],
        1 => [q, v, p],
        2 => [p, v, t],
        3 => [p, q, v],
        4 => [t, p, v],
        _ => [v, p, q],
    }
}

/// imagecorruptions `brightness`: V += c in HSV, clipped.
pub fn brightness(img: &RgbImage, s: usize) -> RgbImage {
    let mut x = Img::from_rgb(img, 255.0);
    for px in x.v.chunks_exact_mut(3) {
        let [h, sat, v] = rgb2hsv([px[0], px[1], px[2]]);
        px.copy_from_slice(&hsv2rgb([h, sat, (v + BRIGHTNESS[s]).clamp(0.0, 1.0)]));
    }
    x.to_rgb(255.0, 1.0)
}

/// imagecorruptions `contrast`: pull every channel towards its mean over the image.
pub fn contrast(img: &RgbImage, s: usize) -> RgbImage {
    let x = Img::from_rgb(img, 255.0);
    let n = (x.h * x.w) as f64;
    let mut means = [0.0; 3];
    for px in x.v.chunks_exact(3) {
        (0..3).for_each(|ch| means[ch] += px[ch]);
    }
    means.iter_mut().for_each(|m| *m /= n);
    let c = CONTRAST[s];
    let mut y = x;
    for px in y.v.chunks_exact_mut(3) {
        (0..3).for_each(|ch| px[ch] = (px[ch] - means[ch]) * c + means[ch]);
    }
    y.to_rgb(255.0, 1.0)
}

/// RoboDepth `low_light`: `imadjust(x, min, max, 0, c, gamma=2)`, then Poisson noise of
/// `DARK_POISSON` photons and Gaussian noise of `DARK_GAUSS`. A flat image (max = min, where the
/// reference divides by zero) maps to black before the noise.
pub fn dark(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let x = Img::from_rgb(img, 255.0);
    let lo = x.v.iter().cloned().fold(f64::INFINITY, f64::min);
    let hi = x.v.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    let scaled = x.map(|v| {
        let u = if hi > lo { (v - lo) / (hi - lo) } else { 0.0 };
        u * u * DARK[s] * 255.0
    });
    let cp = DARK_POISSON[s];
    let shot = scaled.map(|v| (rng.poisson(v / 255.0 * cp) as f64 / cp).clamp(0.0, 1.0) * 255.0);
    let noisy = shot.map(|v| v / 255.0 + rng.normal(0.0, DARK_GAUSS[s]));
    noisy.to_rgb(255.0, 1.0)
}

/// imagecorruptions `plasma_fractal`: diamond-square heightmap of side `n` (a power of two) in
/// [0, 1], drawing `uniform(-wibble, wibble)` per filled grid in the reference's order.
pub fn plasma_fractal(n: usize, decay: f64, rng: &mut Rng) -> Vec<f64> {
    let mut m = vec![0.0; n * n];
    let (mut step, mut wibble) = (n, 100.0);
    while step >= 2 {
        let (g, half) = (n / step, step / 2);
        let at = |m: &[f64], i: usize, j: usize, off_i: usize, off_j: usize| {
            m[(off_i + (i % g) * step) * n + off_j + (j % g) * step]
        };
        let noise = |rng: &mut Rng, sum: f64| sum / 4.0 + wibble * rng.uniform(-wibble, wibble);
        // Squares: centre = mean of the four corners.
        for i in 0..g {
            for j in 0..g {
                let a = |ii, jj| at(&m, ii, jj, 0, 0);
                let col = a(i, j) + a(i + 1, j);
                let col_right = a(i, j + 1) + a(i + 1, j + 1);
                m[(half + i * step) * n + half + j * step] = noise(rng, col + col_right);
            }
        }
        // Diamonds: top edges from left/right centres and corners, then left edges.
        let centre = |m: &[f64], i: usize, j: usize| at(m, i, j, half, half);
        for i in 0..g {
            for j in 0..g {
                let sum = (centre(&m, i, j) + centre(&m, i + g - 1, j))
                    + (at(&m, i, j, 0, 0) + at(&m, i, j + 1, 0, 0));
                m[i * step * n + half + j * step] = noise(rng, sum);
            }
        }
        for i in 0..g {
            for j in 0..g {
                let sum = (centre(&m, i, j) + centre(&m, i, j + g - 1))
                    + (at(&m, i, j, 0, 0) + at(&m, i + 1, j, 0, 0));
                m[(half + i * step) * n + j * step] = noise(rng, sum);
            }
        }
        step /= 2;
        wibble /= decay;
    }
    let lo = m.iter().cloned().fold(f64::INFINITY, f64::min);
    m.iter_mut().for_each(|v| *v -= lo);
    let hi = m.iter().cloned().fold(f64::NEG_INFINITY, f64::max);
    m.iter().map(|v| v / hi).collect()
}

/// imagecorruptions `fog`: add a plasma fractal, renormalise by the image maximum.
pub fn fog(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let (c0, decay) = FOG[s];
    let mut x = Img::from_rgb(img, 255.0);
    let max_val = x.v.iter().cloned().fold(0.0, f64::max);
    let n = x.h.max(x.w).max(3).next_power_of_two();
    let plasma = plasma_fractal(n, decay, rng);
    for y in 0..x.h {
        for xx in 0..x.w {
            for ch in 0..3 {
                let v = x.get(y, xx, ch) + c0 * plasma[y * n + xx];
                x.set(y, xx, ch, v * max_val / (max_val + c0));
            }
        }
    }
    x.to_rgb(255.0, 1.0)
}

/// The snow flake layer of imagecorruptions `snow`: Gaussian field, zoomed, thresholded, motion
/// blurred along `uniform(-135, -45)` degrees, rounded to 8 bits, cropped to H x W.
fn snow_layer(h: usize, w: usize, s: usize, rng: &mut Rng) -> Img {
    let (loc, scale, zoom, thresh, radius, sigma, _) = SNOW[s];
    let mut field = Img::zeros(h, w, 1);
    field.v.iter_mut().for_each(|v| *v = rng.normal(loc, scale));
    let layer =
        clipped_zoom(&field, zoom).map(|v| if v < thresh { 0.0 } else { v.clamp(0.0, 1.0) });
    let angle = rng.uniform(-135.0, -45.0);
    let blurred = motion_blur(&layer, radius, sigma, angle);
    blurred
        .map(|v| (v * 255.0).round_ties_even().clamp(0.0, 255.0) / 255.0)
        .crop(0, 0, h, w)
}

/// imagecorruptions `snow`: whiten towards 1.5 gray + 0.5, add the flake layer and its 180 degree
/// rotation. The whitening runs in float32 as in the reference.
pub fn snow(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    // NumPy casts the Python floats c and 1 - c to float32 against the float32 image.
    let (keep, rest) = (SNOW[s].6 as f32, (1.0 - SNOW[s].6) as f32);
    let (h, w) = (img.height() as usize, img.width() as usize);
    let flakes = snow_layer(h, w, s, rng);
    let mut out = Img::zeros(h, w, 3);
    for (i, px) in img.as_raw().chunks_exact(3).enumerate() {
        let x = [0, 1, 2].map(|ch| px[ch] as f32 / 255.0);
        let gray = x[0] * 0.299 + x[1] * 0.587 + x[2] * 0.114;
        let flake = flakes.v[i] + flakes.v[h * w - 1 - i];
        for ch in 0..3 {
            let white = keep * x[ch] + rest * x[ch].max(gray * 1.5 + 0.5);
            out.v[i * 3 + ch] = white as f64 + flake;
        }
    }
    out.to_rgb(255.0, 1.0)
}
