//! Reductions, softmax, layer norm and batch norm against naive f64 references.

mod common;
use common::*;

fn reduce_ref(h: &Host, axes: &[usize], max: bool) -> Host {
    let out_shape: Vec<usize> = (0..h.shape.len())
        .map(|a| if axes.contains(&a) { 1 } else { h.shape[a] })
        .collect();
    let mut out = Host::from_fn(&out_shape, |_| if max { f64::NEG_INFINITY } else { 0.0 });
    let os = strides(&out_shape);
    for i in 0..h.numel() {
        let c = unravel(i, &h.shape);
        let o: usize = c
            .iter()
            .enumerate()
            .map(|(a, &v)| if axes.contains(&a) { 0 } else { v * os[a] })
            .sum();
        out.data[o] = if max {
            out.data[o].max(h.data[i])
        } else {
            out.data[o] + h.data[i]
        };
    }
    out
}

#[test]
fn sum_mean_max_over_axes() {
    let Some(dev) = dev() else { return };
    let shape = [3, 1, 5, 300];
    let h = Host::new(&rand_vec(11, 4500), &shape);
    let t = upload(dev, &h);
    let axes_sets: [&[usize]; 7] = [
        &[3],
        &[0],
        &[1, 2],
        &[0, 3],
        &[0, 1, 2, 3],
        &[2],
        &[0, 2, 3],
    ];
    for axes in axes_sets {
        let want = reduce_ref(&h, axes, false);
        assert_close(
            &format!("sum {axes:?}"),
            &t.sum(axes, true).to_vec().unwrap(),
            &want.data,
            Tol::ACCUM,
        );
        let count: usize = axes.iter().map(|&a| shape[a]).product();
        let mean: Vec<f64> = want.data.iter().map(|v| v / count as f64).collect();
        assert_close(
            &format!("mean {axes:?}"),
            &t.mean(axes, false).to_vec().unwrap(),
            &mean,
            Tol::ACCUM,
        );
        let wmax = reduce_ref(&h, axes, true);
        assert_close(
            &format!("max {axes:?}"),
            &t.max(axes, true).to_vec().unwrap(),
            &wmax.data,
            Tol::ELEMENTWISE,
        );
    }
    let all = t.sum_all().item().unwrap() as f64;
    let want: f64 = h.data.iter().sum();
    assert!((all - want).abs() < 1e-3, "sum_all {all} vs {want}");
    assert_eq!(
        t.max_all().item().unwrap() as f64,
        h.data.iter().cloned().fold(f64::MIN, f64::max)
    );
}

#[test]
fn reductions_of_views() {
    let Some(dev) = dev() else { return };
    let h = Host::new(&rand_vec(12, 7 * 9), &[7, 9]);
    let t = upload(dev, &h).t().slice(0, 2, 8);
    let v = h.permute(&[1, 0]).slice(0, 2, 8);
    assert_close(
        "sum of transposed slice",
        &t.sum(&[1], false).to_vec().unwrap(),
        &reduce_ref(&v, &[1], false).data,
        Tol::ACCUM,
    );
    // Column sums and maxima of a tall matrix (a bias gradient): 160 long strided rows.
    let h = Host::new(&rand_vec(13, 1300 * 160), &[1300, 160]);
    let t = upload(dev, &h);
    for max in [false, true] {
        let got = match max {
            false => t.sum(&[0], false),
            true => t.max(&[0], false),
        };
        assert_close(
            &format!("column {} of [1300, 160]", if max { "max" } else { "sum" }),
            &got.to_vec().unwrap(),
            &reduce_ref(&h, &[0], max).data,
            Tol::ACCUM,
        );
    }
    let e = upload(dev, &Host::new(&[1.0, 2.0, 3.0], &[3, 1])).expand(&[3, 513]);
    let want: Vec<f64> = vec![513.0, 1026.0, 1539.0];
    assert_close(
        "sum of an expanded view",
        &e.sum(&[1], false).to_vec().unwrap(),
        &want,
        Tol::ACCUM,
    );
}

#[test]
fn softmax_rows() {
    let Some(dev) = dev() else { return };
    for (rows, d) in [(1, 1), (3, 67), (2, 300), (5, 1151)] {
        let data: Vec<f32> = rand_vec(rows as u64 + d as u64, rows * d)
            .iter()
            .map(|v| v * 20.0)
            .collect();
        let h = Host::new(&data, &[rows, d]);
        let got = upload(dev, &h).softmax().to_vec().unwrap();
        let mut want = vec![0.0; rows * d];
        for r in 0..rows {
            let row = &h.data[r * d..(r + 1) * d];
            let m = row.iter().cloned().fold(f64::MIN, f64::max);
            let z: f64 = row.iter().map(|x| (x - m).exp()).sum();
            for c in 0..d {
                want[r * d + c] = (row[c] - m).exp() / z;
            }
        }
        assert_close(&format!("softmax {rows}x{d}"), &got, &want, Tol::ACCUM);
    }
}

