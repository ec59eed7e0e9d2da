"""The poses the viewer shows: the input pose, the rest (T-) pose, and frames of a clip.

A :class:`Pose` is what it takes to place the character and its skeleton:

* ``transforms``: (52, 4, 4) per-bone maps from the **input** pose to the shown pose
  (the skinning transforms), or ``None`` for the input pose itself (no skinning);
* ``display``: (4, 4) a global similarity applied afterwards, so that every pose is
  drawn upright in the canonical frame (+Y up, facing +Z).

The input pose is drawn through the rig's ``canonical_from_input``; the rest pose
is ``pose_to_rest`` (already canonical); a clip frame is that frame's transforms
from :func:`splatrig.animate.frame_transforms`, also canonical.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from splatrig.rigfile import Rig

INPUT, REST, ANIMATED = "input pose", "rest pose", "animated"


@dataclass(frozen=True)
class Pose:
    """How to place the character: skinning ``transforms`` then ``display`` (see module doc)."""

    key: tuple
    transforms: np.ndarray | None
    display: np.ndarray


def transform_points(m: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply (..., 4, 4) affine maps to (..., 3) points (broadcasting)."""
    return np.einsum("...ij,...j->...i", m[..., :3, :3], p) + m[..., :3, 3]


def input_pose(rig: Rig | None) -> Pose:
    """The character as given, drawn in the canonical frame when a rig says how."""
    display = np.eye(4, dtype=np.float32) if rig is None else rig.canonical_from_input
    return Pose((INPUT,), None, np.asarray(display, dtype=np.float32))


def rest_pose(rig: Rig) -> Pose:
    """The canonical T-pose the rig maps the input to."""
    return Pose((REST,), np.asarray(rig.pose_to_rest, dtype=np.float32), np.eye(4, dtype=np.float32))


def frame_pose(frames: np.ndarray, index: int) -> Pose:
    """Frame ``index`` of (F, 52, 4, 4) input-to-frame transforms."""
    return Pose(
        (ANIMATED, int(index)), np.asarray(frames[index], dtype=np.float32), np.eye(4, dtype=np.float32)
    )


def posed_bones(rig: Rig, pose: Pose) -> tuple[np.ndarray, np.ndarray]:
    """(52, 3) heads and (52, 3) tails of the skeleton in ``pose``, display frame.

    Each bone moves rigidly with its own transform, so head and tail both take it.
    """
    heads, tails = rig.heads.astype(np.float32), rig.tails.astype(np.float32)
    if pose.transforms is not None:
        heads, tails = transform_points(pose.transforms, heads), transform_points(pose.transforms, tails)
    return transform_points(pose.display, heads), transform_points(pose.display, tails)
