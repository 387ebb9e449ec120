//! Scaled dot-product attention on `Tensor`: the fused forward (one node, no score matrix), the
//! composed matmul + softmax path for head dims the kernel does not take, and the backward: the
//! fused FlashAttention-2 kernels, or the scores of a bounded chunk of heads at a time recomputed
//! on the matmul kernels. The kernels: `crate::ops::attention`.

use super::Tensor;
use crate::ops::attention::{lse_row, MAX_FUSED_HEAD_DIM};
use crate::ops::Op;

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
        // Views the kernel indexes in place (heads of a fused qkv projection, permuted): no copies.
        // With heads ([b, h, N, d]) the kernel writes [b, N, h, d], the layout the output
        // projection reads, and this returns it permuted back: o.permute([0, 2, 1, 3]) is then
        // contiguous, and the tape's saved output is the projection's saved input.
        if [q, k, v].iter().all(|t| kernel_view(t)) {
            let mut node_shape = out_shape.clone();
            if r == 4 {
                node_shape.swap(1, 2);
            }
            let o = fused_node(scale, [q.clone(), k.clone(), v.clone()], &node_shape);
            return match r {
                4 => o.permute(&[0, 2, 1, 3]),
                _ => o,
            };
        }
        let b: usize = lead.iter().product();
        let q3 = q.reshape(&[b, nq, d]).compact();
        let k3 = k.reshape(&[b, nk, d]).compact();
        let v3 = v.reshape(&[b, nk, d]).compact();
        fused_node(scale, [q3, k3, v3], &[b, nq, d]).reshape(&out_shape)
    }
}

/// The fused forward's node over kernel views (q, k, v), of `node_shape`. Where the gradient is
/// recorded for the fused backward (and saved activations stay f32), the node also writes each
/// query's log-sum-exp after its output (`Op::Attention::lse`) and this returns a view of the
/// output part; `saved_lse` finds the rest.
fn fused_node(scale: f32, ins: [Tensor; 3], node_shape: &[usize]) -> Tensor {
    let [q, k, v] = &ins;
    let dev = q.device().clone();
    let lse = super::records_grad(&ins) && fused_backward_runs(q, k, v) && !super::saving_f16();
    let n_o: usize = node_shape.iter().product();
    match lse {
        false => Tensor::pending(&dev, Op::Attention { scale, lse }, ins.to_vec(), node_shape),
        true => {
            let r = q.rank();
            let b: usize = q.shape()[..r - 2].iter().product();
            let len = n_o + b * lse_row(q.dim(r - 2));
            Tensor::pending(&dev, Op::Attention { scale, lse }, ins.to_vec(), &[len])
                .slice(0, 0, n_o)
                .reshape(node_shape)
        }
    }
}

/// The fused forward of kernel views q [z, Nq, d] (or [b, h, Nq, d] with k and v alike) that also
/// writes its log-sum-exp, whatever is recorded: (output [z, Nq, d] or [b, Nq, h, d], lse
/// [B, Nq]) as the backward rule reads them.
pub(crate) fn forward_with_lse(q: &Tensor, k: &Tensor, v: &Tensor, scale: f32) -> (Tensor, Tensor) {
    let r = q.rank();
    let b: usize = q.shape()[..r - 2].iter().product();
    let len = q.numel() + b * lse_row(q.dim(r - 2));
    let ins = vec![q.clone(), k.clone(), v.clone()];
    let y = Tensor::pending(q.device(), Op::Attention { scale, lse: true }, ins, &[len]);
    saved_lse(&y, q.shape())
}

