//! The image-processing helpers the reference corruptions call, reproduced with their border rules:
//! scipy.ndimage `gaussian_filter` (as skimage.filters.gaussian wraps it), `zoom(order=1)` and
//! `map_coordinates(order=1, mode='reflect')`; OpenCV `GaussianBlur` and `filter2D`
//! (BORDER_REFLECT_101); imagecorruptions' `clipped_zoom`, `shift` and `_motion_blur`.
//!
//! Shapes: an [`Img`] is H x W x C, row-major HWC, f64 (the NumPy arrays of the reference).

use super::Img;

/// How a filter reads past the edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Border {
    /// scipy 'nearest': aaa|abcd|ddd.
    Nearest,
    /// scipy 'reflect' (half-sample symmetric): dcba|abcd|dcba.
    Reflect,
    /// OpenCV BORDER_REFLECT_101, scipy 'mirror': dcb|abcd|cba.
    Reflect101,
}

/// The in-range index that `i` reads under `border` for an axis of length `n`.
pub fn border_index(i: isize, n: usize, border: Border) -> usize {
    let n = n as isize;
    if (0..n).contains(&i) {
        return i as usize;
    }
    let j = match border {
        Border::Nearest => i.clamp(0, n - 1),
        Border::Reflect => {
            let p = i.rem_euclid(2 * n);
            if p < n {
                p
            } else {
                2 * n - 1 - p
            }
        }
        Border::Reflect101 if n == 1 => 0,
        Border::Reflect101 => {
            let p = i.rem_euclid(2 * n - 2);
            if p < n {
                p
            } else {
                2 * n - 2 - p
            }
        }
    };
    j as usize
}

/// scipy `_gaussian_kernel1d(sigma, 0, radius)` with radius = int(truncate * sigma + 0.5).
pub fn gaussian_kernel1d(sigma: f64, truncate: f64) -> Vec<f64> {
    let radius = (truncate * sigma + 0.5) as i64;
    let s2 = sigma * sigma;
    let phi: Vec<f64> = (-radius..=radius)
        .map(|x| (-0.5 / s2 * (x * x) as f64).exp())
        .collect();
    let sum: f64 = phi.iter().sum();
    phi.iter().map(|p| p / sum).collect()
}

/// scipy `correlate1d` with a symmetric odd kernel along `axis` (0 = rows, 1 = columns).
pub fn correlate_axis(img: &Img, axis: usize, k: &[f64], border: Border) -> Img {
    let r = (k.len() / 2) as isize;
    let (h, w, c) = (img.h, img.w, img.c);
    let mut out = Img::zeros(h, w, c);
    for y in 0..h {
        for x in 0..w {
            for ch in 0..c {
                let at = |d: isize| -> f64 {
                    let (yy, xx) = if axis == 0 {
                        (border_index(y as isize + d, h, border), x)
                    } else {
                        (y, border_index(x as isize + d, w, border))
                    };
                    img.get(yy, xx, ch)
                };
                let mut acc = at(0) * k[r as usize];
                for j in 1..=r {
                    acc += (at(j) + at(-j)) * k[(r + j) as usize];
                }
                out.set(y, x, ch, acc);
            }
        }
    }
    out
}

/// skimage `gaussian(image, sigma=(sy, sx), mode, truncate, channel_axis=-1)`: scipy
/// `gaussian_filter` over the two spatial axes in order, skipping a zero sigma.
pub fn gaussian(img: &Img, sigma_y: f64, sigma_x: f64, border: Border, truncate: f64) -> Img {
    let mut out = img.clone();
    for (axis, s) in [(0, sigma_y), (1, sigma_x)] {
        if s > 1e-15 {
            out = correlate_axis(&out, axis, &gaussian_kernel1d(s, truncate), border);
        }
    }
    out
}

/// OpenCV `getGaussianKernel(n, sigma, CV_32F)`.
fn cv_gaussian_kernel(n: usize, sigma: f64) -> Vec<f64> {
    let scale2x = -0.5 / (sigma * sigma);
    let t: Vec<f32> = (0..n)
        .map(|i| {
            let x = i as f64 - (n as f64 - 1.0) * 0.5;
            (scale2x * x * x).exp() as f32
        })
        .collect();
    let sum = 1.0 / t.iter().map(|&v| v as f64).sum::<f64>();
    t.iter().map(|&v| (v as f64 * sum) as f32 as f64).collect()
}

