//! Views (reshape, permute, expand, slice, flip) that change only the layout, and the data-movement
//! kernels: contiguous copy, concat, pad, index_select and its adjoint. Shader: shape.wgsl.

use super::Op;
use crate::device::Recorder;
use crate::device::{dispatch, groups_elem, Params};
use crate::error::Result;
use crate::tensor::exec::buffer;
use crate::tensor::layout::{
    collapse, contiguous_strides, numel, step_digits, view_strides, Layout,
};
use crate::tensor::Tensor;

impl Tensor {
    /// Same elements in a new shape; copies first when the view is not contiguous. One entry may be
    /// `usize::MAX` to infer it.
    #[track_caller]
    pub fn reshape(&self, shape: &[usize]) -> Tensor {
        let mut shape = shape.to_vec();
        if let Some(pos) = shape.iter().position(|&d| d == usize::MAX) {
            let rest: usize = shape
                .iter()
                .enumerate()
                .filter(|(i, _)| *i != pos)
                .map(|(_, d)| d)
                .product();
            shape[pos] = if rest == 0 { 0 } else { self.numel() / rest };
        }
        assert_eq!(
            numel(&shape),
            self.numel(),
            "reshape: cannot view {:?} as {:?}",
            self.shape(),
            shape
        );
        if shape == self.shape() {
            return self.clone();
        }
        // A view where the strides allow one (PyTorch's rule), a contiguous copy otherwise.
        let l = self.layout();
        if let Some(strides) = view_strides(&l.shape, &l.strides, &shape) {
            let layout = Layout {
                shape,
                strides,
                offset: l.offset,
            };
            return self.view(Op::Reshape, layout);
        }
        let src = self.contiguous();
        let layout = Layout {
            shape: shape.clone(),
            strides: contiguous_strides(&shape),
            offset: src.layout().offset,
        };
        src.view(Op::Reshape, layout)
    }

    #[track_caller]
    pub fn permute(&self, perm: &[usize]) -> Tensor {
        let r = self.rank();
        let mut seen = vec![false; r];
        assert!(
            perm.len() == r
                && perm
                    .iter()
                    .all(|&p| p < r && !std::mem::replace(&mut seen[p], true)),
            "permute: {perm:?} is not a permutation of the axes of {:?}",
            self.shape()
        );
        let l = self.layout();
        let layout = Layout {
            shape: perm.iter().map(|&p| l.shape[p]).collect(),
            strides: perm.iter().map(|&p| l.strides[p]).collect(),
            offset: l.offset,
        };
        self.view(Op::Permute(perm.to_vec()), layout)
    }

    /// Swaps the last two axes.
    pub fn t(&self) -> Tensor {
        let r = self.rank();
        assert!(r >= 2, "t() needs a matrix, got {:?}", self.shape());
        let mut perm: Vec<usize> = (0..r).collect();
        perm.swap(r - 2, r - 1);
        self.permute(&perm)
    }

    /// Broadcasts to `shape` (NumPy rules) with zero strides; no copy.
    #[track_caller]
    pub fn expand(&self, shape: &[usize]) -> Tensor {
        if self.shape() == shape {
            return self.clone();
        }
        let l = self.layout();
        assert!(
            shape.len() >= l.shape.len(),
            "expand: {:?} to {:?}",
            l.shape,
            shape
        );
        let lead = shape.len() - l.shape.len();
        let mut strides = vec![0isize; shape.len()];
        for i in 0..l.shape.len() {
            let (have, want) = (l.shape[i], shape[lead + i]);
            assert!(
                have == want || have == 1,
                "expand: cannot broadcast {:?} to {:?}",
                l.shape,
                shape
            );
            strides[lead + i] = if have == want { l.strides[i] } else { 0 };
        }
        self.view(
            Op::Expand,
            Layout {
                shape: shape.to_vec(),
                strides,
                offset: l.offset,
            },
        )
    }

