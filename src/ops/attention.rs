//! Scaled dot-product attention softmax(scale q k^T) v as one fused kernel with an online softmax:
//! the Nq x Nk score matrix is never materialised. The backward recomputes scores row by row from
//! the saved log-sum-exp (FlashAttention-2's split: dQ per query row, dK and dV per key row).
//! Shader: attention.wgsl. Head dims that are not a multiple of 4 (or above 256) use the composed
//! matmul + softmax path instead.

use super::Op;
use crate::device::Recorder;
use crate::error::Result;
use crate::tensor::exec::{buffer, dispatch, groups64, Params};
use crate::tensor::Tensor;

/// Largest head dimension of the fused kernel (the per-thread accumulators live in registers).
pub const MAX_FUSED_HEAD_DIM: usize = 256;

impl Tensor {
    /// q [.., Nq, d], k [.., Nk, d], v [.., Nk, d] with equal leading axes -> [.., Nq, d].
    #[track_caller]
    pub fn attention(&self, k: &Tensor, v: &Tensor, scale: f32) -> Tensor {
        let q = self;
        let r = q.rank();
        assert!(
            r >= 2 && k.rank() == r && v.rank() == r,
            "attention: q {:?}, k {:?}, v {:?}",
            q.shape(),
            k.shape(),
            v.shape()
        );
        let lead = &q.shape()[..r - 2];
        let (nq, d) = (q.dim(r - 2), q.dim(r - 1));
        let (nk, dk) = (k.dim(r - 2), k.dim(r - 1));
        let dv = v.dim(r - 1);
        assert!(
            &k.shape()[..r - 2] == lead
                && &v.shape()[..r - 2] == lead
                && v.dim(r - 2) == nk
                && dk == d,
            "attention: q {:?}, k {:?}, v {:?} do not match",
            q.shape(),
            k.shape(),
            v.shape()
        );
        let mut out_shape = lead.to_vec();
        out_shape.extend([nq, dv]);
        if d % 4 != 0 || d > MAX_FUSED_HEAD_DIM || dv != d || nk == 0 {
            return q.matmul(&k.t()).scale(scale).softmax().matmul(v);
        }
        let b: usize = lead.iter().product();
        let q3 = q.reshape(&[b, nq, d]).compact();
        let k3 = k.reshape(&[b, nk, d]).compact();
        let v3 = v.reshape(&[b, nk, d]).compact();
        Tensor::pending(
            q.device(),
            Op::Attention { scale },
            vec![q3, k3, v3],
            &[b, nq, d],
        )
        .reshape(&out_shape)
    }
}

/// The fused backward: gradients of (q, k, v) [B, N, d] given the forward output `o` and `g` = dO.
pub(crate) fn attention_backward(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    o: &Tensor,
    g: &Tensor,
    scale: f32,
) -> [Tensor; 3] {
    let (b, nq, d) = (q.dim(0), q.dim(1), q.dim(2));
    let nk = k.dim(1);
    let dev = q.device();
    let g = g.compact();
    let delta = g.mul(o).sum(&[2], false);
    let lse = Tensor::pending(
        dev,
        Op::AttentionLse { scale },
        vec![q.clone(), k.clone()],
        &[b, nq],
    );
    let ins = vec![q.clone(), k.clone(), v.clone(), g, lse, delta];
    let dq = Tensor::pending(dev, Op::AttentionGradQ { scale }, ins.clone(), &[b, nq, d]);
    let dkv = Tensor::pending(dev, Op::AttentionGradKV { scale }, ins, &[2, b, nk, d]);
    let dk = dkv.slice(0, 0, 1).reshape(&[b, nk, d]);
    let dv = dkv.slice(0, 1, 2).reshape(&[b, nk, d]);
    [dq, dk, dv]
}

/// `variant`: FORWARD (q, k, v), LSE (q, k), GRAD_Q / GRAD_KV (q, k, v, dO, lse, delta).
pub(crate) fn encode(
    rec: &mut Recorder,
    variant: &'static str,
    scale: f32,
    xs: &[Tensor],
    out: &wgpu::Buffer,
) -> Result<()> {
    let (b, nq, d) = (xs[0].dim(0), xs[0].dim(1), xs[0].dim(2));
    let nk = xs[1].dim(1);
    let off = |i: usize| -> usize {
        xs.get(i).map_or(0, |t| {
            let o = t.layout().offset;
            assert_eq!(o % 4, 0, "attention operands must be vec4-aligned");
            o / 4
        })
    };
    let p = Params::default()
        .u(b)
        .u(nq)
        .u(nk)
        .f(scale)
        .u(off(0))
        .u(off(1))
        .u(off(2))
        .u(if xs.len() > 3 { off(3) } else { 0 });
    let caps = xs[0].device().caps();
    let sg8 = variant == "FORWARD"
        && caps.subgroups
        && caps.subgroup_min_size == 8
        && caps.subgroup_max_size == 8;
    let mut defs = vec![(variant, String::new()), ("D4", (d / 4).to_string())];
    if sg8 {
        defs.push(("SG8", String::new()));
    }
    if variant.starts_with("GRAD") {
        defs.push(("GRAD", String::new()));
    }
    let rows = if variant == "GRAD_KV" { b * nk } else { b * nq };
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(buffer).collect();
    let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
    let groups = if sg8 {
        groups64(b * nq.div_ceil(8) * 64)
    } else {
        groups64(rows)
    };
    dispatch(rec, "attention.wgsl", defs, p, &refs, out, groups)
}
