//! Matrix products: `matmul` with batch broadcasting, an optional fused bias over the last axis, and
//! `linear` in PyTorch's [out, in] weight layout. Shader: matmul.wgsl.

use super::Op;
use crate::device::Recorder;
use crate::error::Result;
use crate::tensor::exec::{buffer, dispatch, groups64, Params};
use crate::tensor::layout::broadcast_shapes;
use crate::tensor::Tensor;

impl Tensor {
    /// a [.., M, K] @ b [.., K, N] with broadcast batch axes.
    #[track_caller]
    pub fn matmul(&self, b: &Tensor) -> Tensor {
        self.matmul_impl(b, None)
    }

    /// a @ b + bias, bias of shape [N], fused into the kernel.
    #[track_caller]
    pub fn matmul_bias(&self, b: &Tensor, bias: &Tensor) -> Tensor {
        self.matmul_impl(b, Some(bias))
    }

    /// x [.., in] @ w^T + bias, with w [out, in] as PyTorch stores `nn.Linear`.
    #[track_caller]
    pub fn linear(&self, w: &Tensor, bias: Option<&Tensor>) -> Tensor {
        self.matmul_impl(&w.t(), bias)
    }

    #[track_caller]
    fn matmul_impl(&self, b: &Tensor, bias: Option<&Tensor>) -> Tensor {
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
        let a3 = flat(a, ba, m, k);
        // A transposed view of contiguous data is read in place by the TRANS_B kernel.
        let trans_b = !b.is_contiguous() && b.t().is_contiguous();
        let b3 = if trans_b {
            flat(&b.t(), bb, n, k)
        } else {
            flat(b, bb, k, n)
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
        let out = Tensor::pending(
            a.device(),
            Op::Matmul {
                bias: bias.is_some(),
                trans_b,
            },
            ins,
            &[batch, m, n],
        );
        let mut shape = bs;
        shape.extend([m, n]);
        out.reshape(&shape)
    }
}

/// Inputs a3 [Ba, M, K], b3 [Bb, K, N] (or [Bb, N, K] with `trans_b`; Ba, Bb in {1, batch}),
/// optional bias [N]; out [batch, M, N].
pub(crate) fn encode_matmul(
    rec: &mut Recorder,
    bias: bool,
    trans_b: bool,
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
    if trans_b {
        return encode_trans_b(rec, bias, xs, out, (batch, m, n, k));
    }
    let a_bs = if a.dim(0) == 1 { 0 } else { m * k };
    let b_bs = if b.dim(0) == 1 { 0 } else { k * n };
    let (ao, bo) = (a.layout().offset, b.layout().offset);
    // VEC shares A rows across a subgroup with subgroupBroadcast: it needs subgroups of at least 8 lanes.
    let caps = a.device().caps();
    let sub8 = caps.subgroups && caps.subgroup_min_size >= 8;
    let vec = sub8 && k % 4 == 0 && n % 4 == 0 && ao % 4 == 0 && bo % 4 == 0 && k > 0;
    // (row tiles, column tiles, threads per tile): VEC tiles are 32 rows x (64 lanes x 8 columns)
    // computed by one workgroup; scalar tiles are 4 x 4 computed by one thread.
    let (tiles_m, tiles_n, threads) = if vec {
        (m.div_ceil(32), (n / 4).div_ceil(128), 64)
    } else {
        (m.div_ceil(4), n.div_ceil(4), 1)
    };
    let p = matmul_params((batch, m, n, k), (ao, bo), (a_bs, b_bs), (tiles_m, tiles_n));
    let mut defs = vec![];
    if vec {
        defs.push(("VEC", String::new()));
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(buffer).collect();
    if bias {
        defs.push(("BIAS", String::new()));
    }
    let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
    dispatch(
        rec,
        "matmul.wgsl",
        defs,
        p,
        &refs,
        out,
        groups64(batch * tiles_m * tiles_n * threads),
    )
}

/// C = A @ B^T with B stored [Bb, N, K]: 4 x 4 blocks of dot products along K.
fn encode_trans_b(
    rec: &mut Recorder,
    bias: bool,
    xs: &[Tensor],
    out: &wgpu::Buffer,
    (batch, m, n, k): (usize, usize, usize, usize),
) -> Result<()> {
    let (a, b) = (&xs[0], &xs[1]);
    let a_bs = if a.dim(0) == 1 { 0 } else { m * k };
    let b_bs = if b.dim(0) == 1 { 0 } else { n * k };
    let (ao, bo) = (a.layout().offset, b.layout().offset);
    let (tiles_m, tiles_n) = (m.div_ceil(4), n.div_ceil(4));
    let p = matmul_params((batch, m, n, k), (ao, bo), (a_bs, b_bs), (tiles_m, tiles_n));
    let mut defs = vec![("TRANS_B", String::new())];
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
