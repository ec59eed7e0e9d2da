"""glTF / GLB / VRM node animations as motions :func:`splatrig.retarget.retarget` accepts.

A skinned file's animation is sampled at a fixed rate into world joint frames (the node
hierarchy above the skeleton baked in, scale removed from the rotations); the skin's
bind pose is the ``"rest"`` pose. Joints are matched to Mixamo-52 by
:func:`splatrig.evaluation.bone_map.map_bones` (Mixamo, Unreal, Rigify, VRM humanoid and
the hand-written maps it knows).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

import numpy as np

from .errors import SplatrigError
from .joint_clip import NamedJoints
from .skeleton import BONE_NAMES

#: File suffixes read by :func:`load_gltf_motion`.
GLTF_SUFFIXES = (".glb", ".gltf", ".vrm")


def _rotation_part(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) nearest rotations (polar decomposition) of scaled rotation matrices."""
    u, _, vt = np.linalg.svd(m)
    r = u @ vt
    flip = np.linalg.det(r) < 0
    u[flip, :, -1] *= -1
    return np.where(flip[..., None, None], u @ vt, r)


@dataclass
class NodeMotion(NamedJoints):
    """One sampled glTF animation of a skinned character (file axes and units).

    Attributes:
        names: (J,) joint names; parents: (J,) parent joint, -1 for roots.
        world: (F, J, 4, 4) float64 world frame of each joint per frame (unit rotations).
        rest: (J, 4, 4) float64 world frame of each joint in the bind pose.
        frame_time: seconds per frame.
        mixamo_map: Mixamo bone name -> joint name.
        path: the file; animation: the animation's name.
    """

    names: list[str]
    parents: np.ndarray
    world: np.ndarray
    rest: np.ndarray
    frame_time: float
    mixamo_map: dict[str, str] = field(default_factory=dict)
    path: str = ""
    animation: str = ""

    @property
    def num_frames(self) -> int:
        return int(self.world.shape[0])

    def world_transforms(self) -> np.ndarray:
        """(F, J, 4, 4) world joint frames."""
        return self.world

    def rest_transforms(self) -> np.ndarray:
        """(J, 4, 4) bind-pose world joint frames."""
        return self.rest


def load_gltf_motion(path: str | os.PathLike, animation: int | str = 0, fps: float = 30.0) -> NodeMotion:
    """Sample animation ``animation`` (index or name) of a skinned glTF/GLB/VRM at ``fps``."""
    from .evaluation.bone_map import map_bones
    from .evaluation.gltf_skin import load_skinned

    character = load_skinned(path)
    names = [a.name for a in character.animations]
    if not names:
        raise SplatrigError("the file has no animations", path)
    if isinstance(animation, str) and not animation.isdigit():
        if animation not in names:
            raise SplatrigError(f"no animation {animation!r} (have {names})", path)
        anim = character.animations[names.index(animation)]
    elif 0 <= int(animation) < len(names):
        anim = character.animations[int(animation)]
    else:
        raise SplatrigError(f"animation index {animation} out of range 0..{len(names) - 1}", path)
    if not (np.isfinite(fps) and fps > 0):
        raise SplatrigError(f"fps must be positive, got {fps}")
    start, end = anim.duration
    times = start + np.arange(int(np.floor((end - start) * fps + 1e-6)) + 1) / fps
    world = np.stack([character.joint_world(character.node_pose(anim, float(t))) for t in times])
    rest = np.array(character.bind_world, dtype=np.float64)
    world[..., :3, :3] = _rotation_part(world[..., :3, :3])
    rest[..., :3, :3] = _rotation_part(rest[..., :3, :3])
    bones = map_bones(character)
    mixamo = {BONE_NAMES[b]: character.joint_names[j] for b, j in enumerate(bones.head_joint) if j >= 0}
    return NodeMotion(
        names=list(character.joint_names),
        parents=np.asarray(character.joint_parents, dtype=np.int64),
        world=world,
        rest=rest,
        frame_time=1.0 / fps,
        mixamo_map=mixamo,
        path=os.fspath(path),
        animation=anim.name,
    )
