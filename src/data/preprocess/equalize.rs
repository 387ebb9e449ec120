//! Histogram equalisation, exact on uint8, in the two variants the project meets:
//! * OpenCV `cv2.equalizeHist` (imgproc `histogram.cpp`, `EqualizeHistLut_Invoker`) applied to R, G
//!   and B separately, as DINO-SD `denoise.py::histogram_equalization_rgb_pil` does (its
//!   `convertScaleAbs(alpha=1.0)` afterwards is the identity on uint8);
//! * Pillow `PIL.ImageOps.equalize(image)` (Pillow 13 `ImageOps.py`), AugMix's `equalize` op.
//!
//! Both are per channel but the LUTs differ (AugMix and scikit-image): OpenCV maps the first occupied bin
//! to 0 and scales the rest of the cumulative histogram to 255 in float32 with round-half-even;
//! Pillow uses integer steps `(total - count of the last occupied bin) // 255`.

use image::RgbImage;

/// The 256-bin histogram of channel `c`.
fn histogram(img: &RgbImage, c: usize) -> [u64; 256] {
    let mut h = [0u64; 256];
    img.pixels().for_each(|p| h[p.0[c] as usize] += 1);
    h
}

/// Applies one 256-entry table per channel (`Image.point` / `cv2.LUT` on an RGB image); the
/// AugMix LUT ops use it too.
pub(crate) fn apply_luts(img: &RgbImage, luts: &[[u8; 256]; 3]) -> RgbImage {
    let mut out = img.clone();
    for p in out.pixels_mut() {
        for c in 0..3 {
            p.0[c] = luts[c][p.0[c] as usize];
        }
    }
    out
}

/// OpenCV's LUT: `lut[i0] = 0` for the first occupied bin i0, then
/// `lut[i] = saturate_cast<uchar>(cumsum(i0+1..=i) * (255.f / (total - hist[i0])))`; a
/// single-valued channel maps everything to that value.
pub fn cv2_lut(hist: &[u64; 256]) -> [u8; 256] {
    let total: u64 = hist.iter().sum();
    let mut lut = [0u8; 256];
    let Some(first) = hist.iter().position(|&n| n > 0) else {
        return lut;
    };
    if hist[first] == total {
        return [first as u8; 256];
    }
    let scale = 255.0f32 / (total - hist[first]) as f32;
    let mut sum = 0u64;
    for i in first + 1..256 {
        sum += hist[i];
        // saturate_cast<uchar>(float) rounds with cvRound, i.e. to nearest, ties to even.
        lut[i] = (sum as f32 * scale).round_ties_even().clamp(0.0, 255.0) as u8;
    }
    lut
}

/// Pillow's LUT: identity when at most one bin is occupied or the step is 0; otherwise with
/// `step = (total - last occupied count) // 255`, `lut[i] = (step // 2 + cumsum(..i)) // step`.
pub fn pil_lut(hist: &[u64; 256]) -> [u8; 256] {
    let identity: [u8; 256] = std::array::from_fn(|i| i as u8);
    let occupied: Vec<u64> = hist.iter().copied().filter(|&n| n > 0).collect();
    if occupied.len() <= 1 {
        return identity;
    }
    let step = (occupied.iter().sum::<u64>() - occupied[occupied.len() - 1]) / 255;
    if step == 0 {
        return identity;
    }
    let mut lut = [0u8; 256];
    let mut n = step / 2;
    for i in 0..256 {
        // Pillow's `_lut` clips LUT entries to 0..255 for 8-bit images.
        lut[i] = (n / step).min(255) as u8;
        n += hist[i];
    }
    lut
}

/// `cv2.equalizeHist` on each of R, G, B.
pub fn cv2_equalize_rgb(img: &RgbImage) -> RgbImage {
    let luts = std::array::from_fn(|c| cv2_lut(&histogram(img, c)));
    apply_luts(img, &luts)
}

/// `PIL.ImageOps.equalize` of an RGB image (one LUT per band).
pub fn pil_equalize(img: &RgbImage) -> RgbImage {
    let luts = std::array::from_fn(|c| pil_lut(&histogram(img, c)));
    apply_luts(img, &luts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cv2_lut_hand_example() {
        // 4 pixels: values 10, 10, 20, 30 -> first bin 10 maps to 0; scale 255/2.
        let mut h = [0u64; 256];
        h[10] = 2;
        h[20] = 1;
        h[30] = 1;
        let lut = cv2_lut(&h);
        assert_eq!((lut[10], lut[20], lut[30]), (0, 128, 255)); // 127.5 rounds to even 128
    }

    #[test]
    fn single_valued_channels() {
        let mut h = [0u64; 256];
        h[77] = 9;
        assert_eq!(cv2_lut(&h)[77], 77);
        assert_eq!(pil_lut(&h)[77], 77);
    }
}
