"""Rigged mesh to glTF 2.0 binary (``.glb``): skin, 52 Mixamo joints, optional motion.

Bind pose: **the T-pose rest**. The mesh's vertices (and normals) are moved from the
input pose to the rig's canonical T-pose by dual-quaternion skinning with the rig's
``pose_to_rest`` transforms (:func:`splatrig.skinning.skin_points`) before writing, so
the file opens in a T-pose in every tool. The canonical frame is the glTF one (+Y up,
facing +Z, left = +X); lengths stay in the rig's units (glTF reads them as metres).

Document layout:

* nodes ``0..51``: the joints, named ``mixamorig:<Name>`` in splatrig's bone order,
  parented as :data:`splatrig.skeleton.PARENTS`, each with identity rotation and a
  translation equal to its rest head minus its parent's (the Hips: its rest head), so
  joint ``b``'s world rest frame is ``[I | rest_head_b]``;
* node 52: the mesh, with ``skin`` 0 (a scene root without a transform, as glTF asks
  of skinned meshes);
* skin 0: ``joints`` = nodes 0..51, ``skeleton`` = the Hips, inverse bind matrices
  ``[I | -rest_head_b]``;
* one primitive: ``POSITION``, ``NORMAL``, ``TEXCOORD_0`` (when the input had UVs),
  ``COLOR_0`` (when it had vertex colours), ``JOINTS_0`` (uint8) and ``WEIGHTS_0``
  (float, the top 4 of :func:`splatrig.export.influences.top_influences`);
* the input's material (PBR factors and base-colour / metallic-roughness / normal /
  occlusion / emissive textures, read from the trimesh source object);
* optionally animation 0: per joint a LINEAR ``rotation`` channel (the clip's local
  rotations relative to the T-pose, which are exactly the node rotations because rest
  rotations are identity) and a ``translation`` channel on the Hips (rest head + root
  translation), sampled at the clip's frame times.
"""

from __future__ import annotations

import io
import os
from typing import Any, Protocol

import numpy as np

from .. import quaternion as Q
from ..conventions import wxyz_to_xyzw
from ..errors import SplatrigError
from ..retarget import Clip
from ..rigfile import Rig
from ..skeleton import BONE_NAMES, NUM_BONES, PARENTS, check_bone_array, children, full_name
from .gltf_binary import ARRAY_BUFFER, ELEMENT_ARRAY_BUFFER, GltfBuilder
from .influences import top_influences

MESH_NODE = NUM_BONES


class MeshLike(Protocol):
    """What the exporter reads from a mesh (:class:`splatrig.mesh.Mesh` fits):
    ``vertices`` (V, 3) and ``faces`` (F, 3) in the rig's input frame, and optionally
    ``normals`` (V, 3), ``uv`` (V, 2) (OpenGL convention, v up) and ``source`` (the
    trimesh object, for materials and vertex colours)."""

    vertices: np.ndarray
    faces: np.ndarray


def _add_skeleton(gltf: GltfBuilder, rest_heads: np.ndarray) -> None:
    for b in range(NUM_BONES):
        p = PARENTS[b]
        offset = rest_heads[b] - (rest_heads[p] if p >= 0 else 0.0)
        node: dict[str, Any] = {"name": full_name(BONE_NAMES[b]), "translation": offset.tolist()}
        if children(b):
            node["children"] = children(b)
        gltf.add("nodes", node)
    ibm = np.repeat(np.eye(4, dtype=np.float32)[None], NUM_BONES, axis=0)
    ibm[:, :3, 3] = -rest_heads
    gltf.add(
        "skins",
        {
            "name": "mixamorig",
            "joints": list(range(NUM_BONES)),
            "skeleton": 0,
            "inverseBindMatrices": gltf.add_accessor(ibm),
        },
    )


def _add_image(gltf: GltfBuilder, image: Any) -> int:
    """PIL image -> texture index (JPEG stays JPEG, everything else becomes PNG)."""
    as_jpeg = getattr(image, "format", None) == "JPEG" and image.mode in ("RGB", "L")
    if not as_jpeg and image.mode not in ("RGB", "RGBA", "L", "LA"):
        image = image.convert("RGBA")
    buf = io.BytesIO()
    image.save(buf, format="JPEG" if as_jpeg else "PNG", **({"quality": 95} if as_jpeg else {}))
    img = gltf.add(
        "images",
        {"bufferView": gltf.add_view(buf.getvalue()), "mimeType": "image/jpeg" if as_jpeg else "image/png"},
    )
    if "samplers" not in gltf.doc:
        gltf.add("samplers", {"magFilter": 9729, "minFilter": 9987, "wrapS": 10497, "wrapT": 10497})
    return gltf.add("textures", {"sampler": 0, "source": img})


