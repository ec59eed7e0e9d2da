"""How often the frame search picks a right frame, and with which score weights.

The search's weights (``infer.MIRROR_WEIGHT``, ``CONSISTENCY_WEIGHT``, ``COARSE_WEIGHT``;
``TURN_WEIGHT`` stays the shipped one in every row)
calibrate its score to one network, so they are chosen again with each release. This
scores every case once (:meth:`~splatrig.model.infer.Rigger.candidates`: the ``MIRROR_TOP``
best fits and their terms) and then counts, for a grid of weights, the cases whose pick is right: its
skeleton within ``--tolerance`` (default 10 %) of the character's height of the truth (mean
over the bone heads). Cases: held-out factory meshes and splat sets (seeds apart from
``splatrig.model.evaluate``'s) and the real characters' bind, posed and splat cases, each
with no hint and with the true up (+Y for the real ones)::

    python benchmarks/frame_search.py --asset runs/factory_asset.safetensors [--weights FILE]

``--search-weights FILE`` gives the search network alone (the coarse stage and the
candidates' skeletons). ``--meshes N``, ``--splats N`` (default 40 and 20), ``--seed S``
(the rig's point sampling, default 0: a calibration should agree across seeds), ``--characters DIR`` (default
``../shared/data/characters``; ``--no-real`` to skip them). Prints one row per triple of
weights; the shipped one is marked.
"""

from __future__ import annotations

import argparse
import itertools
import time
from pathlib import Path

import numpy as np

from splatrig.model import infer
from splatrig.model.evaluate import HELD_OUT_SEED, held_out_shape
from splatrig.model.infer import FrameCandidates, Rigger

ROOT = Path(__file__).resolve().parent
#: First seeds of the factory cases: past the release sets' ``HELD_OUT_SEED + i``.
MESH_SEED, SPLAT_SEED = HELD_OUT_SEED + 1000, HELD_OUT_SEED + 2000
MIRROR_GRID = (0.0, 0.2, 0.4, 0.6)
CONSISTENCY_GRID = (0.0, 0.1, 0.2)
COARSE_GRID = (0.0, 0.01, 0.02, 0.03, 0.05, 0.1, 0.2)


def candidate_errors(
    cands: FrameCandidates, heads: np.ndarray, present: np.ndarray, height: float
) -> np.ndarray:
    """(T,) each top candidate's mean bone-head distance to the true (52, 3) ``heads`` over the
    ``present`` bones, as a share of ``height``."""
    pred = cands.heads_in_input()[cands.top].double().cpu().numpy()
    return np.linalg.norm(pred[:, present] - heads[present], axis=-1).mean(-1) / height


def factory_cases(asset: str, meshes: int, splats: int):
    """(name, shape, true up, heads, present, height) of the held-out factory characters."""
    from splatrig.factory.generator import TorchGenerator

    gen = TorchGenerator(asset, "cpu")
    for kind, first, count in (("mesh", MESH_SEED, meshes), ("splats", SPLAT_SEED, splats)):
        for i in range(count):
            s, shape, up = held_out_shape(gen, first + i, splats=kind == "splats")
            height = float(s["height"][0] * s["input_scale"][0])
            heads = s["heads"][0].double().numpy()
            yield f"factory {kind}", shape, up, heads, np.ones(52, bool), height


def real_cases(folder: str):
    """The same for the real characters' cases (glTF/VRM: +Y up)."""
    from splatrig.evaluation.harness import character_cases, find_characters
    from splatrig.model.inputs import shape_from_gaussians, shape_from_mesh

    for path in find_characters(folder):
        for case in character_cases(path, 2, 1, splats=True)[0]:
            shape = (
                shape_from_gaussians(case.gaussians)
                if case.gaussians is not None
                else shape_from_mesh(case.points, case.faces)
            )
            yield "real", shape, np.array([0.0, 1.0, 0.0]), case.heads, case.present, case.height


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--asset", default="runs/factory_asset.safetensors")
    ap.add_argument("--weights", default=None, help="network weights (default: the shipped ones)")
    ap.add_argument(
        "--search-weights", default=None, help="the search network's weights (default: the shipped ones)"
    )
    ap.add_argument("--meshes", type=int, default=40)
    ap.add_argument("--splats", type=int, default=20)
    ap.add_argument("--characters", default=str(ROOT.parent.parent / "shared" / "data" / "characters"))
    ap.add_argument("--no-real", action="store_true")
    ap.add_argument("--seed", type=int, default=0, help="the rig's point-sampling seed")
    ap.add_argument("--tolerance", type=float, default=0.10, help="share of height")
    args = ap.parse_args()

    rigger = Rigger(args.weights, search_weights=args.search_weights)
    cases = list(factory_cases(args.asset, args.meshes, args.splats))
    if not args.no_real:
        cases += list(real_cases(args.characters))
    start = time.perf_counter()
    groups, scored = [], []  # per decision: its group, and (candidates, errors of the top ones)
    for group, shape, up, heads, present, height in cases:
        for hint in (None, up):
            cands = rigger.candidates(shape, seed=args.seed, up=hint)
            groups.append(f"{group}, {'true up' if hint is not None else 'no hint'}")
            scored.append((cands, candidate_errors(cands, heads, present, height)))
    names = sorted(set(groups), key=groups.index)
    took = time.perf_counter() - start
    print(f"{len(groups)} decisions scored (sampling seed {args.seed}) in {took:.0f} s")
    reachable = [bool((e < args.tolerance).any()) for _, e in scored]
    oracle = [sum(r for g, r in zip(groups, reachable, strict=True) if g == n) for n in names]
    head = "| mirror | consistency | coarse | "
    print(head + " | ".join(f"{n} (of {groups.count(n)})" for n in names) + " | all |")
    print("|---|---|---|" + "---|" * (len(names) + 1))
    print("| a right one among the top | | | " + " | ".join(map(str, oracle)) + f" | {sum(oracle)} |")
    shipped = (infer.MIRROR_WEIGHT, infer.CONSISTENCY_WEIGHT, infer.COARSE_WEIGHT)
    for weights in itertools.product(MIRROR_GRID, CONSISTENCY_GRID, COARSE_GRID):
        right = [float(e[int(c.score(*weights).argmin())]) < args.tolerance for c, e in scored]
        counts = [sum(r for g, r in zip(groups, right, strict=True) if g == n) for n in names]
        mark = " (shipped)" if weights == shipped else ""
        cells = [*(f"{w:.2f}" for w in weights[:-1]), f"{weights[-1]:.2f}{mark}", *map(str, counts)]
        print("| " + " | ".join(cells) + f" | {sum(counts)} |")


if __name__ == "__main__":
    main()
