//! The op vocabulary. `Op` is the one identity of every graph node: the executor (`tensor::exec`) and
//! the backward table (`autodiff`) match it exhaustively, so a new op does not compile until it has a
//! kernel, a backward rule (or an explicit "not differentiable" arm) and a name.
//!
//! Builders live in one file per family and only record nodes; nothing runs until a tensor is realized.

pub mod attention;
pub mod conv;
pub mod elementwise;
pub mod matmul;
pub mod norm;
pub mod reduce;
pub mod resample;
pub mod shape;

use crate::layout::Layout;
use std::sync::Arc;

/// What a kernel reads: a realized buffer and the layout of the view of it that the op reads.
/// Encoders take these (and write one contiguous output buffer); they never see a `Tensor`.
#[derive(Clone, Debug)]
pub(crate) struct Operand {
    pub buffer: wgpu::Buffer,
    pub layout: Layout,
}

impl Operand {
    pub fn buffer(&self) -> &wgpu::Buffer {
        &self.buffer
    }
    pub fn layout(&self) -> &Layout {
        &self.layout
    }
    pub fn shape(&self) -> &[usize] {
        &self.layout.shape
    }
    pub fn rank(&self) -> usize {
        self.layout.shape.len()
    }
    pub fn dim(&self, i: usize) -> usize {
        self.layout.shape[i]
    }
    pub fn numel(&self) -> usize {
        self.layout.numel()
    }
    pub fn is_contiguous(&self) -> bool {
        self.layout.is_contiguous()
    }
}

#[derive(Clone, Copy, Debug, PartialEq)]
pub enum UnaryOp {
    Exp,
    Log,
    Sqrt,
    Rsqrt,
    Abs,
    Neg,
    Relu,
    Sigmoid,
    Tanh,
    /// Exact GELU, x * Phi(x) with the erf form.
    Gelu,
    Sin,
    Cos,
    /// a * x + b
    Affine(f32, f32),
    /// x^p; negative x only for integer p.
    PowScalar(f32),
    Clamp(f32, f32),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum BinaryOp {
    Add,
    Sub,
    Mul,
    Div,
    Pow,
    Maximum,
    Minimum,
    Lt,
    Le,
    Gt,
    Ge,
    Eq,
    Ne,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ReduceOp {
    Sum,
    Max,
}

/// A 1-D resampling table: output position j reads `taps` (index, weight) pairs. `adjoint` is the
/// transposed table, used by the backward pass.
#[derive(Debug)]
pub struct ResampleTable {
    pub(crate) in_len: usize,
    pub(crate) out_len: usize,
    pub(crate) taps: usize,
    /// (out_len, taps, 2): source index (as f32) and weight (a pool buffer holds no device
    /// handle, so tables may sit in the device's cache).
    pub(crate) table: crate::device::pool::PooledBuffer,
    /// The transposed table (None on a transposed table itself: it is not differentiated).
    pub(crate) adjoint: Option<Arc<ResampleTable>>,
}

/// An activation fused into a product's epilogue.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Act {
    #[default]
    None,
    /// Its backward reads the node's output (saved), as a separate ReLU's does.
    Relu,
    /// Exact GELU; only where no gradient flows through the node (it keeps no pre-activation).
    Gelu,
}

/// What a matmul or convolution applies to its result (bias added) before it stores it, in this
/// order: an activation, then a residual input of the output's shape added (common/epilogue.wgsl).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Epilogue {
    pub act: Act,
    pub residual: bool,
}

impl Epilogue {
    pub const NONE: Epilogue = Epilogue {
        act: Act::None,
        residual: false,
    };
    pub const RESIDUAL: Epilogue = Epilogue {
        act: Act::None,
        residual: true,
    };

    pub const fn act(act: Act) -> Epilogue {
        Epilogue {
            act,
            residual: false,
        }
    }

    /// The defines of common/epilogue.wgsl, with the bindings after the two operands numbered:
    /// the bias (3) if `bias`, the residual (RES_AT), the output (C_AT).
    pub(crate) fn defines(self, bias: bool) -> Vec<(&'static str, String)> {
        let res_at = 3 + bias as usize;
        let mut defs = vec![("C_AT", format!("{}", res_at + self.residual as usize))];
        if self.residual {
            defs.push(("RES", String::new()));
            defs.push(("RES_AT", format!("{res_at}")));
        }
        match self.act {
            Act::None => {}
            Act::Relu => defs.push(("ACT_RELU", String::new())),
            Act::Gelu => defs.push(("ACT_GELU", String::new())),
        }
        defs
    }
}

