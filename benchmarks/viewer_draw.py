"""How long the viewer takes to pose, colour and hand one frame of N splats to viser.

Times :meth:`Viewer._draw` (skinning on the CPU, covariances, colours, viser's buffer
packing; no browser connected, so nothing goes over a socket) for the full set and for
the decimated playback set, in the input pose (no skinning) and in a clip frame
(skinning), plus the bytes viser sends per update (32 per splat). Each figure is the
median of ``--repeats`` draws.

    python benchmarks/viewer_draw.py [--splats 1048576] [--budget 100000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import socket
import time

import numpy as np
from splatrig.viewer.app import Viewer, ViewState
from splatrig.viewer.character import SplatCharacter
from splatrig.viewer.poses import ANIMATED, INPUT

from splatrig.gaussians import Gaussians
from splatrig.rigfile import Rig
from splatrig.skeleton import NUM_BONES, TEMPLATE_HEADS, TEMPLATE_TAILS

BYTES_PER_SPLAT = 32  # viser's packed splat: 8 uint32


def _character(n: int, rng: np.random.Generator) -> tuple[Gaussians, Rig]:
    bone = rng.integers(0, NUM_BONES, n)
    t = rng.random((n, 1))
    means = TEMPLATE_HEADS[bone] + t * (TEMPLATE_TAILS[bone] - TEMPLATE_HEADS[bone])
    g = Gaussians.from_arrays(means + rng.normal(size=(n, 3)) * 0.03, scale=0.004, sh_degree=3)
    parent = (bone + 1) % NUM_BONES
    rig = Rig(
        TEMPLATE_HEADS.astype(np.float32),
        TEMPLATE_TAILS.astype(np.float32),
        np.tile(np.eye(4, dtype=np.float32), (NUM_BONES, 1, 1)),
        np.stack([bone, parent], 1).astype(np.int32),
        np.tile(np.array([0.7, 0.3], np.float32), (n, 1)),
    )
    return g, rig


def _median_ms(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return 1e3 * float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--splats", type=int, default=1 << 20)
    ap.add_argument("--budget", type=int, default=100_000)
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()

    g, rig = _character(args.splats, np.random.default_rng(0))
    frames = np.tile(np.eye(4, dtype=np.float32), (4, NUM_BONES, 1, 1))
    frames[:, :, 1, 3] = np.linspace(0, 0.3, 4)[:, None]
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    viewer = Viewer(SplatCharacter(g), rig, frames, port=port, play_budget=args.budget)
    try:
        viewer.wait_drawn(120)
        n_fast = min(args.budget, args.splats)
        print(f"{args.splats:,} splats (SH degree 3), playback set {n_fast:,}, 52 bones, k = 2, CPU")
        for label, pose in (("input pose", INPUT), ("clip frame", ANIMATED)):
            for full, n in ((True, args.splats), (False, n_fast)):
                state = ViewState(pose=pose, coloring="bone weight", bone=3)

                def draw(state=state, full=full) -> None:
                    viewer._pose_cache.clear()  # re-pose every time, as a new frame does
                    viewer._draw(state, full)

                ms = _median_ms(draw, args.repeats)
                mb = n * BYTES_PER_SPLAT / 1e6
                which = "full" if full else "decimated"
                print(f"  {label:10s} {which:9s} {n:>9,} splats: {ms:8.1f} ms/draw, {mb:6.1f} MB/update")
    finally:
        viewer.close()


if __name__ == "__main__":
    main()
