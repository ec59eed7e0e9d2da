"""Warp skinning kernels: dual-quaternion (DQS) and linear blend (LBS) skinning of splats
and of mesh points, batched over frames, on ``"cpu"`` or ``"cuda"``.

Installed as ``splatrig.kernels.skinning``; most callers want :mod:`splatrig.skinning`.
The slow reference of every kernel is :mod:`splatrig.kernels.reference`.

Array conventions (float32 and int32, C-contiguous; numpy or torch, shared without a
copy when already on the kernel's device):

* weights: sparse ``indices`` (N, k) int32 + ``values`` (N, k) float32, k ≤ 8, or dense
  ``values`` (N, 52) float32 (``dense=1``; ``indices`` is then a (1, 1) placeholder);
* splats: ``means`` (N, 3), ``rotations`` (N, 4) **w, x, y, z** (any length),
  ``log_scales`` (N, 3), ``sh_rest`` (N, K, 3) band-major, colour innermost;
* bone tables for F frames: DQS ``real``/``dual`` (F, 52, 4) unit dual quaternions in
  Warp's **x, y, z, w** order (:func:`dqs_tables`); LBS ``bones`` (F, 52, 4, 4);
* outputs: (F, N, …) of the same per-splat shapes.

Quaternion order: the bone tables are converted to Warp's x,y,z,w once on the host
(:func:`splatrig.conventions.wxyz_to_xyzw`); per-splat quaternions stay w,x,y,z in memory
and are reordered in registers by :func:`load_wxyz` / :func:`store_wxyz` (a host-side
conversion would copy N×4 floats per call).

Launch layout: ``ceil(F / frames_per_thread) * N`` threads (frame chunk, splat); each reads its
splat once and writes ``frames_per_thread`` consecutive frames, so batching frames
re-reads nothing per frame but the (cached) weights. On the CPU, where a Warp launch
runs on one thread, the splat range is cut into one slice per core and the slices are
launched from a thread pool (Warp's CPU launches release the GIL).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import warp as wp

from splatrig.conventions import wxyz_to_xyzw
from splatrig.quaternion import dual_from_matrix
from splatrig.rigfile import MAX_INFLUENCES  # sparse loops below are unrolled to it and masked
from splatrig.sh import SAMPLE_DIRS, SAMPLE_INV

wp.set_module_options({"enable_backward": False})

vec5 = wp.types.vector(length=5, dtype=wp.float32)
vec7 = wp.types.vector(length=7, dtype=wp.float32)
mat53 = wp.types.matrix(shape=(5, 3), dtype=wp.float32)
mat73 = wp.types.matrix(shape=(7, 3), dtype=wp.float32)
mat55 = wp.types.matrix(shape=(5, 5), dtype=wp.float32)
mat77 = wp.types.matrix(shape=(7, 7), dtype=wp.float32)

# Constants of the closed-form SH rotation (see splatrig.sh): sample directions N_l as rows,
# and Y_l(N_l)^-1 transposed, so that row j is the column j of the inverse.
SH_DIRS2 = mat53(*SAMPLE_DIRS[2].astype(np.float32).ravel())
SH_DIRS3 = mat73(*SAMPLE_DIRS[3].astype(np.float32).ravel())
SH_INV2_T = mat55(*SAMPLE_INV[2].T.astype(np.float32).ravel())
SH_INV3_T = mat77(*SAMPLE_INV[3].T.astype(np.float32).ravel())


# ---------------------------------------------------------------------------------------
# Device functions
# ---------------------------------------------------------------------------------------


@wp.func
def load_wxyz(v: wp.vec4) -> wp.quat:
    """A w,x,y,z quaternion from memory -> Warp's x,y,z,w ``wp.quat``."""
    return wp.quat(v[1], v[2], v[3], v[0])


@wp.func
def store_wxyz(q: wp.quat) -> wp.vec4:
    """Warp's ``wp.quat`` -> w,x,y,z for memory."""
    return wp.vec4(q[3], q[0], q[1], q[2])


@wp.func
def dq_to_transform(br: wp.quat, bd: wp.quat) -> wp.transform:
    """Normalise a blended dual quaternion by ``|b_r|`` -> rigid transform
    (rotation ``b_r``, translation ``2 vec(b_d conj(b_r))``); identity if ``b_r = 0``."""
    n = wp.length(br)
    if n <= 0.0:
        return wp.transform_identity()
    br = br * (1.0 / n)
    bd = bd * (1.0 / n)
    td = bd * wp.quat(-br[0], -br[1], -br[2], br[3])
    return wp.transform(wp.vec3(2.0 * td[0], 2.0 * td[1], 2.0 * td[2]), br)