/// A convolution's geometry, shared by the convolution, its transpose and its weight gradient:
/// an image (in_h, in_w) maps to (out_h, out_w) through iy = oy * stride - pad + ky.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct ConvGeom {
    pub in_h: usize,
    pub in_w: usize,
    pub kh: usize,
    pub kw: usize,
    pub stride: (usize, usize),
    pub pad: (usize, usize),
    pub out_h: usize,
    pub out_w: usize,
}

/// The kernels of the fused attention backward (`Op::AttentionGrad`).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AttentionPart {
    Lse,
    Q,
    Kv,
}

#[derive(Clone, Debug)]
pub enum Op {
    // Data sources.
    Upload,
    /// Every element `value` (constants are nodes, so backward rules upload nothing).
    Fill {
        value: f32,
    },
    Rand {
        seed: u64,
        normal: bool,
        a: f32,
        b: f32,
    },
    // Elementwise (strided inputs, contiguous output).
    Copy,
    Unary(UnaryOp),
    /// Inputs (x, g): g * f'(x).
    UnaryGrad(UnaryOp),
    Binary(BinaryOp),
    /// Inputs (mask, a, b): mask != 0 ? a : b.
    Where,
    // Reductions over the trailing `axes` dimensions of a (permuted) view.
    Reduce {
        op: ReduceOp,
        axes: usize,
    },
    Softmax,
    /// Softmax over the first `n` entries of each row of the last axis, zeros beyond (rows padded
    /// to a vec4 width inside the attention backward).
    SoftmaxPrefix {
        n: usize,
    },
    /// Inputs (x) or (x, weight, bias); normalises the last axis.
    LayerNorm {
        eps: f32,
    },
    /// Inputs (x, g) or (x, weight, g): the input gradient of LayerNorm; with `dw` (affine only)
    /// the node is [2, ..x] holding dx, then g * xhat (the weight gradient's per-row terms).
    LayerNormGrad {
        eps: f32,
        dw: bool,
    },
    /// Inputs (a [Ba, M, K], b [Bb, K, N]), then bias `[N]` if `bias`, then a residual [batch, M, N]
    /// if `epi.residual`; with `trans_b` b is stored [Bb, N, K].
    Matmul {
        bias: bool,
        trans_b: bool,
        epi: Epilogue,
    },
    /// Inputs (x [B, C, in_h, in_w], w [O, C, KH, KW]), then bias `[O]` if `bias`, then a residual
    /// of the output's shape if `epi.residual`: y [B, O, out_h, out_w].
    Conv2d {
        geom: ConvGeom,
        bias: bool,
        epi: Epilogue,
    },
    /// Inputs (x [B, C, out_h, out_w], w [C, O, KH, KW]), then bias `[O]` if `bias`, then a residual
    /// if `epi.residual`: y [B, O, in_h, in_w].
    ConvTranspose2d {
        geom: ConvGeom,
        bias: bool,
        epi: Epilogue,
    },
    /// Inputs (img [B, C, in_h, in_w], gy [B, O, out_h, out_w]): the weight gradient
    /// [O, C, KH, KW] as `splits` partial sums [splits, O, C*KH*KW].
    ConvGradWeight {
        geom: ConvGeom,
        splits: usize,
    },
    Resample {
        axis: usize,
        table: Arc<ResampleTable>,
    },
    /// Inputs (q [B, Nq, d], k [B, Nk, d], v [B, Nk, dv]). With `lse` (the fused kernel's
    /// subgroup path, for a backward that reads it) the output buffer holds the B x Nq x d result
    /// followed by each query's log-sum-exp, B rows of `lse_row(Nq)` floats.
    Attention {
        scale: f32,
        lse: bool,
    },
    /// A part of the fused attention backward (attention_bwd.wgsl): `Lse` from (q, k) is
    /// [B, Nq]; `Q` and `Kv` from (q, k, v, dO [B, Nq, d], lse, delta [B, Nq]) are dq [B, Nq, d]
    /// and dk, dv stacked [2, B, Nk, d]. q, k and v as `Attention` reads them.
    AttentionGrad {
        scale: f32,
        part: AttentionPart,
    },
    Concat {
        axis: usize,
    },
    Pad {
        before: Vec<usize>,
        after: Vec<usize>,
        value: f32,
    },
    /// Inputs placed at `starts` (ascending, disjoint) along `axis` of a zero tensor of the
    /// node's shape: the sum of the gradients of several slices of one tensor, written once.
    Place {
        axis: usize,
        starts: Vec<usize>,
    },
    /// Inputs (x, idx as f32).
    IndexSelect {
        axis: usize,
    },
    /// Inputs (g, idx): the adjoint of IndexSelect, with `size` rows on `axis`.
    IndexAdd {
        axis: usize,
        size: usize,
    },
    /// Input f32 (n) contiguous -> (ceil(n / 2)) words of IEEE half pairs (a saved activation
    /// stored at half size).
    PackF16,
    /// Input packed words -> f32 of the node's shape.
    UnpackF16,
    /// Input (x) contiguous: its element-wise sum over the ranks of the device's data-parallel
    /// group (`Device::collective`), exchanged on the host between two submissions. Its own
    /// adjoint: the gradient of a sum over ranks is the sum over ranks of the gradients.
    AllReduce,
    /// Tape-only: the output of a block run without a tape, recomputed with one by `backward`
    /// (activation checkpointing); input (x). Its storage is the block's own output, and its tape
    /// entry holds the block (`tensor::GradFn::block`).
    Checkpoint,
    // Views: layout changes with no kernel.
    Reshape,
    Permute(Vec<usize>),
    Expand,
    Slice {
        axis: usize,
        start: usize,
    },
    Flip(usize),
}

