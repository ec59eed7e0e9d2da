"""Retarget a BVH motion onto splatrig's Mixamo-52 skeleton.

The method works on **world rotations**, so source joints between mapped ones (CMU's
``LHipJoint``/``LowerBack``/``Neck1``, MakeHuman's twist and ``__`` helper joints) fold
into the chain by construction:

1. Map Mixamo bones to source joints by name (CMU cgspeed, both MakeHuman skeletons,
   Mixamo names with any prefix, or a user map). Unmapped bones (e.g. CMU fingers)
   keep identity local rotations, i.e. they follow their parent rigidly.
2. Pick a reference pose: a frame (CMU's frame 0 is a T-pose) or ``"rest"`` (all
   rotations zero: the bind pose MakeHuman's clips are authored against; a glTF skin's
   bind pose); ``"auto"`` takes whichever of frame 0 and rest is closer to a T-pose.
   A reference frame 0 the capture jumps away from is dropped from the output.
3. Detect the source's axes in the reference pose: up = hips → head snapped to the
   nearest file axis (so Y-up and Z-up files both work), left = right → left hip and
   shoulder (heading kept), forward = left × up. ``C`` maps file axes to canonical.
4. For mapped bone b with source joint j: ``G_b(f) = C · R_j(f) · R_j(ref)⁻¹ · Cᵀ · A_b``,
   the source's world rotation relative to the reference pose, expressed in the
   canonical frame. With ``align="tpose"`` ``A_b = I``, so the reference pose *is* our
   T-pose; with ``align="bones"`` ``A_b`` is the swing taking our T-pose bone direction to
   the source's reference-pose bone direction (use it for A-pose references).
   Local rotations are ``G_parent⁻¹ · G_b``.
5. The root translation is the source hips' displacement from the reference, in
   canonical axes, scaled by (target leg length / source leg length); ``in_place``
   removes its horizontal part.

All rotations are relative to the T-pose, as :mod:`splatrig.skeleton` defines.
"""

from __future__ import annotations

import math
import re
import warnings
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from . import quaternion as quat
from .bvh import Motion
from .errors import SplatrigError
from .gltf_motion import NodeMotion
from .skeleton import BONE_INDEX, BONE_NAMES, NUM_BONES, PARENTS, TEMPLATE_HEADS, forward_kinematics

_LIMB = ("Shoulder", "Arm", "ForeArm", "Hand", "UpLeg", "Leg", "Foot", "ToeBase")
_FINGERS = ("Thumb", "Index", "Middle", "Ring", "Pinky")


def _sided(pattern: Mapping[str, str], sides: Mapping[str, str]) -> dict[str, str]:
    """Expand ``{"Arm": "{s}UpArm"}`` over sides ``{"Left": "L", …}``."""
    return {f"{side}{bone}": src.format(s=s) for side, s in sides.items() for bone, src in pattern.items()}


#: Mixamo bone -> CMU (cgspeed BVH conversion) joint.
CMU_MAP: dict[str, str] = {
    "Hips": "Hips",
    "Spine": "LowerBack",
    "Spine1": "Spine",
    "Spine2": "Spine1",
    "Neck": "Neck",
    "Head": "Head",
    **_sided({b: "{s}" + b for b in _LIMB}, {"Left": "Left", "Right": "Right"}),
}

#: Mixamo bone -> MakeHuman "game"/MHX-style skeleton (75 joints, ``UpArm_L`` …).
MAKEHUMAN_OLD_MAP: dict[str, str] = {
    "Hips": "Root",
    "Spine": "Spine1",
    "Spine1": "Spine2",
    "Spine2": "Spine3",
    "Neck": "Neck",
    "Head": "Head",
    **_sided(
        {
            "Shoulder": "Clavicle_{s}",
            "Arm": "UpArm_{s}",
            "ForeArm": "LoArm_{s}",
            "Hand": "Hand_{s}",
            "UpLeg": "UpLeg_{s}",
            "Leg": "LoLeg_{s}",
            "Foot": "Foot_{s}",
            "ToeBase": "Toe_{s}",
            **{f"Hand{f}{k}": f"{f}{k}_{{s}}" for f in _FINGERS for k in (1, 2, 3)},
        },
        {"Left": "L", "Right": "R"},
    ),
}

