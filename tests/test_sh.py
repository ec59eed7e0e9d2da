import numpy as np
import pytest
from splatrig.kernels import reference

from splatrig import quaternion as Q
from splatrig import sh


def _unit(rng: np.random.Generator, n: int) -> np.ndarray:
    d = rng.normal(size=(n, 3))
    return d / np.linalg.norm(d, axis=1, keepdims=True)


def _rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    return Q.to_matrix(Q.normalize(rng.normal(size=(n, 4))))


def test_degree_one_follows_the_ply_convention():
    # FORMATS.md: the degree-1 terms evaluate as -C1*y, +C1*z, -C1*x (C1 = 0.4886...).
    rng = np.random.default_rng(0)
    d = _unit(rng, 20)
    dc = rng.normal(size=(20, 3))
    rest = rng.normal(size=(20, 3, 3))
    c1 = 0.4886025119029199
    x, y, z = d[:, :1], d[:, 1:2], d[:, 2:]
    expected = (
        0.5 + 0.28209479177387814 * dc - c1 * y * rest[:, 0] + c1 * z * rest[:, 1] - c1 * x * rest[:, 2]
    )
    np.testing.assert_allclose(sh.eval_colour(dc, rest, d), expected, atol=1e-12)


def test_basis_is_orthonormal_on_the_sphere():
    # Monte-Carlo Gram matrix of all 16 basis functions: 4π E[Y Yᵀ] = I.
    d = _unit(np.random.default_rng(1), 400_000)
    y = sh.basis(d, 3)
    gram = 4 * np.pi * (y.T @ y) / len(d)
    np.testing.assert_allclose(gram, np.eye(16), atol=0.02)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_rotated_colour_seen_from_rotated_direction_is_unchanged(degree):
    rng = np.random.default_rng(degree)
    n = 50
    r = _rotations(rng, n)
    dc = rng.normal(size=(n, 3))
    rest = rng.normal(size=(n, sh.num_rest(degree), 3))
    d = _unit(rng, n)
    before = sh.eval_colour(dc, rest, d)
    after = sh.eval_colour(dc, sh.rotate_sh(rest, r), np.einsum("nij,nj->ni", r, d))
    np.testing.assert_allclose(after, before, atol=1e-10)
    # ... and the colour does change when the SH are not rotated.
    assert np.abs(sh.eval_colour(dc, rest, np.einsum("nij,nj->ni", r, d)) - before).max() > 0.1


@pytest.mark.parametrize("band", [1, 2, 3])
def test_band_rotations_are_an_orthogonal_representation(band):
    rng = np.random.default_rng(10 + band)
    a, b = _rotations(rng, 2)
    da, db = sh.band_rotation(a, band), sh.band_rotation(b, band)
    np.testing.assert_allclose(da @ da.T, np.eye(2 * band + 1), atol=1e-10)
    np.testing.assert_allclose(sh.band_rotation(a @ b, band), da @ db, atol=1e-10)
    np.testing.assert_allclose(sh.band_rotation(np.eye(3), band), np.eye(2 * band + 1), atol=1e-12)


def test_closed_form_matches_least_squares_reference():
    rng = np.random.default_rng(3)
    r = _rotations(rng, 30)
    rest = rng.normal(size=(30, 15, 3))
    np.testing.assert_allclose(sh.rotate_sh(rest, r), reference.rotate_sh_lstsq(rest, r[None])[0], atol=1e-9)


def test_degree_zero_has_nothing_to_rotate():
    rest = np.zeros((4, 0, 3))
    assert sh.rotate_sh(rest, np.eye(3)).shape == (4, 0, 3)
    assert sh.num_rest(3) == 15 and sh.degree_of(8) == 2