@wp.func
def dqs_blend_sparse(
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    f: int,
    i: int,
) -> wp.transform:
    k = values.shape[1]
    # Top-k weights usually come sorted (rig files, torch.topk): guess the pivot is column 0
    # and load it while the scan runs; reload only when the guess was wrong.
    qp = real[f, indices[i, 0]]
    pivot = int(0)  # noqa: UP018 (a Warp mutable local)
    wmax = float(-1.0)  # noqa: UP018 (a Warp mutable local)
    for j in range(MAX_INFLUENCES):
        if j < k:
            w = values[i, j]
            if w > wmax:
                wmax = w
                pivot = j
    if pivot != 0:
        qp = real[f, indices[i, pivot]]
    br = wp.quat(0.0, 0.0, 0.0, 0.0)
    bd = wp.quat(0.0, 0.0, 0.0, 0.0)
    for j in range(MAX_INFLUENCES):
        if j < k:
            b = indices[i, j]
            qr = real[f, b]
            w = values[i, j] * wp.sign(wp.dot(qr, qp))
            br = br + w * qr
            bd = bd + w * dual[f, b]
    return dq_to_transform(br, bd)


@wp.func
def dqs_blend_dense(
    values: wp.array2d(dtype=wp.float32),
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    f: int,
    i: int,
) -> wp.transform:
    pivot = int(0)  # noqa: UP018 (a Warp mutable local)
    wmax = float(-1.0)  # noqa: UP018 (a Warp mutable local)
    for b in range(values.shape[1]):
        w = values[i, b]
        if w > wmax:
            wmax = w
            pivot = b
    qp = real[f, pivot]
    br = wp.quat(0.0, 0.0, 0.0, 0.0)
    bd = wp.quat(0.0, 0.0, 0.0, 0.0)
    for b in range(values.shape[1]):
        w = values[i, b]
        if w != 0.0:
            qr = real[f, b]
            w = w * wp.sign(wp.dot(qr, qp))
            br = br + w * qr
            bd = bd + w * dual[f, b]
    return dq_to_transform(br, bd)


@wp.func
def dqs_blend(
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    f: int,
    i: int,
) -> wp.transform:
    """Blended rigid transform of point i at frame f by Kavan's DQS with FORMATS.md's
    hemisphere rule: bone j is flipped when ``dot(real_j, real_pivot) < 0``, pivot = the
    largest weight (the first on ties)."""
    if dense != 0:
        return dqs_blend_dense(values, real, dual, f, i)
    return dqs_blend_sparse(indices, values, real, dual, f, i)


@wp.func
def blend_scale(
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    scales: wp.array2d(dtype=wp.float32),
    f: int,
    i: int,
) -> float:
    """Weighted mean ``Σ w s_b / Σ w`` of the bones' uniform scales."""
    ws = float(0.0)  # noqa: UP018 (a Warp mutable local)
    wsum = float(0.0)  # noqa: UP018 (a Warp mutable local)
    if dense != 0:
        for b in range(values.shape[1]):
            w = values[i, b]
            ws = ws + w * scales[f, b]
            wsum = wsum + w
    else:
        k = values.shape[1]
        for j in range(MAX_INFLUENCES):
            if j < k:
                w = values[i, j]
                ws = ws + w * scales[f, indices[i, j]]
                wsum = wsum + w
    if wsum <= 0.0:
        return 1.0
    return ws / wsum


@wp.func
def lbs_blend(
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    bones: wp.array2d(dtype=wp.mat44),
    f: int,
    i: int,
) -> wp.mat44:
    """Blended matrix ``A = Σ w_b M_b`` of point i at frame f."""
    a = wp.mat44()
    if dense != 0:
        for b in range(values.shape[1]):
            w = values[i, b]
            if w != 0.0:
                a = a + w * bones[f, b]
        return a
    k = values.shape[1]
    for j in range(MAX_INFLUENCES):
        if j < k:
            a = a + values[i, j] * bones[f, indices[i, j]]
    return a


