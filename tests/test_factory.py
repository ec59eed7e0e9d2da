"""The synthetic character factory: proxy fitting, weights, ground-truth transforms, skinning."""

from __future__ import annotations

import importlib.util
from pathlib import Path

import numpy as np
import pytest
import torch

from splatrig import quaternion as Q
from splatrig.factory import dualquat as DQ
from splatrig.factory.export import DEFAULT_ASSET, build_asset
from splatrig.factory.mhclo import Proxy, fit_proxy, inherit_weights, load_proxy, read_obj
from splatrig.skeleton import BONE_INDEX

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
PROXIES = SHARED / "data" / "proxies"
HAS_ANNY = importlib.util.find_spec("anny") is not None


@pytest.fixture(scope="session")
def asset(tmp_path_factory) -> Path:
    """The generator asset: the default one if built, else built here from anny (~30 s)."""
    if DEFAULT_ASSET.exists():
        return DEFAULT_ASSET
    if not HAS_ANNY:
        pytest.skip("no factory asset and anny is not installed (pip install 'splatrig[factory]')")
    path = tmp_path_factory.mktemp("factory") / "asset.safetensors"
    return build_asset(path, proxies_dir=PROXIES if PROXIES.exists() else None, verbose=False)


@pytest.fixture(scope="session")
def gen(asset):
    from splatrig.factory.generator import TorchGenerator

    return TorchGenerator(asset, "cpu")


@pytest.fixture(scope="session")
def batch(gen):
    return gen.sample(4, 1024, seed=3, stylised_share=0.5, stick_share=0.5, tail_share=0.5)


def _base_body() -> np.ndarray:
    """MakeHuman's base mesh (the body proxies are authored on) in canonical metres."""
    import anny

    vertices, _ = read_obj(Path(anny.__file__).parent / "data" / "mpfb2" / "3dobjs" / "base.obj")
    return vertices / 10.0  # MakeHuman decimetres, +Y up, +Z front = canonical frame x 10


@pytest.mark.skipif(not HAS_ANNY, reason="anny (MakeHuman base mesh) not installed")
@pytest.mark.skipif(not PROXIES.exists(), reason=f"no proxies at {PROXIES}")
@pytest.mark.parametrize("item", ["hat/fedora01/fedora.mhclo", "hair/short04/short04.mhclo"])
def test_proxy_fitted_to_its_authoring_body_reproduces_its_obj(item):
    proxy = load_proxy(PROXIES / item, 19158)
    fitted = fit_proxy(proxy, _base_body())
    assert np.abs(fitted - proxy.obj_vertices).max() < 1e-4  # 0.1 mm


@pytest.mark.skipif(not PROXIES.exists(), reason=f"no proxies at {PROXIES}")
def test_gpu_fitting_matches_reference_on_random_bodies(gen):
    body = gen.body.rest_vertices(torch.rand(2, 6), torch.rand(2, len(gen.body.local_labels)) - 0.5)
    for slot_name in ("clothes", "hair", "shoes"):
        slot = gen.slots[slot_name]
        item = torch.tensor([1, slot["valid"].shape[0] - 1])
        fitted = gen._fit_slot(slot, item, body, torch.ones(2))  # as modelled
        for i in range(2):
            name = slot["names"][int(item[i]) - 1]
            path = next(PROXIES.glob(f"{slot_name}/*/{name}.mhclo"), None) or next(
                p for p in PROXIES.glob(f"{slot_name}/*/*.mhclo") if load_proxy(p, 19158).name == name
            )
            ref = fit_proxy(load_proxy(path, 19158), body[i].double().numpy())
            n = len(ref)
            assert np.abs(fitted[i, :n].numpy() - ref).max() < 1e-5


def test_inherited_weights_drop_negative_terms_and_renormalise():
    body_w = np.array([[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.5, 0.0, 0.5]])
    proxy = Proxy(
        name="t",
        category="clothes",
        bind_index=np.array([[0, 1, 2], [0, 0, 0]]),
        bind_weight=np.array([[1.2, -0.4, 0.2], [1.0, 0.0, 0.0]]),
        offset=np.zeros((2, 3)),
        scale_ref=np.zeros((3, 2), dtype=np.int64),
        scale_dist=np.ones(3),
        faces=np.zeros((0, 3), dtype=np.int64),
        delete_verts=np.zeros(0, dtype=np.int64),
        obj_vertices=np.zeros((2, 3)),
    )
    w = inherit_weights(proxy, body_w)
    # 1.2 * [1,0,0] + 0.2 * [.5,0,.5] = [1.3, 0, 0.1] -> / 1.4; the -0.4 term is dropped.
    np.testing.assert_allclose(w[0], [1.3 / 1.4, 0.0, 0.1 / 1.4])
    np.testing.assert_allclose(w[1], [1.0, 0.0, 0.0])


