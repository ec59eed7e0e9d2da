"""The rigging network: geometry helpers, targets, decoders, post-processing, inference."""

from __future__ import annotations

import copy
import dataclasses
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from capsule_character import capsule_batch

from splatrig.model import geometry as G
from splatrig.model import infer
from splatrig.model.infer import (
    FLOOR_QUANTILE,
    FORWARD_TOLERANCE,
    Rigger,
    ShapeInput,
    admissible,
    even_subset,
    mirror_disagreement,
    pose_inconsistency,
)
from splatrig.model.inputs import shape_from_gaussians, shape_from_mesh, splat_normals
from splatrig.model.losses import fine_loss, pose_to_rest_points
from splatrig.model.network import (
    POSED_HEAD,
    POSED_TAIL,
    BoneOutputs,
    NetConfig,
    RigModel,
    StageConfig,
    parent_values,
)
from splatrig.model.postprocess import RIGID_PIECE_SHARE, densify, postprocess, rigid_pieces
from splatrig.model.targets import TRAIN_AUGMENT, Augment, make_targets
from splatrig.model.train import TrainStep, critic_batch
from splatrig.model.weights_io import (
    DEFAULT_SEARCH_WEIGHTS,
    DEFAULT_WEIGHTS,
    load_weights,
    save_sharded,
    save_weights,
)
from splatrig.rigfile import Rig
from splatrig.skeleton import BONE_NAMES, LEVELS, NUM_BONES, NUM_LEVELS, PARENTS, SIDE

TINY = NetConfig(
    coarse=StageConfig(width=32, heads=2, latents=16, encoder_layers=1, decoder_layers=1, num_points=256),
    fine=StageConfig(width=32, heads=2, latents=16, encoder_layers=1, decoder_layers=2, num_points=256),
    weight_width=16,
    weight_heads=2,
)


@pytest.fixture(scope="module")
def tiny_model() -> RigModel:
    """An untrained tiny network, its parent embedding scaled down: at its initial scale each
    tree level amplifies rounding differences about threefold (from batch sizes, say), where a
    trained decoder's bones differ by 1e-5 between such runs."""
    torch.manual_seed(0)
    model = RigModel(TINY).eval()
    with torch.no_grad():
        model.fine.bones.parent_embed.weight.mul_(0.2)
    return model


@pytest.fixture(scope="module")
def capsules() -> dict[str, torch.Tensor]:
    return capsule_batch(2, 2048, seed=5)


def test_farthest_point_sample_is_the_same_for_the_points_moved_rigidly():
    # The frame search and the mirror pass reuse one sample for every frame of the same
    # points: exactly for a reflection (negation is exact), up to near-ties for a rotation.
    pts = torch.randn(2, 600, 3) * torch.tensor([3.0, 2.0, 1.0])
    idx = G.farthest_point_indices(pts, 64)
    assert all(len(set(r.tolist())) == 64 for r in idx)  # 64 distinct points
    assert torch.equal(G.farthest_point_indices(pts * torch.tensor([-1.0, 1.0, 1.0]), 64), idx)
    rot = G.random_rotation(2, torch.Generator().manual_seed(2))
    moved = G.farthest_point_indices(2.5 * pts @ rot.transpose(1, 2) + 1.0, 64)
    assert (moved == idx).float().mean() > 0.95
    # Farthest: each new point is the one farthest from those taken before it.
    d = torch.cdist(pts[0], pts[0])
    for k in range(1, 64):
        assert d[:, idx[0, :k]].amin(1).argmax() == idx[0, k]


@pytest.mark.skipif(
    not torch.cuda.is_available(), reason="needs a CUDA GPU (the sample replays as a CUDA graph there)"
)
def test_farthest_point_sample_on_a_gpu_replays_the_loop_exactly():
    graphs = G._GraphedLoops(capacity=1)  # each shape evicts the other's capture
    for _ in range(2):
        for shape, m in (((2, 600, 3), 64), ((1, 900, 3), 32)):
            pts = torch.randn(*shape, device="cuda")  # new points through an existing capture
            assert torch.equal(graphs.run(pts, m), G.farthest_point_loop(pts, m))
            assert len(graphs.graphs) == 1
    pts = torch.randn(2, 600, 3, device="cuda")
    assert torch.equal(G.farthest_point_indices(pts, 64), G.farthest_point_loop(pts, 64))


def test_pca_frame_turns_with_the_points():
    pts = torch.randn(3, 500, 3) * torch.tensor([3.0, 2.0, 1.0]) + torch.randn(3, 500, 3).pow(2)
    pts = pts - pts.mean(1, keepdim=True)
    rot = G.random_rotation(3, torch.Generator().manual_seed(1))
    frame = G.pca_frame(pts)
    turned = G.pca_frame(pts @ rot.transpose(1, 2))
    torch.testing.assert_close(turned, rot @ frame, atol=1e-4, rtol=0)
    torch.testing.assert_close(torch.det(frame), torch.ones(3))


def test_rotation_6d_round_trip_and_projection():
    rot = G.random_rotation(8, torch.Generator().manual_seed(2))
    torch.testing.assert_close(G.rotation_from_6d(G.rotation_to_6d(rot)), rot, atol=1e-5, rtol=0)
    torch.testing.assert_close(G.project_rotation(2.5 * rot), rot, atol=1e-5, rtol=0)
    angle = G.rotation_angle(G.small_rotation(100, 0.3))
    assert angle.max() <= 0.3 + 1e-4 and angle.min() >= 0


def test_the_medoid_rotation_ignores_a_turned_minority():
    """Three frames near one another and two turned 180° about y: the medoid is one of the
    three, the one nearest the others, wherever the outliers are listed."""
    gen = torch.Generator().manual_seed(5)
    base = G.random_rotation(1, gen)[0]
    near = G.small_rotation(3, 0.1, generator=gen) @ base
    turn = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))
    turned = turn @ G.small_rotation(2, 0.1, generator=gen) @ base
    for frames in (torch.cat([turned, near]), torch.cat([near[:1], turned, near[1:]])):
        k = G.medoid_rotation(frames)
        brute = [sum(float(G.rotation_angle(a @ b.T)) for b in frames) for a in frames]
        assert k == int(np.argmin(brute))
        assert float(G.rotation_angle(frames[k] @ base.T)) < 0.2  # not a turned one


def test_segment_features_match_dense_sampling():
    gen = torch.Generator().manual_seed(3)
    pts = torch.randn(1, 40, 3, generator=gen)
    heads, tails = torch.randn(1, 5, 3, generator=gen), torch.randn(1, 5, 3, generator=gen)
    feat = G.segment_features(pts, heads, tails)
    u = torch.linspace(0, 1, 20001)
    dense = heads[0, :, None] + u[:, None] * (tails - heads)[0, :, None]  # (5, S, 3)
    brute = (pts[0, :, None, None] - dense[None]).norm(dim=-1).min(-1).values  # (40, 5)
    torch.testing.assert_close(feat[0, ..., 3], brute, atol=1e-3, rtol=0)
    torch.testing.assert_close(feat[0, ..., :3].norm(dim=-1), feat[0, ..., 3], atol=1e-5, rtol=0)


def test_hand_focus_puts_half_the_points_in_the_cubes():
    gen = torch.Generator().manual_seed(4)
    pts = torch.rand(1, 100000, 3, generator=gen)  # 800 per cube
    hands = torch.tensor([[[0.2, 0.2, 0.2], [0.8, 0.8, 0.8]]])
    idx = G.hand_focus_indices(pts, hands, 1000, cube_fraction=0.2, generator=gen)
    sel = pts[0, idx[0]]
    inside = ((sel[:, None] - hands[0, None]).abs() <= 0.1).all(-1).any(-1)
    # Half are drawn inside the cubes; the uniform half adds about its volume share (1.6 %).
    assert idx.shape == (1, 1000) and 0.5 <= inside.float().mean() <= 0.56


def test_targets_reproduce_the_rest_pose(capsules):
    """Ground-truth per-bone transforms, expressed in the working frame, move the posed
    points onto the rest points (with and without the training frame noise)."""
    for aug in (None, TRAIN_AUGMENT):
        t = make_targets(capsules, 256, 1024, **({} if aug is None else {"aug": aug}))
        rest = pose_to_rest_points(t.points, t.weights, t.rotations, t.bones[..., 0:3], t.bones[..., 6:9])
        torch.testing.assert_close(rest, t.rest_points, atol=1e-4, rtol=0)
        # The coarse target rotation maps the PCA-frame joints onto the working frame.
        if aug is None:
            torch.testing.assert_close(
                t.coarse_heads @ t.coarse_rotation.transpose(1, 2), t.bones[..., :3], atol=1e-4, rtol=0
            )
    assert (t.height > 2.0).all()  # a body is about 3.5 RMS radii tall


def test_pca_flip_keeps_the_coarse_targets_consistent(capsules):
    """A flipped PCA frame changes what the coarse stage sees, never where the truth is:
    the coarse target rotation still maps its points and joints onto the working frame."""
    plain = make_targets(capsules, 256, 1024, generator=torch.Generator().manual_seed(1))
    flipped = make_targets(
        capsules, 256, 1024, aug=Augment(pca_flip=1.0), generator=torch.Generator().manual_seed(1)
    )
    for t in (plain, flipped):
        torch.testing.assert_close(
            t.coarse_heads @ t.coarse_rotation.transpose(1, 2), t.bones[..., :3], atol=1e-4, rtol=0
        )
    # Same points in the working frame, 180° apart in the PCA frame.
    to_w = [t.coarse_points @ t.coarse_rotation.transpose(1, 2) for t in (plain, flipped)]
    torch.testing.assert_close(to_w[0], to_w[1], atol=1e-4, rtol=0)
    turn = plain.coarse_rotation.transpose(1, 2) @ flipped.coarse_rotation
    angle = torch.rad2deg(G.rotation_angle(turn))
    torch.testing.assert_close(angle, torch.full_like(angle, 180.0), atol=1e-2, rtol=0)


