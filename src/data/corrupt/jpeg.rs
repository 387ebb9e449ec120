//! imagecorruptions `jpeg_compression` (Pillow `save(..., 'JPEG', quality=q)` then `open`) as a
//! pixel-domain round trip through libjpeg's lossy steps, since the `image` crate's encoder keeps
//! full-resolution chroma (4:4:4) and lands 22-26 dB away from Pillow's output. The entropy
//! coding is lossless and skipped; what libjpeg(-turbo) 2.x / 3.x does to the pixels with Pillow's
//! defaults is reproduced:
//! * `jccolor.c` RGB -> YCbCr in 16-bit fixed point;
//! * 4:2:0 chroma: `jcsample.c` `h2v2_downsample` (2 x 2 mean with alternating bias 1, 2), edges
//!   replicated to whole 16 x 16 MCUs;
//! * `jcparam.c` `jpeg_set_quality(q, force_baseline=TRUE)`: the Annex K tables scaled by
//!   5000 / q (q < 50) or 200 - 2q, clamped to 1..255;
//! * 8 x 8 DCT, quantisation rounding half away from zero (`jcdctmgr.c`), dequantisation and the
//!   inverse DCT (float here, where libjpeg uses its accurate integer ISLOW version: an occasional
//!   +-1 in a sample);
//! * `jdsample.c` `h2v2_fancy_upsample` (triangle filter) and `jdcolor.c` YCbCr -> RGB.
//!
//! Shapes: planes are H x W (luma) and ceil(H/2) x ceil(W/2) (chroma), padded to blocks.

/// ITU-T T.81 Annex K.1 luminance quantisation table (row-major).
const LUMA_Q: [u32; 64] = [
    16, 11, 10, 16, 24, 40, 51, 61, 12, 12, 14, 19, 26, 58, 60, 55, 14, 13, 16, 24, 40, 57, 69, 56,
    14, 17, 22, 29, 51, 87, 80, 62, 18, 22, 37, 56, 68, 109, 103, 77, 24, 35, 55, 64, 81, 104, 113,
    92, 49, 64, 78, 87, 103, 121, 120, 101, 72, 92, 95, 98, 112, 100, 103, 99,
];
/// ITU-T T.81 Annex K.1 chrominance quantisation table (row-major).
const CHROMA_Q: [u32; 64] = [
    17, 18, 24, 47, 99, 99, 99, 99, 18, 21, 26, 66, 99, 99, 99, 99, 24, 26, 56, 99, 99, 99, 99, 99,
    47, 66, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
    99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99, 99,
];

/// A plane of 8-bit samples as i32, padded to `w x h`.
struct Plane {
    w: usize,
    h: usize,
    v: Vec<i32>,
}

/// `jpeg_quality_scaling` + `jpeg_add_quant_table(force_baseline = TRUE)`.
fn scaled_table(base: &[u32; 64], quality: u8) -> [f64; 64] {
    let q = quality.clamp(1, 100) as u32;
    let scale = if q < 50 { 5000 / q } else { 200 - 2 * q };
    base.map(|b| ((b * scale + 50) / 100).clamp(1, 255) as f64)
}

/// `FIX(x)` of libjpeg: x in 16-bit fixed point.
fn fix(x: f64) -> i64 {
    (x * 65536.0 + 0.5) as i64
}

/// `rgb_ycc_convert`: Y, Cb, Cr planes, edge-replicated to `pw x ph`.
fn rgb_to_ycc(img: &image::RgbImage, pw: usize, ph: usize) -> [Plane; 3] {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let half = 1i64 << 15;
    let off = 128i64 << 16;
    let mut planes = [0, 1, 2].map(|_| Plane {
        w: pw,
        h: ph,
        v: vec![0; pw * ph],
    });
    for y in 0..ph {
        for x in 0..pw {
            let p = img.get_pixel(x.min(w - 1) as u32, y.min(h - 1) as u32);
            let (r, g, b) = (p[0] as i64, p[1] as i64, p[2] as i64);
            let yy = (fix(0.299) * r + fix(0.587) * g + fix(0.114) * b + half) >> 16;
            let cb = (-fix(0.16874) * r - fix(0.33126) * g + fix(0.5) * b + off + half - 1) >> 16;
            let cr = (fix(0.5) * r - fix(0.41869) * g - fix(0.08131) * b + off + half - 1) >> 16;
            for (plane, v) in planes.iter_mut().zip([yy, cb, cr]) {
                plane.v[y * pw + x] = v as i32;
            }
        }
    }
    planes
}

/// `h2v2_downsample`: 2 x 2 means with the bias alternating 1, 2 along each row.
fn downsample(p: &Plane) -> Plane {
    let (w, h) = (p.w / 2, p.h / 2);
    let mut out = Plane {
        w,
        h,
        v: vec![0; w * h],
    };
    for y in 0..h {
        for x in 0..w {
            let at = |yy: usize, xx: usize| p.v[yy * p.w + xx];
            let sum = at(2 * y, 2 * x)
                + at(2 * y, 2 * x + 1)
                + at(2 * y + 1, 2 * x)
                + at(2 * y + 1, 2 * x + 1);
            out.v[y * w + x] = (sum + 1 + (x as i32 & 1)) >> 2;
        }
    }
    out
}

