"""Bone-heat blend weights (Baran & Popović 2007, the method behind Blender's automatic weights).

Every bone is a heat source on the surface: a vertex is heated by its nearest bone(s),
with strength ``1 / d²``, where it can *see* them (the segment from the vertex to the
bone crosses no face), and not at all where it cannot; heat then diffuses over the
surface. For bone ``b`` the weights solve the screened Poisson equation

    (-L + M H) w_b = M H p_b,

``L`` the cotangent Laplacian, ``M`` the lumped (barycentric) vertex areas, ``H`` the
diagonal heat strengths and ``p_b`` the share of bone ``b`` among the vertex's heating
bones. The system is symmetric positive definite per connected part with any
heat, so one sparse factorisation serves all bones.

Uses scipy (sparse solve) and trimesh with rtree (visibility rays): neither is a core
dependency, so both are imported inside :func:`bone_heat_weights`.
"""

from __future__ import annotations

import numpy as np

from .metrics import closest_on_segments

#: Bones within this relative margin of a vertex's nearest-bone distance tie with the
#: nearest (e.g. at a joint) and share its heat.
TIE_MARGIN = 1e-2
#: Faint weights are cut as Blender cuts them (:func:`_limited`), then rows renormalised.
WEIGHT_KEEP, WEIGHT_CUT = 0.05, 0.025


def _laplacian(vertices: np.ndarray, faces: np.ndarray):  # noqa: ANN202 (scipy types)
    """Cotangent Laplacian ``L`` (V, V), negative semi-definite, and lumped areas (V,).

    As in Blender's heat solver, each corner's cotangent is divided by the number of
    faces on the opposite edge (2 inside the mesh, 1 on a border), so an interior edge
    weighs ¼ (cot α + cot β) where the textbook operator has ½.
    """
    from scipy import sparse

    v = vertices[faces]  # (F, 3 corners, 3)
    n = len(vertices)
    edges = np.sort(np.concatenate([faces[:, [1, 2]], faces[:, [2, 0]], faces[:, [0, 1]]]), axis=1)
    _, edge_id, edge_faces = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
    shared = edge_faces[edge_id.ravel()].reshape(3, -1)
    rows, cols, vals = [], [], []
    for c in range(3):
        j, k = faces[:, (c + 1) % 3], faces[:, (c + 2) % 3]
        e1, e2 = v[:, (c + 1) % 3] - v[:, c], v[:, (c + 2) % 3] - v[:, c]
        cot = np.einsum("fd,fd->f", e1, e2) / np.maximum(np.linalg.norm(np.cross(e1, e2), axis=1), 1e-12)
        rows += [j, k]
        cols += [k, j]
        vals += [0.5 * cot / shared[c]] * 2
    w = sparse.coo_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), (n, n)
    ).tocsr()
    lap = w - sparse.diags(np.asarray(w.sum(1)).ravel())
    area = 0.5 * np.linalg.norm(np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]), axis=1)
    mass = np.bincount(faces.ravel(), np.repeat(area / 3.0, 3), n)
    return lap, np.maximum(mass, 1e-12 * max(mass.max(), 1e-12))


