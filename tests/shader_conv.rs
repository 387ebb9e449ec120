//! Convolution, transposed convolution and interpolation against naive references written from
//! PyTorch's definitions (direct 2-D loops, not the separable tables the engine uses).

mod common;
use common::*;
use dino_sd::{Interp, Resize};

/// Held by the tests that switch the device between texture and storage operands, so each runs
/// the path it names.
static PATHS: std::sync::Mutex<()> = std::sync::Mutex::new(());

fn conv_ref(x: &Host, w: &Host, bias: Option<&Host>, s: (usize, usize), p: (usize, usize)) -> Host {
    let (b, c, h, wd) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let (o, kh, kw) = (w.shape[0], w.shape[2], w.shape[3]);
    let oh = (h + 2 * p.0 - kh) / s.0 + 1;
    let ow = (wd + 2 * p.1 - kw) / s.1 + 1;
    Host::from_fn(&[b, o, oh, ow], |co| {
        let mut acc = bias.map_or(0.0, |bb| bb.data[co[1]]);
        for ci in 0..c {
            for ky in 0..kh {
                for kx in 0..kw {
                    let iy = (co[2] * s.0 + ky) as isize - p.0 as isize;
                    let ix = (co[3] * s.1 + kx) as isize - p.1 as isize;
                    if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < wd {
                        acc += x.get(&[co[0], ci, iy as usize, ix as usize])
                            * w.get(&[co[1], ci, ky, kx]);
                    }
                }
            }
        }
        acc
    })
}

/// Every (b, o, oy, ox, c, ky, kx, iy, ix) of a convolution over an (h, w) image whose tap lands
/// inside it: the one loop that defines conv2d, its transpose and both gradients below.
#[allow(clippy::too_many_arguments)]
fn conv_taps(
    b: usize,
    o: usize,
    c: usize,
    (h, w): (usize, usize),
    (kh, kw): (usize, usize),
    s: (usize, usize),
    p: (usize, usize),
    mut f: impl FnMut([usize; 9]),
) -> (usize, usize) {
    let oh = (h + 2 * p.0 - kh) / s.0 + 1;
    let ow = (w + 2 * p.1 - kw) / s.1 + 1;
    for bz in 0..b {
        for oo in 0..o {
            for oy in 0..oh {
                for ox in 0..ow {
                    for cc in 0..c {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                let iy = (oy * s.0 + ky) as isize - p.0 as isize;
                                let ix = (ox * s.1 + kx) as isize - p.1 as isize;
                                if iy >= 0 && ix >= 0 && (iy as usize) < h && (ix as usize) < w {
                                    f([bz, oo, oy, ox, cc, ky, kx, iy as usize, ix as usize]);
                                }
                            }
                        }
                    }
                }
            }
        }
    }
    (oh, ow)
}

/// The elementwise sum of two hosts of one shape.
fn plus(a: &Host, b: &Host) -> Vec<f64> {
    assert_eq!(a.shape, b.shape);
    a.data.iter().zip(&b.data).map(|(x, y)| x + y).collect()
}

fn flat(shape: &[usize], idx: &[usize]) -> usize {
    idx.iter().zip(shape).fold(0, |acc, (&i, &n)| acc * n + i)
}

