//! Shape, signed strides and an element offset: a view into a buffer. Permute, expand (stride 0),
//! slice and flip (negative stride) change only the layout.

/// The most dimensions a strided kernel decodes.
pub const MAX_DIMS: usize = 6;

#[derive(Clone, Debug, PartialEq, Eq, Hash)]
pub struct Layout {
    pub shape: Vec<usize>,
    pub strides: Vec<isize>,
    pub offset: usize,
}

pub fn numel(shape: &[usize]) -> usize {
    shape.iter().product()
}

pub fn contiguous_strides(shape: &[usize]) -> Vec<isize> {
    let mut s = vec![0isize; shape.len()];
    let mut acc = 1isize;
    for i in (0..shape.len()).rev() {
        s[i] = acc;
        acc *= shape[i] as isize;
    }
    s
}

impl Layout {
    pub fn contiguous(shape: &[usize]) -> Self {
        Layout {
            shape: shape.to_vec(),
            strides: contiguous_strides(shape),
            offset: 0,
        }
    }
    pub fn numel(&self) -> usize {
        numel(&self.shape)
    }
    /// Row-major with no gaps (size-1 axes may have any stride).
    pub fn is_contiguous(&self) -> bool {
        let want = contiguous_strides(&self.shape);
        self.shape
            .iter()
            .zip(self.strides.iter().zip(&want))
            .all(|(&n, (&s, &w))| n == 1 || s == w)
    }
    /// Element offset of a multi-index.
    pub fn index(&self, idx: &[usize]) -> usize {
        let mut o = self.offset as isize;
        for (i, s) in idx.iter().zip(&self.strides) {
            o += *i as isize * s;
        }
        o as usize
    }
    /// Merges adjacent axes that are contiguous with each other and drops size-1 axes, so that strided
    /// kernels see as few dimensions as possible. Keeps the element order.
    pub fn collapsed(&self) -> (Vec<usize>, Vec<isize>) {
        collapse(&self.shape, &[&self.strides]).map_or_else(
            || (self.shape.clone(), self.strides.clone()),
            |(shape, mut strides)| (shape, strides.remove(0)),
        )
    }
}

/// Collapses axes jointly for several stride sets over one shape. Returns None if nothing changes.
pub fn collapse(shape: &[usize], strides: &[&[isize]]) -> Option<(Vec<usize>, Vec<Vec<isize>>)> {
    let mut out_shape: Vec<usize> = Vec::new();
    let mut out_strides: Vec<Vec<isize>> = vec![Vec::new(); strides.len()];
    for ax in 0..shape.len() {
        if shape[ax] == 1 {
            continue;
        }
        let mergeable = !out_shape.is_empty()
            && strides.iter().enumerate().all(|(k, s)| {
                let last = *out_strides[k].last().unwrap();
                last == s[ax] * shape[ax] as isize
            });
        if mergeable {
            let n = out_shape.len() - 1;
            out_shape[n] *= shape[ax];
            for (k, s) in strides.iter().enumerate() {
                out_strides[k][n] = s[ax];
            }
        } else {
            out_shape.push(shape[ax]);
            for (k, s) in strides.iter().enumerate() {
                out_strides[k].push(s[ax]);
            }
        }
    }
    if out_shape.is_empty() {
        out_shape.push(1);
        for s in out_strides.iter_mut() {
            s.push(1);
        }
    }
    Some((out_shape, out_strides))
}

/// Strides that view the elements of (`shape`, `strides`) in row-major order as `new_shape`
/// without moving them, or None where no strides can (PyTorch's `computeStride` rule: the new
/// axes must split or merge runs of old axes that are contiguous with each other; size-1 axes
/// of either side are free).
pub fn view_strides(shape: &[usize], strides: &[isize], new_shape: &[usize]) -> Option<Vec<isize>> {
    debug_assert_eq!(numel(shape), numel(new_shape));
    if numel(shape) == 0 {
        return Some(contiguous_strides(new_shape));
    }
    let mut out = vec![0isize; new_shape.len()];
    // Walk both shapes from the last axis; each chunk of old axes that are contiguous with each
    // other is matched by a run of new axes with the same element count.
    let mut nd = new_shape.len();
    let (mut chunk_numel, mut view_numel) = (1usize, 1usize);
    let mut base = *strides.last().unwrap_or(&1);
    for d in (0..shape.len()).rev() {
        chunk_numel *= shape[d];
        let chunk_ends =
            d == 0 || (shape[d - 1] != 1 && strides[d - 1] != chunk_numel as isize * base);
        if !chunk_ends {
            continue;
        }
        while nd > 0 && (view_numel < chunk_numel || new_shape[nd - 1] == 1) {
            out[nd - 1] = view_numel as isize * base;
            view_numel *= new_shape[nd - 1];
            nd -= 1;
        }
        if view_numel != chunk_numel {
            return None;
        }
        if d > 0 {
            base = strides[d - 1];
            chunk_numel = 1;
            view_numel = 1;
        }
    }
    (nd == 0).then_some(out)
}