    /// Elements `start..end` along `axis`.
    #[track_caller]
    pub fn slice(&self, axis: usize, start: usize, end: usize) -> Tensor {
        assert!(
            axis < self.rank() && start <= end && end <= self.dim(axis),
            "slice: {start}..{end} on axis {axis} of {:?}",
            self.shape()
        );
        let l = self.layout();
        let mut layout = l.clone();
        layout.shape[axis] = end - start;
        layout.offset = (l.offset as isize + start as isize * l.strides[axis]) as usize;
        self.view(Op::Slice { axis, start }, layout)
    }

    pub fn flip(&self, axis: usize) -> Tensor {
        let l = self.layout();
        let mut layout = l.clone();
        let n = l.shape[axis];
        if n > 0 {
            layout.offset = (l.offset as isize + (n as isize - 1) * l.strides[axis]) as usize;
        }
        layout.strides[axis] = -l.strides[axis];
        self.view(Op::Flip(axis), layout)
    }

    pub fn unsqueeze(&self, axis: usize) -> Tensor {
        let mut s = self.shape().to_vec();
        s.insert(axis, 1);
        self.reshape(&s)
    }

    pub fn squeeze(&self, axis: usize) -> Tensor {
        assert_eq!(
            self.dim(axis),
            1,
            "squeeze: axis {axis} of {:?} is not 1",
            self.shape()
        );
        let mut s = self.shape().to_vec();
        s.remove(axis);
        self.reshape(&s)
    }

    /// A row-major copy unless the view already is one.
    pub fn contiguous(&self) -> Tensor {
        if self.is_contiguous() {
            return self.clone();
        }
        Tensor::pending(self.device(), Op::Copy, vec![self.clone()], self.shape())
    }

    /// A contiguous copy in a buffer of its own, whatever the layout.
    pub fn copy_owned(&self) -> Tensor {
        Tensor::pending(self.device(), Op::Copy, vec![self.clone()], self.shape())
    }

    /// Row-major and starting at element 0 of its buffer (copies otherwise); for kernels that take
    /// whole buffers.
    pub fn compact(&self) -> Tensor {
        if self.is_contiguous() && self.layout().offset == 0 {
            return self.clone();
        }
        Tensor::pending(self.device(), Op::Copy, vec![self.clone()], self.shape())
    }

    #[track_caller]
    pub fn concat(ts: &[Tensor], axis: usize) -> Tensor {
        assert!(!ts.is_empty(), "concat of no tensors");
        let mut shape = ts[0].shape().to_vec();
        for t in &ts[1..] {
            let ok = t.rank() == shape.len()
                && (0..shape.len()).all(|i| i == axis || t.dim(i) == shape[i]);
            assert!(
                ok,
                "concat on axis {axis}: {:?} and {:?}",
                ts[0].shape(),
                t.shape()
            );
        }
        shape[axis] = ts.iter().map(|t| t.dim(axis)).sum();
        Tensor::pending(ts[0].device(), Op::Concat { axis }, ts.to_vec(), &shape)
    }

    pub fn stack(ts: &[Tensor], axis: usize) -> Tensor {
        let us: Vec<Tensor> = ts.iter().map(|t| t.unsqueeze(axis)).collect();
        Tensor::concat(&us, axis)
    }

    /// Constant padding: `before[i]` and `after[i]` elements on axis i.
    #[track_caller]
    pub fn pad(&self, before: &[usize], after: &[usize], value: f32) -> Tensor {
        assert!(
            before.len() == self.rank() && after.len() == self.rank(),
            "pad: {} axes for {:?}",
            before.len(),
            self.shape()
        );
        let shape: Vec<usize> = (0..self.rank())
            .map(|i| self.dim(i) + before[i] + after[i])
            .collect();
        let op = Op::Pad {
            before: before.to_vec(),
            after: after.to_vec(),
            value,
        };
        Tensor::pending(self.device(), op, vec![self.clone()], &shape)
    }

