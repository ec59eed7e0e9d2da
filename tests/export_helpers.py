"""Synthetic rigged characters for the exporter tests (no shared data needed).

The character is built in the T-pose (a tube around every bone of the template
skeleton), weighted to each bone and its parent, then posed by known local rotations;
the rig's ``pose_to_rest`` is the exact inverse of that pose, so the rest shape and the
rest skeleton are known independently of the code under test.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from splatrig.kernels.reference import dqs_points

from splatrig import quaternion as Q
from splatrig import skeleton as S
from splatrig.gaussians import Gaussians
from splatrig.retarget import Clip
from splatrig.rigfile import Rig


@dataclass
class Character:
    rig: Rig
    rest_points: np.ndarray  # (N, 3) T-pose positions (canonical frame)
    vertices: np.ndarray  # (N, 3) input-pose positions
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray
    source: object = None


def random_rotations(rng: np.random.Generator, shape: tuple, max_angle: float) -> np.ndarray:
    """(*shape, 3, 3) rotations about random axes by up to ``max_angle`` radians."""
    q = Q.from_axis_angle(rng.normal(size=(*shape, 3)), rng.uniform(-max_angle, max_angle, size=shape))
    return Q.to_matrix(q)


def _tube(head: np.ndarray, tail: np.ndarray, rings: int, sides: int, radius: float):
    axis = tail - head
    length = max(np.linalg.norm(axis), 1e-3)
    d = axis / length
    a = np.cross(d, [0.0, 0.0, 1.0] if abs(d[2]) < 0.9 else [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(d, a)
    t = np.linspace(0.0, 1.0, rings)
    phi = np.linspace(0.0, 2 * np.pi, sides, endpoint=False)
    radial = np.cos(phi)[None, :, None] * a + np.sin(phi)[None, :, None] * b
    pts = head + t[:, None, None] * axis + radius * radial
    normals = np.broadcast_to(radial, pts.shape)
    uv = np.stack(np.broadcast_arrays(phi[None, :] / (2 * np.pi), t[:, None]), -1)
    faces = []
    for r in range(rings - 1):
        for s in range(sides):
            i0, i1 = r * sides + s, r * sides + (s + 1) % sides
            j0, j1 = i0 + sides, i1 + sides
            faces += [(i0, i1, j1), (i0, j1, j0)]
    return pts.reshape(-1, 3), normals.reshape(-1, 3), uv.reshape(-1, 2), np.array(faces), t.repeat(sides)


def make_character(
    seed: int = 0, max_angle: float = 0.6, rings: int = 4, sides: int = 6, blend: bool = True
) -> Character:
    """A tube character on the template skeleton, posed by random local rotations.

    With ``blend`` each tube is weighted to its bone and (towards its tail) its parent;
    without, every vertex follows one bone, so its rest position is known exactly."""
    rng = np.random.default_rng(seed)
    heads, tails = S.TEMPLATE_HEADS, S.TEMPLATE_TAILS
    pts, nrm, uvs, faces, idx, val = [], [], [], [], [], []
    count = 0
    for b in range(S.NUM_BONES):
        p, n, uv, f, t = _tube(heads[b], tails[b], rings, sides, 0.01 + 0.02 * rng.random())
        parent = max(int(S.PARENTS[b]), 0)
        own = np.ones_like(t) if S.PARENTS[b] < 0 or not blend else 1.0 - 0.4 * t
        idx.append(np.stack([np.full(len(p), b), np.full(len(p), parent)], 1))
        val.append(np.stack([own, 1.0 - own], 1))
        pts.append(p), nrm.append(n), uvs.append(uv), faces.append(f + count)
        count += len(p)
    rest = np.concatenate(pts)
    local = random_rotations(rng, (1, S.NUM_BONES), max_angle)
    world = S.forward_kinematics(heads, local)
    skin = S.skinning_transforms(heads, world)[0]  # rest -> input pose
    pose_to_rest = np.linalg.inv(skin)
    weights = np.concatenate(val)
    indices = np.concatenate(idx)
    posed, posed_normals = (a[0] for a in dqs_points(rest, np.concatenate(nrm), indices, weights, skin[None]))
    rig = Rig(
        heads=(skin[:, :3, :3] @ heads[:, :, None])[:, :, 0] + skin[:, :3, 3],
        tails=(skin[:, :3, :3] @ tails[:, :, None])[:, :, 0] + skin[:, :3, 3],
        pose_to_rest=pose_to_rest.astype(np.float32),
        weight_indices=indices.astype(np.int32),
        weight_values=weights.astype(np.float32),
        units="m",
        up_axis="+Y",
        source="synthetic",
    )
    return Character(rig, rest, posed, np.concatenate(faces), posed_normals, np.concatenate(uvs))


def make_clip(frames: int = 12, seed: int = 1, fps: float = 30.0) -> Clip:
    rng = np.random.default_rng(seed)
    rot = random_rotations(rng, (frames, S.NUM_BONES), 0.8)
    root = np.cumsum(rng.normal(scale=0.01, size=(frames, 3)), axis=0)
    return Clip(Q.from_matrix(rot), root, fps, "synthetic")


def make_gaussians(n: int, seed: int = 0, sh_degree: int = 3, points: np.ndarray | None = None) -> Gaussians:
    """Random splats (at ``points`` when given)."""
    rng = np.random.default_rng(seed)
    k = (sh_degree + 1) ** 2 - 1
    means = rng.normal(size=(n, 3)) if points is None else np.asarray(points)
    return Gaussians(
        means=means.astype(np.float32),
        rotations=(rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, size=(n, 1))).astype(np.float32),
        log_scales=rng.uniform(-7, -2, size=(n, 3)).astype(np.float32),
        opacity_logits=rng.uniform(-6, 6, size=n).astype(np.float32),
        sh_dc=rng.normal(scale=1.0, size=(n, 3)).astype(np.float32),
        sh_rest=rng.normal(scale=0.3, size=(n, k, 3)).astype(np.float32),
    )
