"""Each METRICS.md metric on hand-made cases: identical rigs -> 0, known shifts -> known values."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from splatrig.evaluation.bone_map import fold_missing
from splatrig.evaluation.cases import Case, t_pose_transforms
from splatrig.evaluation.metrics import (
    bone_matching,
    cd_b2b,
    cd_j2b,
    cd_j2j,
    dominant_accuracy,
    local_shape_diameter,
    per_bone_joint_error,
    percent_of,
    point_segment_distance,
    vertex_error,
    weight_error,
)
from splatrig.evaluation.scoring import Prediction, score
from splatrig.skeleton import BONE_INDEX, NUM_BONES, TEMPLATE_HEADS, TEMPLATE_TAILS

CHARACTERS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "characters"
RNG = np.random.default_rng(7)


def test_chamfer_joints() -> None:
    g = np.array([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]])
    assert cd_j2j(g, g) == 0.0
    assert cd_j2j(g + [0, 0, 0.1], g) == pytest.approx(0.1)
    # One extra far prediction: P->G mean (0+0+0+2)/4, G->P mean 0 -> 0.25.
    assert cd_j2j(np.vstack([g, [3, 0, 0]]), g) == pytest.approx(0.25)


def test_point_segment_distance_is_exact() -> None:
    bone = np.array([[[0.0, 0, 0], [1, 0, 0]]])
    pts = np.array([[0.5, 1, 0], [2, 0, 0], [-1, 0, 1], [0.25, 0, 0]])
    np.testing.assert_allclose(point_segment_distance(pts, bone)[:, 0], [1, 1, np.sqrt(2), 0])
    point_bone = np.array([[[1.0, 1, 1], [1, 1, 1]]])  # zero length: distance to the point
    assert point_segment_distance(np.zeros((1, 3)), point_bone)[0, 0] == pytest.approx(np.sqrt(3))


def test_chamfer_joint_to_bone_and_bone_to_bone() -> None:
    g_j = np.array([[0.0, 0, 0], [1, 0, 0]])
    g_b = g_j[None]
    assert cd_j2b(g_j, g_b, g_j, g_b) == 0.0
    assert cd_b2b(g_b, g_b, 0.01) == 0.0
    d = np.array([0.0, 0.2, 0.0])  # perpendicular shift: every distance is 0.2
    assert cd_j2b(g_j + d, g_b + d, g_j, g_b) == pytest.approx(0.2)
    assert cd_b2b(g_b + d, g_b, 0.01) == pytest.approx(0.2)
    # A shift along the bone: joints 0.5 off the far end on one side only.
    s = np.array([0.5, 0.0, 0.0])
    assert cd_j2b(g_j + s, g_b + s, g_j, g_b) == pytest.approx(0.5 * (0.25 + 0.25))


def test_bone_matching_known_iou() -> None:
    g = np.array([[0.0, 0, 0], [1, 0, 0], [2, 0, 0]])
    tau = np.full(3, 0.2)
    iou, precision, recall = bone_matching(g, g, tau)
    assert (iou, precision, recall) == (1.0, 1.0, 1.0)
    p = np.array([[0.1, 0, 0], [1.5, 0, 0], [2.05, 0, 0], [5, 0, 0]])
    iou, precision, recall = bone_matching(p, g, tau)
    # Hungarian: (0.1->0, 0.1), (1.5->1, 0.5), (2.05->2, 0.05); two pairs within τ of 7 joints.
    assert iou == pytest.approx(4 / 7)
    assert precision == pytest.approx(2 / 4)
    assert recall == pytest.approx(2 / 3)


def test_bone_matching_uses_each_joints_own_tolerance() -> None:
    g = np.array([[0.0, 0, 0], [1, 0, 0]])
    p = g + [0.15, 0, 0]
    _, _, recall = bone_matching(p, g, np.array([0.1, 0.2]))
    assert recall == pytest.approx(0.5)


def test_local_shape_diameter_of_a_cylinder() -> None:
    import trimesh

    cyl = trimesh.creation.cylinder(radius=0.3, height=4.0, sections=128)
    # trimesh's cylinder runs along z; the joint sits on its axis with its bone along z.
    tau = local_shape_diameter(
        cyl.vertices, cyl.faces, np.array([[0.0, 0, 0], [0, 0, 1]]), np.array([[0, 0, 1.0]] * 2), 9.0
    )
    np.testing.assert_allclose(tau, 0.3, rtol=2e-3)
    # A joint outside everything gets the fallback.
    out = local_shape_diameter(
        cyl.vertices, cyl.faces, np.array([[0.0, 0, 50]]), np.array([[0, 0, 1.0]]), 9.0
    )
    assert out[0] == 9.0


def test_per_bone_error_and_vertex_error() -> None:
    h, t = TEMPLATE_HEADS, TEMPLATE_TAILS
    assert per_bone_joint_error(h, t, h, t) == 0.0
    d = np.array([0.0, 0.0, 0.03])
    assert per_bone_joint_error(h + d, t + d, h, t) == pytest.approx(0.03)
    pts = RNG.normal(size=(100, 3))
    assert vertex_error(pts, pts) == (0.0, 0.0)
    mean, p95 = vertex_error(pts + [0.4, 0.3, 0.0], pts)
    assert mean == pytest.approx(0.5) and p95 == pytest.approx(0.5)
    assert percent_of(0.5, 2.0) == 25.0


def test_weight_error_and_dominant_bone() -> None:
    gt = np.eye(3)[[0, 1, 2, 2]]
    assert weight_error(gt, gt) == 0.0
    assert weight_error(np.eye(3)[[1, 2, 0, 0]], gt) == pytest.approx(1.0)
    half = np.array([[0.5, 0.5, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1]])
    assert weight_error(half, gt) == pytest.approx(0.5 / 4)
    assert dominant_accuracy(np.eye(3)[[0, 1, 0, 2]], gt) == pytest.approx(0.75)


def test_fold_missing_moves_weight_to_the_nearest_present_ancestor() -> None:
    present = np.ones(NUM_BONES, dtype=bool)
    for name in ("LeftHandIndex1", "LeftHandIndex2", "LeftHandIndex3", "LeftHand", "Spine1"):
        present[BONE_INDEX[name]] = False
    w = np.zeros((2, NUM_BONES))
    w[0, BONE_INDEX["LeftHandIndex3"]] = 0.7
    w[0, BONE_INDEX["LeftHandIndex1"]] = 0.2
    w[0, BONE_INDEX["Spine1"]] = 0.1
    w[1, BONE_INDEX["Head"]] = 1.0
    f = fold_missing(w, present)
    assert f[0, BONE_INDEX["LeftForeArm"]] == pytest.approx(0.9)  # hand and index are absent
    assert f[0, BONE_INDEX["Spine"]] == pytest.approx(0.1)
    assert f[0, ~present].sum() == 0.0
    np.testing.assert_array_equal(f[1], w[1])
    np.testing.assert_allclose(f.sum(1), w.sum(1))


def test_t_pose_transforms_straighten_arms() -> None:
    # An A-pose: the template with the left arm chain turned 40° down about +Z at the arm.
    heads, tails = TEMPLATE_HEADS.copy(), TEMPLATE_TAILS.copy()
    pivot = heads[BONE_INDEX["LeftArm"]]
    a = np.radians(-40)
    rot = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    left = [i for i, n in enumerate(BONE_INDEX) if n.startswith("Left") and ("Arm" in n or "Hand" in n)]
    heads[left] = (heads[left] - pivot) @ rot.T + pivot
    tails[left] = (tails[left] - pivot) @ rot.T + pivot
    t = t_pose_transforms(heads, tails, np.ones(NUM_BONES, dtype=bool))
    moved = np.einsum("bij,bj->bi", t[:, :3, :3], heads) + t[:, :3, 3]
    chain = [BONE_INDEX[n] for n in ("LeftArm", "LeftForeArm", "LeftHand")]
    np.testing.assert_allclose(moved[chain], TEMPLATE_HEADS[chain], atol=1e-9)
    # The hand itself is laid along +X too (its fingers follow it rigidly).
    hand = BONE_INDEX["LeftHand"]
    tip = t[hand, :3, :3] @ tails[hand] + t[hand, :3, 3]
    direction = (tip - moved[hand]) / np.linalg.norm(tip - moved[hand])
    np.testing.assert_allclose(direction, [1, 0, 0], atol=1e-9)
    untouched = [BONE_INDEX[n] for n in ("Hips", "Head", "RightHand", "LeftFoot")]
    np.testing.assert_allclose(moved[untouched], TEMPLATE_HEADS[untouched], atol=1e-12)


def _template_case() -> Case:
    """A case on the template skeleton: points scattered along the bones, nearest-bone weights."""
    from splatrig.evaluation.baselines import nearest_bone_weights

    present = np.ones(NUM_BONES, dtype=bool)
    k = RNG.integers(0, NUM_BONES, 400)
    u = RNG.random((400, 1))
    pts = (
        TEMPLATE_HEADS[k]
        + u * (TEMPLATE_TAILS[k] - TEMPLATE_HEADS[k])
        + RNG.normal(scale=0.01, size=(400, 3))
    )
    w = nearest_bone_weights(pts, TEMPLATE_HEADS, TEMPLATE_TAILS, present)
    return Case(
        name="template/bind",
        points=pts,
        faces=None,
        gaussians=None,
        heads=TEMPLATE_HEADS.copy(),
        tails=TEMPLATE_TAILS.copy(),
        present=present,
        weights=w,
        pose_to_rest=np.tile(np.eye(4), (NUM_BONES, 1, 1)),
        rest_points=pts.copy(),
        rest_heads=TEMPLATE_HEADS.copy(),
        tolerance=np.full(NUM_BONES, 0.004),
        height=1.78,
    )


def test_score_of_identical_rigs_is_perfect() -> None:
    case = _template_case()
    s = score(case, Prediction(case.heads, case.tails, case.pose_to_rest, case.weights))
    for key in ("cd_j2j", "cd_j2b", "cd_b2b", "bone_error", "weight_error", "deform_mean", "deform_p95"):
        assert s[key] == pytest.approx(0.0, abs=1e-9), key
    assert s["pose_to_rest"] == pytest.approx(0.0, abs=1e-9)
    assert (s["iou"], s["precision"], s["recall"], s["dominant"]) == (100.0, 100.0, 100.0, 100.0)


def test_score_of_a_shifted_skeleton() -> None:
    case = _template_case()
    d = np.array([0.0, 0.0, 0.00178])  # 0.1 % of the height, smaller than any joint spacing
    s = score(case, Prediction(case.heads + d, case.tails + d, case.pose_to_rest, case.weights))
    assert s["cd_j2j"] == pytest.approx(0.1)
    assert s["bone_error"] == pytest.approx(0.1)
    assert s["cd_j2b"] <= 0.1 + 1e-9
    assert s["iou"] == 100.0  # τ = 0.004 > 0.00178
    # Same weights, rest skeleton 1.78 mm off: deformation error is small but not zero.
    assert 0 < s["deform_mean"] < 0.5
    assert s["weight_error"] == 0.0


def test_real_character_ground_truth_round_trips() -> None:
    """A posed case's ground-truth pose-to-rest brings its points back to the T-pose rest."""
    path = CHARACTERS / "gdquest_gdbot.glb"
    if not path.exists():
        pytest.skip(f"{path} is not available")
    from splatrig.evaluation.cases import bind_case, character_truth, posed_case
    from splatrig.evaluation.gltf_skin import load_skinned
    from splatrig.evaluation.skinning import lbs

    truth = character_truth(load_skinned(path))
    bind = bind_case(truth)
    posed = posed_case(truth, 0, 0.3)
    assert np.linalg.norm(posed.points - bind.points, axis=1).mean() > 0.02 * bind.height
    back = lbs(posed.weights, posed.pose_to_rest, posed.points)
    np.testing.assert_allclose(back, bind.rest_points, atol=1e-6 * bind.height)
    # T-pose: both hands level with the shoulders' arms, left on +X.
    r = bind.rest_heads
    for side, sign in (("Left", 1), ("Right", -1)):
        arm, hand = r[BONE_INDEX[side + "Arm"]], r[BONE_INDEX[side + "Hand"]]
        assert abs(hand[1] - arm[1]) < 1e-9 and sign * (hand[0] - arm[0]) > 0
    s = score(posed, Prediction.with_true_skeleton(posed, posed.weights, skeleton_given=False))
    assert s["weight_error"] == 0.0 and s["deform_mean"] == pytest.approx(0.0, abs=1e-5)


