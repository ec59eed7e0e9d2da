"""Linear blend skinning with dense Mixamo-52 weights, and the fixed evaluation motion.

Skinning goes through the engine's reference LBS (:func:`splatrig.kernels.reference.lbs_blend`)
on the non-zero weights of each chunk of points, so dense weights of any sparsity
(harmonic weights are non-zero everywhere) stay within memory.
"""

from __future__ import annotations

import numpy as np

from ..kernels.reference import lbs_blend
from ..quaternion import from_axis_angle, to_matrix
from ..skeleton import BONE_INDEX, NUM_BONES, forward_kinematics, skinning_transforms

_CHUNK = 4096


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) transforms to (..., 3) points (broadcasting)."""
    return np.einsum("...ij,...j->...i", m[..., :3, :3], p) + m[..., :3, 3]


def lbs(weights: np.ndarray, transforms: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Skin ``points`` (N, 3) with ``weights`` (N, 52) by ``transforms`` (52, 4, 4) or (F, 52, 4, 4).

    Returns (N, 3) or (F, N, 3) accordingly.
    """
    single = transforms.ndim == 3
    t = transforms[None] if single else transforms
    out = np.empty((t.shape[0], len(points), 3))
    for s in range(0, len(points), _CHUNK):
        w = weights[s : s + _CHUNK]
        used = np.nonzero(w.any(0))[0]
        k = max(1, int((w > 0).sum(1).max()))
        order = np.argsort(-w[:, used], axis=1, kind="stable")[:, :k]
        idx = used[order]
        val = np.take_along_axis(w, idx, 1)
        a = lbs_blend(idx, val, t)
        out[:, s : s + _CHUNK] = (
            np.einsum("fnij,nj->fni", a[..., :3, :3], points[s : s + _CHUNK]) + a[..., :3, 3]
        )
    return out[0] if single else out


# The fixed motion of the deformation error: rotations (degrees) about canonical axes,
# relative to the T-pose, one dict per frame. Only main-chain bones move, so every rig
# with arms, legs and a spine can follow it; bones a character lacks stay still.
_FRAMES: tuple[dict[str, tuple[str, float]], ...] = (
    {"LeftArm": ("z", -45), "RightArm": ("z", 45), "LeftForeArm": ("y", -60), "RightForeArm": ("y", 60)},
    {"LeftUpLeg": ("x", -40), "LeftLeg": ("x", 60), "RightUpLeg": ("x", 20)},
    {"Spine": ("x", 15), "Spine1": ("x", 15), "Spine2": ("x", 15), "Neck": ("y", 30), "Head": ("x", 20)},
    {"LeftArm": ("y", -80), "RightArm": ("z", 80), "Hips": ("y", 30)},
    {
        "LeftUpLeg": ("x", -25),
        "LeftLeg": ("x", 30),
        "RightUpLeg": ("x", 25),
        "RightLeg": ("x", 10),
        "LeftArm": ("z", -70),
        "RightArm": ("z", 70),
        "LeftForeArm": ("y", -20),
        "RightForeArm": ("y", 20),
        "Spine": ("y", 10),
        "Hips": ("x", 5),
    },
)
_AXES = {"x": (1.0, 0.0, 0.0), "y": (0.0, 1.0, 0.0), "z": (0.0, 0.0, 1.0)}


def fixed_motion(present: np.ndarray) -> np.ndarray:
    """(5, 52, 3, 3) local rotations of the evaluation motion; bones not ``present`` stay identity."""
    out = np.tile(np.eye(3), (len(_FRAMES), NUM_BONES, 1, 1))
    for f, frame in enumerate(_FRAMES):
        for bone, (axis, degrees) in frame.items():
            b = BONE_INDEX[bone]
            if present[b]:
                out[f, b] = to_matrix(from_axis_angle(np.array(_AXES[axis]), np.radians(degrees)))
    return out


def animate_rest(
    rest_points: np.ndarray, weights: np.ndarray, rest_heads: np.ndarray, rotations: np.ndarray
) -> np.ndarray:
    """(F, N, 3) rest-pose points moved by local ``rotations`` (F, 52, 3, 3) on ``rest_heads`` (52, 3)."""
    world = forward_kinematics(rest_heads, rotations)
    return lbs(weights, skinning_transforms(rest_heads, world), rest_points)