@wp.func
def linear_part(a: wp.mat44) -> wp.mat33:
    return wp.mat33(a[0, 0], a[0, 1], a[0, 2], a[1, 0], a[1, 1], a[1, 2], a[2, 0], a[2, 1], a[2, 2])


@wp.func
def givens(app: float, aqq: float, apq: float) -> wp.vec2:
    """(cos, sin) of the Jacobi rotation that zeroes ``a_pq`` (Numerical Recipes' form)."""
    if wp.abs(apq) < 1.0e-30:
        return wp.vec2(1.0, 0.0)
    theta = (aqq - app) / (2.0 * apq)
    t = 1.0 / (wp.abs(theta) + wp.sqrt(theta * theta + 1.0))
    if theta < 0.0:
        t = -t
    c = 1.0 / wp.sqrt(t * t + 1.0)
    return wp.vec2(c, t * c)


@wp.func
def sym_eig3(a: wp.mat33) -> wp.mat33:
    """Eigenvectors (columns) of a symmetric 3x3 matrix by cyclic Jacobi sweeps; the
    eigenvalues are the diagonal of ``Vᵀ A V``. (Warp's eig3/svd3 are approximate, about
    1e-3 relative, which is not float32 accuracy.)"""
    v = wp.identity(n=3, dtype=wp.float32)
    for _sweep in range(4):
        g = givens(a[0, 0], a[1, 1], a[0, 1])
        p = wp.mat33(g[0], g[1], 0.0, -g[1], g[0], 0.0, 0.0, 0.0, 1.0)
        a = wp.transpose(p) * a * p
        v = v * p
        g = givens(a[0, 0], a[2, 2], a[0, 2])
        p = wp.mat33(g[0], 0.0, g[1], 0.0, 1.0, 0.0, -g[1], 0.0, g[0])
        a = wp.transpose(p) * a * p
        v = v * p
        g = givens(a[1, 1], a[2, 2], a[1, 2])
        p = wp.mat33(1.0, 0.0, 0.0, 0.0, g[0], g[1], 0.0, -g[1], g[0])
        a = wp.transpose(p) * a * p
        v = v * p
    return v


@wp.func
def polar_rotation(a: wp.mat33) -> wp.mat33:
    """The rotation closest to ``a`` (its polar factor; ``U diag(1, 1, ±1) Vᵀ`` when
    det a < 0), from the eigenvectors of ``aᵀa`` for the two largest singular values."""
    ata = wp.transpose(a) * a
    vt = wp.transpose(sym_eig3(ata))
    d = wp.vec3(wp.dot(vt[0], ata * vt[0]), wp.dot(vt[1], ata * vt[1]), wp.dot(vt[2], ata * vt[2]))
    va = vt[0]
    vb = vt[1]
    if d[0] <= d[1] and d[0] <= d[2]:
        va = vt[1]
        vb = vt[2]
    elif d[1] <= d[2]:
        va = vt[2]
        vb = vt[0]
    if wp.determinant(wp.transpose(vt)) < 0.0:
        vb = -vb
    ua = wp.normalize(a * va)
    ub = a * vb
    ub = wp.normalize(ub - wp.dot(ub, ua) * ua)
    return wp.outer(ua, va) + wp.outer(ub, vb) + wp.outer(wp.cross(ua, ub), wp.cross(va, vb))


@wp.func
def sh_band2(d: wp.vec3) -> vec5:
    x = d[0]
    y = d[1]
    z = d[2]
    return vec5(
        1.0925484305920792 * x * y,
        -1.0925484305920792 * y * z,
        0.31539156525252005 * (2.0 * z * z - x * x - y * y),
        -1.0925484305920792 * x * z,
        0.5462742152960396 * (x * x - y * y),
    )


@wp.func
def sh_band3(d: wp.vec3) -> vec7:
    x = d[0]
    y = d[1]
    z = d[2]
    xx = x * x
    yy = y * y
    zz = z * z
    return vec7(
        -0.5900435899266435 * y * (3.0 * xx - yy),
        2.890611442640554 * x * y * z,
        -0.4570457994644658 * y * (4.0 * zz - xx - yy),
        0.3731763325901154 * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
        -0.4570457994644658 * x * (4.0 * zz - xx - yy),
        1.445305721320277 * z * (xx - yy),
        -0.5900435899266435 * x * (xx - 3.0 * yy),
    )


