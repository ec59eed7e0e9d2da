"""MakeHuman proxies (clothes, hair, shoes, hats): the ``.mhclo`` fitting recipe.

A ``.mhclo`` file binds each vertex of its ``.obj`` to the base mesh (``hm08``, the
19,158 vertices of anny's ``makehuman`` topology, in order):

* one index ``v``: the vertex sits on base vertex ``v``;
* ``v1 v2 v3 w1 w2 w3 dx dy dz``: ``p = Σ wᵢ·B[vᵢ] + (s_x·dx, s_y·dy, s_z·dz)``,
  with the per-axis scale ``s_n = |B[a]_n − B[b]_n| / d`` taken from the header's
  ``x_scale / y_scale / z_scale a b d`` along that one axis.

The recipe lives in MakeHuman's frame (decimetres, +Y up, +Z front, left = +X), which
is splatrig's canonical frame times ten: :func:`load_proxy` converts the offsets and
the reference distances to metres once, so fitting works directly on canonical-frame
bodies in metres. ``delete_verts`` lists base vertices hidden under the garment.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import SplatrigError

#: MakeHuman decimetres per metre.
MH_UNITS_PER_METRE = 10.0
#: Header keys of the per-axis scale references, in x, y, z order.
SCALE_KEYS = ("x_scale", "y_scale", "z_scale")


@dataclass(frozen=True)
class Proxy:
    """One fitted-on-the-fly proxy mesh (arrays in the canonical frame, metres).

    Attributes:
        name: the ``name`` header value.
        category: folder class (``clothes``, ``hair``, ``shoes``, ``hat``, ``socks``).
        bind_index: (P, 3) int64 base-vertex indices (single-vertex bindings repeat it).
        bind_weight: (P, 3) float64 barycentric weights (single-vertex: ``1, 0, 0``).
        offset: (P, 3) float64 offsets in metres, before the per-axis scale.
        scale_ref: (3, 2) int64 base vertices ``a, b`` of the x, y, z scale references.
        scale_dist: (3,) float64 the reference distances ``d`` in metres.
        faces: (F, 3) int64 triangles (quads split along their first diagonal).
        delete_verts: (D,) int64 base vertices the proxy hides.
        obj_vertices: (P, 3) float64 the ``.obj`` positions in metres (the authoring
            body's fit, used only to test the fitting).
    """

    name: str
    category: str
    bind_index: np.ndarray
    bind_weight: np.ndarray
    offset: np.ndarray
    scale_ref: np.ndarray
    scale_dist: np.ndarray
    faces: np.ndarray
    delete_verts: np.ndarray
    obj_vertices: np.ndarray


def _parse_ranges(tokens: list[str], path: Path) -> list[int]:
    """``["3", "5", "-", "7"]`` -> ``[3, 5, 6, 7]`` (inclusive ``i - j`` ranges)."""
    out: list[int] = []
    i = 0
    try:
        while i < len(tokens):
            if i + 2 < len(tokens) and tokens[i + 1] == "-":
                out.extend(range(int(tokens[i]), int(tokens[i + 2]) + 1))
                i += 3
            else:
                out.append(int(tokens[i]))
                i += 1
    except ValueError as exc:
        raise SplatrigError(f"bad delete_verts entry: {exc}", path) from None
    return out


def read_obj(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``(V, 3)`` vertex positions (file units) and ``(F, 3)`` triangles of an ``.obj``."""
    vertices: list[list[float]] = []
    faces: list[list[int]] = []
    try:
        with open(path) as f:
            for line in f:
                if line.startswith("v "):
                    vertices.append([float(x) for x in line.split()[1:4]])
                elif line.startswith("f "):
                    idx = [int(t.split("/")[0]) - 1 for t in line.split()[1:]]
                    faces.extend([idx[0], idx[k], idx[k + 1]] for k in range(1, len(idx) - 1))
    except (OSError, ValueError) as exc:
        raise SplatrigError(f"cannot read OBJ: {exc}", path) from None
    if not vertices or not faces:
        raise SplatrigError("OBJ has no vertices or no faces", path)
    return np.asarray(vertices, dtype=np.float64), np.asarray(faces, dtype=np.int64)


def load_proxy(mhclo: str | Path, num_base_vertices: int) -> Proxy:
    """Parse a ``.mhclo`` and its ``.obj``; offsets and distances converted to metres."""
    path = Path(mhclo)
    header: dict[str, list[str]] = {}
    bindings: list[list[float]] = []
    delete: list[int] = []
    section = "header"
    try:
        lines = path.read_text().splitlines()
    except OSError as exc:
        raise SplatrigError(f"cannot read proxy: {exc}", path) from None
    for raw in lines:
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        tokens = line.split()
        if tokens[0] == "verts":
            section = "verts"
        elif tokens[0] == "delete_verts":
            section = "delete"
            delete.extend(_parse_ranges(tokens[1:], path))
        elif tokens[0][0].isalpha():
            # Header keys (``material``, ``vertexboneweights_file``) may follow ``verts 0``.
            header.setdefault(tokens[0], tokens[1:])
        elif section == "verts" and len(tokens) in (1, 9):
            bindings.append([float(t) for t in tokens])
        elif section == "delete":
            delete.extend(_parse_ranges(tokens, path))
        else:
            raise SplatrigError(f"unexpected line {raw!r}", path)
    for key in ("name", "obj_file", *SCALE_KEYS):
        if key not in header:
            raise SplatrigError(f"missing header key {key!r}", path)
    obj_vertices, faces = read_obj(path.parent / header["obj_file"][0])
    if len(bindings) != len(obj_vertices):
        raise SplatrigError(
            f"{len(bindings)} vertex bindings for {len(obj_vertices)} OBJ vertices ({header['obj_file'][0]})",
            path,
        )
    index = np.zeros((len(bindings), 3), dtype=np.int64)
    weight = np.zeros((len(bindings), 3))
    offset = np.zeros((len(bindings), 3))
    for i, b in enumerate(bindings):
        if len(b) == 1:
            index[i] = int(b[0])
            weight[i, 0] = 1.0
        else:
            index[i] = [int(x) for x in b[:3]]
            weight[i] = b[3:6]
            offset[i] = b[6:9]
    scale_ref = np.array([[int(header[k][0]), int(header[k][1])] for k in SCALE_KEYS], dtype=np.int64)
    scale_dist = np.array([float(header[k][2]) for k in SCALE_KEYS])
    used = np.concatenate([index.ravel(), scale_ref.ravel(), np.asarray(delete, dtype=np.int64)])
    if used.size and (used.min() < 0 or used.max() >= num_base_vertices):
        raise SplatrigError(f"base-vertex index out of range 0..{num_base_vertices - 1}", path)
    if np.any(scale_dist <= 0):
        raise SplatrigError("scale reference distances must be positive", path)
    return Proxy(
        name=header["name"][0],
        category=path.parent.parent.name,
        bind_index=index,
        bind_weight=weight,
        offset=offset / MH_UNITS_PER_METRE,
        scale_ref=scale_ref,
        scale_dist=scale_dist / MH_UNITS_PER_METRE,
        faces=faces,
        delete_verts=np.unique(np.asarray(delete, dtype=np.int64)),
        obj_vertices=obj_vertices / MH_UNITS_PER_METRE,
    )


def fit_proxy(proxy: Proxy, body: np.ndarray) -> np.ndarray:
    """Reference fitting: (P, 3) proxy vertices on a (V, 3) canonical-frame body (metres).

    ``p = Σ wᵢ·B[vᵢ] + s ⊙ offset`` with ``s_n = |B[a]_n − B[b]_n| / d_n``.
    """
    a, b = proxy.scale_ref[:, 0], proxy.scale_ref[:, 1]
    scale = np.abs(body[a, np.arange(3)] - body[b, np.arange(3)]) / proxy.scale_dist
    return np.einsum("pk,pkc->pc", proxy.bind_weight, body[proxy.bind_index]) + proxy.offset * scale


def inherit_weights(proxy: Proxy, body_weights: np.ndarray) -> np.ndarray:
    """(P, J) skin weights of the proxy vertices from (V, J) normalised body weights.

    The same barycentric combination as the positions, with negative terms dropped and
    the result renormalised to sum to one.
    """
    w = np.clip(proxy.bind_weight, 0.0, None)
    out = np.einsum("pk,pkj->pj", w, body_weights[proxy.bind_index])
    return out / out.sum(axis=1, keepdims=True)


def find_proxies(root: str | Path) -> list[Path]:
    """All ``.mhclo`` files under ``root``, sorted (a fixed order for the asset)."""
    return sorted(Path(root).glob("*/*/*.mhclo"))
