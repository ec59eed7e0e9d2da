"""Turn a synthetic-factory batch into network inputs and targets in normalised frames.

The factory (:mod:`splatrig.factory.generator`) gives, per sample, posed points in a
random input frame and the ground truth; here each sample is centred and scaled
(:func:`geometry.centre_and_scale`), turned into the PCA frame for the coarse stage and
into the working frame ``W`` (the rotation of the ground-truth hips pose-to-rest,
optionally perturbed, or turned back to front, so the fine stage learns to correct the
coarse stage) for the fine stage, and the hand-focused fine sample is drawn.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F

from ..skeleton import BONE_INDEX
from .geometry import (
    centre_and_scale,
    gather_points,
    hand_focus_indices,
    pca_frame,
    project_rotation,
    rotation_to_6d,
    small_rotation,
)

HANDS = (BONE_INDEX["LeftHand"], BONE_INDEX["RightHand"])


@dataclass
class Augment:
    """Training perturbations (all off for validation)."""

    frame_noise: float = 0.0  # max rotation (rad) of W away from the true hips frame
    hand_jitter: float = 0.0  # std (normalised units) of the hand-cube centres
    normal_noise: float = 0.0  # std added to unit normals before renormalising
    normal_flip: float = 0.0  # share of normals flipped
    normal_drop: float = 0.0  # share of samples with all normals removed (zero)
    pca_flip: float = 0.0  # share of samples whose PCA frame is turned 180° about a random axis
    facing_flip: float = 0.0  # share of samples whose W is turned 180° about its up axis (back to front)


#: W turned 180° about its up axis (y): the character seen from behind.
BACK_TO_FRONT = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))

#: Where the weight decoder's training queries come from (:func:`make_targets`).
QUERIES = ("sample", "uniform", "both")

#: The proper sign changes of a frame's axes: identity and the 180° turns about each axis.
_PROPER_SIGNS = torch.tensor([[1.0, 1.0, 1.0], [1.0, -1.0, -1.0], [-1.0, 1.0, -1.0], [-1.0, -1.0, 1.0]])


# The third-moment signs of a near-symmetric shape's PCA axes are a coin toss (an
# arm-span axis, for instance): pca_flip keeps the coarse stage from trusting them.
TRAIN_AUGMENT = Augment(
    frame_noise=0.25, hand_jitter=0.03, normal_noise=0.2, normal_flip=0.1, normal_drop=0.2, pca_flip=0.5
)


@dataclass
class Targets:
    """One batch of inputs and ground truth. Shapes: B samples, Nc coarse / N fine points."""

    coarse_points: torch.Tensor  # (B, Nc, 3) PCA frame
    coarse_rotation: torch.Tensor  # (B, 3, 3) PCA -> W
    coarse_heads: torch.Tensor  # (B, 52, 3) PCA frame
    points: torch.Tensor  # (B, N, 3) W frame
    normals: torch.Tensor  # (B, N, 3) W frame, perturbed
    bones: torch.Tensor  # (B, 52, 18): posed head/tail (W), rest head/tail (rest), rotation 6-D
    rotations: torch.Tensor  # (B, 52, 3, 3) per-bone pose-to-rest rotation, posed W -> rest
    weights: torch.Tensor  # (B, N, 52)
    rest_points: torch.Tensor  # (B, N, 3) rest frame
    height: torch.Tensor  # (B,) rest-pose height, normalised units
    labelled: torch.Tensor  # (B, N) bool: the weights are a true label (not a splat set's floater)
    # The weight decoder's training queries (B, Q, ...), W frame: see make_targets' ``queries``.
    query_points: torch.Tensor
    query_normals: torch.Tensor
    query_weights: torch.Tensor
    query_labelled: torch.Tensor

    @property
    def coarse_points_w(self) -> torch.Tensor:
        """(B, Nc, 3) the coarse stage's uniform points in the true working frame."""
        return self.coarse_points @ self.coarse_rotation.transpose(1, 2)


def _rotate(x: torch.Tensor, r: torch.Tensor) -> torch.Tensor:
    """(B, ..., 3) points by (B, 3, 3) rotations: ``r @ x``."""
    shape = x.shape
    return (x.reshape(shape[0], -1, 3) @ r.transpose(1, 2)).reshape(shape)


def _perturb_normals(n: torch.Tensor, aug: Augment, gen: torch.Generator | None) -> torch.Tensor:
    b, m, _ = n.shape
    dev = n.device
    if aug.normal_noise > 0:
        n = F.normalize(n + aug.normal_noise * torch.randn(n.shape, device=dev, generator=gen), dim=-1)
    if aug.normal_flip > 0:
        flip = torch.rand(b, m, 1, device=dev, generator=gen) < aug.normal_flip
        n = torch.where(flip, -n, n)
    if aug.normal_drop > 0:
        keep = torch.rand(b, 1, 1, device=dev, generator=gen) >= aug.normal_drop
        n = n * keep
    return n


