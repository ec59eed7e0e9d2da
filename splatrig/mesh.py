"""Triangle meshes as input: OBJ, GLB/glTF, VRM, PLY (anything trimesh reads), and
:func:`load_input`, which tells splat PLYs from mesh files.

A :class:`Mesh` is the whole file as one triangle soup in world space: scenes are
flattened with their node transforms baked in. Skinned glTF/VRM meshes are placed as
the glTF specification draws them in their bind pose (the skinned node's own transform
is ignored; the placement comes from the skin, see
:func:`splatrig.evaluation.gltf_skin.load_skinned`), which is not what a plain trimesh
scene flattening does for files such as CesiumMan.
"""

from __future__ import annotations

import base64
import copy
import io
import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import SplatrigError
from .gaussians import Gaussians, load_ply
from .ply import read_header

if TYPE_CHECKING:
    from .evaluation.gltf_skin import GltfDocument

#: Vertex properties that only a 3DGS splat PLY has.
SPLAT_PROPERTIES = ("opacity", "rot_0", "scale_0", "f_dc_0")
_GLTF_TYPES = {".glb": "glb", ".vrm": "glb", ".gltf": "gltf"}


@dataclass
class Mesh:
    """One triangle mesh in the file's frame and units.

    Attributes:
        vertices: (V, 3) float32 positions.
        faces: (F, 3) int64 triangle vertex indices.
        normals: (V, 3) float32 unit vertex normals (the file's, else area-weighted).
        uv: (V, 2) float32 texture coordinates (OpenGL convention, v up), or ``None``.
        source: the flattened ``trimesh.Trimesh`` (materials, textures, vertex colours),
            for exporters; its vertices are ``vertices``.
        path: the file it came from.
        front: (3,) the direction the character faces by its format's specification
            (:attr:`~splatrig.evaluation.gltf_skin.GltfDocument.front`: glTF +Z, VRM 0.x
            -Z), or None where the format has no such rule; the frame search's front/back
            tie-break (:func:`splatrig.rig`'s ``forward``).
    """

    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None = None
    source: Any = field(default=None, repr=False)
    path: str = ""
    front: np.ndarray | None = None

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) float32 min and max corner."""
        return np.stack([self.vertices.min(axis=0), self.vertices.max(axis=0)])


def weld(vertices: np.ndarray, faces: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Merge coincident vertices (a glTF mesh splits them along its UV and normal seams).

    Positions are compared rounded to ``tol`` (input units). Returns (unique vertices (U, 3),
    faces on them (F', 3) without the triangles that collapsed, inverse map (V,) into U).
    """
    key = np.round(vertices / tol).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    tri = inverse[faces]
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    return vertices[first], tri[keep], inverse


