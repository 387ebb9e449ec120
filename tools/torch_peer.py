#!/usr/bin/env python3
"""PyTorch peer of `dino-sd bench model`: the same configuration, timed the same way, printed as the same JSON.

What it builds (random weights, no downloads):

* encoder (`--encoder-only`): transformers `Dinov2Model(Dinov2Config(...))` with the preset's sizes (vits14: 384 wide,
  12 layers, 6 heads; vitb14 768/12/12; vitl14 1024/24/16; vitg14 1536/40/24 SwiGLU; tiny 32/4/2), image_size 518,
  patch 14, run on views x 3 x H x W; the timed output is `last_hidden_state`.
* model: DINO-SD restated for timing, matching src/model/dinosd.rs, dpt.rs and mdpt.rs: ImageNet normalisation,
  the Dinov2 backbone of transformers `DepthAnythingForDepthEstimation` (out_indices = the last four blocks,
  final-normed), its neck (reassemble x4 / x2 / x1 / x0.5, 3x3 `convs`), the M-DPT "adjacent" cross-view block on
  levels 2 and 3 (pre-norm attention, Q from view i, K and V from views i-1 and i+1, then an MLP; 1 head, LayerNorm
  eps 1e-5), the DPT fusion stage, and DINO-SD's sigmoid disparity head. Decoder widths: `--decoder depth-anything`
  (vits14: neck [48, 96, 192, 384], 64 features; vitb14 [96, 192, 384, 768] / 128; vitl14 [256, 512, 1024, 1024] /
  256; vitg14 [1536]*4 / 384) or `--decoder dino-sd` ([256, 512, 1024, 1024] / 256), as in src/bench/model.rs.
* `--train`: one training step on one sample of 6 views per 6 views (no AugMix copies): forward in train mode, the
  paper's loss (SILog lambda 0.85 on depth = 1 / (1/80 + (1/0.1 - 1/80) disp), plus 1e-3 x edge-aware smoothness),
  loss.backward(), AdamW (encoder lr 5e-6, decoder 2e-5, weight decay 0.01), zero_grad. For `--encoder-only
  --train` the loss is the mean square of the tokens, as in the Rust bench.

Attention: `--attn sdpa` (default; torch.nn.functional.scaled_dot_product_attention in Dinov2 and the cross-view
block) or `--attn eager` (explicit softmax(QK^T)V). The JSON says which.

Timing: `--warmup` untimed runs (at least one; the first under torch.utils.flop_counter.FlopCounterMode, which gives "gflop":
2 x multiply-adds of matmuls, convolutions and attention, the same quantities src/bench/flops.rs counts), then
`--iters` timed runs; the median is reported. On CUDA the device is synchronised before the clock is read, GPU time
comes from CUDA events and peak bytes from torch.cuda.max_memory_allocated (reset before the measured runs); on the
CPU "infer_gpu_ms" is null and "peak_bytes" is the growth of the process's peak resident set (getrusage ru_maxrss,
which includes the warm-up runs of the same work) over its resident set just before the measured runs. Inference runs under torch.no_grad() in eval mode.

Live peak ("live_peak_bytes", "train_live_peak_bytes"): the most bytes held by tensors at any moment of one more run,
counted as the engine's pool peak is (parameters, gradients, optimizer state and inputs included). On CUDA that is
max_memory_allocated; on the CPU the bytes of the tensors alive before the run plus the peak of its allocations
minus its frees from the profiler's memory events (torch.profiler, profile_memory=True), where the resident set also
holds what the allocator freed and kept.

Saved bytes (`--train --saved-only`, no timing; `bench model --tape-only --peer` runs it): the bytes autograd keeps
for one step's backward, every tensor a node saves as torch.autograd.graph.saved_tensors_hooks sees it, counted once
per storage, parameters excluded (views of one storage count once): the quantity the engine's `--tape-only` reports
as "saved", measured without allocator or resident-set noise.

Versions this was written and run with: Python 3.11, torch 2.15.0 (CPU wheel; CUDA where present),
transformers 5.27.1 (tools/requirements.txt). Threads: torch's default (one per core) unless `--threads N`.

    tools/.venv/bin/python tools/torch_peer.py --preset vits14 --size 294x532 --views 6 --iters 3 --warmup 1 --train --json
    # or through the Rust bench, which runs this script after itself and prints the ratio:
    ./target/release/dino-sd bench model --preset vits14 --train --peer tools/.venv/bin/python
"""
import argparse
import contextlib
import json
import math
import os
import platform
import resource
import statistics
import time