fn layer_norm_ref(h: &Host, w: Option<&[f64]>, b: Option<&[f64]>, eps: f64) -> Vec<f64> {
    let d = *h.shape.last().unwrap();
    let mut out = vec![0.0; h.numel()];
    for r in 0..h.numel() / d {
        let row = &h.data[r * d..(r + 1) * d];
        let mean = row.iter().sum::<f64>() / d as f64;
        let var = row.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / d as f64;
        for c in 0..d {
            let y = (row[c] - mean) / (var + eps).sqrt();
            out[r * d + c] = y * w.map_or(1.0, |w| w[c]) + b.map_or(0.0, |b| b[c]);
        }
    }
    out
}

#[test]
fn layer_norm_with_and_without_affine() {
    let Some(dev) = dev() else { return };
    // d a multiple of 4 also takes the texture path on devices that read operands that way; both
    // paths run here.
    let cases = [
        (vec![2, 3, 77], 1e-6, false),
        (vec![1, 384], 1e-5, false),
        (vec![5, 1], 1e-6, false),
        (vec![1, 384], 1e-5, true),
        (vec![3, 70, 64], 1e-6, true),
    ];
    for (shape, eps, textures) in cases {
        dev.set_texture_operands(textures);
        let copies = dev.texture_copies();
        let n: usize = shape.iter().product();
        let d = *shape.last().unwrap();
        let data: Vec<f32> = rand_vec(21, n).iter().map(|v| v * 3.0 + 1.0).collect();
        let h = Host::new(&data, &shape);
        let (w, b) = (
            Host::new(&rand_range(22, d, 0.5, 1.5), &[d]),
            Host::new(&rand_vec(23, d), &[d]),
        );
        let got = upload(dev, &h)
            .layer_norm(Some(&upload(dev, &w)), Some(&upload(dev, &b)), eps as f32)
            .to_vec()
            .unwrap();
        assert_close(
            &format!("layer_norm {shape:?} textures={textures}"),
            &got,
            &layer_norm_ref(&h, Some(&w.data), Some(&b.data), eps),
            Tol::ACCUM,
        );
        let got = upload(dev, &h)
            .layer_norm(None, None, eps as f32)
            .to_vec()
            .unwrap();
        assert_close(
            &format!("layer_norm plain {shape:?} textures={textures}"),
            &got,
            &layer_norm_ref(&h, None, None, eps),
            Tol::ACCUM,
        );
        if textures {
            assert!(
                dev.texture_copies() > copies,
                "{shape:?}: no operand textures used"
            );
        }
    }
    dev.set_texture_operands(dev.caps().texture_operands);
}

#[test]
fn batch_norm_training_and_eval() {
    let Some(dev) = dev() else { return };
    let (b, c, hh, ww) = (2, 3, 5, 7);
    let h = Host::new(&rand_vec(31, b * c * hh * ww), &[b, c, hh, ww]);
    let (w, bias) = (
        Host::new(&[1.5, 0.5, -1.0], &[c]),
        Host::new(&[0.1, -0.2, 0.3], &[c]),
    );
    let (y, mean, var) =
        upload(dev, &h).batch_norm(&upload(dev, &w), &upload(dev, &bias), None, 1e-5);
    let mut m = vec![0.0; c];
    let mut v = vec![0.0; c];
    let cnt = (b * hh * ww) as f64;
    for i in 0..h.numel() {
        m[unravel(i, &h.shape)[1]] += h.data[i] / cnt;
    }
    for i in 0..h.numel() {
        let ch = unravel(i, &h.shape)[1];
        v[ch] += (h.data[i] - m[ch]).powi(2) / cnt;
    }
    let want = Host::from_fn(&h.shape, |co| {
        (h.get(co) - m[co[1]]) / (v[co[1]] + 1e-5).sqrt() * w.data[co[1]] + bias.data[co[1]]
    });
    assert_close(
        "batch_norm train",
        &y.to_vec().unwrap(),
        &want.data,
        Tol::ACCUM,
    );
    assert_close("batch mean", &mean.to_vec().unwrap(), &m, Tol::ACCUM);
    assert_close("batch var", &var.to_vec().unwrap(), &v, Tol::ACCUM);
    let (rm, rv) = (
        Host::new(&[0.2, -0.1, 0.0], &[c]),
        Host::new(&[2.0, 0.5, 1.0], &[c]),
    );
    let (y, _, _) = upload(dev, &h).batch_norm(
        &upload(dev, &w),
        &upload(dev, &bias),
        Some((&upload(dev, &rm), &upload(dev, &rv))),
        1e-5,
    );
    let want = Host::from_fn(&h.shape, |co| {
        (h.get(co) - rm.data[co[1]]) / (rv.data[co[1]] + 1e-5).sqrt() * w.data[co[1]]
            + bias.data[co[1]]
    });
    assert_close(
        "batch_norm eval",
        &y.to_vec().unwrap(),
        &want.data,
        Tol::ACCUM,
    );
}