def test_facing_flip_shows_the_character_from_behind_with_consistent_targets(capsules):
    """Turned back to front, the fine stage's points and skeleton are the 180° yaw of the
    plain ones, the hips pose-to-rest turns them back (180° from the plain one), and the
    targets still move the posed points onto the very same rest points."""
    # (a share that draws the coin but never flips: the same random stream, the same points)
    plain = make_targets(
        capsules, 256, 1024, aug=Augment(facing_flip=1e-12), generator=torch.Generator().manual_seed(3)
    )
    back = make_targets(
        capsules, 256, 1024, aug=Augment(facing_flip=1.0), generator=torch.Generator().manual_seed(3)
    )
    flip = torch.diag(torch.tensor([-1.0, 1.0, -1.0]))
    torch.testing.assert_close(back.points, plain.points @ flip, atol=1e-5, rtol=0)
    torch.testing.assert_close(back.bones[..., :6], plain.bones[..., :6] @ torch.block_diag(flip, flip))
    torch.testing.assert_close(back.bones[..., 6:12], plain.bones[..., 6:12])
    angle = torch.rad2deg(G.rotation_angle(plain.rotations[:, 0].transpose(1, 2) @ back.rotations[:, 0]))
    torch.testing.assert_close(angle, torch.full_like(angle, 180.0), atol=1e-2, rtol=0)
    rest = pose_to_rest_points(
        back.points, back.weights, back.rotations, back.bones[..., 0:3], back.bones[..., 6:9]
    )
    torch.testing.assert_close(rest, plain.rest_points, atol=1e-4, rtol=0)


@pytest.mark.parametrize("part", ["all", "coarse", "weights", "critic"])
def test_train_step_updates_only_its_part(part, capsules):
    torch.manual_seed(0)
    model = RigModel(TINY)
    step = TrainStep(model, part=part)
    assert (model.critic is not None) == (part == "critic")  # added on demand
    t = make_targets(capsules, 256, 256, TRAIN_AUGMENT)
    sum(step(t).values()).backward()
    # Module of each parameter that got a gradient: "coarse" or "fine.<encoder|bones|weights>".
    learned = {
        ".".join(n.split(".")[: 2 if n.startswith("fine.") else 1])
        for n, q in model.named_parameters()
        if q.grad is not None and q.grad.abs().sum() > 0
    }
    expect = {
        "all": {"coarse", "fine.encoder", "fine.bones", "fine.weights"},
        "coarse": {"coarse"},
        "weights": {"fine.weights"},
        "critic": {"critic"},
    }[part]
    assert learned == expect


def test_own_skeleton_feeds_the_weight_decoder_the_free_running_bones(capsules):
    torch.manual_seed(0)
    model = RigModel(TINY)
    step = TrainStep(model, own_skeleton=True)
    t = make_targets(capsules, 256, 256, TRAIN_AUGMENT)
    seen = {}
    decode, context = model.fine.weights.forward, model.fine.weights.context

    def spy(points, normals, heads, tails, ctx):
        seen["heads"], seen["tails"] = heads, tails
        return decode(points, normals, heads, tails, ctx)

    def spy_context(latents, bone_tokens):
        seen["tokens"] = bone_tokens
        return context(latents, bone_tokens)

    model.fine.weights.forward, model.fine.weights.context = spy, spy_context
    terms = step(t)
    assert {"weights", "joints"} <= set(terms)
    with torch.no_grad():
        _, tokens, free = model.fine(t.points, t.normals)
    # The skeleton and the bone tokens are those inference would give the decoder.
    torch.testing.assert_close(seen["heads"], free[..., POSED_HEAD])
    torch.testing.assert_close(seen["tails"], free[..., POSED_TAIL])
    torch.testing.assert_close(seen["tokens"].detach(), tokens)
    assert seen["tokens"].requires_grad and not seen["heads"].requires_grad
    assert not torch.allclose(seen["heads"], t.bones[..., POSED_HEAD], atol=1e-2)
    with pytest.raises(ValueError, match="own_skeleton"):
        TrainStep(model, part="weights", own_skeleton=True)


def test_the_weight_loss_skips_a_splat_sets_floaters(capsules):
    """A floater's label is a random surface splat's weights (factory.splats): the targets
    mark the fine sample's floaters, and the weight term is the mean over the rest."""
    b, p = capsules["points"].shape[:2]
    floater = torch.zeros(b, p, dtype=torch.bool)
    floater[:, ::3] = True
    # The floaters' labels made recognisable (uniform), to see where the sample took them.
    weights = torch.where(floater[..., None], 1.0 / NUM_BONES, capsules["weights"].float())
    marked = {**capsules, "floater": floater, "weights": weights}
    t = make_targets(marked, 256, 512, generator=torch.Generator().manual_seed(0))
    uniform = (t.weights - 1.0 / NUM_BONES).abs().amax(-1) < 1e-6
    assert 0 < uniform.sum() < uniform.numel()
    assert torch.equal(t.labelled, ~uniform)
    unmarked = make_targets({**marked, "floater": torch.zeros_like(floater)}, 256, 512)
    assert unmarked.labelled.all()  # a mesh's samples: every point has its label
    out = torch.randn(b, NUM_BONES, 18)
    logits = torch.randn(b, 512, NUM_BONES)
    loss = fine_loss(out, logits, t)["weights"]
    log_w = logits.log_softmax(-1)
    per_point = -(t.weights * log_w).sum(-1) + 0.5 * (log_w.exp() - t.weights).abs().sum(-1)
    torch.testing.assert_close(loss, per_point[t.labelled].mean())
    # Any logits on the floaters leave it as it is (not so where every point is labelled).
    scrambled = torch.where(t.labelled[..., None], logits, 10 * torch.randn_like(logits))
    torch.testing.assert_close(fine_loss(out, scrambled, t)["weights"], loss)
    t.query_labelled = torch.ones_like(t.query_labelled)  # the labels the loss reads
    assert not torch.isclose(fine_loss(out, scrambled, t)["weights"], fine_loss(out, logits, t)["weights"])


def test_uniform_weight_queries_come_from_the_uniform_points_only(capsules):
    """``queries="uniform"`` draws the weight decoder's queries from the pool's uniform
    points (never its extra hand samples, marked here by their labels), leaves the fine
    sample as it was, and takes the weight loss there; ``"both"`` is the two together."""
    b, p = capsules["points"].shape[:2]
    u = p // 2  # the second half plays the pool's hand samples
    weights = capsules["weights"].float().clone()
    weights[:, u:] = 1.0 / NUM_BONES
    pool = {**capsules, "weights": weights}

    def targets(queries: str, drop: float = 0.0):
        aug = Augment(normal_drop=drop)
        return make_targets(pool, 256, 512, aug, torch.Generator().manual_seed(7), u, queries)

    plain, uniform, both = targets("sample"), targets("uniform"), targets("both")
    assert plain.query_points is plain.points and plain.query_weights is plain.weights
    assert uniform.query_points.shape == (b, 512, 3) and both.query_points.shape == (b, 1024, 3)
    for t in (uniform, both):
        torch.testing.assert_close(t.points, plain.points)
        torch.testing.assert_close(t.weights, plain.weights)
    hand_label = (uniform.query_weights - 1.0 / NUM_BONES).abs().amax(-1) < 1e-6
    assert not hand_label.any()
    # ... which the fine sample's hand half does draw on.
    assert ((plain.weights - 1.0 / NUM_BONES).abs().amax(-1) < 1e-6).any()
    # Each query carries the label of one of the uniform pool points.
    nearest = torch.cdist(uniform.query_weights, weights[:, :u]).amin(-1)
    assert nearest.amax() < 1e-5
    torch.testing.assert_close(both.query_points[:, :512], both.points)
    torch.testing.assert_close(both.query_points[:, 512:], uniform.query_points)
    # A sample shown without normals has queries without normals.
    dropped = targets("uniform", drop=1.0)
    assert (dropped.normals == 0).all() and (dropped.query_normals == 0).all()
    out = torch.randn(b, NUM_BONES, 18)
    logits = torch.randn(b, 512, NUM_BONES)
    log_w = logits.log_softmax(-1)
    truth = uniform.query_weights
    per_point = -(truth * log_w).sum(-1) + 0.5 * (log_w.exp() - truth).abs().sum(-1)
    torch.testing.assert_close(fine_loss(out, logits, uniform)["weights"], per_point.mean())
    with pytest.raises(ValueError, match="queries"):
        targets("hands")


def test_critic_batch_labels_match_the_turn_of_each_copy(capsules):
    t = make_targets(capsules, 256, 256)
    torch.manual_seed(3)
    x, right = critic_batch(t)
    w = t.coarse_points @ t.coarse_rotation.transpose(1, 2)
    b = w.shape[0]
    assert x.shape == (2 * b, *w.shape[1:])
    for i in range(2 * b):
        # Recover each copy's rotation from its points (Kabsch), independently of the batch code.
        u, _, vt = torch.linalg.svd(x[i].T @ w[i % b])
        rot = u @ torch.diag(torch.tensor([1.0, 1.0, torch.det(u @ vt).sign()])) @ vt
        angle = float(torch.rad2deg(G.rotation_angle(rot)))
        assert right[i] == (angle < 35.0), (i, angle)
        if i < b:
            assert angle <= 30.0 + 1e-3  # the first half stays near the frame


def test_critic_batch_offers_wrong_facings_about_the_up_axis():
    """A third of the wrong copies keep the character upright (+y within 10°) and face it
    60-300° away: the choice left to the critic by the hinted search."""
    t = make_targets(capsule_batch(24, 512, seed=2), 256, 256)
    torch.manual_seed(4)
    x, right = critic_batch(t)
    b = t.coarse_points_w.shape[0]
    rot = torch.linalg.lstsq(t.coarse_points_w, x[b:]).solution.transpose(1, 2)  # x = w @ R^T
    tilt = torch.rad2deg(torch.acos(rot[:, 1, 1].clamp(-1, 1)))
    upright = tilt < 10.0 + 1e-3
    assert 2 <= int(upright.sum()) < b
    yaw = torch.rad2deg(G.rotation_angle(rot[upright]))
    assert bool((yaw > 50.0).all()) and not bool(right[b:][upright].any())


def test_nearest_turn_is_the_axis_turn_at_the_smallest_angle():
    """Checked against the rotation angle to each of the 24 turns, on turns moved by up to
    40° (nearer to their own turn than to any other, which lie 90° or more apart)."""
    gen = torch.Generator().manual_seed(5)
    for _ in range(4):
        rot = G.AXIS_TURNS @ G.small_rotation(24, math.radians(40.0), generator=gen)
        assert (G.nearest_turn(rot) == torch.arange(24)).all()
    rot = G.random_rotation(64, generator=gen)
    angles = G.rotation_angle(G.AXIS_TURNS[None].transpose(-1, -2) @ rot[:, None])  # (64, 24)
    assert (G.nearest_turn(rot) == angles.argmin(-1)).all()