impl Op {
    /// A layout change with no kernel (its output shares its input's buffer).
    pub fn is_view(&self) -> bool {
        matches!(
            self,
            Op::Reshape | Op::Permute(_) | Op::Expand | Op::Slice { .. } | Op::Flip(_)
        )
    }

    /// The op's name, for pipeline labels and messages.
    pub fn name(&self) -> &'static str {
        match self {
            Op::Upload => "upload",
            Op::Fill { .. } => "fill",
            Op::Rand { .. } => "rand",
            Op::Copy => "copy",
            Op::Unary(u) => u.name(),
            Op::UnaryGrad(_) => "unary_grad",
            Op::Binary(b) => b.name(),
            Op::Where => "where",
            Op::Reduce {
                op: ReduceOp::Sum, ..
            } => "sum",
            Op::Reduce {
                op: ReduceOp::Max, ..
            } => "max",
            Op::Softmax => "softmax",
            Op::SoftmaxPrefix { .. } => "softmax_prefix",
            Op::LayerNorm { .. } => "layer_norm",
            Op::LayerNormGrad { .. } => "layer_norm_grad",
            Op::Matmul { .. } => "matmul",
            Op::Conv2d { .. } => "conv2d",
            Op::ConvTranspose2d { .. } => "conv_transpose2d",
            Op::ConvGradWeight { .. } => "conv_grad_weight",
            Op::Resample { .. } => "resample",
            Op::Attention { .. } => "attention",
            Op::AttentionGrad { part, .. } => match part {
                AttentionPart::Lse => "attention_lse",
                AttentionPart::Q => "attention_grad_q",
                AttentionPart::Kv => "attention_grad_kv",
            },
            Op::Concat { .. } => "concat",
            Op::Pad { .. } => "pad",
            Op::Place { .. } => "place",
            Op::IndexSelect { .. } => "index_select",
            Op::IndexAdd { .. } => "index_add",
            Op::AllReduce => "all_reduce",
            Op::PackF16 => "pack_f16",
            Op::UnpackF16 => "unpack_f16",
            Op::Checkpoint => "checkpoint",
            Op::Reshape => "reshape",
            Op::Permute(_) => "permute",
            Op::Expand => "expand",
            Op::Slice { .. } => "slice",
            Op::Flip(_) => "flip",
        }
    }
}

impl UnaryOp {
    /// Every unary op, with representative parameters.
    pub const ALL: [UnaryOp; 15] = [
        UnaryOp::Exp,
        UnaryOp::Log,
        UnaryOp::Sqrt,
        UnaryOp::Rsqrt,
        UnaryOp::Abs,
        UnaryOp::Neg,
        UnaryOp::Relu,
        UnaryOp::Sigmoid,
        UnaryOp::Tanh,
        UnaryOp::Gelu,
        UnaryOp::Sin,
        UnaryOp::Cos,
        UnaryOp::Affine(1.5, -0.25),
        UnaryOp::PowScalar(3.0),
        UnaryOp::Clamp(-0.3, 0.4),
    ];

