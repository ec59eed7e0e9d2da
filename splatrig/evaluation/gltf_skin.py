"""Skinned glTF 2.0 / GLB and VRM (0.x and 1.0) characters as numpy arrays.

The GLB container is parsed here directly (12-byte header, a JSON chunk, a BIN
chunk); accessors are decoded with strides, normalised integers and sparse
substitution. Draco-compressed meshes are refused.

Everything returned is in **world space** of the file's default scene (glTF: +Y up,
metres): the node hierarchy above the skeleton, including any root rotation or
scale an exporter added, is baked in. Skinning follows the glTF specification:
a skinned mesh node's own transform is ignored and a vertex ``v`` (in mesh space)
moves to ``Σ_k w_k · G_{j_k} · IBM_{j_k} · v`` with ``G`` the joint's world matrix.

Because several skins (or several primitives with different skins) may share one
joint with different inverse bind matrices, weights refer to *bindings*: pairs of
(joint, inverse bind matrix). :attr:`SkinnedCharacter.binding_joint` names the joint
of each binding.
"""

from __future__ import annotations

import json
import os
import struct
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..conventions import FORMAT_FRONT, axis_vector, xyzw_to_wxyz
from ..errors import SplatrigError
from ..quaternion import from_matrix, normalize, to_matrix

_GLB_MAGIC = 0x46546C67
_CHUNK_JSON = 0x4E4F534A
_CHUNK_BIN = 0x004E4942
_COMPONENT = {
    5120: np.int8,
    5121: np.uint8,
    5122: np.int16,
    5123: np.uint16,
    5125: np.uint32,
    5126: np.float32,
}
_NORMALIZE_DIVISOR = {5120: 127.0, 5121: 255.0, 5122: 32767.0, 5123: 65535.0}
_WIDTH = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9, "MAT4": 16}
_TRIANGLES = 4
#: Two joints' ``G·IBM`` agree when they differ by less than this (translations relative
#: to the mesh size): then the file's rest pose is their bind pose.
_PLACEMENT_TOLERANCE = 1e-3