def test_train_step_adds_and_trains_the_coarse_turn_classifier(capsules):
    torch.manual_seed(0)
    model = RigModel(TINY)
    assert model.coarse.turn_head is None
    step = TrainStep(model, part="coarse", coarse_turns=True)
    assert model.cfg.coarse_turns and model.coarse.turn_head is not None
    terms = step(make_targets(capsules, 256, 256, TRAIN_AUGMENT))
    assert set(terms) == {"coarse_joints", "coarse_frame", "coarse_turn"}
    sum(terms.values()).backward()
    assert model.coarse.turn_head.weight.grad.abs().sum() > 0
    # The head's config survives a save: a file written now builds the head again.
    assert NetConfig.from_json(model.cfg.to_json()).coarse_turns
    assert not NetConfig.from_json(TINY.to_json()).coarse_turns
    with pytest.raises(ValueError, match="coarse_turns"):
        TrainStep(RigModel(TINY), part="weights", coarse_turns=True)


def test_frame_search_reads_the_turn_classifier_at_each_candidates_nearest_turn(capsules):
    """Each top candidate's turn term is the classifier's negative log-likelihood of its
    nearest axis turn of the PCA frame; weighted heavily it picks the classifier's
    favourite among them; the coarse frame is always among the candidates scored in full."""
    torch.manual_seed(0)
    model = RigModel(dataclasses.replace(TINY, coarse_turns=True)).eval()
    rigger = Rigger(model=model)
    pts = capsules["points"][1]
    shape = ShapeInput(pts.numpy(), None, pts.numpy(), None)
    cands = rigger.candidates(shape)
    assert bool(cands.coarse[0]) and (cands.top == 0).any()
    _, _, _, _, pca, _, nll = rigger._coarse(rigger._prepare(shape, 0, None, None)[0], 0)
    for k, t in enumerate(cands.top.tolist()):
        in_pca = cands.frames[t] @ pca  # PCA coordinates -> the candidate's W
        angles = G.rotation_angle(G.AXIS_TURNS.transpose(-1, -2) @ in_pca)
        assert float(cands.turn[k]) == pytest.approx(float(nll[angles.argmin()]), abs=1e-5)
    assert int(cands.score(turn_weight=1e3).argmin()) == int(cands.turn.argmin())
    # Without a classifier the term is zero.
    assert (Rigger(model=RigModel(TINY).eval()).candidates(shape).turn == 0).all()


def test_frame_search_follows_the_critic(capsules):
    """The critic vetoes candidate frames: whatever the skeleton fit says, the search keeps
    to the candidates it does not call wrong by more than CRITIC_MARGIN below its favourite."""
    torch.manual_seed(0)
    model = RigModel(dataclasses.replace(TINY, critic=True)).eval()
    pts = capsules["points"][1]
    rigger = Rigger(model=model)

    class Fixed(torch.nn.Module):
        def __init__(self, logits: torch.Tensor) -> None:
            super().__init__()
            self.logits = logits

        def forward(self, latents: torch.Tensor) -> torch.Tensor:
            # Each of the 25 frames turned by its hips' rotation (REFINE_CANDIDATES) gets its
            # frame's logit.
            return self.logits.repeat(len(latents) // len(self.logits))

    def frame_when(favoured: list[int]) -> torch.Tensor:
        logits = torch.full((25,), -10.0)  # the coarse frame, then the 24 axis turns
        logits[favoured] = 1.0
        model.critic = Fixed(logits)
        return rigger.frame(pts)[2]

    picks = [frame_when([k]) for k in (7, 12)]
    assert (picks[0] - picks[1]).abs().max() > 0.5
    # Of two frames the critic allows, the search takes one of them.
    both = frame_when([7, 12])
    assert min((both - p).abs().max() for p in picks) < 1e-6
    # A frame the critic does not call wrong is never vetoed, however far below its favourite.
    logits = torch.full((25,), 0.5)
    logits[7] = 10.0
    model.critic = None
    free = rigger.frame(pts)[2]
    model.critic = Fixed(logits)
    torch.testing.assert_close(rigger.frame(pts)[2], free, atol=1e-6, rtol=0)


def test_even_subset_evens_out_the_density():
    # A square whose left half holds 9 times the points of its right half.
    gen = torch.Generator().manual_seed(1)
    half = torch.tensor([0.5, 1.0, 0.0])
    dense = torch.rand(9000, 3, generator=gen) * half
    sparse = torch.rand(1000, 3, generator=gen) * half + torch.tensor([0.5, 0.0, 0.0])
    pts = torch.cat([dense, sparse])
    idx = even_subset(pts, 800, seed=3)
    assert len(set(idx.tolist())) == len(idx)  # distinct points
    assert 700 <= len(idx) <= 800  # about as many as asked, never more
    left = int((pts[idx, 0] < 0.5).sum())
    assert 0.8 < left / (len(idx) - left) < 1.25  # even, where the input was 9 : 1
    assert torch.equal(even_subset(pts, 800, seed=3), idx)  # seeded
    assert not torch.equal(even_subset(pts, 800, seed=4), idx)
    assert torch.equal(even_subset(pts[:500], 800), torch.arange(500))  # few points: all of them
    assert len(even_subset(torch.ones(1000, 3), 800)) == 800  # coincident points: no division by 0


def test_an_even_subset_of_splat_centres_sets_the_frame_normalisation(tiny_model, capsules):
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0].numpy()
    seen = []
    frame = rigger.frame
    rigger.frame = lambda points, *a, **k: seen.append((points, k["even"])) or frame(points, *a, **k)
    for uniform in (True, False):
        rigger.rig_points(ShapeInput(pts, None, pts, None, uniform=uniform))
    (mesh, no_subset), (splats, subset) = seen
    assert no_subset is None  # a mesh's samples are area-uniform already
    # The search reads all the points either way; splat centres add their even subset, as
    # many as the rig network's fine stage reads.
    torch.testing.assert_close(mesh, torch.as_tensor(pts))
    torch.testing.assert_close(splats, torch.as_tensor(pts))
    n = tiny_model.cfg.fine.num_points
    torch.testing.assert_close(subset, torch.as_tensor(pts)[even_subset(torch.as_tensor(pts), n, 0)])
    assert n // 2 < len(subset) <= n < len(pts)
    # It sets the centre (and scale), in the candidates a study reads as in the rig.
    cands = rigger.candidates(ShapeInput(pts, None, pts, None, uniform=False))
    torch.testing.assert_close(cands.centre, subset.mean(0))
    assert (cands.centre - torch.as_tensor(pts).mean(0)).abs().max() > 1e-4
    from splatrig.gaussians import Gaussians

    assert not shape_from_gaussians(Gaussians.from_arrays(pts)).uniform


def test_frame_candidates_are_what_the_frame_search_picks_from(tiny_model, capsules):
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1]
    shape = ShapeInput(pts.numpy(), None, pts.numpy(), None)
    up, forward = np.array([0.0, 1.0, 0.0]), np.array([0.0, 0.0, 1.0])
    # The coarse frame (the hints do not change it).
    coarse_m = rigger._coarse(rigger._prepare(shape, 0, None, None)[0], 0)[2].detach()
    for hints in ({}, {"up": up}, {"up": up, "forward": forward}):
        centre, scale, m, heads = rigger.frame(pts, **{k: torch.tensor(v).float() for k, v in hints.items()})
        cands = rigger.candidates(shape, **hints)
        # The 24 axis turns, 12 yaws or the hinted frame, and the coarse frame where it keeps
        # to the hints; with no hint each of those turned once more (REFINE_CANDIDATES), then
        # the refined finalists (below).
        searched = ({0: 24, 1: 12, 2: 1}[len(hints)] + int(cands.coarse.any())) * (1 if hints else 2)
        refined = len(cands.frames) - searched
        assert refined == (0 if hints else infer.MIRROR_TOP)
        assert cands.top[len(cands.top) - refined :].tolist() == list(range(searched, len(cands.frames)))
        best = cands.best()
        torch.testing.assert_close(cands.frames[best], m)
        if not cands.coarse[best]:  # the coarse frame keeps the coarse stage's rough heads
            torch.testing.assert_close(cands.heads[best], heads)
        torch.testing.assert_close(cands.centre, centre)
        # The MIRROR_TOP best fits, best first, the last of them replaced by the coarse frame
        # where it is a candidate and not among them; with no tie-breakers the best fit wins
        # (one pass here: the tiny network's sample is smaller than SEARCH_POINTS).
        finalists = cands.top[: len(cands.top) - refined]
        best_fits = cands.fit[:searched].argsort()[: len(finalists)]
        if cands.coarse.any() and not (best_fits == 0).any():
            assert int(finalists[-1]) == 0
            best_fits = best_fits[:-1]
        assert finalists[: len(best_fits)].tolist() == best_fits.tolist()
        torch.testing.assert_close(cands.top_fit, cands.fit[cands.top])
        assert int(cands.top[cands.score(0.0, 0.0, 0.0).argmin()]) == int(cands.fit.argmin())
        # The coarse term is each top frame's rotation angle to the coarse frame, over pi:
        # 0 for the coarse frame itself, 1 for a half turn; weighted heavily, it picks the
        # top frame nearest the coarse one.
        assert ((cands.to_coarse >= 0) & (cands.to_coarse <= 1 + 1e-6)).all()
        if "forward" in hints:  # told the facing, the coarse stage has no say
            assert (cands.to_coarse == 0).all()
        else:
            for k, t in enumerate(cands.top.tolist()):
                cos = ((cands.frames[t] @ coarse_m.T).trace() - 1) / 2
                assert abs(float(cands.to_coarse[k]) - math.acos(float(cos.clamp(-1, 1))) / math.pi) < 1e-3
                if cands.coarse[t]:
                    assert float(cands.to_coarse[k]) < 1e-3
            assert int(cands.score(0.0, 0.0, 100.0).argmin()) == int(cands.to_coarse.argmin())
        # Candidate heads in the input frame, taken back through each frame, are the heads.
        back = ((cands.heads_in_input() - centre) / scale) @ cands.frames.transpose(1, 2)
        torch.testing.assert_close(back, cands.heads, atol=1e-4, rtol=0)


