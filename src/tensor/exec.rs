//! Realizing: topologically order the pending nodes a set of tensors depends on, allocate each
//! output from the pool, and record one dispatch (or a few) per node into batched submissions.

use super::{State, Storage, Tensor};
use crate::device::{Device, Recorder};
use crate::error::Result;
use crate::ops::{self, Op, Operand};
use std::collections::HashSet;
use std::sync::Arc;

/// The buffer behind a realized tensor.
pub(crate) fn buffer(t: &Tensor) -> wgpu::Buffer {
    match &*t.0.storage.state.borrow() {
        State::Ready(b) => b.buffer().clone(),
        State::Pending { op, .. } => panic!("input {} of a dispatch is not realized", op.name()),
    }
}

/// A realized tensor as a kernel reads it: its buffer and its view's layout.
fn operand(t: &Tensor) -> Operand {
    Operand {
        buffer: buffer(t),
        layout: t.layout().clone(),
    }
}

/// Pending storages reachable from `targets`, inputs before users (iterative DFS).
fn schedule(targets: &[Tensor]) -> Vec<Arc<Storage>> {
    let mut order = Vec::new();
    let mut seen = HashSet::new();
    let mut stack: Vec<(Arc<Storage>, bool)> = targets
        .iter()
        .map(|t| (t.0.storage.clone(), false))
        .collect();
    while let Some((st, expanded)) = stack.pop() {
        if expanded {
            order.push(st);
            continue;
        }
        if !seen.insert(st.id) {
            continue;
        }
        let children: Vec<Arc<Storage>> = match &*st.state.borrow() {
            State::Ready(_) => continue,
            State::Pending { inputs, .. } => inputs.iter().map(|t| t.0.storage.clone()).collect(),
        };
        stack.push((st, true));
        for c in children {
            if !seen.contains(&c.id) {
                stack.push((c, false));
            }
        }
    }
    order
}

thread_local! {
    /// Per-op totals while profiling: name -> (seconds, count).
    static PROFILE: std::cell::RefCell<Option<std::collections::BTreeMap<String, (f64, usize)>>> = const { std::cell::RefCell::new(None) };
}

/// Starts per-op profiling on this thread: every node is submitted and waited for on its own, so
/// the totals are exact but the run is slower. `profile_report` returns and stops it.
pub fn profile_start() {
    PROFILE.with(|p| *p.borrow_mut() = Some(Default::default()));
}

/// (op name with output shape class, total ms, count), slowest first.
pub fn profile_report() -> Vec<(String, f64, usize)> {
    let map = PROFILE.with(|p| p.borrow_mut().take()).unwrap_or_default();
    let mut v: Vec<(String, f64, usize)> =
        map.into_iter().map(|(k, (s, n))| (k, s * 1e3, n)).collect();
    v.sort_by(|a, b| b.1.partial_cmp(&a.1).unwrap());
    v
}

fn profiling() -> bool {
    PROFILE.with(|p| p.borrow().is_some())
}

pub(crate) fn realize(dev: &Device, targets: &[Tensor]) -> Result<()> {
    // Scheduled and recorded in one turn, so no other thread realizes a node of this graph
    // in between.
    let _turn = crate::device::Turn::take(dev);
    // Half-size copies of saved activations run with the first realize after they are recorded,
    // so the f32 activations they copy can be freed.
    let packs = super::take_pending_packs(dev);
    let order = if packs.is_empty() {
        schedule(targets)
    } else {
        schedule(&[targets, &packs].concat())
    };
    if order.is_empty() {
        return Ok(());
    }
    let mut rec = Recorder::new(dev)?;
    let profile = profiling();
    for st in order {
        let start = std::time::Instant::now();
        let name = profile.then(|| match &*st.state.borrow() {
            State::Pending { op, inputs } => format!(
                "{} {:?}<-{:?}",
                op.name(),
                st.shape,
                inputs.first().map(|t| t.layout().strides.clone())
            ),
            State::Ready(_) => String::new(),
        });
        if let Err(e) = run_node(dev, &mut rec, &st) {
            // Submit what was recorded so every node marked ready really holds its values.
            let _ = rec.flush();
            return Err(e);
        }
        if let Some(name) = name {
            rec.flush()?;
            dev.sync()?;
            let secs = start.elapsed().as_secs_f64();
            PROFILE.with(|p| {
                if let Some(m) = p.borrow_mut().as_mut() {
                    let e = m.entry(name).or_insert((0.0, 0));
                    e.0 += secs;
                    e.1 += 1;
                }
            });
        }
    }
    rec.flush()
}

