//! Size-bucketed pool of storage buffers. A `PooledBuffer` returns its wgpu buffer to the pool when
//! dropped.
//!
//! A buffer dropped while a batch is being recorded may still be read by a dispatch of that batch,
//! which runs only when the batch is submitted. It is counted free at once but parked: the batch's
//! own later kernels may take it for their outputs (a compute pass runs its dispatches in order,
//! with a barrier wherever a buffer read by one is written by a later one, so a node's inputs are
//! freed as soon as it is recorded, as PyTorch's caching allocator reuses a block on its stream),
//! while uploads (`queue.write_buffer`, which lands before the pending batch runs) and nested
//! batches (submitted before the open one) take only buffers free since the last submission. The
//! parked buffers become free for everyone once the outermost batch is submitted.

use std::collections::{BTreeMap, HashMap};
use std::sync::{Arc, Mutex};

#[derive(Default, Debug, Clone, Copy, PartialEq, Eq)]
pub struct PoolStats {
    /// Bytes of all wgpu buffers the pool has created and not destroyed.
    pub allocated_bytes: u64,
    /// Bytes currently handed out.
    pub in_use_bytes: u64,
    /// The largest `in_use_bytes` seen.
    pub peak_in_use_bytes: u64,
    /// The largest `in_use_bytes` plus the operand textures' bytes at the same moment (the
    /// device memory a run needs on adapters that read operands through textures).
    pub peak_with_textures_bytes: u64,
    /// Buffers created over the pool's life.
    pub created: u64,
}

/// The buffers of one size bucket by serial number (creation order). The lowest serial is handed
/// out first, so a step that allocates and frees as the step before it did gets the same buffers
/// for the same tensors (whatever order the last step freed them in), and the bind groups of its
/// dispatches repeat (`device::bindings`).
type Bucket = BTreeMap<u64, wgpu::Buffer>;

#[derive(Default)]
pub(crate) struct PoolState {
    free: HashMap<u64, Bucket>,
    /// Dropped while a batch was being recorded (see the module docs).
    parked: HashMap<u64, Bucket>,
    /// Batches being recorded now (nested ones included).
    recording: usize,
    pub stats: PoolStats,
    /// Bytes of the operand textures now (kept by the texture cache, see `set_textures`).
    textures: u64,
    /// The most bytes of buffers the pool may hold (`Device::set_pool_budget`).
    pub budget: Option<u64>,
    /// How many times the pool has dropped its free buffers (the bind-group cache, which keeps
    /// the buffers it binds alive, starts over after each).
    pub releases: u64,
}

/// Why a buffer was refused: the pool would pass its budget.
pub(crate) struct OverBudget {
    pub size: u64,
    pub budget: u64,
    pub in_use: u64,
}

/// `DINO_SD_POOL_BUDGET_MIB`: the pool's budget in MiB, if set (a positive integer).
pub(crate) fn budget_from_env() -> Result<Option<u64>, String> {
    match std::env::var("DINO_SD_POOL_BUDGET_MIB") {
        Err(_) => Ok(None),
        Ok(v) => match v.trim().parse::<u64>() {
            Ok(mib) if mib > 0 => Ok(Some(mib << 20)),
            _ => Err(format!(
                "DINO_SD_POOL_BUDGET_MIB={v:?} is not a positive whole number of MiB; \
                 set it to, for example, 4096, or unset it for no budget"
            )),
        },
    }
}

impl PoolState {
    fn note_peak(&mut self) {
        let s = &mut self.stats;
        s.peak_in_use_bytes = s.peak_in_use_bytes.max(s.in_use_bytes);
        s.peak_with_textures_bytes = s
            .peak_with_textures_bytes
            .max(s.in_use_bytes + self.textures);
    }

    /// A batch starts recording.
    pub(crate) fn begin_batch(&mut self) {
        self.recording += 1;
    }

    /// The outermost batch was submitted: what it parked is free for every use.
    pub(crate) fn submitted(&mut self) {
        if self.recording == 1 {
            for (size, mut v) in self.parked.drain() {
                self.free.entry(size).or_default().append(&mut v);
            }
        }
    }

    /// A batch is done (submitted or dropped with nothing recorded).
    pub(crate) fn end_batch(&mut self) {
        self.submitted();
        self.recording -= 1;
    }

    /// The operand textures now hold `bytes` (for `peak_with_textures_bytes`).
    pub(crate) fn set_textures(&mut self, bytes: u64) {
        self.textures = bytes;
        self.note_peak();
    }
}

pub(crate) type Pool = Arc<Mutex<PoolState>>;

/// An empty pool that may hold at most `budget` bytes of buffers (None: no cap).
pub(crate) fn with_budget(budget: Option<u64>) -> Pool {
    Arc::new(Mutex::new(PoolState {
        budget,
        ..Default::default()
    }))
}