def test_a_first_pass_on_fewer_points_preselects_what_the_full_pass_scores(tiny_model, capsules, monkeypatch):
    # The finalists' refined frames come from each pass's own skeleton, so they differ
    # between the two searches compared here; they have a test of their own (below).
    monkeypatch.setattr(infer, "REFINE_FINALISTS", False)
    monkeypatch.setattr(infer, "REFINE_CANDIDATES", False)
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0].numpy()
    shape = ShapeInput(pts, None, pts, None)
    full = rigger.candidates(shape)  # the tiny network's 256 points and 16 latents in one pass
    monkeypatch.setattr(infer, "SEARCH_POINTS", 64)
    monkeypatch.setattr(infer, "SEARCH_LATENTS", 8)
    encoder = rigger.search_model.fine.encoder
    passes = []  # (points, latents) of each farthest-point sample the search draws
    sample = encoder.latent_index
    monkeypatch.setattr(
        encoder, "latent_index", lambda p, n=None: passes.append((p.shape[1], n)) or sample(p, n)
    )
    two = rigger.candidates(shape)
    assert len(two.frames) > infer.PRESELECT_ABOVE
    assert passes == [(64, 8), (256, None)]  # the first pass on fewer points and latents, then all
    # The first pass (64 points) ranks every candidate; its MIRROR_TOP best go on, and the
    # coarse frame (candidate 0) goes on whatever its rank.
    assert (two.top == 0).any()
    rest = torch.ones(len(two.frames), dtype=torch.bool)
    rest[two.top] = False
    ranked = two.top[two.top != 0]
    assert two.fit[ranked].max() <= two.fit[rest].min()
    assert (two.fit - full.fit).abs().max() > 1e-3  # it did run on fewer points
    # Those are scored, and their heads kept, as in one pass over all the points.
    torch.testing.assert_close(two.top_fit, full.fit[two.top], atol=1e-5, rtol=0)
    torch.testing.assert_close(two.heads[two.top], full.heads[two.top], atol=1e-5, rtol=0)
    # Where both have a candidate in their top, its tie-breakers agree.
    both = [(k, full.top.tolist().index(t)) for k, t in enumerate(two.top.tolist()) if t in full.top]
    assert len(both) >= 3
    for term in ("disagree", "inconsistent", "to_coarse"):
        for k, j in both:
            torch.testing.assert_close(getattr(two, term)[k], getattr(full, term)[j], atol=1e-5, rtol=0)
    # With an up hint (13 candidates) there is one pass on all the points and latents.
    passes.clear()
    hinted = rigger.candidates(shape, up=np.array([0.0, 1.0, 0.0]))
    assert passes == [(256, None)]
    torch.testing.assert_close(hinted.top_fit, hinted.fit[hinted.top])


def test_frame_search_refines_each_finalist_by_its_hips_rotation(tiny_model, capsules, monkeypatch):
    monkeypatch.setattr(infer, "REFINE_CANDIDATES", False)  # the first pass's own: next test
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1].numpy()
    shape = ShapeInput(pts, None, pts, None)
    points = rigger._prepare(shape, 0)[0]
    centre, scale, _, _, _, sample, _ = rigger._coarse(points, 0)
    norm = (sample - centre) / scale
    index = rigger.search_model.fine.encoder.latent_index(norm[None])
    cands = rigger.candidates(shape)
    finalists = cands.top[: infer.MIRROR_TOP]
    # Each finalist turned by the pose-to-rest rotation the fine stage predicts for the hips
    # in it (the tiny network reads all its points in the first pass too), after the 25.
    x = norm[None] @ cands.frames[finalists].transpose(1, 2)
    turned = rigger._skeletons(x, index)[1].rotations[:, 0] @ cands.frames[finalists]
    torch.testing.assert_close(cands.frames[25:], turned)
    assert cands.top[infer.MIRROR_TOP :].tolist() == list(range(25, 25 + infer.MIRROR_TOP))
    assert not cands.coarse[25:].any()
    # With an up hint there is none: the yaws lie closer together (model card, session 37).
    assert len(rigger.candidates(shape, up=np.array([0.3, 1.0, -0.2])).frames) <= 13
    # Switched off, the search is the one over the searched frames alone.
    monkeypatch.setattr(infer, "REFINE_FINALISTS", False)
    plain = rigger.candidates(shape)
    assert len(plain.top) == infer.MIRROR_TOP and len(plain.frames) == 25


def test_frame_search_first_pass_also_scores_each_candidate_turned_by_its_hips_rotation(
    tiny_model, capsules, monkeypatch
):
    monkeypatch.setattr(infer, "SEARCH_POINTS", 64)  # a first pass on fewer points than the full one
    monkeypatch.setattr(infer, "SEARCH_LATENTS", 8)
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0].numpy()
    shape = ShapeInput(pts, None, pts, None)
    points = rigger._prepare(shape, 0)[0]
    centre, scale, _, _, _, sample, _ = rigger._coarse(points, 0)
    first = ((sample - centre) / scale)[:64]
    index = rigger.search_model.fine.encoder.latent_index(first[None], 8)
    cands = rigger.candidates(shape)
    # After the 25 searched frames, each turned by the hips' pose-to-rest rotation the fine
    # stage predicts in it on the first pass's points, and judged there, as the 25 are.
    searched = cands.frames[:25]
    turned = rigger._skeletons(first[None] @ searched.transpose(1, 2), index)[1].rotations[:, 0] @ searched
    torch.testing.assert_close(cands.frames[25:50], turned)
    fit = rigger._skeletons(first[None] @ turned.transpose(1, 2), index)[2]
    torch.testing.assert_close(cands.fit[25:50], fit)
    assert not cands.coarse[25:].any()
    # The finalists are the best first-pass fits of all 50 (the coarse frame always among them).
    finalists = cands.top[: infer.MIRROR_TOP]
    ranked = finalists[finalists != 0]
    others = torch.ones(50, dtype=torch.bool)
    others[finalists] = False
    assert cands.fit[ranked].max() <= cands.fit[:50][others].min()
    assert len(cands.frames) == 50 + infer.MIRROR_TOP
    # None with an up hint; switched off, the search is the one over the searched frames.
    assert len(rigger.candidates(shape, up=np.array([0.3, 1.0, -0.2])).frames) <= 13
    monkeypatch.setattr(infer, "REFINE_CANDIDATES", False)
    assert len(rigger.candidates(shape).frames) == 25 + infer.MIRROR_TOP


def test_upright_frames_keep_the_up_axis_and_step_the_yaw():
    pca = G.random_rotation(1, torch.Generator().manual_seed(3))[0].double()
    up = torch.tensor([0.3, -1.0, 0.4], dtype=torch.float64)
    # The first facing lies along up (almost), so the thinnest axis is taken instead.
    facings = torch.stack([up + torch.tensor([0.0, 0.0, 0.1]).double(), pca[:, 2], pca[:, 1]])
    frames = G.upright_frames(up, facings, num_yaws=12)
    assert frames.shape == (12, 3, 3)
    torch.testing.assert_close(frames @ frames.transpose(1, 2), torch.eye(3).double().expand(12, 3, 3))
    torch.testing.assert_close(torch.det(frames), torch.ones(12).double())
    unit = up / up.norm()
    torch.testing.assert_close(frames[:, 1], unit.expand(12, 3))  # W's +y is the hint
    # The first faces the thinnest axis (made perpendicular to up); the facings step by 30°.
    thin = pca[:, 2] - (pca[:, 2] @ unit) * unit
    assert float(frames[0, 2] @ thin / thin.norm()) > 1 - 1e-9
    steps = (frames[:, 2] * frames.roll(-1, 0)[:, 2]).sum(-1)
    torch.testing.assert_close(steps, torch.full((12,), np.cos(np.pi / 6)).double())


def test_frame_search_keeps_to_an_up_hint(tiny_model, capsules):
    """Whatever an (untrained) network says, a hinted search picks a frame whose up is the
    hint, for each of six opposite hints (no single frame could be near them all)."""
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1]
    for axis in torch.eye(3):
        for up in (axis, -axis):
            m = rigger.frame(pts, up=up)[2]
            assert float(m[1] @ up) > np.cos(np.radians(30.0)) - 1e-5


def test_frame_search_keeps_to_a_forward_hint(tiny_model, capsules):
    """With an up and a forward hint the picked frame keeps to both (within the coarse
    frame's tolerances), for every facing across each up (no single frame could be near
    them all); a forward hint alone is refused."""
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1]
    eye = torch.eye(3)
    for u in range(3):
        for up in (eye[u], -eye[u]):
            for forward in (eye[(u + 1) % 3], -eye[(u + 1) % 3], eye[(u + 2) % 3], -eye[(u + 2) % 3]):
                m = rigger.frame(pts, up=up, forward=forward)[2]
                assert float(m[1] @ up) > np.cos(np.radians(30.0)) - 1e-5
                assert float(m[2] @ forward) > np.cos(FORWARD_TOLERANCE) - 1e-5
    with pytest.raises(ValueError, match="needs an up"):
        rigger.frame(pts, forward=eye[2])


def test_a_declared_front_turns_only_a_backwards_facing(tiny_model, capsules):
    """A format's front (``frame(front=...)``) turns a searched frame that faces 135° or more
    away from it to the frame it gives as a forward hint, and leaves any other pick alone,
    the same frame to the last bit; a forward hint overrules it."""
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1]
    up = torch.tensor([0.0, 1.0, 0.0])
    searched = rigger.frame(pts, up=up)[2]
    facing = searched[2] - (searched[2] @ up) * up
    facing = facing / facing.norm()
    side = torch.linalg.cross(up, facing)

    def yawed(degrees: float) -> torch.Tensor:
        a = np.radians(degrees)
        return float(np.cos(a)) * facing + float(np.sin(a)) * side

    for degrees in (0.0, 90.0, -120.0, 130.0):  # within 135°: the search's pick stands
        assert torch.equal(rigger.frame(pts, up=up, front=yawed(degrees))[2], searched)
    for degrees in (180.0, 140.0, -150.0):  # a front/back confusion: turned to the front
        front = yawed(degrees)
        m = rigger.frame(pts, up=up, front=front)[2]
        assert float(m[2] @ front) > np.cos(FORWARD_TOLERANCE) - 1e-5
        assert float(m[1] @ up) > np.cos(np.radians(30.0)) - 1e-5
    told = rigger.frame(pts, up=up, forward=side)[2]
    assert torch.equal(rigger.frame(pts, up=up, forward=side, front=-side)[2], told)


