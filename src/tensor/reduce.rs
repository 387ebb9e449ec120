//! Reductions on `Tensor`: sum, mean and max over any set of axes or over everything. The kernel
//! reduces the trailing axes of a view, so other axis sets are permuted to the end first (a view, no
//! copy). The kernel: `crate::ops::reduce`.

use super::Tensor;
use crate::ops::{Op, ReduceOp};

impl Tensor {
    #[track_caller]
    fn reduce(&self, op: ReduceOp, axes: &[usize], keepdim: bool) -> Tensor {
        let r = self.rank();
        let mut axes = axes.to_vec();
        axes.sort_unstable();
        axes.dedup();
        assert!(
            axes.iter().all(|&a| a < r),
            "reduce over axes {axes:?} of {:?}",
            self.shape()
        );
        // Reduced trailing axes first (contiguous rows), then the rest of the axes over the
        // smaller result: a conv bias gradient (sum over B, H, W) walks rows of H x W instead of
        // one thread per channel striding over the whole tensor.
        let tail = (0..r).rev().take_while(|a| axes.contains(a)).count();
        if tail > 0 && tail < axes.len() {
            let first: Vec<usize> = (r - tail..r).collect();
            let rest: Vec<usize> = axes[..axes.len() - tail].to_vec();
            let out = self.reduce(op, &first, false).reduce(op, &rest, false);
            if !keepdim {
                return out;
            }
            let ks: Vec<usize> = (0..r)
                .map(|a| if axes.contains(&a) { 1 } else { self.dim(a) })
                .collect();
            return out.reshape(&ks);
        }
        let kept: Vec<usize> = (0..r).filter(|a| !axes.contains(a)).collect();
        let perm: Vec<usize> = kept.iter().chain(axes.iter()).copied().collect();
        let v = if perm.iter().enumerate().all(|(i, &p)| i == p) {
            self.clone()
        } else {
            self.permute(&perm)
        };
        let out_shape: Vec<usize> = kept.iter().map(|&a| self.dim(a)).collect();
        let out = Tensor::pending(
            self.device(),
            Op::Reduce {
                op,
                axes: axes.len(),
            },
            vec![v],
            &out_shape,
        );
        if keepdim {
            let ks: Vec<usize> = (0..r)
                .map(|a| if axes.contains(&a) { 1 } else { self.dim(a) })
                .collect();
            out.reshape(&ks)
        } else {
            out
        }
    }

    /// The element-wise sum of this tensor over the ranks of the device's data-parallel group
    /// (itself in a group of one); differentiable.
    pub fn all_reduce(&self) -> Tensor {
        if self.device().collective().size() == 1 {
            return self.clone();
        }
        let x = self.contiguous();
        Tensor::pending(self.device(), Op::AllReduce, vec![x], self.shape())
    }

    pub fn sum(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce(ReduceOp::Sum, axes, keepdim)
    }
    pub fn max(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce(ReduceOp::Max, axes, keepdim)
    }
    pub fn mean(&self, axes: &[usize], keepdim: bool) -> Tensor {
        let count: usize = axes.iter().map(|&a| self.dim(a)).product();
        self.sum(axes, keepdim).scale(1.0 / count as f32)
    }
    pub fn sum_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.sum(&axes, false)
    }
    pub fn mean_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.mean(&axes, false)
    }
    pub fn max_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.max(&axes, false)
    }

    /// Sums a broadcast result back to `shape` (the adjoint of `expand`).
    #[track_caller]
    pub fn sum_to_shape(&self, shape: &[usize]) -> Tensor {
        if self.shape() == shape {
            return self.clone();
        }
        let lead = self.rank() - shape.len();
        let axes: Vec<usize> = (0..self.rank())
            .filter(|&i| i < lead || (shape[i - lead] == 1 && self.dim(i) != 1))
            .collect();
        self.sum(&axes, true).reshape(shape)
    }
}
