"""SuperSplat / PlayCanvas ``compressed.ply``: 16 bytes per splat plus optional 8-bit SH.

Layout (``binary_little_endian``; element and property order is fixed, readers check
it):

* ``chunk`` (one row per 256 consecutive splats), 18 ``float``: ``min_x min_y min_z
  max_x max_y max_z`` (centres), ``min_scale_x … max_scale_z`` (log scales),
  ``min_r min_g min_b max_r max_g max_b`` (base colour ``0.5 + C0·f_dc``).
* ``vertex``, 4 ``uint``:

  - ``packed_position``: x in bits 21–31 (11 bits), y in 11–20 (10), z in 0–10 (11),
    each ``round(t · (2^bits − 1))`` with ``t`` the position inside the chunk's box;
  - ``packed_rotation``: bits 30–31 the index (in w, x, y, z order) of the unit
    quaternion's largest-magnitude component, made positive; the other three, in
    w, x, y, z order, in bits 20–29, 10–19, 0–9, each ``round((v/√2 + ½) · 1023)``
    (the three lie in ±1/√2);
  - ``packed_scale``: log scales (clamped to ±20) as 11-10-11 inside the chunk range;
  - ``packed_color``: R in bits 24–31, G 16–23, B 8–15 inside the chunk's colour
    range, A in 0–7 = ``round(sigmoid(opacity) · 255)``.
* ``sh`` (only for SH degree ≥ 1): ``uchar f_rest_0 … f_rest_{3K−1}``, channel-major
  as in the INRIA PLY, each ``floor((v/8 + ½) · 256)`` clamped to 0..255, as PlayCanvas'
  splat-transform writes them; decoded as ``((q + ½)/256 − ½) · 8`` (0 and 255 map to
  ∓4), so values inside ±(4 − 1/32) come back within 1/64. (The PlayCanvas engine
  decodes ``q · 8/255 − 4`` instead, within another 1/64.)

Splats are written in the order given (default: Morton order of the centres, so
chunks are compact). For an animation, compute the order once from the rest splats
(:func:`morton_order`) and pass it to every frame: splat ``i`` of every frame file is
then the same splat, and chunks stay compact because neighbours move together.
Per-splat extra properties and normals are not part of the format and are dropped.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from ..atomic import atomic_path
from ..errors import SplatrigError
from ..gaussians import SH_C0, SH_REST_PER_DEGREE, Gaussians
from ..ply import PlyHeader, read_element, read_header

CHUNK_SIZE = 256
CHUNK_PROPERTIES = (
    tuple(f"{bound}_{axis}" for bound in ("min", "max") for axis in "xyz")
    + tuple(f"{bound}_scale_{axis}" for bound in ("min", "max") for axis in "xyz")
    + tuple(f"{bound}_{c}" for bound in ("min", "max") for c in "rgb")
)
VERTEX_PROPERTIES = ("packed_position", "packed_rotation", "packed_scale", "packed_color")
LOG_SCALE_LIMIT = 20.0
SH_RANGE = 4.0
#: Bits of the x, y, z fields of packed_position / packed_scale.
BITS_111011 = (11, 10, 11)
SHIFTS_111011 = (21, 11, 0)


@dataclass
class CompressedSplats:
    """The three elements of a compressed PLY, as arrays.

    Attributes:
        chunks: (C, 18) float32, columns in :data:`CHUNK_PROPERTIES` order.
        packed: (N, 4) uint32, columns in :data:`VERTEX_PROPERTIES` order.
        sh: (N, 3K) uint8 quantised ``f_rest`` (channel-major), or None.
    """

    chunks: np.ndarray
    packed: np.ndarray
    sh: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.packed.shape[0])


def morton_order(means: np.ndarray) -> np.ndarray:
    """(N,) permutation sorting (N, 3) centres along a 3-D Morton (Z-order) curve of
    10 bits per axis over their bounding box."""
    p = np.asarray(means, dtype=np.float64)
    lo, hi = p.min(axis=0), p.max(axis=0)
    q = np.clip((p - lo) / np.where(hi > lo, hi - lo, 1.0) * 1023.0, 0, 1023).astype(np.uint64)

    def spread(v: np.ndarray) -> np.ndarray:  # 10 bits -> every third bit of 30
        v = (v | (v << np.uint64(16))) & np.uint64(0x030000FF)
        v = (v | (v << np.uint64(8))) & np.uint64(0x0300F00F)
        v = (v | (v << np.uint64(4))) & np.uint64(0x030C30C3)
        return (v | (v << np.uint64(2))) & np.uint64(0x09249249)

    code = spread(q[:, 0]) << np.uint64(2) | spread(q[:, 1]) << np.uint64(1) | spread(q[:, 2])
    return np.argsort(code, kind="stable")


def _chunked(values: np.ndarray) -> np.ndarray:
    """(N, d) -> (C, 256, d), the last chunk padded by repeating its last row (which
    leaves chunk minima and maxima unchanged)."""
    n = len(values)
    pad = -n % CHUNK_SIZE
    if pad:
        values = np.concatenate([values, np.repeat(values[-1:], pad, axis=0)])
    return values.reshape(-1, CHUNK_SIZE, values.shape[1])


def _quantise_in_chunks(
    values: np.ndarray, bits: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-chunk min/max of (N, d) values and each value's integer code in that range."""
    chunks = _chunked(values.astype(np.float64))
    lo, hi = chunks.min(axis=1), chunks.max(axis=1)
    span = hi - lo
    t = np.where(span[:, None] > 0, (chunks - lo[:, None]) / np.where(span > 0, span, 1.0)[:, None], 0.0)
    top = np.asarray([(1 << b) - 1 for b in bits], dtype=np.float64)
    codes = np.rint(np.clip(t, 0.0, 1.0) * top).astype(np.uint32).reshape(-1, len(bits))[: len(values)]
    return lo.astype(np.float32), hi.astype(np.float32), codes


