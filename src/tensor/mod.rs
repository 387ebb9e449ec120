//! `Tensor`: a cheap handle to a strided f32 view of a lazily computed buffer.
//!
//! Building an op records a node; `realize` (or `to_vec`) encodes every pending node it depends on
//! into batched command buffers. A node keeps its inputs for autodiff only when gradients are being
//! recorded (some input requires grad and no `no_grad` guard is active); otherwise they are released
//! as soon as the node has run, so intermediate buffers go back to the pool.

pub(crate) mod attention;
mod conv;
mod elementwise;
pub(crate) mod exec;
mod matmul;
mod norm;
mod reduce;
mod resample;
mod shape;
mod shared;

use crate::device::pool::PooledBuffer;
use crate::device::Device;
use crate::error::Result;
pub use crate::layout::{self, Layout};
use crate::ops::{Op, UnaryOp};
pub use attention::set_attention_backward;
pub use exec::{profile_report, profile_start};
pub(crate) use shared::Shared;
use std::cell::{Cell, RefCell};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, Weak};

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

thread_local! {
    static GRAD_ENABLED: Cell<bool> = const { Cell::new(true) };
    static SAVE_F16: Cell<bool> = const { Cell::new(false) };
    static PENDING_PACKS: RefCell<Vec<Weak<Node>>> = const { RefCell::new(Vec::new()) };
    /// The half-size copy of each saved view, by (storage, layout), while it lives.
    static PACKED: RefCell<std::collections::HashMap<(u64, Layout), Weak<Node>>> =
        RefCell::new(std::collections::HashMap::new());
}

/// While alive, new nodes record no tape (inference mode).
pub struct NoGradGuard(bool);

pub fn no_grad() -> NoGradGuard {
    NoGradGuard(GRAD_ENABLED.with(|g| g.replace(false)))
}

impl Drop for NoGradGuard {
    fn drop(&mut self) {
        GRAD_ENABLED.with(|g| g.set(self.0));
    }
}

/// While alive, nodes record a tape again (inside a `no_grad` region).
pub fn enable_grad() -> NoGradGuard {
    NoGradGuard(GRAD_ENABLED.with(|g| g.replace(true)))
}

pub fn grad_enabled() -> bool {
    GRAD_ENABLED.with(|g| g.get())
}

/// Whether a node built now from `inputs` records a gradient (grad enabled and an input tracks
/// one): what `Tensor::pending` decides, for builders that fuse only where nothing is recorded.
/// Whether saved activations are being stored at half size (inside a `save_f16` region).
pub(crate) fn saving_f16() -> bool {
    SAVE_F16.with(|s| s.get())
}

pub(crate) fn records_grad<'a>(inputs: impl IntoIterator<Item = &'a Tensor>) -> bool {
    grad_enabled() && inputs.into_iter().any(Tensor::tracks_grad)
}

pub(crate) enum State {
    Pending { op: Op, inputs: Vec<Tensor> },
    Ready(PooledBuffer),
}

/// A buffer, or the op that will produce it.
pub(crate) struct Storage {
    pub id: u64,
    /// Shape of the contiguous result the producing op writes.
    pub shape: Vec<usize>,
    pub state: Shared<State>,
}

pub(crate) struct Node {
    pub device: Device,
    pub layout: Layout,
    pub storage: Arc<Storage>,
    /// The tensor's autograd identity: shared by the tape edges of its users, which must not keep
    /// its data alive.
    pub meta: Arc<Meta>,
}

/// What the backward walk knows of a tensor, without its data (PyTorch's autograd meta).
pub(crate) struct Meta {
    pub id: u64,
    pub shape: Vec<usize>,
    pub requires_grad: AtomicBool,
    /// The tape entry of a non-leaf that requires grad.
    pub grad_fn: Option<GradFn>,
    /// A leaf's accumulated gradient (one buffer, summed into in place by `backward`).
    pub grad: Shared<Option<Tensor>>,
}

/// A block recomputed in the backward pass (activation checkpointing): the block's input to its
/// output.
pub type Block = Arc<dyn Fn(&Tensor) -> Tensor + Send + Sync>;

