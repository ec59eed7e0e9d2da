"""The browser viewer: colourings, poses, the draw loop, and real screenshots in headless Chromium."""

from __future__ import annotations

import socket
import time

import numpy as np
import pytest
from splatrig.viewer import colors
from splatrig.viewer.browser import find_chromium
from splatrig.viewer.character import SplatCharacter, decimation
from splatrig.viewer.poses import input_pose, posed_bones, rest_pose, transform_points

from splatrig import quaternion
from splatrig.gaussians import SH_C0, Gaussians
from splatrig.rigfile import Rig
from splatrig.skeleton import (
    BONE_INDEX,
    BONE_NAMES,
    NUM_BONES,
    PARENTS,
    TEMPLATE_HEADS,
    TEMPLATE_TAILS,
    forward_kinematics,
    skinning_transforms,
)

ARM_DROP_DEG = 40.0


def _radius(name: str) -> float:
    for part, r in (
        ("Hand", 0.035),
        ("ForeArm", 0.04),
        ("Arm", 0.045),
        ("Shoulder", 0.05),
        ("UpLeg", 0.07),
        ("Leg", 0.055),
        ("Foot", 0.04),
        ("ToeBase", 0.03),
        ("Head", 0.09),
        ("Neck", 0.05),
    ):
        if part in name:
            return 0.008 if name[-1].isdigit() else r  # finger joints end in 1..3
    return 0.12  # hips and spine


def _color(name: str) -> tuple[float, float, float]:
    if "Hand" in name or name in ("Head", "Neck"):
        return (0.88, 0.68, 0.55)
    if "Leg" in name or "Foot" in name or "Toe" in name:
        return (0.25, 0.27, 0.35)
    return (0.25, 0.45, 0.80)


def a_pose_transforms() -> np.ndarray:
    """(52, 4, 4) rest (template T-pose) -> input pose: both arms lowered by ARM_DROP_DEG."""
    local = np.tile(np.eye(3), (1, NUM_BONES, 1, 1))
    for side, sign in (("Left", -1.0), ("Right", 1.0)):
        q = quaternion.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.deg2rad(sign * ARM_DROP_DEG))
        local[0, BONE_INDEX[f"{side}Arm"]] = quaternion.to_matrix(q)
    return skinning_transforms(TEMPLATE_HEADS, forward_kinematics(TEMPLATE_HEADS, local))[0]


def stick_character(per_bone: int = 120, seed: int = 0) -> tuple[Gaussians, Rig, np.ndarray]:
    """A small splat humanoid in an A-pose with its exact rig, and each splat's own bone.

    Splats are scattered around every template bone segment; each is weighted 0.75 to
    its own bone and 0.25 to the parent (the root: 1.0 to itself).
    """
    rng = np.random.default_rng(seed)
    means, bones, rgb, size = [], [], [], []
    for b, name in enumerate(BONE_NAMES):
        r = _radius(name)
        n = per_bone if r > 0.01 else per_bone // 6
        t = rng.random((n, 1))
        p = TEMPLATE_HEADS[b] + t * (TEMPLATE_TAILS[b] - TEMPLATE_HEADS[b])
        p = p + rng.normal(size=(n, 3)) * 0.6 * r
        means.append(p)
        bones.append(np.full(n, b))
        rgb.append(np.tile(_color(name), (n, 1)))
        size.append(np.full((n, 3), max(0.5 * r, 0.006)))
    rest_means, bone = np.concatenate(means), np.concatenate(bones)
    to_input = a_pose_transforms()
    mats = to_input[bone]
    g = Gaussians.from_arrays(
        transform_points(mats, rest_means),
        rotations=quaternion.from_matrix(mats[:, :3, :3]),
        log_scales=np.log(np.concatenate(size)),
        sh_dc=(np.concatenate(rgb) - 0.5) / SH_C0,
        opacity=0.95,
    )
    parent = np.where(PARENTS[bone] >= 0, PARENTS[bone], bone)
    rig = Rig(
        heads=transform_points(to_input, TEMPLATE_HEADS).astype(np.float32),
        tails=transform_points(to_input, TEMPLATE_TAILS).astype(np.float32),
        pose_to_rest=np.linalg.inv(to_input).astype(np.float32),
        weight_indices=np.stack([bone, parent], 1).astype(np.int32),
        weight_values=np.tile(np.array([0.75, 0.25], np.float32), (len(bone), 1)),
        units="m",
        up_axis="+Y",
        source="stick_character",
    )
    return g, rig, bone


# ---------------------------------------------------------------- colourings


