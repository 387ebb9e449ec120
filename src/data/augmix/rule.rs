//! The RoboDrive / RoboDepth training rule (toolkit FAQ Q7/Q17, T&C rule 2; RoboDepth and the RoboDrive toolkit): no evaluation
//! corruption, nor any atomic operation of one, may be used as a training augmentation.
//!
//! [`EVALUATION_CORRUPTIONS`] breaks each of the 18 corruptions into the atomic image operations of its recipe
//! (imagecorruptions 1.1 `corruptions.py` for 15 of them; RoboDepth `corruptions/utils.py` for dark,
//! color_quant and iso_noise). [`Op::atomic_parts`] does the same for the AugMix ops, and [`rule_violations`]
//! reports every shared atomic operation.
//!
//! Granularity: an atomic operation is a transformation applied *to the image* (a tone curve, a kernel family, a
//! warp, a codec, a noise model, an overlay), not a numerical building block used to implement one (clipping,
//! uint8 rounding, bilinear interpolation, the integer shifts that realise a motion-blur kernel, the Gaussian
//! that smooths elastic's displacement field). At the building-block level every op would collide, since all
//! of them clip and round. Judgement calls, stated so they can be revisited:
//! * Rotation, shear and translation: imagecorruptions >= 1.1 `elastic_transform` is a smooth displacement
//!   field only. Hendrycks' original ImageNet-C version first applied a random `cv2.warpAffine`, which would
//!   make all three atomic parts of it; RoboDepth's severities (alpha = 250 * [.05 .. .12]) are the 1.1 version.
//!   zoom_blur scales isotropically (no rotation or shear), and its average of copies is a blur.
//! * Sharpness: Pillow's fixed 3x3 SMOOTH kernel blended with the image; at DINO-SD's severity 3 the factor is
//!   0.118..0.64, i.e. a mild blur. No corruption uses that kernel (defocus: disk r >= 3; glass: Gaussian
//!   sigma >= 0.7 plus pixel shuffles; motion: line kernel; zoom: scaled copies), so it is kept distinct, but it
//!   is the closest call: augmentations.py marks sharpness as overlapping ImageNet-C. DINO-SD trained with it and
//!   its entry was accepted.
//! * Autocontrast is a linear intensity stretch, which is the linear part of dark's `imadjust`, of contrast's
//!   blend with the mean, and of fog's final rescale; posterize *is* color_quant. Both are excluded.

use super::Op;

/// One atomic image operation.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Atomic {
    /// Add a constant to the HSV value channel (brightness).
    HsvValueShift,
    /// Affine intensity map `a x + b` per channel: contrast's blend with the mean, imadjust's range map, fog's and
    /// frost's rescaling, autocontrast's stretch.
    LinearIntensityScale,
    /// Power-law tone curve (dark: imadjust gamma = 2).
    GammaCurve,
    /// Drop low bits of each channel (color_quant = `ImageOps.posterize`).
    BitQuantization,
    /// Lossy DCT codec round trip (jpeg_compression).
    JpegCodec,
    /// Box-filter downsampling then nearest upsampling (pixelate).
    BoxDownUpsample,
    /// Convolution with an anti-aliased disk (defocus_blur).
    DiskBlur,
    /// Convolution with a Gaussian (glass_blur; also defocus's alias blur).
    GaussianBlur,
    /// Random local pixel swaps (glass_blur).
    LocalPixelShuffle,
    /// Convolution with a 1-D line kernel at an angle (motion_blur; snow's flakes).
    LineBlur,
    /// Isotropic scaling about the centre (zoom_blur's and snow's clipped_zoom).
    IsotropicZoom,
    /// Averaging several transformed copies of the image (zoom_blur).
    AverageOfCopies,
    /// Smooth random per-pixel displacement field (elastic_transform).
    ElasticDisplacement,
    /// Additive Gaussian noise (gaussian_noise, iso_noise, dark).
    GaussianNoise,
    /// Poisson photon noise (shot_noise, iso_noise, dark).
    PoissonNoise,
    /// Salt-and-pepper noise (impulse_noise).
    ImpulseNoise,
    /// Additive plasma-fractal haze (fog).
    FractalOverlay,
    /// Blend with a texture photograph (frost).
    TextureOverlay,
    /// Additive synthetic particle layer (snow).
    ParticleOverlay,
    /// `max(x, 1.5 gray + 0.5)` lightening blend with the grayscale image (snow).
    GrayscaleLighten,
    /// Image-adaptive histogram-equalising LUT (equalize).
    HistogramEqualization,
    /// Inversion of the values above a threshold (solarize).
    Solarization,
    /// Rotation about the centre (rotate).
    Rotation,
    /// Shear along one axis (shear_x, shear_y).
    Shear,
    /// Whole-image shift with black fill (translate_x, translate_y).
    Translation,
    /// Blend with Pillow's fixed 3x3 SMOOTH filter (sharpness).
    Smooth3x3Blend,
}

