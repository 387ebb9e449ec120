#!/usr/bin/env python3
"""Checkpoint-loading golden files: tiny DINO-SD / DINOv2 / Depth Anything checkpoints written exactly as their
authors' code writes them, plus the outputs the authors' modules compute from them.

    tools/.venv/bin/python tools/gen_weights_golden.py \
        --dinosd /tmp/DINO-SD --da1 /tmp/Depth-Anything --da2 /tmp/Depth-Anything-V2

The three arguments are extracted checkouts of hitcslj/DINO-SD (bb5dacb), LiheYoung/Depth-Anything (1d03336) and
DepthAnything/Depth-Anything-V2 (a561b84). The mirrors lack some large asset blobs, so extract only what is used:
    git -C /work/.mirror/hitcslj+DINO-SD/repo archive HEAD | tar -x -C /tmp/DINO-SD
    git -C /work/.mirror/LiheYoung+Depth-Anything/repo archive HEAD -- depth_anything torchhub | tar -x -C /tmp/Depth-Anything
    git -C /work/.mirror/DepthAnything+Depth-Anything-V2/repo archive HEAD -- depth_anything_v2 \
        metric_depth/depth_anything_v2 | tar -x -C /tmp/Depth-Anything-V2
(git may still print "invalid object" for an asset outside the pathspec; the archive is complete.)
Their modules are imported from there (nothing of theirs is copied into this project); the sha256 of every
source file a case depends on is recorded in that case's metadata ("peer_sources").

Writes tests/fixtures/weights/ (README.md lists the cases):

* runner/weights_0/ -- what DINO-SD's runner_dinosd.py `save_model` writes at step 0 (one AdamW step, one
  CosineAnnealingWarmRestarts step): `encoder.pth` = `DINO_Encoder.state_dict()` (`pretrained.*`, hub DINOv2
  layout) plus the plain entries `height`=56, `width`=112, `use_stereo`=False; `depth.pth` =
  `DPT_decoder_ADJ(encoder='vits', features=16, out_channels=[8,16,32,32], use_bn=True).state_dict()` (with
  `decoder_cross.{0,1}.decoder.{0..7}.*` of SimpleAdj(num_heads=8, iter_num=4) and int64 `num_batches_tracked`);
  `adam.pth` = the AdamW state dict with the runner's three param groups (pose [] lr 1e-4, encoder lr 5e-6,
  decoder lr 5e-5, torch defaults otherwise: weight_decay 0.01) after one step on the code's SILog loss
  (sqrt(mean g^2 - 0.5 mean(g)^2) against a seeded random ground truth), the models in train mode as the runner
  trains (so BatchNorm running stats moved once and num_batches_tracked grew by one), then one scheduler step
  with T_0 = 3516 (= nuScenes' 28130 train samples / 4 GPUs / 2, the runner's len(loader) // 2), which leaves
  `initial_lr` in every group. Parameters that get no gradient (mask_token, the six dead SimpleAdj blocks per
  level, refinenet4.resConfUnit1) have no optimizer state, as under the runner's find_unused_parameters DDP.
  Plain `torch.save` (zip format).
  io.safetensors: `pixels` [6,3,56,112] uniform [0,1) (un-normalised, as the authors feed it); `disp`
  [6,1,56,112] = decoder(*encoder(pixels))[("disp", 0)] (sigmoid); `depth` = disp_to_depth(disp, 0.1, 80)[1];
  `disp_flip` = the same for torch.flip(pixels, [3]) (not flipped back); `depth_tta` = the runner's `val()` flip
  TTA: both disparities through disp_to_depth, fused with its layers.py `post_process_inv_depth` (PackNet), then
  1 / fused. (The fuse is a per-pixel convex combination, so this equals disp_to_depth of the fused sigmoid
  disparity up to rounding; the file follows the authors' order of operations.)
* runner_safetensors/weights_0/ -- the same two state dicts as `encoder.safetensors` / `depth.safetensors`
  (safetensors.torch.save_file of {k: torch.as_tensor(v)}: `height`, `width` 0-dim int64, `use_stereo` 0-dim bool,
  num_batches_tracked int64). Shares runner/'s io.safetensors.
* runner_ddp/weights_0/ -- encoder.pth / depth.pth as a DDP save that forgot `.module`: `state_dict()` of a module
  holding the model as `.module`, so every tensor key starts with `module.`; in encoder.pth the three plain
  entries stay unprefixed because the runner adds them after `state_dict()`. No adam.pth. Shares runner/'s io.
* runner_foreign/weights_0/ -- runner's encoder.pth (same bytes) and depth.pth with one extra key
  `scratch.output_conv3.weight` [4,4] that no module has.
* dinov2/ -- hub checkpoints (`dinov2_vits14_pretrain.pth` layout, no prefix) of the tiny ViT (depth 4):
  `dinov2_tiny14_pretrain.pth` float32 and `dinov2_tiny14_reg4_pretrain.pth` (4 registers) float64.
  io.safetensors: `pixels` [2,3,56,84] (ImageNet-normalised), `plain.feats.{0..3}` and `reg.feats.{0..3}` =
  get_intermediate_layers(pixels, 4, reshape=True, norm=True), each [2,32,4,6].
* depth_anything_v1/depth_anything_vits14.pth -- V1 `DPT_DINOv2(encoder='vits', features=16,
  out_channels=[8,16,32,32], use_bn=False, use_clstoken=False, localhub=True)` (`pretrained.*`, `depth_head.*`),
  ViT depth 4. io: `pixel_values` [2,3,56,84] ImageNet-normalised, `depth` [2,56,84] = model(pixel_values).
* depth_anything_v2/depth_anything_v2_vits.pth -- V2 `DepthAnythingV2(encoder='vits', features=16,
  out_channels=[8,16,32,32])`, ViT depth 12 (blocks [2,5,8,11] are read), saved float16; the expected output is
  computed with the f16-rounded weights cast back to float32. io as V1.
* depth_anything_v2_metric/depth_anything_v2_metric_vkitti_vits.pth -- metric_depth's `DepthAnythingV2(...,
  max_depth=80.0)` (Sigmoid head x max_depth), depth 12, saved bfloat16 (expected output from the bf16-rounded
  weights). io as V1.
* legacy/legacy.pth -- a two-tensor state dict (`conv.weight` [4,3,3,3], `conv.bias` [4]) written by
  torch.save(..., _use_new_zipfile_serialization=False).

Tiny models, built from the real modules. The DINOv2 everywhere is the hub `DinoVisionTransformer` (from the V1
torchhub copy, torchhub/facebookresearch_dinov2_main/vision_transformer.py, for DINO-SD's encoder, dinov2/ and V1;
from depth_anything_v2/dinov2.py, resp. metric_depth/depth_anything_v2/dinov2.py, for V2) with patch 14,
embed_dim 32, num_heads 1 (head dim 32; the loader takes D / 64 heads, at least 1, as in every published DINOv2), mlp_ratio 4, img_size 98 (7x7 position
grid), init_values 1.0, ffn "mlp", block_chunks 0, block_fn = NestedTensorBlock with MemEffAttention (falls back to
plain attention without xformers), and the hub's interpolation defaults: offset 0.1 / no antialias; with
registers num_register_tokens 4, antialias on, offset 0.0. The authors' / DA constructors hard-code a ViT-S width
(384) for `projects`, so each model is built with encoder='vits' (DINO_Encoder and V1 load the full ViT-S through
torch.hub.load(..., source='local') from the V1 checkout, run with the working directory there), then
`.pretrained` is replaced by the tiny ViT and each `projects[i]` by a new nn.Conv2d(32, out_channels[i], 1):
same module structure and key names, smaller width. SyncBatchNorm conversion (runner) is skipped: it keeps the
keys and cannot run on the CPU.

Every tensor of each state_dict is perturbed away from its init with fixed seeds: matrices / kernels
+N(0, 1/fan_in), 1-D tensors (biases, LayerNorm / BatchNorm weights, LayerScale gammas) +N(0, 0.1), token and
position embeddings +N(0, 0.5); BatchNorm running_mean ~ N(0, 0.2), running_var ~ U(0.5, 2), num_batches_tracked
a seeded int. The last conv of each head is then rescaled / shifted (seeded, data-dependent, deterministic) so
that the DINO-SD sigmoid disparity and the metric sigmoid are spread (not saturated) and ~90% of the relative
Depth Anything outputs are > 0. Outputs: eval mode, torch.no_grad(), CPU, float32, one thread.

Stand-ins (no extra installs): networks/transformer.py imports `timm` (Mlp, to_2tuple, trunc_normal_, DropPath);
timm is not installed, so a minimal `timm` module is put into sys.modules: to_2tuple and trunc_normal_ behave as
timm's, Mlp is shadowed by transformer.py's own Mlp class, and DropPath (used only when drop_path > 0, never here)
refuses to be built. If `cv2`, `torchvision` or `huggingface_hub` cannot be imported, equally minimal stand-ins
cover what depth_anything_v2/dpt.py and depth_anything/dpt.py touch at import time (cv2 constants, Compose,
PyTorchModelHubMixin); they are used only by infer_image / from_pretrained, never here.

Byte stability: io.safetensors goes through a small writer with a sorted header; torch.save's zip output is
deterministic; the legacy writer names storages by memory address (str(storage._cdata)), so legacy.pth's storage
keys are renamed to "0", "1" (order of first use) and the storage blocks re-ordered to match; the file is checked
to load back. Reruns give identical bytes.

Peers recorded in every io.safetensors metadata: torch 2.15.0, safetensors 0.8.0, numpy 2.4.6 (tools/requirements.txt).
"""
import argparse
import collections
import contextlib
import hashlib
import importlib
import importlib.util
import io
import json
import math
import os
import pathlib
import pickle
import pickletools
import shutil
import sys
import types
from functools import partial

