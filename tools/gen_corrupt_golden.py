"""Golden fixtures for the 18 RoboDepth corruptions (tests/corrupt.rs).

Peers (versions as generated; the script prints them into the JSON too):
  imagecorruptions 1.1.2 (Hendrycks' ImageNet-C functions, `corruptions.py`)
  numpy 2.4.6, Pillow 13.0.0, opencv-python-headless 5.1.0 (cv2), scikit-image 0.26.0, scipy 1.17.1
  dark / color_quant / iso_noise: RoboDepth `corruptions/utils.py` (`low_light`, `color_quant`,
  `iso_noise`), restated below from RoboDepth and the RoboDrive toolkit.

Run:  /work/main/tools/.venv/bin/python tools/gen_corrupt_golden.py
Writes tests/fixtures/corrupt/: clean.png (a 64x96 procedural test image with texture and edges),
det_<kind>_<s>.png (deterministic kinds, severities 1-5), seed<N>_<kind>_<s>.png (seeded kinds:
np.random.seed(N) right before the call, which our NumPy-compatible stream reproduces), and
golden.json (the file list plus noise statistics over several seeds for every random kind).

Two compatibility shims make imagecorruptions 1.1.2 run on today's stack without changing its
arithmetic: `np.float_` (removed in NumPy 2) is aliased to float64, and skimage's `gaussian`
gets `channel_axis=-1` for the removed `multichannel=True`. impulse_noise's skimage call is
given `rng=seed` so the statistics are reproducible (by default it is unseeded).
"""
import json
import os
import sys
import warnings

import cv2
import numpy as np
import PIL
import PIL.ImageOps
import scipy
import skimage
from PIL import Image

warnings.filterwarnings("ignore")
np.float_ = np.float64
import imagecorruptions  # noqa: E402
from imagecorruptions import corruptions as C  # noqa: E402

_gaussian = C.gaussian


def _gaussian_compat(image, sigma=1, multichannel=None, **kw):
    if multichannel:
        kw["channel_axis"] = -1
    return _gaussian(image, sigma=sigma, **kw)


C.gaussian = _gaussian_compat

OUT = os.path.normpath(os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "tests", "fixtures", "corrupt"))
H, W = 64, 96
DETERMINISTIC = ["brightness", "contrast", "pixelate", "defocus_blur", "zoom_blur", "color_quant", "jpeg_compression"]
SEEDED = ["gaussian_noise", "shot_noise", "iso_noise", "dark", "fog", "snow", "glass_blur", "motion_blur", "elastic_transform"]
RANDOM = SEEDED + ["impulse_noise", "frost"]
GOLDEN_SEED = 42
STAT_SEEDS = [1, 2, 3, 4]
# Frost crops a random window of a photograph: more seeds, so the test can compare averages.
FROST_SEEDS = list(range(1, 17))


