#!/usr/bin/env python3
"""Golden values for the engine's PyTorch-semantics ops, from PyTorch itself.

Writes tests/fixtures/engine_torch.safetensors: F.interpolate in every mode the engine offers (size and
scale_factor forms, including DINOv2's (h0 + 0.1) / 37 position-embedding resize), ConvTranspose2d in
its [in, out, kh, kw] layout, and exact GELU. The metadata names the torch version.

    tools/.venv/bin/python tools/gen_engine_golden.py
"""
import pathlib

import torch
import torch.nn.functional as F
from safetensors.torch import save_file

OUT = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "engine_torch.safetensors"


def main():
    g = torch.Generator().manual_seed(0)
    t = {}
    x = torch.randn(2, 3, 7, 9, generator=g)
    t["interp.x"] = x
    cases = {
        "nearest_size_13x20": dict(size=(13, 20), mode="nearest"),
        "nearest_scale_0.6x1.3": dict(scale_factor=(0.6, 1.3), mode="nearest"),
        "bilinear_ac_size_14x18": dict(size=(14, 18), mode="bilinear", align_corners=True),
        "bilinear_size_14x18": dict(size=(14, 18), mode="bilinear", align_corners=False),
        "bilinear_size_5x4": dict(size=(5, 4), mode="bilinear", align_corners=False),
        "bilinear_scale_2x2": dict(scale_factor=2.0, mode="bilinear", align_corners=False),
        "bilinear_ac_scale_2x2": dict(scale_factor=2.0, mode="bilinear", align_corners=True),
        "bicubic_size_13x9": dict(size=(13, 9), mode="bicubic", align_corners=False),
        "bicubic_ac_size_13x9": dict(size=(13, 9), mode="bicubic", align_corners=True),
        "bicubic_size_4x5": dict(size=(4, 5), mode="bicubic", align_corners=False),
        "bicubic_aa_size_4x5": dict(size=(4, 5), mode="bicubic", align_corners=False, antialias=True),
        "bicubic_aa_size_3x20": dict(size=(3, 20), mode="bicubic", align_corners=False, antialias=True),
    }
    for name, kw in cases.items():
        t[f"interp.{name}"] = F.interpolate(x, **kw)
    # DINOv2's position-embedding resize for a 294x532 input (21x38 patches) from the 37x37 grid.
    pos = torch.randn(1, 8, 37, 37, generator=g)
    t["pos.x"] = pos
    t["pos.scale_21.1x38.1"] = F.interpolate(pos, scale_factor=(21.1 / 37, 38.1 / 37), mode="bicubic", antialias=False)
    t["pos.size_21x38"] = F.interpolate(pos, size=(21, 38), mode="bicubic", align_corners=False)
    # Transposed convolution, PyTorch weight layout [in, out, kh, kw].
    cx = torch.randn(2, 4, 5, 3, generator=g)
    for name, (k, s, p) in {"k4s4": (4, 4, 0), "k2s2": (2, 2, 0), "k3s2p1": (3, 2, 1)}.items():
        conv = torch.nn.ConvTranspose2d(4, 3, k, stride=s, padding=p)
        with torch.no_grad():
            conv.weight.copy_(torch.randn(conv.weight.shape, generator=g) * 0.3)
            conv.bias.copy_(torch.randn(conv.bias.shape, generator=g))
            t[f"convt.{name}.y"] = conv(cx)
        t[f"convt.{name}.w"] = conv.weight.detach().clone()
        t[f"convt.{name}.b"] = conv.bias.detach().clone()
    t["convt.x"] = cx
    gx = torch.linspace(-6, 6, 241)
    t["gelu.x"] = gx
    t["gelu.y"] = F.gelu(gx)
    t = {k: v.contiguous().float() for k, v in t.items()}
    save_file(t, str(OUT), metadata={"generator": "tools/gen_engine_golden.py", "torch": torch.__version__})
    print(f"wrote {OUT} ({OUT.stat().st_size} bytes) with torch {torch.__version__}")


if __name__ == "__main__":
    main()
