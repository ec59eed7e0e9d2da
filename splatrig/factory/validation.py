"""Frozen validation sets: fixed seeds and variety settings, regenerated deterministically.

``validation_set(name, n)`` returns the same tensors for the same asset, ``n`` and
device every time (CPU by default: bitwise reproducible). Names: ``bare`` (no garments,
no stylisation, no accessories), ``clothed`` (garments always), ``stylised`` (stylised
proportions and accessories), ``posed`` (motion-capture and random poses only), and
``splats`` (default variety turned into capture-like splats by :func:`splatify`).
"""

from __future__ import annotations

import os

import torch

from ..errors import SplatrigError
from .export import DEFAULT_ASSET
from .generator import TorchGenerator
from .splats import splatify

_BARE = {
    "slot_share": {},
    "stick_share": 0.0,
    "tail_share": 0.0,
    "stylised_share": 0.0,
}
#: name -> (seed, variety overrides).
SETS: dict[str, tuple[int, dict]] = {
    "bare": (1001, _BARE),
    "clothed": (
        1002,
        {
            "slot_share": {"clothes": 1.0, "shoes": 0.8, "hair": 0.8, "hat": 0.3, "socks": 0.1},
            "stylised_share": 0.0,
        },
    ),
    "stylised": (1003, {"stylised_share": 1.0, "stick_share": 0.3, "tail_share": 0.3}),
    "posed": (1004, {"pose_share": {"random": 0.5, "bank": 0.5}}),
    "splats": (1005, {}),
}
NUM_POINTS = 8192


def validation_set(
    name: str,
    n: int,
    *,
    asset: str | os.PathLike = DEFAULT_ASSET,
    device: torch.device | str = "cpu",
    num_points: int = NUM_POINTS,
    chunk: int = 16,
) -> dict[str, torch.Tensor]:
    """The frozen validation set ``name`` with ``n`` characters (dict of batched tensors).

    Generated in chunks of ``chunk`` characters, chunk ``k`` seeded ``seed + k``, so the
    first characters of a larger set are those of a smaller one.
    """
    if name not in SETS:
        raise SplatrigError(f"unknown validation set {name!r}; choose from {sorted(SETS)}")
    seed, variety = SETS[name]
    gen = TorchGenerator(asset, device)
    parts = []
    with torch.no_grad():
        for k, start in enumerate(range(0, n, chunk)):
            b = min(chunk, n - start)
            if name == "splats":
                s = gen.sample(b, 2 * num_points, seed=seed + k, **variety)
                parts.append(splatify(s, num_points, seed=seed + k))
            else:
                parts.append(gen.sample(b, num_points, seed=seed + k, **variety))
    return {key: torch.cat([p[key] for p in parts]) for key in parts[0]}
