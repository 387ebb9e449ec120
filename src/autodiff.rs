//! Reverse-mode autodiff over the recorded tape. Each op's entry saves only what its rule reads
//! (`saves`, PyTorch's saved tensors); `backward` walks the tape from a scalar in reverse
//! topological order, takes each node's saved tensors and upstream gradient as it uses them, and
//! realizes the gradients built so far every `CHUNK` nodes, so a step holds its saved activations
//! plus one chunk's working set rather than every forward output and every gradient at once.
//! Leaf gradients are summed in place into one buffer per leaf (`.grad()`), across `backward` calls
//! until cleared, as PyTorch accumulates `.grad`.

use crate::error::Result;
use crate::ops::{Act, BinaryOp, ConvGeom, Epilogue, Op, ReduceOp, UnaryOp};
use crate::tensor::{enable_grad, no_grad, Block, Meta, SavedTensor, Tensor};
use std::collections::{BTreeMap, HashMap};
use std::sync::Arc;

/// Tape nodes walked between two realizations of the pending gradients.
const CHUNK: usize = 24;

/// The leaves' gradients after a `backward`, by tensor id.
pub struct Gradients(HashMap<u64, Tensor>);

impl Gradients {
    pub fn get(&self, t: &Tensor) -> Option<&Tensor> {
        self.0.get(&t.id())
    }
    pub fn len(&self) -> usize {
        self.0.len()
    }
    pub fn is_empty(&self) -> bool {
        self.0.is_empty()
    }
}

/// Which inputs (by position) and whether the output a node's rule reads, given which inputs need
/// a gradient. Exhaustive over `Op`; kept next to `rule` so the two agree.
pub(crate) fn saves(op: &Op, needs: &[bool]) -> (Vec<bool>, bool) {
    let n = needs.len();
    let none = (vec![false; n], false);
    let need = |i: usize| needs.get(i).copied().unwrap_or(false);
    match op {
        Op::Upload | Op::Fill { .. } | Op::Rand { .. } | Op::Copy | Op::AllReduce => none,
        // ReLU's derivative reads as well from its output, which its user usually saves anyway
        // (the next convolution's input): one buffer instead of two.
        Op::Unary(UnaryOp::Relu) => (vec![false], true),
        Op::Unary(_) => (vec![true], false),
        Op::Binary(b) => match b {
            BinaryOp::Add | BinaryOp::Sub => none,
            BinaryOp::Mul => (vec![need(1), need(0)], false),
            BinaryOp::Div => (vec![false, true], need(1)),
            BinaryOp::Pow => (vec![true, true], need(1)),
            BinaryOp::Maximum | BinaryOp::Minimum => (vec![true, true], false),
            BinaryOp::Lt
            | BinaryOp::Le
            | BinaryOp::Gt
            | BinaryOp::Ge
            | BinaryOp::Eq
            | BinaryOp::Ne => none,
        },
        Op::Where => (vec![true, false, false], false),
        Op::Reduce { op, .. } => match op {
            ReduceOp::Sum => none,
            ReduceOp::Max => (vec![true], true),
        },
        Op::Softmax => (vec![false], true),
        // x for dx and dgamma, the weight for dx, and the bias (a parameter, no memory) so that
        // the output can be recomputed where a user saves it (SavedTensor::Recompute).
        Op::LayerNorm { .. } => (vec![true; n], false),
        // The operands for each other's gradients; the output where a fused ReLU's mask needs it.
        Op::Matmul { epi, .. } | Op::Conv2d { epi, .. } | Op::ConvTranspose2d { epi, .. } => (
            (0..n).map(|i| i < 2 && need(1 - i)).collect(),
            epi.act == Act::Relu,
        ),
        Op::Attention { .. } => (vec![true; 3], true),
        Op::Checkpoint => (vec![true], false),
        Op::IndexSelect { .. } | Op::IndexAdd { .. } => (vec![false, true], false),
        Op::UnaryGrad(_)
        | Op::LayerNormGrad { .. }
        | Op::SoftmaxPrefix { .. }
        | Op::AttentionGrad { .. }
        | Op::ConvGradWeight { .. }
        | Op::PackF16
        | Op::UnpackF16
        | Op::Resample { .. }
        | Op::Concat { .. }
        | Op::Pad { .. }
        | Op::Place { .. }
        | Op::Reshape
        | Op::Permute(_)
        | Op::Expand
        | Op::Slice { .. }
        | Op::Flip(_) => none,
    }
}

