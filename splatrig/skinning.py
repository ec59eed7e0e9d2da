"""Skinning splats and meshes with the Mixamo-52 bones: the public API.

Three calls, all stable:

* :func:`skin` — one pose: a :class:`~splatrig.gaussians.Gaussians` and one (52, 4, 4)
  table -> a new ``Gaussians`` (unchanged fields are shared, not copied).
* :func:`skin_frames` — many poses in one kernel launch: per-splat arrays (numpy or
  torch, any device) and an (F, 52, 4, 4) table -> :class:`SkinnedFrames` of (F, N, …)
  arrays, optionally written into preallocated outputs (for viewers / exporters).
* :func:`skin_points` — mesh vertices (and optionally normals).

Inputs:

* ``weights``: ``(indices, values)`` with indices (N, k) int, values (N, k) float, k ≤ 8
  (a rig's ``(rig.weight_indices, rig.weight_values)``), or dense (N, 52) float, or a
  :class:`SkinWeights` from :func:`as_weights` (validated once, reusable every frame).
* ``transforms``: bone transforms acting on column vectors (``p' = M[:3, :3] p + M[:3, 3]``)
  in the bone order of :mod:`splatrig.skeleton`, mapping the points' frame to the posed
  frame (e.g. :func:`splatrig.animate.frame_transforms`). ``method="dqs"`` (default) needs
  rotations times a uniform scale (the scale is blended linearly, Kavan's way);
  ``method="lbs"`` takes any affine matrices. The bottom row is ignored.
* lengths keep the units of ``means``/``points``; quaternions are w, x, y, z.

Methods: ``"dqs"`` dual-quaternion skinning (rigid per splat: ``μ' = Rμ + t``,
``q' = q_r ⊗ q``, scales unchanged, SH turned by R); ``"lbs"`` linear blend skinning
(``μ' = Aμ + t``, ``Σ' = A Σ Aᵀ`` re-decomposed into a unit rotation and log-scales, SH
turned by the rotation closest to A). ``device`` is ``"cpu"`` or ``"cuda"`` (Warp devices).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from .errors import SplatrigError
from .gaussians import Gaussians
from .kernels import skinning as kernels
from .kernels.skinning import is_torch
from .rigfile import MAX_INFLUENCES
from .sh import degree_of
from .skeleton import NUM_BONES

METHODS = ("dqs", "lbs")

Array = Any  # numpy.ndarray or torch.Tensor


def _np(x: Array) -> np.ndarray:
    return np.asarray(x.detach().cpu()) if is_torch(x) else np.asarray(x)


@dataclass(frozen=True)
class SkinWeights:
    """Validated per-point bone weights.

    ``values`` (N, k) float32 with ``indices`` (N, k) int32 (sparse, k ≤ 8), or
    ``values`` (N, 52) with ``indices=None`` (dense). numpy or torch, as given.
    """

    values: Array
    indices: Array | None = None

    @property
    def dense(self) -> bool:
        return self.indices is None

    @property
    def num_points(self) -> int:
        return int(self.values.shape[0])


def _range(x: Array) -> tuple[float, float]:
    """(min, max) of a numpy array or torch tensor (on its own device; NaN propagates)."""
    return float(x.min()), float(x.max())


def as_weights(weights: Any) -> SkinWeights:
    """Check and wrap ``(indices, values)``, dense (N, 52) weights, or a :class:`SkinWeights`
    (returned as is). Raises :class:`SplatrigError` on bad shapes, bone indices outside
    0..51, negative or non-finite weights, or a point whose weights are all zero. The
    checks are a few reductions (about 10 ms for 1M × 4 on one CPU core): pass the result
    instead of the raw arrays when skinning many frames."""
    if isinstance(weights, SkinWeights):
        return weights
    if isinstance(weights, (tuple, list)):
        if len(weights) != 2:
            raise SplatrigError("weights must be (indices, values), dense (N, 52) weights or SkinWeights")
        indices, values = weights
        shape, vshape = tuple(indices.shape), tuple(values.shape)
        if len(shape) != 2 or vshape != shape:
            raise SplatrigError(f"weight indices {shape} and values {vshape} must both be (N, k)")
        if not 1 <= shape[1] <= MAX_INFLUENCES:
            raise SplatrigError(f"{shape[1]} influences per point; 1..{MAX_INFLUENCES} are supported")
        if "int" not in str(indices.dtype):
            raise SplatrigError(f"weight indices have dtype {indices.dtype}, expected integers")
        lo, hi = _range(indices) if shape[0] else (0, 0)
        if lo < 0 or hi >= NUM_BONES:
            raise SplatrigError(f"weight indices outside 0..{NUM_BONES - 1}")
    else:
        indices, values = None, weights
        vshape = tuple(values.shape)
        if len(vshape) != 2 or vshape[1] != NUM_BONES:
            raise SplatrigError(f"dense weights must be (N, {NUM_BONES}), got {vshape}")
    if vshape[0]:
        lo, _ = _range(values)
        sums = (
            values.sum(1)
            if is_torch(values)
            else np.asarray(values, dtype=np.float32) @ np.ones(vshape[1], np.float32)
        )
        low, high = _range(sums)
        if not lo >= 0 or not np.isfinite(high):  # NaN fails both comparisons
            raise SplatrigError("weights are negative or not finite")
        if not low > 0:
            raise SplatrigError("a point has no weight on any bone")
    return SkinWeights(values=values, indices=indices)


@dataclass
class SkinnedFrames:
    """Per-frame splat arrays (numpy, or torch on the input's device).

    ``means`` (F, N, 3); ``rotations`` (F, N, 4) w, x, y, z; ``log_scales`` (F, N, 3), or
    ``None`` when skinning left them unchanged (DQS without bone scale); ``sh_rest``
    (F, N, K, 3), or ``None`` when the SH were not rotated (degree 0 or not asked).
    """

    means: Array
    rotations: Array
    log_scales: Array | None = None
    sh_rest: Array | None = None


def _check_transforms(transforms: Array) -> Array:
    shape = tuple(transforms.shape)
    if len(shape) != 4 or shape[1:] != (NUM_BONES, 4, 4):
        raise SplatrigError(f"bone transforms must be (F, {NUM_BONES}, 4, 4), got {shape}")
    if not np.isfinite(_np(transforms)).all():
        raise SplatrigError("bone transforms have NaN or Inf")
    return transforms


class _Frames:
    """Bone tables and output allocation for one call (numpy/torch, CPU/CUDA)."""

    def __init__(self, like: Array, device: str, transforms: Array, method: str):
        if method not in METHODS:
            raise SplatrigError(f"unknown skinning method {method!r}; use one of {METHODS}")
        self.device = device
        self.torch = is_torch(like)
        self.frames = int(transforms.shape[0])
        try:
            self.cuda = wp.get_device(device).is_cuda
        except (RuntimeError, ValueError) as e:
            raise SplatrigError(f"Warp device {device!r} is not available ({e})") from None
        self.stream = None
        if self.torch and self.cuda:
            self.stream = wp.stream_from_torch(like.device)
        if method == "dqs":
            try:
                real, dual, scales = kernels.dqs_tables(_np(transforms))
            except ValueError as e:
                raise SplatrigError(
                    f"{e}; dual-quaternion skinning needs rigid bones, use method='lbs'"
                ) from None
            self.has_scale = int(np.abs(scales - 1.0).max(initial=0.0) > 1e-6)
            self.tables = [
                kernels.as_warp(real, wp.quat, device),
                kernels.as_warp(dual, wp.quat, device),
                kernels.as_warp(scales, wp.float32, device),
                self.has_scale,
            ]
        else:
            self.has_scale = 0
            self.tables = [kernels.as_warp(transforms, wp.mat44, device)]

    def weights(self, w: SkinWeights) -> list:
        values = kernels.as_warp(w.values, wp.float32, self.device)
        if w.dense:
            return [kernels.placeholder(wp.int32, 2, self.device), values, 1]
        return [kernels.as_warp(w.indices, wp.int32, self.device), values, 0]

    def output(self, given: Array | None, shape: tuple[int, ...], dtype: Any, name: str):
        """(user array, Warp view): ``given`` checked and shared, else freshly allocated."""
        if given is not None:
            if tuple(given.shape) != shape:
                raise SplatrigError(f"out.{name} has shape {tuple(given.shape)}, expected {shape}")
            try:
                return given, kernels.as_warp(given, dtype, self.device, writable=True)
            except ValueError as e:
                raise SplatrigError(f"out.{name}: {e}") from None
        if self.torch:
            import torch

            arr = torch.empty(shape, dtype=torch.float32, device=self.device)
            return arr, wp.from_torch(arr, dtype=dtype)
        if self.cuda:
            view = wp.empty(shape[: len(shape) - 1], dtype=dtype, device=self.device)
            return None, view
        arr = np.empty(shape, dtype=np.float32)
        return arr, wp.array(arr, dtype=dtype, device="cpu", copy=False)

    def finish(self, pairs: list) -> list:
        """User arrays for (user, view) pairs (numpy inputs on CUDA come back to the host)."""
        return [None if p is None else (p[0] if p[0] is not None else p[1].numpy()) for p in pairs]


def skin_frames(
    means: Array,
    rotations: Array,
    weights: Any,
    transforms: Array,
    *,
    log_scales: Array | None = None,
    sh_rest: Array | None = None,
    method: str = "dqs",
    device: str = "cpu",
    out: SkinnedFrames | None = None,
    frames_per_thread: int | None = None,
) -> SkinnedFrames:
    """Skin N splats into F poses with one kernel launch.

    Args:
        means: (N, 3) float32 centres; numpy or torch (torch outputs follow its device).
        rotations: (N, 4) quaternions w, x, y, z (any length; DQS keeps the length,
            LBS returns unit quaternions).
        weights: see the module docstring.
        transforms: (F, 52, 4, 4) bone transforms.
        log_scales: (N, 3); needed by ``"lbs"`` and by DQS bones that scale.
        sh_rest: (N, K, 3) higher SH to rotate (K = 3, 8, 15), or None to leave them.
        method: ``"dqs"`` or ``"lbs"``.
        device: Warp device, ``"cpu"`` (all cores) or ``"cuda"``.
        out: preallocated :class:`SkinnedFrames` (float32, contiguous, on ``device``) to
            write into; its ``log_scales``/``sh_rest`` must be given when they are produced.
        frames_per_thread: frames each GPU thread writes (default 4).

    Returns:
        :class:`SkinnedFrames` with (F, N, …) arrays.
    """
    w = as_weights(weights)
    n = int(means.shape[0])
    if tuple(means.shape) != (n, 3) or tuple(rotations.shape) != (n, 4) or w.num_points != n:
        raise SplatrigError(
            f"means {tuple(means.shape)}, rotations {tuple(rotations.shape)} and weights for "
            f"{w.num_points} points do not describe the same N splats"
        )
    if sh_rest is not None and (sh_rest.ndim != 3 or sh_rest.shape[0] != n or sh_rest.shape[2] != 3):
        raise SplatrigError(f"sh_rest must be (N, K, 3), got {tuple(sh_rest.shape)}")
    try:
        degree = 0 if sh_rest is None else degree_of(int(sh_rest.shape[1]))
    except KeyError:
        raise SplatrigError(
            f"sh_rest has {sh_rest.shape[1]} coefficients per channel; 3, 8 or 15 expected"
        ) from None
    transforms = _check_transforms(transforms)
    ctx = _Frames(means, device, transforms, method)
    f = ctx.frames
    needs_scales = method == "lbs" or ctx.has_scale
    if needs_scales and (log_scales is None or tuple(log_scales.shape) != (n, 3)):
        raise SplatrigError(f"log_scales (N, 3) are needed for {method} with these transforms")
    out = out or SkinnedFrames(None, None)
    o_means = ctx.output(out.means, (f, n, 3), wp.vec3, "means")
    o_rot = ctx.output(out.rotations, (f, n, 4), wp.vec4, "rotations")
    o_ls = ctx.output(out.log_scales, (f, n, 3), wp.vec3, "log_scales") if needs_scales else None
    o_sh = ctx.output(out.sh_rest, (f, n, int(sh_rest.shape[1]), 3), wp.vec3, "sh_rest") if degree else None
    dummy3 = kernels.placeholder(wp.vec3, 1, device)
    dummy3_2 = kernels.placeholder(wp.vec3, 2, device)
    src = [kernels.as_warp(means, wp.vec3, device), kernels.as_warp(rotations, wp.vec4, device)]
    ls_in = kernels.as_warp(log_scales, wp.vec3, device) if needs_scales else dummy3
    ls_out = o_ls[1] if o_ls else dummy3_2
    if method == "dqs":
        head = [*ctx.weights(w), *ctx.tables, *src, ls_in]
        if degree:
            sh = [kernels.as_warp(sh_rest, wp.vec3, device), degree, *kernels.sh_constants()]
            kernel, args = kernels.dqs_splats_sh, [*head, *sh, o_means[1], o_rot[1], ls_out, o_sh[1]]
        else:
            kernel, args = kernels.dqs_splats, [*head, o_means[1], o_rot[1], ls_out]
    else:
        sh_in = (
            kernels.as_warp(sh_rest, wp.vec3, device) if degree else kernels.placeholder(wp.vec3, 2, device)
        )
        sh_out = o_sh[1] if degree else kernels.placeholder(wp.vec3, 3, device)
        kernel = kernels.lbs_splats
        args = [*ctx.weights(w), *ctx.tables, *src, ls_in, sh_in, degree, *kernels.sh_constants()]
        args += [o_means[1], o_rot[1], ls_out, sh_out]
    kernels.launch(kernel, n, f, args, device, frames_per_thread=frames_per_thread, stream=ctx.stream)
    return SkinnedFrames(*ctx.finish([o_means, o_rot, o_ls, o_sh]))


def skin(
    gaussians: Gaussians,
    weights: Any,
    transforms: Array,
    *,
    method: str = "dqs",
    device: str = "cpu",
    rotate_sh: bool = True,
) -> Gaussians:
    """Skin splats into one pose.

    Args:
        gaussians: N splats (numpy float32 fields).
        weights: see the module docstring.
        transforms: (52, 4, 4) bone transforms.
        method: ``"dqs"`` (default) or ``"lbs"``.
        device: ``"cpu"`` or ``"cuda"``.
        rotate_sh: turn the view-dependent colour (SH bands 1..3) with the body.

    Returns:
        A new :class:`Gaussians`: new ``means``, ``rotations``, ``log_scales`` (when they
        change) and ``sh_rest`` (when rotated); every other field is shared with the input.
    """
    t = np.asarray(transforms)
    if t.shape != (NUM_BONES, 4, 4):
        raise SplatrigError(f"bone transforms must be ({NUM_BONES}, 4, 4), got {t.shape}")
    rotate = rotate_sh and gaussians.sh_rest.shape[1] > 0
    r = skin_frames(
        gaussians.means,
        gaussians.rotations,
        weights,
        t[None],
        log_scales=gaussians.log_scales,
        sh_rest=gaussians.sh_rest if rotate else None,
        method=method,
        device=device,
    )
    return gaussians.copy_with(
        means=r.means[0],
        rotations=r.rotations[0],
        log_scales=gaussians.log_scales if r.log_scales is None else r.log_scales[0],
        sh_rest=gaussians.sh_rest if r.sh_rest is None else r.sh_rest[0],
    )


def skin_points(
    points: Array,
    weights: Any,
    transforms: Array,
    *,
    normals: Array | None = None,
    method: str = "dqs",
    device: str = "cpu",
) -> Array | tuple[Array, Array]:
    """Skin mesh vertices (and normals).

    Args:
        points: (N, 3) float32 vertices (numpy or torch).
        weights: see the module docstring.
        transforms: (52, 4, 4) for one pose or (F, 52, 4, 4) for F poses.
        normals: (N, 3) unit normals, or None.
        method: ``"dqs"`` (normals rotate with the blended rotation) or ``"lbs"`` (normals
            by the inverse transpose of A, renormalised).
        device: ``"cpu"`` or ``"cuda"``.

    Returns:
        Skinned points, (N, 3) for one (52, 4, 4) table or (F, N, 3) for F tables; with
        ``normals`` given, the pair ``(points, normals)`` of those shapes.
    """
    single = len(transforms.shape) == 3
    transforms = _check_transforms(transforms[None] if single else transforms)
    w = as_weights(weights)
    n = int(points.shape[0])
    if tuple(points.shape) != (n, 3) or w.num_points != n:
        raise SplatrigError(f"points {tuple(points.shape)} and weights for {w.num_points} points differ")
    if normals is not None and tuple(normals.shape) != (n, 3):
        raise SplatrigError(f"normals must be {(n, 3)}, got {tuple(normals.shape)}")
    ctx = _Frames(points, device, transforms, method)
    f = ctx.frames
    o_p = ctx.output(None, (f, n, 3), wp.vec3, "points")
    o_n = ctx.output(None, (f, n, 3), wp.vec3, "normals") if normals is not None else None
    pts = kernels.as_warp(points, wp.vec3, device)
    nrm = pts if normals is None else kernels.as_warp(normals, wp.vec3, device)
    kernel = kernels.dqs_points if method == "dqs" else kernels.lbs_points
    args = [*ctx.weights(w), *ctx.tables, pts, nrm, int(normals is not None), o_p[1], (o_n or o_p)[1]]
    kernels.launch(kernel, n, f, args, device, stream=ctx.stream)
    p_out, n_out = ctx.finish([o_p, o_n])
    if single:
        p_out = p_out[0]
        n_out = None if n_out is None else n_out[0]
    return p_out if normals is None else (p_out, n_out)
