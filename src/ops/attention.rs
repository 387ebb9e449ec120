//! The fused attention forward softmax(scale q k^T) v with an online softmax, and the fused
//! backward (FlashAttention-2: the log-sum-exp, dQ, and dK with dV): the Nq x Nk score matrix is
//! never materialised. Shaders: attention.wgsl and attention_bwd.wgsl on CPU adapters (subgroup
//! clusters, whole rows per lane), attention_tiles.wgsl on GPUs (workgroup tiles, bounded
//! registers). Head dims that are not a multiple of 4 (or above 256) take the composed matmul +
//! softmax path (`crate::tensor::attention`).

use super::{AttentionPart, Operand};
use crate::device::{dispatch_textures, groups64, Params};
use crate::device::{flat4_from_start, Recorder};
use crate::error::Result;

/// Largest head dimension of the fused kernels (the tiles' rows per workgroup shrink with it, to 8
/// queries of the forward or 4 rows of the backward at 256).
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
    let dev = &rec.device().clone();
    let mut defs = vec![("D4", (d / 4).to_string())];
    // GPUs: workgroup tiles (attention_tiles.wgsl). CPU adapters: clusters of 8 lanes that share
    // their K and V loads among 16 queries (SG), or one invocation per query.
    let (shader, groups) = if tiles(dev, d) {
        let br = tile_rows(Tile::Forward, d / 4);
        defs.extend([("FWD", String::new()), ("BR", format!("{br}u"))]);
        ("attention_tiles.wgsl", groups64(b * nq.div_ceil(br) * 64))
    } else if clusters(dev) {
        defs.push(("SG", String::new()));
        // A workgroup takes 8 clusters of 16 queries.
        ("attention.wgsl", groups64(b * nq.div_ceil(16) * 8))
    } else {
        assert!(
            !lse,
            "the attention forward writes its log-sum-exp on the subgroup and tile paths only"
        );
        ("attention.wgsl", groups64(b * nq))
    };
    if lse {
        defs.push(("LSE", String::new()));
    }
    dispatch_rows(rec, (shader, defs, p, groups), xs, xs.len(), out)
}