@wp.func
def sh_prepare2(sh: wp.array2d(dtype=wp.vec3), i: int, inv_t: mat55) -> mat53:
    """``Y_2(N_2)^-1 c_2`` for splat i: (5 directions, 3 channels)."""
    u = mat53()
    for j in range(5):
        u = u + wp.outer(inv_t[j], sh[i, 3 + j])
    return u


@wp.func
def sh_prepare3(sh: wp.array2d(dtype=wp.vec3), i: int, inv_t: mat77) -> mat73:
    """``Y_3(N_3)^-1 c_3`` for splat i: (7 directions, 3 channels)."""
    u = mat73()
    for j in range(7):
        u = u + wp.outer(inv_t[j], sh[i, 8 + j])
    return u


@wp.func
def sh_rotate(
    r: wp.mat33,
    degree: int,
    sh: wp.array2d(dtype=wp.vec3),
    i: int,
    u2: mat53,
    u3: mat73,
    dirs2: mat53,
    dirs3: mat73,
    out: wp.array3d(dtype=wp.vec3),
    f: int,
):
    """Write splat i's SH bands 1..degree rotated by ``r`` into ``out[f, i]``."""
    # Band 1: the basis is C1 * P d with P = [[0,-1,0],[0,0,1],[-1,0,0]], so D1 = P R Pᵀ.
    c0 = sh[i, 0]
    c1 = sh[i, 1]
    c2 = sh[i, 2]
    out[f, i, 0] = r[1, 1] * c0 - r[1, 2] * c1 + r[1, 0] * c2
    out[f, i, 1] = -r[2, 1] * c0 + r[2, 2] * c1 - r[2, 0] * c2
    out[f, i, 2] = r[0, 1] * c0 - r[0, 2] * c1 + r[0, 0] * c2
    if degree >= 2:
        b2 = mat53()
        for k in range(5):
            b2 = b2 + wp.outer(sh_band2(r * dirs2[k]), u2[k])
        for j in range(5):
            out[f, i, 3 + j] = b2[j]
    if degree >= 3:
        b3 = mat73()
        for k in range(7):
            b3 = b3 + wp.outer(sh_band3(r * dirs3[k]), u3[k])
        for j in range(7):
            out[f, i, 8 + j] = b3[j]


@wp.func
def chunk_and_point(tid: int, offset: int, count: int):
    """(frame chunk, splat index) of a thread; no integer division for chunk 0, the only
    chunk of a one-frame launch (a 2-D ``wp.tid()`` divides in 64 bits)."""
    if tid < count:
        return 0, offset + tid
    c = tid / count
    return c, offset + tid - c * count


# ---------------------------------------------------------------------------------------
# Kernels. Every kernel starts with (offset, count, frames_per_thread) and is launched over
# chunks * count threads: thread (c, t) handles splat offset + t and the frames
# [c * frames_per_thread, (c + 1) * frames_per_thread).
# ---------------------------------------------------------------------------------------


@wp.kernel
def dqs_splats(
    offset: int,
    count: int,
    frames_per_thread: int,
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    scales: wp.array2d(dtype=wp.float32),
    has_scale: int,
    means: wp.array(dtype=wp.vec3),
    rotations: wp.array(dtype=wp.vec4),
    log_scales: wp.array(dtype=wp.vec3),
    out_means: wp.array2d(dtype=wp.vec3),
    out_rotations: wp.array2d(dtype=wp.vec4),
    out_log_scales: wp.array2d(dtype=wp.vec3),
):
    """DQS of means and rotations; log-scales only when the bones scale (``has_scale``),
    as a rigid motion leaves them unchanged."""
    c, i = chunk_and_point(wp.tid(), offset, count)
    mu = means[i]
    q = load_wxyz(rotations[i])
    f0 = c * frames_per_thread
    for f in range(f0, wp.min(f0 + frames_per_thread, real.shape[0])):
        x = dqs_blend(indices, values, dense, real, dual, f, i)
        p = mu
        if has_scale != 0:
            s = blend_scale(indices, values, dense, scales, f, i)
            p = s * mu
            out_log_scales[f, i] = log_scales[i] + wp.vec3(wp.log(s))
        out_means[f, i] = wp.transform_point(x, p)
        out_rotations[f, i] = store_wxyz(wp.transform_get_rotation(x) * q)


