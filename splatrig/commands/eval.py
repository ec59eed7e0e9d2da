"""``splatrig eval``: score rigs on real rigged characters against their own skins (markdown)."""

from __future__ import annotations

import argparse
from pathlib import Path

HELP = "evaluate rigging (ours and baselines) on real rigged glTF/VRM characters; writes a markdown table"

#: The team's validation characters, beside the repository (never copied into it).
DEFAULT_CHARACTERS = Path(__file__).resolve().parents[3] / "shared" / "data" / "characters"
DEFAULT_OUT = Path("benchmarks") / "results" / "eval_real.md"


def add_arguments(p: argparse.ArgumentParser) -> None:
    from ..evaluation import METHODS

    p.add_argument("--characters", default=str(DEFAULT_CHARACTERS), metavar="DIR", help="folder of .glb/.vrm")
    p.add_argument(
        "--out", default=str(DEFAULT_OUT), metavar="FILE.md", help=f"report (default {DEFAULT_OUT})"
    )
    p.add_argument(
        "--methods", default=",".join(METHODS), help=f"comma-separated subset of {','.join(METHODS)}"
    )
    p.add_argument("--animations", type=int, default=2, help="animations per character to pose it by")
    p.add_argument("--frames", type=int, default=1, help="frames per animation")
    p.add_argument("--no-splats", action="store_true", help="skip the splat cases")
    p.add_argument("--weights", metavar="FILE", help="network weights for 'ours' (default: the shipped ones)")
    p.add_argument(
        "--up", metavar="AXIS", help="up hint for 'ours' (+y: glTF/VRM files are Y-up); default: none"
    )
    p.add_argument("--json", metavar="FILE.json", help="also write every case's raw scores as JSON")
    p.add_argument("--quiet", action="store_true", help="no per-case log lines")


def run(args: argparse.Namespace) -> int:
    import datetime

    from ..atomic import atomic_path
    from ..errors import SplatrigError
    from ..evaluation import METHODS
    from ..evaluation.harness import evaluate, find_characters, markdown_report

    methods = tuple(m.strip() for m in args.methods.split(",") if m.strip())
    unknown = sorted(set(methods) - set(METHODS))
    if unknown:
        raise SplatrigError(f"unknown methods {unknown} (choose from {', '.join(METHODS)})")
    characters = find_characters(args.characters)
    results, notes = evaluate(
        characters,
        methods,
        animations=args.animations,
        frames=args.frames,
        splats=not args.no_splats,
        log=(lambda s: None) if args.quiet else print,
        weights=args.weights,
        up=args.up,
    )
    stamp = datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")
    header = (
        "# Rigging on real characters\n\n"
        f"Produced by `splatrig eval` on {stamp}: {len(characters)} characters, "
        f"{args.animations} animation(s) × {args.frames} frame(s) each for the posed cases; "
        f"ours = `splatrig.rig` with {args.weights or 'the shipped weights'}"
        f"{f', up hint {args.up}' if args.up else ' (no up hint: any orientation)'}.\n"
        "Distances in percent of the character's bind-pose height (extent along +Y); weight error is "
        "½ L1 (0..1); IoU/precision/recall use the RigNet tolerance (local shape diameter). "
        "Baselines are given the ground-truth skeleton and pose-to-rest, so only weight, deformation "
        "and pose-to-rest columns apply to them. `truth` is the ground-truth rig scored as a prediction."
    )
    report = markdown_report(results, notes, methods, header)
    out = Path(args.out)
    with atomic_path(out) as tmp:
        tmp.write_text(report)
    print(report)
    print(f"wrote {out}")
    if args.json:
        import dataclasses
        import json

        with atomic_path(args.json) as tmp:
            tmp.write_text(json.dumps([dataclasses.asdict(r) for r in results], indent=1))
        print(f"wrote {args.json}")
    return 0