def _pack(codes: np.ndarray, shifts: tuple[int, ...]) -> np.ndarray:
    out = np.zeros(len(codes), dtype=np.uint32)
    for j, s in enumerate(shifts):
        out |= codes[:, j] << np.uint32(s)
    return out


def _pack_rotations(q: np.ndarray) -> np.ndarray:
    """(N, 4) w,x,y,z -> (N,) uint32 "largest index + three 10-bit" codes."""
    q = q / np.linalg.norm(q, axis=1, keepdims=True)
    largest = np.argmax(np.abs(q), axis=1)
    q = q * np.where(q[np.arange(len(q)), largest] < 0, -1.0, 1.0)[:, None]
    keep = np.ones_like(q, dtype=bool)
    keep[np.arange(len(q)), largest] = False
    rest = q[keep].reshape(-1, 3)
    codes = np.rint(np.clip(rest / np.sqrt(2.0) + 0.5, 0.0, 1.0) * 1023.0).astype(np.uint32)
    return _pack(codes, (20, 10, 0)) | (largest.astype(np.uint32) << np.uint32(30))


def _sigmoid(x: np.ndarray) -> np.ndarray:
    return 0.5 * (1.0 + np.tanh(0.5 * x))


def encode(g: Gaussians, order: np.ndarray | None = None) -> CompressedSplats:
    """Compress ``g`` (reordered by ``order``, default :func:`morton_order`)."""
    if len(g) == 0:
        raise SplatrigError("cannot compress zero splats")
    order = morton_order(g.means) if order is None else np.asarray(order)
    if order.shape != (len(g),):
        raise SplatrigError(f"splat order has shape {order.shape}, expected ({len(g)},)")
    means = np.asarray(g.means, dtype=np.float64)[order]
    rot = np.asarray(g.rotations, dtype=np.float64)[order]
    log_scales = np.clip(np.asarray(g.log_scales, dtype=np.float64)[order], -LOG_SCALE_LIMIT, LOG_SCALE_LIMIT)
    rgb = 0.5 + SH_C0 * np.asarray(g.sh_dc, dtype=np.float64)[order]
    alpha = _sigmoid(np.asarray(g.opacity_logits, dtype=np.float64)[order])
    p_lo, p_hi, p_codes = _quantise_in_chunks(means, BITS_111011)
    s_lo, s_hi, s_codes = _quantise_in_chunks(log_scales, BITS_111011)
    c_lo, c_hi, c_codes = _quantise_in_chunks(rgb, (8, 8, 8))
    a_code = np.rint(np.clip(alpha, 0.0, 1.0) * 255.0).astype(np.uint32)
    packed = np.stack(
        [
            _pack(p_codes, SHIFTS_111011),
            _pack_rotations(rot),
            _pack(s_codes, SHIFTS_111011),
            _pack(c_codes, (24, 16, 8)) | a_code,
        ],
        axis=1,
    )
    chunks = np.concatenate([p_lo, p_hi, s_lo, s_hi, c_lo, c_hi], axis=1).astype(np.float32)
    sh = None
    if g.sh_rest.shape[1]:
        channel_major = np.swapaxes(np.asarray(g.sh_rest, dtype=np.float64)[order], 1, 2).reshape(len(g), -1)
        sh = np.clip(np.floor((channel_major / (2 * SH_RANGE) + 0.5) * 256.0), 0, 255).astype(np.uint8)
    return CompressedSplats(chunks, packed, sh)


def _unpack(packed: np.ndarray, shifts: tuple[int, ...], bits: tuple[int, ...]) -> np.ndarray:
    return np.stack(
        [
            ((packed >> np.uint32(s)) & np.uint32((1 << b) - 1)) / float((1 << b) - 1)
            for s, b in zip(shifts, bits, strict=True)
        ],
        axis=1,
    )


