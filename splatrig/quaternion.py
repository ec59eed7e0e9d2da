"""Quaternion and dual-quaternion math in numpy, ``(w, x, y, z)`` order.

All functions broadcast over leading dimensions and work in float64 or float32.
These are the reference maths; the Warp kernels in :mod:`splatrig.kernels` reimplement
the same formulas and are tested against them.
"""

from __future__ import annotations

import numpy as np


def normalize(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> unit quaternions (zero quaternions are left as identity)."""
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    out = np.where(n > 0, q / np.where(n > 0, n, 1.0), 0.0)
    out[..., 0] = np.where(n[..., 0] > 0, out[..., 0], 1.0)
    return out


def conjugate(q: np.ndarray) -> np.ndarray:
    """(..., 4) -> (..., 4) conjugate (inverse for unit quaternions)."""
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)


def multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of (..., 4) quaternions (apply b first, then a)."""
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate (..., 3) vectors by (..., 4) unit quaternions."""
    vq = np.concatenate([np.zeros(v.shape[:-1] + (1,), dtype=v.dtype), v], axis=-1)
    return multiply(multiply(q, vq), conjugate(q))[..., 1:]


def to_matrix(q: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions -> (..., 3, 3) rotation matrices."""
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(m: np.ndarray) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 4) unit quaternions with w >= 0.

    Uses the largest-diagonal branch (Shepperd's method) so it is stable for every
    rotation, including 180° turns.
    """
    m = np.asarray(m, dtype=np.result_type(np.asarray(m).dtype, np.float32))
    r = m.reshape(-1, 3, 3)
    m00, m11, m22 = r[:, 0, 0], r[:, 1, 1], r[:, 2, 2]
    # Four candidate solutions, each exact where its pivot is large; pick the best.
    cands = np.stack(
        [
            np.stack(
                [
                    1 + m00 + m11 + m22,
                    r[:, 2, 1] - r[:, 1, 2],
                    r[:, 0, 2] - r[:, 2, 0],
                    r[:, 1, 0] - r[:, 0, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    r[:, 2, 1] - r[:, 1, 2],
                    1 + m00 - m11 - m22,
                    r[:, 0, 1] + r[:, 1, 0],
                    r[:, 0, 2] + r[:, 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    r[:, 0, 2] - r[:, 2, 0],
                    r[:, 0, 1] + r[:, 1, 0],
                    1 - m00 + m11 - m22,
                    r[:, 1, 2] + r[:, 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    r[:, 1, 0] - r[:, 0, 1],
                    r[:, 0, 2] + r[:, 2, 0],
                    r[:, 1, 2] + r[:, 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        axis=1,
    )
    pivot = np.argmax(np.stack([m00 + m11 + m22, m00, m11, m22], -1), axis=-1)
    q = normalize(cands[np.arange(r.shape[0]), pivot])
    q *= np.where(q[:, :1] < 0, -1.0, 1.0)
    return q.reshape(m.shape[:-2] + (4,))


def from_axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """(..., 3) axes (any length) and (...) angles in radians -> (..., 4)."""
    axis = np.asarray(axis, dtype=np.float64)
    angle = np.asarray(angle, dtype=np.float64)
    n = np.linalg.norm(axis, axis=-1, keepdims=True)
    axis = axis / np.where(n > 0, n, 1.0)
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def dual_from_matrix(m: np.ndarray) -> np.ndarray:
    """(..., 4, 4) rigid transforms -> (..., 8) unit dual quaternions ``[q_r, q_d]``.

    ``q_d = ½ t ⊗ q_r`` with ``t`` the pure quaternion of the translation.
    """
    qr = from_matrix(m[..., :3, :3])
    t = m[..., :3, 3]
    tq = np.concatenate([np.zeros(t.shape[:-1] + (1,), dtype=t.dtype), t], axis=-1)
    qd = 0.5 * multiply(tq, qr)
    return np.concatenate([qr, qd], axis=-1)


def dual_to_matrix(dq: np.ndarray) -> np.ndarray:
    """(..., 8) unit dual quaternions -> (..., 4, 4) rigid transforms."""
    qr, qd = dq[..., :4], dq[..., 4:]
    out = np.zeros(dq.shape[:-1] + (4, 4), dtype=dq.dtype)
    out[..., :3, :3] = to_matrix(qr)
    out[..., :3, 3] = 2.0 * multiply(qd, conjugate(qr))[..., 1:]
    out[..., 3, 3] = 1.0
    return out