/// OpenCV `GaussianBlur(src, (n, n), sigma)` on one float32 plane, BORDER_REFLECT_101.
pub fn cv_gaussian_blur(plane: &Img, n: usize, sigma: f64) -> Img {
    let k = cv_gaussian_kernel(n, sigma);
    let rows = correlate_axis(plane, 1, &k, Border::Reflect101);
    let mut out = correlate_axis(&rows, 0, &k, Border::Reflect101);
    out.v.iter_mut().for_each(|v| *v = *v as f32 as f64);
    out
}

/// OpenCV `filter2D(src, -1, kernel)` per channel: correlation, anchor at the centre,
/// BORDER_REFLECT_101. `kernel` is one square plane.
pub fn filter2d(img: &Img, kernel: &Img) -> Img {
    let (kh, kw) = (kernel.h as isize, kernel.w as isize);
    let mut out = Img::zeros(img.h, img.w, img.c);
    for y in 0..img.h {
        for x in 0..img.w {
            for ch in 0..img.c {
                let mut acc = 0.0;
                for i in 0..kh {
                    let yy = border_index(y as isize + i - kh / 2, img.h, Border::Reflect101);
                    for j in 0..kw {
                        let xx = border_index(x as isize + j - kw / 2, img.w, Border::Reflect101);
                        acc += img.get(yy, xx, ch) * kernel.get(i as usize, j as usize, 0);
                    }
                }
                out.set(y, x, ch, acc);
            }
        }
    }
    out
}

/// Per output index along one axis: the two source indices and the weight of the second, for
/// scipy `zoom(order=1, grid_mode=False)`: source = o * (in - 1) / (out - 1).
fn zoom_taps(n_in: usize, n_out: usize) -> Vec<(usize, usize, f64)> {
    let ratio = if n_out > 1 {
        (n_in as f64 - 1.0) / (n_out as f64 - 1.0)
    } else {
        1.0
    };
    (0..n_out)
        .map(|o| {
            let cc = (o as f64 * ratio).min(n_in as f64 - 1.0);
            let i0 = cc.floor() as usize;
            (i0, (i0 + 1).min(n_in - 1), cc - i0 as f64)
        })
        .collect()
}

/// scipy `zoom(img, (zy, zx, 1), order=1)` to an output of `out_h` x `out_w`.
pub fn zoom_bilinear(img: &Img, out_h: usize, out_w: usize) -> Img {
    let (ty, tx) = (zoom_taps(img.h, out_h), zoom_taps(img.w, out_w));
    let mut out = Img::zeros(out_h, out_w, img.c);
    for (y, &(y0, y1, fy)) in ty.iter().enumerate() {
        for (x, &(x0, x1, fx)) in tx.iter().enumerate() {
            for ch in 0..img.c {
                let v = (1.0 - fy) * ((1.0 - fx) * img.get(y0, x0, ch) + fx * img.get(y0, x1, ch))
                    + fy * ((1.0 - fx) * img.get(y1, x0, ch) + fx * img.get(y1, x1, ch));
                out.set(y, x, ch, v);
            }
        }
    }
    out
}

/// Python's `round` (half to even) as scipy uses for the zoomed shape.
fn round_half_even(v: f64) -> usize {
    let r = v.round();
    let r = if (v - v.trunc()).abs() == 0.5 && r % 2.0 != 0.0 {
        r - v.signum()
    } else {
        r
    };
    r as usize
}

/// imagecorruptions `clipped_zoom`: crop the centre 1/z of each side, zoom it by z (bilinear).
/// The result is at least H x W; callers crop `[:H, :W]`.
pub fn clipped_zoom(img: &Img, z: f64) -> Img {
    let ch0 = (img.h as f64 / z).ceil() as usize;
    let top0 = (img.h - ch0) / 2;
    let ch1 = (img.w as f64 / z).ceil() as usize;
    let top1 = (img.w - ch1) / 2;
    let crop = img.crop(top0, top1, ch0, ch1);
    zoom_bilinear(
        &crop,
        round_half_even(ch0 as f64 * z),
        round_half_even(ch1 as f64 * z),
    )
}

