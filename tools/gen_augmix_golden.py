#!/usr/bin/env python3
"""Golden files for the AugMix image ops (src/data/augmix/), from Pillow itself.

Source: google-research/augmix `augmentations.py` as copied into DINO-SD (`augmentation/augmentations.py`,
`augmentation/augmix.py`, `augmentation/config.py`). Each op is called exactly as augmentations.py calls it, with
the level already sampled (the sampling itself is RNG-specific and not reproduced):

    equalize      ImageOps.equalize(img)
    autocontrast  ImageOps.autocontrast(img)
    posterize     ImageOps.posterize(img, bits)             bits = 4 - int_parameter(level, 4)
    solarize      ImageOps.solarize(img, threshold)         threshold = 256 - int_parameter(level, 256)
    rotate        img.rotate(degrees, resample=BILINEAR)    degrees = +-int_parameter(level, 30)
    shear_x       img.transform(img.size, AFFINE, (1, s, 0, 0, 1, 0), resample=BILINEAR)
    shear_y       img.transform(img.size, AFFINE, (1, 0, 0, s, 1, 0), resample=BILINEAR)
    translate_x   img.transform(img.size, AFFINE, (1, 0, t, 0, 1, 0), resample=BILINEAR)
    translate_y   img.transform(img.size, AFFINE, (1, 0, 0, 0, 1, t), resample=BILINEAR)
    sharpness     ImageEnhance.Sharpness(img).enhance(factor)

plus one AugMix mixing case: augmix.py's arithmetic (float32 image, float32 ws and m, float64 normalisation with
config.py's swapped MEAN/STD, float32 `mix` accumulator, `clip(mixed * 255).astype(uint8)`) with the chains and the
weights fixed instead of sampled.

Writes tests/fixtures/augmix/: input.png (56 wide x 40 high, textured, seeded), one PNG per case and
manifest.json {"pillow", "numpy", "input", "cases": [{"name", "op", "param", "file"}], "mix": {...}}. Parameters
are written as decimal strings so that Rust parses exactly the double Python used. About 150 kB in all.

Peers: Pillow 13.0.0, numpy 2.4.6 (recorded in the manifest; see tools/requirements.txt). Run from the repo root:

    /work/main/tools/.venv/bin/python tools/gen_augmix_golden.py
"""
import json
import os

import numpy as np
import PIL
from PIL import Image, ImageEnhance, ImageOps

OUT = os.path.join("tests", "fixtures", "augmix")
W, H = 56, 40

# augmentation/config.py (DINO-SD): MEAN and STD are swapped relative to ImageNet's.
MEAN = [0.229, 0.224, 0.225]
STD = [0.485, 0.456, 0.406]


