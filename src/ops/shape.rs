//! Data-movement kernels: strided copy, concat, place, pad, index_select and its adjoint
//! (index_add). Shader: shape.wgsl.

use super::Operand;
use crate::device::Recorder;
use crate::device::{dispatch, groups_elem, Params};
use crate::error::Result;
use crate::layout::{collapse, contiguous_strides, numel, step_digits, Layout};

/// Copies the strided view `src` into `dst` laid out as `dst_layout` (same shape).
pub(crate) fn encode_copy(
    rec: &mut Recorder,
    src: &Operand,
    out: &wgpu::Buffer,
    dst_layout: &Layout,
) -> Result<()> {
    let l = src.layout();
    let (shape, st) = collapse(&l.shape, &[&dst_layout.strides, &l.strides]).expect("collapse");
    let n = l.numel();
    if n == 0 {
        return Ok(());
    }
    let p = Params::default()
        .u(n)
        .u(shape.len())
        .u(l.offset)
        .u(dst_layout.offset)
        .dims(&shape)
        .strides(&st[1])
        .strides(&st[0])
        .dims(&step_digits(&shape, 64));
    let defs = vec![
        ("COPY", String::new()),
        ("NDIM", format!("{}u", shape.len())),
    ];
    dispatch(
        rec,
        "shape.wgsl",
        defs,
        p,
        &[src.buffer()],
        out,
        groups_elem(n),
    )
}

pub(crate) fn encode_concat(
    rec: &mut Recorder,
    axis: usize,
    xs: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let strides = contiguous_strides(shape);
    let mut start = 0;
    for x in xs {
        let dst = Layout {
            shape: x.shape().to_vec(),
            strides: strides.clone(),
            offset: start * strides[axis] as usize,
        };
        encode_copy(rec, x, out, &dst)?;
        start += x.dim(axis);
    }
    Ok(())
}

/// `Op::Place`: zeros where no input lies (one fill, only when the inputs leave a gap), then each
/// input copied into its region.
pub(crate) fn encode_place(
    rec: &mut Recorder,
    axis: usize,
    starts: &[usize],
    xs: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let covered: usize = xs.iter().map(|x| x.dim(axis)).sum();
    if covered < shape[axis] {
        crate::ops::elementwise::encode_fill(rec, 0.0, out, shape)?;
    }
    let strides = contiguous_strides(shape);
    for (x, &start) in xs.iter().zip(starts) {
        let dst = Layout {
            shape: x.shape().to_vec(),
            strides: strides.clone(),
            offset: start * strides[axis] as usize,
        };
        encode_copy(rec, x, out, &dst)?;
    }
    Ok(())
}

pub(crate) fn encode_pad(
    rec: &mut Recorder,
    before: &[usize],
    value: f32,
    x: &Operand,
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    let l = x.layout();
    let n = numel(shape);
    let (shape, before, src_shape, src_strides) = collapse_pad(shape, before, l);
    let p = Params::default()
        .u(n)
        .u(shape.len())
        .u(l.offset)
        .f(value)
        .dims(&shape)
        .dims(&before)
        .dims(&src_shape)
        .strides(&src_strides)
        .dims(&step_digits(&shape, 64));
    let defs = vec![
        ("PAD", String::new()),
        ("NDIM", format!("{}u", shape.len())),
    ];
    dispatch(
        rec,
        "shape.wgsl",
        defs,
        p,
        &[x.buffer()],
        out,
        groups_elem(n),
    )
}

/// A padding's (output shape, before, source shape, source strides) with neighbouring unpadded
/// axes merged where the source strides allow (fewer dimensions to decode per element).
fn collapse_pad(
    shape: &[usize],
    before: &[usize],
    l: &Layout,
) -> (Vec<usize>, Vec<usize>, Vec<usize>, Vec<isize>) {
    let (mut sh, mut bf, mut ss, mut st): (Vec<usize>, Vec<usize>, Vec<usize>, Vec<isize>) =
        Default::default();
    for d in 0..shape.len() {
        let plain = shape[d] == l.shape[d];
        let n = sh.len();
        let merge = n > 0
            && plain
            && sh[n - 1] == ss[n - 1]
            && st[n - 1] == l.strides[d] * l.shape[d] as isize;
        if merge {
            sh[n - 1] *= shape[d];
            ss[n - 1] *= l.shape[d];
            st[n - 1] = l.strides[d];
        } else {
            sh.push(shape[d]);
            bf.push(before[d]);
            ss.push(l.shape[d]);
            st.push(l.strides[d]);
        }
    }
    (sh, bf, ss, st)
}

pub(crate) fn encode_index(
    rec: &mut Recorder,
    axis: usize,
    xs: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
    select: bool,
) -> Result<()> {
    let (src, idx) = (&xs[0], &xs[1]);
    let inner: usize = shape[axis + 1..].iter().product();
    let n = numel(shape);
    let p = Params::default()
        .u(n)
        .u(src.dim(axis))
        .u(shape[axis])
        .u(inner.max(1))
        .u(idx.numel())
        .u(src.layout().offset);
    let variant = if select { "INDEX_SELECT" } else { "INDEX_ADD" };
    let defs = vec![("INDEX", String::new()), (variant, String::new())];
    dispatch(
        rec,
        "shape.wgsl",
        defs,
        p,
        &[src.buffer(), idx.buffer()],
        out,
        groups_elem(n),
    )
}

/// The shape kernels' variants.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    let mut v = Vec::new();
    v.push(("shape.wgsl", flag(&["COPY"])));
    v.push(("shape.wgsl", flag(&["PAD"])));
    v.push(("shape.wgsl", flag(&["INDEX", "INDEX_SELECT"])));
    v.push(("shape.wgsl", flag(&["INDEX", "INDEX_ADD"])));
    v
}
