import io
import json
import os
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest
import trimesh
from export_helpers import make_character, make_clip
from PIL import Image

from splatrig import SplatrigError
from splatrig import quaternion as Q
from splatrig import skeleton as S
from splatrig.export.glb import write_rigged_glb
from splatrig.export.gltf_binary import accessor_array, read_glb

TOOLS = Path(__file__).resolve().parent / "tools"


def _textured(character):
    image = Image.fromarray(np.random.default_rng(0).integers(0, 255, (8, 8, 3), dtype=np.uint8))
    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=image, baseColorFactor=[255, 200, 100, 255], metallicFactor=0.0, roughnessFactor=0.7
    )
    character.source = trimesh.Trimesh(
        character.vertices,
        character.faces,
        visual=trimesh.visual.TextureVisuals(uv=character.uv, material=material),
        process=False,
    )
    return character


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    character = _textured(make_character(seed=3))
    clip = make_clip(frames=10)
    path = tmp_path_factory.mktemp("glb") / "character.glb"
    size = write_rigged_glb(path, character.rig, character, clip)
    assert size == path.stat().st_size
    return path, character, clip


def _world_heads(nodes):
    """Joint world positions from the node hierarchy (identity rotations at rest)."""
    heads = np.zeros((S.NUM_BONES, 3))
    for b in range(S.NUM_BONES):
        parent = next((i for i in range(S.NUM_BONES) if b in nodes[i].get("children", [])), None)
        heads[b] = np.asarray(nodes[b]["translation"]) + (heads[parent] if parent is not None else 0.0)
    return heads


def test_glb_round_trip_skin_and_bind_pose(exported):
    path, character, _ = exported
    doc, binary = read_glb(path)
    nodes = doc["nodes"]
    skin = doc["skins"][0]
    assert [nodes[j]["name"] for j in skin["joints"]] == ["mixamorig:" + n for n in S.BONE_NAMES]
    heads = _world_heads(nodes)
    np.testing.assert_allclose(heads, S.TEMPLATE_HEADS, atol=1e-5)
    ibm = accessor_array(doc, binary, skin["inverseBindMatrices"])
    np.testing.assert_allclose(ibm[:, :3, 3], -S.TEMPLATE_HEADS, atol=1e-5)
    np.testing.assert_allclose(ibm[:, :3, :3], np.broadcast_to(np.eye(3), (52, 3, 3)), atol=1e-7)
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    positions = accessor_array(doc, binary, attrs["POSITION"])
    np.testing.assert_allclose(positions, character.rest_points, atol=1e-5)
    joints = accessor_array(doc, binary, attrs["JOINTS_0"]).astype(int)
    weights = accessor_array(doc, binary, attrs["WEIGHTS_0"])
    dense = np.zeros((len(joints), 52))
    np.add.at(dense, (np.arange(len(joints))[:, None], joints), weights)
    np.testing.assert_allclose(dense, character.rig.dense_weights(), atol=1e-6)
    normals = accessor_array(doc, binary, attrs["NORMAL"])
    np.testing.assert_allclose(np.linalg.norm(normals, axis=1), 1.0, atol=1e-5)


def test_glb_animation_matches_clip(exported):
    path, _, clip = exported
    doc, binary = read_glb(path)
    anim = doc["animations"][0]
    rot = {c["target"]["node"]: c["sampler"] for c in anim["channels"] if c["target"]["path"] == "rotation"}
    assert sorted(rot) == list(range(52))
    times = accessor_array(doc, binary, anim["samplers"][0]["input"])
    np.testing.assert_allclose(times, np.arange(10) / clip.fps, atol=1e-6)
    for b in (0, 7, 51):
        xyzw = accessor_array(doc, binary, anim["samplers"][rot[b]]["output"])
        wxyz = np.concatenate([xyzw[:, 3:], xyzw[:, :3]], 1)
        np.testing.assert_allclose(Q.to_matrix(wxyz), clip.local_rotations()[:, b], atol=1e-5)
    (trans,) = [c for c in anim["channels"] if c["target"]["path"] == "translation"]
    hips = accessor_array(doc, binary, anim["samplers"][trans["sampler"]]["output"])
    np.testing.assert_allclose(hips, S.TEMPLATE_HEADS[0] + clip.root_translation, atol=1e-5)


