//! Elementwise kernels against naive f64 references: every unary op, every binary op with
//! broadcasting and non-contiguous views, where, and the seeded generators.

mod common;
use common::*;
use dino_sd::ops::{BinaryOp, UnaryOp};
use dino_sd::Tensor;

fn erf(x: f64) -> f64 {
    // Maclaurin series; in f64 it is exact far below the f32 tolerance for the |x| < 5 used here.
    if x.abs() > 5.0 {
        return x.signum();
    }
    let mut sum = x;
    let mut term = x;
    for n in 1..200 {
        term *= -x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}

fn unary_ref(u: UnaryOp, x: f64) -> f64 {
    match u {
        UnaryOp::Exp => x.exp(),
        UnaryOp::Log => x.ln(),
        UnaryOp::Sqrt => x.sqrt(),
        UnaryOp::Rsqrt => 1.0 / x.sqrt(),
        UnaryOp::Abs => x.abs(),
        UnaryOp::Neg => -x,
        UnaryOp::Relu => x.max(0.0),
        UnaryOp::Sigmoid => 1.0 / (1.0 + (-x).exp()),
        UnaryOp::Tanh => x.tanh(),
        UnaryOp::Gelu => 0.5 * x * (1.0 + erf(x / 2f64.sqrt())),
        UnaryOp::Sin => x.sin(),
        UnaryOp::Cos => x.cos(),
        UnaryOp::Affine(a, b) => a as f64 * x + b as f64,
        UnaryOp::PowScalar(p) => x.powf(p as f64),
        UnaryOp::Clamp(lo, hi) => x.clamp(lo as f64, hi as f64),
    }
}

fn binary_ref(op: BinaryOp, a: f64, b: f64) -> f64 {
    let m = |c: bool| if c { 1.0 } else { 0.0 };
    match op {
        BinaryOp::Add => a + b,
        BinaryOp::Sub => a - b,
        BinaryOp::Mul => a * b,
        BinaryOp::Div => a / b,
        BinaryOp::Pow => a.powf(b),
        BinaryOp::Maximum => a.max(b),
        BinaryOp::Minimum => a.min(b),
        BinaryOp::Lt => m(a < b),
        BinaryOp::Le => m(a <= b),
        BinaryOp::Gt => m(a > b),
        BinaryOp::Ge => m(a >= b),
        BinaryOp::Eq => m(a == b),
        BinaryOp::Ne => m(a != b),
    }
}

#[test]
fn unary_ops_match_reference_on_awkward_shapes() {
    let Some(dev) = dev() else { return };
    for (k, u) in UnaryOp::ALL.into_iter().enumerate() {
        // Positive inputs where the op needs them; a 3-D shape with a size-1 axis and odd sizes.
        let shape = [3, 1, 67];
        let positive = matches!(u, UnaryOp::Log | UnaryOp::Sqrt | UnaryOp::Rsqrt);
        let data = if positive {
            rand_range(k as u64, 201, 0.05, 4.0)
        } else {
            rand_range(k as u64, 201, -4.0, 4.0)
        };
        let h = Host::new(&data, &shape);
        let got = upload(dev, &h).unary(u).to_vec().unwrap();
        let want = h.map(|x| unary_ref(u, x));
        let tol = if matches!(u, UnaryOp::Exp | UnaryOp::PowScalar(_)) {
            Tol::ACCUM
        } else {
            Tol::ELEMENTWISE
        };
        assert_close(u.name(), &got, &want.data, tol);
    }
}

#[test]
fn unary_on_non_contiguous_views() {
    let Some(dev) = dev() else { return };
    let h = Host::new(&rand_vec(1, 5 * 7 * 3), &[5, 7, 3]);
    let t = upload(dev, &h);
    let got = t
        .permute(&[2, 0, 1])
        .slice(2, 1, 6)
        .flip(1)
        .exp()
        .to_vec()
        .unwrap();
    let v = h.permute(&[2, 0, 1]).slice(2, 1, 6);
    let want = Host::from_fn(&v.shape, |c| {
        v.get(&[c[0], v.shape[1] - 1 - c[1], c[2]]).exp()
    });
    assert_close(
        "exp of permuted, sliced, flipped view",
        &got,
        &want.data,
        Tol::ELEMENTWISE,
    );
}

#[test]
fn binary_ops_broadcast() {
    let Some(dev) = dev() else { return };
    // Includes the vec4 broadcast patterns: per-channel bias, row vector, single value, same shape.
    let cases: [(&[usize], &[usize]); 8] = [
        (&[3, 1, 5], &[4, 1]),
        (&[1], &[2, 17]),
        (&[6, 13], &[6, 13]),
        (&[2, 3, 1, 7], &[3, 5, 1]),
        (&[2, 3, 8], &[1, 3, 1]),
        (&[5, 8], &[8]),
        (&[4, 6], &[1]),
        (&[2, 3, 12], &[2, 3, 12]),
    ];
    for (ci, (sa, sb)) in cases.iter().enumerate() {
        let na: usize = sa.iter().product();
        let nb: usize = sb.iter().product();
        for op in BinaryOp::ALL {
            let mut a = rand_range(ci as u64 * 31 + 1, na, 0.1, 2.0);
            let mut b = rand_range(ci as u64 * 31 + 2, nb, -2.0, 2.0);
            if op.is_comparison() || matches!(op, BinaryOp::Maximum | BinaryOp::Minimum) {
                // Exact ties must compare equal.
                a[0] = 0.5;
                b[0] = 0.5;
            }
            if op == BinaryOp::Div {
                b.iter_mut().for_each(|v| *v = v.abs() + 0.25);
            }
            let (ha, hb) = (Host::new(&a, sa), Host::new(&b, sb));
            let got = upload(dev, &ha)
                .binary(op, &upload(dev, &hb))
                .to_vec()
                .unwrap();
            let shape = dino_sd::tensor::layout::broadcast_shapes(sa, sb).unwrap();
            let (ea, eb) = (ha.expand(&shape), hb.expand(&shape));
            let want: Vec<f64> = ea
                .data
                .iter()
                .zip(&eb.data)
                .map(|(&x, &y)| binary_ref(op, x, y))
                .collect();
            assert_close(
                &format!("{} {sa:?} {sb:?}", op.name()),
                &got,
                &want,
                Tol::ACCUM,
            );
        }
    }
}

#[test]
fn binary_on_transposed_views_and_negative_pow_bases() {
    let Some(dev) = dev() else { return };
    let ha = Host::new(&rand_vec(5, 9 * 11), &[9, 11]);
    let hb = Host::new(&rand_vec(6, 11 * 9), &[11, 9]);
    let got = upload(dev, &ha)
        .t()
        .mul(&upload(dev, &hb))
        .to_vec()
        .unwrap();
    let at = ha.permute(&[1, 0]);
    let want: Vec<f64> = at.data.iter().zip(&hb.data).map(|(x, y)| x * y).collect();
    assert_close("a^T * b", &got, &want, Tol::ELEMENTWISE);
    // Integer exponents of negative bases are defined; fractional ones are NaN (PyTorch semantics).
    let base = Tensor::from_slice(dev, &[-2.0, -2.0, -1.5, 0.0], &[4]).unwrap();
    let exp = Tensor::from_slice(dev, &[3.0, 2.0, 0.5, 2.0], &[4]).unwrap();
    let v = base.pow(&exp).to_vec().unwrap();
    assert!(
        (v[0] + 8.0).abs() < 1e-5 && (v[1] - 4.0).abs() < 1e-5 && v[2].is_nan() && v[3] == 0.0,
        "{v:?}"
    );
}

#[test]
fn where_selects_with_broadcast_mask() {
    let Some(dev) = dev() else { return };
    let m = Host::new(&[1.0, 0.0, 1.0], &[3, 1]);
    let a = Host::new(&rand_vec(7, 12), &[3, 4]);
    let b = Host::new(&rand_vec(8, 4), &[4]);
    let got = Tensor::where_(&upload(dev, &m), &upload(dev, &a), &upload(dev, &b))
        .to_vec()
        .unwrap();
    let want = Host::from_fn(&[3, 4], |c| {
        if m.get(&[c[0], 0]) != 0.0 {
            a.get(c)
        } else {
            b.get(&[c[1]])
        }
    });
    assert_close("where", &got, &want.data, Tol::ELEMENTWISE);
}

#[test]
fn seeded_random_is_deterministic_with_the_right_moments() {
    let Some(dev) = dev() else { return };
    let n = 200_003;
    let u1 = Tensor::rand_uniform(dev, &[n], -1.0, 3.0, 42)
        .to_vec()
        .unwrap();
    let u2 = Tensor::rand_uniform(dev, &[n], -1.0, 3.0, 42)
        .to_vec()
        .unwrap();
    let u3 = Tensor::rand_uniform(dev, &[n], -1.0, 3.0, 43)
        .to_vec()
        .unwrap();
    assert_eq!(u1, u2, "same seed, same values");
    assert_ne!(u1, u3, "different seed, different values");
    assert!(u1.iter().all(|&v| (-1.0..3.0).contains(&v)));
    let mean = u1.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    assert!((mean - 1.0).abs() < 0.01, "uniform mean {mean}");
    let z = Tensor::rand_normal(dev, &[n], 2.0, 0.5, 7)
        .to_vec()
        .unwrap();
    let zm = z.iter().map(|&v| v as f64).sum::<f64>() / n as f64;
    let zv = z.iter().map(|&v| (v as f64 - zm).powi(2)).sum::<f64>() / n as f64;
    assert!(
        (zm - 2.0).abs() < 0.01 && (zv.sqrt() - 0.5).abs() < 0.01,
        "normal mean {zm} std {}",
        zv.sqrt()
    );
}
