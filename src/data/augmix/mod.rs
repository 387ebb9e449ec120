//! AugMix (Hendrycks et al. 2020) as DINO-SD trains with it: google-research/augmix `augmentations.py` and
//! `augment_and_mix.py`, in the variant DINO-SD ships (`augmentation/augmentations.py`, `augmix.py`,
//! `config.py`).
//!
//! * [`ops`]: the Pillow image ops, bit-exact.
//! * [`Op`]: one augmentation with its level sampling (`int_parameter`, `float_parameter`, `sample_level`, the
//!   random sign), exactly as augmentations.py draws them, in the same order.
//! * [`AugMix`]: `width` chains of 1..=3 random ops, mixed with Dirichlet(alpha) weights and blended with the
//!   original by m ~ Beta(alpha, alpha). The clean form mixes float [0, 1] images; `reference_quirks` reproduces
//!   the authors' code (swapped MEAN/STD normalisation written straight to uint8).
//! * [`rule`]: the RoboDrive rule that no training op may be an evaluation corruption or a part of one.
//!
//! Images are `image::RgbImage` (H x W x 3 u8, row-major HWC); float outputs are HWC f32 in [0, 1].

pub mod ops;
pub mod rule;

use crate::error::{Error, Result};
use crate::rng::Rng;
use image::RgbImage;

/// augmentations.py's `PARAMETER_MAX`: levels are expressed on a 0..10 scale.
const PARAMETER_MAX: f64 = 10.0;

/// DINO-SD `augmentation/config.py`: MEAN and STD are swapped relative to ImageNet's (0.485, 0.456, 0.406) /
/// (0.229, 0.224, 0.225). Only the `reference_quirks` path uses them.
pub const QUIRK_MEAN: [f64; 3] = [0.229, 0.224, 0.225];
pub const QUIRK_STD: [f64; 3] = [0.485, 0.456, 0.406];

/// augmentations.py `int_parameter`: `int(level * maxval / 10)` (truncation toward zero).
pub fn int_parameter(level: f64, maxval: f64) -> i32 {
    (level * maxval / PARAMETER_MAX) as i32
}

/// augmentations.py `float_parameter`: `level * maxval / 10`.
pub fn float_parameter(level: f64, maxval: f64) -> f64 {
    level * maxval / PARAMETER_MAX
}

/// augmentations.py `sample_level`: `np.random.uniform(low=0.1, high=n)`.
pub fn sample_level(n: f64, rng: &mut Rng) -> f64 {
    rng.uniform_range(0.1, n)
}

/// augmentations.py's random sign: `if np.random.uniform() > 0.5: v = -v`.
pub fn random_sign<T: std::ops::Neg<Output = T>>(v: T, rng: &mut Rng) -> T {
    if rng.uniform() > 0.5 {
        -v
    } else {
        v
    }
}

/// DINO-SD's translate offset: `int(np.random.uniform(0.1, severity / 10) * size / 5)` pixels (DINO-SD augmentation/augmentations.py;
/// the original AugMix uses `int_parameter(sample_level(severity), IMAGE_SIZE / 3)`).
pub fn dino_sd_translate_pixels(severity: u32, size: u32, rng: &mut Rng) -> i32 {
    (rng.uniform_range(0.1, severity as f64 / PARAMETER_MAX) * size as f64 / 5.0) as i32
}

/// One AugMix augmentation. `name()` is the augmentations.py function name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Op {
    Autocontrast,
    Equalize,
    Posterize,
    Rotate,
    Solarize,
    ShearX,
    ShearY,
    TranslateX,
    TranslateY,
    Sharpness,
}

/// DINO-SD `augmentations.py` `augs`, in its order (no autocontrast or posterize; sharpness added).
pub const DINO_SD_OPS: [Op; 8] = [
    Op::Equalize,
    Op::Rotate,
    Op::Solarize,
    Op::ShearX,
    Op::ShearY,
    Op::TranslateX,
    Op::TranslateY,
    Op::Sharpness,
];

