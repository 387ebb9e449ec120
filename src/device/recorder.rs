//! Batched command recording: dispatches into compute passes, split where an operand is
//! copied into its texture, submitted every `MAX_DISPATCHES_PER_SUBMIT` dispatches.

use super::texture::{tex_plan, CopyRegion, OperandTexture};
use super::{grid, Device, Dispatch, MAX_DISPATCHES_PER_SUBMIT, PARAM_SLOT};
use crate::error::Result;
use std::sync::atomic::Ordering;
use std::sync::{Arc, Condvar, Mutex, PoisonError};
use std::thread::ThreadId;

/// One thread at a time records and submits work on a device: a node realized by two threads at
/// once would otherwise be encoded twice, and one thread's dispatch could read a buffer whose
/// producing dispatch sits unsubmitted in the other's recorder. The thread that holds the turn may
/// take it again (a builder that realizes a small table while a batch is being recorded).
#[derive(Default)]
pub(crate) struct RecordLock {
    /// The thread holding the turn, and how many recorders it has open.
    owner: Mutex<(Option<ThreadId>, usize)>,
    free: Condvar,
}

/// A held turn of `RecordLock`, given back when dropped.
pub(crate) struct Turn(Device);

impl Turn {
    pub fn take(dev: &Device) -> Turn {
        let me = std::thread::current().id();
        let lock = &dev.inner.recording;
        let mut owner = lock.owner.lock().unwrap_or_else(PoisonError::into_inner);
        loop {
            match owner.0 {
                None => {
                    *owner = (Some(me), 1);
                    break;
                }
                Some(t) if t == me => {
                    owner.1 += 1;
                    break;
                }
                Some(_) => {
                    owner = lock
                        .free
                        .wait(owner)
                        .unwrap_or_else(PoisonError::into_inner)
                }
            }
        }
        Turn(dev.clone())
    }
}

impl Drop for Turn {
    fn drop(&mut self) {
        let lock = &self.0.inner.recording;
        let mut owner = lock.owner.lock().unwrap_or_else(PoisonError::into_inner);
        owner.1 -= 1;
        if owner.1 == 0 {
            owner.0 = None;
            lock.free.notify_one();
        }
    }
}

/// One recorded command: a dispatch, or the copy of an operand into its texture (between passes).
enum Recorded {
    /// Pipeline, bind group, the parameter block's offset (dynamic) and the grid.
    Dispatch(Arc<wgpu::ComputePipeline>, wgpu::BindGroup, u32, (u32, u32)),
    ToTexture {
        buffer: wgpu::Buffer,
        regions: Vec<CopyRegion>,
        texture: OperandTexture,
    },
}

/// Records dispatches into compute passes (split where an operand is copied into a texture) and
/// submits every `MAX_DISPATCHES_PER_SUBMIT` dispatches.
pub(crate) struct Recorder {
    dev: Device,
    /// The batch's parameter blocks, written to the device's parameter buffer at submission.
    params: Vec<u32>,
    recorded: Vec<Recorded>,
    /// Dispatches among `recorded` (each has a parameter slot).
    dispatched: usize,
    /// Buffers and tensors that must stay alive until the batch is submitted.
    pub hold: Vec<Box<dyn std::any::Any>>,
    /// This thread's turn to record on the device (last: given back after everything above).
    _turn: Turn,
}

impl Recorder {
    pub fn new(dev: &Device) -> Result<Self> {
        let turn = Turn::take(dev);
        dev.inner.pool.lock().unwrap().begin_batch();
        Ok(Recorder {
            dev: dev.clone(),
            params: Vec::new(),
            recorded: Vec::new(),
            dispatched: 0,
            hold: Vec::new(),
            _turn: turn,
        })
    }

    /// The device this recorder records for.
    pub fn device(&self) -> &Device {
        &self.dev
    }

