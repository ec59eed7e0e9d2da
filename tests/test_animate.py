from pathlib import Path

import numpy as np
import pytest
from splatrig.kernels import reference

import splatrig.animate as A
from splatrig.bvh import format_bvh
from splatrig.cli import main
from splatrig.errors import SplatrigError
from splatrig.gaussians import Gaussians, load_ply, save_ply
from splatrig.mesh import Mesh
from splatrig.retarget import retarget
from splatrig.rigfile import Rig, save_rig
from splatrig.skeleton import BONE_INDEX, NUM_BONES, TEMPLATE_HEADS, TEMPLATE_TAILS
from tests.motion_helpers import euler_matrix, template_motion


def _rig(n: int, seed: int = 0, pose_to_rest: np.ndarray | None = None) -> Rig:
    rng = np.random.default_rng(seed)
    idx = np.stack([rng.integers(0, NUM_BONES, n), rng.integers(0, NUM_BONES, n)], 1).astype(np.int32)
    w = rng.uniform(0.1, 1.0, (n, 2)).astype(np.float32)
    m = np.eye(4) if pose_to_rest is None else pose_to_rest
    inv = np.linalg.inv(m)
    apply = lambda p: p @ inv[:3, :3].T + inv[:3, 3]  # noqa: E731
    return Rig(
        heads=apply(TEMPLATE_HEADS).astype(np.float32),
        tails=apply(TEMPLATE_TAILS).astype(np.float32),
        pose_to_rest=np.broadcast_to(m, (NUM_BONES, 4, 4)).astype(np.float32),
        weight_indices=idx,
        weight_values=w / w.sum(1, keepdims=True),
        canonical_from_input=m.astype(np.float32),
        units="m",
        up_axis="+Y",
    )


def _splats(n: int, seed: int = 0) -> Gaussians:
    rng = np.random.default_rng(seed)
    g = Gaussians.from_arrays(
        TEMPLATE_HEADS[rng.integers(0, NUM_BONES, n)] + rng.normal(scale=0.03, size=(n, 3)),
        rotations=rng.normal(size=(n, 4)),
        sh_rest=rng.normal(scale=0.2, size=(n, 3, 3)),
        sh_dc=rng.normal(size=(n, 3)),
        extra={"segment": np.arange(n, dtype=np.int32)},
    )
    return g


def _rigid(rotation: np.ndarray, translation) -> np.ndarray:
    m = np.eye(4)
    m[:3, :3], m[:3, 3] = rotation, translation
    return m


def test_frame_transforms_by_hand():
    # Only the hips turn (90° about Y) and the root moves: every bone turns rigidly about
    # the hips head, then shifts.
    turn = np.zeros((2, 3))
    turn[1] = [0, 0, 90]  # ZXY order: the Y angle
    root = np.array([[0, 0, 0], [0.5, -0.1, 2.0]]) + TEMPLATE_HEADS[0]
    clip = retarget(template_motion(2, euler={"Hips": turn}, root=root), reference=0, ground=False)
    t = A.frame_transforms(_rig(4), clip)
    np.testing.assert_allclose(t[0], np.broadcast_to(np.eye(4), (52, 4, 4)), atol=1e-12)
    r = euler_matrix("Y", [90])
    hips = TEMPLATE_HEADS[0]
    want = _rigid(r, hips + [0.5, -0.1, 2.0] - r @ hips)
    np.testing.assert_allclose(t[1], np.broadcast_to(want, (52, 4, 4)), atol=1e-9)


def test_frame_transforms_apply_pose_to_rest_and_output_frame():
    # The input is the T-pose moved by a rigid M (e.g. a scan in another frame).
    m = _rigid(euler_matrix("XZ", [90, 30]), [1.0, 2.0, -3.0])
    rig = _rig(4, pose_to_rest=m)
    clip = retarget(template_motion(1))
    canonical = A.frame_transforms(rig, clip)
    np.testing.assert_allclose(canonical, np.broadcast_to(m, (1, 52, 4, 4)), atol=1e-6)
    back = A.frame_transforms(rig, clip, output_frame="input")
    np.testing.assert_allclose(back, np.broadcast_to(np.eye(4), (1, 52, 4, 4)), atol=1e-6)
    with pytest.raises(SplatrigError, match="output_frame"):
        A.frame_transforms(rig, clip, output_frame="world")