import numpy as np
import safetensors
import torch
import torch.nn as nn
from safetensors.torch import load_file, save_file

ROOT = pathlib.Path(__file__).resolve().parent.parent
OUT = ROOT / "tests" / "fixtures" / "weights"
MEAN = torch.tensor([0.485, 0.456, 0.406]).view(1, 3, 1, 1)
STD = torch.tensor([0.229, 0.224, 0.225]).view(1, 3, 1, 1)
OUT_CHANNELS = [8, 16, 32, 32]
FEATURES = 16
EMBED = 32
MAX_TOTAL_BYTES = 10 * 1024 * 1024
REGEN = "tools/.venv/bin/python tools/gen_weights_golden.py --dinosd /tmp/DINO-SD --da1 /tmp/Depth-Anything --da2 /tmp/Depth-Anything-V2"


# ---------------------------------------------------------------- stand-ins and imports


def install_stand_ins():
    """The minimal `timm` networks/transformer.py imports (always; timm is not installed), and cv2 / torchvision /
    huggingface_hub stand-ins only where the real package cannot be imported."""

    def module(name, **attrs):
        m = types.ModuleType(name)
        m.__dict__.update(attrs)
        m.__stand_in__ = True
        sys.modules[name] = m
        return m

    def to_2tuple(x):
        if isinstance(x, (list, tuple)):
            return tuple(x)
        return (x, x)

    class NoMlp(nn.Module):
        def __init__(self, *a, **k):
            raise RuntimeError("timm stand-in: timm.layers.Mlp is not provided (transformer.py defines its own)")

    class DropPath(nn.Module):
        def __init__(self, drop_prob=0.0, *a, **k):
            super().__init__()
            if drop_prob:
                raise RuntimeError("timm stand-in: DropPath with drop_prob > 0 is not provided")

        def forward(self, x):
            return x

    timm = module("timm")
    layers = module("timm.layers", Mlp=NoMlp, to_2tuple=to_2tuple, trunc_normal_=nn.init.trunc_normal_, DropPath=DropPath)
    layers.mlp = module("timm.layers.mlp", Mlp=NoMlp)
    layers.helpers = module("timm.layers.helpers", to_2tuple=to_2tuple)
    timm.layers = layers
    timm.models = module("timm.models")
    timm.models.layers = module("timm.models.layers", DropPath=DropPath, Mlp=NoMlp, to_2tuple=to_2tuple,
                                trunc_normal_=nn.init.trunc_normal_)

    def unavailable(name):
        def f(*a, **k):
            raise RuntimeError(f"stand-in: {name} is not available in this environment")
        return f

    try:
        import cv2  # noqa: F401
    except ImportError:
        # OpenCV's values of the constants the DA V2 transforms name at import time.
        module("cv2", INTER_NEAREST=0, INTER_LINEAR=1, INTER_CUBIC=2, INTER_AREA=3, COLOR_BGR2RGB=4,
               resize=unavailable("cv2.resize"), cvtColor=unavailable("cv2.cvtColor"))
    try:
        import torchvision.transforms  # noqa: F401
    except ImportError:
        tv = module("torchvision")
        tv.transforms = module("torchvision.transforms", Compose=unavailable("torchvision.transforms.Compose"))
    try:
        from huggingface_hub import PyTorchModelHubMixin, hf_hub_download  # noqa: F401
    except ImportError:
        module("huggingface_hub", PyTorchModelHubMixin=type("PyTorchModelHubMixin", (), {}),
               hf_hub_download=unavailable("hf_hub_download"))


@contextlib.contextmanager
def cwd(path):
    old = os.getcwd()
    os.chdir(path)
    try:
        yield
    finally:
        os.chdir(old)


