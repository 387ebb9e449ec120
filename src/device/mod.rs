//! The GPU device: adapter selection, capabilities detected once, the buffer pool, the pipeline cache,
//! batched command recording and readback.
//!
//! Adapter choice: `DINO_SD_ADAPTER=<substring>` picks the first adapter whose name contains it
//! (case-insensitive); otherwise a discrete GPU, then an integrated or virtual GPU, then a CPU
//! adapter (Mesa lavapipe).

mod bindings;
mod launch;
mod pipelines;
pub(crate) mod pool;
mod recorder;
pub mod shader;
mod texture;

pub(crate) use launch::{dispatch, dispatch_textures, groups64, groups_elem, Params};
pub(crate) use recorder::{Recorder, Turn};
pub use texture::{
    flat4_from_start, flat_fits, texture_fits, TexLayout, TexOperand, FLAT_ROWS, FLAT_WIDTH,
};
use texture::{texture_budget, TextureCache};

use crate::error::{Error, Result};
pub use pool::PoolStats;
use pool::{Pool, PooledBuffer};
use std::collections::HashMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

/// The most dispatches recorded into one command buffer before it is submitted. The inputs of a
/// batch's nodes stay alive until the batch is queued (so that a freed buffer is never reused by
/// another thread's upload ahead of its last reader), so this bounds the intermediate memory: on a
/// ViT-S encoder over 6 x 799 tokens, 32 instead of 256 cut the pool peak from 2.7 to 0.6 GB and the
/// time by a quarter on lavapipe (BENCHMARKS.md).
pub const MAX_DISPATCHES_PER_SUBMIT: usize = 32;
/// Each dispatch's parameter block occupies one slot of this size in the batch's parameter buffer.
pub const PARAM_SLOT: u64 = 256;
/// Storage buffers one dispatch of the six-slot optimizer kernel binds.
const OPTIMIZER_BINDINGS: u32 = 25;
/// Largest workgroup count on one grid axis (the WebGPU minimum of `max_compute_workgroups_per_dimension`).
const MAX_GROUPS_X: u32 = 65535;

/// Features detected once when the device is created.
#[derive(Debug, Clone)]
pub struct Caps {
    pub shader_f16: bool,
    pub subgroups: bool,
    pub subgroup_min_size: u32,
    pub subgroup_max_size: u32,
    pub timestamps: bool,
    pub pipeline_cache: bool,
    /// Matmul operands are read through textures (CPU adapters; `DINO_SD_TEXTURE_OPERANDS=0|1`
    /// overrides, `Device::set_texture_operands` switches at run time).
    pub texture_operands: bool,
}

/// A fault for `Device::inject_fault`.
#[derive(Clone, Copy, Debug)]
pub enum Fault {
    /// The device is lost after this many more kernel dispatches are recorded.
    LoseDevice { after_dispatches: u64 },
}

#[derive(Clone)]
pub struct Device {
    pub(crate) inner: Arc<Inner>,
}

