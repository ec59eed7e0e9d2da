"""Cross-checks against PlayCanvas' own tool (npm ``@playcanvas/splat-transform``):
it must decode our compressed PLY and .splat files exactly as we do, and we must decode
its compressed PLY exactly as it does. Skipped when the tool is not installed."""

import shutil
import subprocess

import numpy as np
import pytest
from export_helpers import make_gaussians

from splatrig import quaternion as Q
from splatrig.export.compressed_ply import decode, read_compressed_ply, write_compressed_ply
from splatrig.export.splat_format import decode as decode_splat
from splatrig.export.splat_format import read_splat, write_splat
from splatrig.gaussians import load_ply, save_ply

TOOL = shutil.which("splat-transform")
pytestmark = pytest.mark.skipif(
    TOOL is None, reason="splat-transform is not installed (npm install -g @playcanvas/splat-transform)"
)


def _convert(src, dst):
    out = subprocess.run([TOOL, "-w", str(src), str(dst)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stdout[-2000:] + out.stderr[-2000:]
    return None if str(dst).endswith(".compressed.ply") else load_ply(dst)


def _assert_same(a, b, atol=1e-5):
    for name in ("means", "log_scales", "opacity_logits", "sh_dc", "sh_rest"):
        np.testing.assert_allclose(getattr(a, name), getattr(b, name), atol=atol, err_msg=name)
    qa, qb = Q.normalize(a.rotations.astype(np.float64)), Q.normalize(b.rotations.astype(np.float64))
    np.testing.assert_allclose(np.abs((qa * qb).sum(1)), 1.0, atol=1e-6)


def test_splat_transform_decodes_our_compressed_ply(tmp_path):
    g = make_gaussians(1500, seed=11, sh_degree=3)
    write_compressed_ply(tmp_path / "ours.compressed.ply", g)
    theirs = _convert(tmp_path / "ours.compressed.ply", tmp_path / "theirs.ply")
    _assert_same(decode(read_compressed_ply(tmp_path / "ours.compressed.ply")), theirs)


def test_we_decode_splat_transforms_compressed_ply(tmp_path):
    g = make_gaussians(900, seed=12, sh_degree=1)
    save_ply(g, tmp_path / "in.ply")
    _convert(tmp_path / "in.ply", tmp_path / "theirs.compressed.ply")
    theirs = _convert(tmp_path / "theirs.compressed.ply", tmp_path / "theirs_decoded.ply")
    _assert_same(decode(read_compressed_ply(tmp_path / "theirs.compressed.ply")), theirs)


def test_splat_transform_reads_our_splat_file(tmp_path):
    g = make_gaussians(700, seed=13, sh_degree=0)
    write_splat(tmp_path / "ours.splat", g)
    theirs = _convert(tmp_path / "ours.splat", tmp_path / "theirs.ply")
    ours = decode_splat(read_splat(tmp_path / "ours.splat"))
    np.testing.assert_allclose(theirs.means, ours.means, atol=1e-6)
    np.testing.assert_allclose(theirs.log_scales, ours.log_scales, atol=1e-5)
    np.testing.assert_allclose(theirs.sh_dc, ours.sh_dc, atol=1e-4)
    # The tool maps rotation bytes slightly differently from (b - 128) / 128: within 0.03 rad.
    qa, qb = Q.normalize(ours.rotations.astype(np.float64)), Q.normalize(theirs.rotations.astype(np.float64))
    np.testing.assert_allclose(np.abs((qa * qb).sum(1)), 1.0, atol=1e-4)
    a_ours = 1 / (1 + np.exp(-ours.opacity_logits.astype(np.float64)))
    a_theirs = 1 / (1 + np.exp(-theirs.opacity_logits.astype(np.float64)))
    np.testing.assert_allclose(a_theirs, a_ours, atol=1 / 255)