import torch
import torch.nn as nn
import torch.nn.functional as F
import transformers
from torch.utils.flop_counter import FlopCounterMode
from transformers import DepthAnythingConfig, DepthAnythingForDepthEstimation, Dinov2Config, Dinov2Model

VIEWS = 6
MEAN = (0.485, 0.456, 0.406)
STD = (0.229, 0.224, 0.225)
# (hidden, layers, heads, swiglu, image_size): dinov2/hub/backbones.py; tiny = DinoSdConfig::tiny().
ENCODERS = {
    "tiny": (32, 4, 2, False, 56),
    "vits14": (384, 12, 6, False, 518),
    "vitb14": (768, 12, 12, False, 518),
    "vitl14": (1024, 24, 16, False, 518),
    "vitg14": (1536, 40, 24, True, 518),
}
# Decoder per preset: (neck widths, fusion features, head hidden, cross-view heads).
DEPTH_ANYTHING = {
    384: ([48, 96, 192, 384], 64),
    768: ([96, 192, 384, 768], 128),
    1024: ([256, 512, 1024, 1024], 256),
    1536: ([1536] * 4, 384),
}
ATTENTION_LEVELS = (2, 3)


def encoder_config(preset, attn, out_indices=None):
    d, layers, heads, swiglu, image_size = ENCODERS[preset]
    kw = dict(hidden_size=d, num_hidden_layers=layers, num_attention_heads=heads, mlp_ratio=4, image_size=image_size,
              patch_size=14, layer_norm_eps=1e-6, qkv_bias=True, use_swiglu_ffn=swiglu, layerscale_value=1.0)
    if out_indices is not None:
        kw.update(out_indices=out_indices, apply_layernorm=True, reshape_hidden_states=False)
    cfg = Dinov2Config(**kw)
    cfg._attn_implementation = attn
    return cfg


def decoder_widths(preset, decoder):
    if preset == "tiny":
        return [8, 16, 32, 32], 16, 8, 2
    if decoder == "dino-sd":
        return [256, 512, 1024, 1024], 256, 32, 1
    neck, f = DEPTH_ANYTHING[ENCODERS[preset][0]]
    return neck, f, 32, 1