#: Mixamo bone -> MakeHuman default skeleton (163/173 joints, ``upperarm01.L`` …).
MAKEHUMAN_MAP: dict[str, str] = {
    "Hips": "root",
    "Spine": "spine04",
    "Spine1": "spine02",
    "Spine2": "spine01",
    "Neck": "neck01",
    "Head": "head",
    **_sided(
        {
            "Shoulder": "clavicle.{s}",
            "Arm": "upperarm01.{s}",
            "ForeArm": "lowerarm01.{s}",
            "Hand": "wrist.{s}",
            "UpLeg": "upperleg01.{s}",
            "Leg": "lowerleg01.{s}",
            "Foot": "foot.{s}",
            "ToeBase": "toe3-1.{s}",
            **{f"Hand{f}{k}": f"finger{i}-{k}.{{s}}" for i, f in enumerate(_FINGERS, 1) for k in (1, 2, 3)},
        },
        {"Left": "L", "Right": "R"},
    ),
}

NAME_MAPS: dict[str, dict[str, str]] = {
    "cmu": CMU_MAP,
    "makehuman": MAKEHUMAN_MAP,
    "makehuman-old": MAKEHUMAN_OLD_MAP,
}
#: Joints that identify a naming scheme (CMU and Mixamo share many names).
SIGNATURES: dict[str, tuple[str, ...]] = {
    "cmu": ("LHipJoint", "RHipJoint", "LowerBack"),
    "makehuman": ("spine05", "upperarm01.L"),
    "makehuman-old": ("UpArm_L", "LoArm_L"),
}

#: Bones a usable map must cover (the limbs' main chains and the torso ends).
REQUIRED = (
    "Hips",
    "Head",
    *[f"{s}{b}" for s in ("Left", "Right") for b in _LIMB if b not in ("Shoulder", "ToeBase")],
)

_MIXAMO_NAME = re.compile(r"^(?:.*[:|])?(?:mixamorig\d*_?)?(?P<bone>[A-Za-z0-9]+)$")

#: Mixamo bone -> the child whose head gives its direction (for the T-pose test and swings).
_DIRECTION_CHILD: dict[str, str] = {
    "Spine": "Spine1",
    "Spine1": "Spine2",
    "Spine2": "Neck",
    "Neck": "Head",
    **_sided(
        {
            "Shoulder": "{s}Arm",
            "Arm": "{s}ForeArm",
            "ForeArm": "{s}Hand",
            "Hand": "{s}HandMiddle1",
            "UpLeg": "{s}Leg",
            "Leg": "{s}Foot",
            "Foot": "{s}ToeBase",
            **{f"Hand{f}{k}": f"{{s}}Hand{f}{k + 1}" for f in _FINGERS for k in (1, 2)},
        },
        {"Left": "Left", "Right": "Right"},
    ),
}


