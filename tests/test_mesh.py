"""Mesh input (OBJ, GLB, PLY) and the splat-or-mesh decision of load_input."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import plyfile
import pytest
import trimesh

from splatrig import Gaussians, Mesh, SplatrigError, load_input, load_mesh, save_ply
from splatrig.mesh import mesh_pieces

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
CHARACTERS = SHARED / "data" / "characters"

TETRA_V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
TETRA_F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def test_obj_with_uv(tmp_path: Path) -> None:
    text = "\n".join(
        [*(f"v {x} {y} {z}" for x, y, z in TETRA_V), *(f"vt {u} 0.5" for u in (0.0, 0.25, 0.5, 1.0))]
        + [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in TETRA_F]
    )
    (tmp_path / "tetra.obj").write_text(text + "\n")
    m = load_mesh(tmp_path / "tetra.obj")
    assert m.vertices.dtype == np.float32 and m.faces.dtype == np.int64
    assert np.array_equal(m.vertices, TETRA_V.astype(np.float32))
    assert np.array_equal(m.faces, TETRA_F)
    assert m.uv is not None and np.allclose(np.sort(m.uv[:, 0]), [0, 0.25, 0.5, 1.0])
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1, atol=1e-5)
    assert np.allclose(m.bounds, [[0, 0, 0], [1, 1, 1]]) and isinstance(m.source, trimesh.Trimesh)


def test_glb_scene_bakes_node_transforms(tmp_path: Path) -> None:
    scene = trimesh.Scene()
    shift = np.eye(4)
    shift[:3, 3] = [10, 0, 0]
    scene.add_geometry(trimesh.Trimesh(TETRA_V, TETRA_F, process=False), node_name="a")
    scene.add_geometry(trimesh.Trimesh(TETRA_V, TETRA_F, process=False), node_name="b", transform=shift)
    scene.export(tmp_path / "two.glb")
    m = load_mesh(tmp_path / "two.glb")
    assert m.vertices.shape == (8, 3) and m.faces.shape == (8, 3)
    assert np.allclose(m.bounds, [[0, 0, 0], [11, 1, 1]])
    assert m.faces.max() == 7  # the second copy's faces index its own vertices


def test_gltf_family_files_declare_their_front(tmp_path: Path) -> None:
    """glTF and VRM 1.0 face +Z by their specifications, VRM 0.x -Z; other formats say nothing."""
    from splatrig.evaluation.gltf_skin import GltfDocument

    trimesh.Trimesh(TETRA_V, TETRA_F, process=False).export(tmp_path / "t.glb")
    np.testing.assert_array_equal(load_mesh(tmp_path / "t.glb").front, [0, 0, 1])
    trimesh.Trimesh(TETRA_V, TETRA_F, process=False).export(tmp_path / "t.obj")
    assert load_mesh(tmp_path / "t.obj").front is None
    for used, front in (([], [0, 0, 1]), (["VRM"], [0, 0, -1]), (["VRMC_vrm"], [0, 0, 1])):
        (tmp_path / "d.gltf").write_text(json.dumps({"asset": {"version": "2.0"}, "extensionsUsed": used}))
        np.testing.assert_array_equal(GltfDocument(tmp_path / "d.gltf").front, front)
    if (CHARACTERS / "godette.vrm").exists():  # a real VRM 0.x file
        np.testing.assert_array_equal(load_mesh(CHARACTERS / "godette.vrm").front, [0, 0, -1])


def test_mesh_ply_is_a_mesh_and_splat_ply_is_splats(tmp_path: Path) -> None:
    trimesh.Trimesh(TETRA_V, TETRA_F, process=False).export(tmp_path / "mesh.ply")
    assert isinstance(load_input(tmp_path / "mesh.ply"), Mesh)
    save_ply(Gaussians.from_arrays(TETRA_V), tmp_path / "splats.ply")
    splats = load_input(tmp_path / "splats.ply")
    assert isinstance(splats, Gaussians) and len(splats) == 4
    trimesh.Trimesh(TETRA_V, TETRA_F, process=False).export(tmp_path / "mesh.obj")
    assert isinstance(load_input(tmp_path / "mesh.obj"), Mesh)


def test_incomplete_splat_ply_is_reported_as_splats(tmp_path: Path) -> None:
    table = np.zeros(3, dtype=[("x", "f4"), ("y", "f4"), ("z", "f4"), ("opacity", "f4")])
    plyfile.PlyData([plyfile.PlyElement.describe(table, "vertex")]).write(str(tmp_path / "half.ply"))
    with pytest.raises(SplatrigError, match="missing vertex properties"):
        load_input(tmp_path / "half.ply")


@pytest.mark.parametrize(
    ("name", "content", "problem"),
    [
        ("empty.obj", b"", "no triangles"),
        ("points.obj", b"v 0 0 0\nv 1 0 0\n", "no triangles"),
        ("garbage.glb", b"glTF\x02\x00\x00\x00garbage-garbage-garbage", "GLB"),
        ("noise.gltf", b"{ not json", "glTF"),
        ("junk.stl", b"\x00" * 10, "no triangles"),
        ("dangling.obj", b"v 0 0 0\nf 1 2 3\n", "cannot read as a mesh"),
        ("nan.obj", b"v 0 0 0\nv 1 0 0\nv nan 1 0\nf 1 2 3\n", "NaN"),
    ],
)
def test_unreadable_meshes(tmp_path: Path, name: str, content: bytes, problem: str) -> None:
    (tmp_path / name).write_bytes(content)
    with pytest.raises(SplatrigError, match=problem) as info:
        load_mesh(tmp_path / name)
    assert str(tmp_path / name) in str(info.value)


def test_point_cloud_ply(tmp_path: Path) -> None:
    trimesh.PointCloud(TETRA_V).export(tmp_path / "cloud.ply")
    with pytest.raises(SplatrigError, match="no triangles"):
        load_input(tmp_path / "cloud.ply")


def test_missing_mesh(tmp_path: Path) -> None:
    with pytest.raises(SplatrigError, match="no such file"):
        load_mesh(tmp_path / "absent.glb")


def test_skinned_glb_is_placed_in_its_bind_pose() -> None:
    """CesiumMan's skinned node sits under a Z-up node; glTF ignores a skinned node's own
    transform, so the character must stand along +Y (1.51 m), as glTF viewers show it."""
    path = CHARACTERS / "cesiumman.glb"
    if not path.exists():
        pytest.skip(f"shared character data not found at {CHARACTERS}")
    m = load_mesh(path)
    extent = m.bounds[1] - m.bounds[0]
    assert np.argmax(extent) == 1 and 1.4 < extent[1] < 1.6 and abs(m.bounds[0, 1]) < 0.01
    naive = trimesh.load_scene(path).to_mesh()  # trimesh alone bakes the Z-up node in
    assert np.argmax(naive.extents) != 1
    assert np.allclose(
        m.vertices, np.asarray(naive.vertices, np.float32) @ _rotation_x_minus_90().T, atol=1e-4
    )
    assert m.uv is not None and len(m.uv) == len(m.vertices)


def _rotation_x_minus_90() -> np.ndarray:
    """Maps CesiumMan's naive (Z-up node applied twice) frame back: (x, y, z) -> (x, -z, y)."""
    return np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], dtype=np.float32)