def load_file_module(name, path):
    spec = importlib.util.spec_from_file_location(name, path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class Peers:
    """The authors' modules, imported from the extracted checkouts."""

    def __init__(self, dinosd, da1, da2):
        self.dinosd, self.da1, self.da2 = pathlib.Path(dinosd), pathlib.Path(da1), pathlib.Path(da2)
        self.hub = self.da1 / "torchhub" / "facebookresearch_dinov2_main"
        for p in (self.dinosd / "networks" / "dino" / "dpt_decoder_adj.py", self.da1 / "depth_anything" / "dpt.py",
                  self.hub / "hubconf.py", self.da2 / "depth_anything_v2" / "dpt.py",
                  self.da2 / "metric_depth" / "depth_anything_v2" / "dpt.py"):
            assert p.is_file(), f"missing {p}"
        install_stand_ins()
        # DINOv2 hub copy of Depth Anything V1 (what DINO_Encoder's torch.hub.load(..., source='local') imports).
        sys.path.insert(0, str(self.hub))
        self.hub_vit = importlib.import_module("vision_transformer")
        self.hub_layers = importlib.import_module("dinov2.layers")
        # DINO-SD: networks.dino (namespace package `networks`: its init file is named __init_.py) and layers.py.
        sys.path.insert(0, str(self.dinosd))
        self.dino = importlib.import_module("networks.dino")
        self.transformer = importlib.import_module("networks.transformer")
        self.dinosd_layers = load_file_module("dinosd_layers", self.dinosd / "layers.py")
        sys.path.remove(str(self.dinosd))
        # Depth Anything V1.
        sys.path.insert(0, str(self.da1))
        self.da1_dpt = importlib.import_module("depth_anything.dpt")
        sys.path.remove(str(self.da1))
        # Depth Anything V2, relative then metric (both packages are named depth_anything_v2).
        self.da2_dpt, self.da2_dino = self._import_v2(self.da2)
        self.da2m_dpt, self.da2m_dino = self._import_v2(self.da2 / "metric_depth")
        assert self.da2m_dpt is not self.da2_dpt

    @staticmethod
    def _import_v2(root):
        for k in [k for k in sys.modules if k == "depth_anything_v2" or k.startswith("depth_anything_v2.")]:
            del sys.modules[k]
        sys.path.insert(0, str(root))
        try:
            dpt = importlib.import_module("depth_anything_v2.dpt")
            dino = importlib.import_module("depth_anything_v2.dinov2")
        finally:
            sys.path.remove(str(root))
        assert pathlib.Path(dpt.__file__).resolve().is_relative_to(pathlib.Path(root).resolve()), dpt.__file__
        return dpt, dino

    def sources(self, *rel):
        """'repo:path@sha256[:16]' for the source files a case depends on."""
        out = []
        for r in rel:
            repo, path = r.split(":", 1)
            base = {"hitcslj/DINO-SD": self.dinosd, "LiheYoung/Depth-Anything": self.da1,
                    "DepthAnything/Depth-Anything-V2": self.da2}[repo]
            digest = hashlib.sha256((base / path).read_bytes()).hexdigest()[:16]
            out.append(f"{repo}:{path}@{digest}")
        return ", ".join(out)


HUB_FILES = ("LiheYoung/Depth-Anything:torchhub/facebookresearch_dinov2_main/hubconf.py",
             "LiheYoung/Depth-Anything:torchhub/facebookresearch_dinov2_main/vision_transformer.py",
             "LiheYoung/Depth-Anything:torchhub/facebookresearch_dinov2_main/dinov2/layers/attention.py",
             "LiheYoung/Depth-Anything:torchhub/facebookresearch_dinov2_main/dinov2/layers/block.py")


# ---------------------------------------------------------------- models


def tiny_vit(vit_module, block_module, depth, seed, registers=False):
    """The hub DinoVisionTransformer at the tiny width, with the hub's per-variant interpolation defaults."""
    torch.manual_seed(seed)
    kw = dict(num_register_tokens=4, interpolate_antialias=True, interpolate_offset=0.0) if registers else \
        dict(num_register_tokens=0, interpolate_antialias=False, interpolate_offset=0.1)
    return vit_module.DinoVisionTransformer(
        img_size=98,
        patch_size=14,
        embed_dim=EMBED,
        depth=depth,
        num_heads=1,
        mlp_ratio=4,
        block_fn=partial(block_module.NestedTensorBlock, attn_class=block_module.MemEffAttention),
        init_values=1.0,
        ffn_layer="mlp",
        block_chunks=0,
        **kw,
    )


def narrow_projects_(head):
    """Replace the ViT-S-wide (384 -> c) 1x1 projections by 32 -> c ones, same structure."""
    for i, c in enumerate(OUT_CHANNELS):
        old = head.projects[i]
        assert isinstance(old, nn.Conv2d) and old.kernel_size == (1, 1) and old.out_channels == c
        head.projects[i] = nn.Conv2d(EMBED, c, kernel_size=1, stride=1, padding=0)


def perturb_(model, seed):
    g = torch.Generator().manual_seed(seed)
    transposed = {n for n, m in model.named_modules() if isinstance(m, nn.ConvTranspose2d)}
    with torch.no_grad():
        for name, t in model.state_dict().items():
            if name.endswith("num_batches_tracked"):
                t.fill_(int(torch.randint(100, 10000, (1,), generator=g)))
                continue
            assert t.is_floating_point(), name
            if name.endswith("running_var"):
                t.copy_(torch.rand(t.shape, generator=g) * 1.5 + 0.5)
            elif name.endswith("running_mean"):
                t.copy_(torch.randn(t.shape, generator=g) * 0.2)
            elif name.endswith(("pos_embed", "cls_token", "mask_token", "register_tokens")):
                t.add_(torch.randn(t.shape, generator=g) * 0.5)
            elif t.ndim >= 2:
                fan_in = t.shape[0] if name.rsplit(".", 1)[0] in transposed else math.prod(t.shape[1:])
                t.add_(torch.randn(t.shape, generator=g) / math.sqrt(fan_in))
            else:
                t.add_(torch.randn(t.shape, generator=g) * 0.1)


def check_perturbed(model):
    """No tensor is left at a constant init value (ones / zeros / one repeated value)."""
    for name, t in model.state_dict().items():
        if name.endswith("num_batches_tracked"):
            assert int(t) > 0, name
        elif t.numel() > 1:
            assert t.float().std() > 0, name
        else:
            assert float(t) not in (0.0, 1.0), name


def calibrate_(conv, capture, target_std=None, quantile=None):
    """Rescale (target_std) and shift the last conv so its output z is centred (or has `quantile` of it <= 0)."""
    z = capture().flatten().double()
    with torch.no_grad():
        s = target_std / z.std().item() if target_std else 1.0
        centre = torch.quantile(z, quantile).item() if quantile is not None else z.mean().item()
        conv.weight.mul_(s)
        conv.bias.sub_(centre).mul_(s)


def pre_activation(model, conv, run):
    box = {}
    hook = conv.register_forward_hook(lambda m, a, o: box.__setitem__("z", o.detach().clone()))
    with torch.no_grad():
        run(model)
    hook.remove()
    return box["z"]


def imagenet_pixels(b, h, w, seed):
    g = torch.Generator().manual_seed(seed)
    return ((torch.rand(b, 3, h, w, generator=g) - MEAN) / STD).contiguous()


def round_through_(model, dtype):
    """Cast the model to `dtype` (what gets saved) and back to float32 (what the expected output uses)."""
    model.to(dtype)
    sd = model.state_dict()
    model.float()
    return sd


# ---------------------------------------------------------------- writers


def save_io(path, tensors, meta):
    """safetensors with a byte-stable header (safetensors' own writer orders the metadata map randomly): u64 LE
    header length, JSON header (metadata first, then tensors by name), space-padded to 8 bytes, then the
    little-endian float32 data. Checked to load back with safetensors."""
    tensors = {k: v.detach().to(torch.float32).contiguous() for k, v in tensors.items()}
    header = {"__metadata__": dict(sorted(meta.items()))}
    blobs, off = [], 0
    for k in sorted(tensors):
        a = tensors[k].numpy().astype("<f4", copy=False)
        blobs.append(a.tobytes(order="C"))
        header[k] = {"dtype": "F32", "shape": list(a.shape), "data_offsets": [off, off + len(blobs[-1])]}
        off += len(blobs[-1])
    h = json.dumps(header, separators=(",", ":")).encode()
    h += b" " * (-len(h) % 8)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as f:
        f.write(len(h).to_bytes(8, "little") + h + b"".join(blobs))
    back = load_file(str(path))
    assert back.keys() == tensors.keys() and all(torch.equal(back[k], tensors[k]) for k in tensors)
    with safetensors.safe_open(str(path), "pt") as f:
        assert f.metadata() == meta


def metadata(case, description, peers):
    return {
        "torch": torch.__version__,
        "safetensors": safetensors.__version__,
        "numpy": np.__version__,
        "case": case,
        "description": description,
        "peer_sources": peers,
    }


def torch_save(obj, path):
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(obj, path)


def legacy_save(obj, path):
    """torch.save(obj, _use_new_zipfile_serialization=False) with the address-named storage keys renamed to
    "0", "1", ... (order of first use in the object pickle) and the storage blocks re-ordered to the renamed
    keys' sorted order, so the bytes do not depend on memory addresses. Format (torch _legacy_save): pickles of
    the magic number, protocol version, sys_info and the object (storages as persistent ids), a pickle of the
    sorted storage keys, then per key an int64 element count and the raw bytes."""
    buf = io.BytesIO()
    torch.save(obj, buf, _use_new_zipfile_serialization=False)
    raw = buf.getvalue()
    pos, spans = 0, []
    for _ in range(5):
        end = None
        for op, arg, p in pickletools.genops(raw[pos:]):
            if op.name == "STOP":
                end = pos + p + 1
        spans.append((pos, end))
        pos = end
    obj_start, obj_end = spans[3]
    old_keys = pickle.loads(raw[spans[4][0]:spans[4][1]])
    assert all(t.dtype == torch.float32 for t in obj.values())  # 4-byte elements in every storage block
    blocks, p = {}, spans[4][1]
    for k in old_keys:
        nbytes = 4 * int.from_bytes(raw[p:p + 8], "little")
        blocks[k] = raw[p:p + 8 + nbytes]
        p += 8 + nbytes
    assert p == len(raw), (p, len(raw))
    # Rename in the object pickle: BINUNICODE ('X', u32 length, utf-8) strings equal to an old key.
    rename, pieces, last = {}, [], obj_start
    for op, arg, q in pickletools.genops(raw[obj_start:obj_end]):
        if op.name == "BINUNICODE" and arg in old_keys:
            if arg not in rename:
                rename[arg] = str(len(rename))
            at = obj_start + q
            pieces.append(raw[last:at])
            new = rename[arg].encode()
            pieces.append(b"X" + len(new).to_bytes(4, "little") + new)
            last = at + 5 + len(arg.encode())
    pieces.append(raw[last:obj_end])
    assert sorted(rename) == sorted(old_keys)
    new_keys = sorted(rename.values())
    back_map = {v: k for k, v in rename.items()}
    out = raw[:obj_start] + b"".join(pieces) + pickle.dumps(new_keys, protocol=2)
    out += b"".join(blocks[back_map[k]] for k in new_keys)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(out)
    back = torch.load(path, map_location="cpu", weights_only=True)
    assert list(back) == list(obj) and all(torch.equal(back[k], obj[k]) for k in obj)


def describe_state(name, sd, n=6):
    items = list(sd.items())
    print(f"  {name}: {len(items)} entries")
    for k, v in items[:n]:
        if isinstance(v, torch.Tensor):
            print(f"    {k} {list(v.shape)} {str(v.dtype).replace('torch.', '')}")
        else:
            print(f"    {k} = {v!r}")
    if len(items) > n:
        print("    ...")
        for k, v in items[-2:]:
            if isinstance(v, torch.Tensor):
                print(f"    {k} {list(v.shape)} {str(v.dtype).replace('torch.', '')}")
            else:
                print(f"    {k} = {v!r}")


def print_io(name, io_tensors):
    print(f"  {name}/io.safetensors: " + ", ".join(f"{k} {list(v.shape)}" for k, v in sorted(io_tensors.items())))


# ---------------------------------------------------------------- cases


def case_runner(P):
    """Cases 1-4: the DINO-SD runner folder and its variants."""
    H, W = 56, 112
    # Encoder: DINO_Encoder('vits') as the runner builds it (the full ViT-S through the V1 hub copy), then the
    # tiny ViT of depth 4 in its place.
    torch.manual_seed(1)
    with cwd(P.da1):
        enc = P.dino.DINO_Encoder(encoder="vits", pretrained=False, patch_size=14)
    assert type(enc.pretrained) is P.hub_vit.DinoVisionTransformer and enc.pretrained.embed_dim == 384
    enc.pretrained = tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=11)
    torch.manual_seed(2)
    dec = P.dino.DPT_decoder_ADJ(encoder="vits", features=FEATURES, out_channels=OUT_CHANNELS, use_bn=True)
    assert isinstance(dec.decoder_cross[0], P.transformer.SimpleAdj) and dec.decoder_cross[0].iter_num == 4
    assert dec.decoder_cross[0].self_block[0].attn.num_heads == 8
    torch.manual_seed(3)
    narrow_projects_(dec)
    perturb_(enc, 1001)
    perturb_(dec, 1002)
    check_perturbed(enc)
    check_perturbed(dec)

    g = torch.Generator().manual_seed(2001)
    pixels = torch.rand(6, 3, H, W, generator=g)

    def run(models, x):
        e, d = models
        return d(*e(x))[("disp", 0)]

    for m in (enc, dec):
        m.eval()
    last = dec.scratch.output_conv2[2]
    calibrate_(last, lambda: pre_activation((enc, dec), last, lambda ms: run(ms, pixels)), target_std=1.5)

    # One training step as runner_dinosd.py's run_epoch does it, then save_model at step 0.
    enc_params, dec_params = list(enc.parameters()), list(dec.parameters())
    opt = torch.optim.AdamW([{"params": [], "lr": 1e-4},
                             {"params": enc_params, "lr": 5e-6},
                             {"params": dec_params, "lr": 5e-5}])
    sched = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(opt, T_0=28130 // 4 // 2, T_mult=2)
    enc.train()
    dec.train()
    gt = torch.rand(6, 1, H, W, generator=g) * 59 + 1
    disp = run((enc, dec), pixels)
    _, depth = P.dinosd_layers.disp_to_depth(disp, 0.1, 80)
    lg = torch.log(depth) - torch.log(gt)
    loss = torch.sqrt((lg ** 2).mean() - 0.5 * lg.mean() ** 2)
    opt.zero_grad()
    loss.backward()
    opt.step()
    sched.step()
    enc.eval()
    dec.eval()

    enc_sd = enc.state_dict()
    enc_sd["height"] = H
    enc_sd["width"] = W
    enc_sd["use_stereo"] = False
    dec_sd = dec.state_dict()
    adam = opt.state_dict()
    no_state = [n for n, p in list(enc.named_parameters()) + list(dec.named_parameters()) if p.grad is None]
    assert "pretrained.mask_token" in no_state and any(".decoder.1." in n for n in no_state), no_state
    assert len(adam["state"]) == len(enc_params) + len(dec_params) - len(no_state)

    # Expected outputs, eval mode, from the saved weights.
    layers = P.dinosd_layers
    with torch.no_grad():
        disp = run((enc, dec), pixels)
        scaled, depth = layers.disp_to_depth(disp, 0.1, 80)
        disp_flip = run((enc, dec), torch.flip(pixels, [3]))
        scaled_flip, _ = layers.disp_to_depth(disp_flip, 0.1, 80)
        fused = layers.post_process_inv_depth(scaled, scaled_flip)
        depth_tta = 1 / fused
    inner = ((disp > 0.02) & (disp < 0.98)).float().mean().item()
    assert disp.std() > 0.1 and inner > 0.9, (disp.std().item(), inner)
    assert (disp - torch.flip(disp_flip, [3])).abs().max() > 1e-3  # the TTA is not trivial
    # The fuse formula as PackNet states it (mask over x = linspace(0, 1, W)).
    xs = torch.linspace(0.0, 1.0, W).repeat(6, 1, H, 1)
    mask = 1.0 - torch.clamp(20.0 * (xs - 0.05), 0.0, 1.0)
    mask_hat = torch.flip(mask, [3])
    hat = torch.flip(scaled_flip, [3])
    mine = mask_hat * scaled + mask * hat + (1.0 - mask - mask_hat) * (0.5 * (scaled + hat))
    assert torch.equal(mine, fused)
    assert torch.allclose(depth_tta, layers.disp_to_depth(layers.post_process_inv_depth(disp, disp_flip), 0.1, 80)[1],
                          rtol=1e-5)

    base = OUT / "runner" / "weights_0"
    torch_save(enc_sd, base / "encoder.pth")
    torch_save(dec_sd, base / "depth.pth")
    torch_save(adam, base / "adam.pth")
    io_t = {"pixels": pixels, "disp": disp, "depth": depth, "disp_flip": disp_flip, "depth_tta": depth_tta}
    peers = P.sources("hitcslj/DINO-SD:networks/dino/dino_encoder.py", "hitcslj/DINO-SD:networks/dino/dpt_decoder_adj.py",
                      "hitcslj/DINO-SD:networks/dino/blocks.py", "hitcslj/DINO-SD:networks/transformer.py",
                      "hitcslj/DINO-SD:layers.py", "hitcslj/DINO-SD:runner_dinosd.py", *HUB_FILES)
    lrs = [grp["lr"] for grp in adam["param_groups"]]
    save_io(OUT / "runner" / "io.safetensors", io_t, metadata(
        "runner",
        "DINO-SD runner folder weights_0 (runner_dinosd.py save_model after one AdamW + scheduler step): "
        "DINO_Encoder(vits) with the tiny hub DINOv2 (D32, 1 head, depth 4, img_size 98, offset 0.1) and "
        "DPT_decoder_ADJ(vits, features 16, out_channels [8,16,32,32], use_bn, SimpleAdj 8 heads iter 4, projects "
        "32->c). pixels uniform [0,1) not normalised; disp = sigmoid (\"disp\",0); depth = 1/(1/80+(1/0.1-1/80)disp); "
        "disp_flip = disp of the h-flipped batch (not flipped back); depth_tta = 1 / post_process_inv_depth("
        "scaled disp, scaled disp_flip) as runner val(). AdamW groups pose/encoder/decoder lr after the step: "
        + ", ".join(f"{x:.9g}" for x in lrs) + f". Fraction of disp in (0.02,0.98): {inner:.3f}.",
        peers))
    print("runner/weights_0: encoder.pth, depth.pth, adam.pth")
    describe_state("encoder.pth", enc_sd)
    describe_state("depth.pth", dec_sd, n=4)
    print("    (SimpleAdj) " + ", ".join(f"{k} {list(v.shape)}" for k, v in dec_sd.items()
                                       if k.startswith("decoder_cross.0.decoder.4.")))
    print(f"  adam.pth: state for {len(adam['state'])} params, param_groups "
          + "; ".join(f"lr {grp['lr']:.9g} initial_lr {grp['initial_lr']:g} {len(grp['params'])} params"
                      for grp in adam["param_groups"]))
    print_io("runner", io_t)

    # 2. safetensors conversion.
    sbase = OUT / "runner_safetensors" / "weights_0"
    sbase.mkdir(parents=True, exist_ok=True)
    enc_st = {k: torch.as_tensor(v).contiguous() for k, v in enc_sd.items()}
    dec_st = {k: torch.as_tensor(v).contiguous() for k, v in dec_sd.items()}
    assert enc_st["height"].dtype == torch.int64 and enc_st["use_stereo"].dtype == torch.bool
    save_file(enc_st, str(sbase / "encoder.safetensors"))
    save_file(dec_st, str(sbase / "depth.safetensors"))
    back = load_file(str(sbase / "encoder.safetensors"))
    assert back["height"].shape == () and int(back["height"]) == H and back["use_stereo"].item() is False
    assert load_file(str(sbase / "depth.safetensors"))["scratch.refinenet1.resConfUnit1.bn1.num_batches_tracked"].dtype == torch.int64
    print("runner_safetensors/weights_0: encoder.safetensors, depth.safetensors")
    describe_state("encoder.safetensors", {k: enc_st[k] for k in ("height", "width", "use_stereo", "pretrained.cls_token")}, n=4)

    # 3. A DDP save without `.module`: the state_dict of the wrapper (DDP keeps the model as `.module`).
    dbase = OUT / "runner_ddp" / "weights_0"
    wrap_enc, wrap_dec = nn.Module(), nn.Module()
    wrap_enc.add_module("module", enc)
    wrap_dec.add_module("module", dec)
    ddp_enc = wrap_enc.state_dict()
    ddp_enc["height"] = H
    ddp_enc["width"] = W
    ddp_enc["use_stereo"] = False
    ddp_dec = wrap_dec.state_dict()
    assert all(k.startswith("module.") for k in ddp_dec)
    assert [k for k in ddp_enc if not k.startswith("module.")] == ["height", "width", "use_stereo"]
    torch_save(ddp_enc, dbase / "encoder.pth")
    torch_save(ddp_dec, dbase / "depth.pth")
    print("runner_ddp/weights_0: encoder.pth, depth.pth")
    describe_state("encoder.pth", ddp_enc, n=3)
    describe_state("depth.pth", ddp_dec, n=2)

    # 4. A foreign key in depth.pth.
    fbase = OUT / "runner_foreign" / "weights_0"
    fbase.mkdir(parents=True, exist_ok=True)
    shutil.copyfile(base / "encoder.pth", fbase / "encoder.pth")
    foreign = collections.OrderedDict(dec_sd)
    foreign._metadata = dec_sd._metadata
    foreign["scratch.output_conv3.weight"] = torch.randn(4, 4, generator=torch.Generator().manual_seed(3001))
    assert "scratch.output_conv3.weight" not in dec.state_dict()
    torch_save(foreign, fbase / "depth.pth")
    print("runner_foreign/weights_0: encoder.pth (= runner's), depth.pth + scratch.output_conv3.weight [4, 4]")

    # The written folders reload (plain entries dropped, `module.` stripped) into the same outputs; the
    # foreign key is refused by a strict load.
    def skeleton(seed):
        e = P.dino.DINO_Encoder.__new__(P.dino.DINO_Encoder)
        nn.Module.__init__(e)
        e.pretrained = tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=seed)
        torch.manual_seed(seed + 1)
        d = P.dino.DPT_decoder_ADJ(encoder="vits", features=FEATURES, out_channels=OUT_CHANNELS, use_bn=True)
        narrow_projects_(d)
        return e, d

    def read(path):
        if path.suffix == ".safetensors":
            return load_file(str(path))
        return torch.load(path, map_location="cpu", weights_only=True)

    for folder, ext, prefix in ((base, ".pth", ""), (sbase, ".safetensors", ""), (dbase, ".pth", "module.")):
        e2, d2 = skeleton(4)
        es, ds = read(folder / f"encoder{ext}"), read(folder / f"depth{ext}")
        plain = (es.pop("height"), es.pop("width"), es.pop("use_stereo"))
        assert [bool(v) if k == 2 else int(v) for k, v in enumerate(plain)] == [H, W, False], plain
        e2.load_state_dict({k[len(prefix):]: v for k, v in es.items()})
        d2.load_state_dict({k[len(prefix):]: v for k, v in ds.items()})
        e2.eval()
        d2.eval()
        with torch.no_grad():
            assert torch.equal(run((e2, d2), pixels), disp), folder
    _, d2 = skeleton(5)
    try:
        d2.load_state_dict(read(fbase / "depth.pth"))
        raise AssertionError("foreign key accepted")
    except RuntimeError as err:
        assert "scratch.output_conv3.weight" in str(err)


