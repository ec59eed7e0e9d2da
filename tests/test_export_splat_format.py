import numpy as np
import pytest
from export_helpers import make_gaussians

from splatrig import SplatrigError
from splatrig import quaternion as Q
from splatrig.export.splat_format import decode, read_splat, write_splat
from splatrig.gaussians import SH_C0


def test_splat_records_round_trip(tmp_path):
    g = make_gaussians(500, seed=7, sh_degree=2)
    path = tmp_path / "a.splat"
    assert write_splat(path, g) == 500 * 32 == path.stat().st_size
    d = decode(read_splat(path))
    np.testing.assert_array_equal(d.means, g.means)
    np.testing.assert_allclose(np.exp(d.log_scales), np.exp(g.log_scales), rtol=1e-6)
    rgb = np.clip(0.5 + SH_C0 * g.sh_dc, 0, 1)
    assert np.abs((0.5 + SH_C0 * d.sh_dc) - rgb).max() <= 0.5 / 255 + 1e-6
    alpha = 1 / (1 + np.exp(-g.opacity_logits.astype(np.float64)))
    alpha_back = 1 / (1 + np.exp(-d.opacity_logits.astype(np.float64)))
    assert np.abs(alpha_back - alpha).max() <= 0.5 / 255 + 1e-6
    q, q_ref = Q.normalize(d.rotations.astype(np.float64)), Q.normalize(g.rotations.astype(np.float64))
    angle = 2 * np.arccos(np.clip(np.abs((q * q_ref).sum(1)), 0, 1))
    assert angle.max() < 0.03
    assert d.sh_rest.shape[1] == 0


def test_first_record_bytes(tmp_path):
    g = make_gaussians(1, sh_degree=0)
    g.means[:] = [1.0, 2.0, 3.0]
    g.log_scales[:] = 0.0
    g.sh_dc[:] = 0.0
    g.opacity_logits[:] = 0.0
    g.rotations[:] = [1.0, 0.0, 0.0, 0.0]
    write_splat(tmp_path / "one.splat", g)
    raw = (tmp_path / "one.splat").read_bytes()
    assert np.frombuffer(raw[:24], "<f4").tolist() == [1, 2, 3, 1, 1, 1]
    assert list(raw[24:]) == [128, 128, 128, 128, 255, 128, 128, 128]


def test_bad_splat_files(tmp_path):
    (tmp_path / "odd.splat").write_bytes(b"\0" * 33)
    with pytest.raises(SplatrigError, match="odd.splat"):
        read_splat(tmp_path / "odd.splat")
    with pytest.raises(SplatrigError, match="no.splat"):
        read_splat(tmp_path / "no.splat")
