import json

import numpy as np
import pytest
from export_helpers import make_character, make_clip, make_gaussians

from splatrig import SplatrigError
from splatrig import quaternion as Q
from splatrig import skeleton as S
from splatrig.export.rigged_splats import load_rigged_splats, write_rigged_splats
from splatrig.gaussians import save_ply


@pytest.fixture(scope="module")
def character(tmp_path_factory):
    c = make_character(seed=8, blend=False)
    path = tmp_path_factory.mktemp("rs") / "input.ply"
    save_ply(make_gaussians(len(c.vertices), seed=8, sh_degree=1, points=c.vertices), path)
    return c, path, make_clip(frames=6, seed=9)


def _posed_by_package(pkg, f):
    """DQ-skin the package's bind-pose means with its own skin and frame ``f``."""
    dq = pkg.dual_quaternions[f].astype(np.float64)[pkg.bone_indices.astype(int)]  # (N, 4, 8)
    w = pkg.bone_weights.astype(np.float64)
    pivot = dq[np.arange(len(w)), np.argmax(w, 1), :4]
    sign = np.where(np.einsum("nkc,nc->nk", dq[..., :4], pivot) < 0, -1.0, 1.0)
    b = np.einsum("nk,nkc->nc", w * sign, dq)
    b /= np.linalg.norm(b[:, :4], axis=1, keepdims=True)
    m = Q.dual_to_matrix(b)
    return np.einsum("nij,nj->ni", m[:, :3, :3], pkg.splats.means.astype(np.float64)) + m[:, :3, 3]


def test_package_reproduces_the_clip_on_the_rest_character(character, tmp_path):
    c, splats, clip = character
    sizes = write_rigged_splats(tmp_path / "c.rsplat", splats, c.rig, clip)
    pkg = load_rigged_splats(tmp_path / "c.rsplat")
    assert (tmp_path / "c.rsplat" / "splats.ply").read_bytes() == splats.read_bytes()
    assert sizes["motion.safetensors"] < 6 * 52 * 120 + 20000
    # Independent expectation: each (one-bone) vertex follows its bone's rest -> frame motion.
    world = S.forward_kinematics(S.TEMPLATE_HEADS, clip.local_rotations(), clip.root_translation)
    skin = S.skinning_transforms(S.TEMPLATE_HEADS, world)
    bone = c.rig.weight_indices[:, 0]
    for f in (0, 5):
        expected = np.einsum("nij,nj->ni", skin[f, bone, :3, :3], c.rest_points) + skin[f, bone, :3, 3]
        np.testing.assert_allclose(_posed_by_package(pkg, f), expected, atol=1e-4)
    np.testing.assert_allclose(
        Q.dual_to_matrix(pkg.dual_quaternions.astype(np.float64)), pkg.transforms, atol=1e-5
    )
    np.testing.assert_allclose(pkg.scales, 1.0, atol=1e-5)
    manifest = json.loads((tmp_path / "c.rsplat" / "manifest.json").read_text())
    assert manifest["num_frames"] == 6 and manifest["fps"] == clip.fps and manifest["sh_degree"] == 1
    assert manifest["bone_names"][0] == "mixamorig:Hips" and len(manifest["parents"]) == 52


def test_skin_matches_rig_weights(tmp_path):
    c = make_character(seed=10)
    path = tmp_path / "in.ply"
    save_ply(make_gaussians(len(c.vertices), seed=1, sh_degree=0, points=c.vertices), path)
    write_rigged_splats(tmp_path / "p.rsplat", path, c.rig, make_clip(frames=5))
    write_rigged_splats(tmp_path / "p.rsplat", path, c.rig, make_clip(frames=2))  # replaces the package
    pkg = load_rigged_splats(tmp_path / "p.rsplat")
    assert pkg.transforms.shape[0] == 2 and len(list(tmp_path.iterdir())) == 2
    dense = np.zeros((len(c.vertices), 52))
    np.add.at(dense, (np.arange(len(dense))[:, None], pkg.bone_indices.astype(int)), pkg.bone_weights)
    np.testing.assert_allclose(dense, c.rig.dense_weights(), atol=1e-3)
    assert pkg.bone_indices.dtype == np.uint8


def test_compressed_package_keeps_skin_with_its_splats(character, tmp_path):
    c, splats, clip = character
    write_rigged_splats(tmp_path / "z.rsplat", splats, c.rig, clip, compressed=True)
    pkg = load_rigged_splats(tmp_path / "z.rsplat")
    assert pkg.manifest["splats"] == "splats.compressed.ply"
    nearest = np.argmin(np.linalg.norm(pkg.splats.means[:, None] - c.vertices[None], axis=2), axis=1)
    np.testing.assert_array_equal(pkg.bone_indices[:, 0], c.rig.weight_indices[nearest, 0])


def test_bad_inputs(character, tmp_path):
    c, splats, clip = character
    other = tmp_path / "few.ply"
    save_ply(make_gaussians(10, sh_degree=0), other)
    with pytest.raises(SplatrigError, match="few.ply"):
        write_rigged_splats(tmp_path / "x.rsplat", other, c.rig, clip)
    (tmp_path / "busy").mkdir()
    (tmp_path / "busy" / "keep.txt").write_text("mine")
    with pytest.raises(SplatrigError, match="not a rigged-splats package"):
        write_rigged_splats(tmp_path / "busy", splats, c.rig, clip)
    assert (tmp_path / "busy" / "keep.txt").read_text() == "mine"
    with pytest.raises(SplatrigError, match="manifest"):
        load_rigged_splats(tmp_path / "busy")
    assert not list(tmp_path.glob(".*tmp"))


def test_package_matches_splatrig_animate_skinning(tmp_path):
    """With blended weights the package (float16 top-4 weights, DQ bones) reproduces the
    frames ``splatrig animate`` writes (Warp DQS with the rig's float32 weights)."""
    from splatrig.animate import frame_transforms
    from splatrig.gaussians import load_ply
    from splatrig.skinning import skin

    c = make_character(seed=12)
    path = tmp_path / "in.ply"
    save_ply(make_gaussians(len(c.vertices), seed=2, sh_degree=0, points=c.vertices), path)
    clip = make_clip(frames=3, seed=4)
    write_rigged_splats(tmp_path / "m.rsplat", path, c.rig, clip)
    pkg = load_rigged_splats(tmp_path / "m.rsplat")
    g = load_ply(path)
    transforms = frame_transforms(c.rig, clip).astype(np.float32)
    for f in range(3):
        ours = skin(g, (c.rig.weight_indices, c.rig.weight_values), transforms[f]).means
        np.testing.assert_allclose(_posed_by_package(pkg, f), ours, atol=2e-4)