def test_info_command_summarises_a_mesh(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from splatrig.cli import main

    trimesh.Trimesh(TETRA_V * 2, TETRA_F, process=False).export(tmp_path / "tetra.obj")
    assert main(["info", "--json", str(tmp_path / "tetra.obj")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "mesh" and info["vertices"] == 4 and info["faces"] == 4
    assert info["extent"] == [2.0, 2.0, 2.0]


def test_mesh_ply_with_impossible_counts_is_refused_before_reading(tmp_path: Path) -> None:
    trimesh.Trimesh(TETRA_V, TETRA_F, process=False).export(tmp_path / "mesh.ply")
    data = (
        (tmp_path / "mesh.ply").read_bytes().replace(b"element vertex 4", b"element vertex 4000000000000", 1)
    )
    (tmp_path / "huge.ply").write_bytes(data)
    with pytest.raises(SplatrigError, match="truncated"):
        load_mesh(tmp_path / "huge.ply")


def test_compressed_splat_ply_is_decoded(tmp_path: Path) -> None:
    from splatrig.export.compressed_ply import write_compressed_ply

    means = np.random.default_rng(4).uniform(-1, 1, size=(600, 3)).astype(np.float32)
    write_compressed_ply(tmp_path / "c.ply", Gaussians.from_arrays(means))
    splats = load_input(tmp_path / "c.ply")
    assert isinstance(splats, Gaussians) and len(splats) == 600
    # Written in Morton order: compare sorted coordinates, within 10-bit quantisation of a chunk box.
    assert np.abs(np.sort(splats.means, axis=0) - np.sort(means, axis=0)).max() < 2.0 / 1023


def _pieces_by_search(vertices: np.ndarray, faces: np.ndarray) -> list[set[int]]:
    """The reference: a breadth-first search over triangles sharing a vertex position."""
    key = {i: tuple(p) for i, p in enumerate(vertices.tolist())}
    by_pos: dict[tuple, set[int]] = {}
    for i, k in key.items():
        by_pos.setdefault(k, set()).add(i)
    neighbours: dict[tuple, set[tuple]] = {k: set() for k in by_pos}
    for tri in faces.tolist():
        for a in tri:
            neighbours[key[a]] |= {key[b] for b in tri}
    seen: set[tuple] = set()
    out = []
    for start in by_pos:
        if start in seen:
            continue
        todo, piece = [start], set()
        seen.add(start)
        while todo:
            k = todo.pop()
            piece |= by_pos[k]
            for n in neighbours[k] - seen:
                seen.add(n)
                todo.append(n)
        out.append(piece)
    return out


def test_mesh_pieces_match_a_search_and_weld_seams():
    """Separate boxes are separate pieces; a box split along a seam (its vertices repeated
    at the same positions, as glTF stores them) stays one; a loose vertex is its own."""
    rng = np.random.default_rng(3)
    parts, offset = [], 0
    for k in range(6):
        box = trimesh.creation.box(extents=rng.uniform(0.2, 1.0, 3))
        box.apply_translation([2.0 * k, 0.0, 0.0])
        v, f = np.asarray(box.vertices), np.asarray(box.faces)
        if k % 2:  # a seam: every face gets its own copies of its corners
            v, f = v[f.ravel()], np.arange(3 * len(f)).reshape(-1, 3)
        parts.append((v, f + offset))
        offset += len(v)
    vertices = np.concatenate([v for v, _ in parts] + [[[50.0, 0.0, 0.0]]])
    faces = np.concatenate([f for _, f in parts])
    order = rng.permutation(len(faces))
    pieces = mesh_pieces(vertices, faces[order])
    assert pieces.shape == (len(vertices),) and pieces.max() + 1 == 7
    found = [set(np.flatnonzero(pieces == p).tolist()) for p in range(7)]
    assert sorted(map(sorted, found)) == sorted(map(sorted, _pieces_by_search(vertices, faces)))
