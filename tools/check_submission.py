"""Loads a RoboDrive track-4 submission (`dino-sd submit`'s pred.npz) with NumPy, prints its keys,
shapes and dtypes, and checks the layout of the authors' convert_submit.py (tools/NOTES-submit.md):
one object array per corruption key, each item a one-key dict {sample_token: [6 float16 (H, W)
depth maps]}. Exits 1 on the first violation.

    tools/.venv/bin/python tools/check_submission.py pred.npz
"""

import sys

import numpy as np


def fail(msg):
    print(f"error: {msg}", file=sys.stderr)
    sys.exit(1)


def check_key(key, arr):
    if arr.dtype != object or arr.ndim != 1:
        fail(f"{key}: expected a 1-D object array, got dtype {arr.dtype} shape {arr.shape}")
    tokens, shapes, lo, hi = set(), set(), np.inf, -np.inf
    for i, item in enumerate(arr):
        if not isinstance(item, dict) or len(item) != 1:
            fail(f"{key}[{i}]: expected a one-key dict, got {type(item).__name__}")
        (token, maps), = item.items()
        if not isinstance(token, str) or token in tokens:
            fail(f"{key}[{i}]: token {token!r} is not a new string")
        tokens.add(token)
        if not isinstance(maps, list) or len(maps) != 6:
            fail(f"{key}/{token}: expected a list of 6 depth maps")
        for v, m in enumerate(maps):
            if not isinstance(m, np.ndarray) or m.dtype != np.dtype("<f2") or m.ndim != 2:
                fail(f"{key}/{token} view {v}: expected a float16 (H, W) array, got {m!r:.80}")
            shapes.add(m.shape)
            lo, hi = min(lo, float(m.min())), max(hi, float(m.max()))
    first = next(iter(arr[0].values()))[0]
    print(f"{key}: {arr.dtype} array of {len(arr)} samples; maps {sorted(shapes)} "
          f"dtype {first.dtype.str}; depth {lo:.3f} .. {hi:.3f}")
    return len(arr)


def main():
    path = sys.argv[1] if len(sys.argv) > 1 else "pred.npz"
    with np.load(path, allow_pickle=True) as z:
        keys = list(z.keys())
        print(f"{path}: numpy {np.__version__}, {len(keys)} keys: {', '.join(keys)}")
        total = sum(check_key(k, z[k]) for k in keys)
    print(f"ok: {total} samples, {6 * total} depth maps")


if __name__ == "__main__":
    main()
