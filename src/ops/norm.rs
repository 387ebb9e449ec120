//! Softmax over the last axis and fused LayerNorm (forward, and the input gradient with the weight
//! gradient's per-row terms). Shaders: softmax.wgsl, norm.wgsl.

use super::Operand;
use crate::device::Device;
use crate::device::{dispatch, dispatch_textures, groups64, Params};
use crate::device::{flat4_from_start, Recorder};
use crate::error::Result;

/// One invocation per row for short rows, and always on CPU adapters (lavapipe pays for every
/// workgroup and barrier); a 64-wide workgroup per long row on GPUs.
fn row_per_thread(dev: &Device, d: usize) -> bool {
    d <= 64 || dev.cpu_shapes()
}

/// Softmax over each last-axis row of `x`, or over its first `prefix` entries (zeros beyond).
pub(crate) fn encode_softmax(
    rec: &mut Recorder,
    x: &Operand,
    prefix: Option<usize>,
    out: &wgpu::Buffer,
) -> Result<()> {
    let d = *x.shape().last().unwrap_or(&1);
    let rows = x.numel() / d.max(1);
    let p = Params::default()
        .u(rows)
        .u(d)
        .u(x.layout().offset)
        .u(prefix.unwrap_or(d));
    if row_per_thread(rec.device(), d) {
        return dispatch(
            rec,
            "softmax.wgsl",
            vec![("ROW_PER_THREAD", String::new())],
            p,
            &[x.buffer()],
            out,
            groups64(rows),
        );
    }
    dispatch(
        rec,
        "softmax.wgsl",
        vec![],
        p,
        &[x.buffer()],
        out,
        rows as u32,
    )
}

/// Inputs: forward (x[, w, b]); backward (x[, w], g); all compact (see `Tensor::compact`).
/// `dw` (affine backward): g * xhat follows dx in `out`.
pub(crate) fn encode_layer_norm(
    rec: &mut Recorder,
    eps: f32,
    xs: &[Operand],
    out: &wgpu::Buffer,
    forward: bool,
    dw: bool,
) -> Result<()> {
    let d = *xs[0].shape().last().unwrap_or(&1);
    let rows = xs[0].numel() / d.max(1);
    let p = Params::default().u(rows).u(d).f(eps);
    // Three inputs mean the affine form in both directions: (x, w, b) and (x, w, g).
    let affine = xs.len() == 3;
    let mut defs = vec![];
    if forward {
        defs.push(("FORWARD", String::new()));
    }
    if affine {
        defs.push(("AFFINE", String::new()));
    }
    if dw {
        assert!(
            affine && !forward,
            "layer_norm: weight-gradient terms need the affine backward"
        );
        defs.push(("DW", String::new()));
    }
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(|t| t.buffer().clone()).collect();
    let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
    if row_per_thread(rec.device(), d) {
        defs.push(("ROW_PER_THREAD", String::new()));
        // Every input through a flat texture where the device reads them faster that way.
        let operands: Vec<(&wgpu::Buffer, usize)> =
            xs.iter().zip(&bufs).map(|(t, b)| (b, t.numel())).collect();
        let textures = match d % 4 {
            0 => flat4_from_start(rec.device(), &operands),
            _ => None,
        };
        if let Some(textures) = textures {
            defs.push(("TEX", String::new()));
            let groups = groups64(rows);
            return dispatch_textures(rec, "norm.wgsl", defs, p, textures, &[], out, groups);
        }
        return dispatch(rec, "norm.wgsl", defs, p, &refs, out, groups64(rows));
    }
    dispatch(rec, "norm.wgsl", defs, p, &refs, out, rows as u32)
}

/// The softmax and LayerNorm variants.
pub(crate) fn variants() -> Vec<(&'static str, Vec<(&'static str, String)>)> {
    let flag = crate::device::shader::flags;
    let mut v = Vec::new();
    v.push(("softmax.wgsl", vec![]));
    v.push(("softmax.wgsl", flag(&["ROW_PER_THREAD"])));
    for f in [
        &["FORWARD"][..],
        &["FORWARD", "AFFINE"],
        &[],
        &["AFFINE"],
        &["AFFINE", "DW"],
    ] {
        v.push(("norm.wgsl", flag(f)));
        let mut rpt = f.to_vec();
        rpt.push("ROW_PER_THREAD");
        v.push(("norm.wgsl", flag(&rpt)));
        rpt.push("TEX");
        v.push(("norm.wgsl", flag(&rpt)));
    }
    v
}
