//! Frost, after imagecorruptions 1.1.2 `frost`: `clip(c0 * x + c1 * frost, 0, 255)` with the
//! reference's (c0, c1) table and its first draw `randint(5)` choosing one of five frost looks.
//!
//! The reference blends a random crop of one of five frost photographs shipped with the package
//! (`frost/frost1.png` ... `frost5.jpg`). We ship no photographs: the frost layer is generated
//! procedurally (fractal value noise for the patchy rime plus short bright needle strokes for
//! crystals, lightly smoothed), then given the channel means and standard deviations measured on
//! the photograph the draw picked (`FROST_LOOKS`, measured with OpenCV 4.x / NumPy over the whole
//! photograph, RGB order). So the brightness and tint change matches the peer on average; the
//! texture itself does not.
//!
//! Shapes: the layer is H x W x 3 in 0..255, like the reference's cropped photograph.

use super::filters::{gaussian, Border};
use super::rng::Rng;
use super::Img;
use image::RgbImage;

/// imagecorruptions `frost`: (image weight, frost weight).
pub const FROST: [(f64, f64); 5] = [(1.0, 0.4), (0.8, 0.6), (0.7, 0.7), (0.65, 0.7), (0.6, 0.75)];

/// Per photograph frost1..frost5: RGB mean and RGB standard deviation (0..255).
pub const FROST_LOOKS: [([f64; 3], [f64; 3]); 5] = [
    ([77.7, 149.1, 165.7], [26.9, 16.5, 15.3]),
    ([200.8, 205.4, 214.5], [21.4, 22.1, 22.6]),
    ([200.8, 205.4, 214.5], [21.4, 22.1, 22.6]),
    ([137.6, 152.8, 165.2], [28.5, 28.5, 29.9]),
    ([112.4, 123.4, 134.8], [44.4, 43.3, 41.7]),
];

/// Fractal value noise: `octaves` lattices of random values, bilinearly interpolated with a
/// smoothstep, halving the cell size and the amplitude each octave.
fn value_noise(h: usize, w: usize, cell: f64, octaves: usize, rng: &mut Rng) -> Vec<f64> {
    let mut out = vec![0.0; h * w];
    let (mut cell, mut amp) = (cell, 1.0);
    for _ in 0..octaves {
        let (gh, gw) = (
            (h as f64 / cell) as usize + 2,
            (w as f64 / cell) as usize + 2,
        );
        let lattice: Vec<f64> = (0..gh * gw).map(|_| rng.next_f64()).collect();
        for y in 0..h {
            let fy = y as f64 / cell;
            let (y0, ty) = (fy as usize, smooth(fy.fract()));
            for x in 0..w {
                let fx = x as f64 / cell;
                let (x0, tx) = (fx as usize, smooth(fx.fract()));
                let l = |i: usize, j: usize| lattice[i * gw + j];
                let top = l(y0, x0) * (1.0 - tx) + l(y0, x0 + 1) * tx;
                let bottom = l(y0 + 1, x0) * (1.0 - tx) + l(y0 + 1, x0 + 1) * tx;
                out[y * w + x] += amp * (top * (1.0 - ty) + bottom * ty);
            }
        }
        cell = (cell / 2.0).max(1.0);
        amp /= 2.0;
    }
    out
}

fn smooth(t: f64) -> f64 {
    t * t * (3.0 - 2.0 * t)
}

/// Adds bright straight needles (ice crystals) of random position, angle and length.
fn needles(layer: &mut [f64], h: usize, w: usize, rng: &mut Rng) {
    let side = h.min(w) as f64;
    let count = (h * w) / 40;
    for _ in 0..count {
        let (y0, x0) = (rng.uniform(0.0, h as f64), rng.uniform(0.0, w as f64));
        let angle = rng.uniform(0.0, std::f64::consts::PI);
        let len = rng.uniform(0.03, 0.15) * side;
        let strength = rng.uniform(0.3, 1.0);
        let steps = len.ceil() as usize;
        for t in 0..=steps {
            let (y, x) = (y0 + angle.sin() * t as f64, x0 + angle.cos() * t as f64);
            if y >= 0.0 && x >= 0.0 && (y as usize) < h && (x as usize) < w {
                let i = y as usize * w + x as usize;
                layer[i] = layer[i].max(strength);
            }
        }
    }
}

/// The procedural frost layer with the channel statistics of `FROST_LOOKS[look]`.
pub fn frost_layer(h: usize, w: usize, look: usize, rng: &mut Rng) -> Img {
    let noise = value_noise(h, w, h.max(w) as f64 / 6.0, 5, rng);
    let mut layer = vec![0.0; h * w];
    needles(&mut layer, h, w, rng);
    let mixed: Vec<f64> = noise.iter().zip(&layer).map(|(n, l)| n + 1.5 * l).collect();
    let plane = gaussian(
        &Img {
            h,
            w,
            c: 1,
            v: mixed,
        },
        0.7,
        0.7,
        Border::Nearest,
        4.0,
    );
    let n = plane.v.len() as f64;
    let mean = plane.v.iter().sum::<f64>() / n;
    let std = (plane.v.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-12);
    let (mu, sd) = FROST_LOOKS[look];
    let mut out = Img::zeros(h, w, 3);
    for (i, v) in plane.v.iter().enumerate() {
        let z = (v - mean) / std;
        (0..3).for_each(|ch| out.v[i * 3 + ch] = (mu[ch] + sd[ch] * z).clamp(0.0, 255.0));
    }
    out
}

/// imagecorruptions `frost` with a procedural frost layer (see the module docs).
pub fn frost(img: &RgbImage, s: usize, rng: &mut Rng) -> RgbImage {
    let (c0, c1) = FROST[s];
    let look = rng.randint(0, 5) as usize;
    let (h, w) = (img.height() as usize, img.width() as usize);
    let layer = frost_layer(h, w, look, rng);
    let mut x = Img::from_rgb(img, 1.0);
    x.v.iter_mut()
        .zip(&layer.v)
        .for_each(|(v, f)| *v = c0 * *v + c1 * f);
    x.to_rgb(1.0, 255.0)
}