def case_dinov2(P):
    plain = tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=21)
    reg = tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=22, registers=True)
    perturb_(plain, 1021)
    perturb_(reg, 1022)
    for m in (plain, reg):
        check_perturbed(m)
        m.eval()
    pixels = imagenet_pixels(2, 56, 84, 2021)
    io_t = {"pixels": pixels}
    with torch.no_grad():
        for tag, m in (("plain", plain), ("reg", reg)):
            feats = m.get_intermediate_layers(pixels, 4, reshape=True, norm=True)
            assert len(feats) == 4
            for i, f in enumerate(feats):
                assert f.shape == (2, EMBED, 4, 6), f.shape
                io_t[f"{tag}.feats.{i}"] = f
    assert (io_t["plain.feats.3"] - io_t["reg.feats.3"]).abs().max() > 1e-2
    d = OUT / "dinov2"
    sd_plain = plain.state_dict()
    torch_save(sd_plain, d / "dinov2_tiny14_pretrain.pth")
    sd_reg = round_through_(reg, torch.float64)
    assert all(v.dtype == torch.float64 for v in sd_reg.values())
    torch_save(sd_reg, d / "dinov2_tiny14_reg4_pretrain.pth")
    feats = lambda m: m.get_intermediate_layers(pixels, 4, reshape=True, norm=True)  # noqa: E731
    reload_check(tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=121), d / "dinov2_tiny14_pretrain.pth", feats,
                 [io_t[f"plain.feats.{i}"] for i in range(4)])
    reload_check(tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=122, registers=True),  # f32 -> f64 -> f32 is exact
                 d / "dinov2_tiny14_reg4_pretrain.pth", feats, [io_t[f"reg.feats.{i}"] for i in range(4)])
    save_io(d / "io.safetensors", io_t, metadata(
        "dinov2",
        "Hub DINOv2 checkpoints (dinov2_vits14_pretrain.pth layout, no prefix) of the tiny DinoVisionTransformer "
        "(V1 torchhub copy; D32, 1 head, depth 4, mlp 4, img_size 98 = 7x7 grid, init_values 1): plain (offset 0.1, "
        "no antialias, float32 file) and reg (4 registers, offset 0.0, antialias, float64 file). pixels "
        "ImageNet-normalised [2,3,56,84] (4x6 grid); {plain,reg}.feats.i = get_intermediate_layers(pixels, 4, "
        "reshape=True, norm=True)[i], blocks 0..3.",
        P.sources(*HUB_FILES)))
    print("dinov2: dinov2_tiny14_pretrain.pth (f32), dinov2_tiny14_reg4_pretrain.pth (f64)")
    describe_state("dinov2_tiny14_pretrain.pth", sd_plain)
    describe_state("dinov2_tiny14_reg4_pretrain.pth", sd_reg, n=4)
    print_io("dinov2", io_t)


