"""End-to-end rigging time vs. number of input splats (10k, 100k, 1M) on CPU or GPU.

A synthetic character from the factory (held-out seed) becomes N Gaussians (centres on
the surface, flat along a random axis, random opacities); :func:`splatrig.rig` rigs it
with the shipped weights, from the Gaussians in memory to the finished Rig (shape
points, coarse and fine stages, weights for all N splats, post-processing). The rest-pose
skinning (Warp) is timed separately where Warp is installed. The first rig of the process
(loading the weights, the GPU's kernel set-up) is printed apart: a one-off command pays it.
The C allocator keeps freed memory, as the ``splatrig`` command has it
(:func:`splatrig.allocator.keep_freed_memory`); ``--default-malloc`` times glibc's defaults.

    python benchmarks/rig_speed.py --device cpu
    python benchmarks/rig_speed.py --device cuda --csv benchmarks/results/rig_speed_cuda.csv
"""

from __future__ import annotations

import argparse
import csv
import importlib.util
import os
import resource
import time

import numpy as np
import torch

import splatrig
from splatrig.allocator import keep_freed_memory
from splatrig.factory.export import DEFAULT_ASSET
from splatrig.factory.generator import TorchGenerator
from splatrig.gaussians import Gaussians

SIZES = (10_000, 100_000, 1_000_000)


def character_splats(n: int, asset: str, seed: int = 7) -> Gaussians:
    """N splats on one factory character (100k sampled, tiled with jitter beyond that)."""
    s = TorchGenerator(asset, "cpu").sample(1, min(n, 100_000), seed=seed)
    pts = s["points"][0].numpy()
    rng = np.random.default_rng(seed)
    reps = -(-n // len(pts))
    spread = 0.002 * float(s["input_scale"][0])
    means = np.concatenate([pts + (spread * rng.normal(size=pts.shape) if r else 0) for r in range(reps)])[:n]
    log_scales = np.log(spread * np.array([3.0, 3.0, 0.3]) * rng.uniform(0.5, 2.0, size=(n, 1)))
    return Gaussians.from_arrays(
        means,
        rotations=rng.normal(size=(n, 4)),
        log_scales=log_scales[:, rng.permutation(3)],
        opacity_logits=rng.normal(1.0, 2.0, size=n),
    )


def sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize()


def timed_rig(g: Gaussians, **kw) -> tuple[float, splatrig.Rig]:
    """Seconds (the device synchronised) of one :func:`splatrig.rig` of ``g``, and its rig."""
    sync(kw["device"])
    t0 = time.perf_counter()
    rig, _ = splatrig.rig(g, rest=False, **kw)
    sync(kw["device"])
    return time.perf_counter() - t0, rig


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--asset", default=os.fspath(DEFAULT_ASSET))
    p.add_argument("--sizes", type=int, nargs="*", default=list(SIZES))
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--csv", default=None)
    p.add_argument("--weights", default=None, help="network weights (default: shipped)")
    p.add_argument("--up", default=None, help="up hint, e.g. +y (times the hinted search)")
    p.add_argument("--default-malloc", action="store_true", help="leave the C allocator's defaults")
    args = p.parse_args()
    kept = False if args.default_malloc else keep_freed_memory()
    warp = importlib.util.find_spec("warp") is not None
    kw = {"device": args.device, "weights": args.weights, "up": args.up}
    # What a one-off command pays: loading the weights, the kernels' set-up.
    first_s, _ = timed_rig(character_splats(5000, args.asset), **kw)
    rows = []
    print(
        f"device={args.device} torch_threads={torch.get_num_threads()} up={args.up} freed_memory_kept={kept}",
        flush=True,
    )
    print(f"first rig of the process (5,000 splats, weights loading included): {first_s:.2f} s", flush=True)
    for n in args.sizes:
        g = character_splats(n, args.asset)
        times = []
        for _ in range(args.repeats if n < 1_000_000 else 1):
            seconds, rig = timed_rig(g, **kw)
            times.append(seconds)
        row = {"device": args.device, "splats": n, "rig_s": round(min(times), 4), "rest_s": ""}
        if warp:
            from splatrig.skinning import skin

            t0 = time.perf_counter()
            skin(g, (rig.weight_indices, rig.weight_values), rig.pose_to_rest)
            row["rest_s"] = round(time.perf_counter() - t0, 4)
        rows.append(row)
        best = f"rig {row['rig_s']:.3f} s (best of {len(times)})"
        row["peak_rss_mb"] = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0)
        print(
            f"{n:>9,d} splats: {best}, rest-pose skinning {row['rest_s']} s, "
            f"peak memory so far {row['peak_rss_mb']:,} MB",
            flush=True,
        )
    if args.csv:
        os.makedirs(os.path.dirname(args.csv) or ".", exist_ok=True)
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)


if __name__ == "__main__":
    main()
