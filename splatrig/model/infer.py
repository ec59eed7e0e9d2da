"""Inference: rig any humanoid point set, splat set or mesh in any orientation, scale and offset.

Pipeline (:meth:`Rigger.rig_points`): normalise (centroid, RMS radius) -> coarse stage in
the PCA frame (rotation to the working frame, rough joints) -> orient splat normals
away from the rough skeleton -> hand-focused resample (half the points in cubes around
the hands) -> fine stage (bones, pose-to-rest) -> one refinement of the frame by the
predicted hips rotation and a second fine pass -> blend weights of every query point in
chunks -> conflict post-processing, top 4 -> :class:`~splatrig.rigfile.Rig` in the
input's frame and units, with a rigid ``canonical_from_input`` (feet on y = 0, hips
above the origin).
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
import torch
from torch.nn.attention import SDPBackend, sdpa_kernel

from ..conventions import FRONT_TIE_DEG, axis_name, forward_hint, front_prior, up_hint
from ..errors import SplatrigError
from ..gaussians import Gaussians
from ..rigfile import Rig
from ..skeleton import NUM_LEVELS, PARENTS
from .geometry import (
    AXIS_TURNS,
    centre_and_scale,
    hand_focus_indices,
    medoid_rotation,
    nearest_turn,
    orient_normals,
    pca_frame,
    rotation_angle,
    rotation_from_6d,
    segment_features,
    upright_frames,
)
from .humanoid import require_humanoid
from .network import MIRROR_X, ROT6D, BoneOutputs, RigModel, mirror_bone_points
from .postprocess import postprocess, rigid_pieces
from .targets import HANDS
from .weights_io import DEFAULT_SEARCH_WEIGHTS, DEFAULT_WEIGHTS, load_weights

if TYPE_CHECKING:
    from ..mesh import Mesh

MAX_SHAPE_POINTS = 32768
FLOOR_QUANTILE = 0.002


QUERY_CHUNK = 32768
#: Point samples of the shape that the final fine pass averages its bones over (one batch;
#: :meth:`Rigger.bones`). Each sample draws other points, so the mean removes part of the
#: sampling noise: with the true frame, `gpu-12`'s joint error on 32 held-out meshes went
#: 1.630 / 1.116 % (mean / median) with 1 sample -> 1.603 / 1.069 with 4 (8: 1.598 / 1.076),
#: for 5.34 -> 6.01 s per 100k splats on the 2-core CPU and 0.236 -> 0.237 s on an H100
#: (model card, session 18).
FINE_SAMPLES = 4

#: Point samples the coarse stage reads (one batch; :meth:`Rigger._coarse`). Its frame is
#: the medoid of theirs: from one sample it faces the wrong way now and then (3 of 10
#: samples of godette's VRM file with +Y up, model card, session 36), and that frame, always
#: among the search's finalists and favoured by its coarse and turn terms, then wins.
COARSE_SAMPLES = 5

#: Whether the frame search with no hint also scores each finalist turned by its own hips'
#: predicted pose-to-rest rotation (the frame's residual error, which
#: :meth:`Rigger.rig_points` corrects once in the picked frame): the 24 axis turns lie 90
#: degrees apart, so a character in a random pose may lie well off every one of them. With
#: `gpu-26` it took 96 held-out splat sets from 2.300 to 2.162 % joint error (3 turned to
#: 2) and 32 meshes from 1.177 to 1.160 %; the real characters' bone error went 24.63 ->
#: 24.24 % (posed meshes), the rest within 0.15. With an up hint (12 yaws, 30 degrees
#: apart) it gained on 48 held-out splat sets (1.368 -> 1.313 %) but turned two of the 32
#: real cases with +Y away from a right facing (the lumberjack's walk 6 -> 106 degrees), so
#: it is left out there (model card, session 37).
REFINE_FINALISTS = True
#: Whether, with no hint, the frame search's first pass also scores each of its 25
#: candidates turned by its own hips' predicted rotation (on the same points), so that the
#: finalists are the best fits of 50 frames. With `gpu-26` it took 96 held-out splat sets
#: with no hint from 2.162 to 1.800 % joint error (2 turned to 1: set 77 40.1 -> 5.9 %) and
#: 32 meshes from 1.160 to 1.166 %; the real characters' no-hint bone errors moved by at
#: most 0.05 (no case turned either way), for about 0.5 s more on the 2-core CPU at 100k
#: splats (4.93 -> 5.44 s; model card, session 38).
REFINE_CANDIDATES = True

#: Attention kernels on a GPU. cuDNN's, which PyTorch prefers on recent cards, builds a
#: plan for every new shape of queries and keys, and one rig meets dozens (the bone
#: decoder's levels, the search's batches): the first rig of a process took 7.6-13.6 s
#: against 2.6-2.8 s with these, on H200s, and later rigs as long as before (model card,
#: session 38).
GPU_ATTENTION = [SDPBackend.FLASH_ATTENTION, SDPBackend.EFFICIENT_ATTENTION, SDPBackend.MATH]

#: The frame search's mirror check: how many of the best-fitting candidates it runs on,
#: and the weight of its disagreement (normalised units, like the fit) in their score.
#: This weight, ``CONSISTENCY_WEIGHT`` and ``COARSE_WEIGHT`` calibrate the score to the
#: shipped network, so they are chosen again with each release, with or without an up hint,
#: on the factory's tuning seeds and the real cases (``benchmarks/frame_search.py``; model
#: card, `gpu-7`: with `gpu-6`'s weights, 0.1 (0.2 with the up) and 0.2, `gpu-7` turned three
#: held-out T/A-pose meshes backwards).
MIRROR_TOP = 6
MIRROR_WEIGHT = 0.4
#: With more candidates than ``PRESELECT_ABOVE`` (the 25 of a search with no hint), a first
#: pass on ``SEARCH_POINTS`` of the fine stage's points, summarised by ``SEARCH_LATENTS``
#: latent points (at most the network's own number, 256), finds the ``MIRROR_TOP`` best fits,
#: and only those run again on all the points and latents, which score them. With fewer
#: candidates (13 with an up hint) that would cost more than it saves: a 1,024-point pass
#: took about 55 % of a 4,096-point one on the 2-core CPU. With no hint it put the same cases
#: right (within 10 % of height) as one pass on all points, 20 of 32 real ones and 56 of 60
#: held-out factory ones, and one more factory splat set, in 18-28 % less time; a search on
#: 1,024 points alone put 2 fewer real cases right, with no hint and with +Y (model card,
#: session 25). Its 128 latents (not 256) then kept the pick of all 60 factory cases and 31
#: of the 32 real ones, and put the 32nd right, in 17-22 % less search time (session 26).
PRESELECT_ABOVE = 16
SEARCH_POINTS = 1024
SEARCH_LATENTS = 128
#: Halvings (of the log cell size) by which :func:`even_subset` sizes its grid: 16 leave it
#: within 0.02 % of the right size.
EVEN_BISECTIONS = 16
#: A candidate frame the critic calls wrong (logit < 0) and scores this far below its
#: favourite is ruled out.
CRITIC_MARGIN = 1.0
#: Weight of the pose inconsistency (mean angle, radians; :func:`pose_inconsistency`) in the
#: score of those candidates. With `gpu-7` it picks the right frame (within 45°) for 28 of
#: 36 factory tuning shapes with no hint and 28 with the up (0.2: 24 and 26), for 18 of the
#: 32 real cases with no hint and 25 with +Y (0.2: 16 and 22). For `gpu-12` (model card,
#: session 17), scored with two point-sampling seeds: 0.2 with ``COARSE_WEIGHT`` 0.01 puts
#: 159 and 158 of 184 decisions right (0.1 with 0.02: 156 and 157), the real cases with +Y
#: 25 and 25 (23 and 22); with `gpu-13` it is no worse with either seed (155 and 156; 155, 154).
CONSISTENCY_WEIGHT = 0.2
#: Weight of the angle to the coarse stage's own frame (radians / pi, so 0-1) in the score of
#: those candidates (not with a forward hint, which overrules it). The coarse stage is
#: trained on every orientation, so it has a view of front and back of its own, where the
#: fine stage's skeleton fits a character turned back to front almost as well as the right
#: way round; the two are wrong on different cases (the real characters with +Y: 27 of 32
#: within 90° by each, not the same 27). With `gpu-8` (model card, session 14), 0.02 put
#: all 96 reachable factory tuning decisions right (0: 93), 42 of 49 real ones (40),
#: and 115 of 116 on fresh factory seeds (113); 0.01-0.03 all scored within two of that.
#: 0.01 since `gpu-12` (with ``CONSISTENCY_WEIGHT`` 0.2, above).
COARSE_WEIGHT = 0.01
#: Weight of the coarse stage's turn classifier (negative log-likelihood of a candidate's
#: nearest axis turn of the PCA frame; :class:`~.network.CoarseNet`) in the score of those
#: candidates, where the search network has one. With `gpu-25` (model card, session 33) and
#: the weights above, 0.01 puts 164 of `benchmarks/frame_search.py`'s 184 decisions right
#: (0: 159; 0.02: 163), all 120 factory ones among them.
TURN_WEIGHT = 0.01
#: With an up hint, the coarse frame competes only if its up lies this close to the hint.
UP_TOLERANCE = np.radians(30.0)
#: With a forward hint, the coarse frame competes only if it faces this close to the hint
#: (the other candidates face it exactly; the hips refinement corrects a turned pose). On
#: the real characters, told their facing axis, this put all 32 cases the right way round
#: (mean bone error 12.9 %), where keeping the yaws within 60° of it put 27 (14.7 %).
FORWARD_TOLERANCE = np.radians(20.0)


def mirror_disagreement(heads: torch.Tensor, heads_of_mirror: torch.Tensor) -> torch.Tensor:
    """(K, 52, 3) bone heads predicted for K inputs and (K, 52, 3) for the same inputs
    mirrored left-right in the working frame -> (K,) mean distance between the second and
    the mirror image of the first (x -> -x, each bone swapped for its other-side twin)."""
    return (mirror_bone_points(heads) - heads_of_mirror).norm(dim=-1).mean(-1)


def admissible(frames: torch.Tensor, up: torch.Tensor | None, forward: torch.Tensor | None) -> torch.Tensor:
    """(K,) bool: which of (K, 3, 3) candidate frames (rows: W's x, y, z in the input frame)
    keep to the hints, each unit (3,) or None: up (W's +y) within :data:`UP_TOLERANCE` of
    ``up``, facing (W's +z) within :data:`FORWARD_TOLERANCE` of ``forward``."""
    keep = torch.ones(frames.shape[0], dtype=torch.bool, device=frames.device)
    for row, hint, tolerance in ((1, up, UP_TOLERANCE), (2, forward, FORWARD_TOLERANCE)):
        if hint is not None:  # (the slack keeps yaws exactly at the tolerance in)
            keep &= frames[:, row] @ hint.to(frames) >= np.cos(tolerance) - 1e-5
    return keep


def pose_inconsistency(bones: BoneOutputs) -> torch.Tensor:
    """(K,) mean angle (radians) between each bone's posed direction turned by its predicted
    pose-to-rest rotation and its predicted rest direction.

    The fine stage predicts the three separately. Shown a character in the right frame they
    agree (a few degrees); in a wrong one, where the input is unlike anything it was trained
    on, they drift apart, even where the posed bones still fit the points.
    """
    posed = torch.nn.functional.normalize(bones.posed_tails - bones.posed_heads, dim=-1)
    rest = torch.nn.functional.normalize(bones.rest_tails - bones.rest_heads, dim=-1)
    turned = (bones.rotations @ posed[..., None])[..., 0]
    return torch.acos((turned * rest).sum(-1).clamp(-1.0, 1.0)).mean(-1)


@dataclass
class ShapeInput:
    """What the networks see (``points``, surface samples) and what gets weights (``queries``).

    ``normals`` / ``query_normals`` may be None (unknown) or sign-ambiguous
    (``oriented=False``, e.g. a splat's shortest axis), in which case they are
    oriented outwards from the coarse skeleton.
    """

    points: np.ndarray  # (S, 3)
    normals: np.ndarray | None  # (S, 3)
    queries: np.ndarray  # (Q, 3)
    query_normals: np.ndarray | None  # (Q, 3)
    oriented: bool = True
    #: Whether ``points`` are area-uniform surface samples (a mesh's). Splat centres are
    #: not: their density follows the capture, so an even subset of them (:func:`even_subset`)
    #: sets the normalisation and the rough skeleton (:meth:`Rigger.frame`).
    uniform: bool = True


@dataclass
class Prediction:
    """Everything :meth:`Rigger.rig_points` found, in the input's frame."""

    rig: Rig
    rest_queries: np.ndarray  # (Q, 3) the query points moved to the rest pose (LBS)


@dataclass
class FrameCandidates:
    """The frame search's candidates for one shape (:meth:`Rigger.candidates`) and what
    scores them; :meth:`score` with the shipped weights is what :meth:`Rigger.frame` picks by.

    ``centre`` (3,), ``scale`` (): the input's normalisation (input units); ``frames``
    (K, 3, 3): normalised input -> candidate working frame (with no hint the searched
    frames, then each of them turned by its hips' predicted rotation in the first pass,
    ``REFINE_CANDIDATES``, then the refined finalists, below); ``coarse`` (K,) bool:
    the coarse stage's own frame; ``heads`` (K, 52, 3): the fine stage's posed bone heads in
    each frame (normalised units; the ``top`` ones from the pass on all points); ``fit``
    (K,): mean distance from a point to its nearest predicted bone segment (inf where the
    critic vetoes), from the first pass (``PRESELECT_ABOVE``); ``top`` (T,): the
    ``MIRROR_TOP`` best fits, the last of them replaced by the coarse frame where that is a
    candidate and not among them, then, with no hint (``REFINE_FINALISTS``), each of those
    finalists turned by its hips' predicted pose-to-rest rotation, appended to ``frames``;
    ``top_fit`` (T,): their fit on all the points and latents (``fit[top]`` where there was
    one pass; inf where the critic vetoes, for a refined frame its finalist's veto; ``fit``
    of a refined frame is this); ``disagree``,
    ``inconsistent``, ``to_coarse`` (T,): their mirror disagreement, pose inconsistency
    (radians) and angle to the coarse stage's frame (radians / pi), which need not be a
    candidate (an up hint can rule it out); zero with a forward hint; ``turn`` (T,): the
    coarse stage's turn classifier's negative log-likelihood of each (zero without one).
    """

    centre: torch.Tensor
    scale: torch.Tensor
    frames: torch.Tensor
    coarse: torch.Tensor
    heads: torch.Tensor
    fit: torch.Tensor
    top: torch.Tensor
    top_fit: torch.Tensor
    disagree: torch.Tensor
    inconsistent: torch.Tensor
    to_coarse: torch.Tensor
    turn: torch.Tensor

    def score(
        self,
        mirror_weight: float = MIRROR_WEIGHT,
        consistency_weight: float = CONSISTENCY_WEIGHT,
        coarse_weight: float = COARSE_WEIGHT,
        turn_weight: float = TURN_WEIGHT,
    ) -> torch.Tensor:
        """(T,) the score of the ``top`` candidates (lower is better)."""
        return (
            self.top_fit
            + mirror_weight * self.disagree
            + consistency_weight * self.inconsistent
            + coarse_weight * self.to_coarse
            + turn_weight * self.turn
        )

    def heads_in_input(self) -> torch.Tensor:
        """(K, 52, 3) each candidate's posed bone heads in the input's frame and units."""
        return (self.heads @ self.frames) * self.scale + self.centre

    def best(self) -> int:
        """Index (into K) of the candidate that the shipped weights pick."""
        return int(self.top[self.score().argmin()])


def _backwards(frame: torch.Tensor, front: torch.Tensor) -> bool:
    """Whether the frame (3, 3) faces (its +z row) :data:`FRONT_TIE_DEG` or more from ``front`` (3,)."""
    return float(frame[2] @ front.to(frame)) <= math.cos(math.radians(FRONT_TIE_DEG))


def _require_up(up: object | None, forward: object | None) -> None:
    """The frame search's hints: a forward hint completes an up hint, it cannot stand alone."""
    if forward is not None and up is None:
        raise ValueError("a forward hint needs an up hint (conventions.forward_hint)")


def to_frame(x: torch.Tensor, centre: torch.Tensor, scale: torch.Tensor, rot: torch.Tensor) -> torch.Tensor:
    """(N, 3) input points -> the frame ``rot`` (3, 3) of :meth:`Rigger.frame`'s normalised
    input (centred on ``centre`` (3,), divided by ``scale``)."""
    return ((x - centre) / scale) @ rot.transpose(0, 1)


def even_subset(points: torch.Tensor, count: int, seed: int = 0) -> torch.Tensor:
    """Indices of about ``count`` of (S, 3) ``points`` spread evenly over the space they fill:
    one point (a seeded random one) per occupied cell of a cubic grid, whose cell size a
    bisection sets so that about ``count`` cells are occupied (at most ``count``, and all the
    points when there are no more than ``count``).

    Splat centres crowd where a capture saw detail and thin out elsewhere, which pulls
    their centroid and RMS radius (the networks' normalisation) towards the crowded parts;
    an even subset is normalised as a mesh's area-uniform samples are, and the rough skeleton
    read from it put the hand cubes right on characters where all the centres had misled it
    (model card, session 32).
    """
    n = points.shape[0]
    if n <= count:
        return torch.arange(n, device=points.device)
    order = torch.randperm(n, generator=torch.Generator().manual_seed(seed)).to(points.device)
    p = points[order].double()
    lo = p.amin(0)
    extent = float((p.amax(0) - lo).max())
    if not extent > 0:  # all in one place: any of them are as even as any others
        return order[:count].sort().values

    def cells(side: float) -> torch.Tensor:
        """Index into ``order`` of the first point in each occupied cell of this side."""
        g = torch.floor((p - lo) / side).long()
        dims = g.amax(0) + 1
        key = (g[:, 0] * dims[1] + g[:, 1]) * dims[2] + g[:, 2]
        _, cell = torch.unique(key, return_inverse=True)
        first = torch.full((int(cell.max()) + 1,), n, dtype=torch.long, device=p.device)
        return first.scatter_reduce_(0, cell, torch.arange(n, device=p.device), "amin")

    # Bisect the cell side (log scale) between one cell per point and one cell for all.
    small, large = extent * 1e-5, extent
    for _ in range(EVEN_BISECTIONS):
        mid = math.sqrt(small * large)
        if len(cells(mid)) > count:
            small = mid
        else:
            large = mid
    return order[cells(large).sort().values]


def _tensor(a: np.ndarray | None, device: torch.device) -> torch.Tensor | None:
    return None if a is None else torch.as_tensor(np.ascontiguousarray(a, dtype=np.float32), device=device)


class Rigger:
    """The loaded networks on one device; call :meth:`rig_points` per shape.

    Two networks: ``model`` for the rig (hips refinement, final fine pass, blend weights)
    and ``search_model`` for the coarse stage and the frame search (:meth:`frame`). By
    default both are shipped: the search network is an earlier release that picks frames
    better, the rig network a later one that is more precise in the frame it is given
    (model card, session 18). Given ``weights`` (or ``model``) alone, that one network does
    both.
    """

    def __init__(
        self,
        weights: str | os.PathLike | list | None = None,
        device: str | torch.device = "cpu",
        model: RigModel | None = None,
        search_weights: str | os.PathLike | list | None = None,
        search_model: RigModel | None = None,
    ) -> None:
        self.device = torch.device(device)

        def load(m: RigModel | None, w: str | os.PathLike | list) -> RigModel:
            return m.to(self.device).eval() if m is not None else load_weights(w, self.device)[0]

        self.model = load(model, weights or DEFAULT_WEIGHTS)
        given_alone = (
            (weights is not None or model is not None) and search_weights is None and search_model is None
        )
        self.search_model = (
            self.model if given_alone else load(search_model, search_weights or DEFAULT_SEARCH_WEIGHTS)
        )

    @contextlib.contextmanager
    def amp(self) -> Iterator[None]:
        """The networks' precision and attention kernels: on a GPU, bf16 autocast and the
        attention kernels that need no per-shape planning (:data:`GPU_ATTENTION`)."""
        if self.device.type != "cuda":
            yield
            return
        with torch.autocast("cuda", dtype=torch.bfloat16), sdpa_kernel(GPU_ATTENTION):
            yield

    @torch.no_grad()
    def frame(
        self,
        points: torch.Tensor,
        seed: int = 0,
        search: bool = True,
        up: torch.Tensor | None = None,
        forward: torch.Tensor | None = None,
        even: torch.Tensor | None = None,
        front: torch.Tensor | None = None,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Coarse stage on (S, 3) shape points, checked by the fine stage.

        The coarse frame competes with the 24 axis-aligned turns of the PCA frame
        (``search``): the fine stage predicts a skeleton in each, and the frame whose
        skeleton lies closest to the points (mean distance from a point to its nearest bone
        segment) wins, among those that the frame critic (where the weights have one)
        does not veto (see ``CRITIC_MARGIN``), with the disagreement of a left-right mirror
        check and the pose inconsistency (:func:`pose_inconsistency`) added to the fit of
        the ``MIRROR_TOP`` best, their angle to the coarse frame (``COARSE_WEIGHT``) and the
        coarse stage's turn classifier (``TURN_WEIGHT``); the coarse frame is always among
        those scored in full, whatever its fit. With no hint every candidate also competes
        turned by its hips' predicted pose-to-rest rotation (``REFINE_CANDIDATES``), and the
        best fits again with themselves so refined (``REFINE_FINALISTS``).
        Among many candidates a first pass on fewer points and latents finds those best fits,
        which are then scored on all of them (``PRESELECT_ABOVE``).
        Every candidate comes from the shape itself, so the result turns with the input
        (equivariance). An ``up`` hint (3,) (the input frame's unit up direction, when the
        user knows it) replaces the axis turns by 12 yaws about it
        (:func:`~.geometry.upright_frames`), so that only the facing is searched. A
        ``forward`` hint (3,) (the unit direction the character faces; only with ``up``)
        completes the frame, which is then the hinted one; the coarse frame competes where
        it keeps to the hints (:func:`admissible`). Without one, a ``front`` (3,) (the facing
        the input's format declares, with ``up``; :func:`~splatrig.conventions.front_prior`)
        breaks the front/back tie: a picked frame facing :data:`FRONT_TIE_DEG` degrees or
        more away from it is replaced by the frame that ``front`` as a forward hint gives.

        Returns centre (3,), scale (), rotation M (3, 3) normalised-input -> W, and the rough
        bone heads (52, 3) in W, which centre the hand cubes and orient the normals. Where the
        rig network is not the search network, they are the rig network's: its fine stage on
        the search's point sample in the picked frame (uniform, no normals). It is the later
        release and finds the hands better: in the true frame its rough heads took the joint
        error of 32 held-out meshes from 1.41 to 1.22 % (48 other meshes 1.63 -> 1.57 %, 16
        splat sets 1.65 -> 1.63 %), mostly on characters whose hand cube had missed a hand
        (model card, session 30).

        ``even`` (S', 3), for points of uneven density (splat centres): an even subset of
        them (:func:`even_subset`). It sets the centre and scale, and the rig network's
        rough skeleton reads it; the search's candidates still come from ``points``.
        """
        _require_up(up, forward)
        centre, scale, m, rough, pca, sample, turn_nll = self._coarse(points, seed, even)
        if search:
            cands = self._candidates(sample, centre, scale, m, pca, turn_nll, up, forward)
            best = cands.best()
            if forward is None and front is not None and _backwards(cands.frames[best], front):
                cands = self._candidates(sample, centre, scale, m, pca, turn_nll, up, front)
                best = cands.best()
            if not cands.coarse[best]:
                m, rough = cands.frames[best], cands.heads[best]
        if self.model is not self.search_model:
            x = to_frame(sample if even is None else even, centre, scale, m)[None]
            rough = self._skeletons(x, self.model.fine.encoder.latent_index(x), self.model)[1].posed_heads[0]
        return centre, scale, m, rough

    @torch.no_grad()
    def candidates(
        self,
        shape: ShapeInput,
        seed: int = 0,
        up: np.ndarray | None = None,
        forward: np.ndarray | None = None,
    ) -> FrameCandidates:
        """The frame search that :meth:`rig_points` runs on ``shape`` (same ``seed`` and
        hints): every candidate, the fine stage's skeleton in each and the terms that score
        them; for studying and calibrating the search (``benchmarks/frame_search.py``)."""
        _require_up(up, forward)
        pts, _, up_t, fw_t = self._prepare(shape, seed, up, forward)
        centre, scale, m, _, pca, sample, turn_nll = self._coarse(pts, seed, self._even(shape, pts, seed))
        return self._candidates(sample, centre, scale, m, pca, turn_nll, up_t, fw_t)

    def _even(self, shape: ShapeInput, points: torch.Tensor, seed: int) -> torch.Tensor | None:
        """An even subset (:func:`even_subset`) of splat centres, as many as the rig network's
        fine stage reads; None for a mesh, whose samples are area-uniform already."""
        if shape.uniform:
            return None
        return points[even_subset(points, self.model.cfg.fine.num_points, seed)]

    def _prepare(
        self, shape: ShapeInput, seed: int, *hints: np.ndarray | None
    ) -> tuple[torch.Tensor | None, ...]:
        """The shape's points and normals on the device (at most ``MAX_SHAPE_POINTS``, a seeded
        subset), then the ``hints`` (directions or None) as unit tensors."""
        dev = self.device
        pts = _tensor(shape.points, dev)
        nrm = _tensor(shape.normals, dev)
        if pts.shape[0] > MAX_SHAPE_POINTS:
            keep = torch.randperm(pts.shape[0], generator=torch.Generator().manual_seed(seed))[
                :MAX_SHAPE_POINTS
            ]
            pts, nrm = pts[keep.to(dev)], None if nrm is None else nrm[keep.to(dev)]
        units = (None if v is None else torch.nn.functional.normalize(_tensor(v, dev), dim=0) for v in hints)
        return pts, nrm, *units

    def _coarse(
        self, points: torch.Tensor, seed: int, even: torch.Tensor | None = None
    ) -> tuple[torch.Tensor, ...]:
        """Centre (3,), scale (), coarse frame (3, 3), rough heads (52, 3) in it, PCA frame
        (3, 3), the fine stage's (n, 3) point sample (input units) of (S, 3) points, and the
        coarse stage's negative log-likelihood (24,) of each axis turn of the PCA frame (None
        where the search network has no turn classifier); the centre and scale are those of
        ``even`` where given (see :meth:`frame`). The coarse stage reads
        ``COARSE_SAMPLES`` point samples; the frame, heads, PCA frame and turns are those of
        the sample whose frame is the medoid of all of theirs."""
        gen = torch.Generator(device="cpu").manual_seed(seed)
        centre, scale = centre_and_scale((points if even is None else even)[None])
        orders = [
            torch.randperm(points.shape[0], generator=gen).to(points.device) for _ in range(COARSE_SAMPLES)
        ]
        n = self.search_model.cfg.coarse.num_points
        norm = (torch.stack([points[o[:n]] for o in orders]) - centre[:, None]) / scale[:, None, None]
        pca = pca_frame(norm)
        with self.amp():
            heads_p, rot, turns = self.search_model.coarse(norm @ pca)
        frames = rot @ pca.transpose(1, 2)
        k = medoid_rotation(frames)
        rough = heads_p[k] @ rot[k].transpose(0, 1)
        turn_nll = None if turns is None else -turns[k].log_softmax(-1)
        sample = points[orders[0][: self.search_model.cfg.fine.num_points]]
        return centre[0], scale[0], frames[k], rough, pca[k], sample, turn_nll

    def _candidates(
        self,
        sample: torch.Tensor,
        centre: torch.Tensor,
        scale: torch.Tensor,
        coarse: torch.Tensor,
        pca: torch.Tensor,
        turn_nll: torch.Tensor | None,
        up: torch.Tensor | None,
        forward: torch.Tensor | None,
    ) -> FrameCandidates:
        """The candidates of :meth:`candidates` from the coarse stage's outputs (see :meth:`_coarse`)."""
        if up is None:
            turns = AXIS_TURNS.to(coarse) @ pca.transpose(0, 1)
        elif forward is None:  # yaws from the shape's thinnest axis (its middle one where that is up)
            turns = upright_frames(up, pca[:, [2, 1]].T)
        else:  # the hinted frame (the thinnest and middle axes only guard a forward along up)
            turns = upright_frames(up, torch.cat([forward[None].to(coarse), pca[:, [2, 1]].T]), num_yaws=1)
        # (25, 3, 3); (13, 3, 3) with an up hint; (2, 3, 3) with both
        frames = torch.cat([coarse[None], turns])
        kept = torch.nonzero(admissible(frames, up, forward))[:, 0]  # the turns always keep to them
        frames = frames[kept]
        norm = (sample - centre) / scale
        encoder = self.search_model.fine.encoder
        # The candidates are the same points turned, so one farthest-point sample (rigid
        # invariant) serves them all, and every frame is judged on the same latent points.
        preselect = len(frames) > PRESELECT_ABOVE
        first = norm[:SEARCH_POINTS] if preselect else norm
        latents = min(SEARCH_LATENTS, encoder.cfg.latents) if preselect else None
        x = first[None] @ frames.transpose(1, 2)  # (K, n, 3)
        index = encoder.latent_index(first[None], latents)
        lat, bones, fit = self._skeletons(x, index)
        if REFINE_CANDIDATES and up is None:  # each candidate turned too, on the same points
            turned = bones.rotations[:, 0] @ frames
            lat_t, bones_t, fit_t = self._skeletons(first[None] @ turned.transpose(1, 2), index)
            frames, lat, fit = torch.cat([frames, turned]), torch.cat([lat, lat_t]), torch.cat([fit, fit_t])
            bones = BoneOutputs.cat([bones, bones_t])
        coarse_kept = bool(kept[0] == 0)  # the coarse frame is candidate 0 where it is one
        if self.search_model.critic is not None:
            with self.amp():
                critic = self.search_model.critic(lat).float()
            # The critic vetoes only frames it calls wrong *and* scores well below its
            # favourite (lying down, mostly); it is far less sure of front against back,
            # so the skeleton fit decides among the rest.
            vetoed = (critic < 0) & (critic < critic.max() - CRITIC_MARGIN)
            fit = torch.where(vetoed, torch.inf, fit)
        top = fit.argsort()[:MIRROR_TOP]
        if coarse_kept and not (top == 0).any():  # the coarse frame is always scored in full
            top = torch.cat([top[: MIRROR_TOP - 1], top.new_zeros(1)])
        finalists = top
        refined, parents = frames[:0], finalists[:0]
        if REFINE_FINALISTS and up is None:  # 25 candidates: a first pass, then all the points
            refined, parents = bones.rotations[finalists, 0] @ frames[finalists], finalists
        new = torch.arange(len(frames), len(frames) + len(refined), device=top.device)
        top = torch.cat([finalists, new])
        frames = torch.cat([frames, refined])
        is_coarse = torch.zeros(len(frames), dtype=torch.bool, device=frames.device)
        is_coarse[0] = coarse_kept
        heads = bones.posed_heads
        heads = torch.cat([heads, heads.new_zeros((len(new), *heads.shape[1:]))])
        if preselect:  # the finalists again, and the refined frames, on all the points and latents
            x, index = norm[None] @ frames[top].transpose(1, 2), encoder.latent_index(norm[None])
            _, bones, top_fit = self._skeletons(x, index)
        else:
            x, bones, top_fit = x[top], bones[top], fit[top]
        # The critic's vetoes stand, and a refined frame keeps its finalist's.
        top_fit = torch.where(fit[torch.cat([finalists, parents])].isinf(), torch.inf, top_fit)
        fit = torch.cat([fit, top_fit[len(finalists) :]])
        heads = heads.index_copy(0, top, bones.posed_heads)
        # Mirror check of the best fits: in the right frame the network's skeleton of the
        # input mirrored left-right (x -> -x) is the mirror image of its skeleton, bones
        # swapped side for side; upside down or lying, where the mirror plane is wrong, the
        # two disagree. With the pose inconsistency, a tie-breaker between frames of
        # near-equal fit. A reflection keeps the farthest-point sample exactly.
        with self.amp():
            out = self.search_model.fine(x * MIRROR_X.to(x), None, latent_index=index.expand(len(top), -1))[2]
        mirrored = BoneOutputs.from_raw(out.float())
        # Told the facing, the user overrules the coarse stage's view of it.
        off = frames.new_zeros(len(top))
        to_coarse = (
            off if forward is not None else rotation_angle(frames[top] @ coarse.transpose(0, 1)) / np.pi
        )
        # The coarse stage's turn classifier, read at each candidate's nearest axis turn of the
        # PCA frame (a candidate maps PCA coordinates to its W by frame @ pca).
        turn = (
            off
            if turn_nll is None or forward is not None
            else turn_nll.to(frames)[nearest_turn(frames[top] @ pca)]
        )
        return FrameCandidates(
            centre=centre,
            scale=scale,
            frames=frames,
            coarse=is_coarse,
            heads=heads,
            fit=fit,
            top=top,
            top_fit=top_fit,
            disagree=mirror_disagreement(bones.posed_heads, mirrored.posed_heads),
            inconsistent=pose_inconsistency(bones),
            to_coarse=to_coarse,
            turn=turn,
        )

    def _skeletons(
        self, x: torch.Tensor, index: torch.Tensor, model: RigModel | None = None
    ) -> tuple[torch.Tensor, BoneOutputs, torch.Tensor]:
        """The latents (K, M, C) and skeleton of ``model`` (default: the search network) in each
        of K frames of the same (K, n, 3) points, with their (1, M) farthest-point sample
        ``index``, and its fit (K,): the mean distance from every 4th point to its nearest
        bone segment."""
        with self.amp():
            lat, _, out = (model or self.search_model).fine(x, None, latent_index=index.expand(len(x), -1))
        bones = BoneOutputs.from_raw(out.float())
        fit = segment_features(x[:, ::4], bones.posed_heads, bones.posed_tails)[..., 3].amin(-1).mean(-1)
        return lat, bones, fit

    @torch.no_grad()
    def fine(
        self,
        pts_w: torch.Tensor,
        nrm_w: torch.Tensor | None,
        hands: torch.Tensor,
        seed: int = 0,
        levels: int = NUM_LEVELS,
        samples: int = 1,
        mirror: bool = False,
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Fine stage on (S, 3) working-frame points -> (latents, bone tokens, outputs (B, 52, 18))
        in one batch: ``samples`` point samples of the shape (hand-focused, seeded), followed
        with ``mirror`` by the mirror images (x -> -x) of the same samples (B = ``samples``,
        doubled); ``levels`` = 1 decodes the hips only."""
        gen = torch.Generator(device="cpu").manual_seed(seed + 1)
        n = min(self.model.cfg.fine.num_points, pts_w.shape[0])
        idx = hand_focus_indices(
            pts_w[None].cpu().expand(samples, -1, -1),
            hands[None].cpu().expand(samples, -1, -1),
            n,
            generator=gen,
        ).to(pts_w.device)
        x = pts_w[idx]
        nx = None if nrm_w is None else nrm_w[idx]
        index = self.model.fine.encoder.latent_index(x)
        if mirror:
            # The very same points, reflected: the mirror pass sees exactly the mirror image
            # (and a reflection keeps the farthest-point sample exactly).
            s = MIRROR_X.to(x)
            x, index = torch.cat([x, x * s]), torch.cat([index, index])
            nx = None if nx is None else torch.cat([nx, nx * s])
        with self.amp():
            return self.model.fine(x, nx, levels=levels, latent_index=index)

    @torch.no_grad()
    def bones(
        self,
        pts_w: torch.Tensor,
        nrm_w: torch.Tensor | None,
        hands: torch.Tensor,
        seed: int = 0,
        mirror: bool = True,
        samples: int = FINE_SAMPLES,
    ) -> tuple[torch.Tensor, torch.Tensor, BoneOutputs]:
        """The full fine stage (:meth:`fine`) -> (latents (1, K·M, C), bone tokens (1, K·52, C),
        bones): the latents and tokens of the K = ``samples`` point samples side by side, the
        weight decoder's context. Its cross-attention then pools the samples in one pass
        (identical samples would give exactly one sample's weights): on 32 held-out meshes
        in their true frame the median weight error fell 0.0824 -> 0.0795, for 0.3-0.5 s
        more per 100k queries on the 2-core CPU (model card, session 19).

        The bones are the mean over ``samples`` point samples of the shape (see
        ``FINE_SAMPLES``) and, with ``mirror``, over the mirror images of the predictions for
        the mirror images of those samples (x -> -x; the very same points, so the result is
        exactly mirror-equivariant). A network is only roughly equivariant: the mirror mean
        lowered the joint error of 22 of 32 held-out meshes (mean 2.85 -> 2.82 % of height
        with their true up).
        """
        lat, tokens, out = self.fine(pts_w, nrm_w, hands, seed, samples=samples, mirror=mirror)
        raw = out.float()
        parts = [BoneOutputs.from_raw(raw[:samples])]
        if mirror:
            parts.append(BoneOutputs.from_raw(raw[samples:]).mirrored())
        width = lat.shape[-1]
        context = lat[:samples].reshape(1, -1, width), tokens[:samples].reshape(1, -1, width)
        return *context, BoneOutputs.mean(parts)

    @torch.no_grad()
    def weights(
        self,
        lat: torch.Tensor,
        tokens: torch.Tensor,
        bones: BoneOutputs,
        queries: torch.Tensor,
        normals: torch.Tensor | None,
        chunk: int = QUERY_CHUNK,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Top-4 post-processed weights of (Q, 3) working-frame queries, ``chunk`` at a time."""
        dec = self.model.fine.weights
        with self.amp():
            ctx = dec.context(lat, tokens)
        idx, val = [], []
        for lo in range(0, queries.shape[0], chunk):
            q = queries[lo : lo + chunk][None]
            nq = None if normals is None else normals[lo : lo + chunk][None]
            with self.amp():
                logits = dec(q, nq, bones.posed_heads, bones.posed_tails, ctx)
            i, v = postprocess(logits[0].float().softmax(-1))
            idx.append(i)
            val.append(v)
        return torch.cat(idx), torch.cat(val)

    @torch.no_grad()
    def rig_points(
        self,
        shape: ShapeInput,
        seed: int = 0,
        refine: int = 1,
        chunk: int = QUERY_CHUNK,
        search: bool = True,
        up: np.ndarray | None = None,
        mirror: bool = True,
        forward: np.ndarray | None = None,
        samples: int = FINE_SAMPLES,
        front: np.ndarray | None = None,
    ) -> Prediction:
        """Rig one shape; deterministic for a given ``seed``. ``search``, ``up`` (3,),
        ``forward`` (3,), ``front`` (3,): see :meth:`frame`; ``mirror``, ``samples``: see
        :meth:`bones`."""
        dev = self.device
        pts, nrm, up_t, fw_t, front_t = self._prepare(shape, seed, up, forward, front)
        even = self._even(shape, pts, seed)
        centre, scale, m, rough = self.frame(pts, seed, search, up_t, fw_t, even=even, front=front_t)

        anchors = torch.cat([rough, 0.5 * (rough + rough[torch.as_tensor(PARENTS).clamp_min(0)])])
        pts_w = to_frame(pts, centre, scale, m)
        nrm_w = None if nrm is None else nrm @ m.transpose(0, 1)
        if nrm_w is not None and not shape.oriented:
            nrm_w = orient_normals(pts_w, nrm_w, anchors)
        hands = rough[list(HANDS)]
        for _ in range(refine):
            # The hips' predicted pose-to-rest rotation is the frame's residual error.
            out = self.fine(pts_w, nrm_w, hands, seed, levels=1)[2]
            fix = rotation_from_6d(out[0, 0, ROT6D].float())
            m = fix @ m
            pts_w, hands, anchors = pts_w @ fix.T, hands @ fix.T, anchors @ fix.T
            nrm_w = None if nrm_w is None else nrm_w @ fix.T
        lat, tokens, bones = self.bones(pts_w, nrm_w, hands, seed, mirror, samples)

        q = _tensor(shape.queries, dev)
        q_w = to_frame(q, centre, scale, m)
        qn = _tensor(shape.query_normals, dev)
        qn_w = None if qn is None else qn @ m.transpose(0, 1)
        if qn_w is not None and not shape.oriented:
            qn_w = torch.cat(
                [
                    orient_normals(q_w[lo : lo + chunk], qn_w[lo : lo + chunk], anchors)
                    for lo in range(0, len(q_w), chunk)
                ]
            )
        w_idx, w_val = self.weights(lat, tokens, bones, q_w, qn_w, chunk)
        return self.assemble(centre, scale, m, bones, q_w, w_idx, w_val)

    @staticmethod
    def assemble(
        centre: torch.Tensor,
        scale: torch.Tensor,
        m: torch.Tensor,
        bones: BoneOutputs,
        q_w: torch.Tensor,
        w_idx: torch.Tensor,
        w_val: torch.Tensor,
    ) -> Prediction:
        """Working-frame predictions -> a rig in the input's frame.

        The per-bone transforms are composed in float64 on the CPU; the per-query rest
        positions (Q of them, a million for a large capture) are blended in float32 where the
        queries are, which is exact to about 1e-7 of the height."""
        c, s, m = centre.double().cpu(), scale.double().cpu(), m.double().cpu()
        ph, pt = bones.posed_heads[0].double().cpu(), bones.posed_tails[0].double().cpu()
        rh = bones.rest_heads[0].double().cpu()
        rot = bones.rotations[0].double().cpu()  # (52, 3, 3) posed W -> rest
        shift = rh - torch.einsum("bij,bj->bi", rot, ph)  # (52, 3) each bone's rigid move
        # Rest position of each query (normalised units), blended over its top-4 bones.
        dev = q_w.device
        moved = torch.einsum("nkij,nj->nki", rot.float().to(dev)[w_idx], q_w.float())
        moved = moved + shift.float().to(dev)[w_idx]
        rest_w = (w_val.float()[..., None] * moved).sum(1)
        # Feet on y = 0: the floor is the 0.2 % lowest rest height, not the minimum, so
        # that a capture's floaters below the feet do not lift the whole character.
        floor = rest_w[:, 1].kthvalue(max(1, int(FLOOR_QUANTILE * len(rest_w)))).values.double().cpu()
        offset = -s * torch.stack([rh[0, 0], floor, rh[0, 2]])
        canonical = torch.eye(4, dtype=torch.float64)
        canonical[:3, :3] = m
        canonical[:3, 3] = offset - m @ c
        p2r = torch.zeros(52, 4, 4, dtype=torch.float64)
        p2r[:, :3, :3] = rot @ m
        p2r[:, :3, 3] = -(rot @ m @ c) + s * shift + offset
        p2r[:, 3, 3] = 1.0

        def to_input(x: torch.Tensor) -> torch.Tensor:
            return s * x @ m + c

        rig = Rig(
            heads=to_input(ph).float().numpy(),
            tails=to_input(pt).float().numpy(),
            pose_to_rest=p2r.float().numpy(),
            weight_indices=w_idx.to(torch.int32).cpu().numpy(),
            weight_values=w_val.float().cpu().numpy(),
            canonical_from_input=canonical.float().numpy(),
        )
        rest_queries = rest_w * s.float().to(dev) + offset.float().to(dev)
        return Prediction(rig=rig, rest_queries=rest_queries.cpu().numpy())


@functools.lru_cache(maxsize=4)
def _rigger(weights: str | None, device: str) -> Rigger:
    return Rigger(weights, device)


def rig(
    source: str | os.PathLike | Gaussians | Mesh,
    *,
    device: str = "cpu",
    weights: str | os.PathLike | None = None,
    seed: int = 0,
    rest: bool = True,
    check_humanoid: bool = True,
    up: str | Sequence[float] | None = "auto",
    forward: str | Sequence[float] | None = "auto",
    rigid_mesh_pieces: bool = True,
) -> tuple[Rig, Gaussians | Mesh | None]:
    """Rig a humanoid splat set or mesh: ``rig, rest = splatrig.rig("character.ply")``.

    Args:
        source: a 3DGS PLY / mesh file (OBJ, GLB, glTF, VRM, mesh PLY), or loaded
            :class:`~splatrig.gaussians.Gaussians` / :class:`~splatrig.mesh.Mesh`.
        device: ``"cpu"`` or ``"cuda"`` (network and skinning).
        weights: network weights (default: the shipped ``splatrig/weights/rignet.safetensors``,
            with ``rignet_search.safetensors`` for the frame search; a file given here
            does both, see :class:`Rigger`).
        seed: fixes the point sampling, so a rig is reproducible.
        rest: also return the input moved into the canonical T-pose rest (dual-quaternion
            skinning by ``rig.pose_to_rest``); ``False`` returns None instead.
        check_humanoid: refuse (:class:`SplatrigError`, with the reason) an input whose
            predicted skeleton does not sit in it as in a humanoid (:mod:`.humanoid`).
        up: the input's up direction where it is known (``"+z"`` for many captures, or
            three numbers): the frame search then only decides which way the character
            faces; recorded as the rig's ``up_axis``. ``"auto"`` (default): the file
            format's own up where its specification fixes one (glTF/GLB/VRM: +Y, from
            the file name or a loaded mesh's ``path``), else any orientation; ``"any"``
            or None: search every orientation.
        forward: the direction the character faces where it is known (``"+z"``, ``"-x"``
            or three numbers, across ``up``; needs an up, given or the format's own):
            the frame is then the hinted one (the hips refinement still turns it to the
            pose). Give it when a rig comes out facing backwards (left and right swapped).
            ``"auto"`` (default): searched, except that where the input's format declares
            a front (glTF +Z, VRM 0.x -Z: :attr:`Mesh.front <splatrig.mesh.Mesh.front>`)
            and the up is known, a facing found more than
            :data:`~splatrig.conventions.FRONT_TIE_DEG` degrees from that front (the
            search's front/back confusion) is turned to it; ``"any"`` or None: searched.
        rigid_mesh_pieces: for a mesh, bind each separate piece whose vertices are nearly
            all dominated by one bone rigidly to it (:func:`~.postprocess.rigid_pieces`);
            ``False`` keeps the network's blends there.

    Returns:
        The :class:`~splatrig.rigfile.Rig` (weights for every splat / vertex, in the input's
        frame and units) and the rest-pose copy of the input.
    """
    from ..mesh import Mesh, load_input, mesh_pieces
    from .inputs import shape_from_gaussians, shape_from_mesh

    path = None
    if isinstance(source, (str, os.PathLike)):
        path = os.fspath(source)
    try:
        up_vec = up_hint(up, path or getattr(source, "path", None))
        forward_vec = forward_hint(forward, up_vec)
    except ValueError as e:
        raise SplatrigError(str(e), path) from None
    if path is not None:
        source = load_input(path)
    if isinstance(source, Gaussians):
        shape = shape_from_gaussians(source)
    elif isinstance(source, Mesh):
        shape = shape_from_mesh(source.vertices, source.faces, seed=seed)
    else:
        raise SplatrigError(f"cannot rig a {type(source).__name__}: give splats, a mesh or a file", path)
    rigger = _rigger(None if weights is None else os.fspath(weights), str(device))
    front_vec = front_prior(forward, up_vec, getattr(source, "front", None))
    rigged = rigger.rig_points(shape, seed=seed, up=up_vec, forward=forward_vec, front=front_vec).rig
    if rigid_mesh_pieces and isinstance(source, Mesh):
        pieces = mesh_pieces(source.vertices, source.faces)
        rigged.weight_indices, rigged.weight_values = rigid_pieces(
            rigged.weight_indices, rigged.weight_values, pieces
        )
    rigged.source = path or getattr(source, "path", "") or ""
    if up_vec is not None:  # the user or the format told us: the rig file has a field for it
        rigged.up_axis = axis_name(up_vec)
    if check_humanoid:
        require_humanoid(shape.points, rigged, rigged.source or None)
    if not rest:
        return rigged, None
    from .. import skinning

    w = (rigged.weight_indices, rigged.weight_values)
    if isinstance(source, Gaussians):
        return rigged, skinning.skin(source, w, rigged.pose_to_rest, device=device)
    pts, nrm = skinning.skin_points(
        source.vertices, w, rigged.pose_to_rest, normals=source.normals, device=device
    )
    return rigged, dataclasses.replace(source, vertices=pts, normals=nrm)
