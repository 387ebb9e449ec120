//! `dino-sd selfcheck --all`: what a user runs on a new GPU. Every kernel variant against plain CPU
//! loops (matmul: scalar, VEC, VEC with a strided A and K tails, TRANS_B with and without vec4 K;
//! conv2d, conv_transpose2d and the split-K weight gradient; the stores; AdamW and the non-finite
//! check at six tensors per dispatch and at one), and every backward rule
//! against central finite differences of the forward kernels; then all of it again with the other
//! kernel shapes (GPU or CPU adapters'), and on the same adapter with subgroups turned off (the
//! subgroup-free paths).

use super::{lcg, max_err, CheckLine};
use crate::device::Device;
use crate::error::Result;
use crate::nn::optim::{AdamW, AdamWConfig};
use crate::ops::resample::{Interp, Resize};
use crate::ops::{BinaryOp, UnaryOp};
use crate::tensor::{no_grad, Tensor};

/// Finite-difference step and tolerance on |analytic - numeric| / (1 + |numeric|) (f32 forward).
const FD_EPS: f32 = 1e-2;
const FD_TOL: f32 = 1e-2;

/// Every check on `dev`, then with the other kernel shapes (`Device::cpu_shapes`: a GPU also
/// runs the CPU adapters' kernels, a CPU adapter the GPUs'), then on the same adapter with
/// subgroups off (when it has them).
pub fn run_all(dev: &Device) -> Result<Vec<CheckLine>> {
    let mut out = super::run(dev)?;
    out.extend(variants(dev, "")?);
    out.extend(gradients(dev, "")?);
    let cpu = dev.cpu_shapes();
    let tag = if cpu {
        " (GPU shapes)"
    } else {
        " (CPU shapes)"
    };
    dev.set_cpu_shapes(!cpu);
    let other = variants(dev, tag).and_then(|v| Ok((v, gradients(dev, tag)?)));
    dev.set_cpu_shapes(cpu);
    let (v, g) = other?;
    out.extend(v);
    out.extend(g);
    if dev.caps().subgroups {
        let plain = Device::with_options(Some(&dev.info().name), true)?;
        out.extend(variants(&plain, " (no subgroups)")?);
        out.extend(gradients(&plain, " (no subgroups)")?);
    }
    Ok(out)
}

fn up(dev: &Device, v: &[f32], shape: &[usize]) -> Result<Tensor> {
    Tensor::from_slice(dev, v, shape)
}

/// C[z] = A[z] @ B[z] by loops; `a(z, i, l)` and `b(z, l, j)` read the operands.
fn mm_ref(
    (batch, m, k, n): (usize, usize, usize, usize),
    a: impl Fn(usize, usize, usize) -> f32,
    b: impl Fn(usize, usize, usize) -> f32,
) -> Vec<f64> {
    let mut c = vec![0.0; batch * m * n];
    for z in 0..batch {
        for i in 0..m {
            for j in 0..n {
                c[(z * m + i) * n + j] =
                    (0..k).map(|l| a(z, i, l) as f64 * b(z, l, j) as f64).sum();
            }
        }
    }
    c
}

