//! Reductions: sum, mean and max over any set of axes or over everything. The kernel always reduces
//! the trailing axes of a view; other axis sets are permuted to the end first (a view, no copy).
//! Shader: reduce.wgsl.

use super::{Op, ReduceOp};
use crate::device::Recorder;
use crate::device::{dispatch, groups64, Params};
use crate::error::Result;
use crate::tensor::exec::buffer;
use crate::tensor::Tensor;

/// Rows shorter than this are reduced by one thread each; longer rows get a 64-wide workgroup.
const ROW_PER_THREAD_MAX: usize = 256;

/// Long rows of a 2-D view are walked one per thread when there are at least this many of them.
const ROWS2D_MIN_ROWS: usize = 128;

impl Tensor {
    #[track_caller]
    fn reduce(&self, op: ReduceOp, axes: &[usize], keepdim: bool) -> Tensor {
        let r = self.rank();
        let mut axes = axes.to_vec();
        axes.sort_unstable();
        axes.dedup();
        assert!(
            axes.iter().all(|&a| a < r),
            "reduce over axes {axes:?} of {:?}",
            self.shape()
        );
        // Reduced trailing axes first (contiguous rows), then the rest of the axes over the
        // smaller result: a conv bias gradient (sum over B, H, W) walks rows of H x W instead of
        // one thread per channel striding over the whole tensor.
        let tail = (0..r).rev().take_while(|a| axes.contains(a)).count();
        if tail > 0 && tail < axes.len() {
            let first: Vec<usize> = (r - tail..r).collect();
            let rest: Vec<usize> = axes[..axes.len() - tail].to_vec();
            let out = self.reduce(op, &first, false).reduce(op, &rest, false);
            if !keepdim {
                return out;
            }
            let ks: Vec<usize> = (0..r)
                .map(|a| if axes.contains(&a) { 1 } else { self.dim(a) })
                .collect();
            return out.reshape(&ks);
        }
        let kept: Vec<usize> = (0..r).filter(|a| !axes.contains(a)).collect();
        let perm: Vec<usize> = kept.iter().chain(axes.iter()).copied().collect();
        let v = if perm.iter().enumerate().all(|(i, &p)| i == p) {
            self.clone()
        } else {
            self.permute(&perm)
        };
        let out_shape: Vec<usize> = kept.iter().map(|&a| self.dim(a)).collect();
        let out = Tensor::pending(
            self.device(),
            Op::Reduce {
                op,
                axes: axes.len(),
            },
            vec![v],
            &out_shape,
        );
        if keepdim {
            let ks: Vec<usize> = (0..r)
                .map(|a| if axes.contains(&a) { 1 } else { self.dim(a) })
                .collect();
            out.reshape(&ks)
        } else {
            out
        }
    }

    /// The element-wise sum of this tensor over the ranks of the device's data-parallel group
    /// (itself in a group of one); differentiable.
    pub fn all_reduce(&self) -> Tensor {
        if self.device().collective().size() == 1 {
            return self.clone();
        }
        let x = self.contiguous();
        Tensor::pending(self.device(), Op::AllReduce, vec![x], self.shape())
    }

    pub fn sum(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce(ReduceOp::Sum, axes, keepdim)
    }
    pub fn max(&self, axes: &[usize], keepdim: bool) -> Tensor {
        self.reduce(ReduceOp::Max, axes, keepdim)
    }
    pub fn mean(&self, axes: &[usize], keepdim: bool) -> Tensor {
        let count: usize = axes.iter().map(|&a| self.dim(a)).product();
        self.sum(axes, keepdim).scale(1.0 / count as f32)
    }
    pub fn sum_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.sum(&axes, false)
    }
    pub fn mean_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.mean(&axes, false)
    }
    pub fn max_all(&self) -> Tensor {
        let axes: Vec<usize> = (0..self.rank()).collect();
        self.max(&axes, false)
    }

    /// Sums a broadcast result back to `shape` (the adjoint of `expand`).
    #[track_caller]
    pub fn sum_to_shape(&self, shape: &[usize]) -> Tensor {
        if self.shape() == shape {
            return self.clone();
        }
        let lead = self.rank() - shape.len();
        let axes: Vec<usize> = (0..self.rank())
            .filter(|&i| i < lead || (shape[i - lead] == 1 && self.dim(i) != 1))
            .collect();
        self.sum(&axes, true).reshape(shape)
    }
}

pub(crate) fn encode_reduce(
    rec: &mut Recorder,
    op: ReduceOp,
    axes: usize,
    x: &Tensor,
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
    dispatch(rec, "reduce.wgsl", defs, p, &[&buffer(x)], out, groups)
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
