//! Operands read through textures: the layouts a tensor is copied in, whether it fits, the
//! copies a recorder makes, and the device's cache of operand textures within a byte budget.

use super::Device;
use std::collections::HashMap;
use std::sync::atomic::Ordering;
use std::sync::Arc;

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

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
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

/// Buffers read from their start as `TexLayout::Flat4` textures of (buffer, floats) each, where
/// `dev` reads operands through textures and every one fits (`flat_fits`); None otherwise.
/// Operands of one buffer (the heads of a fused qkv projection) get one extent, the longest, so
/// the recorder copies that buffer once for all of them.
pub fn flat4_from_start<'a>(
    dev: &Device,
    operands: &[(&'a wgpu::Buffer, usize)],
) -> Option<Vec<TexOperand<'a>>> {
    let fits = operands
        .iter()
        .all(|(b, len)| flat_fits(dev, b.size(), 0, *len));
    (dev.texture_operands() && fits).then(|| {
        operands
            .iter()
            .map(|&(buffer, _)| {
                let len = operands
                    .iter()
                    .filter(|(b, _)| *b == buffer)
                    .map(|(_, len)| *len)
                    .max()
                    .unwrap_or(0);
                TexOperand {
                    buffer,
                    offset: 0,
                    layout: TexLayout::Flat4 { len: len as u64 },
                }
            })
            .collect()
    })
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

/// An operand texture and its array view.
pub(super) type OperandTexture = Arc<(wgpu::Texture, wgpu::TextureView)>;
/// (format, width, height, layers, operand slot of the dispatch).
pub(super) type TextureKey = (wgpu::TextureFormat, u32, u32, u32, usize);

/// The operand textures by (format, width, height, layers, slot), each with its bytes and last use.
#[derive(Default)]
pub(super) struct TextureCache {
    pub(super) map: HashMap<TextureKey, (OperandTexture, u64, u64)>,
    pub(super) bytes: u64,
    pub(super) peak: u64,
    pub(super) clock: u64,
    pub(super) budget: u64,
    /// Textures dropped so far (the bind-group cache starts over after each).
    pub(super) evictions: u64,
}

/// The operand-texture cache's budget: `DINO_SD_TEXTURE_BUDGET_MIB` or 128 MiB. Over it, the
/// least recently used textures are dropped (and made again when next needed).
pub(super) fn texture_budget() -> u64 {
    std::env::var("DINO_SD_TEXTURE_BUDGET_MIB")
        .ok()
        .and_then(|v| v.parse::<u64>().ok())
        .unwrap_or(128)
        << 20
}

/// One `copy_buffer_to_texture` of an operand: from `offset` into layers `z ..` of the texture.
pub(super) struct CopyRegion {
    pub(super) offset: u64,
    pub(super) bytes_per_row: u32,
    pub(super) rows_per_image: Option<u32>,
    pub(super) z: u32,
    pub(super) extent: wgpu::Extent3d,
}

/// The texture format and size of an operand, and its copies.
pub(super) fn tex_plan(t: &TexOperand) -> (wgpu::TextureFormat, [u32; 3], Vec<CopyRegion>) {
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

impl Device {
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
    pub(super) fn texture(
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
        // Counted with the pool before the eviction below: an evicted texture lives on until the
        // batch that recorded a copy into it is submitted.
        self.inner.pool.lock().unwrap().set_textures(c.bytes);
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
            c.evictions += 1;
        }
        self.inner.pool.lock().unwrap().set_textures(c.bytes);
        tex
    }
}
