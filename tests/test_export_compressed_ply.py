import numpy as np
import pytest
from export_helpers import make_gaussians

from splatrig import SplatrigError
from splatrig import quaternion as Q
from splatrig.export.compressed_ply import (
    decode,
    encode,
    morton_order,
    read_compressed_ply,
    write_compressed_ply,
)
from splatrig.gaussians import SH_C0


def _chunk_bounds(values, n_bits):
    """Half a quantisation step of each value's 256-splat chunk extent, per axis."""
    out = np.zeros_like(values, dtype=np.float64)
    for s in range(0, len(values), 256):
        block = values[s : s + 256].astype(np.float64)
        out[s : s + 256] = (block.max(0) - block.min(0)) / (2 * (2.0 ** np.asarray(n_bits) - 1))
    return out


@pytest.mark.parametrize("n,degree", [(1000, 3), (300, 0), (256, 1)])
def test_decode_is_within_the_quantisation_bounds(n, degree):
    g = make_gaussians(n, seed=n, sh_degree=degree)
    order = morton_order(g.means)
    d = decode(encode(g, order))
    ref = g.subset(order)
    tol = 1e-6
    bits = (11, 10, 11)
    assert np.all(np.abs(d.means - ref.means) <= _chunk_bounds(ref.means, bits) + tol)
    assert np.all(np.abs(d.log_scales - ref.log_scales) <= _chunk_bounds(ref.log_scales, bits) + tol)
    rgb, rgb_ref = 0.5 + SH_C0 * d.sh_dc, 0.5 + SH_C0 * ref.sh_dc
    assert np.all(np.abs(rgb - rgb_ref) <= _chunk_bounds(rgb_ref, (8, 8, 8)) + tol)
    alpha = 1 / (1 + np.exp(-d.opacity_logits))
    alpha_ref = 1 / (1 + np.exp(-ref.opacity_logits.astype(np.float64)))
    assert np.all(np.abs(alpha - alpha_ref) <= 0.5 / 255 + tol)
    q, q_ref = Q.normalize(d.rotations.astype(np.float64)), Q.normalize(ref.rotations.astype(np.float64))
    angle = 2 * np.arccos(np.clip(np.abs((q * q_ref).sum(1)), 0, 1))
    assert angle.max() < 1e-2
    assert d.sh_rest.shape == ref.sh_rest.shape
    inside = np.abs(ref.sh_rest) < 4 - 1 / 32
    assert np.all(np.abs(d.sh_rest - ref.sh_rest)[inside] <= 1 / 64 + tol)


def test_file_layout_and_round_trip(tmp_path):
    g = make_gaussians(700, seed=2, sh_degree=3)
    path = tmp_path / "a.compressed.ply"
    size = write_compressed_ply(path, g)
    header = path.read_bytes().split(b"end_header\n")[0].decode()
    assert "element chunk 3" in header and "element vertex 700" in header and "element sh 700" in header
    assert header.index("property float min_x") < header.index("property float max_b")
    assert header.index("property uint packed_position") < header.index("property uint packed_color")
    assert "property uchar f_rest_44" in header
    body = len(header) + len("end_header\n")
    assert size == body + 3 * 18 * 4 + 700 * 16 + 700 * 45
    back = read_compressed_ply(path)
    again = encode(g)
    np.testing.assert_array_equal(back.packed, again.packed)
    np.testing.assert_array_equal(back.chunks, again.chunks)
    np.testing.assert_array_equal(back.sh, again.sh)


def test_known_bit_layout():
    """One hand-computed splat: a chunk of one splat packs every field to the middle
    or the ends of its range."""
    g = make_gaussians(1, sh_degree=0)
    g.rotations[:] = [0.0, 0.0, 2.0, 0.0]  # unnormalised +y: largest index 2, others 0
    g.opacity_logits[:] = 0.0  # alpha 0.5 -> 128
    c = encode(g)
    pos, rot, scale, color = (int(v) for v in c.packed[0])
    assert pos == 0 and scale == 0  # zero extent: every coordinate at the chunk minimum
    assert rot >> 30 == 2
    mid = round(0.5 * 1023)
    assert (rot >> 20) & 0x3FF == mid and (rot >> 10) & 0x3FF == mid and rot & 0x3FF == mid
    assert color & 0xFF == 128
    np.testing.assert_allclose(c.chunks[0, :3], g.means[0], rtol=1e-6)
    np.testing.assert_allclose(c.chunks[0, 12:15], 0.5 + SH_C0 * g.sh_dc[0], rtol=1e-6)


def test_negative_largest_component_is_flipped():
    g = make_gaussians(2, sh_degree=0)
    g.rotations[:] = [[-0.9, 0.1, -0.3, 0.2], [0.9, -0.1, 0.3, -0.2]]
    d = decode(encode(g, np.arange(2)))
    q = Q.normalize(d.rotations.astype(np.float64))
    np.testing.assert_allclose(q[0], q[1], atol=1e-12)
    assert q[0, 0] > 0


def test_fixed_order_keeps_splat_identity_across_frames(tmp_path):
    g = make_gaussians(600, seed=4, sh_degree=0)
    order = morton_order(g.means)
    moved = g.copy_with(means=g.means + np.float32(0.5))
    write_compressed_ply(tmp_path / "f0.ply", g, order)
    write_compressed_ply(tmp_path / "f1.ply", moved, order)
    d0, d1 = (
        decode(read_compressed_ply(tmp_path / "f0.ply")),
        decode(read_compressed_ply(tmp_path / "f1.ply")),
    )
    np.testing.assert_allclose(d1.means - d0.means, 0.5, atol=2e-2)


def test_morton_order_is_a_permutation_and_compact():
    rng = np.random.default_rng(0)
    p = rng.random((4096, 3))
    order = morton_order(p)
    assert sorted(order.tolist()) == list(range(4096))
    extent = lambda q: np.mean([np.ptp(q[s : s + 256], 0).sum() for s in range(0, 4096, 256)])  # noqa: E731
    assert extent(p[order]) < 0.6 * extent(p)


def test_bad_files_raise(tmp_path):
    plain = tmp_path / "plain.ply"
    plain.write_bytes(
        b"ply\nformat binary_little_endian 1.0\nelement vertex 1\nproperty float x\nend_header\n" + b"\0" * 4
    )
    with pytest.raises(SplatrigError, match="plain.ply"):
        read_compressed_ply(plain)
    g = make_gaussians(10, sh_degree=0)
    write_compressed_ply(tmp_path / "c.ply", g)
    data = (tmp_path / "c.ply").read_bytes()
    (tmp_path / "cut.ply").write_bytes(data[:-7])
    with pytest.raises(SplatrigError, match="cut.ply"):
        read_compressed_ply(tmp_path / "cut.ply")
    with pytest.raises(SplatrigError, match="order"):
        encode(g, np.arange(3))
