"""Bring a rigged mesh from its input pose to the rig's T-pose rest (the bind pose of
every exported asset).

Each point moves by its bones' ``pose_to_rest`` transforms blended by its weights with
dual quaternions (Kavan et al.), the same blend splatrig animates with, so a mesh and
its splats reach the same rest shape. ``pose_to_rest`` may carry a uniform scale (the
rig's global similarity): it is factored out of each bone, blended linearly, and
applied after the rigid blend.
"""

from __future__ import annotations

import numpy as np

from .. import quaternion as Q
from ..rigfile import Rig


def _rigid_and_scale(pose_to_rest: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(52, 4, 4) similarities -> (52, 8) unit dual quaternions and (52,) scales."""
    m = np.asarray(pose_to_rest, dtype=np.float64)
    scale = np.cbrt(np.linalg.det(m[:, :3, :3]))
    rigid = m.copy()
    rigid[:, :3, :3] /= scale[:, None, None]
    rigid[:, :3, 3] /= scale[:, None]
    return Q.dual_from_matrix(rigid), scale


def blend_dual_quaternions(dq: np.ndarray, indices: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Per-point blended unit dual quaternions.

    Args:
        dq: (B, 8) bone dual quaternions ``[q_r, q_d]``.
        indices: (N, k) bone index per influence.
        weights: (N, k) weights; the pivot is each point's largest weight.

    Returns:
        (N, 8) normalised blends (hemisphere-aligned to the pivot bone's real part).
    """
    picked = dq[indices]  # (N, k, 8)
    pivot = picked[np.arange(len(indices)), np.argmax(weights, axis=1), :4]
    sign = np.where(np.einsum("nkc,nc->nk", picked[..., :4], pivot) < 0, -1.0, 1.0)
    blend = np.einsum("nk,nkc->nc", weights * sign, picked)
    return blend / np.linalg.norm(blend[:, :4], axis=1, keepdims=True)


def points_to_rest(
    rig: Rig, points: np.ndarray, normals: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Move input-pose points (and unit normals) to the canonical T-pose.

    Args:
        rig: the rig; ``rig.num_points`` must equal ``len(points)``.
        points: (N, 3) positions in the input frame.
        normals: optional (N, 3) normals in the input frame.

    Returns:
        (N, 3) float64 rest positions and (N, 3) rest normals (unit) or None.
    """
    dq, scale = _rigid_and_scale(rig.pose_to_rest)
    idx = np.asarray(rig.weight_indices, dtype=np.int64)
    w = np.asarray(rig.weight_values, dtype=np.float64)
    blend = blend_dual_quaternions(dq, idx, w)
    m = Q.dual_to_matrix(blend)
    s = (w * scale[idx]).sum(axis=1, keepdims=True)
    p = np.asarray(points, dtype=np.float64)
    rest = s * (np.einsum("nij,nj->ni", m[:, :3, :3], p) + m[:, :3, 3])
    if normals is None:
        return rest, None
    n = np.einsum("nij,nj->ni", m[:, :3, :3], np.asarray(normals, dtype=np.float64))
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    return rest, n