pub(crate) struct Inner {
    pub device: wgpu::Device,
    pub queue: wgpu::Queue,
    pub info: wgpu::AdapterInfo,
    pub limits: wgpu::Limits,
    pub caps: Caps,
    pool: Pool,
    pipelines: Mutex<HashMap<pipelines::PipelineKey, Arc<wgpu::ComputePipeline>>>,
    layouts: Mutex<HashMap<(usize, usize, usize), Arc<pipelines::LayoutPair>>>,
    errors: Arc<Mutex<Vec<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    checked_shaders: bool,
    /// While GPU timing is on: one readback buffer of two timestamps per submitted pass.
    timer: Mutex<Option<Vec<wgpu::Buffer>>>,
    dispatches: AtomicU64,
    submissions: AtomicU64,
    texture_operands: std::sync::atomic::AtomicBool,
    /// Kernel shapes for CPU adapters (`Device::cpu_shapes`).
    cpu_shapes: std::sync::atomic::AtomicBool,
    /// Tensors per dispatch of optim.wgsl (`Device::optimizer_slots`).
    optimizer_slots: std::sync::atomic::AtomicUsize,
    /// Operand textures by (width, height, operand slot), created once and reused in order.
    /// Operand textures, reused by shape within a byte budget.
    textures: Mutex<TextureCache>,
    texture_copies: AtomicU64,
    /// The dispatch count at which an injected device loss happens (`Device::inject_fault`).
    lose_at: Mutex<Option<u64>>,
    /// Whose turn it is to record and submit (`recorder::Turn`).
    pub(crate) recording: recorder::RecordLock,
    /// The data-parallel group this device's process belongs to (`Device::set_collective`).
    collective: Mutex<Arc<dyn crate::dist::Collective>>,
    /// Values built once and reused by key (`Device::cached`): constant tensors, interpolation
    /// tables.
    constants: Mutex<HashMap<String, Arc<dyn std::any::Any + Send + Sync>>>,
    uploads: AtomicU64,
    /// The parameter blocks of the batch being submitted, one `PARAM_SLOT` per dispatch (bound
    /// with a dynamic offset; written just before each submission, which the queue orders after
    /// the submissions before it).
    params: wgpu::Buffer,
    /// Bind groups by the resources they bind (`bindings.rs`), while `reuse_bind_groups`.
    bind_groups: Mutex<bindings::BindCache>,
    reuse_bind_groups: std::sync::atomic::AtomicBool,
    bind_groups_created: AtomicU64,
    /// Host time spent recording dispatches (pipeline lookup, bind group, parameter block).
    record_ns: AtomicU64,
}

/// The most entries `Device::cached` keeps; past it the cache starts over (a long run over ever
/// new image sizes cannot grow it without bound).
const MAX_CACHED: usize = 512;

/// Kernel launches and queue submissions (readbacks included) since the device was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub dispatches: u64,
    pub submissions: u64,
    /// Host-to-device uploads (`Device::upload`: inputs, parameters, constants).
    pub uploads: u64,
    /// Bind groups created (a repeated step reuses its groups: `Device::set_reuse_bind_groups`).
    pub bind_groups: u64,
    /// Host nanoseconds spent recording dispatches.
    pub record_ns: u64,
}

/// One kernel launch: shader file, entry point, specialisation defines, a parameter block (32-bit
/// words, at most `PARAM_SLOT` bytes), read-only buffers and read-write buffers (bound in that order
/// after the parameter block at binding 0), and the number of workgroups (split onto a 2-D grid).
pub struct Dispatch<'a> {
    pub shader: &'static str,
    pub entry: &'static str,
    pub defines: Vec<(&'static str, String)>,
    pub params: Vec<u32>,
    /// Operands read through rgba32float textures (bound first, after the parameter block).
    pub textures: Vec<TexOperand<'a>>,
    pub reads: Vec<&'a wgpu::Buffer>,
    pub writes: Vec<&'a wgpu::Buffer>,
    pub workgroups: u32,
}

/// Splits a 1-D workgroup count onto (x, y) so that x stays within the per-axis limit. Shaders
/// recover the linear index as `wg.x + wg.y * num_workgroups.x`.
pub fn grid(groups: u32) -> (u32, u32) {
    if groups <= MAX_GROUPS_X {
        (groups.max(1), 1)
    } else {
        (MAX_GROUPS_X, groups.div_ceil(MAX_GROUPS_X))
    }
}

fn adapter_rank(info: &wgpu::AdapterInfo) -> u32 {
    match info.device_type {
        wgpu::DeviceType::DiscreteGpu => 0,
        wgpu::DeviceType::IntegratedGpu => 1,
        wgpu::DeviceType::VirtualGpu => 2,
        wgpu::DeviceType::Other => 3,
        wgpu::DeviceType::Cpu => 4,
    }
}

impl Device {
    /// Creates a device on the best adapter (see the module docs for the order).
    pub fn new() -> Result<Self> {
        let wanted = std::env::var("DINO_SD_ADAPTER")
            .ok()
            .filter(|s| !s.is_empty());
        Self::with_adapter(wanted.as_deref())
    }