impl Op {
    pub const ALL: [Op; 10] = [
        Op::Autocontrast,
        Op::Equalize,
        Op::Posterize,
        Op::Rotate,
        Op::Solarize,
        Op::ShearX,
        Op::ShearY,
        Op::TranslateX,
        Op::TranslateY,
        Op::Sharpness,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Op::Autocontrast => "autocontrast",
            Op::Equalize => "equalize",
            Op::Posterize => "posterize",
            Op::Rotate => "rotate",
            Op::Solarize => "solarize",
            Op::ShearX => "shear_x",
            Op::ShearY => "shear_y",
            Op::TranslateX => "translate_x",
            Op::TranslateY => "translate_y",
            Op::Sharpness => "sharpness",
        }
    }

    pub fn from_name(name: &str) -> Result<Op> {
        Op::ALL
            .into_iter()
            .find(|op| op.name() == name)
            .ok_or_else(|| {
                let known: Vec<&str> = Op::ALL.iter().map(|op| op.name()).collect();
                Error::Config(format!(
                    "unknown AugMix op {name:?}; known ops: {}",
                    known.join(", ")
                ))
            })
    }

    /// The op at a level sampled for `severity` (1..=10), drawing from `rng` as DINO-SD's augmentations.py does.
    pub fn apply(self, img: &RgbImage, severity: u32, rng: &mut Rng) -> RgbImage {
        let sev = severity as f64;
        match self {
            Op::Autocontrast => ops::autocontrast(img),
            Op::Equalize => ops::equalize(img),
            Op::Posterize => {
                ops::posterize(img, (4 - int_parameter(sample_level(sev, rng), 4.0)) as u32)
            }
            Op::Rotate => {
                let degrees = random_sign(int_parameter(sample_level(sev, rng), 30.0), rng);
                ops::rotate(img, degrees as f64)
            }
            Op::Solarize => ops::solarize(img, 256 - int_parameter(sample_level(sev, rng), 256.0)),
            Op::ShearX => ops::shear_x(
                img,
                random_sign(float_parameter(sample_level(sev, rng), 0.3), rng),
            ),
            Op::ShearY => ops::shear_y(
                img,
                random_sign(float_parameter(sample_level(sev, rng), 0.3), rng),
            ),
            Op::TranslateX => ops::translate_x(
                img,
                random_sign(dino_sd_translate_pixels(severity, img.width(), rng), rng),
            ),
            Op::TranslateY => ops::translate_y(
                img,
                random_sign(dino_sd_translate_pixels(severity, img.height(), rng), rng),
            ),
            Op::Sharpness => {
                ops::sharpness(img, float_parameter(sample_level(sev, rng), 1.8) + 0.1)
            }
        }
    }
}

/// The sampled mixing coefficients: chain weights w ~ Dirichlet(alpha) and the blend m ~ Beta(alpha, alpha),
/// rounded to f32 as augmix.py's `np.float32(...)` does.
#[derive(Clone, Debug, PartialEq)]
pub struct Mixing {
    pub weights: Vec<f32>,
    pub m: f32,
}

/// AugMix configuration. [`AugMix::paper`] (the default) and [`AugMix::reference`] are the two recipes.
#[derive(Clone, Debug, PartialEq)]
pub struct AugMix {
    /// Number of chains: 3 in the paper, 2 in DINO-SD's code.
    pub width: usize,
    /// Ops per chain; -1 draws U{1, 2, 3} per chain.
    pub depth: i32,
    /// 1..=10; DINO-SD uses 3.
    pub severity: u32,
    /// Dirichlet and Beta concentration.
    pub alpha: f32,
    pub ops: Vec<Op>,
    /// Reproduce augmix.py's output bytes: normalise with the swapped MEAN/STD and write the normalised mix to
    /// uint8 (`clip(mixed * 255).astype(uint8)`), a contrast-stretched image (DINO-SD augmentation/augmix.py).
    pub reference_quirks: bool,
}

impl Default for AugMix {
    fn default() -> Self {
        AugMix::paper()
    }
}

impl AugMix {
    /// The paper's AugMix on DINO-SD's op list: width 3, depth U{1,2,3}, severity 3, alpha 1, clean mixing.
    pub fn paper() -> Self {
        AugMix {
            width: 3,
            depth: -1,
            severity: 3,
            alpha: 1.0,
            ops: DINO_SD_OPS.to_vec(),
            reference_quirks: false,
        }
    }

    /// DINO-SD's code: width 2 and the MEAN/STD quirk.
    pub fn reference() -> Self {
        AugMix {
            width: 2,
            reference_quirks: true,
            ..AugMix::paper()
        }
    }