use Atomic::*;

/// The 18 RoboDepth evaluation corruptions (RoboDepth and the RoboDrive toolkit) and the atomic operations of each recipe.
pub const EVALUATION_CORRUPTIONS: [(&str, &[Atomic]); 18] = [
    ("brightness", &[HsvValueShift]),
    (
        "dark",
        &[
            LinearIntensityScale,
            GammaCurve,
            PoissonNoise,
            GaussianNoise,
        ],
    ),
    ("fog", &[FractalOverlay, LinearIntensityScale]),
    ("frost", &[TextureOverlay, LinearIntensityScale]),
    (
        "snow",
        &[
            ParticleOverlay,
            IsotropicZoom,
            LineBlur,
            GrayscaleLighten,
            LinearIntensityScale,
        ],
    ),
    ("contrast", &[LinearIntensityScale]),
    ("defocus_blur", &[DiskBlur, GaussianBlur]),
    ("glass_blur", &[GaussianBlur, LocalPixelShuffle]),
    ("motion_blur", &[LineBlur]),
    ("zoom_blur", &[IsotropicZoom, AverageOfCopies]),
    ("elastic_transform", &[ElasticDisplacement]),
    ("color_quant", &[BitQuantization]),
    ("gaussian_noise", &[GaussianNoise]),
    ("impulse_noise", &[ImpulseNoise]),
    ("shot_noise", &[PoissonNoise]),
    ("iso_noise", &[PoissonNoise, GaussianNoise]),
    ("pixelate", &[BoxDownUpsample]),
    ("jpeg_compression", &[JpegCodec]),
];

impl Op {
    /// The atomic image operations this AugMix op performs.
    pub fn atomic_parts(self) -> &'static [Atomic] {
        match self {
            Op::Autocontrast => &[LinearIntensityScale],
            Op::Equalize => &[HistogramEqualization],
            Op::Posterize => &[BitQuantization],
            Op::Rotate => &[Rotation],
            Op::Solarize => &[Solarization],
            Op::ShearX | Op::ShearY => &[Shear],
            Op::TranslateX | Op::TranslateY => &[Translation],
            Op::Sharpness => &[Smooth3x3Blend],
        }
    }
}

/// A training op that breaks the rule: it is `corruption` itself, or shares `atomic` with it.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Violation {
    pub op: Op,
    pub corruption: &'static str,
    pub atomic: Option<Atomic>,
}

/// Every (op, corruption) pair in `ops` that the rule forbids; empty when the list is allowed.
pub fn rule_violations(ops: &[Op]) -> Vec<Violation> {
    let mut out = Vec::new();
    for &op in ops {
        for (corruption, parts) in EVALUATION_CORRUPTIONS {
            if op.name() == corruption {
                out.push(Violation {
                    op,
                    corruption,
                    atomic: None,
                });
            }
            for &atomic in op.atomic_parts().iter().filter(|a| parts.contains(a)) {
                out.push(Violation {
                    op,
                    corruption,
                    atomic: Some(atomic),
                });
            }
        }
    }
    out
}