def test_heat_map_runs_from_dark_blue_to_red():
    c = colors.heat(np.array([0.0, 0.5, 1.0, -3.0, 7.0]))
    assert c.shape == (5, 3) and c.dtype == np.float32
    assert c[0, 2] > 0.5 and c[0, 0] < 0.3  # blue
    assert c[2, 0] > 0.8 and c[2, 2] < 0.1  # red
    np.testing.assert_array_equal(c[3], c[0])  # clipped
    np.testing.assert_array_equal(c[4], c[2])


def test_bone_weight_and_dominant_bone_from_top_k_rows():
    idx = np.array([[3, 7, 0], [7, 3, 5], [1, 2, 3]])
    val = np.array([[0.2, 0.7, 0.1], [0.5, 0.5, 0.0], [0.1, 0.1, 0.8]], np.float32)
    np.testing.assert_allclose(colors.bone_weight(idx, val, 3), [0.2, 0.5, 0.8])
    np.testing.assert_allclose(colors.bone_weight(idx, val, 9), [0, 0, 0])
    np.testing.assert_array_equal(colors.dominant_bone(idx, val), [7, 7, 3])
    palette = colors.bone_palette()
    assert palette.shape == (NUM_BONES, 3)
    assert len({tuple(np.round(p, 3)) for p in palette}) == NUM_BONES  # all distinct
    np.testing.assert_array_equal(colors.dominant_colors(idx, val)[2], palette[3])


def test_decimation_is_a_fixed_sorted_subset():
    a = decimation(1000, 100)
    assert len(a) == 100 and len(np.unique(a)) == 100 and np.all(np.diff(a) > 0) and a.max() < 1000
    np.testing.assert_array_equal(a, decimation(1000, 100))
    np.testing.assert_array_equal(decimation(50, 100), np.arange(50))


# ---------------------------------------------------------------- poses


def test_skeleton_poses_match_the_construction():
    _, rig, _ = stick_character(per_bone=6)
    heads, tails = posed_bones(rig, rest_pose(rig))
    np.testing.assert_allclose(heads, TEMPLATE_HEADS, atol=1e-5)
    np.testing.assert_allclose(tails, TEMPLATE_TAILS, atol=1e-5)
    heads, _ = posed_bones(rig, input_pose(rig))
    hand = heads[BONE_INDEX["LeftHand"]] - heads[BONE_INDEX["LeftArm"]]
    # The input's left arm hangs ARM_DROP_DEG below horizontal.
    assert np.degrees(np.arctan2(-hand[1], hand[0])) == pytest.approx(ARM_DROP_DEG, abs=1e-3)


def test_input_pose_splats_go_through_canonical_from_input():
    g, rig, _ = stick_character(per_bone=6)
    rig.canonical_from_input = np.diag([2.0, 2.0, 2.0, 1.0]).astype(np.float32)
    rig.canonical_from_input[:3, 3] = (1.0, 0.0, -1.0)
    b = SplatCharacter(g).posed(input_pose(rig), None)
    np.testing.assert_allclose(b.centers, 2 * g.means + [1.0, 0.0, -1.0], atol=1e-5)
    np.testing.assert_allclose(b.covariances, 4 * g.covariances(), rtol=1e-5, atol=1e-9)


# ---------------------------------------------------------------- the server


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def viewer():
    from splatrig.viewer.app import Viewer

    g, rig, _ = stick_character()
    v = Viewer(SplatCharacter(g), rig, port=_free_port())
    yield v
    v.close()


def test_picking_a_bone_recolours_its_splats(viewer):
    viewer.select_bone("LeftForeArm")
    assert viewer.wait_drawn(10)
    assert viewer.state.coloring == "bone weight" and viewer.state.bone == BONE_INDEX["LeftForeArm"]
    rgb = viewer._splats.rgbs.astype(float) / 255
    _, rig, own = stick_character()
    hot = rgb[:, 0] - rgb[:, 2]
    assert hot[own == BONE_INDEX["LeftForeArm"]].min() > 0.5  # weight 0.75: yellow
    assert hot[own == BONE_INDEX["RightUpLeg"]].max() < 0.0  # weight 0: blue


def _splat_count(viewer) -> int:
    return len(viewer._splats.centers)


def test_rest_pose_puts_the_splats_back_on_the_template():
    from splatrig.viewer.app import Viewer
    from splatrig.viewer.poses import REST

    g, rig, own = stick_character()
    rest_means = transform_points(np.linalg.inv(a_pose_transforms())[own], g.means)
    v = Viewer(SplatCharacter(g), rig, port=_free_port())
    try:
        v.set_pose(REST)
        assert v.wait_drawn(20)
        # Splats whose two bones share one transform come back exactly (the forearm and
        # below follow LeftArm/RightArm rigidly; the torso and legs never moved).
        exact = ~np.isin(own, [BONE_INDEX["LeftArm"], BONE_INDEX["RightArm"]])
        # The browser's units: the character is drawn DISPLAY_SIZE (100) units tall.
        metres = v._splats.centers / v._unit
        np.testing.assert_allclose(v._unit * 1.78, 100, rtol=0.1)
        np.testing.assert_allclose(metres[exact], rest_means[exact], atol=1e-4)
        np.testing.assert_allclose(v._bones.points[:, 0] / v._unit, TEMPLATE_HEADS, atol=1e-5)
    finally:
        v.close()


