#!/usr/bin/env python3
"""Golden outputs for src/data/preprocess and src/eval/metrics, from the peer libraries themselves.

Peers (versions are also written into tests/fixtures/preprocess/golden.json):
  scikit-image 0.26.0  skimage.restoration.estimate_sigma, denoise_wavelet, denoise_nl_means
  PyWavelets   1.8.0   (pywt.__version__; pip lists the wheel as 1.9.0) the wavelet transforms under skimage
  SciPy        1.17.1  (norm.ppf(0.75) in estimate_sigma)
  OpenCV       5.1.0   (opencv-python-headless 5.1.0.95) cv2.equalizeHist, cv2.resize(INTER_LINEAR)
  Pillow       13.0.0  PIL.ImageOps.equalize
  NumPy        2.4.6   SurroundDepth's compute_errors and median scaling (utils.py, runner.py::val)

Writes tests/fixtures/preprocess/ (well under 1 MB):
  <stem>.png                 test images: synthetic scenes 48x64 and odd 33x47, clean and noisy, a
                             low-contrast one and one with a single-valued channel
  wavelet_{bayes,visu}_<stem>.npy   denoise_wavelet(uint8 img, channel_axis=-1, method=...), float32
  nlm_<stem>.npy             denoise_nl_means(img_as_float(img), h=1.1*mean sigma, fast_mode=True,
                             patch_size=5, patch_distance=6, channel_axis=-1) (DINO-SD's call), float32
  nlm_sigma_<stem>.npy       the same with sigma=mean sigma, h=0.8*sigma (the var term)
  dinosd_<stem>.png          DINO-SD's whole test-time pipeline (denoise.py: gated NL-means,
                             img_as_ubyte, cv2.equalizeHist per channel)
  cv2eq_<stem>.png, pileq_<stem>.png   the two equalisers
  depth_gt.npy, depth_pred.npy, depth_pred_small.npy, resize_*.npy   metric inputs, cv2 resizes
  golden.json                sigmas and metrics

    /work/main/tools/.venv/bin/python tools/gen_preprocess_golden.py
"""
import json
import pathlib

import cv2
import numpy as np
import PIL
import pywt
import skimage
from PIL import Image, ImageOps
from skimage import img_as_float, img_as_ubyte
from skimage.restoration import denoise_nl_means, denoise_wavelet, estimate_sigma

OUT = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "preprocess"


