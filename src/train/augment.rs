//! The authors' training augmentation (runner_dinosd.py, nusc_dataset_dino.py): a random crop of
//! 588 x 1064 out of the 900 x 1600 frame (the same fractions of any other source size), shown to
//! the network at the model input size (294 x 532 there: the crop at half scale), and a random
//! horizontal flip of the whole rig.
//!
//! Two upstream bugs are not reproduced: the crop's offsets are drawn along the right axes (the
//! authors' `crop(img, dw, dh, ...)` passes the width offset as the top, so crops can run past the
//! bottom of the frame into black padding), and the flip mirrors the ground truth with the images.
//!
//! Under a mirror the rig's left and right swap: the view seen by camera `c` becomes the mirror
//! image of what its partner saw (CAM_FRONT_LEFT and CAM_FRONT_RIGHT, CAM_BACK_LEFT and
//! CAM_BACK_RIGHT trade places; CAM_FRONT and CAM_BACK stay), so every camera keeps its ring
//! neighbours and cross-view attention sees a consistent rig. In ring order (F, FL, BL, B, BR, FR)
//! the partner of view `i` is view `(6 - i) % 6`.

use crate::data::sample::VIEWS;
use crate::data::source::TrainSample;
use crate::error::{Error, Result};
use crate::infer::fit::{to_model_input, Region};
use crate::rng::Rng;
use image::RgbImage;

/// The authors' crop of a 900 x 1600 frame.
pub const CROP_HW: (usize, usize) = (588, 1064);
/// The frame it is cut from.
pub const FRAME_HW: (usize, usize) = (900, 1600);

/// What to apply to each training sample.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Augment {
    /// The random crop (scaled to the source resolution).
    pub crop: bool,
    /// The random horizontal flip of the rig, with probability 1/2.
    pub flip: bool,
    /// The model input (height, width), multiples of 14: where the views end up.
    pub input_hw: (usize, usize),
}

/// The ring index whose mirror image camera `i` sees after a horizontal flip of the rig.
pub fn mirror_partner(i: usize) -> usize {
    (VIEWS - i) % VIEWS
}

impl Augment {
    /// `s` augmented with draws from `rng`: the crop (one window for all six views, the ground
    /// truth cut at the same place), the views resized to the input size, then the flip.
    pub fn apply(&self, s: TrainSample, rng: &mut Rng) -> Result<TrainSample> {
        if s.views.len() != VIEWS || s.gt.len() != VIEWS * s.gt_h * s.gt_w {
            return Err(Error::Training(format!(
                "augmentation needs {VIEWS} views and {VIEWS} x {} x {} ground-truth values, got {} views and {} values",
                s.gt_h,
                s.gt_w,
                s.views.len(),
                s.gt.len()
            )));
        }
        let (w, h) = (s.views[0].width() as usize, s.views[0].height() as usize);
        let region = match self.crop {
            true => {
                let ch = ((h * CROP_HW.0) as f64 / FRAME_HW.0 as f64).round() as usize;
                let cw = ((w * CROP_HW.1) as f64 / FRAME_HW.1 as f64).round() as usize;
                let (ch, cw) = (ch.clamp(1, h), cw.clamp(1, w));
                let y = rng.below((h - ch + 1) as u64) as usize;
                let x = rng.below((w - cw + 1) as u64) as usize;
                (x, y, cw, ch)
            }
            false => (0, 0, w, h),
        };
        let flip = self.flip && rng.uniform() < 0.5;
        Ok(self.cut(s, region, flip))
    }

    /// The sample cut to `(x, y, width, height)` of the views, resized to the input, mirrored if
    /// `flip`.
    fn cut(
        &self,
        s: TrainSample,
        (x, y, cw, ch): (usize, usize, usize, usize),
        flip: bool,
    ) -> TrainSample {
        let (w, h) = (s.views[0].width() as usize, s.views[0].height() as usize);
        let region = Region {
            x: x as u32,
            y: y as u32,
            width: cw as u32,
            height: ch as u32,
        };
        let views: Vec<RgbImage> = s
            .views
            .iter()
            .map(|v| to_model_input(v, region, self.input_hw))
            .collect();
        // The same window in the ground truth's own pixels (it may be stored at another size).
        let (sy, sx) = (s.gt_h as f64 / h as f64, s.gt_w as f64 / w as f64);
        let gy0 = (y as f64 * sy).round() as usize;
        let gx0 = (x as f64 * sx).round() as usize;
        let gh = ((ch as f64 * sy).round() as usize).clamp(1, s.gt_h - gy0.min(s.gt_h - 1));
        let gw = ((cw as f64 * sx).round() as usize).clamp(1, s.gt_w - gx0.min(s.gt_w - 1));
        let (gy0, gx0) = (gy0.min(s.gt_h - gh), gx0.min(s.gt_w - gw));
        let mut gt = Vec::with_capacity(VIEWS * gh * gw);
        for v in 0..VIEWS {
            let plane = &s.gt[v * s.gt_h * s.gt_w..(v + 1) * s.gt_h * s.gt_w];
            for r in gy0..gy0 + gh {
                gt.extend_from_slice(&plane[r * s.gt_w + gx0..r * s.gt_w + gx0 + gw]);
            }
        }
        let out = TrainSample {
            views,
            gt,
            gt_h: gh,
            gt_w: gw,
        };
        match flip {
            true => mirror(out),
            false => out,
        }
    }
}