/// Kernel variants against loops.
fn variants(dev: &Device, tag: &str) -> Result<Vec<CheckLine>> {
    let mut out = Vec::new();
    // Attention over several tiles of 64 keys at the M-DPT's head dim (the GPUs' tile kernels hold
    // 16 queries per workgroup there).
    let mut attention = super::check_attention(dev, (70, 150, 128))?;
    attention.name.push_str(tag);
    out.push(attention);
    // (batch, M, K, N): N % 4 != 0 takes the scalar kernel; N % 4 == 0 VEC (K % 4 == 0) or VEC with
    // a K tail; A stored transposed takes VEC with a strided A; B stored transposed TRANS_B, or VEC
    // with BT where N and K are multiples of 4.
    for (i, &(batch, m, k, n)) in [
        (1, 37, 29, 45),
        (2, 33, 64, 36),
        (1, 33, 30, 20),
        (1, 9, 799, 8),
        (1, 70, 96, 520),
        (2, 300, 64, 64),
    ]
    .iter()
    .enumerate()
    {
        let seed = 10 + 4 * i as u64;
        let (a, b) = (lcg(seed, batch * m * k), lcg(seed + 1, batch * k * n));
        let dims = (batch, m, k, n);
        let ra = |z: usize, r: usize, l: usize| a[(z * m + r) * k + l];
        let rb = |z: usize, l: usize, j: usize| b[(z * k + l) * n + j];
        let want = mm_ref(dims, ra, rb);
        let got = up(dev, &a, &[batch, m, k])?
            .matmul(&up(dev, &b, &[batch, k, n])?)
            .to_vec()?;
        out.push(line(
            format!("matmul {batch}x{m}x{k}x{n}{tag}"),
            &got,
            &want,
            1e-4,
        ));
        // A stored [batch, K, M], read transposed in place.
        let at: Vec<f32> = (0..batch * k * m)
            .map(|e| ra(e / (k * m), e % m, (e / m) % k))
            .collect();
        let got = up(dev, &at, &[batch, k, m])?
            .t()
            .matmul(&up(dev, &b, &[batch, k, n])?)
            .to_vec()?;
        out.push(line(
            format!("matmul A^T {batch}x{m}x{k}x{n}{tag}"),
            &got,
            &want,
            1e-4,
        ));
        // B stored [batch, N, K] (TRANS_B), with a bias.
        let bt: Vec<f32> = (0..batch * n * k)
            .map(|e| rb(e / (n * k), e % k, (e / k) % n))
            .collect();
        let bias = lcg(seed + 2, n);
        let got = up(dev, &a, &[batch, m, k])?
            .matmul_bias(&up(dev, &bt, &[batch, n, k])?.t(), &up(dev, &bias, &[n])?)
            .to_vec()?;
        let wb: Vec<f64> = want
            .iter()
            .enumerate()
            .map(|(e, w)| w + bias[e % n] as f64)
            .collect();
        out.push(line(
            format!("matmul B^T + bias {batch}x{m}x{k}x{n}{tag}"),
            &got,
            &wb,
            1e-4,
        ));
    }
    for (i, &(c, o, hw, kk, s, p)) in [
        (3, 5, (9, 11), 3, 1, 1),
        (4, 6, (10, 7), 3, 2, 1),
        (3, 8, (28, 42), 14, 14, 0),
        (3, 20, (6, 10), 3, 1, 1),
        (34, 37, (7, 9), 3, 1, 1),
        // The 3-wide kernel (conv_rows.wgsl): rows of a multiple of 4 read as vec4s, forward and
        // flipped input gradient in 16-channel blocks; stride 2 in 32-channel blocks.
        (16, 20, (6, 12), 3, 1, 1),
        (5, 33, (9, 13), 3, 2, 1),
    ]
    .iter()
    .enumerate()
    {
        out.extend(conv_lines(
            dev,
            50 + 5 * i as u64,
            (2, c, hw.0, hw.1),
            (o, kk),
            s,
            p,
            tag,
        )?);
    }
    // Stores: fill, in-place accumulation (two backward passes into one leaf), f16 round trip.
    let x = up(dev, &lcg(90, 5000), &[5000])?.requires_grad();
    for _ in 0..2 {
        x.scale(3.0).sum_all().backward()?;
    }
    let got = x.grad().expect("leaf gradient").to_vec()?;
    out.push(line(
        format!("fill + accumulate{tag}"),
        &got,
        &vec![6.0; 5000],
        0.0,
    ));
    let v = lcg(91, 5001);
    let got = {
        let t = up(dev, &v, &[5001])?.requires_grad();
        let _h = crate::tensor::save_f16();
        let y = t.scale(1.0).exp(); // exp saves its input (an activation) at half size
        y.sum_all().backward()?;
        t.grad().expect("leaf gradient").to_vec()?
    };
    let want: Vec<f64> = v.iter().map(|&e| (e as f64).exp()).collect();
    out.push(line(
        format!("f16 saved activation{tag}"),
        &got,
        &want,
        5e-3,
    ));
    out.extend(optimizer_lines(dev, tag)?);
    Ok(out)
}

