"""Run every method on every case of every character and tabulate the scores (markdown).

Methods: ``ours`` (:func:`splatrig.rig`, n/a while it cannot run), the weight
baselines given the ground-truth skeleton (nearest bone, libigl harmonic k = 2,
Blender automatic weights; mesh inputs only for the last two), and ``truth`` — the
ground-truth rig itself scored as a prediction, which shows the floor the per-bone
rigid pose-to-rest model leaves on characters with twist or helper joints.
"""

from __future__ import annotations

import functools
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import SplatrigError
from . import METHODS
from .baselines import (
    BaselineUnavailable,
    blender_weights,
    harmonic_weights,
    heat_weights,
    nearest_bone_weights,
)
from .cases import Case, animation_frames, bind_case, character_truth, posed_case, splat_case
from .gltf_skin import load_skinned
from .scoring import Prediction, score

CHARACTER_SUFFIXES = (".glb", ".gltf", ".vrm")
#: Case kinds in table order (see :mod:`.cases`).
KINDS = ("bind", "posed", "splats", "posed_splats")
NEEDS_MESH = "needs a mesh"
#: Columns of the tables: (score key, header, format).
COLUMNS = (
    ("cd_j2j", "CD-J2J %", "{:.2f}"),
    ("cd_j2b", "CD-J2B %", "{:.2f}"),
    ("cd_b2b", "CD-B2B %", "{:.2f}"),
    ("iou", "IoU %", "{:.1f}"),
    ("precision", "Prec %", "{:.1f}"),
    ("recall", "Rec %", "{:.1f}"),
    ("bone_error", "bone err %", "{:.2f}"),
    ("weight_error", "weight err", "{:.3f}"),
    ("dominant", "dominant %", "{:.1f}"),
    ("deform_mean", "deform %", "{:.2f}"),
    ("deform_p95", "deform p95 %", "{:.2f}"),
    ("pose_to_rest", "pose→rest %", "{:.2f}"),
    ("seconds", "method s", "{:.1f}"),
)


@dataclass
class Result:
    """Scores of one method on one case (``scores`` empty and ``note`` set when n/a)."""

    character: str
    case: str
    kind: str
    method: str
    scores: dict[str, float] = field(default_factory=dict)
    note: str = ""


def ours(
    case: Case, weights: str | Path | None = None, up: str | None = None, forward: str | None = "auto"
) -> Prediction:
    """Our rig of the case's input through :func:`splatrig.rig` (network ``weights``, default the
    shipped ones; ``up`` and ``forward`` hints, default none and :func:`splatrig.rig`'s
    ``"auto"``: a mesh case carries its file's front); raises BaselineUnavailable when it
    cannot run."""
    try:
        from splatrig import rig as rig_fn
    except ImportError as e:
        raise BaselineUnavailable(f"splatrig.rig is not importable yet ({e})") from None
    from splatrig import Mesh

    if case.gaussians is not None:
        target = case.gaussians
    else:
        import trimesh

        normals = trimesh.Trimesh(case.points, case.faces, process=False).vertex_normals
        target = Mesh(
            case.points.astype(np.float32), case.faces, normals.astype(np.float32), front=case.front
        )
    try:
        # Every case is a humanoid by construction: score the rig, never the refusal.
        rigged, _ = rig_fn(target, rest=False, weights=weights, check_humanoid=False, up=up, forward=forward)
    except (SplatrigError, FileNotFoundError, RuntimeError) as e:
        raise BaselineUnavailable(f"splatrig.rig failed ({e})") from None
    return Prediction.from_rig(rigged)


def _weights_method(fn: Callable[[Case], np.ndarray], mesh_only: bool) -> Callable[[Case], Prediction]:
    def run(case: Case) -> Prediction:
        if mesh_only and case.faces is None:
            raise BaselineUnavailable(NEEDS_MESH)
        return Prediction.with_true_skeleton(case, fn(case))

    return run


RUNNERS: dict[str, Callable[[Case], Prediction]] = {
    "ours": ours,
    "nearest": _weights_method(lambda c: nearest_bone_weights(c.points, c.heads, c.tails, c.present), False),
    "harmonic": _weights_method(
        lambda c: harmonic_weights(c.points, c.faces, c.heads, c.tails, c.present, c.height), True
    ),
    "blender": _weights_method(
        lambda c: blender_weights(c.points, c.faces, c.heads, c.tails, c.present, c.height), True
    ),
    "heat": _weights_method(
        lambda c: heat_weights(c.points, c.faces, c.heads, c.tails, c.present, c.height), True
    ),
    "truth": lambda c: Prediction.with_true_skeleton(c, c.weights, skeleton_given=False),
}


def find_characters(folder: str | Path) -> list[Path]:
    """Character files (.glb, .gltf, .vrm) in ``folder``, sorted; raises if there are none."""
    folder = Path(folder)
    if not folder.is_dir():
        raise SplatrigError("not a folder of characters", folder)
    found = sorted(p for p in folder.iterdir() if p.suffix.lower() in CHARACTER_SUFFIXES)
    if not found:
        raise SplatrigError("no .glb/.gltf/.vrm characters here", folder)
    return found