@dataclass
class Clip:
    """A motion on the Mixamo-52 skeleton, ready for :func:`splatrig.skeleton.forward_kinematics`.

    Attributes:
        local_quats: (F, 52, 4) float64 unit quaternions (w, x, y, z), each bone's
            rotation relative to its parent in the T-pose rest frames.
        root_translation: (F, 3) float64 Hips displacement from its rest position,
            canonical frame, in the target skeleton's units.
        fps: frames per second.
        source: where the motion came from (file name).
    """

    local_quats: np.ndarray
    root_translation: np.ndarray
    fps: float
    source: str = ""

    def __post_init__(self) -> None:
        f = self.local_quats.shape[0]
        if self.local_quats.shape != (f, NUM_BONES, 4) or self.root_translation.shape != (f, 3):
            raise SplatrigError(
                f"clip arrays have shapes {self.local_quats.shape} and {self.root_translation.shape}, "
                f"expected (F, {NUM_BONES}, 4) and (F, 3)",
                self.source or None,
            )
        if f == 0:
            raise SplatrigError("the clip has no frames (check the frame range)", self.source or None)

    @property
    def num_frames(self) -> int:
        return int(self.local_quats.shape[0])

    def local_rotations(self) -> np.ndarray:
        """(F, 52, 3, 3) local rotation matrices."""
        return quat.to_matrix(self.local_quats)

    def world(self, rest_heads: np.ndarray) -> np.ndarray:
        """(F, 52, 4, 4) world bone frames on a skeleton with T-pose heads ``rest_heads``."""
        return forward_kinematics(rest_heads, self.local_rotations(), self.root_translation)

    def select(self, start: int = 0, stop: int | None = None, stride: int = 1) -> Clip:
        """Frames ``start:stop:stride`` (fps divided by ``stride``)."""
        if stride < 1:
            raise SplatrigError(f"stride must be >= 1, got {stride}")
        sl = slice(start, stop, stride)
        return Clip(self.local_quats[sl], self.root_translation[sl], self.fps / stride, self.source)

    def resample(self, fps: float) -> Clip:
        """The clip at ``fps``: rotations slerped, root translation lerped, same duration."""
        if not (math.isfinite(fps) and fps > 0):
            raise SplatrigError(f"fps must be positive, got {fps}")
        duration = (self.num_frames - 1) / self.fps
        t = np.arange(int(math.floor(duration * fps + 1e-9)) + 1) * (self.fps / fps)
        i0 = np.minimum(np.floor(t).astype(np.int64), self.num_frames - 1)
        i1 = np.minimum(i0 + 1, self.num_frames - 1)
        u = (t - i0)[:, None]
        quats = slerp(self.local_quats[i0], self.local_quats[i1], u[:, None])
        root = (1 - u) * self.root_translation[i0] + u * self.root_translation[i1]
        return Clip(quats, root, float(fps), self.source)

    def in_place(self) -> Clip:
        """The clip without horizontal root travel (canonical X and Z zeroed)."""
        root = self.root_translation.copy()
        root[:, [0, 2]] = 0.0
        return Clip(self.local_quats, root, self.fps, self.source)


