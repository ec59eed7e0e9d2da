"""The bundled default character: a clothed factory human as 3D Gaussian splats.

``python -m splatrig.factory.demo`` regenerates ``splatrig/data/demo_character.ply``
(CC0: an anny body with MakeHuman CC0 clothes, hair and shoes) deterministically from
the factory asset: A-pose, upright (+Y up, facing +Z), metres, SH degree 0.
"""

from __future__ import annotations

import os
from pathlib import Path

import torch

from ..gaussians import save_ply
from .export import DEFAULT_ASSET
from .generator import TorchGenerator
from .splats import mesh_to_splats, splatify

DEMO_PATH = Path(__file__).resolve().parents[1] / "data" / "demo_character.ply"
#: Seed and look of the bundled character.
DEMO_SEED = 7
DEMO_SPLATS = 70_000
DEMO_VARIETY = {
    "slot_share": {"clothes": 1.0, "shoes": 1.0, "hair": 1.0, "hat": 0.0, "socks": 0.0},
    "stick_share": 0.0,
    "tail_share": 0.0,
    "stylised_share": 0.0,
    "pose_share": {"a": 1.0},
    "extrapolate_share": 0.0,
    "child_share": 0.0,
    "local_changes": 4.0,
}


def make_demo_character(
    path: str | os.PathLike = DEMO_PATH, asset: str | os.PathLike = DEFAULT_ASSET, seed: int = DEMO_SEED
) -> Path:
    """Write the demo character PLY (about 4.8 MB) and return its path."""
    with torch.no_grad():
        gen = TorchGenerator(asset, "cpu")
        sample = gen.sample(1, 2 * DEMO_SPLATS, seed=seed, **DEMO_VARIETY)
        splats = splatify(sample, DEMO_SPLATS, seed=seed, floater_share=0.005)
    save_ply(mesh_to_splats(splats, 0, frame="canonical"), path)
    return Path(path)


if __name__ == "__main__":
    print(make_demo_character())