/// The forward's output and log-sum-exp [B, Nq] as views of an `Op::Attention { lse: true }`
/// node's buffer `y` (flat), for q [.., Nq, d] (the node's output is [B, Nq, d], or [b, Nq, h, d]
/// for head views).
pub(crate) fn saved_lse(y: &Tensor, q_shape: &[usize]) -> (Tensor, Tensor) {
    let r = q_shape.len();
    let mut node_shape = q_shape.to_vec();
    if r == 4 {
        node_shape.swap(1, 2);
    }
    let n_o: usize = node_shape.iter().product();
    let (b, nq): (usize, usize) = (q_shape[..r - 2].iter().product(), q_shape[r - 2]);
    let row = lse_row(nq);
    let o = y.slice(0, 0, n_o).reshape(&node_shape);
    let lse = y
        .slice(0, n_o, n_o + b * row)
        .reshape(&[b, row])
        .slice(1, 0, nq);
    (o, lse)
}

/// Whether the fused kernel reads `t` [z, N, d] or [b, h, N, d] where it lies: rows of d
/// contiguous elements, every stride and the offset whole vec4s, none negative.
fn kernel_view(t: &Tensor) -> bool {
    let l = t.layout();
    let r = l.shape.len();
    (r == 3 || r == 4)
        && l.strides[r - 1] == 1
        && l.offset % 4 == 0
        && l.strides[..r - 1].iter().all(|&s| s >= 0 && s % 4 == 0)
}

/// Score tensors (B x Nq x Nk, padded) of one backward chunk hold at most this many elements: the
/// batch is split into chunks of heads so that the transient score matrices stay bounded.
pub(crate) const BACKWARD_CHUNK_ELEMS: usize = 1 << 24;

/// The backward pass: gradients of (q, k, v) [B, N, d] given the forward output `o` and `g` = dO.
/// With s = scale q, P = softmax(s k^T), dP = dO v^T, delta = rowsum(dO * o),
/// dS = P * (dP - delta): dq = scale dS k, dk = dS^T s, dv = P^T dO. The fused kernels where they
/// run (`fused_backward_runs`), else the matmul kernels on score tiles of at most `chunk_elems`
/// elements per chunk of heads (`BACKWARD_CHUNK_ELEMS` in the backward pass); there keys are
/// padded with zero rows to a multiple of 4 (vec4 widths; 64 with texture operands), and the
/// padded columns of P are 0, so they add nothing.
pub(crate) fn backward(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    o: &Tensor,
    g: &Tensor,
    scale: f32,
    chunk_elems: usize,
    lse: Option<&Tensor>,
) -> [Tensor; 3] {
    match fused_backward_runs(q, k, v) {
        true => fused_backward(q, k, v, o, g, scale, lse),
        false => composed_backward(q, k, v, o, g, scale, chunk_elems),
    }
}

thread_local! {
    static BACKWARD_CHOICE: std::cell::Cell<Option<bool>> = const { std::cell::Cell::new(None) };
}

/// Chooses the attention backward for the calling thread: `Some(true)` the fused kernels wherever
/// they run, `Some(false)` the composed form, `None` the default. The default is the fused
/// kernels on CPU adapters, where they measure faster and need no score tiles, and the composed
/// form on GPUs until the tile kernels (attention_tiles.wgsl) are measured on one against it
/// (`tools/gpu-check.sh` times both); `DINO_SD_ATTENTION_BWD=fused|composed` sets it for a
/// process.
pub fn set_attention_backward(fused: Option<bool>) {
    BACKWARD_CHOICE.with(|c| c.set(fused));
}

/// Largest head dimension of the fused backward on the CPU adapters' clusters, where a lane holds
/// 16 whole rows of two operands: 8 KiB at d = 64. At d = 128 (the M-DPT's 1024 channels over 8
/// heads) lavapipe ran the DINO-SD decoder's training step more than 6x slower than the composed
/// form, so wider heads take that. The GPUs' tile kernels take every fused head dim.
const CLUSTER_BACKWARD_MAX_HEAD_DIM: usize = 64;