def _add_material(gltf: GltfBuilder, source: Any, has_uv: bool) -> int | None:
    """The trimesh source's material as a glTF material index (None without one)."""
    material = getattr(getattr(source, "visual", None), "material", None)
    if material is None:
        return None
    if not hasattr(material, "baseColorFactor"):
        material = material.to_pbr()
    pbr: dict[str, Any] = {}
    out: dict[str, Any] = {
        "name": str(getattr(material, "name", None) or "material"),
        "pbrMetallicRoughness": pbr,
    }
    if material.baseColorFactor is not None:
        pbr["baseColorFactor"] = (
            np.asarray(material.baseColorFactor, dtype=np.float64).reshape(-1)[:4] / 255.0
        ).tolist()
    for key in ("metallicFactor", "roughnessFactor"):
        if getattr(material, key, None) is not None:
            pbr[key] = float(getattr(material, key))
    if has_uv:
        for key, where in (
            ("baseColorTexture", pbr),
            ("metallicRoughnessTexture", pbr),
            ("normalTexture", out),
            ("occlusionTexture", out),
            ("emissiveTexture", out),
        ):
            image = getattr(material, key, None)
            if image is not None:
                where[key] = {"index": _add_image(gltf, image)}
    if getattr(material, "emissiveFactor", None) is not None:
        out["emissiveFactor"] = np.clip(
            np.asarray(material.emissiveFactor, dtype=np.float64)[:3], 0, 1
        ).tolist()
    if getattr(material, "alphaMode", None) in ("MASK", "BLEND"):
        out["alphaMode"] = material.alphaMode
        if material.alphaMode == "MASK" and material.alphaCutoff is not None:
            out["alphaCutoff"] = float(material.alphaCutoff)
    if getattr(material, "doubleSided", False):
        out["doubleSided"] = True
    return gltf.add("materials", out)


def _vertex_colors(source: Any, count: int) -> np.ndarray | None:
    visual = getattr(source, "visual", None)
    if getattr(visual, "kind", None) != "vertex":
        return None
    colors = np.asarray(visual.vertex_colors, dtype=np.uint8)
    return colors if colors.shape == (count, 4) else None


def _unit_normals(normals: np.ndarray | None, count: int) -> np.ndarray | None:
    if normals is None:
        return None
    n = np.asarray(normals, dtype=np.float64)
    if n.shape != (count, 3):
        return None
    length = np.linalg.norm(n, axis=1, keepdims=True)
    # glTF requires unit normals: degenerate ones point up rather than being dropped.
    return np.where(length > 1e-8, n / np.maximum(length, 1e-12), [0.0, 1.0, 0.0])


