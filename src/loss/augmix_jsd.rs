//! AugMix consistency as the DINO-SD code computes it: for the clean and two augmented depth maps
//! (metres), p_k = softmax over each image's H*W pixels; M = log(clamp(mean_k p_k, 1e-7, 1));
//! JSD = mean_k KL(p_k || M) with `F.kl_div(M, p_k, reduction="batchmean")` = sum p (log p - M) / N.
//! The caller weights it by 1e-2. Shapes: each depth (N, 1, H, W).

use crate::tensor::Tensor;

/// log_softmax over the last axis, max-subtracted.
fn log_softmax(x: &Tensor) -> Tensor {
    let last = x.rank() - 1;
    let z = x.sub(&x.max(&[last], true).detach());
    z.sub(&z.exp().sum(&[last], true).log())
}

pub fn augmix_jsd(depths: [&Tensor; 3]) -> Tensor {
    let n = depths[0].dim(0);
    let logp: Vec<Tensor> = depths
        .iter()
        .map(|d| log_softmax(&d.reshape(&[n, usize::MAX])))
        .collect();
    let p: Vec<Tensor> = logp.iter().map(|l| l.exp()).collect();
    let m = p[0]
        .add(&p[1])
        .add(&p[2])
        .scale(1.0 / 3.0)
        .clamp(1e-7, 1.0)
        .log();
    let kl = |k: usize| p[k].mul(&logp[k].sub(&m)).sum_all().scale(1.0 / n as f32);
    kl(0).add(&kl(1)).add(&kl(2)).scale(1.0 / 3.0)
}