/// Tape entries reachable from `root`, inputs before users.
fn tape_order(root: &Arc<Meta>) -> Vec<Arc<Meta>> {
    let mut order = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![(root.clone(), false)];
    while let Some((m, expanded)) = stack.pop() {
        if expanded {
            order.push(m);
            continue;
        }
        if !seen.insert(m.id) {
            continue;
        }
        let next: Vec<Arc<Meta>> = m
            .grad_fn
            .as_ref()
            .map(|f| f.next.iter().flatten().cloned().collect())
            .unwrap_or_default();
        stack.push((m, true));
        for i in next {
            if !seen.contains(&i.id) {
                stack.push((i, false));
            }
        }
    }
    order
}

/// The pool bucket an f32 tensor of `shape` takes.
fn pool_bytes(shape: &[usize]) -> u64 {
    crate::device::pool::bucket_size(4 * shape.iter().product::<usize>() as u64)
}

/// Each distinct buffer the tape's rules saved, once, with the name of the first op that saved
/// it and the buffer's shape.
fn saved_storages(order: &[Arc<Meta>]) -> Vec<(&'static str, Vec<usize>)> {
    let mut seen = std::collections::HashSet::new();
    let mut out = Vec::new();
    for m in order {
        let Some(f) = &m.grad_fn else { continue };
        if let Some(sv) = &*f.saved.borrow() {
            for t in sv.inputs.iter().flatten().chain(&sv.output) {
                let st = t.storage();
                if seen.insert(st.id) {
                    out.push((f.op.name(), st.shape.clone()));
                }
            }
        }
    }
    out
}

/// What the tape behind a tensor holds, in pool bytes (each buffer rounded to its pool bucket).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct TapeBytes {
    /// The distinct buffers the backward rules saved.
    pub saved: u64,
    /// The outputs of every non-view node on the tape: what a tape that kept every input and
    /// output would hold.
    pub outputs: u64,
    /// Tape nodes.
    pub nodes: usize,
}

impl Tensor {
    /// Measures the tape behind this tensor (before `backward` releases it).
    pub fn tape_bytes(&self) -> TapeBytes {
        let order = tape_order(&self.0.meta);
        let outputs = order
            .iter()
            .filter(|m| m.grad_fn.as_ref().is_some_and(|f| !f.op.is_view()))
            .map(|m| pool_bytes(&m.shape))
            .sum();
        TapeBytes {
            saved: saved_storages(&order)
                .iter()
                .map(|(_, shape)| pool_bytes(shape))
                .sum(),
            outputs,
            nodes: order.len(),
        }
    }

    /// The tape's saved bytes grouped by the op whose rule saved them first and the saved
    /// tensor's shape: (`"op [shape]"`, bytes, count), largest first.
    pub fn tape_saved_by_op(&self) -> Vec<(String, u64, usize)> {
        let mut groups: HashMap<String, (u64, usize)> = HashMap::new();
        for (op, shape) in saved_storages(&tape_order(&self.0.meta)) {
            let e = groups.entry(format!("{op} {shape:?}")).or_default();
            e.0 += pool_bytes(&shape);
            e.1 += 1;
        }
        let mut v: Vec<(String, u64, usize)> =
            groups.into_iter().map(|(k, (b, n))| (k, b, n)).collect();
        v.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
        v
    }

    /// Back-propagates from this scalar and adds the result into `.grad()` of every leaf that
    /// requires grad. The tape's saved tensors are released as the walk uses them, so a graph can
    /// be walked once (build it again to differentiate again).
    #[track_caller]
    pub fn backward(&self) -> Result<Gradients> {
        assert_eq!(
            self.numel(),
            1,
            "backward() needs a scalar, got shape {:?}",
            self.shape()
        );
        assert!(
            self.tracks_grad(),
            "backward(): this tensor does not depend on any tensor that requires grad"
        );
        self.backward_from(Tensor::fill(self.device(), 1.0, self.shape()))
    }

