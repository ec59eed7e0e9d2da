"""What a forward hint buys on the real characters: each case rigged with the glTF up (+Y),
then again told the axis the character faces, as a user would say it (``+z``, ``-x``: the
axis across +Y nearest its true facing, from the ground-truth hips).

Prints one row per case and the means, and saves them to
``benchmarks/results/facing_hint.md``. ``--characters DIR`` (default
``../shared/data/characters``), ``--animations N`` posed frames per character (default 2),
``--weights FILE`` network weights (default: the shipped ones).
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from splatrig.conventions import UP, axis_vector
from splatrig.evaluation.harness import character_cases, find_characters, ours
from splatrig.evaluation.scoring import score
from splatrig.skeleton import facing

ROOT = Path(__file__).resolve().parent
#: Axes a user may name as the facing of a Y-up character.
ACROSS = {name: axis_vector(name) for name in ("+x", "-x", "+z", "-z")}
KEYS = ("cd_j2j", "bone_error", "weight_error")


def facing_error(pred_heads: np.ndarray, truth: np.ndarray) -> float:
    """Degrees between the predicted skeleton's facing and the true one."""
    return float(np.degrees(np.arccos(np.clip(facing(pred_heads, UP) @ truth, -1.0, 1.0))))


def cells(row) -> str:
    """Table cells of one row of (facing err °, CD-J2J %, bone err %, weight err) x 2."""
    return " | ".join(
        f"{v:.0f}" if i % 4 == 0 else f"{v:.3f}" if i % 4 == 3 else f"{v:.2f}" for i, v in enumerate(row)
    )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--characters", default=str(ROOT.parent.parent / "shared" / "data" / "characters"))
    ap.add_argument("--animations", type=int, default=2)
    ap.add_argument("--out", default=str(ROOT / "results" / "facing_hint.md"))
    ap.add_argument("--weights", default=None, help="network weights (default: the shipped ones)")
    args = ap.parse_args()

    lines = [
        "| case | told | facing err ° | CD-J2J % | bone err % | weight err "
        "| facing err ° (told) | CD-J2J % (told) | bone err % (told) | weight err (told) |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    rows = []
    start = time.perf_counter()
    for path in find_characters(args.characters):
        cases, _ = character_cases(path, args.animations, 1, splats=True)
        for case in cases:
            truth = facing(case.heads, UP)
            told = max(ACROSS, key=lambda k: float(np.dot(ACROSS[k], truth)))
            row = []
            for forward in (None, told):
                pred = ours(case, args.weights, up="+y", forward=forward)
                s = score(case, pred)
                row += [facing_error(pred.heads, truth)] + [s[k] for k in KEYS]
            rows.append(row)
            lines.append(f"| {case.name} | {told} | {cells(row)} |")
            print(lines[-1], flush=True)
    a = np.array(rows)
    right = (a[:, [0, 4]] < 45).sum(0)
    lines.append(f"| **mean** ({len(a)} cases) | | {cells(a.mean(0))} |")
    summary = (
        f"Facing within 45° of the truth: {right[0]} of {len(a)} cases with the up hint alone, "
        f"{right[1]} told the facing axis too ({time.perf_counter() - start:.0f} s)."
    )
    weights = f" --weights {args.weights}" if args.weights else ""
    text = "\n".join(
        [
            "# Forward hint on the real characters",
            "",
            f"Produced by `python benchmarks/facing_hint.py{weights}`. "
            "Every case is rigged with up +y; 'told' adds the forward hint. Distances in percent of "
            "height; weight error ½ L1.",
            "",
            *lines,
            "",
            summary,
            "",
        ]
    )
    Path(args.out).write_text(text)
    print(summary)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
