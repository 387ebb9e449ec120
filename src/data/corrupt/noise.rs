//! Data noise: gaussian_noise, shot_noise and impulse_noise from imagecorruptions 1.1.2
//! `corruptions.py`, iso_noise from RoboDepth `corruptions/utils.py`.
//!
//! impulse_noise calls skimage `random_noise(mode='s&p')`, which since skimage 0.19 draws from
//! its own unseeded PCG64 generator; we apply skimage's rule (`random <= amount` flips a value,
//! then `random <= 0.5` makes it salt, else pepper, per value) with draws from our stream, so
//! its statistics match the peer but not its pixels.
//!
//! Shapes: H x W x 3 (HWC); every value draws independently, in C order.

use super::rng::Rng;
use super::Img;
use image::RgbImage;

/// imagecorruptions `gaussian_noise`: sigma in [0, 1] units.
pub const GAUSSIAN: [f64; 5] = [0.08, 0.12, 0.18, 0.26, 0.38];
/// imagecorruptions `shot_noise`: photons at full scale.
pub const SHOT: [f64; 5] = [60.0, 25.0, 12.0, 5.0, 3.0];
/// imagecorruptions `impulse_noise`: fraction of values replaced.
pub const IMPULSE: [f64; 5] = [0.03, 0.06, 0.09, 0.17, 0.27];
/// RoboDepth `iso_noise`: photons at full scale, the same for every severity.
pub const ISO_POISSON: f64 = 25.0;
/// RoboDepth `iso_noise`: Gaussian sigma, 0.7 x imagecorruptions' gaussian noise.
pub const ISO_GAUSS: [f64; 5] = [0.7 * 0.08, 0.7 * 0.12, 0.7 * 0.18, 0.7 * 0.26, 0.7 * 0.38];

/// imagecorruptions `gaussian_noise`.
pub fn gaussian_noise(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    Img::from_rgb(img, 255.0)
        .map(|v| v + rng.normal(0.0, GAUSSIAN[s]))
        .to_rgb(255.0, 1.0)
}

/// `clip(poisson(x * c) / c, 0, 1)` on [0, 1] values.
fn poisson_scaled(x: Img, c: f64, rng: &mut Rng) -> Img {
    x.map(|v| (rng.poisson(v * c) as f64 / c).clamp(0.0, 1.0))
}

/// imagecorruptions `shot_noise`.
pub fn shot_noise(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    poisson_scaled(Img::from_rgb(img, 255.0), SHOT[s], rng).to_rgb(255.0, 1.0)
}

/// RoboDepth `iso_noise`: Poisson at 25 photons, then Gaussian noise.
pub fn iso_noise(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let shot = poisson_scaled(Img::from_rgb(img, 255.0), ISO_POISSON, rng);
    // The reference goes through `* 255.` and `/ 255.` between the two steps.
    shot.map(|v| v * 255.0 / 255.0 + rng.normal(0.0, ISO_GAUSS[s]))
        .to_rgb(255.0, 1.0)
}

/// imagecorruptions `impulse_noise` (skimage salt and pepper; see the module docs).
pub fn impulse_noise(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let x = Img::from_rgb(img, 255.0);
    let flipped: Vec<bool> = (0..x.v.len())
        .map(|_| rng.next_f64() <= IMPULSE[s])
        .collect();
    let salted: Vec<bool> = (0..x.v.len()).map(|_| rng.next_f64() <= 0.5).collect();
    let mut out = x;
    for (i, v) in out.v.iter_mut().enumerate() {
        if flipped[i] {
            *v = if salted[i] { 1.0 } else { 0.0 };
        }
    }
    out.to_rgb(255.0, 1.0)
}