    /// Back-propagates `seed` (the gradient of some scalar with respect to this tensor, of its
    /// shape) into `.grad()` of every leaf that requires grad.
    #[track_caller]
    pub fn backward_from(&self, seed: Tensor) -> Result<Gradients> {
        assert_eq!(seed.shape(), self.shape(), "backward_from: seed shape");
        let _guard = no_grad();
        let order = tape_order(&self.0.meta);
        let mut grads: BTreeMap<u64, Tensor> = BTreeMap::new();
        grads.insert(self.id(), seed);
        let mut leaves: Vec<(Arc<Meta>, Tensor)> = Vec::new();
        let mut result = HashMap::new();
        for (walked, m) in order.iter().rev().enumerate() {
            if let Some(g) = grads.remove(&m.id) {
                match &m.grad_fn {
                    None => leaves.push((m.clone(), g)),
                    Some(f) => {
                        let saved = f.saved.borrow_mut().take().unwrap_or_else(|| {
                            panic!(
                                "backward through {} a second time: its saved tensors were released by the first backward",
                                f.op.name()
                            )
                        });
                        let ctx = Ctx {
                            op: &f.op,
                            shapes: &f.shapes,
                            inputs: saved
                                .inputs
                                .iter()
                                .map(|s| s.as_ref().map(SavedTensor::restore))
                                .collect(),
                            output: saved.output.as_ref().map(SavedTensor::restore),
                            needs: f.next.iter().map(Option::is_some).collect(),
                        };
                        drop(saved);
                        let gi = match &f.block {
                            Some(block) => checkpoint_rule(block, &ctx, &g)?,
                            None => rule(&ctx, &g),
                        };
                        drop(ctx);
                        for (next, gin) in f.next.iter().zip(gi) {
                            let (Some(next), Some(gin)) = (next, gin) else {
                                continue;
                            };
                            assert_eq!(
                                gin.shape(),
                                next.shape.as_slice(),
                                "backward of {}: gradient shape",
                                f.op.name()
                            );
                            let acc = match grads.remove(&next.id) {
                                Some(prev) => prev
                                    .add_disjoint_bands(&gin)
                                    .unwrap_or_else(|| prev.add(&gin)),
                                None => gin,
                            };
                            grads.insert(next.id, acc);
                        }
                    }
                }
            }
            if (walked + 1) % CHUNK == 0 {
                flush(&grads, &mut leaves, &mut result)?;
            }
        }
        flush(&grads, &mut leaves, &mut result)?;
        Ok(Gradients(result))
    }
}

/// Realizes every pending gradient, then sums the leaves' contributions into their `.grad()`
/// buffers: the first contribution is copied into a buffer of the leaf's own, later ones are added
/// in place.
fn flush(
    grads: &BTreeMap<u64, Tensor>,
    leaves: &mut Vec<(Arc<Meta>, Tensor)>,
    result: &mut HashMap<u64, Tensor>,
) -> Result<()> {
    // Partial sums of slice gradients stay pending for the next slices to join (their parts are
    // realized, and are smaller than the padded sum).
    let mut targets: Vec<Tensor> = Vec::new();
    for g in grads.values() {
        match g.pending_band_parts() {
            Some(parts) => targets.extend(parts),
            None => targets.push(g.clone()),
        }
    }
    let mut adds = Vec::new();
    for (m, g) in leaves.drain(..) {
        let mut slot = m.grad.borrow_mut();
        match &*slot {
            Some(acc) if acc.is_contiguous() && acc.layout().offset == 0 => {
                let g = g.contiguous();
                targets.extend([acc.clone(), g.clone()]);
                adds.push((acc.clone(), g));
            }
            Some(acc) => {
                let sum = acc.add(&g);
                targets.push(sum.clone());
                *slot = Some(sum);
            }
            None => {
                // A gradient nobody else holds becomes the leaf's buffer as it is.
                let own = if g.is_sole_owner() { g } else { g.copy_owned() };
                targets.push(own.clone());
                *slot = Some(own);
            }
        }
        result.insert(m.id, slot.clone().expect("set above"));
    }
    crate::tensor::realize_all(&targets)?;
    match adds.first() {
        Some((acc, _)) => crate::tensor::exec::accumulate(acc.device(), &adds),
        None => Ok(()),
    }
}