def test_sample_weights_are_normalised(batch, gen):
    w = batch["weights"]
    assert (w >= 0).all()
    torch.testing.assert_close(w.sum(-1), torch.ones(w.shape[:2]))
    # Vertex weights of the body itself are normalised too.
    torch.testing.assert_close(gen.body_wval.sum(-1), torch.ones(gen.body_wval.shape[0]), atol=2e-3, rtol=0)


def _apply(m: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
    return (m[..., :3, :3] @ p[..., None])[..., 0] + m[..., :3, 3]


def test_pose_to_rest_maps_posed_bones_onto_rest_bones(batch):
    scale = batch["input_scale"][:, None]
    for end in ("heads", "tails"):
        err = (_apply(batch["pose_to_rest"], batch[end]) - batch[f"rest_{end}"]).norm(dim=-1)
        assert err.max() < 1e-5 * (1 + scale.max())
    # The dual-quaternion part composed with canonical_from_input is the same transform.
    dq = batch["pose_to_rest_dq"].double().numpy()
    mats = Q.dual_to_matrix(dq) @ batch["canonical_from_input"][:, None].double().numpy()
    np.testing.assert_allclose(mats, batch["pose_to_rest"].double().numpy(), atol=1e-4)


def _reference_dqs(weights: np.ndarray, dq: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Per-point numpy dual-quaternion skinning (pivot = heaviest bone)."""
    out = np.zeros_like(points)
    for n in range(len(points)):
        pivot = dq[weights[n].argmax(), :4]
        sign = np.where(dq[:, :4] @ pivot < 0, -1.0, 1.0)
        b = (weights[n] * sign) @ dq
        b = b / np.linalg.norm(b[:4])
        m = Q.dual_to_matrix(b)
        out[n] = m[:3, :3] @ points[n] + m[:3, 3]
    return out


def test_posed_to_rest_skinning_round_trip(batch):
    i = 1
    w = batch["weights"][i].double().numpy()
    cfi = batch["canonical_from_input"][i].double().numpy()
    posed = batch["points"][i].double().numpy() @ cfi[:3, :3].T + cfi[:3, 3]
    back = _reference_dqs(w, batch["pose_to_rest_dq"][i].double().numpy(), posed)
    np.testing.assert_allclose(back, batch["rest_points"][i].double().numpy(), atol=2e-5)
    # And forward: rest -> posed with the inverse (conjugate) dual quaternions.
    fwd = _reference_dqs(
        w, Q.conjugate(batch["pose_to_rest_dq"][i].double().numpy().reshape(-1, 2, 4)).reshape(-1, 8), back
    )
    np.testing.assert_allclose(fwd, posed, atol=2e-5)


def test_rest_is_a_grounded_t_pose(gen):
    s = gen.sample(3, 256, seed=0, stylised_share=0.0, stick_share=0.0, tail_share=0.0)
    h, t = s["rest_heads"], s["rest_tails"]
    for side, sign in (("Left", 1.0), ("Right", -1.0)):
        for bone in ("Arm", "ForeArm", "Hand"):
            b = BONE_INDEX[side + bone]
            d = torch.nn.functional.normalize(t[:, b] - h[:, b], dim=-1)
            torch.testing.assert_close(d, torch.tensor([sign, 0.0, 0.0]).expand_as(d), atol=1e-5, rtol=0)
    assert (h[:, BONE_INDEX["Head"], 1] > h[:, BONE_INDEX["Hips"], 1]).all()
    assert (s["rest_points"][..., 1].amin(1) >= -1e-6).all()
    assert (h[:, BONE_INDEX["LeftArm"], 0] > 0).all() and (s["rest_points"][..., 2].mean(1).abs() < 0.1).all()


def test_same_seed_same_batch(gen):
    a = gen.sample(2, 128, seed=11)
    b = gen.sample(2, 128, seed=11)
    for k in ("points", "weights", "pose_to_rest"):
        torch.testing.assert_close(a[k], b[k])


def test_torch_rotations_match_numpy_reference():
    g = torch.Generator().manual_seed(0)
    rv = torch.randn(64, 3, generator=g, dtype=torch.float64) * 2
    r = DQ.axis_angle_to_matrix(rv)
    q = DQ.matrix_to_quaternion(r)
    np.testing.assert_allclose(q.numpy(), Q.from_matrix(r.numpy()), atol=1e-9)
    angle = rv.norm(dim=-1).numpy()
    np.testing.assert_allclose(Q.to_matrix(Q.from_axis_angle(rv.numpy(), angle)), r.numpy(), atol=1e-9)
    t = torch.randn(64, 3, generator=g, dtype=torch.float64)
    m = np.zeros((64, 4, 4))
    m[:, :3, :3], m[:, :3, 3], m[:, 3, 3] = r.numpy(), t.numpy(), 1
    dq = DQ.rigid_to_dual(r, t)
    np.testing.assert_allclose(dq.numpy(), Q.dual_from_matrix(m), atol=1e-9)


@pytest.mark.skipif(not HAS_ANNY, reason="anny not installed")
def test_torch_body_matches_anny(gen):
    import anny

    from splatrig.factory.export import anny_to_canonical

    model = anny.Anny(rig="mixamo", topology="makehuman", local_changes="all", extrapolate_phenotypes=True)
    pheno = {"gender": 0.2, "age": 0.35, "muscle": 1.1, "weight": -0.05, "height": 0.8, "proportions": 0.4}
    local = {"measure-upperarm-length-incr": 0.7, "hip-scale-horiz-incr": -0.5}
    out = model(phenotype_kwargs=pheno, local_changes_kwargs=local)
    ref = anny_to_canonical(out["rest_vertices"][0].double()).float()
    labels = gen.body.local_labels
    lc = torch.zeros(1, len(labels))
    for k, val in local.items():
        lc[0, labels.index(k)] = val
    mine = gen.body.rest_vertices(torch.tensor([[pheno[k] for k in gen.body.phenotype_labels]]), lc)[0]
    assert (mine - ref).norm(dim=-1).max() < 1e-3  # PCA truncation + fp16 storage


def test_splats_keep_exact_labels_and_look_like_a_capture(gen):
    from splatrig.factory.splats import mesh_to_splats, splatify

    s = gen.sample(2, 2048, seed=5)
    sp = splatify(s, 1024, seed=5, interior_share=0.2, floater_share=0.1)
    assert sp["interior"].any() and sp["floater"].any()
    i = 0
    cfi = sp["canonical_from_input"][i].double().numpy()
    canon = sp["points"][i].double().numpy() @ cfi[:3, :3].T + cfi[:3, 3]
    back = _reference_dqs(sp["weights"][i].double().numpy(), sp["pose_to_rest_dq"][i].double().numpy(), canon)
    np.testing.assert_allclose(back, sp["rest_points"][i].double().numpy(), atol=3e-5)
    g = mesh_to_splats(sp, i)
    assert len(g) == 1024 and g.sh_degree == 0
    scales = g.scales()
    assert (scales[:, 2] < scales[:, :2].min(1)).all()  # flat along the normal
    assert g.opacities().min() > 0.0 and g.opacities().max() < 1.0


def test_validation_sets_are_deterministic(asset):
    from splatrig.factory.validation import validation_set

    a = validation_set("bare", 2, asset=asset, num_points=256)
    b = validation_set("bare", 2, asset=asset, num_points=256)
    assert (a["items"] == 0).all() and not a["stylised"].any()
    for k in a:
        assert torch.equal(a[k], b[k]), k


def _outward_share(s: dict, mask: torch.Tensor) -> float:
    """Share of rest normals pointing away from their dominant bone's head-tail segment."""
    p, n = s["rest_points"], s["rest_normals"]
    bone = s["weights"].argmax(-1)[..., None].expand(-1, -1, 3)
    h, t = torch.gather(s["rest_heads"], 1, bone), torch.gather(s["rest_tails"], 1, bone)
    d = t - h
    u = (((p - h) * d).sum(-1, keepdim=True) / (d * d).sum(-1, keepdim=True)).clamp(0, 1)
    return float((((p - h - u * d) * n).sum(-1) > 0)[mask].float().mean())


def test_normals_point_outwards_and_hand_share_is_honoured(gen):
    from splatrig.factory.generator import PART_INDEX

    s = gen.sample(3, 4096, seed=8, slot_share={"clothes": 1.0}, hand_share=0.4)
    # Without the shared proxies the asset has no clothes to sample: the skin alone is tested.
    for part in ("skin", "clothes") if PROXIES.exists() else ("skin",):
        assert _outward_share(s, s["part"] == PART_INDEX[part]) > 0.9
    on_hand = s["weights"][..., [i for i, n in enumerate(BONE_INDEX) if "Hand" in n]].sum(-1) > 0.5
    assert on_hand[:, -int(0.4 * 4096) :].float().mean() > 0.95
    assert on_hand[:, : 4096 - int(0.4 * 4096)].float().mean() < 0.2


def test_low_poly_characters_are_faceted_and_keep_exact_labels(gen):
    """Vertex clustering leaves far fewer distinct surface planes, and the labels still
    hold exactly: posed points skinned back reach the rest points."""

    def planes(s: dict) -> int:
        return len(torch.unique((s["rest_normals"][0] * 50).round(), dim=0))

    kw = {"seed": 4, "pose_share": {"random": 1.0}, "slot_share": {}}
    smooth = gen.sample(1, 4096, low_poly_share=0.0, **kw)
    faceted = gen.sample(1, 4096, low_poly_share=1.0, low_poly_cell=(0.08, 0.08), **kw)
    assert planes(faceted) < 0.5 * planes(smooth)
    # Same character otherwise: its skeleton only moves up or down with the new floor
    # (less than a cell), and the faceted rest stands on y = 0 as well.
    shift = faceted["rest_heads"] - smooth["rest_heads"]
    assert shift[..., [0, 2]].abs().max() < 1e-6
    assert (shift[..., 1] - shift[..., :1, 1]).abs().max() < 1e-6 and shift[..., 1].abs().max() < 0.08
    assert -1e-5 < faceted["rest_points"][..., 1].min() < 5e-3
    cfi = faceted["canonical_from_input"][0].double().numpy()
    posed = faceted["points"][0].double().numpy() @ cfi[:3, :3].T + cfi[:3, 3]
    w, dq = faceted["weights"][0].double().numpy(), faceted["pose_to_rest_dq"][0].double().numpy()
    np.testing.assert_allclose(_reference_dqs(w, dq, posed), faceted["rest_points"][0].numpy(), atol=2e-5)


def test_bulky_garments_stand_off_the_body_and_keep_exact_labels(gen):
    """Scaling a garment's offsets from the body moves its surface away from the skin (and
    nothing else of the character), and the labels still hold exactly."""
    from splatrig.evaluation.metrics import point_segment_distance
    from splatrig.factory.generator import PART_INDEX

    names = gen.proxy_names
    if not (names.get("clothes") and names.get("shoes")):
        pytest.skip(f"the factory asset has no clothes or shoes (it was built without {PROXIES})")
    kw = {"seed": 5, "pose_share": {"random": 1.0}, "slot_share": {"clothes": 1.0, "shoes": 1.0},
          "low_poly_share": 0.0}  # fmt: skip
    plain = gen.sample(1, 8192, **kw)
    bulky = gen.sample(1, 8192, bulky_share=1.0, bulk_range=(3.0, 3.0), **kw)
    assert torch.equal(plain["items"], bulky["items"])  # its draws leave the others' alone

    def stand_off(s: dict) -> float:
        """Mean distance (m) of the garments' rest points to the nearest bone segment (the
        skin under a garment is hidden, so the skeleton is what they are measured from)."""
        part = s["part"][0]
        worn = (part == PART_INDEX["clothes"]) | (part == PART_INDEX["shoes"])
        bones = torch.stack([s["rest_heads"][0], s["rest_tails"][0]], 1).double().numpy()
        points = s["rest_points"][0][worn].double().numpy()
        return float(point_segment_distance(points, bones).min(1).mean())

    assert stand_off(bulky) > 1.2 * stand_off(plain)
    # The same body and skeleton, lifted by the thicker soles of its shoes.
    shift = bulky["rest_heads"] - plain["rest_heads"]
    assert shift[..., [0, 2]].abs().max() < 1e-6
    assert (shift[..., 1] - shift[..., :1, 1]).abs().max() < 1e-6 and float(shift[0, 0, 1]) > 0.02
    cfi = bulky["canonical_from_input"][0].double().numpy()
    posed = bulky["points"][0].double().numpy() @ cfi[:3, :3].T + cfi[:3, 3]
    w, dq = bulky["weights"][0].double().numpy(), bulky["pose_to_rest_dq"][0].double().numpy()
    np.testing.assert_allclose(_reference_dqs(w, dq, posed), bulky["rest_points"][0].numpy(), atol=2e-5)
    # At share 0 the range does nothing: the batch is the plain one.
    again = gen.sample(1, 8192, bulky_share=0.0, bulk_range=(3.0, 3.0), **kw)
    assert torch.equal(again["points"], plain["points"])


def test_cluster_vertices_averages_cells_and_skips_invalid():
    from splatrig.factory.generator import cluster_vertices

    v = torch.tensor([[[0.1, 0.1, 0.1], [0.3, 0.3, 0.3], [0.9, 0.1, 0.1], [0.2, 0.2, 0.2]]])
    valid = torch.tensor([[True, True, True, False]])
    out = cluster_vertices(v, valid, torch.tensor([0.5]))
    torch.testing.assert_close(out[0, :2], torch.full((2, 3), 0.2))  # one cell, centroid
    torch.testing.assert_close(out[0, 2:], v[0, 2:])  # alone in its cell / invalid: unmoved


def test_torch_forward_kinematics_matches_skeleton_reference():
    from splatrig.factory.kinematics import forward_kinematics
    from splatrig.skeleton import TEMPLATE_HEADS
    from splatrig.skeleton import forward_kinematics as reference

    g = torch.Generator().manual_seed(1)
    local = DQ.axis_angle_to_matrix(0.7 * torch.randn(2, 52, 3, generator=g, dtype=torch.float64))
    heads = torch.from_numpy(TEMPLATE_HEADS).expand(2, -1, -1)
    rot, pos = forward_kinematics(heads, local)
    ref = reference(TEMPLATE_HEADS, local.numpy())
    np.testing.assert_allclose(rot.numpy(), ref[..., :3, :3], atol=1e-12)
    np.testing.assert_allclose(pos.numpy(), ref[..., :3, 3], atol=1e-12)


def test_stylised_scales_move_children_with_their_parents():
    from splatrig.factory.proportions import stylise
    from splatrig.skeleton import PARENTS, TEMPLATE_HEADS, TEMPLATE_TAILS

    heads = torch.from_numpy(TEMPLATE_HEADS)[None].float()
    tails = torch.from_numpy(TEMPLATE_TAILS)[None].float()
    scale = torch.ones(1, 52, 3)
    up_leg, leg = BONE_INDEX["LeftUpLeg"], BONE_INDEX["LeftLeg"]
    scale[0, up_leg, 1] = 0.5  # thigh half as long
    point = (heads[:, leg] + tails[:, leg]) / 2  # mid-shin, bound to the shin only
    idx = torch.full((1, 1, 1), leg)
    moved, h2, t2 = stylise(point[:, None], idx, torch.ones(1, 1, 1), heads, tails, scale)
    thigh = heads[0, leg] - heads[0, up_leg]
    shift = torch.tensor([0.0, 0.5 * thigh[1].item(), 0.0])  # the knee moves up by half the thigh
    torch.testing.assert_close(h2[0, leg], heads[0, up_leg] + thigh * torch.tensor([1.0, 0.5, 1.0]))
    torch.testing.assert_close(moved[0, 0], point[0] - shift)
    torch.testing.assert_close(t2[0, up_leg] - h2[0, up_leg], (tails - heads)[0, up_leg] * scale[0, up_leg])
    assert PARENTS[leg] == up_leg


def test_style_scales_reach_the_chibi_bounds_they_are_given():
    from splatrig.factory.proportions import sample_style_scales

    g = torch.Generator().manual_seed(0)
    s = sample_style_scales(4096, g, torch.device("cpu"), 1.0, 0.0, 4.5, 0.4)
    head, leg = s[:, BONE_INDEX["Head"], 0], s[:, BONE_INDEX["LeftLeg"], 1]
    assert head.max() <= 4.5 and head.max() > 4.3 and head.min() >= 1.0
    assert leg.min() >= 0.4 and leg.min() < 0.45 and leg.max() <= 1.35
    # Legs are scaled as a group: the thigh takes the shin's length scale.
    torch.testing.assert_close(s[:, BONE_INDEX["LeftUpLeg"], 1], leg)
    assert (s[:, BONE_INDEX["Head"]] == 1).all(1).float().mean().item() == pytest.approx(0.5, abs=0.05)


def test_mirrored_bank_pose_is_the_mirror_image():
    from splatrig.factory.kinematics import forward_kinematics
    from splatrig.factory.poses import mirror_pose
    from splatrig.skeleton import MIRROR, TEMPLATE_HEADS

    g = torch.Generator().manual_seed(2)
    local = DQ.axis_angle_to_matrix(0.5 * torch.randn(1, 52, 3, generator=g, dtype=torch.float64))
    heads = torch.from_numpy(TEMPLATE_HEADS)[None]  # symmetric skeleton
    _, pos = forward_kinematics(heads, local)
    _, pos_m = forward_kinematics(heads, mirror_pose(local))
    mirror_x = torch.tensor([-1.0, 1.0, 1.0], dtype=torch.float64)
    torch.testing.assert_close(pos_m, pos[:, torch.as_tensor(MIRROR)] * mirror_x)
    assert not torch.allclose(pos_m, pos)
