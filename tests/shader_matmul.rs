//! Matmul against a naive f64 triple loop: odd sizes, size-1 dimensions, vec4-aligned sizes,
//! broadcast batches, transposed operands, the fused bias, the GELU and residual epilogues and
//! `linear`.

mod common;
use common::*;

/// Held by the tests that switch the device between texture and storage operands, so each runs
/// the path it names.
static PATHS: std::sync::Mutex<()> = std::sync::Mutex::new(());

/// a [Ba, M, K] @ b [Bb, K, N] with Ba, Bb in {1, batch}.
fn matmul_ref(a: &Host, b: &Host, batch: usize) -> Vec<f64> {
    let (m, k) = (a.shape[1], a.shape[2]);
    let n = b.shape[2];
    let mut out = vec![0.0; batch * m * n];
    for z in 0..batch {
        let (za, zb) = (
            if a.shape[0] == 1 { 0 } else { z },
            if b.shape[0] == 1 { 0 } else { z },
        );
        for i in 0..m {
            for j in 0..n {
                out[(z * m + i) * n + j] = (0..k)
                    .map(|l| a.get(&[za, i, l]) * b.get(&[zb, l, j]))
                    .sum();
            }
        }
    }
    out
}

/// Both kernel shapes: 32 rows per lane (CPU adapters) and 16 (GPUs, R16).
#[test]
fn matmul_shapes() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    for cpu in [true, false] {
        dev.set_cpu_shapes(cpu);
        matmul_shape_cases(dev, cpu);
    }
    dev.set_cpu_shapes(dev.is_cpu());
}

fn matmul_shape_cases(dev: &dino_sd::Device, cpu: bool) {
    let cases = [
        (1, 1, 1, 1, 1),
        (1, 5, 7, 3, 1),
        (1, 37, 29, 45, 1),
        (1, 64, 64, 64, 1),
        (3, 33, 128, 20, 3),
        (4, 9, 12, 16, 1),
        (1, 2, 3, 8, 5),
        (2, 130, 68, 72, 2),
        // B shared by a batch of A rows (one product over all of them) with column tiles of 16
        // lanes (N = 384 and 1152 in three and nine tiles of 128), M past one 128-row tile.
        (3, 70, 12, 384, 1),
        (1, 300, 8, 1152, 1),
    ];
    for (ci, &(ba, m, k, n, bb)) in cases.iter().enumerate() {
        let a = Host::new(&rand_vec(ci as u64 * 2 + 1, ba * m * k), &[ba, m, k]);
        let b = Host::new(&rand_vec(ci as u64 * 2 + 2, bb * k * n), &[bb, k, n]);
        let got = upload(dev, &a).matmul(&upload(dev, &b)).to_vec().unwrap();
        assert_close(
            &format!("matmul [{ba},{m},{k}]@[{bb},{k},{n}] (cpu shapes: {cpu})"),
            &got,
            &matmul_ref(&a, &b, ba.max(bb)),
            Tol::ACCUM,
        );
    }
}

#[test]
fn matmul_transposed_operands_and_bias() {
    let Some(dev) = dev() else { return };
    let (m, k, n) = (13, 24, 28);
    let at = Host::new(&rand_vec(3, k * m), &[k, m]);
    let bt = Host::new(&rand_vec(4, n * k), &[n, k]);
    let bias = Host::new(&rand_vec(5, n), &[n]);
    let got = upload(dev, &at)
        .t()
        .matmul_bias(&upload(dev, &bt).t(), &upload(dev, &bias))
        .to_vec()
        .unwrap();
    let a = at.permute(&[1, 0]);
    let b = bt.permute(&[1, 0]);
    let mut want = matmul_ref(
        &Host {
            shape: vec![1, m, k],
            data: a.data.clone(),
        },
        &Host {
            shape: vec![1, k, n],
            data: b.data.clone(),
        },
        1,
    );
    for (i, w) in want.iter_mut().enumerate() {
        *w += bias.data[i % n];
    }
    assert_close("a^T @ b^T + bias", &got, &want, Tol::ACCUM);
    // linear: x [2, 3, k] @ w[n, k]^T + b, odd n to reach the scalar kernel's bias path.
    let x = Host::new(&rand_vec(6, 2 * 3 * k), &[2, 3, k]);
    let w = Host::new(&rand_vec(7, 7 * k), &[7, k]);
    let bb = Host::new(&rand_vec(8, 7), &[7]);
    let got = upload(dev, &x)
        .linear(&upload(dev, &w), Some(&upload(dev, &bb)))
        .to_vec()
        .unwrap();
    let want = Host::from_fn(&[2, 3, 7], |c| {
        (0..k)
            .map(|l| x.get(&[c[0], c[1], l]) * w.get(&[c[2], l]))
            .sum::<f64>()
            + bb.data[c[2]]
    });
    assert_eq!(
        upload(dev, &x).linear(&upload(dev, &w), None).shape(),
        [2, 3, 7]
    );
    assert_close("linear", &got, &want.data, Tol::ACCUM);
}