def decode(c: CompressedSplats) -> Gaussians:
    """Expand compressed splats (in file order) back to a :class:`Gaussians`."""
    n = len(c)
    which = np.arange(n) // CHUNK_SIZE
    ch = c.chunks.astype(np.float64)[which]

    def lerp(t: np.ndarray, lo: int) -> np.ndarray:
        return ch[:, lo : lo + 3] * (1.0 - t) + ch[:, lo + 3 : lo + 6] * t

    means = lerp(_unpack(c.packed[:, 0], SHIFTS_111011, BITS_111011), 0)
    log_scales = lerp(_unpack(c.packed[:, 2], SHIFTS_111011, BITS_111011), 6)
    rgb = lerp(_unpack(c.packed[:, 3], (24, 16, 8), (8, 8, 8)), 12)
    alpha = (c.packed[:, 3] & np.uint32(0xFF)) / 255.0
    with np.errstate(divide="ignore"):
        logits = np.where(alpha <= 0, -40.0, np.where(alpha >= 1, 40.0, np.log(alpha / (1.0 - alpha))))
    abc = (_unpack(c.packed[:, 1], (20, 10, 0), (10, 10, 10)) - 0.5) * np.sqrt(2.0)
    largest = (c.packed[:, 1] >> np.uint32(30)).astype(np.int64)
    rot = np.zeros((n, 4))
    keep = np.ones((n, 4), dtype=bool)
    keep[np.arange(n), largest] = False
    rot[keep] = abc.reshape(-1)
    rot[np.arange(n), largest] = np.sqrt(np.maximum(0.0, 1.0 - (abc**2).sum(axis=1)))
    k = 0 if c.sh is None else c.sh.shape[1] // 3
    sh_rest = np.zeros((n, k, 3))
    if k:
        q = c.sh.astype(np.float64)
        t = np.where(q == 0, 0.0, np.where(q == 255, 1.0, (q + 0.5) / 256.0))
        sh_rest = np.swapaxes(((t - 0.5) * 2 * SH_RANGE).reshape(n, 3, k), 1, 2)
    return Gaussians.from_arrays(
        means,
        rot,
        log_scales,
        logits,
        (rgb - 0.5) / SH_C0,
        sh_rest,
        sh_degree={v: d for d, v in SH_REST_PER_DEGREE.items()}[k],
    )


def _header(c: CompressedSplats, comment: str) -> bytes:
    lines = ["ply", "format binary_little_endian 1.0", f"comment {comment}", f"element chunk {len(c.chunks)}"]
    lines += [f"property float {p}" for p in CHUNK_PROPERTIES]
    lines += [f"element vertex {len(c)}"] + [f"property uint {p}" for p in VERTEX_PROPERTIES]
    if c.sh is not None:
        lines += [f"element sh {len(c)}"] + [f"property uchar f_rest_{i}" for i in range(c.sh.shape[1])]
    return ("\n".join(lines) + "\nend_header\n").encode("ascii")


def write_compressed_ply(
    path: str | os.PathLike,
    g: Gaussians,
    order: np.ndarray | None = None,
    protect: tuple[str | os.PathLike, ...] = (),
    comment: str = "splatrig compressed splats",
) -> int:
    """Write ``g`` as a compressed PLY atomically (see the module docstring for
    ``order``); return the file size in bytes."""
    c = encode(g, order)
    with atomic_path(path, protect) as tmp, open(tmp, "wb") as f:
        f.write(_header(c, comment))
        f.write(c.chunks.astype("<f4").tobytes())
        f.write(c.packed.astype("<u4").tobytes())
        if c.sh is not None:
            f.write(np.ascontiguousarray(c.sh).tobytes())
    return os.path.getsize(path)


def _check_layout(header: PlyHeader, path: str | os.PathLike) -> None:
    def props(name: str) -> tuple[tuple[str, str], ...]:
        e = header.element(name)
        return () if e is None else tuple((p.name, p.code) for p in e.properties)

    names = [e.name for e in header.elements]
    ok = (
        names[:2] == ["chunk", "vertex"]
        and props("chunk") == tuple((p, "f4") for p in CHUNK_PROPERTIES)
        and props("vertex") == tuple((p, "u4") for p in VERTEX_PROPERTIES)
        and header.elements[0].count == -(-header.elements[1].count // CHUNK_SIZE)
    )
    if len(names) == 3:
        k3 = len(props("sh"))
        ok = (
            ok
            and names[2] == "sh"
            and k3 in (9, 24, 45)
            and props("sh") == tuple((f"f_rest_{i}", "u1") for i in range(k3))
            and header.elements[2].count == header.elements[1].count
        )
    if not ok or len(names) not in (2, 3) or header.format == "ascii":
        raise SplatrigError("not a SuperSplat compressed PLY (chunk/vertex[/sh] layout expected)", path)


def read_compressed_ply(path: str | os.PathLike) -> CompressedSplats:
    """Read a compressed PLY's three elements (no decoding; see :func:`decode`)."""
    header = read_header(path)
    _check_layout(header, path)

    def table(name: str) -> np.ndarray:
        rows = np.concatenate(list(read_element(path, header, name)))
        return rows.view(rows.dtype[0]).reshape(len(rows), -1)

    sh = table("sh") if header.element("sh") is not None else None
    return CompressedSplats(table("chunk").astype(np.float32), table("vertex").astype(np.uint32), sh)
