//! Element-wise ops on `Tensor`: unary functions (and their derivative nodes), binary ops with
//! NumPy broadcasting, comparisons to 0/1 masks, `where`, seeded random fills. The kernels they
//! record: `crate::ops::elementwise`.

use super::Tensor;
use crate::layout::broadcast_shapes;
use crate::ops::{BinaryOp, Op, UnaryOp};

impl Tensor {
    pub fn unary(&self, u: UnaryOp) -> Tensor {
        Tensor::pending(
            self.device(),
            Op::Unary(u),
            vec![self.clone()],
            self.shape(),
        )
    }
    pub fn exp(&self) -> Tensor {
        self.unary(UnaryOp::Exp)
    }
    pub fn log(&self) -> Tensor {
        self.unary(UnaryOp::Log)
    }
    pub fn sqrt(&self) -> Tensor {
        self.unary(UnaryOp::Sqrt)
    }
    pub fn rsqrt(&self) -> Tensor {
        self.unary(UnaryOp::Rsqrt)
    }
    pub fn abs(&self) -> Tensor {
        self.unary(UnaryOp::Abs)
    }
    pub fn neg(&self) -> Tensor {
        self.unary(UnaryOp::Neg)
    }
    pub fn relu(&self) -> Tensor {
        self.unary(UnaryOp::Relu)
    }
    pub fn sigmoid(&self) -> Tensor {
        self.unary(UnaryOp::Sigmoid)
    }
    pub fn tanh(&self) -> Tensor {
        self.unary(UnaryOp::Tanh)
    }
    /// Exact (erf) GELU, as `nn.GELU()` and DINOv2's MLP.
    pub fn gelu(&self) -> Tensor {
        self.unary(UnaryOp::Gelu)
    }
    pub fn sin(&self) -> Tensor {
        self.unary(UnaryOp::Sin)
    }
    pub fn cos(&self) -> Tensor {
        self.unary(UnaryOp::Cos)
    }
    /// a * x + b
    pub fn affine(&self, a: f32, b: f32) -> Tensor {
        self.unary(UnaryOp::Affine(a, b))
    }
    pub fn scale(&self, a: f32) -> Tensor {
        self.affine(a, 0.0)
    }
    pub fn add_scalar(&self, b: f32) -> Tensor {
        self.affine(1.0, b)
    }
    pub fn powf(&self, p: f32) -> Tensor {
        self.unary(UnaryOp::PowScalar(p))
    }
    pub fn clamp(&self, lo: f32, hi: f32) -> Tensor {
        self.unary(UnaryOp::Clamp(lo, hi))
    }

    /// Broadcasting binary op.
    #[track_caller]
    pub fn binary(&self, op: BinaryOp, other: &Tensor) -> Tensor {
        let shape = broadcast_shapes(self.shape(), other.shape()).unwrap_or_else(|| {
            panic!(
                "{}: shapes {:?} and {:?} do not broadcast",
                op.name(),
                self.shape(),
                other.shape()
            )
        });
        let a = self.expand(&shape);
        let b = other.expand(&shape);
        Tensor::pending(self.device(), Op::Binary(op), vec![a, b], &shape)
    }
    #[track_caller]
    pub fn add(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Add, o)
    }
    #[track_caller]
    pub fn sub(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Sub, o)
    }
    #[track_caller]
    pub fn mul(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Mul, o)
    }
    #[track_caller]
    pub fn div(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Div, o)
    }
    #[track_caller]
    pub fn pow(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Pow, o)
    }
    #[track_caller]
    pub fn maximum(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Maximum, o)
    }
    #[track_caller]
    pub fn minimum(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Minimum, o)
    }
    #[track_caller]
    pub fn lt(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Lt, o)
    }
    #[track_caller]
    pub fn le(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Le, o)
    }
    #[track_caller]
    pub fn gt(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Gt, o)
    }
    #[track_caller]
    pub fn ge(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Ge, o)
    }
    #[track_caller]
    pub fn eq(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Eq, o)
    }
    #[track_caller]
    pub fn ne(&self, o: &Tensor) -> Tensor {
        self.binary(BinaryOp::Ne, o)
    }

    /// `mask != 0 ? a : b`, all three broadcast together.
    #[track_caller]
    pub fn where_(mask: &Tensor, a: &Tensor, b: &Tensor) -> Tensor {
        let s = broadcast_shapes(mask.shape(), a.shape())
            .and_then(|s| broadcast_shapes(&s, b.shape()))
            .unwrap_or_else(|| {
                panic!(
                    "where: shapes {:?}, {:?}, {:?} do not broadcast",
                    mask.shape(),
                    a.shape(),
                    b.shape()
                )
            });
        let ins = vec![mask.expand(&s), a.expand(&s), b.expand(&s)];
        Tensor::pending(a.device(), Op::Where, ins, &s)
    }

    /// g * f'(x) for the backward of unary op `u`.
    pub(crate) fn unary_grad(u: UnaryOp, x: &Tensor, g: &Tensor) -> Tensor {
        assert_eq!(x.shape(), g.shape(), "unary_grad shapes");
        Tensor::pending(
            x.device(),
            Op::UnaryGrad(u),
            vec![x.clone(), g.clone()],
            x.shape(),
        )
    }
}