def test_mesh_characters_pose_and_colour_by_weight():
    from splatrig.viewer.app import Viewer
    from splatrig.viewer.character import MeshCharacter
    from splatrig.viewer.poses import REST

    g, rig, own = stick_character(per_bone=12)
    faces = np.stack([np.arange(len(g) - 2), np.arange(1, len(g) - 1), np.arange(2, len(g))], 1)
    mesh = MeshCharacter(g.means, faces)
    rest = transform_points(np.linalg.inv(a_pose_transforms())[own], g.means)
    exact = ~np.isin(own, [BONE_INDEX["LeftArm"], BONE_INDEX["RightArm"]])
    posed = mesh.posed(rest_pose(rig), (rig.weight_indices, rig.weight_values))
    np.testing.assert_allclose(posed[exact], rest[exact], atol=1e-5)
    v = Viewer(mesh, rig, port=_free_port())
    try:
        v.set_pose(REST)
        v.select_bone("Head")
        assert v.wait_drawn(20)
        rgb = v._colors(v.state, True)
        assert (rgb[own == BONE_INDEX["Head"], 0] > 0.8).all() and (
            rgb[own == BONE_INDEX["LeftFoot"], 2] > 0.5
        ).all()
    finally:
        v.close()


def test_translucent_mesh_glb_keeps_vertex_colours():
    import io
    import json
    import struct

    import trimesh
    from splatrig.viewer.character import vertex_colored_glb

    box = trimesh.creation.box()
    rgb = np.tile([1.0, 0.5, 0.0], (len(box.vertices), 1))
    glb = vertex_colored_glb(box.vertices, box.faces, rgb, 0.4)
    (n,) = struct.unpack_from("<I", glb, 12)
    doc = json.loads(glb[20 : 20 + n])
    assert doc["materials"][0]["alphaMode"] == "BLEND"
    assert doc["materials"][0]["pbrMetallicRoughness"]["baseColorFactor"][3] == pytest.approx(0.4)
    assert all(
        "COLOR_0" in prim["attributes"] and prim["material"] == 0 for prim in doc["meshes"][0]["primitives"]
    )
    back = trimesh.load(io.BytesIO(glb), file_type="glb", force="mesh", process=False)  # still a valid GLB
    assert len(back.vertices) == len(box.vertices) and len(back.faces) == len(box.faces)
    np.testing.assert_allclose(back.vertices, box.vertices, atol=1e-6)


def test_playing_sends_the_thinned_set_and_pausing_the_full_one():
    from splatrig.viewer.app import Viewer

    from splatrig.animate import frame_transforms
    from splatrig.retarget import Clip

    g, rig, own = stick_character()
    frames = 6
    lift = np.zeros((frames, 3))
    lift[:, 1] = np.linspace(0.0, 0.5, frames)  # the whole body rises, T-pose throughout
    quats = np.zeros((frames, NUM_BONES, 4))
    quats[..., 0] = 1.0
    transforms = frame_transforms(rig, Clip(quats, lift, fps=30.0)).astype(np.float32)
    v = Viewer(SplatCharacter(g), rig, transforms, fps=30.0, port=_free_port(), play_budget=500)
    try:
        v.gui_play.value = "Play"
        deadline = time.monotonic() + 10
        while v.state.frame < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        assert v.state.frame >= 3 and v.state.pose == "animated"
        time.sleep(0.2)
        assert _splat_count(v) == 500
        v.gui_play.value = "Pause"
        v.gui_frame.value = frames - 1
        assert v.wait_drawn(10)
        assert _splat_count(v) == len(g)
        hips = own == BONE_INDEX["Hips"]
        rest = transform_points(np.linalg.inv(a_pose_transforms())[own], g.means)
        np.testing.assert_allclose(v._splats.centers[hips] / v._unit, rest[hips] + [0, 0.5, 0], atol=1e-4)
    finally:
        v.close()