/// The optimizer's kernels at every width the adapter takes (six tensors per dispatch, and one):
/// one AdamW step over eight parameters of uneven sizes in two groups against an f64 loop, and
/// the non-finite check on eight tensors with and without one NaN in the seventh.
fn optimizer_lines(dev: &Device, tag: &str) -> Result<Vec<CheckLine>> {
    let mut out = Vec::new();
    let sizes = [3usize, 200, 1, 64, 17, 5, 1000, 9];
    let lrs = [1e-2f32, 3e-3];
    let default = dev.optimizer_slots();
    let widths = if default > 1 {
        vec![default, 1]
    } else {
        vec![1]
    };
    for width in widths {
        dev.set_optimizer_slots(width);
        let per = match width {
            1 => "one tensor".to_string(),
            n => format!("{n} tensors"),
        };
        let init: Vec<Vec<f32>> = (0..sizes.len())
            .map(|i| lcg(120 + i as u64, sizes[i]))
            .collect();
        let grads: Vec<Vec<f32>> = (0..sizes.len())
            .map(|i| lcg(140 + i as u64, sizes[i]))
            .collect();
        let params = init
            .iter()
            .map(|v| up(dev, v, &[v.len()]))
            .collect::<Result<Vec<_>>>()?;
        let cfg = AdamWConfig::default();
        let named = params
            .iter()
            .enumerate()
            .map(|(i, p)| (i % 2, format!("p{i}"), p.clone()))
            .collect();
        let mut opt = AdamW::new(named, lrs.to_vec(), cfg)?;
        for (p, g) in params.iter().zip(&grads) {
            p.set_grad(Some(up(dev, g, &[g.len()])?));
        }
        opt.step(&lrs)?;
        // One step from zero moments: m = (1 - b1) g, v = (1 - b2) g^2, bias corrections 1 - b.
        let (b1, b2) = (cfg.betas.0 as f64, cfg.betas.1 as f64);
        let (mut got, mut want) = (Vec::new(), Vec::new());
        for (i, p) in params.iter().enumerate() {
            got.extend(p.to_vec()?);
            let lr = lrs[i % 2] as f64;
            want.extend(init[i].iter().zip(&grads[i]).map(|(&w, &g)| {
                let (g, w) = (g as f64, w as f64);
                let (m, v) = ((1.0 - b1) * g, (1.0 - b2) * g * g);
                w * (1.0 - lr * cfg.weight_decay as f64)
                    - lr / (1.0 - b1) * m / ((v / (1.0 - b2)).sqrt() + cfg.eps as f64)
            }));
        }
        out.push(line(
            format!("AdamW, {per} per dispatch{tag}"),
            &got,
            &want,
            1e-5,
        ));
        let tensors = |bad: bool| -> Result<Vec<Tensor>> {
            (0..sizes.len())
                .map(|i| {
                    let mut v = lcg(160 + i as u64, sizes[i]);
                    if bad && i == 6 {
                        v[sizes[i] / 2] = f32::NAN;
                    }
                    up(dev, &v, &[sizes[i]])
                })
                .collect()
        };
        let right = crate::tensor::all_finite(&tensors(false)?)?
            && !crate::tensor::all_finite(&tensors(true)?)?;
        out.push(line(
            format!("non-finite check, {per} per dispatch{tag}"),
            &[if right { 0.0 } else { 1.0 }],
            &[0.0],
            0.0,
        ));
    }
    dev.set_optimizer_slots(default);
    Ok(out)
}

fn line(name: String, got: &[f32], want: &[f64], tol: f32) -> CheckLine {
    CheckLine {
        name,
        max_err: max_err(got, want),
        tol,
    }
}

