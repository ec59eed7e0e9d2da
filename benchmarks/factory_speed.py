"""Throughput of the torch character factory: samples/s of 8,192 points, CPU and CUDA.

    python benchmarks/factory_speed.py [--asset PATH] [--batch 64] [--repeats 5] [--devices cuda]

Builds the asset first when it is missing (needs anny). Prints one line per device.
"""

from __future__ import annotations

import argparse
import time

import torch

from splatrig.factory.export import DEFAULT_ASSET, build_default_asset
from splatrig.factory.generator import TorchGenerator


def rate(device: str, asset: str, batch: int, points: int, repeats: int) -> float:
    gen = TorchGenerator(asset, device)
    gen.sample(batch, points, seed=0)  # warm-up (allocations, kernels)
    if device == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for i in range(repeats):
        gen.sample(batch, points, seed=i + 1)
    if device == "cuda":
        torch.cuda.synchronize()
    return batch * repeats / (time.perf_counter() - start)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--asset", default=str(DEFAULT_ASSET))
    ap.add_argument("--batch", type=int, default=64)
    ap.add_argument("--cpu-batch", type=int, default=8)
    ap.add_argument("--points", type=int, default=8192)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--devices", nargs="*", default=None, help="default: cpu, and cuda when present")
    args = ap.parse_args()
    if args.asset == str(DEFAULT_ASSET) and not DEFAULT_ASSET.exists():
        build_default_asset()
    torch.set_grad_enabled(False)
    devices = args.devices or ["cpu"] + (["cuda"] if torch.cuda.is_available() else [])
    for device in devices:
        batch = args.cpu_batch if device == "cpu" else args.batch
        repeats = 2 if device == "cpu" else args.repeats
        r = rate(device, args.asset, batch, args.points, repeats)
        name = torch.cuda.get_device_name() if device == "cuda" else f"{torch.get_num_threads()} threads"
        print(f"{device} ({name}): {r:.1f} samples/s of {args.points} points (batch {batch})")


if __name__ == "__main__":
    main()