/// Whether `backward` takes the fused kernels: the views the forward kernel reads in place, head
/// dims it takes, tiles or subgroup clusters, and the choice of `set_attention_backward`.
pub(crate) fn fused_backward_runs(q: &Tensor, k: &Tensor, v: &Tensor) -> bool {
    let r = q.rank();
    let d = q.dim(r - 1);
    let chosen = BACKWARD_CHOICE.with(|c| c.get()).unwrap_or_else(|| {
        match std::env::var("DINO_SD_ATTENTION_BWD").as_deref() {
            Ok("fused") => true,
            Ok("composed") => false,
            _ => q.device().cpu_shapes(),
        }
    });
    let dev = q.device();
    let kernels = match dev.cpu_shapes() {
        false => d <= MAX_FUSED_HEAD_DIM,
        true => d <= CLUSTER_BACKWARD_MAX_HEAD_DIM && crate::ops::attention::clusters(dev),
    };
    chosen
        && kernels
        && d % 4 == 0
        && v.dim(r - 1) == d
        && k.dim(r - 2) > 0
        && [q, k, v].iter().all(|t| kernel_view(t))
}

/// The backward pass as FlashAttention-2 computes it (attention_bwd.wgsl): with the forward's
/// log-sum-exp per query (`lse` [B, Nq], which the forward saved, or one more pass over the
/// scores), dq from a pass over the keys for each block of queries and dk, dv from a pass over
/// the queries for each block of keys. No score matrix is stored; q, k and v are read where they
/// lie. 14 N^2 d FLOPs per head (scores twice, dP twice, three products; 16 with the LSE pass)
/// against the composed form's 10, in two dispatches (three).
pub(crate) fn fused_backward(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    o: &Tensor,
    g: &Tensor,
    scale: f32,
    lse: Option<&Tensor>,
) -> [Tensor; 3] {
    use crate::ops::AttentionPart;
    let r = q.rank();
    let (nq, nk, d) = (q.dim(r - 2), k.dim(r - 2), q.dim(r - 1));
    let b: usize = q.shape()[..r - 2].iter().product();
    let dev = q.device();
    let delta = g.mul(o).sum(&[r - 1], false).reshape(&[b * nq]).compact();
    let g3 = g.reshape(&[b, nq, d]).compact();
    let grad = |part, inputs: Vec<Tensor>, shape: &[usize]| {
        Tensor::pending(dev, Op::AttentionGrad { scale, part }, inputs, shape)
    };
    let lse = match lse {
        Some(l) => l.clone(),
        None => grad(AttentionPart::Lse, vec![q.clone(), k.clone()], &[b, nq]),
    };
    let ins = vec![q.clone(), k.clone(), v.clone(), g3, lse, delta];
    let dq = grad(AttentionPart::Q, ins.clone(), &[b, nq, d]);
    let kv = grad(AttentionPart::Kv, ins, &[2, b, nk, d]);
    [
        dq.reshape(q.shape()),
        kv.slice(0, 0, 1).reshape(k.shape()),
        kv.slice(0, 1, 2).reshape(v.shape()),
    ]
}