/// Runs the block again with a tape from a fresh leaf holding its saved input, back-propagates `g`
/// through it (the parameters it uses accumulate their gradients), and returns the input's.
fn checkpoint_rule(block: &Block, c: &Ctx, g: &Tensor) -> Result<Vec<Option<Tensor>>> {
    let x = c.x(0).requires_grad();
    let y = {
        let _g = enable_grad();
        block(&x)
    };
    if y.tracks_grad() {
        y.backward_from(g.clone())?;
    }
    Ok(vec![x.grad()])
}

/// A node's view of its tape entry while its rule runs.
struct Ctx<'a> {
    op: &'a Op,
    shapes: &'a [Vec<usize>],
    inputs: Vec<Option<Tensor>>,
    output: Option<Tensor>,
    needs: Vec<bool>,
}

impl Ctx<'_> {
    /// Saved input `i`.
    fn x(&self, i: usize) -> &Tensor {
        self.inputs[i].as_ref().unwrap_or_else(|| {
            panic!(
                "backward of {}: input {i} was not saved (autodiff::saves)",
                self.op.name()
            )
        })
    }
    /// The saved output.
    fn y(&self) -> &Tensor {
        self.output.as_ref().unwrap_or_else(|| {
            panic!(
                "backward of {}: the output was not saved (autodiff::saves)",
                self.op.name()
            )
        })
    }
    fn shape(&self, i: usize) -> &[usize] {
        &self.shapes[i]
    }
    fn need(&self, i: usize) -> bool {
        self.needs[i]
    }
    /// `f()` where input `i` needs a gradient.
    fn when(&self, i: usize, f: impl FnOnce() -> Tensor) -> Option<Tensor> {
        self.need(i).then(f)
    }
}

