"""The Gaussian-splat data model and its INRIA 3DGS PLY reader/writer.

A :class:`Gaussians` holds N splats as float32 numpy arrays:

* ``means`` (N, 3): centres, in the file's frame and units.
* ``rotations`` (N, 4): quaternions **w, x, y, z**, as stored (not necessarily unit
  length; use :meth:`Gaussians.unit_rotations`).
* ``log_scales`` (N, 3): natural-log standard deviations along the local axes.
* ``opacity_logits`` (N,): opacity before the sigmoid.
* ``sh_dc`` (N, 3): degree-0 SH colour coefficients (``rgb = 0.5 + C0 * sh_dc``).
* ``sh_rest`` (N, K, 3): higher SH coefficients, K = (degree+1)² − 1 ∈ {0, 3, 8, 15},
  band-major with the colour channel innermost (the PLY stores them channel-major).
* ``extra``: any other per-splat properties of the file, carried through untouched
  (each (N,), in the file's dtype). The PLY normals ``nx, ny, nz`` live here too.

PLY mapping (``../shared/docs/FORMATS.md``): properties are matched by name, never by
position: ``x y z`` → means, ``f_dc_c`` → ``sh_dc[:, c]``, ``f_rest_(c·K + j)`` →
``sh_rest[:, j, c]``, ``opacity``, ``scale_i``, ``rot_i`` (w, x, y, z); anything else
→ ``extra``.

* **Quaternions** are kept exactly as stored: trainers write them unnormalised, and
  that is normal. Normalise on use (:meth:`Gaussians.unit_rotations`); only zero-length
  or non-finite ones are refused.
* **2D splats** (files without ``scale_2``, e.g. 2DGS surfels) get a third log-scale of
  :data:`FLAT_LOG_SCALE` (a scale of ~1e-7, flat for any practical unit) so that every
  consumer sees (N, 3) scales; :func:`save_ply` drops it again for such splats.
* **Round trip**: :func:`load_ply` remembers the file's property order, type spellings,
  comments and the original values of standard properties not stored as float32
  (``Gaussians._ply``), so :func:`save_ply` writes every property back bit-identically
  (for a ``binary_little_endian`` vertex-only file, the whole file is byte-identical).
  Output is always ``binary_little_endian``; other PLY elements are not carried.
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from . import quaternion
from .atomic import atomic_path
from .errors import SplatrigError
from .ply import CHUNK_ROWS, TYPE_NAMES, PlyElement, PlyProperty, read_element, read_header, write_ply

SH_C0 = 0.28209479177387814
#: SH degree -> K, the number of higher coefficients per colour channel.
SH_REST_PER_DEGREE = {0: 0, 1: 3, 2: 8, 3: 15}
#: Third log-scale given to 2D splats read from files without ``scale_2``.
FLAT_LOG_SCALE = np.float32(-16.0)
#: Quaternions shorter than this are refused as "zero-length".
MIN_ROTATION_NORM = 1e-8
NORMALS = ("nx", "ny", "nz")
#: Properties a 3DGS PLY must have (``scale_2`` and ``f_rest_*`` are optional).
REQUIRED = ("x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", "opacity", "scale_0", "scale_1") + tuple(
    f"rot_{i}" for i in range(4)
)


@dataclass(frozen=True)
class PlyLayout:
    """How a :class:`Gaussians` was stored, so that :func:`save_ply` can write it back
    bit-identically: the vertex properties in file order (with their type spellings), the
    header's comment lines, and the exact values of standard properties whose file type
    is not float32 (name -> (N,) array)."""

    source: str
    properties: tuple[PlyProperty, ...]
    meta_lines: tuple[str, ...]
    raw: dict[str, np.ndarray]

    def has(self, name: str) -> bool:
        return any(p.name == name for p in self.properties)


@dataclass
class Gaussians:
    means: np.ndarray
    rotations: np.ndarray
    log_scales: np.ndarray
    opacity_logits: np.ndarray
    sh_dc: np.ndarray
    sh_rest: np.ndarray
    extra: dict[str, np.ndarray] = field(default_factory=dict)
    #: Set by :func:`load_ply`; kept by :meth:`copy_with` and :meth:`subset`.
    _ply: PlyLayout | None = field(default=None, repr=False, compare=False)

    @classmethod
    def from_arrays(
        cls,
        means: np.ndarray,
        rotations: np.ndarray | None = None,
        log_scales: np.ndarray | None = None,
        opacity_logits: np.ndarray | None = None,
        sh_dc: np.ndarray | None = None,
        sh_rest: np.ndarray | None = None,
        *,
        sh_degree: int = 0,
        scale: float = 0.01,
        opacity: float = 0.9,
        extra: dict[str, np.ndarray] | None = None,
    ) -> Gaussians:
        """Build splats from (N, 3) ``means``, defaulting what is not given: identity
        rotations, isotropic ``scale`` (same units as ``means``), ``opacity`` in (0, 1),
        mid-grey colour and zero higher SH of ``sh_degree``. Arrays become float32."""
        means = np.ascontiguousarray(means, dtype=np.float32).reshape(-1, 3)
        n = len(means)

        def f32(a: np.ndarray | None, default: np.ndarray) -> np.ndarray:
            return np.ascontiguousarray(default if a is None else a, dtype=np.float32)

        identity = np.zeros((n, 4), np.float32)
        identity[:, 0] = 1.0
        return cls(
            means=means,
            rotations=f32(rotations, identity),
            log_scales=f32(log_scales, np.full((n, 3), np.log(scale))),
            opacity_logits=f32(opacity_logits, np.full(n, np.log(opacity / (1.0 - opacity)))),
            sh_dc=f32(sh_dc, np.zeros((n, 3))),
            sh_rest=f32(sh_rest, np.zeros((n, SH_REST_PER_DEGREE[sh_degree], 3))),
            extra=dict(extra or {}),
        )

    def __len__(self) -> int:
        return int(self.means.shape[0])

    @property
    def sh_degree(self) -> int:
        return {k: d for d, k in SH_REST_PER_DEGREE.items()}[self.sh_rest.shape[1]]

    @property
    def num_sh_bases(self) -> int:
        """(degree + 1)²: SH coefficients per colour channel, DC included."""
        return int(self.sh_rest.shape[1]) + 1

    def unit_rotations(self) -> np.ndarray:
        """(N, 4) float32 unit quaternions w, x, y, z."""
        return quaternion.normalize(self.rotations).astype(np.float32, copy=False)

    def scales(self) -> np.ndarray:
        """(N, 3) float32 standard deviations along the local axes (``exp(log_scales)``)."""
        return np.exp(self.log_scales)

    def opacities(self) -> np.ndarray:
        """(N,) float32 opacity in [0, 1] (sigmoid of the logits, overflow-free)."""
        return np.exp(-np.logaddexp(np.float32(0.0), -self.opacity_logits))

    def colors(self) -> np.ndarray:
        """(N, 3) float32 view-independent rgb ``0.5 + C0 · sh_dc``, clipped to [0, 1]."""
        return np.clip(0.5 + np.float32(SH_C0) * self.sh_dc, 0.0, 1.0)

    def covariances(self) -> np.ndarray:
        """(N, 3, 3) float32 ``Σ = R S Sᵀ Rᵀ`` with S = diag(exp(log_scales))."""
        r = quaternion.to_matrix(self.unit_rotations())
        return (r * np.exp(2.0 * self.log_scales)[:, None, :]) @ r.transpose(0, 2, 1)

    def copy_with(self, **fields: object) -> Gaussians:
        """A shallow copy with some fields replaced (e.g. skinned ``means``/``rotations``);
        the file layout is kept, so the result saves with the source's properties."""
        return dataclasses.replace(self, **fields)

    def subset(self, index: np.ndarray | slice) -> Gaussians:
        """The splats selected by ``index`` (bool mask, integer indices or slice)."""
        layout = self._ply
        if layout is not None:
            layout = dataclasses.replace(layout, raw={k: v[index] for k, v in layout.raw.items()})
        return Gaussians(
            self.means[index],
            self.rotations[index],
            self.log_scales[index],
            self.opacity_logits[index],
            self.sh_dc[index],
            self.sh_rest[index],
            {k: v[index] for k, v in self.extra.items()},
            layout,
        )

    def validate(self, path: str | os.PathLike | None = None) -> None:
        """Raise :class:`SplatrigError` (naming ``path``) if the arrays' shapes disagree."""
        n = len(self)
        k = np.shape(self.sh_rest)[1] if np.ndim(self.sh_rest) == 3 else -1
        if k not in SH_REST_PER_DEGREE.values():
            raise SplatrigError(
                f"sh_rest has shape {np.shape(self.sh_rest)}, expected (N, K, 3), K in 0/3/8/15", path
            )
        names = ("means", "rotations", "log_scales", "opacity_logits", "sh_dc", "sh_rest")
        for name, shape in zip(names, _shapes(n, k), strict=True):
            if np.shape(getattr(self, name)) != shape:
                raise SplatrigError(
                    f"{name} has shape {np.shape(getattr(self, name))}, expected {shape}", path
                )
        standard = _columns(self)
        for name, a in self.extra.items():
            if name in standard:
                raise SplatrigError(f"extra property {name!r} clashes with a 3DGS property", path)
            if np.shape(a) != (n,):
                raise SplatrigError(f"extra property {name!r} has shape {np.shape(a)}, expected ({n},)", path)


