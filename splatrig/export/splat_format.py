"""The antimatter15 ``.splat`` format: 32 bytes per splat, no header, no SH.

Each record, little-endian: ``float32 x, y, z``; ``float32`` *linear* scales
``exp(log_scale)``; ``uint8 R, G, B, A`` with ``RGB = clamp(0.5 + C0·f_dc) · 255`` and
``A = sigmoid(opacity) · 255``; ``uint8`` quaternion ``w, x, y, z`` of the unit rotation,
each ``clamp(round(q · 128 + 128), 0, 255)`` (decoded as ``(b − 128)/128``). Splats are
written in the order given (the original viewer sorts by size × opacity when it
converts; any order loads). View-dependent colour and extra properties are dropped.
"""

from __future__ import annotations

import os

import numpy as np

from ..atomic import atomic_path
from ..errors import SplatrigError
from ..gaussians import SH_C0, Gaussians

RECORD = np.dtype([("position", "<f4", 3), ("scale", "<f4", 3), ("rgba", "u1", 4), ("rotation", "u1", 4)])


def _u8(x: np.ndarray) -> np.ndarray:
    return np.clip(np.rint(x), 0, 255).astype(np.uint8)


def encode(g: Gaussians) -> np.ndarray:
    """(N,) records of :data:`RECORD`."""
    out = np.empty(len(g), dtype=RECORD)
    out["position"] = g.means
    out["scale"] = np.exp(np.asarray(g.log_scales, dtype=np.float64))
    rgb = (0.5 + SH_C0 * np.asarray(g.sh_dc, dtype=np.float64)) * 255.0
    alpha = 255.0 / (1.0 + np.exp(-np.asarray(g.opacity_logits, dtype=np.float64)))
    out["rgba"] = _u8(np.concatenate([rgb, alpha[:, None]], axis=1))
    q = np.asarray(g.rotations, dtype=np.float64)
    out["rotation"] = _u8(q / np.linalg.norm(q, axis=1, keepdims=True) * 128.0 + 128.0)
    return out


def decode(records: np.ndarray) -> Gaussians:
    """Records back to splats; alpha is clipped to [½, 254.5]/255 so that 0 and 255 give
    finite opacity logits."""
    rgba = records["rgba"].astype(np.float64) / 255.0
    alpha = np.clip(rgba[:, 3], 0.5 / 255.0, 1.0 - 0.5 / 255.0)
    return Gaussians.from_arrays(
        records["position"],
        (records["rotation"].astype(np.float64) - 128.0) / 128.0,
        np.log(np.maximum(records["scale"].astype(np.float64), 1e-30)),
        np.log(alpha / (1.0 - alpha)),
        (rgba[:, :3] - 0.5) / SH_C0,
    )


def write_splat(path: str | os.PathLike, g: Gaussians, protect: tuple[str | os.PathLike, ...] = ()) -> int:
    """Write ``g`` as a ``.splat`` file atomically; return its size in bytes."""
    if len(g) == 0:
        raise SplatrigError("cannot write zero splats", path)
    data = encode(g).tobytes()
    with atomic_path(path, protect) as tmp:
        tmp.write_bytes(data)
    return len(data)


def read_splat(path: str | os.PathLike) -> np.ndarray:
    """Read the records of a ``.splat`` file (see :func:`decode`)."""
    try:
        size = os.path.getsize(path)
    except OSError as e:
        raise SplatrigError(f"cannot read ({e.strerror})", path) from None
    if size == 0 or size % RECORD.itemsize:
        raise SplatrigError(f"{size} bytes is not a whole number of 32-byte .splat records", path)
    return np.fromfile(path, dtype=RECORD)