class GltfDocument:
    """The JSON and binary buffer of one .glb / .gltf / .vrm file."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = Path(path)
        try:
            data = self.path.read_bytes()
        except OSError as e:
            raise SplatrigError(f"cannot read ({e.strerror})", path) from None
        self.buffers: list[bytes] = []
        if data[:4] == struct.pack("<I", _GLB_MAGIC):
            self.json, binary = _split_glb(data, self.path)
        else:
            try:
                self.json = json.loads(data)
            except (UnicodeDecodeError, json.JSONDecodeError):
                raise SplatrigError("neither a GLB file nor glTF JSON", path) from None
            binary = None
        for i, buf in enumerate(self.json.get("buffers", [])):
            uri = buf.get("uri")
            if uri is None:
                if binary is None:
                    raise SplatrigError(f"buffer {i} has no uri and the file has no BIN chunk", path)
                self.buffers.append(binary)
            elif uri.startswith("data:"):
                import base64

                self.buffers.append(base64.b64decode(uri.split(",", 1)[1]))
            else:
                try:
                    self.buffers.append((self.path.parent / uri).read_bytes())
                except OSError:
                    raise SplatrigError(f"external buffer {uri!r} is missing", path) from None
        if "KHR_draco_mesh_compression" in self.json.get("extensionsRequired", []):
            raise SplatrigError("Draco-compressed meshes are not supported", path)

    @property
    def front(self) -> np.ndarray:
        """(3,) the way the character faces by the file's specification
        (:data:`~splatrig.conventions.FORMAT_FRONT`): VRM 0.x (its ``VRM`` extension) -Z,
        glTF 2.0 and VRM 1.0 (``VRMC_vrm``) +Z."""
        used = set(self.json.get("extensionsUsed", [])) | set(self.json.get("extensions", {}))
        kind = "vrm1" if "VRMC_vrm" in used else "vrm0" if "VRM" in used else "gltf"
        return axis_vector(FORMAT_FRONT[kind])

    def accessor(self, index: int) -> np.ndarray:
        """Decode accessor ``index`` to ``(count, width)`` (float64 when normalised/float)."""
        try:
            acc = self.json["accessors"][index]
            dtype = np.dtype(_COMPONENT[acc["componentType"]]).newbyteorder("<")
            width = _WIDTH[acc["type"]]
            count = int(acc["count"])
        except (KeyError, IndexError, TypeError):
            raise SplatrigError(f"accessor {index} is missing or malformed", self.path) from None
        if "bufferView" in acc:
            out = self._read_view(acc["bufferView"], acc.get("byteOffset", 0), dtype, count, width)
        else:
            out = np.zeros((count, width), dtype=dtype)
        sparse = acc.get("sparse")
        if sparse:
            n = int(sparse["count"])
            ind = sparse["indices"]
            idx = self._read_view(
                ind["bufferView"], ind.get("byteOffset", 0), np.dtype(_COMPONENT[ind["componentType"]]), n, 1
            )[:, 0].astype(np.int64)
            val = sparse["values"]
            vals = self._read_view(val["bufferView"], val.get("byteOffset", 0), dtype, n, width)
            if idx.size and (idx.min() < 0 or idx.max() >= count):
                raise SplatrigError(f"sparse accessor {index} indexes outside its range", self.path)
            out = out.copy()
            out[idx] = vals
        if acc.get("normalized") and acc["componentType"] in _NORMALIZE_DIVISOR:
            return np.maximum(out.astype(np.float64) / _NORMALIZE_DIVISOR[acc["componentType"]], -1.0)
        return out.astype(np.float64) if dtype.kind == "f" else out

    def _read_view(self, view_index: int, offset: int, dtype: np.dtype, count: int, width: int) -> np.ndarray:
        try:
            view = self.json["bufferViews"][view_index]
            buf = self.buffers[view["buffer"]]
        except (KeyError, IndexError, TypeError):
            raise SplatrigError(f"bufferView {view_index} is missing or malformed", self.path) from None
        start = view.get("byteOffset", 0) + offset
        elem = dtype.itemsize * width
        stride = view.get("byteStride") or elem
        need = start + stride * (count - 1) + elem if count else start
        if need > len(buf) or need > view.get("byteOffset", 0) + view["byteLength"]:
            raise SplatrigError(f"bufferView {view_index} is shorter than its accessor needs", self.path)
        if count == 0:
            return np.zeros((0, width), dtype=dtype)
        raw = np.frombuffer(buf, dtype=np.uint8, count=stride * (count - 1) + elem, offset=start)
        if stride == elem:
            return raw.view(dtype).reshape(count, width)
        rows = np.lib.stride_tricks.as_strided(raw, shape=(count, elem), strides=(stride, 1))
        return np.ascontiguousarray(rows).view(dtype).reshape(count, width)


def _split_glb(data: bytes, path: Path) -> tuple[dict, bytes | None]:
    if len(data) < 20:
        raise SplatrigError("truncated GLB header", path)
    _, version, length = struct.unpack_from("<III", data, 0)
    if version != 2:
        raise SplatrigError(f"GLB version {version} (only 2 is supported)", path)
    if length > len(data):
        raise SplatrigError(f"GLB declares {length} bytes but the file has {len(data)}", path)
    pos, doc, binary = 12, None, None
    while pos + 8 <= length:
        size, kind = struct.unpack_from("<II", data, pos)
        chunk = data[pos + 8 : pos + 8 + size]
        if len(chunk) != size:
            raise SplatrigError("truncated GLB chunk", path)
        if kind == _CHUNK_JSON and doc is None:
            try:
                doc = json.loads(chunk)
            except (UnicodeDecodeError, json.JSONDecodeError) as e:
                raise SplatrigError(f"GLB JSON chunk is not valid JSON ({e})", path) from None
        elif kind == _CHUNK_BIN and binary is None:
            binary = chunk
        pos += 8 + size + (-size % 4)
    if doc is None:
        raise SplatrigError("GLB has no JSON chunk", path)
    return doc, binary


def trs_matrix(translation: np.ndarray, rotation_wxyz: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """(..., 3), (..., 4) w,x,y,z, (..., 3) -> (..., 4, 4) ``T · R · S``."""
    out = np.zeros(translation.shape[:-1] + (4, 4))
    out[..., :3, :3] = to_matrix(normalize(rotation_wxyz)) * scale[..., None, :]
    out[..., :3, 3] = translation
    out[..., 3, 3] = 1.0
    return out


@dataclass
class NodeTree:
    """The node hierarchy: names, parents and rest TRS (rotations w,x,y,z)."""

    names: list[str]
    parents: np.ndarray  # (n,) int, -1 for scene roots
    translations: np.ndarray  # (n, 3)
    rotations: np.ndarray  # (n, 4) w,x,y,z
    scales: np.ndarray  # (n, 3)
    matrices: dict[int, np.ndarray]  # nodes given by a 4x4 matrix instead of TRS
    order: np.ndarray  # (n,) topological order, parents first

    def world(
        self,
        translations: np.ndarray | None = None,
        rotations: np.ndarray | None = None,
        scales: np.ndarray | None = None,
    ) -> np.ndarray:
        """(n, 4, 4) world matrices for the given (default: rest) local TRS."""
        local = trs_matrix(
            self.translations if translations is None else translations,
            self.rotations if rotations is None else rotations,
            self.scales if scales is None else scales,
        )
        for i, m in self.matrices.items():
            local[i] = m
        world = np.empty_like(local)
        for i in self.order:
            p = self.parents[i]
            world[i] = local[i] if p < 0 else world[p] @ local[i]
        return world


@dataclass
class Animation:
    """One glTF animation: per-node TRS tracks, sampled by :meth:`SkinnedCharacter.node_pose`."""

    name: str
    channels: list[tuple[int, str, str, np.ndarray, np.ndarray]]  # node, path, interpolation, times, values

    @property
    def duration(self) -> tuple[float, float]:
        starts = [c[3][0] for c in self.channels if len(c[3])]
        ends = [c[3][-1] for c in self.channels if len(c[3])]
        return (float(min(starts)), float(max(ends))) if starts else (0.0, 0.0)


@dataclass
class SkinnedCharacter:
    """A skinned character in world space. V vertices, F triangles, J joints, B bindings.

    Attributes:
        path: the file it came from.
        vertices: (V, 3) bind-pose vertices, world space, file units (metres for glTF).
        faces: (F, 3) int64 triangles into ``vertices`` (all primitives of all skinned meshes).
        mesh_vertices: (V, 3) the same vertices in the mesh space the inverse bind matrices expect.
        influence_binding: (V, K) int64 binding of each influence (K = 4 × number of JOINTS_n sets).
        influence_weight: (V, K) float64 weights, each row normalised to sum 1.
        binding_joint: (B,) int64 joint of each binding.
        binding_ibm: (B, 4, 4) inverse bind matrix of each binding.
        mesh_to_world: (4, 4) maps ``mesh_vertices`` to ``vertices`` (the bind pose's placement).
        joint_nodes: (J,) int64 node index of each joint.
        joint_names, joint_parents: names and parent joint (-1 where no ancestor is a joint).
        bind_world: (J, 4, 4) world matrix of each joint in the bind pose.
        nodes: the whole node tree (rest pose = the file's default node transforms).
        animations: the file's animations.
        humanoid: VRM humanoid map (VRM bone name -> node name), empty for plain glTF.
        front: (3,) the way the character faces by the file's specification
            (:attr:`GltfDocument.front`).
    """

    path: Path
    vertices: np.ndarray
    faces: np.ndarray
    mesh_vertices: np.ndarray
    influence_binding: np.ndarray
    influence_weight: np.ndarray
    binding_joint: np.ndarray
    binding_ibm: np.ndarray
    mesh_to_world: np.ndarray
    joint_nodes: np.ndarray
    joint_names: list[str]
    joint_parents: np.ndarray
    bind_world: np.ndarray
    nodes: NodeTree
    animations: list[Animation] = field(default_factory=list)
    humanoid: dict[str, str] = field(default_factory=dict)
    front: np.ndarray = field(default_factory=lambda: axis_vector(FORMAT_FRONT["gltf"]))

    @property
    def height(self) -> float:
        """Extent of the bind-pose mesh along +Y (glTF up), file units."""
        return float(np.ptp(self.vertices[:, 1]))

    def joint_weights(self) -> np.ndarray:
        """(V, J) dense weights per joint (bindings of one joint summed)."""
        dense = np.zeros((len(self.vertices), len(self.joint_nodes)))
        rows = np.repeat(np.arange(len(self.vertices)), self.influence_binding.shape[1])
        np.add.at(
            dense, (rows, self.binding_joint[self.influence_binding].ravel()), self.influence_weight.ravel()
        )
        return dense

    def node_pose(self, animation: Animation, time: float) -> np.ndarray:
        """(n, 4, 4) world matrix of every node at ``time`` seconds of ``animation``."""
        t, r, s = self.nodes.translations.copy(), self.nodes.rotations.copy(), self.nodes.scales.copy()
        for node, path, interp, times, values in animation.channels:
            target = {"translation": t, "rotation": r, "scale": s}.get(path)
            if target is None:
                continue  # morph-target weights do not move vertices through the skin
            v = _sample(times, values, interp, time, rotation=path == "rotation")
            target[node] = xyzw_to_wxyz(v) if path == "rotation" else v
        return self.nodes.world(t, r, s)

    def joint_world(self, node_world: np.ndarray) -> np.ndarray:
        """(J, 4, 4) joint world matrices out of a :meth:`node_pose` result."""
        return node_world[self.joint_nodes]

    def skin(self, joint_world: np.ndarray) -> np.ndarray:
        """(V, 3) vertices skinned (LBS, the file's own weights) for joint world matrices (J, 4, 4).

        This is the glTF skinning equation, so it is the ground truth for the file's poses.
        """
        per_binding = joint_world[self.binding_joint] @ self.binding_ibm  # (B, 4, 4)
        m = np.einsum("vk,vkij->vij", self.influence_weight, per_binding[self.influence_binding])
        return np.einsum("vij,vj->vi", m[:, :3, :3], self.mesh_vertices) + m[:, :3, 3]

    def bind_transforms(self, joint_world: np.ndarray) -> np.ndarray:
        """(J, 4, 4) per-joint maps from bind-pose world points to the pose ``joint_world``."""
        return joint_world @ np.linalg.inv(self.bind_world)


def _sample(times: np.ndarray, values: np.ndarray, interp: str, time: float, rotation: bool) -> np.ndarray:
    """Value of one glTF sampler at ``time`` (clamped). CUBICSPLINE values are (in, v, out) triples."""
    cubic = interp == "CUBICSPLINE"
    keys = values.reshape(len(times), 3, -1)[:, 1] if cubic else values
    if time <= times[0] or len(times) == 1:
        return keys[0]
    if time >= times[-1]:
        return keys[-1]
    i = int(np.searchsorted(times, time, side="right") - 1)
    dt = times[i + 1] - times[i]
    u = (time - times[i]) / dt
    a, b = keys[i], keys[i + 1]
    if interp == "STEP":
        return a
    if cubic:
        trip = values.reshape(len(times), 3, -1)
        out_t, in_t = trip[i, 2] * dt, trip[i + 1, 0] * dt
        u2, u3 = u * u, u * u * u
        v = (2 * u3 - 3 * u2 + 1) * a + (u3 - 2 * u2 + u) * out_t + (-2 * u3 + 3 * u2) * b + (u3 - u2) * in_t
        return v / np.linalg.norm(v) if rotation else v
    if not rotation:
        return (1 - u) * a + u * b
    # Spherical linear interpolation of unit quaternions (x,y,z,w; the formula is order-free).
    d = float(np.dot(a, b))
    if d < 0:
        b, d = -b, -d
    if d > 0.9995:
        q = (1 - u) * a + u * b
        return q / np.linalg.norm(q)
    theta = np.arccos(d)
    return (np.sin((1 - u) * theta) * a + np.sin(u * theta) * b) / np.sin(theta)


def _node_tree(doc: dict, path: Path) -> NodeTree:
    nodes = doc.get("nodes", [])
    n = len(nodes)
    parents = np.full(n, -1, dtype=np.int64)
    for i, nd in enumerate(nodes):
        for c in nd.get("children", []):
            if not 0 <= c < n or parents[c] >= 0:
                raise SplatrigError(f"node {i} has an invalid or second-parented child {c}", path)
            parents[c] = i
    t = np.zeros((n, 3))
    r = np.tile([1.0, 0, 0, 0], (n, 1))
    s = np.ones((n, 3))
    mats: dict[int, np.ndarray] = {}
    for i, nd in enumerate(nodes):
        if "matrix" in nd:
            m = np.array(nd["matrix"], dtype=np.float64).reshape(4, 4).T
            mats[i] = m
            # Also split it into TRS so animations (which replace T/R/S) still start from it.
            t[i] = m[:3, 3]
            s[i] = np.linalg.norm(m[:3, :3], axis=0)
            r[i] = from_matrix(m[:3, :3] / np.where(s[i] > 0, s[i], 1.0))
        else:
            t[i] = nd.get("translation", [0, 0, 0])
            r[i] = xyzw_to_wxyz(np.array(nd.get("rotation", [0, 0, 0, 1]), dtype=np.float64))
            s[i] = nd.get("scale", [1, 1, 1])
    depth = np.zeros(n, dtype=np.int64)
    for i in range(n):
        p, d = parents[i], 0
        while p >= 0:
            d += 1
            p = parents[p]
            if d > n:
                raise SplatrigError("the node hierarchy has a cycle", path)
        depth[i] = d
    names = [nd.get("name", f"node_{i}") for i, nd in enumerate(nodes)]
    return NodeTree(names, parents, t, r, s, mats, np.argsort(depth, kind="stable"))


def _humanoid(doc: dict, names: list[str]) -> dict[str, str]:
    ext = doc.get("extensions", {})
    out: dict[str, str] = {}
    if "VRMC_vrm" in ext:  # VRM 1.0: {"hips": {"node": 3}, ...}
        for bone, spec in ext["VRMC_vrm"].get("humanoid", {}).get("humanBones", {}).items():
            if isinstance(spec, dict) and "node" in spec:
                out[bone] = names[spec["node"]]
    elif "VRM" in ext:  # VRM 0.x: [{"bone": "hips", "node": 3}, ...]
        for spec in ext["VRM"].get("humanoid", {}).get("humanBones", []):
            if spec.get("node", -1) >= 0:
                out[spec["bone"]] = names[spec["node"]]
    return out


def _animations(gl: GltfDocument) -> list[Animation]:
    out = []
    for k, anim in enumerate(gl.json.get("animations", [])):
        chans = []
        for ch in anim.get("channels", []):
            target = ch.get("target", {})
            if "node" not in target:
                continue
            smp = anim["samplers"][ch["sampler"]]
            times = gl.accessor(smp["input"])[:, 0].astype(np.float64)
            values = gl.accessor(smp["output"]).astype(np.float64)
            chans.append(
                (int(target["node"]), target["path"], smp.get("interpolation", "LINEAR"), times, values)
            )
        out.append(Animation(anim.get("name", f"animation_{k}"), chans))
    return out


def _triangles(gl: GltfDocument, prim: dict, n_verts: int, path: Path) -> np.ndarray:
    mode = prim.get("mode", _TRIANGLES)
    idx = (
        gl.accessor(prim["indices"])[:, 0].astype(np.int64)
        if "indices" in prim
        else np.arange(n_verts, dtype=np.int64)
    )
    if mode == _TRIANGLES:
        return idx.reshape(-1, 3)
    if mode == 5:  # strip
        tri = np.stack([idx[:-2], idx[1:-1], idx[2:]], 1)
        tri[1::2] = tri[1::2, [1, 0, 2]]
        return tri
    if mode == 6:  # fan
        return np.stack([np.full(len(idx) - 2, idx[0]), idx[1:-1], idx[2:]], 1)
    raise SplatrigError(f"primitive mode {mode} is not a triangle mode", path)


def load_skinned(path: str | os.PathLike) -> SkinnedCharacter:
    """Load every skinned triangle primitive of ``path`` (.glb, .gltf, .vrm) in its bind pose.

    Joints are put where the inverse bind matrices say (``mesh_to_world · IBM⁻¹``) and
    the mesh by ``mesh_to_world`` = the ``G · IBM`` (file rest pose) that most of the
    skin weight agrees on: the rest pose itself when it is the bind pose.
    """
    gl = GltfDocument(path)
    path = gl.path
    doc = gl.json
    tree = _node_tree(doc, path)
    rest_world = tree.world()
    skins = doc.get("skins", [])
    scene = doc.get("scenes", [{}])[doc.get("scene", 0)] if doc.get("scenes") else {}
    in_scene = np.zeros(len(tree.names), dtype=bool)
    stack = list(scene.get("nodes", range(len(tree.names))))
    while stack:
        i = stack.pop()
        in_scene[i] = True
        stack.extend(doc["nodes"][i].get("children", []))

    joint_nodes: list[int] = []
    joint_of_node: dict[int, int] = {}
    bindings: dict[tuple[int, bytes], int] = {}
    b_joint: list[int] = []
    b_ibm: list[np.ndarray] = []
    mesh_v, faces, inf_b, inf_w = [], [], [], []
    offset = 0
    for node_index, nd in enumerate(doc.get("nodes", [])):
        if "mesh" not in nd or "skin" not in nd or not in_scene[node_index]:
            continue
        skin = skins[nd["skin"]]
        jn = [int(j) for j in skin["joints"]]
        ibm = (
            gl.accessor(skin["inverseBindMatrices"]).reshape(-1, 4, 4).transpose(0, 2, 1)
            if "inverseBindMatrices" in skin
            else np.tile(np.eye(4), (len(jn), 1, 1))
        )
        if len(ibm) < len(jn):
            raise SplatrigError(f"skin {nd['skin']} has fewer inverse bind matrices than joints", path)
        local_binding = np.empty(len(jn), dtype=np.int64)
        for k, node in enumerate(jn):
            if node not in joint_of_node:
                joint_of_node[node] = len(joint_nodes)
                joint_nodes.append(node)
            key = (joint_of_node[node], np.round(ibm[k], 6).tobytes())
            if key not in bindings:
                bindings[key] = len(b_joint)
                b_joint.append(joint_of_node[node])
                b_ibm.append(ibm[k])
            local_binding[k] = bindings[key]
        for prim in doc["meshes"][nd["mesh"]].get("primitives", []):
            attrs = prim.get("attributes", {})
            if (
                "POSITION" not in attrs
                or "JOINTS_0" not in attrs
                or prim.get("mode", _TRIANGLES) not in (4, 5, 6)
            ):
                continue
            pos = gl.accessor(attrs["POSITION"])
            sets = [k for k in range(16) if f"JOINTS_{k}" in attrs and f"WEIGHTS_{k}" in attrs]
            joints = np.concatenate([gl.accessor(attrs[f"JOINTS_{k}"]).astype(np.int64) for k in sets], 1)
            weights = np.concatenate([gl.accessor(attrs[f"WEIGHTS_{k}"]).astype(np.float64) for k in sets], 1)
            if joints.shape[0] != len(pos) or weights.shape[0] != len(pos):
                raise SplatrigError("JOINTS/WEIGHTS counts differ from POSITION", path)
            if joints.min() < 0 or joints.max() >= len(jn):
                raise SplatrigError(f"JOINTS refer to joints outside skin {nd['skin']}", path)
            weights = np.where(weights > 0, weights, 0.0)
            total = weights.sum(1, keepdims=True)
            if (total <= 0).any():
                raise SplatrigError(
                    f"{int((total <= 0).sum())} vertices of a skinned primitive have no weight", path
                )
            mesh_v.append(pos)
            inf_b.append(local_binding[joints])
            inf_w.append(weights / total)
            faces.append(_triangles(gl, prim, len(pos), path) + offset)
            offset += len(pos)
    if not mesh_v:
        raise SplatrigError("no skinned triangle mesh in the file", path)
    kmax = max(b.shape[1] for b in inf_b)
    inf_b = [np.pad(b, ((0, 0), (0, kmax - b.shape[1]))) for b in inf_b]
    inf_w = [np.pad(w, ((0, 0), (0, kmax - w.shape[1]))) for w in inf_w]
    mesh_vertices = np.concatenate(mesh_v)
    binding_joint = np.array(b_joint, dtype=np.int64)
    binding_ibm = np.array(b_ibm)
    joint_nodes_a = np.array(joint_nodes, dtype=np.int64)

    influence_binding = np.concatenate(inf_b)
    influence_weight = np.concatenate(inf_w)
    mesh_to_world = _bind_placement(
        tree,
        rest_world,
        joint_nodes_a,
        binding_joint,
        binding_ibm,
        influence_binding,
        influence_weight,
        mesh_vertices,
    )
    first: dict[int, int] = {}
    for b, j in enumerate(binding_joint):
        first.setdefault(int(j), b)
    bind_world = mesh_to_world @ np.linalg.inv(binding_ibm[[first[j] for j in range(len(joint_nodes))]])
    vertices = mesh_vertices @ mesh_to_world[:3, :3].T + mesh_to_world[:3, 3]

    node_names = tree.names
    jparents = np.full(len(joint_nodes), -1, dtype=np.int64)
    for k, node in enumerate(joint_nodes):
        p = tree.parents[node]
        while p >= 0 and p not in joint_of_node:
            p = tree.parents[p]
        jparents[k] = joint_of_node[p] if p >= 0 else -1
    return SkinnedCharacter(
        path=path,
        vertices=vertices,
        faces=np.concatenate(faces),
        mesh_vertices=mesh_vertices,
        influence_binding=influence_binding,
        influence_weight=influence_weight,
        binding_joint=binding_joint,
        binding_ibm=binding_ibm,
        mesh_to_world=mesh_to_world,
        joint_nodes=joint_nodes_a,
        joint_names=[node_names[j] for j in joint_nodes],
        joint_parents=jparents,
        bind_world=bind_world,
        nodes=tree,
        animations=_animations(gl),
        humanoid=_humanoid(doc, node_names),
        front=gl.front,
    )


def _bind_placement(
    tree: NodeTree,
    rest_world: np.ndarray,
    joint_nodes: np.ndarray,
    binding_joint: np.ndarray,
    binding_ibm: np.ndarray,
    influence_binding: np.ndarray,
    influence_weight: np.ndarray,
    mesh_vertices: np.ndarray,
) -> np.ndarray:
    """(4, 4) the world placement of the bind-pose mesh.

    Usually the file's rest pose is its bind pose: every weighted joint's ``G · IBM``
    agrees, and that is the placement. When the skin weight does not mostly agree (a
    file saved in another pose), the bind pose is placed by the world transform above
    the skeleton's root, rescaled so the bind joints get the scale the rest joints have
    (exporters that bake a unit change into the inverse bind matrices).
    """
    load = np.bincount(influence_binding.ravel(), influence_weight.ravel(), minlength=len(binding_joint))
    placement = rest_world[joint_nodes[binding_joint]] @ binding_ibm  # (B, 4, 4)
    size = float(np.ptp(mesh_vertices, axis=0).max()) or 1.0
    scaled = placement.copy()
    scaled[:, :3, 3] /= size
    agree = (np.abs(scaled[:, None] - scaled[None]).max(axis=(2, 3)) < _PLACEMENT_TOLERANCE) @ load
    if agree.max() >= 0.5 * load.sum():
        return placement[int(np.argmax(agree))]
    depth = np.zeros(len(joint_nodes), dtype=np.int64)
    for k, node in enumerate(joint_nodes):
        while tree.parents[node] >= 0:
            node = tree.parents[node]
            depth[k] += 1
    above = tree.parents[joint_nodes[np.argmin(depth)]]
    base = rest_world[above] if above >= 0 else np.eye(4)
    bind = base @ np.linalg.inv(binding_ibm)
    ratio = np.linalg.det(rest_world[joint_nodes[binding_joint]][:, :3, :3]) / np.linalg.det(bind[:, :3, :3])
    scale = float(np.cbrt(np.median(ratio[load > 0]))) if (load > 0).any() else 1.0
    return base @ np.diag([scale, scale, scale, 1.0])
