"""Real spherical harmonics of the 3DGS PLY, and their rotation (bands 1-3).

Basis and signs follow the INRIA 3DGS renderer (see ``FORMATS.md``): for a unit view
direction ``d = (x, y, z)`` the degree-1 terms are ``-C1*y, +C1*z, -C1*x``, and within a
band the coefficients run ``m = -l..l``. Coefficients live in **world space**, so when a
splat turns by a rotation ``R`` its colour must turn with it:
``colour'(d) = colour(Rᵀ d)``. With ``Y_l(d)`` the (2l+1) basis values of band ``l``, the
rotated coefficients are ``c'_l = D_l(R) c_l`` where ``Y_l(R d) = D_l(R) Y_l(d)``.

Closed form used here (and mirrored in the Warp kernel): band 1 is a signed axis
permutation ``D_1 = P R Pᵀ``; for bands 2 and 3, ``D_l(R) = Y_l(R N_l) Y_l(N_l)⁻¹`` with
``N_l`` a fixed set of 2l+1 unit directions (the columns of ``Y_l(N_l)`` are the basis
at those directions; the inverse is a constant). It is exact, because band l is closed
under rotation; the slow least-squares fit in :mod:`splatrig.kernels.reference` checks it.

Shapes: ``sh_rest`` is (N, K, 3), K = (degree+1)² − 1, band-major with the colour channel
innermost, as in :class:`splatrig.gaussians.Gaussians`.
"""

from __future__ import annotations

import numpy as np

from .gaussians import SH_C0, SH_REST_PER_DEGREE

SH_C1 = 0.4886025119029199
SH_C2 = (
    1.0925484305920792,
    -1.0925484305920792,
    0.31539156525252005,
    -1.0925484305920792,
    0.5462742152960396,
)
SH_C3 = (
    -0.5900435899266435,
    2.890611442640554,
    -0.4570457994644658,
    0.3731763325901154,
    -0.4570457994644658,
    1.445305721320277,
    -0.5900435899266435,
)

#: First index in ``sh_rest`` of bands 1, 2, 3 (band l spans ``l² − 1 .. (l+1)² − 2``).
BAND_START = {1: 0, 2: 3, 3: 8}

#: The band-1 basis as a matrix on directions: ``Y_1(d) = C1 * P1 @ d``.
P1 = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])


def num_rest(degree: int) -> int:
    """Number K of higher-order coefficients per channel for an SH degree 0..3."""
    return SH_REST_PER_DEGREE[degree]


def degree_of(num_rest_coeffs: int) -> int:
    """SH degree for K = 0, 3, 8 or 15 higher-order coefficients (KeyError otherwise)."""
    return {k: d for d, k in SH_REST_PER_DEGREE.items()}[num_rest_coeffs]


def band_basis(dirs: np.ndarray, band: int) -> np.ndarray:
    """(..., 3) unit directions -> (..., 2l+1) values of the SH basis of band 1, 2 or 3."""
    x, y, z = np.moveaxis(np.asarray(dirs, dtype=np.float64), -1, 0)
    if band == 1:
        cols = [-SH_C1 * y, SH_C1 * z, -SH_C1 * x]
    elif band == 2:
        xx, yy, zz = x * x, y * y, z * z
        cols = [
            SH_C2[0] * x * y,
            SH_C2[1] * y * z,
            SH_C2[2] * (2.0 * zz - xx - yy),
            SH_C2[3] * x * z,
            SH_C2[4] * (xx - yy),
        ]
    elif band == 3:
        xx, yy, zz = x * x, y * y, z * z
        cols = [
            SH_C3[0] * y * (3.0 * xx - yy),
            SH_C3[1] * x * y * z,
            SH_C3[2] * y * (4.0 * zz - xx - yy),
            SH_C3[3] * z * (2.0 * zz - 3.0 * xx - 3.0 * yy),
            SH_C3[4] * x * (4.0 * zz - xx - yy),
            SH_C3[5] * z * (xx - yy),
            SH_C3[6] * x * (xx - 3.0 * yy),
        ]
    else:
        raise ValueError(f"band must be 1, 2 or 3, not {band}")
    return np.stack(cols, axis=-1)


def basis(dirs: np.ndarray, degree: int) -> np.ndarray:
    """(..., 3) unit directions -> (..., (degree+1)²) basis values, DC first."""
    dirs = np.asarray(dirs, dtype=np.float64)
    parts = [np.full(dirs.shape[:-1] + (1,), SH_C0)]
    parts += [band_basis(dirs, band) for band in range(1, degree + 1)]
    return np.concatenate(parts, axis=-1)


def eval_colour(sh_dc: np.ndarray, sh_rest: np.ndarray, dirs: np.ndarray) -> np.ndarray:
    """Colour of splats seen along view directions, before clamping.

    ``sh_dc`` (N, 3), ``sh_rest`` (N, K, 3), ``dirs`` (N, 3) unit vectors from the camera
    to the splat -> (N, 3) RGB ``0.5 + Σ coeff · basis`` (the renderer then clamps at 0).
    """
    coeffs = np.concatenate([np.asarray(sh_dc)[:, None, :], np.asarray(sh_rest)], axis=1)
    y = basis(dirs, degree_of(coeffs.shape[1] - 1))
    return 0.5 + np.einsum("nk,nkc->nc", y, coeffs)


def _sample_directions(band: int, seed: int = 7, tries: int = 256) -> np.ndarray:
    """A fixed, well-conditioned set of 2l+1 unit directions for band 2 or 3."""
    rng = np.random.default_rng(seed)
    best, best_cond = None, np.inf
    for _ in range(tries):
        d = rng.normal(size=(2 * band + 1, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        cond = np.linalg.cond(band_basis(d, band))
        if cond < best_cond:
            best, best_cond = d, cond
    return best


#: Sample directions ``N_l`` (2l+1, 3) and the constant inverses ``Y_l(N_l)⁻¹`` (2l+1, 2l+1)
#: whose rows index the directions, for bands 2 and 3.
SAMPLE_DIRS = {band: _sample_directions(band) for band in (2, 3)}
SAMPLE_INV = {band: np.linalg.inv(band_basis(SAMPLE_DIRS[band], band).T) for band in (2, 3)}


def band_rotation(rotation: np.ndarray, band: int) -> np.ndarray:
    """(..., 3, 3) rotation matrices -> (..., 2l+1, 2l+1) matrices ``D_l`` with
    ``c'_l = D_l @ c_l`` (closed form, see the module docstring)."""
    r = np.asarray(rotation, dtype=np.float64)
    if band == 1:
        return P1 @ r @ P1.T
    turned = np.einsum("...ij,kj->...ki", r, SAMPLE_DIRS[band])  # (..., 2l+1 dirs, 3)
    return np.swapaxes(band_basis(turned, band), -1, -2) @ SAMPLE_INV[band]


def rotate_sh(sh_rest: np.ndarray, rotation: np.ndarray) -> np.ndarray:
    """Rotate (N, K, 3) SH coefficients by (N, 3, 3) or (3, 3) rotations -> (N, K, 3)."""
    sh_rest = np.asarray(sh_rest)
    out = np.empty_like(sh_rest)
    for band in range(1, degree_of(sh_rest.shape[1]) + 1):
        lo = BAND_START[band]
        sl = slice(lo, lo + 2 * band + 1)
        out[:, sl] = band_rotation(rotation, band) @ sh_rest[:, sl]
    return out
