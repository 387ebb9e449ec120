#!/usr/bin/env python3
"""Conformance golden files for the DINOv2 and Depth Anything (DPT) models, from HF transformers itself.

Writes one directory per case under tests/fixtures/conform/<case>/, each holding exactly three files:

* config.json, model.safetensors -- as written by `model.save_pretrained(dir, safe_serialization=True)`
  (any other file save_pretrained writes is deleted). save_pretrained writes the *original* HF hub key names
  (e.g. `encoder.layer.0.attention.attention.query.weight`), not transformers 5's in-memory q_proj/o_proj names.
  The `dinov2_offset01` case also has the extra key `"interpolate_offset": 0.1` in its config.json.
* io.safetensors -- `pixel_values` [B,3,H,W] float32 (uniform [0,1) images, ImageNet-normalised) and the expected
  float32 outputs of the model in eval mode under torch.no_grad(), eager attention, on the CPU:
    Dinov2Model: `last_hidden_state` [B,1+N,D], `pooler_output` [B,D], and `hidden_states.{i}` [B,1+N,D] for
    i = 0..num_hidden_layers (0 = embeddings, i = output of layer i-1, none of them final-layernormed);
    DepthAnythingForDepthEstimation: `predicted_depth` [B,H,W].
  Metadata: {"torch", "transformers", "safetensors", "numpy", "case", "description"}. io.safetensors is written
  by a small byte-stable writer (save_io) so reruns give identical bytes; it is checked to load with safetensors.

The models are tiny and built from configs (no downloads). Every tensor of the state_dict is perturbed away from
its init value with fixed seeds, so LayerNorm weights, LayerScale lambdas and biases are not ones / zeros. For the
depth cases head.conv3.bias is then shifted (seeded, deterministic) so that ~90% of the relative ReLU output is
positive and the metric Sigmoid is not saturated. Each case is reloaded with from_pretrained and rerun to check
that the saved files reproduce io.safetensors exactly.

Peers recorded in the metadata (and expected; see tools/requirements.txt): torch 2.15.0, transformers 5.27.1,
safetensors 0.8.0, numpy 2.4.6. CPU only.

    tools/.venv/bin/python tools/gen_golden.py
"""
import json
import math
import pathlib
import shutil
import types

import numpy as np
import safetensors
import torch
import torch.nn.functional as F
import transformers
from safetensors.torch import load_file
from transformers import (
    DepthAnythingConfig,
    DepthAnythingForDepthEstimation,
    Dinov2Config,
    Dinov2Model,
    Dinov2WithRegistersConfig,
    Dinov2WithRegistersModel,
)

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "conform"
KEEP = {"config.json", "model.safetensors"}
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
MAX_DIR_BYTES = 2 * 1024 * 1024


# ---------------------------------------------------------------- helpers


def perturb_(model, seed):
    """Add seeded noise to every tensor of the state_dict (in place), scaled per kind of tensor.

    Matrices / conv kernels get N(0, 1/fan_in) so activations stay O(1) through the tiny nets; 1-D tensors
    (biases, LayerNorm weights and biases, LayerScale lambdas) get N(0, 0.1); the token / position embeddings
    get N(0, 0.5) so that the position embedding visibly matters.
    """
    g = torch.Generator().manual_seed(seed)
    transposed = {n for n, m in model.named_modules() if isinstance(m, torch.nn.ConvTranspose2d)}
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if not t.is_floating_point():
                continue
            if name.endswith(("position_embeddings", "cls_token", "mask_token")):
                std = 0.5
            elif t.ndim >= 2:
                # Linear [out,in], Conv2d [out,in,kh,kw]: fan_in = in*kh*kw.
                # ConvTranspose2d [in,out,k,k] with k == stride: each output sees `in` inputs.
                fan_in = t.shape[0] if name.rsplit(".", 1)[0] in transposed else math.prod(t.shape[1:])
                std = 1.0 / math.sqrt(fan_in)
            else:
                std = 0.1
            t.add_(torch.randn(t.shape, generator=g, dtype=t.dtype) * std)


def pixels(b, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    img = torch.rand(b, 3, h, w, generator=g)
    return ((img - MEAN) / STD).float().contiguous()


def eager(model):
    model.set_attn_implementation("eager")
    model.eval()
    return model


def save_io(path, tensors, meta):
    """safetensors file with a byte-stable header (safetensors' own writer emits the metadata map in random
    order, so the bytes would change on every run). Same layout as safetensors: u64 LE header length, JSON header
    (metadata first, then tensors by name), padded with spaces to 8 bytes, then the raw little-endian data."""
    header = {"__metadata__": dict(sorted(meta.items()))}
    blobs, off = [], 0
    for k in sorted(tensors):
        a = tensors[k].numpy().astype("<f4", copy=False)
        blobs.append(a.tobytes(order="C"))
        header[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(blobs[-1])]}
        off += len(blobs[-1])
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    with open(path, "wb") as f:
        f.write(len(h).to_bytes(8, "little") + h + b"".join(blobs))
    back = load_file(str(path))
    assert back.keys() == tensors.keys() and all(torch.equal(back[k], tensors[k]) for k in tensors)
    with safetensors.safe_open(str(path), "pt") as f:
        assert f.metadata() == meta


