//! Reverse-mode autodiff over the recorded graph. `backward` walks the tape from a scalar in reverse
//! topological order; each op's rule below returns the gradient of each input (None where an input
//! is not differentiable). Gradients of a tensor used several times are summed. Rules build ordinary
//! graph nodes, so backward runs on the same kernels and batches as the forward pass.

use crate::ops::{attention, BinaryOp, Op, ReduceOp};
use crate::tensor::{no_grad, Tensor};
use std::collections::HashMap;

/// Gradients by tensor id, for every tensor on the tape that requires grad.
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

/// Nodes with a tape entry reachable from `root`, inputs before users.
fn tape_order(root: &Tensor) -> Vec<Tensor> {
    let mut order = Vec::new();
    let mut seen = std::collections::HashSet::new();
    let mut stack = vec![(root.clone(), false)];
    while let Some((t, expanded)) = stack.pop() {
        if expanded {
            order.push(t);
            continue;
        }
        if !seen.insert(t.id()) {
            continue;
        }
        let inputs: Vec<Tensor> =
            t.0.grad_fn
                .as_ref()
                .map(|(_, i)| i.clone())
                .unwrap_or_default();
        stack.push((t, true));
        for i in inputs {
            if i.tracks_grad() && !seen.contains(&i.id()) {
                stack.push((i, false));
            }
        }
    }
    order
}

impl Tensor {
    /// Back-propagates from this scalar; stores `.grad()` on every leaf that requires grad and
    /// returns all gradients. The gradient values are realized in one batch.
    #[track_caller]
    pub fn backward(&self) -> crate::error::Result<Gradients> {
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
        let _guard = no_grad();
        let order = tape_order(self);
        let mut grads: HashMap<u64, Tensor> = HashMap::new();
        grads.insert(self.id(), Tensor::full(self.device(), 1.0, self.shape())?);
        for t in order.iter().rev() {
            let Some(g) = grads.get(&t.id()).cloned() else {
                continue;
            };
            let Some((op, inputs)) = &t.0.grad_fn else {
                continue;
            };
            let gi = rule(op, inputs, t, &g);
            for (input, gin) in inputs.iter().zip(gi) {
                let Some(gin) = gin else { continue };
                if !input.tracks_grad() {
                    continue;
                }
                assert_eq!(
                    gin.shape(),
                    input.shape(),
                    "backward of {}: gradient shape",
                    op.name()
                );
                let acc = match grads.remove(&input.id()) {
                    Some(prev) => prev.add(&gin),
                    None => gin,
                };
                grads.insert(input.id(), acc);
            }
        }
        let mut leaves = Vec::new();
        for t in &order {
            if t.0.grad_fn.is_none() {
                if let Some(g) = grads.get(&t.id()) {
                    t.set_grad(Some(g.clone()));
                    leaves.push(g.clone());
                }
            }
        }
        crate::tensor::realize_all(&leaves)?;
        Ok(Gradients(grads))
    }
}

/// d(input_i) for one node with output `y` and upstream gradient `g`. One short arm per op.
fn rule(op: &Op, x: &[Tensor], y: &Tensor, g: &Tensor) -> Vec<Option<Tensor>> {
    match op {
        Op::Upload | Op::Rand { .. } => vec![],
        Op::Copy => vec![Some(g.clone())],
        Op::Unary(u) => vec![Some(Tensor::unary_grad(*u, &x[0], g))],
        Op::UnaryGrad(_) => panic!("second-order gradients of {} are not supported", op.name()),
        Op::Binary(b) => binary_rule(*b, &x[0], &x[1], y, g),
        Op::Where => {
            let m = x[0].ne(&Tensor::scalar(x[0].device(), 0.0).expect("scalar upload"));
            vec![None, Some(g.mul(&m)), Some(g.mul(&m.affine(-1.0, 1.0)))]
        }
        Op::Reduce { op, axes } => vec![Some(reduce_rule(*op, *axes, &x[0], y, g))],
        Op::Softmax => {
            let gy = g.mul(y);
            vec![Some(gy.sub(&y.mul(&gy.sum(&[y.rank() - 1], true))))]
        }
        Op::LayerNorm { eps } => layer_norm_rule(*eps, x, g),
        Op::LayerNormGrad { .. } => {
            panic!("second-order gradients of layer_norm are not supported")
        }
        Op::Matmul { bias, trans_b } => matmul_rule(*bias, *trans_b, x, g),
        Op::Im2col(geom) => vec![Some(g.col2im(*geom))],
        Op::Col2im(geom) => {
            let cols = g.im2col((geom.kh, geom.kw), geom.stride, geom.pad);
            vec![Some(cols)]
        }
        Op::Resample { axis, table } => {
            let adj = table
                .adjoint(g.device())
                .expect("upload of the adjoint resample table");
            vec![Some(g.resample(*axis, &adj))]
        }
        Op::Attention { scale } => {
            let [dq, dk, dv] = attention::attention_backward(&x[0], &x[1], &x[2], y, g, *scale);
            vec![Some(dq), Some(dk), Some(dv)]
        }
        Op::AttentionLse { .. } | Op::AttentionGradQ { .. } | Op::AttentionGradKV { .. } => {
            panic!("second-order gradients of attention are not supported")
        }
        Op::Concat { axis } => {
            let mut start = 0;
            x.iter()
                .map(|t| {
                    let s = g.slice(*axis, start, start + t.dim(*axis));
                    start += t.dim(*axis);
                    Some(s)
                })
                .collect()
        }
        Op::Pad { before, .. } => {
            let mut s = g.clone();
            for (ax, &b) in before.iter().enumerate() {
                s = s.slice(ax, b, b + x[0].dim(ax));
            }
            vec![Some(s)]
        }
        Op::IndexSelect { axis } => vec![Some(g.index_add(*axis, &x[1], x[0].dim(*axis))), None],
        Op::IndexAdd { axis, .. } => vec![Some(g.index_select(*axis, &x[1])), None],
        Op::Reshape => vec![Some(g.reshape(x[0].shape()))],
        Op::Permute(perm) => {
            let mut inv = vec![0; perm.len()];
            for (i, &p) in perm.iter().enumerate() {
                inv[p] = i;
            }
            vec![Some(g.permute(&inv))]
        }
        Op::Expand => vec![Some(g.sum_to_shape(x[0].shape()))],
        Op::Slice { axis, start } => {
            let (ax, s) = (*axis, *start);
            let r = x[0].rank();
            let mut before = vec![0; r];
            let mut after = vec![0; r];
            before[ax] = s;
            after[ax] = x[0].dim(ax) - s - g.dim(ax);
            vec![Some(g.pad(&before, &after, 0.0))]
        }
        Op::Flip(axis) => vec![Some(g.flip(*axis))],
    }
}

