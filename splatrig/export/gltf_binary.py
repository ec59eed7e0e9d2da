"""The glTF 2.0 binary container (``.glb``): build, write atomically, read back.

A GLB is a 12-byte header (magic ``glTF``, version 2, total length), a JSON chunk
(padded with spaces to 4 bytes) and one BIN chunk (padded with zeros to 4 bytes); all
integers little-endian. :class:`GltfBuilder` collects the JSON document and packs
arrays into the one buffer, every buffer view aligned to 4 bytes (which satisfies
every accessor component type). :func:`read_glb` and :func:`accessor_array` are the
reader used by the round-trip tests.
"""

from __future__ import annotations

import json
import os
import struct
from typing import Any

import numpy as np

from ..atomic import atomic_path
from ..errors import SplatrigError

MAGIC = b"glTF"
JSON_CHUNK = 0x4E4F534A
BIN_CHUNK = 0x004E4942
#: Buffer-view targets.
ARRAY_BUFFER = 34962
ELEMENT_ARRAY_BUFFER = 34963
#: numpy dtype -> accessor componentType.
COMPONENT_TYPES = {
    np.dtype("int8"): 5120,
    np.dtype("uint8"): 5121,
    np.dtype("int16"): 5122,
    np.dtype("uint16"): 5123,
    np.dtype("uint32"): 5125,
    np.dtype("float32"): 5126,
}
DTYPES = {v: k for k, v in COMPONENT_TYPES.items()}
#: accessor type -> trailing shape of one element.
ELEMENT_SHAPES = {"SCALAR": (), "VEC2": (2,), "VEC3": (3,), "VEC4": (4,), "MAT4": (4, 4)}
TYPES = {shape: name for name, shape in ELEMENT_SHAPES.items()}


def _pad(data: bytes, fill: bytes) -> bytes:
    return data + fill * (-len(data) % 4)


class GltfBuilder:
    """Accumulates a glTF document and its binary buffer."""

    def __init__(self, generator: str = "splatrig") -> None:
        self.doc: dict[str, Any] = {"asset": {"version": "2.0", "generator": generator}}
        self._bin = bytearray()

    def _list(self, key: str) -> list:
        return self.doc.setdefault(key, [])

    def add(self, key: str, item: dict) -> int:
        """Append ``item`` to the top-level array ``key``; return its index."""
        items = self._list(key)
        items.append(item)
        return len(items) - 1

    def add_view(self, data: bytes, target: int | None = None) -> int:
        """Append raw bytes as a buffer view (4-byte aligned); return its index."""
        offset = len(self._bin)
        self._bin += _pad(bytes(data), b"\0")
        view: dict[str, Any] = {"buffer": 0, "byteOffset": offset, "byteLength": len(data)}
        if target is not None:
            view["target"] = target
        return self.add("bufferViews", view)

    def add_accessor(
        self,
        array: np.ndarray,
        target: int | None = None,
        normalized: bool = False,
        bounds: bool = False,
    ) -> int:
        """Append ``array`` (count, *element shape) as a tightly packed accessor.

        ``bounds`` writes ``min``/``max`` (required for POSITION and animation inputs).
        Matrices are written column-major as glTF requires (pass them row-major, as
        splatrig stores them).
        """
        array = np.asarray(array)
        if array.dtype not in COMPONENT_TYPES:
            raise TypeError(f"no glTF component type for {array.dtype}")
        shape = array.shape[1:]
        data = np.swapaxes(array, -1, -2) if shape == (4, 4) else array
        acc: dict[str, Any] = {
            "bufferView": self.add_view(
                np.ascontiguousarray(data).astype(array.dtype.newbyteorder("<")).tobytes(), target
            ),
            "componentType": COMPONENT_TYPES[array.dtype],
            "count": int(array.shape[0]),
            "type": TYPES[shape],
        }
        if normalized:
            acc["normalized"] = True
        if bounds:
            flat = array.reshape(len(array), -1)
            acc["min"] = flat.min(axis=0).tolist()
            acc["max"] = flat.max(axis=0).tolist()
        return self.add("accessors", acc)

    def glb_bytes(self) -> bytes:
        """The whole file."""
        doc = dict(self.doc)
        if self._bin:
            doc["buffers"] = [{"byteLength": len(self._bin)}]
        text = _pad(json.dumps(doc, separators=(",", ":")).encode("utf-8"), b" ")
        chunks = struct.pack("<II", len(text), JSON_CHUNK) + text
        if self._bin:
            chunks += struct.pack("<II", len(self._bin), BIN_CHUNK) + bytes(self._bin)
        return MAGIC + struct.pack("<II", 2, 12 + len(chunks)) + chunks

    def write(self, path: str | os.PathLike, protect: tuple[str | os.PathLike, ...] = ()) -> int:
        """Write the GLB atomically; return its size in bytes."""
        data = self.glb_bytes()
        with atomic_path(path, protect) as tmp:
            tmp.write_bytes(data)
        return len(data)


def read_glb(path: str | os.PathLike) -> tuple[dict, bytes]:
    """Parse a GLB into its JSON document and BIN chunk (``b""`` when absent)."""
    try:
        data = open(path, "rb").read()  # noqa: SIM115 (whole small file)
    except OSError as e:
        raise SplatrigError(f"cannot read ({e.strerror})", path) from None
    if len(data) < 20 or data[:4] != MAGIC:
        raise SplatrigError("not a glTF binary (.glb) file", path)
    version, length = struct.unpack_from("<II", data, 4)
    if version != 2 or length != len(data):
        raise SplatrigError(f"GLB header says version {version}, {length} bytes; file has {len(data)}", path)
    json_len, kind = struct.unpack_from("<II", data, 12)
    if kind != JSON_CHUNK or 20 + json_len > len(data):
        raise SplatrigError("GLB first chunk is not a complete JSON chunk", path)
    try:
        doc = json.loads(data[20 : 20 + json_len])
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise SplatrigError(f"GLB JSON chunk is broken ({e})", path) from None
    rest = 20 + json_len
    binary = b""
    if rest + 8 <= len(data):
        bin_len, kind = struct.unpack_from("<II", data, rest)
        if kind != BIN_CHUNK or rest + 8 + bin_len > len(data):
            raise SplatrigError("GLB second chunk is not a complete BIN chunk", path)
        binary = data[rest + 8 : rest + 8 + bin_len]
    return doc, binary


def accessor_array(doc: dict, binary: bytes, index: int) -> np.ndarray:
    """Accessor ``index`` as a numpy array (count, *element shape); matrices come back
    row-major. Tightly packed accessors only (what :class:`GltfBuilder` writes)."""
    acc = doc["accessors"][index]
    view = doc["bufferViews"][acc["bufferView"]]
    dtype = DTYPES[acc["componentType"]].newbyteorder("<")
    shape = ELEMENT_SHAPES[acc["type"]]
    start = view.get("byteOffset", 0) + acc.get("byteOffset", 0)
    count = acc["count"] * int(np.prod(shape, dtype=np.int64))
    out = np.frombuffer(binary, dtype=dtype, count=count, offset=start).reshape((acc["count"], *shape))
    return np.swapaxes(out, -1, -2).copy() if shape == (4, 4) else out.copy()
