"""Warp skinning kernels against the numpy reference, plus rigidity, SH and API checks."""

import numpy as np
import pytest
from splatrig.kernels import reference as ref

from splatrig import quaternion as Q
from splatrig import sh
from splatrig.errors import SplatrigError
from splatrig.gaussians import Gaussians
from splatrig.skeleton import NUM_BONES
from splatrig.skinning import SkinnedFrames, as_weights, skin, skin_frames, skin_points


def _has_cuda() -> bool:
    import warp as wp

    return wp.get_cuda_device_count() > 0


DEVICES = ["cpu", pytest.param("cuda", marks=pytest.mark.skipif(not _has_cuda(), reason="no CUDA device"))]


def _transforms(rng, frames: int, spread: float = 1.0) -> np.ndarray:
    """(F, 52, 4, 4) random rigid transforms (rotations up to ``spread`` · π)."""
    axis = rng.normal(size=(frames, NUM_BONES, 3))
    angle = rng.uniform(-np.pi, np.pi, (frames, NUM_BONES)) * spread
    m = np.tile(np.eye(4), (frames, NUM_BONES, 1, 1))
    m[..., :3, :3] = Q.to_matrix(Q.from_axis_angle(axis, angle))
    m[..., :3, 3] = rng.normal(size=(frames, NUM_BONES, 3))
    return m.astype(np.float32)


def _splats(rng, n: int, degree: int = 3) -> Gaussians:
    return Gaussians(
        means=rng.normal(size=(n, 3)).astype(np.float32),
        rotations=(rng.normal(size=(n, 4)) * rng.uniform(0.5, 2.0, (n, 1))).astype(np.float32),
        log_scales=rng.uniform(-4.0, -1.0, (n, 3)).astype(np.float32),
        opacity_logits=rng.normal(size=n).astype(np.float32),
        sh_dc=rng.normal(size=(n, 3)).astype(np.float32),
        sh_rest=rng.normal(size=(n, sh.num_rest(degree), 3)).astype(np.float32),
    )


def _weights(rng, n: int, k):
    """Sparse (indices, values) with k influences (some padded with zero weight) or dense."""
    if k == "dense":
        w = rng.random((n, NUM_BONES)) ** 4  # weight spread over all 52 bones
        w[rng.random((n, NUM_BONES)) < 0.3] = 0.0
        w[:, 0] += 1e-3
        return (w / w.sum(1, keepdims=True)).astype(np.float32)
    idx = np.stack([rng.permutation(NUM_BONES)[:k] for _ in range(n)]).astype(np.int32)
    val = rng.random((n, k))
    if k > 1:
        val[rng.random((n, k)) < 0.1] = 0.0
        val[:, 0] += 1e-3
    return idx, (val / val.sum(1, keepdims=True)).astype(np.float32)


def _sparse(weights):
    return ref.dense_to_sparse(weights) if isinstance(weights, np.ndarray) else weights


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("k", [1, 4, 8, "dense"])
def test_dqs_matches_reference(device, k):
    rng = np.random.default_rng({1: 1, 4: 4, 8: 8, "dense": 52}[k])
    g = _splats(rng, 600)
    w = _weights(rng, 600, k)
    t = _transforms(rng, 3)
    got = skin_frames(g.means, g.rotations, w, t, sh_rest=g.sh_rest, device=device)
    want = ref.dqs_splats(g.means, g.rotations, g.log_scales, g.sh_rest, *_sparse(w), t)
    assert got.log_scales is None  # rigid bones: scales unchanged
    np.testing.assert_allclose(got.means, want["means"], atol=2e-5)
    np.testing.assert_allclose(got.rotations, want["rotations"], atol=2e-6 * 8)
    np.testing.assert_allclose(got.sh_rest, want["sh_rest"], atol=5e-5)