def write_case(name, model, io, description, extra_config=None, rerun=None):
    d = OUT / name
    if d.exists():
        shutil.rmtree(d)
    d.mkdir(parents=True)
    model.save_pretrained(d, safe_serialization=True)
    for p in d.iterdir():
        if p.name not in KEEP:
            if p.is_dir():
                shutil.rmtree(p)
            else:
                p.unlink()
    if extra_config:
        cfg_path = d / "config.json"
        cfg = json.loads(cfg_path.read_text())
        cfg.update(extra_config)
        cfg_path.write_text(json.dumps(cfg, indent=2, sort_keys=True) + "\n")
    io = {k: v.detach().to(torch.float32).contiguous() for k, v in io.items()}
    meta = {
        "torch": torch.__version__,
        "transformers": transformers.__version__,
        "safetensors": safetensors.__version__,
        "numpy": np.__version__,
        "case": name,
        "description": description,
    }
    save_io(d / "io.safetensors", io, meta)
    for p in d.iterdir():
        p.chmod(0o644)
    files = sorted(p.name for p in d.iterdir())
    assert files == ["config.json", "io.safetensors", "model.safetensors"], files
    size = sum(p.stat().st_size for p in d.iterdir())
    assert size < MAX_DIR_BYTES, (name, size)
    # Round trip: the saved files reload (from_pretrained, offline) into the same outputs.
    if rerun is not None:
        loaded = eager(type(model).from_pretrained(d))
        again = rerun(loaded)
        for k, v in io.items():
            assert torch.equal(again[k].float(), v), (name, k, (again[k] - v).abs().max())
    print(f"{name}: {size / 1024:.1f} KiB  " + ", ".join(f"{k}{list(v.shape)}" for k, v in io.items()))
    return d


def dinov2_outputs(model, pv):
    with torch.no_grad():
        out = model(pixel_values=pv, output_hidden_states=True)
    io = {
        "pixel_values": pv,
        "last_hidden_state": out.last_hidden_state,
        "pooler_output": out.pooler_output,
    }
    assert len(out.hidden_states) == model.config.num_hidden_layers + 1
    for i, h in enumerate(out.hidden_states):
        io[f"hidden_states.{i}"] = h
    # Facts the notes rely on: pooler = CLS of the final-layernormed sequence, hidden_states[-1] is pre-layernorm.
    assert torch.equal(out.pooler_output, out.last_hidden_state[:, 0])
    assert torch.allclose(model.layernorm(out.hidden_states[-1]), out.last_hidden_state, atol=1e-6)
    return io


def offset_interpolate_pos_encoding(self, embeddings, height, width, offset=0.1):
    """facebookresearch/dinov2 `interpolate_pos_encoding` (interpolate_offset=0.1, antialias=False), in HF terms."""
    npatch = embeddings.shape[1] - 1
    N = self.position_embeddings.shape[1] - 1
    if npatch == N and height == width:
        return self.position_embeddings
    pos_embed = self.position_embeddings.float()
    class_pos_embed = pos_embed[:, :1]
    patch_pos_embed = pos_embed[:, 1:]
    dim = embeddings.shape[-1]
    ph, pw = self.patch_embeddings.patch_size
    h0, w0 = height // ph, width // pw
    M = int(math.sqrt(N))
    assert M * M == N
    patch_pos_embed = F.interpolate(
        patch_pos_embed.reshape(1, M, M, dim).permute(0, 3, 1, 2),
        scale_factor=((h0 + offset) / M, (w0 + offset) / M),
        mode="bicubic",
        antialias=False,
    )
    assert tuple(patch_pos_embed.shape[-2:]) == (h0, w0), patch_pos_embed.shape
    patch_pos_embed = patch_pos_embed.permute(0, 2, 3, 1).reshape(1, -1, dim)
    return torch.cat((class_pos_embed, patch_pos_embed), dim=1).to(embeddings.dtype)


def patch_offset(model):
    """Monkeypatch this model instance's position-embedding resize to the original DINOv2 one."""
    emb = model.embeddings
    emb.interpolate_pos_encoding = types.MethodType(offset_interpolate_pos_encoding, emb)
    return model


