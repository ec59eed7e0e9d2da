"""Blend-weight post-processing: drop bones that conflict with a point's dominant bone,
keep the top k, renormalise; for meshes, bind nearly rigid pieces rigidly.

Conflicts (Make-It-Animatable's rule, stated per bone pair in :func:`compatible`): bones
of the other body side; other fingers of the same hand; forearm, hand and fingers
versus the torso, head and legs (either way round).
"""

from __future__ import annotations

import numpy as np
import torch

from ..skeleton import BONE_NAMES, NUM_BONES, SIDE

_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")
_DISTAL_ARM = ("ForeArm", "Hand")


def _finger(name: str) -> str | None:
    return next((f for f in _FINGERS if f"Hand{f}" in name), None)


def _is_distal_arm(name: str) -> bool:
    """Forearm, hand and finger bones (the upper arm may blend with the torso)."""
    base = name.removeprefix("Left").removeprefix("Right")
    return base in _DISTAL_ARM or _finger(name) is not None


def compatible() -> np.ndarray:
    """(52, 52) bool: ``[d, b]`` True where bone b may weigh a point dominated by bone d."""
    ok = np.ones((NUM_BONES, NUM_BONES), dtype=bool)
    for d, dn in enumerate(BONE_NAMES):
        for b, bn in enumerate(BONE_NAMES):
            other_side = SIDE[d] * SIDE[b] < 0
            fd, fb = _finger(dn), _finger(bn)
            other_finger = fd is not None and fb is not None and fd != fb
            arm_vs_body = (
                _is_distal_arm(dn) and (SIDE[b] == 0 or "Leg" in bn or "Foot" in bn or "Toe" in bn)
            ) or (_is_distal_arm(bn) and (SIDE[d] == 0 or "Leg" in dn or "Foot" in dn or "Toe" in dn))
            ok[d, b] = not (other_side or other_finger or arm_vs_body)
    return ok


COMPATIBLE = compatible()


def postprocess(weights: torch.Tensor, k: int = 4) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 52) non-negative weights -> (indices (..., k) int64, values (..., k)) rows summing to 1.

    The dominant bone always survives, so every row keeps a positive weight.
    """
    allowed = torch.as_tensor(COMPATIBLE, device=weights.device)[weights.argmax(-1)]
    masked = torch.where(allowed, weights, torch.zeros_like(weights))
    values, indices = masked.topk(k, dim=-1)
    values = values / values.sum(-1, keepdim=True)
    return indices, values


def densify(indices: torch.Tensor, values: torch.Tensor) -> torch.Tensor:
    """(..., k) indices and values -> (..., 52) dense weights."""
    dense = torch.zeros(indices.shape[:-1] + (NUM_BONES,), dtype=values.dtype, device=values.device)
    return dense.scatter_add_(-1, indices, values)


#: A mesh piece is bound rigidly where at least this share of its vertices has one dominant
#: bone. Hard-surface characters (robots, mannequins, many game characters) are modelled as
#: separate pieces, one per bone, and skinned rigidly; the network's blends (anny's) would
#: bend such a piece. A piece that spans a joint (a sleeve, a body in one piece) stays as it is.
RIGID_PIECE_SHARE = 0.9


def rigid_pieces(
    indices: np.ndarray, values: np.ndarray, pieces: np.ndarray, share: float = RIGID_PIECE_SHARE
) -> tuple[np.ndarray, np.ndarray]:
    """Weights (N, k) ``indices`` / ``values`` and (N,) ``pieces`` (:func:`splatrig.mesh.mesh_pieces`)
    -> new (indices, values): every piece in which at least ``share`` of the vertices have
    the same dominant bone goes wholly to the bone with the largest summed weight over it
    (weight 1 in the first slot, 0 in the others); the other pieces are unchanged."""
    idx, val = np.asarray(indices), np.asarray(values)
    n_pieces = int(pieces.max()) + 1 if len(pieces) else 0
    dominant = np.take_along_axis(idx, val.argmax(1)[:, None], 1)[:, 0]
    votes = np.zeros((n_pieces, NUM_BONES), dtype=np.int64)
    np.add.at(votes, (pieces, dominant), 1)
    mass = np.zeros((n_pieces, NUM_BONES))
    np.add.at(mass, (np.repeat(pieces, idx.shape[1]), idx.ravel()), val.ravel())
    rigid = votes.max(1) >= share * votes.sum(1)
    hit = rigid[pieces]
    idx, val = idx.copy(), val.copy()
    idx[hit, 0] = mass.argmax(1)[pieces[hit]]
    val[hit] = 0
    val[hit, 0] = 1
    return idx, val
