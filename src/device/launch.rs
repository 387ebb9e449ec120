//! The launch plumbing every kernel family shares: parameter blocks, workgroup counts for the
//! 2-D dispatch grid, and one dispatch recorded with its bindings (buffers, operand textures).
//! The families' encoders (crate::ops) call these; the recorder batches what they record.

use super::{Dispatch, Recorder, TexOperand};
use crate::error::Result;

/// Little-endian parameter block builder (32-bit words).
#[derive(Default)]
pub(crate) struct Params(pub Vec<u32>);

impl Params {
    pub fn u(mut self, v: usize) -> Self {
        assert!(v <= u32::MAX as usize, "parameter {v} exceeds 32 bits");
        self.0.push(v as u32);
        self
    }
    pub fn f(mut self, v: f32) -> Self {
        self.0.push(v.to_bits());
        self
    }
    /// Six unsigned entries (dimensions beyond the view's rank are 1).
    pub fn dims(mut self, d: &[usize]) -> Self {
        assert!(
            d.len() <= 6,
            "at most 6 dimensions in a strided kernel, got {d:?}"
        );
        for i in 0..6 {
            self.0.push(*d.get(i).unwrap_or(&1) as u32);
        }
        self
    }
    /// Six signed strides.
    pub fn strides(mut self, s: &[isize]) -> Self {
        assert!(s.len() <= 6);
        for i in 0..6 {
            self.0.push(*s.get(i).unwrap_or(&0) as i32 as u32);
        }
        self
    }
}

/// Elements per invocation of the elementwise kernels (ELEMS_PER_THREAD in common/index.wgsl).
const ELEMS_PER_THREAD: usize = 8;

/// Workgroups of 64 invocations of ELEMS_PER_THREAD elements each for `n` elements.
pub(crate) fn groups_elem(n: usize) -> u32 {
    assert!(
        n <= u32::MAX as usize,
        "dispatch of {n} elements exceeds 32-bit indexing"
    );
    n.div_ceil(64 * ELEMS_PER_THREAD) as u32
}

/// Workgroups of 64 for `n` threads.
pub(crate) fn groups64(n: usize) -> u32 {
    assert!(
        n <= u32::MAX as usize,
        "dispatch of {n} threads exceeds 32-bit indexing"
    );
    (n as u32).div_ceil(64)
}

pub(crate) fn dispatch(
    rec: &mut Recorder,
    shader: &'static str,
    defines: Vec<(&'static str, String)>,
    params: Params,
    reads: &[&wgpu::Buffer],
    out: &wgpu::Buffer,
    workgroups: u32,
) -> Result<()> {
    dispatch_textures(rec, shader, defines, params, vec![], reads, out, workgroups)
}

/// `dispatch` with operands read through textures (bound first, see `device::TexOperand`).
#[allow(clippy::too_many_arguments)]
pub(crate) fn dispatch_textures(
    rec: &mut Recorder,
    shader: &'static str,
    defines: Vec<(&'static str, String)>,
    params: Params,
    textures: Vec<TexOperand>,
    reads: &[&wgpu::Buffer],
    out: &wgpu::Buffer,
    workgroups: u32,
) -> Result<()> {
    rec.dispatch(Dispatch {
        shader,
        entry: "main",
        defines,
        params: params.0,
        textures,
        reads: reads.to_vec(),
        writes: vec![out],
        workgroups,
    })
}
