#!/usr/bin/env bash
# One prepared run on a GPU machine that has no Rust toolchain (PyTorch and transformers present):
# sets up the Vulkan loader, then runs a dino-sd binary built beforehand through `info`,
# `selfcheck --all`, `bench kernels` and the `bench model` cases of BENCHMARKS.md's GPU section
# with the PyTorch peer on CUDA, writing every output to one results folder. The step timeouts sum
# to 600 s (10 minutes).
#
# Before (on the build machine, from the repository root):
#   cargo build --release && mkdir -p .bin && cp target/release/dino-sd .bin/
#   # the Vulkan loader as .deb files, when the GPU machine lacks libvulkan.so.1:
#   mkdir -p .gl && (cd .gl && apt-get download libvulkan1)
# Then on the GPU machine (with .bin and .gl carried along):
#   bash tools/gpu-check.sh [RESULTS_DIR]        # default: $OUT, else ./gpu-results
#
# Environment: DINO_SD_BIN (default .bin/dino-sd, then target/release/dino-sd), PY (default python3),
# PEAK_GFLOPS (default 67000: H100 SXM FP32 on CUDA cores, the vendor figure), QUICK=1 (vits14 only).
set -uo pipefail
cd "$(dirname "$0")/.."
RES="${1:-${OUT:-gpu-results}}"
mkdir -p "$RES"
BIN="${DINO_SD_BIN:-}"
if [ -z "$BIN" ]; then
  if [ -x .bin/dino-sd ]; then BIN=.bin/dino-sd; else BIN=target/release/dino-sd; fi
fi
PY="${PY:-python3}"
PEAK="${PEAK_GFLOPS:-67000}"
log() { echo "== $*" | tee -a "$RES/summary.txt"; }

# The Vulkan loader: unpack carried .deb files when the system has none.
if ! ldconfig -p 2>/dev/null | grep -q 'libvulkan.so.1'; then
  if ls .gl/*.deb >/dev/null 2>&1; then
    for f in .gl/*.deb; do dpkg -x "$f" /; done
    ldconfig
  else
    log "no Vulkan loader (libvulkan.so.1) and no .gl/*.deb to unpack: wgpu cannot start"
  fi
fi
# The NVIDIA ICD where the driver installs it outside the loader's search path.
for icd in /usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json /usr/share/vulkan/icd.d/nvidia_icd.json /etc/vulkan/icd.d/nvidia_icd.json; do
  if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$icd" ]; then export VK_DRIVER_FILES="$icd"; fi
done
{
  date -u
  nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv 2>&1 || true
  lscpu | grep 'Model name' || true
  "$PY" -c 'import torch, transformers; print("torch", torch.__version__, "cuda", torch.cuda.is_available(), "transformers", transformers.__version__)' 2>&1
} > "$RES/machine.txt"
cat "$RES/machine.txt" >> "$RES/summary.txt"

step() { # name timeout command...
  local name=$1 t=$2; shift 2
  log "$name: $*"
  local start=$SECONDS
  timeout "$t" "$@" > "$RES/$name.out" 2> "$RES/$name.err"
  local rc=$?
  log "$name: exit $rc after $((SECONDS - start)) s"
  tail -n 5 "$RES/$name.out" >> "$RES/summary.txt"
}

step info 30 "$BIN" info
step selfcheck 90 "$BIN" selfcheck --all
step kernels 60 "$BIN" bench kernels --json
presets="vits14 vitb14"
[ "${QUICK:-0}" = 1 ] && presets=vits14
for p in $presets; do
  step "encoder-$p" 60 "$BIN" bench model --preset "$p" --size 294x532 --views 6 --encoder-only \
    --iters 10 --warmup 3 --json --peer "$PY" --peak-gflops "$PEAK"
  step "train-$p" 90 "$BIN" bench model --preset "$p" --size 294x532 --views 6 --train \
    --iters 5 --warmup 2 --json --peer "$PY" --peak-gflops "$PEAK"
done
# The paper's configuration: vitb14, DINO-SD decoder, one sample plus two AugMix copies.
step paper 120 "$BIN" bench model --preset vitb14 --decoder dino-sd --size 294x532 --views 6 --train \
  --augmix --iters 3 --warmup 1 --json --peer "$PY" --peak-gflops "$PEAK"
log "results in $RES"
