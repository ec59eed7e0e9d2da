"""Rigging quality metrics, implemented as ``shared/docs/METRICS.md`` defines them.

Distances come back in the units of the inputs; :func:`percent_of` turns them into
percent of a length (the harness uses the ground-truth character's height, the
extent of its bind-pose mesh along +Y).

Notation: joints are (n, 3) / (m, 3) points; bones are (k, 2, 3) head→tail segments.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

#: Rays cast around a joint to measure its local shape diameter (RigNet protocol).
SHAPE_DIAMETER_RAYS = 14


def percent_of(distance: float, length: float) -> float:
    """``distance`` as a percentage of ``length``."""
    return 100.0 * float(distance) / float(length)


def _nearest(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(n,) distance from each point of ``a`` to its nearest point of ``b``."""
    return cKDTree(b).query(a)[0]


def cd_j2j(pred: np.ndarray, gt: np.ndarray) -> float:
    """CD-J2J = ½ [mean_p min_g ‖p−g‖ + mean_g min_p ‖g−p‖]."""
    return 0.5 * float(_nearest(pred, gt).mean() + _nearest(gt, pred).mean())


def closest_on_segments(points: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """(n, k, 3) the point of each segment (k, 2, 3) closest to each point (n, 3)."""
    a, b = bones[:, 0], bones[:, 1]
    ab = b - a
    denom = np.einsum("kd,kd->k", ab, ab)
    ap = points[:, None, :] - a[None]
    t = np.einsum("nkd,kd->nk", ap, ab) / np.where(denom > 0, denom, 1.0)
    t = np.clip(np.where(denom > 0, t, 0.0), 0.0, 1.0)
    return a[None] + t[..., None] * ab[None]


def point_segment_distance(points: np.ndarray, bones: np.ndarray) -> np.ndarray:
    """(n, k) exact Euclidean distance from each point (n, 3) to each segment (k, 2, 3)."""
    return np.linalg.norm(points[:, None, :] - closest_on_segments(points, bones), axis=-1)


def cd_j2b(
    pred_joints: np.ndarray, pred_bones: np.ndarray, gt_joints: np.ndarray, gt_bones: np.ndarray
) -> float:
    """CD-J2B = ½ [mean_p dist(p, nearest GT bone) + mean_g dist(g, nearest predicted bone)]."""
    return 0.5 * float(
        point_segment_distance(pred_joints, gt_bones).min(1).mean()
        + point_segment_distance(gt_joints, pred_bones).min(1).mean()
    )


def sample_bones(bones: np.ndarray, spacing: float) -> np.ndarray:
    """(s, 3) points every ``spacing`` (or closer) along each segment, endpoints included."""
    out = []
    for a, b in bones:
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / spacing)) + 1)
        out.append(a + np.linspace(0.0, 1.0, n)[:, None] * (b - a))
    return np.concatenate(out)


def cd_b2b(pred_bones: np.ndarray, gt_bones: np.ndarray, spacing: float) -> float:
    """CD-B2B: symmetric chamfer (½ sum of both mean nearest distances) of densely sampled bones."""
    return cd_j2j(sample_bones(pred_bones, spacing), sample_bones(gt_bones, spacing))


def bone_matching(pred: np.ndarray, gt: np.ndarray, tolerance: np.ndarray) -> tuple[float, float, float]:
    """(IoU, precision, recall) of the RigNet protocol.

    Hungarian matching of predicted to ground-truth joints on Euclidean distance;
    IoU = 2·#{matched pairs closer than the GT joint's τ}/(n+m); precision = share of
    predicted joints within τ of their nearest GT joint; recall = share of GT joints
    within τ of their nearest prediction. ``tolerance`` (m,) is τ per GT joint.
    """
    d = np.linalg.norm(pred[:, None] - gt[None], axis=-1)
    rows, cols = linear_sum_assignment(d)
    iou = 2.0 * float((d[rows, cols] < tolerance[cols]).sum()) / (len(pred) + len(gt))
    nearest_gt = d.argmin(1)
    precision = float((d[np.arange(len(pred)), nearest_gt] < tolerance[nearest_gt]).mean())
    recall = float((d.min(0) < tolerance).mean())
    return iou, precision, recall


def perpendicular_directions(axis: np.ndarray, count: int = SHAPE_DIAMETER_RAYS) -> np.ndarray:
    """(count, 3) unit vectors evenly spread in the plane perpendicular to ``axis`` (3,)."""
    axis = axis / np.linalg.norm(axis)
    helper = np.eye(3)[np.argmin(np.abs(axis))]
    u = np.cross(axis, helper)
    u /= np.linalg.norm(u)
    v = np.cross(axis, u)
    ang = 2 * np.pi * np.arange(count) / count
    return np.cos(ang)[:, None] * u + np.sin(ang)[:, None] * v


def local_shape_diameter(
    vertices: np.ndarray, faces: np.ndarray, joints: np.ndarray, bone_axes: np.ndarray, fallback: float
) -> np.ndarray:
    """(m,) τ per joint: mean first-hit distance of 14 rays cast perpendicular to its bone.

    ``bone_axes`` (m, 3) is each joint's bone direction (head→tail). Rays that hit
    nothing are left out; a joint whose rays all miss gets ``fallback``.
    """
    import trimesh

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    dirs = np.concatenate([perpendicular_directions(a) for a in bone_axes])
    origins = np.repeat(joints, SHAPE_DIAMETER_RAYS, axis=0)
    locs, ray_idx, _ = mesh.ray.intersects_location(origins, dirs, multiple_hits=True)
    first = np.full(len(origins), np.inf)
    np.minimum.at(first, ray_idx, np.linalg.norm(np.reshape(locs, (-1, 3)) - origins[ray_idx], axis=1))
    first = first.reshape(len(joints), SHAPE_DIAMETER_RAYS)
    hit = np.isfinite(first)
    total = np.where(hit, first, 0.0).sum(1)
    count = hit.sum(1)
    return np.where(count > 0, total / np.maximum(count, 1), fallback)


def per_bone_joint_error(
    pred_heads: np.ndarray, pred_tails: np.ndarray, gt_heads: np.ndarray, gt_tails: np.ndarray
) -> float:
    """Mean over bones (rows given) of the mean of the head and tail distances."""
    return float(
        0.5
        * (
            np.linalg.norm(pred_heads - gt_heads, axis=1) + np.linalg.norm(pred_tails - gt_tails, axis=1)
        ).mean()
    )


def weight_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean over points of ½ Σ_k |w_k − ŵ_k| for (N, B) weights (0 identical, 1 disjoint)."""
    return float(0.5 * np.abs(pred - gt).sum(1).mean())


def dominant_accuracy(pred: np.ndarray, gt: np.ndarray) -> float:
    """Share of points whose largest predicted weight is on the ground-truth dominant bone."""
    return float((pred.argmax(1) == gt.argmax(1)).mean())


def vertex_error(a: np.ndarray, b: np.ndarray) -> tuple[float, float]:
    """(mean, 95th percentile) of the distances between corresponding points, any leading shape."""
    d = np.linalg.norm(a - b, axis=-1).ravel()
    return float(d.mean()), float(np.percentile(d, 95))
