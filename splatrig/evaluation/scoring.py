"""Score one rig prediction against one :class:`~.cases.Case` (every METRICS.md metric).

Distances are reported in **percent of the character's height** (the extent of its
bind-pose mesh along +Y). Skeleton metrics use the bones the character has (its
``present`` mask) and joints = bone heads; predicted weights of absent bones are
folded into their nearest present ancestor first.

Pose-to-rest and deformation compare point sets that live in each rig's own
canonical frame, whose origin is a convention of the rig; both are compared after
subtracting each rig's own rest-pose centroid.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..rigfile import Rig
from .bone_map import fold_missing
from .cases import Case, fill_absent
from .metrics import (
    bone_matching,
    cd_b2b,
    cd_j2b,
    cd_j2j,
    dominant_accuracy,
    per_bone_joint_error,
    percent_of,
    vertex_error,
    weight_error,
)
from .skinning import animate_rest, fixed_motion, lbs, transform_points

#: Sample spacing of CD-B2B, as a share of the character's height.
B2B_SPACING = 0.002


@dataclass
class Prediction:
    """What a method predicts for a case's N input points (Mixamo-52 order).

    ``skeleton_given`` marks baselines that were handed the ground-truth skeleton
    (their skeleton metrics are not reported).
    """

    heads: np.ndarray  # (52, 3) input frame
    tails: np.ndarray  # (52, 3)
    pose_to_rest: np.ndarray  # (52, 4, 4) input pose -> canonical T-pose
    weights: np.ndarray  # (N, 52)
    skeleton_given: bool = False

    @classmethod
    def from_rig(cls, rig: Rig) -> Prediction:
        return cls(rig.heads, rig.tails, rig.pose_to_rest, rig.dense_weights().astype(np.float64))

    @classmethod
    def with_true_skeleton(cls, case: Case, weights: np.ndarray, skeleton_given: bool = True) -> Prediction:
        """A weights-only method on the ground-truth skeleton and pose-to-rest.

        With ``case.weights`` and ``skeleton_given=False`` this is the ground-truth rig itself.
        """
        heads = fill_absent(case.heads, case.present)
        tails = fill_absent(case.tails, case.present)
        return cls(heads, tails, case.pose_to_rest, weights, skeleton_given=skeleton_given)


def skeleton_scores(case: Case, pred: Prediction) -> dict[str, float]:
    """CD-J2J, CD-J2B, CD-B2B, IoU/precision/recall and per-bone joint error, percent."""
    m = case.present
    h = case.height
    p_bones = np.stack([pred.heads[m], pred.tails[m]], 1)
    g_bones = np.stack([case.heads[m], case.tails[m]], 1)
    p_j, g_j = pred.heads[m], case.heads[m]
    iou, precision, recall = bone_matching(p_j, g_j, case.tolerance[m])
    return {
        "cd_j2j": percent_of(cd_j2j(p_j, g_j), h),
        "cd_j2b": percent_of(cd_j2b(p_j, p_bones, g_j, g_bones), h),
        "cd_b2b": percent_of(cd_b2b(p_bones, g_bones, B2B_SPACING * h), h),
        "iou": 100.0 * iou,
        "precision": 100.0 * precision,
        "recall": 100.0 * recall,
        "bone_error": percent_of(
            per_bone_joint_error(pred.heads[m], pred.tails[m], case.heads[m], case.tails[m]), h
        ),
    }


def weight_scores(case: Case, pred: Prediction) -> dict[str, float]:
    """Weight error (0..1) and dominant-bone accuracy (percent) after folding absent bones."""
    folded = fold_missing(pred.weights, case.present)
    return {
        "weight_error": weight_error(folded, case.weights),
        "dominant": 100.0 * dominant_accuracy(folded, case.weights),
    }


def motion_scores(case: Case, pred: Prediction) -> dict[str, float]:
    """Pose-to-rest error and deformation error (mean, p95) under the fixed motion, percent."""
    h = case.height
    rest = lbs(pred.weights, pred.pose_to_rest, case.points)
    rest_heads = transform_points(pred.pose_to_rest, pred.heads)
    rotations = fixed_motion(case.present)
    moved = animate_rest(rest, pred.weights, rest_heads, rotations) - rest.mean(0)
    truth = animate_rest(case.rest_points, case.weights, case.rest_heads, rotations) - case.rest_points.mean(
        0
    )
    mean, p95 = vertex_error(moved, truth)
    p2r, _ = vertex_error(rest - rest.mean(0), case.rest_points - case.rest_points.mean(0))
    return {
        "deform_mean": percent_of(mean, h),
        "deform_p95": percent_of(p95, h),
        "pose_to_rest": percent_of(p2r, h),
    }


def score(case: Case, pred: Prediction) -> dict[str, float]:
    """Every metric of METRICS.md for ``pred`` on ``case`` (skeleton ones only when predicted)."""
    out = {} if pred.skeleton_given else skeleton_scores(case, pred)
    return out | weight_scores(case, pred) | motion_scores(case, pred)
