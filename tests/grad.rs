//! Finite-difference checks of every backward rule (central differences on the f32 forward pass),
//! plus closed forms where they are short.

mod common;
use common::*;
use dino_sd::ops::{BinaryOp, UnaryOp};
use dino_sd::{Interp, Resize, Tensor};

const EPS: f64 = 1e-2;
const TOL: f64 = 1e-2;

fn h(seed: u64, shape: &[usize], lo: f32, hi: f32) -> Host {
    Host::new(&rand_range(seed, shape.iter().product(), lo, hi), shape)
}

/// Values in [lo, hi) with magnitude at least 0.2, so kinks (relu, abs, clamp) are far from eps.
fn h_away(seed: u64, shape: &[usize]) -> Host {
    h(seed, shape, -1.5, 1.5).map(|v| {
        if v.abs() < 0.2 {
            v.signum() * 0.2 + v
        } else {
            v
        }
    })
}

#[test]
fn unary_rules() {
    let Some(dev) = dev() else { return };
    for (k, u) in UnaryOp::ALL.into_iter().enumerate() {
        let x = if matches!(u, UnaryOp::Log | UnaryOp::Sqrt | UnaryOp::Rsqrt) {
            h(k as u64, &[3, 5], 0.5, 2.0)
        } else {
            h_away(k as u64, &[3, 5])
        };
        grad_check(u.name(), dev, &[x], &|t| t[0].unary(u), EPS, TOL);
    }
}

#[test]
fn binary_rules_with_broadcasting() {
    let Some(dev) = dev() else { return };
    for op in [
        BinaryOp::Add,
        BinaryOp::Sub,
        BinaryOp::Mul,
        BinaryOp::Div,
        BinaryOp::Pow,
        BinaryOp::Maximum,
        BinaryOp::Minimum,
    ] {
        let a = h(1, &[2, 3, 4], 0.5, 2.0);
        let b = if op == BinaryOp::Pow {
            h(2, &[3, 1], -1.5, 1.5)
        } else {
            h(2, &[3, 1], 0.6, 1.9).map(|v| v + 0.013)
        };
        grad_check(
            op.name(),
            dev,
            &[a, b],
            &|t| t[0].binary(op, &t[1]),
            EPS,
            TOL,
        );
    }
}

#[test]
fn comparisons_and_where() {
    let Some(dev) = dev() else { return };
    let a = h_away(3, &[4, 5]);
    let b = h_away(4, &[4, 5]);
    // where(a > b, a * 2, b^2): gradient flows through the selected branch only.
    grad_check(
        "where",
        dev,
        &[a, b],
        &|t| Tensor::where_(&t[0].gt(&t[1]), &t[0].scale(2.0), &t[1].mul(&t[1])),
        EPS,
        TOL,
    );
}

#[test]
fn reduction_rules() {
    let Some(dev) = dev() else { return };
    let x = h(5, &[3, 4, 5], -1.0, 1.0);
    grad_check(
        "sum axes",
        dev,
        &[x.clone()],
        &|t| t[0].sum(&[0, 2], false),
        EPS,
        TOL,
    );
    grad_check(
        "mean",
        dev,
        &[x.clone()],
        &|t| t[0].mean(&[1], true),
        EPS,
        TOL,
    );
    grad_check(
        "max",
        dev,
        &[x.clone()],
        &|t| t[0].max(&[2], false),
        1e-3,
        TOL,
    );
    grad_check("sum_all", dev, &[x.clone()], &|t| t[0].sum_all(), EPS, TOL);
    grad_check("softmax", dev, &[x.clone()], &|t| t[0].softmax(), EPS, TOL);
    grad_check(
        "max over long rows",
        dev,
        &[h(6, &[2, 300], -1.0, 1.0)],
        &|t| t[0].max(&[1], false),
        1e-4,
        TOL,
    );
}

#[test]
fn max_splits_ties_evenly() {
    let Some(dev) = dev() else { return };
    let x = Tensor::from_slice(dev, &[1.0, 3.0, 3.0, 0.0], &[4])
        .unwrap()
        .requires_grad();
    x.max_all().backward().unwrap();
    assert_eq!(x.grad().unwrap().to_vec().unwrap(), [0.0, 0.5, 0.5, 0.0]);
}