def test_glb_carries_uv_and_texture(exported):
    path, character, _ = exported
    doc, binary = read_glb(path)
    prim = doc["meshes"][0]["primitives"][0]
    uv = accessor_array(doc, binary, prim["attributes"]["TEXCOORD_0"])
    np.testing.assert_allclose(uv, np.stack([character.uv[:, 0], 1 - character.uv[:, 1]], 1), atol=1e-6)
    pbr = doc["materials"][prim["material"]]["pbrMetallicRoughness"]
    np.testing.assert_allclose(pbr["baseColorFactor"], [1.0, 200 / 255, 100 / 255, 1.0], atol=1e-6)
    image = doc["images"][doc["textures"][pbr["baseColorTexture"]["index"]]["source"]]
    view = doc["bufferViews"][image["bufferView"]]
    png = binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]
    assert png[:8] == b"\x89PNG\r\n\x1a\n"


def test_trimesh_reads_our_glb(exported):
    path, character, _ = exported
    scene = trimesh.load(path, process=False)
    (mesh,) = scene.geometry.values()
    np.testing.assert_allclose(np.asarray(mesh.vertices), character.rest_points, atol=1e-5)
    np.testing.assert_array_equal(np.asarray(mesh.faces), character.faces)
    np.testing.assert_allclose(mesh.visual.uv, character.uv, atol=1e-6)


def _validator():
    node = shutil.which("node")
    if node is None:
        pytest.skip("node is not installed (needed for the npm gltf-validator)")
    npm_root = subprocess.run(["npm", "root", "-g"], capture_output=True, text=True).stdout.strip()
    env = dict(
        os.environ, NODE_PATH=os.pathsep.join(p for p in (npm_root, os.environ.get("NODE_PATH", "")) if p)
    )
    probe = subprocess.run([node, "-e", "require('gltf-validator')"], env=env, capture_output=True)
    if probe.returncode != 0:
        pytest.skip("npm package gltf-validator is not installed (npm install -g gltf-validator)")
    return node, env