def slerp(a: np.ndarray, b: np.ndarray, u: np.ndarray) -> np.ndarray:
    """Spherical interpolation of (..., 4) unit quaternions, shortest arc; ``u`` broadcasts."""
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0, -b, b)
    dot = np.clip(np.abs(dot), 0.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-6
    wa = np.where(small, 1 - u, np.sin((1 - u) * theta) / np.where(small, 1.0, sin))
    wb = np.where(small, u, np.sin(u * theta) / np.where(small, 1.0, sin))
    return quat.normalize(wa * a + wb * b)


def mixamo_names(motion: Motion) -> dict[str, str]:
    """Mixamo bone -> joint for Mixamo-named joints with any prefix (``mixamorig:``, ``X:``)."""
    out: dict[str, str] = {}
    for name in motion.names:
        m = _MIXAMO_NAME.match(name)
        if m and m.group("bone") in BONE_INDEX and m.group("bone") not in out:
            out[m.group("bone")] = name
    return out


def detect_name_map(motion: Motion) -> tuple[str, dict[str, str]]:
    """Pick the name map that covers the clip: ``(scheme, {mixamo bone: joint})``.

    Raises :class:`SplatrigError` if no scheme covers the :data:`REQUIRED` bones.
    """
    present = set(motion.names)
    candidates = {
        k: {b: j for b, j in v.items() if j in present}
        for k, v in NAME_MAPS.items()
        if any(s in present for s in SIGNATURES[k])
    }
    # Mixamo names come last: CMU shares many of them but needs its own map.
    candidates["mixamo"] = mixamo_names(motion)
    complete = [(k, v) for k, v in candidates.items() if all(b in v for b in REQUIRED)]
    scheme, mapping = complete[0] if complete else max(candidates.items(), key=lambda kv: len(kv[1]))
    missing = [b for b in REQUIRED if b not in mapping]
    if missing:
        raise SplatrigError(
            f"cannot map this skeleton onto Mixamo-52 (closest scheme {scheme!r} lacks {missing[:6]}); "
            "pass an explicit name map",
            motion.path or None,
        )
    return scheme, mapping


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    return v / np.where(n > 1e-12, n, 1.0)


def source_axes(pos: Mapping[str, np.ndarray], path: str | None = None) -> np.ndarray:
    """(3, 3) rotation ``C`` taking the file's axes to canonical ones, from one pose.

    ``pos`` maps Mixamo bone names to the (3,) positions of their source joints.
    Up (hips → head) snaps to the nearest file axis; left comes from the hips and
    shoulders, made horizontal; forward = left × up.
    """
    up = pos["Head"] - pos["Hips"]
    if np.linalg.norm(up) < 1e-9:
        raise SplatrigError("the reference pose has the head at the hips; cannot find 'up'", path)
    axis = int(np.argmax(np.abs(up)))
    up = np.eye(3)[axis] * np.sign(up[axis])
    left = (pos["LeftUpLeg"] - pos["RightUpLeg"]) + (pos["LeftArm"] - pos["RightArm"])
    left = left - up * (left @ up)
    if np.linalg.norm(left) < 1e-9:
        raise SplatrigError("left and right joints coincide in the reference pose; cannot find 'left'", path)
    left = _unit(left)
    return np.stack([left, up, np.cross(left, up)])


def tpose_deviation(pos: Mapping[str, np.ndarray], axes: np.ndarray) -> float:
    """Largest angle (degrees) of a limb segment from its T-pose direction.

    Arms (upper and fore) should point along ±left, legs (thigh and shin) down.
    """
    worst = 0.0
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        for a, b, want in (
            ("Arm", "ForeArm", np.array([sign, 0, 0])),
            ("ForeArm", "Hand", np.array([sign, 0, 0])),
            ("UpLeg", "Leg", np.array([0, -1.0, 0])),
            ("Leg", "Foot", np.array([0, -1.0, 0])),
        ):
            d = _unit(axes @ (pos[side + b] - pos[side + a]))
            worst = max(worst, math.degrees(math.acos(float(np.clip(d @ want, -1, 1)))))
    return worst


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction ``a`` to direction ``b``."""
    a, b = _unit(a), _unit(b)
    c = float(a @ b)
    if c < -1 + 1e-9:
        perp = np.cross(a, np.eye(3)[int(np.argmin(np.abs(a)))])
        return quat.to_matrix(quat.from_axis_angle(perp, np.pi))
    q = np.concatenate([[1.0 + c], np.cross(a, b)])
    return quat.to_matrix(quat.normalize(q))


def _rotation_joint(motion: Motion | NodeMotion, src: Mapping[str, int], bone: str) -> int:
    """The source joint whose world rotation drives Mixamo ``bone``'s segment.

    That is the parent of the joint mapped to the bone's direction child (e.g. MakeHuman's
    ``upperarm02`` twist joint for ``Arm``, CMU's ``Neck1`` for ``Neck``), so the segment
    to the child is rigid in its frame; the bone's own joint when there is no such child.
    """
    head, child = src[bone], src.get(_DIRECTION_CHILD.get(bone, ""))
    if child is None or child == head:
        return head
    j = int(motion.parents[child])
    while j >= 0 and j != head:
        j = int(motion.parents[j])
    return int(motion.parents[child]) if j == head else head


def reference_is_a_jump(world: np.ndarray, min_degrees: float = 20.0, ratio: float = 5.0) -> bool:
    """Whether frame 0 of (F, B, 3, 3) world rotations is a pose the motion jumps away from.

    True when some bone turns by more than ``min_degrees`` from frame 0 to 1 and by more
    than ``ratio`` times the clip's median frame-to-frame turn (F >= 3).
    """
    if world.shape[0] < 3:
        return False
    rel = np.swapaxes(world[:-1], -1, -2) @ world[1:]
    cos = np.clip((np.trace(rel, axis1=-2, axis2=-1) - 1) / 2, -1.0, 1.0)
    turn = np.degrees(np.arccos(cos)).max(axis=1)  # (F-1,) largest bone turn per step
    return bool(turn[0] > min_degrees and turn[0] > ratio * np.median(turn[1:]))


_FEET = [BONE_INDEX[f"{s}{b}"] for s in ("Left", "Right") for b in ("Foot", "ToeBase")]


def ground_offset(
    rest_heads: np.ndarray, local_rotations: np.ndarray, root: np.ndarray, percentile: float = 10.0
) -> float:
    """Vertical root shift putting the feet on the rest floor.

    The floor is the lowest foot/toe head of the T-pose ``rest_heads``; the clip's foot
    height is the ``percentile`` of its per-frame lowest foot/toe head (so a few frames of
    a jump or a slipping foot do not decide it). Shapes: (52, 3), (F, 52, 3, 3), (F, 3).
    """
    feet = forward_kinematics(rest_heads, local_rotations, root)[:, _FEET, 1, 3].min(axis=1)
    return float(rest_heads[_FEET, 1].min() - np.percentile(feet, percentile))


def _leg_length(pos: Mapping[str, np.ndarray]) -> float:
    return 0.5 * sum(
        float(
            np.linalg.norm(pos[s + "Leg"] - pos[s + "UpLeg"])
            + np.linalg.norm(pos[s + "Foot"] - pos[s + "Leg"])
        )
        for s in ("Left", "Right")
    )


def retarget(
    motion: Motion | NodeMotion,
    rest_heads: np.ndarray = TEMPLATE_HEADS,
    *,
    name_map: Mapping[str, str] | None = None,
    reference: int | str = "auto",
    align: str = "auto",
    in_place: bool = False,
    start: int = 0,
    stop: int | None = None,
    stride: int = 1,
    fps: float | None = None,
    keep_reference: bool | None = None,
    ground: bool = True,
) -> Clip:
    """Retarget ``motion`` onto a Mixamo-52 skeleton with T-pose heads ``rest_heads``.

    Args:
        motion: a parsed BVH clip or a sampled glTF animation (any axes and units).
        rest_heads: (52, 3) target T-pose heads, canonical frame (e.g. ``rig.rest_heads``);
            they set the scale of the root translation.
        name_map: Mixamo bone name (no prefix) -> source joint name; if None, a glTF
            motion's own map or the one :func:`detect_name_map` finds.
        reference: frame index, ``"rest"`` (BVH: zero rotations, the root at its OFFSET;
            glTF: the bind pose) or ``"auto"`` (frame 0 or rest, whichever is closer to a
            T-pose).
        align: ``"tpose"`` (the reference pose maps to our T-pose), ``"bones"`` (the
            reference pose's bone directions are reproduced) or ``"auto"`` (``"tpose"`` if
            the reference is within 20° of a T-pose, else ``"bones"``).
        in_place: remove horizontal root travel.
        start, stop, stride: source frame range, applied before ``fps`` resampling;
            ``stride`` is applied after it.
        fps: resample to this rate (slerp); None keeps the source rate.
        keep_reference: whether the output keeps reference frame 0. ``None`` (default)
            drops it when it is a jump away from the motion, as in CMU's cgspeed clips,
            which start with a T-pose frame before the capture (see :func:`reference_is_a_jump`).
        ground: shift the root vertically by one constant so the feet touch the target's
            rest floor in the clip's lowest frames (:func:`ground_offset`); leg-length scaling
            alone leaves them hovering where the source bends its knees more than in its
            reference pose.

    Returns:
        A :class:`Clip` in the canonical frame.
    """
    path = motion.path or None
    if name_map is None and isinstance(motion, NodeMotion):
        name_map = motion.mixamo_map
    if name_map is None:
        _, name_map = detect_name_map(motion)
    else:
        unknown = sorted(set(name_map) - set(BONE_NAMES))
        absent = sorted(set(name_map.values()) - set(motion.names))
        if unknown or absent:
            raise SplatrigError(
                f"name map has unknown bones {unknown[:5]} / absent joints {absent[:5]}", path
            )
        missing = [b for b in REQUIRED if b not in name_map]
        if missing:
            raise SplatrigError(f"name map lacks required bones {missing[:6]}", path)
    src = {b: motion.index(j) for b, j in name_map.items()}
    rot_src = {b: _rotation_joint(motion, src, b) for b in src}

    world = motion.world_transforms()  # (F, J, 4, 4), file axes
    rest_world = motion.rest_transforms()
    frame0 = {b: world[0, j, :3, 3] for b, j in src.items()}
    rest = {b: rest_world[j, :3, 3] for b, j in src.items()}
    if reference == "auto":
        dev0 = tpose_deviation(frame0, source_axes(frame0, path))
        dev_rest = tpose_deviation(rest, source_axes(rest, path))
        reference = 0 if dev0 <= dev_rest else "rest"
    if reference == "rest":
        ref_pos, ref_rot = rest, rest_world[:, :3, :3]
    elif isinstance(reference, (int, np.integer)) and -motion.num_frames <= reference < motion.num_frames:
        ref_pos = {b: world[reference, j, :3, 3] for b, j in src.items()}
        ref_rot = world[reference, :, :3, :3]
    else:
        raise SplatrigError(
            f"reference must be 'auto', 'rest' or a frame in 0..{motion.num_frames - 1}, got {reference!r}",
            path,
        )
    axes = source_axes(ref_pos, path)
    deviation = tpose_deviation(ref_pos, axes)
    if align == "auto":
        align = "tpose" if deviation <= 20.0 else "bones"
    if align not in ("tpose", "bones"):
        raise SplatrigError(f"align must be 'auto', 'tpose' or 'bones', got {align!r}")
    if align == "tpose" and deviation > 30.0:
        warnings.warn(
            f"{motion.path}: reference pose is {deviation:.0f}° from a T-pose; consider align='bones'",
            stacklevel=2,
        )

    source_leg = _leg_length(ref_pos)
    if source_leg < 1e-9:
        raise SplatrigError("the source legs have zero length", path)

    sl = slice(start, stop)
    frames = world[sl]
    if frames.shape[0] == 0:
        raise SplatrigError(f"frame range {start}:{stop} is empty (the clip has {motion.num_frames})", path)
    correction = {b: np.eye(3) for b in BONE_NAMES}
    if align == "bones":
        for b in BONE_NAMES:  # parents first, so leaves can inherit
            child = _DIRECTION_CHILD.get(b)
            theirs = axes @ (ref_pos[child] - ref_pos[b]) if b in src and child in src else np.zeros(3)
            if np.linalg.norm(theirs) > 1e-6 * source_leg:
                ours = rest_heads[BONE_INDEX[child]] - rest_heads[BONE_INDEX[b]]
                correction[b] = _rotation_between(ours, theirs)
            elif PARENTS[BONE_INDEX[b]] >= 0:
                correction[b] = correction[BONE_NAMES[PARENTS[BONE_INDEX[b]]]]

    n_frames = frames.shape[0]
    glob = np.empty((n_frames, NUM_BONES, 3, 3))
    for b, name in enumerate(BONE_NAMES):
        if name in src:
            j = rot_src[name]
            delta = frames[:, j, :3, :3] @ ref_rot[j].T
            glob[:, b] = axes @ delta @ axes.T @ correction[name]
        else:
            glob[:, b] = glob[:, PARENTS[b]] if PARENTS[b] >= 0 else np.eye(3)
    local = glob.copy()
    local[:, 1:] = np.swapaxes(glob[:, PARENTS[1:]], -1, -2) @ glob[:, 1:]
    first = 0
    if reference == 0 and start in (0, -motion.num_frames) and keep_reference is not True:
        mapped = [BONE_INDEX[b] for b in src]
        if keep_reference is False or reference_is_a_jump(glob[:, mapped]):
            first = 1

    scale = _leg_length({b: rest_heads[BONE_INDEX[b]] for b in REQUIRED}) / source_leg
    root = scale * (frames[:, src["Hips"], :3, 3] - ref_pos["Hips"]) @ axes.T

    quats = quat.from_matrix(local[first:])
    root = root[first:]
    if ground:
        root[:, 1] += ground_offset(rest_heads, quat.to_matrix(quats), root)
    clip = Clip(quats, root, motion.fps, motion.path)
    if fps is not None:
        clip = clip.resample(fps)
    if stride != 1:
        clip = clip.select(stride=stride)
    return clip.in_place() if in_place else clip