#[test]
fn norm_rules() {
    let Some(dev) = dev() else { return };
    // Rows of 19, and of 64 (a multiple of 4: the texture path on CPU adapters).
    for (d, seed) in [(19, 7), (64, 13)] {
        let x = h(seed, &[3, d], -2.0, 2.0);
        let w = h(seed + 1, &[d], 0.5, 1.5);
        let b = h(seed + 2, &[d], -0.5, 0.5);
        grad_check(
            &format!("layer_norm affine, d = {d}"),
            dev,
            &[x.clone(), w, b],
            &|t| t[0].layer_norm(Some(&t[1]), Some(&t[2]), 1e-5),
            EPS,
            TOL,
        );
        grad_check(
            &format!("layer_norm, d = {d}"),
            dev,
            &[x],
            &|t| t[0].layer_norm(None, None, 1e-5),
            EPS,
            TOL,
        );
    }
    let img = h(10, &[2, 3, 4, 5], -1.0, 1.0);
    let (g, bb) = (h(11, &[3], 0.5, 1.5), h(12, &[3], -0.5, 0.5));
    grad_check(
        "batch_norm",
        dev,
        &[img, g, bb],
        &|t| t[0].batch_norm(&t[1], &t[2], None, 1e-5).0,
        EPS,
        TOL,
    );
}

#[test]
fn matmul_rules() {
    let Some(dev) = dev() else { return };
    let a = h(13, &[2, 5, 8], -1.0, 1.0);
    let b = h(14, &[8, 7], -1.0, 1.0);
    let bias = h(15, &[7], -1.0, 1.0);
    grad_check(
        "matmul broadcast",
        dev,
        &[a.clone(), b.clone()],
        &|t| t[0].matmul(&t[1]),
        EPS,
        TOL,
    );
    grad_check(
        "matmul bias",
        dev,
        &[a.clone(), b, bias],
        &|t| t[0].matmul_bias(&t[1], &t[2]),
        EPS,
        TOL,
    );
    let w = h(16, &[4, 8], -1.0, 1.0);
    grad_check(
        "linear (transposed weight)",
        dev,
        &[a.clone(), w.clone()],
        &|t| t[0].linear(&t[1], None),
        EPS,
        TOL,
    );
    let r = h(19, &[2, 5, 4], -1.0, 1.0);
    let wb = h(20, &[4], -1.0, 1.0);
    grad_check(
        "matmul with a fused residual",
        dev,
        &[a.clone(), w.clone(), wb.clone(), r.clone()],
        &|t| t[0].matmul_residual(&t[1].t(), Some(&t[2]), &t[3]),
        EPS,
        TOL,
    );
    // residual + linear(a) * scale with the scale folded into the weight and bias.
    let scale = h(21, &[4], 0.5, 1.5);
    grad_check(
        "linear with a folded LayerScale and residual",
        dev,
        &[a.clone(), w.clone(), wb, scale, r],
        &|t| {
            let lin = dino_sd::nn::Linear {
                weight: t[1].clone(),
                bias: Some(t[2].clone()),
            };
            lin.forward_scaled_residual(&t[0], &t[3], &t[4])
        },
        EPS,
        TOL,
    );
    // Where a gradient flows, matmul_gelu is the product then a GELU node.
    grad_check(
        "matmul then GELU",
        dev,
        &[a.clone(), w.clone()],
        &|t| t[0].matmul_gelu(&t[1].t(), None),
        EPS,
        TOL,
    );
    let c = h(17, &[3, 4, 4], -1.0, 1.0);
    let d = h(18, &[3, 4, 8], -1.0, 1.0);
    grad_check(
        "batched matmul, vec4 path",
        dev,
        &[c, d],
        &|t| t[0].matmul(&t[1]),
        EPS,
        TOL,
    );
}

#[test]
fn conv_rules() {
    let Some(dev) = dev() else { return };
    let x = h(19, &[2, 3, 6, 7], -1.0, 1.0);
    let w = h(20, &[4, 3, 3, 3], -0.5, 0.5);
    let b = h(21, &[4], -0.5, 0.5);
    grad_check(
        "conv2d s2 p1",
        dev,
        &[x.clone(), w.clone(), b.clone()],
        &|t| t[0].conv2d(&t[1], Some(&t[2]), (2, 2), (1, 1)),
        EPS,
        TOL,
    );
    let w = h(25, &[4, 3, 3, 3], -0.5, 0.5);
    let b = h(26, &[4], -0.5, 0.5);
    let r = h(27, &[2, 4, 6, 7], -1.0, 1.0);
    grad_check(
        "conv2d with a fused residual",
        dev,
        &[x.clone(), w, b, r],
        &|t| t[0].conv2d_residual(&t[1], Some(&t[2]), (1, 1), (1, 1), &t[3]),
        EPS,
        TOL,
    );
    let wt = h(22, &[3, 2, 4, 4], -0.5, 0.5);
    grad_check(
        "conv_transpose2d x4",
        dev,
        &[x.clone(), wt],
        &|t| t[0].conv_transpose2d(&t[1], None, (4, 4), (0, 0)),
        EPS,
        TOL,
    );
    let wt = h(23, &[3, 2, 3, 3], -0.5, 0.5);
    let bt = h(24, &[2], -0.5, 0.5);
    grad_check(
        "conv_transpose2d s2 p1",
        dev,
        &[x, wt, bt],
        &|t| t[0].conv_transpose2d(&t[1], Some(&t[2]), (2, 2), (1, 1)),
        EPS,
        TOL,
    );
}

