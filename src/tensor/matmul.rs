//! Matrix products on `Tensor`: `matmul` with batch broadcasting, a transposed second operand, fused
//! bias, activation and residual epilogues, and `linear` in PyTorch's [out, in] weight layout. The
//! builders choose the operands' [B, M, K] views (no copy where the kernel reads them in place).
//! The kernels: `crate::ops::matmul`.

use super::Tensor;
use crate::layout::broadcast_shapes;
use crate::layout::Layout;
use crate::ops::matmul::vec_ok;
use crate::ops::{Act, Epilogue, Op};

impl Tensor {
    /// a [.., M, K] @ b [.., K, N] with broadcast batch axes.
    #[track_caller]
    pub fn matmul(&self, b: &Tensor) -> Tensor {
        self.matmul_impl(b, None)
    }

    /// a @ b + bias, bias of shape `[N]`, fused into the kernel.
    #[track_caller]
    pub fn matmul_bias(&self, b: &Tensor, bias: &Tensor) -> Tensor {
        self.matmul_impl(b, Some(bias))
    }

    /// x [.., in] @ w^T + bias, with w [out, in] as PyTorch stores `nn.Linear`.
    #[track_caller]
    pub fn linear(&self, w: &Tensor, bias: Option<&Tensor>) -> Tensor {
        self.matmul_impl(&w.t(), bias)
    }

    /// gelu(a @ b + bias): one kernel where no gradient flows through it (inference), otherwise
    /// the product and a GELU node (whose backward needs the pre-activation).
    #[track_caller]
    pub fn matmul_gelu(&self, b: &Tensor, bias: Option<&Tensor>) -> Tensor {
        if crate::tensor::records_grad([Some(self), Some(b), bias].into_iter().flatten()) {
            return self.matmul_impl(b, bias).gelu();
        }
        self.matmul_epilogue(b, bias, Epilogue::act(Act::Gelu), None)
    }

    /// residual + a @ b (+ bias) in one kernel (the residual's gradient is the output's).
    #[track_caller]
    pub fn matmul_residual(&self, b: &Tensor, bias: Option<&Tensor>, residual: &Tensor) -> Tensor {
        self.matmul_epilogue(b, bias, Epilogue::RESIDUAL, Some(residual))
    }

    #[track_caller]
    fn matmul_impl(&self, b: &Tensor, bias: Option<&Tensor>) -> Tensor {
        self.matmul_epilogue(b, bias, Epilogue::NONE, None)
    }

    #[track_caller]
    fn matmul_epilogue(
        &self,
        b: &Tensor,
        bias: Option<&Tensor>,
        epi: Epilogue,
        residual: Option<&Tensor>,
    ) -> Tensor {
        let a = self;
        assert!(
            a.rank() >= 2 && b.rank() >= 2,
            "matmul needs matrices, got {:?} @ {:?}",
            a.shape(),
            b.shape()
        );
        let (m, k) = (a.dim(a.rank() - 2), a.dim(a.rank() - 1));
        let (k2, n) = (b.dim(b.rank() - 2), b.dim(b.rank() - 1));
        assert_eq!(
            k,
            k2,
            "matmul: inner dimensions differ in {:?} @ {:?}",
            a.shape(),
            b.shape()
        );
        let ba = &a.shape()[..a.rank() - 2];
        let bb = &b.shape()[..b.rank() - 2];
        let bs = broadcast_shapes(ba, bb).unwrap_or_else(|| {
            panic!(
                "matmul: batch shapes of {:?} and {:?} do not broadcast",
                a.shape(),
                b.shape()
            )
        });
        let batch: usize = bs.iter().product();
        let flat = |t: &Tensor, tb: &[usize], rows: usize, cols: usize| -> Tensor {
            if tb.iter().product::<usize>() == 1 {
                t.reshape(&[1, rows, cols]).contiguous()
            } else {
                let mut full = bs.clone();
                full.extend([rows, cols]);
                t.expand(&full).contiguous().reshape(&[batch, rows, cols])
            }
        };
        // A transposed view of contiguous data is read in place by the TRANS_B kernel.
        let trans_b = !b.is_contiguous() && b.t().is_contiguous();
        let b3 = if trans_b {
            flat(&b.t(), bb, n, k)
        } else {
            flat(b, bb, k, n)
        };
        // The VEC kernel (BT for a transposed B) reads any strided A in place (ASTRIDE); the
        // scalar kernels need it contiguous.
        let a3 = match vec_ok(b3.device(), b3.layout(), trans_b, n, k) {
            true => strided_a3(a, &bs, m, k).unwrap_or_else(|| flat(a, ba, m, k)),
            false => flat(a, ba, m, k),
        };
        let mut ins = vec![a3, b3];
        if let Some(bias) = bias {
            assert_eq!(
                bias.shape(),
                [n],
                "matmul bias must be [N] = [{n}], got {:?}",
                bias.shape()
            );
            ins.push(bias.compact());
        }
        let mut shape = bs;
        shape.extend([m, n]);
        if let Some(r) = residual {
            assert_eq!(
                r.shape(),
                &shape[..],
                "matmul residual must have the product's shape {shape:?}, got {:?}",
                r.shape()
            );
            ins.push(r.compact().reshape(&[batch, m, n]));
        }
        let out = Tensor::pending(
            a.device(),
            Op::Matmul {
                bias: bias.is_some(),
                trans_b,
                epi,
            },
            ins,
            &[batch, m, n],
        );
        out.reshape(&shape)
    }
}

/// `a` [.., M, K] as a [Ba, M, K] view of its own storage (no copy) when its strides are
/// non-negative and its batch axes are none, all 1, or the single broadcast batch axis.
fn strided_a3(a: &Tensor, bs: &[usize], m: usize, k: usize) -> Option<Tensor> {
    let l = a.layout();
    let r = a.rank();
    if l.strides.iter().any(|&s| s < 0) {
        return None;
    }
    let (sm, sk) = (l.strides[r - 2], l.strides[r - 1]);
    let batch_of_a: usize = a.shape()[..r - 2].iter().product();
    let (shape, strides) = if batch_of_a == 1 {
        (vec![1, m, k], vec![0, sm, sk])
    } else if r == 3 && bs == &a.shape()[..1] {
        (vec![a.dim(0), m, k], vec![l.strides[0], sm, sk])
    } else {
        return None;
    };
    let layout = Layout {
        shape,
        strides,
        offset: l.offset,
    };
    Some(a.view(Op::Reshape, layout))
}
