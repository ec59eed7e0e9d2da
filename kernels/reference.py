"""Slow, obviously-correct numpy references of the kernels in :mod:`splatrig.kernels.skinning`.

Float64, vectorised over frames and points, written for clarity; the tests compare the
Warp kernels to these on random inputs. Shapes: ``indices``/``values`` (N, k) (dense
weights go through :func:`dense_to_sparse`), ``transforms`` (F, 52, 4, 4), per-point
inputs (N, …), outputs (F, N, …). Quaternions are w, x, y, z.
"""

from __future__ import annotations

import numpy as np

from splatrig import quaternion as quat
from splatrig.sh import BAND_START, band_basis, degree_of

#: Number of random directions of the least-squares SH fit.
SH_FIT_SAMPLES = 64


def dense_to_sparse(dense: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, B) dense weights -> indices (N, B) = 0..B-1 and values (N, B)."""
    n, b = dense.shape
    return np.broadcast_to(np.arange(b), (n, b)), np.asarray(dense, dtype=np.float64)


def split_scale(transforms: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[s R | t]`` (F, 52, 4, 4) -> rigid ``[R | t]`` (F, 52, 4, 4) and ``s`` (F, 52)."""
    m = np.array(transforms, dtype=np.float64)
    s = np.cbrt(np.linalg.det(m[..., :3, :3]))
    m[..., :3, :3] /= s[..., None, None]
    return m, s