/// One tape entry: the op, the autograd identities of its inputs (None where an input needs no
/// gradient), their shapes, and only the tensors the op's backward rule reads
/// (`autodiff::saves`). `backward` takes the saved tensors once used, so their buffers go back to
/// the pool as the walk proceeds.
pub(crate) struct GradFn {
    pub op: Op,
    /// The block an `Op::Checkpoint` entry runs again (None for every other op).
    pub block: Option<Block>,
    pub next: Vec<Option<Arc<Meta>>>,
    pub shapes: Vec<Vec<usize>>,
    pub saved: Shared<Option<Saved>>,
}

/// Saved inputs by position (None where the rule does not read them) and the saved output.
pub(crate) struct Saved {
    pub inputs: Vec<Option<SavedTensor>>,
    pub output: Option<SavedTensor>,
}

/// A tensor kept for the backward pass: as it is, or (inside a `save_f16` region, for an
/// activation of at least `HALF_MIN` elements) as IEEE half pairs at half the bytes.
#[derive(Clone)]
pub(crate) enum SavedTensor {
    Full(Tensor),
    Half {
        packed: Tensor,
        shape: Vec<usize>,
    },
    /// The output of a GELU or a LayerNorm, recomputed from the inputs its own tape entry saves
    /// (as llm.c does for GELU): the 4D-wide MLP activation and the normalised residual stream
    /// that the next linear layer reads are not kept twice. `layout`: the saved view of it.
    Recompute {
        inputs: Vec<SavedTensor>,
        op: Op,
        layout: Layout,
    },
}

/// The smallest activation stored at half size (smaller ones are not worth two extra dispatches).
const HALF_MIN: usize = 4096;

impl SavedTensor {
    /// `activation`: a value computed on the tape (not a parameter or an input).
    fn new(t: &Tensor, activation: bool) -> SavedTensor {
        if let Some(r) = SavedTensor::recompute(t) {
            return r;
        }
        if !SAVE_F16.with(|s| s.get()) || !activation || t.numel() < HALF_MIN {
            return SavedTensor::Full(t.detach());
        }
        // One half-size copy per view, however many rules save it (ReLU and the next conv).
        let key = (t.0.storage.id, t.0.layout.clone());
        let cached = PACKED.with(|c| c.borrow().get(&key).and_then(Weak::upgrade));
        let packed = match cached {
            Some(n) => Tensor(n),
            None => {
                let src = t.detach().contiguous();
                let packed = Tensor::pending(
                    &t.0.device,
                    Op::PackF16,
                    vec![src],
                    &[t.numel().div_ceil(2)],
                );
                PENDING_PACKS.with(|p| p.borrow_mut().push(Arc::downgrade(&packed.0)));
                PACKED.with(|c| {
                    let mut c = c.borrow_mut();
                    if c.len() > 4096 {
                        c.retain(|_, w| w.strong_count() > 0);
                    }
                    c.insert(key, Arc::downgrade(&packed.0));
                });
                packed
            }
        };
        SavedTensor::Half {
            packed,
            shape: t.shape().to_vec(),
        }
    }

    /// `t` as a recomputation when it is the output of a GELU or a LayerNorm whose inputs are
    /// saved, or a view of that output (the next linear layer saves its input reshaped).
    fn recompute(t: &Tensor) -> Option<SavedTensor> {
        let mut meta = t.0.meta.clone();
        loop {
            let f = meta.grad_fn.as_ref()?;
            match f.op {
                Op::Unary(UnaryOp::Gelu) | Op::LayerNorm { .. } => break,
                ref op if op.is_view() => meta = f.next.first()?.clone()?,
                _ => return None,
            }
        }
        // The producing node's output is its whole storage; `t` must view that same storage.
        if t.0.storage.shape != meta.shape {
            return None;
        }
        let f = meta.grad_fn.as_ref()?;
        let saved = f.saved.borrow();
        let inputs: Option<Vec<SavedTensor>> = saved.as_ref()?.inputs.iter().cloned().collect();
        let inputs = inputs?;
        // GELU needs its input; LayerNorm x alone, or x, weight and bias.
        let complete = match f.op {
            Op::LayerNorm { .. } => inputs.len() == 1 || inputs.len() == 3,
            _ => inputs.len() == 1,
        };
        complete.then(|| SavedTensor::Recompute {
            inputs,
            op: f.op.clone(),
            layout: t.0.layout.clone(),
        })
    }

