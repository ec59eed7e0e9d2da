"""Weight baselines, each given the ground-truth skeleton (they cannot predict one).

* :func:`nearest_bone_weights` — every point fully on its nearest bone segment;
* :func:`harmonic_weights` — libigl k-harmonic weights (k = 2) on a tetrahedral mesh
  of a **voxel-wrapped watertight proxy** (TetGen aborts on self-intersecting game
  meshes), transferred back to the input vertices by nearest point (METRICS.md);
* :func:`blender_weights` — Blender's automatic weights (bone heat), headless,
  after separating the mesh into loose parts;
* :func:`heat_weights` — splatrig's own bone heat (:mod:`.bone_heat`, which
  follows Blender's), for machines without Blender.

The optional ones raise :class:`BaselineUnavailable` when their tool is missing or
fails, so the harness can skip them cleanly.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import tempfile
from pathlib import Path

import numpy as np

from ..mesh import weld
from ..skeleton import NUM_BONES, PARENTS
from .metrics import point_segment_distance, sample_bones

#: Voxel size of the harmonic-weights proxy, as a share of the character's height.
PROXY_PITCH = 1.0 / 72
#: Seconds Blender may take for one mesh.
BLENDER_TIMEOUT = 300


class BaselineUnavailable(RuntimeError):
    """The baseline's tool is not installed or failed on this input."""


def _bones(heads: np.ndarray, tails: np.ndarray, present: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    idx = np.nonzero(present)[0]
    return idx, np.stack([heads[idx], tails[idx]], 1)


def nearest_bone_weights(
    points: np.ndarray, heads: np.ndarray, tails: np.ndarray, present: np.ndarray
) -> np.ndarray:
    """(N, 52) one-hot weights on the nearest present bone segment of each point."""
    idx, bones = _bones(heads, tails, present)
    out = np.zeros((len(points), NUM_BONES))
    for s in range(0, len(points), 8192):
        d = point_segment_distance(points[s : s + 8192], bones)
        out[np.arange(s, s + len(d)), idx[d.argmin(1)]] = 1.0
    return out


def voxel_proxy(
    vertices: np.ndarray, faces: np.ndarray, bones: np.ndarray, pitch: float
) -> tuple[np.ndarray, np.ndarray]:
    """A watertight surface around the mesh and the bones (k, 2, 3): voxelise, fill, marching cubes.

    The bones are rasterised too (dilated by two voxels), so the skeleton lies
    strictly inside the proxy even where it pokes out of a thin or open mesh.
    """
    import trimesh
    from scipy import ndimage

    mesh = trimesh.Trimesh(vertices, faces, process=False)
    skeleton = sample_bones(bones, 0.5 * pitch)
    lo = np.minimum(vertices.min(0), skeleton.min(0)) - 4 * pitch
    hi = np.maximum(vertices.max(0), skeleton.max(0)) + 4 * pitch
    shape = np.ceil((hi - lo) / pitch).astype(int) + 1

    def raster(pts: np.ndarray) -> np.ndarray:
        g = np.zeros(shape, dtype=bool)
        g[tuple(np.clip(np.round((pts - lo) / pitch).astype(int), 0, shape - 1).T)] = True
        return g

    surface = trimesh.sample.sample_surface(mesh, max(20000, int(mesh.area / pitch**2 * 4)), seed=0)[0]
    grid = raster(np.concatenate([surface, vertices]))
    grid |= ndimage.binary_dilation(raster(skeleton), iterations=2)
    grid = ndimage.binary_closing(grid, iterations=1)
    grid = ndimage.binary_fill_holes(grid)
    labels, count = ndimage.label(grid)
    if count > 1:  # keep the component holding the skeleton
        ijk = np.clip(np.round((skeleton - lo) / pitch).astype(int), 0, shape - 1)
        keep = np.bincount(labels[tuple(ijk.T)], minlength=count + 1)
        keep[0] = 0
        grid = labels == np.argmax(keep)
    import igl

    grid = np.pad(grid, 1)
    field = ndimage.gaussian_filter(grid.astype(np.float64), 0.7)
    nx, ny, nz = grid.shape
    # libigl's grid order: x fastest, then y, then z.
    gz, gy, gx = np.meshgrid(np.arange(nz), np.arange(ny), np.arange(nx), indexing="ij")
    gv = lo - pitch + pitch * np.stack([gx.ravel(), gy.ravel(), gz.ravel()], 1).astype(np.float64)
    sv, sf, _ = igl.marching_cubes(field.transpose(2, 1, 0).ravel(), gv, nx, ny, nz, 0.5)
    # Thin parts can pinch off at the iso level: keep the largest shell only.
    shells = trimesh.Trimesh(sv, sf, process=True).split(only_watertight=False)
    main = max(shells, key=lambda m: len(m.faces))
    return np.asarray(main.vertices, dtype=np.float64), np.asarray(main.faces, dtype=np.int64)


def harmonic_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    tails: np.ndarray,
    present: np.ndarray,
    height: float,
    k: int = 2,
) -> np.ndarray:
    """(V, 52) libigl k-harmonic weights through a voxel proxy; raises :class:`BaselineUnavailable`."""
    try:
        import igl
        import igl.copyleft.tetgen as tetgen
    except ImportError as e:
        raise BaselineUnavailable(f"libigl is not installed ({e})") from None
    idx, bones = _bones(heads, tails, present)
    bones = _with_length(bones, height)
    samples = np.concatenate([bones[:, 0], bones[:, 1]])
    pv, pf = voxel_proxy(vertices, faces, bones, PROXY_PITCH * height)
    # libigl wants shared joints once: C holds unique points, BE indexes them.
    joints, inverse = np.unique(np.round(samples / (1e-6 * height)), axis=0, return_inverse=True)
    inverse = inverse.ravel()
    c = np.zeros((len(joints), 3))
    c[inverse] = samples
    be = np.stack([inverse[: len(idx)], inverse[len(idx) :]], 1)
    no_points = np.zeros(0, dtype=np.int64)
    no_cage = np.zeros((0, 2), dtype=np.int64)
    try:
        vv, tt, _ = tetgen.mesh_with_skeleton(pv, pf, c, no_points, be, no_cage, 10, "pq2YQ")
        b, bc = igl.boundary_conditions(vv, tt, c, no_points, be, no_cage, np.zeros((0, 3), dtype=np.int64))
        w = igl.harmonic(vv, tt, b, bc, k)
    except (RuntimeError, ValueError) as e:
        raise BaselineUnavailable(f"libigl failed ({e})") from None
    from scipy.spatial import cKDTree

    w = np.clip(w, 0.0, None)
    out = np.zeros((len(vertices), NUM_BONES))
    out[:, idx] = w[cKDTree(vv).query(vertices)[1]]
    return out / np.maximum(out.sum(1, keepdims=True), 1e-12)