/// conv2d (with bias), its input and weight gradients and conv_transpose2d against loops.
fn conv_lines(
    dev: &Device,
    seed: u64,
    (b, c, h, w): (usize, usize, usize, usize),
    (o, k): (usize, usize),
    s: usize,
    p: usize,
    tag: &str,
) -> Result<Vec<CheckLine>> {
    let (x, wt, bias) = (
        lcg(seed, b * c * h * w),
        lcg(seed + 1, o * c * k * k),
        lcg(seed + 2, o),
    );
    let (oh, ow) = ((h + 2 * p - k) / s + 1, (w + 2 * p - k) / s + 1);
    let r = lcg(seed + 3, b * o * oh * ow);
    let mut y = vec![0.0; b * o * oh * ow];
    let (mut dx, mut dw) = (vec![0.0; x.len()], vec![0.0; wt.len()]);
    for (bz, oo, oy, ox) in itertools4(b, o, oh, ow) {
        let yi = ((bz * o + oo) * oh + oy) * ow + ox;
        y[yi] += bias[oo] as f64;
        for (cc, ky, kx) in itertools3(c, k, k) {
            let iy = (oy * s + ky) as isize - p as isize;
            let ix = (ox * s + kx) as isize - p as isize;
            if iy < 0 || ix < 0 || iy as usize >= h || ix as usize >= w {
                continue;
            }
            let xi = ((bz * c + cc) * h + iy as usize) * w + ix as usize;
            let wi = ((oo * c + cc) * k + ky) * k + kx;
            y[yi] += x[xi] as f64 * wt[wi] as f64;
            dx[xi] += r[yi] as f64 * wt[wi] as f64;
            dw[wi] += r[yi] as f64 * x[xi] as f64;
        }
    }
    let name = format!("conv2d {b}x{c}x{h}x{w} k{k} s{s} p{p}{tag}");
    let xt = up(dev, &x, &[b, c, h, w])?.requires_grad();
    let wtt = up(dev, &wt, &[o, c, k, k])?.requires_grad();
    let yt = xt.conv2d(&wtt, Some(&up(dev, &bias, &[o])?), (s, s), (p, p));
    let mut out = vec![line(name.clone(), &yt.to_vec()?, &y, 1e-4)];
    yt.mul(&up(dev, &r, &[b, o, oh, ow])?)
        .sum_all()
        .backward()?;
    out.push(line(
        format!("{name} dx"),
        &xt.grad().expect("dx").to_vec()?,
        &dx,
        1e-4,
    ));
    out.push(line(
        format!("{name} dw"),
        &wtt.grad().expect("dw").to_vec()?,
        &dw,
        1e-3,
    ));
    // conv_transpose2d is the adjoint: conv_transpose2d(r, w) = dx (here p = 0 keeps the sizes).
    if (h + 2 * p - k) % s == 0 {
        let ct = up(dev, &r, &[b, o, oh, ow])?.conv_transpose2d(
            &up(dev, &wt, &[o, c, k, k])?,
            None,
            (s, s),
            (p, p),
        );
        out.push(line(
            format!("conv_transpose2d {name}"),
            &ct.to_vec()?,
            &dx,
            1e-4,
        ));
    }
    Ok(out)
}

fn itertools4(
    a: usize,
    b: usize,
    c: usize,
    d: usize,
) -> impl Iterator<Item = (usize, usize, usize, usize)> {
    (0..a * b * c * d).map(move |i| (i / (b * c * d), (i / (c * d)) % b, (i / d) % c, i % d))
}

fn itertools3(a: usize, b: usize, c: usize) -> impl Iterator<Item = (usize, usize, usize)> {
    (0..a * b * c).map(move |i| (i / (b * c), (i / c) % b, i % c))
}

/// One backward rule's check: inputs (shape, lo, hi) and the function of them.
type Case = (
    String,
    Vec<(Vec<usize>, f32, f32)>,
    Box<dyn Fn(&[Tensor]) -> Tensor>,
);