def test_image():
    """Smooth colour ramps, a checkerboard, a disc, stripes and fine value noise, fixed seed."""
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    img = np.stack([40 + 160 * x / W, 30 + 180 * y / H, 200 - 150 * (x + y) / (W + H)], axis=-1)
    checker = ((x // 8 + y // 8) % 2 == 1) & (x < 40) & (y > 30)
    img[checker] = [235, 235, 220]
    disc = (x - 70) ** 2 + (y - 22) ** 2 < 14 ** 2
    img[disc] = [20, 60, 160]
    stripes = (x > 50) & (y > 44) & ((x // 3) % 2 == 0)
    img[stripes] = [250, 200, 30]
    rs = np.random.RandomState(7)
    img += rs.normal(0, 6, img.shape)
    img[:3] = 0  # a black band: exercises clipping, V = 0 and the dark min
    return np.clip(np.round(img), 0, 255).astype(np.uint8)


def robodepth(name, x, severity):
    """RoboDepth's three own corruptions, as RoboDepth and the RoboDrive toolkit states them."""
    if name == "color_quant":
        return np.array(PIL.ImageOps.posterize(Image.fromarray(x), 6 - severity))
    if name == "iso_noise":
        y = np.clip(np.random.poisson(x / 255.0 * 25) / 25, 0, 1) * 255.0
        sigma = 0.7 * [0.08, 0.12, 0.18, 0.26, 0.38][severity - 1]
        return np.uint8(np.clip(y / 255.0 + np.random.normal(size=y.shape, scale=sigma), 0, 1) * 255.0)
    # dark = low_light: imadjust(x, min, max, 0, c, gamma=2) then poisson_gaussian_noise
    c = [0.60, 0.50, 0.40, 0.30, 0.20][severity - 1]
    u = x / 255.0
    scaled = ((u - u.min()) / (u.max() - u.min())) ** 2.0 * c * 255
    cp = 10 * [60, 25, 12, 5, 3][severity - 1]
    y = np.clip(np.random.poisson(scaled / 255.0 * cp) / cp, 0, 1) * 255
    sigma = 0.1 * [0.08, 0.12, 0.18, 0.26, 0.38][severity - 1]
    return np.uint8(np.clip(y / 255.0 + np.random.normal(size=y.shape, scale=sigma), 0, 1) * 255)


def run(name, x, severity, seed):
    np.random.seed(seed)
    if name in ("color_quant", "iso_noise", "dark"):
        return robodepth(name, x, severity)
    if name == "impulse_noise":
        real = skimage.util.random_noise
        C.sk.util.random_noise = lambda *a, **k: real(*a, rng=seed, **k)
        try:
            return imagecorruptions.corrupt(x, corruption_name=name, severity=severity)
        finally:
            C.sk.util.random_noise = real
    return imagecorruptions.corrupt(x, corruption_name=name, severity=severity)


def stats(name, clean, severity):
    per_seed = []
    for seed in FROST_SEEDS if name == "frost" else STAT_SEEDS:
        out = run(name, clean, severity, seed)
        d = out.astype(np.float64) - clean
        entry = {"seed": seed, "mean": d.mean(), "std": d.std(), "mean_rgb": d.mean(axis=(0, 1)).tolist()}
        if name == "impulse_noise":
            entry["frac_changed"] = float((out != clean).mean())
            entry["frac_salt"] = float((out == 255).mean())
            entry["frac_pepper"] = float((out == 0).mean())
        if name == "frost":
            np.random.seed(seed)
            entry["look"] = int(np.random.randint(5))
        per_seed.append({k: (float(v) if isinstance(v, np.floating) else v) for k, v in entry.items()})
    return {"kind": name, "severity": severity, "per_seed": per_seed}


def save(name, arr):
    Image.fromarray(arr).save(os.path.join(OUT, name), optimize=True)
    return name


def main():
    os.makedirs(OUT, exist_ok=True)
    clean = test_image()
    save("clean.png", clean)
    golden = {
        "versions": {
            "imagecorruptions": "1.1.2", "numpy": np.__version__, "Pillow": PIL.__version__,
            "opencv": cv2.__version__, "scikit-image": skimage.__version__, "scipy": scipy.__version__,
            "python": sys.version.split()[0],
        },
        "clean": "clean.png",
        "deterministic": [],
        "seeded": [],
        "stats": [],
    }
    for name in DETERMINISTIC:
        for s in range(1, 6):
            f = save(f"det_{name}_{s}.png", run(name, clean, s, 0))
            golden["deterministic"].append({"kind": name, "severity": s, "file": f})
    for name in SEEDED:
        for s in (1, 3, 5):
            f = save(f"seed{GOLDEN_SEED}_{name}_{s}.png", run(name, clean, s, GOLDEN_SEED))
            golden["seeded"].append({"kind": name, "severity": s, "seed": GOLDEN_SEED, "file": f})
    for name in RANDOM:
        for s in range(1, 6):
            golden["stats"].append(stats(name, clean, s))
    with open(os.path.join(OUT, "golden.json"), "w") as fh:
        json.dump(golden, fh, indent=1)
    total = sum(os.path.getsize(os.path.join(OUT, f)) for f in os.listdir(OUT))
    print(f"wrote {len(os.listdir(OUT))} files, {total / 1024:.0f} KiB, to {OUT}")


if __name__ == "__main__":
    main()
