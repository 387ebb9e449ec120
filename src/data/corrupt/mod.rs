//! The 18 RoboDepth / RoboDrive corruptions (RoboDepth and the RoboDrive toolkit), one [`Kind`] each, applied by
//! [`corrupt`] at severities 1 to 5.
//!
//! Fifteen reproduce the ImageNet-C functions as packaged by `imagecorruptions` 1.1.2
//! (`corruptions.py`); `dark`, `color_quant` and `iso_noise` reproduce RoboDepth's own
//! `corruptions/utils.py` (`low_light`, `color_quant`, `iso_noise`). Every parameter table cites
//! its source. Arithmetic follows the reference step by step (float64 where NumPy uses it,
//! float32 where the reference casts), and the final `np.uint8(...)` truncates, as there.
//!
//! Randomness is NumPy's legacy `np.random` stream ([`rng::Rng`], MT19937): the same seed draws
//! the same numbers in the same order as `np.random.seed(seed)` before the reference call, so
//! gaussian/shot/iso noise, dark, fog, snow, glass, motion and elastic are reproducible against
//! the peer. Two parts cannot follow the peer and are documented where they live:
//! * `impulse_noise`: skimage >= 0.19 draws from its own unseeded PCG64 generator, so only the
//!   statistics can match (we draw from the MT19937 stream with skimage's rule).
//! * `frost`: the reference blends one of five frost photographs shipped with the package; we
//!   generate frost textures procedurally ([`frost`]), calibrated to the photographs' channel
//!   means and spreads.
//!
//! Families: [`weather`] (brightness, dark, fog, snow, contrast), [`frost`], [`blur`] (defocus,
//! glass, motion, zoom, elastic), [`noise`] (gaussian, impulse, shot, iso), [`digital`]
//! (color_quant, pixelate, jpeg_compression, with [`jpeg`]); [`filters`] holds the shared scipy/OpenCV helpers.

pub mod blur;
pub mod digital;
pub mod filters;
pub mod frost;
pub mod jpeg;
pub mod noise;
pub mod rng;
pub mod weather;

use crate::error::{Error, Result};

/// The reference refuses images with a side under 32 pixels (imagecorruptions `corrupt`).
pub const MIN_SIDE: u32 = 32;

/// One RoboDepth corruption, named as in RoboDepth `docs/CREATE.md` and the RoboDrive data folders.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Kind {
    Brightness,
    Dark,
    Fog,
    Frost,
    Snow,
    Contrast,
    DefocusBlur,
    GlassBlur,
    MotionBlur,
    ZoomBlur,
    ElasticTransform,
    ColorQuant,
    GaussianNoise,
    ImpulseNoise,
    ShotNoise,
    IsoNoise,
    Pixelate,
    JpegCompression,
}

impl Kind {
    /// All 18, in RoboDepth's taxonomy order.
    pub const ALL: [Kind; 18] = [
        Kind::Brightness,
        Kind::Dark,
        Kind::Fog,
        Kind::Frost,
        Kind::Snow,
        Kind::Contrast,
        Kind::DefocusBlur,
        Kind::GlassBlur,
        Kind::MotionBlur,
        Kind::ZoomBlur,
        Kind::ElasticTransform,
        Kind::ColorQuant,
        Kind::GaussianNoise,
        Kind::ImpulseNoise,
        Kind::ShotNoise,
        Kind::IsoNoise,
        Kind::Pixelate,
        Kind::JpegCompression,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Kind::Brightness => "brightness",
            Kind::Dark => "dark",
            Kind::Fog => "fog",
            Kind::Frost => "frost",
            Kind::Snow => "snow",
            Kind::Contrast => "contrast",
            Kind::DefocusBlur => "defocus_blur",
            Kind::GlassBlur => "glass_blur",
            Kind::MotionBlur => "motion_blur",
            Kind::ZoomBlur => "zoom_blur",
            Kind::ElasticTransform => "elastic_transform",
            Kind::ColorQuant => "color_quant",
            Kind::GaussianNoise => "gaussian_noise",
            Kind::ImpulseNoise => "impulse_noise",
            Kind::ShotNoise => "shot_noise",
            Kind::IsoNoise => "iso_noise",
            Kind::Pixelate => "pixelate",
            Kind::JpegCompression => "jpeg_compression",
        }
    }

    /// The kind named `name` (exact, as in the RoboDrive folders); the error lists all 18.
    pub fn from_name(name: &str) -> Result<Kind> {
        Kind::ALL
            .into_iter()
            .find(|k| k.name() == name)
            .ok_or_else(|| Error::UnknownCorruption {
                name: name.to_string(),
                known: Kind::ALL.map(Kind::name).join(", "),
            })
    }

    /// Whether the result depends on the seed.
    pub fn is_random(self) -> bool {
        !matches!(
            self,
            Kind::Brightness
                | Kind::Contrast
                | Kind::DefocusBlur
                | Kind::ZoomBlur
                | Kind::ColorQuant
                | Kind::Pixelate
                | Kind::JpegCompression
        )
    }
}