@wp.kernel
def dqs_splats_sh(
    offset: int,
    count: int,
    frames_per_thread: int,
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    scales: wp.array2d(dtype=wp.float32),
    has_scale: int,
    means: wp.array(dtype=wp.vec3),
    rotations: wp.array(dtype=wp.vec4),
    log_scales: wp.array(dtype=wp.vec3),
    sh: wp.array2d(dtype=wp.vec3),
    degree: int,
    dirs2: mat53,
    dirs3: mat73,
    inv2_t: mat55,
    inv3_t: mat77,
    out_means: wp.array2d(dtype=wp.vec3),
    out_rotations: wp.array2d(dtype=wp.vec4),
    out_log_scales: wp.array2d(dtype=wp.vec3),
    out_sh: wp.array3d(dtype=wp.vec3),
):
    """:func:`dqs_splats` plus SH bands 1..degree (degree 1..3) turned with the splat."""
    c, i = chunk_and_point(wp.tid(), offset, count)
    mu = means[i]
    q = load_wxyz(rotations[i])
    u2 = mat53()
    u3 = mat73()
    if degree >= 2:
        u2 = sh_prepare2(sh, i, inv2_t)
    if degree >= 3:
        u3 = sh_prepare3(sh, i, inv3_t)
    f0 = c * frames_per_thread
    for f in range(f0, wp.min(f0 + frames_per_thread, real.shape[0])):
        x = dqs_blend(indices, values, dense, real, dual, f, i)
        r = wp.transform_get_rotation(x)
        p = mu
        if has_scale != 0:
            s = blend_scale(indices, values, dense, scales, f, i)
            p = s * mu
            out_log_scales[f, i] = log_scales[i] + wp.vec3(wp.log(s))
        out_means[f, i] = wp.transform_point(x, p)
        out_rotations[f, i] = store_wxyz(r * q)
        sh_rotate(wp.quat_to_matrix(r), degree, sh, i, u2, u3, dirs2, dirs3, out_sh, f)


@wp.kernel
def lbs_splats(
    offset: int,
    count: int,
    frames_per_thread: int,
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    bones: wp.array2d(dtype=wp.mat44),
    means: wp.array(dtype=wp.vec3),
    rotations: wp.array(dtype=wp.vec4),
    log_scales: wp.array(dtype=wp.vec3),
    sh: wp.array2d(dtype=wp.vec3),
    degree: int,
    dirs2: mat53,
    dirs3: mat73,
    inv2_t: mat55,
    inv3_t: mat77,
    out_means: wp.array2d(dtype=wp.vec3),
    out_rotations: wp.array2d(dtype=wp.vec4),
    out_log_scales: wp.array2d(dtype=wp.vec3),
    out_sh: wp.array3d(dtype=wp.vec3),
):
    """LBS: ``μ' = Aμ + t``, ``Σ' = A Σ Aᵀ`` re-decomposed (eig3) into a unit rotation and
    log-scales, SH bands 1..degree (0..3) rotated by the polar rotation of A."""
    c, i = chunk_and_point(wp.tid(), offset, count)
    mu = means[i]
    r0 = wp.quat_to_matrix(wp.normalize(load_wxyz(rotations[i])))
    s = log_scales[i]
    rs = r0 * wp.diag(wp.vec3(wp.exp(s[0]), wp.exp(s[1]), wp.exp(s[2])))
    u2 = mat53()
    u3 = mat73()
    if degree >= 2:
        u2 = sh_prepare2(sh, i, inv2_t)
    if degree >= 3:
        u3 = sh_prepare3(sh, i, inv3_t)
    f0 = c * frames_per_thread
    for f in range(f0, wp.min(f0 + frames_per_thread, bones.shape[0])):
        a4 = lbs_blend(indices, values, dense, bones, f, i)
        a = linear_part(a4)
        out_means[f, i] = a * mu + wp.vec3(a4[0, 3], a4[1, 3], a4[2, 3])
        b = a * rs
        cov = b * wp.transpose(b)
        evec = sym_eig3(cov)
        if wp.determinant(evec) < 0.0:
            evec = evec * wp.diag(wp.vec3(1.0, 1.0, -1.0))
        out_rotations[f, i] = store_wxyz(wp.normalize(wp.quat_from_matrix(evec)))
        # Scales from the eigenvectors: |Bᵀ v| is more accurate than sqrt(eigenvalue).
        bt = wp.transpose(b)
        vt = wp.transpose(evec)
        out_log_scales[f, i] = wp.vec3(
            wp.log(wp.max(wp.length(bt * vt[0]), 1.0e-30)),
            wp.log(wp.max(wp.length(bt * vt[1]), 1.0e-30)),
            wp.log(wp.max(wp.length(bt * vt[2]), 1.0e-30)),
        )
        if degree >= 1:
            sh_rotate(polar_rotation(a), degree, sh, i, u2, u3, dirs2, dirs3, out_sh, f)


