//! The GPU device: adapter selection, capabilities detected once, the buffer pool, the pipeline cache,
//! batched command recording and readback.
//!
//! Adapter choice: `DINO_SD_ADAPTER=<substring>` picks the first adapter whose name contains it
//! (case-insensitive); otherwise a discrete GPU, then an integrated or virtual GPU, then a CPU
//! adapter (Mesa lavapipe).

pub mod pool;
pub mod shader;

use crate::error::{Error, Result};
use pool::{Pool, PoolStats, PooledBuffer};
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
    pipelines: Mutex<HashMap<String, Arc<wgpu::ComputePipeline>>>,
    layouts: Mutex<HashMap<(usize, usize, usize), Arc<LayoutPair>>>,
    errors: Arc<Mutex<Vec<String>>>,
    lost: Arc<Mutex<Option<String>>>,
    checked_shaders: bool,
    /// While GPU timing is on: one readback buffer of two timestamps per submitted pass.
    timer: Mutex<Option<Vec<wgpu::Buffer>>>,
    dispatches: AtomicU64,
    submissions: AtomicU64,
    texture_operands: std::sync::atomic::AtomicBool,
    /// Operand textures by (width, height, operand slot), created once and reused in order.
    /// Operand textures, reused by shape within a byte budget.
    textures: Mutex<TextureCache>,
    texture_copies: AtomicU64,
}

/// Kernel launches and queue submissions (readbacks included) since the device was created.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Counters {
    pub dispatches: u64,
    pub submissions: u64,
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

/// A tensor in a buffer, copied into an array texture before the dispatch that reads it. On
/// lavapipe a texel fetch is a SIMD gather while a storage-buffer load at per-lane addresses is a
/// scalar loop over the 8 lanes: the matmul's operand loads are about 18x cheaper through a
/// texture (BENCHMARKS.md).
#[derive(Clone, Copy)]
pub struct TexOperand<'a> {
    pub buffer: &'a wgpu::Buffer,
    /// Byte offset of the tensor's first element (a multiple of 16 for `Rows`).
    pub offset: u64,
    pub layout: TexLayout,
}

#[derive(Clone, Copy, Debug)]
pub enum TexLayout {
    /// `layers` row-major matrices of `height` rows by `4 * width` floats (a multiple of 64),
    /// one after another: an rgba32float texture of `width` x `height` x `layers` texels.
    Rows {
        width: u32,
        height: u32,
        layers: u32,
    },
    /// `len` floats as rows of `FLAT_WIDTH` in r32float layers of `FLAT_ROWS` rows: element e at
    /// (e % 64, (e / 64) % 16384, layer e / 2^20), which a shader finds by shifts. Any contiguous
    /// tensor (see `flat_fits`).
    Flat { len: u64 },
    /// The same rows of 64 floats as rgba32float texels (16 per row): vec4 q at
    /// (q % 16, (q / 16) % 16384, layer q / 2^18), for kernels that load vec4s.
    Flat4 { len: u64 },
}

/// Texels per row and rows per layer of a `TexLayout::Flat` texture.
pub const FLAT_WIDTH: u32 = 64;
pub const FLAT_ROWS: u32 = 16384;

/// Whether `len` floats at `offset` floats into a buffer of `buffer_bytes` can be read as a
/// `TexLayout::Flat` texture: the copy reads whole rows of 64 floats (the last one past the
/// tensor, inside the buffer), within the adapter's texture limits.
pub fn flat_fits(dev: &Device, buffer_bytes: u64, offset: usize, len: usize) -> bool {
    let l = dev.limits();
    let rows = len.div_ceil(FLAT_WIDTH as usize) as u64;
    let layers = rows.div_ceil(FLAT_ROWS as u64).next_power_of_two();
    len > 0
        && l.max_texture_dimension_2d >= FLAT_ROWS
        && layers <= l.max_texture_array_layers as u64
        && 4 * offset as u64 + 4 * FLAT_WIDTH as u64 * rows <= buffer_bytes
}

