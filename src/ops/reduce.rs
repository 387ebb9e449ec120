//! The reduction kernel: sum or max over the trailing axes of a strided view (the builders in
//! `crate::tensor` permute other axis sets there first). Shader: reduce.wgsl.

use super::Operand;
use super::ReduceOp;
use crate::device::Recorder;
use crate::device::{dispatch, groups64, Params};
use crate::error::Result;

/// Rows shorter than this are reduced by one thread each; longer rows get a 64-wide workgroup.
const ROW_PER_THREAD_MAX: usize = 256;

/// Long rows of a 2-D view are walked one per thread when there are at least this many of them.
const ROWS2D_MIN_ROWS: usize = 128;

pub(crate) fn encode_reduce(
    rec: &mut Recorder,
    op: ReduceOp,
    axes: usize,
    x: &Operand,
    out: &wgpu::Buffer,
) -> Result<()> {
    let l = x.layout();
    let rank = l.shape.len();
    let r: usize = l.shape[rank - axes..].iter().product();
    let n_out: usize = l.shape[..rank - axes].iter().product();
    let (mut shape, mut strides) = l.collapsed();
    // A view that collapses to one axis is (n_out, r) rows of it.
    if shape.len() == 1 && n_out > 1 {
        let s = strides[0];
        (shape, strides) = (vec![n_out, r], vec![s * r as isize, s]);
    }
    let p = Params::default()
        .u(n_out)
        .u(r)
        .u(shape.len())
        .u(l.offset)
        .dims(&shape)
        .strides(&strides);
    let mut defs = vec![
        (
            if op == ReduceOp::Sum {
                "OP_SUM"
            } else {
                "OP_MAX"
            },
            String::new(),
        ),
        ("NDIM", format!("{}u", shape.len())),
    ];
    // A 2-D view split exactly at (n_out, r) walks its rows by pointer steps where there are
    // enough rows to fill the device (or the rows are short).
    let rows2d = shape.len() == 2
        && shape[0] == n_out
        && (r < ROW_PER_THREAD_MAX || n_out >= ROWS2D_MIN_ROWS);
    let groups = if rows2d {
        defs.push(("ROWS2D", String::new()));
        groups64(n_out)
    } else if r < ROW_PER_THREAD_MAX {
        defs.push(("ROW_PER_THREAD", String::new()));
        groups64(n_out)
    } else {
        if shape.len() == 2 && shape[0] == n_out {
            defs.push(("STEP2D", String::new()));
        }
        n_out as u32
    };
    dispatch(rec, "reduce.wgsl", defs, p, &[x.buffer()], out, groups)
}

/// The reductions' variants.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    let mut v = Vec::new();
    for op in ["OP_SUM", "OP_MAX"] {
        v.push(("reduce.wgsl", flag(&[op])));
        v.push(("reduce.wgsl", flag(&[op, "ROW_PER_THREAD"])));
        v.push(("reduce.wgsl", flag(&[op, "ROWS2D"])));
        v.push(("reduce.wgsl", flag(&[op, "STEP2D"])));
    }
    v
}