    /// The f32 tensor the rule reads (unpacked on the device where stored at half size).
    pub fn restore(&self) -> Tensor {
        match self {
            SavedTensor::Recompute { inputs, op, layout } => {
                let xs: Vec<Tensor> = inputs.iter().map(SavedTensor::restore).collect();
                let full = match (op, xs.as_slice()) {
                    (Op::LayerNorm { eps }, [x, w, b]) => x.layer_norm(Some(w), Some(b), *eps),
                    (Op::LayerNorm { eps }, [x]) => x.layer_norm(None, None, *eps),
                    (Op::Unary(u), [x]) => x.unary(*u),
                    _ => unreachable!("recompute of {}", op.name()),
                };
                match full.layout() == layout {
                    true => full,
                    false => full.view(Op::Reshape, layout.clone()),
                }
            }
            SavedTensor::Full(t) => t.clone(),
            SavedTensor::Half { packed, shape } => {
                Tensor::pending(&packed.0.device, Op::UnpackF16, vec![packed.clone()], shape)
            }
        }
    }

    /// The storage that holds the saved values.
    pub fn storage(&self) -> &Arc<Storage> {
        match self {
            SavedTensor::Recompute { inputs, .. } => inputs[0].storage(),
            SavedTensor::Full(t) => &t.0.storage,
            SavedTensor::Half { packed, .. } => &packed.0.storage,
        }
    }
}

/// Half-size copies recorded and not yet realized (`exec::realize` runs them with any realize).
pub(crate) fn take_pending_packs(dev: &Device) -> Vec<Tensor> {
    PENDING_PACKS.with(|p| {
        let mut v = p.borrow_mut();
        let mut out = Vec::new();
        v.retain(|w| match w.upgrade() {
            Some(n) if Arc::ptr_eq(&n.device.inner, &dev.inner) => {
                out.push(Tensor(n));
                false
            }
            Some(_) => true,
            None => false,
        });
        out
    })
}

/// While alive, tape entries store the activations they save at half size (IEEE f16 pairs;
/// parameters, gradients and the forward's own values stay f32). Values beyond the f16 range
/// (65504) become infinite, and the step's non-finite check skips it.
pub fn save_f16() -> SaveF16Guard {
    SaveF16Guard(SAVE_F16.with(|s| s.replace(true)))
}

pub struct SaveF16Guard(bool);

impl Drop for SaveF16Guard {
    fn drop(&mut self) {
        SAVE_F16.with(|s| s.set(self.0));
    }
}

#[derive(Clone)]
pub struct Tensor(pub(crate) Arc<Node>);

/// A realized tensor's storage and layout without the device handle a `Tensor` carries: what a
/// device's own cache may hold (a `Tensor` there would keep its device alive through itself).
/// `tensor` gives it back a handle, as a fresh leaf that requires no gradient.
#[derive(Clone)]
pub(crate) struct Stored {
    storage: Arc<Storage>,
    layout: Layout,
}

impl std::fmt::Debug for Stored {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Stored{:?}", self.layout.shape)
    }
}

impl Stored {
    pub(crate) fn tensor(&self, dev: &Device) -> Tensor {
        Tensor::with_meta(dev, self.layout.clone(), self.storage.clone(), false, None)
    }
}

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tensor#{}{:?}", self.0.meta.id, self.shape())
    }
}

fn next_id() -> u64 {
    NEXT_ID.fetch_add(1, Ordering::Relaxed)
}

impl Tensor {
    /// Uploads `data` with `shape` (row-major).
    #[track_caller]
    pub fn from_slice(dev: &Device, data: &[f32], shape: &[usize]) -> Result<Tensor> {
        assert_eq!(
            data.len(),
            layout::numel(shape),
            "from_slice: {} values for shape {:?}",
            data.len(),
            shape
        );
        let buf = dev.upload(data, &format!("upload{shape:?}"))?;
        Ok(Tensor::ready(dev, buf, shape))
    }

