"""Property-based fuzzing of the PLY readers: every damaged file either loads or raises
:class:`SplatrigError` naming the file; never another exception, a hang or a huge
allocation. Examples are capped so the whole module runs in a few seconds. Last, random valid
layouts (property order, types, extras, formats) must round-trip bit-identically."""

from __future__ import annotations

import re
import tempfile
from pathlib import Path

import numpy as np
import plyfile
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from splatrig import Gaussians, Mesh, SplatrigError, load_input, load_ply, save_ply

FUZZ = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
ROWS = 6


def _table(degree: int, seed: int) -> np.ndarray:
    k = 3 * ((degree + 1) ** 2 - 1)
    names = ["x", "y", "z", "f_dc_0", "f_dc_1", "f_dc_2", *[f"f_rest_{i}" for i in range(k)]]
    names += ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
    table = np.empty(ROWS, dtype=[(n, "f4") for n in names] + [("binding", "u1")])
    rng = np.random.default_rng(seed)
    for n in names:
        table[n] = rng.normal(size=ROWS)
    table["binding"] = rng.integers(0, 255, size=ROWS)
    return table


def _encode(table: np.ndarray, fmt: str) -> bytes:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "base.ply"
        element = plyfile.PlyElement.describe(table, "vertex")
        plyfile.PlyData([element], text=fmt == "ascii", byte_order=">" if fmt == "big" else "<").write(
            str(path)
        )
        return path.read_bytes()


BASES = {
    (fmt, degree): _encode(_table(degree, degree), fmt)
    for fmt in ("little", "big", "ascii")
    for degree in (0, 3)
}
base_files = st.sampled_from(sorted(BASES)).map(BASES.__getitem__)


def _load(data: bytes, reader=load_ply) -> Gaussians | SplatrigError:
    """Load ``data`` from a file; return the splats or the SplatrigError (naming the file)."""
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "fuzzed.ply"
        path.write_bytes(data)
        try:
            return reader(path)
        except SplatrigError as e:
            assert str(path) in str(e)
            return e


def _header_end(data: bytes) -> int:
    return data.index(b"end_header\n") + len(b"end_header\n")


@FUZZ
@given(base_files, st.data())
def test_truncated_files_raise(data: bytes, draw: st.DataObject) -> None:
    cut = draw.draw(st.integers(0, len(data) - 1))
    out = _load(data[:cut])
    end = _header_end(data)
    # An ascii body cut inside its last number (or its trailing space) still has every value.
    all_values = (
        b"format ascii" in data and cut > end and len(data[end:cut].split()) == len(data[end:].split())
    )
    assert isinstance(out, SplatrigError) or all_values


@FUZZ
@given(base_files, st.data())
def test_random_header_bytes(data: bytes, draw: st.DataObject) -> None:
    end = _header_end(data)
    spots = draw.draw(
        st.lists(st.tuples(st.integers(0, end - 1), st.integers(0, 255)), min_size=1, max_size=4)
    )
    damaged = bytearray(data)
    for at, byte in spots:
        damaged[at] = byte
    assert isinstance(_load(bytes(damaged)), Gaussians | SplatrigError)
    # A header no longer naming 3DGS properties is tried as a mesh: still only SplatrigError.
    assert isinstance(_load(bytes(damaged), load_input), Gaussians | Mesh | SplatrigError)


@FUZZ
@given(base_files, st.integers(0, 10**20))
def test_declared_counts(data: bytes, count: int) -> None:
    damaged = re.sub(rb"element vertex \d+", b"element vertex %d" % count, data, count=1)
    out = _load(damaged)
    if count == 0 or count > ROWS:
        assert isinstance(out, SplatrigError)
    else:  # fewer rows than the body holds: the rest is ignored
        assert isinstance(out, Gaussians) and len(out) == count


@FUZZ
@given(
    st.sampled_from([("little", 0), ("little", 3), ("big", 3)]),
    st.data(),
    st.sampled_from([np.nan, np.inf, -np.inf]),
)
def test_non_finite_values(base: tuple[str, int], draw: st.DataObject, bad: float) -> None:
    table = _table(base[1], 7)
    name = draw.draw(st.sampled_from([n for n in table.dtype.names if n != "binding"]))
    row = draw.draw(st.integers(0, ROWS - 1))
    table[name][row] = bad
    out = _load(_encode(table, base[0]))
    assert isinstance(out, SplatrigError) and repr(name) in str(out)


