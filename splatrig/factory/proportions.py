"""Stylised proportions: per-bone axis scales of the rest, applied to geometry and bones.

Bone b maps a rest point x to ``h'_b + s_b ⊙ (x - h_b)``, with the new heads propagated
down the tree, ``h'_b = h'_p + s_p ⊙ (h_b - h_p)`` (the offset to a child is scaled by
the parent's scale), and vertices blend these affine maps with their skin weights. The
rest frames are axis-aligned, so an axis scale is a length (legs: y, arms: x) or a
thickness; the bones stay axis-aligned and every label remains exact.
"""

from __future__ import annotations

import torch

from ..skeleton import BONE_INDEX, NUM_BONES, PARENTS, ancestors

#: (bone names without side, axes (3 = uniform), low, high) of each stylised group;
#: ``None`` as low means the caller's minimum leg scale, as high its maximum head scale.
STYLE_GROUPS: tuple[tuple[tuple[str, ...], tuple[int, ...] | int, float | None, float | None], ...] = (
    (("Head",), 3, 1.0, None),
    (("Neck",), (1,), 0.8, 2.2),
    (("UpLeg", "Leg"), (1,), None, 1.35),
    (("UpLeg", "Leg"), (0, 2), 0.8, 1.3),
    (("Arm", "ForeArm"), (0,), 0.7, 1.4),
    (("Arm", "ForeArm"), (1, 2), 0.8, 1.3),
    (("Hips", "Spine", "Spine1", "Spine2"), (0, 2), 0.75, 1.45),
    (("Spine", "Spine1", "Spine2"), (1,), 0.8, 1.25),
    (("Hand",), 3, 0.8, 1.6),
    (("Foot",), 3, 0.8, 1.4),
)
_PARENTS = PARENTS.tolist()


def bones_named(suffixes: tuple[str, ...], side: str) -> list[int]:
    """Bones ``<side><suffix>`` (or ``<suffix>`` for centre bones); hands and feet with their subtrees."""
    out = []
    for s in suffixes:
        b = BONE_INDEX[s] if s in BONE_INDEX else BONE_INDEX[side + s]
        out.append(b)
        if s in ("Hand", "Foot"):
            out += [i for i in range(NUM_BONES) if b in ancestors(i)]
    return sorted(set(out))


def sample_style_scales(
    batch: int,
    generator: torch.Generator,
    device: torch.device,
    share: float,
    asymmetric_share: float,
    max_head_scale: float,
    min_leg_scale: float,
) -> torch.Tensor:
    """(B, 52, 3) per-bone axis scales: ones, except for a ``share`` of stylised characters.

    A stylised character turns on each group of :data:`STYLE_GROUPS` with probability 1/2,
    with one uniform value per group; ``asymmetric_share`` of them draw the right side apart.
    """
    scale = torch.ones(batch, NUM_BONES, 3, device=device)
    styled = torch.rand(batch, generator=generator, device=device) < share
    asym = torch.rand(batch, generator=generator, device=device) < asymmetric_share
    for suffixes, axes, lo, hi in STYLE_GROUPS:
        lo = min_leg_scale if lo is None else lo
        hi = max_head_scale if hi is None else hi
        on = styled & (torch.rand(batch, generator=generator, device=device) < 0.5)
        u = torch.rand(batch, generator=generator, device=device)
        u_right = torch.where(asym, torch.rand(batch, generator=generator, device=device), u)
        cols = [0, 1, 2] if axes == 3 else list(axes)
        for side, uu in (("Left", u), ("Right", u_right)):
            value = torch.where(on, lo + (hi - lo) * uu, torch.ones_like(uu))
            for bone in bones_named(suffixes, side):
                scale[:, bone, cols] = value[:, None]
    return scale


def stylise(
    points: torch.Tensor,
    weight_index: torch.Tensor,
    weight_value: torch.Tensor,
    heads: torch.Tensor,
    tails: torch.Tensor,
    scale: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Apply per-bone scales to rest geometry and bones (see the module docstring).

    Args:
        points: (B, V, 3) rest vertices.
        weight_index / weight_value: (B, V, K) sparse skin weights.
        heads / tails: (B, 52, 3) rest bones.
        scale: (B, 52, 3) axis scales.

    Returns:
        Scaled vertices, heads and tails.
    """
    new = [heads[:, 0]]
    for i in range(1, NUM_BONES):
        p = _PARENTS[i]
        new.append(new[p] + scale[:, p] * (heads[:, i] - heads[:, p]))
    h2 = torch.stack(new, 1)
    offset = h2 - scale * heads  # (B, 52, 3)
    b, n, k = weight_index.shape
    flat = weight_index.reshape(b, n * k, 1).expand(-1, -1, 3)
    w = weight_value[..., None]
    s = (torch.gather(scale, 1, flat).reshape(b, n, k, 3) * w).sum(2)
    o = (torch.gather(offset, 1, flat).reshape(b, n, k, 3) * w).sum(2)
    return s * points + o, h2, h2 + scale * (tails - heads)