/// The rig seen in a mirror: view `i` becomes the horizontally flipped view of its partner, and
/// so does its ground truth.
pub fn mirror(s: TrainSample) -> TrainSample {
    let plane = s.gt_h * s.gt_w;
    let views = (0..VIEWS)
        .map(|i| image::imageops::flip_horizontal(&s.views[mirror_partner(i)]))
        .collect();
    let mut gt = Vec::with_capacity(s.gt.len());
    for i in 0..VIEWS {
        let src = &s.gt[mirror_partner(i) * plane..(mirror_partner(i) + 1) * plane];
        for r in 0..s.gt_h {
            gt.extend(src[r * s.gt_w..(r + 1) * s.gt_w].iter().rev());
        }
    }
    TrainSample {
        views,
        gt,
        gt_h: s.gt_h,
        gt_w: s.gt_w,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A sample whose pixel (x, y) of view v reads (v, x, y) and whose ground truth reads
    /// 1000 v + 10 x + y (sizes small enough for unique codes).
    fn coded(w: usize, h: usize) -> TrainSample {
        let views = (0..VIEWS)
            .map(|v| {
                RgbImage::from_fn(w as u32, h as u32, |x, y| {
                    image::Rgb([v as u8, x as u8, y as u8])
                })
            })
            .collect();
        let mut gt = Vec::new();
        for v in 0..VIEWS {
            for y in 0..h {
                for x in 0..w {
                    gt.push((1000 * v + 10 * x + y) as f32);
                }
            }
        }
        TrainSample {
            views,
            gt,
            gt_h: h,
            gt_w: w,
        }
    }

    #[test]
    fn the_mirror_swaps_left_and_right_cameras_and_flips_images_with_their_ground_truth() {
        assert_eq!(
            (0..6).map(mirror_partner).collect::<Vec<_>>(),
            [0, 5, 4, 3, 2, 1]
        );
        let (w, h) = (7, 5);
        let m = mirror(coded(w, h));
        for v in 0..VIEWS {
            let p = mirror_partner(v);
            for y in 0..h {
                for x in 0..w {
                    let px = m.views[v].get_pixel(x as u32, y as u32).0;
                    assert_eq!(
                        px,
                        [p as u8, (w - 1 - x) as u8, y as u8],
                        "view {v} ({x}, {y})"
                    );
                    let g = m.gt[v * w * h + y * w + x];
                    assert_eq!(
                        g,
                        (1000 * p + 10 * (w - 1 - x) + y) as f32,
                        "gt of view {v} ({x}, {y})"
                    );
                }
            }
        }
        // Twice is the identity.
        let c = coded(w, h);
        let twice = mirror(mirror(coded(w, h)));
        assert_eq!(twice.gt, c.gt);
        assert_eq!(twice.views, c.views);
    }

    #[test]
    fn the_crop_takes_the_authors_fractions_inside_the_frame_and_cuts_the_ground_truth_with_it() {
        // 1600 x 900 scaled down 20x: 80 x 45, crop 53 x 29 (1064 / 20 = 53.2, 588 / 20 = 29.4).
        let (w, h) = (80, 45);
        let aug = Augment {
            crop: true,
            flip: false,
            input_hw: (29, 53),
        };
        let mut seen = std::collections::HashSet::new();
        for seed in 0..64 {
            let s = aug.apply(coded(w, h), &mut Rng::new(seed)).unwrap();
            assert_eq!((s.gt_h, s.gt_w), (29, 53));
            assert_eq!((s.views[0].width(), s.views[0].height()), (53, 29));
            // At input size = crop size the views are the crop itself: read its corner.
            let [v, x0, y0] = s.views[2].get_pixel(0, 0).0;
            assert_eq!(v, 2);
            assert!(
                (x0 as usize) + 53 <= w && (y0 as usize) + 29 <= h,
                "crop at ({x0}, {y0}) leaves the frame"
            );
            // The ground truth window starts at the same place.
            assert_eq!(
                s.gt[2 * 29 * 53],
                (2000 + 10 * x0 as usize + y0 as usize) as f32
            );
            seen.insert((x0, y0));
        }
        assert!(seen.len() > 20, "the crop offsets hardly vary: {seen:?}");
    }

    #[test]
    fn the_flip_happens_about_half_the_time() {
        let aug = Augment {
            crop: false,
            flip: true,
            input_hw: (5, 7),
        };
        let flipped = (0..200)
            .filter(|&seed| {
                let s = aug.apply(coded(7, 5), &mut Rng::new(seed)).unwrap();
                s.views[1].get_pixel(0, 0).0[0] == 5
            })
            .count();
        assert!((70..=130).contains(&flipped), "{flipped} of 200 flipped");
    }
}
