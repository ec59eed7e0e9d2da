"""Bone-heat weights (splatrig.evaluation.bone_heat) on meshes whose answer is known by symmetry."""

import numpy as np
import pytest

pytest.importorskip("scipy")
pytest.importorskip("rtree")

from splatrig.evaluation.bone_heat import _laplacian, _visible, bone_heat_weights  # noqa: E402


def tube() -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder along Z from -1 to 1 (radius 0.2), outward faces."""
    import trimesh

    mesh = trimesh.creation.cylinder(radius=0.2, height=2.0, sections=16).subdivide().subdivide()
    return np.asarray(mesh.vertices), np.asarray(mesh.faces)


def grid(lo: float, hi: float, nx: int, ny: int) -> tuple[np.ndarray, np.ndarray]:
    """A square grid in the XY-parameter plane: (nx*ny, 2) points, (F, 3) triangles whose
    normal is +Y once the parameters are laid out as (x, 0, y)."""
    g = np.stack(np.meshgrid(np.linspace(lo, hi, nx), np.linspace(lo, hi, ny), indexing="ij"), -1)
    p = (np.arange(nx - 1)[:, None] * ny + np.arange(ny - 1)[None]).ravel()
    faces = np.concatenate([np.stack([p, p + 1, p + ny], 1), np.stack([p + 1, p + ny + 1, p + ny], 1)])
    return g.reshape(-1, 2), faces


def test_laplacian_is_symmetric_and_exact_on_linear_functions():
    g, faces = grid(0.0, 1.0, 9, 7)
    rng = np.random.default_rng(0)
    inner = np.all((g > 1e-9) & (g < 1 - 1e-9), axis=1)  # the border stays straight
    g[inner] += rng.uniform(-0.02, 0.02, (inner.sum(), 2))
    verts = np.concatenate([g, np.zeros((len(g), 1))], 1)
    lap, mass = _laplacian(verts, faces)
    assert abs(lap - lap.T).max() < 1e-12
    np.testing.assert_allclose(lap @ np.ones(len(verts)), 0.0, atol=1e-12)
    # The cotangent Laplacian of a linear function vanishes at interior vertices.
    f = 0.3 * verts[:, 0] - 1.7 * verts[:, 1]
    np.testing.assert_allclose((lap @ f)[inner], 0.0, atol=1e-10)
    assert mass.sum() == pytest.approx(1.0)


def test_two_bones_split_a_tube_at_their_joint():
    verts, faces = tube()
    heads = np.array([[0.0, 0, -1], [0.0, 0, 0]])
    tails = np.array([[0.0, 0, 0], [0.0, 0, 1]])
    w = bone_heat_weights(verts, faces, heads, tails)
    np.testing.assert_allclose(w.sum(1), 1.0)
    z = verts[:, 2]
    assert (w[z < -0.4, 0] > 0.95).all() and (w[z > 0.4, 1] > 0.95).all()
    # Mirror symmetry: the weight of bone 0 at z is bone 1's at -z.
    mirror = np.argmin(np.abs(verts[:, None, :] - (verts * [1, 1, -1])[None]).sum(-1), 1)
    assert np.abs(verts[mirror] - verts * [1, 1, -1]).max() < 1e-9
    np.testing.assert_allclose(w[:, 0], w[mirror, 1], atol=1e-6)
    # Heat diffuses: the blend is smooth across the joint, not a step.
    band = np.abs(z) < 0.2
    assert ((w[band, 0] > 0.05) & (w[band, 0] < 0.95)).any()


def test_a_bone_in_front_of_the_surface_does_not_heat_it():
    """A one-sided plate facing +Y between two bones: the one in front of it is nearer but
    outside the body it bounds, so the one behind it takes it, as in Blender (a shell is
    weighted to the bone it wraps, not to a bone beside it)."""
    g, faces = grid(-0.5, 0.5, 11, 11)
    verts = np.stack([g[:, 0], np.zeros(len(g)), g[:, 1]], 1)
    normal = np.cross(verts[faces[0, 1]] - verts[faces[0, 0]], verts[faces[0, 2]] - verts[faces[0, 0]])
    assert normal[1] > 0
    heads = np.array([[-1.0, 0.2, 0.0], [-1.0, -0.3, 0.0]])
    tails = np.array([[1.0, 0.2, 0.0], [1.0, -0.3, 0.0]])
    np.testing.assert_allclose(bone_heat_weights(verts, faces, heads, tails)[:, 1], 1.0)
    # Turned over, the nearer bone is behind the plate and takes it all.
    np.testing.assert_allclose(bone_heat_weights(verts, faces[:, ::-1], heads, tails)[:, 0], 1.0)


def test_visibility_is_blocked_by_a_face():
    wall = np.array([[1.0, -1, -1], [1.0, 1, -1], [1.0, 0, 1]])
    points = np.array([[0.0, 0, 0], [0.0, 0, 0]])
    targets = np.array([[2.0, 0, 0], [0.5, 0, 0]])
    assert _visible(points, wall, np.array([[0, 1, 2]]), targets).tolist() == [False, True]
