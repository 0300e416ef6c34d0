import numpy as np
import pytest

from facespace.tensor import fold, hooi, hosvd, mode_dot, ranks_for_variance, unfold


def random_tensor(rng, d2=7, d3=5, p=40):
    return rng.standard_normal((d2, d3, p)) * np.linspace(3, 0.2, d2)[:, None, None]


def test_unfold_fold_mode_dot(rng):
    x = rng.standard_normal((3, 4, 5))
    for mode in range(3):
        assert np.array_equal(fold(unfold(x, mode), mode, x.shape), x)
        u = rng.standard_normal((2, x.shape[mode]))
        # eq. 3.7: Y = X x_n U  <=>  Y_(n) = U X_(n)
        assert np.allclose(unfold(mode_dot(x, u, mode), mode), u @ unfold(x, mode))
    # distinct modes commute (eq. 3.9), same mode composes (eq. 3.10)
    a, b = rng.standard_normal((2, 4)), rng.standard_normal((6, 5))
    assert np.allclose(mode_dot(mode_dot(x, a, 1), b, 2), mode_dot(mode_dot(x, b, 2), a, 1))
    c = rng.standard_normal((3, 2))
    assert np.allclose(mode_dot(mode_dot(x, a, 1), c, 1), mode_dot(x, c @ a, 1))


def test_hosvd_full_rank_is_exact(rng):
    x = random_tensor(rng)
    t = hosvd(x, 7, 5)
    assert np.abs(t.reconstruct() - x).max() < 1e-10
    assert np.allclose(t.u2.T @ t.u2, np.eye(7)) and np.allclose(t.u3.T @ t.u3, np.eye(5))


@pytest.mark.parametrize("m2,m3", [(1, 1), (3, 2), (5, 4), (7, 2)])
def test_truncated_hosvd_error_bound(rng, m2, m3):
    x = random_tensor(rng)
    t = hosvd(x, m2, m3)
    err = ((t.reconstruct() - x) ** 2).sum()
    # De Lathauwer et al. (2000): squared error <= sum of the discarded squared mode-n
    # singular values; computed here from numpy SVDs of the unfoldings
    s2 = np.linalg.svd(x.reshape(7, -1), compute_uv=False)
    s3 = np.linalg.svd(x.transpose(1, 0, 2).reshape(5, -1), compute_uv=False)
    bound = (s2[m2:] ** 2).sum() + (s3[m3:] ** 2).sum()
    assert err <= bound * (1 + 1e-10)
    # the Gram-matrix route gives the same spectra as the SVDs
    assert np.allclose(t.eig2, s2 ** 2) and np.allclose(t.eig3, s3 ** 2)
    # and the same subspaces
    u2 = np.linalg.svd(x.reshape(7, -1), full_matrices=False)[0][:, :m2]
    assert np.allclose(np.abs(u2.T @ t.u2), np.eye(m2), atol=1e-8)


@pytest.mark.parametrize("m2,m3", [(1, 1), (2, 2), (3, 2), (4, 3)])
def test_hooi_not_worse_than_hosvd(rng, m2, m3):
    x = random_tensor(rng) + 0.5 * rng.standard_normal((7, 5, 40))
    e_hosvd = ((hosvd(x, m2, m3).reconstruct() - x) ** 2).sum()
    t = hooi(x, m2, m3)
    e_hooi = ((t.reconstruct() - x) ** 2).sum()
    assert e_hooi <= e_hosvd * (1 + 1e-12)
    assert t.iterations >= 1


def test_ranks_for_variance():
    eig = np.array([6.0, 3.0, 1.0])
    assert ranks_for_variance(eig, 0.6) == 1
    assert ranks_for_variance(eig, 0.61) == 2
    assert ranks_for_variance(eig, 0.9) == 2
    assert ranks_for_variance(eig, 1.0) == 3