#[test]
fn interpolation_rules() {
    let Some(dev) = dev() else { return };
    let x = h(25, &[1, 2, 5, 6], -1.0, 1.0);
    for mode in [
        Interp::Nearest,
        Interp::Bilinear {
            align_corners: true,
        },
        Interp::Bilinear {
            align_corners: false,
        },
        Interp::Bicubic {
            align_corners: false,
        },
    ] {
        grad_check(
            &format!("{mode:?} up"),
            dev,
            &[x.clone()],
            &|t| t[0].interpolate(mode, Resize::Size(9, 13)).unwrap(),
            EPS,
            TOL,
        );
        grad_check(
            &format!("{mode:?} down"),
            dev,
            &[x.clone()],
            &|t| t[0].interpolate(mode, Resize::Scale(0.5, 0.7)).unwrap(),
            EPS,
            TOL,
        );
    }
}

#[test]
fn attention_rules() {
    let Some(dev) = dev() else { return };
    let q = h(26, &[2, 11, 8], -1.0, 1.0);
    let k = h(27, &[2, 9, 8], -1.0, 1.0);
    let v = h(28, &[2, 9, 8], -1.0, 1.0);
    // The fused forward with both backward forms: the FlashAttention-2 kernels and the products
    // on the matmul kernels.
    for (name, fused) in [
        ("fused attention, fused backward", true),
        ("fused attention, composed backward", false),
    ] {
        dino_sd::tensor::set_attention_backward(Some(fused));
        grad_check(
            name,
            dev,
            &[q.clone(), k.clone(), v.clone()],
            &|t| t[0].attention(&t[1], &t[2], 0.5),
            EPS,
            TOL,
        );
        // Heads read in place: [b, N, 3, h, d] views permuted to [b, h, N, d].
        let qkv = h(35, &[2, 9, 3, 2, 8], -1.0, 1.0);
        grad_check(
            &format!("{name}, head views"),
            dev,
            &[qkv],
            &|t| {
                let x = t[0].permute(&[2, 0, 3, 1, 4]);
                let part = |i: usize| x.slice(0, i, i + 1).squeeze(0);
                part(0).slice(2, 0, 7).attention(&part(1), &part(2), 0.5)
            },
            EPS,
            TOL,
        );
        dino_sd::tensor::set_attention_backward(None);
    }
    let q6 = h(29, &[2, 6, 6], -1.0, 1.0);
    let k6 = h(30, &[2, 9, 6], -1.0, 1.0);
    let v6 = h(31, &[2, 9, 6], -1.0, 1.0);
    grad_check(
        "composed attention",
        dev,
        &[q6, k6, v6],
        &|t| t[0].attention(&t[1], &t[2], 0.5),
        EPS,
        TOL,
    );
    // Self-attention: q, k and v are one tensor, so three gradients accumulate into it.
    grad_check(
        "self attention",
        dev,
        &[q],
        &|t| t[0].attention(&t[0], &t[0], 0.5),
        EPS,
        TOL,
    );
}

#[test]
fn shape_rules() {
    let Some(dev) = dev() else { return };
    let x = h(32, &[2, 3, 4], -1.0, 1.0);
    let y = h(33, &[2, 2, 4], -1.0, 1.0);
    grad_check(
        "permute+contiguous",
        dev,
        &[x.clone()],
        &|t| t[0].permute(&[2, 0, 1]).contiguous(),
        EPS,
        TOL,
    );
    grad_check(
        "reshape",
        dev,
        &[x.clone()],
        &|t| t[0].t().reshape(&[6, 4]),
        EPS,
        TOL,
    );
    grad_check(
        "expand",
        dev,
        &[h(34, &[3, 1], -1.0, 1.0)],
        &|t| t[0].expand(&[2, 3, 5]).mul(&t[0]),
        EPS,
        TOL,
    );
    grad_check(
        "slice",
        dev,
        &[x.clone()],
        &|t| t[0].slice(2, 1, 3).exp(),
        EPS,
        TOL,
    );
    grad_check(
        "flip",
        dev,
        &[x.clone()],
        &|t| t[0].flip(1).mul(&t[0]),
        EPS,
        TOL,
    );
    grad_check(
        "concat",
        dev,
        &[x.clone(), y],
        &|t| Tensor::concat(&[t[0].clone(), t[1].clone()], 1).sin(),
        EPS,
        TOL,
    );
    grad_check(
        "pad",
        dev,
        &[x.clone()],
        &|t| {
            t[0].pad(&[0, 1, 2], &[1, 0, 1], 0.5)
                .mul(&t[0].pad(&[0, 1, 2], &[1, 0, 1], 0.5))
        },
        EPS,
        TOL,
    );
    let idx =
        |t: &Tensor| Tensor::from_slice(t.device(), &[2.0, 0.0, 2.0, 1.0, 2.0], &[5]).unwrap();
    grad_check(
        "index_select",
        dev,
        &[x.clone()],
        &|t| t[0].index_select(1, &idx(&t[0])),
        EPS,
        TOL,
    );
    grad_check(
        "index_add",
        dev,
        &[h(35, &[2, 5, 4], -1.0, 1.0)],
        &|t| t[0].index_add(1, &idx(&t[0]), 3).sin(),
        EPS,
        TOL,
    );
}

