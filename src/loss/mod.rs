//! DINO-SD's training losses (paper section "Training Pipeline"; the authors' runner_dinosd.py),
//! built from engine ops so their backward passes come from the op rules: SILog against sparse
//! LiDAR ground truth, edge-aware smoothness of the disparity, and the AugMix Jensen-Shannon
//! consistency.
//! Total: L = SILog + 1e-3 smooth + 1e-2 JSD.

mod augmix_jsd;
mod silog;
mod smooth;

pub use augmix_jsd::augmix_jsd;
pub use silog::{silog, valid_mask, SilogForm};
pub use smooth::smooth_loss;

/// Weight of the smoothness term (paper: alpha = 1e-3).
pub const SMOOTH_WEIGHT: f32 = 1e-3;
/// Weight of the AugMix consistency term (paper: beta = 1e-2).
pub const JSD_WEIGHT: f32 = 1e-2;
