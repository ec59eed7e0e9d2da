"""The skinned glTF/VRM loader on a hand-built GLB with a known skin, and on the real characters."""

from __future__ import annotations

import json
import struct
from pathlib import Path

import numpy as np
import pytest

from splatrig.errors import SplatrigError
from splatrig.evaluation.bone_map import ground_truth_weights, map_bones, match_names
from splatrig.evaluation.gltf_skin import load_skinned
from splatrig.skeleton import BONE_INDEX

CHARACTERS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "characters"
#: Characters whose file's default node pose is not their bind pose.
SAVED_POSED = {"lumberjack"}

# Mesh space = armature space (as Blender exports): joints at Hips (0,1,0), Spine (0,2,0),
# Hair (0,3,0); the root node above the skeleton scales by 2 and moves by +1 in z.
MESH_POSITIONS = np.array([[0, 1, 0], [0, 2, 0], [1, 2, 0], [0, 3, 0]], dtype=np.float32)


def _translation(t) -> np.ndarray:
    m = np.eye(4)
    m[:3, 3] = t
    return m


def _build_glb(path: Path, extensions: dict | None = None) -> None:
    """A GLB exercising sparse positions, normalised uint8 weights, two JOINTS/WEIGHTS sets."""
    blobs: list[bytes] = []
    views: list[dict] = []
    accessors: list[dict] = []

    def view(data: bytes) -> int:
        offset = sum(len(b) for b in blobs)
        blobs.append(data + b"\0" * (-len(data) % 4))
        views.append({"buffer": 0, "byteOffset": offset, "byteLength": len(data)})
        return len(views) - 1

    def accessor(array: np.ndarray, ctype: int, kind: str, **extra) -> int:
        accessors.append(
            {"bufferView": view(array.tobytes()), "componentType": ctype, "count": len(array), "type": kind}
            | extra
        )
        return len(accessors) - 1

    base = MESH_POSITIONS.copy()
    base[2] = 0.0  # replaced by the sparse substitution below
    pos = accessor(base, 5126, "VEC3", min=[0, 0, 0], max=[1, 3, 0])
    accessors[pos]["sparse"] = {
        "count": 1,
        "indices": {"bufferView": view(np.array([2], dtype=np.uint16).tobytes()), "componentType": 5123},
        "values": {"bufferView": view(MESH_POSITIONS[2].tobytes())},
    }
    # Skin joints: 0 Hips, 1 Spine, 2 Hair. Vertex 3 has five influences over two sets.
    j0 = np.array([[0, 0, 0, 0], [0, 1, 0, 0], [1, 0, 0, 0], [0, 1, 0, 0]], dtype=np.uint8)
    w0 = np.array([[255, 0, 0, 0], [128, 127, 0, 0], [255, 0, 0, 0], [51, 51, 0, 0]], dtype=np.uint8)
    j1 = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [2, 0, 0, 0]], dtype=np.uint8)
    w1 = np.array([[0, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0], [153, 0, 0, 0]], dtype=np.uint8)
    attrs = {
        "POSITION": pos,
        "JOINTS_0": accessor(j0, 5121, "VEC4"),
        "WEIGHTS_0": accessor(w0, 5121, "VEC4", normalized=True),
        "JOINTS_1": accessor(j1, 5121, "VEC4"),
        "WEIGHTS_1": accessor(w1, 5121, "VEC4", normalized=True),
    }
    indices = accessor(np.array([0, 1, 2, 1, 3, 2], dtype=np.uint16), 5123, "SCALAR")
    ibm = np.stack([np.linalg.inv(_translation([0, y, 0])) for y in (1, 2, 3)])
    ibm_acc = accessor(ibm.transpose(0, 2, 1).astype(np.float32).reshape(3, 16), 5126, "MAT4")
    times = accessor(np.array([0.0, 1.0], dtype=np.float32), 5126, "SCALAR", min=[0], max=[1])
    s = np.sin(np.pi / 4)
    rots = accessor(np.array([[0, 0, 0, 1], [0, 0, s, s]], dtype=np.float32), 5126, "VEC4")
    doc = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": [0, 4]}],
        "nodes": [
            {"name": "Root", "scale": [2, 2, 2], "translation": [0, 0, 1], "children": [1]},
            {"name": "mixamorig:Hips", "translation": [0, 1, 0], "children": [2]},
            {"name": "mixamorig:Spine", "translation": [0, 1, 0], "children": [3]},
            {"name": "Hair", "translation": [0, 1, 0]},
            # The skinned mesh node's own transform must be ignored (glTF spec).
            {"name": "Body", "mesh": 0, "skin": 0, "translation": [5, 5, 5]},
        ],
        "meshes": [{"primitives": [{"attributes": attrs, "indices": indices}]}],
        "skins": [{"joints": [1, 2, 3], "inverseBindMatrices": ibm_acc}],
        "animations": [
            {
                "name": "bend",
                "samplers": [{"input": times, "output": rots, "interpolation": "LINEAR"}],
                "channels": [{"sampler": 0, "target": {"node": 2, "path": "rotation"}}],
            }
        ],
        "accessors": accessors,
        "bufferViews": views,
        "buffers": [{"byteLength": sum(len(b) for b in blobs)}],
    }
    if extensions:
        doc["extensions"] = extensions
    js = json.dumps(doc).encode()
    js += b" " * (-len(js) % 4)
    binary = b"".join(blobs)
    total = 12 + 8 + len(js) + 8 + len(binary)
    path.write_bytes(
        struct.pack("<III", 0x46546C67, 2, total)
        + struct.pack("<II", len(js), 0x4E4F534A)
        + js
        + struct.pack("<II", len(binary), 0x004E4942)
        + binary
    )