def test_image():
    """Gradients, a checkerboard and seeded noise; no channel spans the full 0..255 range (autocontrast acts)."""
    rng = np.random.default_rng(0)
    y, x = np.mgrid[0:H, 0:W].astype(np.float64)
    r = 30 + 180 * (((x * 7 + y * 3) % W) / W)
    g = 128 + 90 * np.sin(x / 4.0) * np.cos(y / 3.0)
    checker = ((x // 5 + y // 5) % 2) * 60
    b = 50 + checker + rng.normal(0, 25, size=(H, W))
    img = np.stack([r, g, b], axis=-1) + rng.normal(0, 6, size=(H, W, 3))
    return Image.fromarray(np.clip(np.round(img), 5, 240).astype(np.uint8), "RGB")


def affine(img, coeffs):
    return img.transform(img.size, Image.AFFINE, coeffs, resample=Image.BILINEAR)


def run_op(img, op, p):
    if op == "equalize":
        return ImageOps.equalize(img)
    if op == "autocontrast":
        return ImageOps.autocontrast(img)
    if op == "posterize":
        return ImageOps.posterize(img, int(p))
    if op == "solarize":
        return ImageOps.solarize(img, int(p))
    if op == "rotate":
        return img.rotate(float(p), resample=Image.BILINEAR)
    if op == "shear_x":
        return affine(img, (1, float(p), 0, 0, 1, 0))
    if op == "shear_y":
        return affine(img, (1, 0, 0, float(p), 1, 0))
    if op == "translate_x":
        return affine(img, (1, 0, int(p), 0, 1, 0))
    if op == "translate_y":
        return affine(img, (1, 0, 0, 0, 1, int(p)))
    if op == "sharpness":
        return ImageEnhance.Sharpness(img).enhance(float(p))
    raise ValueError(op)


# (op, parameter as the decimal string both sides parse). Levels cover DINO-SD's severity 3 and beyond.
CASES = [
    ("equalize", "0"),
    ("autocontrast", "0"),
    ("posterize", "4"), ("posterize", "3"), ("posterize", "1"),
    ("solarize", "244"), ("solarize", "213"), ("solarize", "182"), ("solarize", "128"),
    ("rotate", "1"), ("rotate", "-3"), ("rotate", "8"), ("rotate", "-8"), ("rotate", "29"), ("rotate", "90"), ("rotate", "180"),
    ("shear_x", "0.0123"), ("shear_x", "-0.05"), ("shear_x", "0.0897"), ("shear_x", "-0.3"),
    ("shear_y", "0.0123"), ("shear_y", "-0.05"), ("shear_y", "0.0897"), ("shear_y", "0.3"),
    ("translate_x", "1"), ("translate_x", "-2"), ("translate_x", "3"), ("translate_x", "-11"),
    ("translate_y", "0"), ("translate_y", "1"), ("translate_y", "-2"), ("translate_y", "5"),
    ("sharpness", "0.118"), ("sharpness", "0.37"), ("sharpness", "0.6399"), ("sharpness", "1.5"),
    ("sharpness", "1.9"),
]

# Two chains (each a list of (op, param)), their weights and m: augmix.py's mixing with everything fixed.
MIX = {
    "chains": [[("rotate", "8"), ("solarize", "213")], [("equalize", "0"), ("shear_x", "-0.05"), ("sharpness", "0.37")]],
    "ws": ["0.3137", "0.6863"],
    "m": "0.4218",
}


def normalize(image):
    """augmix.py normalize(): channel-wise (x - MEAN) / STD, float64."""
    image = image.transpose(2, 0, 1)
    mean, std = np.array(MEAN), np.array(STD)
    image = (image - mean[:, None, None]) / std[:, None, None]
    return image.transpose(1, 2, 0)


def augmix_fixed(pil_img, chains, ws, m):
    """augmix.py augmix() with the sampled ops, ws and m replaced by fixed ones; same dtypes throughout."""
    image = np.asarray(pil_img, dtype=np.float32) / 255.0
    ws = np.float32(np.array([float(w) for w in ws]))
    m = np.float32(float(m))
    mix = np.zeros_like(image)
    for i, chain in enumerate(chains):
        image_aug = image.copy()
        for op, p in chain:
            u8 = np.clip(image_aug * 255.0, 0, 255).astype(np.uint8)  # augmix.py apply_op
            image_aug = np.asarray(run_op(Image.fromarray(u8), op, p)) / 255.0
        mix += ws[i] * normalize(image_aug)
    mixed = (1 - m) * normalize(image) + m * mix
    return Image.fromarray(np.clip(mixed * 255, 0, 255).astype(np.uint8)).convert("RGB")


def main():
    os.makedirs(OUT, exist_ok=True)
    img = test_image()
    img.save(os.path.join(OUT, "input.png"))
    cases = []
    for op, p in CASES:
        name = f"{op}_{p.replace('-', 'm').replace('.', 'p')}"
        run_op(img, op, p).save(os.path.join(OUT, name + ".png"))
        cases.append({"name": name, "op": op, "param": p, "file": name + ".png"})
    augmix_fixed(img, MIX["chains"], MIX["ws"], MIX["m"]).save(os.path.join(OUT, "mix_reference.png"))
    mix = {"chains": [[{"op": op, "param": p} for op, p in c] for c in MIX["chains"]], "ws": MIX["ws"],
           "m": MIX["m"], "file": "mix_reference.png"}
    manifest = {"pillow": PIL.__version__, "numpy": np.__version__, "input": "input.png", "width": W, "height": H,
                "cases": cases, "mix": mix}
    with open(os.path.join(OUT, "manifest.json"), "w") as f:
        json.dump(manifest, f, indent=1)
        f.write("\n")
    print(f"wrote {len(cases)} cases + mix to {OUT} (Pillow {PIL.__version__}, numpy {np.__version__})")


if __name__ == "__main__":
    main()
