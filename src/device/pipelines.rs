//! Compiled pipelines and their layouts: one bind group layout and pipeline layout per
//! (textures, reads, writes) shape, and one pipeline per shader, entry point and define set,
//! compiled on first use.

use super::{shader, Device, Dispatch};
use crate::error::{Error, Result};
use std::sync::Arc;

impl Device {
    pub(super) fn layout(&self, textures: usize, reads: usize, writes: usize) -> Arc<LayoutPair> {
        let mut map = self.inner.layouts.lock().unwrap();
        map.entry((textures, reads, writes))
            .or_insert_with(|| {
                let entry = |binding: u32, read_only: bool| wgpu::BindGroupLayoutEntry {
                    binding,
                    visibility: wgpu::ShaderStages::COMPUTE,
                    ty: wgpu::BindingType::Buffer {
                        ty: wgpu::BufferBindingType::Storage { read_only },
                        has_dynamic_offset: binding == 0,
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

    /// The (shader, defines) of every pipeline compiled on this device so far, sorted: what the
    /// work it has run needed (`shader::footprint` reads what each asks of a GPU).
    pub fn compiled_kernels(&self) -> Vec<(&'static str, Vec<(&'static str, String)>)> {
        let mut v: Vec<_> = self
            .inner
            .pipelines
            .lock()
            .unwrap()
            .keys()
            .map(|k| (k.shader, k.defines.clone()))
            .collect();
        v.sort();
        v.dedup();
        v
    }

    /// The pipeline of `d`'s shader, entry point and defines (taken from `d`) for its binding
    /// counts: looked up by a structured key (no string is built per dispatch), compiled once.
    pub(crate) fn pipeline(&self, d: &mut Dispatch) -> Result<Arc<wgpu::ComputePipeline>> {
        let mut defs = std::mem::take(&mut d.defines);
        defs.sort();
        let pk = PipelineKey {
            shader: d.shader,
            entry: d.entry,
            defines: defs,
            counts: (d.textures.len(), d.reads.len(), d.writes.len()),
        };
        if let Some(p) = self.inner.pipelines.lock().unwrap().get(&pk) {
            return Ok(p.clone());
        }
        let defs = &pk.defines;
        let key = format!(
            "{}:{}:{:?}:{}/{}/{}",
            d.shader,
            d.entry,
            defs,
            d.textures.len(),
            d.reads.len(),
            d.writes.len()
        );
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
        self.inner.pipelines.lock().unwrap().insert(pk, p.clone());
        Ok(p)
    }
}

/// What a compiled pipeline is looked up by: shader file, entry point, sorted defines and the
/// (textures, reads, writes) binding counts.
#[derive(PartialEq, Eq, Hash)]
pub(super) struct PipelineKey {
    shader: &'static str,
    entry: &'static str,
    defines: Vec<(&'static str, String)>,
    counts: (usize, usize, usize),
}

/// A bind group layout and the pipeline layout made of it, by (textures, reads, writes).
pub(super) type LayoutPair = (wgpu::BindGroupLayout, wgpu::PipelineLayout);
