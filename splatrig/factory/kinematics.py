"""Batched torch skeleton kinematics: the A-pose → T-pose rest conversion and posing.

Torch counterparts of :func:`splatrig.skeleton.forward_kinematics` (numpy, the
reference the tests compare to), batched over characters with per-character heads.
"""

from __future__ import annotations

import torch

from ..skeleton import BONE_NAMES, NUM_BONES, PARENTS
from .dualquat import align_rotation

#: The arm chain straightened along ±X for the T-pose rest (the fingers follow the hand).
T_CHAIN = ("Arm", "ForeArm", "Hand")
_PARENTS = PARENTS.tolist()


def t_pose_from_a_pose(
    heads: torch.Tensor, tails: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """A-pose bones (B, 52, 3) -> world rotations A→T (B, 52, 3, 3), T-pose heads and tails.

    The arm, forearm and hand of each side are turned, in turn, by the smallest rotation
    that points them (head → tail) along +X (left) or -X (right); every other bone keeps
    its parent's rotation, so fingers follow the hand and the rest of the body stays.
    A vertex of bone b moves by ``x → R_b (x - h_b) + h'_b``.
    """
    eye = torch.eye(3, dtype=heads.dtype, device=heads.device).expand(heads.shape[0], 3, 3)
    rot: list[torch.Tensor] = []
    new_heads: list[torch.Tensor] = []
    for i, name in enumerate(BONE_NAMES):
        p = _PARENTS[i]
        parent_rot = eye if p < 0 else rot[p]
        if p < 0:
            new_heads.append(heads[:, i])
        else:
            new_heads.append(new_heads[p] + (parent_rot @ (heads[:, i] - heads[:, p])[..., None])[..., 0])
        side = "Left" if name.startswith("Left") else "Right" if name.startswith("Right") else ""
        if side and name[len(side) :] in T_CHAIN:
            d = (parent_rot @ (tails[:, i] - heads[:, i])[..., None])[..., 0]
            d = d / d.norm(dim=-1, keepdim=True)
            target = torch.zeros_like(d)
            target[:, 0] = 1.0 if side == "Left" else -1.0
            rot.append(align_rotation(d, target) @ parent_rot)
        else:
            rot.append(parent_rot)
    r = torch.stack(rot, 1)
    h = torch.stack(new_heads, 1)
    return r, h, h + (r @ (tails - heads)[..., None])[..., 0]


def forward_kinematics(heads: torch.Tensor, local: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Batched :func:`splatrig.skeleton.forward_kinematics` without root translation.

    Args:
        heads: (B, 52, 3) rest (T-pose) heads.
        local: (B, 52, 3, 3) rotations relative to the T-pose in the axis-aligned frames.

    Returns:
        (B, 52, 3, 3) world rotations and (B, 52, 3) posed heads.
    """
    rot: list[torch.Tensor] = []
    pos: list[torch.Tensor] = []
    for i in range(NUM_BONES):
        p = _PARENTS[i]
        if p < 0:
            rot.append(local[:, i])
            pos.append(heads[:, i])
        else:
            rot.append(rot[p] @ local[:, i])
            pos.append(pos[p] + (rot[p] @ (heads[:, i] - heads[:, p])[..., None])[..., 0])
    return torch.stack(rot, 1), torch.stack(pos, 1)
