"""Kabsch / Umeyama (facespace.geometry.rigid.kabsch) and the transforms built on it."""
import numpy as np
import pytest

from facespace.geometry.rigid import kabsch, rotation_matrix, similarity_from_points


def _random_rotation(rng):
    return rotation_matrix(rng.normal(size=3) * 1.5)


def _reference_rigid(src, dst):
    """Independent batched Kabsch (the formula the recognition and RANSAC code used before they
    shared :func:`kabsch`): (N, K, 3), (N, K, 3) -> R (N, 3, 3), t (N, 3)."""
    ms, md = src.mean(1, keepdims=True), dst.mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", dst - md, src - ms)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[:, :, 2] *= d[:, None]
    r = u @ vt
    return r, md[:, 0] - np.einsum("nij,nj->ni", r, ms[:, 0])


def test_recovers_a_known_similarity_exactly(rng):
    src = rng.normal(size=(40, 3)) * 30
    rot, t, s = _random_rotation(rng), rng.normal(size=3) * 10, 1.37
    dst = s * src @ rot.T + t
    r, tt, ss = kabsch(src, dst, scale=True)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(tt, t, atol=1e-10)
    assert ss == pytest.approx(s, rel=1e-12)
    # rigid: the scale stays 1 and the rotation is still exact for a rigid motion
    r, tt, ss = kabsch(src, src @ rot.T + t)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(tt, t, atol=1e-10)
    assert ss == 1.0
    tr = similarity_from_points(src, dst)
    np.testing.assert_allclose(tr.apply(src), dst, atol=1e-9)


def test_weights_ignore_outliers_and_act_as_repetitions(rng):
    src = rng.normal(size=(30, 3)) * 20
    rot, t = _random_rotation(rng), rng.normal(size=3) * 5
    dst = 0.9 * src @ rot.T + t
    dst[:5] += rng.normal(size=(5, 3)) * 50                   # outliers ...
    w = np.ones(30)
    w[:5] = 0.0                                               # ... with zero weight
    r, tt, s = kabsch(src, dst, w, scale=True)
    np.testing.assert_allclose(r, rot, atol=1e-12)
    np.testing.assert_allclose(tt, t, atol=1e-10)
    assert s == pytest.approx(0.9, rel=1e-12)
    # integer weights give the same transform as repeating the points
    noisy = dst + rng.normal(size=dst.shape)
    counts = rng.integers(1, 4, size=30)
    rw, tw, sw = kabsch(src, noisy, counts.astype(float), scale=True)
    rr, tr, sr = kabsch(np.repeat(src, counts, 0), np.repeat(noisy, counts, 0), scale=True)
    np.testing.assert_allclose(rw, rr, atol=1e-12)
    np.testing.assert_allclose(tw, tr, atol=1e-10)
    assert sw == pytest.approx(sr, rel=1e-12)
    t2 = similarity_from_points(src, noisy, weights=counts.astype(float))
    np.testing.assert_allclose(t2.rotation, rw, atol=1e-12)


def test_reflections_are_avoided(rng):
    src = rng.normal(size=(25, 3)) * 10
    mirror = np.diag([1.0, 1.0, -1.0])
    dst = src @ (mirror @ _random_rotation(rng)).T           # a reflected copy
    r, t, s = kabsch(src, dst, scale=True)
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r @ r.T, np.eye(3), atol=1e-12)
    assert s > 0
    # it is the best proper rotation: no random rotation fits better
    best = ((s * src @ r.T + t - dst) ** 2).sum()
    for _ in range(200):
        q = _random_rotation(rng)
        mu = dst.mean(0) - s * q @ src.mean(0)
        assert ((s * src @ q.T + mu - dst) ** 2).sum() >= best - 1e-9
    # a planar set mirrored in its plane (x -> -x) is a half turn about y: the SVD's
    # reflection diag(-1, 1, 1) fits as well, the proper rotation is returned
    flat = np.c_[rng.normal(size=(20, 2)), np.zeros(20)]
    r, t, _ = kabsch(flat, flat * [-1, 1, 1])
    assert np.linalg.det(r) == pytest.approx(1.0, abs=1e-12)
    np.testing.assert_allclose(r, np.diag([-1.0, 1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(flat @ r.T + t, flat * [-1, 1, 1], atol=1e-12)


def test_batches_match_single_fits_and_the_previous_formula(rng):
    n, k = 7, 12
    src = rng.normal(size=(n, k, 3)) * 15
    ref = rng.normal(size=(k, 3)) * 15                        # one target for every set
    r, t, s = kabsch(src, ref)
    assert r.shape == (n, 3, 3) and t.shape == (n, 3) and s.shape == (n,)
    r0, t0 = _reference_rigid(src, np.broadcast_to(ref, src.shape))
    np.testing.assert_allclose(r, r0, atol=1e-12)
    np.testing.assert_allclose(t, t0, atol=1e-10)
    for i in range(n):
        one = similarity_from_points(src[i], ref, scale=False)
        np.testing.assert_allclose(r[i], one.rotation, atol=1e-12)
        np.testing.assert_allclose(t[i], one.translation, atol=1e-10)
    rs, ts, ss = kabsch(src, ref, scale=True)
    for i in range(n):
        one = similarity_from_points(src[i], ref, scale=True)
        np.testing.assert_allclose(rs[i], one.rotation, atol=1e-12)
        np.testing.assert_allclose(ts[i], one.translation, atol=1e-10)
        assert ss[i] == pytest.approx(one.scale, rel=1e-12)