@FUZZ
@given(base_files, st.data())
def test_random_body_bytes(data: bytes, draw: st.DataObject) -> None:
    end = _header_end(data)
    spots = draw.draw(
        st.lists(st.tuples(st.integers(end, len(data) - 1), st.integers(0, 255)), min_size=1, max_size=8)
    )
    damaged = bytearray(data)
    for at, byte in spots:
        damaged[at] = byte
    out = _load(bytes(damaged))
    assert isinstance(out, Gaussians | SplatrigError)
    if isinstance(out, Gaussians):
        arrays = (out.means, out.rotations, out.log_scales, out.opacity_logits, out.sh_dc, out.sh_rest)
        assert all(np.isfinite(a).all() for a in arrays)


@settings(max_examples=60, deadline=None)
@given(st.binary(max_size=400))
def test_arbitrary_bytes(data: bytes) -> None:
    for prefix in (b"", b"ply\n", b"ply\nformat binary_little_endian 1.0\nelement vertex 3\n"):
        assert isinstance(_load(prefix + data), Gaussians | SplatrigError)


@pytest.mark.parametrize("count", [2**31, 2**40, 10**18])
def test_huge_declared_count_fails_before_allocating(count: int) -> None:
    damaged = re.sub(rb"element vertex \d+", b"element vertex %d" % count, BASES["little", 3], count=1)
    out = _load(damaged)  # an allocation of count * 200 bytes would raise MemoryError instead
    assert isinstance(out, SplatrigError) and "truncated" in str(out)


PLY_TYPES = ("i1", "u1", "i2", "u2", "i4", "u4", "f4", "f8")


@settings(max_examples=40, deadline=None)
@given(
    st.integers(0, 3),
    st.booleans(),
    st.booleans(),
    st.sampled_from(["f4", "f8"]),
    st.lists(
        st.tuples(st.sampled_from(["binding", "label", "w", "confidence"]), st.sampled_from(PLY_TYPES)),
        max_size=3,
        unique_by=lambda e: e[0],
    ),
    st.sampled_from(["little", "big", "ascii"]),
    st.integers(1, 12),
    st.randoms(use_true_random=False),
)
def test_any_layout_round_trips_bit_identically(
    degree, normals, scale_2, float_type, extras, fmt, n, rnd
) -> None:
    k = 3 * ((degree + 1) ** 2 - 1)
    names = ["x", "y", "z", *(["nx", "ny", "nz"] if normals else []), "f_dc_0", "f_dc_1", "f_dc_2"]
    names += [f"f_rest_{i}" for i in range(k)] + ["opacity", "scale_0", "scale_1"]
    names += (["scale_2"] if scale_2 else []) + ["rot_0", "rot_1", "rot_2", "rot_3"]
    fields = [(name, float_type) for name in names] + extras
    rnd.shuffle(fields)
    table = np.empty(n, dtype=fields)
    rng = np.random.default_rng(rnd.getrandbits(32))
    for name, code in fields:
        if np.dtype(code).kind == "f":
            table[name] = rng.normal(size=n) * 10.0 ** rng.integers(-6, 6, size=n)
        else:
            info = np.iinfo(code)
            table[name] = rng.integers(info.min, info.max, size=n, endpoint=True)
    with tempfile.TemporaryDirectory() as tmp:
        src, out = Path(tmp) / "in.ply", Path(tmp) / "out.ply"
        element = plyfile.PlyElement.describe(table, "vertex")
        plyfile.PlyData([element], text=fmt == "ascii", byte_order=">" if fmt == "big" else "<").write(
            str(src)
        )
        save_ply(load_ply(src), out)
        back = plyfile.PlyData.read(str(out))["vertex"].data
    assert [(name, back.dtype[name].str[1:]) for name in back.dtype.names] == [(n_, c) for n_, c in fields]
    for name in table.dtype.names:
        assert np.ascontiguousarray(back[name]).tobytes() == np.ascontiguousarray(table[name]).tobytes(), name