def scene(h, w, seed):
    """A smooth synthetic scene with edges: gradients, a box, a disc and a stripe texture."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:h, 0:w].astype(np.float64)
    img = np.stack([x / w, y / h, 0.5 + 0.3 * np.sin(x / 3.0) * np.cos(y / 5.0)], -1) * 0.7 + 0.1
    r0, c0 = rng.integers(2, h // 3), rng.integers(2, w // 3)
    img[r0:r0 + h // 3, c0:c0 + w // 3] = rng.random(3) * 0.8 + 0.1
    disc = (y - 0.65 * h) ** 2 + (x - 0.7 * w) ** 2 < (min(h, w) / 5) ** 2
    img[disc] = rng.random(3) * 0.8 + 0.1
    return img


def to_u8(img):
    return np.clip(np.rint(img * 255), 0, 255).astype(np.uint8)


def noisy(img, sigma, seed):
    rng = np.random.default_rng(seed)
    return to_u8(img + rng.normal(0, sigma, img.shape))


def images():
    clean = to_u8(scene(48, 64, 1))
    low = to_u8(0.4 + 0.15 * scene(33, 47, 4))
    low = noisy(low / 255.0, 0.01, 5)
    flat = to_u8(scene(16, 16, 6))
    flat[..., 0] = 131
    return {
        "clean_48x64": clean,
        "noisy_48x64": noisy(scene(48, 64, 1), 0.08, 2),
        "noisy_33x47": noisy(scene(33, 47, 3), 0.05, 3),
        "lowcontrast_33x47": low,
        "flatred_16x16": flat,
    }


def dino_sd_pipeline(img):
    """denoise.py: needs_denoising -> universal_denoise_pil -> histogram_equalization_rgb_pil."""
    f = img_as_float(img)
    sigma = np.mean(estimate_sigma(f, channel_axis=2))
    if sigma > 0.01:
        f = denoise_nl_means(f, h=1.10 * sigma, fast_mode=True, patch_size=5, patch_distance=6, channel_axis=2)
        img = img_as_ubyte(f)
    eq = [cv2.convertScaleAbs(cv2.equalizeHist(np.ascontiguousarray(img[..., c])), alpha=1.0) for c in range(3)]
    return cv2.merge(eq)


def preprocess_cases(gold):
    gold["sigma"] = {}
    for stem, img in images().items():
        Image.fromarray(img).save(OUT / f"{stem}.png")
        f = img_as_float(img)
        sig = [float(s) for s in estimate_sigma(f, channel_axis=-1, average_sigmas=False)]
        gold["sigma"][stem] = sig
        for method, tag in [("BayesShrink", "bayes"), ("VisuShrink", "visu")]:
            out = denoise_wavelet(img, channel_axis=-1, method=method, mode="soft", wavelet="db1", rescale_sigma=True)
            np.save(OUT / f"wavelet_{tag}_{stem}.npy", out.astype(np.float32))
        s = float(np.mean(sig))
        if s > 0.003:
            nlm = denoise_nl_means(f, h=1.10 * s, fast_mode=True, patch_size=5, patch_distance=6, channel_axis=-1)
            np.save(OUT / f"nlm_{stem}.npy", nlm.astype(np.float32))
        Image.fromarray(dino_sd_pipeline(img)).save(OUT / f"dinosd_{stem}.png")
        Image.fromarray(cv2.merge([cv2.equalizeHist(np.ascontiguousarray(img[..., c])) for c in range(3)])).save(OUT / f"cv2eq_{stem}.png")
        ImageOps.equalize(Image.fromarray(img)).save(OUT / f"pileq_{stem}.png")
    f = img_as_float(images()["noisy_33x47"])
    s = float(np.mean(estimate_sigma(f, channel_axis=-1)))
    nlm = denoise_nl_means(f, h=0.8 * s, sigma=s, fast_mode=True, patch_size=5, patch_distance=6, channel_axis=-1)
    np.save(OUT / "nlm_sigma_noisy_33x47.npy", nlm.astype(np.float32))
    gold["nlm_sigma_noisy_33x47"] = {"sigma": s, "h": 0.8 * s}


def compute_errors(gt, pred):
    """SurroundDepth utils.py::compute_errors (Monodepth2)."""
    thresh = np.maximum((gt / pred), (pred / gt))
    a1 = (thresh < 1.25).mean()
    a2 = (thresh < 1.25 ** 2).mean()
    a3 = (thresh < 1.25 ** 3).mean()
    rmse = np.sqrt(((gt - pred) ** 2).mean())
    rmse_log = np.sqrt(((np.log(gt) - np.log(pred)) ** 2).mean())
    abs_rel = np.mean(np.abs(gt - pred) / gt)
    sq_rel = np.mean(((gt - pred) ** 2) / gt)
    return abs_rel, sq_rel, rmse, rmse_log, a1, a2, a3


def surround_depth_eval(pred, gt, median, lo, hi):
    """SurroundDepth runner.py::val for one image (pred already depth, no focal factor)."""
    gh, gw = gt.shape
    pred = cv2.resize(pred, (gw, gh))
    mask = np.logical_and(gt > lo, gt < hi)
    pred, gt = pred[mask], gt[mask]
    ratio = None
    if median:
        ratio = np.median(gt) / np.median(pred)
        pred = pred * ratio
    pred = np.clip(pred, lo, hi)
    names = ["abs_rel", "sq_rel", "rmse", "rmse_log", "a1", "a2", "a3"]
    out = {k: float(v) for k, v in zip(names, compute_errors(gt, pred))}
    out["ratio"] = None if ratio is None else float(ratio)
    out["valid"] = int(mask.sum())
    return out


def metric_cases(gold):
    rng = np.random.default_rng(7)
    h, w = 24, 40
    y, x = np.mgrid[0:h, 0:w].astype(np.float32)
    gt = (2.0 + 0.2 * (x + 1) * (y + 1) / 4).astype(np.float32)
    gt[rng.random((h, w)) < 0.3] = 0.0
    gt[0, :5] = 95.0
    pred = (gt * rng.uniform(0.7, 1.4, (h, w)) * 2.3 + 0.05).astype(np.float32)
    pred[gt == 0] = rng.uniform(1, 50, int((gt == 0).sum()))
    small = (2.5 + 0.8 * (np.add.outer(np.arange(12), np.arange(20)) / 3) ** 1.1).astype(np.float32)
    np.save(OUT / "depth_gt.npy", gt)
    np.save(OUT / "depth_pred.npy", pred)
    np.save(OUT / "depth_pred_small.npy", small)
    cases = []
    for pname, p in [("depth_pred.npy", pred), ("depth_pred_small.npy", small)]:
        for median in [False, True]:
            for lo, hi in [(0.1, 80.0), (3.0, 20.0)]:
                cases.append({"pred": pname, "median": median, "min": lo, "max": hi,
                              "metrics": surround_depth_eval(p, gt, median, np.float32(lo), np.float32(hi))})
    gold["metrics"] = cases
    src = rng.uniform(0, 10, (7, 11)).astype(np.float32)
    np.save(OUT / "resize_src_7x11.npy", src)
    for dh, dw in [(24, 40), (5, 4), (7, 11), (13, 6)]:
        np.save(OUT / f"resize_7x11_to_{dh}x{dw}.npy", cv2.resize(src, (dw, dh), interpolation=cv2.INTER_LINEAR))


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    gold = {"versions": {"scikit-image": skimage.__version__, "PyWavelets": pywt.__version__, "opencv": cv2.__version__,
                         "Pillow": PIL.__version__, "numpy": np.__version__}}
    preprocess_cases(gold)
    metric_cases(gold)
    (OUT / "golden.json").write_text(json.dumps(gold, indent=1) + "\n")
    print(f"wrote {OUT} ({sum(p.stat().st_size for p in OUT.iterdir())} bytes)")


if __name__ == "__main__":
    main()