def mesh_pieces(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V,) int64 piece of each vertex: 0..P-1, the connected components of the triangles.

    Vertices at the same position count as one (:func:`weld`), so a piece is what a
    modeller sees as one, not one per seam patch. A vertex in no triangle is a piece of
    its own.

    Args: vertices (V, 3), faces (F, 3) int.
    """
    v = np.asarray(vertices, dtype=np.float64)
    extent = float(np.ptp(v, axis=0).max()) if len(v) else 0.0
    # To a millionth of the extent: a seam's copies are equal, rounding aside. The inverse
    # map on the original faces, so that a triangle collapsed by the welding still connects.
    tri = np.asarray(faces, dtype=np.int64)
    welded = weld(v, tri, 1e-6 * max(extent, 1e-30))[2]
    f = welded[tri]
    a, b = np.concatenate([f[:, 0], f[:, 1]]), np.concatenate([f[:, 1], f[:, 2]])
    label = np.arange(welded.max() + 1 if len(welded) else 0)
    while True:  # min-label hooking and pointer jumping: about log2 of the pieces' diameter rounds
        low = np.minimum(label[a], label[b])
        new = label.copy()
        np.minimum.at(new, label[a], low)
        np.minimum.at(new, label[b], low)
        np.minimum.at(new, a, low)
        np.minimum.at(new, b, low)
        while not np.array_equal(new[new], new):
            new = new[new]
        if np.array_equal(new, label):
            break
        label = new
    return np.unique(label, return_inverse=True)[1].ravel()[welded]


def _bind_placed_gltf(gl: GltfDocument) -> tuple[Any, str] | None:
    """For a glTF-family file ``gl`` with skinned meshes, the file's JSON rewritten so that
    each skinned mesh node is a scene root placed by its skin's bind pose, with every buffer
    inlined (to load with trimesh as ``gltf``); ``None`` when nothing is skinned or the skin
    cannot be evaluated (then trimesh's plain node placement is used)."""
    from .evaluation.gltf_skin import load_skinned

    path = gl.path
    doc = copy.deepcopy(gl.json)
    nodes = doc.get("nodes", [])
    scene = doc.get("scenes", [{}])[doc.get("scene", 0)]
    reachable, stack = set(), list(scene.get("nodes", []))
    while stack:
        i = stack.pop()
        if i not in reachable:
            reachable.add(i)
            stack.extend(nodes[i].get("children", []))
    skinned = [i for i in sorted(reachable) if "skin" in nodes[i] and "mesh" in nodes[i]]
    if not skinned:
        return None
    try:
        placement = load_skinned(path).mesh_to_world
    except SplatrigError:
        return None  # a skin the strict loader refuses: keep trimesh's node placement
    for node in nodes:
        if "children" in node:
            node["children"] = [c for c in node["children"] if c not in skinned]
    scene["nodes"] = [r for r in scene.get("nodes", []) if r not in skinned] + skinned
    for i in skinned:
        for key in ("translation", "rotation", "scale"):
            nodes[i].pop(key, None)
        nodes[i]["matrix"] = placement.T.ravel().tolist()  # glTF matrices are column-major
    for buf, data in zip(doc.get("buffers", []), gl.buffers, strict=True):
        buf["uri"] = "data:application/octet-stream;base64," + base64.b64encode(data).decode("ascii")
    return io.BytesIO(json.dumps(doc).encode("utf-8")), "gltf"


def load_mesh(path: str | os.PathLike) -> Mesh:
    """Read a mesh file as one :class:`Mesh`; errors name ``path``."""
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise SplatrigError("no such file", path)
    if path.suffix.lower() == ".ply":
        read_header(path)  # refuses broken headers and impossible counts before trimesh allocates
    file_type = _GLTF_TYPES.get(path.suffix.lower())
    front = None
    try:
        patched = None
        if file_type:
            from .evaluation.gltf_skin import GltfDocument

            gl = GltfDocument(path)
            front = gl.front
            patched = _bind_placed_gltf(gl)
        source, kind = patched or (path, file_type)
        resolver = trimesh.resolvers.FilePathResolver(path)
        scene = trimesh.load_scene(source, file_type=kind, resolver=resolver, process=False)
        mesh = scene.to_mesh() if len(scene.geometry) else None
    except SplatrigError:
        raise
    except Exception as e:  # noqa: BLE001 (trimesh raises anything for a broken file)
        raise SplatrigError(f"cannot read as a mesh ({type(e).__name__}: {e})", path) from None
    if mesh is None or len(mesh.faces) == 0 or len(mesh.vertices) == 0:
        raise SplatrigError("holds no triangles (empty, or a point cloud)", path)
    vertices = np.ascontiguousarray(mesh.vertices, dtype=np.float32)
    if not np.isfinite(vertices).all():
        raise SplatrigError("has NaN or Inf vertex positions", path)
    faces = np.ascontiguousarray(mesh.faces, dtype=np.int64)
    uv = getattr(mesh.visual, "uv", None)
    uv = np.ascontiguousarray(uv, dtype=np.float32) if uv is not None and len(uv) == len(vertices) else None
    normals = np.ascontiguousarray(mesh.vertex_normals, dtype=np.float32)
    return Mesh(vertices, faces, normals, uv, mesh, os.fspath(path), front)


def _vertex_names(path: str | os.PathLike) -> tuple[set[str], bool]:
    """Vertex property names of a PLY, and whether it has a ``chunk`` element."""
    header = read_header(path)
    vertex = header.element("vertex")
    return {p.name for p in vertex.properties} if vertex else set(), header.element("chunk") is not None


def is_splat_ply(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a PLY whose vertices carry INRIA 3DGS properties (see
    :data:`SPLAT_PROPERTIES`). A broken PLY header raises :class:`SplatrigError`."""
    return Path(path).suffix.lower() == ".ply" and bool(_vertex_names(path)[0] & set(SPLAT_PROPERTIES))


def load_input(path: str | os.PathLike) -> Gaussians | Mesh:
    """Splats for a 3DGS PLY or a SuperSplat compressed PLY (decoded), else a
    :class:`Mesh` (OBJ, GLB, glTF, VRM, mesh PLY, ...)."""
    if Path(path).suffix.lower() == ".ply":
        names, chunked = _vertex_names(path)
        if chunked and "packed_position" in names:
            from .export.compressed_ply import decode, read_compressed_ply

            return decode(read_compressed_ply(path))
        if names & set(SPLAT_PROPERTIES):
            return load_ply(path)
    return load_mesh(path)