@wp.kernel
def dqs_points(
    offset: int,
    count: int,
    frames_per_thread: int,
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    real: wp.array2d(dtype=wp.quat),
    dual: wp.array2d(dtype=wp.quat),
    scales: wp.array2d(dtype=wp.float32),
    has_scale: int,
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    has_normals: int,
    out_points: wp.array2d(dtype=wp.vec3),
    out_normals: wp.array2d(dtype=wp.vec3),
):
    """DQS of mesh vertices (scaled first when the bones scale) and optionally normals."""
    c, i = chunk_and_point(wp.tid(), offset, count)
    p = points[i]
    f0 = c * frames_per_thread
    for f in range(f0, wp.min(f0 + frames_per_thread, real.shape[0])):
        x = dqs_blend(indices, values, dense, real, dual, f, i)
        s = float(1.0)  # noqa: UP018 (a Warp mutable local)
        if has_scale != 0:
            s = blend_scale(indices, values, dense, scales, f, i)
        out_points[f, i] = wp.transform_point(x, s * p)
        if has_normals != 0:
            out_normals[f, i] = wp.transform_vector(x, normals[i])


@wp.kernel
def lbs_points(
    offset: int,
    count: int,
    frames_per_thread: int,
    indices: wp.array2d(dtype=wp.int32),
    values: wp.array2d(dtype=wp.float32),
    dense: int,
    bones: wp.array2d(dtype=wp.mat44),
    points: wp.array(dtype=wp.vec3),
    normals: wp.array(dtype=wp.vec3),
    has_normals: int,
    out_points: wp.array2d(dtype=wp.vec3),
    out_normals: wp.array2d(dtype=wp.vec3),
):
    """LBS of mesh vertices and normals (normals by the inverse transpose, renormalised)."""
    c, i = chunk_and_point(wp.tid(), offset, count)
    p = points[i]
    f0 = c * frames_per_thread
    for f in range(f0, wp.min(f0 + frames_per_thread, bones.shape[0])):
        a4 = lbs_blend(indices, values, dense, bones, f, i)
        a = linear_part(a4)
        out_points[f, i] = a * p + wp.vec3(a4[0, 3], a4[1, 3], a4[2, 3])
        if has_normals != 0:
            out_normals[f, i] = wp.normalize(wp.transpose(wp.inverse(a)) * normals[i])


# ---------------------------------------------------------------------------------------
# Host side
# ---------------------------------------------------------------------------------------