/// conv2d and conv_transpose2d with bias: values, and input / weight / bias gradients of
/// sum(y * r), against plain loops (1x1, 3x3, stride 2, odd widths, uneven strides, padding).
#[test]
fn direct_convolutions_values_and_gradients_match_loops() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    // (B, C, H, W), (O, KH, KW), stride, pad
    let cases = [
        ([2, 3, 7, 9], (4, 1, 1), (1, 1), (0, 0)),
        ([2, 5, 9, 11], (6, 3, 3), (1, 1), (1, 1)),
        ([1, 4, 10, 7], (5, 3, 3), (2, 2), (1, 1)),
        ([1, 2, 7, 9], (3, 3, 2), (2, 1), (0, 1)),
        ([3, 3, 13, 5], (9, 4, 4), (4, 4), (0, 0)),
        ([1, 6, 5, 13], (2, 2, 2), (2, 2), (0, 0)),
        // B*OH*OW = 2640: the weight gradient is summed from several partial reductions.
        ([2, 3, 40, 33], (5, 3, 3), (1, 1), (1, 1)),
        // Channel and column blocks past one block of 8 (11 outputs, 90 columns), pad 2 > 1.
        ([1, 10, 12, 14], (11, 3, 3), (1, 1), (2, 2)),
        // Wide channel blocks: 16 (20 outputs) and 32 (37 outputs, stride 2) per thread, and a
        // 34-channel input whose stride-1 input gradient takes the wide flipped kernel.
        ([2, 3, 6, 10], (20, 3, 3), (1, 1), (1, 1)),
        ([1, 4, 10, 7], (37, 3, 3), (2, 2), (1, 1)),
        ([1, 34, 7, 9], (6, 3, 3), (1, 1), (1, 1)),
        // 33 outputs with several partial sums of the weight gradient in wide blocks.
        ([2, 3, 40, 33], (33, 3, 3), (1, 1), (1, 1)),
        // Rows of a multiple of 4 with a 3-wide kernel, stride 1, padding 1, for the convolution
        // and its flipped input gradient: 8-, 16- and 32-channel blocks, a row narrower than a
        // thread's 8 pixels, a 5 x 3 kernel.
        ([2, 5, 9, 12], (6, 3, 3), (1, 1), (1, 1)),
        ([1, 34, 7, 16], (20, 3, 3), (1, 1), (1, 1)),
        ([2, 3, 6, 8], (37, 3, 3), (1, 1), (1, 1)),
        ([1, 4, 5, 4], (5, 3, 3), (1, 1), (1, 1)),
        ([1, 3, 9, 12], (4, 5, 3), (1, 1), (2, 1)),
        // The row kernel (conv_rows.wgsl) with a 32-channel block and a tail (34 outputs) and
        // its flipped input gradient with a 16-channel block (20 channels), a 5-row kernel.
        ([1, 20, 6, 12], (34, 3, 3), (1, 1), (1, 1)),
        ([2, 17, 5, 8], (16, 5, 3), (1, 1), (2, 1)),
        // Its single-value reads: rows of any width, any column padding (its flipped gradient
        // then pads by 2), stride 2 with 16- and 32-channel blocks.
        ([1, 16, 6, 11], (16, 3, 3), (1, 1), (0, 0)),
        ([1, 5, 9, 13], (18, 3, 3), (2, 2), (1, 1)),
        ([2, 3, 11, 21], (33, 3, 3), (2, 2), (2, 0)),
    ];
    // Both read paths: operands through flat textures (the default on CPU adapters) and storage;
    // and the kernel shapes of GPUs (16-channel blocks at most).
    for (textures, cpu) in [(true, true), (false, true), (true, false)] {
        dev.set_texture_operands(textures);
        dev.set_cpu_shapes(cpu);
        let copies = dev.texture_copies();
        for (i, (xs, (o, kh, kw), s, p)) in cases.iter().enumerate() {
            let (b, c, h, w) = (xs[0], xs[1], xs[2], xs[3]);
            let seed = 200 + 10 * i as u64;
            let x = Host::new(&rand_vec(seed, xs.iter().product()), xs);
            let wconv = Host::new(&rand_vec(seed + 1, o * c * kh * kw), &[*o, c, *kh, *kw]);
            let bias = Host::new(&rand_vec(seed + 2, *o), &[*o]);
            let (oh, ow) = conv_taps(b, *o, c, (h, w), (*kh, *kw), *s, *p, |_| {});
            let ys = [b, *o, oh, ow];
            let r = Host::new(&rand_vec(seed + 3, ys.iter().product()), &ys);
            let ws = [*o, c, *kh, *kw];
            // conv2d: x (B, C, H, W) -> y (B, O, OH, OW).
            let mut y = vec![0.0; ys.iter().product()];
            let (mut dx, mut dw) = (vec![0.0; x.numel()], vec![0.0; wconv.numel()]);
            conv_taps(b, *o, c, (h, w), (*kh, *kw), *s, *p, |t| {
                let [bz, oo, oy, ox, cc, ky, kx, iy, ix] = t;
                let (yi, xi, wi) = (
                    flat(&ys, &[bz, oo, oy, ox]),
                    flat(xs, &[bz, cc, iy, ix]),
                    flat(&ws, &[oo, cc, ky, kx]),
                );
                y[yi] += x.data[xi] * wconv.data[wi];
                dx[xi] += r.data[yi] * wconv.data[wi];
                dw[wi] += r.data[yi] * x.data[xi];
            });
            for (k, v) in y.iter_mut().enumerate() {
                *v += bias.data[(k / (oh * ow)) % o];
            }
            let db: Vec<f64> = (0..*o)
                .map(|oo| {
                    (0..r.numel())
                        .filter(|k| (k / (oh * ow)) % o == oo)
                        .map(|k| r.data[k])
                        .sum()
                })
                .collect();
            let name = format!("conv2d {xs:?} w{ws:?} s{s:?} p{p:?}");
            let (xt, wt, bt) = (
                upload(dev, &x).requires_grad(),
                upload(dev, &wconv).requires_grad(),
                upload(dev, &bias).requires_grad(),
            );
            let got = xt.conv2d(&wt, Some(&bt), *s, *p);
            assert_eq!(got.shape(), ys.as_slice(), "{name}");
            assert_close(&name, &got.to_vec().unwrap(), &y, Tol::ACCUM);
            got.mul(&upload(dev, &r)).sum_all().backward().unwrap();
            for (what, t, want) in [("dx", &xt, &dx), ("dw", &wt, &dw), ("db", &bt, &db)] {
                let g = t.grad().unwrap().to_vec().unwrap();
                assert_close(&format!("{name} {what}"), &g, want, Tol::ACCUM);
            }
            // conv_transpose2d of the same geometry: r-shaped input (B, O, OH, OW) with weight
            // [O, C, KH, KW] read as [C_in, C_out] -> (B, C, H', W'), H' the transposed size.
            let (th, tw) = ((oh - 1) * s.0 + kh - 2 * p.0, (ow - 1) * s.1 + kw - 2 * p.1);
            let ts = [b, c, th, tw];
            let rt = Host::new(&rand_vec(seed + 4, ts.iter().product()), &ts);
            let bias_t = Host::new(&rand_vec(seed + 5, c), &[c]);
            let mut yt = vec![0.0; ts.iter().product()];
            let (mut dxt, mut dwt) = (vec![0.0; r.numel()], vec![0.0; wconv.numel()]);
            conv_taps(b, *o, c, (th, tw), (*kh, *kw), *s, *p, |t| {
                let [bz, oo, oy, ox, cc, ky, kx, iy, ix] = t;
                if oy >= oh || ox >= ow {
                    return;
                }
                let (xi, yi, wi) = (
                    flat(&ys, &[bz, oo, oy, ox]),
                    flat(&ts, &[bz, cc, iy, ix]),
                    flat(&ws, &[oo, cc, ky, kx]),
                );
                yt[yi] += r.data[xi] * wconv.data[wi];
                dxt[xi] += rt.data[yi] * wconv.data[wi];
                dwt[wi] += r.data[xi] * rt.data[yi];
            });
            for (k, v) in yt.iter_mut().enumerate() {
                *v += bias_t.data[(k / (th * tw)) % c];
            }
            let name = format!("conv_transpose2d {ys:?} w{ws:?} s{s:?} p{p:?}");
            let (xt, wt) = (
                upload(dev, &r).requires_grad(),
                upload(dev, &wconv).requires_grad(),
            );
            let got = xt.conv_transpose2d(&wt, Some(&upload(dev, &bias_t)), *s, *p);
            assert_eq!(got.shape(), ts.as_slice(), "{name}");
            assert_close(&name, &got.to_vec().unwrap(), &yt, Tol::ACCUM);
            got.mul(&upload(dev, &rt)).sum_all().backward().unwrap();
            for (what, t, want) in [("dx", &xt, &dxt), ("dw", &wt, &dwt)] {
                let g = t.grad().unwrap().to_vec().unwrap();
                assert_close(&format!("{name} {what}"), &g, want, Tol::ACCUM);
            }
        }
        if textures {
            assert!(
                dev.texture_copies() > copies,
                "no convolution read a texture"
            );
        }
    }
    dev.set_texture_operands(dev.caps().texture_operands);
    dev.set_cpu_shapes(dev.is_cpu());
}