def test_tpose_frame_reproduces_rest_splats(tmp_path):
    g = _splats(300)
    src = tmp_path / "char.ply"
    save_ply(g, src)
    g = load_ply(src)
    arm = np.zeros((3, 3))
    arm[1:, 0] = [40, 80]
    clip = retarget(template_motion(3, euler={"LeftForeArm": arm}))
    paths = A.animate(g, _rig(len(g)), clip, tmp_path / "out", progress=False)
    assert [p.name for p in paths] == ["frame_00000.ply", "frame_00001.ply", "frame_00002.ply"]
    first = load_ply(paths[0])
    for name in ("means", "rotations", "log_scales", "opacity_logits", "sh_dc", "sh_rest"):
        np.testing.assert_allclose(getattr(first, name), getattr(g, name), atol=2e-6, err_msg=name)
    np.testing.assert_array_equal(first.extra["segment"], g.extra["segment"])
    # Later frames moved only the splats weighted to the left forearm chain.
    later = load_ply(paths[2])
    moved = np.linalg.norm(later.means - g.means, axis=1) > 1e-5
    arm_bones = [BONE_INDEX[n] for n in BONE_INDEX if n.startswith("LeftHand") or n == "LeftForeArm"]
    touches = np.isin(_rig(len(g)).weight_indices, arm_bones).any(1)
    assert moved.any() and not (moved & ~touches).any()
    np.testing.assert_array_equal(later.extra["segment"], g.extra["segment"])
    with np.load(tmp_path / "out" / "bones.npz") as bones:
        assert bones["transforms"].shape == (3, 52, 4, 4) and float(bones["fps"]) == 30.0
        assert list(bones["bone_names"])[:2] == ["Hips", "Spine"]


def test_compact_drops_higher_sh(tmp_path):
    g = _splats(50)
    clip = retarget(template_motion(1))
    paths = A.animate(g, _rig(50), clip, tmp_path, compact=True, progress=False)
    assert load_ply(paths[0]).sh_degree == 0


def _count_calls(monkeypatch):
    calls = []
    inner = A._skin

    def counted(*a, **k):
        calls.append(1)
        return inner(*a, **k)

    monkeypatch.setattr(A, "_skin", counted)
    return calls


def test_resume_skips_complete_frames(tmp_path, monkeypatch, capsys):
    g, rig = _splats(80), _rig(80)
    clip = retarget(template_motion(4, euler={"Spine": np.linspace(0, 30, 12).reshape(4, 3)}))
    out = tmp_path / "out"
    paths = A.animate(g, rig, clip, out)
    assert "4/4" in capsys.readouterr().err  # the progress bar
    before = {p.name: p.stat().st_mtime_ns for p in paths}
    paths[2].unlink()
    calls = _count_calls(monkeypatch)
    again = A.animate(g, rig, clip, out, progress=False)
    assert again == paths and len(calls) == 1
    assert all(p.stat().st_mtime_ns == before[p.name] for p in paths if p.name != "frame_00002.ply")
    # Another animation into the same folder is refused unless resume is off.
    other = retarget(template_motion(4))
    with pytest.raises(SplatrigError, match="different animation"):
        A.animate(g, rig, other, out, progress=False)
    with pytest.raises(SplatrigError, match="different animation"):
        A.animate(g, rig, clip, out, compact=True, progress=False)
    fewer = A.animate(g, rig, other, out, stop=2, resume=False, progress=False)
    assert sorted(p.name for p in out.glob("frame_*.ply")) == [p.name for p in fewer]
    # Frames without the bones.npz of their run are not trusted: all are rewritten.
    (out / "bones.npz").unlink()
    calls.clear()
    A.animate(g, rig, other, out, stop=2, progress=False)
    assert len(calls) == 2