def _to_rest(
    rig: Rig, vertices: np.ndarray, normals: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    """Input-pose vertices (and unit normals) -> the T-pose, by the rig's DQ skinning."""
    from ..skinning import skin_points

    weights = (rig.weight_indices, rig.weight_values)
    p2r = rig.pose_to_rest.astype(np.float32)
    if normals is None:
        return skin_points(vertices.astype(np.float32), weights, p2r), None
    rest, rest_normals = skin_points(
        vertices.astype(np.float32), weights, p2r, normals=normals.astype(np.float32)
    )
    return rest, _unit_normals(rest_normals, len(vertices))


def _add_mesh(gltf: GltfBuilder, rig: Rig, mesh: MeshLike, name: str) -> None:
    vertices = np.asarray(mesh.vertices, dtype=np.float64)
    faces = np.asarray(mesh.faces)
    if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) != rig.num_points:
        raise SplatrigError(
            f"the mesh has {vertices.shape} vertices but the rig weights {rig.num_points} points",
            rig.source or None,
        )
    if (
        faces.ndim != 2
        or faces.shape[1] != 3
        or (faces.size and (faces.min() < 0 or faces.max() >= len(vertices)))
    ):
        raise SplatrigError(
            f"mesh faces {faces.shape} are not triangles indexing its {len(vertices)} vertices"
        )
    normals = _unit_normals(getattr(mesh, "normals", None), len(vertices))
    rest, rest_normals = _to_rest(rig, vertices, normals)
    joints, weights = top_influences(rig)
    attrs = {
        "POSITION": gltf.add_accessor(rest.astype(np.float32), ARRAY_BUFFER, bounds=True),
        "JOINTS_0": gltf.add_accessor(joints, ARRAY_BUFFER),
        "WEIGHTS_0": gltf.add_accessor(weights, ARRAY_BUFFER),
    }
    if rest_normals is not None:
        attrs["NORMAL"] = gltf.add_accessor(rest_normals.astype(np.float32), ARRAY_BUFFER)
    uv = getattr(mesh, "uv", None)
    has_uv = uv is not None and np.shape(uv) == (len(vertices), 2)
    if has_uv:
        # glTF's UV origin is the image's top-left corner: v flips.
        uv = np.asarray(uv, dtype=np.float32)
        attrs["TEXCOORD_0"] = gltf.add_accessor(np.stack([uv[:, 0], 1.0 - uv[:, 1]], 1), ARRAY_BUFFER)
    source = getattr(mesh, "source", None)
    colors = _vertex_colors(source, len(vertices))
    if colors is not None:
        attrs["COLOR_0"] = gltf.add_accessor(colors, ARRAY_BUFFER, normalized=True)
    index_type = np.uint16 if len(vertices) < 65535 else np.uint32
    primitive: dict[str, Any] = {
        "attributes": attrs,
        "indices": gltf.add_accessor(faces.reshape(-1).astype(index_type), ELEMENT_ARRAY_BUFFER),
        "mode": 4,
    }
    material = _add_material(gltf, source, has_uv)
    if material is not None:
        primitive["material"] = material
    gltf.add("meshes", {"name": name, "primitives": [primitive]})
    gltf.add("nodes", {"name": name, "mesh": 0, "skin": 0})


def _add_animation(gltf: GltfBuilder, rest_heads: np.ndarray, clip: Clip, name: str) -> None:
    quats = check_bone_array(np.asarray(clip.local_quats, dtype=np.float64), (4,), "clip rotations")
    frames = quats.shape[0]
    root = np.asarray(clip.root_translation, dtype=np.float64)
    if root.shape != (frames, 3):
        raise SplatrigError(f"clip root_translation {root.shape} does not match its {frames} frames")
    if not (np.isfinite(root).all() and np.isfinite(quats).all()):
        raise SplatrigError("clip rotations or root translations are not finite")
    if not (np.isfinite(clip.fps) and clip.fps > 0):
        raise SplatrigError(f"clip fps {clip.fps} is not positive")
    quats = Q.normalize(quats)
    times = gltf.add_accessor((np.arange(frames) / float(clip.fps)).astype(np.float32), bounds=True)
    samplers: list[dict] = []
    channels: list[dict] = []
    xyzw = wxyz_to_xyzw(quats).astype(np.float32)
    for b in range(NUM_BONES):
        samplers.append({"input": times, "output": gltf.add_accessor(xyzw[:, b]), "interpolation": "LINEAR"})
        channels.append({"sampler": b, "target": {"node": b, "path": "rotation"}})
    hips = (rest_heads[0] + root).astype(np.float32)
    samplers.append({"input": times, "output": gltf.add_accessor(hips), "interpolation": "LINEAR"})
    channels.append({"sampler": NUM_BONES, "target": {"node": 0, "path": "translation"}})
    gltf.add("animations", {"name": name, "samplers": samplers, "channels": channels})


def write_rigged_glb(
    path: str | os.PathLike,
    rig: Rig,
    mesh: MeshLike,
    clip: Clip | None = None,
    name: str = "character",
    clip_name: str = "motion",
    protect: tuple[str | os.PathLike, ...] = (),
) -> int:
    """Write ``mesh`` rigged by ``rig`` (and animated by ``clip``) as a GLB.

    Args:
        path: output ``.glb``, written atomically; ``protect`` lists inputs it must
            not overwrite.
        rig: the rig whose points are the mesh's vertices, in order.
        mesh: see :class:`MeshLike`.
        clip: optional motion (:class:`splatrig.retarget.Clip`), in the rig's units.

    Returns:
        The file size in bytes.
    """
    rest_heads = rig.rest_heads.astype(np.float64)
    gltf = GltfBuilder()
    _add_skeleton(gltf, rest_heads)
    _add_mesh(gltf, rig, mesh, name)
    if clip is not None:
        _add_animation(gltf, rest_heads, clip, clip_name)
    gltf.doc["scene"] = 0
    gltf.doc["scenes"] = [{"name": name, "nodes": [MESH_NODE, 0]}]
    return gltf.write(path, protect)