def dinov2_config(**kw):
    base = dict(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=2,
        mlp_ratio=4,
        image_size=56,
        patch_size=14,
        layer_norm_eps=1e-6,
        layerscale_value=1.0,
        qkv_bias=True,
        hidden_act="gelu",
        use_swiglu_ffn=False,
    )
    base.update(kw)
    return Dinov2Config(**base)


# ---------------------------------------------------------------- cases


def case_dinov2_native_square():
    torch.manual_seed(101)
    model = eager(Dinov2Model(dinov2_config()))
    perturb_(model, 1101)
    pv = pixels(2, 56, 56, 2101)
    io = dinov2_outputs(model, pv)
    write_case(
        "dinov2_native_square",
        model,
        io,
        "Dinov2Model D=32, 2 layers, 2 heads (hd 16), image_size 56 (4x4 grid); input 2x3x56x56 = native grid, "
        "so HF adds the raw position embeddings without interpolation.",
        rerun=lambda m: dinov2_outputs(m, pv),
    )


def case_dinov2_nonsquare():
    torch.manual_seed(102)
    model = eager(Dinov2Model(dinov2_config(num_hidden_layers=3, num_attention_heads=4)))
    perturb_(model, 1102)
    pv = pixels(2, 42, 70, 2102)
    io = dinov2_outputs(model, pv)
    write_case(
        "dinov2_nonsquare",
        model,
        io,
        "Dinov2Model D=32, 3 layers, 4 heads (hd 8), image_size 56 (4x4 grid); input 2x3x42x70 (3x5 grid): "
        "HF interpolate_pos_encoding, bicubic size=(3,5), align_corners=False, fp32.",
        rerun=lambda m: dinov2_outputs(m, pv),
    )


def case_dinov2_offset01():
    torch.manual_seed(103)
    model = eager(Dinov2Model(dinov2_config(num_hidden_layers=2, num_attention_heads=2, image_size=70)))
    perturb_(model, 1103)
    pv = pixels(2, 70, 42, 2103)
    with torch.no_grad():
        hf_last = model(pixel_values=pv).last_hidden_state.clone()
    emb = patch_offset(model).embeddings
    io = dinov2_outputs(model, pv)
    diff = (io["last_hidden_state"] - hf_last).abs().max().item()
    assert diff > 1e-3, f"offset interpolation indistinguishable from HF's ({diff})"
    # The patched method must not change the square native path.
    sq = pixels(1, 70, 70, 3103)
    with torch.no_grad():
        a = emb.interpolate_pos_encoding(emb.patch_embeddings(sq).new_zeros(1, 26, 32), 70, 70)
    assert torch.equal(a, emb.position_embeddings)
    del emb.interpolate_pos_encoding  # back to the class method so save_pretrained sees a plain model
    write_case(
        "dinov2_offset01",
        model,
        io,
        "Dinov2Model D=32, 2 layers, 2 heads (hd 16), image_size 70 (5x5 grid); input 2x3x70x42 (5x3 grid) with the "
        "ORIGINAL facebookresearch/dinov2 pos-embed resize: bicubic scale_factor=((5+0.1)/5, (3+0.1)/5), "
        "antialias=False, align_corners=False (note the 5->5 axis is NOT an identity). config.json has "
        f"interpolate_offset=0.1. Max |diff| of last_hidden_state vs current HF size= resize: {diff:.3g}.",
        extra_config={"interpolate_offset": 0.1},
        rerun=lambda m: dinov2_outputs(patch_offset(m), pv),
    )


def depth_anything(seed, out_indices, num_layers, depth_type, max_depth=None, image_size=56):
    torch.manual_seed(seed)
    backbone = dinov2_config(
        num_hidden_layers=num_layers,
        num_attention_heads=2,
        image_size=image_size,
        out_indices=out_indices,
        apply_layernorm=True,
        reshape_hidden_states=False,
    )
    kw = dict(
        backbone_config=backbone,
        patch_size=14,
        reassemble_hidden_size=32,
        reassemble_factors=[4, 2, 1, 0.5],
        neck_hidden_sizes=[8, 16, 24, 32],
        fusion_hidden_size=16,
        head_in_index=-1,
        head_hidden_size=8,
        depth_estimation_type=depth_type,
    )
    if max_depth is not None:
        kw["max_depth"] = max_depth
    model = eager(DepthAnythingForDepthEstimation(DepthAnythingConfig(**kw)))
    perturb_(model, seed + 1000)
    return model