def test_interrupted_write_leaves_complete_frames_only(tmp_path, monkeypatch):
    import splatrig.gaussians as G

    g, rig = _splats(64), _rig(64)
    clip = retarget(template_motion(4, euler={"LeftArm": np.full((4, 3), 20.0) * np.arange(4)[:, None]}))
    ref = A.animate(g, rig, clip, tmp_path / "ref", progress=False)

    real_write = G.write_ply
    writes = []

    def dying_write(path, element, rows, meta=()):
        writes.append(path)
        if len(writes) == 3:  # die half-way through the third frame
            Path(path).write_bytes(b"ply\nformat binary_little_endian 1.0\n")
            raise KeyboardInterrupt
        return real_write(path, element, rows, meta)

    monkeypatch.setattr(G, "write_ply", dying_write)
    out = tmp_path / "out"
    with pytest.raises(KeyboardInterrupt):
        A.animate(g, rig, clip, out, progress=False)
    names = sorted(p.name for p in out.iterdir())
    assert names == ["bones.npz", "frame_00000.ply", "frame_00001.ply"]  # no partial, no temporaries
    monkeypatch.setattr(G, "write_ply", real_write)
    done = A.animate(g, rig, clip, out, progress=False)
    for a, b in zip(done, ref, strict=True):
        assert a.read_bytes() == b.read_bytes()


def test_mismatched_rig_is_refused(tmp_path):
    with pytest.raises(SplatrigError, match="80 points"):
        A.animate(_splats(10), _rig(80), retarget(template_motion(1)), tmp_path, progress=False)


def _cli_setup(tmp_path: Path, names: list[str]) -> tuple[Path, Path]:
    folder = tmp_path / "chars"
    folder.mkdir()
    for i, name in enumerate(names):
        g = _splats(40 + i, seed=i)
        save_ply(g, folder / f"{name}.ply")
        save_rig(_rig(len(g), seed=i), folder / f"{name}.rig.safetensors")
    angles = np.zeros((6, 3))
    angles[:, 1] = np.linspace(0, 50, 6)
    clip = tmp_path / "clip.bvh"
    clip.write_text(format_bvh(template_motion(6, euler={"RightArm": angles}, prefix="mixamorig:")))
    return folder, clip


def test_cli_single_input(tmp_path):
    folder, clip = _cli_setup(tmp_path, ["hero"])
    out = tmp_path / "frames"
    rc = main(
        [
            "animate",
            "--motion",
            str(clip),
            "--out",
            str(out),
            "--stride",
            "2",
            "--quiet",
            str(folder / "hero.ply"),
        ]
    )
    assert rc == 0
    assert sorted(p.name for p in out.glob("*.ply")) == [f"frame_0000{i}.ply" for i in range(3)]


def test_cli_batch_continues_past_failures(tmp_path, capsys):
    folder, clip = _cli_setup(tmp_path, ["a", "b"])
    (folder / "broken.ply").write_bytes(b"not a ply at all")
    out = tmp_path / "frames"
    rc = main(["animate", "--motion", str(clip), "--out", str(out), "--quiet", str(folder)])
    text = capsys.readouterr()
    assert rc == 1
    assert "animated 2 of 3 inputs, 1 failed" in text.out and "broken.ply" in text.out
    assert len(list((out / "a").glob("frame_*.ply"))) == 6 and len(list((out / "b").glob("frame_*.ply"))) == 6
    # A glob of only good inputs succeeds.
    rc = main(["animate", "--motion", str(clip), "--out", str(out), "--quiet", str(folder / "[ab].ply")])
    assert rc == 0


def test_cli_reports_bad_motion_cleanly(tmp_path, capsys):
    folder, _ = _cli_setup(tmp_path, ["a"])
    bad = tmp_path / "bad.bvh"
    bad.write_text("HIERARCHY\nROOT x\n{")
    rc = main(["animate", "--motion", str(bad), "--out", str(tmp_path / "o"), str(folder / "a.ply")])
    assert rc == 2 and "bad.bvh" in capsys.readouterr().err


