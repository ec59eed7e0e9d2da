"""Random poses for the factory: joint-limited, T, A, and motion-capture bank frames.

A pose is ``(B, 52, 3, 3)`` local rotations relative to the T-pose in the axis-aligned
rest frames of :mod:`splatrig.skeleton` (identity everywhere = T-pose). Joint limits are
rotation-vector component ranges (degrees, about the rest frame's x, y, z) written for
the centre and **left** bones (left arm along +X, legs along -Y, feet along +Z); the
right side mirrors them through the YZ plane, which maps a rotation vector
``(x, y, z)`` to ``(x, -y, -z)``.
"""

from __future__ import annotations

import math

import torch

from ..skeleton import BONE_INDEX, BONE_NAMES, MIRROR, NUM_BONES, SIDE
from .dualquat import axis_angle_to_matrix, quaternion_to_matrix

Range = tuple[float, float]
_FINGERS = ("Index", "Middle", "Ring", "Pinky")

#: (x, y, z) rotation-vector ranges in degrees, for centre and left bones.
LIMITS: dict[str, tuple[Range, Range, Range]] = {
    "Hips": ((-15, 15), (-30, 30), (-10, 10)),
    "Spine": ((-10, 25), (-15, 15), (-10, 10)),
    "Spine1": ((-10, 20), (-15, 15), (-10, 10)),
    "Spine2": ((-10, 20), (-15, 15), (-10, 10)),
    "Neck": ((-20, 30), (-30, 30), (-15, 15)),
    "Head": ((-25, 25), (-45, 45), (-20, 20)),
    "LeftShoulder": ((-10, 10), (-15, 10), (-10, 20)),
    # Arm: z lowers (-) / raises (+), y swings forward (-) / back (+), x twists.
    "LeftArm": ((-60, 60), (-90, 40), (-85, 60)),
    # Elbow flexion brings the forearm forward: y in [-140, 0]; x is pronation.
    "LeftForeArm": ((-80, 60), (-140, 0), (-5, 5)),
    # Palm faces -Y in the T-pose: z < 0 flexes the wrist towards the palm.
    "LeftHand": ((-20, 20), (-25, 25), (-70, 60)),
    "LeftHandThumb1": ((-30, 30), (-30, 30), (-30, 20)),
    "LeftHandThumb2": ((-10, 10), (-20, 20), (-40, 10)),
    "LeftHandThumb3": ((-10, 10), (-10, 10), (-50, 5)),
    # Legs: x < 0 flexes the hip (leg forward), z > 0 abducts (left leg to +X).
    "LeftUpLeg": ((-100, 30), (-40, 40), (-20, 50)),
    "LeftLeg": ((0, 140), (-10, 10), (-3, 3)),
    "LeftFoot": ((-25, 40), (-20, 20), (-15, 15)),
    "LeftToeBase": ((-30, 20), (-5, 5), (-5, 5)),
}
#: Finger curl (z, degrees, towards the palm) at a full grip for joints 1..3, and spread (y) of joint 1.
FINGER_CURL = (-85.0, -100.0, -70.0)
FINGER_SPREAD = 15.0
#: Finger bones (thumbs included) of both hands.
FINGER_BONES = [i for i, n in enumerate(BONE_NAMES) if "Hand" in n and n[-1].isdigit()]
#: Standard deviation (degrees, per axis and joint) of the jitter added to bank frames.
BANK_JITTER_DEG = 4.0
#: A-pose: how far the arms are lowered from the T-pose (degrees).
A_POSE_ARM_DROP = (38.0, 55.0)


def _limit_tensors(device: torch.device) -> tuple[torch.Tensor, torch.Tensor]:
    """(52, 3) low and high rotation-vector bounds in radians, mirrored for the right side."""
    lo = torch.zeros(NUM_BONES, 3)
    hi = torch.zeros(NUM_BONES, 3)
    for b, name in enumerate(BONE_NAMES):
        base = "Left" + name[5:] if name.startswith("Right") else name
        if base not in LIMITS:
            continue
        rng = torch.tensor(LIMITS[base], dtype=torch.float32) * (math.pi / 180)
        lo[b], hi[b] = rng[:, 0], rng[:, 1]
        if SIDE[b] < 0:
            lo[b, 1:], hi[b, 1:] = -rng[1:, 1], -rng[1:, 0]
    return lo.to(device), hi.to(device)


def _side_sign(device: torch.device) -> torch.Tensor:
    """(52, 3) factors mirroring a left-side rotation vector onto each bone's side."""
    sign = torch.ones(NUM_BONES, 3)
    sign[torch.as_tensor(SIDE) < 0, 1:] = -1.0
    return sign.to(device)