@pytest.fixture
def tiny(tmp_path: Path) -> Path:
    path = tmp_path / "tiny.glb"
    _build_glb(path)
    return path


def test_bind_pose_is_baked_into_world_space(tiny: Path) -> None:
    c = load_skinned(tiny)
    # World = Root (scale 2, +1 z) applied to the mesh-space positions; the mesh node's
    # own translation (5, 5, 5) plays no part. Vertex 2 came through the sparse accessor.
    expected = 2.0 * MESH_POSITIONS + [0, 0, 1]
    np.testing.assert_allclose(c.vertices, expected, atol=1e-6)
    np.testing.assert_array_equal(c.faces, [[0, 1, 2], [1, 3, 2]])
    np.testing.assert_allclose(c.bind_world[:, :3, 3], [[0, 2, 1], [0, 4, 1], [0, 6, 1]], atol=1e-6)
    assert c.joint_names == ["mixamorig:Hips", "mixamorig:Spine", "Hair"]
    np.testing.assert_array_equal(c.joint_parents, [-1, 0, 1])
    assert c.height == pytest.approx(4.0)


def test_weights_use_all_sets_and_normalised_integers(tiny: Path) -> None:
    w = load_skinned(tiny).joint_weights()
    assert w.shape == (4, 3)
    np.testing.assert_allclose(w[0], [1, 0, 0])
    np.testing.assert_allclose(w[1], [128 / 255, 127 / 255, 0])
    np.testing.assert_allclose(w[3], [0.2, 0.2, 0.6], atol=1e-9)  # 51/255, 51/255, 153/255


def test_identity_pose_reproduces_bind_and_animation_is_lbs(tiny: Path) -> None:
    c = load_skinned(tiny)
    np.testing.assert_allclose(c.skin(c.bind_world), c.vertices, atol=1e-6)
    anim = c.animations[0]
    assert anim.duration == (0.0, 1.0)
    # Spine turns 90° about z at t = 1: vertex 2 (1, 0, 0) from the Spine -> (0, 1, 0).
    posed = c.skin(c.joint_world(c.node_pose(anim, 1.0)))
    np.testing.assert_allclose(posed[2], [0, 6, 1], atol=1e-6)
    np.testing.assert_allclose(posed[0], [0, 2, 1], atol=1e-6)  # Hips only: unmoved
    # Halfway: slerp gives 45°.
    half = c.skin(c.joint_world(c.node_pose(anim, 0.5)))
    r = np.sqrt(0.5)
    np.testing.assert_allclose(half[2], [2 * r, 2 * (2 + r), 1], atol=1e-6)


def test_extra_joints_fold_into_the_nearest_mapped_ancestor(tiny: Path) -> None:
    c = load_skinned(tiny)
    bm = map_bones(c)
    assert bm.scheme == "mixamo"
    assert bm.present.sum() == 2 and bm.present[BONE_INDEX["Hips"]] and bm.present[BONE_INDEX["Spine"]]
    w = ground_truth_weights(c, bm)
    # Vertex 3: Hips 0.2, Spine 0.2 + Hair 0.6.
    assert w[3, BONE_INDEX["Spine"]] == pytest.approx(0.8)
    assert w[3, BONE_INDEX["Hips"]] == pytest.approx(0.2)
    assert w.sum() == pytest.approx(4.0)


@pytest.mark.parametrize(
    ("extension", "scheme"),
    [
        ({"VRMC_vrm": {"humanoid": {"humanBones": {"hips": {"node": 1}, "chest": {"node": 2}}}}}, "vrm"),
        (
            {
                "VRM": {
                    "humanoid": {"humanBones": [{"bone": "hips", "node": 1}, {"bone": "chest", "node": 2}]}
                }
            },
            "vrm",
        ),
    ],
)
def test_vrm_humanoid_maps(tmp_path: Path, extension: dict, scheme: str) -> None:
    path = tmp_path / "tiny.vrm"
    _build_glb(path, extension)
    bm = map_bones(load_skinned(path))
    assert bm.scheme == scheme
    # Without an upperChest, VRM's chest carries the arms: Mixamo Spine2.
    assert bm.head_joint[BONE_INDEX["Hips"]] == 0 and bm.head_joint[BONE_INDEX["Spine2"]] == 1
    assert bm.present.sum() == 2


