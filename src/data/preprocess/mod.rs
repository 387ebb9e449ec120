//! Test-time preprocessing of DINO-SD (DINO-SD corruption_dataset.py and denoise.py; scikit-image): noise estimation, denoising and
//! histogram equalisation, each a bit-faithful port of the Python function the authors (or the
//! RoboDepth/AugMix code) call:
//!
//! | file          | reproduces                                                                 |
//! |---------------|----------------------------------------------------------------------------|
//! | `sigma.rs`    | `skimage.restoration.estimate_sigma(img, channel_axis=-1)`                 |
//! | `wavelet.rs`  | `skimage.restoration.denoise_wavelet` on PyWavelets `wavedecn`/`waverecn`  |
//! | `nlm.rs`      | `skimage.restoration.denoise_nl_means(fast_mode=True)`                     |
//! | `equalize.rs` | `cv2.equalizeHist` per channel and `PIL.ImageOps.equalize`                 |
//!
//! [`Pipeline::apply`] runs them in the order of DINO-SD `datasets/corruption_dataset.py` L85-91:
//! denoise first (gated on the estimated noise, `denoise.py::needs_denoising`), then equalise.
//!
//! Glossary: H x W pixels, C channels (3, RGB). Float images are planar: one [`Plane`] per channel,
//! row-major, values in [0, 1] as skimage's `img_as_float` gives them for uint8 input; all float
//! work is in f64 like the skimage/NumPy references.

pub mod equalize;
pub mod nlm;
pub mod sigma;
pub mod wavelet;

use crate::error::{Error, Result};
use image::RgbImage;

/// `denoise.py::needs_denoising(threshold=0.01)`: NL-means runs only when the mean estimated sigma
/// exceeds this.
pub const NOISE_GATE: f64 = 0.01;
/// `denoise.py::universal_denoise_pil`: `h = 1.10 * sigma_est`.
pub const NLM_H_FACTOR: f64 = 1.10;
/// `denoise.py::universal_denoise_pil`: `patch_size=5`.
pub const NLM_PATCH_SIZE: usize = 5;
/// `denoise.py::universal_denoise_pil`: `patch_distance=6`.
pub const NLM_PATCH_DISTANCE: usize = 6;

/// One channel of a float image: H x W values, row-major.
#[derive(Clone, Debug, PartialEq)]
pub struct Plane {
    pub h: usize,
    pub w: usize,
    pub data: Vec<f64>,
}

impl Plane {
    pub fn new(h: usize, w: usize, data: Vec<f64>) -> Plane {
        assert_eq!(
            data.len(),
            h * w,
            "plane data of {} values for {h}x{w}",
            data.len()
        );
        Plane { h, w, data }
    }

    pub fn zeros(h: usize, w: usize) -> Plane {
        Plane {
            h,
            w,
            data: vec![0.0; h * w],
        }
    }

    pub fn at(&self, r: usize, c: usize) -> f64 {
        self.data[r * self.w + c]
    }

    /// The transpose (W x H), used to run 1-D transforms along axis 0 as rows.
    pub fn transpose(&self) -> Plane {
        let mut out = Plane::zeros(self.w, self.h);
        for r in 0..self.h {
            for c in 0..self.w {
                out.data[c * self.h + r] = self.data[r * self.w + c];
            }
        }
        out
    }

    /// The top-left `h` x `w` corner (`a[:h, :w]`).
    pub fn crop(&self, h: usize, w: usize) -> Plane {
        assert!(
            h <= self.h && w <= self.w,
            "crop {h}x{w} of a {}x{} plane",
            self.h,
            self.w
        );
        let mut data = Vec::with_capacity(h * w);
        for r in 0..h {
            data.extend_from_slice(&self.data[r * self.w..r * self.w + w]);
        }
        Plane { h, w, data }
    }
}

/// skimage `img_as_float` of a uint8 RGB image: three planes of `v * (1.0 / 255)`. It multiplies
/// by the reciprocal rather than dividing, and the last-bit difference matters: it decides which
/// wavelet coefficients of flat regions are exactly 0 and so drop out of the sigma median.
pub fn to_float(img: &RgbImage) -> Vec<Plane> {
    let (w, h) = (img.width() as usize, img.height() as usize);
    (0..3)
        .map(|c| {
            let data = img
                .pixels()
                .map(|p| p.0[c] as f64 * (1.0 / 255.0))
                .collect();
            Plane::new(h, w, data)
        })
        .collect()
}

/// skimage `img_as_ubyte` of a float image: `rint(x * 255)` (ties to even), clipped to [0, 255].
/// skimage raises for values outside [-1, 1]; every caller here produces values in [0, 1].
pub fn to_ubyte(planes: &[Plane]) -> RgbImage {
    assert_eq!(
        planes.len(),
        3,
        "to_ubyte needs 3 planes, got {}",
        planes.len()
    );
    let (h, w) = (planes[0].h, planes[0].w);
    let mut img = RgbImage::new(w as u32, h as u32);
    for (i, px) in img.pixels_mut().enumerate() {
        for c in 0..3 {
            px.0[c] = (planes[c].data[i] * 255.0)
                .round_ties_even()
                .clamp(0.0, 255.0) as u8;
        }
    }
    img
}