def test_admissible_frames_keep_to_both_hints():
    yaw = G.yaw_rotation(torch.arange(36) * (np.pi / 18))  # W faces (-sin a, 0, cos a), 10° steps
    up, forward = torch.tensor([0.0, 1.0, 0.0]), torch.tensor([0.0, 0.0, 1.0])
    assert admissible(yaw, None, None).all()
    assert admissible(yaw, up, None).all() and not admissible(yaw, -up, None).any()
    # Facing +z within the tolerance (20°): the yaws 0, ±10° and ±20°.
    assert torch.nonzero(admissible(yaw, up, forward))[:, 0].tolist() == [0, 1, 2, 34, 35]
    assert np.isclose(FORWARD_TOLERANCE, np.radians(20.0))


def test_up_hints_are_parsed_or_refused_by_name(tmp_path):
    from splatrig.conventions import axis_name, axis_vector, forward_hint, up_hint
    from splatrig.errors import SplatrigError
    from splatrig.model.infer import rig

    np.testing.assert_allclose(axis_vector("+y"), [0, 1, 0])
    np.testing.assert_allclose(axis_vector("-Z"), [0, 0, -1])
    np.testing.assert_allclose(axis_vector("x"), [1, 0, 0])
    np.testing.assert_allclose(axis_vector("0, 3, 4"), [0, 0.6, 0.8])
    np.testing.assert_allclose(axis_vector([0, 0, 2]), [0, 0, 1])
    assert [axis_name(axis_vector(a)) for a in ("y", "-z", "+X")] == ["+Y", "-Z", "+X"]
    np.testing.assert_allclose(axis_vector(axis_name(axis_vector("1,1,0"))), axis_vector("1,1,0"), atol=1e-4)
    for bad in ("up", "+w", "1,2", "0,0,0", "nan,1,0", [1, 2]):
        with pytest.raises(ValueError, match="up direction"):
            axis_vector(bad)
    assert up_hint("any") is None and up_hint(None, "a.glb") is None  # search every orientation
    np.testing.assert_allclose(up_hint("auto", tmp_path / "a.GLB"), [0, 1, 0])  # glTF: +Y by spec
    np.testing.assert_allclose(up_hint("auto", "b.vrm"), [0, 1, 0])
    assert up_hint("auto", "c.ply") is None and up_hint("auto", "d.obj") is None and up_hint("auto") is None
    np.testing.assert_allclose(up_hint("-x", "a.glb"), [-1, 0, 0])  # the user's word wins
    path = tmp_path / "never_read.ply"
    with pytest.raises(SplatrigError, match="up direction") as e:
        rig(path, up="sideways")
    assert e.value.path == str(path)  # refused before the file is even opened
    # A facing is parsed the same way, and refused where it lies along the up.
    assert forward_hint(None, axis_vector("y")) is None and forward_hint(None, None) is None
    np.testing.assert_allclose(forward_hint("-x", axis_vector("y")), [-1, 0, 0])
    np.testing.assert_allclose(forward_hint("1,0,1", axis_vector("-y")), [2**-0.5, 0, 2**-0.5])
    with pytest.raises(ValueError, match="forward direction"):
        forward_hint("ahead", axis_vector("y"))
    with pytest.raises(SplatrigError, match="needs the up direction too") as e:
        rig(path, up="any", forward="+z")  # a facing alone leaves upside down open
    assert e.value.path == str(path)
    for along in ("+z", "0,0.2,1"):
        with pytest.raises(SplatrigError, match="lies along the up") as e:
            rig(path, up="-z", forward=along)
        assert e.value.path == str(path)


def test_a_format_front_is_a_tie_break_only_where_it_can_be():
    """``front_prior``: the declared front, made level, only for ``forward="auto"`` with an up
    and a front across it; "auto" and "any" are no forward hint."""
    from splatrig.conventions import axis_vector, forward_hint, front_prior

    up, z = axis_vector("+y"), axis_vector("+z")
    assert forward_hint("auto", up) is None and forward_hint("ANY", up) is None
    np.testing.assert_allclose(front_prior("auto", up, z), [0, 0, 1])
    np.testing.assert_allclose(front_prior("auto", up, [0.0, 0.5, -1.0]), [0, 0, -1])  # levelled
    assert front_prior("auto", None, z) is None  # no up: nothing to be across
    assert front_prior("auto", up, None) is None  # the format declares none (PLY, OBJ)
    assert front_prior("auto", axis_vector("+z"), z) is None  # a glTF told --up +z
    for spec in ("any", None, "+z"):  # searched, or the user's own word
        assert front_prior(spec, up, z) is None


def test_mirror_disagreement_is_zero_only_for_a_true_mirror_image():
    from splatrig.skeleton import BONE_INDEX, TEMPLATE_HEADS

    heads = torch.as_tensor(TEMPLATE_HEADS, dtype=torch.float32).clone()
    heads[BONE_INDEX["LeftHand"], 1] += 0.1  # raise the left hand: no longer symmetric
    # The mirror image, built by name: x -> -x, each Left bone where its Right twin was.
    twin = {n: n.replace("Left", "@").replace("Right", "Left").replace("@", "Right") for n in BONE_NAMES}
    image = torch.stack([heads[BONE_INDEX[twin[n]]] for n in BONE_NAMES]) * torch.tensor([-1.0, 1.0, 1.0])
    got = mirror_disagreement(torch.stack([heads, heads]), torch.stack([image, heads]))
    torch.testing.assert_close(got[0], torch.tensor(0.0), atol=1e-6, rtol=0)
    assert got[1] > 0.1 / NUM_BONES  # the raised hand is seen on the wrong side


def test_bone_decoder_attends_only_to_ancestors(tiny_model):
    """Level-by-level decoding equals one teacher-forced pass fed its own outputs, and a
    bone's output does not change when a non-ancestor's parent input changes."""
    lat = torch.randn(1, 16, 32)
    with torch.no_grad():
        free_tokens, free = tiny_model.fine.bones(lat)
        forced_tokens, forced = tiny_model.fine.bones(lat, teacher=free)
        torch.testing.assert_close(forced, free, atol=1e-5, rtol=0)
        torch.testing.assert_close(forced_tokens, free_tokens, atol=1e-5, rtol=0)
        poked = free.clone()
        left_hand = BONE_NAMES.index("LeftHand")
        poked[:, left_hand, :12] += 1.0  # changes the input of LeftHand's children only
        _, out = tiny_model.fine.bones(lat, teacher=poked)
    changed = (out - forced).abs().amax(-1)[0] > 1e-6
    kids = [i for i in range(NUM_BONES) if PARENTS[i] == left_hand]
    descendants = {i for i in range(NUM_BONES) if any(a in kids for a in _chain(i))}
    assert set(np.nonzero(changed.numpy())[0]) <= descendants and changed[kids].all()


def test_cached_decoding_equals_a_full_pass_per_level_and_carries_gradient(tiny_model):
    """The reference: one full pass per tree level, each fixing its level's bones (every
    bone recomputed every level); the decoder computes each bone once against cached
    keys/values, stops early on request, and stays differentiable. In float64: along a chain
    of 11 levels float32 rounding grows to about 2e-5."""
    dec = copy.deepcopy(tiny_model.fine.bones).double()
    lat = torch.randn(2, 16, 32, dtype=torch.float64, requires_grad=True)
    kvs = [blk.context(lat) for blk in dec.blocks]
    ref = torch.zeros(2, NUM_BONES, 18, dtype=torch.float64)
    for level in range(NUM_LEVELS):
        _, step_out = dec.step(kvs, parent_values(ref))
        at = torch.as_tensor(level == LEVELS)
        ref[:, at] = step_out[:, at].detach()
    _, out = dec(lat)
    torch.testing.assert_close(out, ref, atol=1e-9, rtol=0)
    _, early = dec(lat, levels=3)
    shallow = torch.as_tensor(LEVELS < 3)
    torch.testing.assert_close(early[:, shallow], ref[:, shallow], atol=1e-9, rtol=0)
    assert (early[:, ~shallow] == 0).all()
    out[..., :3].sum().backward()
    assert lat.grad is not None and lat.grad.abs().sum() > 0


def _normal_attention_reference(embed, points: torch.Tensor, normals: torch.Tensor) -> torch.Tensor:
    """Each point's query attends over two tokens, its position's and its normal's embedding."""
    e_p, e_n = embed.pos(embed.encoding(points)), embed.nrm(embed.encoding(normals))
    out = []
    for tokens, q in zip(torch.stack([e_p, e_n], dim=2).unbind(1), embed.q(e_p).unbind(1), strict=True):
        k, v = embed.kv(tokens).chunk(2, dim=-1)  # (B, 2, C) each
        heads = [
            (torch.softmax((qh[:, None] * kh).sum(-1) / math.sqrt(kh.shape[-1]), dim=1)[..., None] * vh).sum(
                1
            )
            for qh, kh, vh in zip(
                q.chunk(embed.heads, -1), k.chunk(embed.heads, -1), v.chunk(embed.heads, -1), strict=True
            )
        ]
        out.append(torch.cat(heads, dim=-1))
    return e_p + embed.out(torch.stack(out, dim=1))


def test_normal_attention_matches_the_reference_and_none_is_the_zero_normal(tiny_model):
    embed = copy.deepcopy(tiny_model.fine.encoder.embed)
    with torch.no_grad():
        embed.out.weight.normal_()  # an untrained layer adds nothing either way
        pts, nrm = torch.randn(2, 64, 3), torch.nn.functional.normalize(torch.randn(2, 64, 3), dim=-1)
        torch.testing.assert_close(embed(pts, nrm), _normal_attention_reference(embed, pts, nrm))
        torch.testing.assert_close(
            embed(pts, None), _normal_attention_reference(embed, pts, torch.zeros_like(pts))
        )
        assert not torch.allclose(embed(pts, None), embed(pts, nrm))


def _chain(i: int) -> list[int]:
    out = [i]
    while PARENTS[out[-1]] >= 0:
        out.append(int(PARENTS[out[-1]]))
    return out


def test_postprocess_invariants():
    gen = torch.Generator().manual_seed(6)
    w = torch.rand(3000, NUM_BONES, generator=gen).pow(6).softmax(-1)
    w = (w + torch.rand(3000, NUM_BONES, generator=gen) * (torch.rand(3000, 1, generator=gen) < 0.5)).softmax(
        -1
    )
    idx, val = postprocess(w)
    dense = densify(idx, val)
    torch.testing.assert_close(dense.sum(-1), torch.ones(3000))
    assert ((dense > 0).sum(-1) <= 4).all() and (val >= 0).all()
    dominant = w.argmax(-1)
    assert (dense.argmax(-1) == dominant).all()
    side = torch.as_tensor(SIDE)
    conflict = (side[dominant][:, None] * side[None] < 0) & (dense > 0)
    assert not conflict.any()
    # A point dominated by a finger keeps no weight on the other fingers.
    finger = BONE_NAMES.index("LeftHandIndex2")
    w2 = torch.rand(50, NUM_BONES, generator=gen) * 0.5
    w2[:, finger] = 1.0
    others = [
        i for i, n in enumerate(BONE_NAMES) if n.startswith("LeftHand") and n[8:-1] not in ("", "Index")
    ]
    kept = densify(*postprocess(w2 / w2.sum(-1, keepdim=True)))
    assert not (kept[:, others] > 0).any() and (kept[:, finger] > 0).all()