#[test]
fn matmul_broadcasts_multi_axis_batches() {
    let Some(dev) = dev() else { return };
    let a = Host::new(&rand_vec(9, 2 * 1 * 5 * 6), &[2, 1, 5, 6]);
    let b = Host::new(&rand_vec(10, 3 * 6 * 4), &[3, 6, 4]);
    let t = upload(dev, &a).matmul(&upload(dev, &b));
    assert_eq!(t.shape(), [2, 3, 5, 4]);
    let want = Host::from_fn(&[2, 3, 5, 4], |c| {
        (0..6)
            .map(|l| a.get(&[c[0], 0, c[2], l]) * b.get(&[c[1], l, c[3]]))
            .sum()
    });
    assert_close(
        "broadcast batch matmul",
        &t.to_vec().unwrap(),
        &want.data,
        Tol::ACCUM,
    );
}

#[test]
#[should_panic(expected = "matmul: inner dimensions differ in [2, 3] @ [4, 5]")]
fn matmul_shape_mismatch_names_both_shapes() {
    let Some(dev) = dev() else {
        panic!("matmul: inner dimensions differ in [2, 3] @ [4, 5] (no adapter)")
    };
    let a = dino_sd::Tensor::zeros(dev, &[2, 3]).unwrap();
    let b = dino_sd::Tensor::zeros(dev, &[4, 5]).unwrap();
    let _ = a.matmul(&b);
}

#[test]
fn matmul_with_transposed_b_read_in_place() {
    let Some(dev) = dev() else { return };
    // B given as a transposed view is read in place: by the TRANS_B kernel (K aligned to vec4 and
    // not, batched) or, with N and K multiples of 4, by VEC with BT (M past one 32-row tile, N past
    // one 512-column tile, a strided A).
    for (bz, m, k, n) in [
        (1, 5, 13, 7),
        (3, 9, 16, 6),
        (2, 1, 6272, 8),
        (2, 37, 12, 20),
        (1, 70, 96, 520),
        (2, 300, 64, 64),
        (1, 140, 16, 384),
    ] {
        let a = Host::new(&rand_vec(11, bz * m * k), &[bz, m, k]);
        let bt = Host::new(&rand_vec(12, bz * n * k), &[bz, n, k]);
        let bview = upload(dev, &bt).t();
        assert!(!bview.is_contiguous());
        let got = upload(dev, &a).matmul(&bview).to_vec().unwrap();
        let want = Host::from_fn(&[bz, m, n], |c| {
            (0..k)
                .map(|l| a.get(&[c[0], c[1], l]) * bt.get(&[c[0], c[2], l]))
                .sum()
        });
        assert_close(
            &format!("a @ b^T [{bz},{m},{k}] x [{bz},{n},{k}]"),
            &got,
            &want.data,
            Tol::ACCUM,
        );
        // A stored [bz, K, M] and used transposed: both operands read in place.
        let at = Host::from_fn(&[bz, k, m], |c| a.get(&[c[0], c[2], c[1]]));
        let got = upload(dev, &at).t().matmul(&bview).to_vec().unwrap();
        assert_close(
            &format!("a^T @ b^T [{bz},{k},{m}] x [{bz},{n},{k}]"),
            &got,
            &want.data,
            Tol::ACCUM,
        );
    }
}

/// The VEC kernel's strided-A path: a transposed A read in place (weight gradients x^T g) and any K,
/// including K tails of 1-3 elements and K < 4, with and without batches and bias.
#[test]
fn matmul_strided_a_and_k_tails() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    for cpu in [true, false] {
        dev.set_cpu_shapes(cpu);
        strided_a_cases(dev);
    }
    dev.set_cpu_shapes(dev.is_cpu());
}