def _shapes(n: int, k: int) -> tuple[tuple[int, ...], ...]:
    """Shapes of means, rotations, log_scales, opacity_logits, sh_dc, sh_rest."""
    return (n, 3), (n, 4), (n, 3), (n,), (n, 3), (n, k, 3)


def _columns(g: Gaussians) -> dict[str, tuple[np.ndarray, int]]:
    """PLY property name -> (array (N, m), column) holding it: the one name mapping.

    The arrays are views of ``g``'s fields (``sh_rest`` flattened to (N, 3K), where
    ``f_rest_(c·K + j)`` is column ``3j + c``), so :func:`load_ply` fills them in place.
    """
    n, k = len(g), g.sh_rest.shape[1]
    rest = g.sh_rest.reshape(n, 3 * k)
    cols = {name: (g.means, i) for i, name in enumerate("xyz")}
    cols |= {f"f_dc_{c}": (g.sh_dc, c) for c in range(3)}
    cols |= {f"f_rest_{c * k + j}": (rest, 3 * j + c) for c in range(3) for j in range(k)}
    cols["opacity"] = (g.opacity_logits.reshape(n, 1), 0)
    cols |= {f"scale_{i}": (g.log_scales, i) for i in range(3)}
    cols |= {f"rot_{i}": (g.rotations, i) for i in range(4)}
    return cols