def test_dqs_hemisphere_rule_handles_antipodal_bones():
    # Bones 3 and 7 turn 179° and 181° about one axis: as unit quaternions with w >= 0 they
    # are nearly antipodal, and a blend without the hemisphere flip would collapse.
    t = np.tile(np.eye(4, dtype=np.float32), (1, NUM_BONES, 1, 1))
    axis = np.array([0.3, 0.9, -0.3])
    for bone, deg in ((3, 179.0), (7, 181.0)):
        t[0, bone, :3, :3] = Q.to_matrix(Q.from_axis_angle(axis, np.radians(deg)))
    q3, q7 = Q.from_matrix(t[0, [3, 7], :3, :3].astype(np.float64))
    assert np.dot(q3, q7) < -0.99
    rng = np.random.default_rng(5)
    g = _splats(rng, 200, degree=0)
    idx = np.tile(np.array([[7, 3]], np.int32), (200, 1))
    val = np.tile(np.array([[0.4, 0.6]], np.float32), (200, 1))
    got = skin_frames(g.means, g.rotations, (idx, val), t)
    want = ref.dqs_splats(g.means, g.rotations, g.log_scales, g.sh_rest, idx, val, t)
    np.testing.assert_allclose(got.means, want["means"], atol=1e-5)
    # Independent of the reference: the blend is the 0.6 · 179° + 0.4 · 181° turn.
    r = Q.to_matrix(Q.from_axis_angle(axis, np.radians(179.8)))
    np.testing.assert_allclose(got.means[0], g.means @ r.T, atol=1e-4)


@pytest.mark.parametrize("method", ["dqs", "lbs"])
@pytest.mark.parametrize("k", [1, 4])
def test_one_hot_weights_are_an_exact_rigid_motion(method, k):
    rng = np.random.default_rng(11)
    n = 300
    g = _splats(rng, n)
    t = _transforms(rng, 1)[0]
    bone = rng.integers(0, NUM_BONES, n)
    idx = np.concatenate([bone[:, None], rng.integers(0, NUM_BONES, (n, k - 1))], 1).astype(np.int32)
    val = np.zeros((n, k), np.float32)
    val[:, 0] = 1.0
    out = skin(g, (idx, val), t, method=method)
    m = t[bone].astype(np.float64)
    np.testing.assert_allclose(
        out.means, np.einsum("nij,nj->ni", m[:, :3, :3], g.means) + m[:, :3, 3], atol=1e-5
    )
    cov = np.einsum("nij,njk,nlk->nil", m[:, :3, :3], ref.covariance(g.rotations, g.log_scales), m[:, :3, :3])
    got_cov = ref.covariance(out.rotations, out.log_scales)
    np.testing.assert_allclose(got_cov, cov, atol=1e-6 * np.abs(cov).max())
    if method == "dqs":
        assert out.log_scales is g.log_scales
        qb = Q.from_matrix(m[:, :3, :3])
        want = Q.multiply(qb, g.rotations.astype(np.float64))
        sign = np.sign((want * out.rotations).sum(1, keepdims=True))
        np.testing.assert_allclose(out.rotations, sign * want, atol=1e-5)
    # SH: the colour seen along R d equals the original colour seen along d.
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    before = sh.eval_colour(g.sh_dc, g.sh_rest, d)
    after = sh.eval_colour(out.sh_dc, out.sh_rest, np.einsum("nij,nj->ni", m[:, :3, :3], d))
    np.testing.assert_allclose(after, before, atol=1e-4)


