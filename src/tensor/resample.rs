//! Interpolation on `Tensor` with PyTorch's `F.interpolate` semantics (nearest, bilinear with
//! align_corners true or false, bicubic with A = -0.75 and clamped taps, antialiased), for both
//! `size` and `scale_factor`: two separable 1-D table passes, H then W. The tables and the kernel:
//! `crate::ops::resample`.

use super::Tensor;
use crate::error::Result;
use crate::ops::resample::{table_1d, Interp, Resize};
use crate::ops::{Op, ResampleTable};
use std::sync::Arc;

impl Tensor {
    /// Applies a 1-D table along `axis`.
    pub fn resample(&self, axis: usize, table: &Arc<ResampleTable>) -> Tensor {
        assert_eq!(
            self.dim(axis),
            table.in_len,
            "resample: axis {axis} of {:?} is not {}",
            self.shape(),
            table.in_len
        );
        let mut shape = self.shape().to_vec();
        shape[axis] = table.out_len;
        Tensor::pending(
            self.device(),
            Op::Resample {
                axis,
                table: table.clone(),
            },
            vec![self.contiguous()],
            &shape,
        )
    }

    /// `F.interpolate` on (B, C, H, W).
    pub fn interpolate(&self, mode: Interp, resize: Resize) -> Result<Tensor> {
        assert_eq!(
            self.rank(),
            4,
            "interpolate expects (B, C, H, W), got {:?}",
            self.shape()
        );
        let (h, w) = (self.dim(2), self.dim(3));
        let (oh, ow, sh, sw) = match resize {
            Resize::Size(oh, ow) => (oh, ow, None, None),
            Resize::Scale(sh, sw) => (
                (h as f64 * sh).floor() as usize,
                (w as f64 * sw).floor() as usize,
                Some(sh),
                Some(sw),
            ),
        };
        assert!(
            oh > 0 && ow > 0,
            "interpolate: output size {oh}x{ow} is empty"
        );
        let dev = self.device();
        // Tables carry their adjoint only where the resample records a gradient.
        let backward = crate::tensor::records_grad([self]);
        let mut y = self.clone();
        // One table per (mode, sizes, scale, adjoint), built and uploaded once per device.
        let table = |n: usize, on: usize, scale: Option<f64>| {
            let key = format!("resample {mode:?} {n}->{on} {scale:?} adjoint {backward}");
            dev.cached(&key, || {
                let (t, host) = table_1d(mode, n, on, scale);
                ResampleTable::new(dev, n, on, t, host, backward)
            })
        };
        if oh != h || sh.is_some() {
            y = y.resample(2, &*table(h, oh, sh)?);
        }
        if ow != w || sw.is_some() {
            y = y.resample(3, &*table(w, ow, sw)?);
        }
        Ok(y)
    }
}