def _with_length(bones: np.ndarray, height: float) -> np.ndarray:
    """Bones (k, 2, 3) with zero-length ones (e.g. a Hips at its Spine's head) given 5 % of
    the height downwards, since both libigl and Blender need a segment."""
    bones = bones.copy()
    short = np.linalg.norm(bones[:, 1] - bones[:, 0], axis=1) < 1e-3 * height
    bones[short, 1] = bones[short, 0] - [0.0, 0.05 * height, 0.0]
    return bones


def _segments_and_welded(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    tails: np.ndarray,
    present: np.ndarray,
    height: float,
) -> tuple[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """What the bone-heat baselines share: present bone indices, their (k, 2, 3) segments with
    a length (:func:`_with_length`), and the mesh welded at UV seams (:func:`splatrig.mesh.weld`)."""
    idx, bones = _bones(heads, tails, present)
    return idx, _with_length(bones, height), weld(vertices, faces, 1e-6 * height)


def heat_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    tails: np.ndarray,
    present: np.ndarray,
    height: float,
) -> np.ndarray:
    """(V, 52) :func:`.bone_heat.bone_heat_weights` on the welded mesh; raises
    :class:`BaselineUnavailable` without scipy or rtree."""
    try:
        import rtree  # noqa: F401 (trimesh's ray queries need it)
        import scipy  # noqa: F401
    except ImportError as e:
        raise BaselineUnavailable(f"bone heat needs scipy and rtree ({e})") from None
    from .bone_heat import bone_heat_weights

    idx, bones, (welded, wfaces, inverse) = _segments_and_welded(
        vertices, faces, heads, tails, present, height
    )
    out = np.zeros((len(vertices), NUM_BONES))
    out[:, idx] = bone_heat_weights(welded, wfaces, bones[:, 0], bones[:, 1])[inverse]
    return out


def blender_weights(
    vertices: np.ndarray,
    faces: np.ndarray,
    heads: np.ndarray,
    tails: np.ndarray,
    present: np.ndarray,
    height: float,
) -> np.ndarray:
    """(V, 52) Blender bone-heat weights; raises :class:`BaselineUnavailable`.

    Vertices Blender leaves unweighted get their nearest bone (as a user would
    have to fix by hand), so every row sums to 1.
    """
    exe = shutil.which("blender")
    if exe is None:
        raise BaselineUnavailable("blender is not installed")
    idx, bones, (welded, wfaces, inverse) = _segments_and_welded(
        vertices, faces, heads, tails, present, height
    )
    parent = np.array([int(np.nonzero(idx == PARENTS[b])[0][0]) if PARENTS[b] in idx else -1 for b in idx])
    script = Path(__file__).with_name("blender_weights.py")
    with tempfile.TemporaryDirectory() as tmp:
        src, dst = os.path.join(tmp, "in.npz"), os.path.join(tmp, "out.npz")
        np.savez(
            src,
            vertices=welded,
            faces=wfaces,
            heads=bones[:, 0],
            tails=bones[:, 1],
            parents=parent,
            names=np.array([f"b{b}" for b in idx]),
        )
        try:
            # Blender finds its Python through PATH: put its own folder first so a
            # virtualenv or pyenv interpreter running this code is not picked up.
            env = dict(os.environ)
            env["PATH"] = os.path.dirname(os.path.realpath(exe)) + os.pathsep + env.get("PATH", "")
            run = subprocess.run(
                [exe, "-b", "--factory-startup", "--python", str(script), "--", src, dst],
                capture_output=True,
                text=True,
                timeout=BLENDER_TIMEOUT,
                env=env,
            )
        except subprocess.TimeoutExpired:
            raise BaselineUnavailable(f"blender took more than {BLENDER_TIMEOUT} s") from None
        if run.returncode != 0 or not os.path.exists(dst):
            raise BaselineUnavailable(f"blender failed: {(run.stderr + run.stdout).strip()[-300:]}")
        w = np.load(dst)["weights"][inverse]
    out = np.zeros((len(vertices), NUM_BONES))
    out[:, idx] = w
    empty = out.sum(1) <= 1e-9
    if empty.any():
        out[empty] = nearest_bone_weights(vertices[empty], heads, tails, present)
    return out / out.sum(1, keepdims=True)