/// An image past one flat texture layer (2^20 floats) and one that starts inside its buffer (the
/// second image of a batch): the texture path against the direct loop.
#[test]
fn convolution_texture_layers_and_offsets() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    dev.set_texture_operands(true);
    let xs = [2, 2, 540, 520]; // 561 600 floats per image, 1 123 200 in all: two layers
    let x = Host::new(&rand_vec(901, xs.iter().product()), &xs);
    let w = Host::new(&rand_vec(902, 3 * 2 * 9), &[3, 2, 3, 3]);
    let bias = Host::new(&rand_vec(903, 3), &[3]);
    let got = upload(dev, &x)
        .conv2d(&upload(dev, &w), Some(&upload(dev, &bias)), (1, 1), (1, 1))
        .to_vec()
        .unwrap();
    assert_close(
        "conv2d over two texture layers",
        &got,
        &conv_ref(&x, &w, Some(&bias), (1, 1), (1, 1)).data,
        Tol::ACCUM,
    );
    let second = Host {
        shape: vec![1, 2, 540, 520],
        data: x.data[2 * 540 * 520..].to_vec(),
    };
    let got = upload(dev, &x)
        .slice(0, 1, 2)
        .conv2d(&upload(dev, &w), None, (2, 2), (1, 1))
        .to_vec()
        .unwrap();
    assert_close(
        "conv2d of a batch's second image",
        &got,
        &conv_ref(&second, &w, None, (2, 2), (1, 1)).data,
        Tol::ACCUM,
    );
    // The row kernel (16 outputs, stride 1, rows of 520) over both layers and over the second
    // image alone, checked at every 11th output (the loop over all of them takes seconds).
    let w16 = Host::new(&rand_vec(904, 16 * 2 * 9), &[16, 2, 3, 3]);
    for (name, img, got) in [
        (
            "row conv2d over two texture layers",
            &x,
            upload(dev, &x).conv2d(&upload(dev, &w16), None, (1, 1), (1, 1)),
        ),
        (
            "row conv2d of a batch's second image",
            &second,
            (upload(dev, &x).slice(0, 1, 2)).conv2d(&upload(dev, &w16), None, (1, 1), (1, 1)),
        ),
    ] {
        let got = got.to_vec().unwrap();
        let shape = [img.shape[0], 16, 540, 520];
        let picks: Vec<usize> = (0..got.len()).step_by(11).collect();
        let want: Vec<f64> = picks
            .iter()
            .map(|&i| {
                let at = |d: usize| (i / shape[d + 1..].iter().product::<usize>()) % shape[d];
                let (bz, o, oy, ox) = (at(0), at(1), at(2), at(3));
                let mut acc = 0.0;
                for (c, ky, kx) in (0..2)
                    .flat_map(|c| (0..3).flat_map(move |ky| (0..3).map(move |kx| (c, ky, kx))))
                {
                    let (iy, ix) = (oy + ky, ox + kx);
                    if (1..=540).contains(&iy) && (1..=520).contains(&ix) {
                        acc += img.get(&[bz, c, iy - 1, ix - 1]) * w16.get(&[o, c, ky, kx]);
                    }
                }
                acc
            })
            .collect();
        let sampled: Vec<f32> = picks.iter().map(|&i| got[i]).collect();
        assert_close(name, &sampled, &want, Tol::ACCUM);
    }
    dev.set_texture_operands(dev.caps().texture_operands);
}