/// d(input_i) for one node with upstream gradient `g` (None where an input needs none). One short
/// arm per op.
fn rule(c: &Ctx, g: &Tensor) -> Vec<Option<Tensor>> {
    let dev = g.device();
    match c.op {
        Op::Upload | Op::Fill { .. } | Op::Rand { .. } => vec![],
        Op::Copy => vec![Some(g.clone())],
        Op::AllReduce => vec![Some(g.all_reduce())],
        // relu'(x) = [x > 0] = [relu(x) > 0]
        Op::Unary(UnaryOp::Relu) => vec![Some(Tensor::unary_grad(UnaryOp::Relu, c.y(), g))],
        Op::Unary(u) => vec![Some(Tensor::unary_grad(*u, c.x(0), g))],
        Op::UnaryGrad(_) => panic!(
            "second-order gradients of {} are not supported",
            c.op.name()
        ),
        Op::Binary(b) => binary_rule(*b, c, g),
        Op::Where => {
            let m = c.x(0).ne(&Tensor::fill(dev, 0.0, &[]));
            vec![
                None,
                c.when(1, || g.mul(&m)),
                c.when(2, || g.mul(&m.affine(-1.0, 1.0))),
            ]
        }
        Op::Reduce { op, axes } => vec![Some(reduce_rule(*op, *axes, c, g))],
        Op::Softmax => {
            let y = c.y();
            let gy = g.mul(y);
            vec![Some(gy.sub(&y.mul(&gy.sum(&[y.rank() - 1], true))))]
        }
        Op::LayerNorm { eps } => layer_norm_rule(*eps, c, g),
        Op::LayerNormGrad { .. } => {
            panic!("second-order gradients of layer_norm are not supported")
        }
        Op::Matmul { bias, trans_b, epi } => {
            let gz = epilogue_grad(*epi, c, g);
            with_residual(*epi, c, g, matmul_rule(*bias, *trans_b, c, &gz))
        }
        Op::Conv2d { geom, bias, epi } => {
            let gz = epilogue_grad(*epi, c, g);
            with_residual(*epi, c, g, conv_rule(*geom, *bias, false, c, &gz))
        }
        Op::ConvTranspose2d { geom, bias, epi } => {
            let gz = epilogue_grad(*epi, c, g);
            with_residual(*epi, c, g, conv_rule(*geom, *bias, true, c, &gz))
        }
        Op::ConvGradWeight { .. } => {
            panic!("second-order gradients of convolutions are not supported")
        }
        Op::Resample { axis, table } => {
            let adj = table
                .adjoint
                .as_ref()
                .expect("a resample recorded with a gradient has a table built with its adjoint");
            vec![Some(g.resample(*axis, adj))]
        }
        Op::Attention { scale, lse } => {
            // With heads the node holds [b, N, h, d] (see Tensor::attention); with `lse` its
            // buffer also holds the forward's log-sum-exp after the output.
            let (y, g, lse) = match lse {
                true => {
                    let (o, l) = crate::tensor::attention::saved_lse(c.y(), c.x(0).shape());
                    let g = g.slice(0, 0, o.numel()).reshape(o.shape());
                    (o, g, Some(l))
                }
                false => (c.y().clone(), g.clone(), None),
            };
            let (o, g) = match c.x(0).rank() {
                4 => (y.permute(&[0, 2, 1, 3]), g.permute(&[0, 2, 1, 3])),
                _ => (y, g),
            };
            let [dq, dk, dv] = crate::tensor::attention::backward(
                c.x(0),
                c.x(1),
                c.x(2),
                &o,
                &g,
                *scale,
                crate::tensor::attention::BACKWARD_CHUNK_ELEMS,
                lse.as_ref(),
            );
            vec![Some(dq), Some(dk), Some(dv)]
        }
        Op::SoftmaxPrefix { .. } | Op::AttentionGrad { .. } => {
            panic!("second-order gradients of attention are not supported")
        }
        Op::Concat { axis } => {
            let mut start = 0;
            (0..c.shapes.len())
                .map(|i| {
                    let len = c.shape(i)[*axis];
                    let s = c.when(i, || g.slice(*axis, start, start + len));
                    start += len;
                    s
                })
                .collect()
        }
        Op::Place { axis, starts } => (0..c.shapes.len())
            .map(|i| {
                let (s, len) = (starts[i], c.shape(i)[*axis]);
                c.when(i, || g.slice(*axis, s, s + len))
            })
            .collect(),
        Op::Pad { before, .. } => {
            let mut s = g.clone();
            for (ax, &b) in before.iter().enumerate() {
                s = s.slice(ax, b, b + c.shape(0)[ax]);
            }
            vec![Some(s)]
        }
        Op::IndexSelect { axis } => {
            vec![Some(g.index_add(*axis, c.x(1), c.shape(0)[*axis])), None]
        }
        Op::IndexAdd { axis, .. } => vec![Some(g.index_select(*axis, c.x(1))), None],
        Op::Reshape => vec![Some(g.reshape(c.shape(0)))],
        Op::Permute(perm) => {
            let mut inv = vec![0; perm.len()];
            for (i, &p) in perm.iter().enumerate() {
                inv[p] = i;
            }
            vec![Some(g.permute(&inv))]
        }
        Op::Expand => vec![Some(g.sum_to_shape(c.shape(0)))],
        Op::Slice { axis, start } => {
            let (ax, s, x) = (*axis, *start, c.shape(0));
            let mut before = vec![0; x.len()];
            let mut after = vec![0; x.len()];
            before[ax] = s;
            after[ax] = x[ax] - s - g.dim(ax);
            vec![Some(g.pad(&before, &after, 0.0))]
        }
        Op::Flip(axis) => vec![Some(g.flip(*axis))],
        Op::Checkpoint => unreachable!("checkpoint_rule runs checkpoints"),
        Op::PackF16 | Op::UnpackF16 => panic!("{} is not differentiable", c.op.name()),
    }
}