/// cos((2x + 1) u pi / 16) * C(u) / 2, the orthonormal 8-point DCT basis.
fn basis() -> [[f64; 8]; 8] {
    let mut b = [[0.0; 8]; 8];
    for (u, row) in b.iter_mut().enumerate() {
        let cu = if u == 0 {
            std::f64::consts::FRAC_1_SQRT_2
        } else {
            1.0
        };
        for (x, v) in row.iter_mut().enumerate() {
            *v = cu / 2.0 * ((2 * x + 1) as f64 * u as f64 * std::f64::consts::PI / 16.0).cos();
        }
    }
    b
}

/// Quantises and reconstructs every 8 x 8 block of `p` in place (level shift 128).
fn quantise_blocks(p: &mut Plane, table: &[f64; 64], b: &[[f64; 8]; 8]) {
    for by in (0..p.h).step_by(8) {
        for bx in (0..p.w).step_by(8) {
            let s = |y: usize, x: usize| p.v[(by + y) * p.w + bx + x] as f64 - 128.0;
            let mut q = [0.0; 64];
            for u in 0..8 {
                for v in 0..8 {
                    let mut acc = 0.0;
                    (0..8).for_each(|y| (0..8).for_each(|x| acc += b[u][y] * b[v][x] * s(y, x)));
                    let t = table[u * 8 + v];
                    // Rounding half away from zero, as jcdctmgr's integer divide does.
                    q[u * 8 + v] = ((acc / t).abs() + 0.5).floor().copysign(acc) * t;
                }
            }
            for y in 0..8 {
                for x in 0..8 {
                    let mut acc = 0.0;
                    (0..8)
                        .for_each(|u| (0..8).for_each(|v| acc += b[u][y] * b[v][x] * q[u * 8 + v]));
                    p.v[(by + y) * p.w + bx + x] = ((acc + 128.0).round() as i32).clamp(0, 255);
                }
            }
        }
    }
}

/// `h2v2_fancy_upsample`: triangle filter, 3/4 nearer + 1/4 farther, edges replicated.
fn fancy_upsample(p: &Plane, w: usize, h: usize) -> Vec<i32> {
    let at = |y: isize, x: usize| p.v[(y.clamp(0, p.h as isize - 1) as usize) * p.w + x];
    let mut out = vec![0; w * h];
    for oy in 0..h {
        let (y, other) = ((oy / 2) as isize, if oy % 2 == 0 { -1 } else { 1 });
        let col = |x: usize| at(y, x) * 3 + at(y + other, x);
        for ox in 0..w {
            let x = ox / 2;
            let this = col(x);
            out[oy * w + ox] = if ox % 2 == 0 {
                if x == 0 {
                    (this * 4 + 8) >> 4
                } else {
                    (this * 3 + col(x - 1) + 8) >> 4
                }
            } else if x + 1 >= p.w {
                (this * 4 + 7) >> 4
            } else {
                (this * 3 + col(x + 1) + 7) >> 4
            };
        }
    }
    out
}

/// `ycc_rgb_convert` with libjpeg's fixed-point tables.
fn ycc_to_rgb(y: i32, cb: i32, cr: i32) -> [u8; 3] {
    let half = 1i64 << 15;
    let (cb, cr) = ((cb - 128) as i64, (cr - 128) as i64);
    let r = y as i64 + ((fix(1.40200) * cr + half) >> 16);
    let g = y as i64 + ((-fix(0.34414) * cb - fix(0.71414) * cr + half) >> 16);
    let b = y as i64 + ((fix(1.77200) * cb + half) >> 16);
    [r, g, b].map(|v| v.clamp(0, 255) as u8)
}

/// The pixels Pillow gets back from a quality-`quality` JPEG of `img`.
pub fn round_trip(img: &image::RgbImage, quality: u8) -> image::RgbImage {
    let (w, h) = (img.width() as usize, img.height() as usize);
    let (pw, ph) = (w.div_ceil(16) * 16, h.div_ceil(16) * 16);
    let [mut luma, cb, cr] = rgb_to_ycc(img, pw, ph);
    let b = basis();
    quantise_blocks(&mut luma, &scaled_table(&LUMA_Q, quality), &b);
    let chroma_table = scaled_table(&CHROMA_Q, quality);
    let chroma = [cb, cr].map(|c| {
        let mut d = downsample(&c);
        quantise_blocks(&mut d, &chroma_table, &b);
        // The decoder sees only the image's own chroma samples, ceil(W/2) x ceil(H/2).
        let (cw, chh) = (w.div_ceil(2), h.div_ceil(2));
        let v = (0..chh)
            .flat_map(|y| d.v[y * d.w..y * d.w + cw].to_vec())
            .collect();
        fancy_upsample(&Plane { w: cw, h: chh, v }, w, h)
    });
    image::RgbImage::from_fn(w as u32, h as u32, |x, y| {
        let i = y as usize * w + x as usize;
        image::Rgb(ycc_to_rgb(
            luma.v[y as usize * pw + x as usize],
            chroma[0][i],
            chroma[1][i],
        ))
    })
}