fn strided_a_cases(dev: &dino_sd::Device) {
    for (ci, &(batch, m, k, n)) in [
        (1, 9, 1, 8),
        (1, 7, 3, 4),
        (1, 33, 799, 20),
        (2, 40, 13, 12),
        (3, 5, 6, 36),
    ]
    .iter()
    .enumerate()
    {
        let seed = 40 + 3 * ci as u64;
        // A stored [batch, K, M] and used transposed; B contiguous [batch, K, N].
        let at = Host::new(&rand_vec(seed, batch * k * m), &[batch, k, m]);
        let b = Host::new(&rand_vec(seed + 1, batch * k * n), &[batch, k, n]);
        let bias = Host::new(&rand_vec(seed + 2, n), &[n]);
        let a = at.permute(&[0, 2, 1]);
        let mut want = matmul_ref(&a, &b, batch);
        let got = upload(dev, &at).t().matmul(&upload(dev, &b));
        let name = format!("strided A [{batch},{m},{k}]@[{batch},{k},{n}]");
        assert_close(&name, &got.to_vec().unwrap(), &want, Tol::ACCUM);
        // The same A made contiguous: K tails on the plain layout, with the fused bias.
        for (i, w) in want.iter_mut().enumerate() {
            *w += bias.data[i % n];
        }
        let got = upload(dev, &a).matmul_bias(&upload(dev, &b), &upload(dev, &bias));
        assert_close(
            &format!("{name} + bias"),
            &got.to_vec().unwrap(),
            &want,
            Tol::ACCUM,
        );
    }
}