fn binary_rule(op: BinaryOp, c: &Ctx, g: &Tensor) -> Vec<Option<Tensor>> {
    let half_ties = |m: &Tensor, eq: &Tensor| m.add(&eq.scale(0.5));
    match op {
        BinaryOp::Add => vec![Some(g.clone()), Some(g.clone())],
        BinaryOp::Sub => vec![Some(g.clone()), c.when(1, || g.neg())],
        BinaryOp::Mul => vec![c.when(0, || g.mul(c.x(1))), c.when(1, || g.mul(c.x(0)))],
        BinaryOp::Div => vec![
            c.when(0, || g.div(c.x(1))),
            c.when(1, || g.mul(c.y()).div(c.x(1)).neg()),
        ],
        // d/da a^b = b a^(b-1); d/db a^b = a^b ln a (PyTorch masks a == 0 to 0 for the exponent).
        BinaryOp::Pow => {
            let (a, b) = (c.x(0), c.x(1));
            let zero = Tensor::fill(g.device(), 0.0, &[]);
            vec![
                c.when(0, || g.mul(b).mul(&a.pow(&b.add_scalar(-1.0)))),
                c.when(1, || {
                    g.mul(c.y())
                        .mul(&Tensor::where_(&a.gt(&zero), &a.log(), &zero))
                }),
            ]
        }
        // Ties split the gradient evenly, as torch.maximum / torch.minimum do.
        BinaryOp::Maximum | BinaryOp::Minimum => {
            let (a, b) = (c.x(0), c.x(1));
            let eq = a.eq(b);
            let (wa, wb) = if op == BinaryOp::Maximum {
                (a.gt(b), b.gt(a))
            } else {
                (a.lt(b), b.lt(a))
            };
            vec![
                c.when(0, || g.mul(&half_ties(&wa, &eq))),
                c.when(1, || g.mul(&half_ties(&wb, &eq))),
            ]
        }
        BinaryOp::Lt | BinaryOp::Le | BinaryOp::Gt | BinaryOp::Ge | BinaryOp::Eq | BinaryOp::Ne => {
            vec![None, None]
        }
    }
}

/// Sum: broadcast g back. Max: g goes to the maximal elements, split evenly between ties (amax).
fn reduce_rule(op: ReduceOp, axes: usize, c: &Ctx, g: &Tensor) -> Tensor {
    let xs = c.shape(0);
    let r = xs.len();
    let mut keep = xs[..r - axes].to_vec();
    keep.extend(std::iter::repeat_n(1, axes));
    let ge = g.reshape(&keep).expand(xs);
    match op {
        ReduceOp::Sum => ge,
        ReduceOp::Max => {
            let x = c.x(0);
            let mask = x.eq(&c.y().reshape(&keep).expand(xs));
            let trailing: Vec<usize> = (r - axes..r).collect();
            let count = mask.sum(&trailing, true);
            ge.mul(&mask).div(&count)
        }
    }
}

fn layer_norm_rule(eps: f32, c: &Ctx, g: &Tensor) -> Vec<Option<Tensor>> {
    let dev = g.device();
    let g = g.compact();
    let x = c.x(0);
    if c.shapes.len() == 1 {
        let dx = Tensor::pending(
            dev,
            Op::LayerNormGrad { eps, dw: false },
            vec![x.clone(), g],
            x.shape(),
        );
        return vec![Some(dx)];
    }
    let d = x.dim(x.rank() - 1);
    let g2 = g.reshape(&[usize::MAX, d]);
    let grad = |dw: bool| {
        let mut shape = x.shape().to_vec();
        if dw {
            shape.insert(0, 2);
        }
        Tensor::pending(
            dev,
            Op::LayerNormGrad { eps, dw },
            vec![x.clone(), c.x(1).clone(), g.clone()],
            &shape,
        )
    };
    // One kernel writes dx and the weight gradient's per-row terms g * xhat (summed over rows
    // after); without dx the terms come from a recomputed xhat.
    let (dx, dw) = match (c.needs[0], c.needs[1]) {
        (true, true) => {
            let both = grad(true);
            let dx = both.slice(0, 0, 1).reshape(x.shape());
            let terms = both.slice(0, 1, 2).reshape(&[usize::MAX, d]);
            (Some(dx), Some(terms.sum(&[0], false)))
        }
        (need_dx, need_dw) => (
            need_dx.then(|| grad(false)),
            need_dw.then(|| {
                let xhat = x.layer_norm(None, None, eps).reshape(&[usize::MAX, d]);
                g2.mul(&xhat).sum(&[0], false)
            }),
        ),
    };
    vec![dx, dw, c.when(2, || g2.sum(&[0], false))]
}

