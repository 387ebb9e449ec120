//! Convolution, transposed convolution and interpolation against naive references written from
//! PyTorch's definitions (direct 2-D loops, not the separable tables the engine uses).

mod common;
use common::*;
use dino_sd::{Interp, Resize};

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

/// A conv whose columns exceed the binding limit is computed in chunks of images or bands of output
/// rows (`conv2d_banded` with a tiny byte budget here); values and gradients match the reference.
#[test]
fn conv2d_split_into_image_chunks_and_row_bands_matches_reference() {
    let Some(dev) = dev() else { return };
    let cases = [
        ([3, 3, 9, 11], [4, 3, 3, 3], (1, 1), (1, 1)),
        ([2, 2, 10, 7], [3, 2, 3, 3], (2, 2), (1, 1)),
        ([1, 2, 7, 9], [2, 2, 3, 2], (2, 1), (0, 1)),
    ];
    for (i, (xs, ws, s, p)) in cases.iter().enumerate() {
        let x = Host::new(&rand_vec(i as u64 + 70, xs.iter().product()), xs);
        let w = Host::new(&rand_vec(i as u64 + 80, ws.iter().product()), ws);
        let b = Host::new(&rand_vec(i as u64 + 90, ws[0]), &[ws[0]]);
        let want = conv_ref(&x, &w, Some(&b), *s, *p);
        let ow = want.shape[3];
        let row = (4 * ws[1] * ws[2] * ws[3] * ow) as u64; // bytes of one output row's columns
                                                           // Budgets: two images' rows, one image's rows minus one (row bands), and a single row.
        for budget in [
            row * 2 * want.shape[2] as u64,
            row * (want.shape[2] as u64 - 1),
            row,
        ] {
            let (xt, wt) = (
                upload(dev, &x).requires_grad(),
                upload(dev, &w).requires_grad(),
            );
            let got = xt.conv2d_banded(&wt, Some(&upload(dev, &b)), *s, *p, budget);
            assert_eq!(got.shape(), want.shape.as_slice());
            assert_close(
                &format!("banded conv2d {xs:?} budget {budget}"),
                &got.to_vec().unwrap(),
                &want.data,
                Tol::ACCUM,
            );
            got.mul(&got).sum_all().backward().unwrap();
            let (x2, w2) = (
                upload(dev, &x).requires_grad(),
                upload(dev, &w).requires_grad(),
            );
            let whole = x2.conv2d_banded(&w2, Some(&upload(dev, &b)), *s, *p, u64::MAX);
            whole.mul(&whole).sum_all().backward().unwrap();
            for (name, a, e) in [("dx", &xt, &x2), ("dw", &wt, &w2)] {
                let expected: Vec<f64> = e
                    .grad()
                    .unwrap()
                    .to_vec()
                    .unwrap()
                    .into_iter()
                    .map(f64::from)
                    .collect();
                assert_close(
                    &format!("banded conv2d {name} budget {budget}"),
                    &a.grad().unwrap().to_vec().unwrap(),
                    &expected,
                    Tol::LOOSE,
                );
            }
        }
    }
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