    pub fn zeros(dev: &Device, shape: &[usize]) -> Result<Tensor> {
        Ok(Tensor::fill(dev, 0.0, shape))
    }

    pub fn full(dev: &Device, value: f32, shape: &[usize]) -> Result<Tensor> {
        Ok(Tensor::fill(dev, value, shape))
    }

    pub fn scalar(dev: &Device, value: f32) -> Result<Tensor> {
        Ok(Tensor::fill(dev, value, &[]))
    }

    /// A constant node: every element `value`, written on the device when realized.
    pub fn fill(dev: &Device, value: f32, shape: &[usize]) -> Tensor {
        Tensor::pending(dev, Op::Fill { value }, vec![], shape)
    }

    /// Seeded uniform values in [lo, hi), from a counter-based generator on the device.
    pub fn rand_uniform(dev: &Device, shape: &[usize], lo: f32, hi: f32, seed: u64) -> Tensor {
        Tensor::pending(
            dev,
            Op::Rand {
                seed,
                normal: false,
                a: lo,
                b: hi,
            },
            vec![],
            shape,
        )
    }

    /// Seeded normal values N(mean, std^2) (Box-Muller over the same generator).
    pub fn rand_normal(dev: &Device, shape: &[usize], mean: f32, std: f32, seed: u64) -> Tensor {
        Tensor::pending(
            dev,
            Op::Rand {
                seed,
                normal: true,
                a: mean,
                b: std,
            },
            vec![],
            shape,
        )
    }

    /// The tensor cached under `key` on its device (`Device::cached`), made by `make` the first
    /// time: a constant a model would otherwise upload on every forward pass. The cache keeps the
    /// data without the device handle (`Stored`), so it does not keep the device alive.
    pub fn constant(
        dev: &Device,
        key: &str,
        make: impl FnOnce() -> Result<Tensor>,
    ) -> Result<Tensor> {
        let stored = dev.cached(key, || make()?.stored())?;
        Ok(stored.tensor(dev))
    }

    /// This realized tensor's data and layout without its device handle (see `Stored`).
    pub(crate) fn stored(&self) -> Result<Stored> {
        self.realize()?;
        Ok(Stored {
            storage: self.0.storage.clone(),
            layout: self.0.layout.clone(),
        })
    }

    pub(crate) fn ready(dev: &Device, buf: PooledBuffer, shape: &[usize]) -> Tensor {
        let storage = Arc::new(Storage {
            id: next_id(),
            shape: shape.to_vec(),
            state: Shared::new(State::Ready(buf)),
        });
        Tensor::with_meta(dev, Layout::contiguous(shape), storage, false, None)
    }

    fn with_meta(
        dev: &Device,
        layout: Layout,
        storage: Arc<Storage>,
        requires_grad: bool,
        grad_fn: Option<GradFn>,
    ) -> Tensor {
        let meta = Arc::new(Meta {
            id: next_id(),
            shape: layout.shape.clone(),
            requires_grad: AtomicBool::new(requires_grad),
            grad_fn,
            grad: Shared::new(None),
        });
        Tensor(Arc::new(Node {
            device: dev.clone(),
            layout,
            storage,
            meta,
        }))
    }

    /// The tape entry for `op` over `inputs` whose output will live in `storage` (with `layout`).
    fn grad_fn(op: &Op, inputs: &[Tensor], storage: &Arc<Storage>, layout: &Layout) -> GradFn {
        let needs: Vec<bool> = inputs.iter().map(|t| t.tracks_grad()).collect();
        let (save_in, save_out) = crate::autodiff::saves(op, &needs);
        let saved_inputs = inputs
            .iter()
            .zip(&save_in)
            .map(|(t, &s)| s.then(|| SavedTensor::new(t, t.0.meta.grad_fn.is_some())))
            .collect();
        let output = save_out.then(|| {
            let y = Tensor::with_meta(
                &inputs[0].0.device,
                layout.clone(),
                storage.clone(),
                false,
                None,
            );
            SavedTensor::new(&y, true)
        });
        GradFn {
            op: op.clone(),
            block: None,
            next: inputs
                .iter()
                .map(|t| t.tracks_grad().then(|| t.0.meta.clone()))
                .collect(),
            shapes: inputs.iter().map(|t| t.shape().to_vec()).collect(),
            saved: Shared::new(Some(Saved {
                inputs: saved_inputs,
                output,
            })),
        }
    }