def test_rigid_pieces_bind_only_the_pieces_that_are_nearly_one_bone():
    """A piece whose vertices are dominated by one bone at RIGID_PIECE_SHARE or more goes
    wholly to the bone of largest summed weight; the other pieces keep their blends."""
    rng = np.random.default_rng(2)
    n = 200
    pieces = np.repeat([0, 1], n // 2)
    idx = np.tile([3, 4, 5, 6], (n, 1))
    val = rng.dirichlet([1, 1, 1, 1], n).astype(np.float32)
    # Piece 0: 95 % of its vertices dominated by bone 3 (>= 0.9); piece 1: an even split.
    val[:95] = [0.7, 0.1, 0.1, 0.1]
    val[95:100] = [0.1, 0.7, 0.1, 0.1]
    val[100:150] = [0.6, 0.3, 0.05, 0.05]
    val[150:] = [0.3, 0.6, 0.05, 0.05]
    new_idx, new_val = rigid_pieces(idx, val, pieces)
    assert RIGID_PIECE_SHARE <= 0.95
    assert (new_idx[:100, 0] == 3).all() and (new_val[:100, 0] == 1).all() and (new_val[:100, 1:] == 0).all()
    assert np.array_equal(new_idx[100:], idx[100:]) and np.array_equal(new_val[100:], val[100:])
    np.testing.assert_allclose(new_val.sum(1), 1.0, atol=1e-6)
    # The rigid bone is the summed-weight favourite, not the vote winner: here bone 4.
    val2 = val.copy()
    val2[:95] = [0.5, 0.45, 0.03, 0.02]
    val2[95:100] = [0.0, 1.0, 0.0, 0.0]
    assert (rigid_pieces(idx, val2, pieces)[0][:100, 0] == 4).all()
    # At a share above the piece's, nothing moves.
    unchanged = rigid_pieces(idx, val, pieces, share=0.96)
    assert np.array_equal(unchanged[0], idx) and np.array_equal(unchanged[1], val)


def test_chunked_weights_equal_unchunked(tiny_model, capsules):
    rigger = Rigger(model=tiny_model)
    shape = ShapeInput(capsules["points"][0].numpy(), capsules["normals"][0].numpy(),
                       capsules["points"][0].numpy(), capsules["normals"][0].numpy())  # fmt: skip
    whole = rigger.rig_points(shape, chunk=10**6).rig
    parts = rigger.rig_points(shape, chunk=300).rig
    np.testing.assert_allclose(parts.dense_weights(), whole.dense_weights(), atol=1e-5)
    np.testing.assert_allclose(parts.heads, whole.heads, atol=1e-6)


def test_canonical_frame_is_equivariant_to_a_similarity(tiny_model, capsules):
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][1]
    rot = G.random_rotation(1, torch.Generator().manual_seed(7))[0]
    moved = 2.7 * pts @ rot.T + torch.tensor([5.0, -3.0, 1.0])
    c0, s0, m0, _ = rigger.frame(pts)
    c1, s1, m1, _ = rigger.frame(moved)
    torch.testing.assert_close(s1, 2.7 * s0, rtol=1e-5, atol=0)
    torch.testing.assert_close(m1 @ rot, m0, atol=1e-4, rtol=0)
    # Without the frame search the rough joints (coarse stage, working frame) agree too.
    _, _, m2, rough2 = rigger.frame(pts, search=False)
    _, _, m3, rough3 = rigger.frame(moved, search=False)
    torch.testing.assert_close(m3 @ rot, m2, atol=1e-4, rtol=0)
    torch.testing.assert_close(rough3, rough2, atol=1e-4, rtol=0)


def test_rig_of_a_capsule_character_is_valid_and_consistent(tiny_model, capsules):
    pts = capsules["points"][0].numpy()
    pred = Rigger(model=tiny_model).rig_points(ShapeInput(pts, None, pts, None))
    rig = pred.rig
    assert isinstance(rig, Rig) and rig.weight_indices.shape == (len(pts), 4)
    rig.validate()
    # canonical_from_input is rigid; every pose_to_rest is rigid.
    lin = rig.canonical_from_input[:3, :3]
    np.testing.assert_allclose(lin @ lin.T, np.eye(3), atol=1e-5)
    np.testing.assert_allclose(rig.pose_to_rest[:, :3, :3] @ rig.pose_to_rest[:, :3, :3].transpose(0, 2, 1),
                               np.broadcast_to(np.eye(3), (52, 3, 3)), atol=1e-5)  # fmt: skip
    # The returned rest points are the rig's own pose_to_rest, blended by its weights.
    moved = np.einsum("bij,nj->nbi", rig.pose_to_rest[:, :3, :3], pts) + rig.pose_to_rest[:, :3, 3]
    rest = (rig.dense_weights()[..., None] * moved).sum(1)
    np.testing.assert_allclose(pred.rest_queries, rest, atol=1e-4)
    k = max(1, int(FLOOR_QUANTILE * len(pts)))
    assert abs(np.sort(pred.rest_queries[:, 1])[k - 1]) < 1e-4  # feet on the floor


def test_floaters_below_the_feet_do_not_lift_the_rest(tiny_model, capsules):
    """A few stray queries far below the character move everyone else's rest position by one
    offset no larger than the spread of the lowest few rest points (the floor is a low
    quantile, not the minimum, which would lift them by 5 heights)."""
    pts = capsules["points"][0].numpy()
    low = pts[:3] - np.array([0.0, 5.0, 0.0], dtype=np.float32) * np.ptp(pts[:, 1])
    rigger = Rigger(model=tiny_model)
    plain = rigger.rig_points(ShapeInput(pts, None, pts, None))
    stray = rigger.rig_points(ShapeInput(pts, None, np.concatenate([pts, low]), None))
    shift = stray.rest_queries[: len(pts)] - plain.rest_queries
    heights = np.sort(plain.rest_queries[:, 1])
    lowest_few = heights[max(1, int(FLOOR_QUANTILE * len(pts))) - 1] - heights[0]
    assert np.ptp(shift, axis=0).max() < 1e-4 and np.abs(shift[0]).max() <= lowest_few + 1e-4


def test_inputs_from_splats_and_meshes():
    from splatrig.gaussians import Gaussians

    rng = np.random.default_rng(8)
    n = 500
    q = rng.normal(size=(n, 4))
    log_scales = np.log(np.stack([np.full(n, 0.05), np.full(n, 0.002), np.full(n, 0.03)], 1))
    g = Gaussians.from_arrays(rng.normal(size=(n, 3)), rotations=q, log_scales=log_scales)
    g.opacity_logits[: n // 2] = -10.0
    shape = shape_from_gaussians(g)
    assert len(shape.points) == n - n // 2 and len(shape.queries) == n and not shape.oriented
    from splatrig import quaternion

    expect = quaternion.to_matrix(quaternion.normalize(q))[:, :, 1]  # the 0.002 axis
    np.testing.assert_allclose(np.abs((splat_normals(g) * expect).sum(1)), 1.0, atol=1e-5)
    verts = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1.0]])
    faces = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    mesh = shape_from_mesh(verts, faces, num_samples=400)
    assert mesh.points.shape == (400, 3) and (mesh.points.min(0) >= -1e-6).all()
    outward = ((mesh.points - verts.mean(0)) * mesh.normals).sum(1)
    assert (outward > 0).all()


def test_weights_round_trip(tmp_path, tiny_model):
    save_weights(tiny_model, tmp_path / "w.safetensors", notes={"steps": 3})
    model, notes = load_weights(tmp_path / "w.safetensors")
    assert notes == {"steps": 3} and model.cfg == TINY and model.critic is None
    with_critic = RigModel(dataclasses.replace(TINY, critic=True))
    save_weights(with_critic, tmp_path / "c.safetensors")
    model, _ = load_weights(tmp_path / "c.safetensors")
    torch.testing.assert_close(model.critic.head.weight, with_critic.critic.head.weight.half().float())
    shards = save_sharded(tiny_model, tmp_path / "m", max_bytes=20_000)
    assert len(shards) > 1
    model2, _ = load_weights(shards)
    for (k, a), (_, b) in zip(tiny_model.state_dict().items(), model2.state_dict().items(), strict=True):
        torch.testing.assert_close(a, b, msg=k)


def test_int8_weights_round_trip(tmp_path, tiny_model):
    """int8 storage: matrices within half a quantization step per row, the rest fp16, and
    the file about half the fp16 one's size."""
    from splatrig.model.weights_io import SCALE_SUFFIX, main, quantize_rows

    w = torch.randn(7, 33) * torch.logspace(-2, 1, 7)[:, None]  # rows of very different scales
    q, scale = quantize_rows(w)
    assert q.dtype == torch.int8 and scale.shape == (7,) and q.abs().max() <= 127
    err = (q.float() * scale.float()[:, None] - w).abs().amax(1)
    assert (err <= 0.5 * scale.float() * (1 + 1e-3)).all() and (err < 1e-2 * w.abs().amax(1)).all()
    q0, s0 = quantize_rows(torch.zeros(2, 5))  # an all-zero row stays exactly zero
    assert (q0 == 0).all() and (s0 > 0).all()
    save_weights(tiny_model, tmp_path / "h.safetensors")
    main([str(tmp_path / "h.safetensors"), "-o", str(tmp_path / "q.safetensors"), "--int8"])
    from safetensors import safe_open

    with safe_open(str(tmp_path / "q.safetensors"), framework="pt") as f:
        stored = {k: f.get_tensor(k) for k in f.keys()}  # noqa: SIM118
    model, _ = load_weights(tmp_path / "q.safetensors")
    for k, v in tiny_model.state_dict().items():
        if v.dim() == 2:
            assert stored[k].dtype == torch.int8 and k + SCALE_SUFFIX in stored
            step = float(v.abs().max()) / 127
            torch.testing.assert_close(model.state_dict()[k], v, atol=0.6 * step, rtol=0)
        else:
            assert stored[k].dtype == torch.float16
    ratio = (tmp_path / "q.safetensors").stat().st_size / (tmp_path / "h.safetensors").stat().st_size
    assert ratio < 0.65


