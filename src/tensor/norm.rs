//! Softmax over the last axis, fused LayerNorm (forward and input gradient) and BatchNorm (composed
//! from primitives, so its backward comes from theirs). The kernels: `crate::ops::norm`.

use super::Tensor;
use crate::ops::Op;

impl Tensor {
    /// Max-subtracted softmax over the last axis.
    pub fn softmax(&self) -> Tensor {
        Tensor::pending(
            self.device(),
            Op::Softmax,
            vec![self.contiguous()],
            self.shape(),
        )
    }

    /// Softmax over the first `n` entries of each last-axis row, zeros in the rest.
    pub(crate) fn softmax_prefix(&self, n: usize) -> Tensor {
        let d = *self.shape().last().expect("softmax of a scalar");
        assert!(n >= 1 && n <= d, "softmax_prefix: {n} of rows of {d}");
        Tensor::pending(
            self.device(),
            Op::SoftmaxPrefix { n },
            vec![self.contiguous()],
            self.shape(),
        )
    }

    /// LayerNorm over the last axis with optional affine weight and bias of shape `[D]`.
    #[track_caller]
    pub fn layer_norm(&self, weight: Option<&Tensor>, bias: Option<&Tensor>, eps: f32) -> Tensor {
        let d = *self.shape().last().expect("layer_norm of a scalar");
        let mut ins = vec![self.compact()];
        match (weight, bias) {
            (Some(w), Some(b)) => {
                assert!(
                    w.shape() == [d] && b.shape() == [d],
                    "layer_norm: weight {:?} / bias {:?} for D = {d}",
                    w.shape(),
                    b.shape()
                );
                ins.push(w.compact());
                ins.push(b.compact());
            }
            (None, None) => {}
            _ => panic!("layer_norm: give both weight and bias or neither"),
        }
        Tensor::pending(self.device(), Op::LayerNorm { eps }, ins, self.shape())
    }

    /// BatchNorm2d over (B, C, H, W). Training: batch statistics (biased variance, as PyTorch uses to
    /// normalise; over every rank's batch in a data-parallel group, as SyncBatchNorm) and returns them for the caller's running-average update; eval: the given running
    /// statistics.
    pub fn batch_norm(
        &self,
        weight: &Tensor,
        bias: &Tensor,
        running: Option<(&Tensor, &Tensor)>,
        eps: f32,
    ) -> (Tensor, Tensor, Tensor) {
        assert_eq!(
            self.rank(),
            4,
            "batch_norm expects (B, C, H, W), got {:?}",
            self.shape()
        );
        let c = self.dim(1);
        let (mean, var) = match running {
            Some((m, v)) => (m.reshape(&[1, c, 1, 1]), v.reshape(&[1, c, 1, 1])),
            // Over the whole data-parallel group's batch where there is one (SyncBN): sums over
            // the ranks, divided by the group's element count.
            None => {
                let count = (self.numel() / c * self.device().collective().size()) as f32;
                let m = self.sum(&[0, 2, 3], true).all_reduce().scale(1.0 / count);
                let d = self.sub(&m);
                let var = d.mul(&d).sum(&[0, 2, 3], true).all_reduce();
                (m, var.scale(1.0 / count))
            }
        };
        let y = self.sub(&mean).mul(&var.add_scalar(eps).rsqrt());
        let y = y
            .mul(&weight.reshape(&[1, c, 1, 1]))
            .add(&bias.reshape(&[1, c, 1, 1]));
        (y, mean.reshape(&[c]), var.reshape(&[c]))
    }
}