def test_export_button_writes_the_frames_splatrig_animate_writes(tmp_path):
    from splatrig.viewer.app import Viewer

    from splatrig.animate import frame_transforms
    from splatrig.commands.view import exporter
    from splatrig.gaussians import load_ply
    from splatrig.retarget import Clip

    g, rig, own = stick_character(per_bone=20)
    quats = np.zeros((3, NUM_BONES, 4))
    quats[..., 0] = 1.0
    clip = Clip(quats, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.1], [0.0, 0.0, 0.2]]), fps=10.0)
    transforms = frame_transforms(rig, clip)
    v = Viewer(SplatCharacter(g), rig, transforms, 10.0, exporter(g, rig, clip, "cpu"), port=_free_port())
    try:
        v.gui_out.value = str(tmp_path / "frames")
        v.gui_export.value = True  # a click
        assert "Wrote 3 frames" in v.gui_export_status.content
    finally:
        v.close()
    last = load_ply(tmp_path / "frames" / "frame_00002.ply")
    hips = own == BONE_INDEX["Hips"]
    rest = transform_points(np.linalg.inv(a_pose_transforms())[own], g.means)
    np.testing.assert_allclose(last.means[hips], rest[hips] + [0, 0, 0.2], atol=1e-4)
    assert (tmp_path / "frames" / "bones.npz").exists()


def test_view_command_refuses_bad_arguments_clearly(tmp_path, capsys):
    from splatrig.cli import main
    from splatrig.gaussians import save_ply

    g, _, _ = stick_character(per_bone=6)
    save_ply(g, tmp_path / "stick.ply")
    assert main(["view", str(tmp_path / "stick.ply"), "--motion", "walk.bvh"]) == 2
    assert "--motion needs a rig" in capsys.readouterr().err
    assert main(["view", str(tmp_path / "stick.ply"), "--bone", "LeftWing"]) == 2
    assert "LeftWing" in capsys.readouterr().err


# ---------------------------------------------------------------- in the browser

SIZE = (960, 600)


def _hot(img: np.ndarray) -> np.ndarray:
    """Yellow to red pixels (high weight in the heat map)."""
    return (img[..., 0] > 170) & (img[..., 2] < 90)


@pytest.mark.skipif(find_chromium() is None, reason="Chromium is not installed (apt-get install chromium)")
def test_browser_shows_the_character_and_the_heat_map_follows_the_bone(viewer):
    from splatrig.viewer.browser import Browser, canvas_pixels, drawn

    viewer.select_bone("LeftForeArm")
    assert viewer.wait_drawn(10)
    with Browser(SIZE) as browser:
        browser.open(viewer.url)
        # Software WebGL on a busy machine takes a while for the first frame.
        browser.capture_when(lambda p: _hot(canvas_pixels(p)).sum() > 50, timeout_s=40)
        # The first frames may show the playback subset; software WebGL then repaints for
        # 10 s or more as the full set arrives, and a capture taken before it settles can
        # catch the character without its heat (two of four runs failed so with a 10 s limit).
        a = canvas_pixels(browser.capture_settled(timeout_s=40, settle_s=1.0))
        body = drawn(a)
        assert body.mean() > 0.01, "the WebGL canvas is blank"
        assert a[body].std() > 10, "the character is drawn in one flat colour"

        viewer.select_bone("RightUpLeg")  # a live update over the page's websocket
        assert viewer.wait_drawn(10)

        def recoloured(png: bytes) -> bool:
            return (np.abs(canvas_pixels(png) - a).max(axis=2) > 40).mean() > 0.002

        browser.capture_when(recoloured, timeout_s=20)
        b = canvas_pixels(browser.capture_settled(timeout_s=40, settle_s=1.0))
    changed = np.abs(a - b).max(axis=2) > 40
    assert changed.mean() > 0.002, "picking another bone did not change the picture"

    # The character faces the camera: its left arm is on the image's right, its legs low.
    ya, xa = np.nonzero(_hot(a))
    yb, xb = np.nonzero(_hot(b))
    assert len(xa) > 50 and len(xb) > 50
    ys, xs = np.nonzero(body)
    assert xa.mean() > xs.mean() + 20, "LeftForeArm's heat is not on the character's left"
    assert xb.mean() < xs.mean() and yb.mean() > ys.mean(), "RightUpLeg's heat is not low on the right"


@pytest.mark.skipif(find_chromium() is None, reason="Chromium is not installed (apt-get install chromium)")
def test_view_command_screenshot(tmp_path):
    from PIL import Image
    from splatrig.viewer.browser import drawn

    from splatrig.cli import main
    from splatrig.gaussians import save_ply
    from splatrig.rigfile import save_rig

    g, rig, _ = stick_character(per_bone=40)
    save_ply(g, tmp_path / "stick.ply")
    save_rig(rig, tmp_path / "stick.rig.safetensors")  # found beside the input
    png = tmp_path / "shot.png"
    args = ["view", str(tmp_path / "stick.ply"), "--colour", "dominant", "--port", str(_free_port())]
    assert main([*args, "--screenshot", str(png), "--size", "800x500"]) == 0
    img = np.asarray(Image.open(png).convert("RGB"), dtype=np.int16)
    assert img.shape == (500, 800, 3)
    assert drawn(img[:, : 800 - 340]).mean() > 0.01  # the control panel floats at the right
