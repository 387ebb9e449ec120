//! Scale-invariant log loss on the valid ground-truth pixels (min < gt < max), the prediction first
//! resized to the ground truth (bilinear, align_corners=True, as the authors' runner does).
//! Paper (Eq. 3, AdaBins lambda 0.85): mean(g^2) - 0.85 mean(g)^2. Authors' code:
//! sqrt(mean(g^2) - 0.5 mean(g)^2). With g = log pred - log gt.
//! Shapes: pred (N, 1, h, w) depth in metres, gt (N, 1, H, W) with 0 where invalid.

use crate::error::Result;
use crate::ops::resample::{Interp, Resize};
use crate::tensor::Tensor;

#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SilogForm {
    /// mean(g^2) - lambda mean(g)^2
    Variance { lambda: f32 },
    /// sqrt(mean(g^2) - lambda mean(g)^2)
    Sqrt { lambda: f32 },
}

impl SilogForm {
    pub const PAPER: SilogForm = SilogForm::Variance { lambda: 0.85 };
    pub const REFERENCE: SilogForm = SilogForm::Sqrt { lambda: 0.5 };
}

/// 1 where min < gt < max, else 0.
pub fn valid_mask(gt: &Tensor, min: f32, max: f32) -> Result<Tensor> {
    let dev = gt.device();
    let lo = Tensor::scalar(dev, min)?;
    let hi = Tensor::scalar(dev, max)?;
    Ok(gt.gt(&lo).mul(&gt.lt(&hi)))
}

pub fn silog(pred: &Tensor, gt: &Tensor, min: f32, max: f32, form: SilogForm) -> Result<Tensor> {
    let (h, w) = (gt.dim(2), gt.dim(3));
    let pred = if pred.shape()[2..] == [h, w] {
        pred.clone()
    } else {
        pred.interpolate(
            Interp::Bilinear {
                align_corners: true,
            },
            Resize::Size(h, w),
        )?
    };
    let mask = valid_mask(gt, min, max)?;
    let one = Tensor::scalar(gt.device(), 1.0)?;
    // log of invalid ground truth would be -inf; those pixels are masked out, so read them as 1.
    let safe_gt = Tensor::where_(&mask, gt, &one);
    let g = pred.log().sub(&safe_gt.log()).mul(&mask);
    let count = mask.sum_all().maximum(&one);
    let mean_g = g.sum_all().div(&count);
    let mean_g2 = g.mul(&g).sum_all().div(&count);
    Ok(match form {
        SilogForm::Variance { lambda } => mean_g2.sub(&mean_g.mul(&mean_g).scale(lambda)),
        SilogForm::Sqrt { lambda } => mean_g2.sub(&mean_g.mul(&mean_g).scale(lambda)).sqrt(),
    })
}