def make_targets(
    sample: dict[str, torch.Tensor],
    num_coarse: int,
    num_fine: int,
    aug: Augment | None = None,
    generator: torch.Generator | None = None,
    num_uniform: int | None = None,
    queries: str = "sample",
) -> Targets:
    """Factory batch -> :class:`Targets`.

    ``sample`` holds ``points``/``normals`` (B, P, 3) uniform surface samples in the input
    frame (P >= num_fine), ``weights`` (B, P, 52), posed ``heads``/``tails`` (B, 52, 3)
    in the input frame, ``rest_heads``/``rest_tails`` (B, 52, 3) and ``rest_points``
    (B, P, 3) in the canonical rest frame, and ``pose_to_rest`` (B, 52, 4, 4) mapping
    the input frame to the rest frame per bone (a similarity). The first ``num_uniform``
    points (default: all) are area-uniform; any after them were sampled near the hands
    and only feed the hand cubes.

    ``queries`` picks the points the weight decoder learns on: ``"sample"`` the fine
    stage's own sample (half of it in the hand cubes), ``"uniform"`` ``num_fine`` other
    draws from the uniform points, as the held-out scores and most inference queries are
    spread, or ``"both"``, the two together.
    """
    if queries not in QUERIES:
        raise ValueError(f"queries must be one of {QUERIES}, not {queries!r}")
    aug = aug or Augment()
    pts = sample["points"].float()
    b, p, _ = pts.shape
    u = num_uniform or p
    dev = pts.device
    centre, scale = centre_and_scale(pts[:, :u])
    norm = (pts - centre[:, None]) / scale[:, None, None]

    # Coarse stage: a random subset of the uniform points in the PCA frame.
    sub = torch.rand(b, u, device=dev, generator=generator).argsort(-1)[:, :num_coarse]
    coarse = gather_points(norm, sub)
    pca = pca_frame(coarse)
    if aug.pca_flip > 0:
        turn = torch.randint(1, 4, (b,), device=dev, generator=generator)
        turn = torch.where(torch.rand(b, device=dev, generator=generator) < aug.pca_flip, turn, 0)
        pca = pca * _PROPER_SIGNS.to(pca)[turn][:, None, :]
    p2r = sample["pose_to_rest"].float()
    lin = p2r[..., :3, :3]
    bone_scale = torch.det(lin).abs().pow(1.0 / 3.0)  # (B, 52)
    rot = project_rotation(lin)  # (B, 52, 3, 3)
    hips = rot[:, 0]
    heads_n = (sample["heads"].float() - centre[:, None]) / scale[:, None, None]
    tails_n = (sample["tails"].float() - centre[:, None]) / scale[:, None, None]

    # Fine stage: the working frame W, perturbed in training.
    if aug.frame_noise > 0:
        noise = small_rotation(b, aug.frame_noise, device=dev, generator=generator)
    else:
        noise = torch.eye(3, device=dev).expand(b, 3, 3)
    if aug.facing_flip > 0:
        # The fine stage then has to see which way the character faces: its targets stay the
        # true skeleton, so the hips pose-to-rest says "turn around", which the inference's
        # hips refinement applies to a backwards frame (infer.Rigger.rig_points).
        back = torch.rand(b, device=dev, generator=generator) < aug.facing_flip
        noise = torch.where(back[:, None, None], BACK_TO_FRONT.to(dev) @ noise, noise)
    w = noise @ hips
    # Rest frame in normalised units: the hips pose-to-rest applied to the centroid is the origin.
    rest_origin = (lin[:, 0] @ centre[:, :, None])[..., 0] + p2r[:, 0, :3, 3]
    rest_scale = (bone_scale[:, 0] * scale)[:, None, None]

    def to_rest(x: torch.Tensor) -> torch.Tensor:
        return (x.float() - rest_origin[:, None]) / rest_scale

    posed_heads, posed_tails = _rotate(heads_n, w), _rotate(tails_n, w)
    hands = posed_heads[:, list(HANDS)]
    if aug.hand_jitter > 0:
        hands = hands + aug.hand_jitter * torch.randn(hands.shape, device=dev, generator=generator)
    pts_w = _rotate(norm, w)
    idx = hand_focus_indices(pts_w, hands, num_fine, generator=generator, num_uniform=u)
    n_sample = idx.shape[1]
    if queries != "sample":
        drawn = torch.rand(b, u, device=dev, generator=generator).argsort(-1)[:, :num_fine]
        idx = torch.cat([idx, drawn], 1)
    # One perturbation for the sample and its queries, so that a sample without normals
    # has queries without normals too, as at inference.
    normals = _perturb_normals(_rotate(gather_points(sample["normals"].float(), idx), w), aug, generator)
    rotations = rot @ hips.transpose(1, 2)[:, None] @ noise.transpose(1, 2)[:, None]
    rest_heads, rest_tails = to_rest(sample["rest_heads"]), to_rest(sample["rest_tails"])
    rest_all = to_rest(sample["rest_points"])
    height = rest_all[..., 1].amax(-1) - rest_all[..., 1].amin(-1)
    bones = torch.cat([posed_heads, posed_tails, rest_heads, rest_tails, rotation_to_6d(rotations)], dim=-1)
    # A floater's weights are a random surface splat's (factory.splats): no label to learn.
    floater = sample.get("floater", torch.zeros(b, p, dtype=torch.bool, device=dev))
    points = gather_points(pts_w, idx)
    weights = gather_points(sample["weights"].float(), idx)
    labelled = ~torch.gather(floater, 1, idx)
    fine = points[:, :n_sample], normals[:, :n_sample], weights[:, :n_sample], labelled[:, :n_sample]
    # "sample": the very same tensors, which train.evaluate tells by identity.
    q = slice(n_sample if queries == "uniform" else 0, None)
    query = fine if queries == "sample" else (points[:, q], normals[:, q], weights[:, q], labelled[:, q])
    return Targets(
        coarse_points=coarse @ pca,
        coarse_rotation=hips @ pca,
        coarse_heads=heads_n @ pca,
        points=fine[0],
        normals=fine[1],
        bones=bones,
        rotations=rotations,
        weights=fine[2],
        rest_points=gather_points(rest_all, idx[:, :n_sample]),
        height=height,
        labelled=fine[3],
        query_points=query[0],
        query_normals=query[1],
        query_weights=query[2],
        query_labelled=query[3],
    )