def test_shipped_weights_load_and_rig():
    files = (DEFAULT_WEIGHTS, DEFAULT_SEARCH_WEIGHTS)
    if not all(f.exists() for f in files):
        pytest.skip(f"no shipped weights at {DEFAULT_WEIGHTS.parent}")
    assert sum(f.stat().st_size for f in files) <= 40 << 20  # all shipped weights together
    releases = []
    for f in files:
        model, notes = load_weights(f)
        assert sum(p.numel() for p in model.parameters()) > 1e6 and "step" in notes
        releases.append(notes["release"])
    assert releases[0] != releases[1]
    rigger = Rigger()
    assert rigger.search_model is not rigger.model


def test_search_network_finds_the_frame_the_rig_network_the_bones(capsules):
    torch.manual_seed(1)
    rig_net, search_net = RigModel(TINY).eval(), RigModel(TINY).eval()
    both = Rigger(model=rig_net, search_model=search_net)
    assert Rigger(model=rig_net).search_model is rig_net  # one network given: it does both
    pts = capsules["points"][0]
    centre, scale, m, rough = both.frame(pts)
    for a, b in zip((centre, scale, m), Rigger(model=search_net).frame(pts)[:3], strict=True):
        torch.testing.assert_close(a, b)
    # The rough heads (hand cubes, normal anchors) are the rig network's, in the picked frame,
    # from its fine stage on the search's point sample.
    x = (((both._coarse(pts, 0)[5] - centre) / scale) @ m.T)[None]
    torch.testing.assert_close(rough, BoneOutputs.from_raw(rig_net.fine(x, None)[2]).posed_heads[0])
    assert not torch.allclose(rough, Rigger(model=search_net).frame(pts)[3])
    hands = pts[:2].clone()
    got, want = both.bones(pts, None, hands)[2], Rigger(model=rig_net).bones(pts, None, hands)[2]
    torch.testing.assert_close(got.posed_heads, want.posed_heads)


def test_rig_command_batches_past_failures(tmp_path, tiny_model, capsules):
    from splatrig.cli import main
    from splatrig.gaussians import Gaussians, save_ply
    from splatrig.rigfile import load_rig

    weights = tmp_path / "w.safetensors"
    save_weights(tiny_model, weights)
    inputs = tmp_path / "in"
    inputs.mkdir()
    save_ply(Gaussians.from_arrays(capsules["points"][0].numpy()), inputs / "good.ply")
    save_ply(Gaussians.from_arrays(capsules["points"][0].numpy()[:5]), inputs / "tiny.ply")
    (inputs / "broken.obj").write_text("not a mesh")
    out = tmp_path / "rigs"
    code = main(
        # An untrained network: whether it passes the humanoid check is luck, not the point here.
        [
            "rig",
            str(inputs),
            "-o",
            str(out),
            "--weights",
            str(weights),
            "--rest-out",
            str(tmp_path / "rest"),
            "--no-humanoid-check",
        ]  # fmt: skip
    )
    assert code == 1  # two of three failed, the batch went on
    rig = load_rig(out / "good.rig.safetensors")
    assert rig.num_points == len(capsules["points"][0])
    assert (tmp_path / "rest" / "good_rest.ply").exists()
    assert not (out / "tiny.rig.safetensors").exists() and not (out / "broken.rig.safetensors").exists()


#: ``train`` arguments for a few steps on capsule characters (no factory asset needed).
CAPSULE_TRAINING = ["--asset", "none", "--generator", "capsule_character:CapsuleGenerator",
                    "--batch", "2", "--pool", "512", "--splat-share", "0",
                    "--val-every", "1", "--val-batches", "1"]  # fmt: skip


def _train_tiny_on_capsules(out, minutes: float) -> list[str]:
    """Train the TINY network on capsules for ``minutes`` into ``out``; its fp16 shards."""
    from splatrig.model import train

    train.main([*CAPSULE_TRAINING, "--out", str(out), "--config", TINY.to_json(),
                "--budget-min", str(minutes), "--export", str(out / "w")])  # fmt: skip
    return sorted(str(p) for p in out.glob("w.*.safetensors"))


def test_training_resumes_into_a_critic_run(tmp_path):
    """Train a tiny network on capsules for a moment, then add and train the critic alone
    from its exported shards: the critic's own metric is logged, everything else is frozen
    (the same validation scores as a second critic run) and the export carries the critic."""
    from splatrig.model import train

    shards = _train_tiny_on_capsules(tmp_path / "a", 0.005)
    rows = []
    for run in ("b", "c"):
        train.main([*CAPSULE_TRAINING, "--out", str(tmp_path / run), "--init", *shards, "--part", "critic",
                    "--budget-min", "0.005", "--export", str(tmp_path / run / "w")])  # fmt: skip
        rows.append((tmp_path / run / "curve.csv").read_text().splitlines())
    header = rows[0][0].split(",")
    assert "critic_acc" in header
    frozen = [header.index(k) for k in ("joint_pct", "weight_err", "pose_to_rest_pct")]
    first = [[r.split(",")[i] for i in frozen] for r in (rows[0][1], rows[1][1])]
    assert first[0] == first[1]
    model, _ = load_weights(sorted((tmp_path / "b").glob("w.*.safetensors")))
    assert model.critic is not None and model.cfg.critic


def test_zero_budget_run_scores_its_init_weights(tmp_path):
    """``--budget-min 0`` trains nothing and writes one validation row of the --init weights
    (the baseline of a fine-tune's curve); its checkpoint holds those weights unchanged."""
    from splatrig.model import train

    shards = _train_tiny_on_capsules(tmp_path / "a", 0.003)
    train.main([*CAPSULE_TRAINING, "--out", str(tmp_path / "b"), "--init", *shards, "--budget-min", "0"])
    header, *rows = (tmp_path / "b" / "curve.csv").read_text().splitlines()
    row = dict(zip(header.split(","), rows[0].split(","), strict=True))
    assert len(rows) == 1 and row["step"] == "0" and row["samples"] == "0"
    assert all(math.isfinite(float(row[k])) for k in ("joint_pct", "weight_err", "pose_to_rest_pct"))
    init = load_weights(shards)[0].state_dict()
    kept = torch.load(tmp_path / "b" / "ckpt.pt", weights_only=False)["model"]
    assert init.keys() == kept.keys() and all(torch.equal(init[k], kept[k]) for k in init)


def test_the_curve_scores_the_weights_on_area_uniform_points_too(tmp_path):
    """Whatever ``--weight-queries``, the curve's ``query_weight_err`` scores the weights on
    area-uniform validation points, other points than the fine sample's ``weight_err``."""
    from splatrig.model import train

    shards = _train_tiny_on_capsules(tmp_path / "a", 0.003)
    out = tmp_path / "b"
    train.main([*CAPSULE_TRAINING, "--out", str(out), "--init", *shards, "--part", "weights",
                "--weight-queries", "uniform", "--budget-min", "0.003"])  # fmt: skip
    for run in ("a", "b"):
        header, *rows = (tmp_path / run / "curve.csv").read_text().splitlines()
        row = dict(zip(header.split(","), rows[-1].split(","), strict=True))
        assert int(row["step"]) > 0
        assert math.isfinite(float(row["query_weight_err"])) and row["query_weight_err"] != row["weight_err"]


def test_training_runs_under_torchrun_with_two_ranks(tmp_path):
    """The DDP path end to end: two CPU ranks (gloo) train the TINY network on capsules
    under ``torchrun``; they agree on when to stop, end with the same parameters (checked
    by the trainer itself) and count both ranks' samples."""
    env = {
        **os.environ,
        # The capsule generator lives beside this file; no empty entry (it would add the cwd).
        "PYTHONPATH": os.pathsep.join(
            filter(None, [str(Path(__file__).parent), os.environ.get("PYTHONPATH")])
        ),
    }
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node", "2",
           "-m", "splatrig.model.train", *CAPSULE_TRAINING, "--val-every", "3", "--out", str(out),
           "--config", TINY.to_json(), "--budget-min", "0.01"]  # fmt: skip
    done = subprocess.run(cmd, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-3000:]
    header, *rows = (out / "curve.csv").read_text().splitlines()
    last = dict(zip(header.split(","), rows[-1].split(","), strict=True))
    assert int(last["step"]) > 0 and int(last["samples"]) == int(last["step"]) * 2 * 2
    assert torch.load(out / "ckpt.pt", weights_only=True)["state"]["step"] == int(last["step"])


REPLICAS = """
import sys, torch, torch.distributed as dist, torch.multiprocessing as mp
from splatrig.model.train import check_replicas

def worker(rank, folder, drift):
    dist.init_process_group("gloo", init_method="file://" + folder + "/store", rank=rank, world_size=2)
    torch.manual_seed(0)
    layer = torch.nn.Linear(3, 2)
    if drift and rank == 1:
        with torch.no_grad():
            layer.bias[0] += 1e-6
    try:
        check_replicas(layer)
        verdict = "agree"
    except RuntimeError:
        verdict = "differ"
    with open(f"{folder}/rank{rank}", "w") as f:  # not stdout: the two ranks' prints interleave
        f.write(verdict)
    dist.destroy_process_group()

if __name__ == "__main__":
    mp.spawn(worker, args=(sys.argv[1], sys.argv[2] == "1"), nprocs=2)
"""


@pytest.mark.parametrize("drift", [False, True])
def test_replica_check_tells_drifted_ranks(tmp_path, drift):
    script = tmp_path / "replicas.py"
    script.write_text(REPLICAS)
    cmd = [sys.executable, str(script), str(tmp_path), "1" if drift else "0"]
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr[-3000:]
    verdicts = [(tmp_path / f"rank{r}").read_text() for r in (0, 1)]
    assert verdicts == ["differ" if drift else "agree"] * 2


