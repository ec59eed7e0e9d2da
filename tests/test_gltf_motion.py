from pathlib import Path

import numpy as np
import pytest

from splatrig import quaternion as Q
from splatrig.errors import SplatrigError
from splatrig.gltf_motion import _rotation_part, load_gltf_motion
from splatrig.retarget import _DIRECTION_CHILD, retarget, source_axes
from splatrig.skeleton import BONE_INDEX, TEMPLATE_HEADS

CHARACTERS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "characters"


def test_rotation_part_removes_scale():
    r = Q.to_matrix(Q.normalize(np.random.default_rng(0).normal(size=(6, 4))))
    scaled = r * np.array([0.01, 2.0, 3.0, 0.5, 1.0, 7.0])[:, None, None]
    np.testing.assert_allclose(_rotation_part(scaled), r, atol=1e-12)
    assert np.allclose(np.linalg.det(_rotation_part(-scaled)), 1.0)  # a mirror is not a rotation


def _need(name: str) -> Path:
    path = CHARACTERS / name
    if not path.exists():
        pytest.skip(f"shared character not found at {path}")
    return path


def test_gltf_animation_retargets_with_bone_directions():
    m = load_gltf_motion(_need("godot_mannequiny.glb"), "run_root.001", fps=30)
    assert m.num_frames == 18 and m.fps == 30 and m.mixamo_map["LeftForeArm"] == "lowerarm.l"
    clip = retarget(m, align="bones", keep_reference=True)
    world = clip.world(TEMPLATE_HEADS)[..., :3, 3]
    rest = {b: m.rest[m.index(j), :3, 3] for b, j in m.mixamo_map.items()}
    axes = source_axes(rest)  # glTF is Y-up: up stays +Y
    np.testing.assert_allclose(axes[1], [0, 1, 0], atol=1e-12)
    for bone in ("LeftArm", "LeftForeArm", "RightUpLeg", "RightLeg"):
        child = _DIRECTION_CHILD[bone]
        ours = world[:, BONE_INDEX[child]] - world[:, BONE_INDEX[bone]]
        theirs = (
            m.world[:, m.index(m.mixamo_map[child]), :3, 3] - m.world[:, m.index(m.mixamo_map[bone]), :3, 3]
        ) @ axes.T
        cos = (ours * theirs).sum(-1) / np.linalg.norm(ours, axis=-1) / np.linalg.norm(theirs, axis=-1)
        assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 2.0, bone


def test_gltf_errors():
    path = _need("godot_mannequiny.glb")
    with pytest.raises(SplatrigError, match="no animation 'moonwalk'"):
        load_gltf_motion(path, "moonwalk")
    with pytest.raises(SplatrigError, match="out of range"):
        load_gltf_motion(path, 99)


def test_cli_animates_with_a_gltf_animation(tmp_path):
    from splatrig.cli import main
    from tests.test_animate import _cli_setup

    glb = _need("godot_mannequiny.glb")
    folder, _ = _cli_setup(tmp_path, ["hero"])
    out = tmp_path / "frames"
    args = ["animate", "--motion", str(glb), "--animation", "run_root.001", "--out", str(out), "--quiet"]
    assert main([*args, str(folder / "hero.ply")]) == 0
    assert len(list(out.glob("frame_*.ply"))) == 18