impl std::fmt::Display for Kind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Refuses a severity outside 1..=5.
pub fn check_severity(severity: u8) -> Result<()> {
    if (1..=5).contains(&severity) {
        Ok(())
    } else {
        Err(Error::BadSeverity { severity })
    }
}

/// Applies `kind` at `severity` (1..=5) with the NumPy-compatible stream seeded by `seed`.
pub fn corrupt(
    img: &image::RgbImage,
    kind: Kind,
    severity: u8,
    seed: u64,
) -> Result<image::RgbImage> {
    check_severity(severity)?;
    let (w, h) = img.dimensions();
    if w < MIN_SIDE || h < MIN_SIDE {
        return Err(Error::ImageTooSmall {
            w,
            h,
            min: MIN_SIDE,
        });
    }
    let s = severity as usize - 1;
    let mut rng = rng::Rng::new(seed);
    let r = &mut rng;
    Ok(match kind {
        Kind::Brightness => weather::brightness(img, s),
        Kind::Dark => weather::dark(img, s, r),
        Kind::Fog => weather::fog(img, s, r),
        Kind::Frost => frost::frost(img, s, r),
        Kind::Snow => weather::snow(img, s, r),
        Kind::Contrast => weather::contrast(img, s),
        Kind::DefocusBlur => blur::defocus_blur(img, s),
        Kind::GlassBlur => blur::glass_blur(img, s, r),
        Kind::MotionBlur => blur::motion_blur(img, s, r),
        Kind::ZoomBlur => blur::zoom_blur(img, s),
        Kind::ElasticTransform => blur::elastic_transform(img, s, r),
        Kind::ColorQuant => digital::color_quant(img, s),
        Kind::GaussianNoise => noise::gaussian_noise(img, s, r),
        Kind::ImpulseNoise => noise::impulse_noise(img, s, r),
        Kind::ShotNoise => noise::shot_noise(img, s, r),
        Kind::IsoNoise => noise::iso_noise(img, s, r),
        Kind::Pixelate => digital::pixelate(img, s),
        Kind::JpegCompression => digital::jpeg_compression(img, s),
    })
}

/// An H x W x C float image, row-major HWC: the NumPy array the reference works on.
#[derive(Clone, Debug)]
pub struct Img {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub v: Vec<f64>,
}

impl Img {
    pub fn zeros(h: usize, w: usize, c: usize) -> Img {
        Img {
            h,
            w,
            c,
            v: vec![0.0; h * w * c],
        }
    }

    /// `np.array(img) / div` in float64 (a division, as NumPy does it, not a reciprocal product).
    pub fn from_rgb(img: &image::RgbImage, div: f64) -> Img {
        let (w, h) = img.dimensions();
        Img {
            h: h as usize,
            w: w as usize,
            c: 3,
            v: img.as_raw().iter().map(|&b| b as f64 / div).collect(),
        }
    }

    /// `np.uint8(np.clip(x, 0, 1) * 255)` after multiplying by `scale`: clip, then truncate.
    pub fn to_rgb(&self, scale: f64, clip_hi: f64) -> image::RgbImage {
        assert_eq!(self.c, 3, "to_rgb needs 3 channels, got {}", self.c);
        let bytes = self
            .v
            .iter()
            .map(|&v| (v.clamp(0.0, clip_hi) * scale) as u8)
            .collect();
        image::RgbImage::from_raw(self.w as u32, self.h as u32, bytes).expect("H x W x 3 buffer")
    }

    #[inline]
    pub fn get(&self, y: usize, x: usize, ch: usize) -> f64 {
        self.v[(y * self.w + x) * self.c + ch]
    }

    #[inline]
    pub fn set(&mut self, y: usize, x: usize, ch: usize, val: f64) {
        self.v[(y * self.w + x) * self.c + ch] = val;
    }

    /// `img[top:top + h, left:left + w]`.
    pub fn crop(&self, top: usize, left: usize, h: usize, w: usize) -> Img {
        let mut out = Img::zeros(h, w, self.c);
        for y in 0..h {
            let src = ((top + y) * self.w + left) * self.c;
            out.v[y * w * self.c..(y + 1) * w * self.c]
                .copy_from_slice(&self.v[src..src + w * self.c]);
        }
        out
    }

    /// Applies `f` to every value.
    pub fn map(mut self, mut f: impl FnMut(f64) -> f64) -> Img {
        self.v.iter_mut().for_each(|v| *v = f(*v));
        self
    }
}