def test_rig_command_takes_an_up_hint(tmp_path, tiny_model, capsules, capsys):
    from splatrig.cli import main
    from splatrig.conventions import FORWARD, UP, nearest_axis
    from splatrig.gaussians import Gaussians, save_ply
    from splatrig.rigfile import load_rig

    weights = tmp_path / "w.safetensors"
    save_weights(tiny_model, weights)
    src = tmp_path / "good.ply"
    save_ply(Gaussians.from_arrays(capsules["points"][0].numpy()), src)
    base = ["rig", str(src), "--weights", str(weights), "--no-humanoid-check", "-o"]
    assert main([*base, str(tmp_path / "bad.rig.safetensors"), "--up", "sideways"]) == 1
    assert "up direction" in capsys.readouterr().out
    assert not (tmp_path / "bad.rig.safetensors").exists()
    assert main([*base, str(tmp_path / "bad.rig.safetensors"), "--up=-z", "--forward=+z"]) == 1
    assert "lies along the up" in capsys.readouterr().out
    assert not (tmp_path / "bad.rig.safetensors").exists()
    # (--up=-z: argparse would read a bare "-z" as an option.)
    assert main([*base, str(tmp_path / "z.rig.safetensors"), "--up=-z"]) == 0
    printed = capsys.readouterr().out
    hinted = load_rig(tmp_path / "z.rig.safetensors")
    # It prints the frame it found as axes of the input (the untrained network's hips turn
    # it freely, so only the agreement with the rig file is known).
    up, facing = (nearest_axis(hinted.input_direction(d)) for d in (UP, FORWARD))
    assert f"(up {up}, facing {facing})" in printed
    assert hinted.num_points == len(capsules["points"][0])
    assert hinted.up_axis == "-Z"  # the hint is recorded as the input's up axis


def test_rig_command_takes_the_up_of_gltf_files_by_default(tmp_path, tiny_model):
    import trimesh

    from splatrig.cli import main
    from splatrig.rigfile import load_rig

    weights = tmp_path / "w.safetensors"
    save_weights(tiny_model, weights)
    body = trimesh.creation.capsule(height=1.4, radius=0.2)
    for suffix in (".glb", ".obj"):
        body.export(tmp_path / f"body{suffix}")
    base = ["--weights", str(weights), "--no-humanoid-check", "-o"]
    assert main(["rig", str(tmp_path / "body.glb"), *base, str(tmp_path / "glb.rig.safetensors")]) == 0
    assert load_rig(tmp_path / "glb.rig.safetensors").up_axis == "+Y"  # glTF is +Y up by specification
    assert main(["rig", str(tmp_path / "body.obj"), *base, str(tmp_path / "obj.rig.safetensors")]) == 0
    assert load_rig(tmp_path / "obj.rig.safetensors").up_axis == "unknown"  # OBJ has no such rule
    args = ["rig", str(tmp_path / "body.glb"), "--up", "any", *base, str(tmp_path / "any.rig.safetensors")]
    assert main(args) == 0
    assert load_rig(tmp_path / "any.rig.safetensors").up_axis == "unknown"


def test_pose_inconsistency_is_the_angle_between_turned_posed_and_rest_bones():
    torch.manual_seed(3)
    heads, tails = torch.randn(2, NUM_BONES, 3), torch.randn(2, NUM_BONES, 3)
    rot = G.random_rotation(2 * NUM_BONES).reshape(2, NUM_BONES, 3, 3)
    turned = ((rot @ (tails - heads)[..., None])[..., 0]).double()
    # Rest bones anywhere, of any length, along the turned posed directions: consistent.
    rest_heads = torch.randn(2, NUM_BONES, 3)
    length = torch.rand(2, NUM_BONES, 1) + 0.5
    along = rest_heads + length * torch.nn.functional.normalize(turned, dim=-1).float()
    assert pose_inconsistency(BoneOutputs(heads, tails, rest_heads, along, rot)).abs().max() < 1e-3
    back = rest_heads - length * torch.nn.functional.normalize(turned, dim=-1).float()
    np.testing.assert_allclose(
        pose_inconsistency(BoneOutputs(heads, tails, rest_heads, back, rot)), np.pi, atol=1e-2
    )
    # A quarter turn about a direction perpendicular to each bone: pi / 2 exactly.
    side = torch.nn.functional.normalize(torch.cross(turned, torch.randn_like(turned), dim=-1), dim=-1)
    across = rest_heads + length * side.float()
    got = pose_inconsistency(BoneOutputs(heads, tails, rest_heads, across, rot))
    np.testing.assert_allclose(got, np.pi / 2, atol=1e-3)


def test_bone_outputs_mirrored_twice_are_the_same_and_swap_sides():
    torch.manual_seed(1)
    raw = torch.randn(2, NUM_BONES, 18)
    b = BoneOutputs.from_raw(raw)
    m = b.mirrored()
    left, right = BONE_NAMES.index("LeftHand"), BONE_NAMES.index("RightHand")
    s = torch.tensor([-1.0, 1.0, 1.0])
    torch.testing.assert_close(m.posed_heads[:, right], b.posed_heads[:, left] * s)
    # A reflected rotation: det stays +1 and the twice-mirrored bones are the originals.
    torch.testing.assert_close(torch.det(m.rotations), torch.ones(2, NUM_BONES), atol=1e-5, rtol=0)
    back = m.mirrored()
    for f in ("posed_heads", "posed_tails", "rest_heads", "rest_tails", "rotations"):
        torch.testing.assert_close(getattr(back, f), getattr(b, f))
    # The rotation of the image maps the image of a vector to the image of its rotation.
    v = torch.randn(3)
    torch.testing.assert_close(m.rotations[0, right] @ (v * s), (b.rotations[0, left] @ v) * s)
    # The mean runs over the list and each one's batch; a rotation averaged with itself stays.
    avg = BoneOutputs.mean([b, m])
    torch.testing.assert_close(avg.posed_heads[0], (b.posed_heads.sum(0) + m.posed_heads.sum(0)) / 4)
    torch.testing.assert_close(torch.det(avg.rotations), torch.ones(1, NUM_BONES), atol=1e-5, rtol=0)
    first = BoneOutputs(
        *(getattr(b, f)[:1] for f in ("posed_heads", "posed_tails", "rest_heads", "rest_tails", "rotations"))
    )
    torch.testing.assert_close(BoneOutputs.mean([first, first]).rotations, b.rotations[:1], atol=1e-5, rtol=0)


def test_mirror_averaged_bones_are_exactly_mirror_equivariant(tiny_model, capsules):
    """The mirror-averaged bones of a shape's mirror image are the mirror image of its
    bones; a single pass of an untrained network is far from that."""
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0]
    hands = pts[:2].clone()
    s = torch.tensor([-1.0, 1.0, 1.0])
    for samples in (1, 3):
        for mirror, close in ((True, True), (False, False)):
            b = rigger.bones(pts, None, hands, seed=3, mirror=mirror, samples=samples)[2]
            bm = rigger.bones(pts * s, None, hands * s, seed=3, mirror=mirror, samples=samples)[2]
            gap = (bm.mirrored().posed_heads - b.posed_heads).abs().max()
            assert (gap < 1e-4) == close, (samples, mirror, float(gap))


def test_fine_samples_draw_other_points_the_first_as_a_single_draw(tiny_model, capsules):
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0]
    hands = pts[:2].clone()
    one = rigger.fine(pts, None, hands, seed=5)[2]
    three = rigger.fine(pts, None, hands, seed=5, samples=3)[2]
    assert one.shape[0] == 1 and three.shape[0] == 3
    torch.testing.assert_close(three[:1], one, atol=1e-5, rtol=0)
    assert (three[1] - three[0]).abs().max() > 1e-4 and (three[2] - three[1]).abs().max() > 1e-4


def test_weight_context_pools_the_samples_and_duplicates_change_nothing(tiny_model, capsules):
    """The weight decoder's context holds every sample's latents and tokens; K copies of one
    sample's context give exactly that sample's weights, and K different samples other ones."""
    rigger = Rigger(model=tiny_model)
    pts = capsules["points"][0]
    hands = pts[:2].clone()
    m = tiny_model.cfg.fine.latents
    lat, tokens, bones = rigger.bones(pts, None, hands, seed=2, samples=3)
    assert lat.shape[:2] == (1, 3 * m) and tokens.shape[:2] == (1, 3 * NUM_BONES)
    first_lat, first_tok = lat[:, :m], tokens[:, :NUM_BONES]
    single = densify(*rigger.weights(first_lat, first_tok, bones, pts, None))
    copies = densify(*rigger.weights(first_lat.repeat(1, 3, 1), first_tok.repeat(1, 3, 1), bones, pts, None))
    pooled = densify(*rigger.weights(lat, tokens, bones, pts, None))
    torch.testing.assert_close(copies, single, atol=1e-5, rtol=0)
    assert (pooled - single).abs().max() > 1e-4


def test_held_out_scores_leave_a_splat_sets_floaters_out():
    """A floater's label is a random surface splat's weights, no truth: ``evaluate.score``
    scores weights and rest positions on the character's splats alone, and all of them
    where the sample marks no floaters."""
    from types import SimpleNamespace

    from splatrig.model.evaluate import score

    rng = np.random.default_rng(0)
    n = 10
    truth = torch.as_tensor(rng.dirichlet(np.ones(NUM_BONES), n))
    floater = torch.zeros(n, dtype=torch.bool)
    floater[[3, 7]] = True
    predicted = truth.clone()
    predicted[floater] = torch.roll(truth[floater], 5, dims=-1)  # wrong only where no truth is
    rest = torch.as_tensor(rng.normal(size=(n, 3)))
    rest_pred = rest + 0.5 * floater[:, None]
    heads = torch.as_tensor(rng.normal(size=(NUM_BONES, 3)))
    sample = {
        "input_scale": torch.ones(1, dtype=torch.float64),
        "height": torch.full((1,), 2.0, dtype=torch.float64),
        "heads": heads[None],
        "tails": heads[None] + 0.1,
        "weights": truth[None],
        "rest_points": rest[None],
        "canonical_from_input": torch.eye(4, dtype=torch.float64)[None],
        "floater": floater[None],
    }
    rig = SimpleNamespace(
        heads=heads.numpy(),
        tails=heads.numpy() + 0.1,
        canonical_from_input=np.eye(4),
        dense_weights=predicted.numpy,
    )
    pred = SimpleNamespace(rig=rig, rest_queries=rest_pred.numpy())
    got = score(pred, sample)
    assert got["weight_err"] < 1e-12 and got["pose_to_rest_pct"] < 1e-12 and got["joint_pct"] < 1e-12
    del sample["floater"]  # a mesh's samples: every point counts
    got = score(pred, sample)
    expected = 0.5 * (predicted - truth).abs().sum(-1).mean().item()
    assert got["weight_err"] == pytest.approx(expected) and got["weight_err"] > 0.01
    assert got["pose_to_rest_pct"] == pytest.approx(100 * 0.5 * 3**0.5 * 2 / n / 2.0)