def calibrate_head_(model, pv, depth_type):
    """Shift head.conv3.bias so the final activation is informative: for ReLU ~90% of the pre-activations are
    positive; for Sigmoid they are centred on 0. (A data-dependent but seeded and deterministic tweak.)"""
    pre = {}
    hook = model.head.conv3.register_forward_hook(lambda m, a, o: pre.__setitem__("z", o.detach().clone()))
    with torch.no_grad():
        model(pixel_values=pv)
    hook.remove()
    z = pre["z"].flatten()
    shift = -torch.quantile(z, 0.1) if depth_type == "relative" else -z.mean()
    with torch.no_grad():
        model.head.conv3.bias.add_(shift)


def da_outputs(model, pv):
    with torch.no_grad():
        out = model(pixel_values=pv)
    d = out.predicted_depth
    assert d.shape == (pv.shape[0], pv.shape[2], pv.shape[3]), d.shape
    return {"pixel_values": pv, "predicted_depth": d}


def case_depth_anything_relative():
    model = depth_anything(104, [1, 2, 3, 4], 4, "relative")
    pv = pixels(2, 56, 84, 2104)
    calibrate_head_(model, pv, "relative")
    io = da_outputs(model, pv)
    frac = (io["predicted_depth"] > 0).float().mean().item()
    write_case(
        "depth_anything_relative",
        model,
        io,
        "DepthAnythingForDepthEstimation, Dinov2 backbone D=32, 4 layers, 2 heads, image_size 56, out_indices "
        "[1,2,3,4], apply_layernorm, no reshape; neck [8,16,24,32], fusion 16, head 8, relative (final ReLU); "
        f"input 2x3x56x84 (4x6 grid). {frac:.0%} of predicted_depth > 0.",
        rerun=lambda m: da_outputs(m, pv),
    )


def case_depth_anything_metric():
    model = depth_anything(105, [1, 2, 3, 4], 4, "metric", max_depth=80)
    pv = pixels(2, 70, 42, 2105)
    calibrate_head_(model, pv, "metric")
    io = da_outputs(model, pv)
    write_case(
        "depth_anything_metric",
        model,
        io,
        "DepthAnythingForDepthEstimation as depth_anything_relative but metric: final Sigmoid times max_depth 80; "
        "input 2x3x70x42 (5x3 grid; the x0.5 reassemble gives 3x2).",
        rerun=lambda m: da_outputs(m, pv),
    )


def case_depth_anything_v2_layers():
    model = depth_anything(106, [1, 3, 4, 6], 6, "relative", image_size=70)
    pv = pixels(2, 42, 98, 2106)
    calibrate_head_(model, pv, "relative")
    io = da_outputs(model, pv)
    frac = (io["predicted_depth"] > 0).float().mean().item()
    write_case(
        "depth_anything_v2_layers",
        model,
        io,
        "DepthAnythingForDepthEstimation, Dinov2 backbone D=32, 6 layers, image_size 70 (5x5 grid), spread-out "
        "V2-style out_indices [1,3,4,6] (stage k = output of layer k-1, layernormed); relative; "
        f"input 2x3x42x98 (3x7 grid). {frac:.0%} of predicted_depth > 0.",
        rerun=lambda m: da_outputs(m, pv),
    )


def case_dinov2_registers_swiglu():
    torch.manual_seed(107)
    cfg = Dinov2WithRegistersConfig(
        hidden_size=32,
        num_hidden_layers=2,
        num_attention_heads=4,
        mlp_ratio=4,
        image_size=70,
        patch_size=14,
        layer_norm_eps=1e-6,
        layerscale_value=1.0,
        qkv_bias=True,
        hidden_act="gelu",
        use_swiglu_ffn=True,
        num_register_tokens=4,
    )
    model = eager(Dinov2WithRegistersModel(cfg))
    perturb_(model, 1107)
    pv = pixels(2, 42, 98, 2107)
    io = dinov2_outputs(model, pv)
    write_case(
        "dinov2_registers_swiglu",
        model,
        io,
        "Dinov2WithRegistersModel D=32, 2 layers, 4 heads, 4 register tokens, SwiGLU FFN, image_size 70 (5x5 grid); "
        "input 2x3x42x98 (3x7 grid): antialiased bicubic pos-embed resize, down on one axis and up on the other.",
        rerun=lambda m: dinov2_outputs(m, pv),
    )


def main():
    torch.set_num_threads(1)  # deterministic CPU reductions
    OUT.mkdir(parents=True, exist_ok=True)
    case_dinov2_native_square()
    case_dinov2_nonsquare()
    case_dinov2_offset01()
    case_depth_anything_relative()
    case_depth_anything_metric()
    case_depth_anything_v2_layers()
    case_dinov2_registers_swiglu()


if __name__ == "__main__":
    main()
