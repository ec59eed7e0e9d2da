"""The early refusal of inputs that are not humanoid enough to rig."""

from pathlib import Path

import numpy as np
import pytest
import trimesh

import splatrig
from splatrig import skeleton as S
from splatrig.mesh import Mesh
from splatrig.model.humanoid import humanoid_fit
from splatrig.model.weights_io import DEFAULT_WEIGHTS

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


def _template_rig() -> splatrig.Rig:
    identity = np.repeat(np.eye(4)[None], 52, 0)
    return splatrig.Rig(
        S.TEMPLATE_HEADS, S.TEMPLATE_TAILS, identity, np.zeros((1, 1), np.int32), np.ones((1, 1))
    )


def _along_bones(n_per_bone: int, radius: float, seed: int = 0) -> np.ndarray:
    """Points scattered around every template bone, like a thin body around its skeleton."""
    rng = np.random.default_rng(seed)
    u = rng.random((52, n_per_bone, 1))
    on = S.TEMPLATE_HEADS[:, None] + u * (S.TEMPLATE_TAILS - S.TEMPLATE_HEADS)[:, None]
    return (on + rng.normal(scale=radius, size=on.shape)).reshape(-1, 3)


def test_a_body_around_its_skeleton_passes_and_a_ball_does_not():
    rig = _template_rig()
    body = humanoid_fit(_along_bones(80, 0.02), rig)
    assert body.ok and body.coverage == 1.0
    ball = trimesh.creation.icosphere(3, radius=0.5).vertices + [0, 1.0, 0]
    fit = humanoid_fit(ball, rig)
    assert not fit.ok and "bones" in fit.reason() and "wide" in fit.reason()
    sheet = np.random.default_rng(1).random((2000, 3)) * [1.0, 1.8, 0.001]
    assert "flat" in humanoid_fit(sheet, rig).reason()


needs_weights = pytest.mark.skipif(not Path(DEFAULT_WEIGHTS).exists(), reason="no shipped network weights")


def _mesh(tm: trimesh.Trimesh) -> Mesh:
    return Mesh(
        vertices=np.asarray(tm.vertices, np.float32),
        faces=np.asarray(tm.faces),
        normals=np.asarray(tm.vertex_normals, np.float32),
        uv=None,
        source=tm,
        path="",
    )


@needs_weights
@pytest.mark.parametrize(
    "shape",
    [
        trimesh.creation.icosphere(3),
        trimesh.creation.box((1, 1, 1)).subdivide().subdivide(),
        trimesh.creation.box((2, 2, 0.01)).subdivide().subdivide(),
    ],
    ids=["sphere", "cube", "plane"],
)
def test_non_humanoid_meshes_are_refused_with_a_reason(shape):
    with pytest.raises(splatrig.SplatrigError, match="does not look like a humanoid"):
        splatrig.rig(_mesh(shape), rest=False)
    rig, _ = splatrig.rig(_mesh(shape), rest=False, check_humanoid=False)  # the check can be skipped
    assert rig.num_points == len(shape.vertices)


@needs_weights
def test_the_bundled_character_and_a_real_one_pass():
    from splatrig.commands.demo import DEMO_CHARACTER

    splatrig.rig(DEMO_CHARACTER, rest=False)
    real = SHARED / "data" / "characters" / "cesiumman.glb"
    if not real.exists():
        pytest.skip(f"{real} absent")
    splatrig.rig(real, rest=False)


@needs_weights
def test_a_meshs_nearly_one_bone_pieces_are_bound_rigidly_unless_asked_not_to():
    """``rig`` applies :func:`rigid_pieces` to a mesh's own prediction, and only that:
    ``rigid_mesh_pieces=False`` gives the network's blends."""
    from splatrig.mesh import mesh_pieces
    from splatrig.model.postprocess import rigid_pieces

    boxes = [trimesh.creation.box((0.3, 0.3, 1.0)).subdivide() for _ in range(4)]
    for k, b in enumerate(boxes):
        b.apply_translation([0.4 * k, 0.0, 0.0])
    mesh = _mesh(trimesh.util.concatenate(boxes))
    rigid, _ = splatrig.rig(mesh, rest=False, check_humanoid=False)
    blended, _ = splatrig.rig(mesh, rest=False, check_humanoid=False, rigid_mesh_pieces=False)
    pieces = mesh_pieces(mesh.vertices, mesh.faces)
    assert pieces.max() + 1 == 4
    expect = rigid_pieces(blended.weight_indices, blended.weight_values, pieces)
    np.testing.assert_array_equal(rigid.weight_indices, expect[0])
    np.testing.assert_array_equal(rigid.weight_values, expect[1])
    # With the shipped weights one of the four boxes is nearly one bone, so the rule did act.
    assert not np.array_equal(rigid.weight_values, blended.weight_values)
