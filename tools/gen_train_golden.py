#!/usr/bin/env python3
"""Golden values for DINO-SD's training pieces, from PyTorch itself.

Writes tests/fixtures/train_torch.safetensors with the inputs, values and gradients of:
* SILog in the paper's form (mean g^2 - 0.85 mean(g)^2) and the authors' code form
  (sqrt(mean g^2 - 0.5 mean(g)^2)), the prediction resized to the ground truth with bilinear
  align_corners=True and the mask 0.1 < gt < 80 (DINO-SD runner_dinosd.py);
* Monodepth2's get_smooth_loss on mean-normalised disparity;
* the AugMix JSD of DINO-SD (softmax over pixels of depth, F.kl_div(..., reduction="batchmean"));
* torch.optim.AdamW over three steps with two parameter groups;
* CosineAnnealingWarmRestarts(T_0=3, T_mult=2, eta_min=1e-6) over 25 iterations.
The metadata names the torch version.

    tools/.venv/bin/python tools/gen_train_golden.py
"""
import pathlib

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

OUT = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "train_torch.safetensors"


def silog(pred, gt, form):
    pred = F.interpolate(pred, size=gt.shape[2:], mode="bilinear", align_corners=True)
    mask = (gt > 0.1) & (gt < 80)
    g = torch.log(pred[mask]) - torch.log(gt[mask])
    if form == "paper":
        return (g**2).mean() - 0.85 * g.mean() ** 2
    return torch.sqrt((g**2).mean() - 0.5 * g.mean() ** 2)


def smooth(disp, img):
    mean_disp = disp.mean(2, True).mean(3, True)
    disp = disp / (mean_disp + 1e-7)
    gdx = torch.abs(disp[:, :, :, :-1] - disp[:, :, :, 1:])
    gdy = torch.abs(disp[:, :, :-1, :] - disp[:, :, 1:, :])
    gix = torch.mean(torch.abs(img[:, :, :, :-1] - img[:, :, :, 1:]), 1, keepdim=True)
    giy = torch.mean(torch.abs(img[:, :, :-1, :] - img[:, :, 1:, :]), 1, keepdim=True)
    gdx = gdx * torch.exp(-gix)
    gdy = gdy * torch.exp(-giy)
    return gdx.mean() + gdy.mean()


def jsd(d0, d1, d2):
    n = d0.shape[0]
    p = [F.softmax(d.reshape(n, -1), dim=1) for d in (d0, d1, d2)]
    m = torch.clamp((p[0] + p[1] + p[2]) / 3.0, 1e-7, 1).log()
    return (F.kl_div(m, p[0], reduction="batchmean") + F.kl_div(m, p[1], reduction="batchmean") + F.kl_div(m, p[2], reduction="batchmean")) / 3.0


def main():
    g = torch.Generator().manual_seed(0)
    t = {}
    pred = (torch.rand(2, 1, 6, 8, generator=g) * 30 + 1).requires_grad_()
    gt = torch.rand(2, 1, 12, 16, generator=g) * 90
    gt[torch.rand(gt.shape, generator=g) < 0.6] = 0.0  # sparse, some beyond 80
    t["silog.pred"], t["silog.gt"] = pred.detach().clone(), gt
    for form in ("paper", "code"):
        loss = silog(pred, gt, form)
        (gp,) = torch.autograd.grad(loss, pred)
        t[f"silog.{form}.loss"] = loss.detach().reshape(1)
        t[f"silog.{form}.grad"] = gp
    disp = torch.rand(2, 1, 7, 9, generator=g).requires_grad_()
    img = torch.rand(2, 3, 7, 9, generator=g)
    loss = smooth(disp, img)
    (gd,) = torch.autograd.grad(loss, disp)
    t["smooth.disp"], t["smooth.img"], t["smooth.loss"], t["smooth.grad"] = disp.detach().clone(), img, loss.detach().reshape(1), gd
    ds = [(torch.rand(2, 1, 5, 6, generator=g) * 4 + 1).requires_grad_() for _ in range(3)]
    loss = jsd(*ds)
    grads = torch.autograd.grad(loss, ds)
    t["jsd.loss"] = loss.detach().reshape(1)
    for k in range(3):
        t[f"jsd.d{k}"] = ds[k].detach().clone()
        t[f"jsd.grad{k}"] = grads[k]
    # AdamW: two groups (encoder lr 5e-6 style and decoder lr), three steps with fixed gradients.
    p0 = torch.randn(5, 7, generator=g)
    p1 = torch.randn(11, generator=g)
    t["adamw.p0"], t["adamw.p1"] = p0.clone(), p1.clone()
    a, b = torch.nn.Parameter(p0.clone()), torch.nn.Parameter(p1.clone())
    opt = torch.optim.AdamW([{"params": [a], "lr": 5e-3}, {"params": [b], "lr": 2e-2}], betas=(0.9, 0.999), eps=1e-8, weight_decay=0.01)
    for s in range(3):
        ga, gb = torch.randn(5, 7, generator=g), torch.randn(11, generator=g)
        t[f"adamw.g0.{s}"], t[f"adamw.g1.{s}"] = ga, gb
        a.grad, b.grad = ga.clone(), gb.clone()
        opt.step()
        t[f"adamw.p0.{s}"], t[f"adamw.p1.{s}"] = a.detach().clone(), b.detach().clone()
    # Scheduler stepped per iteration: lr used at iterations 0..24.
    q = torch.nn.Parameter(torch.zeros(1))
    opt = torch.optim.SGD([q], lr=1e-3)
    sched = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(opt, T_0=3, T_mult=2, eta_min=1e-6)
    lrs = []
    for _ in range(25):
        lrs.append(opt.param_groups[0]["lr"])
        opt.step()
        sched.step()
    t["sched.lr"] = torch.tensor(lrs, dtype=torch.float64).float()
    t = {k: v.contiguous().float() for k, v in t.items()}
    save_file(t, str(OUT), metadata={"generator": "tools/gen_train_golden.py", "torch": torch.__version__})
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes) with torch {torch.__version__}")


if __name__ == "__main__":
    main()
