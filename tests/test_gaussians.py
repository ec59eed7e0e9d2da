"""Gaussians and the INRIA 3DGS PLY: layout, bit-identical round trips, helpers, bad files.

Input files are written with plyfile (an independent PLY implementation) and outputs are
read back with it, so the tests do not trust splatrig's own PLY code on either side.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import plyfile
import pytest
from scipy.spatial.transform import Rotation

from splatrig import Gaussians, SplatrigError, load_ply, save_ply
from splatrig.gaussians import FLAT_LOG_SCALE

#: The reference trainer's property order at SH degree 3 (FORMATS.md).
INRIA_ORDER = (
    ["x", "y", "z", "nx", "ny", "nz", "f_dc_0", "f_dc_1", "f_dc_2"]
    + [f"f_rest_{i}" for i in range(45)]
    + ["opacity", "scale_0", "scale_1", "scale_2", "rot_0", "rot_1", "rot_2", "rot_3"]
)


def splat_table(
    n: int = 50,
    degree: int = 3,
    *,
    normals: bool = True,
    scale_2: bool = True,
    extra: tuple[tuple[str, str], ...] = (),
    dtype: str = "f4",
    seed: int = 0,
) -> np.ndarray:
    """A random structured vertex table as a 3DGS writer would produce it."""
    names = [
        p
        for p in INRIA_ORDER
        if (normals or p not in ("nx", "ny", "nz"))
        and (scale_2 or p != "scale_2")
        and not (p.startswith("f_rest_") and int(p[7:]) >= 3 * ((degree + 1) ** 2 - 1))
    ]
    fields = [(p, dtype) for p in names] + list(extra)
    rng = np.random.default_rng(seed)
    table = np.empty(n, dtype=fields)
    for name, code in fields:
        if np.dtype(code).kind == "f":
            table[name] = rng.normal(size=n)
        else:
            table[name] = rng.integers(0, 100, size=n)
    return table


def write_with_plyfile(table: np.ndarray, path: Path, *, text: bool = False, byte_order: str = "<") -> Path:
    element = plyfile.PlyElement.describe(table, "vertex")
    plyfile.PlyData([element], text=text, byte_order=byte_order).write(str(path))
    return path


def read_with_plyfile(path: Path) -> np.ndarray:
    return plyfile.PlyData.read(str(path))["vertex"].data


def bits(a: np.ndarray) -> np.ndarray:
    """The raw bytes of each element, so that comparisons are bit-exact (NaN, -0.0)."""
    return np.ascontiguousarray(a).view(np.uint8)


@pytest.mark.parametrize("degree", [0, 1, 2, 3])
@pytest.mark.parametrize(("normals", "scale_2"), [(True, True), (False, True), (True, False), (False, False)])
def test_round_trip_is_bit_identical(tmp_path: Path, degree: int, normals: bool, scale_2: bool) -> None:
    extra = (("binding", "i4"), ("semantic", "u1"), ("confidence", "f4"))
    table = splat_table(degree=degree, normals=normals, scale_2=scale_2, extra=extra, seed=degree)
    src = write_with_plyfile(table, tmp_path / "in.ply")
    g = load_ply(src)
    assert g.sh_degree == degree and len(g) == len(table)
    save_ply(g, tmp_path / "out.ply")
    out = read_with_plyfile(tmp_path / "out.ply")
    assert out.dtype == table.dtype  # same names, order and types
    for name in table.dtype.names:
        assert np.array_equal(bits(out[name]), bits(table[name])), name
    # plyfile writes a vertex-only binary_little_endian file just like splatrig does.
    assert (tmp_path / "out.ply").read_bytes() == src.read_bytes()


def test_fields_follow_the_documented_mapping(tmp_path: Path) -> None:
    table = splat_table(n=7, degree=3, extra=(("binding", "i4"),))
    g = load_ply(write_with_plyfile(table, tmp_path / "in.ply"))
    k = 15
    assert np.array_equal(g.means, np.stack([table["x"], table["y"], table["z"]], 1))
    assert np.array_equal(g.rotations, np.stack([table[f"rot_{i}"] for i in range(4)], 1))
    assert np.array_equal(g.log_scales[:, 1], table["scale_1"])
    assert np.array_equal(g.opacity_logits, table["opacity"])
    assert np.array_equal(g.sh_dc[:, 2], table["f_dc_2"])
    for c in range(3):  # channel-major on disk: f_rest_(c*K + j) is coefficient j of channel c
        for j in range(k):
            assert np.array_equal(g.sh_rest[:, j, c], table[f"f_rest_{c * k + j}"])
    assert g.sh_rest.shape == (7, 15, 3) and g.sh_rest.dtype == np.float32
    assert set(g.extra) == {"nx", "ny", "nz", "binding"} and g.extra["binding"].dtype == np.int32


def test_properties_are_read_by_name_not_position(tmp_path: Path) -> None:
    table = splat_table(n=9, degree=1, extra=(("binding", "i4"),))
    order = np.random.default_rng(3).permutation(table.dtype.names)
    shuffled = np.empty(9, dtype=[(name, table.dtype[name]) for name in order])
    for name in order:
        shuffled[name] = table[name]
    a = load_ply(write_with_plyfile(table, tmp_path / "a.ply"))
    b = load_ply(write_with_plyfile(shuffled, tmp_path / "b.ply"))
    for name in ("means", "rotations", "log_scales", "opacity_logits", "sh_dc", "sh_rest"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    save_ply(b, tmp_path / "b2.ply")  # the shuffled order is kept on write
    assert read_with_plyfile(tmp_path / "b2.ply").dtype == shuffled.dtype


@pytest.mark.parametrize(("text", "byte_order"), [(True, "="), (False, ">")])
def test_ascii_and_big_endian_read_like_little_endian(tmp_path: Path, text: bool, byte_order: str) -> None:
    table = splat_table(n=20, degree=2, extra=(("binding", "i4"),))
    ref = load_ply(write_with_plyfile(table, tmp_path / "le.ply"))
    g = load_ply(write_with_plyfile(table, tmp_path / "other.ply", text=text, byte_order=byte_order))
    for name in ("means", "rotations", "log_scales", "opacity_logits", "sh_dc", "sh_rest"):
        assert np.array_equal(getattr(g, name), getattr(ref, name)), name
    assert np.array_equal(g.extra["binding"], table["binding"])
    save_ply(g, tmp_path / "out.ply")  # written back as binary little-endian, same values
    out = read_with_plyfile(tmp_path / "out.ply")
    assert all(np.array_equal(bits(out[n]), bits(table[n])) for n in table.dtype.names)


def test_double_properties_round_trip_exactly(tmp_path: Path) -> None:
    table = splat_table(n=30, degree=1, dtype="f8")
    g = load_ply(write_with_plyfile(table, tmp_path / "in.ply"))
    assert g.means.dtype == np.float32
    moved = g.copy_with(means=g.means.copy())
    moved.means[0, 0] += 1.0  # an edited value is written from the float32 array
    save_ply(moved, tmp_path / "out.ply")
    out = read_with_plyfile(tmp_path / "out.ply")
    assert out.dtype == table.dtype
    assert np.array_equal(out["x"][1:], table["x"][1:]) and np.array_equal(out["y"], table["y"])
    assert out["x"][0] == np.float64(np.float32(table["x"][0]) + np.float32(1.0))


def test_new_file_uses_reference_trainer_order(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    g = Gaussians.from_arrays(
        rng.normal(size=(5, 3)),
        sh_rest=rng.normal(size=(5, 15, 3)),
        extra={"binding": np.arange(5, dtype=np.int32)},
    )
    save_ply(g, tmp_path / "new.ply")
    out = read_with_plyfile(tmp_path / "new.ply")
    assert list(out.dtype.names) == INRIA_ORDER + ["binding"]
    assert all(out.dtype[n] == np.dtype("<f4") for n in INRIA_ORDER)
    assert np.all(out["nx"] == 0) and np.array_equal(out["binding"], np.arange(5))
    assert np.array_equal(out["f_rest_16"], g.sh_rest[:, 1, 1])  # channel 1, coefficient 1


def test_compact_drops_higher_sh_only(tmp_path: Path) -> None:
    table = splat_table(n=10, degree=3, extra=(("binding", "i4"),))
    g = load_ply(write_with_plyfile(table, tmp_path / "in.ply"))
    save_ply(g, tmp_path / "compact.ply", compact=True)
    out = read_with_plyfile(tmp_path / "compact.ply")
    assert list(out.dtype.names) == [n for n in table.dtype.names if not n.startswith("f_rest_")]
    assert load_ply(tmp_path / "compact.ply").sh_degree == 0


def test_2d_splats_get_a_flat_third_scale_and_keep_their_layout(tmp_path: Path) -> None:
    g = load_ply(write_with_plyfile(splat_table(n=8, degree=0, scale_2=False), tmp_path / "in.ply"))
    assert g.log_scales.shape == (8, 3) and np.all(g.log_scales[:, 2] == FLAT_LOG_SCALE)
    assert np.all(g.scales()[:, 2] < 1e-6)
    save_ply(g, tmp_path / "out.ply")
    assert "scale_2" not in read_with_plyfile(tmp_path / "out.ply").dtype.names
    fresh = Gaussians.from_arrays(g.means, log_scales=g.log_scales)  # no file layout: full 3D
    save_ply(fresh, tmp_path / "fresh.ply")
    assert "scale_2" in read_with_plyfile(tmp_path / "fresh.ply").dtype.names


def test_save_refuses_to_overwrite_the_source(tmp_path: Path) -> None:
    src = write_with_plyfile(splat_table(n=4, degree=0), tmp_path / "in.ply")
    before = src.read_bytes()
    with pytest.raises(SplatrigError, match="in.ply"):
        save_ply(load_ply(src).copy_with(), src)
    assert src.read_bytes() == before


def test_subset_and_copy_with_keep_extras_and_layout(tmp_path: Path) -> None:
    table = splat_table(n=12, degree=1, normals=False, extra=(("binding", "i4"),), dtype="f8")
    g = load_ply(write_with_plyfile(table, tmp_path / "in.ply"))
    keep = np.array([1, 5, 7])
    sub = g.subset(keep)
    assert len(sub) == 3 and np.array_equal(sub.means, g.means[keep])
    assert np.array_equal(sub.extra["binding"], table["binding"][keep])
    save_ply(sub, tmp_path / "sub.ply")
    out = read_with_plyfile(tmp_path / "sub.ply")
    assert out.dtype == table.dtype and np.array_equal(bits(out), bits(table[keep]))
    mask = np.zeros(12, bool)
    mask[::4] = True
    assert len(g.subset(mask)) == 3 and len(g.subset(slice(2, 6))) == 4
    moved = g.copy_with(opacity_logits=np.zeros(12, np.float32))
    assert moved.opacity_logits.sum() == 0 and moved.extra is g.extra and g.opacity_logits.sum() != 0


def test_activation_helpers_match_the_formulas() -> None:
    rng = np.random.default_rng(2)
    n = 64
    q = rng.normal(size=(n, 4)) * rng.uniform(0.1, 10, size=(n, 1))  # unnormalised, as in files
    g = Gaussians.from_arrays(
        rng.normal(size=(n, 3)),
        rotations=q,
        log_scales=rng.normal(-2, 0.5, size=(n, 3)),
        opacity_logits=np.concatenate([rng.normal(size=n - 2) * 5, [-200.0, 200.0]]),
        sh_dc=rng.normal(size=(n, 3)),
    )
    unit = g.unit_rotations()
    assert unit.dtype == np.float32 and np.allclose(np.linalg.norm(unit, axis=1), 1, atol=1e-6)
    # Independent covariance: scipy's rotation (x, y, z, w order) times diag(s^2).
    r = Rotation.from_quat(q[:, [1, 2, 3, 0]]).as_matrix()
    s2 = np.exp(2 * g.log_scales.astype(np.float64))
    expected = np.einsum("nij,nj,nkj->nik", r, s2, r)
    cov = g.covariances()
    assert cov.shape == (n, 3, 3) and np.allclose(cov, expected, rtol=1e-4, atol=1e-9)
    x = g.opacity_logits.astype(np.float64)
    with np.errstate(over="ignore"):
        assert np.allclose(g.opacities(), 1 / (1 + np.exp(-x)), atol=1e-7)
    assert np.all(np.isfinite(g.opacities()))
    assert np.allclose(g.colors(), np.clip(0.5 + 0.28209479177387814 * g.sh_dc, 0, 1))  # C0, FORMATS.md
    assert g.num_sh_bases == 1 and Gaussians.from_arrays(np.zeros((2, 3)), sh_degree=3).num_sh_bases == 16


def test_from_arrays_defaults() -> None:
    g = Gaussians.from_arrays(np.zeros((3, 3)), sh_degree=2, scale=0.5, opacity=0.25)
    assert g.rotations.tolist() == [[1, 0, 0, 0]] * 3
    assert np.allclose(g.scales(), 0.5) and np.allclose(g.opacities(), 0.25)
    assert g.sh_rest.shape == (3, 8, 3) and g.sh_degree == 2
    assert all(a.dtype == np.float32 for a in (g.means, g.rotations, g.log_scales, g.sh_dc, g.sh_rest))


def test_inconsistent_shapes_are_refused_on_save(tmp_path: Path) -> None:
    g = Gaussians.from_arrays(np.zeros((3, 3)))
    with pytest.raises(SplatrigError, match="rotations"):
        save_ply(g.copy_with(rotations=np.zeros((2, 4), np.float32)), tmp_path / "bad.ply")
    with pytest.raises(SplatrigError, match="zero splats"):
        save_ply(g.subset(slice(0, 0)), tmp_path / "empty.ply")
    assert not list(tmp_path.iterdir())


# ----------------------------------------------------------------------------- bad files


def _valid(tmp_path: Path, **kw) -> bytes:
    return write_with_plyfile(splat_table(n=10, degree=1, **kw), tmp_path / "valid.ply").read_bytes()


def _header_swap(data: bytes, old: bytes, new: bytes) -> bytes:
    end = data.index(b"end_header")
    assert old in data[:end]
    return data[:end].replace(old, new, 1) + data[end:]


def _set_value(tmp_path: Path, name: str, row: int, value: float) -> bytes:
    table = splat_table(n=10, degree=1)
    table[name][row] = value
    return write_with_plyfile(table, tmp_path / "valid.ply").read_bytes()


BAD_FILES = {
    "empty": (lambda t: b"", "not a PLY"),
    "not a ply": (lambda t: b"solid cube\nfacet normal 0 0 1\n", "not a PLY"),
    "no end_header": (lambda t: _valid(t)[:200], "end_header"),
    "truncated body": (lambda t: _valid(t)[:-5], "truncated"),
    "non-ascii header": (lambda t: _header_swap(_valid(t), b"float x", b"float \xff"), "not ASCII"),
    "garbage keyword": (
        lambda t: _header_swap(_valid(t), b"property float y", b"propertee float y"),
        "keyword",
    ),
    "unknown type": (lambda t: _header_swap(_valid(t), b"float z", b"quad z"), "TYPE"),
    "unknown format": (
        lambda t: _header_swap(_valid(t), b"binary_little_endian", b"binary_middle_endian"),
        "format",
    ),
    "missing x": (
        lambda t: _header_swap(_valid(t), b"float x", b"float q"),
        "missing vertex properties ['x']",
    ),
    "huge count": (
        lambda t: _header_swap(_valid(t), b"vertex 10", b"vertex 99999999999999999999"),
        "truncated",
    ),
    "count too big": (lambda t: _header_swap(_valid(t), b"vertex 10", b"vertex 11"), "truncated"),
    "zero splats": (lambda t: write_with_plyfile(splat_table(n=0), t / "z.ply").read_bytes(), "zero splats"),
    "nan position": (
        lambda t: _set_value(t, "y", 3, np.nan),
        "'y' is NaN or Inf in 1 splats (first: splat 3)",
    ),
    "inf opacity": (lambda t: _set_value(t, "opacity", 0, np.inf), "'opacity'"),
    "nan sh": (lambda t: _set_value(t, "f_rest_4", 9, np.nan), "'f_rest_4'"),
    "nan quaternion": (lambda t: _set_value(t, "rot_2", 1, np.nan), "'rot_2'"),
    "zero quaternion": (
        lambda t: write_with_plyfile(
            _zero_rotation(splat_table(n=10, degree=1), 4), t / "valid.ply"
        ).read_bytes(),
        "zero-length rotation",
    ),
    "f_rest count": (lambda t: _header_swap(_valid(t), b"float f_rest_8", b"float f_restx"), "f_rest"),
    "f_rest gap": (lambda t: _header_swap(_valid(t), b"float f_rest_3\n", b"float f_rest_30\n"), "f_rest"),
    "integer position": (lambda t: _header_swap(_valid(t), b"float z", b"int z"), "expected float"),
    "list property": (
        lambda t: _header_swap(_valid(t), b"property float x", b"property list uchar float x"),
        "list",
    ),
    "no vertex element": (lambda t: _header_swap(_valid(t), b"element vertex", b"element points"), "vertex"),
}


def _zero_rotation(table: np.ndarray, row: int) -> np.ndarray:
    for i in range(4):
        table[f"rot_{i}"][row] = 0.0
    return table


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_files_raise_splatrig_error_naming_the_file(tmp_path: Path, case: str) -> None:
    make, problem = BAD_FILES[case]
    path = tmp_path / f"bad {case}.ply"
    path.write_bytes(make(tmp_path))
    with pytest.raises(SplatrigError) as info:
        load_ply(path)
    assert str(path) in str(info.value)
    assert problem in str(info.value)


def test_missing_file_and_directory(tmp_path: Path) -> None:
    with pytest.raises(SplatrigError, match="no such file"):
        load_ply(tmp_path / "absent.ply")
    with pytest.raises(SplatrigError, match="directory"):
        load_ply(tmp_path)


def test_unnormalised_quaternions_are_kept_raw(tmp_path: Path) -> None:
    table = splat_table(n=6, degree=0)
    for i in range(4):
        table[f"rot_{i}"] *= 7.5
    g = load_ply(write_with_plyfile(table, tmp_path / "in.ply"))
    assert np.array_equal(g.rotations[:, 0], table["rot_0"])
    assert np.allclose(np.linalg.norm(g.unit_rotations(), axis=1), 1, atol=1e-6)


def test_info_command_summarises_a_splat_file(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from splatrig.cli import main

    table = splat_table(n=40, degree=2, scale_2=False, extra=(("binding", "i4"),))
    path = write_with_plyfile(table, tmp_path / "in.ply")
    assert main(["info", "--json", str(path)]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["splats"] == 40 and info["sh_degree"] == 2 and info["flat_2d_splats"] is True
    assert info["properties"] == list(table.dtype.names) and "binding" in info["extra_properties"]
    assert np.allclose(info["bounds_min"], [table[c].min() for c in "xyz"])
    assert np.isclose(info["opacity"]["max"], 1 / (1 + np.exp(-table["opacity"].astype(float).max())))
    assert main(["info", str(path)]) == 0 and "f_rest_0..23" in capsys.readouterr().out
    (tmp_path / "junk.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 5\n")
    assert main(["info", str(tmp_path / "junk.ply")]) == 2
    assert "junk.ply" in capsys.readouterr().err


def test_info_command_summarises_a_rig(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from splatrig import Rig, save_rig
    from splatrig.cli import main
    from splatrig.skeleton import NUM_BONES, TEMPLATE_HEADS, TEMPLATE_TAILS

    n = 5
    rig = Rig(
        heads=TEMPLATE_HEADS.astype(np.float32),
        tails=TEMPLATE_TAILS.astype(np.float32),
        pose_to_rest=np.repeat(np.eye(4, dtype=np.float32)[None], NUM_BONES, 0),
        weight_indices=np.zeros((n, 2), np.int32),
        weight_values=np.full((n, 2), 0.5, np.float32),
        units="m",
    )
    save_rig(rig, tmp_path / "c.rig.safetensors")
    assert main(["info", "--json", str(tmp_path / "c.rig.safetensors")]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["kind"] == "rig" and info["bones"] == 52 and info["points"] == n
    assert info["influences_per_point"] == 2 and info["units"] == "m"
    assert np.allclose(info["heads_bounds_max"], TEMPLATE_HEADS.max(axis=0))


def test_crlf_header_and_comments_are_kept(tmp_path: Path) -> None:
    table = splat_table(n=5, degree=0)
    data = write_with_plyfile(table, tmp_path / "lf.ply").read_bytes()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    header = data[:end].replace(
        b"format binary_little_endian 1.0\n", b"format binary_little_endian 1.0\ncomment made by X\n"
    )
    (tmp_path / "crlf.ply").write_bytes(header.replace(b"\n", b"\r\n") + data[end:])
    g = load_ply(tmp_path / "crlf.ply")
    assert np.array_equal(g.means[:, 0], table["x"])
    save_ply(g, tmp_path / "out.ply")
    out = (tmp_path / "out.ply").read_bytes()
    assert b"comment made by X\n" in out and out.endswith(data[end:])
