"""What the facing rules buy on the real characters: each case rigged with the glTF up (+Y)
three ways: the facing searched (``forward="any"``); the default (``"auto"``: a mesh case's
file declares a front, which breaks the search's front/back tie; splat cases have none); and
told the axis the character faces, as a user would say it (``+z``, ``-x``: the axis across
+Y nearest its true facing, from the ground-truth hips).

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
#: The three settings of ``forward``, by column label ("told" stands for the told axis).
SETTINGS = ("any", "auto", "told")


def facing_error(pred_heads: np.ndarray, truth: np.ndarray) -> float:
    """Degrees between the predicted skeleton's facing and the true one."""
    return float(np.degrees(np.arccos(np.clip(facing(pred_heads, UP) @ truth, -1.0, 1.0))))


def cells(row) -> str:
    """Table cells of one row of (facing err °, CD-J2J %, bone err %, weight err) per setting."""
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

    heads = [
        f"{k} ({name})" for name in SETTINGS for k in ("facing err °", "CD-J2J %", "bone err %", "weight err")
    ]
    lines = ["| case | told | " + " | ".join(heads) + " |", "|---|---|" + "---|" * len(heads)]
    rows = []
    start = time.perf_counter()
    for path in find_characters(args.characters):
        cases, _ = character_cases(path, args.animations, 1, splats=True)
        for case in cases:
            truth = facing(case.heads, UP)
            told = max(ACROSS, key=lambda k: float(np.dot(ACROSS[k], truth)))
            row = []
            for forward in (told if name == "told" else name for name in SETTINGS):
                pred = ours(case, args.weights, up="+y", forward=forward)
                s = score(case, pred)
                row += [facing_error(pred.heads, truth)] + [s[k] for k in KEYS]
            rows.append(row)
            lines.append(f"| {case.name} | {told} | {cells(row)} |")
            print(lines[-1], flush=True)
    a = np.array(rows)
    right = (a[:, ::4] < 45).sum(0)
    lines.append(f"| **mean** ({len(a)} cases) | | {cells(a.mean(0))} |")
    summary = (
        "Facing within 45° of the truth, of "
        f"{len(a)} cases: {right[0]} searched, {right[1]} by default (the file's front breaking "
        f"front/back ties), {right[2]} told the facing axis ({time.perf_counter() - start:.0f} s)."
    )
    weights = f" --weights {args.weights}" if args.weights else ""
    text = "\n".join(
        [
            "# Facing on the real characters",
            "",
            f"Produced by `python benchmarks/facing_hint.py{weights}`. "
            "Every case is rigged with up +y: 'any' searches the facing, 'auto' (the default) lets "
            "a mesh file's declared front (glTF +Z, VRM 0.x -Z) turn a facing found 135° or more "
            "from it, 'told' gives the forward hint. Distances in percent of height; weight error ½ L1.",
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
