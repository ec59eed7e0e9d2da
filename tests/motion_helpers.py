"""Build BVH motions of splatrig's own template skeleton for retargeting/animation tests."""

from __future__ import annotations

import numpy as np

from splatrig import quaternion as Q
from splatrig.bvh import Motion
from splatrig.skeleton import BONE_INDEX, BONE_NAMES, PARENTS, TEMPLATE_HEADS

_EULER_AXES = {"X": [1.0, 0, 0], "Y": [0, 1.0, 0], "Z": [0, 0, 1.0]}


def euler_matrix(order: str, degrees) -> np.ndarray:
    """(3, 3) product R_order[0] · R_order[1] · R_order[2] of axis rotations (degrees)."""
    m = np.eye(3)
    for axis, angle in zip(order, degrees, strict=True):
        m = m @ Q.to_matrix(Q.from_axis_angle(np.array(_EULER_AXES[axis]), np.deg2rad(angle)))
    return m


def template_motion(
    n_frames: int = 2,
    *,
    euler: dict[str, np.ndarray] | None = None,
    root: np.ndarray | None = None,
    order: str = "ZXY",
    prefix: str = "mixamorig:",
    scale: float = 1.0,
    axes: np.ndarray | None = None,
    fps: float = 30.0,
) -> Motion:
    """The Mixamo-52 template T-pose as a BVH motion (zero rotations = T-pose).

    ``euler`` gives per-bone (F, 3) angles in degrees for channel order ``order``;
    ``root`` (F, 3) the root position channels; ``axes`` (3, 3) rotates the whole file
    (e.g. to make it Z-up); ``scale`` changes units.
    """
    axes = np.eye(3) if axes is None else axes
    heads = TEMPLATE_HEADS * scale @ axes.T
    offsets = heads.copy()
    offsets[1:] = heads[1:] - heads[PARENTS[1:]]
    rot_channels = tuple(f"{a}rotation" for a in order)
    channels = [("Xposition", "Yposition", "Zposition", *rot_channels)] + [rot_channels] * (
        len(BONE_NAMES) - 1
    )
    frames = np.zeros((n_frames, 6 + 3 * (len(BONE_NAMES) - 1)))
    if root is not None:
        frames[:, :3] = root
    for bone, angles in (euler or {}).items():
        b = BONE_INDEX[bone]
        col = 3 if b == 0 else 6 + 3 * (b - 1)
        frames[:, col : col + 3] = angles
    offsets[0] = 0.0  # the root's place is in its position channels
    frames[:, :3] += heads[0]
    return Motion(
        names=[prefix + n for n in BONE_NAMES],
        parents=PARENTS.copy(),
        offsets=offsets,
        channels=channels,
        end_sites={BONE_INDEX["Head"]: np.array([0, 0.18 * scale, 0]) @ axes.T},
        frames=frames,
        frame_time=1.0 / fps,
    )
