//! Matrix-product kernels: register-blocked products over [B, M, K] x [B, K, N] (or a transposed
//! [B, N, K] second operand) with fused bias, activation and residual epilogues. Shader: matmul.wgsl.

use super::Epilogue;
use super::Operand;
use crate::device::Device;
use crate::device::{dispatch, dispatch_textures, groups64, Params};
use crate::device::{texture_fits, Recorder, TexLayout, TexOperand};
use crate::error::Result;
use crate::layout::Layout;

/// Inputs a3 [Ba, M, K], b3 [Bb, K, N] (or [Bb, N, K] with `trans_b`; Ba, Bb in {1, batch}),
/// optional bias [N], optional residual [batch, M, N] (`epi`); out [batch, M, N].
pub(crate) fn encode_matmul(
    rec: &mut Recorder,
    bias: bool,
    trans_b: bool,
    epi: Epilogue,
    xs: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let (a, b) = (&xs[0], &xs[1]);
    let (batch, m, n) = (shape[0], shape[1], shape[2]);
    let k = a.dim(2);
    if batch * m * n == 0 {
        return Ok(());
    }
    let vec = vec_ok(rec.device(), b.layout(), trans_b, n, k);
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
    let rows = if rec.device().cpu_shapes() { 32 } else { 16 };
    let cl = column_lanes(m, n, rows, rec.device().caps().subgroup_max_size as usize);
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
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(|t| t.buffer().clone()).collect();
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
    let dev = &rec.device().clone();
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
fn vec_b_ok(dev: &Device, b3: &Layout, n: usize, k: usize) -> bool {
    let caps = dev.caps();
    caps.subgroups
        && caps.subgroup_min_size >= 8
        && n % 4 == 0
        && b3.offset % 4 == 0
        && b3.is_contiguous()
        && k > 0
}

/// Whether the VEC kernel can take B3: [Bb, K, N] as `vec_b_ok` says, or with `trans_b` stored
/// [Bb, N, K] (BT), which also reads vec4s along K (K a multiple of 4).
pub(crate) fn vec_ok(dev: &Device, b3: &Layout, trans_b: bool, n: usize, k: usize) -> bool {
    vec_b_ok(dev, b3, n, k) && (!trans_b || k % 4 == 0)
}

/// C = A @ B^T with B stored [Bb, N, K]: 4 x 4 blocks of dot products along K.
fn encode_trans_b(
    rec: &mut Recorder,
    bias: bool,
    mut defs: Vec<(&'static str, String)>,
    xs: &[Operand],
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
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(|t| t.buffer().clone()).collect();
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