/// Conv2d: dx = conv_transpose2d(g, w), dw = conv_grad_weight(x, g). ConvTranspose2d: dx =
/// conv2d(g, w), dw = conv_grad_weight(g, x). Bias: g summed over (B, H, W).
fn conv_rule(
    geom: ConvGeom,
    bias: bool,
    transposed: bool,
    c: &Ctx,
    g: &Tensor,
) -> Vec<Option<Tensor>> {
    let g = g.contiguous();
    let (dx, dw) = if transposed {
        (
            c.when(0, || g.conv2d_geom(c.x(1), None, geom)),
            c.when(1, || Tensor::conv_grad_weight(&g, c.x(0), geom)),
        )
    } else {
        (
            c.when(0, || g.conv_transpose2d_geom(c.x(1), None, geom)),
            c.when(1, || Tensor::conv_grad_weight(c.x(0), &g, geom)),
        )
    };
    let mut out = vec![dx, dw];
    if bias {
        out.push(c.when(2, || g.sum(&[0, 2, 3], false)));
    }
    out
}

/// The gradient of a product's result (bias added, before the epilogue) from its output's `g`.
fn epilogue_grad(epi: Epilogue, c: &Ctx, g: &Tensor) -> Tensor {
    match epi.act {
        Act::None => g.clone(),
        // relu'(z) = [relu(z) > 0]: the output is relu(z) only without a residual.
        Act::Relu => {
            assert!(
                !epi.residual,
                "a fused ReLU followed by a residual has no gradient rule (its output is not relu(z))"
            );
            Tensor::unary_grad(UnaryOp::Relu, c.y(), g)
        }
        Act::Gelu => panic!(
            "a product with a fused GELU keeps no pre-activation; it is built only where no gradient flows"
        ),
    }
}

/// A product's input gradients `out`, then its residual's (the output's gradient itself).
fn with_residual(
    epi: Epilogue,
    c: &Ctx,
    g: &Tensor,
    mut out: Vec<Option<Tensor>>,
) -> Vec<Option<Tensor>> {
    if epi.residual {
        out.push(c.when(out.len(), || g.clone()));
    }
    out
}

/// a3 [Ba, M, K], b3 [Bb, K, N] (or [Bb, N, K] when `trans_b`) with Ba, Bb in {1, batch};
/// g [batch, M, N].
fn matmul_rule(bias: bool, trans_b: bool, c: &Ctx, g: &Tensor) -> Vec<Option<Tensor>> {
    let (sa, sb) = (c.shape(0), c.shape(1));
    let (batch, m, n) = (g.dim(0), g.dim(1), g.dim(2));
    // A B shared by every batch (a linear layer's weight): its gradient is one product over all
    // batch rows, [batch * M, K]^T @ [batch * M, N], not a product per batch summed afterwards.
    let shared_b = sb[0] == 1 && sa[0] == batch && batch > 1;
    let rows = |t: &Tensor, w: usize| t.reshape(&[batch * m, w]);
    let (da, db) = if trans_b {
        // y = a @ bt^T: da = g @ bt, dbt = g^T @ a.
        (
            c.when(0, || g.matmul(c.x(1)).sum_to_shape(sa)),
            c.when(1, || match shared_b {
                true => rows(g, n).t().matmul(&rows(c.x(0), sa[2])).reshape(sb),
                false => g.t().matmul(c.x(0)).sum_to_shape(sb),
            }),
        )
    } else {
        (
            c.when(0, || g.matmul(&c.x(1).t()).sum_to_shape(sa)),
            c.when(1, || match shared_b {
                true => rows(c.x(0), sa[2]).t().matmul(&rows(g, n)).reshape(sb),
                false => c.x(0).t().matmul(g).sum_to_shape(sb),
            }),
        )
    };
    let mut out = vec![da, db];
    if bias {
        out.push(c.when(2, || rows(g, n).sum(&[0], false)));
    }
    out
}
