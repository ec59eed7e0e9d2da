"""Render a grid of factory characters, coloured by dominant bone, to a PNG.

Each cell shows one character twice, front view: its rest (T-pose, with the rest
skeleton) and its posed input brought back upright by ``canonical_from_input`` (with the
posed skeleton). A tiny z-buffered point rasteriser (numpy + Pillow), no matplotlib.

    python benchmarks/render_factory.py [--rows 4] [--cols 6] [--seed 0] [--out PATH]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from PIL import Image, ImageDraw
from splatrig.viewer.colors import bone_palette

from splatrig.atomic import atomic_path
from splatrig.factory.export import DEFAULT_ASSET
from splatrig.factory.generator import TorchGenerator

CELL = 200  # pixels per view (square)
BACKGROUND = (250, 250, 250)


def rasterise(points: np.ndarray, normals: np.ndarray, colours: np.ndarray, box: tuple[float, float, float]):
    """Front-view (looking down -Z) image of points; ``box`` = (x centre, y centre, half size).

    Returns (CELL, CELL, 3) uint8 image and the pixel mapping function.
    """
    cx, cy, half = box

    def to_px(p: np.ndarray) -> np.ndarray:
        u = (p[..., 0] - cx) / (2 * half) * (CELL - 1) + (CELL - 1) / 2
        v = (cy - p[..., 1]) / (2 * half) * (CELL - 1) + (CELL - 1) / 2
        return np.stack([u, v], -1)

    img = np.full((CELL, CELL, 3), BACKGROUND, dtype=np.float32)
    uv = np.round(to_px(points)).astype(int)
    shade = 0.35 + 0.65 * np.abs(normals[:, 2:3])
    col = colours * shade * 255
    order = np.argsort(points[:, 2])  # far first; nearer points overwrite
    for du in (0, 1):
        for dv in (0, 1):
            u, v = uv[order, 0] + du, uv[order, 1] + dv
            ok = (u >= 0) & (u < CELL) & (v >= 0) & (v < CELL)
            img[v[ok], u[ok]] = col[order][ok]
    return img.astype(np.uint8), to_px


def draw_bones(image: Image.Image, offset: tuple[int, int], heads, tails, to_px) -> None:
    draw = ImageDraw.Draw(image)
    for h, t in zip(to_px(heads), to_px(tails), strict=True):
        draw.line([tuple(h + offset), tuple(t + offset)], fill=(20, 20, 20), width=1)
        x, y = h + offset
        draw.ellipse([x - 1, y - 1, x + 1, y + 1], fill=(200, 0, 0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--asset", default=str(DEFAULT_ASSET))
    ap.add_argument("--rows", type=int, default=4)
    ap.add_argument("--cols", type=int, default=6)
    ap.add_argument("--points", type=int, default=12000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--hand-share", type=float, default=0.0)
    ap.add_argument("--out", default=str(Path(__file__).parent / "results" / "factory_grid.png"))
    args = ap.parse_args()
    gen = TorchGenerator(args.asset, "cpu")
    n = args.rows * args.cols
    s = {
        k: v.numpy()
        for k, v in gen.sample(n, args.points, seed=args.seed, hand_share=args.hand_share).items()
    }
    palette = bone_palette()
    canvas = Image.new("RGB", (2 * CELL * args.cols, CELL * args.rows), BACKGROUND)
    for i in range(n):
        colours = palette[s["weights"][i].argmax(-1)]
        cfi = s["canonical_from_input"][i]
        posed = s["points"][i] @ cfi[:3, :3].T + cfi[:3, 3]
        rot = cfi[:3, :3] / np.cbrt(np.linalg.det(cfi[:3, :3]))
        posed_n = s["normals"][i] @ rot.T
        heads = s["heads"][i] @ cfi[:3, :3].T + cfi[:3, 3]
        tails = s["tails"][i] @ cfi[:3, :3].T + cfi[:3, 3]
        row, col = divmod(i, args.cols)
        views = (
            (s["rest_points"][i], s["rest_normals"][i], s["rest_heads"][i], s["rest_tails"][i]),
            (posed, posed_n, heads, tails),
        )
        for k, (p, nrm, h, t) in enumerate(views):
            lo, hi = p.min(0), p.max(0)
            box = ((lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0.55 * max(hi[0] - lo[0], hi[1] - lo[1]))
            img, to_px = rasterise(p, nrm, colours, box)
            offset = (2 * CELL * col + k * CELL, CELL * row)
            canvas.paste(Image.fromarray(img), offset)
            draw_bones(canvas, offset, h, t, to_px)
    out = Path(args.out)
    with atomic_path(out) as tmp:
        canvas.save(tmp, format="PNG", optimize=True)
    kinds = np.bincount(s["pose_kind"], minlength=4)
    print(f"{out}: {n} characters (T {kinds[0]}, A {kinds[1]}, random {kinds[2]}, bank {kinds[3]})")


if __name__ == "__main__":
    torch.set_grad_enabled(False)
    main()