/// Dispatches (shader, defines, parameters, workgroups) over `xs`, the first `rows` of them
/// through flat textures where the device reads operands faster that way (TEX): each copied from
/// its buffer's start to the view's last element, so the offsets in the parameters hold. The
/// rest, or all of them without textures, are bound as storage buffers.
fn dispatch_rows(
    rec: &mut Recorder,
    (shader, mut defs, p, groups): (&'static str, Vec<(&'static str, String)>, Params, u32),
    xs: &[Operand],
    rows: usize,
    out: &wgpu::Buffer,
) -> Result<()> {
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
    dispatch_textures(rec, shader, defs, p, textures, &reads, out, groups)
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

/// Widest head of the CPU adapters' kernels (attention.wgsl, attention_bwd.wgsl), the M-DPT's
/// 128: their unrolled rows of 16 x d / 4 vec4s per lane took LLVM (lavapipe) about a minute to
/// compile at d = 256, where the tiles compile in a second.
const CLUSTER_MAX_HEAD_DIM: usize = 128;

/// Whether attention at head dim `d` runs on workgroup tiles (attention_tiles.wgsl): where the
/// launchers shape kernels for GPUs, whose registers the CPU kernels' whole rows per lane would
/// spill, and past `CLUSTER_MAX_HEAD_DIM`. No subgroups needed.
pub(crate) fn tiles(dev: &crate::device::Device, d: usize) -> bool {
    !dev.cpu_shapes() || d > CLUSTER_MAX_HEAD_DIM
}

/// What a tile kernel stages in workgroup memory per row of its block.
#[derive(Clone, Copy)]
pub(crate) enum Tile {
    /// The forward and the LSE part: a q row and 64 weights.
    Forward,
    /// GRAD_Q: q and dO rows and 64 weights.
    GradQ,
    /// GRAD_KV: k and v rows and 2 x 64 weights.
    GradKv,
}

/// WebGPU's guaranteed workgroup memory (`max_compute_workgroup_storage_size`'s minimum).
const TILE_BYTES: usize = 16 << 10;

/// Rows per workgroup of a tile kernel at head dim 4 * `d4`: the most of 16, 8 and 4 whose staged
/// rows and weights fit `TILE_BYTES` (16 keeps a block within the 16 queries of the forward's
/// log-sum-exp vec4s).
pub(crate) fn tile_rows(tile: Tile, d4: usize) -> usize {
    let per_row = match tile {
        // The forward's running max, sum and rescale, GRAD_Q's lse and delta: 4 bytes each.
        Tile::Forward => 16 * d4 + 4 * 64 + 12,
        Tile::GradQ => 32 * d4 + 4 * 64 + 8,
        Tile::GradKv => 32 * d4 + 8 * 64,
    };
    [16, 8, 4]
        .into_iter()
        .find(|br| br * per_row <= TILE_BYTES)
        .unwrap_or(4)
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
    // GPUs: workgroup tiles of `tile_rows` rows; CPU adapters: clusters of 8 lanes, 16 rows each.
    let (define, tile, n) = match part {
        AttentionPart::Lse => ("LSE", Tile::Forward, nq),
        AttentionPart::Q => ("GRAD_Q", Tile::GradQ, nq),
        AttentionPart::Kv => ("GRAD_KV", Tile::GradKv, nk),
    };
    let mut defs = vec![("D4", (d / 4).to_string()), (define, String::new())];
    let (shader, groups) = if tiles(rec.device(), d) {
        let br = tile_rows(tile, d / 4);
        defs.push(("BR", format!("{br}u")));
        ("attention_tiles.wgsl", groups64(b * n.div_ceil(br) * 64))
    } else {
        ("attention_bwd.wgsl", groups64(b * n.div_ceil(16) * 8))
    };
    dispatch_rows(rec, (shader, defs, p, groups), xs, rows, out)
}

/// The fused attention variants: head widths, workgroup tiles of each part at the rows
/// `tile_rows` gives, and up to `CLUSTER_MAX_HEAD_DIM` the CPU kernels (one invocation per
/// query, subgroup clusters with and without the log-sum-exp, the backward's parts); both read
/// paths.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let mut v = Vec::new();
    let with_tex = |v: &mut Vec<_>, file, defs: Vec<(&'static str, String)>| {
        let mut tex = defs.clone();
        tex.push(("TEX", String::new()));
        v.push((file, defs));
        v.push((file, tex));
    };
    let flag = |n: &'static str| (n, String::new());
    for d4 in [1, 8, 16, 32, 64] {
        let dd = ("D4", d4.to_string());
        for (parts, tile) in [
            (&["FWD"][..], Tile::Forward),
            (&["FWD", "LSE"][..], Tile::Forward),
            (&["LSE"][..], Tile::Forward),
            (&["GRAD_Q"][..], Tile::GradQ),
            (&["GRAD_KV"][..], Tile::GradKv),
        ] {
            let br = ("BR", format!("{}u", tile_rows(tile, d4)));
            let mut defs = vec![dd.clone(), br];
            defs.extend(parts.iter().map(|p| flag(p)));
            with_tex(&mut v, "attention_tiles.wgsl", defs);
        }
        if 4 * d4 > CLUSTER_MAX_HEAD_DIM {
            continue;
        }
        with_tex(&mut v, "attention.wgsl", vec![dd.clone()]);
        for lse in [false, true] {
            let mut defs = vec![dd.clone(), flag("SG")];
            if lse {
                defs.push(flag("LSE"));
            }
            with_tex(&mut v, "attention.wgsl", defs);
        }
        for part in ["LSE", "GRAD_Q", "GRAD_KV"] {
            with_tex(&mut v, "attention_bwd.wgsl", vec![dd.clone(), flag(part)]);
        }
    }
    v
}