    /// Records a compute node whose contiguous output has `shape`.
    pub(crate) fn pending(dev: &Device, op: Op, inputs: Vec<Tensor>, shape: &[usize]) -> Tensor {
        let requires_grad = records_grad(&inputs);
        let layout = Layout::contiguous(shape);
        let storage = Arc::new(Storage {
            id: next_id(),
            shape: shape.to_vec(),
            state: Shared::new(State::Pending {
                op: op.clone(),
                inputs: Vec::new(),
            }),
        });
        let grad_fn = requires_grad.then(|| Tensor::grad_fn(&op, &inputs, &storage, &layout));
        *storage.state.borrow_mut() = State::Pending { op, inputs };
        Tensor::with_meta(dev, layout, storage, requires_grad, grad_fn)
    }

    /// Records a view of this tensor's storage with a new layout.
    pub(crate) fn view(&self, op: Op, layout: Layout) -> Tensor {
        let requires_grad = grad_enabled() && self.tracks_grad();
        let grad_fn = requires_grad
            .then(|| Tensor::grad_fn(&op, std::slice::from_ref(self), &self.0.storage, &layout));
        Tensor::with_meta(
            &self.0.device,
            layout,
            self.0.storage.clone(),
            requires_grad,
            grad_fn,
        )
    }

    /// `f(self)` with activation checkpointing: the block runs without a tape (its intermediate
    /// results are freed as soon as they are used), and `backward` runs it again with one to get
    /// the gradients of its input and of the parameters it uses. The tape keeps only the input.
    /// `f` must be deterministic and must not update state (no BatchNorm running statistics).
    pub fn checkpoint(&self, f: Block) -> Tensor {
        if !(grad_enabled() && self.tracks_grad()) {
            return f(self);
        }
        let y = {
            let _g = no_grad();
            f(self)
        };
        let grad_fn = GradFn {
            op: Op::Checkpoint,
            block: Some(f),
            next: vec![Some(self.0.meta.clone())],
            shapes: vec![self.shape().to_vec()],
            saved: Shared::new(Some(Saved {
                inputs: vec![Some(SavedTensor::Full(self.detach()))],
                output: None,
            })),
        };
        Tensor::with_meta(
            &self.0.device,
            y.0.layout.clone(),
            y.0.storage.clone(),
            true,
            Some(grad_fn),
        )
    }

    /// A leaf that shares this tensor's data and records gradients (a trainable parameter).
    pub fn requires_grad(&self) -> Tensor {
        self.leaf(true)
    }

    /// The same values with no tape behind them.
    pub fn detach(&self) -> Tensor {
        self.leaf(false)
    }

    fn leaf(&self, requires_grad: bool) -> Tensor {
        Tensor::with_meta(
            &self.0.device,
            self.0.layout.clone(),
            self.0.storage.clone(),
            requires_grad,
            None,
        )
    }

    pub fn id(&self) -> u64 {
        self.0.meta.id
    }
    pub fn device(&self) -> &Device {
        &self.0.device
    }
    pub fn shape(&self) -> &[usize] {
        &self.0.layout.shape
    }
    pub fn dim(&self, axis: usize) -> usize {
        self.0.layout.shape[axis]
    }
    pub fn rank(&self) -> usize {
        self.0.layout.shape.len()
    }
    pub fn numel(&self) -> usize {
        self.0.layout.numel()
    }
    pub fn layout(&self) -> &Layout {
        &self.0.layout
    }
    pub fn is_contiguous(&self) -> bool {
        self.0.layout.is_contiguous()
    }
    pub fn tracks_grad(&self) -> bool {
        self.0.meta.requires_grad.load(Ordering::Relaxed)
    }