    /// The device of rank `local_rank` of a node's data-parallel ranks: `DINO_SD_ADAPTER` where it is
    /// set, otherwise the node's adapters of the best kind (all its discrete GPUs, say) in PCI bus
    /// order, taken round-robin, so that ranks 0..n of a node with n GPUs use one GPU each.
    pub fn for_local_rank(local_rank: usize) -> Result<Self> {
        if std::env::var("DINO_SD_ADAPTER").is_ok_and(|s| !s.is_empty()) {
            return Self::new();
        }
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        adapters.sort_by_key(|a| {
            let i = a.get_info();
            (
                adapter_rank(&i),
                i.device_pci_bus_id.clone(),
                i.name.clone(),
            )
        });
        let Some(best) = adapters.first().map(|a| adapter_rank(&a.get_info())) else {
            return Err(Error::NoAdapter {
                detail: String::new(),
            });
        };
        adapters.retain(|a| adapter_rank(&a.get_info()) == best);
        let n = adapters.len();
        Self::from_adapter(adapters.swap_remove(local_rank % n), false)
    }

    /// Joins this device to a data-parallel group: BatchNorm layers then normalise with the
    /// statistics of the whole group's batch (SyncBN), and training sums gradients over it.
    pub fn set_collective(&self, c: Arc<dyn crate::dist::Collective>) {
        *self
            .inner
            .collective
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner) = c;
    }

    /// The device's data-parallel group ([`crate::dist::Solo`] unless set).
    pub fn collective(&self) -> Arc<dyn crate::dist::Collective> {
        self.inner
            .collective
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .clone()
    }

    /// Creates a device on the first adapter whose name contains `wanted` (case-insensitive), or on the
    /// best adapter when `wanted` is None.
    pub fn with_adapter(wanted: Option<&str>) -> Result<Self> {
        Self::with_options(wanted, false)
    }

    /// As `with_adapter`; `no_subgroups` makes the kernels take their subgroup-free paths (for
    /// testing those paths on adapters that have subgroups, or working around a driver).
    pub fn with_options(wanted: Option<&str>, no_subgroups: bool) -> Result<Self> {
        // Vulkan, Metal, DX12 unless WGPU_BACKEND says otherwise (GL cannot run these kernels well).
        let mut desc = wgpu::InstanceDescriptor::new_without_display_handle_from_env();
        desc.backends = wgpu::Backends::from_env().unwrap_or(wgpu::Backends::PRIMARY);
        let backends = desc.backends;
        let instance = wgpu::Instance::new(desc);
        let mut adapters = pollster::block_on(instance.enumerate_adapters(backends));
        if adapters.is_empty() {
            return Err(Error::NoAdapter {
                detail: String::new(),
            });
        }
        adapters.sort_by_key(|a| adapter_rank(&a.get_info()));
        let adapter = match wanted {
            Some(w) => {
                let lw = w.to_lowercase();
                let pos = adapters
                    .iter()
                    .position(|a| a.get_info().name.to_lowercase().contains(&lw));
                match pos {
                    Some(i) => adapters.swap_remove(i),
                    None => {
                        let names: Vec<String> =
                            adapters.iter().map(|a| a.get_info().name).collect();
                        return Err(Error::AdapterNotFound {
                            wanted: w.into(),
                            available: names.join(", "),
                        });
                    }
                }
            }
            None => adapters.remove(0),
        };
        Self::from_adapter(adapter, no_subgroups)
    }

    fn from_adapter(adapter: wgpu::Adapter, no_subgroups: bool) -> Result<Self> {
        let info = adapter.get_info();
        let mut af = adapter.features();
        if no_subgroups {
            af.remove(wgpu::Features::SUBGROUP);
        }
        let wanted = wgpu::Features::SHADER_F16
            | wgpu::Features::SUBGROUP
            | wgpu::Features::TIMESTAMP_QUERY
            | wgpu::Features::TIMESTAMP_QUERY_INSIDE_ENCODERS
            | wgpu::Features::PIPELINE_CACHE;
        let features = af & wanted;
        let limits = adapter.limits();
        let (device, queue) = pollster::block_on(adapter.request_device(&wgpu::DeviceDescriptor {
            label: Some("dino-sd"),
            required_features: features,
            required_limits: limits.clone(),
            experimental_features: wgpu::ExperimentalFeatures::disabled(),
            memory_hints: wgpu::MemoryHints::Performance,
            trace: wgpu::Trace::Off,
        }))
        .map_err(|source| Error::RequestDevice {
            adapter: info.name.clone(),
            source,
        })?;
        let errors = Arc::new(Mutex::new(Vec::new()));
        let lost = Arc::new(Mutex::new(None));
        {
            let errors = errors.clone();
            device.on_uncaptured_error(Arc::new(move |e: wgpu::Error| {
                errors.lock().unwrap().push(e.to_string())
            }));
            let lost = lost.clone();
            device.set_device_lost_callback(move |reason, msg| {
                *lost.lock().unwrap() = Some(format!("{reason:?}: {msg}"));
            });
        }
        let caps = Caps {
            shader_f16: features.contains(wgpu::Features::SHADER_F16),
            subgroups: features.contains(wgpu::Features::SUBGROUP),
            subgroup_min_size: info.subgroup_min_size,
            subgroup_max_size: info.subgroup_max_size,
            timestamps: features.contains(wgpu::Features::TIMESTAMP_QUERY),
            pipeline_cache: features.contains(wgpu::Features::PIPELINE_CACHE),
            texture_operands: match std::env::var("DINO_SD_TEXTURE_OPERANDS").as_deref() {
                Ok("0") => false,
                Ok("1") => true,
                _ => info.device_type == wgpu::DeviceType::Cpu,
            },
        };
        let tex_ops = caps.texture_operands;
        let cpu = info.device_type == wgpu::DeviceType::Cpu;
        let many_bindings = limits.max_storage_buffers_per_shader_stage >= OPTIMIZER_BINDINGS;
        let checked_shaders =
            cfg!(debug_assertions) || std::env::var_os("DINO_SD_CHECKED_SHADERS").is_some();
        let params = device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("dino-sd parameter blocks"),
            size: PARAM_SLOT * MAX_DISPATCHES_PER_SUBMIT as u64,
            usage: wgpu::BufferUsages::STORAGE | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        Ok(Device {
            inner: Arc::new(Inner {
                device,
                queue,
                info,
                limits,
                caps,
                pool: pool::with_budget(pool::budget_from_env().map_err(Error::Config)?),
                pipelines: Mutex::new(HashMap::new()),
                layouts: Mutex::new(HashMap::new()),
                errors,
                lost,
                checked_shaders,
                timer: Mutex::new(None),
                texture_operands: std::sync::atomic::AtomicBool::new(tex_ops),
                cpu_shapes: std::sync::atomic::AtomicBool::new(cpu),
                optimizer_slots: std::sync::atomic::AtomicUsize::new(match many_bindings {
                    true => 6,
                    false => 1,
                }),
                dispatches: AtomicU64::new(0),
                submissions: AtomicU64::new(0),
                textures: Mutex::new(TextureCache {
                    budget: texture_budget(),
                    ..Default::default()
                }),
                texture_copies: AtomicU64::new(0),
                recording: Default::default(),
                lose_at: Mutex::new(None),
                collective: Mutex::new(Arc::new(crate::dist::Solo)),
                constants: Mutex::new(HashMap::new()),
                uploads: AtomicU64::new(0),
                params,
                bind_groups: Mutex::new(Default::default()),
                reuse_bind_groups: std::sync::atomic::AtomicBool::new(
                    std::env::var_os("DINO_SD_NO_BIND_GROUP_REUSE").is_none(),
                ),
                bind_groups_created: AtomicU64::new(0),
                record_ns: AtomicU64::new(0),
            }),
        })
    }

    pub fn info(&self) -> &wgpu::AdapterInfo {
        &self.inner.info
    }
    pub fn limits(&self) -> &wgpu::Limits {
        &self.inner.limits
    }
    pub fn caps(&self) -> &Caps {
        &self.inner.caps
    }
    /// The escape hatch: the wgpu device and queue underneath, for an application that records
    /// its own work beside the engine's (its buffers are its own; the engine's stay private).
    pub fn wgpu(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.inner.device, &self.inner.queue)
    }
    /// Tensors per dispatch of the optimizer's kernels (shaders/optim.wgsl): 6, or 1 where the
    /// adapter binds fewer than the 25 storage buffers per stage that six AdamW slots take (the
    /// parameter block, six gradients, six parameters and their two moments).
    pub fn optimizer_slots(&self) -> usize {
        self.inner.optimizer_slots.load(Ordering::Relaxed)
    }
    /// Sets the optimizer's tensors per dispatch: 1, or 6 where the adapter binds enough storage
    /// buffers (both give the same values; tests run each).
    #[track_caller]
    pub fn set_optimizer_slots(&self, slots: usize) {
        assert!(
            slots == 1
                || (slots == 6
                    && self.limits().max_storage_buffers_per_shader_stage >= OPTIMIZER_BINDINGS),
            "optimizer slots: 1, or 6 on an adapter with {OPTIMIZER_BINDINGS} storage buffers per stage"
        );
        self.inner.optimizer_slots.store(slots, Ordering::Relaxed)
    }
    pub fn is_cpu(&self) -> bool {
        self.inner.info.device_type == wgpu::DeviceType::Cpu
    }
    /// Whether the launchers shape kernels for a CPU adapter, where registers are memory and each
    /// workgroup costs: 32-channel convolution blocks, 16 queries per attention cluster, one
    /// LayerNorm row per invocation, 1x1 convolutions as products in inference. On by default on
    /// CPU adapters.
    pub fn cpu_shapes(&self) -> bool {
        self.inner
            .cpu_shapes
            .load(std::sync::atomic::Ordering::Relaxed)
    }
    /// Switches the CPU kernel shapes on or off (both give the same values; tests run the GPU
    /// shapes on lavapipe with it).
    pub fn set_cpu_shapes(&self, on: bool) {
        self.inner
            .cpu_shapes
            .store(on, std::sync::atomic::Ordering::Relaxed)
    }
    pub fn pool_stats(&self) -> PoolStats {
        self.inner.pool.lock().unwrap().stats
    }
    /// Frees every pooled buffer that no tensor holds.
    pub fn trim_pool(&self) {
        pool::trim(&self.inner.pool);
    }
    /// Starts a new window for `pool_stats().peak_in_use_bytes` (benchmarks measure one case).
    pub fn reset_pool_peak(&self) {
        pool::reset_peak(&self.inner.pool);
    }
    /// Dispatches and submissions so far (benchmarks report them per step).
    pub fn counters(&self) -> Counters {
        Counters {
            dispatches: self.inner.dispatches.load(Ordering::Relaxed),
            submissions: self.inner.submissions.load(Ordering::Relaxed),
            uploads: self.inner.uploads.load(Ordering::Relaxed),
            bind_groups: self.inner.bind_groups_created.load(Ordering::Relaxed),
            record_ns: self.inner.record_ns.load(Ordering::Relaxed),
        }
    }

    /// Whether dispatches reuse the bind groups of earlier dispatches over the same buffers and
    /// textures (on by default; `DINO_SD_NO_BIND_GROUP_REUSE` turns it off when a device is
    /// created, so the two can be compared).
    pub fn set_reuse_bind_groups(&self, on: bool) {
        self.inner.reuse_bind_groups.store(on, Ordering::Relaxed);
        self.inner.bind_groups.lock().unwrap().clear();
    }

    /// The value cached under `key`, made by `make` the first time (a constant tensor, an
    /// interpolation table): what a model would otherwise upload on every forward pass. Keys name
    /// the value and everything it depends on (shape, mode, sizes). A value must not hold this
    /// device (a `Tensor` does; `Tensor::constant` caches its data without it), or the device
    /// would keep itself alive.
    pub fn cached<T: std::any::Any + Send + Sync>(
        &self,
        key: &str,
        make: impl FnOnce() -> Result<T>,
    ) -> Result<Arc<T>> {
        let lock = || {
            self.inner
                .constants
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner)
        };
        if let Some(v) = lock().get(key).cloned() {
            if let Ok(v) = v.downcast::<T>() {
                return Ok(v);
            }
        }
        let v = Arc::new(make()?);
        let mut map = lock();
        if map.len() >= MAX_CACHED {
            map.clear();
        }
        map.insert(key.to_string(), v.clone());
        Ok(v)
    }
    /// Number of distinct compiled pipelines.
    pub fn pipeline_count(&self) -> usize {
        self.inner.pipelines.lock().unwrap().len()
    }
    /// Number of bind groups the reuse cache holds now.
    pub fn cached_bind_groups(&self) -> usize {
        self.inner.bind_groups.lock().unwrap().len()
    }

    /// The largest buffer one shader binding may cover.
    pub fn max_binding_bytes(&self) -> u64 {
        (self.inner.limits.max_storage_buffer_binding_size as u64)
            .min(self.inner.limits.max_buffer_size)
    }

    /// Takes a storage buffer of at least `bytes` from the pool; `name` labels errors.
    pub(crate) fn alloc(&self, bytes: u64, name: &str) -> Result<PooledBuffer> {
        self.alloc_for(bytes, name, pool::Use::Upload)
    }

    /// `alloc` for the output of a kernel about to be recorded into the open batch, which may
    /// reuse a buffer that batch's earlier dispatches read (src/device/pool.rs).
    pub(crate) fn alloc_output(&self, bytes: u64, name: &str) -> Result<PooledBuffer> {
        self.alloc_for(bytes, name, pool::Use::KernelOutput)
    }

    fn alloc_for(&self, bytes: u64, name: &str, purpose: pool::Use) -> Result<PooledBuffer> {
        let limit = self.max_binding_bytes();
        if bytes > limit {
            return Err(Error::TooLarge {
                name: name.into(),
                bytes,
                limit,
            });
        }
        if let Some(reason) = self.inner.lost.lock().unwrap().clone() {
            return Err(Error::DeviceLost { reason });
        }
        pool::acquire(&self.inner.pool, &self.inner.device, bytes, name, purpose).map_err(|o| {
            Error::OutOfMemory {
                name: name.into(),
                bytes: o.size,
                budget: o.budget,
                in_use: o.in_use,
            }
        })
    }

    /// Caps the bytes of buffers the pool may hold (None: no cap). A request past it fails with
    /// `Error::OutOfMemory` naming the tensor, after the pool has released its free buffers; the
    /// device stays usable for work that fits. `DINO_SD_POOL_BUDGET_MIB` sets it when a device is
    /// created. Operand textures are outside it (`DINO_SD_TEXTURE_BUDGET_MIB`).
    pub fn set_pool_budget(&self, bytes: Option<u64>) {
        self.inner.pool.lock().unwrap().budget = bytes;
    }

    pub fn pool_budget(&self) -> Option<u64> {
        self.inner.pool.lock().unwrap().budget
    }

    /// Makes a fault happen, to test what depends on recovering from one: `Fault::LoseDevice`
    /// marks the device lost once `after_dispatches` more kernels have been recorded, as a driver
    /// reset would; from then on every allocation, submission and readback fails with
    /// `Error::DeviceLost`, and a new `Device` is needed.
    pub fn inject_fault(&self, fault: Fault) {
        match fault {
            Fault::LoseDevice { after_dispatches } => {
                let at = self.inner.dispatches.load(Ordering::Relaxed) + after_dispatches;
                *self.inner.lose_at.lock().unwrap() = Some(at);
            }
        }
    }

    /// Fails, marking the device lost, if an injected loss falls within the `pending` dispatches
    /// about to be submitted; fails too if the device is already lost.
    pub(crate) fn check_before_submit(&self, pending: u64) -> Result<()> {
        let mut at = self.inner.lose_at.lock().unwrap();
        if at.is_some_and(|n| self.inner.dispatches.load(Ordering::Relaxed) + pending >= n) {
            *at = None;
            *self.inner.lost.lock().unwrap() = Some("simulated loss (Device::inject_fault)".into());
        }
        match self.inner.lost.lock().unwrap().clone() {
            Some(reason) => Err(Error::DeviceLost { reason }),
            None => Ok(()),
        }
    }

    pub(crate) fn upload(&self, data: &[f32], name: &str) -> Result<PooledBuffer> {
        let buf = self.alloc((data.len() * 4) as u64, name)?;
        self.inner.uploads.fetch_add(1, Ordering::Relaxed);
        if !data.is_empty() {
            self.inner
                .queue
                .write_buffer(buf.buffer(), 0, bytemuck::cast_slice(data));
        }
        Ok(buf)
    }

    /// Starts summing the GPU time of every submitted pass (timestamp queries). Returns false where
    /// the adapter has no timestamps.
    pub fn start_gpu_timer(&self) -> bool {
        if !self.inner.caps.timestamps {
            return false;
        }
        *self.inner.timer.lock().unwrap() = Some(Vec::new());
        true
    }

    /// Stops timing and returns the summed GPU milliseconds of the passes since `start_gpu_timer`.
    pub fn stop_gpu_timer(&self) -> Result<Option<f64>> {
        let Some(bufs) = self.inner.timer.lock().unwrap().take() else {
            return Ok(None);
        };
        self.sync()?;
        let period = self.inner.queue.get_timestamp_period() as f64;
        let mut total = 0.0;
        for b in &bufs {
            b.slice(..).map_async(wgpu::MapMode::Read, |_| {});
        }
        self.sync()?;
        for b in bufs {
            let view = b.get_mapped_range(..).map_err(|e| Error::Gpu {
                context: "timestamps".into(),
                message: e.to_string(),
            })?;
            let t: &[u64] = bytemuck::cast_slice(&view);
            total += t[1].saturating_sub(t[0]) as f64 * period / 1e6;
        }
        Ok(Some(total))
    }

    /// Fails with the first validation error or device loss reported since the last check.
    pub(crate) fn check(&self, context: &str) -> Result<()> {
        if let Some(reason) = self.inner.lost.lock().unwrap().clone() {
            return Err(Error::DeviceLost { reason });
        }
        let mut errs = self.inner.errors.lock().unwrap();
        if !errs.is_empty() {
            let message = errs.join("; ");
            errs.clear();
            return Err(Error::Gpu {
                context: context.into(),
                message,
            });
        }
        Ok(())
    }

    /// Blocks until all submitted work has finished.
    pub fn sync(&self) -> Result<()> {
        self.inner
            .device
            .poll(wgpu::PollType::wait_indefinitely())
            .map_err(|e| Error::DeviceLost {
                reason: e.to_string(),
            })?;
        self.check("sync")
    }

    /// Copies `len` f32 values starting at element `offset` of `buf` back to the host.
    pub(crate) fn read(&self, buf: &wgpu::Buffer, offset: usize, len: usize) -> Result<Vec<f32>> {
        if len == 0 {
            return Ok(Vec::new());
        }
        let bytes = (len * 4) as u64;
        let staging = self.inner.device.create_buffer(&wgpu::BufferDescriptor {
            label: Some("readback"),
            size: bytes,
            usage: wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST,
            mapped_at_creation: false,
        });
        let mut enc = self
            .inner
            .device
            .create_command_encoder(&Default::default());
        enc.copy_buffer_to_buffer(buf, (offset * 4) as u64, &staging, 0, bytes);
        self.inner.queue.submit([enc.finish()]);
        self.inner.submissions.fetch_add(1, Ordering::Relaxed);
        let (tx, rx) = std::sync::mpsc::channel();
        staging.slice(..).map_async(wgpu::MapMode::Read, move |r| {
            let _ = tx.send(r);
        });
        self.sync()?;
        rx.recv()
            .map_err(|_| Error::DeviceLost {
                reason: "readback callback dropped".into(),
            })?
            .map_err(|e| Error::DeviceLost {
                reason: e.to_string(),
            })?;
        let view = staging.get_mapped_range(..).map_err(|e| Error::Gpu {
            context: "readback".into(),
            message: e.to_string(),
        })?;
        let out = bytemuck::cast_slice::<u8, f32>(&view).to_vec();
        drop(view);
        staging.unmap();
        Ok(out)
    }
}