def _two_bone_cylinder():
    """A capsule-like cylinder along +Y (0..2) with bones Hips 0..1 and Spine 1..2."""
    import trimesh

    cyl = trimesh.creation.cylinder(radius=0.25, height=2.0, sections=24)
    cyl = cyl.subdivide().subdivide()
    v = np.asarray(cyl.vertices)[:, [0, 2, 1]] + [0, 1, 0]  # z-axis cylinder -> along +Y
    f = np.asarray(cyl.faces)[:, [0, 2, 1]]
    heads, tails = np.zeros((NUM_BONES, 3)), np.zeros((NUM_BONES, 3))
    present = np.zeros(NUM_BONES, dtype=bool)
    for name, a, b in (("Hips", 0.05, 1.0), ("Spine", 1.0, 1.95)):
        i = BONE_INDEX[name]
        heads[i], tails[i], present[i] = (0, a, 0), (0, b, 0), True
    return v, f, heads, tails, present


def _check_two_bone_weights(w: np.ndarray, v: np.ndarray) -> None:
    hips, spine = BONE_INDEX["Hips"], BONE_INDEX["Spine"]
    np.testing.assert_allclose(w.sum(1), 1.0, atol=1e-6)
    assert w[:, [hips, spine]].sum(1).min() > 1 - 1e-6
    low, high = v[:, 1] < 0.6, v[:, 1] > 1.4
    assert (w[low, hips] > 0.5).mean() > 0.95
    assert (w[high, spine] > 0.5).mean() > 0.95


