"""The PLY container: header parsing and chunked element I/O with numpy structured dtypes.

This module knows PLY (elements, typed properties, ascii / binary little- / big-endian
bodies) but nothing about splats; :mod:`splatrig.gaussians` maps the ``vertex``
properties onto a :class:`~splatrig.gaussians.Gaussians`.

Every malformed header or body raises :class:`SplatrigError` naming the file. Declared
element counts are checked against the file size *before* anything is allocated, so a
header claiming 10¹⁸ vertices fails at once instead of exhausting memory.
"""

from __future__ import annotations

import os
import warnings
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .errors import SplatrigError

#: PLY scalar type names (both the classic and the sized spellings) -> numpy type code.
TYPE_CODES = {
    "char": "i1",
    "int8": "i1",
    "uchar": "u1",
    "uint8": "u1",
    "short": "i2",
    "int16": "i2",
    "ushort": "u2",
    "uint16": "u2",
    "int": "i4",
    "int32": "i4",
    "uint": "u4",
    "uint32": "u4",
    "float": "f4",
    "float32": "f4",
    "double": "f8",
    "float64": "f8",
}
#: numpy type code -> the classic PLY name used for properties we create.
TYPE_NAMES = {"i1": "char", "u1": "uchar", "i2": "short", "u2": "ushort", "i4": "int", "u4": "uint"} | {
    "f4": "float",
    "f8": "double",
}
BYTE_ORDER = {"binary_little_endian": "<", "binary_big_endian": ">", "ascii": "<"}
MAX_HEADER_BYTES = 1 << 20
#: Rows per chunk of streamed element I/O: a few MB, so a chunk stays in cache.
CHUNK_ROWS = 1 << 14


@dataclass(frozen=True)
class PlyProperty:
    """One property of an element: its name, the type name as spelled in the header,
    and ``list_count_type`` (the count's type name) for list properties, else ``None``."""

    name: str
    type_name: str
    list_count_type: str | None = None

    @property
    def code(self) -> str:
        """numpy type code without byte order, e.g. ``"f4"``."""
        return TYPE_CODES[self.type_name]


@dataclass(frozen=True)
class PlyElement:
    name: str
    count: int
    properties: tuple[PlyProperty, ...]

    @property
    def has_lists(self) -> bool:
        return any(p.list_count_type is not None for p in self.properties)

    def dtype(self, byte_order: str = "<") -> np.dtype:
        """Packed structured dtype of one row (scalar properties only)."""
        return np.dtype([(p.name, byte_order + p.code) for p in self.properties])


@dataclass(frozen=True)
class PlyHeader:
    """A parsed header. ``meta_lines`` are the ``comment``/``obj_info`` lines verbatim;
    ``data_offset`` is the byte offset of the body."""

    format: str
    elements: tuple[PlyElement, ...]
    meta_lines: tuple[str, ...]
    data_offset: int

    def element(self, name: str) -> PlyElement | None:
        return next((e for e in self.elements if e.name == name), None)


def _read_header_bytes(path: Path) -> bytes:
    try:
        with open(path, "rb") as f:
            head = f.read(4)
            if head not in (b"ply\n", b"ply\r"):
                raise SplatrigError("not a PLY file (does not start with 'ply')", path)
            data = head
            while b"end_header" not in data:
                block = f.read(1 << 16)
                if not block or len(data) > MAX_HEADER_BYTES:
                    raise SplatrigError("PLY header has no 'end_header' line", path)
                data += block
    except FileNotFoundError:
        raise SplatrigError("no such file", path) from None
    except IsADirectoryError:
        raise SplatrigError("is a directory, not a PLY file", path) from None
    except OSError as e:
        raise SplatrigError(f"cannot read ({e.strerror})", path) from None
    return data


def read_header(path: str | os.PathLike) -> PlyHeader:
    """Parse and validate the header of ``path``; the body sizes are checked against the file."""
    path = Path(path)
    data = _read_header_bytes(path)
    lines: list[str] = []
    offset = 0
    while True:
        end = data.find(b"\n", offset)
        if end < 0:
            raise SplatrigError("PLY header has no 'end_header' line", path)
        try:
            line = data[offset:end].decode("ascii").rstrip("\r")
        except UnicodeDecodeError:
            raise SplatrigError(f"PLY header line {len(lines) + 1} is not ASCII text", path) from None
        offset = end + 1
        if line.strip() == "end_header":
            break
        lines.append(line)
    fmt = None
    meta: list[str] = []
    elements: list[tuple[str, int, list[PlyProperty]]] = []
    for number, line in enumerate(lines[1:], start=2):
        words = line.split()

        def bad(problem: str, number: int = number, line: str = line) -> SplatrigError:
            return SplatrigError(f"PLY header line {number} ({line[:60]!r}): {problem}", path)

        if not words or words[0] in ("comment", "obj_info"):
            meta.extend([line] if words else [])
        elif words[0] == "format":
            if len(words) != 3 or words[1] not in BYTE_ORDER or words[2] != "1.0":
                raise bad("unknown format")
            if fmt is not None:
                raise bad("second 'format' line")
            fmt = words[1]
        elif words[0] == "element":
            if len(words) != 3 or not words[2].isdigit():
                raise bad("expected 'element NAME COUNT'")
            if any(e[0] == words[1] for e in elements):
                raise bad(f"element {words[1]!r} declared twice")
            elements.append((words[1], int(words[2]), []))
        elif words[0] == "property":
            if not elements:
                raise bad("property before any element")
            if len(words) == 3 and words[1] in TYPE_CODES:
                prop = PlyProperty(words[2], words[1])
            elif len(words) == 5 and words[1] == "list" and words[2] in TYPE_CODES and words[3] in TYPE_CODES:
                prop = PlyProperty(words[4], words[3], words[2])
            else:
                raise bad("expected 'property TYPE NAME' with a PLY type")
            if any(p.name == prop.name for p in elements[-1][2]):
                raise bad(f"property {prop.name!r} declared twice")
            elements[-1][2].append(prop)
        else:
            raise bad("not a PLY header keyword")
    if fmt is None:
        raise SplatrigError("PLY header has no 'format' line", path)
    header = PlyHeader(fmt, tuple(PlyElement(n, c, tuple(p)) for n, c, p in elements), tuple(meta), offset)
    _check_sizes(header, path)
    return header


