"""What the rigging network sees of a splat set or a mesh (:class:`~splatrig.model.infer.ShapeInput`).

* Splats: the centres with opacity above a threshold are the shape (not area-uniform:
  an even subset of them sets the normalisation and the rough skeleton); every splat gets
  weights; normals are each Gaussian's shortest axis (sign-ambiguous, oriented later from
  the coarse skeleton).
* Meshes: area-uniform surface samples with face normals are the shape; every vertex
  gets weights, with area-weighted vertex normals.
"""

from __future__ import annotations

import numpy as np

from .. import quaternion
from ..errors import SplatrigError
from ..gaussians import Gaussians
from .infer import MAX_SHAPE_POINTS, ShapeInput

OPACITY_THRESHOLD = 0.1
MIN_SHAPE_POINTS = 64


def splat_normals(g: Gaussians) -> np.ndarray:
    """(N, 3) unit shortest axis of each Gaussian (sign arbitrary)."""
    r = quaternion.to_matrix(g.unit_rotations())
    axis = np.argmin(g.log_scales, axis=1)
    return np.take_along_axis(r, axis[:, None, None].repeat(3, 1), axis=2)[..., 0].astype(np.float32)


def shape_from_gaussians(g: Gaussians, opacity_threshold: float = OPACITY_THRESHOLD) -> ShapeInput:
    """Shape points: splats more opaque than ``opacity_threshold`` (all, if too few are)."""
    if len(g) < MIN_SHAPE_POINTS:
        raise SplatrigError(f"only {len(g)} splats: too few to rig (need {MIN_SHAPE_POINTS})")
    normals = splat_normals(g)
    keep = g.opacities() > opacity_threshold
    if keep.sum() < MIN_SHAPE_POINTS:
        keep[:] = True
    return ShapeInput(g.means[keep], normals[keep], g.means, normals, oriented=False, uniform=False)


def shape_from_mesh(
    vertices: np.ndarray, faces: np.ndarray, num_samples: int = MAX_SHAPE_POINTS, seed: int = 0
) -> ShapeInput:
    """(V, 3) vertices and (F, 3) triangles -> surface samples + per-vertex queries."""
    v = np.asarray(vertices, dtype=np.float64)
    f = np.asarray(faces, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0 or f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
        raise SplatrigError(f"a mesh needs (V, 3) vertices and (F, 3) triangles, got {v.shape} and {f.shape}")
    tri = v[f]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = 0.5 * np.linalg.norm(cross, axis=1)
    if not area.sum() > 0:
        raise SplatrigError("the mesh has no surface area")
    face_n = cross / np.maximum(2 * area, 1e-30)[:, None]
    vert_n = np.zeros_like(v)
    for k in range(3):
        np.add.at(vert_n, f[:, k], cross)
    vert_n /= np.maximum(np.linalg.norm(vert_n, axis=1, keepdims=True), 1e-30)
    rng = np.random.default_rng(seed)
    pick = rng.choice(len(f), size=num_samples, p=area / area.sum())
    a, b = rng.random((2, num_samples, 1))
    flip = a + b > 1
    a, b = np.where(flip, 1 - a, a), np.where(flip, 1 - b, b)
    t = tri[pick]
    pts = t[:, 0] + a * (t[:, 1] - t[:, 0]) + b * (t[:, 2] - t[:, 0])
    return ShapeInput(
        pts.astype(np.float32),
        face_n[pick].astype(np.float32),
        v.astype(np.float32),
        vert_n.astype(np.float32),
    )
