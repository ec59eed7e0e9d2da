"""Regenerate ``docs/demo_walk.png``: the README's picture of ``splatrig demo``.

Runs the demo with the shipped network into a temporary folder, then draws the bundled
character and frames 0, 15, 30 and 45 of the walk side by side (front view, splat centres
in their DC colour, shaded by each splat's shortest axis) with the point rasteriser of
``benchmarks/render_factory.py``.

    python docs/make_demo_picture.py [--out docs/demo_walk.png]
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image

from splatrig.atomic import atomic_path
from splatrig.cli import main as splatrig_main
from splatrig.commands.demo import DEMO_CHARACTER
from splatrig.gaussians import SH_C0, Gaussians, load_ply
from splatrig.model.inputs import splat_normals

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from render_factory import CELL, rasterise  # noqa: E402

FRAMES = (0, 15, 30, 45)


def draw(g: Gaussians, box: tuple[float, float, float]) -> np.ndarray:
    keep = g.opacities() > 0.1
    colours = np.clip(0.5 + SH_C0 * g.sh_dc, 0.0, 1.0)
    return rasterise(g.means[keep], splat_normals(g)[keep], colours[keep], box)[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "demo_walk.png"))
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        splatrig_main(["demo", "--out", tmp, "--quiet"])
        frames = [load_ply(Path(tmp) / "frames" / f"frame_{i:05d}.ply") for i in FRAMES]
    views = [load_ply(DEMO_CHARACTER), *frames]
    lo, hi = views[0].means.min(0), views[0].means.max(0)
    half = 0.55 * float((hi - lo)[:2].max())
    cells = []
    for g in views:
        centre = np.median(g.means, axis=0)  # each frame centred on itself: the walk moves on
        cells.append(draw(g, (float(centre[0]), float(centre[1]), half)))
    with atomic_path(args.out) as tmp_png:
        Image.fromarray(np.concatenate(cells, axis=1)).save(tmp_png, format="PNG")
    print(f"{args.out}: {len(cells)} views of {CELL} px")


if __name__ == "__main__":
    main()
