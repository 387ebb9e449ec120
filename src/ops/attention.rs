//! The fused attention forward softmax(scale q k^T) v with an online softmax, and the fused
//! backward (FlashAttention-2: the log-sum-exp, dQ, and dK with dV): the Nq x Nk score matrix is
//! never materialised. Shaders: attention.wgsl, attention_bwd.wgsl. Head dims that are not a
//! multiple of 4 (or above 256) take the composed matmul + softmax path
//! (`crate::tensor::attention`).

use super::{AttentionPart, Operand};
use crate::device::{dispatch_textures, groups64, Params};
use crate::device::{flat4_from_start, Recorder};
use crate::error::Result;

/// Largest head dimension of the fused kernel (the per-thread accumulators live in registers).
pub const MAX_FUSED_HEAD_DIM: usize = 256;

/// Floats per batch entry of the log-sum-exp region the forward writes with `lse`: the queries
/// padded to a multiple of 16 (each cluster writes whole vec4s of its own queries).
pub(crate) fn lse_row(nq: usize) -> usize {
    nq.div_ceil(16) * 16
}

/// The fused forward: inputs (q, k, v), views [z, N, d] or [b, h, N, d] that `kernel_view`
/// accepts (contiguous ones included); the output [z, N, d] or [b, N, h, d], contiguous.
pub(crate) fn encode(
    rec: &mut Recorder,
    scale: f32,
    lse: bool,
    xs: &[Operand],
    out: &wgpu::Buffer,
) -> Result<()> {
    let Dims {
        r,
        b,
        heads,
        nq,
        nk,
        d,
    } = Dims::of(xs);
    let mut p = row_operands(Params::default().u(b).u(nq).u(nk).f(scale).u(heads), xs);
    // The output's batch, head and row strides in vec4s.
    let d4 = d / 4;
    p = match r {
        4 => p.u(nq * heads * d4).u(d4).u(heads * d4),
        _ => p.u(nq * d4).u(0).u(d4),
    };
    // The log-sum-exp region after the b x nq x d output, in vec4s.
    p = p.u(b * nq * d4).u(lse_row(nq) / 4);
    // Clusters of 8 lanes share their K and V loads.
    let sg = clusters(rec.device());
    let mut defs = vec![("D4", (d / 4).to_string())];
    // SG: a cluster of 8 lanes takes 16 queries on CPU adapters (Q16), 8 on GPUs.
    let per_cluster = if rec.device().cpu_shapes() { 16 } else { 8 };
    if sg {
        defs.push(("SG", String::new()));
        if per_cluster == 16 {
            defs.push(("Q16", String::new()));
        }
    }
    if lse {
        assert!(
            sg,
            "the attention forward writes its log-sum-exp on the subgroup path only"
        );
        defs.push(("LSE", String::new()));
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(|t| t.buffer().clone()).collect();
    // SG: a workgroup takes 8 clusters of `per_cluster` queries.
    let groups = if sg {
        groups64(b * nq.div_ceil(per_cluster) * 8)
    } else {
        groups64(b * nq)
    };
    // q, k and v through flat textures where the device reads them faster that way: each copied
    // from its buffer's start to the view's last element, so the offsets in `p` hold.
    let dev = &rec.device().clone();
    let operands: Vec<(&wgpu::Buffer, usize)> =
        xs.iter().zip(&bufs).map(|(t, b)| (b, extent(t))).collect();
    let (textures, reads) = match flat4_from_start(dev, &operands) {
        Some(textures) => {
            defs.push(("TEX", String::new()));
            (textures, vec![])
        }
        None => (vec![], bufs.iter().collect()),
    };
    dispatch_textures(
        rec,
        "attention.wgsl",
        defs,
        p,
        textures,
        &reads,
        out,
        groups,
    )
}

/// The sizes of an attention node's q [z, Nq, d] or [b, h, Nq, d] and k: rank, batch entries
/// (z, or b x h), heads, queries, keys and head dim.
struct Dims {
    r: usize,
    b: usize,
    heads: usize,
    nq: usize,
    nk: usize,
    d: usize,
}

impl Dims {
    fn of(xs: &[Operand]) -> Dims {
        let q = &xs[0];
        let r = q.rank();
        Dims {
            r,
            b: q.shape()[..r - 2].iter().product(),
            heads: if r == 4 { q.dim(1) } else { 1 },
            nq: q.dim(r - 2),
            nk: xs[1].dim(r - 2),
            d: q.dim(r - 1),
        }
    }
}

/// Elements from the buffer's start to the last element `t` reads (what a texture copy from the
/// start must cover).
fn extent(t: &Operand) -> usize {
    let last: Vec<usize> = t.shape().iter().map(|&n| n - 1).collect();
    t.layout().index(&last) + 1
}

/// `p` followed by each of `xs`'s offset, batch, head and row strides in vec4s (q, k, v views
/// [z, N, d] or [b, h, N, d]).
fn row_operands(mut p: Params, xs: &[Operand]) -> Params {
    for t in xs {
        let l = t.layout();
        let r = l.shape.len();
        let vec4 = |v: isize| -> usize {
            assert!(
                v >= 0 && v % 4 == 0,
                "attention operands must be vec4-aligned"
            );
            v as usize / 4
        };
        p = p
            .u(vec4(l.offset as isize))
            .u(vec4(l.strides[0]))
            .u(if r == 4 { vec4(l.strides[1]) } else { 0 })
            .u(vec4(l.strides[r - 2]));
    }
    p
}

/// Whether the device runs the subgroup kernels of attention: clusters of 8 lanes in subgroups of
/// 8 to 64 (whole subgroups in a 64-invocation workgroup).
pub(crate) fn clusters(dev: &crate::device::Device) -> bool {
    let caps = dev.caps();
    caps.subgroups && caps.subgroup_min_size >= 8 && caps.subgroup_max_size <= 64
}

/// One part of the fused backward (see `Op::AttentionGrad`): inputs (q, k) for `Lse`, (q, k, v,
/// dO, lse, delta) for `Q` and `Kv`; q, k, v as the forward reads them, the rest compact.
pub(crate) fn encode_backward(
    rec: &mut Recorder,
    scale: f32,
    part: AttentionPart,
    xs: &[Operand],
    out: &wgpu::Buffer,
) -> Result<()> {
    let Dims {
        b,
        heads,
        nq,
        nk,
        d,
        ..
    } = Dims::of(xs);
    // The strided views (q, k, and v but for Lse), and the operands read as rows of vec4s,
    // through textures where the device reads them so (those and dO).
    let (strided, rows) = match part {
        AttentionPart::Lse => (2, 2),
        _ => (3, 4),
    };
    let mut p = row_operands(
        Params::default().u(b).u(nq).u(nk).f(scale).u(heads),
        &xs[..strided],
    );
    for _ in strided..3 {
        p = p.u(0).u(0).u(0).u(0);
    }
    // dO (compact) from its offset in vec4s.
    let g_off = match part {
        AttentionPart::Lse => 0,
        _ => {
            let off = xs[3].layout().offset;
            assert!(off % 4 == 0, "attention backward: dO must be vec4-aligned");
            off / 4
        }
    };
    p = p.u(g_off);
    // lse [B, Nq] (a view: the forward's region, rows of lse_row(Nq), or compact) and delta.
    p = match part {
        AttentionPart::Lse => p.u(0).u(0),
        _ => {
            let l = xs[4].layout();
            assert!(
                l.shape.len() == 2 && l.strides[1] == 1,
                "attention backward: lse rows"
            );
            p.u(l.offset).u(l.strides[0] as usize)
        }
    };
    // A cluster takes 16 rows on CPU adapters (R16), 8 on GPUs.
    let rn = if rec.device().cpu_shapes() { 16 } else { 8 };
    let (define, blocks) = match part {
        AttentionPart::Lse => ("LSE", nq.div_ceil(rn)),
        AttentionPart::Q => ("GRAD_Q", nq.div_ceil(rn)),
        AttentionPart::Kv => ("GRAD_KV", nk.div_ceil(rn)),
    };
    let mut defs = vec![("D4", (d / 4).to_string()), (define, String::new())];
    if rn == 16 {
        defs.push(("R16", String::new()));
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(|t| t.buffer().clone()).collect();
    let dev = &rec.device().clone();
    let operands: Vec<(&wgpu::Buffer, usize)> = xs[..rows]
        .iter()
        .zip(&bufs)
        .map(|(t, b)| (b, extent(t)))
        .collect();
    let (textures, reads) = match flat4_from_start(dev, &operands) {
        Some(textures) => {
            defs.push(("TEX", String::new()));
            (textures, bufs[rows..].iter().collect())
        }
        None => (vec![], bufs.iter().collect::<Vec<_>>()),
    };
    dispatch_textures(
        rec,
        "attention_bwd.wgsl",
        defs,
        p,
        textures,
        &reads,
        out,
        groups64(b * blocks * 8),
    )
}

/// The fused attention variants: head widths, subgroup clusters of 8 or 16 queries, both read
/// paths.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let mut v = Vec::new();
    for sg in [false, true] {
        for d4 in [1, 8, 16, 64] {
            let mut defs = vec![("D4", d4.to_string())];
            if sg {
                defs.push(("SG", String::new()));
            }
            v.push(("attention.wgsl", defs.clone()));
            let mut tex = defs.clone();
            tex.push(("TEX", String::new()));
            v.push(("attention.wgsl", tex.clone()));
            if sg {
                for d in [defs, tex] {
                    for (q16, lse) in [(true, false), (false, true), (true, true)] {
                        let mut d = d.clone();
                        if q16 {
                            d.push(("Q16", String::new()));
                        }
                        if lse {
                            d.push(("LSE", String::new()));
                        }
                        v.push(("attention.wgsl", d));
                    }
                }
            }
        }
    }
    for part in ["LSE", "GRAD_Q", "GRAD_KV"] {
        for d4 in [1, 8, 16, 64] {
            for (tex, r16) in [(false, false), (true, false), (false, true), (true, true)] {
                let mut defs = vec![("D4", d4.to_string()), (part, String::new())];
                if tex {
                    defs.push(("TEX", String::new()));
                }
                if r16 {
                    defs.push(("R16", String::new()));
                }
                v.push(("attention_bwd.wgsl", defs));
            }
        }
    }
    v
}
