//! The kernel cases of `dino-sd bench kernels`: each op on fixed random inputs, timed by `time_case`.

use super::time_case;
use crate::device::Device;
use crate::error::Result;
use crate::tensor::Tensor;

pub struct BenchResult {
    pub op: String,
    pub shape: String,
    /// Median wall time of realize + device sync.
    pub median_ms: f64,
    /// Median GPU time from timestamp queries, where the adapter has them.
    pub gpu_ms: Option<f64>,
    /// The rate in `unit`: GFLOP/s for arithmetic, Melem/s (elements written) for data movement.
    pub gflops: f64,
    pub unit: &'static str,
}

impl BenchResult {
    pub fn json(&self, adapter: &str) -> String {
        format!(
            "{{\"op\":\"{}\",\"shape\":\"{}\",\"median_ms\":{:.3},\"gpu_ms\":{},\"rate\":{:.2},\"unit\":\"{}\",\"adapter\":{:?}}}",
            self.op,
            self.shape,
            self.median_ms,
            self.gpu_ms.map_or("null".to_string(), |g| format!("{g:.3}")),
            self.gflops,
            self.unit,
            adapter
        )
    }
}

/// One timed case of a family: its name and the graph it builds.
type Case<'a> = Box<dyn Fn() -> Result<Tensor> + 'a>;