def _validate(path):
    node, env = _validator()
    out = subprocess.run(
        [node, str(TOOLS / "validate_gltf.js"), str(path)],
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    return json.loads(out.stdout)["issues"]


def test_gltf_validator_reports_no_errors(exported):
    issues = _validate(exported[0])
    bad = [m for m in issues["messages"] if m["severity"] <= 1]
    assert issues["numErrors"] == 0 and issues["numWarnings"] == 0, bad


def test_gltf_validator_on_a_real_textured_character(tmp_path):
    src = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "characters" / "cesiumman.glb"
    if not src.exists():
        pytest.skip(f"{src} is absent")
    from splatrig.mesh import load_mesh
    from splatrig.rigfile import Rig

    mesh = load_mesh(src)
    # A nearest-joint rig on the real mesh (T-pose rest = identity pose_to_rest).
    v = np.asarray(mesh.vertices)
    nearest = np.argmin(np.linalg.norm(v[:, None] - S.TEMPLATE_HEADS[None], axis=2), axis=1)
    rig = Rig(
        S.TEMPLATE_HEADS,
        S.TEMPLATE_TAILS,
        np.repeat(np.eye(4, dtype=np.float32)[None], 52, 0),
        nearest[:, None].astype(np.int32),
        np.ones((len(v), 1), np.float32),
    )
    write_rigged_glb(tmp_path / "cesium.glb", rig, mesh, make_clip(frames=5))
    issues = _validate(tmp_path / "cesium.glb")
    assert issues["numErrors"] == 0, [m for m in issues["messages"] if m["severity"] == 0]
    doc, binary = read_glb(tmp_path / "cesium.glb")
    pbr = doc["materials"][0]["pbrMetallicRoughness"]
    view = doc["bufferViews"][
        doc["images"][doc["textures"][pbr["baseColorTexture"]["index"]]["source"]]["bufferView"]
    ]
    image = Image.open(io.BytesIO(binary[view["byteOffset"] : view["byteOffset"] + view["byteLength"]]))
    assert image.size == mesh.source.visual.material.baseColorTexture.size


def test_blender_imports_52_bones_with_our_weights(exported, tmp_path):
    blender = shutil.which("blender")
    if blender is None:
        pytest.skip("blender is not installed (Debian package blender)")
    path, character, clip = exported
    dump = tmp_path / "dump.json"
    # Blender embeds the Python found first on PATH; a virtualenv/pyenv of the same
    # version would shadow the system one that holds Blender's numpy.
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "PYENV", "VIRTUAL_ENV"))}
    env["PATH"] = os.pathsep.join(
        [str(Path(blender).resolve().parent), "/usr/bin", "/bin", os.environ["PATH"]]
    )
    out = subprocess.run(
        [
            blender,
            "-b",
            "--factory-startup",
            "--python",
            str(TOOLS / "blender_dump_glb.py"),
            "--",
            str(path),
            str(dump),
        ],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    if not dump.exists() and "No module named 'numpy'" in out.stdout + out.stderr:
        pytest.skip("Blender's Python lacks numpy (Debian package python3-numpy)")
    assert dump.exists(), out.stdout[-2000:] + out.stderr[-2000:]
    d = json.loads(dump.read_text())
    names = ["mixamorig:" + n for n in S.BONE_NAMES]
    assert d["armatures"] == 1 and sorted(d["bones"]) == sorted(names)
    np.testing.assert_allclose([d["bones"][n] for n in names], S.TEMPLATE_HEADS, atol=1e-5)
    for b, n in enumerate(names):
        assert d["parents"][n] == (names[S.PARENTS[b]] if S.PARENTS[b] >= 0 else None)
    np.testing.assert_allclose(d["positions"], character.rest_points, atol=1e-5)
    dense = np.zeros((len(d["weights"]), 52))
    for i, groups in enumerate(d["weights"]):
        for name, w in groups.items():
            dense[i, names.index(name)] = w
    np.testing.assert_allclose(dense, character.rig.dense_weights(), atol=1e-5)
    assert len(d["actions"]) == 1
    # Blender plays the motion as our forward kinematics does (first and last key).
    world = S.forward_kinematics(S.TEMPLATE_HEADS, clip.local_rotations(), clip.root_translation)
    for posed, frame in zip(d["posed"], (0, clip.num_frames - 1), strict=True):
        np.testing.assert_allclose([posed[n] for n in names], world[frame, :, :3, 3], atol=1e-5)


def test_bad_inputs_raise_splatrig_error(tmp_path):
    character = make_character(seed=5)

    class Short:
        vertices, faces = character.vertices[:-1], character.faces

    with pytest.raises(SplatrigError, match="vertices"):
        write_rigged_glb(tmp_path / "a.glb", character.rig, Short)

    class BadFaces:
        vertices, faces = character.vertices, character.faces + len(character.vertices)

    with pytest.raises(SplatrigError, match="faces"):
        write_rigged_glb(tmp_path / "a.glb", character.rig, BadFaces)
    clip = make_clip(frames=4)
    clip.local_quats[1, 3] = np.nan
    with pytest.raises(SplatrigError, match="finite"):
        write_rigged_glb(tmp_path / "a.glb", character.rig, character, clip)
    assert not (tmp_path / "a.glb").exists()
    junk = tmp_path / "junk.glb"
    junk.write_bytes(b"glTF" + b"\x02\0\0\0" + b"\xff" * 20)
    with pytest.raises(SplatrigError, match="junk.glb"):
        read_glb(junk)


def test_vertex_colours_come_through(tmp_path):
    character = make_character(seed=6)
    colors = np.random.default_rng(1).integers(0, 256, (len(character.vertices), 4), dtype=np.uint8)
    character.uv = None
    character.source = trimesh.Trimesh(
        character.vertices, character.faces, vertex_colors=colors, process=False
    )
    write_rigged_glb(tmp_path / "c.glb", character.rig, character)
    doc, binary = read_glb(tmp_path / "c.glb")
    attrs = doc["meshes"][0]["primitives"][0]["attributes"]
    assert "TEXCOORD_0" not in attrs and "animations" not in doc
    np.testing.assert_array_equal(accessor_array(doc, binary, attrs["COLOR_0"]), colors)
    if shutil.which("node"):
        issues = _validate(tmp_path / "c.glb")
        assert issues["numErrors"] == 0, issues["messages"]