fn run_node(dev: &Device, rec: &mut Recorder, st: &Arc<Storage>) -> Result<()> {
    let (op, inputs) = match &*st.state.borrow() {
        State::Pending { op, inputs } => (op.clone(), inputs.clone()),
        State::Ready(_) => return Ok(()),
    };
    let bytes = (st.shape.iter().product::<usize>() * 4) as u64;
    let out = dev.alloc_output(bytes, &format!("{}{:?}", op.name(), st.shape))?;
    let ob = out.buffer().clone();
    let operands: Vec<Operand> = inputs.iter().map(operand).collect();
    encode(rec, &op, &operands, &ob, &st.shape)?;
    let old = std::mem::replace(&mut *st.state.borrow_mut(), State::Ready(out));
    // Inputs that nothing else holds are freed now: their buffers are parked for the outputs of
    // this batch's later kernels (src/device/pool.rs).
    drop((old, inputs));
    Ok(())
}

/// `acc += g` in place for each pair: `acc` a realized whole contiguous buffer, `g` realized and
/// contiguous with the same shape. One batch of dispatches.
pub(crate) fn accumulate(dev: &Device, pairs: &[(Tensor, Tensor)]) -> Result<()> {
    let mut rec = Recorder::new(dev)?;
    for (acc, g) in pairs {
        assert_eq!(acc.shape(), g.shape(), "accumulate: gradient shape");
        ops::elementwise::encode_accumulate(
            &mut rec,
            &buffer(g),
            g.layout().offset,
            &buffer(acc),
            acc.numel(),
        )?;
        rec.hold.push(Box::new(g.clone()));
    }
    rec.flush()
}

/// True when every element of every tensor is finite: one dispatch per six tensors
/// (optim.wgsl's NONFINITE) into one flag word, one readback.
pub(crate) fn all_finite(dev: &Device, ts: &[Tensor]) -> Result<bool> {
    let ts: Vec<Tensor> = ts.iter().map(|t| t.contiguous()).collect();
    let flag = Tensor::fill(dev, 0.0, &[1]);
    let mut targets = ts.clone();
    targets.push(flag.clone());
    realize(dev, &targets)?;
    let mut rec = Recorder::new(dev)?;
    let srcs: Vec<(wgpu::Buffer, usize, usize)> = ts
        .iter()
        .map(|t| (buffer(t), t.layout().offset, t.numel()))
        .collect();
    ops::elementwise::encode_nonfinite(&mut rec, dev, &srcs, &buffer(&flag))?;
    rec.hold.push(Box::new(ts));
    rec.flush()?;
    // The flag holds the bits of u32 0 or 1, read as f32 (0.0 or a denormal).
    Ok(flag.to_vec()?[0].to_bits() == 0)
}

/// Sums `x` over the device's data-parallel group into `out`: submits what is recorded, reads `x`
/// back, exchanges it and queues the sum's upload ahead of the next submission.
fn all_reduce(rec: &mut Recorder, x: &Operand, out: &wgpu::Buffer) -> Result<()> {
    rec.flush()?;
    let dev = rec.device().clone();
    let mut v = dev.read(x.buffer(), x.layout().offset, x.numel())?;
    let what = format!(
        "the all-reduce of a {:?} tensor (BatchNorm statistics)",
        x.shape()
    );
    dev.collective().all_reduce_sum(&what, &mut v)?;
    dev.inner
        .queue
        .write_buffer(out, 0, bytemuck::cast_slice(&v));
    Ok(())
}

