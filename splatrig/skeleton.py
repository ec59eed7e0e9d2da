"""The Mixamo-52 skeleton: bone order, tree, sides, T-pose rest, forward kinematics.

This module is the one place that defines the bone order used by every array in
splatrig: weights ``(N, 52)``, heads/tails ``(52, 3)``, transforms ``(..., 52, 4, 4)``.

Rest convention: the T-pose in the canonical frame of :mod:`splatrig.conventions`
(+Y up, facing +Z, left = +X). Every bone's rest frame is **axis-aligned** (identity
rotation, origin at the bone's head), so a local rotation of identity everywhere is
the T-pose, and local rotations of a motion are rotations *relative to the T-pose*.
"""

from __future__ import annotations

import numpy as np

from .errors import SplatrigError

MIXAMO_PREFIX = "mixamorig:"

_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _arm(side: str) -> list[tuple[str, str]]:
    bones = [
        (f"{side}Shoulder", "Spine2"),
        (f"{side}Arm", f"{side}Shoulder"),
        (f"{side}ForeArm", f"{side}Arm"),
        (f"{side}Hand", f"{side}ForeArm"),
    ]
    for finger in _FINGERS:
        parent = f"{side}Hand"
        for k in (1, 2, 3):
            name = f"{side}Hand{finger}{k}"
            bones.append((name, parent))
            parent = name
    return bones


def _leg(side: str) -> list[tuple[str, str]]:
    return [
        (f"{side}UpLeg", "Hips"),
        (f"{side}Leg", f"{side}UpLeg"),
        (f"{side}Foot", f"{side}Leg"),
        (f"{side}ToeBase", f"{side}Foot"),
    ]


_TREE: list[tuple[str, str | None]] = [
    ("Hips", None),
    ("Spine", "Hips"),
    ("Spine1", "Spine"),
    ("Spine2", "Spine1"),
    ("Neck", "Spine2"),
    ("Head", "Neck"),
    *_arm("Left"),
    *_arm("Right"),
    *_leg("Left"),
    *_leg("Right"),
]

#: Bone names without the ``mixamorig:`` prefix, in splatrig's bone order.
BONE_NAMES: tuple[str, ...] = tuple(name for name, _ in _TREE)
NUM_BONES = len(BONE_NAMES)
BONE_INDEX: dict[str, int] = {name: i for i, name in enumerate(BONE_NAMES)}
#: Parent index of each bone, -1 for the root (Hips). Parents precede children.
PARENTS: np.ndarray = np.array([-1 if p is None else BONE_INDEX[p] for _, p in _TREE], dtype=np.int64)


def _levels() -> np.ndarray:
    level = np.zeros(NUM_BONES, dtype=np.int64)
    for i in range(1, NUM_BONES):
        level[i] = level[PARENTS[i]] + 1
    return level


#: Depth of each bone in the tree (Hips = 0 … finger tips = 10): 11 kinematic levels.
LEVELS: np.ndarray = _levels()
NUM_LEVELS = int(LEVELS.max()) + 1


def _mirror_index() -> np.ndarray:
    out = np.arange(NUM_BONES)
    for i, name in enumerate(BONE_NAMES):
        for a, b in (("Left", "Right"), ("Right", "Left")):
            if name.startswith(a):
                out[i] = BONE_INDEX[b + name[len(a) :]]
    return out


#: Index of the left/right counterpart of each bone (itself for centre bones).
MIRROR: np.ndarray = _mirror_index()
#: Side of each bone: -1 right, 0 centre, +1 left.
SIDE: np.ndarray = np.array(
    [1 if n.startswith("Left") else -1 if n.startswith("Right") else 0 for n in BONE_NAMES], dtype=np.int64
)


def children(bone: int) -> list[int]:
    """Indices of the direct children of ``bone``."""
    return [int(i) for i in np.nonzero(bone == PARENTS)[0]]


def ancestors(bone: int) -> list[int]:
    """Indices from ``bone``'s parent up to the root."""
    out = []
    p = PARENTS[bone]
    while p >= 0:
        out.append(int(p))
        p = PARENTS[p]
    return out


def facing(heads: np.ndarray, up: np.ndarray) -> np.ndarray:
    """(52, 3) bone heads and (3,) unit up -> (3,) unit direction the hips face, across
    ``up`` (left thigh minus right thigh, crossed with up): the way a person looking at
    the character would say it faces, whatever its pose."""
    left = heads[BONE_INDEX["LeftUpLeg"]] - heads[BONE_INDEX["RightUpLeg"]]
    forward = np.cross(left - (left @ up) * up, up)
    return forward / np.linalg.norm(forward)


def full_name(name: str) -> str:
    """``"Hips"`` -> ``"mixamorig:Hips"``."""
    return MIXAMO_PREFIX + name