/// The texture path (operands copied into rgba32float textures, the default on CPU adapters)
/// and the storage path give the naive product: plain, with bias, B stored transposed (a linear
/// layer), a batch of A rows against a shared B, an A that starts inside its buffer; and a K that
/// no texture copy can take (rows not 256 bytes apart) falls back to the storage kernel.
#[test]
fn texture_operands_match_the_storage_path_and_the_reference() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    let (m, k, n) = (70, 128, 192);
    let big = Host::new(&rand_vec(41, 3 * m * k), &[3 * m, k]);
    let b = Host::new(&rand_vec(42, k * n), &[1, k, n]);
    let w = Host::new(&rand_vec(43, n * k), &[n, k]);
    let bias = Host::new(&rand_vec(44, n), &[n]);
    let odd = Host::new(&rand_vec(45, m * 72), &[1, m, 72]);
    let odd_b = Host::new(&rand_vec(46, 72 * n), &[1, 72, n]);
    // A weight gradient x^T g: x [T, k] stored, T = 70 tokens (a K tail).
    let x = Host::new(&rand_vec(47, m * k), &[m, k]);
    let g = Host::new(&rand_vec(48, m * n), &[1, m, n]);
    // Three batches against three Bs: one texture layer per batch.
    let b3 = Host::new(&rand_vec(49, 3 * k * n), &[3, k, n]);
    let rows = |h: &Host, r0: usize, r1: usize, cols: usize| Host {
        shape: vec![1, r1 - r0, cols],
        data: h.data[r0 * cols..r1 * cols].to_vec(),
    };
    let run = |textures: bool| {
        dev.set_texture_operands(textures);
        let before = dev.texture_copies();
        let gb = upload(dev, &big);
        let a_mid = gb.slice(0, m, 2 * m).reshape(&[1, m, k]); // starts m * k floats in
        let a3 = gb.reshape(&[3, m, k]);
        let out = vec![
            a_mid.matmul(&upload(dev, &b)).to_vec().unwrap(),
            a_mid
                .matmul_bias(&upload(dev, &b), &upload(dev, &bias))
                .to_vec()
                .unwrap(),
            a_mid
                .linear(&upload(dev, &w), Some(&upload(dev, &bias)))
                .to_vec()
                .unwrap(),
            a3.matmul(&upload(dev, &b)).to_vec().unwrap(),
            upload(dev, &odd)
                .matmul(&upload(dev, &odd_b))
                .to_vec()
                .unwrap(),
            upload(dev, &x)
                .t()
                .matmul(&upload(dev, &g).reshape(&[m, n]))
                .to_vec()
                .unwrap(),
            a3.matmul(&upload(dev, &b3)).to_vec().unwrap(),
        ];
        dev.set_texture_operands(dev.caps().texture_operands);
        (out, dev.texture_copies() - before)
    };
    let a_mid = rows(&big, m, 2 * m, k);
    let plain = matmul_ref(&a_mid, &b, 1);
    let with_bias: Vec<f64> = plain
        .iter()
        .enumerate()
        .map(|(i, v)| v + bias.data[i % n])
        .collect();
    let wt = Host {
        shape: vec![1, k, n],
        data: w.permute(&[1, 0]).data,
    };
    let linear: Vec<f64> = matmul_ref(&a_mid, &wt, 1)
        .iter()
        .enumerate()
        .map(|(i, v)| v + bias.data[i % n])
        .collect();
    let batched = matmul_ref(
        &Host {
            shape: vec![3, m, k],
            data: big.data.clone(),
        },
        &b,
        3,
    );
    let xt = Host {
        shape: vec![1, k, m],
        data: x.permute(&[1, 0]).data,
    };
    let wants = [
        plain,
        with_bias,
        linear,
        batched,
        matmul_ref(&odd, &odd_b, 1),
        matmul_ref(&xt, &g, 1),
        matmul_ref(
            &Host {
                shape: vec![3, m, k],
                data: big.data.clone(),
            },
            &b3,
            3,
        ),
    ];
    let names = [
        "A@B",
        "A@B + bias",
        "linear (B^T)",
        "3 batches of A @ shared B",
        "K = 72",
        "x^T g, A stored transposed, K = 70",
        "3 batches @ 3 Bs (texture layers)",
    ];
    let (tex, grown) = run(true);
    let (storage, _) = run(false);
    // The GPU kernel shape (16 rows per lane), through textures where A is stored as used.
    dev.set_cpu_shapes(false);
    let (gpu_shape, _) = run(true);
    dev.set_cpu_shapes(dev.is_cpu());
    // A cache that keeps only its newest texture: textures dropped while a recorded batch still
    // copies into them and reads them must give the same values.
    dev.set_texture_budget(0);
    let (tight, _) = run(true);
    dev.set_texture_budget(256 << 20);
    for i in 0..wants.len() {
        assert_close(
            &format!("texture path {}", names[i]),
            &tex[i],
            &wants[i],
            Tol::ACCUM,
        );
        assert_close(
            &format!("storage path {}", names[i]),
            &storage[i],
            &wants[i],
            Tol::ACCUM,
        );
        assert_close(
            &format!("texture path, GPU kernel shape {}", names[i]),
            &gpu_shape[i],
            &wants[i],
            Tol::ACCUM,
        );
        assert_close(
            &format!("texture path, no cache {}", names[i]),
            &tight[i],
            &wants[i],
            Tol::ACCUM,
        );
    }
    // Both operands of the six products that fit went through textures.
    assert!(
        grown >= 12,
        "the texture path copied {grown} operands into textures, not 12"
    );
}

/// GPU timing over a batch whose compute passes are split by texture copies: the first pass
/// writes the start, the last the end, the passes between write nothing (wgpu refuses empty
/// timestamp writes).
#[test]
fn gpu_timer_spans_passes_split_by_texture_copies() {
    let Some(dev) = dev() else { return };
    if !dev.caps().timestamps {
        return;
    }
    let a = upload(dev, &Host::new(&rand_vec(51, 64 * 64), &[64, 64]));
    let b = upload(dev, &Host::new(&rand_vec(52, 64 * 128), &[64, 128]));
    dino_sd::tensor::realize_all(&[a.clone(), b.clone()]).unwrap();
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    dev.set_texture_operands(true);
    assert!(dev.start_gpu_timer());
    // Three products in one batch: passes split by six operand copies.
    let c = a.matmul(&b).relu();
    let d = a.matmul(&b).add(&c);
    let e = a.matmul(&b).add(&d);
    let got = e.to_vec();
    let ms = dev.stop_gpu_timer();
    dev.set_texture_operands(dev.caps().texture_operands);
    got.unwrap();
    let ms = ms.unwrap().expect("timestamps were on");
    assert!(ms >= 0.0 && ms.is_finite(), "GPU time {ms} ms");
}

/// Exact GELU, x * Phi(x), in f64.
fn gelu_ref(x: f64) -> f64 {
    0.5 * x * (1.0 + erf_ref(x / std::f64::consts::SQRT_2))
}

