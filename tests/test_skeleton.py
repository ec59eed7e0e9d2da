import numpy as np
import pytest

from splatrig import quaternion as Q
from splatrig import skeleton as S
from splatrig.errors import SplatrigError


def test_tree_is_mixamo_52():
    assert S.NUM_BONES == 52
    assert S.NUM_LEVELS == 11
    assert S.PARENTS[0] == -1
    assert all(S.PARENTS[i] < i for i in range(1, 52))  # parents precede children
    assert S.BONE_NAMES[S.PARENTS[S.BONE_INDEX["LeftHandPinky3"]]] == "LeftHandPinky2"
    assert S.BONE_NAMES[S.PARENTS[S.BONE_INDEX["RightShoulder"]]] == "Spine2"
    assert S.BONE_NAMES[S.PARENTS[S.BONE_INDEX["RightUpLeg"]]] == "Hips"


def test_mirror_is_an_involution_and_template_symmetric():
    assert (S.MIRROR[S.MIRROR] == np.arange(52)).all()
    mirrored = S.TEMPLATE_HEADS[S.MIRROR] * np.array([-1, 1, 1])
    np.testing.assert_allclose(mirrored, S.TEMPLATE_HEADS, atol=1e-12)
    # T-pose: left arm points +X, legs point down, head up.
    arm = S.BONE_INDEX["LeftArm"]
    d = S.TEMPLATE_TAILS[arm] - S.TEMPLATE_HEADS[arm]
    assert d[0] > 0 and abs(d[1]) < 1e-9
    leg = S.BONE_INDEX["RightLeg"]
    assert (S.TEMPLATE_TAILS[leg] - S.TEMPLATE_HEADS[leg])[1] < 0


def test_fk_rotating_the_arm_moves_only_its_chain():
    rot = np.repeat(np.eye(3)[None, None], 52, axis=1)
    arm = S.BONE_INDEX["LeftArm"]
    rot[0, arm] = Q.to_matrix(Q.from_axis_angle(np.array([0, 0, 1.0]), np.array(np.pi / 2)))
    world = S.forward_kinematics(S.TEMPLATE_HEADS, rot)
    hand = S.BONE_INDEX["LeftHand"]
    # The arm now points up: the hand sits above the shoulder joint by the arm+forearm length.
    length = S.TEMPLATE_HEADS[hand, 0] - S.TEMPLATE_HEADS[arm, 0]
    np.testing.assert_allclose(world[0, hand, :3, 3], S.TEMPLATE_HEADS[arm] + [0, length, 0], atol=1e-12)
    right = S.BONE_INDEX["RightHand"]
    np.testing.assert_allclose(world[0, right, :3, 3], S.TEMPLATE_HEADS[right], atol=1e-12)
    skin = S.skinning_transforms(S.TEMPLATE_HEADS, world)
    p = S.TEMPLATE_HEADS[hand]
    np.testing.assert_allclose(
        skin[0, hand, :3, :3] @ p + skin[0, hand, :3, 3], world[0, hand, :3, 3], atol=1e-12
    )


def test_fk_rejects_wrong_shapes():
    with pytest.raises(SplatrigError):
        S.forward_kinematics(S.TEMPLATE_HEADS[:10], np.zeros((1, 52, 3, 3)))


def test_quaternion_matrix_round_trip_including_half_turns():
    rng = np.random.default_rng(0)
    q = Q.normalize(rng.normal(size=(500, 4)))
    q = np.concatenate([q, [[0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]])
    q *= np.where(q[:, :1] < 0, -1, 1)
    back = Q.from_matrix(Q.to_matrix(q))
    # q and -q are the same rotation; compare up to sign.
    err = np.minimum(np.abs(back - q).max(1), np.abs(back + q).max(1))
    assert err.max() < 1e-12


def test_facing_follows_the_hips_whatever_the_frame():
    up = np.array([0.0, 1.0, 0.0])
    np.testing.assert_allclose(S.facing(S.TEMPLATE_HEADS, up), [0, 0, 1], atol=1e-6)  # canonical: +Z
    for angle in np.radians([30.0, 90.0, 180.0, 250.0]):
        c, s = np.cos(angle), np.sin(angle)
        yaw = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about +Y: +Z -> (sin, 0, cos)
        turned = S.TEMPLATE_HEADS @ yaw.T + np.array([3.0, -2.0, 1.0])
        np.testing.assert_allclose(S.facing(turned, up), [s, 0.0, c], atol=1e-6)
    # Turned so that its head points +Z and its face -Y: with up +Z it faces -Y.
    lying = S.TEMPLATE_HEADS @ np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]]).T
    np.testing.assert_allclose(S.facing(lying, np.array([0.0, 0.0, 1.0])), [0, -1, 0], atol=1e-6)
