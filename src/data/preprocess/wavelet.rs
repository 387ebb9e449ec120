//! Wavelet shrinkage denoising as scikit-image 0.26 `skimage.restoration.denoise_wavelet(img,
//! channel_axis=-1, wavelet='db1', mode='soft', method='BayesShrink'|'VisuShrink',
//! wavelet_levels=None, convert2ycbcr=False, rescale_sigma=True)` computes it for a uint8 image,
//! on a port of the PyWavelets 1.8 transforms it calls (`dwt`/`idwt` with mode 'symmetric',
//! `dwtn`, `wavedecn`, `waverecn`, `threshold(mode='soft')`).
//!
//! DINO-SD itself never calls `denoise_wavelet` (AugMix and scikit-image); these are the skimage defaults
//! (`convert2ycbcr=False`, so each RGB channel is denoised on its own). With `sigma=None` the noise
//! is estimated per channel from the finest 'dd' band, so `rescale_sigma` has nothing to rescale.
//!
//! Shapes: a Plane is H x W; one DWT level gives four bands of ceil-ish size
//! `floor((n + F - 1) / 2)` per axis (F = filter length), and the inverse gives `2 m - F + 2`,
//! one more than the input for odd n with db1; `waverecn` crops the coarser approximation to the
//! detail size at each level and skimage crops the result to H x W, exactly as done here.

use super::sigma::sigma_from_detail;
use super::Plane;

/// An orthogonal wavelet's four filters, as `pywt.Wavelet(name).dec_lo` etc. list them.
pub struct Wavelet {
    pub name: &'static str,
    pub dec_lo: &'static [f64],
    pub dec_hi: &'static [f64],
    pub rec_lo: &'static [f64],
    pub rec_hi: &'static [f64],
}

const S: f64 = std::f64::consts::FRAC_1_SQRT_2;

/// Haar (`pywt.Wavelet('db1')`).
pub const DB1: Wavelet = Wavelet {
    name: "db1",
    dec_lo: &[S, S],
    dec_hi: &[-S, S],
    rec_lo: &[S, S],
    rec_hi: &[S, -S],
};

/// Daubechies 2 (`pywt.Wavelet('db2')`, PyWavelets 1.8 coefficients printed with `repr`).
pub const DB2: Wavelet = Wavelet {
    name: "db2",
    dec_lo: &[
        -0.12940952255126037,
        0.2241438680420134,
        0.8365163037378079,
        0.48296291314453416,
    ],
    dec_hi: &[
        -0.48296291314453416,
        0.8365163037378079,
        -0.2241438680420134,
        -0.12940952255126037,
    ],
    rec_lo: &[
        0.48296291314453416,
        0.8365163037378079,
        0.2241438680420134,
        -0.12940952255126037,
    ],
    rec_hi: &[
        -0.12940952255126037,
        -0.2241438680420134,
        0.8365163037378079,
        -0.48296291314453416,
    ],
};

/// The threshold rule of `denoise_wavelet(method=...)`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Shrink {
    /// skimage `_bayes_thresh`: one threshold per detail band.
    Bayes,
    /// skimage `_universal_thresh`: one threshold for all bands.
    Visu,
}

/// The four bands of one 2-D level, keyed like `pywt.dwtn` (first letter: axis 0, rows).
pub struct Bands {
    pub aa: Plane,
    pub ad: Plane,
    pub da: Plane,
    pub dd: Plane,
}

/// PyWavelets 'symmetric' (half-sample) extension: `... x1 x0 | x0 x1 ... x(n-1) | x(n-1) ...`,
/// repeated for signals shorter than the filter.
fn sym_index(mut i: isize, n: usize) -> usize {
    let n = n as isize;
    loop {
        if i < 0 {
            i = -1 - i;
        } else if i >= n {
            i = 2 * n - 1 - i;
        } else {
            return i as usize;
        }
    }
}

/// One-level 1-D DWT filter step (`downsampling_convolution`): `out[o] = sum_j f[j] x[2o + 1 - j]`.
fn dwt1(x: &[f64], f: &[f64]) -> Vec<f64> {
    let (n, flen) = (x.len(), f.len());
    let m = (n + flen - 1) / 2;
    (0..m)
        .map(|o| {
            let base = 2 * o as isize + 1;
            f.iter()
                .enumerate()
                .map(|(j, fj)| fj * x[sym_index(base - j as isize, n)])
                .sum()
        })
        .collect()
}