    /// `self + other` where each is zero outside one band along the same axis (a pending
    /// zero `pad` on that axis alone, or a `place`) and the bands are disjoint: one `place` node
    /// that writes every element once, instead of two paddings and an add. None otherwise. The
    /// gradients of slices of one tensor (q, k and v of a fused projection) meet this way.
    pub(crate) fn add_disjoint_bands(&self, other: &Tensor) -> Option<Tensor> {
        if self.shape() != other.shape() {
            return None;
        }
        let (axis, mut parts) = bands(self)?;
        let (axis2, more) = bands(other)?;
        if axis != axis2 {
            return None;
        }
        parts.extend(more);
        parts.sort_by_key(|(start, _)| *start);
        let disjoint = parts
            .windows(2)
            .all(|w| w[0].0 + w[0].1.dim(axis) <= w[1].0);
        if !disjoint {
            return None;
        }
        let (starts, inputs): (Vec<usize>, Vec<Tensor>) = parts.into_iter().unzip();
        Some(Tensor::pending(
            self.device(),
            Op::Place { axis, starts },
            inputs,
            self.shape(),
        ))
    }

    /// The parts of a pending zero padding along one axis, or of a `place`: a partial sum that
    /// `add_disjoint_bands` may still merge (the backward pass realizes its parts, not it).
    pub(crate) fn pending_band_parts(&self) -> Option<Vec<Tensor>> {
        bands(self).map(|(_, parts)| parts.into_iter().map(|(_, t)| t).collect())
    }

    /// Rows `idx` (integer values stored as f32) along `axis`.
    #[track_caller]
    pub fn index_select(&self, axis: usize, idx: &Tensor) -> Tensor {
        assert_eq!(
            idx.rank(),
            1,
            "index_select: indices must be 1-D, got {:?}",
            idx.shape()
        );
        let mut shape = self.shape().to_vec();
        shape[axis] = idx.numel();
        Tensor::pending(
            self.device(),
            Op::IndexSelect { axis },
            vec![self.contiguous(), idx.compact()],
            &shape,
        )
    }

    /// The adjoint of `index_select`: row i of `self` is added to row `idx[i]` of a zero tensor with
    /// `size` rows on `axis`.
    pub fn index_add(&self, axis: usize, idx: &Tensor, size: usize) -> Tensor {
        let mut shape = self.shape().to_vec();
        shape[axis] = size;
        Tensor::pending(
            self.device(),
            Op::IndexAdd { axis, size },
            vec![self.contiguous(), idx.compact()],
            &shape,
        )
    }
}

/// Copies the strided view `src` into `dst` laid out as `dst_layout` (same shape).
pub(crate) fn encode_copy(
    rec: &mut Recorder,
    src: &Tensor,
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
        &[&buffer(src)],
        out,
        groups_elem(n),
    )
}

pub(crate) fn encode_concat(
    rec: &mut Recorder,
    axis: usize,
    xs: &[Tensor],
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

/// (axis, [(start, part)]) of a tensor that is zero outside bands along one axis.
fn bands(t: &Tensor) -> Option<(usize, Vec<(usize, Tensor)>)> {
    match t.pending_node()? {
        (
            Op::Pad {
                before,
                after,
                value,
            },
            inputs,
        ) if value == 0.0 => {
            let mut padded = (0..before.len()).filter(|&i| before[i] + after[i] > 0);
            let axis = padded.next()?;
            if padded.next().is_some() {
                return None;
            }
            Some((axis, vec![(before[axis], inputs[0].clone())]))
        }
        (Op::Place { axis, starts }, inputs) => {
            Some((axis, starts.into_iter().zip(inputs).collect()))
        }
        _ => None,
    }
}

/// `Op::Place`: zeros where no input lies (one fill, only when the inputs leave a gap), then each
/// input copied into its region.
pub(crate) fn encode_place(
    rec: &mut Recorder,
    axis: usize,
    starts: &[usize],
    xs: &[Tensor],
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
    x: &Tensor,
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
        &[&buffer(x)],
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
    xs: &[Tensor],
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
        &[&buffer(src), &buffer(idx)],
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