/// The backward pass on the matmul kernels (the path for what the fused kernels do not take).
/// The scores of a chunk of heads are recomputed as matrices and the gradients are five products
/// (FlashAttention-2's algebra with the score tiles materialised per chunk).
/// `chunk_elems` bounds the elements of one chunk's score matrices.
pub(crate) fn composed_backward(
    q: &Tensor,
    k: &Tensor,
    v: &Tensor,
    o: &Tensor,
    g: &Tensor,
    scale: f32,
    chunk_elems: usize,
) -> [Tensor; 3] {
    // Leading axes (one batch axis, or batch and heads of in-place views) flattened into B.
    let r = q.rank();
    let (nq, nk, d) = (q.dim(r - 2), k.dim(r - 2), q.dim(r - 1));
    let b: usize = q.shape()[..r - 2].iter().product();
    // Keys padded to vec4 widths, or to whole 256-byte rows where the matmuls read their operands
    // through textures (device::texture_fits): every product of the pass then takes that path.
    let align = if q.device().texture_operands() { 64 } else { 4 };
    let nk4 = nk.div_ceil(align) * align;
    let heads = (chunk_elems / (nq * nk4).max(1)).clamp(1, b);
    let delta = g.mul(o).sum(&[r - 1], true).reshape(&[b, nq, 1]);
    let g = g.reshape(&[b, nq, d]).compact();
    let pad = |t: &Tensor| {
        let t = match nk4 - nk {
            0 => t.compact(),
            extra => {
                let mut after = vec![0; r];
                after[r - 2] = extra;
                t.pad(&vec![0; r], &after, 0.0)
            }
        };
        t.reshape(&[b, nk4, d])
    };
    let (kp, vp) = (pad(k), pad(v));
    let qs = q.scale(scale).reshape(&[b, nq, d]);
    let mut parts: [Vec<Tensor>; 3] = Default::default();
    for z0 in (0..b).step_by(heads) {
        let z1 = (z0 + heads).min(b);
        let cut = |t: &Tensor| match (z0, z1) {
            (0, z) if z == b => t.clone(),
            _ => t.slice(0, z0, z1),
        };
        let (qs, kp, vp, g, delta) = (cut(&qs), cut(&kp), cut(&vp), cut(&g), cut(&delta));
        let p = qs.matmul(&kp.t()).softmax_prefix(nk); // [Bc, Nq, Nk4]
        let ds = p.mul(&g.matmul(&vp.t()).sub(&delta));
        parts[0].push(ds.matmul(&kp).scale(scale));
        parts[1].push(ds.t().matmul(&qs).slice(1, 0, nk));
        parts[2].push(p.t().matmul(&g).slice(1, 0, nk));
    }
    let [dq, dk, dv] = parts.map(|ts| match ts.len() {
        1 => ts.into_iter().next().unwrap(),
        _ => Tensor::concat(&ts, 0),
    });
    [
        dq.reshape(q.shape()),
        dk.reshape(k.shape()),
        dv.reshape(v.shape()),
    ]
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::device::Device;

    fn device() -> Option<Device> {
        // As the integration tests (tests/common): no adapter fails unless DINO_SD_SKIP_GPU_TESTS=1.
        match Device::new() {
            Ok(d) => Some(d),
            Err(e)
                if std::env::var("DINO_SD_SKIP_GPU_TESTS").is_ok_and(|v| v == "1")
                    && !std::env::var("CI").is_ok_and(|v| v == "true") =>
            {
                eprintln!("SKIPPED: no GPU adapter (DINO_SD_SKIP_GPU_TESTS=1): {e}");
                None
            }
            Err(e) => panic!(
                "no GPU adapter: {e}\nrun `bash tools/setup.sh`, or set DINO_SD_SKIP_GPU_TESTS=1 to skip GPU tests"
            ),
        }
    }

    fn max_diff(a: &Tensor, b: &Tensor) -> (f32, f32) {
        let (a, b) = (a.to_vec().unwrap(), b.to_vec().unwrap());
        assert_eq!(a.len(), b.len());
        let err = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max);
        let mag = b.iter().map(|y| y.abs()).fold(0.0, f32::max);
        (err, mag)
    }

    /// The fused kernels (LSE, GRAD_Q, GRAD_KV) give the composed form's gradients: ragged query
    /// and key blocks, head dims of 1, 8 and 16 vec4s (one and two owned vec4s per lane), batched
    /// [z, N, d] operands and head views [b, h, N, d] read in place, with and without textures,
    /// on the CPU adapters' clusters and the GPUs' tiles (several tiles of 64 on each side, and
    /// head dims 128 and 256 there, with fewer rows per tile).
    #[test]
    fn fused_backward_matches_the_composed_form() {
        let Some(dev) = device() else { return };
        assert!(
            crate::ops::attention::clusters(&dev),
            "the fused backward needs subgroup clusters; this adapter has none"
        );
        let cpu = dev.cpu_shapes();
        for (tex, cpu_shapes) in [(false, false), (true, false), (false, true), (true, true)] {
            dev.set_texture_operands(tex);
            dev.set_cpu_shapes(cpu_shapes);
            let wide: &[(usize, usize, usize, usize, usize)] = match cpu_shapes {
                true => &[],
                false => &[(1, 1, 19, 70, 128), (1, 1, 9, 6, 256)],
            };
            for &(b, h, nq, nk, d) in [
                (3, 1, 13, 11, 8),
                (2, 1, 5, 17, 4),
                (1, 1, 9, 8, 64),
                (2, 3, 10, 7, 32),
                (1, 2, 21, 30, 64),
                (1, 1, 67, 130, 16),
            ]
            .iter()
            .chain(wide)
            {
                let r = |shape: &[usize], seed| Tensor::rand_uniform(&dev, shape, -1.0, 1.0, seed);
                // Heads as a fused projection lays them out: [b, N, 3, h, d] permuted to
                // [b, h, N, d] views of one tensor.
                let (q, k, v) = if h > 1 {
                    let qkv = r(&[b, nq.max(nk), 3, h, d], 7).permute(&[2, 0, 3, 1, 4]);
                    let part =
                        |i: usize, n: usize| qkv.slice(0, i, i + 1).squeeze(0).slice(2, 0, n);
                    (part(0, nq), part(1, nk), part(2, nk))
                } else {
                    (r(&[b, nq, d], 1), r(&[b, nk, d], 2), r(&[b, nk, d], 3))
                };
                let mut gshape = q.shape().to_vec();
                gshape[q.rank() - 1] = d;
                let g = r(&gshape, 4);
                let o = q.attention(&k, &v, 0.3);
                set_attention_backward(Some(true));
                assert!(fused_backward_runs(&q, &k, &v), "{:?}", q.shape());
                set_attention_backward(None);
                let composed = composed_backward(&q, &k, &v, &o, &g, 0.3, usize::MAX);
                // The log-sum-exp from its own pass, and as the forward writes it (its output
                // then matches the plain forward's).
                let (o2, lse) = forward_with_lse(&q, &k, &v, 0.3);
                let o2 = match q.rank() {
                    4 => o2.permute(&[0, 2, 1, 3]),
                    _ => o2,
                };
                let (err, mag) = max_diff(&o2, &o);
                assert!(err <= 1e-6 * mag.max(1.0), "forward with lse: off by {err}");
                for saved in [None, Some(&lse)] {
                    let fused = fused_backward(&q, &k, &v, &o, &g, 0.3, saved);
                    for (name, (f, c)) in ["dq", "dk", "dv"].iter().zip(fused.iter().zip(&composed))
                    {
                        assert_eq!(f.shape(), c.shape());
                        let (err, mag) = max_diff(f, c);
                        assert!(
                            err <= 2e-5 * mag.max(1.0),
                            "{name} at b {b} h {h} nq {nq} nk {nk} d {d} (textures {tex}, cpu shapes {cpu_shapes}, lse saved {}): off by {err} (max {mag})",
                            saved.is_some()
                        );
                    }
                }
            }
        }
        dev.set_texture_operands(dev.caps().texture_operands);
        dev.set_cpu_shapes(cpu);
    }

    /// Chunks of one head give the gradients of the whole batch at once.
    #[test]
    fn chunked_backward_matches_one_chunk() {
        let Some(dev) = device() else { return };
        let (b, nq, nk, d) = (3, 5, 7, 8);
        let r = |shape: &[usize], seed| Tensor::rand_uniform(&dev, shape, -1.0, 1.0, seed);
        let (q, k, v, g) = (
            r(&[b, nq, d], 1),
            r(&[b, nk, d], 2),
            r(&[b, nk, d], 3),
            r(&[b, nq, d], 4),
        );
        let o = q.attention(&k, &v, 0.3);
        let whole = composed_backward(&q, &k, &v, &o, &g, 0.3, usize::MAX);
        let heads = composed_backward(&q, &k, &v, &o, &g, 0.3, nq * 8);
        for (w, h) in whole.iter().zip(&heads) {
            let (w, h) = (w.to_vec().unwrap(), h.to_vec().unwrap());
            assert_eq!(w.len(), h.len());
            let err = w
                .iter()
                .zip(&h)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(err <= 1e-6, "chunked gradient differs by {err}");
        }
    }
}