    pub fn dispatch(&mut self, mut d: Dispatch) -> Result<()> {
        assert!(
            d.params.len() * 4 <= PARAM_SLOT as usize,
            "{}: parameter block too large",
            d.entry
        );
        let start = std::time::Instant::now();
        let pipeline = self.dev.pipeline(&mut d)?;
        let slot = self.dispatched as u64;
        let words = (PARAM_SLOT / 4) as usize;
        let mut block = d.params.clone();
        block.resize(words, 0);
        self.params.extend_from_slice(&block);
        let mut textures: Vec<super::texture::OperandTexture> =
            Vec::with_capacity(d.textures.len());
        for (slot, t) in d.textures.iter().enumerate() {
            // An operand the dispatch already copied (the same buffer, offset and layout) binds
            // that texture again.
            let same = d.textures[..slot]
                .iter()
                .position(|u| u.buffer == t.buffer && u.offset == t.offset && u.layout == t.layout);
            if let Some(k) = same {
                textures.push(textures[k].clone());
                continue;
            }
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
        let views: Vec<&wgpu::TextureView> = textures.iter().map(|t| &t.1).collect();
        let bg = self.dev.bind_group(&views, &d.reads, &d.writes);
        let offset = (slot * PARAM_SLOT) as u32;
        self.recorded
            .push(Recorded::Dispatch(pipeline, bg, offset, grid(d.workgroups)));
        self.dispatched += 1;
        let ns = start.elapsed().as_nanos() as u64;
        self.dev.inner.record_ns.fetch_add(ns, Ordering::Relaxed);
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
        if let Err(e) = self.dev.check_before_submit(self.dispatched as u64) {
            self.recorded.clear();
            self.hold.clear();
            return Err(e);
        }
        let inner = &self.dev.inner;
        inner
            .queue
            .write_buffer(&inner.params, 0, bytemuck::cast_slice(&self.params));
        let mut enc = inner
            .device
            .create_command_encoder(&wgpu::CommandEncoderDescriptor {
                label: Some("dino-sd batch"),
            });
        let timer = Timestamps::new(&self.dev);
        self.encode(&mut enc, timer.as_ref());
        let timestamps = timer.map(|t| t.resolve(&self.dev, &mut enc));
        inner.queue.submit([enc.finish()]);
        // Listed only once submitted: `stop_gpu_timer` (on any thread) maps what is listed, and a
        // buffer mapped before its command buffer is submitted fails that submission.
        if let Some(read) = timestamps {
            if let Some(v) = inner.timer.lock().unwrap().as_mut() {
                v.push(read);
            }
        }
        self.reset()?;
        self.dev.check("submit")
    }

    /// Records the batch into `enc`: texture copies, and the dispatches between them as compute
    /// passes; with `timer`, the first pass writes the start time and the last one the end.
    fn encode(&self, enc: &mut wgpu::CommandEncoder, timer: Option<&Timestamps>) {
        // The pass that follows the last texture copy is the last pass.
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
                copy_to_texture(enc, buffer, regions, texture);
                i += 1;
                continue;
            }
            let (begin, end) = (first.then_some(0), (i >= last_pass).then_some(1));
            let timestamp_writes = timer.filter(|_| begin.is_some() || end.is_some()).map(|t| {
                wgpu::ComputePassTimestampWrites {
                    query_set: &t.queries,
                    beginning_of_pass_write_index: begin,
                    end_of_pass_write_index: end,
                }
            });
            first = false;
            let mut pass = enc.begin_compute_pass(&wgpu::ComputePassDescriptor {
                label: Some("dino-sd"),
                timestamp_writes,
            });
            while let Some(Recorded::Dispatch(p, bg, offset, (x, y))) = self.recorded.get(i) {
                pass.set_pipeline(p);
                pass.set_bind_group(0, bg, &[*offset]);
                pass.dispatch_workgroups(*x, *y, 1);
                i += 1;
            }
        }
    }

    /// After a submission: counts it and empties the batch (the held tensors go back to the pool).
    fn reset(&mut self) -> Result<()> {
        let inner = &self.dev.inner;
        inner
            .dispatches
            .fetch_add(self.dispatched as u64, Ordering::Relaxed);
        inner.submissions.fetch_add(1, Ordering::Relaxed);
        self.recorded.clear();
        self.dispatched = 0;
        self.params.clear();
        self.hold.clear();
        inner.pool.lock().unwrap().submitted();
        Ok(())
    }
}

impl Drop for Recorder {
    fn drop(&mut self) {
        // Whatever was not submitted never runs: its held and parked buffers are free.
        self.hold.clear();
        self.dev.inner.pool.lock().unwrap().end_batch();
    }
}

/// Copies the regions of `buffer` into the layers of `texture`.
fn copy_to_texture(
    enc: &mut wgpu::CommandEncoder,
    buffer: &wgpu::Buffer,
    regions: &[CopyRegion],
    texture: &OperandTexture,
) {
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
}

/// The two timestamp queries of a batch while GPU timing is on (`Device::start_gpu_timer`).
struct Timestamps {
    queries: wgpu::QuerySet,
}

impl Timestamps {
    fn new(dev: &Device) -> Option<Timestamps> {
        let inner = &dev.inner;
        inner.timer.lock().unwrap().as_ref()?;
        Some(Timestamps {
            queries: inner.device.create_query_set(&wgpu::QuerySetDescriptor {
                label: Some("pass time"),
                ty: wgpu::QueryType::Timestamp,
                count: 2,
            }),
        })
    }

    /// Resolves the two timestamps into a mappable buffer, read by `stop_gpu_timer`.
    fn resolve(&self, dev: &Device, enc: &mut wgpu::CommandEncoder) -> wgpu::Buffer {
        let mk = |usage| {
            dev.inner.device.create_buffer(&wgpu::BufferDescriptor {
                label: Some("timestamps"),
                size: 16,
                usage,
                mapped_at_creation: false,
            })
        };
        let resolve = mk(wgpu::BufferUsages::QUERY_RESOLVE | wgpu::BufferUsages::COPY_SRC);
        let read = mk(wgpu::BufferUsages::MAP_READ | wgpu::BufferUsages::COPY_DST);
        enc.resolve_query_set(&self.queries, 0..2, &resolve, 0);
        enc.copy_buffer_to_buffer(&resolve, 0, &read, 0, 16);
        read
    }
}