def dqs_blend(indices: np.ndarray, values: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Blended unit dual quaternions (F, N, 8) of the rigid parts of ``transforms`` by Kavan's
    DQS with FORMATS.md's rule: flip bone i when ``dot(real_i, real_pivot) < 0``, pivot = the
    largest weight (first on ties)."""
    dq = quat.dual_from_matrix(split_scale(transforms)[0])  # (F, 52, 8)
    g = dq[:, indices]  # (F, N, k, 8)
    pivot = np.argmax(values, axis=1)
    real_pivot = g[:, np.arange(len(values)), pivot, :4]  # (F, N, 4)
    same = np.einsum("fnkc,fnc->fnk", g[..., :4], real_pivot) >= 0
    signed = np.where(same, 1.0, -1.0) * values
    b = np.einsum("fnk,fnkc->fnc", signed, g)
    norm = np.linalg.norm(b[..., :4], axis=-1, keepdims=True)
    identity = np.array([1.0, 0, 0, 0, 0, 0, 0, 0])
    return np.where(norm > 0, b / np.where(norm > 0, norm, 1.0), identity)


def dqs_rigid(indices: np.ndarray, values: np.ndarray, transforms: np.ndarray):
    """Per frame and point: blended rotation quaternion (F, N, 4), translation (F, N, 3) and
    uniform scale ``Σ w s / Σ w`` (F, N); the point maps to ``R (s p) + t``."""
    b = dqs_blend(indices, values, transforms)
    real, dual = b[..., :4], b[..., 4:]
    scale = np.einsum("nk,fnk->fn", values, split_scale(transforms)[1][:, indices]) / values.sum(1)
    return real, 2.0 * quat.multiply(dual, quat.conjugate(real))[..., 1:], scale


def lbs_blend(indices: np.ndarray, values: np.ndarray, transforms: np.ndarray) -> np.ndarray:
    """Blended matrices ``A = Σ w M`` (F, N, 4, 4)."""
    return np.einsum("nk,fnkij->fnij", values, np.asarray(transforms, dtype=np.float64)[:, indices])


def covariance(rotations: np.ndarray, log_scales: np.ndarray) -> np.ndarray:
    """``Σ = R S Sᵀ Rᵀ`` (..., 3, 3) from (..., 4) quaternions (any length) and log-scales."""
    r = quat.to_matrix(quat.normalize(np.asarray(rotations, dtype=np.float64)))
    rs = r * np.exp(np.asarray(log_scales, dtype=np.float64))[..., None, :]
    return rs @ np.swapaxes(rs, -1, -2)


def polar_rotation(a: np.ndarray) -> np.ndarray:
    """(..., 3, 3) -> the closest rotation (the orthonormal polar factor, det +1)."""
    u, _, vt = np.linalg.svd(a)
    fix = np.ones(a.shape[:-1])
    fix[..., 2] = np.sign(np.linalg.det(u @ vt))
    return (u * fix[..., None, :]) @ vt


def rotate_sh_lstsq(sh_rest: np.ndarray, rotation: np.ndarray, seed: int = 0) -> np.ndarray:
    """Rotate (N, K, 3) SH coefficients by (F, N, 3, 3) rotations -> (F, N, K, 3), band by
    band, by a least-squares fit of ``colour'(d) = colour(Rᵀ d)`` on random directions d."""
    rng = np.random.default_rng(seed)
    d = rng.normal(size=(SH_FIT_SAMPLES, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    back = np.einsum("fnji,sj->fnsi", rotation, d)  # Rᵀ d for every sample
    sh_rest = np.asarray(sh_rest, dtype=np.float64)
    out = np.empty(rotation.shape[:2] + sh_rest.shape[1:])
    for band in range(1, degree_of(sh_rest.shape[1]) + 1):
        sl = slice(BAND_START[band], BAND_START[band] + 2 * band + 1)
        fit = np.linalg.pinv(band_basis(d, band))  # (2l+1, S)
        out[:, :, sl] = np.einsum("bs,fnsm,nmc->fnbc", fit, band_basis(back, band), sh_rest[:, sl])
    return out


def dqs_splats(means, rotations, log_scales, sh_rest, indices, values, transforms) -> dict[str, np.ndarray]:
    """DQS of splats: ``means`` (F, N, 3), ``rotations`` ``q_r ⊗ q`` (F, N, 4), ``log_scales``
    (F, N, 3) (changed only by bone scales), ``sh_rest`` (F, N, K, 3)."""
    real, t, scale = dqs_rigid(indices, values, transforms)
    rot = np.broadcast_to(np.asarray(rotations, dtype=np.float64), real.shape)
    return {
        "means": quat.rotate(real, scale[..., None] * np.asarray(means, dtype=np.float64)) + t,
        "rotations": quat.multiply(real, rot),
        "log_scales": np.asarray(log_scales, dtype=np.float64) + np.log(scale)[..., None],
        "sh_rest": rotate_sh_lstsq(sh_rest, quat.to_matrix(real)),
    }


def lbs_splats(means, rotations, log_scales, sh_rest, indices, values, transforms) -> dict[str, np.ndarray]:
    """LBS of splats: ``means`` (F, N, 3), ``covariances`` ``A Σ Aᵀ`` (F, N, 3, 3),
    ``sh_rest`` rotated by the polar rotation of A (F, N, K, 3)."""
    a = lbs_blend(indices, values, transforms)
    lin = a[..., :3, :3]
    cov = covariance(rotations, log_scales)
    return {
        "means": np.einsum("fnij,nj->fni", lin, means) + a[..., :3, 3],
        "covariances": lin @ cov @ np.swapaxes(lin, -1, -2),
        "sh_rest": rotate_sh_lstsq(sh_rest, polar_rotation(lin)),
    }


def dqs_points(points, normals, indices, values, transforms) -> tuple[np.ndarray, np.ndarray]:
    """DQS of points and normals -> (F, N, 3), (F, N, 3)."""
    real, t, scale = dqs_rigid(indices, values, transforms)
    return (
        quat.rotate(real, scale[..., None] * np.asarray(points, dtype=np.float64)) + t,
        quat.rotate(real, np.broadcast_to(normals, t.shape).astype(np.float64)),
    )


def lbs_points(points, normals, indices, values, transforms) -> tuple[np.ndarray, np.ndarray]:
    """LBS of points, normals by the inverse transpose then renormalised -> (F, N, 3) twice."""
    a = lbs_blend(indices, values, transforms)
    lin = a[..., :3, :3]
    n = np.einsum("fnji,nj->fni", np.linalg.inv(lin), normals)
    return (
        np.einsum("fnij,nj->fni", lin, points) + a[..., :3, 3],
        n / np.linalg.norm(n, axis=-1, keepdims=True),
    )
