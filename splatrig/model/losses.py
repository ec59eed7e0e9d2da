"""Training losses and validation metrics of the rigging network.

Losses follow Make-It-Animatable's terms (smooth-L1 joints, connectivity, rotation
matrices, weights), plus a rest-vertex term that checks the per-bone pose-to-rest
transforms where it matters: on the points. Metrics are the issue's targets, in percent
of the rest-pose height.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..skeleton import PARENTS
from .geometry import nearest_turn, rotation_angle, rotation_from_6d
from .network import POSED_HEAD, POSED_TAIL, REST_HEAD, REST_TAIL, ROT6D
from .targets import Targets

BETA = 0.01  # smooth-L1 knee, normalised units (about 0.25 % of a body height)
_PARENT = torch.as_tensor(PARENTS).clamp_min(0)


def pose_to_rest_points(
    points: torch.Tensor,
    weights: torch.Tensor,
    rotations: torch.Tensor,
    posed_heads: torch.Tensor,
    rest_heads: torch.Tensor,
) -> torch.Tensor:
    """Linear blend of the per-bone maps ``x -> R_b (x - posed_head_b) + rest_head_b``.

    Args: points (B, N, 3), weights (B, N, 52), rotations (B, 52, 3, 3), heads (B, 52, 3).
    Returns: (B, N, 3).
    """
    points, weights, rotations = points.float(), weights.float(), rotations.float()
    posed_heads, rest_heads = posed_heads.float(), rest_heads.float()
    moved = (
        torch.einsum("bjkl,bnl->bnjk", rotations, points)
        + (rest_heads - torch.einsum("bjkl,bjl->bjk", rotations, posed_heads))[:, None]
    )
    return (weights[..., None] * moved).sum(2)


def connected(t: Targets) -> torch.Tensor:
    """(B, 52) bool: bones whose true head is their parent's tail (chain joints)."""
    par = _PARENT.to(t.bones.device)
    gap = (t.bones[..., POSED_HEAD] - t.bones[:, par, POSED_TAIL]).norm(dim=-1)
    ok = gap < 1e-3 * t.height[:, None]
    ok[:, 0] = False
    return ok


#: Weight of the coarse stage's turn classification (cross-entropy, about 3.2 untrained,
#: where the coarse frame's L1 starts near 0.3).
TURN_LOSS = 0.1


def coarse_loss(
    heads: torch.Tensor, frame: torch.Tensor, turns: torch.Tensor | None, t: Targets
) -> dict[str, torch.Tensor]:
    """``turns`` (B, 24) logits over the axis turns of the PCA frame, or None."""
    terms = {
        "coarse_joints": F.smooth_l1_loss(heads, t.coarse_heads, beta=BETA),
        "coarse_frame": (frame - t.coarse_rotation).abs().mean(),
    }
    if turns is not None:
        terms["coarse_turn"] = TURN_LOSS * F.cross_entropy(turns, nearest_turn(t.coarse_rotation))
    return terms


def fine_loss(
    out: torch.Tensor, logits: torch.Tensor, t: Targets, num_rest_points: int = 1024
) -> dict[str, torch.Tensor]:
    """``out`` (B, 52, 18) teacher-forced bone outputs, ``logits`` (B, Q, 52) at the weight
    queries (``t.query_points``); the weight term is the mean over the labelled queries
    (``t.query_labelled``: a splat set's floaters have none)."""
    par = _PARENT.to(out.device)
    conn = connected(t)
    link = torch.cat(
        [
            (out[..., POSED_HEAD] - out[:, par, POSED_TAIL])[conn],
            (out[..., REST_HEAD] - out[:, par, REST_TAIL])[conn],
        ]
    )
    rot = rotation_from_6d(out[..., ROT6D])
    n = min(num_rest_points, t.points.shape[1])
    rest = pose_to_rest_points(
        t.points[:, :n], t.weights[:, :n], rot, out[..., POSED_HEAD], out[..., REST_HEAD]
    )
    log_w = logits.log_softmax(-1)
    truth = t.query_weights
    per_point = -(truth * log_w).sum(-1) + 0.5 * (log_w.exp() - truth).abs().sum(-1)
    labelled = t.query_labelled.to(per_point.dtype)
    return {
        "joints": F.smooth_l1_loss(out[..., :6], t.bones[..., :6], beta=BETA),
        "rest_joints": F.smooth_l1_loss(out[..., 6:12], t.bones[..., 6:12], beta=BETA),
        "connect": 0.1 * F.smooth_l1_loss(link, torch.zeros_like(link), beta=BETA),
        "rotation": (rot - t.rotations).abs().mean(),
        "rest_points": F.smooth_l1_loss(rest, t.rest_points[:, :n], beta=BETA),
        "weights": (per_point * labelled).sum() / labelled.sum().clamp_min(1.0),
    }


def weight_error(weights: torch.Tensor, truth: torch.Tensor) -> torch.Tensor:
    """(B, N, 52) weights against the truth -> (B,) mean ½ L1 per sample (METRICS.md)."""
    return 0.5 * (weights - truth).abs().sum(-1).mean(-1)


@torch.no_grad()
def metrics(
    coarse_frame: torch.Tensor,
    coarse_turns: torch.Tensor | None,
    out: torch.Tensor,
    weights: torch.Tensor,
    t: Targets,
) -> dict[str, torch.Tensor]:
    """Per-sample validation metrics (B,) from the free-running (not teacher-forced) outputs.

    ``weights`` (B, N, 52) post-processed weights. Joint errors: mean over bones of the
    head and tail distances, in % of height; weight error: mean ½ L1; pose-to-rest
    vertex error in % of height; coarse frame error in degrees; with ``coarse_turns``
    (B, 24) logits, whether their favourite turn is the true frame's nearest (0 or 1).
    """
    h = t.height[:, None]

    def joint_err(sl_h: slice, sl_t: slice) -> torch.Tensor:
        e = (out[..., sl_h] - t.bones[..., sl_h]).norm(dim=-1) + (out[..., sl_t] - t.bones[..., sl_t]).norm(
            dim=-1
        )
        return (50.0 * e / h).mean(-1)

    rot = rotation_from_6d(out[..., ROT6D])
    rest = pose_to_rest_points(t.points, weights, rot, out[..., POSED_HEAD], out[..., REST_HEAD])
    return {
        "joint_pct": joint_err(POSED_HEAD, POSED_TAIL),
        "rest_joint_pct": joint_err(REST_HEAD, REST_TAIL),
        "weight_err": weight_error(weights, t.weights),
        "pose_to_rest_pct": 100.0 * (rest - t.rest_points).norm(dim=-1).mean(-1) / t.height,
        "frame_deg": torch.rad2deg(rotation_angle(coarse_frame.transpose(1, 2) @ t.coarse_rotation)),
    } | (
        {}
        if coarse_turns is None
        else {"turn_acc": (coarse_turns.argmax(-1) == nearest_turn(t.coarse_rotation)).float()}
    )