class _Run(NamedTuple):
    """Properties side by side in a PLY row, of one type, held in evenly spaced columns
    of one array: copied as one 2-D block instead of property by property."""

    offset: int
    dtype: np.dtype
    array: np.ndarray
    column: int
    step: int
    count: int


def _runs(row: np.dtype, targets: list[tuple[str, np.ndarray, int]]) -> list[_Run]:
    """Group ``(property, array, column)`` targets, in row order, into :class:`_Run` blocks."""
    runs: list[_Run] = []
    for name, array, column in targets:
        dtype, offset = row.fields[name][:2]
        last = runs[-1] if runs else None
        if last and last.array is array and last.dtype == dtype:
            adjacent = offset == last.offset + last.count * dtype.itemsize
            step = column - last.column if last.count == 1 else last.step
            if adjacent and step > 0 and column == last.column + step * last.count:
                runs[-1] = last._replace(step=step, count=last.count + 1)
                continue
        runs.append(_Run(offset, dtype, array, column, 1, 1))
    return runs


def _copy(runs: list[_Run], chunk: np.ndarray, first: int, *, to_chunk: bool) -> None:
    """Copy rows ``first : first + len(chunk)`` between the arrays and a structured chunk."""
    row_bytes = chunk.view(np.uint8).reshape(len(chunk), chunk.dtype.itemsize)
    for r in runs:
        block = row_bytes[:, r.offset : r.offset + r.count * r.dtype.itemsize].view(r.dtype)
        mem = r.array[first : first + len(chunk), r.column : r.column + r.step * (r.count - 1) + 1 : r.step]
        if to_chunk:
            block[...] = mem
        else:
            mem[...] = block


