#!/usr/bin/env python3
"""Fixtures for the PyTorch checkpoint reader (src/weights/torch.rs), written by torch.save itself.

Writes, in tests/fixtures/torch/:
- small.pth: torch's zip format (archive folder `small/`), an OrderedDict holding f32 / f16 / bf16 /
  f64 / int64 / int32 / uint8 / bool tensors, a transposed (non-contiguous) tensor, two views into the
  middle of one shared storage, a 0-d and an empty tensor, an nn.Parameter, a Linear's state dict
  (with its `_metadata`), an Adam state dict (int keys, tuples, None), a nested dict and plain int /
  float / bool / str / bytes values;
- small.json: the same values, tensors gathered row-major (f16 / bf16 widened to f32 exactly, f64 kept
  as f64: the reader rounds it to f32), tagged so that JSON keeps dict order, int keys and tuples:
  {"tensor": dtype, "shape": [...], "data": [...]}, {"dict": [[key, value], ...]}, {"tuple": [...]}
  (lists are JSON arrays), {"bytes": [...]}; "torch_version" names the torch that wrote them;
- legacy.pth: a few of the same tensors in the legacy (pre-1.6) format, which the reader refuses.

Run with torch 2.15.0 (tools/requirements.txt); the files committed were written by that version:

    tools/.venv/bin/python tools/gen_torch_fixture.py
"""
import collections
import json
import pathlib

import torch

OUT = pathlib.Path(__file__).resolve().parent.parent / "tests" / "fixtures" / "torch"


def checkpoint():
    g = torch.Generator().manual_seed(0)
    shared = torch.arange(24, dtype=torch.float32) * 0.25 - 3.0  # one storage of 24 elements
    lin = torch.nn.Linear(3, 2)
    with torch.no_grad():
        lin.weight.copy_(torch.randn(2, 3, generator=g))
        lin.bias.copy_(torch.randn(2, generator=g))
    opt = torch.optim.Adam(lin.parameters(), lr=1e-3)
    lin(torch.randn(4, 3, generator=g)).square().sum().backward()
    opt.step()

    sd = collections.OrderedDict()
    sd["f32"] = torch.randn(2, 3, generator=g)
    sd["f16"] = torch.randn(5, generator=g).half()
    sd["bf16"] = torch.randn(2, 2, generator=g).bfloat16()
    sd["f64"] = torch.randn(3, generator=g, dtype=torch.float64)
    sd["i64"] = torch.tensor([0, -1, 2**62 - 5, -(2**62), 7], dtype=torch.int64)
    sd["i32"] = torch.tensor([[-(2**31), 5], [2**31 - 1, 0]], dtype=torch.int32)
    sd["u8"] = torch.tensor([0, 128, 255], dtype=torch.uint8)
    sd["bool"] = torch.tensor([True, False, True])
    sd["transposed"] = torch.randn(3, 4, generator=g).t()  # (4, 3), stride (1, 4)
    sd["middle"] = shared[5:17].view(3, 4)  # storage offset 5 of the shared 24
    sd["middle_strided"] = shared[2:20:3]  # offset 2, stride 3, same storage
    sd["scalar"] = torch.tensor(1.5)
    sd["empty"] = torch.zeros(0, 3)
    sd["param"] = torch.nn.Parameter(torch.tensor([0.5, -0.25]))
    sd["linear"] = lin.state_dict()
    sd["adam"] = opt.state_dict()
    sd["nested"] = {"lr": 0.001, "betas": (0.9, 0.999), 3: {"flag": True, "none": None}, "list": [1, 2.5, "x"]}
    sd["int"] = 7
    sd["big_int"] = -(2**40) + 3
    sd["float"] = -2.5
    sd["flag"] = False
    sd["name"] = "héllo"
    sd["blob"] = b"\x00\xffab"
    assert not sd["transposed"].is_contiguous()
    assert sd["middle"].untyped_storage().data_ptr() == shared.untyped_storage().data_ptr()
    return sd


def tagged(v):
    """The JSON form described in the module docstring."""
    if isinstance(v, torch.Tensor):
        t = v.detach()
        dtype = str(t.dtype).removeprefix("torch.")
        if t.dtype in (torch.float16, torch.bfloat16):
            t = t.float()
        return {"tensor": dtype, "shape": list(t.shape), "data": t.reshape(-1).tolist()}
    if isinstance(v, dict):
        return {"dict": [[tagged(k), tagged(x)] for k, x in v.items()]}
    if isinstance(v, tuple):
        return {"tuple": [tagged(x) for x in v]}
    if isinstance(v, list):
        return [tagged(x) for x in v]
    if isinstance(v, bytes):
        return {"bytes": list(v)}
    assert v is None or isinstance(v, (bool, int, float, str)), type(v)
    return v


def main():
    OUT.mkdir(parents=True, exist_ok=True)
    sd = checkpoint()
    torch.save(sd, OUT / "small.pth")
    # What torch itself reads back, with the restricted unpickler the Rust reader mirrors.
    back = torch.load(OUT / "small.pth", weights_only=True)
    assert list(back) == list(sd)
    doc = {"torch_version": torch.__version__, "value": tagged(back)}
    (OUT / "small.json").write_text(json.dumps(doc, ensure_ascii=False, indent=1) + "\n")
    legacy = collections.OrderedDict((k, sd[k]) for k in ("f32", "i64", "middle"))
    torch.save(legacy, OUT / "legacy.pth", _use_new_zipfile_serialization=False)
    for f in sorted(OUT.iterdir()):
        print(f"{f.name}: {f.stat().st_size} bytes")


if __name__ == "__main__":
    main()