@pytest.mark.parametrize(
    ("scheme", "name", "bone"),
    [
        ("mixamo", "mixamorig:LeftForeArm", "LeftForeArm"),
        ("mixamo", "Armature_Zombie:Hips", "Hips"),
        ("mixamo", "mixamorig:HeadTop_End", None),
        ("mixamo", "mixamorig_RightHandPinky2", "RightHandPinky2"),
        ("mixamo", "LeftUpLeg", "LeftUpLeg"),
        ("unreal", "upperarm_l", "LeftArm"),
        ("unreal", "thumb_01_r", "RightHandThumb1"),
        ("unreal", "spine_03", "Spine2"),
        ("unreal", "ball.l", "LeftToeBase"),
        ("unreal", "upperarm_twist_01_l", None),
        ("rigify", "DEF-upper_armFBXASC046L", "LeftArm"),
        ("rigify", "DEF-f_indexFBXASC04601FBXASC046R", "RightHandIndex1"),
        ("rigify", "DEF-spine.003", "Spine2"),
        ("rigify", "DEF-spine", "Hips"),
        ("rigify", "MCH-hand.L", None),
        ("rigify", "DEF-forearm.L_047", "LeftForeArm"),
        ("rigify", "DEF-forearm.L.001_048", None),
        ("rigify", "thighFBXASC046R", "RightUpLeg"),
    ],
)
def test_naming_schemes(scheme: str, name: str, bone: str | None) -> None:
    assert match_names([name], scheme)[0][0] == bone


def test_rigify_prefers_deform_bones() -> None:
    prio = [p for _, p in match_names(["DEF-hand.L", "ORG-hand.L", "hand.L"], "rigify")]
    assert prio[0] > prio[2] > prio[1]


def test_bad_files_name_the_file(tmp_path: Path) -> None:
    bad = tmp_path / "bad.glb"
    bad.write_bytes(b"glTF\x02\x00\x00\x00\xff\xff\x00\x00")
    with pytest.raises(SplatrigError, match="bad.glb"):
        load_skinned(bad)
    unskinned = tmp_path / "plain.gltf"
    unskinned.write_text(json.dumps({"asset": {"version": "2.0"}, "nodes": [{"name": "a"}]}))
    with pytest.raises(SplatrigError, match="no skinned triangle mesh"):
        load_skinned(unskinned)


def _characters() -> list[Path]:
    if not CHARACTERS.is_dir():
        return []
    return sorted(p for p in CHARACTERS.iterdir() if p.suffix in (".glb", ".vrm"))


@pytest.mark.parametrize("path", _characters(), ids=lambda p: p.name)
def test_real_character_bind_pose(path: Path) -> None:
    c = load_skinned(path)
    # Bind-pose vertices deformed by the identity pose (joints at bind) equal the mesh.
    np.testing.assert_allclose(c.skin(c.bind_world), c.vertices, atol=1e-6 * c.height)
    # Upright, feet near the floor, a human-sized aspect.
    assert c.vertices[:, 1].min() > -0.05 * c.height
    assert 0.2 * c.height < np.ptp(c.vertices[:, 0]) < 1.5 * c.height
    # Independent of the placement logic: the file's own rest node pose, skinned by the
    # glTF equation, is the bind pose for every character except the lumberjack, whose
    # file was saved in another pose (its bind pose comes from the inverse bind matrices).
    rest = c.skin(c.joint_world(c.nodes.world()))
    gap = np.abs(rest - c.vertices).max() / c.height
    if path.stem in SAVED_POSED:
        assert gap > 0.01
    else:
        assert gap < 1e-5
    bm = map_bones(c)
    for bone in ("Hips", "Head", "LeftArm", "RightForeArm", "LeftUpLeg", "RightLeg"):
        assert bm.present[BONE_INDEX[bone]], bone
    heads = c.bind_world[bm.head_joint[bm.present], :3, 3]
    assert heads[:, 1].max() <= c.vertices[:, 1].max() + 1e-6


def test_eval_command_on_the_tiny_character(tmp_path: Path, capsys) -> None:
    from splatrig.cli import main

    folder = tmp_path / "chars"
    folder.mkdir()
    _build_glb(folder / "tiny.glb")
    (folder / "broken.vrm").write_bytes(b"not a glb")
    out = tmp_path / "report.md"
    rc = main(
        [
            "eval",
            "--characters",
            str(folder),
            "--out",
            str(out),
            "--methods",
            "nearest,truth",
            "--no-splats",
            "--quiet",
        ]
    )
    assert rc == 0
    report = out.read_text()
    assert "## tiny" in report and "Posed frames: bend@0.50s." in report
    truth_rows = [line for line in report.splitlines() if line.startswith("| bind | truth |")]
    assert truth_rows and truth_rows[0].split(" | ")[2:5] == ["0.00", "0.00", "0.00"]
    assert "broken.vrm: skipped" in report
    assert main(["eval", "--characters", str(tmp_path / "none"), "--out", str(out)]) == 2
    assert "not a folder" in capsys.readouterr().err