/// PyTorch ConvTranspose2d by scattering each input pixel through the kernel.
fn conv_t_ref(
    x: &Host,
    w: &Host,
    bias: Option<&Host>,
    s: (usize, usize),
    p: (usize, usize),
) -> Host {
    let (b, ci, h, wd) = (x.shape[0], x.shape[1], x.shape[2], x.shape[3]);
    let (co, kh, kw) = (w.shape[1], w.shape[2], w.shape[3]);
    let (fh, fw) = ((h - 1) * s.0 + kh, (wd - 1) * s.1 + kw);
    let (oh, ow) = (fh - 2 * p.0, fw - 2 * p.1);
    let mut full = vec![0.0; b * co * fh * fw];
    for bz in 0..b {
        for i in 0..ci {
            for y in 0..h {
                for xx in 0..wd {
                    let v = x.get(&[bz, i, y, xx]);
                    for o in 0..co {
                        for ky in 0..kh {
                            for kx in 0..kw {
                                full[((bz * co + o) * fh + y * s.0 + ky) * fw + xx * s.1 + kx] +=
                                    v * w.get(&[i, o, ky, kx]);
                            }
                        }
                    }
                }
            }
        }
    }
    Host::from_fn(&[b, co, oh, ow], |c| {
        full[((c[0] * co + c[1]) * fh + c[2] + p.0) * fw + c[3] + p.1]
            + bias.map_or(0.0, |bb| bb.data[c[1]])
    })
}

