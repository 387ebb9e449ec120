//! Bind groups reused across steps. A training or inference step records the same dispatches over
//! the same pooled buffers and operand textures each time, so the bind group of a dispatch is
//! created once and looked up after that: its parameter block is bound with a dynamic offset into
//! the device's one parameter buffer, so the group names only the dispatch's textures and buffers.
//! On a real GPU the host cost of creating a bind group per dispatch is as large as many kernels.
//!
//! A cached group keeps the buffers and textures it binds alive, so the cache starts over whenever
//! the pool releases buffers (`Device::trim_pool`, a budget) or the texture cache evicts one, and
//! when it holds `MAX_BIND_GROUPS`.

use super::{Device, PARAM_SLOT};
use std::collections::HashMap;
use std::sync::atomic::Ordering;

/// The most bind groups kept; past it the cache starts over.
const MAX_BIND_GROUPS: usize = 16384;

#[derive(PartialEq, Eq, Hash)]
struct BindKey {
    /// Textures, read buffers and written buffers: the layout's shape.
    counts: (usize, usize, usize),
    views: Vec<wgpu::TextureView>,
    buffers: Vec<wgpu::Buffer>,
}

#[derive(Default)]
pub(super) struct BindCache {
    map: HashMap<BindKey, wgpu::BindGroup>,
    /// The pool's releases and the texture cache's evictions the map was filled under.
    stamp: (u64, u64),
}

impl BindCache {
    pub(super) fn clear(&mut self) {
        self.map.clear();
    }
    pub(super) fn len(&self) -> usize {
        self.map.len()
    }
}

impl Device {
    /// The bind group of a dispatch with `views` bound after the parameter block, then `reads`
    /// and `writes`: from the cache where the same resources were bound before.
    pub(super) fn bind_group(
        &self,
        views: &[&wgpu::TextureView],
        reads: &[&wgpu::Buffer],
        writes: &[&wgpu::Buffer],
    ) -> wgpu::BindGroup {
        let counts = (views.len(), reads.len(), writes.len());
        let reuse = self.inner.reuse_bind_groups.load(Ordering::Relaxed);
        let key = reuse.then(|| BindKey {
            counts,
            views: views.iter().map(|&v| v.clone()).collect(),
            buffers: reads.iter().chain(writes).map(|&b| b.clone()).collect(),
        });
        if let Some(key) = &key {
            let stamp = (
                self.inner.pool.lock().unwrap().releases,
                self.inner.textures.lock().unwrap().evictions,
            );
            let mut c = self.inner.bind_groups.lock().unwrap();
            if c.stamp != stamp || c.map.len() >= MAX_BIND_GROUPS {
                c.map.clear();
                c.stamp = stamp;
            }
            if let Some(bg) = c.map.get(key) {
                return bg.clone();
            }
        }
        let layout = self.layout(counts.0, counts.1, counts.2);
        let mut entries = vec![wgpu::BindGroupEntry {
            binding: 0,
            resource: wgpu::BindingResource::Buffer(wgpu::BufferBinding {
                buffer: &self.inner.params,
                offset: 0,
                size: wgpu::BufferSize::new(PARAM_SLOT),
            }),
        }];
        for (i, v) in views.iter().enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: 1 + i as u32,
                resource: wgpu::BindingResource::TextureView(v),
            });
        }
        let first = 1 + views.len() as u32;
        for (i, b) in reads.iter().chain(writes).enumerate() {
            entries.push(wgpu::BindGroupEntry {
                binding: first + i as u32,
                resource: b.as_entire_binding(),
            });
        }
        let bg = self
            .inner
            .device
            .create_bind_group(&wgpu::BindGroupDescriptor {
                label: Some("dino-sd dispatch"),
                layout: &layout.0,
                entries: &entries,
            });
        self.inner
            .bind_groups_created
            .fetch_add(1, Ordering::Relaxed);
        if let Some(key) = key {
            self.inner
                .bind_groups
                .lock()
                .unwrap()
                .map
                .insert(key, bg.clone());
        }
        bg
    }
}