/// One-level 1-D inverse (`idwt`, the 'valid' part of the upsampled convolution): length
/// `2 m - F + 2`, `out[i] = sum_k a[k] rec_lo[i + F - 2 - 2k] + d[k] rec_hi[i + F - 2 - 2k]`.
fn idwt1(a: &[f64], d: &[f64], w: &Wavelet) -> Vec<f64> {
    assert_eq!(
        a.len(),
        d.len(),
        "idwt of {} approximation and {} detail coefficients",
        a.len(),
        d.len()
    );
    let (m, flen) = (a.len(), w.rec_lo.len());
    let n = 2 * m + 2 - flen;
    let mut out = vec![0.0; n];
    for (i, o) in out.iter_mut().enumerate() {
        let t = i + flen - 2;
        let k_lo = (t + 1).saturating_sub(flen).div_ceil(2);
        for k in k_lo..=(t / 2).min(m - 1) {
            let j = t - 2 * k;
            *o += a[k] * w.rec_lo[j] + d[k] * w.rec_hi[j];
        }
    }
    out
}

/// Applies a 1-D transform to every row of `p`.
fn map_rows(p: &Plane, f: impl Fn(&[f64]) -> Vec<f64>) -> Plane {
    let rows: Vec<Vec<f64>> = p.data.chunks_exact(p.w).map(f).collect();
    let w = rows[0].len();
    Plane::new(p.h, w, rows.concat())
}

/// Both filters of one DWT along axis 1 (rows).
fn dwt_rows(p: &Plane, w: &Wavelet) -> (Plane, Plane) {
    (
        map_rows(p, |r| dwt1(r, w.dec_lo)),
        map_rows(p, |r| dwt1(r, w.dec_hi)),
    )
}

/// One 2-D level, axis 0 then axis 1 like `pywt.dwtn`.
pub fn dwt2(p: &Plane, w: &Wavelet) -> Bands {
    let t = p.transpose();
    let (lo0, hi0) = dwt_rows(&t, w);
    let (aa, ad) = dwt_rows(&lo0.transpose(), w);
    let (da, dd) = dwt_rows(&hi0.transpose(), w);
    Bands { aa, ad, da, dd }
}

/// Pairwise row inverse of two equally sized planes.
fn idwt_rows(a: &Plane, d: &Plane, w: &Wavelet) -> Plane {
    assert_eq!(
        (a.h, a.w),
        (d.h, d.w),
        "idwt of a {}x{} and a {}x{} band",
        a.h,
        a.w,
        d.h,
        d.w
    );
    let rows: Vec<Vec<f64>> = a
        .data
        .chunks_exact(a.w)
        .zip(d.data.chunks_exact(d.w))
        .map(|(ra, rd)| idwt1(ra, rd, w))
        .collect();
    let width = rows[0].len();
    Plane::new(a.h, width, rows.concat())
}

/// The inverse of [`dwt2`], axis 1 then axis 0 like `pywt.idwtn`.
pub fn idwt2(b: &Bands, w: &Wavelet) -> Plane {
    let lo0 = idwt_rows(&b.aa, &b.ad, w);
    let hi0 = idwt_rows(&b.da, &b.dd, w);
    idwt_rows(&lo0.transpose(), &hi0.transpose(), w).transpose()
}

/// `pywt.dwt_max_level(n, filter_len)`: `floor(log2(n / (F - 1)))` in integers, 0 if n < F - 1.
pub fn dwt_max_level(n: usize, filter_len: usize) -> usize {
    if filter_len <= 1 || n < filter_len - 1 {
        return 0;
    }
    (n / (filter_len - 1)).ilog2() as usize
}

/// skimage's level rule: `max(pywt.dwtn_max_level(shape, wavelet) - 3, 1)`.
pub fn default_levels(h: usize, w: usize, wav: &Wavelet) -> usize {
    let flen = wav.dec_lo.len();
    dwt_max_level(h, flen)
        .min(dwt_max_level(w, flen))
        .saturating_sub(3)
        .max(1)
}

/// Detail bands of one level: `ad`, `da`, `dd`.
pub type Details = [Plane; 3];

/// `pywt.wavedecn(p, w, level=levels)`: the coarsest approximation and the details, coarsest first.
pub fn wavedec2(p: &Plane, w: &Wavelet, levels: usize) -> (Plane, Vec<Details>) {
    let mut a = p.clone();
    let mut details = Vec::with_capacity(levels);
    for _ in 0..levels {
        let b = dwt2(&a, w);
        details.push([b.ad, b.da, b.dd]);
        a = b.aa;
    }
    details.reverse();
    (a, details)
}

