"""What the viewer draws of the character: splats or a mesh, posed and (optionally) decimated.

viser's splat renderer takes centres (N, 3), full covariances (N, 3, 3), RGB (N, 3)
and opacities (N, 1); it resends the whole buffer on every update, so while a clip
plays only a fixed random subset is skinned and sent (:func:`decimation`).
"""

from __future__ import annotations

import json
import struct
from dataclasses import dataclass

import numpy as np

from splatrig.errors import SplatrigError
from splatrig.gaussians import Gaussians

from .poses import Pose, transform_points

#: Grey of a mesh without vertex colours.
MESH_GREY = np.float32(0.75)


@dataclass
class SplatBuffers:
    """Splats as viser draws them: ``centers`` (n, 3), ``covariances`` (n, 3, 3), ``opacities`` (n, 1)."""

    centers: np.ndarray
    covariances: np.ndarray
    opacities: np.ndarray


def splat_buffers(g: Gaussians) -> SplatBuffers:
    """What viser needs of ``g``: centres, covariances and opacities."""
    return SplatBuffers(g.means.astype(np.float32), g.covariances(), g.opacities()[:, None])


def displayed(b: SplatBuffers, m: np.ndarray) -> SplatBuffers:
    """``b`` under the affine map ``m`` (4, 4): centres ``A c + t``, covariances ``A Σ Aᵀ``."""
    if np.array_equal(m, np.eye(4)):
        return b
    a = m[:3, :3].astype(np.float32)
    return SplatBuffers(transform_points(m, b.centers), a @ b.covariances @ a.T, b.opacities)


def decimation(count: int, budget: int, seed: int = 0) -> np.ndarray:
    """Sorted indices of a fixed random subset of ``min(count, budget)`` of ``count`` points."""
    if count <= budget:
        return np.arange(count)
    return np.sort(np.random.default_rng(seed).permutation(count)[:budget])


class SplatCharacter:
    """A Gaussian-splat character: skinned with the rig's weights, drawn as splats.

    Only the view-independent (degree-0) colour is drawn, so the higher SH bands are
    dropped from the copy that is skinned for display; ``gaussians`` keeps them.
    """

    kind = "splats"

    def __init__(self, gaussians: Gaussians, device: str = "cpu", widen: float = 1.0) -> None:
        self.gaussians = gaussians
        self.device = device
        self.widen = np.float32(widen)
        self._shown = gaussians.copy_with(sh_rest=np.zeros((len(gaussians), 0, 3), np.float32))
        self.colors = gaussians.colors()
        self._input = splat_buffers(gaussians)

    def __len__(self) -> int:
        return len(self.gaussians)

    def thinned(self, index: np.ndarray) -> SplatCharacter:
        """The splats ``index`` (n,) alone, each widened to keep the surface covered:
        n of N splats cover n/N of the area, so σ grows by sqrt(N/n) (at most 2x)."""
        widen = min(len(self) / max(len(index), 1), 4.0)
        return SplatCharacter(self._shown.subset(index), self.device, widen)

    def posed(self, pose: Pose, weights: tuple[np.ndarray, np.ndarray] | None) -> SplatBuffers:
        """The splats in ``pose``; ``weights`` are the rig's (N, k) top-k indices and values
        (needed unless ``pose`` is the input pose)."""
        if pose.transforms is None:
            b = self._input
        else:
            from splatrig.skinning import skin

            skinned = skin(self._shown, weights, pose.transforms, device=self.device, rotate_sh=False)
            b = splat_buffers(skinned)
        b = displayed(b, pose.display)
        if self.widen != 1:
            b.covariances = b.covariances * self.widen
        return b


class MeshCharacter:
    """A mesh character: vertices skinned with the rig's weights, drawn as a shaded mesh."""

    kind = "mesh"

    def __init__(
        self, vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray | None = None, device: str = "cpu"
    ):
        if vertices.ndim != 2 or vertices.shape[1] != 3 or len(vertices) == 0:
            raise SplatrigError(f"mesh vertices have shape {vertices.shape}, expected (V>0, 3)")
        self.vertices = vertices.astype(np.float32)
        self.faces = faces.astype(np.int64)
        self.colors = np.full((len(vertices), 3), MESH_GREY, np.float32) if colors is None else colors
        self.device = device

    def __len__(self) -> int:
        return int(self.vertices.shape[0])

    def posed(self, pose: Pose, weights: tuple[np.ndarray, np.ndarray] | None) -> np.ndarray:
        """(V, 3) vertices in ``pose`` (meshes are never decimated: faces need every vertex)."""
        v = self.vertices
        if pose.transforms is not None:
            from splatrig.skinning import skin_points

            v = np.asarray(skin_points(v, weights, pose.transforms, device=self.device), dtype=np.float32)
        return transform_points(pose.display, v)


def vertex_colored_glb(vertices: np.ndarray, faces: np.ndarray, rgb: np.ndarray, opacity: float) -> bytes:
    """A binary glTF of the mesh with per-vertex ``rgb`` (V, 3) in [0, 1], drawn ``opacity`` opaque.

    trimesh writes vertex colours without a material (so always opaque); the JSON chunk
    gets one material with ``alphaMode: BLEND`` and alpha ``opacity`` (the vertex colours
    multiply its white base colour), so bones inside the body show through.
    """
    import trimesh

    alpha = np.full((len(rgb), 1), 255, np.uint8)
    colors = np.concatenate([(np.clip(rgb, 0, 1) * 255).astype(np.uint8), alpha], axis=1)
    glb = trimesh.Trimesh(vertices, faces, vertex_colors=colors, process=False).export(file_type="glb")
    if opacity >= 1.0:
        return glb
    (json_len,) = struct.unpack_from("<I", glb, 12)
    doc = json.loads(glb[20 : 20 + json_len])
    doc["materials"] = [
        {
            "pbrMetallicRoughness": {
                "baseColorFactor": [1.0, 1.0, 1.0, float(opacity)],
                "metallicFactor": 0.0,
            },
            "alphaMode": "BLEND",
            "doubleSided": True,
        }
    ]
    for mesh in doc["meshes"]:
        for primitive in mesh["primitives"]:
            primitive["material"] = 0
    text = json.dumps(doc, separators=(",", ":")).encode()
    text += b" " * (-len(text) % 4)  # chunks are 4-byte aligned, JSON padded with spaces
    rest = glb[20 + json_len :]
    body = struct.pack("<II", len(text), 0x4E4F534A) + text + rest
    return struct.pack("<III", 0x46546C67, 2, 12 + len(body)) + body