def character_cases(path: Path, animations: int, frames: int, splats: bool) -> tuple[list[Case], list[str]]:
    """All cases of one character, and notes on the ones that could not be built."""
    truth = character_truth(load_skinned(path))
    cases = [bind_case(truth)]
    cases += [posed_case(truth, a, t) for a, t in animation_frames(truth.character, animations, frames)]
    notes = []
    if splats:
        frames_of = [(None, 0.0)] + animation_frames(truth.character, animations, frames)
        made = [splat_case(truth, a, t) for a, t in frames_of]
        if any(s is None for s in made):
            notes.append(
                f"{truth.name}: splats cases skipped "
                "(splatrig.factory.splats splatify/mesh_to_splats unavailable or failed)"
            )
        cases += [s for s in made if s is not None]
    return cases, notes


def evaluate(
    characters: list[Path],
    methods: tuple[str, ...] = METHODS,
    animations: int = 2,
    frames: int = 1,
    splats: bool = True,
    log: Callable[[str], None] = print,
    weights: str | Path | None = None,
    up: str | None = None,
) -> tuple[list[Result], list[str]]:
    """Score ``methods`` on every case of ``characters``; returns results and notes.

    ``weights`` are the network weights ``ours`` uses (default: the shipped ones); ``up``
    is the up hint it is given (default: none, any orientation; the characters' files
    are glTF/VRM, +Y up).
    """
    runners = dict(RUNNERS)
    runners["ours"] = functools.partial(ours, weights=weights, up=up)
    results: list[Result] = []
    notes: list[str] = []
    for path in characters:
        try:
            cases, extra = character_cases(path, animations, frames, splats)
        except SplatrigError as e:
            notes.append(f"{path.name}: skipped ({e.problem})")
            log(f"{path.name}: skipped ({e.problem})")
            continue
        notes += extra
        for case in cases:
            for method in methods:
                start = time.perf_counter()
                res = Result(path.stem, case.name, case.kind, method)
                try:
                    pred = runners[method](case)
                    seconds = time.perf_counter() - start
                    res.scores = score(case, pred) | {"seconds": seconds}
                except BaselineUnavailable as e:
                    res.note = str(e)
                results.append(res)
                log(
                    f"{case.name:48s} {method:9s} "
                    + (_short(res.scores) if res.scores else f"n/a: {res.note}")
                )
    return results, notes


def _short(scores: dict[str, float]) -> str:
    keys = ("cd_j2j", "weight_error", "deform_mean", "pose_to_rest")
    return " ".join(f"{k}={scores[k]:.3f}" for k in keys if k in scores)


def _mean(rows: list[Result]) -> dict[str, float]:
    keys = {k for r in rows for k in r.scores}
    return {k: float(np.mean([r.scores[k] for r in rows if k in r.scores])) for k in keys}


def _table(groups: list[tuple[str, str, list[Result]]]) -> list[str]:
    head = "| case | method | " + " | ".join(h for _, h, _ in COLUMNS) + " |"
    lines = [head, "|" + "---|" * (len(COLUMNS) + 2)]
    for kind, method, rows in groups:
        scored = [r for r in rows if r.scores]
        if not scored:
            reason = rows[0].note if rows else ""
            lines.append(
                f"| {kind} | {method} | " + " | ".join("n/a" for _ in COLUMNS) + f" |  <!-- {reason} -->"
            )
            continue
        m = _mean(scored)
        cells = [fmt.format(m[k]) if k in m else "–" for k, _, fmt in COLUMNS]
        lines.append(f"| {kind} | {method} | " + " | ".join(cells) + " |")
    return lines


def _grouped(results: list[Result], methods: tuple[str, ...]) -> list[tuple[str, str, list[Result]]]:
    """(kind, method, results) in KINDS order; methods that cannot take a kind's input are left out."""
    kinds = [k for k in KINDS if any(r.kind == k for r in results)]
    groups = [(k, m, [r for r in results if r.kind == k and r.method == m]) for k in kinds for m in methods]
    return [g for g in groups if not g[2] or any(r.note != NEEDS_MESH for r in g[2])]


def markdown_report(results: list[Result], notes: list[str], methods: tuple[str, ...], header: str) -> str:
    """The whole report: overall table, then one table per character, then the notes."""
    out = [header, "", "## Overall (mean over characters and cases)", ""]
    out += _table(_grouped(results, methods))
    for character in dict.fromkeys(r.character for r in results):
        mine = [r for r in results if r.character == character]
        cases = sorted({r.case for r in mine if r.kind == "posed"})
        out += ["", f"## {character}", ""]
        if cases:
            out += [f"Posed frames: {', '.join(c.split(':', 1)[1] for c in cases)}.", ""]
        out += _table(_grouped(mine, methods))
    unavailable = sorted({f"{r.method}: {r.note}" for r in results if r.note and r.note != NEEDS_MESH})
    if notes or unavailable:
        out += ["", "## Notes", ""] + [f"- {n}" for n in notes + unavailable]
    return "\n".join(out) + "\n"