/// The kernel cases: matmul 1024^3 (and a ViT-S linear shape), fused attention at (36 heads,
/// N = 1151, d = 64) with both kernel shapes, a smaller one and an M-DPT one, the attention
/// backward's forms, layer norm and a 3x3 conv.
pub fn kernels(dev: &Device, quick: bool) -> Result<Vec<BenchResult>> {
    let iters = if quick { 2 } else { 5 };
    let mut out = Vec::new();
    // (M, K, N, A stored transposed, B stored transposed): the operands of a linear layer's
    // forward (x W^T as [M, K] @ [K, N]), input gradient (g W, B stored transposed) and weight
    // gradient (x^T g, A stored transposed), each read in place.
    let mm = |m: usize, k: usize, n: usize, at: bool, bt: bool| -> Result<BenchResult> {
        let a = match at {
            true => Tensor::rand_uniform(dev, &[k, m], -1.0, 1.0, 1),
            false => Tensor::rand_uniform(dev, &[m, k], -1.0, 1.0, 1),
        };
        let b = match bt {
            true => Tensor::rand_uniform(dev, &[n, k], -1.0, 1.0, 2),
            false => Tensor::rand_uniform(dev, &[k, n], -1.0, 1.0, 2),
        };
        crate::tensor::realize_all(&[a.clone(), b.clone()])?;
        let av = if at { a.t() } else { a.clone() };
        let bv = if bt { b.t() } else { b.clone() };
        let (ms, gpu_ms) = time_case(dev, 1, iters, || Ok(av.matmul(&bv)))?;
        let gflops = 2.0 * (m * k * n) as f64 / ms / 1e6;
        let op = match (at, bt) {
            (false, false) => "matmul",
            (false, true) => "matmul A@B^T",
            (true, false) => "matmul A^T@B",
            (true, true) => "matmul A^T@B^T",
        };
        Ok(BenchResult {
            op: op.into(),
            shape: format!("{m}x{k}x{n}"),
            median_ms: ms,
            gpu_ms,
            gflops,
            unit: "GFLOP/s",
        })
    };
    out.push(mm(1024, 1024, 1024, false, false)?);
    out.push(mm(4794, 384, 1536, false, false)?);
    out.push(mm(4794, 1536, 384, false, true)?);
    out.push(mm(384, 4794, 1536, true, false)?);
    // Fused attention with the adapter's kernel shapes and with the other kind's (`Device::
    // cpu_shapes`): workgroup tiles (GPUs) or whole rows per lane (CPU adapters).
    let attn = |h: usize, n: usize, d: usize, other: bool| -> Result<BenchResult> {
        let q = Tensor::rand_normal(dev, &[h, n, d], 0.0, 1.0, 3);
        let k = Tensor::rand_normal(dev, &[h, n, d], 0.0, 1.0, 4);
        let v = Tensor::rand_normal(dev, &[h, n, d], 0.0, 1.0, 5);
        crate::tensor::realize_all(&[q.clone(), k.clone(), v.clone()])?;
        let scale = 1.0 / (d as f32).sqrt();
        let cpu = dev.cpu_shapes();
        dev.set_cpu_shapes(cpu != other);
        let kernels = match crate::ops::attention::tiles(dev, d) {
            true => "tiles",
            false => "CPU kernels",
        };
        let timed = time_case(dev, 1, iters, || Ok(q.attention(&k, &v, scale)));
        dev.set_cpu_shapes(cpu);
        let (ms, gpu_ms) = timed?;
        let flops = 4.0 * (h * n * n * d) as f64;
        Ok(BenchResult {
            op: format!("attention ({kernels})"),
            shape: format!("{h}x{n}x{d}"),
            median_ms: ms,
            gpu_ms,
            gflops: flops / ms / 1e6,
            unit: "GFLOP/s",
        })
    };
    out.push(attn(36, 1151, 64, false)?);
    out.push(attn(36, 1151, 64, true)?);
    out.push(attn(6, 197, 64, false)?);
    // The M-DPT's head width: 1024 channels over 8 heads of 128, 6 views.
    out.push(attn(48, 600, 128, false)?);
    // The backward pass at ViT-S's 6 views x 6 heads of 294x532 (799 tokens), in both forms: the
    // FlashAttention-2 kernels (14 N^2 d FLOPs per head with the forward's log-sum-exp: the scores
    // twice, dP twice, three products; 16 with its own LSE pass) and the composed form (scores, dP
    // and three products on the matmul kernels, 10). GFLOP/s counts 10 N^2 d for all, so the
    // figures compare as times do.
    let (h, n, d) = (36, 799, 64);
    let r = |seed| Tensor::rand_normal(dev, &[h, n, d], 0.0, 1.0, seed);
    let (q, k, v, g) = (r(11), r(12), r(13), r(14));
    let scale = 1.0 / (d as f32).sqrt();
    let o = q.attention(&k, &v, scale);
    crate::tensor::realize_all(&[q.clone(), k.clone(), v.clone(), g.clone(), o.clone()])?;
    // The fused form as a training step runs it: the forward writes its log-sum-exp.
    let (o_lse, lse) = crate::tensor::attention::forward_with_lse(&q, &k, &v, scale);
    crate::tensor::realize_all(&[o_lse.clone(), lse.clone()])?;
    for (form, fused, saved) in [
        ("fused, lse saved", true, Some(&lse)),
        ("fused", true, None),
        ("composed", false, None),
    ] {
        crate::tensor::set_attention_backward(Some(fused));
        let timed = time_case(dev, 1, iters, || {
            let chunk = crate::tensor::attention::BACKWARD_CHUNK_ELEMS;
            let [dq, dk, dv] =
                crate::tensor::attention::backward(&q, &k, &v, &o, &g, scale, chunk, saved);
            Ok(dq.sum_all().add(&dk.sum_all()).add(&dv.sum_all()))
        });
        crate::tensor::set_attention_backward(None);
        let (ms, gpu_ms) = timed?;
        out.push(BenchResult {
            op: format!("attention bwd {form}"),
            shape: format!("{h}x{n}x{d}"),
            median_ms: ms,
            gpu_ms,
            gflops: 10.0 * (h * n * n * d) as f64 / ms / 1e6,
            unit: "GFLOP/s",
        });
    }
    // The head split of ViT-S attention (a permuted copy) and the padding that assembles the fused
    // qkv gradient from one of its parts.
    let qkv = Tensor::rand_normal(dev, &[6, 799, 3, 6, 64], 0.0, 1.0, 9);
    qkv.realize()?;
    let (ms, gpu_ms) = time_case(dev, 1, iters, || {
        Ok(qkv.slice(2, 0, 1).permute(&[0, 2, 3, 1, 4]).contiguous())
    })?;
    let moved = (6 * 799 * 6 * 64) as f64;
    out.push(BenchResult {
        op: "copy (permute)".into(),
        shape: "6x799x6x64".into(),
        median_ms: ms,
        gpu_ms,
        gflops: moved / ms / 1e3,
        unit: "Melem/s",
    });
    let part = Tensor::rand_normal(dev, &[6, 799, 1, 6, 64], 0.0, 1.0, 10);
    part.realize()?;
    let (ms, gpu_ms) = time_case(dev, 1, iters, || {
        Ok(part.pad(&[0, 0, 1, 0, 0], &[0, 0, 1, 0, 0], 0.0))
    })?;
    out.push(BenchResult {
        op: "pad".into(),
        shape: "6x799x1x6x64->x3".into(),
        median_ms: ms,
        gpu_ms,
        gflops: 3.0 * moved / ms / 1e3,
        unit: "Melem/s",
    });
    // The DPT head's 2x bilinear upsampling at 294x532 and its adjoint (the backward pass).
    use crate::ops::resample::{Interp, Resize};
    let small = Tensor::rand_normal(dev, &[6, 32, 147, 266], 0.0, 1.0, 11);
    small.realize()?;
    let up = |t: &Tensor, h, w| {
        t.interpolate(
            Interp::Bilinear {
                align_corners: true,
            },
            Resize::Size(h, w),
        )
    };
    let big_elems = (6 * 32 * 294 * 532) as f64;
    let (ms, gpu_ms) = time_case(dev, 1, iters, || up(&small, 294, 532))?;
    out.push(BenchResult {
        op: "resize bilinear x2".into(),
        shape: "6x32x147x266->294x532".into(),
        median_ms: ms,
        gpu_ms,
        gflops: big_elems / ms / 1e3,
        unit: "Melem/s",
    });
    let small_g = small.requires_grad();
    let big_g = Tensor::rand_normal(dev, &[6, 32, 294, 532], 0.0, 1.0, 12);
    big_g.realize()?;
    // backward_from realizes as it goes, so the clock spans the whole call.
    let mut times = Vec::new();
    for i in 0..=iters {
        let y = up(&small_g, 294, 532)?;
        dev.sync()?;
        let start = std::time::Instant::now();
        y.backward_from(big_g.clone())?;
        dev.sync()?;
        if i > 0 {
            times.push(start.elapsed().as_secs_f64() * 1e3);
        }
        small_g.set_grad(None);
    }
    let (ms, gpu_ms) = (super::median(times), None);
    out.push(BenchResult {
        op: "resize bilinear x2 backward".into(),
        shape: "6x32x294x532->147x266".into(),
        median_ms: ms,
        gpu_ms,
        gflops: big_elems / ms / 1e3,
        unit: "Melem/s",
    });
    // A convolution's bias gradient: the output gradient summed over (B, H, W).
    let (ms, gpu_ms) = time_case(dev, 1, iters, || Ok(big_g.sum(&[0, 2, 3], false)))?;
    out.push(BenchResult {
        op: "sum over (B, H, W)".into(),
        shape: "6x32x294x532->32".into(),
        median_ms: ms,
        gpu_ms,
        gflops: big_elems / ms / 1e3,
        unit: "Melem/s",
    });
    let x = Tensor::rand_normal(dev, &[4794, 384], 0.0, 1.0, 6);
    x.realize()?;
    let (ms, gpu_ms) = time_case(dev, 1, iters, || Ok(x.layer_norm(None, None, 1e-6)))?;
    let gflops = 8.0 * 4794.0 * 384.0 / ms / 1e6;
    out.push(BenchResult {
        op: "layer_norm".into(),
        shape: "4794x384".into(),
        median_ms: ms,
        gpu_ms,
        gflops,
        unit: "GFLOP/s",
    });
    // 3x3 convolutions with padding 1: 64 -> 64 on one image at 76x134 (the earlier tables' case)
    // and 84x152 (the vits14 decoder's x4 level at 294x532), and on the 6 views at the x0.25 level
    // (21x38, rows not a multiple of 4), and the reassemble's stride-2 384 -> 384 there.
    for (b, c, h, w, s) in [
        (1, 64, 76, 134, 1),
        (1, 64, 84, 152, 1),
        (6, 64, 21, 38, 1),
        (6, 384, 21, 38, 2),
    ] {
        let img = Tensor::rand_normal(dev, &[b, c, h, w], 0.0, 1.0, 7);
        let wt = Tensor::rand_normal(dev, &[c, c, 3, 3], 0.0, 0.1, 8);
        crate::tensor::realize_all(&[img.clone(), wt.clone()])?;
        let geom = crate::ops::ConvGeom::conv((h, w), (3, 3), (s, s), (1, 1));
        let shape = format!("{b}x{c}x{h}x{w}->{c}/{s}");
        let gflop = 2.0 * (b * c * c * 9 * geom.out_h * geom.out_w) as f64 / 1e9;
        let gy = Tensor::rand_normal(dev, &[b, c, geom.out_h, geom.out_w], 0.0, 1.0, 9);
        crate::tensor::realize_all(std::slice::from_ref(&gy))?;
        // The convolution, its input gradient (a transposed convolution) and its weight gradient.
        let cases: [(&str, Case); 3] = [
            (
                "conv2d_3x3",
                Box::new(|| Ok(img.conv2d(&wt, None, (s, s), (1, 1)))),
            ),
            (
                "conv2d_3x3 dx",
                Box::new(|| Ok(gy.conv_transpose2d_geom(&wt, None, geom))),
            ),
            (
                "conv2d_3x3 dw",
                Box::new(|| Ok(Tensor::conv_grad_weight(&img, &gy, geom))),
            ),
        ];
        for (op, f) in cases {
            let (ms, gpu_ms) = time_case(dev, 1, iters, f)?;
            out.push(BenchResult {
                op: op.into(),
                shape: shape.clone(),
                median_ms: ms,
                gpu_ms,
                gflops: gflop / ms * 1e3,
                unit: "GFLOP/s",
            });
        }
    }
    Ok(out)
}
