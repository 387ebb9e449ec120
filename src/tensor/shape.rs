//! Views (reshape, permute, expand, slice, flip) that change only a `Tensor`'s layout, and the
//! data-movement nodes: contiguous copy, concat, place, pad, index_select and its adjoint. The
//! kernels: `crate::ops::shape`.

use super::Tensor;
use crate::layout::{contiguous_strides, numel, view_strides, Layout};
use crate::ops::Op;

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