fn cases() -> Vec<Case> {
    let mut v: Vec<Case> = Vec::new();
    let mut add =
        |name: &str, ins: &[(&[usize], f32, f32)], f: Box<dyn Fn(&[Tensor]) -> Tensor>| {
            v.push((
                name.into(),
                ins.iter().map(|(s, a, b)| (s.to_vec(), *a, *b)).collect(),
                f,
            ));
        };
    for u in UnaryOp::ALL {
        let pos = matches!(u, UnaryOp::Log | UnaryOp::Sqrt | UnaryOp::Rsqrt);
        let range = if pos { (0.5, 2.0) } else { (-1.5, 1.5) };
        add(
            u.name(),
            &[(&[3, 5], range.0, range.1)],
            Box::new(move |t| t[0].unary(u)),
        );
    }
    for op in BinaryOp::ALL.into_iter().filter(|b| !b.is_comparison()) {
        add(
            op.name(),
            &[(&[2, 3, 4], 0.5, 2.0), (&[3, 1], 0.6, 1.9)],
            Box::new(move |t| t[0].binary(op, &t[1])),
        );
    }
    add(
        "where",
        &[(&[4, 5], -1.0, 1.0), (&[4, 5], -1.0, 1.0)],
        Box::new(|t| Tensor::where_(&t[0].gt(&t[1]), &t[0].scale(2.0), &t[1].mul(&t[1]))),
    );
    add(
        "sum, max",
        &[(&[3, 4, 5], -1.0, 1.0)],
        Box::new(|t| t[0].sum(&[1], false).add(&t[0].max(&[1], false))),
    );
    add(
        "softmax",
        &[(&[3, 7], -2.0, 2.0)],
        Box::new(|t| t[0].softmax()),
    );
    add(
        "layer_norm",
        &[(&[4, 6], -1.0, 1.0), (&[6], 0.5, 1.5), (&[6], -0.5, 0.5)],
        Box::new(|t| t[0].layer_norm(Some(&t[1]), Some(&t[2]), 1e-5)),
    );
    add(
        "matmul",
        &[(&[2, 5, 6], -1.0, 1.0), (&[6, 7], -1.0, 1.0)],
        Box::new(|t| t[0].matmul(&t[1])),
    );
    add(
        "linear",
        &[
            (&[2, 5, 6], -1.0, 1.0),
            (&[8, 6], -1.0, 1.0),
            (&[8], -1.0, 1.0),
        ],
        Box::new(|t| t[0].linear(&t[1], Some(&t[2]))),
    );
    add(
        "conv2d s2 p1",
        &[
            (&[2, 3, 7, 6], -1.0, 1.0),
            (&[4, 3, 3, 3], -1.0, 1.0),
            (&[4], -1.0, 1.0),
        ],
        Box::new(|t| t[0].conv2d(&t[1], Some(&t[2]), (2, 2), (1, 1))),
    );
    add(
        "conv_transpose2d s2",
        &[
            (&[1, 3, 3, 4], -1.0, 1.0),
            (&[3, 2, 2, 2], -1.0, 1.0),
            (&[2], -1.0, 1.0),
        ],
        Box::new(|t| t[0].conv_transpose2d(&t[1], Some(&t[2]), (2, 2), (0, 0))),
    );
    // Both backward forms of the fused forward: the choice is made for this thread when the graph
    // is built and holds for the backward pass that follows (`gradients` resets it after each case).
    // The second shape spans two tiles of 64 on each side (the GPUs' tile kernels).
    for (name, fused, (nq, nk)) in [
        ("attention, fused backward", true, (19, 21)),
        ("attention, composed backward", false, (19, 21)),
        ("attention 70x130, fused backward", true, (70, 130)),
    ] {
        add(
            name,
            &[
                (&[2, nq, 8], -1.0, 1.0),
                (&[2, nk, 8], -1.0, 1.0),
                (&[2, nk, 8], -1.0, 1.0),
            ],
            Box::new(move |t| {
                crate::tensor::set_attention_backward(Some(fused));
                t[0].attention(&t[1], &t[2], 0.4)
            }),
        );
    }
    add(
        "interpolate bilinear",
        &[(&[1, 2, 3, 4], -1.0, 1.0)],
        Box::new(|t| {
            t[0].interpolate(
                Interp::Bilinear {
                    align_corners: true,
                },
                Resize::Size(5, 7),
            )
            .expect("interpolate")
        }),
    );
    add(
        "concat, slice, pad, permute, flip",
        &[(&[2, 3], -1.0, 1.0), (&[2, 4], -1.0, 1.0)],
        Box::new(|t| {
            Tensor::concat(&[t[0].clone(), t[1].clone()], 1)
                .slice(1, 1, 6)
                .pad(&[1, 0], &[0, 2], 0.0)
                .permute(&[1, 0])
                .flip(0)
                .sin()
        }),
    );
    add(
        "checkpoint",
        &[(&[3, 4], -1.0, 1.0), (&[4, 4], -1.0, 1.0)],
        Box::new(|t| {
            let w = t[1].clone();
            t[0].checkpoint(std::sync::Arc::new(move |x: &Tensor| {
                x.matmul(&w).gelu().matmul(&w)
            }))
        }),
    );
    v
}