def _vertex_layout(header_props: tuple[PlyProperty, ...], path: Path) -> int:
    """Check the 3DGS properties of a vertex element; return the SH degree."""
    names = {p.name for p in header_props}
    missing = [n for n in REQUIRED if n not in names]
    if missing:
        raise SplatrigError(f"not a 3DGS splat PLY: missing vertex properties {missing}", path)
    rest = sorted(n for n in names if n.startswith("f_rest_"))
    degree = {3 * k: d for d, k in SH_REST_PER_DEGREE.items()}.get(len(rest))
    if degree is None or set(rest) != {f"f_rest_{i}" for i in range(len(rest))}:
        raise SplatrigError(
            f"{len(rest)} f_rest properties; expected f_rest_0.. of count 0, 9, 24 or 45 (SH degree 0-3)",
            path,
        )
    for p in header_props:
        standard = p.name in REQUIRED or p.name == "scale_2" or p.name.startswith("f_rest_")
        if standard and p.code not in ("f4", "f8"):
            raise SplatrigError(f"property {p.name!r} has type {p.type_name}, expected float", path)
    return degree


def load_ply(path: str | os.PathLike) -> Gaussians:
    """Read an INRIA 3DGS PLY (ascii, binary little- or big-endian) by property name.

    Raises :class:`SplatrigError` naming ``path`` for anything unusable: not a PLY,
    broken header, truncated body, missing or wrongly counted 3DGS properties, zero
    splats, NaN/Inf in a 3DGS property, or a zero-length quaternion.
    """
    path = Path(path)
    header = read_header(path)
    vertex = header.element("vertex")
    if vertex is None:
        raise SplatrigError("PLY file has no 'vertex' element", path)
    if header.element("chunk") is not None and any(p.name == "packed_position" for p in vertex.properties):
        raise SplatrigError("a compressed (SuperSplat) PLY, not an INRIA 3DGS PLY", path)
    degree = _vertex_layout(vertex.properties, path)
    n = vertex.count
    if n == 0:
        raise SplatrigError("PLY file holds zero splats", path)
    g = Gaussians(*(np.empty(shape, np.float32) for shape in _shapes(n, SH_REST_PER_DEGREE[degree])))
    g.log_scales[:, 2] = FLAT_LOG_SCALE
    columns = _columns(g)
    raw: dict[str, np.ndarray] = {}
    targets: list[tuple[str, np.ndarray, int]] = []
    for p in vertex.properties:
        if p.name not in columns:
            g.extra[p.name] = np.empty(n, np.dtype(p.code))
            targets.append((p.name, g.extra[p.name].reshape(n, 1), 0))
            continue
        targets.append((p.name, *columns[p.name]))
        if p.code != "f4":
            raw[p.name] = np.empty(n, np.dtype(p.code))
            targets.append((p.name, raw[p.name].reshape(n, 1), 0))
    first, runs = 0, []
    for chunk in read_element(path, header, "vertex"):
        runs = runs or _runs(chunk.dtype, targets)
        with np.errstate(over="ignore"):  # float64 beyond float32 range becomes Inf, refused below
            _copy(runs, chunk, first, to_chunk=False)
        first += len(chunk)
    _check_values(g, path)
    g._ply = PlyLayout(os.fspath(path), vertex.properties, header.meta_lines, raw)
    return g


