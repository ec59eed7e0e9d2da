"""Regenerate ``docs/viewer.png``: the README's picture of ``splatrig view``.

The character is made by the synthetic factory with the bundled demo character's recipe
(seed, splat count, clothes), together with its exact ground-truth rig (the factory's
weights, bones and pose-to-rest, brought into the canonical frame the splats are saved in),
so the picture does not depend on trained network weights. Needs the factory asset and
Chromium.

    python docs/make_viewer_screenshot.py [--keep DIR]
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

import numpy as np
import torch
from splatrig.viewer.poses import transform_points

from splatrig.atomic import atomic_path
from splatrig.cli import main as splatrig_main
from splatrig.factory.demo import DEMO_SEED, DEMO_SPLATS, DEMO_VARIETY
from splatrig.factory.export import DEFAULT_ASSET
from splatrig.factory.generator import TorchGenerator
from splatrig.factory.splats import mesh_to_splats, splatify
from splatrig.gaussians import save_ply
from splatrig.rigfile import Rig, save_rig

OUT = Path(__file__).resolve().parent / "viewer.png"
TOP_K = 4
SIZE, CROP = "1280x800", (400, 15, 1280, 610)


def character_with_rig(folder: Path) -> Path:
    """Write ``folder/character.ply`` and ``character.rig.safetensors``; the PLY's path."""
    with torch.no_grad():
        sample = TorchGenerator(DEFAULT_ASSET, "cpu").sample(
            1, 2 * DEMO_SPLATS, seed=DEMO_SEED, **DEMO_VARIETY
        )
        splats = splatify(sample, DEMO_SPLATS, seed=DEMO_SEED, floater_share=0.005)
    g = mesh_to_splats(splats, 0, frame="canonical")
    cfi = splats["canonical_from_input"][0].double().numpy()
    dense = splats["weights"][0].double().numpy()
    idx = np.argsort(-dense, axis=1)[:, :TOP_K]
    val = np.take_along_axis(dense, idx, 1)
    rig = Rig(
        heads=transform_points(cfi, splats["heads"][0].double().numpy()).astype(np.float32),
        tails=transform_points(cfi, splats["tails"][0].double().numpy()).astype(np.float32),
        pose_to_rest=(splats["pose_to_rest"][0].double().numpy() @ np.linalg.inv(cfi)).astype(np.float32),
        weight_indices=idx.astype(np.int32),
        weight_values=(val / val.sum(axis=1, keepdims=True)).astype(np.float32),
        units="m",
        up_axis="+Y",
        source="character.ply",
    )
    save_ply(g, folder / "character.ply")
    save_rig(rig, folder / "character.rig.safetensors")
    return folder / "character.ply"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--keep", type=Path, help="keep the character and the full screenshot in this folder")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        folder = args.keep or Path(tmp)
        folder.mkdir(parents=True, exist_ok=True)
        ply, shot = character_with_rig(folder), folder / "full.png"
        view = ["view", str(ply), "--motion", "dance", "--pose", "animated", "--frame", "110"]
        if splatrig_main([*view, "--bone", "RightArm", "--screenshot", str(shot), "--size", SIZE]) != 0:
            raise SystemExit("splatrig view --screenshot failed")
        from PIL import Image

        picture = Image.open(shot).convert("RGB").crop(CROP)
        with atomic_path(OUT) as out:
            picture.quantize(colors=256, method=Image.Quantize.FASTOCTREE).save(
                out, format="PNG", optimize=True
            )
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
