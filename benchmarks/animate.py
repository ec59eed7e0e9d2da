"""Cost of the animate stage: BVH parse, retarget, bone transforms, per-frame skin + PLY write.

Prints seconds / milliseconds per step and the peak resident memory, e.g.
``python benchmarks/animate.py --splats 1048576 --frames 4 --sh-degree 3 --out /tmp/anim``.
Splats are random (a body-sized cloud weighted to 4 random bones each).
"""

from __future__ import annotations

import argparse
import resource
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from splatrig.animate import animate, frame_transforms
from splatrig.bvh import bundled_motion, load_bvh
from splatrig.gaussians import Gaussians
from splatrig.retarget import retarget
from splatrig.rigfile import Rig
from splatrig.skeleton import NUM_BONES, TEMPLATE_HEADS, TEMPLATE_TAILS


def _character(n: int, sh_degree: int, seed: int = 0) -> tuple[Gaussians, Rig]:
    rng = np.random.default_rng(seed)
    bone = rng.integers(0, NUM_BONES, n)
    means = TEMPLATE_HEADS[bone] + rng.normal(scale=0.04, size=(n, 3))
    g = Gaussians.from_arrays(
        means,
        rotations=rng.normal(size=(n, 4)),
        sh_rest=rng.normal(scale=0.1, size=(n, (sh_degree + 1) ** 2 - 1, 3)),
        sh_degree=sh_degree,
    )
    idx = np.stack([bone, *(rng.integers(0, NUM_BONES, n) for _ in range(3))], 1).astype(np.int32)
    w = rng.uniform(0.05, 1.0, (n, 4)).astype(np.float32)
    rig = Rig(
        heads=TEMPLATE_HEADS.astype(np.float32),
        tails=TEMPLATE_TAILS.astype(np.float32),
        pose_to_rest=np.broadcast_to(np.eye(4, dtype=np.float32), (NUM_BONES, 4, 4)).copy(),
        weight_indices=idx,
        weight_values=w / w.sum(1, keepdims=True),
    )
    return g, rig


def _peak_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--splats", type=int, default=1 << 20)
    p.add_argument("--frames", type=int, default=4)
    p.add_argument("--sh-degree", type=int, default=3)
    p.add_argument("--device", default="cpu")
    p.add_argument("--motion", default=str(bundled_motion("walk")))
    p.add_argument("--out", default=None, help="output folder (default: a temporary one, removed)")
    a = p.parse_args()

    t0 = time.perf_counter()
    motion = load_bvh(a.motion)
    t1 = time.perf_counter()
    clip = retarget(motion)
    t2 = time.perf_counter()
    g, rig = _character(a.splats, a.sh_degree)
    t3 = time.perf_counter()
    transforms = frame_transforms(rig, clip)
    t4 = time.perf_counter()
    print(f"motion {Path(a.motion).name}: {motion.num_joints} joints x {motion.num_frames} frames")
    print(f"  load_bvh        {1e3 * (t1 - t0):8.1f} ms")
    print(f"  retarget        {1e3 * (t2 - t1):8.1f} ms")
    print(f"  frame_transforms{1e3 * (t4 - t3):8.1f} ms for {len(transforms)} frames")

    out = Path(a.out) if a.out else Path(tempfile.mkdtemp(prefix="splatrig-anim-"))
    try:
        for compact in (False, True):
            folder = out / ("compact" if compact else "full")
            # One warm-up frame (Warp compiles or loads its kernels), then the timed frames.
            animate(g, rig, clip, folder, stop=1, compact=compact, device=a.device, progress=False)
            shutil.rmtree(folder)
            start = time.perf_counter()
            paths = animate(
                g, rig, clip, folder, stop=a.frames, compact=compact, device=a.device, progress=False
            )
            per = (time.perf_counter() - start) / len(paths)
            size = paths[0].stat().st_size / 1e6
            print(
                f"{a.splats} splats SH{a.sh_degree}{' compact' if compact else ''} on {a.device}: "
                f"{1e3 * per:8.1f} ms per frame (skin + write), {size:.0f} MB per frame"
            )
    finally:
        if not a.out:
            shutil.rmtree(out, ignore_errors=True)
    print(f"peak resident memory {_peak_mb():.0f} MB")


if __name__ == "__main__":
    main()
