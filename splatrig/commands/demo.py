"""``splatrig demo``: rig the bundled character, animate it with a bundled clip, write frames."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

HELP = "rig the bundled default character and animate it with a bundled CMU clip (no arguments needed)"

#: The bundled default character: a CC0 clothed splat character made by splatrig.factory.
DEMO_CHARACTER = Path(__file__).resolve().parents[1] / "data" / "demo_character.ply"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument(
        "--out", default="splatrig_demo", metavar="DIR", help="output folder (default ./splatrig_demo)"
    )
    p.add_argument("--motion", default="walk", help="bundled clip: walk, dance or jump, or a BVH path")
    p.add_argument("--frames", type=int, default=60, help="number of frames to write (default 60)")
    p.add_argument("--device", default="cpu", help="cpu or cuda (default cpu)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    import splatrig

    from ..animate import animate
    from ..bvh import bundled_motion, load_bvh
    from ..retarget import retarget

    clip_path = Path(args.motion) if Path(args.motion).is_file() else bundled_motion(args.motion)
    out = Path(args.out)
    splats = splatrig.load_ply(DEMO_CHARACTER)
    print(f"character: {DEMO_CHARACTER.name} ({len(splats):,} splats, SH degree {splats.sh_degree})")
    t0 = time.perf_counter()
    rig, _ = splatrig.rig(splats, device=args.device, rest=False)
    rig.source = str(DEMO_CHARACTER)
    print(f"rigged in {time.perf_counter() - t0:.2f} s on {args.device}")
    rig_path = out / "demo_character.rig.safetensors"
    splatrig.save_rig(rig, rig_path)
    clip = retarget(load_bvh(clip_path), rig.rest_heads)
    t0 = time.perf_counter()
    frames = animate(
        splats, rig, clip, out / "frames", stop=args.frames, device=args.device, progress=not args.quiet
    )
    print(f"animated {len(frames)} frames of {clip_path.name} in {time.perf_counter() - t0:.2f} s")
    print(f"rig:    {rig_path.resolve()}")
    print(f"frames: {(out / 'frames').resolve()}/frame_00000.ply … ({len(frames)} files, bones.npz beside)")
    return 0
