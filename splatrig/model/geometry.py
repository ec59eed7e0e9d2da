"""Torch geometry for the rigging network: frames, rotations, sampling, bone features.

Every function broadcasts over a leading batch dimension ``B`` and keeps the input's
dtype and device. Lengths are in whatever unit the caller passes; the network works in
*normalised* units (points centred on their centroid, divided by their RMS radius).
"""

from __future__ import annotations

import itertools
import math
import threading

import torch
import torch.nn.functional as F


def centre_and_scale(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Similarity-equivariant normalisation of a point set.

    Args:
        points: (B, N, 3).

    Returns:
        centre (B, 3): the centroid; scale (B,): RMS distance from it (> 0).
    """
    centre = points.mean(dim=1)
    scale = (points - centre[:, None]).square().sum(-1).mean(-1).sqrt().clamp_min(1e-12)
    return centre, scale


def pca_frame(points: torch.Tensor) -> torch.Tensor:
    """A rotation fixed to the shape: principal axes with signs set by the third moment.

    The frame turns with the points: ``pca_frame(p @ R.T) == R @ pca_frame(p)`` for any
    rotation ``R`` (where the principal axes are distinct and skewed), so a network fed
    ``points @ pca_frame`` sees the same input whatever the input's orientation.

    Args:
        points: (B, N, 3), already centred.

    Returns:
        (B, 3, 3) proper rotation whose columns are the axes (largest variance first).
    """
    x = points.double()
    cov = x.transpose(1, 2) @ x / x.shape[1]
    _, vecs = torch.linalg.eigh(cov)  # ascending eigenvalues
    axes = vecs.flip(-1)
    proj = x @ axes
    skew = proj.pow(3).mean(1)  # (B, 3)
    sign = torch.where(skew[:, :2] < 0, -1.0, 1.0).to(axes.dtype)
    a0 = axes[..., 0] * sign[:, :1]
    a1 = axes[..., 1] * sign[:, 1:2]
    a2 = torch.linalg.cross(a0, a1)
    return torch.stack([a0, a1, a2], dim=-1).to(points.dtype)


def rotation_from_6d(d6: torch.Tensor) -> torch.Tensor:
    """(..., 6) two raw column vectors -> (..., 3, 3) rotation by Gram-Schmidt (Zhou et al.)."""
    a, b = d6[..., :3], d6[..., 3:]
    x = F.normalize(a, dim=-1, eps=1e-8)
    y = F.normalize(b - (x * b).sum(-1, keepdim=True) * x, dim=-1, eps=1e-8)
    z = torch.linalg.cross(x, y)
    return torch.stack([x, y, z], dim=-1)


def rotation_to_6d(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (..., 6) its first two columns (inverse of :func:`rotation_from_6d`)."""
    return torch.cat([r[..., :, 0], r[..., :, 1]], dim=-1)


def project_rotation(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) any matrix -> nearest proper rotation (SVD); removes a uniform scale."""
    u, _, vh = torch.linalg.svd(m.double())
    d = torch.det(u @ vh)
    fix = torch.ones_like(u[..., 0])
    fix[..., 2] = d
    return (u * fix[..., None, :] @ vh).to(m.dtype)


def random_rotation(n: int, generator: torch.Generator | None = None, device=None) -> torch.Tensor:
    """(n, 3, 3) rotations uniform on SO(3) (normalised Gaussian quaternions)."""
    q = F.normalize(torch.randn(n, 4, generator=generator, device=device), dim=-1)
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            torch.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            torch.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            torch.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        dim=-2,
    )


def small_rotation(
    n: int, max_angle: float, device=None, generator: torch.Generator | None = None
) -> torch.Tensor:
    """(n, 3, 3) rotations about random axes by angles uniform in [0, max_angle] radians."""
    axis = F.normalize(torch.randn(n, 3, device=device, generator=generator), dim=-1)
    angle = torch.rand(n, 1, device=device, generator=generator) * max_angle
    k = torch.zeros(n, 3, 3, device=device)
    k[:, 0, 1], k[:, 0, 2], k[:, 1, 2] = -axis[:, 2], axis[:, 1], -axis[:, 0]
    k = k - k.transpose(1, 2)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    return torch.eye(3, device=device) + s * k + (1 - c) * (k @ k)


def _axis_turns() -> torch.Tensor:
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            r = torch.zeros(3, 3)
            r[range(3), perm] = torch.tensor(signs)
            if torch.det(r) > 0:
                out.append(r)
    return torch.stack(out)


#: (24, 3, 3) the proper rotations that permute and flip the coordinate axes (identity first).
AXIS_TURNS = _axis_turns()


def nearest_turn(rot: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations -> (...,) int64 index of the nearest of :data:`AXIS_TURNS` (the
    smallest rotation angle between them, i.e. the largest trace of ``turn^T @ rot``)."""
    return torch.einsum("kij,...ij->...k", AXIS_TURNS.to(rot), rot).argmax(-1)


def upright_frames(up: torch.Tensor, facings: torch.Tensor, num_yaws: int = 12) -> torch.Tensor:
    """Working frames whose +y is the given up direction, at ``num_yaws`` even turns about it.

    The first faces (+z) the first of ``facings`` that does not lie along ``up`` (within
    about 17°), made perpendicular to it; the others are turned from it about ``up``.

    Args:
        up: (3,) the input frame's up direction (any length).
        facings: (K, 3) preferred facing directions, best first (e.g. the shape's
            thinnest principal axis, then its middle one).

    Returns:
        (num_yaws, 3, 3) rotations input -> W (rows: W's x, y, z in the input frame).
    """
    y = F.normalize(up.to(facings), dim=0)
    flat = facings - (facings @ y)[:, None] * y
    lengths = flat.norm(dim=-1) / facings.norm(dim=-1).clamp_min(1e-12)
    z = F.normalize(flat[int(torch.nonzero(lengths > 0.3)[0, 0])], dim=0)
    base = torch.stack([torch.linalg.cross(y, z), y, z])
    angle = torch.arange(num_yaws, device=facings.device, dtype=facings.dtype) * (2 * math.pi / num_yaws)
    return yaw_rotation(angle) @ base


def yaw_rotation(angle: torch.Tensor) -> torch.Tensor:
    """(...) angles in radians -> (..., 3, 3) rotations about +y (the working frame's up)."""
    c, s = torch.cos(angle), torch.sin(angle)
    r = torch.zeros(*angle.shape, 3, 3, device=angle.device, dtype=angle.dtype)
    r[..., 0, 0], r[..., 0, 2], r[..., 1, 1], r[..., 2, 0], r[..., 2, 2] = c, s, 1, -s, c
    return r


def rotation_angle(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation -> (...) its angle in radians."""
    tr = r.diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.acos(((tr - 1) / 2).clamp(-1.0, 1.0))


def medoid_rotation(r: torch.Tensor) -> int:
    """Index of the medoid of (K, 3, 3) rotations: the one whose summed angle to all the
    others is least, so a minority of outliers (a frame turned round) cannot move it."""
    return int(rotation_angle(r[:, None] @ r[None].transpose(-1, -2)).sum(1).argmin())


def farthest_point_indices(points: torch.Tensor, m: int) -> torch.Tensor:
    """(B, N, 3) -> (B, m) indices of a farthest-point sample, starting at point 0.

    Deterministic and invariant to a rigid motion or uniform scaling of the points. On a
    GPU the loop of :func:`farthest_point_loop` replays as one captured CUDA graph
    (:class:`_GraphedLoops`): its m steps are a handful of tiny kernels each, so launching
    them one by one from Python, not the arithmetic, was what it cost.
    """
    if points.is_cuda and not torch.cuda.is_current_stream_capturing():
        return _FPS_GRAPHS.run(points, m)
    return farthest_point_loop(points, m)


def farthest_point_loop(points: torch.Tensor, m: int) -> torch.Tensor:
    """The reference farthest-point sample of :func:`farthest_point_indices`, step by step."""
    b, n, _ = points.shape
    idx = torch.zeros(b, m, dtype=torch.long, device=points.device)
    dist = torch.full((b, n), float("inf"), device=points.device, dtype=points.dtype)
    last = torch.zeros(b, dtype=torch.long, device=points.device)
    rows = torch.arange(b, device=points.device)
    for k in range(1, m):
        d = (points - points[rows, last][:, None]).square().sum(-1)
        dist = torch.minimum(dist, d)
        last = dist.argmax(-1)
        idx[:, k] = last
    return idx


class _GraphedLoops:
    """:func:`farthest_point_loop` captured once per (shape, dtype, device, stream, m) as a
    CUDA graph, then replayed on a copy of each new input (the same kernels, so the same
    indices). The ``capacity`` most recent captures are kept (a capture is a few arrays of
    B × N numbers; inputs of other sizes each capture their own). A capture belongs to the
    stream that replays it, and a lock keeps threads from filling its input at once."""

    def __init__(self, capacity: int = 16) -> None:
        self.capacity = capacity
        self.graphs: dict[tuple, tuple[torch.cuda.CUDAGraph, torch.Tensor, torch.Tensor]] = {}
        self.lock = threading.Lock()

    @torch.no_grad()
    def run(self, points: torch.Tensor, m: int) -> torch.Tensor:
        stream = torch.cuda.current_stream(points.device)
        key = (tuple(points.shape), points.dtype, points.device, stream.cuda_stream, m)
        # Captures run on the current device's streams: make it the points' one.
        with self.lock, torch.cuda.device(points.device):
            entry = self.graphs.pop(key, None)
            if entry is None:
                static = points.clone()
                side = torch.cuda.Stream(points.device)
                side.wait_stream(stream)
                with torch.cuda.stream(side):  # a first run off the capture warms the kernels up
                    farthest_point_loop(static, m)
                stream.wait_stream(side)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph, capture_error_mode="thread_local"):
                    out = farthest_point_loop(static, m)
                entry = (graph, static, out)
                if len(self.graphs) >= self.capacity:
                    self.graphs.pop(next(iter(self.graphs)))
            self.graphs[key] = entry  # most recent last
            graph, static, out = entry
            static.copy_(points)
            graph.replay()
            return out.clone()


_FPS_GRAPHS = _GraphedLoops()


def gather_points(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """x (B, N, C), idx (B, M) -> (B, M, C)."""
    return torch.gather(x, 1, idx[..., None].expand(-1, -1, x.shape[-1]))


def hand_focus_indices(
    points: torch.Tensor,
    hands: torch.Tensor,
    n: int,
    cube_fraction: float = 0.15,
    generator: torch.Generator | None = None,
    num_uniform: int | None = None,
) -> torch.Tensor:
    """Pick ``n`` of the points: half uniformly, half inside cubes around the hands.

    The cube side is ``cube_fraction`` times the largest bounding-box side. Where a cube
    holds fewer points than its share, the share is filled with points from the whole set.
    The uniform half comes from the first ``num_uniform`` points only (default: all), so
    a pool with extra points sampled near the hands keeps an unbiased uniform half.

    Args:
        points: (B, N, 3).
        hands: (B, H, 3) hand centres (H = 2: left and right).
        n: points to select (n <= N).

    Returns:
        (B, n) indices into N.
    """
    b, big_n, _ = points.shape
    extent = (points.amax(1) - points.amin(1)).amax(-1)  # (B,)
    half = 0.5 * cube_fraction * extent[:, None, None, None]
    inside = ((points[:, None] - hands[:, :, None]).abs() <= half).all(-1)  # (B, H, N)
    n_uniform = n - (n // 2 // hands.shape[1]) * hands.shape[1]
    per_hand = (n - n_uniform) // hands.shape[1]
    noise = torch.rand(b, hands.shape[1] + 1, big_n, device=points.device, generator=generator)
    # Random keys: points inside a cube get keys above 1, so a top-k takes them first.
    keys = torch.cat([noise[:, :1], noise[:, 1:] + inside.to(noise.dtype)], dim=1)
    if num_uniform is not None:
        keys[:, 0, num_uniform:] = -1.0
    picks = [keys[:, 0].topk(n_uniform, dim=-1).indices]
    picks += [keys[:, 1 + h].topk(per_hand, dim=-1).indices for h in range(hands.shape[1])]
    return torch.cat(picks, dim=1)


def segment_features(points: torch.Tensor, heads: torch.Tensor, tails: torch.Tensor) -> torch.Tensor:
    """Each point's relation to each bone segment.

    Args:
        points: (B, N, 3); heads, tails: (B, J, 3).

    Returns:
        (B, N, J, 5): offset from the point to the nearest point of the segment (3),
        its length (1) and the position along the segment, 0 at the head, 1 at the tail (1).
    """
    seg = tails - heads  # (B, J, 3)
    rel = points[:, :, None] - heads[:, None]  # (B, N, J, 3)
    u = ((rel * seg[:, None]).sum(-1) / seg.square().sum(-1).clamp_min(1e-12)[:, None]).clamp(0.0, 1.0)
    offset = heads[:, None] + u[..., None] * seg[:, None] - points[:, :, None]
    dist = offset.norm(dim=-1, keepdim=True)
    return torch.cat([offset, dist, u[..., None]], dim=-1)


def transform_points(m: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    """Apply (..., 4, 4) matrices to (..., N, 3) points."""
    return p @ m[..., :3, :3].transpose(-1, -2) + m[..., None, :3, 3]


def similarity(rotation: torch.Tensor, scale: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(B, 3, 3), (B,), (B, 3) -> (B, 4, 4) matrix of ``p -> scale * R p + t``."""
    m = torch.zeros(rotation.shape[:-2] + (4, 4), dtype=rotation.dtype, device=rotation.device)
    m[..., :3, :3] = rotation * scale[..., None, None]
    m[..., :3, 3] = translation
    m[..., 3, 3] = 1.0
    return m


def orient_normals(points: torch.Tensor, normals: torch.Tensor, anchors: torch.Tensor) -> torch.Tensor:
    """Flip sign-ambiguous normals to point away from the nearest anchor (a point inside
    the body, e.g. a bone joint or mid-bone point).

    Args: points, normals (N, 3); anchors (A, 3). Returns (N, 3).
    """
    nearest = anchors[torch.cdist(points, anchors).argmin(-1)]
    outward = ((points - nearest) * normals).sum(-1, keepdim=True) >= 0
    return torch.where(outward, normals, -normals)