def attention(q, k, v, heads, attn):
    """q (N, Tq, C), k and v (N, Tk, C) -> (N, Tq, C), multi-head."""
    n, tq, c = q.shape
    split = lambda t: t.reshape(n, t.shape[1], heads, c // heads).transpose(1, 2)
    q, k, v = split(q), split(k), split(v)
    if attn == "sdpa":
        o = F.scaled_dot_product_attention(q, k, v)
    else:
        o = torch.softmax(q @ k.transpose(-1, -2) / math.sqrt(c // heads), dim=-1) @ v
    return o.transpose(1, 2).reshape(n, tq, c)


class AdjacentBlock(nn.Module):
    """mdpt.rs AttentionMode::Adjacent: x + attn(norm1 x, norm_adj [x_{i-1}, x_{i+1}]), then + mlp(norm2 .)."""

    def __init__(self, c, heads, attn):
        super().__init__()
        self.heads, self.attn = heads, attn
        self.norm1, self.norm_adj, self.norm2 = (nn.LayerNorm(c, eps=1e-5) for _ in range(3))
        self.q, self.k, self.v, self.proj = (nn.Linear(c, c) for _ in range(4))
        self.fc1, self.fc2 = nn.Linear(c, 4 * c), nn.Linear(4 * c, c)

    def forward(self, x):  # (B*6, C, H, W)
        n, c, h, w = x.shape
        t = x.flatten(2).transpose(1, 2)  # (B*6, HW, C)
        ring = t.reshape(n // VIEWS, VIEWS, h * w, c)
        adj = torch.cat([ring.roll(1, dims=1), ring.roll(-1, dims=1)], dim=2).reshape(n, 2 * h * w, c)
        kv = self.norm_adj(adj)
        t = t + self.proj(attention(self.q(self.norm1(t)), self.k(kv), self.v(kv), self.heads, self.attn))
        t = t + self.fc2(F.gelu(self.fc1(self.norm2(t))))
        return t.transpose(1, 2).reshape(n, c, h, w)


class DinoSdPeer(nn.Module):
    def __init__(self, preset, decoder, attn):
        super().__init__()
        layers = ENCODERS[preset][1]
        neck, f, head_hidden, xheads = decoder_widths(preset, decoder)
        cfg = DepthAnythingConfig(
            backbone_config=encoder_config(preset, attn, out_indices=list(range(layers - 3, layers + 1))),
            patch_size=14, reassemble_hidden_size=ENCODERS[preset][0], reassemble_factors=[4, 2, 1, 0.5],
            neck_hidden_sizes=neck, fusion_hidden_size=f, head_in_index=-1, head_hidden_size=head_hidden,
            depth_estimation_type="relative")
        da = DepthAnythingForDepthEstimation(cfg)
        self.backbone, self.neck = da.backbone, da.neck
        self.cross = nn.ModuleDict({str(l): AdjacentBlock(f, xheads, attn) for l in ATTENTION_LEVELS})
        self.conv1 = nn.Conv2d(f, f // 2, 3, padding=1)
        self.conv2 = nn.Conv2d(f // 2, head_hidden, 3, padding=1)
        self.conv3 = nn.Conv2d(head_hidden, 1, 1)
        self.register_buffer("mean", torch.tensor(MEAN).view(1, 3, 1, 1))
        self.register_buffer("std", torch.tensor(STD).view(1, 3, 1, 1))

    def forward(self, pixels):  # (B*6, 3, H, W) in [0, 1] -> disparity (B*6, 1, H, W)
        h, w = pixels.shape[2:]
        x = (pixels - self.mean) / self.std
        feats = self.backbone(x).feature_maps
        levels = self.neck.reassemble_stage(list(feats), h // 14, w // 14)
        levels = [conv(t) for conv, t in zip(self.neck.convs, levels)]
        levels = [self.cross[str(l)](t) if str(l) in self.cross else t for l, t in enumerate(levels)]
        fused = self.neck.fusion_stage(levels)[-1]
        y = F.interpolate(self.conv1(fused), size=(h, w), mode="bilinear", align_corners=True)
        return torch.sigmoid(self.conv3(F.relu(self.conv2(y))))


def paper_loss(disp, gt, img):
    """SILog (lambda 0.85) on depth plus 1e-3 x edge-aware smoothness of the mean-normalised disparity."""
    depth = 1.0 / (1.0 / 80.0 + (1.0 / 0.1 - 1.0 / 80.0) * disp)
    valid = gt > 0
    d = torch.log(depth[valid]) - torch.log(gt[valid])
    silog = torch.sqrt((d ** 2).mean() - 0.85 * d.mean() ** 2)
    nd = disp / (disp.mean(dim=(2, 3), keepdim=True) + 1e-7)
    gx, gy = (nd[..., :, :-1] - nd[..., :, 1:]).abs(), (nd[..., :-1, :] - nd[..., 1:, :]).abs()
    ix = (img[..., :, :-1] - img[..., :, 1:]).abs().mean(1, keepdim=True)
    iy = (img[..., :-1, :] - img[..., 1:, :]).abs().mean(1, keepdim=True)
    smooth = (gx * torch.exp(-ix)).mean() + (gy * torch.exp(-iy)).mean()
    return silog + 1e-3 * smooth


def augmix_jsd(disps, n):
    """AugMix consistency of src/loss/augmix_jsd.rs on the depths of the clean and two augmented copies."""
    depth = [1.0 / (1.0 / 80.0 + (1.0 / 0.1 - 1.0 / 80.0) * d).reshape(n, -1) for d in disps]
    logp = [F.log_softmax(d, dim=1) for d in depth]
    p = [lp.exp() for lp in logp]
    m = ((p[0] + p[1] + p[2]) / 3.0).clamp(1e-7, 1.0).log()
    return sum(F.kl_div(m, pk, reduction="batchmean") for pk in p) / 3.0


def resident_bytes():
    """The process's current resident set (Linux /proc/self/statm)."""
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def storage_bytes(tensors):
    """The bytes of the distinct storages behind `tensors`."""
    storages = {}
    for t in tensors:
        if torch.is_tensor(t):
            st = t.untyped_storage()
            storages[st.data_ptr()] = st.nbytes()
    return sum(storages.values())


def live_peak(fn, live, device):
    """The most bytes held by tensors at any moment of one run of `fn`: on CUDA the allocator's
    max_memory_allocated; on the CPU the bytes of the tensors alive before the run (`live`:
    parameters, optimizer state, inputs) plus the peak of the run's allocations minus its frees,
    from the profiler's memory events (torch.profiler, profile_memory=True) -- the CPU measure
    that matches the engine's pool peak, where the resident set also counts the allocator's
    free memory."""
    if device.type == "cuda":
        torch.cuda.synchronize()
        torch.cuda.reset_peak_memory_stats()
        fn()
        torch.cuda.synchronize()
        return torch.cuda.max_memory_allocated()
    from torch.profiler import ProfilerActivity, profile
    base = storage_bytes(live)
    with profile(activities=[ProfilerActivity.CPU], profile_memory=True) as prof:
        fn()
    events = [e for e in prof.profiler.kineto_results.events() if e.name() == "[memory]" and e.device_type() == torch.autograd.DeviceType.CPU]
    held = peak = 0
    for e in sorted(events, key=lambda e: e.start_ns()):
        held += e.nbytes()
        peak = max(peak, held)
    return base + peak


def timed(fn, warmup, iters, device):
    """Median wall ms (device synchronised before each clock read), median GPU ms (CUDA events), flops of run 0."""
    sync = torch.cuda.synchronize if device.type == "cuda" else (lambda: None)
    counter = FlopCounterMode(display=False)
    with counter:
        fn()
    for _ in range(warmup - 1):
        fn()
    sync()
    if device.type == "cuda":
        torch.cuda.reset_peak_memory_stats()
    rss_before = resident_bytes()
    wall, gpu = [], []
    for _ in range(max(iters, 1)):
        if device.type == "cuda":
            start_ev, end_ev = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
            start_ev.record()
        t0 = time.perf_counter()
        fn()
        sync()
        wall.append((time.perf_counter() - t0) * 1e3)
        if device.type == "cuda":
            end_ev.record()
            end_ev.synchronize()
            gpu.append(start_ev.elapsed_time(end_ev))
    if device.type == "cuda":
        peak = torch.cuda.max_memory_allocated()
    else:
        peak = max(0, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024 - rss_before)
    return statistics.median(wall), (statistics.median(gpu) if gpu else None), peak, counter.get_total_flops()


def step_loss(model, batch, gt, pixels, args):
    """One training step's loss: the tokens' mean square for the encoder alone, else the paper's
    loss on the views (plus 1e-2 x the AugMix JSD over the three copies with --augmix)."""
    if args.encoder_only:
        return (model(pixel_values=batch).last_hidden_state ** 2).mean()
    out = model(batch)
    n = args.views
    loss = paper_loss(out[:n], gt, pixels)
    if args.augmix:
        loss = loss + 1e-2 * augmix_jsd([out[:n], out[n:2 * n], out[2 * n:]], n)
    return loss


def saved_bytes(model, batch, gt, pixels, args):
    """The bytes autograd keeps for one training step's backward: every tensor a node saves
    (torch.autograd.graph.saved_tensors_hooks), counted once per storage, parameters excluded; with
    --f16-saved the halves stored in their place."""
    param_storages = {q.untyped_storage().data_ptr() for q in model.parameters()}
    storages = {}

    def pack(t):
        if t.untyped_storage().data_ptr() in param_storages:
            return t
        if args.f16_saved and t.dtype == torch.float32 and t.numel() >= 4096:
            t = t.half()
        st = t.untyped_storage()
        storages[st.data_ptr()] = st.nbytes()
        return t

    with torch.autograd.graph.saved_tensors_hooks(pack, lambda t: t):
        loss = step_loss(model, batch, gt, pixels, args)
    del loss
    return {"engine": "pytorch", "torch": torch.__version__, "preset": args.preset, "checkpoint": args.checkpoint,
            "f16_saved": args.f16_saved, "saved_bytes": sum(storages.values()), "saved_storages": len(storages),
            "param_bytes": sum(4 * q.numel() for q in model.parameters())}


def build(args, device):
    if args.encoder_only:
        return Dinov2Model(encoder_config(args.preset, args.attn)).to(device)
    return DinoSdPeer(args.preset, args.decoder, args.attn).to(device)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--preset", default="vits14", choices=sorted(ENCODERS))
    p.add_argument("--size", default="294x532")
    p.add_argument("--views", type=int, default=6)
    p.add_argument("--iters", type=int, default=3)
    p.add_argument("--warmup", type=int, default=1)
    p.add_argument("--encoder-only", action="store_true")
    p.add_argument("--train", action="store_true")
    p.add_argument("--augmix", action="store_true", help="train on the views plus two AugMix copies (3x the images) with the JSD term")
    p.add_argument("--checkpoint", action="store_true", help="gradient checkpointing of every encoder block while training")
    p.add_argument("--f16-saved", action="store_true", help="saved activations (not parameters, >= 4096 elements) kept as float16 "
                   "by torch.autograd.graph.saved_tensors_hooks, as the engine's --f16-saved")
    p.add_argument("--decoder", default="depth-anything", choices=["depth-anything", "dino-sd"])
    p.add_argument("--attn", default="sdpa", choices=["sdpa", "eager"])
    p.add_argument("--device", default="auto", choices=["auto", "cpu", "cuda"])
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--json", action="store_true")
    p.add_argument("--saved-only", action="store_true", help="with --train: no timing; the bytes autograd saves for one "
                   "step's backward (unique storages of the tensors saved_tensors_hooks sees, parameters excluded), "
                   "as the engine's bench model --tape-only")
    args = p.parse_args()
    h, w = (int(s) for s in args.size.lower().split("x"))
    if h % 14 or w % 14:
        p.error(f"--size {args.size}: both sides must be multiples of 14")
    if not args.encoder_only and args.views % VIEWS:
        p.error(f"the whole model takes {VIEWS} views per sample; got --views {args.views}")
    if args.threads:
        torch.set_num_threads(args.threads)
    device = torch.device("cuda" if args.device == "cuda" or (args.device == "auto" and torch.cuda.is_available()) else "cpu")
    torch.manual_seed(args.seed)
    model = build(args, device)
    pixels = torch.rand(args.views, 3, h, w, device=device)
    forward = (lambda: model(pixel_values=pixels).last_hidden_state) if args.encoder_only else (lambda: model(pixels))

    def infer():
        with torch.no_grad():
            forward()

    if args.saved_only and not args.train:
        p.error("--saved-only measures a training step: add --train")
    model.eval()
    if not args.saved_only:
        infer_ms, infer_gpu, peak, flop = timed(infer, args.warmup, args.iters, device)
        live = live_peak(infer, list(model.parameters()) + [pixels], device)
    train_ms = train_gpu = train_peak = train_live = None
    if args.train:
        model.train()
        enc = [q for n, q in model.named_parameters() if n.startswith("backbone.") or args.encoder_only]
        dec = [q for n, q in model.named_parameters() if not (n.startswith("backbone.") or args.encoder_only)]
        opt = torch.optim.AdamW([{"params": enc, "lr": 5e-6}, {"params": dec, "lr": 2e-5}], weight_decay=0.01)
        gt = (2.0 + 40.0 * torch.arange(h, device=device, dtype=torch.float32) / h).view(1, 1, h, 1).expand(args.views, 1, h, w)

        if args.checkpoint:
            (model if args.encoder_only else model.backbone).gradient_checkpointing_enable()
        # AugMix: the two augmented copies are made on the host in the engine; here two perturbed
        # copies of the same views, so the network sees 3x the images as it does there.
        batch = torch.cat([pixels, (pixels * 0.9).clamp(0, 1), (pixels + 0.05).clamp(0, 1)]) if args.augmix and not args.encoder_only else pixels

        def step():
            step_loss(model, batch, gt, pixels, args).backward()
            opt.step()
            opt.zero_grad(set_to_none=True)

        if args.saved_only:
            print(json.dumps(saved_bytes(model, batch, gt, pixels, args)))
            return
        if args.f16_saved:
            params = {id(q) for q in model.parameters()}

            def pack(t):
                if id(t) in params or t.dtype != torch.float32 or t.numel() < 4096:
                    return t
                return (t.half(),)

            def unpack(t):
                return t[0].float() if isinstance(t, tuple) else t

            hooks = lambda: torch.autograd.graph.saved_tensors_hooks(pack, unpack)
        else:
            hooks = contextlib.nullcontext
        with hooks():
            train_ms, train_gpu, train_peak, _ = timed(step, args.warmup, args.iters, device)
            state = [t for st in opt.state.values() for t in st.values() if torch.is_tensor(t)]
            train_live = live_peak(step, list(model.parameters()) + state + [pixels, batch, gt], device)
    gflop = flop / 1e9
    name = torch.cuda.get_device_name(device) if device.type == "cuda" else (platform.processor() or platform.machine())
    out = {
        "engine": "pytorch", "adapter": name, "device": device.type, "threads": torch.get_num_threads(),
        "torch": torch.__version__, "transformers": transformers.__version__, "attn": args.attn,
        "preset": args.preset, "size": f"{h}x{w}", "views": args.views,
        "mode": "encoder" if args.encoder_only else "model",
        "decoder": "none" if args.encoder_only else ("tiny" if args.preset == "tiny" else args.decoder),
        "iters": max(args.iters, 1), "warmup": args.warmup, "augmix": args.augmix, "checkpoint": args.checkpoint, "f16_saved": args.f16_saved,
        "infer_ms": infer_ms, "infer_gpu_ms": infer_gpu, "train_step_ms": train_ms, "train_gpu_ms": train_gpu,
        "peak_bytes": peak, "train_peak_bytes": train_peak,
        "live_peak_bytes": live, "train_live_peak_bytes": train_live,
        "param_bytes": sum(4 * q.numel() for q in model.parameters()),
        "gflop": gflop, "infer_gflops": gflop / (infer_ms / 1e3),
        "train_gflops": 3 * gflop / (train_ms / 1e3) if train_ms else None,
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"pytorch {out['adapter']} ({out['threads']} threads, {args.attn}) {args.preset} {out['size']} x{args.views} "
              f"{out['mode']}: infer {infer_ms:.1f} ms, train step {train_ms or float('nan'):.1f} ms, {gflop:.1f} GFLOP")


if __name__ == "__main__":
    main()
