//! What the trainer reads: surround samples of six equally sized views with a sparse depth ground
//! truth (0 = invalid), row-major (6, H_gt, W_gt).

use crate::error::Result;

pub struct TrainSample {
    /// The six views in ring order, all H x W (multiples of 14).
    pub views: Vec<image::RgbImage>,
    pub gt: Vec<f32>,
    pub gt_h: usize,
    pub gt_w: usize,
}

pub trait SurroundSource {
    fn len(&self) -> usize;
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    fn get(&self, i: usize) -> Result<TrainSample>;
}

/// Samples held in memory.
pub struct InMemory(pub Vec<TrainSample>);

impl SurroundSource for InMemory {
    fn len(&self) -> usize {
        self.0.len()
    }
    fn get(&self, i: usize) -> Result<TrainSample> {
        let s = &self.0[i];
        Ok(TrainSample {
            views: s.views.clone(),
            gt: s.gt.clone(),
            gt_h: s.gt_h,
            gt_w: s.gt_w,
        })
    }
}