/// `pywt.waverecn`: crops the running approximation to each level's detail size
/// (`_match_coeff_dims`) before inverting it.
pub fn waverec2(approx: Plane, details: Vec<Details>, w: &Wavelet) -> Plane {
    let mut a = approx;
    for [ad, da, dd] in details {
        let aa = a.crop(ad.h, ad.w);
        a = idwt2(&Bands { aa, ad, da, dd }, w);
    }
    a
}

/// `pywt.threshold(x, t, mode='soft')` in its own formula, `x * max(1 - t / |x|, 0)`.
/// A zero threshold (only for a noiseless, all-zero finest band) keeps the coefficients, where
/// PyWavelets would produce NaN from 0/0.
pub fn soft_threshold(x: f64, t: f64) -> f64 {
    if t == 0.0 {
        return x;
    }
    let keep = 1.0 - t / x.abs();
    x * if keep > 0.0 { keep } else { 0.0 }
}

/// skimage `_bayes_thresh`: `var / sqrt(max(mean(d^2) - var, eps))`.
fn bayes_threshold(band: &[f64], var: f64) -> f64 {
    let dvar = band.iter().map(|d| d * d).sum::<f64>() / band.len() as f64;
    var / (dvar - var).max(f64::EPSILON).sqrt()
}

/// skimage `_wavelet_threshold` for one channel with `sigma=None`: the db1 decomposition of
/// [`default_levels`] levels, sigma from the finest 'dd' band, soft thresholds, reconstruction
/// cropped to H x W.
pub fn denoise_wavelet_plane(p: &Plane, shrink: Shrink) -> Plane {
    let wav = &DB1;
    let (approx, mut details) = wavedec2(p, wav, default_levels(p.h, p.w, wav));
    let sigma = sigma_from_detail(&details.last().expect("at least one level")[2].data);
    let var = sigma * sigma;
    let universal = sigma * (2.0 * ((p.h * p.w) as f64).ln()).sqrt();
    for band in details.iter_mut().flatten() {
        let t = match shrink {
            Shrink::Bayes => bayes_threshold(&band.data, var),
            Shrink::Visu => universal,
        };
        band.data
            .iter_mut()
            .for_each(|x| *x = soft_threshold(*x, t));
    }
    waverec2(approx, details, wav).crop(p.h, p.w)
}

/// `denoise_wavelet` of a uint8 image (as [0, 1] planes): each channel on its own, the output
/// clipped to [0, 1] (skimage clips because the input was not float).
pub fn denoise_wavelet(planes: &[Plane], shrink: Shrink) -> Vec<Plane> {
    planes
        .iter()
        .map(|p| {
            let mut out = denoise_wavelet_plane(p, shrink);
            out.data.iter_mut().for_each(|x| *x = x.clamp(0.0, 1.0));
            out
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ramp(h: usize, w: usize) -> Plane {
        Plane::new(
            h,
            w,
            (0..h * w)
                .map(|i| ((i * 7919) % 101) as f64 / 100.0)
                .collect(),
        )
    }

    #[test]
    fn multilevel_round_trip_is_perfect_for_odd_and_even_sizes() {
        for (h, w) in [(8, 8), (33, 47), (5, 3)] {
            for wav in [&DB1, &DB2] {
                let p = ramp(h, w);
                let levels = dwt_max_level(h.min(w), wav.dec_lo.len()).max(1);
                let (a, d) = wavedec2(&p, wav, levels);
                let back = waverec2(a, d, wav).crop(h, w);
                let err = p
                    .data
                    .iter()
                    .zip(&back.data)
                    .map(|(x, y)| (x - y).abs())
                    .fold(0.0, f64::max);
                assert!(err < 1e-12, "{} {h}x{w}: max error {err}", wav.name);
            }
        }
    }

    #[test]
    fn band_sizes_follow_pywt() {
        let b = dwt2(&ramp(33, 47), &DB2);
        assert_eq!((b.dd.h, b.dd.w), (18, 25));
        let b = dwt2(&ramp(33, 47), &DB1);
        assert_eq!((b.aa.h, b.aa.w), (17, 24));
        assert_eq!(default_levels(294, 532, &DB1), 5);
        assert_eq!(default_levels(33, 47, &DB1), 2);
    }
}