/// The denoiser of [`Pipeline`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Denoise {
    None,
    /// `denoise_wavelet(img, channel_axis=-1, method='BayesShrink')` with skimage defaults.
    WaveletBayes,
    /// `denoise_wavelet(img, channel_axis=-1, method='VisuShrink')` with skimage defaults.
    WaveletVisu,
    /// [`Denoise::WaveletVisu`] behind the authors' gate (`denoise.py::needs_denoising`): only
    /// when the mean estimated sigma exceeds [`NOISE_GATE`], else the image unchanged. The paper
    /// names Donoho wavelet shrinkage as its denoiser; the gate is the authors' code's, with its
    /// estimator and threshold, so that clean images pass through untouched.
    WaveletVisuGated,
    /// DINO-SD `universal_denoise_pil` behind `needs_denoising`.
    Nlm,
}

impl Denoise {
    pub const ALL: [Denoise; 5] = [
        Denoise::None,
        Denoise::WaveletBayes,
        Denoise::WaveletVisu,
        Denoise::WaveletVisuGated,
        Denoise::Nlm,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Denoise::None => "none",
            Denoise::WaveletBayes => "wavelet-bayes",
            Denoise::WaveletVisu => "wavelet-visu",
            Denoise::WaveletVisuGated => "wavelet-visu-gated",
            Denoise::Nlm => "nlm",
        }
    }

    pub fn from_name(name: &str) -> Result<Denoise> {
        Denoise::ALL
            .into_iter()
            .find(|d| d.name() == name)
            .ok_or_else(|| unknown("denoise method", name, Denoise::ALL.map(Denoise::name)))
    }

    /// Denoises `img`; the identity for `None`, and for the gated ones (`Nlm`,
    /// `WaveletVisuGated`) when the image is not noisy enough.
    pub fn apply(self, img: &RgbImage) -> RgbImage {
        match self {
            Denoise::None => img.clone(),
            Denoise::WaveletBayes => to_ubyte(&wavelet::denoise_wavelet(
                &to_float(img),
                wavelet::Shrink::Bayes,
            )),
            Denoise::WaveletVisu => to_ubyte(&wavelet::denoise_wavelet(
                &to_float(img),
                wavelet::Shrink::Visu,
            )),
            Denoise::WaveletVisuGated => match sigma::mean_sigma_rgb(img) > NOISE_GATE {
                true => Denoise::WaveletVisu.apply(img),
                false => img.clone(),
            },
            Denoise::Nlm => nlm::dino_sd_denoise(img),
        }
    }
}

/// The histogram equaliser of [`Pipeline`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Equalize {
    None,
    /// `cv2.equalizeHist` on R, G and B separately (DINO-SD `histogram_equalization_rgb_pil`).
    Cv2,
    /// `PIL.ImageOps.equalize` (AugMix's `equalize` op).
    Pil,
}

impl Equalize {
    pub const ALL: [Equalize; 3] = [Equalize::None, Equalize::Cv2, Equalize::Pil];

    pub fn name(self) -> &'static str {
        match self {
            Equalize::None => "none",
            Equalize::Cv2 => "cv2",
            Equalize::Pil => "pil",
        }
    }

    pub fn from_name(name: &str) -> Result<Equalize> {
        Equalize::ALL
            .into_iter()
            .find(|e| e.name() == name)
            .ok_or_else(|| unknown("equalize method", name, Equalize::ALL.map(Equalize::name)))
    }

    pub fn apply(self, img: &RgbImage) -> RgbImage {
        match self {
            Equalize::None => img.clone(),
            Equalize::Cv2 => equalize::cv2_equalize_rgb(img),
            Equalize::Pil => equalize::pil_equalize(img),
        }
    }
}

fn unknown<const N: usize>(what: &str, name: &str, valid: [&str; N]) -> Error {
    Error::UnknownName {
        what: what.to_string(),
        name: name.to_string(),
        valid: valid.join(", "),
    }
}

/// Test-time preprocessing: denoise, then equalise (DINO-SD `corruption_dataset.py` L85-91 runs
/// `universal_denoise` before `equalize` whatever the flag order).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Pipeline {
    pub denoise: Denoise,
    pub equalize: Equalize,
}

impl Pipeline {
    /// DINO-SD's test-time setting (`--denoise equalize universal_denoise`).
    pub fn dino_sd() -> Pipeline {
        Pipeline {
            denoise: Denoise::Nlm,
            equalize: Equalize::Cv2,
        }
    }

    pub fn apply(&self, img: &RgbImage) -> RgbImage {
        self.equalize.apply(&self.denoise.apply(img))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_errors_list_the_valid_ones() {
        for d in Denoise::ALL {
            assert_eq!(Denoise::from_name(d.name()).unwrap(), d);
        }
        for e in Equalize::ALL {
            assert_eq!(Equalize::from_name(e.name()).unwrap(), e);
        }
        let msg = Denoise::from_name("bilateral").unwrap_err().to_string();
        assert!(
            msg.contains("wavelet-bayes") && msg.contains("nlm") && msg.contains("bilateral"),
            "{msg}"
        );
        let msg = Equalize::from_name("clahe").unwrap_err().to_string();
        assert!(msg.contains("cv2") && msg.contains("pil"), "{msg}");
    }

    #[test]
    fn float_round_trip_is_exact() {
        let img = RgbImage::from_fn(7, 5, |x, y| {
            image::Rgb([(x * 37) as u8, (y * 51) as u8, (x * y) as u8])
        });
        assert_eq!(to_ubyte(&to_float(&img)), img);
    }
}