def calibrate_relative_(model, pixels, conv):
    calibrate_(conv, lambda: pre_activation(model, conv, lambda m: m(pixels)), quantile=0.1)


def reload_check(model, path, run, expected):
    """A freshly built model loads the written checkpoint (strict, cast to float32) and reproduces `expected`."""
    model.load_state_dict(torch.load(path, map_location="cpu", weights_only=True))
    model.float().eval()
    with torch.no_grad():
        got = run(model)
    got = got if isinstance(got, (tuple, list)) else [got]
    expected = expected if isinstance(expected, (tuple, list)) else [expected]
    assert all(torch.equal(a, b) for a, b in zip(got, expected, strict=True)), path


def build_v1(P, seed):
    """V1 DPT_DINOv2 as its constructor builds it (ViT-S through the local hub), then the tiny ViT / projects."""
    torch.manual_seed(seed)
    with cwd(P.da1):
        model = P.da1_dpt.DPT_DINOv2(encoder="vits", features=FEATURES, out_channels=OUT_CHANNELS, use_bn=False,
                                     use_clstoken=False, localhub=True)
    assert type(model.pretrained) is P.hub_vit.DinoVisionTransformer and model.pretrained.embed_dim == 384
    model.pretrained = tiny_vit(P.hub_vit, P.hub_layers, depth=4, seed=seed + 1)
    torch.manual_seed(seed + 2)
    narrow_projects_(model.depth_head)
    return model


