import numpy as np
import pytest
import trimesh
from export_helpers import make_character, make_gaussians
from motion_helpers import template_motion

from splatrig.bvh import format_bvh
from splatrig.cli import main
from splatrig.export.compressed_ply import decode, read_compressed_ply
from splatrig.export.gltf_binary import read_glb
from splatrig.export.rigged_splats import load_rigged_splats
from splatrig.export.splat_format import read_splat
from splatrig.gaussians import save_ply
from splatrig.rigfile import save_rig


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli")
    c = make_character(seed=4)
    trimesh.Trimesh(c.vertices, c.faces, process=False).export(d / "body.ply")
    save_ply(make_gaussians(len(c.vertices), seed=4, sh_degree=1, points=c.vertices), d / "body.splats.ply")
    save_rig(c.rig, d / "body.rig.safetensors")
    frames = 4
    elbow = np.zeros((frames, 3))
    elbow[:, 1] = np.linspace(0, 60, frames)
    (d / "wave.bvh").write_text(format_bvh(template_motion(frames, euler={"LeftForeArm": elbow})))
    return d, c


def _run(d, *args):
    return main([*args, "--rig", str(d / "body.rig.safetensors")])


def test_export_glb_with_motion(files, capsys):
    d, c = files
    assert (
        _run(
            d,
            "export",
            str(d / "body.ply"),
            "--format",
            "glb",
            "--motion",
            str(d / "wave.bvh"),
            "--out",
            str(d / "body.glb"),
        )
        == 0
    )
    printed = capsys.readouterr().out
    assert "body.glb" in printed and "MB" in printed and " s" in printed
    doc, _ = read_glb(d / "body.glb")
    assert len(doc["skins"][0]["joints"]) == 52 and doc["animations"][0]["channels"]


def test_export_splat_formats_and_package(files, capsys):
    d, c = files
    splats = str(d / "body.splats.ply")
    assert _run(d, "export", splats, "--format", "compressed-ply", "--out", str(d / "c.compressed.ply")) == 0
    assert len(decode(read_compressed_ply(d / "c.compressed.ply"))) == len(c.vertices)
    assert _run(d, "export", splats, "--format", "splat", "--out", str(d / "c.splat")) == 0
    assert len(read_splat(d / "c.splat")) == len(c.vertices)
    assert (
        _run(
            d,
            "export",
            splats,
            "--format",
            "rigged-splats",
            "--motion",
            str(d / "wave.bvh"),
            "--out",
            str(d / "c.rsplat"),
        )
        == 0
    )
    pkg = load_rigged_splats(d / "c.rsplat")
    assert pkg.transforms.shape == (4, 52, 4, 4)
    out = capsys.readouterr().out
    assert "motion.safetensors" in out


def test_export_errors_are_one_line(files, capsys):
    d, _ = files
    assert _run(d, "export", str(d / "body.splats.ply"), "--format", "glb", "--out", str(d / "x.glb")) == 2
    assert "needs a mesh" in capsys.readouterr().err
    assert (
        _run(d, "export", str(d / "body.splats.ply"), "--format", "rigged-splats", "--out", str(d / "y")) == 2
    )
    assert "--motion" in capsys.readouterr().err
    assert _run(d, "export", str(d / "missing.ply"), "--format", "splat", "--out", str(d / "z.splat")) == 2
    assert not (d / "x.glb").exists() and not (d / "z.splat").exists()


def test_export_compressed_frames(files):
    pytest.importorskip(
        "splatrig.skinning", reason="splatrig.skinning (the skinning front end) is not built yet"
    )
    d, c = files
    out = d / "frames"
    assert (
        _run(
            d,
            "export",
            str(d / "body.splats.ply"),
            "--format",
            "compressed-ply",
            "--motion",
            str(d / "wave.bvh"),
            "--out",
            str(out),
            "--quiet",
        )
        == 0
    )
    frames = sorted(out.glob("frame_*.compressed.ply"))
    assert len(frames) == 4 and (out / "bones.npz").exists()
    first, last = (decode(read_compressed_ply(p)).means for p in (frames[0], frames[-1]))
    assert np.abs(last - first).max() > 0.05  # the forearm waved