/// Central differences of sum(f(x) * r) at sampled coordinates against the backward pass.
fn gradients(dev: &Device, tag: &str) -> Result<Vec<CheckLine>> {
    let mut out = Vec::new();
    for (ci, (name, ins, f)) in cases().into_iter().enumerate() {
        let host: Vec<Vec<f32>> = ins
            .iter()
            .enumerate()
            .map(|(k, (s, lo, hi))| {
                let n = s.iter().product();
                lcg(1000 + 10 * ci as u64 + k as u64, n)
                    .into_iter()
                    .map(|u| {
                        let v = lo + (hi - lo) * (u + 1.0) / 2.0;
                        if *lo < 0.0 && v.abs() < 0.2 {
                            v.signum() * 0.2 + v
                        } else {
                            v
                        }
                    })
                    .collect()
            })
            .collect();
        let leaves: Vec<Tensor> = host
            .iter()
            .zip(&ins)
            .map(|(h, (s, _, _))| up(dev, h, s).map(|t| t.requires_grad()))
            .collect::<Result<_>>()?;
        let y = f(&leaves);
        let r = lcg(7, y.numel());
        let rt = up(dev, &r, y.shape())?;
        y.mul(&rt).sum_all().backward()?;
        crate::tensor::set_attention_backward(None);
        let eval = |xs: &[Vec<f32>]| -> Result<f64> {
            let _g = no_grad();
            let ts: Vec<Tensor> = xs
                .iter()
                .zip(&ins)
                .map(|(h, (s, _, _))| up(dev, h, s))
                .collect::<Result<_>>()?;
            let y = f(&ts).to_vec()?;
            Ok(y.iter().zip(&r).map(|(a, b)| *a as f64 * *b as f64).sum())
        };
        let mut worst = 0f32;
        for (k, leaf) in leaves.iter().enumerate() {
            let Some(g) = leaf.grad() else {
                worst = f32::INFINITY; // no gradient reached this input
                continue;
            };
            let g = g.to_vec()?;
            let n = host[k].len();
            for sidx in 0..n.min(6) {
                let i = (sidx * 7919 + 13) % n;
                let mut plus = host.clone();
                plus[k][i] += FD_EPS;
                let mut minus = host.clone();
                minus[k][i] -= FD_EPS;
                let num = (eval(&plus)? - eval(&minus)?) / (2.0 * FD_EPS as f64);
                let err = ((num - g[i] as f64).abs() / (1.0 + num.abs())) as f32;
                worst = worst.max(if err.is_nan() { f32::INFINITY } else { err });
            }
        }
        out.push(CheckLine {
            name: format!("grad {name}{tag}"),
            max_err: worst,
            tol: FD_TOL,
        });
    }
    Ok(out)
}
