"""End-to-end validation of the rigging pipeline on held-out synthetic characters.

Each character comes from the factory with a fixed seed that training never uses, in a
random orientation, scale and offset; the full pipeline (:class:`~.infer.Rigger`: coarse
frame, hand resampling, fine stage, weights, post-processing) rigs it, and the result
is compared with the ground truth in the input's frame::

    python -m splatrig.model.evaluate --asset runs/factory_asset.safetensors --n 64 --device cuda

Metrics per character (the issue's targets): per-bone joint error (mean head/tail
distance, % of height), weight error (mean ½ L1), pose-to-rest vertex error (predicted
rest vs true rest, same canonical convention, % of height, no alignment), and the
canonical-frame angle error (degrees). ``--splat-normals`` gives the pipeline
sign-scrambled normals, as a splat's shortest axis would be; ``--splats`` turns each
character into capture-like splats first (:func:`~splatrig.factory.splats.splatify`:
uneven density, interior splats, floaters) and rigs them as a splat file would be rigged
(opacity filter, normals from the shortest axis); ``--no-search`` trusts the coarse frame.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import time

import numpy as np
import torch

from ..factory.splats import sample_splats
from ..skeleton import facing
from .infer import Rigger, ShapeInput

HELD_OUT_SEED = 2 * 10**9
METRICS = ("joint_pct", "weight_err", "pose_to_rest_pct", "frame_deg", "seconds")


def score(pred, sample: dict[str, torch.Tensor]) -> dict[str, float]:
    """Metrics of one prediction (:class:`~.infer.Prediction`) against a factory sample (B = 1).

    A splat set's floaters are rigged but not scored: their labels are a random surface
    splat's (:func:`~splatrig.factory.splats.splatify`), no truth to score against, and the
    real characters' splat cases have none (on 16 held-out sets in their true frame they
    raised the mean weight error from 0.073 to 0.088: model card, session 36)."""
    s = {k: v[0].double().cpu().numpy() for k, v in sample.items() if v.is_floating_point()}
    character = ~sample["floater"][0].cpu().numpy() if "floater" in sample else slice(None)
    unit = s["input_scale"]
    height = s["height"] * unit
    rig = pred.rig
    joint = 0.5 * (
        np.linalg.norm(rig.heads - s["heads"], axis=-1) + np.linalg.norm(rig.tails - s["tails"], axis=-1)
    )
    weight = 0.5 * np.abs(rig.dense_weights() - s["weights"])[character].sum(-1).mean()
    rest = (
        np.linalg.norm(pred.rest_queries / unit - s["rest_points"], axis=-1)[character].mean() / s["height"]
    )
    r_pred = rig.canonical_from_input[:3, :3].astype(np.float64)
    r_true = s["canonical_from_input"][:3, :3] * unit
    cos = np.clip((np.trace(r_pred.T @ r_true) - 1) / 2, -1.0, 1.0)
    return {
        "joint_pct": float(100 * joint.mean() / height),
        "weight_err": float(weight),
        "pose_to_rest_pct": float(100 * rest),
        "frame_deg": float(np.degrees(np.arccos(cos))),
    }


def _splat_shape(s: dict[str, torch.Tensor]) -> ShapeInput:
    """The shape a splat file of this (splatified, B = 1) sample would give the pipeline."""
    from ..gaussians import Gaussians
    from .inputs import shape_from_gaussians

    g = Gaussians.from_arrays(
        s["points"][0].cpu().numpy(),
        rotations=s["rotations"][0].cpu().numpy(),
        log_scales=s["log_scales"][0].cpu().numpy(),
        opacity_logits=s["opacity_logits"][0].cpu().numpy(),
    )
    return shape_from_gaussians(g)


def held_out_shape(
    generator, seed: int, num_points: int = 8192, splats: bool = False, **variety
) -> tuple[dict[str, torch.Tensor], ShapeInput, np.ndarray]:
    """One factory character (B = 1) of ``seed``: the sample, the shape the pipeline sees (a
    mesh's points and normals, or, with ``splats``, the capture-like splats as a splat file
    would give them) and its true up (3,), unit, in the input's frame."""
    if splats:
        s = sample_splats(generator, 1, num_points, seed=seed, **variety)
        shape = _splat_shape(s)
    else:
        s = generator.sample(1, num_points, seed=seed, **variety)
        pts, nrm = s["points"][0].cpu().numpy(), s["normals"][0].cpu().numpy()
        shape = ShapeInput(pts, nrm, pts, nrm)
    # Row 1 of the input -> canonical similarity: the input direction that becomes +Y.
    up_row = s["canonical_from_input"][0, 1, :3].double().cpu().numpy()
    return s, shape, up_row / np.linalg.norm(up_row)