    /// Checks the configuration; `apply` panics on one that fails this.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(format!("augmix: {m}")));
        if self.width == 0 {
            return bad("width must be at least 1 (3 in the paper, 2 in DINO-SD's code)".into());
        }
        if self.depth == 0 || self.depth < -1 {
            return bad(format!(
                "depth {} must be -1 (random 1..=3) or a positive count",
                self.depth
            ));
        }
        if !(1..=10).contains(&self.severity) {
            return bad(format!(
                "severity {} must be in 1..=10 (DINO-SD uses 3)",
                self.severity
            ));
        }
        if !(self.alpha > 0.0 && self.alpha.is_finite()) {
            return bad(format!(
                "alpha {} must be positive (1.0 in the paper)",
                self.alpha
            ));
        }
        if self.ops.is_empty() {
            return bad("the op list is empty".into());
        }
        Ok(())
    }

    /// augmix.py: `ws = float32(dirichlet([alpha] * width))`, then `m = float32(beta(alpha, alpha))`.
    pub fn sample_mixing(&self, rng: &mut Rng) -> Mixing {
        let alpha = self.alpha as f64;
        let weights = rng
            .dirichlet(&vec![alpha; self.width])
            .into_iter()
            .map(|w| w as f32)
            .collect();
        let m = rng.beta(alpha, alpha) as f32;
        Mixing { weights, m }
    }

    /// One chain: depth (or U{1,2,3}) ops, each chosen uniformly from `ops` and applied in sequence.
    pub fn chain(&self, img: &RgbImage, rng: &mut Rng) -> RgbImage {
        let depth = if self.depth > 0 {
            self.depth as i64
        } else {
            rng.int_range(1, 4)
        };
        let mut out = img.clone();
        for _ in 0..depth {
            out = rng.choice(&self.ops).apply(&out, self.severity, rng);
        }
        out
    }

    /// Draws the mixing, then the chains, in augmix.py's order (after checking the settings: the
    /// fields are public, so a caller may have changed them since `validate`).
    fn sample(&self, img: &RgbImage, rng: &mut Rng) -> Result<(Mixing, Vec<RgbImage>)> {
        self.validate()?;
        let mixing = self.sample_mixing(rng);
        let chains = (0..self.width).map(|_| self.chain(img, rng)).collect();
        Ok((mixing, chains))
    }

    /// One AugMix sample of `img`, as 8-bit RGB; an error if the settings are invalid.
    pub fn apply(&self, img: &RgbImage, rng: &mut Rng) -> Result<RgbImage> {
        let (mixing, chains) = self.sample(img, rng)?;
        Ok(self.mix(img, &chains, &mixing))
    }

    /// One AugMix sample as HWC f32 in [0, 1]: unquantised in the clean form, the uint8 result / 255 with quirks.
    pub fn apply_f32(&self, img: &RgbImage, rng: &mut Rng) -> Result<Vec<f32>> {
        let (mixing, chains) = self.sample(img, rng)?;
        Ok(if self.reference_quirks {
            mix_reference(img, &chains, &mixing)
                .iter()
                .map(|&v| v as f32 / 255.0)
                .collect()
        } else {
            mix_clean_f32(img, &chains, &mixing)
        })
    }

    /// Mixes given chains with given coefficients (the deterministic half of `apply`).
    pub fn mix(&self, img: &RgbImage, chains: &[RgbImage], mixing: &Mixing) -> RgbImage {
        if self.reference_quirks {
            mix_reference(img, chains, mixing)
        } else {
            let v = mix_clean_f32(img, chains, mixing);
            let bytes = v
                .iter()
                .map(|&x| (x * 255.0).round().clamp(0.0, 255.0) as u8)
                .collect();
            RgbImage::from_raw(img.width(), img.height(), bytes).expect("same size as the input")
        }
    }
}

fn check_mix_inputs(img: &RgbImage, chains: &[RgbImage], mixing: &Mixing) {
    assert_eq!(
        chains.len(),
        mixing.weights.len(),
        "augmix: {} chains but {} weights",
        chains.len(),
        mixing.weights.len()
    );
    for c in chains {
        assert_eq!(
            c.dimensions(),
            img.dimensions(),
            "augmix: chain image size differs from the input's"
        );
    }
}

/// The clean AugMix form on float images: `(1 - m) x + m sum_i w_i chain_i`, x and chains as u8 / 255.
pub fn mix_clean_f32(img: &RgbImage, chains: &[RgbImage], mixing: &Mixing) -> Vec<f32> {
    check_mix_inputs(img, chains, mixing);
    let m = mixing.m;
    (0..img.as_raw().len())
        .map(|i| {
            let mix: f32 = chains
                .iter()
                .zip(&mixing.weights)
                .map(|(c, &w)| w * (c.as_raw()[i] as f32 / 255.0))
                .sum();
            (1.0 - m) * (img.as_raw()[i] as f32 / 255.0) + m * mix
        })
        .collect()
}

/// augmix.py's `normalize` with config.py's swapped constants, float64.
fn quirk_normalize(v: f64, channel: usize) -> f64 {
    (v - QUIRK_MEAN[channel]) / QUIRK_STD[channel]
}

/// augmix.py's mixing bit for bit: float32 image and mix accumulator, float64 normalisation, float32 `m * mix`,
/// float64 sum, then `clip(mixed * 255, 0, 255).astype(uint8)` (truncation) with no un-normalisation.
pub fn mix_reference(img: &RgbImage, chains: &[RgbImage], mixing: &Mixing) -> RgbImage {
    check_mix_inputs(img, chains, mixing);
    let m = mixing.m;
    let bytes = (0..img.as_raw().len())
        .map(|i| {
            let c = i % 3;
            let mut mix = 0f32;
            for (chain, &w) in chains.iter().zip(&mixing.weights) {
                let aug = chain.as_raw()[i] as f64 / 255.0;
                mix = (mix as f64 + w as f64 * quirk_normalize(aug, c)) as f32;
            }
            let x = img.as_raw()[i] as f32 / 255.0;
            let mixed = (1.0 - m) as f64 * quirk_normalize(x as f64, c) + (m * mix) as f64;
            (mixed * 255.0).clamp(0.0, 255.0) as u8
        })
        .collect();
    RgbImage::from_raw(img.width(), img.height(), bytes).expect("same size as the input")
}