/// imagecorruptions `_motion_blur`: a sum of edge-clamped shifted copies along `angle` degrees,
/// weighted by a one-sided Gaussian of `2 radius + 1` taps.
pub fn motion_blur(img: &Img, radius: usize, sigma: f64, angle: f64) -> Img {
    let width = 2 * radius + 1;
    let g: Vec<f64> = (0..width)
        .map(|x| {
            (-((x * x) as f64) / (2.0 * sigma * sigma)).exp()
                / ((2.0 * std::f64::consts::PI).sqrt() * sigma)
        })
        .collect();
    let z: f64 = g.iter().sum();
    let (sy, sx) = (
        width as f64 * angle.to_radians().sin(),
        width as f64 * angle.to_radians().cos(),
    );
    let hyp = sy.hypot(sx);
    let mut out = Img::zeros(img.h, img.w, img.c);
    for (i, gi) in g.iter().enumerate() {
        let dy = -((i as f64 * sy / hyp) - 0.5).ceil() as isize;
        let dx = -((i as f64 * sx / hyp) - 0.5).ceil() as isize;
        if dy.unsigned_abs() >= img.h || dx.unsigned_abs() >= img.w {
            break;
        }
        let k = gi / z;
        for y in 0..img.h {
            let yy = border_index(y as isize - dy, img.h, Border::Nearest);
            for x in 0..img.w {
                let xx = border_index(x as isize - dx, img.w, Border::Nearest);
                for ch in 0..img.c {
                    let v = out.get(y, x, ch) + k * img.get(yy, xx, ch);
                    out.set(y, x, ch, v);
                }
            }
        }
    }
    out
}

/// scipy `map_coordinate` for mode='reflect': folds a coordinate into the half-sample
/// symmetric domain.
fn reflect_coordinate(c: f64, n: usize) -> f64 {
    let (len, sz2) = (n as f64, 2.0 * n as f64);
    if n <= 1 {
        return 0.0;
    }
    if c < 0.0 {
        let c = if c < -sz2 {
            sz2 * (-c / sz2).trunc() + c
        } else {
            c
        };
        if c < -len {
            c + sz2
        } else {
            (if c > -1e-15 { 1e-15 } else { -c }) - 1.0
        }
    } else if c > len - 1.0 {
        let c = c - sz2 * (c / sz2).trunc();
        if c >= len {
            sz2 - c - 1.0
        } else {
            c
        }
    } else {
        c
    }
}

/// scipy `map_coordinates(img, (y, x, ch), order=1, mode='reflect')` at one point.
pub fn sample_reflect(img: &Img, y: f64, x: f64, ch: usize) -> f64 {
    let (cy, cx) = (reflect_coordinate(y, img.h), reflect_coordinate(x, img.w));
    let (y0, x0) = (cy.floor(), cx.floor());
    let (fy, fx) = (cy - y0, cx - x0);
    let yi = |d: isize| border_index(y0 as isize + d, img.h, Border::Reflect);
    let xi = |d: isize| border_index(x0 as isize + d, img.w, Border::Reflect);
    (1.0 - fy) * ((1.0 - fx) * img.get(yi(0), xi(0), ch) + fx * img.get(yi(0), xi(1), ch))
        + fy * ((1.0 - fx) * img.get(yi(1), xi(0), ch) + fx * img.get(yi(1), xi(1), ch))
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Values printed by scipy 1.17.1 `map_coordinates([0, 1, 4, 9, 16], ..., order=1, mode='reflect')`.
    #[test]
    fn reflect_sampling_matches_scipy() {
        let a = Img {
            h: 1,
            w: 5,
            c: 1,
            v: vec![0.0, 1.0, 4.0, 9.0, 16.0],
        };
        let cs = [-2.6, -1.2, -0.7, -0.3, 0.5, 3.6, 4.3, 5.2, 6.5, 9.6, 11.2];
        let want = [2.8, 0.2, 0.0, 0.0, 0.5, 13.2, 16.0, 14.6, 6.5, 0.0, 1.6];
        for (c, w) in cs.iter().zip(want) {
            assert!((sample_reflect(&a, 0.0, *c, 0) - w).abs() < 1e-9, "at {c}");
        }
    }

    /// scipy `zoom(arange(5), 1.5, order=1)` = 8 samples at o * 4 / 7.
    #[test]
    fn zoom_is_align_corners() {
        let a = Img {
            h: 5,
            w: 1,
            c: 1,
            v: (0..5).map(|v| v as f64).collect(),
        };
        let z = zoom_bilinear(&a, 8, 1);
        assert!((z.v[1] - 4.0 / 7.0).abs() < 1e-12 && z.v[7] == 4.0);
    }
}