def _check_values(g: Gaussians, path: Path) -> None:
    arrays = (g.means, g.rotations, g.log_scales, g.opacity_logits, g.sh_dc, g.sh_rest)
    rows = [slice(i, i + CHUNK_ROWS) for i in range(0, len(g), CHUNK_ROWS)]  # chunks stay in cache
    if not all(np.isfinite(a[r]).all() for r in rows for a in arrays):
        for name, (array, column) in _columns(g).items():
            bad = np.flatnonzero(~np.isfinite(array[:, column]))
            if len(bad):
                raise SplatrigError(
                    f"property {name!r} is NaN or Inf in {len(bad)} splats (first: splat {bad[0]})", path
                )
    norms = np.sqrt(np.einsum("ij,ij->i", g.rotations, g.rotations))
    zero = np.flatnonzero(norms < MIN_ROTATION_NORM)
    if len(zero):
        raise SplatrigError(
            f"{len(zero)} splats have a zero-length rotation quaternion (first: splat {zero[0]})", path
        )


def _output_properties(g: Gaussians, compact: bool, path: Path) -> list[PlyProperty]:
    """The vertex properties to write: the source file's, in its order and types, then
    any new ones in the reference trainer's order, then new extras."""
    layout = g._ply
    default = ["x", "y", "z", *NORMALS] + [n for n in _columns(g) if n not in ("x", "y", "z")]
    default += [n for n in g.extra if n not in NORMALS]
    drop = {n for n in default if compact and n.startswith("f_rest_")}
    if layout is not None:
        drop |= {n for n in ("scale_2", *NORMALS) if not layout.has(n) and n not in g.extra}
    wanted = [n for n in default if n not in drop]
    old = [p for p in layout.properties if p.name in wanted] if layout is not None else []
    new = []
    for name in wanted:
        if any(p.name == name for p in old):
            continue
        code = np.dtype(g.extra[name].dtype).str[1:] if name in g.extra else "f4"
        if code not in TYPE_NAMES:
            raise SplatrigError(
                f"extra property {name!r} has dtype {g.extra[name].dtype}, not a PLY type", path
            )
        new.append(PlyProperty(name, TYPE_NAMES[code]))
    return old + new


def save_ply(g: Gaussians, path: str | os.PathLike, *, compact: bool = False) -> None:
    """Write ``g`` as a binary little-endian 3DGS PLY, atomically, streamed in chunks.

    ``compact=True`` leaves out the higher SH (``f_rest_*``). Splats read by
    :func:`load_ply` keep their file's property order, types and comments; the file they
    were read from is never overwritten.
    """
    path = Path(path)
    g.validate(path)
    if len(g) == 0:
        raise SplatrigError("refusing to write a PLY with zero splats", path)
    element = PlyElement("vertex", len(g), tuple(_output_properties(g, compact, path)))
    n = len(g)
    sources = _columns(g) | {name: (a.reshape(n, 1), 0) for name, a in g.extra.items()}
    zeros = np.broadcast_to(np.float32(0.0), (n, len(NORMALS)))
    sources |= {name: (zeros, i) for i, name in enumerate(NORMALS) if name not in sources}
    if g._ply is not None:
        for name, original in g._ply.raw.items():
            if len(original) == n:  # keep the exact value wherever it is unchanged
                col = sources[name][0][:, sources[name][1]]
                kept = np.where(col == original.astype(np.float32), original, col)
                sources[name] = (kept.reshape(n, 1), 0)
    runs = _runs(element.dtype("<"), [(p.name, *sources[p.name]) for p in element.properties])
    protect = () if g._ply is None else (g._ply.source,)
    with atomic_path(path, protect=protect) as tmp:
        write_ply(tmp, element, _rows(element, runs), g._ply.meta_lines if g._ply else ())


def _rows(element: PlyElement, runs: list[_Run]) -> Iterator[np.ndarray]:
    """Fill PLY row chunks from the arrays, one reused buffer (see ``write_ply``)."""
    buf = np.empty(min(CHUNK_ROWS, element.count), dtype=element.dtype("<"))
    for first in range(0, element.count, CHUNK_ROWS):
        part = buf[: min(CHUNK_ROWS, element.count - first)]
        _copy(runs, part, first, to_chunk=True)
        yield part
