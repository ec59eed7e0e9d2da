"""How long the viewer takes to pose, colour and hand one frame of N splats to viser.

Times :meth:`Viewer._draw` (skinning on the CPU, covariances, colours, viser's buffer
packing; no browser connected, so nothing goes over a socket) for the full set and for
the decimated playback set, in the input pose (no skinning) and in a clip frame
(skinning), plus the bytes viser sends per update (32 per splat). Each figure is the
median of ``--repeats`` draws. ``--browser S`` then also plays a 120-frame clip for S
seconds with headless Chromium (software WebGL, on the same CPU) connected and prints
the frame rate the timeline kept (its target is 30 fps).

    python benchmarks/viewer_draw.py [--splats 1048576] [--budget 100000] [--repeats 5] [--browser 8]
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
CLIP_FRAMES = 120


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
    ap.add_argument("--browser", type=float, default=0.0, help="seconds of playback with Chromium connected")
    args = ap.parse_args()

    g, rig = _character(args.splats, np.random.default_rng(0))
    frames = np.tile(np.eye(4, dtype=np.float32), (CLIP_FRAMES, NUM_BONES, 1, 1))
    frames[:, :, 1, 3] = np.linspace(0, 0.3, CLIP_FRAMES)[:, None]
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
        if args.browser > 0:
            print(f"  playback with Chromium connected: {_playback_fps(viewer, args.browser):.1f} frames/s")
    finally:
        viewer.close()


def _playback_fps(viewer: Viewer, seconds: float) -> float:
    """Frames per second the timeline advances while a headless browser shows the playback."""
    from splatrig.viewer.browser import Browser, canvas_pixels, drawn

    with Browser((960, 600), timeout_s=120) as browser:
        browser.open(viewer.url)
        browser.capture_when(lambda png: drawn(canvas_pixels(png)).mean() > 0.002, timeout_s=120)
        viewer.gui_play.value = "Play"
        time.sleep(1.0)
        last, advanced, start = viewer.state.frame, 0, time.monotonic()
        while time.monotonic() - start < seconds:
            time.sleep(0.02)
            frame = viewer.state.frame
            advanced += (frame - last) % CLIP_FRAMES
            last = frame
        viewer.gui_play.value = "Pause"
        return advanced / (time.monotonic() - start)


if __name__ == "__main__":
    main()