def _template() -> tuple[np.ndarray, np.ndarray]:
    """A generic adult T-pose (metres, about 1.78 m tall) in the canonical frame.

    Used where no character-specific skeleton exists yet (motion retargeting
    defaults, tests, symmetric priors). Left side is +X; the right side mirrors it.
    """
    h: dict[str, tuple[float, float, float]] = {
        "Hips": (0, 1.00, 0),
        "Spine": (0, 1.10, 0),
        "Spine1": (0, 1.22, 0),
        "Spine2": (0, 1.35, 0),
        "Neck": (0, 1.50, 0),
        "Head": (0, 1.60, 0),
        "LeftShoulder": (0.05, 1.45, 0),
        "LeftArm": (0.18, 1.45, 0),
        "LeftForeArm": (0.45, 1.45, 0),
        "LeftHand": (0.70, 1.45, 0),
        "LeftUpLeg": (0.09, 0.95, 0),
        "LeftLeg": (0.09, 0.52, 0.0),
        "LeftFoot": (0.09, 0.09, -0.02),
        "LeftToeBase": (0.09, 0.02, 0.11),
    }
    t: dict[str, tuple[float, float, float]] = {"Head": (0, 1.78, 0), "LeftToeBase": (0.09, 0.02, 0.19)}
    # Finger chains: (z offset, head x of joints 1..3, tip x), thumb angled forward/down.
    fingers = {
        "Index": (0.030, (0.790, 0.835, 0.862), 0.885),
        "Middle": (0.010, (0.795, 0.843, 0.872), 0.897),
        "Ring": (-0.010, (0.790, 0.833, 0.860), 0.882),
        "Pinky": (-0.030, (0.780, 0.812, 0.832), 0.850),
    }
    for f, (z, xs, tip) in fingers.items():
        for k, x in enumerate(xs, 1):
            h[f"LeftHand{f}{k}"] = (x, 1.45, z)
        t[f"LeftHand{f}3"] = (tip, 1.45, z)
    thumb = [(0.725, 1.435, 0.025), (0.755, 1.425, 0.050), (0.778, 1.418, 0.068), (0.798, 1.412, 0.082)]
    for k in (1, 2, 3):
        h[f"LeftHandThumb{k}"] = thumb[k - 1]
    t["LeftHandThumb3"] = thumb[3]
    t["LeftHand"] = h["LeftHandMiddle1"]
    heads = np.zeros((NUM_BONES, 3))
    for name, p in h.items():
        heads[BONE_INDEX[name]] = p
        if name.startswith("Left"):
            heads[BONE_INDEX["Right" + name[4:]]] = (-p[0], p[1], p[2])
    tails = np.zeros((NUM_BONES, 3))
    for i in range(NUM_BONES):
        name = BONE_NAMES[i]
        base = "Left" + name[5:] if name.startswith("Right") else name
        if base in t:
            p = np.array(t[base], dtype=float)
            tails[i] = p * (-1, 1, 1) if name.startswith("Right") else p
        else:
            # The tail of a chain bone is the head of its main child.
            kids = children(i)
            main = {"Hips": "Spine", "Spine2": "Neck"}.get(name)
            tails[i] = heads[BONE_INDEX[main]] if main else heads[kids[0]]
    return heads, tails


#: Template T-pose heads and tails, (52, 3) metres, canonical frame.
TEMPLATE_HEADS, TEMPLATE_TAILS = _template()


def check_bone_array(a: np.ndarray, trailing: tuple[int, ...], what: str) -> np.ndarray:
    """Raise :class:`SplatrigError` unless ``a`` is ``(..., 52, *trailing)``."""
    a = np.asarray(a)
    if (
        a.ndim < 1 + len(trailing)
        or a.shape[-1 - len(trailing)] != NUM_BONES
        or (trailing and a.shape[-len(trailing) :] != trailing)
    ):
        raise SplatrigError(
            f"{what} must have shape (..., {NUM_BONES}, {', '.join(map(str, trailing))}), got {a.shape}"
        )
    return a


def forward_kinematics(
    rest_heads: np.ndarray, local_rotations: np.ndarray, root_translation: np.ndarray | None = None
) -> np.ndarray:
    """World bone frames from rotations relative to the T-pose.

    Args:
        rest_heads: (52, 3) bone heads in the rest (T-) pose, canonical frame.
        local_rotations: (F, 52, 3, 3) rotation of each bone relative to its parent,
            expressed in the axis-aligned rest frames (identity = T-pose).
        root_translation: (F, 3) offset of the Hips head from its rest position,
            or None for zero.

    Returns:
        (F, 52, 4, 4) world frame of each bone: rotation ``G_b`` (world), origin the
        posed head. At rest this is ``[I | head]``.
    """
    rest_heads = check_bone_array(rest_heads, (3,), "rest_heads")
    local_rotations = check_bone_array(local_rotations, (3, 3), "local_rotations")
    n_frames = local_rotations.shape[0]
    world = np.zeros((n_frames, NUM_BONES, 4, 4), dtype=np.float64)
    world[..., 3, 3] = 1.0
    for b in range(NUM_BONES):
        p = PARENTS[b]
        if p < 0:
            world[:, b, :3, :3] = local_rotations[:, b]
            world[:, b, :3, 3] = rest_heads[b] + (0.0 if root_translation is None else root_translation)
        else:
            offset = rest_heads[b] - rest_heads[p]
            world[:, b, :3, :3] = world[:, p, :3, :3] @ local_rotations[:, b]
            world[:, b, :3, 3] = world[:, p, :3, 3] + world[:, p, :3, :3] @ offset
    return world


def skinning_transforms(rest_heads: np.ndarray, world: np.ndarray) -> np.ndarray:
    """(…, 52, 4, 4) transforms taking rest-pose points to the posed points of ``world``.

    ``S_b = W_b · W_b,rest⁻¹`` with ``W_b,rest = [I | rest_head_b]``.
    """
    out = world.copy()
    out[..., :3, 3] = world[..., :3, 3] - np.einsum("...bij,bj->...bi", world[..., :3, :3], rest_heads)
    return out