#[test]
fn conv2d_strides_padding_and_patch_embedding() {
    let Some(dev) = dev() else { return };
    let cases = [
        ([2, 3, 9, 11], [5, 3, 3, 3], (1, 1), (1, 1)),
        ([1, 4, 10, 7], [6, 4, 3, 3], (2, 2), (1, 1)),
        ([1, 3, 28, 42], [8, 3, 14, 14], (14, 14), (0, 0)),
        ([1, 5, 6, 6], [3, 5, 1, 1], (1, 1), (0, 0)),
        ([1, 2, 7, 9], [2, 2, 3, 2], (2, 1), (0, 1)),
    ];
    for (i, (xs, ws, s, p)) in cases.iter().enumerate() {
        let x = Host::new(&rand_vec(i as u64 + 40, xs.iter().product()), xs);
        let w = Host::new(&rand_vec(i as u64 + 50, ws.iter().product()), ws);
        let b = Host::new(&rand_vec(i as u64 + 60, ws[0]), &[ws[0]]);
        let got = upload(dev, &x).conv2d(&upload(dev, &w), Some(&upload(dev, &b)), *s, *p);
        let want = conv_ref(&x, &w, Some(&b), *s, *p);
        assert_eq!(got.shape(), want.shape.as_slice());
        assert_close(
            &format!("conv2d {xs:?} {ws:?} s{s:?} p{p:?}"),
            &got.to_vec().unwrap(),
            &want.data,
            Tol::ACCUM,
        );
    }
}

#[test]
fn conv_transpose2d_dpt_resamples() {
    let Some(dev) = dev() else { return };
    // DPT's x4 and x2 reassemble layers, and an odd padded case.
    let cases = [
        ([1, 3, 3, 5], [3, 2, 4, 4], (4, 4), (0, 0)),
        ([2, 4, 5, 3], [4, 4, 2, 2], (2, 2), (0, 0)),
        ([1, 2, 4, 4], [2, 3, 3, 3], (2, 2), (1, 1)),
    ];
    for (i, (xs, ws, s, p)) in cases.iter().enumerate() {
        let x = Host::new(&rand_vec(i as u64 + 70, xs.iter().product()), xs);
        let w = Host::new(&rand_vec(i as u64 + 80, ws.iter().product()), ws);
        let b = Host::new(&rand_vec(i as u64 + 90, ws[1]), &[ws[1]]);
        let got =
            upload(dev, &x).conv_transpose2d(&upload(dev, &w), Some(&upload(dev, &b)), *s, *p);
        let want = conv_t_ref(&x, &w, Some(&b), *s, *p);
        assert_eq!(got.shape(), want.shape.as_slice());
        assert_close(
            &format!("conv_transpose2d {xs:?} {ws:?}"),
            &got.to_vec().unwrap(),
            &want.data,
            Tol::ACCUM,
        );
    }
}