def test_frames_match_the_numpy_dqs_reference(tmp_path):
    g, rig = _splats(120, seed=3), _rig(120, seed=3)
    angles = np.random.default_rng(2).uniform(-70, 70, (3, 3))
    clip = retarget(template_motion(3, euler={"Spine1": angles, "RightForeArm": angles[::-1]}))
    paths = A.animate(g, rig, clip, tmp_path, progress=False)
    t = A.frame_transforms(rig, clip)
    want = reference.dqs_splats(
        means=g.means,
        rotations=g.rotations,
        log_scales=g.log_scales,
        sh_rest=g.sh_rest,
        indices=rig.weight_indices,
        values=rig.weight_values,
        transforms=t,
    )
    for f, p in enumerate(paths):
        got = load_ply(p)
        np.testing.assert_allclose(got.means, want["means"][f], atol=2e-5)
        np.testing.assert_allclose(got.rotations, want["rotations"][f], atol=2e-5)
        np.testing.assert_allclose(got.sh_rest, want["sh_rest"][f], atol=2e-4)
        np.testing.assert_array_equal(got.log_scales, g.log_scales)


def test_animate_mesh_frames(tmp_path):
    import trimesh

    box = trimesh.creation.box(extents=(0.1, 0.1, 0.1))
    box.apply_translation(TEMPLATE_HEADS[BONE_INDEX["LeftForeArm"]])
    mesh = Mesh(
        box.vertices.astype(np.float32),
        box.faces,
        box.vertex_normals.astype(np.float32),
        path=str(tmp_path / "box.obj"),
    )
    rig = _rig(len(mesh.vertices))
    arm = np.zeros((2, 3))
    arm[1, 0] = 60
    clip = retarget(template_motion(2, euler={"LeftArm": arm}))
    paths = A.animate_mesh(mesh, rig, clip, tmp_path / "out", progress=False)
    assert [p.name for p in paths] == ["frame_00000.ply", "frame_00001.ply"]
    first = trimesh.load(paths[0], process=False)
    np.testing.assert_allclose(first.vertices, mesh.vertices, atol=1e-6)
    np.testing.assert_array_equal(first.faces, mesh.faces)
    t = A.frame_transforms(rig, clip)
    want, _ = reference.dqs_points(
        points=mesh.vertices,
        normals=mesh.normals,
        indices=rig.weight_indices,
        values=rig.weight_values,
        transforms=t,
    )
    np.testing.assert_allclose(trimesh.load(paths[1], process=False).vertices, want[1], atol=2e-5)


def test_cli_without_rig(tmp_path, monkeypatch, capsys):
    import splatrig

    folder, clip = _cli_setup(tmp_path, ["a"])
    (folder / "a.rig.safetensors").rename(tmp_path / "kept.rig.safetensors")
    monkeypatch.setattr(splatrig, "rig", None, raising=False)
    args = ["animate", "--motion", str(clip), "--quiet", str(folder / "a.ply")]
    assert main([*args, "--out", str(tmp_path / "o1")]) == 2
    assert "automatic rigging is not available" in capsys.readouterr().err
    # With a rigging function in the package, its rig is used and saved beside the frames.
    from splatrig.rigfile import load_rig

    kept = tmp_path / "kept.rig.safetensors"
    calls = []
    monkeypatch.setattr(
        splatrig, "rig", lambda character, **kw: calls.append(kw) or (load_rig(kept), None), raising=False
    )
    assert main([*args, "--out", str(tmp_path / "o2"), "--up", "+z"]) == 0
    assert (tmp_path / "o2" / "a.rig.safetensors").exists()
    assert calls[0]["up"] == "+z"  # the up hint reaches the rigging
    assert len(list((tmp_path / "o2").glob("frame_*.ply"))) == 6


def test_cli_mesh_input(tmp_path):
    import trimesh

    folder, clip = _cli_setup(tmp_path, [])
    box = trimesh.creation.box(extents=(0.2, 0.2, 0.2))
    box.apply_translation(TEMPLATE_HEADS[BONE_INDEX["RightForeArm"]])
    box.export(folder / "box.obj")
    save_rig(_rig(len(box.vertices)), folder / "box.rig.safetensors")
    out = tmp_path / "frames"
    args = ["animate", "--motion", str(clip), "--out", str(out), "--mesh-format", "obj", "--quiet"]
    assert main([*args, str(folder / "box.obj")]) == 0
    frames = sorted(out.glob("frame_*.obj"))
    assert len(frames) == 6
    assert len(trimesh.load(frames[-1], process=False).vertices) == len(box.vertices)
