//! Noise standard deviation, as scikit-image 0.26 `skimage.restoration.estimate_sigma(img,
//! channel_axis=-1, average_sigmas=False)` computes it (`_denoise.py`, end of file): per channel
//! a single-level 2-D `pywt.dwtn(img, 'db2')` (mode 'symmetric'), its diagonal 'dd' band with the
//! exact zeros dropped, and `median(|d|) / norm.ppf(0.75)` (`_sigma_est_dwt`), the robust MAD
//! estimator of Donoho & Johnstone 1994 §4.2.

use super::{to_float, wavelet, Plane};
use image::RgbImage;

/// `scipy.stats.norm.ppf(0.75)`, the 75th percentile of the standard normal (skimage's denominator).
pub const NORM_PPF_075: f64 = 0.6744897501960817;

/// Sigma of each plane (skimage `estimate_sigma(..., channel_axis=-1)`).
pub fn estimate_sigma(planes: &[Plane]) -> Vec<f64> {
    planes.iter().map(estimate_sigma_plane).collect()
}

/// Sigma of each RGB channel of `img_as_float(img)`.
pub fn estimate_sigma_rgb(img: &RgbImage) -> [f64; 3] {
    let s = estimate_sigma(&to_float(img));
    [s[0], s[1], s[2]]
}

/// `np.mean(estimate_sigma(img_as_float(img), channel_axis=2))`, DINO-SD's noise level.
pub fn mean_sigma_rgb(img: &RgbImage) -> f64 {
    estimate_sigma_rgb(img).iter().sum::<f64>() / 3.0
}

/// Sigma of one channel from its db2 diagonal detail band.
pub fn estimate_sigma_plane(p: &Plane) -> f64 {
    sigma_from_detail(&wavelet::dwt2(p, &wavelet::DB2).dd.data)
}

/// skimage `_sigma_est_dwt`: `median(|d|) / norm.ppf(0.75)` over the non-zero coefficients.
/// skimage returns NaN (with a NumPy warning) when every coefficient is zero (a flat image); this
/// returns 0, which gates [`super::NOISE_GATE`] the same way (NaN > 0.01 is false too).
pub fn sigma_from_detail(detail: &[f64]) -> f64 {
    let mut mags: Vec<f64> = detail
        .iter()
        .filter(|&&d| d != 0.0)
        .map(|d| d.abs())
        .collect();
    if mags.is_empty() {
        return 0.0;
    }
    median(&mut mags) / NORM_PPF_075
}

/// `np.median`: the middle value, or the mean of the two middle values for an even count.
/// Reorders `v`. Panics on an empty slice.
pub fn median(v: &mut [f64]) -> f64 {
    assert!(!v.is_empty(), "median of an empty slice");
    let n = v.len();
    let (lower, mid, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    let mid = *mid;
    if n % 2 == 1 {
        return mid;
    }
    let below = lower.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    (below + mid) / 2.0
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_matches_numpy_convention() {
        assert_eq!(median(&mut [3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), 2.5);
        assert_eq!(median(&mut [5.0]), 5.0);
    }

    #[test]
    fn flat_image_has_no_noise() {
        // db2's high-pass sums to ~1e-17, not 0, so a flat image leaves rounding-level details.
        assert!(estimate_sigma_plane(&Plane::new(6, 9, vec![0.5; 54])) < 1e-12);
        assert_eq!(sigma_from_detail(&[0.0; 8]), 0.0);
    }
}