def evaluate(
    rigger: Rigger,
    generator,
    n: int,
    num_points: int = 8192,
    splat_normals: bool = False,
    splats: bool = False,
    search: bool = True,
    seed: int = HELD_OUT_SEED,
    true_up: bool = False,
    true_forward: bool = False,
    **variety,
) -> list[dict[str, float]]:
    """Score ``n`` held-out characters; one row of metrics and subset labels each.

    ``true_up`` gives the rigger each character's true up direction as its up hint (what
    a user who knows the file's up axis passes); ``true_forward`` the way its hips face
    as well (:func:`~splatrig.skeleton.facing`: what a user looking at it would say; a
    posed character may face away from its canonical frame's +Z)."""
    rows = []
    for i in range(n):
        s, shape, true_up_dir = held_out_shape(generator, seed + i, num_points, splats, **variety)
        if splat_normals and not splats:
            nrm = shape.normals
            nrm = nrm * np.random.default_rng(i).choice([-1.0, 1.0], size=(len(nrm), 1)).astype(np.float32)
            shape = dataclasses.replace(shape, normals=nrm, query_normals=nrm, oriented=False)
        if rigger.device.type == "cuda":
            torch.cuda.synchronize()
        t0 = time.perf_counter()
        up = true_up_dir if true_up or true_forward else None
        forward = facing(s["heads"][0].double().cpu().numpy(), up) if true_forward else None
        pred = rigger.rig_points(shape, search=search, up=up, forward=forward)
        seconds = time.perf_counter() - t0
        row = {**score(pred, s), "seconds": seconds}
        row["pose"] = ("t", "a", "random", "bank")[int(s["pose_kind"][0])]
        row["clothed"] = int(s["items"][0, 0] > 0)
        row["stylised"] = int(s["stylised"][0])
        rows.append(row)
    return rows


def stage_metrics(
    rigger: Rigger, generator, n: int, num_points: int = 8192, seed: int = HELD_OUT_SEED
) -> dict:
    """The fine stage alone, fed the *true* working frame and a true-hand sample (the
    training curve's metrics, on held-out characters), plus the coarse frame error."""
    from .targets import make_targets
    from .train import evaluate as evaluate_batch

    cfg = rigger.model.cfg
    rows = []
    for i in range(0, n, 8):
        s = generator.sample(min(8, n - i), num_points, seed=seed + i)
        t = make_targets(s, cfg.coarse.num_points, cfg.fine.num_points)
        with rigger.amp():
            rows.append(evaluate_batch(rigger.model, t))
    return {k: float(torch.cat([r[k] for r in rows]).float().mean()) for k in rows[0]}


def summarise(rows: list[dict]) -> dict[str, dict[str, float]]:
    """Mean metrics over all rows and over the subsets (posed, rest-pose, clothed, stylised)."""
    groups = {
        "all": rows,
        "t_or_a_pose": [r for r in rows if r["pose"] in ("t", "a")],
        "posed": [r for r in rows if r["pose"] in ("random", "bank")],
        "clothed": [r for r in rows if r["clothed"]],
        "bare": [r for r in rows if not r["clothed"]],
        "stylised": [r for r in rows if r["stylised"]],
    }
    return {
        name: {"n": len(g), **{m: float(np.mean([r[m] for r in g])) for m in METRICS}}
        for name, g in groups.items()
        if g
    }


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--asset", required=True)
    p.add_argument(
        "--weights", nargs="*", default=None, help="weights file or fp32 shards (default: shipped)"
    )
    p.add_argument("--n", type=int, default=64)
    p.add_argument("--device", default="cpu")
    p.add_argument("--splat-normals", action="store_true")
    p.add_argument("--splats", action="store_true", help="rig capture-like splats of each character")
    p.add_argument("--no-search", action="store_true", help="trust the coarse frame (no 24-turn check)")
    p.add_argument("--true-up", action="store_true", help="give each character's true up as the up hint")
    p.add_argument("--true-forward", action="store_true", help="give its true facing too (with the true up)")
    p.add_argument("--csv", default=None, help="write the per-character rows here")
    p.add_argument("--stages", action="store_true", help="also score the fine stage in the true frame")
    args = p.parse_args(argv)
    from ..factory.generator import TorchGenerator

    rigger = Rigger(args.weights or None, device=args.device)
    gen = TorchGenerator(args.asset, args.device)
    warm = np.random.default_rng(0).normal(size=(2048, 3)).astype(np.float32)
    rigger.rig_points(ShapeInput(warm, None, warm, None))  # first-call set-up out of the timings
    rows = evaluate(
        rigger,
        gen,
        args.n,
        splat_normals=args.splat_normals,
        splats=args.splats,
        search=not args.no_search,
        true_up=args.true_up,
        true_forward=args.true_forward,
    )
    if args.csv:
        with open(args.csv, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=list(rows[0]))
            w.writeheader()
            w.writerows(rows)
    for name, m in summarise(rows).items():
        print(f"{name:12s} " + " ".join(f"{k}={v:.4g}" for k, v in m.items()), flush=True)
    if args.stages:
        m = stage_metrics(rigger, gen, args.n)
        print("fine stage in the true frame: " + " ".join(f"{k}={v:.4g}" for k, v in m.items()), flush=True)


if __name__ == "__main__":
    main()