    /// Marks this leaf (a parameter) as trainable, or not; ops recorded afterwards follow it.
    #[track_caller]
    pub fn set_requires_grad(&self, on: bool) {
        assert!(
            self.0.meta.grad_fn.is_none(),
            "set_requires_grad on a non-leaf tensor {:?}",
            self.shape()
        );
        self.0.meta.requires_grad.store(on, Ordering::Relaxed);
    }
    /// The op and inputs of the pending node whose whole output this tensor is (not a view of
    /// part of it), or None (realized, or a view).
    pub(crate) fn pending_node(&self) -> Option<(Op, Vec<Tensor>)> {
        let st = &self.0.storage;
        if !(self.is_contiguous() && self.0.layout.offset == 0 && st.shape == self.shape()) {
            return None;
        }
        match &*st.state.borrow() {
            State::Pending { op, inputs } => Some((op.clone(), inputs.clone())),
            State::Ready(_) => None,
        }
    }
    /// No other handle, view or pending node shares this tensor's buffer, and it covers the whole
    /// buffer contiguously: it may be written in place.
    pub(crate) fn is_sole_owner(&self) -> bool {
        Arc::strong_count(&self.0) == 1
            && Arc::strong_count(&self.0.storage) == 1
            && self.is_contiguous()
            && self.0.layout.offset == 0
            && layout::numel(&self.0.storage.shape) == self.numel()
    }
    pub fn is_realized(&self) -> bool {
        matches!(*self.0.storage.state.borrow(), State::Ready(_))
    }

    /// The gradient a leaf that requires grad has accumulated over the `backward()` calls since it
    /// was last cleared (`set_grad(None)`), as PyTorch's `.grad`.
    pub fn grad(&self) -> Option<Tensor> {
        self.0.meta.grad.borrow().clone()
    }
    pub fn set_grad(&self, g: Option<Tensor>) {
        *self.0.meta.grad.borrow_mut() = g;
    }

    /// Runs every pending op this tensor depends on.
    pub fn realize(&self) -> Result<()> {
        exec::realize(&self.0.device, std::slice::from_ref(self))
    }

    /// Realizes and copies the values back in row-major order of the view.
    pub fn to_vec(&self) -> Result<Vec<f32>> {
        let t = if self.is_contiguous() {
            self.clone()
        } else {
            self.contiguous()
        };
        t.realize()?;
        let state = t.0.storage.state.borrow();
        let State::Ready(buf) = &*state else {
            unreachable!("realized tensor has a buffer")
        };
        t.0.device.read(buf.buffer(), t.0.layout.offset, t.numel())
    }

    /// Overwrites the values of a realized, whole-buffer tensor in place (loading parameters,
    /// perturbing them in checks). Work already queued reads the old values.
    #[track_caller]
    pub fn write(&self, data: &[f32]) -> Result<()> {
        assert_eq!(
            data.len(),
            self.numel(),
            "write: {} values for shape {:?}",
            data.len(),
            self.shape()
        );
        assert!(
            self.is_contiguous() && self.0.layout.offset == 0,
            "write: the tensor must be a whole contiguous buffer"
        );
        self.realize()?;
        let state = self.0.storage.state.borrow();
        let State::Ready(buf) = &*state else {
            unreachable!("realized tensor has a buffer")
        };
        let (_, queue) = self.0.device.wgpu();
        queue.write_buffer(buf.buffer(), 0, bytemuck::cast_slice(data));
        Ok(())
    }

    /// The single value of a one-element tensor.
    pub fn item(&self) -> Result<f32> {
        assert_eq!(
            self.numel(),
            1,
            "item() on a tensor of shape {:?}",
            self.shape()
        );
        Ok(self.to_vec()?[0])
    }
}

/// True when no element of `tensors` is NaN or infinite (one small kernel per tensor, one readback).
pub fn all_finite(tensors: &[Tensor]) -> Result<bool> {
    match tensors.first() {
        Some(t) => exec::all_finite(&t.0.device, tensors),
        None => Ok(true),
    }
}

/// Realizes several tensors in one batch of submissions.
pub fn realize_all(tensors: &[Tensor]) -> Result<()> {
    match tensors.first() {
        Some(t) => exec::realize(&t.0.device, tensors),
        None => Ok(()),
    }
}