fn binary_rule(
    op: BinaryOp,
    a: &Tensor,
    b: &Tensor,
    y: &Tensor,
    g: &Tensor,
) -> Vec<Option<Tensor>> {
    let half_ties = |m: &Tensor, eq: &Tensor| m.add(&eq.scale(0.5));
    match op {
        BinaryOp::Add => vec![Some(g.clone()), Some(g.clone())],
        BinaryOp::Sub => vec![Some(g.clone()), Some(g.neg())],
        BinaryOp::Mul => vec![Some(g.mul(b)), Some(g.mul(a))],
        BinaryOp::Div => vec![Some(g.div(b)), Some(g.mul(y).div(b).neg())],
        // d/da a^b = b a^(b-1); d/db a^b = a^b ln a (PyTorch masks a == 0 to 0 for the exponent).
        BinaryOp::Pow => {
            let da = g.mul(b).mul(&a.pow(&b.add_scalar(-1.0)));
            let zero = Tensor::scalar(a.device(), 0.0).expect("scalar upload");
            let ln = Tensor::where_(&a.gt(&zero), &a.log(), &zero);
            vec![Some(da), Some(g.mul(y).mul(&ln))]
        }
        // Ties split the gradient evenly, as torch.maximum / torch.minimum do.
        BinaryOp::Maximum => {
            let eq = a.eq(b);
            vec![
                Some(g.mul(&half_ties(&a.gt(b), &eq))),
                Some(g.mul(&half_ties(&b.gt(a), &eq))),
            ]
        }
        BinaryOp::Minimum => {
            let eq = a.eq(b);
            vec![
                Some(g.mul(&half_ties(&a.lt(b), &eq))),
                Some(g.mul(&half_ties(&b.lt(a), &eq))),
            ]
        }
        BinaryOp::Lt | BinaryOp::Le | BinaryOp::Gt | BinaryOp::Ge | BinaryOp::Eq | BinaryOp::Ne => {
            vec![None, None]
        }
    }
}

/// Sum: broadcast g back. Max: g goes to the maximal elements, split evenly between ties (amax).
fn reduce_rule(op: ReduceOp, axes: usize, x: &Tensor, y: &Tensor, g: &Tensor) -> Tensor {
    let r = x.rank();
    let mut keep = y.shape().to_vec();
    keep.extend(std::iter::repeat_n(1, axes));
    let ge = g.reshape(&keep).expand(x.shape());
    match op {
        ReduceOp::Sum => ge,
        ReduceOp::Max => {
            let mask = x.eq(&y.reshape(&keep).expand(x.shape()));
            let trailing: Vec<usize> = (r - axes..r).collect();
            let count = mask.sum(&trailing, true);
            ge.mul(&mask).div(&count)
        }
    }
}

fn layer_norm_rule(eps: f32, x: &[Tensor], g: &Tensor) -> Vec<Option<Tensor>> {
    let dev = g.device();
    let g = g.compact();
    if x.len() == 1 {
        let dx = Tensor::pending(
            dev,
            Op::LayerNormGrad { eps },
            vec![x[0].clone(), g],
            x[0].shape(),
        );
        return vec![Some(dx)];
    }
    let dx = Tensor::pending(
        dev,
        Op::LayerNormGrad { eps },
        vec![x[0].clone(), x[1].clone(), g.clone()],
        x[0].shape(),
    );
    let d = x[0].dim(x[0].rank() - 1);
    let xhat = x[0].layer_norm(None, None, eps).reshape(&[usize::MAX, d]);
    let g2 = g.reshape(&[usize::MAX, d]);
    vec![
        Some(dx),
        Some(g2.mul(&xhat).sum(&[0], false)),
        Some(g2.sum(&[0], false)),
    ]
}

/// a3 [Ba, M, K], b3 [Bb, K, N] (or [Bb, N, K] when `trans_b`) with Ba, Bb in {1, batch};
/// g [batch, M, N].
fn matmul_rule(bias: bool, trans_b: bool, x: &[Tensor], g: &Tensor) -> Vec<Option<Tensor>> {
    let (a, b) = (&x[0], &x[1]);
    let (da, db) = if trans_b {
        // y = a @ bt^T: da = g @ bt, dbt = g^T @ a.
        (
            g.matmul(b).sum_to_shape(a.shape()),
            g.t().matmul(a).sum_to_shape(b.shape()),
        )
    } else {
        (
            g.matmul(&b.t()).sum_to_shape(a.shape()),
            a.t().matmul(g).sum_to_shape(b.shape()),
        )
    };
    let mut out = vec![Some(da), Some(db)];
    if bias {
        let n = g.dim(2);
        out.push(Some(g.reshape(&[usize::MAX, n]).sum(&[0], false)));
    }
    out
}