    pub fn name(&self) -> &'static str {
        match self {
            UnaryOp::Exp => "exp",
            UnaryOp::Log => "log",
            UnaryOp::Sqrt => "sqrt",
            UnaryOp::Rsqrt => "rsqrt",
            UnaryOp::Abs => "abs",
            UnaryOp::Neg => "neg",
            UnaryOp::Relu => "relu",
            UnaryOp::Sigmoid => "sigmoid",
            UnaryOp::Tanh => "tanh",
            UnaryOp::Gelu => "gelu",
            UnaryOp::Sin => "sin",
            UnaryOp::Cos => "cos",
            UnaryOp::Affine(..) => "affine",
            UnaryOp::PowScalar(_) => "pow_scalar",
            UnaryOp::Clamp(..) => "clamp",
        }
    }
    /// WGSL for f(x) and f'(x); `P0`, `P1` are the op's scalar parameters.
    pub(crate) fn wgsl(&self) -> (&'static str, &'static str) {
        match self {
            UnaryOp::Exp => ("exp(x)", "exp(x)"),
            UnaryOp::Log => ("log(x)", "1.0 / x"),
            UnaryOp::Sqrt => ("sqrt(x)", "0.5 / sqrt(x)"),
            UnaryOp::Rsqrt => ("inverseSqrt(x)", "-0.5 * inverseSqrt(x) / x"),
            UnaryOp::Abs => ("abs(x)", "sign(x)"),
            UnaryOp::Neg => ("-x", "-1.0"),
            UnaryOp::Relu => ("max(x, 0.0)", "select(0.0, 1.0, x > 0.0)"),
            UnaryOp::Sigmoid => ("sigmoid(x)", "sigmoid(x) * (1.0 - sigmoid(x))"),
            UnaryOp::Tanh => ("tanh_safe(x)", "1.0 - tanh_safe(x) * tanh_safe(x)"),
            UnaryOp::Gelu => ("x * phi_cdf(x)", "phi_cdf(x) + x * phi_pdf(x)"),
            UnaryOp::Sin => ("sin(x)", "cos(x)"),
            UnaryOp::Cos => ("cos(x)", "-sin(x)"),
            UnaryOp::Affine(..) => ("P0 * x + P1", "P0"),
            UnaryOp::PowScalar(_) => ("spow(x, P0)", "P0 * spow(x, P0 - 1.0)"),
            UnaryOp::Clamp(..) => ("clamp(x, P0, P1)", "select(0.0, 1.0, x >= P0 && x <= P1)"),
        }
    }
    pub(crate) fn params(&self) -> (f32, f32) {
        match *self {
            UnaryOp::Affine(a, b) => (a, b),
            UnaryOp::PowScalar(p) => (p, 0.0),
            UnaryOp::Clamp(lo, hi) => (lo, hi),
            _ => (0.0, 0.0),
        }
    }
}

impl BinaryOp {
    pub const ALL: [BinaryOp; 13] = [
        BinaryOp::Add,
        BinaryOp::Sub,
        BinaryOp::Mul,
        BinaryOp::Div,
        BinaryOp::Pow,
        BinaryOp::Maximum,
        BinaryOp::Minimum,
        BinaryOp::Lt,
        BinaryOp::Le,
        BinaryOp::Gt,
        BinaryOp::Ge,
        BinaryOp::Eq,
        BinaryOp::Ne,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            BinaryOp::Add => "add",
            BinaryOp::Sub => "sub",
            BinaryOp::Mul => "mul",
            BinaryOp::Div => "div",
            BinaryOp::Pow => "pow",
            BinaryOp::Maximum => "maximum",
            BinaryOp::Minimum => "minimum",
            BinaryOp::Lt => "lt",
            BinaryOp::Le => "le",
            BinaryOp::Gt => "gt",
            BinaryOp::Ge => "ge",
            BinaryOp::Eq => "eq",
            BinaryOp::Ne => "ne",
        }
    }
    pub(crate) fn wgsl(&self) -> &'static str {
        match self {
            BinaryOp::Add => "a + b",
            BinaryOp::Sub => "a - b",
            BinaryOp::Mul => "a * b",
            BinaryOp::Div => "a / b",
            BinaryOp::Pow => "spow(a, b)",
            BinaryOp::Maximum => "max(a, b)",
            BinaryOp::Minimum => "min(a, b)",
            BinaryOp::Lt => "select(0.0, 1.0, a < b)",
            BinaryOp::Le => "select(0.0, 1.0, a <= b)",
            BinaryOp::Gt => "select(0.0, 1.0, a > b)",
            BinaryOp::Ge => "select(0.0, 1.0, a >= b)",
            BinaryOp::Eq => "select(0.0, 1.0, a == b)",
            BinaryOp::Ne => "select(0.0, 1.0, a != b)",
        }
    }
    pub fn is_comparison(&self) -> bool {
        matches!(
            self,
            BinaryOp::Lt | BinaryOp::Le | BinaryOp::Gt | BinaryOp::Ge | BinaryOp::Eq | BinaryOp::Ne
        )
    }
}

/// Every epilogue a product kernel is specialised for (common/epilogue.wgsl), for the variant
/// lists of the product families.
pub(crate) fn all_epilogues() -> [Epilogue; 5] {
    [
        Epilogue::NONE,
        Epilogue::RESIDUAL,
        Epilogue::act(Act::Relu),
        Epilogue::act(Act::Gelu),
        Epilogue {
            act: Act::Gelu,
            residual: true,
        },
    ]
}
