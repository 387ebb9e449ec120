//! Matrix products: `matmul` with batch broadcasting, an optional fused bias over the last axis, and
//! `linear` in PyTorch's [out, in] weight layout. Shader: matmul.wgsl.

use super::{Act, Epilogue, Op};
use crate::device::{dispatch, dispatch_textures, groups64, Params};
use crate::device::{texture_fits, Recorder, TexLayout, TexOperand};
use crate::error::Result;
use crate::tensor::exec::buffer;
use crate::tensor::layout::broadcast_shapes;
use crate::tensor::Tensor;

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
        let a3 = match vec_ok(&b3, trans_b, n, k) {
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

/// Inputs a3 [Ba, M, K], b3 [Bb, K, N] (or [Bb, N, K] with `trans_b`; Ba, Bb in {1, batch}),
/// optional bias [N], optional residual [batch, M, N] (`epi`); out [batch, M, N].
pub(crate) fn encode_matmul(
    rec: &mut Recorder,
    bias: bool,
    trans_b: bool,
    epi: Epilogue,
    xs: &[Tensor],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let (a, b) = (&xs[0], &xs[1]);
    let (batch, m, n) = (shape[0], shape[1], shape[2]);
    let k = a.dim(2);
    if batch * m * n == 0 {
        return Ok(());
    }
    let vec = vec_ok(b, trans_b, n, k);
    let mut defs = epi.defines(bias);
    if trans_b && !vec {
        return encode_trans_b(rec, bias, defs, xs, out, (batch, m, n, k));
    }
    let mut b_bs = if b.dim(0) == 1 { 0 } else { k * n };
    let (ao, bo) = (a.layout().offset, b.layout().offset);
    let a_fast = a.is_contiguous() && k % 4 == 0 && ao % 4 == 0;
    // Element strides of A's batch, rows and K (the builder keeps A strided only for VEC).
    let (a_bs, a_rs, a_ks) = if a.is_contiguous() {
        (if a.dim(0) == 1 { 0 } else { m * k }, k, 1)
    } else {
        assert!(vec, "matmul: a strided A operand needs the VEC kernel");
        let st = &a.layout().strides;
        let bs = if a.dim(0) == 1 { 0 } else { st[0] as usize };
        (bs, st[1] as usize, st[2] as usize)
    };
    // A shared B and batches of A rows that follow each other (a linear layer on [B, T, D]):
    // one product over all batch x M rows, which tiles M with less padding.
    let (mut batch, mut m, mut a_bs) = (batch, m, a_bs);
    if batch > 1 && b_bs == 0 && a_bs == m * a_rs {
        (m, batch, a_bs, b_bs) = (batch * m, 1, 0, 0);
    }
    // (row tiles, column tiles, threads per tile): a VEC workgroup computes 64 / CL row blocks of
    // `rows` rows x (CL lanes x 8 columns); scalar tiles are 4 x 4 computed by one thread. A lane
    // holds 32 rows on CPU adapters, 16 on GPUs (R16: 128 accumulators, which a 255-register file
    // holds without spilling).
    let rows = if a.device().cpu_shapes() { 32 } else { 16 };
    let cl = column_lanes(m, n, rows, a.device().caps().subgroup_max_size as usize);
    let (tiles_m, tiles_n, threads) = if vec {
        (m.div_ceil(rows * (64 / cl)), (n / 4).div_ceil(2 * cl), 64)
    } else {
        (m.div_ceil(4), n.div_ceil(4), 1)
    };
    let p = matmul_params((batch, m, n, k), (ao, bo), (a_bs, b_bs), (tiles_m, tiles_n))
        .u(a_rs)
        .u(a_ks);
    if vec {
        defs.push(("VEC", String::new()));
        defs.push(("CL", format!("{cl}u")));
        if rows == 16 {
            defs.push(("R16", String::new()));
        }
        if !a_fast {
            defs.push(("ASTRIDE", String::new()));
        }
        if trans_b {
            defs.push(("BT", String::new()));
        }
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(buffer).collect();
    if bias {
        defs.push(("BIAS", String::new()));
    }
    // Both operands through array textures (a layer per batch, one for a shared operand) where the
    // device reads them faster that way and their rows fit a texture copy.
    let (b_rows, b_cols) = if trans_b { (n, k) } else { (k, n) };
    // A as stored: [M, K] rows, or A^T's [K, M] rows (a weight gradient's x^T, read in place).
    let a_stored = if a_fast {
        Some((m, k))
    } else if a_rs == 1 && a_ks == m {
        Some((k, m))
    } else {
        None
    };
    let layers = |bs: usize| if bs == 0 { 1 } else { batch };
    let dev = a.device();
    // A^T through a texture (TEX_AT) takes 32-row blocks.
    let tex = vec
        && dev.texture_operands()
        && (a_fast || rows == 32)
        && a_stored.is_some_and(|(rows, cols)| {
            (a_bs == 0 || a_bs == rows * cols) && texture_fits(dev, layers(a_bs), rows, cols, ao)
        })
        && texture_fits(dev, layers(b_bs), b_rows, b_cols, bo);
    let textures = if tex {
        defs.push(("TEX", String::new()));
        let op = |buf, offset: usize, bs: usize, rows: usize, cols: usize| TexOperand {
            buffer: buf,
            offset: 4 * offset as u64,
            layout: TexLayout::Rows {
                width: (cols / 4) as u32,
                height: rows as u32,
                layers: layers(bs) as u32,
            },
        };
        let (a_rows, a_cols) = a_stored.expect("checked above");
        vec![
            op(&bufs[0], ao, a_bs, a_rows, a_cols),
            op(&bufs[1], bo, b_bs, b_rows, b_cols),
        ]
    } else {
        vec![]
    };
    let refs: Vec<&wgpu::Buffer> = bufs.iter().skip(textures.len()).collect();
    dispatch_textures(
        rec,
        "matmul.wgsl",
        defs,
        p,
        textures,
        &refs,
        out,
        groups64(batch * tiles_m * tiles_n * threads),
    )
}

/// Column lanes per row block of the VEC kernel for an M x N product: a workgroup computes
/// 64 / CL blocks of 32 rows by CL x 8 columns, so CL (a power of two from the largest subgroup,
/// whose lanes share their A rows, to 64) sets the tile's shape. The one that pads M and N least
/// (N = 384 takes 16 lanes, three tiles of 128 columns, where 64 lanes would pad it to 512),
/// the widest on ties. `lane_rows`: the rows a lane holds (32 or 16).
fn column_lanes(m: usize, n: usize, lane_rows: usize, subgroup_max: usize) -> usize {
    let padded = |cl: usize| {
        let (rows, cols) = (lane_rows * (64 / cl), 8 * cl);
        m.div_ceil(rows) * rows * n.div_ceil(cols) * cols
    };
    let mut best = 64;
    let mut cl = 32;
    while cl >= subgroup_max.clamp(8, 64) {
        if padded(cl) < padded(best) {
            best = cl;
        }
        cl /= 2;
    }
    best
}

/// Whether the VEC kernel can take B3 [Bb, K, N] (contiguous) on its device: it shares A rows across
/// a subgroup with subgroupBroadcast (subgroups of at least 8 lanes) and reads B as vec4 along N.
fn vec_b_ok(b3: &Tensor, n: usize, k: usize) -> bool {
    let caps = b3.device().caps();
    caps.subgroups
        && caps.subgroup_min_size >= 8
        && n % 4 == 0
        && b3.layout().offset % 4 == 0
        && b3.is_contiguous()
        && k > 0
}

/// Whether the VEC kernel can take B3: [Bb, K, N] as `vec_b_ok` says, or with `trans_b` stored
/// [Bb, N, K] (BT), which also reads vec4s along K (K a multiple of 4).
fn vec_ok(b3: &Tensor, trans_b: bool, n: usize, k: usize) -> bool {
    vec_b_ok(b3, n, k) && (!trans_b || k % 4 == 0)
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
    let layout = crate::tensor::Layout {
        shape,
        strides,
        offset: l.offset,
    };
    Some(a.view(Op::Reshape, layout))
}

/// C = A @ B^T with B stored [Bb, N, K]: 4 x 4 blocks of dot products along K.
fn encode_trans_b(
    rec: &mut Recorder,
    bias: bool,
    mut defs: Vec<(&'static str, String)>,
    xs: &[Tensor],
    out: &wgpu::Buffer,
    (batch, m, n, k): (usize, usize, usize, usize),
) -> Result<()> {
    let (a, b) = (&xs[0], &xs[1]);
    let a_bs = if a.dim(0) == 1 { 0 } else { m * k };
    let b_bs = if b.dim(0) == 1 { 0 } else { n * k };
    let (ao, bo) = (a.layout().offset, b.layout().offset);
    let (tiles_m, tiles_n) = (m.div_ceil(4), n.div_ceil(4));
    let p = matmul_params((batch, m, n, k), (ao, bo), (a_bs, b_bs), (tiles_m, tiles_n))
        .u(k)
        .u(1);
    defs.push(("TRANS_B", String::new()));
    if k % 4 == 0 && ao % 4 == 0 && bo % 4 == 0 && k > 0 {
        defs.push(("KVEC", String::new()));
    }
    if bias {
        defs.push(("BIAS", String::new()));
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(buffer).collect();
    let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
    dispatch(
        rec,
        "matmul.wgsl",
        defs,
        p,
        &refs,
        out,
        groups64(batch * tiles_m * tiles_n),
    )
}

/// The parameter block shared by every matmul variant (matmul.wgsl `Params`).
fn matmul_params(
    (batch, m, n, k): (usize, usize, usize, usize),
    (a_off, b_off): (usize, usize),
    (a_bs, b_bs): (usize, usize),
    (tiles_m, tiles_n): (usize, usize),
) -> Params {
    Params::default()
        .u(m)
        .u(n)
        .u(k)
        .u(batch)
        .u(a_off)
        .u(b_off)
        .u(a_bs)
        .u(b_bs)
        .u(tiles_m)
        .u(tiles_n)
}

/// The product kernels' variants, each with every epilogue.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    let epilogues = super::all_epilogues();
    let mut v = Vec::new();
    for f in [
        &[][..],
        &["BIAS"],
        &["VEC"],
        &["VEC", "BIAS"],
        &["VEC", "ASTRIDE"],
        &["VEC", "ASTRIDE", "BIAS"],
        &["VEC", "BT"],
        &["VEC", "BT", "BIAS"],
        &["VEC", "ASTRIDE", "BT"],
        &["VEC", "ASTRIDE", "BT", "BIAS"],
        &["VEC", "TEX"],
        &["VEC", "TEX", "BIAS"],
        &["VEC", "TEX", "BT"],
        &["VEC", "TEX", "BT", "BIAS"],
        &["VEC", "TEX", "ASTRIDE"],
        &["VEC", "TEX", "ASTRIDE", "BT"],
        &["TRANS_B"],
        &["TRANS_B", "KVEC"],
        &["TRANS_B", "KVEC", "BIAS"],
        &["TRANS_B", "BIAS"],
    ] {
        for epi in epilogues {
            let mut base = flag(f);
            base.extend(epi.defines(f.contains(&"BIAS")));
            if f.contains(&"VEC") {
                for cl in ["8u", "64u"] {
                    let mut defs = base.clone();
                    defs.push(("CL", cl.to_string()));
                    v.push(("matmul.wgsl", defs.clone()));
                    defs.push(("R16", String::new()));
                    v.push(("matmul.wgsl", defs));
                }
            } else {
                v.push(("matmul.wgsl", base));
            }
        }
    }
    v
}
