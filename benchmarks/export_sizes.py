"""File sizes and times of every export format for one character and one clip.

    python benchmarks/export_sizes.py [--input SPLATS.ply --rig RIG] [--motion CLIP.bvh]
                                      [--frames 120] [--out /tmp/export_sizes]

Without ``--input`` it uses the bundled ``splatrig/data/demo_character.ply`` with its
``.rig.safetensors`` when present, else with a stand-in rig (each splat bound to the
nearest joint of the template skeleton scaled to the character's height: file sizes do
not depend on the rig's quality); ``--synthetic`` (or no demo character) uses a ~60k-splat
SH-3 tube character on the template skeleton (``tests/export_helpers.py``), with the
same points as a mesh for the GLB. The clip defaults to CMU 01_01 from
``../shared/data/motions``, else a random one. Prints one line per format: bytes, bytes
per splat (and frame), seconds.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from splatrig import skeleton as S  # noqa: E402
from splatrig.animate import frame_transforms, select_frames  # noqa: E402
from splatrig.bvh import load_bvh  # noqa: E402
from splatrig.export.compressed_ply import morton_order, write_compressed_ply  # noqa: E402
from splatrig.export.glb import write_rigged_glb  # noqa: E402
from splatrig.export.rigged_splats import write_rigged_splats  # noqa: E402
from splatrig.export.splat_format import write_splat  # noqa: E402
from splatrig.gaussians import load_ply, save_ply  # noqa: E402
from splatrig.retarget import retarget  # noqa: E402
from splatrig.rigfile import Rig, load_rig  # noqa: E402
from splatrig.skinning import as_weights, skin  # noqa: E402

CMU = ROOT.parent / "shared" / "data" / "motions" / "cmu" / "01_01.bvh"


def _stand_in_rig(path: Path) -> Rig:
    """One-hot nearest-joint weights on the template skeleton scaled to the splats' height."""
    means = load_ply(path).means.astype(np.float64)
    lo, hi = means.min(0), means.max(0)
    scale = (hi[1] - lo[1]) / 1.78
    heads = S.TEMPLATE_HEADS * scale + [0.5 * (lo[0] + hi[0]), lo[1], 0.5 * (lo[2] + hi[2])]
    tails = S.TEMPLATE_TAILS * scale + (heads[0] - S.TEMPLATE_HEADS[0] * scale)
    nearest = np.argmin(((means[:, None] - heads[None]) ** 2).sum(-1), axis=1)
    eye = np.repeat(np.eye(4, dtype=np.float32)[None], S.NUM_BONES, 0)
    return Rig(heads, tails, eye, nearest[:, None].astype(np.int32), np.ones((len(means), 1), np.float32))


def _character(args, out: Path):
    demo = ROOT / "splatrig" / "data" / "demo_character.ply"
    if args.input:
        return Path(args.input), load_rig(args.rig), None, "given"
    if demo.exists() and not args.synthetic:
        rig_file = demo.with_name("demo_character.rig.safetensors")
        if rig_file.exists():
            return demo, load_rig(rig_file), None, "bundled demo character"
        return demo, _stand_in_rig(demo), None, "bundled demo character (stand-in rig)"
    from tests.export_helpers import make_character, make_gaussians

    c = make_character(seed=0, rings=34, sides=34)
    path = out / "character.ply"
    save_ply(make_gaussians(len(c.vertices), seed=0, sh_degree=3, points=c.vertices), path)
    return path, c.rig, c, "synthetic tube character"


def _clip(args, rig, frames: int):
    motion = Path(args.motion) if args.motion else CMU
    if motion.exists():
        clip = retarget(load_bvh(motion), rig.rest_heads)
        return select_frames(clip, stop=frames), motion.name
    from tests.export_helpers import make_clip

    return make_clip(frames=frames), "random clip"


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--input")
    p.add_argument("--rig")
    p.add_argument("--motion")
    p.add_argument("--frames", type=int, default=120)
    p.add_argument("--synthetic", action="store_true", help="use the synthetic tube character")
    p.add_argument("--out", default="/tmp/export_sizes")
    args = p.parse_args()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    splats, rig, mesh, what = _character(args, out)
    clip, clip_name = _clip(args, rig, args.frames)
    g = load_ply(splats)
    n, f = len(g), clip.num_frames
    print(
        f"character: {what}, {n} splats, SH degree {g.sh_degree}; "
        f"clip: {clip_name}, {f} frames at {clip.fps} fps"
    )
    rows = []

    def row(name: str, size: int, seconds: float, frames: int = 1) -> None:
        rows.append((name, size, size / (n * frames), seconds))

    row("input PLY (one frame)", splats.stat().st_size, 0.0)
    row(f"PLY sequence, {f} frames (= {f} x input)", splats.stat().st_size * f, 0.0, f)
    transforms = frame_transforms(rig, clip).astype(np.float32)
    weights = as_weights((rig.weight_indices, rig.weight_values))
    skin(g, weights, transforms[0])  # compile / load the kernels before timing
    order = morton_order(g.means)
    for fmt, suffix, writer in (
        ("compressed PLY", ".compressed.ply", lambda path, posed: write_compressed_ply(path, posed, order)),
        (".splat", ".splat", write_splat),
    ):
        folder = out / ("frames" + suffix.replace(".", "_"))
        folder.mkdir(exist_ok=True)
        t = time.perf_counter()
        total = 0
        for i in range(f):
            posed = skin(g, weights, transforms[i], rotate_sh=fmt != ".splat")
            total += writer(folder / f"frame_{i:05d}{suffix}", posed)
        row(f"{fmt} sequence, {f} frames", total, time.perf_counter() - t, f)
        row(f"{fmt} (one frame)", total // f, (time.perf_counter() - t) / f)
    for compressed in (False, True):
        t = time.perf_counter()
        sizes = write_rigged_splats(
            out / f"character{'_z' if compressed else ''}.rsplat", splats, rig, clip, compressed=compressed
        )
        label = "rigged-splats package (" + ("compressed splats" if compressed else "plain PLY splats") + ")"
        row(label, sum(sizes.values()), time.perf_counter() - t)
        row("  of which skin + motion + manifest", sum(v for k, v in sizes.items() if "splats" not in k), 0.0)
    if mesh is not None:
        t = time.perf_counter()
        size = write_rigged_glb(out / "character.glb", rig, mesh, clip)
        row(
            f"rigged GLB mesh ({len(mesh.vertices)} vertices) + {f}-frame animation",
            size,
            time.perf_counter() - t,
        )
    width = max(len(r[0]) for r in rows)
    print(f"{'format':<{width}}  {'bytes':>14}  {'B/splat/frame':>13}  {'seconds':>8}")
    for name, size, per, seconds in rows:
        print(f"{name:<{width}}  {size:>14,}  {per:>13.2f}  {seconds:>8.2f}")


if __name__ == "__main__":
    main()