def build_v2(P, metric, seed):
    """V2 (relative or metric_depth) DepthAnythingV2('vits'), then the tiny ViT of depth 12 / projects."""
    dpt, dino = (P.da2m_dpt, P.da2m_dino) if metric else (P.da2_dpt, P.da2_dino)
    torch.manual_seed(seed)
    kw = dict(max_depth=80.0) if metric else {}
    model = dpt.DepthAnythingV2(encoder="vits", features=FEATURES, out_channels=OUT_CHANNELS, **kw)
    assert type(model.pretrained) is dino.DinoVisionTransformer and model.pretrained.embed_dim == 384
    assert model.intermediate_layer_idx["vits"] == [2, 5, 8, 11]
    blocks = importlib.import_module(dino.__name__.rsplit(".", 1)[0] + ".dinov2_layers")
    model.pretrained = tiny_vit(dino, blocks, depth=12, seed=seed + 1)
    torch.manual_seed(seed + 2)
    narrow_projects_(model.depth_head)
    return model


def case_depth_anything_v1(P):
    model = build_v1(P, 31)
    perturb_(model, 1031)
    check_perturbed(model)
    model.eval()
    pixels = imagenet_pixels(2, 56, 84, 2031)
    calibrate_relative_(model, pixels, model.depth_head.scratch.output_conv2[2])
    with torch.no_grad():
        depth = model(pixels)
    assert depth.shape == (2, 56, 84)
    frac = (depth > 0).float().mean().item()
    assert frac > 0.8, frac
    sd = model.state_dict()
    path = OUT / "depth_anything_v1" / "depth_anything_vits14.pth"
    torch_save(sd, path)
    reload_check(build_v1(P, 131), path, lambda m: m(pixels), depth)
    io_t = {"pixel_values": pixels, "depth": depth}
    save_io(path.parent / "io.safetensors", io_t, metadata(
        "depth_anything_v1",
        "Depth Anything V1 DPT_DINOv2(encoder='vits', features=16, out_channels=[8,16,32,32], use_bn=False, "
        "use_clstoken=False, localhub=True) with the tiny hub DINOv2 (D32, 1 head, depth 4, img_size 98, offset "
        "0.1; the last 4 blocks are read) and projects 32->c. pixel_values ImageNet-normalised [2,3,56,84]; "
        f"depth = model(pixel_values) [2,56,84], relative disparity after the final ReLU ({frac:.0%} > 0).",
        P.sources("LiheYoung/Depth-Anything:depth_anything/dpt.py", "LiheYoung/Depth-Anything:depth_anything/blocks.py",
                  *HUB_FILES)))
    print("depth_anything_v1: depth_anything_vits14.pth (f32)")
    describe_state("depth_anything_vits14.pth", sd, n=3)
    head = [(k, v) for k, v in sd.items() if k.startswith("depth_head.")]
    print("    first depth_head keys: " + ", ".join(f"{k} {list(v.shape)}" for k, v in head[:4]))
    print_io("depth_anything_v1", io_t)