@pytest.mark.parametrize("degree", [1, 2, 3])
def test_view_dependent_colour_turns_with_the_body(degree):
    rng = np.random.default_rng(degree)
    g = _splats(rng, 100, degree)
    t = np.tile(np.eye(4, dtype=np.float32), (NUM_BONES, 1, 1))
    r = Q.to_matrix(Q.from_axis_angle(np.array([1.0, 2.0, 0.5]), 1.1))
    t[:, :3, :3] = r
    w = _weights(rng, 100, 4)
    d = rng.normal(size=(100, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    out = skin(g, w, t)
    before = sh.eval_colour(g.sh_dc, g.sh_rest, d)
    np.testing.assert_allclose(sh.eval_colour(out.sh_dc, out.sh_rest, d @ r.T), before, atol=1e-4)
    unrotated = skin(g, w, t, rotate_sh=False)
    assert unrotated.sh_rest is g.sh_rest
    assert np.abs(sh.eval_colour(g.sh_dc, g.sh_rest, d @ r.T) - before).max() > 0.05


@pytest.mark.parametrize("device", DEVICES)
@pytest.mark.parametrize("k", [4, "dense"])
def test_lbs_covariance_is_a_sigma_a_transpose(device, k):
    rng = np.random.default_rng(21)
    g = _splats(rng, 500)
    w = _weights(rng, 500, k)
    t = _transforms(rng, 2, spread=0.3)  # neighbouring-bone-like rotations: A far from singular
    t[..., :3, :3] *= rng.uniform(0.7, 1.3, (2, NUM_BONES, 3, 1)).astype(np.float32)  # LBS takes affine
    got = skin_frames(
        g.means, g.rotations, w, t, log_scales=g.log_scales, sh_rest=g.sh_rest, method="lbs", device=device
    )
    want = ref.lbs_splats(g.means, g.rotations, g.log_scales, g.sh_rest, *_sparse(w), t)
    np.testing.assert_allclose(got.means, want["means"], atol=2e-5)
    cov = ref.covariance(got.rotations, got.log_scales)
    scale = np.abs(want["covariances"]).max(axis=(-1, -2), keepdims=True)
    np.testing.assert_allclose(cov / scale, want["covariances"] / scale, atol=2e-5)
    np.testing.assert_allclose(np.linalg.norm(got.rotations, axis=-1), 1.0, atol=1e-5)
    np.testing.assert_allclose(got.sh_rest, want["sh_rest"], atol=5e-4)


@pytest.mark.parametrize("device", DEVICES)
def test_batched_frames_equal_one_frame_at_a_time(device):
    rng = np.random.default_rng(31)
    g = _splats(rng, 400, degree=2)
    w = _weights(rng, 400, 4)
    t = _transforms(rng, 5)
    per_frame = [skin(g, w, t[f], device=device) for f in range(5)]
    for fpt in (1, 2, 5):
        batch = skin_frames(
            g.means, g.rotations, w, t, sh_rest=g.sh_rest, device=device, frames_per_thread=fpt
        )
        for f, one in enumerate(per_frame):
            np.testing.assert_array_equal(batch.means[f], one.means)
            np.testing.assert_array_equal(batch.rotations[f], one.rotations)
            np.testing.assert_array_equal(batch.sh_rest[f], one.sh_rest)


def test_cpu_threads_split_the_range_without_changing_results(monkeypatch):
    rng = np.random.default_rng(41)
    n = 70_000  # above the split threshold
    g = _splats(rng, n, degree=0)
    w = _weights(rng, n, 4)
    t = _transforms(rng, 2)
    monkeypatch.setenv("SPLATRIG_CPU_THREADS", "1")
    one = skin_frames(g.means, g.rotations, w, t)
    monkeypatch.setenv("SPLATRIG_CPU_THREADS", "3")
    three = skin_frames(g.means, g.rotations, w, t)
    np.testing.assert_array_equal(one.means, three.means)
    np.testing.assert_array_equal(one.rotations, three.rotations)


@pytest.mark.parametrize("method", ["dqs", "lbs"])
@pytest.mark.parametrize("device", DEVICES)
def test_points_and_normals_match_reference(method, device):
    rng = np.random.default_rng(51)
    p = rng.normal(size=(300, 3)).astype(np.float32)
    nrm = rng.normal(size=(300, 3))
    nrm = (nrm / np.linalg.norm(nrm, axis=1, keepdims=True)).astype(np.float32)
    w = _weights(rng, 300, 8)
    t = _transforms(rng, 2, spread=0.3)
    fn = ref.dqs_points if method == "dqs" else ref.lbs_points
    want_p, want_n = fn(p, nrm, *w, t)
    got_p, got_n = skin_points(p, w, t, normals=nrm, method=method, device=device)
    np.testing.assert_allclose(got_p, want_p, atol=2e-5)
    np.testing.assert_allclose(got_n, want_n, atol=2e-5)
    single = skin_points(p, w, t[1], method=method, device=device)  # one table, no normals
    np.testing.assert_allclose(single, want_p[1], atol=2e-5)


def test_dqs_blends_uniform_bone_scale():
    rng = np.random.default_rng(61)
    g = _splats(rng, 300)
    w = _weights(rng, 300, 4)
    t = _transforms(rng, 1)
    t[..., :3, :3] *= rng.uniform(0.5, 2.0, (1, NUM_BONES, 1, 1)).astype(np.float32)
    got = skin_frames(g.means, g.rotations, w, t, log_scales=g.log_scales)
    want = ref.dqs_splats(g.means, g.rotations, g.log_scales, g.sh_rest, *w, t)
    np.testing.assert_allclose(got.means, want["means"], atol=3e-5)
    np.testing.assert_allclose(got.log_scales, want["log_scales"], atol=1e-5)
    # One-hot: exactly M applied, scales multiplied by s.
    one = skin(g, (w[0][:, :1], np.ones((300, 1), np.float32)), t[0])
    m = t[0, w[0][:, 0]].astype(np.float64)
    np.testing.assert_allclose(
        one.means, np.einsum("nij,nj->ni", m[:, :3, :3], g.means) + m[:, :3, 3], atol=2e-5
    )
    s = np.cbrt(np.linalg.det(m[:, :3, :3]))
    np.testing.assert_allclose(one.log_scales, g.log_scales + np.log(s)[:, None], atol=1e-5)


def test_torch_inputs_and_preallocated_outputs():
    torch = pytest.importorskip("torch")
    rng = np.random.default_rng(71)
    g = _splats(rng, 256, degree=1)
    idx, val = _weights(rng, 256, 4)
    t = _transforms(rng, 2)
    want = skin_frames(g.means, g.rotations, (idx, val), t, sh_rest=g.sh_rest)
    out = SkinnedFrames(
        means=torch.zeros(2, 256, 3), rotations=torch.zeros(2, 256, 4), sh_rest=torch.zeros(2, 256, 3, 3)
    )
    tt = [torch.from_numpy(a) for a in (g.means, g.rotations, idx, val, t, g.sh_rest)]
    got = skin_frames(tt[0], tt[1], (tt[2], tt[3]), tt[4], sh_rest=tt[5], out=out)
    assert got.means is out.means and got.sh_rest is out.sh_rest
    np.testing.assert_array_equal(out.means.numpy(), want.means)
    np.testing.assert_array_equal(out.rotations.numpy(), want.rotations)
    np.testing.assert_array_equal(out.sh_rest.numpy(), want.sh_rest)


@pytest.mark.skipif(not _has_cuda(), reason="no CUDA device")
@pytest.mark.parametrize("method", ["dqs", "lbs"])
def test_torch_cuda_tensors_match_cpu(method):
    torch = pytest.importorskip("torch")
    if not torch.cuda.is_available():
        pytest.skip("torch has no CUDA")
    rng = np.random.default_rng(72)
    g = _splats(rng, 2000, degree=3)
    w = _weights(rng, 2000, 4)
    t = _transforms(rng, 3, spread=0.3)
    fn = ref.dqs_splats if method == "dqs" else ref.lbs_splats
    want = fn(g.means, g.rotations, g.log_scales, g.sh_rest, *w, t)
    cuda = [torch.from_numpy(a).cuda() for a in (g.means, g.rotations, *w, t, g.log_scales, g.sh_rest)]
    got = skin_frames(
        cuda[0],
        cuda[1],
        (cuda[2], cuda[3]),
        cuda[4],
        log_scales=cuda[5],
        sh_rest=cuda[6],
        method=method,
        device="cuda",
    )
    assert got.means.is_cuda and got.sh_rest.is_cuda
    np.testing.assert_allclose(got.means.cpu().numpy(), want["means"], atol=2e-5)
    np.testing.assert_allclose(got.sh_rest.cpu().numpy(), want["sh_rest"], atol=5e-4)
    if method == "dqs":
        np.testing.assert_allclose(got.rotations.cpu().numpy(), want["rotations"], atol=2e-5)


def test_numpy_inputs_are_shared_not_copied():
    import warp as wp
    from splatrig.kernels.skinning import as_warp

    a = np.zeros((10, 3), np.float32)
    assert as_warp(a, wp.vec3, "cpu").ptr == a.ctypes.data
    with pytest.raises(ValueError):
        as_warp(np.zeros((10, 3)), wp.vec3, "cpu", writable=True)  # float64 would be a copy


def test_bad_inputs_raise_splatrig_error():
    rng = np.random.default_rng(81)
    g = _splats(rng, 10, degree=0)
    idx, val = _weights(rng, 10, 4)
    t = _transforms(rng, 1)[0]
    bad_idx = idx.copy()
    bad_idx[0, 0] = 52
    cases = [
        ((bad_idx, val), t, "dqs"),
        ((idx, -val), t, "dqs"),
        ((idx[:5], val[:5]), t, "dqs"),
        ((idx, np.zeros_like(val)), t, "dqs"),
        (np.ones((10, 51), np.float32), t, "dqs"),
        ((np.zeros((10, 9), np.int32), np.ones((10, 9), np.float32)), t, "dqs"),
        ((idx, val), t[:51], "dqs"),
        ((idx, val), t * np.array([1, 2, 1, 1], np.float32)[:, None], "dqs"),  # not rigid
        ((idx, val), np.full_like(t, np.nan), "lbs"),
        ((idx, val), t, "blend"),
    ]
    for weights, transforms, method in cases:
        with pytest.raises(SplatrigError):
            skin(g, weights, transforms, method=method)
    assert as_weights((idx, val)).num_points == 10