/// PyTorch `upsample_*` source index for output j: (index, fraction) per mode.
fn src_coord(
    j: usize,
    inp: usize,
    out: usize,
    scale: Option<f64>,
    align: bool,
    cubic: bool,
) -> f64 {
    if align {
        return if out > 1 {
            j as f64 * (inp as f64 - 1.0) / (out as f64 - 1.0)
        } else {
            0.0
        };
    }
    let r = scale.map_or(inp as f64 / out as f64, |s| 1.0 / s);
    let s = r * (j as f64 + 0.5) - 0.5;
    if cubic {
        s
    } else {
        s.max(0.0)
    }
}

fn cubic(t: f64) -> [f64; 4] {
    let a = -0.75;
    let c1 = |x: f64| ((a + 2.0) * x - (a + 3.0)) * x * x + 1.0;
    let c2 = |x: f64| ((a * x - 5.0 * a) * x + 8.0 * a) * x - 4.0 * a;
    [c2(t + 1.0), c1(t), c1(1.0 - t), c2(2.0 - t)]
}

fn interp_ref(x: &Host, mode: Interp, oh: usize, ow: usize, scale: Option<(f64, f64)>) -> Host {
    let (h, w) = (x.shape[2], x.shape[3]);
    Host::from_fn(&[x.shape[0], x.shape[1], oh, ow], |c| {
        let at = |yy: i64, xx: i64| {
            x.get(&[
                c[0],
                c[1],
                yy.clamp(0, h as i64 - 1) as usize,
                xx.clamp(0, w as i64 - 1) as usize,
            ])
        };
        match mode {
            Interp::Nearest => {
                let ry = scale.map_or(h as f32 / oh as f32, |s| (1.0 / s.0) as f32);
                let rx = scale.map_or(w as f32 / ow as f32, |s| (1.0 / s.1) as f32);
                at(
                    (c[2] as f32 * ry).floor() as i64,
                    (c[3] as f32 * rx).floor() as i64,
                )
            }
            Interp::Bilinear { align_corners } => {
                let sy = src_coord(c[2], h, oh, scale.map(|s| s.0), align_corners, false);
                let sx = src_coord(c[3], w, ow, scale.map(|s| s.1), align_corners, false);
                let (y0, x0) = (sy.floor() as i64, sx.floor() as i64);
                let (ly, lx) = (sy - y0 as f64, sx - x0 as f64);
                let y1 = (y0 + 1).min(h as i64 - 1);
                let x1 = (x0 + 1).min(w as i64 - 1);
                (1.0 - ly) * ((1.0 - lx) * at(y0, x0) + lx * at(y0, x1))
                    + ly * ((1.0 - lx) * at(y1, x0) + lx * at(y1, x1))
            }
            Interp::Bicubic { align_corners } => {
                let sy = src_coord(c[2], h, oh, scale.map(|s| s.0), align_corners, true);
                let sx = src_coord(c[3], w, ow, scale.map(|s| s.1), align_corners, true);
                let (y0, x0) = (sy.floor() as i64, sx.floor() as i64);
                let (wy, wx) = (cubic(sy - y0 as f64), cubic(sx - x0 as f64));
                let mut acc = 0.0;
                for (i, wyi) in wy.iter().enumerate() {
                    for (j, wxj) in wx.iter().enumerate() {
                        acc += wyi * wxj * at(y0 - 1 + i as i64, x0 - 1 + j as i64);
                    }
                }
                acc
            }
            Interp::BicubicAntialias => unreachable!("checked against PyTorch in torch_golden.rs"),
        }
    })
}