def case_depth_anything_v2(P, metric):
    seed = 51 if metric else 41
    model = build_v2(P, metric, seed)
    perturb_(model, seed + 1000)
    check_perturbed(model)
    model.eval()
    pixels = imagenet_pixels(2, 56, 84, seed + 2000)
    last = model.depth_head.scratch.output_conv2[2]
    if metric:
        assert isinstance(model.depth_head.scratch.output_conv2[3], nn.Sigmoid)
        calibrate_(last, lambda: pre_activation(model, last, lambda m: m(pixels)), target_std=1.5)
    else:
        calibrate_relative_(model, pixels, last)
    dtype = torch.bfloat16 if metric else torch.float16
    sd = round_through_(model, dtype)
    assert all(v.dtype == dtype for v in sd.values())
    with torch.no_grad():
        depth = model(pixels)
    assert depth.shape == (2, 56, 84)
    if metric:
        inner = ((depth > 0.02 * 80) & (depth < 0.98 * 80)).float().mean().item()
        assert inner > 0.9, inner
        note = f"metric depth = 80 x Sigmoid ({inner:.0%} within (1.6, 78.4))"
        name, fname = "depth_anything_v2_metric", "depth_anything_v2_metric_vkitti_vits.pth"
        src = ("DepthAnything/Depth-Anything-V2:metric_depth/depth_anything_v2/dpt.py",
               "DepthAnything/Depth-Anything-V2:metric_depth/depth_anything_v2/dinov2.py",
               "DepthAnything/Depth-Anything-V2:metric_depth/depth_anything_v2/util/blocks.py",
               "DepthAnything/Depth-Anything-V2:metric_depth/depth_anything_v2/dinov2_layers/attention.py")
        ctor = "metric_depth DepthAnythingV2(encoder='vits', features=16, out_channels=[8,16,32,32], max_depth=80.0)"
    else:
        frac = (depth > 0).float().mean().item()
        assert frac > 0.8, frac
        note = f"relative disparity after the final ReLU ({frac:.0%} > 0)"
        name, fname = "depth_anything_v2", "depth_anything_v2_vits.pth"
        src = ("DepthAnything/Depth-Anything-V2:depth_anything_v2/dpt.py",
               "DepthAnything/Depth-Anything-V2:depth_anything_v2/dinov2.py",
               "DepthAnything/Depth-Anything-V2:depth_anything_v2/util/blocks.py",
               "DepthAnything/Depth-Anything-V2:depth_anything_v2/dinov2_layers/attention.py")
        ctor = "DepthAnythingV2(encoder='vits', features=16, out_channels=[8,16,32,32])"
    path = OUT / name / fname
    torch_save(sd, path)
    reload_check(build_v2(P, metric, seed + 100), path, lambda m: m(pixels), depth)
    io_t = {"pixel_values": pixels, "depth": depth}
    tag = "bfloat16" if metric else "float16"
    save_io(path.parent / "io.safetensors", io_t, metadata(
        name,
        f"Depth Anything V2 {ctor} with the tiny DINOv2 of {src[1].split(':')[1]} (D32, 1 head, depth 12, "
        "img_size 98, offset 0.1; blocks [2,5,8,11] are read) and projects 32->c; checkpoint saved as "
        f"{tag}, expected output computed with those rounded weights in float32. pixel_values ImageNet-normalised "
        f"[2,3,56,84]; depth = model(pixel_values) [2,56,84], {note}.",
        P.sources(*src)))
    print(f"{name}: {fname} ({tag})")
    describe_state(fname, sd, n=3)
    print_io(name, io_t)


def case_legacy():
    torch.manual_seed(61)
    conv = nn.Conv2d(3, 4, 3)
    perturb_(conv, 1061)
    sd = collections.OrderedDict((f"conv.{k}", v.clone()) for k, v in conv.state_dict().items())
    legacy_save(sd, OUT / "legacy" / "legacy.pth")
    raw = (OUT / "legacy" / "legacy.pth").read_bytes()
    assert not raw.startswith(b"PK"), "not the legacy format"
    print("legacy: legacy.pth (torch legacy, non-zip format)")
    describe_state("legacy.pth", sd)


