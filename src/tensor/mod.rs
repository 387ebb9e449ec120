//! `Tensor`: a cheap handle to a strided f32 view of a lazily computed buffer.
//!
//! Building an op records a node; `realize` (or `to_vec`) encodes every pending node it depends on
//! into batched command buffers. A node keeps its inputs for autodiff only when gradients are being
//! recorded (some input requires grad and no `no_grad` guard is active); otherwise they are released
//! as soon as the node has run, so intermediate buffers go back to the pool.

pub mod exec;
pub mod layout;

use crate::device::pool::PooledBuffer;
use crate::device::Device;
use crate::error::Result;
use crate::ops::Op;
pub use exec::{profile_report, profile_start};
pub use layout::Layout;
use std::cell::{Cell, RefCell};
use std::rc::Rc;
use std::sync::atomic::{AtomicU64, Ordering};

static NEXT_ID: AtomicU64 = AtomicU64::new(1);

thread_local! {
    static GRAD_ENABLED: Cell<bool> = const { Cell::new(true) };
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

pub fn grad_enabled() -> bool {
    GRAD_ENABLED.with(|g| g.get())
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
    pub state: RefCell<State>,
}

pub(crate) struct Node {
    pub id: u64,
    pub device: Device,
    pub layout: Layout,
    pub storage: Rc<Storage>,
    /// The op and inputs for the backward pass, when the tape is on.
    pub grad_fn: Option<(Op, Vec<Tensor>)>,
    pub requires_grad: Cell<bool>,
    pub grad: RefCell<Option<Tensor>>,
}

#[derive(Clone)]
pub struct Tensor(pub(crate) Rc<Node>);

impl std::fmt::Debug for Tensor {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "Tensor#{}{:?}", self.0.id, self.shape())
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
        Tensor::from_slice(dev, &vec![0.0; layout::numel(shape)], shape)
    }

    pub fn full(dev: &Device, value: f32, shape: &[usize]) -> Result<Tensor> {
        Tensor::from_slice(dev, &vec![value; layout::numel(shape)], shape)
    }

    pub fn scalar(dev: &Device, value: f32) -> Result<Tensor> {
        Tensor::from_slice(dev, &[value], &[])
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

    pub(crate) fn ready(dev: &Device, buf: PooledBuffer, shape: &[usize]) -> Tensor {
        let storage = Rc::new(Storage {
            id: next_id(),
            shape: shape.to_vec(),
            state: RefCell::new(State::Ready(buf)),
        });
        Tensor(Rc::new(Node {
            id: next_id(),
            device: dev.clone(),
            layout: Layout::contiguous(shape),
            storage,
            grad_fn: None,
            requires_grad: Cell::new(false),
            grad: RefCell::new(None),
        }))
    }

    /// Records a compute node whose contiguous output has `shape`.
    pub(crate) fn pending(dev: &Device, op: Op, inputs: Vec<Tensor>, shape: &[usize]) -> Tensor {
        let requires_grad = grad_enabled() && inputs.iter().any(|t| t.0.requires_grad.get());
        let grad_fn = requires_grad.then(|| (op.clone(), inputs.clone()));
        let storage = Rc::new(Storage {
            id: next_id(),
            shape: shape.to_vec(),
            state: RefCell::new(State::Pending { op, inputs }),
        });
        Tensor(Rc::new(Node {
            id: next_id(),
            device: dev.clone(),
            layout: Layout::contiguous(shape),
            storage,
            grad_fn,
            requires_grad: Cell::new(requires_grad),
            grad: RefCell::new(None),
        }))
    }

    /// Records a view of this tensor's storage with a new layout.
    pub(crate) fn view(&self, op: Op, layout: Layout) -> Tensor {
        let requires_grad = grad_enabled() && self.0.requires_grad.get();
        Tensor(Rc::new(Node {
            id: next_id(),
            device: self.0.device.clone(),
            layout,
            storage: self.0.storage.clone(),
            grad_fn: requires_grad.then(|| (op, vec![self.clone()])),
            requires_grad: Cell::new(requires_grad),
            grad: RefCell::new(None),
        }))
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
        Tensor(Rc::new(Node {
            id: next_id(),
            device: self.0.device.clone(),
            layout: self.0.layout.clone(),
            storage: self.0.storage.clone(),
            grad_fn: None,
            requires_grad: Cell::new(requires_grad),
            grad: RefCell::new(None),
        }))
    }

    pub fn id(&self) -> u64 {
        self.0.id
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
        self.0.requires_grad.get()
    }

    /// Marks this leaf (a parameter) as trainable, or not; ops recorded afterwards follow it.
    #[track_caller]
    pub fn set_requires_grad(&self, on: bool) {
        assert!(
            self.0.grad_fn.is_none(),
            "set_requires_grad on a non-leaf tensor {:?}",
            self.shape()
        );
        self.0.requires_grad.set(on);
    }
    pub fn is_realized(&self) -> bool {
        matches!(*self.0.storage.state.borrow(), State::Ready(_))
    }

    /// The gradient stored by the last `backward()` on a leaf that requires grad.
    pub fn grad(&self) -> Option<Tensor> {
        self.0.grad.borrow().clone()
    }
    pub fn set_grad(&self, g: Option<Tensor>) {
        *self.0.grad.borrow_mut() = g;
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

/// Realizes several tensors in one batch of submissions.
pub fn realize_all(tensors: &[Tensor]) -> Result<()> {
    match tensors.first() {
        Some(t) => exec::realize(&t.0.device, tensors),
        None => Ok(()),
    }
}