def dqs_tables(transforms: np.ndarray, tol: float = 1e-3) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(F, 52, 4, 4) bone transforms ``[s R | t]`` (rigid times a uniform scale s > 0) ->
    ``real``, ``dual`` (F, 52, 4) float32 unit dual quaternions of ``[R | t]`` in Warp's
    x, y, z, w order, and ``scales`` (F, 52) float32. Computed in float64 (52·F tiny).
    Raises ``ValueError`` if a linear part is not a rotation times a uniform scale
    (relative tolerance ``tol``)."""
    m = np.asarray(transforms, dtype=np.float64)
    lin = m[..., :3, :3]
    det = np.linalg.det(lin)
    if not (det > 0).all():
        raise ValueError("a bone transform is a reflection or singular (det <= 0)")
    s = np.cbrt(det)
    rot = lin / s[..., None, None]
    if np.abs(rot @ np.swapaxes(rot, -1, -2) - np.eye(3)).max(initial=0.0) > tol:
        raise ValueError("a bone transform is not rigid (a rotation times a uniform scale)")
    rigid = m.copy()
    rigid[..., :3, :3] = rot
    dq = dual_from_matrix(rigid)
    real = np.ascontiguousarray(wxyz_to_xyzw(dq[..., :4]), dtype=np.float32)
    dual = np.ascontiguousarray(wxyz_to_xyzw(dq[..., 4:]), dtype=np.float32)
    return real, dual, s.astype(np.float32)


def is_torch(x: Any) -> bool:
    """Whether ``x`` is a torch tensor (without importing torch)."""
    return type(x).__module__.startswith("torch")


def as_warp(x: Any, dtype: Any, device: str, writable: bool = False) -> wp.array:
    """View a numpy array or torch tensor as a Warp array on ``device``: no copy when it is
    already float32 (int32 for ``wp.int32``), C-contiguous and on that device; otherwise
    one converted copy, which ``writable`` (an output) refuses with ``ValueError``."""
    integer = dtype is wp.int32  # every other array of these kernels is float32-based
    if is_torch(x):
        import torch

        y = x.detach().to(device=device, dtype=torch.int32 if integer else torch.float32).contiguous()
        if writable and y.data_ptr() != x.data_ptr():
            raise ValueError(f"output tensor must be {y.dtype}, contiguous and on {device}")
        return wp.from_torch(y, dtype=dtype)
    y = np.ascontiguousarray(x, dtype=np.int32 if integer else np.float32)
    if wp.get_device(device).is_cpu:
        if writable and (y is not x and not np.shares_memory(x, y)):
            raise ValueError("output array must be float32 and C-contiguous")
        return wp.array(y, dtype=dtype, device=device, copy=False)
    if writable:
        raise ValueError(f"a numpy output cannot be written on {device}; pass a torch tensor")
    return wp.array(y, dtype=dtype, device=device)


_PLACEHOLDERS: dict[tuple, wp.array] = {}


def placeholder(dtype: Any, ndim: int, device: str) -> wp.array:
    """A one-element array standing in for an argument the kernel will not touch."""
    key = (dtype, ndim, str(wp.get_device(device)))
    if key not in _PLACEHOLDERS:
        _PLACEHOLDERS[key] = wp.zeros((1,) * ndim, dtype=dtype, device=device)
    return _PLACEHOLDERS[key]


def sh_constants() -> list:
    """Kernel arguments ``dirs2, dirs3, inv2_t, inv3_t`` of the closed-form SH rotation."""
    return [SH_DIRS2, SH_DIRS3, SH_INV2_T, SH_INV3_T]


_POOL: dict[int, ThreadPoolExecutor] = {}


def cpu_threads() -> int:
    """Threads used for CPU launches: ``SPLATRIG_CPU_THREADS`` or the core count."""
    return max(1, int(os.environ.get("SPLATRIG_CPU_THREADS", os.cpu_count() or 1)))


def launch(
    kernel: wp.Kernel,
    num_points: int,
    num_frames: int,
    inputs: list,
    device: str,
    frames_per_thread: int | None = None,
    stream: wp.Stream | None = None,
) -> None:
    """Launch one of this module's kernels over ``num_points`` points and ``num_frames``
    frames. ``inputs`` are the kernel arguments after ``(offset, count, frames_per_thread)``.

    On CUDA: one launch of ``ceil(F / frames_per_thread) * N`` threads
    (``frames_per_thread`` defaults to 4). On the CPU: each thread covers all frames and
    the point range is split over :func:`cpu_threads` concurrent launches.
    """
    if num_points == 0 or num_frames == 0:
        return
    dev = wp.get_device(device)
    if dev.is_cuda:
        fpt = max(1, min(frames_per_thread or 4, num_frames))
        chunks = -(-num_frames // fpt)
        wp.launch(
            kernel, dim=chunks * num_points, inputs=[0, num_points, fpt, *inputs], device=dev, stream=stream
        )
        return
    fpt = num_frames if frames_per_thread is None else max(1, min(frames_per_thread, num_frames))
    chunks = -(-num_frames // fpt)
    parts = min(cpu_threads(), max(1, num_points // 16384))
    if parts == 1:
        wp.launch(kernel, dim=chunks * num_points, inputs=[0, num_points, fpt, *inputs], device=dev)
        return
    wp.load_module(kernel.module, device=dev)  # compile once, before the threads race to it
    bounds = np.linspace(0, num_points, parts + 1).astype(int)
    pool = _POOL.get(parts)
    if pool is None:
        pool = _POOL[parts] = ThreadPoolExecutor(max_workers=parts, thread_name_prefix="splatrig-skin")

    def run(p: int) -> None:
        lo, hi = int(bounds[p]), int(bounds[p + 1])
        wp.launch(kernel, dim=chunks * (hi - lo), inputs=[lo, hi - lo, fpt, *inputs], device=dev)

    for fut in [pool.submit(run, p) for p in range(parts)]:
        fut.result()