#[test]
fn interpolate_modes_and_size_semantics() {
    let Some(dev) = dev() else { return };
    let x = Host::new(&rand_vec(100, 2 * 3 * 7 * 9), &[2, 3, 7, 9]);
    let modes = [
        Interp::Nearest,
        Interp::Bilinear {
            align_corners: false,
        },
        Interp::Bilinear {
            align_corners: true,
        },
        Interp::Bicubic {
            align_corners: false,
        },
        Interp::Bicubic {
            align_corners: true,
        },
    ];
    for mode in modes {
        for (oh, ow) in [(14, 18), (5, 4), (7, 20), (1, 1), (13, 9)] {
            let got = upload(dev, &x)
                .interpolate(mode, Resize::Size(oh, ow))
                .unwrap();
            let want = interp_ref(&x, mode, oh, ow, None);
            assert_close(
                &format!("{mode:?} to {oh}x{ow}"),
                &got.to_vec().unwrap(),
                &want.data,
                Tol::ACCUM,
            );
        }
    }
}

#[test]
fn interpolate_scale_factor_semantics_of_dinov2_position_embeddings() {
    let Some(dev) = dev() else { return };
    // DINOv2 interpolates its 37x37 grid by scale_factor ((h0 + 0.1) / 37, (w0 + 0.1) / 37): the output
    // is floor(37 s) and the source coordinate uses 1/s, not 37/out.
    let x = Host::new(&rand_vec(101, 4 * 37 * 37), &[1, 4, 37, 37]);
    let (sh, sw) = (21.1 / 37.0, 38.1 / 37.0);
    let got = upload(dev, &x)
        .interpolate(
            Interp::Bicubic {
                align_corners: false,
            },
            Resize::Scale(sh, sw),
        )
        .unwrap();
    assert_eq!(got.shape(), [1, 4, 21, 38]);
    let want = interp_ref(
        &x,
        Interp::Bicubic {
            align_corners: false,
        },
        21,
        38,
        Some((sh, sw)),
    );
    assert_close(
        "bicubic scale_factor",
        &got.to_vec().unwrap(),
        &want.data,
        Tol::ACCUM,
    );
    // With the size form the values differ (the reason the two semantics exist).
    let by_size = upload(dev, &x)
        .interpolate(
            Interp::Bicubic {
                align_corners: false,
            },
            Resize::Size(21, 38),
        )
        .unwrap()
        .to_vec()
        .unwrap();
    let diff = by_size
        .iter()
        .zip(&want.data)
        .map(|(a, b)| (*a as f64 - b).abs())
        .fold(0.0, f64::max);
    assert!(
        diff > 1e-3,
        "size and scale_factor semantics should differ, max diff {diff}"
    );
    for mode in [
        Interp::Nearest,
        Interp::Bilinear {
            align_corners: false,
        },
    ] {
        let got = upload(dev, &x)
            .interpolate(mode, Resize::Scale(0.6, 1.3))
            .unwrap();
        let want = interp_ref(&x, mode, 22, 48, Some((0.6, 1.3)));
        assert_close(
            &format!("{mode:?} scale_factor"),
            &got.to_vec().unwrap(),
            &want.data,
            Tol::ACCUM,
        );
    }
}