def random_limited_rotvec(batch: int, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """(B, 52, 3) joint-limited rotation vectors (radians) with correlated finger curls.

    Each sample draws an intensity in [0.2, 1] that shrinks every angle towards the
    neutral (T-pose) value, and a grip in [0, 1] per hand that curls all its fingers.
    """
    lo, hi = _limit_tensors(device)
    u = torch.rand(batch, NUM_BONES, 3, generator=generator, device=device)
    angles = lo + (hi - lo) * u
    neutral = torch.clamp(torch.zeros_like(lo), lo, hi)
    intensity = 0.2 + 0.8 * torch.rand(batch, 1, 1, generator=generator, device=device)
    rotvec = neutral + intensity * (angles - neutral)
    sign = _side_sign(device)
    for side in ("Left", "Right"):
        grip = torch.rand(batch, 1, generator=generator, device=device) ** 0.7
        for finger in _FINGERS:
            for k, curl in enumerate(FINGER_CURL, 1):
                b = BONE_INDEX[f"{side}Hand{finger}{k}"]
                jitter = 0.15 * torch.randn(batch, 1, generator=generator, device=device)
                z = math.radians(curl) * (grip + jitter).clamp(-0.1, 1.1)[:, 0]
                y = (
                    math.radians(FINGER_SPREAD)
                    * (2 * torch.rand(batch, generator=generator, device=device) - 1)
                    if k == 1
                    else torch.zeros_like(z)
                )
                rotvec[:, b] = torch.stack([torch.zeros_like(z), y, z], -1) * sign[b]
    return rotvec


def a_pose_rotvec(batch: int, generator: torch.Generator, device: torch.device) -> torch.Tensor:
    """(B, 52, 3) A-poses: arms lowered by 38-55 degrees, a slight elbow bend, noise elsewhere."""
    rotvec = 0.03 * torch.randn(batch, NUM_BONES, 3, generator=generator, device=device)
    lo, hi = A_POSE_ARM_DROP
    drop = torch.deg2rad(lo + (hi - lo) * torch.rand(batch, generator=generator, device=device))
    bend = torch.deg2rad(15 * torch.rand(batch, generator=generator, device=device))
    sign = _side_sign(device)
    for side in ("Left", "Right"):
        arm, fore = BONE_INDEX[f"{side}Arm"], BONE_INDEX[f"{side}ForeArm"]
        rotvec[:, arm] = torch.stack([torch.zeros_like(drop), torch.zeros_like(drop), -drop], -1) * sign[arm]
        rotvec[:, fore] = (
            torch.stack([torch.zeros_like(bend), -bend, torch.zeros_like(bend)], -1) * sign[fore]
        )
    return rotvec


def mirror_pose(local: torch.Tensor) -> torch.Tensor:
    """(B, 52, 3, 3) local rotations -> the left/right mirror-image pose.

    Mirroring through the YZ plane (``M = diag(-1, 1, 1)``) swaps the sides and maps each
    rotation ``R`` to ``M R M``; on a symmetric skeleton the posed heads mirror exactly.
    """
    flip = torch.tensor([-1.0, 1.0, 1.0], dtype=local.dtype, device=local.device)
    return local[:, torch.as_tensor(MIRROR, device=local.device)] * flip[:, None] * flip[None, :]


def sample_poses(
    batch: int,
    generator: torch.Generator,
    device: torch.device,
    bank: torch.Tensor | None,
    shares: dict[str, float],
) -> tuple[torch.Tensor, torch.Tensor]:
    """Mixed pose batch.

    Args:
        batch: B.
        generator: torch random generator on ``device``.
        device: where to build the poses.
        bank: (M, 52, 4) float quaternions of motion-capture frames, or None.
        shares: relative shares of ``"t"``, ``"a"``, ``"random"``, ``"bank"`` poses (the bank
            share is moved to ``"random"`` when there is no bank).

    Returns:
        (B, 52, 3, 3) local rotations, and (B,) pose kind (0 t, 1 a, 2 random, 3 bank).
    """
    names = ("t", "a", "random", "bank")
    p = torch.tensor([float(shares.get(n, 0.0)) for n in names])
    if bank is None:
        p[2] += p[3]
        p[3] = 0.0
    cdf = (p.cumsum(0) / p.sum()).to(device)
    u = torch.rand(batch, generator=generator, device=device)
    kind = torch.searchsorted(cdf, u, right=True).clamp_max(len(names) - 1)
    rot = axis_angle_to_matrix(random_limited_rotvec(batch, generator, device))
    a = axis_angle_to_matrix(a_pose_rotvec(batch, generator, device))
    eye = torch.eye(3, device=device).expand(batch, NUM_BONES, 3, 3)
    out = torch.where((kind == 0)[:, None, None, None], eye, rot)
    out = torch.where((kind == 1)[:, None, None, None], a, out)
    if bank is not None:
        pick = torch.randint(0, bank.shape[0], (batch,), generator=generator, device=device)
        q = bank[pick].float()
        frames = quaternion_to_matrix(q / q.norm(dim=-1, keepdim=True))
        # Half the frames mirrored left <-> right (R -> M R M, M = diag(-1, 1, 1)), and all
        # jittered by a few degrees per joint, for more poses than the bank holds.
        mirror = torch.rand(batch, generator=generator, device=device) < 0.5
        frames = torch.where(mirror[:, None, None, None], mirror_pose(frames), frames)
        jitter = torch.randn(batch, NUM_BONES, 3, generator=generator, device=device)
        frames = frames @ axis_angle_to_matrix(math.radians(BANK_JITTER_DEG) * jitter)
        # Motion capture has no fingers: they take the random poses' curls.
        frames[:, FINGER_BONES] = rot[:, FINGER_BONES]
        out = torch.where((kind == 3)[:, None, None, None], frames, out)
    return out, kind
