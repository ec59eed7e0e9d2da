"""Rigging quality on the real characters in shared/data/characters: ours vs baselines.

Prints a markdown table per character and overall, and saves it to
``benchmarks/results/eval_real.md``. Same as ``splatrig eval``; arguments pass through,
e.g. ``python benchmarks/eval_real.py --methods nearest,blender --animations 1``.

``python benchmarks/eval_real.py --body-check ASSET`` instead checks the weight baselines
against METRICS.md's reference figures on the factory's bare body (the MakeHuman base
mesh, smooth ground-truth Mixamo weights): ``ASSET`` is the factory asset
(``runs/factory_asset.safetensors``).
"""

import sys
import time

import numpy as np

from splatrig.cli import main


def body_check(asset: str) -> None:
    """Weight error of each baseline on the factory template body, printed as markdown."""
    from splatrig.evaluation.baselines import (
        BaselineUnavailable,
        blender_weights,
        harmonic_weights,
        heat_weights,
        nearest_bone_weights,
    )
    from splatrig.evaluation.metrics import dominant_accuracy, weight_error
    from splatrig.factory.body import BodyModel, load_asset
    from splatrig.skeleton import NUM_BONES

    tensors, labels = load_asset(asset, "cpu")
    heads, tails = BodyModel(tensors, labels).bone_ends(tensors["template"][None])
    heads, tails = heads[0].double().numpy(), tails[0].double().numpy()
    faces = tensors["skin_faces"].long().numpy()
    used = np.unique(faces)  # helper geometry has no skin faces
    remap = np.full(len(tensors["template"]), -1)
    remap[used] = np.arange(len(used))
    verts, faces = tensors["template"].double().numpy()[used], remap[faces]
    truth = np.zeros((len(tensors["template"]), NUM_BONES))
    rows = np.arange(len(truth))[:, None]
    np.add.at(truth, (rows, tensors["weight_index"].long().numpy()), tensors["weight_value"].double().numpy())
    truth = truth[used] / truth[used].sum(1, keepdims=True)
    height = float(np.ptp(verts[:, 1]))
    present = np.ones(NUM_BONES, dtype=bool)
    methods = {
        "nearest": lambda: nearest_bone_weights(verts, heads, tails, present),
        "harmonic (k=2)": lambda: harmonic_weights(verts, faces, heads, tails, present, height, k=2),
        "blender": lambda: blender_weights(verts, faces, heads, tails, present, height),
        "heat": lambda: heat_weights(verts, faces, heads, tails, present, height),
    }
    print(f"Factory template body: {len(verts)} skin vertices, ground-truth skeleton given.\n")
    print("| method | weight err | dominant % | s |\n|---|---|---|---|")
    for name, run in methods.items():
        start = time.perf_counter()
        try:
            w = run()
        except BaselineUnavailable as e:
            print(f"| {name} | n/a ({e}) | | |")
            continue
        seconds = time.perf_counter() - start
        dominant = 100 * dominant_accuracy(w, truth)
        print(f"| {name} | {weight_error(w, truth):.3f} | {dominant:.1f} | {seconds:.1f} |")


if __name__ == "__main__":
    if sys.argv[1:2] == ["--body-check"]:
        body_check(sys.argv[2] if len(sys.argv) > 2 else "runs/factory_asset.safetensors")
        sys.exit(0)
    sys.exit(main(["eval", *sys.argv[1:]]))