/// The broadcast of two shapes (NumPy rules), or None.
pub fn broadcast_shapes(a: &[usize], b: &[usize]) -> Option<Vec<usize>> {
    let n = a.len().max(b.len());
    let mut out = vec![0; n];
    for i in 0..n {
        let da = if i + a.len() >= n {
            a[i + a.len() - n]
        } else {
            1
        };
        let db = if i + b.len() >= n {
            b[i + b.len() - n]
        } else {
            1
        };
        out[i] = match (da, db) {
            (x, y) if x == y => x,
            (1, y) => y,
            (x, 1) => x,
            _ => return None,
        };
    }
    Some(out)
}

/// The row-major digits of the linear distance `step` in `shape`: what `advance` in
/// common/index.wgsl adds to an invocation's coordinates to reach its next element, `step` (the
/// 64 invocations of a workgroup) further on, without dividing.
pub fn step_digits(shape: &[usize], step: usize) -> Vec<usize> {
    let mut rem = step;
    let mut digits = vec![0; shape.len()];
    for (d, &n) in shape.iter().enumerate().rev() {
        digits[d] = rem % n.max(1);
        rem /= n.max(1);
    }
    digits
}

#[cfg(test)]
mod tests {
    use super::*;
    #[test]
    fn collapse_merges_contiguous_axes() {
        let l = Layout::contiguous(&[2, 3, 4]);
        assert_eq!(l.collapsed(), (vec![24], vec![1]));
        let t = Layout {
            shape: vec![3, 2],
            strides: vec![1, 3],
            offset: 0,
        };
        assert_eq!(t.collapsed(), (vec![3, 2], vec![1, 3]));
        assert_eq!(broadcast_shapes(&[3, 1], &[4]), Some(vec![3, 4]));
        assert_eq!(broadcast_shapes(&[3], &[4]), None);
    }

    /// Checks a view against the element order it must keep.
    fn same_elements(shape: &[usize], strides: &[isize], new: &[usize], ns: &[isize]) {
        let old = Layout {
            shape: shape.to_vec(),
            strides: strides.to_vec(),
            offset: 100,
        };
        let view = Layout {
            shape: new.to_vec(),
            strides: ns.to_vec(),
            offset: 100,
        };
        let walk = |l: &Layout| -> Vec<usize> {
            (0..l.numel())
                .map(|i| {
                    let idx: Vec<usize> = step_digits(&l.shape, i);
                    l.index(&idx)
                })
                .collect()
        };
        assert_eq!(walk(&old), walk(&view), "{shape:?} {strides:?} as {new:?}");
    }

    #[test]
    fn view_strides_split_merge_and_refuse() {
        // A slice of a fused qkv [B, T, 3, H, d] viewed without its size-1 axis.
        let (sh, st) = ([2, 5, 1, 3, 4], [180isize, 36, 12, 4, 1]);
        let v = view_strides(&sh, &st, &[2, 5, 3, 4]).unwrap();
        assert_eq!(v, vec![180, 36, 4, 1]);
        same_elements(&sh, &st, &[2, 5, 3, 4], &v);
        // Merging H and d (contiguous with each other) and splitting T.
        let v = view_strides(&sh, &st, &[2, 5, 1, 12]).unwrap();
        same_elements(&sh, &st, &[2, 5, 1, 12], &v);
        // A permuted view: its own axes split, swapped ones refused.
        let (sh, st) = ([3, 4, 6], [6isize, 18, 1]);
        let v = view_strides(&sh, &st, &[3, 2, 2, 2, 3]).unwrap();
        same_elements(&sh, &st, &[3, 2, 2, 2, 3], &v);
        assert_eq!(view_strides(&sh, &st, &[12, 6]), None);
        // Flipped axis (negative stride) split in two.
        let v = view_strides(&[6, 2], &[-2, 1], &[2, 3, 2]).unwrap();
        same_elements(&[6, 2], &[-2, 1], &[2, 3, 2], &v);
        // Contiguous data takes any shape.
        let v = view_strides(&[4, 6], &[6, 1], &[2, 12]).unwrap();
        assert_eq!(v, vec![12, 1]);
    }
}