/// The ReLU and residual epilogues on the convolution kernels: 8-, 16- and 32-channel blocks,
/// a stride-2 case, both read paths.
#[test]
fn relu_and_residual_epilogues_match_loops() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    let cases = [
        ([2, 5, 9, 11], 6, (1, 1)),
        ([2, 3, 6, 10], 20, (1, 1)),
        ([1, 4, 10, 7], 37, (2, 2)),
        // Rows of a multiple of 4: the row kernel with 16- and 32-channel blocks.
        ([2, 3, 6, 12], 20, (1, 1)),
        ([1, 5, 4, 16], 33, (1, 1)),
    ];
    for textures in [true, false] {
        dev.set_texture_operands(textures);
        for (i, (xs, o, s)) in cases.iter().enumerate() {
            let c = xs[1];
            let seed = 400 + 10 * i as u64;
            let x = Host::new(&rand_vec(seed, xs.iter().product()), xs);
            let w = Host::new(&rand_vec(seed + 1, o * c * 9), &[*o, c, 3, 3]);
            let bias = Host::new(&rand_vec(seed + 2, *o), &[*o]);
            let want = conv_ref(&x, &w, Some(&bias), *s, (1, 1));
            let res = Host::new(&rand_vec(seed + 3, want.numel()), &want.shape);
            let (gx, gw, gb) = (upload(dev, &x), upload(dev, &w), upload(dev, &bias));
            let what =
                |e: &str| format!("conv2d {e} {xs:?} -> {o} stride {s:?} textures={textures}");
            let relu = gx.conv2d_relu(&gw, Some(&gb), *s, (1, 1)).to_vec().unwrap();
            assert_close(
                &what("relu"),
                &relu,
                &want.map(|v| v.max(0.0)).data,
                Tol::ACCUM,
            );
            let sum = gx
                .conv2d_residual(&gw, Some(&gb), *s, (1, 1), &upload(dev, &res))
                .to_vec()
                .unwrap();
            assert_close(&what("residual"), &sum, &plus(&want, &res), Tol::ACCUM);
        }
    }
    dev.set_texture_operands(dev.caps().texture_operands);
}

#[test]
fn pointwise_convolutions_in_inference_match_loops_and_the_direct_kernel() {
    let Some(dev) = dev() else { return };
    let _paths = PATHS.lock().unwrap_or_else(|e| e.into_inner());
    // 1x1, stride 1, no padding, channels and pixels multiples of 4: without a gradient these run
    // as products on CPU adapters (bias, ReLU and residual as elementwise nodes after them).
    for (i, (xs, o)) in [([2, 8, 6, 10], 5), ([1, 12, 4, 4], 33), ([3, 4, 2, 6], 1)]
        .iter()
        .enumerate()
    {
        let c = xs[1];
        let seed = 500 + 10 * i as u64;
        let x = Host::new(&rand_vec(seed, xs.iter().product()), xs);
        let w = Host::new(&rand_vec(seed + 1, o * c), &[*o, c, 1, 1]);
        let bias = Host::new(&rand_vec(seed + 2, *o), &[*o]);
        let want = conv_ref(&x, &w, Some(&bias), (1, 1), (0, 0));
        let res = Host::new(&rand_vec(seed + 3, want.numel()), &want.shape);
        let (gx, gw, gb, gr) = (
            upload(dev, &x),
            upload(dev, &w),
            upload(dev, &bias),
            upload(dev, &res),
        );
        let what = |e: &str| format!("1x1 conv2d {e} {xs:?} -> {o}");
        let run = |grad: bool| {
            let _g = (!grad).then(dino_sd::no_grad);
            let x = if grad { gx.requires_grad() } else { gx.clone() };
            let one = (1, 1);
            [
                x.conv2d(&gw, Some(&gb), one, (0, 0)),
                x.conv2d_relu(&gw, Some(&gb), one, (0, 0)),
                x.conv2d_residual(&gw, Some(&gb), one, (0, 0), &gr),
            ]
            .map(|t| t.to_vec().unwrap())
        };
        let relu = want.map(|v| v.max(0.0)).data;
        let with_res = plus(&want, &res);
        let direct = run(true);
        for (name, got) in ["plain", "relu", "residual"].iter().zip(run(false)) {
            let (reference, kernel) = match *name {
                "plain" => (&want.data, &direct[0]),
                "relu" => (&relu, &direct[1]),
                _ => (&with_res, &direct[2]),
            };
            assert_close(&what(name), &got, reference, Tol::ACCUM);
            let kernel: Vec<f64> = kernel.iter().map(|&v| v as f64).collect();
            assert_close(
                &what(&format!("{name} vs the direct kernel")),
                &got,
                &kernel,
                Tol::ACCUM,
            );
        }
    }
}