/// erf in f64: its Taylor series below |z| = 3 (terms past 9^n / n! vanish well inside 80), the
/// asymptotic series of erfc above (within 2e-8 there).
fn erf_ref(z: f64) -> f64 {
    let a = z.abs();
    let v = if a < 3.0 {
        let (mut term, mut sum) = (a, a);
        for n in 1..80 {
            term *= -a * a / n as f64;
            sum += term / (2 * n + 1) as f64;
        }
        sum * 2.0 / std::f64::consts::PI.sqrt()
    } else {
        let t = 1.0 / (2.0 * a * a);
        let series = 1.0 - t + 3.0 * t * t - 15.0 * t.powi(3) + 105.0 * t.powi(4);
        1.0 - (-a * a).exp() / (a * std::f64::consts::PI.sqrt()) * series
    };
    v.copysign(z)
}

#[test]
fn gelu_and_residual_epilogues_on_every_kernel() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    let _no_grad = dino_sd::tensor::no_grad();
    // (m, k, n, B stored [N, K]): the VEC kernel, VEC with B^T (BT), TRANS_B (K not a multiple
    // of 4) and the scalar kernel (N not a multiple of 4); batches of A rows against a shared B.
    let cases = [
        (70, 128, 192, false),
        (37, 64, 96, true),
        (21, 30, 20, true),
        (19, 24, 30, false),
    ];
    for (ci, &(m, k, n, stored_t)) in cases.iter().enumerate() {
        let seed = 100 + 10 * ci as u64;
        let a = Host::new(&rand_vec(seed, 2 * m * k), &[2, m, k]);
        let bh = Host::new(&rand_vec(seed + 1, k * n), &[1, k, n]);
        let bias = Host::new(&rand_vec(seed + 2, n), &[n]);
        let res = Host::new(&rand_vec(seed + 3, 2 * m * n), &[2, m, n]);
        let prod = matmul_ref(&a, &bh, 2);
        for textures in [false, true] {
            dev.set_texture_operands(textures);
            let b = if stored_t {
                upload(dev, &bh.permute(&[0, 2, 1])).t()
            } else {
                upload(dev, &bh)
            };
            let (ga, gbias, gres) = (upload(dev, &a), upload(dev, &bias), upload(dev, &res));
            let what = |e: &str| {
                format!("{e} [2,{m},{k}]@[{k},{n}] stored_t={stored_t} textures={textures}")
            };
            for with_bias in [false, true] {
                let bias_of = |i: usize| if with_bias { bias.data[i % n] } else { 0.0 };
                let gelu = ga
                    .matmul_gelu(&b, with_bias.then_some(&gbias))
                    .to_vec()
                    .unwrap();
                let want: Vec<f64> = prod
                    .iter()
                    .enumerate()
                    .map(|(i, v)| gelu_ref(v + bias_of(i)))
                    .collect();
                assert_close(
                    &what(&format!("gelu bias={with_bias}")),
                    &gelu,
                    &want,
                    Tol::ACCUM,
                );
                let sum = ga
                    .matmul_residual(&b, with_bias.then_some(&gbias), &gres)
                    .to_vec()
                    .unwrap();
                let want: Vec<f64> = prod
                    .iter()
                    .enumerate()
                    .map(|(i, v)| v + bias_of(i) + res.data[i])
                    .collect();
                assert_close(
                    &what(&format!("residual bias={with_bias}")),
                    &sum,
                    &want,
                    Tol::ACCUM,
                );
            }
        }
        dev.set_texture_operands(dev.caps().texture_operands);
    }
}

#[test]
fn residual_must_have_the_products_shape() {
    let Some(dev) = dev() else { return };
    use dino_sd::Tensor;
    let a = Tensor::zeros(dev, &[2, 3, 4]).unwrap();
    let b = Tensor::zeros(dev, &[4, 5]).unwrap();
    let r = Tensor::zeros(dev, &[3, 5]).unwrap();
    let err = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
        a.matmul_residual(&b, None, &r)
    }))
    .err()
    .and_then(|e| e.downcast_ref::<String>().cloned())
    .unwrap_or_default();
    assert!(
        err.contains("residual must have the product's shape [2, 3, 5]"),
        "{err}"
    );
}