/// Whether `layers` x `rows` x `cols` f32 (row-major, `offset` floats in) can be copied into an
/// array texture: rows a multiple of 256 bytes apart (the copy's row alignment), within the
/// texture size limits.
pub fn texture_fits(dev: &Device, layers: usize, rows: usize, cols: usize, offset: usize) -> bool {
    let l = dev.limits();
    let max = l.max_texture_dimension_2d as usize;
    cols.is_multiple_of(64)
        && offset.is_multiple_of(4)
        && cols / 4 <= max
        && rows <= max
        && rows > 0
        && layers <= l.max_texture_array_layers as usize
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
        let checked_shaders =
            cfg!(debug_assertions) || std::env::var_os("DINO_SD_CHECKED_SHADERS").is_some();
        Ok(Device {
            inner: Arc::new(Inner {
                device,
                queue,
                info,
                limits,
                caps,
                pool: Pool::default(),
                pipelines: Mutex::new(HashMap::new()),
                layouts: Mutex::new(HashMap::new()),
                errors,
                lost,
                checked_shaders,
                timer: Mutex::new(None),
                texture_operands: std::sync::atomic::AtomicBool::new(tex_ops),
                dispatches: AtomicU64::new(0),
                submissions: AtomicU64::new(0),
                textures: Mutex::new(TextureCache {
                    budget: texture_budget(),
                    ..Default::default()
                }),
                texture_copies: AtomicU64::new(0),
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
    pub fn wgpu(&self) -> (&wgpu::Device, &wgpu::Queue) {
        (&self.inner.device, &self.inner.queue)
    }
    /// Whether matmul operands go through textures now (see `Caps::texture_operands`).
    pub fn texture_operands(&self) -> bool {
        self.inner.texture_operands.load(Ordering::Relaxed)
    }
    /// Switches the texture path of the matmul operands on or off (both paths give the same
    /// values; tests run each).
    pub fn set_texture_operands(&self, on: bool) {
        self.inner.texture_operands.store(on, Ordering::Relaxed)
    }
    /// The most bytes the operand-texture cache has held (outside the buffer pool; at most its
    /// budget plus one batch's textures, see `TextureCache`).
    pub fn texture_bytes(&self) -> u64 {
        self.inner.textures.lock().unwrap().peak
    }

    /// Sets the operand-texture cache's budget (see `TextureCache`); 0 keeps only the texture
    /// made last.
    pub fn set_texture_budget(&self, bytes: u64) {
        self.inner.textures.lock().unwrap().budget = bytes;
    }

    /// Operands copied into textures so far.
    pub fn texture_copies(&self) -> u64 {
        self.inner.texture_copies.load(Ordering::Relaxed)
    }

    /// The operand texture of (format, width, height, layers) for slot `slot` of a dispatch:
    /// a cached one, or a new one (then the least recently used go while the cache is over its
    /// budget; a batch that recorded a copy into one keeps it alive until it is submitted).
    fn texture(
        &self,
        format: wgpu::TextureFormat,
        width: u32,
        height: u32,
        layers: u32,
        slot: usize,
    ) -> OperandTexture {
        let key = (format, width, height, layers, slot);
        let mut c = self.inner.textures.lock().unwrap();
        c.clock += 1;
        let now = c.clock;
        if let Some(e) = c.map.get_mut(&key) {
            e.2 = now;
            return e.0.clone();
        }
        let texel = format.block_copy_size(None).unwrap_or(16) as u64;
        let bytes = texel * width as u64 * height as u64 * layers as u64;
        let t = self.inner.device.create_texture(&wgpu::TextureDescriptor {
            label: Some("operand"),
            size: wgpu::Extent3d {
                width,
                height,
                depth_or_array_layers: layers,
            },
            mip_level_count: 1,
            sample_count: 1,
            dimension: wgpu::TextureDimension::D2,
            format,
            usage: wgpu::TextureUsages::TEXTURE_BINDING | wgpu::TextureUsages::COPY_DST,
            view_formats: &[],
        });
        let v = t.create_view(&wgpu::TextureViewDescriptor {
            dimension: Some(wgpu::TextureViewDimension::D2Array),
            ..Default::default()
        });
        let tex = Arc::new((t, v));
        c.map.insert(key, (tex.clone(), bytes, now));
        c.bytes += bytes;
        c.peak = c.peak.max(c.bytes);
        while c.bytes > c.budget && c.map.len() > 1 {
            let oldest = c
                .map
                .iter()
                .filter(|(k, _)| **k != key)
                .min_by_key(|(_, e)| e.2)
                .map(|(k, _)| *k);
            let Some(k) = oldest else { break };
            let (_, b, _) = c.map.remove(&k).expect("listed");
            c.bytes -= b;
        }
        tex
    }
    pub fn is_cpu(&self) -> bool {
        self.inner.info.device_type == wgpu::DeviceType::Cpu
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
        }
    }
    /// Number of distinct compiled pipelines.
    pub fn pipeline_count(&self) -> usize {
        self.inner.pipelines.lock().unwrap().len()
    }

    /// The largest buffer one shader binding may cover.
    pub fn max_binding_bytes(&self) -> u64 {
        (self.inner.limits.max_storage_buffer_binding_size as u64)
            .min(self.inner.limits.max_buffer_size)
    }

    /// Takes a storage buffer of at least `bytes` from the pool; `name` labels errors.
    pub fn alloc(&self, bytes: u64, name: &str) -> Result<PooledBuffer> {
        let limit = self.max_binding_bytes();
        if bytes > limit {
            return Err(Error::TooLarge {
                name: name.into(),
                bytes,
                limit,
            });
        }
        Ok(pool::acquire(
            &self.inner.pool,
            &self.inner.device,
            bytes,
            name,
        ))
    }

    pub fn upload(&self, data: &[f32], name: &str) -> Result<PooledBuffer> {
        let buf = self.alloc((data.len() * 4) as u64, name)?;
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
    pub fn check(&self, context: &str) -> Result<()> {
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
    pub fn read(&self, buf: &wgpu::Buffer, offset: usize, len: usize) -> Result<Vec<f32>> {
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

    fn layout(&self, textures: usize, reads: usize, writes: usize) -> Arc<LayoutPair> {
        let mut map = self.inner.layouts.lock().unwrap();
        map.entry((textures, reads, writes))
            .or_insert_with(|| {
                let entry = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
                    binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only },
                        has_dynamic_offset: false,
                        min_binding_size: None,
                    },
                    count: None,
                };
                let mut entries = vec![entry(0, true)];
                entries.extend((0..textures).map(|i| wgpu::BindGroupLayoutEntry {
                    binding: 1 + i as u32,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Texture {
                        sample_type: wgpu::TextureSampleType::Float { filterable: false },
                        view_dimension: wgpu::TextureViewDimension::D2Array,
                        multisampled: false,
                    },
                    count: None,
                }));
                let first = 1 + textures;
                entries.extend((0..reads).map(|i| entry((first + i) as u32, true)));
                entries.extend((0..writes).map(|i| entry((first + reads + i) as u32, false)));
                let bgl =
                    self.inner
                        .device
                        .create_bind_group_layout(&wgpu::BindGroupLayoutDescriptor {
                            label: Some("dino-sd layout"),
                            entries: &entries,
                        });
                let pl =
                    self.inner
                        .device
                        .create_pipeline_layout(&wgpu::PipelineLayoutDescriptor {
                            label: Some("dino-sd layout"),
                            bind_group_layouts: &[Some(&bgl)],
                            immediate_size: 0,
                        });
                Arc::new((bgl, pl))
            })
            .clone()
    }

    /// The compiled pipeline for (shader, entry, defines), built once.
    pub(crate) fn pipeline(&self, d: &Dispatch) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut defs = d.defines.clone();
        defs.sort();
        let key = format!(
            "{}:{}:{:?}:{}/{}/{}",
            d.shader,
            d.entry,
            defs,
            d.textures.len(),
            d.reads.len(),
            d.writes.len()
        );
        if let Some(p) = self.inner.pipelines.lock().unwrap().get(&key) {
            return Ok(p.clone());
        }
        let src = shader::preprocess(d.shader, &defs)?;
        let dev = &self.inner.device;
        let scope = dev.push_error_scope(wgpu::ErrorFilter::Validation);
        let desc = wgpu::ShaderModuleDescriptor {
            label: Some(&key),
            source: wgpu::ShaderSource::Wgsl(src.into()),
        };
        let module = if self.inner.checked_shaders {
            dev.create_shader_module(desc)
        } else {
            // SAFETY: every kernel bounds-checks its own indices against the parameter block, and the
            // checked path runs the same sources in debug builds and under DINO_SD_CHECKED_SHADERS.
            unsafe {
                dev.create_shader_module_trusted(desc, wgpu::ShaderRuntimeChecks::unchecked())
            }
        };
        let layout = self.layout(d.textures.len(), d.reads.len(), d.writes.len());
        let pipeline = dev.create_compute_pipeline(&wgpu::ComputePipelineDescriptor {
            label: Some(&key),
            layout: Some(&layout.1),
            module: &module,
            entry_point: Some(d.entry),
            compilation_options: wgpu::PipelineCompilationOptions {
                constants: &[],
                zero_initialize_workgroup_memory: false,
            },
            cache: None,
        });
        if let Some(e) = pollster::block_on(scope.pop()) {
            return Err(Error::Shader {
                name: key,
                message: e.to_string(),
            });
        }
        let p = Arc::new(pipeline);
        self.inner.pipelines.lock().unwrap().insert(key, p.clone());
        Ok(p)
    }
}

/// An operand texture and its array view.
type OperandTexture = Arc<(wgpu::Texture, wgpu::TextureView)>;
/// (format, width, height, layers, operand slot of the dispatch).
type TextureKey = (wgpu::TextureFormat, u32, u32, u32, usize);

/// The operand textures by (format, width, height, layers, slot), each with its bytes and last use.
#[derive(Default)]
struct TextureCache {
    map: HashMap<TextureKey, (OperandTexture, u64, u64)>,
    bytes: u64,
    peak: u64,
    clock: u64,
    budget: u64,
}

/// The operand-texture cache's budget: `DINO_SD_TEXTURE_BUDGET_MIB` or 256 MiB. Over it, the
/// least recently used textures are dropped (and made again when next needed).
fn texture_budget() -> u64 {
    std::env::var("DINO_SD_TEXTURE_BUDGET_MIB")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(256)
        << 20
}

/// A bind group layout and the pipeline layout made of it, by (textures, reads, writes).
type LayoutPair = (wgpu::BindGroupLayout, wgpu::PipelineLayout);

/// One recorded command: a dispatch, or the copy of an operand into its texture (between passes).
enum Recorded {
    Dispatch(Arc<wgpu::ComputePipeline>, wgpu::BindGroup, (u32, u32)),
    ToTexture {
        buffer: wgpu::Buffer,
        regions: Vec<CopyRegion>,
        texture: OperandTexture,
    },
}

/// One `copy_buffer_to_texture` of an operand: from `offset` into layers `z ..` of the texture.
struct CopyRegion {
    offset: u64,
    bytes_per_row: u32,
    rows_per_image: Option<u32>,
    z: u32,
    extent: wgpu::Extent3d,
}

/// The texture format and size of an operand, and its copies.
fn tex_plan(t: &TexOperand) -> (wgpu::TextureFormat, [u32; 3], Vec<CopyRegion>) {
    match t.layout {
        TexLayout::Rows {
            width,
            height,
            layers,
        } => (
            wgpu::TextureFormat::Rgba32Float,
            [width, height, layers],
            vec![CopyRegion {
                offset: t.offset,
                bytes_per_row: 16 * width,
                rows_per_image: Some(height),
                z: 0,
                extent: wgpu::Extent3d {
                    width,
                    height,
                    depth_or_array_layers: layers,
                },
            }],
        ),
        TexLayout::Flat { len } | TexLayout::Flat4 { len } => {
            let rgba = matches!(t.layout, TexLayout::Flat4 { .. });
            let width = if rgba { FLAT_WIDTH / 4 } else { FLAT_WIDTH };
            let rows = len.div_ceil(FLAT_WIDTH as u64);
            let layers = rows.div_ceil(FLAT_ROWS as u64);
            let regions = (0..layers)
                .map(|l| CopyRegion {
                    offset: t.offset + l * FLAT_ROWS as u64 * FLAT_WIDTH as u64 * 4,
                    bytes_per_row: 4 * FLAT_WIDTH,
                    rows_per_image: None,
                    z: l as u32,
                    extent: wgpu::Extent3d {
                        width,
                        height: (rows - l * FLAT_ROWS as u64).min(FLAT_ROWS as u64) as u32,
                        depth_or_array_layers: 1,
                    },
                })
                .collect();
            // Layer counts in powers of two: tensors of similar size share a texture.
            let bucket = (layers as u32).next_power_of_two();
            let format = match rgba {
                true => wgpu::TextureFormat::Rgba32Float,
                false => wgpu::TextureFormat::R32Float,
            };
            (format, [width, FLAT_ROWS, bucket], regions)
        }
    }
}

/// Records dispatches into compute passes (split where an operand is copied into a texture) and
/// submits every `MAX_DISPATCHES_PER_SUBMIT` dispatches.
pub(crate) struct Recorder {
    dev: Device,
    params: Vec<u32>,
    params_buf: PooledBuffer,
    recorded: Vec<Recorded>,
    /// Dispatches among `recorded` (each has a parameter slot).
    dispatched: usize,
    /// Buffers and tensors that must stay alive until the batch is submitted.
    pub hold: Vec<Box<dyn std::any::Any>>,
}

impl Recorder {
    pub fn new(dev: &Device) -> Result<Self> {
        let params_buf = dev.alloc(PARAM_SLOT * MAX_DISPATCHES_PER_SUBMIT as u64, "params")?;
        Ok(Recorder {
            dev: dev.clone(),
            params: Vec::new(),
            params_buf,
            recorded: Vec::new(),
            dispatched: 0,
            hold: Vec::new(),
        })
    }

    pub fn dispatch(&mut self, d: Dispatch) -> Result<()> {
        assert!(
            d.params.len() * 4 <= PARAM_SLOT as usize,
            "{}: parameter block too large",
            d.entry
        );
        let pipeline = self.dev.pipeline(&d)?;
        let slot = self.dispatched as u64;
        let words = (PARAM_SLOT / 4) as usize;
        let mut block = d.params.clone();
        block.resize(words, 0);
        self.params.extend_from_slice(&block);
        let layout = self
            .dev
            .layout(d.textures.len(), d.reads.len(), d.writes.len());
        let mut textures = Vec::with_capacity(d.textures.len());
        for (slot, t) in d.textures.iter().enumerate() {
            let (format, [w, h, layers], regions) = tex_plan(t);
            let texel = format.block_copy_size(None).unwrap_or(16) as u64;
            assert!(
                t.offset % texel == 0,
                "{}: texture operand offset {} is not a whole texel",
                d.shader,
                t.offset
            );
            let tex = self.dev.texture(format, w, h, layers, slot);
            self.dev
                .inner
                .texture_copies
                .fetch_add(1, Ordering::Relaxed);
            self.recorded.push(Recorded::ToTexture {
                buffer: t.buffer.clone(),
                regions,
                texture: tex.clone(),
            });
            textures.push(tex);
        }
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: self.params_buf.buffer(),
                offset: slot * PARAM_SLOT,
                size: wgpu::BufferSize::new(PARAM_SLOT),
            }),
        }];
        for (i, t) in textures.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: 1 + i as u32,
                resource: wgpu::BindingResource::TextureView(&t.1),
            });
        }
        let first = 1 + textures.len() as u32;
        for (i, b) in d.reads.iter().chain(d.writes.iter()).enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: first + i as u32,
                resource: b.as_entire_binding(),
            });
        }
        let bg = self
            .dev
            .inner
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some(d.entry),
                layout: &layout.0,
                entries: &entries,
            });
        self.recorded
            .push(Recorded::Dispatch(pipeline, bg, grid(d.workgroups)));
        self.dispatched += 1;
        if self.dispatched == MAX_DISPATCHES_PER_SUBMIT {
            self.flush()?;
        }
        Ok(())
    }

    /// Submits what has been recorded; held resources are released after the submission is queued.
    pub fn flush(&mut self) -> Result<()> {
        if self.recorded.is_empty() {
            self.hold.clear();
            return Ok(());
        }
        let inner = &self.dev.inner;
        inner.queue.write_buffer(
            self.params_buf.buffer(),
            0,
            bytemuck::cast_slice(&self.params),
        );
        let mut enc = inner
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dino-sd batch"),
            });
        let timing = inner.timer.lock().unwrap().is_some();
        let queries = timing.then(|| {
            inner.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("pass time"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            })
        });
        // The timestamps: the start of the first pass and the end of the last one (the pass that
        // follows the last texture copy).
        let last_pass = self
            .recorded
            .iter()
            .rposition(|r| matches!(r, Recorded::ToTexture { .. }))
            .map_or(0, |c| c + 1);
        let mut first = true;
        let mut i = 0;
        while i < self.recorded.len() {
            if let Recorded::ToTexture {
                buffer,
                regions,
                texture,
            } = &self.recorded[i]
            {
                for r in regions {
                    enc.copy_buffer_to_texture(
                        wgpu::TexelCopyBufferInfo {
                            buffer,
                            layout: wgpu::TexelCopyBufferLayout {
                                offset: r.offset,
                                bytes_per_row: Some(r.bytes_per_row),
                                rows_per_image: r.rows_per_image,
                            },
                        },
                        wgpu::TexelCopyTextureInfo {
                            texture: &texture.0,
                            mip_level: 0,
                            origin: wgpu::Origin3d { x: 0, y: 0, z: r.z },
                            aspect: wgpu::TextureAspect::All,
                        },
                        r.extent,
                    );
                }
                i += 1;
                continue;
            }
            let (begin, end) = (first.then_some(0), (i >= last_pass).then_some(1));
            let timestamp_writes = queries
                .as_ref()
                .filter(|_| begin.is_some() || end.is_some())
                .map(|q| wgpu::ComputePassTimestampWrites {
                    query_set: q,
                    beginning_of_pass_write_index: begin,
                    end_of_pass_write_index: end,
                });
            first = false;
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("dino-sd"),
                timestamp_writes,
            });
            while let Some(Recorded::Dispatch(p, bg, (x, y))) = self.recorded.get(i) {
                pass.set_pipeline(p);
                pass.set_bind_group(0, bg, &[]);
                pass.dispatch_workgroups(*x, *y, 1);
                i += 1;
            }
        }
        let mut timestamps = None;
        if let Some(q) = &queries {
            let mk = |usage| {
                inner.device.create_buffer(&wgpu::BufferDescriptor {
                    label: Some("timestamps"),
                    size: 16,
                    usage,
                    mapped_at_creation: false,
                })
            };
            let resolve = mk(wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC);
            let read = mk(wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
            enc.resolve_query_set(q, 0..2, &resolve, 0);
            enc.copy_buffer_to_buffer(&resolve, 0, &read, 0, 16);
            timestamps = Some(read);
        }
        inner.queue.submit([enc.finish()]);
        // Listed only once submitted: `stop_gpu_timer` (on any thread) maps what is listed, and a
        // buffer mapped before its command buffer is submitted fails that submission.
        if let Some(read) = timestamps {
            if let Some(v) = inner.timer.lock().unwrap().as_mut() {
                v.push(read);
            }
        }
        inner
            .dispatches
            .fetch_add(self.dispatched as u64, Ordering::Relaxed);
        inner.submissions.fetch_add(1, Ordering::Relaxed);
        self.recorded.clear();
        self.dispatched = 0;
        self.params.clear();
        // The parameter buffer of the submitted batch goes back to the pool with the held tensors.
        let fresh = self
            .dev
            .alloc(PARAM_SLOT * MAX_DISPATCHES_PER_SUBMIT as u64, "params")?;
        let old = std::mem::replace(&mut self.params_buf, fresh);
        drop(old);
        self.hold.clear();
        self.dev.check("submit")
    }
}
