//! Fast non-local means as scikit-image 0.26 `skimage.restoration.denoise_nl_means(image,
//! patch_size, patch_distance, h, fast_mode=True, sigma, channel_axis=-1)` computes it for a 2-D
//! multichannel float image (`_fast_nl_means_denoising_2d` in `_nl_means_denoising.pyx`, the
//! Darbon et al. 2008 / Froment 2014 shift-outer-loop algorithm), and DINO-SD's use of it
//! (`denoise.py::universal_denoise_pil` behind `needs_denoising`).
//!
//! The algorithm, with s the patch size, d the patch distance, offset = s / 2:
//! 1. reflect-pad (NumPy 'reflect', no edge repeat) by `offset + d + 1`;
//! 2. for each shift t = (t_row in [-d, d], t_col in [0, d]) build the integral image of
//!    `sum_c (I - I_shifted)^2 - 2 C var` over the padded image;
//! 3. for each pixel the patch distance is the box sum between corners +-offset (a 2*offset square,
//!    4 x 4 for s = 5, as skimage does it) clamped at 0 and divided by `C h^2 s^2`; shifts with a
//!    distance over 5 are skipped, the weight is `alpha * fast_exp(-distance)` with alpha = 0.5 on
//!    the t_col = 0 column (each of those pairs is visited twice, and so is the null shift: its
//!    weight ends up counted once), and it is added to both pixels of the pair;
//! 4. divide by the summed weights and crop.
//!
//! `fast_exp` is skimage's Schraudolph (1999) approximation of exp (`fast_exp.h`); ported too,
//! since using the true exp moves the output by ~1e-3.

use super::sigma::mean_sigma_rgb;
use super::{
    to_float, to_ubyte, Plane, NLM_H_FACTOR, NLM_PATCH_DISTANCE, NLM_PATCH_SIZE, NOISE_GATE,
};
use image::RgbImage;

/// skimage `DISTANCE_CUTOFF`: patch pairs farther than this (exp(-5) ~ 0.7 %) are skipped.
pub const DISTANCE_CUTOFF: f64 = 5.0;

/// Parameters of `denoise_nl_means(fast_mode=True)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NlmParams {
    /// `patch_size` (s); an even value is bumped to the next odd one, as in skimage.
    pub patch_size: usize,
    /// `patch_distance` (d).
    pub patch_distance: usize,
    /// `h`, the cut-off distance in gray levels.
    pub h: f64,
    /// `sigma`, the known noise standard deviation (0 = unknown; DINO-SD passes none).
    pub sigma: f64,
}

/// skimage `fast_exp.h`: Schraudolph's exp, the high 32 bits of the double set to
/// `(int)(2^20 / ln 2 * y) + (1072693248 - 60801)` (the min-RMS-error constant) and the low bits 0.
/// The product is truncated to an integer before the bias is added; truncating the sum instead
/// is the textbook form but moves outputs by ~1e-8 (checked against skimage 0.26 bit for bit).
pub fn fast_exp(y: f64) -> f64 {
    const EXP_A: f64 = 1048576.0 / std::f64::consts::LN_2;
    const EXP_BC: i32 = 1072693248 - 60801;
    let hi = (EXP_A * y) as i32 + EXP_BC;
    f64::from_bits((hi as u32 as u64) << 32)
}

/// NumPy `np.pad(mode='reflect')` index for position `i` (may be out of range) of an axis of `n`.
fn reflect_index(i: isize, n: usize) -> usize {
    if n == 1 {
        return 0;
    }
    let period = 2 * (n as isize - 1);
    let m = i.rem_euclid(period);
    (if m < n as isize { m } else { period - m }) as usize
}

/// The image reflect-padded by `pad` and interleaved (row, col, channel) for the inner loops.
struct Padded {
    rows: usize,
    cols: usize,
    ch: usize,
    data: Vec<f64>,
}

impl Padded {
    fn new(planes: &[Plane], pad: usize) -> Padded {
        let (h, w, ch) = (planes[0].h, planes[0].w, planes.len());
        let (rows, cols) = (h + 2 * pad, w + 2 * pad);
        let mut data = Vec::with_capacity(rows * cols * ch);
        for r in 0..rows {
            let sr = reflect_index(r as isize - pad as isize, h);
            for c in 0..cols {
                let sc = reflect_index(c as isize - pad as isize, w);
                data.extend(planes.iter().map(|p| p.data[sr * w + sc]));
            }
        }
        Padded {
            rows,
            cols,
            ch,
            data,
        }
    }
}

/// skimage `_integral_image_2d`: the integral over rows `max(1, -t_row)..` and cols `1..` of the
/// channel-summed squared difference to the (t_row, t_col)-shifted image, minus `2 C var`.
/// Row and column 0 stay 0; rows and columns never written stay 0 and are never read.
fn integral_image(p: &Padded, integral: &mut [f64], t_row: isize, t_col: usize, var: f64) {
    integral.fill(0.0);
    let (rows, cols, ch) = (p.rows as isize, p.cols, p.ch);
    let var_term = 2.0 * var * ch as f64;
    for row in (1.max(-t_row))..rows.min(rows - t_row) {
        let (r, rs) = (row as usize, (row + t_row) as usize);
        for col in 1..cols - t_col {
            let a = &p.data[(r * cols + col) * ch..][..ch];
            let b = &p.data[(rs * cols + col + t_col) * ch..][..ch];
            let dist: f64 = a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f64>() - var_term;
            integral[r * cols + col] =
                dist + integral[(r - 1) * cols + col] + integral[r * cols + col - 1]
                    - integral[(r - 1) * cols + col - 1];
        }
    }
}

