"""Torch rotations and dual-quaternion skinning for the GPU generator.

Batched torch counterparts of :mod:`splatrig.quaternion` (numpy, the reference the
tests compare to), with the conventions of :mod:`splatrig.conventions`: quaternions
``(w, x, y, z)``, dual quaternions ``[real | dual]`` (8 floats), 4x4 matrices acting on
column vectors.
"""

from __future__ import annotations

import torch


def axis_angle_to_matrix(v: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors (radians) -> (..., 3, 3) matrices (Rodrigues)."""
    angle = v.norm(dim=-1, keepdim=True)
    axis = v / angle.clamp_min(1e-12)
    x, y, z = axis.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*v.shape[:-1], 3, 3)
    s, c = torch.sin(angle)[..., None], torch.cos(angle)[..., None]
    eye = torch.eye(3, dtype=v.dtype, device=v.device).expand_as(k)
    return eye + s * k + (1 - c) * (k @ k)


def align_rotation(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) smallest rotation turning unit vectors ``a`` onto ``b`` (both (..., 3))."""
    v = torch.linalg.cross(a, b, dim=-1)
    c = (a * b).sum(-1)
    x, y, z = v.unbind(-1)
    zero = torch.zeros_like(x)
    k = torch.stack([zero, -z, y, z, zero, -x, -y, x, zero], dim=-1).reshape(*a.shape[:-1], 3, 3)
    eye = torch.eye(3, dtype=a.dtype, device=a.device).expand_as(k)
    return eye + k + (k @ k) / (1 + c).clamp_min(1e-9)[..., None, None]


def quaternion_multiply(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Hamilton product ``a ⊗ b`` of (..., 4) quaternions."""
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        dim=-1,
    )


def conjugate(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) conjugate; for (..., 8) dual quaternions both parts are conjugated."""
    sign = torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype, device=q.device)
    return q * sign.repeat(q.shape[-1] // 4)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = q.unbind(-1)
    return torch.stack(
        [
            1 - 2 * (y * y + z * z),
            2 * (x * y - w * z),
            2 * (x * z + w * y),
            2 * (x * y + w * z),
            1 - 2 * (x * x + z * z),
            2 * (y * z - w * x),
            2 * (x * z - w * y),
            2 * (y * z + w * x),
            1 - 2 * (x * x + y * y),
        ],
        dim=-1,
    ).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(m: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with ``w >= 0``.

    Uses the largest of the four ``4·q_i²`` candidates for numerical stability.
    """
    m00, m01, m02 = m[..., 0, 0], m[..., 0, 1], m[..., 0, 2]
    m10, m11, m12 = m[..., 1, 0], m[..., 1, 1], m[..., 1, 2]
    m20, m21, m22 = m[..., 2, 0], m[..., 2, 1], m[..., 2, 2]
    cands = torch.stack(
        [
            torch.stack([1 + m00 + m11 + m22, m21 - m12, m02 - m20, m10 - m01], -1),
            torch.stack([m21 - m12, 1 + m00 - m11 - m22, m01 + m10, m02 + m20], -1),
            torch.stack([m02 - m20, m01 + m10, 1 - m00 + m11 - m22, m12 + m21], -1),
            torch.stack([m10 - m01, m02 + m20, m12 + m21, 1 - m00 - m11 + m22], -1),
        ],
        dim=-2,
    )  # (..., 4, 4): row i is 4·q_i·q
    diag = torch.stack([cands[..., i, i] for i in range(4)], -1)
    best = diag.argmax(-1, keepdim=True)
    q = torch.gather(cands, -2, best[..., None].expand(*best.shape, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def rigid_to_dual(rotation: torch.Tensor, translation: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations and (..., 3) translations -> (..., 8) unit dual quaternions."""
    real = matrix_to_quaternion(rotation)
    t = torch.cat([torch.zeros_like(translation[..., :1]), translation], dim=-1)
    return torch.cat([real, 0.5 * quaternion_multiply(t, real)], dim=-1)


def dual_to_rigid(dq: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(..., 8) unit dual quaternions -> (..., 3, 3) rotations and (..., 3) translations."""
    real, dual = dq[..., :4], dq[..., 4:]
    t = 2 * quaternion_multiply(dual, conjugate(real))[..., 1:]
    return quaternion_to_matrix(real), t


def blend_dual(weights: torch.Tensor, dq: torch.Tensor, pivot: torch.Tensor) -> torch.Tensor:
    """Dual-quaternion blend per point, antipodality resolved against a pivot bone.

    Args:
        weights: (B, N, J) non-negative skin weights.
        dq: (B, J, 8) unit dual quaternions per bone.
        pivot: (B, N) bone whose rotation hemisphere every other bone is flipped into
            (usually the point's heaviest bone).

    Returns:
        (B, N, 8) normalised blended dual quaternions.
    """
    ref = torch.gather(dq[..., :4], 1, pivot[..., None].expand(*pivot.shape, 4))  # (B, N, 4)
    sign = torch.where(torch.einsum("bnc,bjc->bnj", ref, dq[..., :4]) < 0, -1.0, 1.0).to(dq.dtype)
    blended = torch.einsum("bnj,bjc->bnc", weights * sign, dq)
    return blended / blended[..., :4].norm(dim=-1, keepdim=True).clamp_min(1e-12)


def blend_dual_sparse(index: torch.Tensor, weights: torch.Tensor, dq: torch.Tensor) -> torch.Tensor:
    """Sparse-weight version of :func:`blend_dual`, pivot = the first listed bone.

    Args:
        index: (B, V, K) bone indices (heaviest first).
        weights: (B, V, K) weights.
        dq: (B, J, 8).

    Returns:
        (B, V, 8) normalised blended dual quaternions.
    """
    b, v, k = index.shape
    g = torch.gather(dq, 1, index.reshape(b, v * k, 1).expand(-1, -1, 8)).reshape(b, v, k, 8)
    sign = torch.where((g[..., :4] * g[:, :, :1, :4]).sum(-1) < 0, -1.0, 1.0).to(dq.dtype)
    blended = ((weights * sign)[..., None] * g).sum(2)
    return blended / blended[..., :4].norm(dim=-1, keepdim=True).clamp_min(1e-12)


def rotate(q: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
    """Rotate (..., 3) vectors by (..., 4) unit quaternions (``v + 2w(u×v) + 2u×(u×v)``)."""
    u = q[..., 1:]
    t = 2 * torch.linalg.cross(u, v, dim=-1)
    return v + q[..., :1] * t + torch.linalg.cross(u, t, dim=-1)


def apply_dual(dq: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Transform (..., 3) points by (..., 8) unit dual quaternions.

    The translation is the vector part of ``2 q_d ⊗ q_r*``:
    ``2 (w_r d - w_d r + r × d)`` with ``r``, ``d`` the vector parts.
    """
    r, d = dq[..., 1:4], dq[..., 5:8]
    t = 2 * (dq[..., :1] * d - dq[..., 4:5] * r + torch.linalg.cross(r, d, dim=-1))
    return rotate(dq[..., :4], points) + t
