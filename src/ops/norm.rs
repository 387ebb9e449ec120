//! Softmax over the last axis, fused LayerNorm (forward and input gradient) and BatchNorm (composed
//! from primitives, so its backward comes from theirs). Shaders: softmax.wgsl, norm.wgsl.

use super::Op;
use crate::device::{dispatch, dispatch_textures, groups64, Params};
use crate::device::{flat4_from_start, Recorder};
use crate::error::Result;
use crate::tensor::exec::buffer;
use crate::tensor::Tensor;

impl Tensor {
    /// Max-subtracted softmax over the last axis.
    pub fn softmax(&self) -> Tensor {
        Tensor::pending(
            self.device(),
            Op::Softmax,
            vec![self.contiguous()],
            self.shape(),
        )
    }

    /// Softmax over the first `n` entries of each last-axis row, zeros in the rest.
    pub(crate) fn softmax_prefix(&self, n: usize) -> Tensor {
        let d = *self.shape().last().expect("softmax of a scalar");
        assert!(n >= 1 && n <= d, "softmax_prefix: {n} of rows of {d}");
        Tensor::pending(
            self.device(),
            Op::SoftmaxPrefix { n },
            vec![self.contiguous()],
            self.shape(),
        )
    }

    /// LayerNorm over the last axis with optional affine weight and bias of shape `[D]`.
    #[track_caller]
    pub fn layer_norm(&self, weight: Option<&Tensor>, bias: Option<&Tensor>, eps: f32) -> Tensor {
        let d = *self.shape().last().expect("layer_norm of a scalar");
        let mut ins = vec![self.compact()];
        match (weight, bias) {
            (Some(w), Some(b)) => {
                assert!(
                    w.shape() == [d] && b.shape() == [d],
                    "layer_norm: weight {:?} / bias {:?} for D = {d}",
                    w.shape(),
                    b.shape()
                );
                ins.push(w.compact());
                ins.push(b.compact());
            }
            (None, None) => {}
            _ => panic!("layer_norm: give both weight and bias or neither"),
        }
        Tensor::pending(self.device(), Op::LayerNorm { eps }, ins, self.shape())
    }

    /// BatchNorm2d over (B, C, H, W). Training: batch statistics (biased variance, as PyTorch uses to
    /// normalise; over every rank's batch in a data-parallel group, as SyncBatchNorm) and returns them for the caller's running-average update; eval: the given running
    /// statistics.
    pub fn batch_norm(
        &self,
        weight: &Tensor,
        bias: &Tensor,
        running: Option<(&Tensor, &Tensor)>,
        eps: f32,
    ) -> (Tensor, Tensor, Tensor) {
        assert_eq!(
            self.rank(),
            4,
            "batch_norm expects (B, C, H, W), got {:?}",
            self.shape()
        );
        let c = self.dim(1);
        let (mean, var) = match running {
            Some((m, v)) => (m.reshape(&[1, c, 1, 1]), v.reshape(&[1, c, 1, 1])),
            // Over the whole data-parallel group's batch where there is one (SyncBN): sums over
            // the ranks, divided by the group's element count.
            None => {
                let count = (self.numel() / c * self.device().collective().size()) as f32;
                let m = self.sum(&[0, 2, 3], true).all_reduce().scale(1.0 / count);
                let d = self.sub(&m);
                let var = d.mul(&d).sum(&[0, 2, 3], true).all_reduce();
                (m, var.scale(1.0 / count))
            }
        };
        let y = self.sub(&mean).mul(&var.add_scalar(eps).rsqrt());
        let y = y
            .mul(&weight.reshape(&[1, c, 1, 1]))
            .add(&bias.reshape(&[1, c, 1, 1]));
        (y, mean.reshape(&[c]), var.reshape(&[c]))
    }
}

/// One invocation per row for short rows, and always on CPU adapters (lavapipe pays for every
/// workgroup and barrier); a 64-wide workgroup per long row on GPUs.
fn row_per_thread(x: &Tensor, d: usize) -> bool {
    d <= 64 || x.device().cpu_shapes()
}

/// Softmax over each last-axis row of `x`, or over its first `prefix` entries (zeros beyond).
pub(crate) fn encode_softmax(
    rec: &mut Recorder,
    x: &Tensor,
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
    if row_per_thread(x, d) {
        return dispatch(
            rec,
            "softmax.wgsl",
            vec![("ROW_PER_THREAD", String::new())],
            p,
            &[&buffer(x)],
            out,
            groups64(rows),
        );
    }
    dispatch(
        rec,
        "softmax.wgsl",
        vec![],
        p,
        &[&buffer(x)],
        out,
        rows as u32,
    )
}

/// Inputs: forward (x[, w, b]); backward (x[, w], g); all compact (see `Tensor::compact`).
/// `dw` (affine backward): g * xhat follows dx in `out`.
pub(crate) fn encode_layer_norm(
    rec: &mut Recorder,
    eps: f32,
    xs: &[Tensor],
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
    let bufs: Vec<wgpu::Buffer> = xs.iter().map(buffer).collect();
    let refs: Vec<&wgpu::Buffer> = bufs.iter().collect();
    if row_per_thread(&xs[0], d) {
        defs.push(("ROW_PER_THREAD", String::new()));
        // Every input through a flat texture where the device reads them faster that way.
        let operands: Vec<(&wgpu::Buffer, usize)> =
            xs.iter().zip(&bufs).map(|(t, b)| (b, t.numel())).collect();
        let textures = match d % 4 {
            0 => flat4_from_start(xs[0].device(), &operands),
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