README = """# Checkpoint-loading fixtures

Generated by `tools/gen_weights_golden.py` (see its docstring for every detail); regenerate with

    {regen}

from extracted checkouts of hitcslj/DINO-SD (bb5dacb), LiheYoung/Depth-Anything (1d03336) and
DepthAnything/Depth-Anything-V2 (a561b84) (the generator's docstring gives the `git archive` commands; for the two
Depth Anything mirrors extract only `depth_anything torchhub` and `depth_anything_v2 metric_depth/depth_anything_v2`,
their asset blobs are missing).
Peers: torch {torch} (run on CPU), safetensors {st}, numpy {np} (also in every `io.safetensors` metadata,
with the sha256 of the authors' source files used). The output is byte-identical across reruns.

Tiny models built from the authors' modules: hub DINOv2 `DinoVisionTransformer`, patch 14, embed 32, 1 head
(head dim 32), mlp 4, img_size 98 (7x7 position grid), LayerScale 1.0; `projects` narrowed to 32 input
channels; DPT widths features 16, out_channels [8, 16, 32, 32]. Every tensor perturbed off its init (seeded),
eval mode, no_grad, float32 on the CPU. `io.safetensors` holds float32 inputs and expected outputs.
Total size {total:.1f} MiB (the per-case sizes below exclude this README).

| case | what it is | from | io |
|---|---|---|---|
{rows}
"""


def write_readme(sizes, total):
    rows = [
        ("runner/weights_0/", "DINO-SD runner folder at step 0: `encoder.pth` (`DINO_Encoder` state dict, `pretrained.*`, ViT "
         "depth 4, plus `height`=56, `width`=112, `use_stereo`=False), `depth.pth` (`DPT_decoder_ADJ(vits, 16, [8,16,32,32], "
         "use_bn)`, `decoder_cross.{0,1}.decoder.{0..7}` SimpleAdj 8 heads, int64 `num_batches_tracked`), `adam.pth` (AdamW "
         "state dict, groups pose/encoder 5e-6/decoder 5e-5, one step + one CosineAnnealingWarmRestarts step); torch.save zip",
         "hitcslj/DINO-SD runner_dinosd.py save_model, networks/dino/*, networks/transformer.py, layers.py",
         "`runner/io.safetensors`: `pixels` [6,3,56,112] in [0,1), `disp` / `disp_flip` / `depth` / `depth_tta` [6,1,56,112]"),
        ("runner_safetensors/weights_0/", "the same state dicts as `encoder.safetensors` / `depth.safetensors` (0-dim int64 "
         "`height`/`width`, 0-dim bool `use_stereo`, int64 `num_batches_tracked`)", "safetensors.torch.save_file",
         "shares `runner/io.safetensors`"),
        ("runner_ddp/weights_0/", "`encoder.pth` / `depth.pth` saved from the DDP wrapper (no `.module`): tensor keys "
         "`module.*`; `height`/`width`/`use_stereo` unprefixed (added after state_dict as the runner does); no adam.pth",
         "as runner", "shares `runner/io.safetensors`"),
        ("runner_foreign/weights_0/", "runner's `encoder.pth`; `depth.pth` with the extra unused key "
         "`scratch.output_conv3.weight` [4,4] (the load must refuse it, naming it)", "as runner", "none"),
        ("dinov2/", "`dinov2_tiny14_pretrain.pth` (float32) and `dinov2_tiny14_reg4_pretrain.pth` (4 registers, float64), "
         "hub layout without prefix, depth 4", "Depth-Anything torchhub/facebookresearch_dinov2_main (hub DINOv2)",
         "`pixels` [2,3,56,84] ImageNet-normalised; `plain.feats.{0..3}`, `reg.feats.{0..3}` [2,32,4,6] = "
         "get_intermediate_layers(x, 4, reshape=True, norm=True)"),
        ("depth_anything_v1/", "`depth_anything_vits14.pth`: `DPT_DINOv2(vits, 16, [8,16,32,32], use_bn=False)`, "
         "`pretrained.*` (depth 4) + `depth_head.*`, float32", "LiheYoung/Depth-Anything depth_anything/dpt.py",
         "`pixel_values` [2,3,56,84], `depth` [2,56,84] (ReLU disparity)"),
        ("depth_anything_v2/", "`depth_anything_v2_vits.pth`: `DepthAnythingV2(vits, 16, [8,16,32,32])`, ViT depth 12 "
         "(blocks 2,5,8,11), float16 file", "DepthAnything/Depth-Anything-V2 depth_anything_v2/dpt.py, dinov2.py",
         "`pixel_values` [2,3,56,84], `depth` [2,56,84] (from the f16-rounded weights)"),
        ("depth_anything_v2_metric/", "`depth_anything_v2_metric_vkitti_vits.pth`: metric `DepthAnythingV2(..., "
         "max_depth=80)`, Sigmoid x 80, depth 12, bfloat16 file",
         "DepthAnything/Depth-Anything-V2 metric_depth/depth_anything_v2/dpt.py", "`pixel_values` [2,3,56,84], `depth` "
         "[2,56,84] metres (from the bf16-rounded weights)"),
        ("legacy/", "`legacy.pth`: `conv.weight` [4,3,3,3], `conv.bias` [4] saved with "
         "`_use_new_zipfile_serialization=False` (storage keys renamed from addresses to 0, 1 for byte stability)",
         "torch.save legacy format", "none"),
    ]
    lines = [f"| `{c}` ({sizes[c.split('/')[0]] / 1024:.0f} KiB) | {w} | {f} | {i} |" for c, w, f, i in rows]
    text = README.format(regen=REGEN, torch=torch.__version__, st=safetensors.__version__, np=np.__version__,
                         rows="\n".join(lines), total=total / 1024 / 1024)
    (OUT / "README.md").write_text(text)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--dinosd", required=True, help="extracted hitcslj/DINO-SD checkout")
    ap.add_argument("--da1", required=True, help="extracted LiheYoung/Depth-Anything checkout")
    ap.add_argument("--da2", required=True, help="extracted DepthAnything/Depth-Anything-V2 checkout")
    args = ap.parse_args()
    torch.set_num_threads(1)  # deterministic CPU reductions
    P = Peers(args.dinosd, args.da1, args.da2)
    if OUT.exists():
        shutil.rmtree(OUT)
    OUT.mkdir(parents=True)
    case_runner(P)
    case_dinov2(P)
    case_depth_anything_v1(P)
    case_depth_anything_v2(P, metric=False)
    case_depth_anything_v2(P, metric=True)
    case_legacy()
    sizes = {}
    for d in sorted(p for p in OUT.iterdir() if p.is_dir()):
        sizes[d.name] = sum(f.stat().st_size for f in d.rglob("*") if f.is_file())
    total = sum(sizes.values())
    write_readme(sizes, total)
    for f in OUT.rglob("*"):
        f.chmod(0o755 if f.is_dir() else 0o644)
    for k, v in sizes.items():
        print(f"{k}: {v / 1024:.0f} KiB")
    print(f"total {total / 1024 / 1024:.2f} MiB in {OUT}")
    assert total < MAX_TOTAL_BYTES, total


if __name__ == "__main__":
    main()
