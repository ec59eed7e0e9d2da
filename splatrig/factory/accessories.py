"""Accessories built in the rest pose: a stick held in a hand, a tail on the hips.

Both are tubes (:func:`tube`) bound rigidly (weight 1) to one bone. Every character gets
the same vertex count per accessory (fixed-size batches); an absent accessory collapses
to a point, so its faces have zero area and are never sampled.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

from ..skeleton import BONE_INDEX


def tube(segments: int, rings: int) -> tuple[torch.Tensor, torch.Tensor]:
    """Unit tube along +Z (z in 0..1, radius 1) with end caps, faces winding outwards.

    Returns (V, 3) vertices and (F, 3) int64 triangles.
    """
    a = torch.arange(segments) * (2 * math.pi / segments)
    ring = torch.stack([torch.cos(a), torch.sin(a)], -1)
    verts = torch.cat(
        [torch.cat([ring, torch.full((segments, 1), float(z))], -1) for z in torch.linspace(0, 1, rings)]
    )
    verts = torch.cat([verts, torch.tensor([[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]])])
    faces = []
    for r in range(rings - 1):
        for s in range(segments):
            i0, i1 = r * segments + s, r * segments + (s + 1) % segments
            faces += [[i0, i1, i1 + segments], [i0, i1 + segments, i0 + segments]]
    c0, c1 = len(verts) - 2, len(verts) - 1
    last = (rings - 1) * segments
    for s in range(segments):
        faces += [[c0, (s + 1) % segments, s], [c1, last + s, last + (s + 1) % segments]]
    return verts, torch.tensor(faces)


@dataclass
class Accessory:
    """One accessory for a batch: (B, P, 3) rest vertices, (F, 3) faces, (B,) bone, (B,) present."""

    part: str
    vertices: torch.Tensor
    faces: torch.Tensor
    bone: torch.Tensor
    present: torch.Tensor


class Accessories:
    """Tube templates on ``device`` and the per-batch placement of stick and tail."""

    def __init__(self, device: torch.device) -> None:
        self.stick = tuple(x.to(device) for x in tube(8, 2))
        self.tail = tuple(x.to(device) for x in tube(8, 6))

    def build(
        self,
        generator: torch.Generator,
        heads: torch.Tensor,
        tails: torch.Tensor,
        back: torch.Tensor,
        stick_share: float,
        tail_share: float,
    ) -> list[Accessory]:
        """Stick and tail for a batch, from the rest bones (B, 52, 3).

        Args:
            generator: random generator on the bones' device.
            heads / tails: (B, 52, 3) rest bones (T-pose, stylised).
            back: (B,) smallest z of each body (its back), where the tail starts.
            stick_share / tail_share: probability of each accessory.
        """
        b, dev = heads.shape[0], heads.device
        g = generator
        # Stick: along Z (front-back), just under the palm (palms face -Y in the T-pose).
        present = torch.rand(b, generator=g, device=dev) < stick_share
        right = torch.rand(b, generator=g, device=dev) < 0.5
        hand = torch.where(right, BONE_INDEX["RightHand"], BONE_INDEX["LeftHand"])
        ar = torch.arange(b, device=dev)
        centre = heads[ar, hand] + 0.55 * (tails[ar, hand] - heads[ar, hand])
        length = 0.4 + 0.9 * torch.rand(b, generator=g, device=dev)
        radius = (0.012 + 0.018 * torch.rand(b, generator=g, device=dev))[:, None]
        unit, faces = self.stick
        u = unit.expand(b, -1, -1)
        pts = torch.stack(
            [radius * u[..., 0], radius * u[..., 1] - 0.035, length[:, None] * (u[..., 2] - 0.5)], -1
        )
        pts = torch.where(present[:, None, None], pts + centre[:, None], centre[:, None].expand_as(pts))
        out = [Accessory("stick", pts, faces, hand, present)]
        # Tail: a tapered tube from the back of the pelvis, backwards and drooping down.
        present = torch.rand(b, generator=g, device=dev) < tail_share
        hips = heads[:, BONE_INDEX["Hips"]]
        start = torch.stack([hips[:, 0], hips[:, 1], back + 0.03], -1)
        length = 0.3 + 0.6 * torch.rand(b, generator=g, device=dev)
        r0 = 0.03 + 0.03 * torch.rand(b, generator=g, device=dev)
        droop = 0.2 + 0.8 * torch.rand(b, generator=g, device=dev)
        unit, faces = self.tail
        u = unit.expand(b, -1, -1)
        s = u[..., 2]
        radius = r0[:, None] * (1 - 0.85 * s)
        along = length[:, None] * s
        # x is mirrored together with z so that the faces keep winding outwards.
        pts = torch.stack([-radius * u[..., 0], radius * u[..., 1] - droop[:, None] * along * s, -along], -1)
        pts = torch.where(present[:, None, None], pts + start[:, None], hips[:, None].expand_as(pts))
        out.append(Accessory("tail", pts, faces, torch.full_like(hand, BONE_INDEX["Hips"]), present))
        return out
