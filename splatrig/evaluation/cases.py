"""Ground-truth test cases built from real rigged characters.

For each character: its bind pose; the character posed by frames of its own
animations (skinned with the file's own LBS skin); and the bind pose as Gaussian
splats (through the factory's mesh→splat conversion, when it exists).

Ground truth of a case, all Mixamo-52 (see :mod:`.bone_map`):

* heads/tails in the input's frame, ``present`` mask, folded weights per point;
* ``pose_to_rest`` per bone, input pose → **canonical T-pose** (+Y up, facing +Z,
  left = +X): the bind pose is turned about +Y to face +Z, then the arms (Arm,
  ForeArm, Hand) are rotated about their heads to lie along ±X — so A-pose
  characters get the rotations that bring their arms horizontal;
* the rest-pose (T-pose) points and rest heads that the metrics compare against.

Case kinds: ``bind``, ``posed`` (mesh) and ``splats``, ``posed_splats`` (the same
poses as factory splats).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..gaussians import Gaussians
from ..quaternion import from_axis_angle, to_matrix
from ..skeleton import BONE_INDEX, BONE_NAMES, NUM_BONES, PARENTS
from .bone_map import BoneMap, bind_skeleton, ground_truth_weights, map_bones, nearest_present
from .gltf_skin import SkinnedCharacter
from .metrics import local_shape_diameter
from .skinning import lbs, transform_points

#: Bones straightened along ±X to bring a bind pose to the T-pose, parents first.
STRAIGHTENED = tuple(f"{s}{b}" for s in ("Left", "Right") for b in ("Arm", "ForeArm", "Hand"))


@dataclass
class Case:
    """One input with its ground truth. N points; shapes (52, ...) are Mixamo-52.

    Attributes:
        name: ``"<character>/<kind>[:<detail>]"``; ``kind`` is bind, posed, splats or posed_splats.
        points: (N, 3) input points (mesh vertices or splat centres), input frame.
        faces: (F, 3) triangles for mesh inputs, None for splats.
        gaussians: the splats for splat inputs, else None.
        heads, tails: (52, 3) ground-truth bones in the input frame (NaN where absent).
        present: (52,) bones the character has.
        weights: (N, 52) ground-truth weights (extra joints folded).
        pose_to_rest: (52, 4, 4) input pose → canonical T-pose per bone.
        rest_points: (N, 3) the ground-truth T-pose points (canonical frame).
        rest_heads: (52, 3) T-pose heads (canonical; absent bones get their parent's).
        tolerance: (52,) local shape diameter τ of each present joint (NaN where absent).
        height: the character's bind-pose height (the normaliser of every distance).
        front: (3,) the way the file's format says the character faces (mesh cases, which
            are the file; :attr:`~splatrig.mesh.Mesh.front`), None for splats.
    """

    name: str
    points: np.ndarray
    faces: np.ndarray | None
    gaussians: Gaussians | None
    heads: np.ndarray
    tails: np.ndarray
    present: np.ndarray
    weights: np.ndarray
    pose_to_rest: np.ndarray
    rest_points: np.ndarray
    rest_heads: np.ndarray
    tolerance: np.ndarray
    height: float
    front: np.ndarray | None = None

    @property
    def kind(self) -> str:
        return self.name.split("/", 1)[1].split(":", 1)[0]


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) the smallest rotation taking direction ``a`` to direction ``b``."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    if s < 1e-12:
        if np.dot(a, b) > 0:
            return np.eye(3)
        axis = np.cross(a, np.eye(3)[np.argmin(np.abs(a))])
    return to_matrix(from_axis_angle(axis, np.arctan2(s, np.dot(a, b))))


def _about(point: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """(4, 4) rotation about ``point``."""
    m = np.eye(4)
    m[:3, :3] = rotation
    m[:3, 3] = point - rotation @ point
    return m


def fill_absent(heads: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(52, 3) ``heads`` with each absent bone at its nearest present ancestor's head.

    Forward kinematics needs all 52 heads; an absent bone never rotates, so where
    it sits does not move anything.
    """
    out = np.array(heads, dtype=np.float64, copy=True)
    for b in range(NUM_BONES):
        if not present[b]:
            out[b] = out[nearest_present(b, present)]
    return out


