//! Edge-aware smoothness (Monodepth2 `get_smooth_loss`) on mean-normalised disparity:
//! mean |dx d*| exp(-mean_c |dx I|) + mean |dy d*| exp(-mean_c |dy I|), d* = d / (mean(d) + 1e-7)
//! with the mean over each image. Shapes: disp (N, 1, H, W), img (N, 3, H, W).

use crate::tensor::Tensor;

pub fn smooth_loss(disp: &Tensor, img: &Tensor) -> Tensor {
    let (h, w) = (disp.dim(2), disp.dim(3));
    let d = disp.div(&disp.mean(&[2, 3], true).add_scalar(1e-7));
    let dx = |t: &Tensor| t.slice(3, 0, w - 1).sub(&t.slice(3, 1, w)).abs();
    let dy = |t: &Tensor| t.slice(2, 0, h - 1).sub(&t.slice(2, 1, h)).abs();
    let gx = dx(&d).mul(&dx(img).mean(&[1], true).neg().exp());
    let gy = dy(&d).mul(&dy(img).mean(&[1], true).neg().exp());
    gx.mean_all().add(&gy.mean_all())
}
