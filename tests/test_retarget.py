from pathlib import Path

import numpy as np
import pytest

from splatrig import quaternion as Q
from splatrig.bvh import Motion, load_bvh
from splatrig.errors import SplatrigError
from splatrig.retarget import Clip, detect_name_map, retarget
from splatrig.skeleton import BONE_INDEX, BONE_NAMES, PARENTS, TEMPLATE_HEADS
from tests.motion_helpers import euler_matrix, template_motion

MOTIONS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "motions"
EYE = np.broadcast_to(np.eye(3), (52, 3, 3))
# canonical -> a Z-up file: canonical +Y (up) becomes file +Z, canonical +Z (forward) file -Y.
Z_UP = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])


def _angle(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (degrees) between the rotations in (..., 3, 3) arrays."""
    c = (np.trace(np.swapaxes(a, -1, -2) @ b, axis1=-2, axis2=-1) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1, 1)))


@pytest.mark.parametrize("prefix", ["mixamorig:", "Armature_Zombie:", ""])
@pytest.mark.parametrize("order", ["ZXY", "XYZ", "YZX"])
def test_own_tpose_with_zero_rotations_gives_identity(prefix, order):
    clip = retarget(template_motion(3, order=order, prefix=prefix))
    assert clip.num_frames == 3 and clip.local_quats.shape == (3, 52, 4)
    np.testing.assert_allclose(clip.local_rotations(), np.broadcast_to(EYE, (3, 52, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(clip.root_translation, 0, atol=1e-12)


@pytest.mark.parametrize("axes", [np.eye(3), Z_UP], ids=["y-up", "z-up"])
def test_known_rotation_of_one_joint_gives_that_world_rotation(axes):
    angles = np.array([[0, 0, 0], [30, -50, 70]], dtype=float)  # Z, X, Y degrees
    clip = retarget(template_motion(2, euler={"LeftArm": angles}, axes=axes), reference=0)
    want = axes.T @ euler_matrix("ZXY", angles[1]) @ axes  # the file's rotation, in canonical axes
    world = clip.world(TEMPLATE_HEADS)[1, :, :3, :3]
    chain = {BONE_INDEX[n] for n in BONE_NAMES if n.startswith("LeftHand") or n in ("LeftForeArm", "LeftArm")}
    for b in range(52):
        np.testing.assert_allclose(
            world[b], want if b in chain else np.eye(3), atol=1e-9, err_msg=BONE_NAMES[b]
        )
    # And positions follow: the hand sits where the file's hand is (same units here).
    file_hand = template_motion(2, euler={"LeftArm": angles}, axes=axes).world_positions()[1]
    hand = BONE_INDEX["LeftHand"]
    np.testing.assert_allclose(clip.world(TEMPLATE_HEADS)[1, hand, :3, 3], file_hand[hand] @ axes, atol=1e-9)


def test_root_translation_scaled_by_leg_length_and_in_place():
    inches = 1 / 0.0254
    move = np.array([[0, 0, 0], [10.0, -4.0, 25.0], [20.0, 3.0, 50.0]])  # file units (Z-up inches)
    m = template_motion(3, root=move @ Z_UP.T, scale=inches, axes=Z_UP)
    clip = retarget(m, ground=False)
    np.testing.assert_allclose(clip.root_translation, move / inches, atol=1e-9)
    half = retarget(m, TEMPLATE_HEADS * 0.5, ground=False)  # a character with half the leg length
    np.testing.assert_allclose(half.root_translation, 0.5 * move / inches, atol=1e-9)
    still = retarget(m, in_place=True, ground=False)
    np.testing.assert_allclose(still.root_translation[:, [0, 2]], 0, atol=1e-12)
    np.testing.assert_allclose(still.root_translation[:, 1], move[:, 1] / inches, atol=1e-9)


def test_intermediate_source_joints_fold_into_the_chain():
    # Insert an unmapped joint between Hips and LeftUpLeg (like CMU's LHipJoint) that rotates.
    base = template_motion(2)
    up_leg = BONE_INDEX["LeftUpLeg"]
    names = [*base.names, "LHipJoint"]
    parents = base.parents.copy()
    parents = np.append(parents, 0)
    parents[up_leg] = len(names) - 1
    offsets = np.vstack([base.offsets, np.zeros(3)])
    channels = [*base.channels, ("Zrotation", "Xrotation", "Yrotation")]
    frames = np.hstack([base.frames, [[0, 0, 0], [20, 10, -15]]])
    # Keep parents before children: reorder so the new joint comes right after Hips.
    order = [0, len(names) - 1, *range(1, len(names) - 1)]
    remap = {old: new for new, old in enumerate(order)}
    m = Motion(
        [names[i] for i in order],
        np.array([-1 if parents[i] < 0 else remap[int(parents[i])] for i in order]),
        offsets[order],
        [channels[i] for i in order],
        {},
        np.hstack([frames[:, :6], frames[:, -3:], frames[:, 6:-3]]),
        base.frame_time,
    )
    clip = retarget(m, reference=0)
    world = clip.world(TEMPLATE_HEADS)[1, :, :3, :3]
    np.testing.assert_allclose(world[up_leg], euler_matrix("ZXY", [20, 10, -15]), atol=1e-9)
    np.testing.assert_allclose(world[BONE_INDEX["LeftFoot"]], world[up_leg], atol=1e-9)
    np.testing.assert_allclose(world[BONE_INDEX["RightUpLeg"]], np.eye(3), atol=1e-9)


def test_resample_and_select():
    angles = np.zeros((5, 3))
    angles[:, 2] = [0, 90, 180, 270, 360]  # Y rotation of the spine, 90° per frame
    clip = retarget(template_motion(5, euler={"Spine": angles}, fps=10))
    fast = clip.resample(20)
    assert fast.num_frames == 9 and fast.fps == 20
    mid = Q.to_matrix(fast.local_quats[1, BONE_INDEX["Spine"]])
    np.testing.assert_allclose(mid, euler_matrix("Y", [45]), atol=1e-9)
    np.testing.assert_allclose(fast.local_quats[::2], clip.local_quats, atol=1e-9)
    sub = clip.select(1, None, 2)
    assert sub.num_frames == 2 and sub.fps == 5
    with pytest.raises(SplatrigError, match="no frames"):
        clip.select(10)


def test_unknown_skeleton_is_refused():
    m = template_motion(1, prefix="")
    m.names = [f"bone{i}" for i in range(len(m.names))]
    with pytest.raises(SplatrigError, match="cannot map"):
        retarget(m)


def _need(path: Path) -> Path:
    if not path.exists():
        pytest.skip(f"shared motion data not found at {path}")
    return path


def _bone_directions(world: np.ndarray, pairs) -> np.ndarray:
    d = np.stack([world[:, BONE_INDEX[c], :3, 3] - world[:, BONE_INDEX[b], :3, 3] for b, c in pairs], 1)
    return d / np.linalg.norm(d, axis=-1, keepdims=True)


LIMBS = [(f"{s}{a}", f"{s}{b}") for s in ("Left", "Right") for a, b in (("Arm", "ForeArm"), ("UpLeg", "Leg"))]


def test_cmu_walk_first_frame_is_our_tpose_and_bones_follow():
    m = load_bvh(_need(MOTIONS / "cmu" / "02_01.bvh"))
    assert detect_name_map(m)[0] == "cmu"
    clip = retarget(m, keep_reference=True, ground=False)
    np.testing.assert_allclose(clip.local_rotations()[0], EYE, atol=1e-9)
    np.testing.assert_allclose(clip.root_translation[0], 0, atol=1e-12)
    # By default the T-pose frame the capture jumps away from is dropped after alignment.
    default = retarget(m, ground=False)
    assert default.num_frames == m.num_frames - 1
    np.testing.assert_allclose(default.local_quats, clip.local_quats[1:])
    # 344 frames = 2.9 s of walking forward (+Z) at human speed, for a 1.78 m template.
    assert 2.0 < clip.root_translation[-1, 2] < 5.0 and abs(clip.root_translation[-1, 0]) < 0.5
    # With bone alignment, limb directions equal the source's (canonical axes) in every frame.
    exact = retarget(m, align="bones", keep_reference=True).world(TEMPLATE_HEADS)
    src = m.world_positions()
    names = dict(detect_name_map(m)[1])
    up, left = np.array([0, 1.0, 0]), np.array([1.0, 0, 0])  # CMU is Y-up, faces +Z
    assert src[0, m.index("Head"), 1] > src[0, m.index("Hips"), 1]
    assert src[0, m.index("LeftUpLeg")] @ left > src[0, m.index("RightUpLeg")] @ left
    theirs = np.stack([src[:, m.index(names[c])] - src[:, m.index(names[b])] for b, c in LIMBS], 1)
    theirs /= np.linalg.norm(theirs, axis=-1, keepdims=True)
    cos = (_bone_directions(exact, LIMBS) * theirs).sum(-1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1.5
    assert up @ up == 1


def test_makehuman_clips_retarget():
    walk = load_bvh(_need(MOTIONS / "makehuman" / "walk1.bvh"))
    clip = retarget(walk)  # auto: the rest pose is the T-pose these clips are authored on
    assert detect_name_map(walk)[0] == "makehuman-old" and clip.num_frames == 14
    assert np.isfinite(clip.local_quats).all()
    # A walk swings the thighs both ways about the canonical left (+X) axis.
    thigh = _bone_directions(clip.world(TEMPLATE_HEADS), [("LeftUpLeg", "LeftLeg")])[:, 0]
    assert thigh[:, 2].max() > 0.2 and thigh[:, 2].min() < -0.05
    pose = load_bvh(_need(MOTIONS / "makehuman" / "pose_sit01.bvh"))
    seated = retarget(pose).world(TEMPLATE_HEADS)[0, :, :3, 3]  # A-pose rest: aligned by bone directions
    # Sitting on the floor: hips lowered by most of the leg, knees forward, feet on the ground.
    rest = TEMPLATE_HEADS
    for side in ("Left", "Right"):
        hip, knee, foot = (BONE_INDEX[side + b] for b in ("UpLeg", "Leg", "Foot"))
        assert seated[hip, 1] < rest[hip, 1] - 0.6
        assert seated[knee, 2] > seated[hip, 2] + 0.15 and seated[knee, 1] > 0.05
        assert abs(seated[foot, 1] - rest[foot, 1]) < 0.05


def test_parents_consistent_with_locals():
    angles = np.random.default_rng(0).uniform(-60, 60, (4, 3))
    clip = retarget(template_motion(4, euler={"Spine1": angles, "LeftForeArm": angles[::-1]}))
    world = clip.world(TEMPLATE_HEADS)[..., :3, :3]
    local = clip.local_rotations()
    np.testing.assert_allclose(world[:, 1:], world[:, PARENTS[1:]] @ local[:, 1:], atol=1e-9)
    assert isinstance(clip, Clip)


def test_reference_frame_dropped_only_when_the_motion_jumps_away():
    angles = np.zeros((6, 3))
    angles[1:, 0] = 70 + np.arange(5)  # T-pose, then a pose 70° away moving 1° per frame
    jumpy = template_motion(6, euler={"LeftArm": angles})
    assert retarget(jumpy).num_frames == 5
    assert retarget(jumpy, keep_reference=True).num_frames == 6
    smooth = template_motion(6, euler={"LeftArm": np.outer(np.arange(6) * 14.0, [1, 0, 0])})
    assert retarget(smooth).num_frames == 6
    assert retarget(smooth, keep_reference=False).num_frames == 5
    assert retarget(jumpy, reference="rest").num_frames == 6  # only a frame reference is dropped


def test_ground_plants_the_feet():
    lift = np.zeros((20, 3))
    lift[1:, 1] = 0.05  # after the reference frame the whole body floats 5 cm up
    m = template_motion(20, root=lift + TEMPLATE_HEADS[0])
    feet = [BONE_INDEX[n] for n in ("LeftFoot", "RightFoot", "LeftToeBase", "RightToeBase")]
    floor = TEMPLATE_HEADS[feet, 1].min()
    for ground, height in ((False, floor + 0.05), (True, floor)):
        low = retarget(m, ground=ground).world(TEMPLATE_HEADS)[1:, feet, 1, 3].min(axis=1)
        np.testing.assert_allclose(low, height, atol=1e-9)