def canonical_from_bind(heads: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(4, 4) rotation about +Y turning the character to face +Z (its left to +X).

    Left is read from the thighs (or the arms when a rig lacks thighs).
    """
    for a, b in (("LeftUpLeg", "RightUpLeg"), ("LeftArm", "RightArm")):
        if present[BONE_INDEX[a]] and present[BONE_INDEX[b]]:
            left = heads[BONE_INDEX[a]] - heads[BONE_INDEX[b]]
            break
    else:
        left = np.array([1.0, 0.0, 0.0])
    m = np.eye(4)
    m[:3, :3] = to_matrix(from_axis_angle(np.array([0.0, 1.0, 0.0]), np.arctan2(left[2], left[0])))
    return m


def t_pose_transforms(heads: np.ndarray, tails: np.ndarray, present: np.ndarray) -> np.ndarray:
    """(52, 4, 4) canonical-frame maps bringing a (canonical) bind pose to the T-pose.

    Each bone in :data:`STRAIGHTENED` is rotated about its (already moved) head so that
    it points along +X (left) or −X (right); every other bone follows its parent.
    """
    out = np.tile(np.eye(4), (NUM_BONES, 1, 1))
    straight = {BONE_INDEX[n] for n in STRAIGHTENED}
    for b in range(NUM_BONES):
        parent = out[PARENTS[b]] if b > 0 else np.eye(4)
        out[b] = parent
        if b in straight and present[b]:
            direction = parent[:3, :3] @ (tails[b] - heads[b])
            if np.linalg.norm(direction) > 0:
                target = np.array([1.0 if BONE_NAMES[b].startswith("Left") else -1.0, 0.0, 0.0])
                out[b] = (
                    _about(transform_points(parent, heads[b]), _rotation_between(direction, target)) @ parent
                )
    return out


@dataclass
class CharacterTruth:
    """Bind-pose ground truth of one character, shared by its cases."""

    character: SkinnedCharacter
    bone_map: BoneMap
    weights: np.ndarray  # (V, 52)
    heads: np.ndarray  # (52, 3) bind, world
    tails: np.ndarray
    bind_to_rest: np.ndarray  # (52, 4, 4) bind world -> canonical T-pose

    @property
    def name(self) -> str:
        return self.character.path.stem


def character_truth(character: SkinnedCharacter, bone_map: BoneMap | None = None) -> CharacterTruth:
    """Map the character to Mixamo-52 and work out its bind → T-pose transforms."""
    bone_map = bone_map or map_bones(character)
    weights = ground_truth_weights(character, bone_map)
    heads, tails = bind_skeleton(character, bone_map, weights)
    present = bone_map.present
    canon = canonical_from_bind(heads, present)
    t = t_pose_transforms(transform_points(canon, heads), transform_points(canon, tails), present)
    return CharacterTruth(character, bone_map, weights, heads, tails, t @ canon)


def _bone_joint_transforms(truth: CharacterTruth, joint_maps: np.ndarray) -> np.ndarray:
    """(52, 4, 4) per Mixamo bone, the (J, 4, 4) map of its head joint (absent: nearest parent's)."""
    present = truth.bone_map.present
    return np.stack(
        [joint_maps[truth.bone_map.head_joint[nearest_present(b, present)]] for b in range(NUM_BONES)]
    )


def make_case(
    truth: CharacterTruth,
    name: str,
    points: np.ndarray,
    faces: np.ndarray | None,
    weights: np.ndarray,
    bind_points: np.ndarray,
    bind_to_input: np.ndarray,
    gaussians: Gaussians | None = None,
    tolerance_mesh: tuple[np.ndarray, np.ndarray] | None = None,
) -> Case:
    """Assemble a :class:`Case` from posed points and the bind→input maps (52, 4, 4)."""
    present = truth.bone_map.present
    heads = np.where(present[:, None], transform_points(bind_to_input, truth.heads), np.nan)
    tails = np.where(present[:, None], transform_points(bind_to_input, truth.tails), np.nan)
    pose_to_rest = truth.bind_to_rest @ np.linalg.inv(bind_to_input)
    rest_heads = fill_absent(transform_points(truth.bind_to_rest, truth.heads), present)
    verts, tris = tolerance_mesh if tolerance_mesh is not None else (points, faces)
    axes = tails - heads
    short = ~(np.linalg.norm(axes, axis=1) > 1e-9 * truth.character.height)
    axes[short] = [0.0, 1.0, 0.0]
    tol = np.full(NUM_BONES, np.nan)
    found = local_shape_diameter(verts, tris, heads[present], axes[present], fallback=np.nan)
    found[~np.isfinite(found)] = (
        np.nanmedian(found) if np.isfinite(found).any() else 0.05 * truth.character.height
    )
    tol[present] = found
    return Case(
        name=name,
        points=points,
        faces=faces,
        gaussians=gaussians,
        heads=heads,
        tails=tails,
        present=present.copy(),
        weights=weights,
        pose_to_rest=pose_to_rest,
        rest_points=lbs(weights, truth.bind_to_rest, bind_points),
        rest_heads=rest_heads,
        tolerance=tol,
        height=truth.character.height,
        front=truth.character.front if gaussians is None else None,
    )


def bind_case(truth: CharacterTruth) -> Case:
    """The character in its own bind pose, as a mesh."""
    c = truth.character
    identity = np.tile(np.eye(4), (NUM_BONES, 1, 1))
    return make_case(truth, f"{truth.name}/bind", c.vertices, c.faces, truth.weights, c.vertices, identity)


def animation_frames(character: SkinnedCharacter, animations: int, frames: int) -> list[tuple[int, float]]:
    """(animation index, time) pairs: ``frames`` evenly inside each of the first ``animations``."""
    out = []
    for a, anim in enumerate(character.animations[:animations]):
        t0, t1 = anim.duration
        if t1 <= t0:
            continue
        out += [(a, t0 + (t1 - t0) * (k + 1) / (frames + 1)) for k in range(frames)]
    return out


def _pose(truth: CharacterTruth, animation: int, time: float) -> tuple[str, np.ndarray, np.ndarray]:
    """(label, posed vertices (V, 3), bind→posed maps (52, 4, 4)) of one animation frame."""
    c = truth.character
    anim = c.animations[animation]
    joint_world = c.joint_world(c.node_pose(anim, time))
    return (
        f"{anim.name}@{time:.2f}s",
        c.skin(joint_world),
        _bone_joint_transforms(truth, c.bind_transforms(joint_world)),
    )


def posed_case(truth: CharacterTruth, animation: int, time: float) -> Case:
    """The character posed by its own animation at ``time`` (the file's LBS skin)."""
    c = truth.character
    label, points, bind_to_input = _pose(truth, animation, time)
    return make_case(
        truth, f"{truth.name}/posed:{label}", points, c.faces, truth.weights, c.vertices, bind_to_input
    )


def splat_case(
    truth: CharacterTruth,
    animation: int | None = None,
    time: float = 0.0,
    num_splats: int = 20000,
    seed: int = 0,
) -> Case | None:
    """The bind pose (or an animation frame) as capture-like splats from the factory.

    The mesh is sampled (2× oversampled, as the factory's ``splatify`` expects); each
    sample takes the barycentric ground-truth weights and bind position of its spot,
    which the factory carries through for the splats it keeps (uneven density,
    interior splats); ``mesh_to_splats`` packs them. Floaters are left out: they have
    no ground truth. Returns None when the factory's splat module is not available.
    """
    try:
        import torch

        from ..factory import splats as factory_splats
    except ImportError:
        return None
    import trimesh

    c = truth.character
    identity = np.tile(np.eye(4), (NUM_BONES, 1, 1))
    label, posed, bind_to_input = (
        ("", c.vertices, identity) if animation is None else _pose(truth, animation, time)
    )
    bind_mesh = trimesh.Trimesh(c.vertices, c.faces, process=False)
    posed_mesh = trimesh.Trimesh(posed, c.faces, process=False)
    _, tri, bary = trimesh.sample.sample_surface(
        posed_mesh, 2 * num_splats, seed=seed, return_barycentric=True
    )
    corner = c.faces[tri]

    def batch(a: np.ndarray) -> torch.Tensor:
        return torch.as_tensor(np.asarray(a, dtype=np.float32))[None]

    dq = np.zeros((NUM_BONES, 8))
    dq[:, 0] = 1.0
    # splatify copies the factory's per-character labels through; we have none of them.
    sample = {k: torch.zeros(1) for k in getattr(factory_splats, "_PER_CHARACTER", ())}
    sample |= {
        "points": batch(np.einsum("nk,nkd->nd", bary, posed[corner])),
        "normals": batch(posed_mesh.face_normals[tri]),
        "weights": batch(np.einsum("nk,nkb->nb", bary, truth.weights[corner])),
        "rest_points": batch(np.einsum("nk,nkd->nd", bary, c.vertices[corner])),
        "rest_normals": batch(bind_mesh.face_normals[tri]),
        "part": torch.zeros((1, len(tri)), dtype=torch.long),
        "input_scale": torch.ones(1),
        "surface_area": torch.tensor([float(bind_mesh.area)]),
        "canonical_from_input": batch(np.eye(4)),
        "pose_to_rest_dq": batch(dq),
    }
    try:
        out = factory_splats.splatify(sample, num_splats, seed=seed, floater_share=0.0)
        gaussians = factory_splats.mesh_to_splats(out)
    except (KeyError, TypeError, ValueError, RuntimeError):
        return None
    w = np.clip(out["weights"][0].double().numpy(), 0.0, None)
    w /= w.sum(1, keepdims=True)
    name = f"{truth.name}/splats" if animation is None else f"{truth.name}/posed_splats:{label}"
    return make_case(
        truth,
        name,
        np.asarray(gaussians.means, dtype=np.float64),
        None,
        w,
        out["rest_points"][0].double().numpy(),
        bind_to_input,
        gaussians=gaussians,
        tolerance_mesh=(posed, c.faces),
    )