def _vertex_normals(vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """(V, 3) unit area-weighted vertex normals (zero for isolated vertices)."""
    v = vertices[faces]
    cross = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    out = np.zeros_like(vertices)
    for c in range(3):
        np.add.at(out, faces[:, c], cross)
    return out / np.maximum(np.linalg.norm(out, axis=1, keepdims=True), 1e-12)


def _visible(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """(n,) whether the segment from each point (n, 3) to its target (n, 3) crosses no face
    of the mesh (vertices, faces)."""
    import trimesh

    d = targets - points
    length = np.linalg.norm(d, axis=1)
    ok = np.nonzero(length > 1e-9)[0]
    out = np.ones(len(points), dtype=bool)
    if len(ok) == 0 or len(faces) == 0:
        return out
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    direction = d[ok] / length[ok, None]
    hit, ray = mesh.ray.intersects_location(points[ok], direction, multiple_hits=True)[:2]
    first = np.full(len(ok), np.inf)
    if len(ray):
        dist = np.linalg.norm(np.reshape(hit, (-1, 3)) - points[ok][ray], axis=1)
        # The point's own faces report hits at (about) zero distance: skip those.
        near = dist > 1e-3 * length[ok][ray]
        np.minimum.at(first, ray[near], dist[near])
    out[ok] = first >= 0.999 * length[ok]
    return out


def _limited(w: np.ndarray) -> np.ndarray:
    """Blender's cut-off of faint weights: kept above 0.05, zero below 0.025, a ramp between."""
    ramp = (w - WEIGHT_CUT) / (WEIGHT_KEEP - WEIGHT_CUT) * WEIGHT_KEEP
    return np.where(w >= WEIGHT_KEEP, w, np.where(w > WEIGHT_CUT, ramp, 0.0))


def bone_heat_weights(
    vertices: np.ndarray, faces: np.ndarray, heads: np.ndarray, tails: np.ndarray
) -> np.ndarray:
    """(V, B) bone-heat weights of a triangle mesh for bones given as segments.

    vertices (V, 3) and heads/tails (B, 3) in one frame and unit (any); faces (F, 3).
    Coincident vertices (UV seams) must be welded beforehand, or heat will not cross the
    seam. A connected part that sees no bone is heated by its nearest bones regardless
    of visibility (otherwise it would stay unweighted). Rows sum to 1.
    """
    from scipy import sparse
    from scipy.sparse.csgraph import connected_components
    from scipy.sparse.linalg import splu

    n = len(vertices)
    closest = closest_on_segments(vertices, np.stack([heads, tails], 1))
    away = vertices[:, None, :] - closest  # (V, B, 3) from each bone to the vertex
    dist = np.linalg.norm(away, axis=-1)
    # Blender's distance: a bone on the outer side of the surface (the vertex normal
    # points towards it) counts as farther, up to 2000 times when straight ahead, since
    # a vertex's own bones lie inside the body (behind it).
    cosine = np.einsum("nkd,nd->nk", away, _vertex_normals(vertices, faces)) / np.maximum(dist, 1e-12)
    dist = dist / (0.5 * (cosine + 1.001))
    # As in Blender: the sources of a vertex are its nearest bone and those tied with it,
    # where it sees them. A vertex whose nearest bone is hidden gets no heat of its own and
    # takes its weights from its neighbours (it is not handed to the next visible bone).
    nearest = dist.min(1)
    source = dist <= nearest[:, None] * (1.0 + TIE_MARGIN) + 1e-12
    adjacency = sparse.coo_matrix(
        (np.ones(3 * len(faces)), (faces.ravel(), np.roll(faces, 1, 1).ravel())), (n, n)
    )
    count, part = connected_components(adjacency, directed=False)
    # Each connected part sees only itself, as Blender's loose parts each see only
    # their own object: a shirt does not hide the body it covers from its bones.
    face_part = part[faces[:, 0]]
    by_part = np.argsort(face_part, kind="stable")
    bounds = np.searchsorted(face_part[by_part], np.arange(count + 1))
    pv, pb = np.nonzero(source)
    seen = np.zeros(len(pv), dtype=bool)
    pair_part = part[pv]
    for p in range(count):
        pairs = np.nonzero(pair_part == p)[0]
        verts = np.nonzero(part == p)[0]
        local = np.full(n, -1)
        local[verts] = np.arange(len(verts))
        pf = local[faces[by_part[bounds[p] : bounds[p + 1]]]]
        seen[pairs] = _visible(vertices[pv[pairs]], vertices[verts], pf, closest[pv[pairs], pb[pairs]])
    lit = source.copy()
    lit[pv[~seen], pb[~seen]] = False
    dark = ~np.bincount(part, lit.any(1), count).astype(bool)
    lit[dark[part]] = source[dark[part]]
    heat = lit.sum(1) / np.maximum(nearest, 1e-9 * max(float(nearest.max()), 1e-9)) ** 2
    lap, mass = _laplacian(vertices, faces)
    mh = mass * heat
    solve = splu((sparse.diags(mh) - lap).tocsc()).solve
    rhs = mh[:, None] * lit / np.maximum(lit.sum(1, keepdims=True), 1)
    w = _limited(np.clip(solve(rhs), 0.0, None))
    empty = w.sum(1) <= 0
    w[empty] = source[empty]
    return w / w.sum(1, keepdims=True)