/// Records the kernel(s) of one node. Exhaustive over `Op`.
fn encode(
    rec: &mut Recorder,
    op: &Op,
    x: &[Operand],
    out: &wgpu::Buffer,
    shape: &[usize],
) -> Result<()> {
    match op {
        Op::Upload => unreachable!("uploads are created realized"),
        Op::Reshape | Op::Permute(_) | Op::Expand | Op::Slice { .. } | Op::Flip(_) => {
            unreachable!("view op {} has no kernel", op.name())
        }
        Op::PackF16 => ops::elementwise::encode_half(rec, true, &x[0], out, x[0].numel()),
        Op::UnpackF16 => {
            ops::elementwise::encode_half(rec, false, &x[0], out, shape.iter().product())
        }
        Op::Checkpoint => unreachable!("checkpoint is a tape entry, never a pending op"),
        Op::Fill { value } => ops::elementwise::encode_fill(rec, *value, out, shape),
        Op::Rand { seed, normal, a, b } => {
            ops::elementwise::encode_rand(rec, *seed, *normal, *a, *b, out, shape)
        }
        Op::Copy => {
            ops::shape::encode_copy(rec, &x[0], out, &crate::tensor::Layout::contiguous(shape))
        }
        Op::Unary(u) => ops::elementwise::encode_unary(rec, *u, &x[0], out, shape),
        Op::UnaryGrad(u) => ops::elementwise::encode_unary_grad(rec, *u, &x[0], &x[1], out, shape),
        Op::Binary(b) => ops::elementwise::encode_binary(rec, *b, &x[0], &x[1], out, shape),
        Op::Where => ops::elementwise::encode_where(rec, x, out, shape),
        Op::Reduce { op, axes } => ops::reduce::encode_reduce(rec, *op, *axes, &x[0], out),
        Op::Softmax => ops::norm::encode_softmax(rec, &x[0], None, out),
        Op::SoftmaxPrefix { n } => ops::norm::encode_softmax(rec, &x[0], Some(*n), out),
        Op::LayerNorm { eps } => ops::norm::encode_layer_norm(rec, *eps, x, out, true, false),
        Op::LayerNormGrad { eps, dw } => {
            ops::norm::encode_layer_norm(rec, *eps, x, out, false, *dw)
        }
        Op::Matmul { bias, trans_b, epi } => {
            ops::matmul::encode_matmul(rec, *bias, *trans_b, *epi, x, out, shape)
        }
        Op::Conv2d { geom, bias, epi } => {
            let kind = ops::conv::Kind::Conv;
            ops::conv::encode(rec, kind, geom, (*bias, *epi), x, out)
        }
        Op::ConvTranspose2d { geom, bias, epi } => {
            let kind = ops::conv::Kind::Transposed;
            ops::conv::encode(rec, kind, geom, (*bias, *epi), x, out)
        }
        Op::ConvGradWeight { geom, splits } => {
            let kind = ops::conv::Kind::GradWeight(*splits);
            ops::conv::encode(rec, kind, geom, (false, ops::Epilogue::NONE), x, out)
        }
        Op::Resample { axis, table } => {
            ops::resample::encode_resample(rec, *axis, table, &x[0], out)
        }
        Op::Attention { scale, lse } => ops::attention::encode(rec, *scale, *lse, x, out),
        Op::AttentionGrad { scale, part } => {
            ops::attention::encode_backward(rec, *scale, *part, x, out)
        }
        Op::Concat { axis } => ops::shape::encode_concat(rec, *axis, x, out, shape),
        Op::Place { axis, starts } => ops::shape::encode_place(rec, *axis, starts, x, out, shape),
        Op::Pad { before, value, .. } => {
            ops::shape::encode_pad(rec, before, *value, &x[0], out, shape)
        }
        Op::IndexSelect { axis } => ops::shape::encode_index(rec, *axis, x, out, shape, true),
        Op::IndexAdd { axis, .. } => ops::shape::encode_index(rec, *axis, x, out, shape, false),
        Op::AllReduce => all_reduce(rec, &x[0], out),
    }
}
