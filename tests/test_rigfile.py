import numpy as np
import pytest

from splatrig import Rig, SplatrigError, load_rig, save_rig
from splatrig import skeleton as S


def _rig(n=10, k=4, seed=0):
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.choice(52, k, replace=False) for _ in range(n)]).astype(np.int32)
    w = rng.random((n, k)).astype(np.float32)
    w /= w.sum(1, keepdims=True)
    p2r = np.repeat(np.eye(4, dtype=np.float32)[None], 52, 0)
    p2r[:, :3, 3] = rng.normal(size=(52, 3))
    return Rig(S.TEMPLATE_HEADS, S.TEMPLATE_TAILS, p2r, idx, w, units="m", up_axis="+Y", source="x.ply")


def test_round_trip(tmp_path):
    rig = _rig()
    save_rig(rig, tmp_path / "a.rig.safetensors")
    back = load_rig(tmp_path / "a.rig.safetensors")
    np.testing.assert_array_equal(back.weight_indices, rig.weight_indices)
    np.testing.assert_allclose(back.rest_heads, rig.rest_heads, atol=1e-6)
    np.testing.assert_allclose(back.dense_weights().sum(1), 1, atol=1e-6)
    assert back.units == "m" and back.source == "x.ply"


def test_input_direction_undoes_the_canonical_frame():
    """A Z-up input facing -X, scaled by 2 into the canonical frame (+Y up, facing +Z)."""
    from splatrig.conventions import FORWARD, LEFT, UP, nearest_axis

    rig = _rig()
    turn = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])  # rows: canonical x, y, z
    rig.canonical_from_input = np.eye(4, dtype=np.float32)
    rig.canonical_from_input[:3, :3] = 2.0 * turn
    rig.canonical_from_input[:3, 3] = [5.0, -1.0, 3.0]
    np.testing.assert_allclose(rig.input_direction(UP), [0, 0, 1], atol=1e-7)
    np.testing.assert_allclose(rig.input_direction(FORWARD), [-1, 0, 0], atol=1e-7)
    np.testing.assert_allclose(rig.input_direction(LEFT), [0, -1, 0], atol=1e-7)
    assert [nearest_axis(rig.input_direction(d)) for d in (UP, FORWARD)] == ["+Z", "-X"]
    tilted = [np.sin(np.radians(24.0)), 0.0, -np.cos(np.radians(24.0))]
    assert nearest_axis(tilted) == "-Z~24°" and nearest_axis([0.0, 3.0, 0.1]) == "+Y"


def test_bad_rigs_name_the_problem(tmp_path):
    rig = _rig()
    with pytest.raises(SplatrigError, match="sum to 1"):
        Rig(rig.heads, rig.tails, rig.pose_to_rest, rig.weight_indices, rig.weight_values * 2)
    with pytest.raises(SplatrigError, match="outside"):
        Rig(rig.heads, rig.tails, rig.pose_to_rest, rig.weight_indices + 60, rig.weight_values)
    junk = tmp_path / "junk.rig.safetensors"
    junk.write_bytes(b"not a rig at all")
    with pytest.raises(SplatrigError, match="junk.rig.safetensors"):
        load_rig(junk)
    with pytest.raises(SplatrigError, match="no such"):
        load_rig(tmp_path / "missing.rig.safetensors")


def test_outputs_get_ordinary_permissions(tmp_path):
    import os
    import stat

    path = tmp_path / "p.rig.safetensors"
    save_rig(_rig(), path)
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
    assert not [p for p in tmp_path.iterdir() if p.name.endswith(".tmp")]