/// Running sums over the padded image: weights and weighted values (interleaved like `Padded`).
struct Accum {
    weights: Vec<f64>,
    values: Vec<f64>,
}

/// One shift of the outer loop: distances from `integral`, weights into `acc` for both pixels.
fn accumulate_shift(
    p: &Padded,
    integral: &[f64],
    acc: &mut Accum,
    t: (isize, usize),
    offset: usize,
    h2s2: f64,
) {
    let (t_row, t_col) = t;
    let (rows, cols, ch) = (p.rows as isize, p.cols, p.ch);
    let alpha = if t_col == 0 { 0.5 } else { 1.0 };
    let o = offset as isize;
    for row in o.max(o - t_row)..(rows - o).min(rows - o - t_row) {
        let (r, rs) = (row as usize, (row + t_row) as usize);
        let (up, down) = ((r - offset) * cols, (r + offset) * cols);
        for col in offset..cols - offset - t_col {
            let box_sum = integral[down + col + offset] + integral[up + col - offset]
                - integral[up + col + offset]
                - integral[down + col - offset];
            let distance = box_sum.max(0.0) / h2s2;
            if distance > DISTANCE_CUTOFF {
                continue;
            }
            let weight = alpha * fast_exp(-distance);
            let (i, j) = (r * cols + col, rs * cols + col + t_col);
            acc.weights[i] += weight;
            acc.weights[j] += weight;
            for c in 0..ch {
                acc.values[i * ch + c] += weight * p.data[j * ch + c];
                acc.values[j * ch + c] += weight * p.data[i * ch + c];
            }
        }
    }
}

/// `denoise_nl_means(planes, fast_mode=True, channel_axis=-1, ...)` of a float image (all planes
/// H x W). Returns the planes in the same layout.
pub fn denoise_nl_means(planes: &[Plane], params: &NlmParams) -> Vec<Plane> {
    assert!(
        !planes.is_empty() && params.h > 0.0,
        "nl-means needs >= 1 plane and h > 0 (h = {})",
        params.h
    );
    let s = params.patch_size | 1;
    let (offset, d) = (s / 2, params.patch_distance);
    let pad = offset + d + 1;
    let p = Padded::new(planes, pad);
    // Same association as the .pyx (`n_channels * h2 * s2`), so distances round alike.
    let h2s2 = p.ch as f64 * (params.h * params.h) * (s * s) as f64;
    let var = params.sigma * params.sigma;
    let mut integral = vec![0.0; p.rows * p.cols];
    let mut acc = Accum {
        weights: vec![0.0; p.rows * p.cols],
        values: vec![0.0; p.data.len()],
    };
    for t_row in -(d as isize)..=d as isize {
        for t_col in 0..=d {
            integral_image(&p, &mut integral, t_row, t_col, var);
            accumulate_shift(&p, &integral, &mut acc, (t_row, t_col), offset, h2s2);
        }
    }
    crop_normalised(&p, &acc, pad, planes[0].h, planes[0].w)
}

/// The central H x W of `values / weights`, back to planes.
fn crop_normalised(p: &Padded, acc: &Accum, pad: usize, h: usize, w: usize) -> Vec<Plane> {
    (0..p.ch)
        .map(|c| {
            let mut out = Plane::zeros(h, w);
            for r in 0..h {
                for col in 0..w {
                    let i = (r + pad) * p.cols + col + pad;
                    out.data[r * w + col] = acc.values[i * p.ch + c] / acc.weights[i];
                }
            }
            out
        })
        .collect()
}

/// DINO-SD `universal_denoise_pil` behind `needs_denoising`: when the mean estimated sigma of
/// `img_as_float(img)` exceeds [`NOISE_GATE`], NL-means with patch 5, distance 6 and
/// h = 1.1 sigma (no `sigma` argument), then `img_as_ubyte`; otherwise the image unchanged.
pub fn dino_sd_denoise(img: &RgbImage) -> RgbImage {
    let sigma = mean_sigma_rgb(img);
    if !(sigma > NOISE_GATE) {
        return img.clone();
    }
    let params = NlmParams {
        patch_size: NLM_PATCH_SIZE,
        patch_distance: NLM_PATCH_DISTANCE,
        h: NLM_H_FACTOR * sigma,
        sigma: 0.0,
    };
    to_ubyte(&denoise_nl_means(&to_float(img), &params))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_is_schraudolph() {
        // fast_exp(0): the bias borrows from the exponent, giving 1 - 60801 / 2^21.
        assert_eq!(fast_exp(0.0), 1.0 - 60801.0 / 2097152.0);
        for y in [-0.3, -1.0, -2.5, -4.9] {
            let rel = (fast_exp(y) - y.exp()).abs() / y.exp();
            assert!(rel < 0.07, "fast_exp({y}) off by {rel}");
        }
    }

    #[test]
    fn reflect_matches_numpy() {
        // np.pad(np.arange(4), 5, mode='reflect') = [1 2 3 2 1 | 0 1 2 3 | 2 1 0 1 2]
        let got: Vec<usize> = (-5..9).map(|i| reflect_index(i, 4)).collect();
        assert_eq!(got, [1, 2, 3, 2, 1, 0, 1, 2, 3, 2, 1, 0, 1, 2]);
    }

    #[test]
    fn constant_image_is_a_fixed_point() {
        let planes = vec![Plane::new(12, 15, vec![0.25; 180]); 3];
        let out = denoise_nl_means(
            &planes,
            &NlmParams {
                patch_size: 5,
                patch_distance: 6,
                h: 0.05,
                sigma: 0.0,
            },
        );
        assert!(out
            .iter()
            .flat_map(|p| &p.data)
            .all(|&v| (v - 0.25).abs() < 1e-12));
    }
}