def test_nearest_bone_weights_are_one_hot_on_the_nearest_segment() -> None:
    from splatrig.evaluation.baselines import nearest_bone_weights

    v, _, heads, tails, present = _two_bone_cylinder()
    w = nearest_bone_weights(v, heads, tails, present)
    assert set(np.unique(w)) <= {0.0, 1.0}
    _check_two_bone_weights(w, v)
    assert (w[v[:, 1] < 0.99, BONE_INDEX["Hips"]] == 1).all()


@pytest.mark.parametrize(
    ("method", "needs"), [("harmonic_weights", ("igl",)), ("heat_weights", ("scipy", "rtree"))]
)
def test_smooth_weights_on_a_cylinder(method: str, needs: tuple[str, ...]) -> None:
    for module in needs:
        pytest.importorskip(module)
    from splatrig.evaluation import baselines

    v, f, heads, tails, present = _two_bone_cylinder()
    w = getattr(baselines, method)(v, f, heads, tails, present, height=2.0)
    _check_two_bone_weights(w, v)
    middle = np.abs(v[:, 1] - 1.0) < 0.05
    assert 0.2 < w[middle, BONE_INDEX["Hips"]].mean() < 0.8  # a smooth blend at the joint


def test_blender_weights_on_a_cylinder() -> None:
    import shutil

    if shutil.which("blender") is None:
        pytest.skip("blender is not installed (Debian package 'blender')")
    from splatrig.evaluation.baselines import blender_weights

    v, f, heads, tails, present = _two_bone_cylinder()
    w = blender_weights(v, f, heads, tails, present, height=2.0)
    _check_two_bone_weights(w, v)


def test_real_character_as_splats() -> None:
    path = CHARACTERS / "gdquest_gdbot.glb"
    if not path.exists():
        pytest.skip(f"{path} is not available")
    pytest.importorskip("splatrig.factory.splats")
    from splatrig.evaluation.cases import character_truth, splat_case
    from splatrig.evaluation.gltf_skin import load_skinned

    truth = character_truth(load_skinned(path))
    case = splat_case(truth, 0, 0.3, num_splats=3000)
    assert case is not None and case.kind == "posed_splats" and len(case.gaussians) == 3000
    np.testing.assert_allclose(case.weights.sum(1), 1.0)
    # Splats sit on (or, for the interior share, just under) the posed surface.
    from scipy.spatial import cKDTree

    posed = load_skinned(path)
    joint_world = posed.joint_world(posed.node_pose(posed.animations[0], 0.3))
    gap = cKDTree(posed.skin(joint_world)).query(case.points)[0]
    assert np.median(gap) < 0.02 * case.height
    s = score(case, Prediction.with_true_skeleton(case, case.weights, skeleton_given=False))
    assert s["weight_error"] == 0.0 and s["pose_to_rest"] < 0.05