#[test]
fn gradient_accumulates_over_uses_closed_form() {
    let Some(dev) = dev() else { return };
    // L = sum(x * x + 3 x) -> dL/dx = 2x + 3.
    let xs = [0.5f32, -1.0, 2.0];
    let x = Tensor::from_slice(dev, &xs, &[3]).unwrap().requires_grad();
    let loss = x.mul(&x).add(&x.scale(3.0)).sum_all();
    let grads = loss.backward().unwrap();
    let g = x.grad().unwrap().to_vec().unwrap();
    assert_eq!(g, [4.0, 1.0, 7.0]);
    assert_eq!(grads.get(&x).unwrap().to_vec().unwrap(), g);
    // A constant (no requires_grad) gets no gradient.
    let c = Tensor::from_slice(dev, &xs, &[3]).unwrap();
    let _ = x.mul(&c).sum_all().backward().unwrap();
    assert!(c.grad().is_none());
}

#[test]
fn no_grad_records_no_tape() {
    let Some(dev) = dev() else { return };
    let x = Tensor::from_slice(dev, &[1.0, 2.0], &[2])
        .unwrap()
        .requires_grad();
    let y = {
        let _g = dino_sd::no_grad();
        x.exp()
    };
    assert!(!y.tracks_grad());
    assert!(x.exp().tracks_grad());
}

/// The gradients of `fused(x, w, b)` and `composed(x, w, b)` (the same function, with and without
/// an epilogue) for the loss sum(y * r).
fn same_gradients(
    what: &str,
    dev: &dino_sd::Device,
    inputs: &[Host],
    fused: &dyn Fn(&[Tensor]) -> Tensor,
    composed: &dyn Fn(&[Tensor]) -> Tensor,
) {
    let grads = |f: &dyn Fn(&[Tensor]) -> Tensor| {
        let ts: Vec<Tensor> = inputs
            .iter()
            .map(|h| upload(dev, h).requires_grad())
            .collect();
        let y = f(&ts);
        let r = upload(dev, &h(99, y.shape(), -1.0, 1.0));
        y.mul(&r).sum_all().backward().unwrap();
        let out: Vec<Vec<f32>> = ts
            .iter()
            .map(|t| t.grad().unwrap().to_vec().unwrap())
            .collect();
        (y.to_vec().unwrap(), out)
    };
    let (yf, gf) = grads(fused);
    let (yc, gc) = grads(composed);
    let want = |v: &[f32]| v.iter().map(|&x| x as f64).collect::<Vec<f64>>();
    assert_close(&format!("{what}: values"), &yf, &want(&yc), Tol::ACCUM);
    for (i, (a, b)) in gf.iter().zip(&gc).enumerate() {
        assert_close(&format!("{what}: d input {i}"), a, &want(b), Tol::ACCUM);
    }
}

/// A ReLU fused into a product has the gradients of the product followed by a ReLU node (finite
/// differences would straddle the kink wherever an output sits near 0).
#[test]
fn fused_relu_gradients_equal_the_composed_ones() {
    let Some(dev) = dev() else { return };
    let x = h(30, &[2, 3, 6, 7], -1.0, 1.0);
    let w = h(31, &[4, 3, 3, 3], -0.5, 0.5);
    let b = h(32, &[4], -0.5, 0.5);
    same_gradients(
        "conv2d_relu",
        dev,
        &[x, w, b],
        &|t| t[0].conv2d_relu(&t[1], Some(&t[2]), (1, 1), (1, 1)),
        &|t| t[0].conv2d(&t[1], Some(&t[2]), (1, 1), (1, 1)).relu(),
    );
}