def _check_sizes(header: PlyHeader, path: Path) -> None:
    """Refuse declared counts the file cannot hold (before any allocation)."""
    size = path.stat().st_size
    body = size - header.data_offset
    if header.format == "ascii":
        # Each value takes at least one character and one separator.
        values = sum(e.count * max(len(e.properties), 1) for e in header.elements if not e.has_lists)
        if values > (body + 1) // 2:
            raise SplatrigError(
                f"truncated: the header declares {values} values but the body has only {body} bytes", path
            )
        return
    end = header.data_offset
    for e in header.elements:
        if e.has_lists:
            return  # the sizes of what follows are only known by parsing
        end += e.count * e.dtype().itemsize
        if end > size:
            raise SplatrigError(
                f"truncated: the header declares {e.count} {e.name!r} rows ({end} bytes with the header) "
                f"but the file has {size} bytes",
                path,
            )


def _element_start(header: PlyHeader, name: str, path: Path) -> tuple[PlyElement, int]:
    """The element ``name`` and, for binary bodies, its byte offset (elements before it
    must have fixed-size rows); for ascii bodies, its first value's index instead."""
    offset = header.data_offset if header.format != "ascii" else 0
    for e in header.elements:
        if e.has_lists and e.name != name:
            raise SplatrigError(f"PLY element {e.name!r} has list properties (not supported here)", path)
        if e.name == name:
            if e.has_lists:
                raise SplatrigError(f"PLY element {name!r} has list properties (expected scalars)", path)
            return e, offset
        offset += e.count * (e.dtype().itemsize if header.format != "ascii" else len(e.properties))
    raise SplatrigError(f"PLY file has no {name!r} element", path)


def read_element(path: str | os.PathLike, header: PlyHeader, name: str) -> Iterator[np.ndarray]:
    """Yield the rows of element ``name`` as packed structured arrays in the file's byte
    order, in chunks of at most :data:`CHUNK_ROWS` rows (an ascii body comes as one
    native-order chunk)."""
    path = Path(path)
    element, start = _element_start(header, name, path)
    if header.format == "ascii":
        yield _read_ascii(path, header, element, start)
        return
    disk = element.dtype(BYTE_ORDER[header.format])
    with open(path, "rb") as f:
        f.seek(start)
        for first in range(0, element.count, CHUNK_ROWS):
            chunk = np.empty(min(CHUNK_ROWS, element.count - first), dtype=disk)
            if f.readinto(chunk.view(np.uint8)) != chunk.nbytes:
                raise SplatrigError(f"truncated inside {name!r} row {first}", path)
            yield chunk


def _read_ascii(path: Path, header: PlyHeader, element: PlyElement, start: int) -> np.ndarray:
    width = len(element.properties)
    needed = start + element.count * width
    with open(path, "rb") as f, warnings.catch_warnings():
        warnings.simplefilter("error", DeprecationWarning)  # numpy's "could not be read to its end"
        f.seek(header.data_offset)
        try:
            values = np.fromfile(f, dtype=np.float64, count=needed, sep=" ") if needed else np.empty(0)
        except (ValueError, DeprecationWarning):
            raise SplatrigError(
                f"ascii body holds a non-number before the end of {element.name!r}", path
            ) from None
    if len(values) != needed:
        raise SplatrigError(f"truncated: ascii body ends inside element {element.name!r}", path)
    table = values[start:].reshape(element.count, width)
    out = np.empty(element.count, dtype=element.dtype())
    for i, p in enumerate(element.properties):
        with np.errstate(invalid="ignore", over="ignore"):
            out[p.name] = table[:, i]
    return out


def write_ply(
    path: str | os.PathLike,
    element: PlyElement,
    rows: Iterable[np.ndarray],
    meta_lines: Iterable[str] = (),
) -> None:
    """Write a ``binary_little_endian`` PLY holding one element to ``path`` (already a
    temporary path: callers wrap this in :func:`splatrig.atomic.atomic_path`).

    ``rows`` yields structured arrays of ``element.dtype("<")`` whose lengths add up to
    ``element.count``; each is written before the next is requested, so one buffer
    may be refilled for every chunk.
    """
    lines = ["ply", "format binary_little_endian 1.0", *meta_lines, f"element {element.name} {element.count}"]
    lines += [f"property {p.type_name} {p.name}" for p in element.properties]
    lines.append("end_header\n")
    with open(path, "wb") as f:
        f.write("\n".join(lines).encode("ascii"))
        for chunk in rows:
            f.write(chunk.view(np.uint8).data)