/// Rounds a request up to its bucket: powers of two up to 1 MiB, then eighths of a power of two, so
/// that at most 12.5% is wasted on large tensors.
pub fn bucket_size(bytes: u64) -> u64 {
    let b = bytes.max(256);
    let p = b.next_power_of_two();
    if p <= 1 << 20 {
        return p;
    }
    let step = p / 16;
    b.div_ceil(step) * step
}

pub struct PooledBuffer {
    buffer: Option<wgpu::Buffer>,
    size: u64,
    serial: u64,
    pool: Pool,
}

impl std::fmt::Debug for PooledBuffer {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "PooledBuffer({} bytes)", self.size)
    }
}

impl PooledBuffer {
    pub fn buffer(&self) -> &wgpu::Buffer {
        self.buffer
            .as_ref()
            .expect("pooled buffer present until drop")
    }
}

impl Drop for PooledBuffer {
    fn drop(&mut self) {
        if let Some(buf) = self.buffer.take() {
            let mut p = self.pool.lock().unwrap();
            p.stats.in_use_bytes -= self.size;
            let bucket = match p.recording {
                0 => p.free.entry(self.size).or_default(),
                _ => p.parked.entry(self.size).or_default(),
            };
            bucket.insert(self.serial, buf);
        }
    }
}

/// What a buffer will first be written by.
#[derive(Clone, Copy, PartialEq, Eq)]
pub(crate) enum Use {
    /// A host write (`queue.write_buffer`) or anything else outside the batch being recorded.
    Upload,
    /// A kernel recorded into the open (outermost) batch, after the dispatches recorded so far.
    KernelOutput,
}

/// A buffer of at least `bytes` from the pool: a free one of its bucket (or, for a kernel's output
/// in the outermost batch, one parked by that batch), or a new one. Under a budget, a new buffer
/// that would pass it first releases the free buffers of other sizes (as PyTorch's caching
/// allocator empties its cache before it reports out of memory); if it would still pass the
/// budget, nothing is allocated and the shortfall is returned.
pub(crate) fn acquire(
    pool: &Pool,
    device: &wgpu::Device,
    bytes: u64,
    label: &str,
    purpose: Use,
) -> Result<PooledBuffer, OverBudget> {
    let size = bucket_size(bytes);
    let mut p = pool.lock().unwrap();
    let parked = match purpose == Use::KernelOutput && p.recording == 1 {
        true => p.parked.get_mut(&size).and_then(|v| v.pop_first()),
        false => None,
    };
    let reused = parked.or_else(|| p.free.get_mut(&size).and_then(|v| v.pop_first()));
    let (serial, buffer) = match reused {
        Some(b) => b,
        None => {
            if let Some(budget) = p.budget {
                if p.stats.allocated_bytes + size > budget {
                    // Dropped, not destroyed: a submission still in flight may use them.
                    let freed: u64 = p.free.iter().map(|(s, v)| s * v.len() as u64).sum();
                    p.free.clear();
                    p.stats.allocated_bytes -= freed;
                    p.releases += 1;
                }
                if p.stats.allocated_bytes + size > budget {
                    return Err(OverBudget {
                        size,
                        budget,
                        in_use: p.stats.in_use_bytes,
                    });
                }
            }
            p.stats.allocated_bytes += size;
            p.stats.created += 1;
            let buffer = device.create_buffer(&wgpu::BufferDescriptor {
                label: Some(label),
                size,
                usage: wgpu::BufferUsages::STORAGE
                    | wgpu::BufferUsages::COPY_SRC
                    | wgpu::BufferUsages::COPY_DST,
                mapped_at_creation: false,
            });
            (p.stats.created, buffer)
        }
    };
    p.stats.in_use_bytes += size;
    p.note_peak();
    Ok(PooledBuffer {
        buffer: Some(buffer),
        size,
        serial,
        pool: pool.clone(),
    })
}

/// Destroys every free buffer (the pool keeps no memory afterwards).
pub(crate) fn trim(pool: &Pool) {
    let mut p = pool.lock().unwrap();
    let freed: u64 = p.free.iter().map(|(s, v)| s * v.len() as u64).sum();
    for (_, v) in p.free.drain() {
        for b in v.into_values() {
            b.destroy();
        }
    }
    p.stats.allocated_bytes -= freed;
    p.releases += 1;
}

/// Starts a new peak window: the peak becomes what is in use now.
pub(crate) fn reset_peak(pool: &Pool) {
    let mut p = pool.lock().unwrap();
    p.stats.peak_in_use_bytes = p.stats.in_use_bytes;
    p.stats.peak_with_textures_bytes = p.stats.in_use_bytes + p.textures;
}

#[cfg(test)]
mod tests {
    use super::bucket_size;
    #[test]
    fn buckets() {
        assert_eq!(bucket_size(1), 256);
        assert_eq!(bucket_size(1000), 1024);
        assert_eq!(bucket_size(1 << 20), 1 << 20);
        let b = bucket_size((1 << 20) + 1);
        assert!(b >= (1 << 20) + 1 && b <= (1 << 20) + (1 << 17));
    }
}
