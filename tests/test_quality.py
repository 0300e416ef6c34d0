"""Quality measures against independent, brute-force computations."""
import numpy as np
import pytest

from facespace.models import MultilinearModel, PCAModel
from facespace.models.quality import (compactness, evaluate_multilinear,
                                      multilinear_generalization, multilinear_specificity,
                                      pca_generalization, pca_specificity)


def naive_tucker2(x, m2, m3):
    """Factors from numpy SVDs of the explicit unfoldings; x is (d2, d3, p)."""
    d2, d3, p = x.shape
    u2 = np.linalg.svd(x.reshape(d2, -1), full_matrices=False)[0][:, :m2]
    u3 = np.linalg.svd(x.transpose(1, 0, 2).reshape(d3, -1), full_matrices=False)[0][:, :m3]
    core = np.einsum("ia,jb,ijp->abp", u2, u3, x)
    return core, u2, u3


def global_bilinear_fit(core, mean, target, grid=720):
    """Global least-squares fit of ``mean + core x2 w2 x3 w3`` when w3 has two components.

    The product is invariant to the scale of w3, so w3 = (cos θ, sin θ) with θ in [0, π)
    covers every solution; for each θ the best w2 is linear least squares (done in the span of
    the model, from numpy's Householder QR). A dense grid over θ finds the global basin and a
    bounded scalar search refines it. Independent of the library's algorithm.
    """
    from scipy.optimize import minimize_scalar
    m2, m3, p = core.shape
    assert m3 == 2
    q, r = np.linalg.qr(core.reshape(m2 * m3, p).T)
    r3 = r.reshape(-1, m2, m3)
    y = q.T @ (target - mean)

    def solve(theta):
        a = r3 @ np.array([np.cos(theta), np.sin(theta)])
        w2 = np.linalg.lstsq(a, y, rcond=None)[0]
        return ((a @ w2 - y) ** 2).sum(), a @ w2

    thetas = np.linspace(0, np.pi, grid, endpoint=False)
    k = int(np.argmin([solve(th)[0] for th in thetas]))
    h = np.pi / grid
    th = minimize_scalar(lambda t: solve(t)[0], bounds=(thetas[k] - h, thetas[k] + h),
                         method="bounded", options={"xatol": 1e-12}).x
    return mean + q @ solve(th)[1]


def test_compactness_matches_svd_and_is_monotone(small_db):
    x = small_db.data_tensor()
    x = x - x.mean((0, 1))
    s2 = np.linalg.svd(x.reshape(8, -1), compute_uv=False) ** 2
    c = compactness(MultilinearModel.from_database(small_db).identity_eigenvalues)
    assert np.allclose(c, np.cumsum(s2) / s2.sum())
    assert np.all(np.diff(c) >= 0) and c[-1] == 1.0


@pytest.mark.parametrize("k", [2, 5])
def test_identity_generalization_against_independent_computation(tiny_db, k):
    x = tiny_db.data_tensor()                       # (6, 4, p)
    m3 = 2
    errors = []
    for i in range(6):
        rest = np.delete(x, i, axis=0)
        mu = rest.mean((0, 1))
        core, u2, u3 = naive_tucker2(rest - mu, k, m3)
        for j in range(4):
            rec = global_bilinear_fit(core, mu, x[i, j])
            errors.append(np.linalg.norm((rec - x[i, j]).reshape(-1, 3), axis=1))
    errors = np.concatenate(errors)
    got = multilinear_generalization(tiny_db, "identity", m3, [k], scalar_components=k)
    assert got["curve"]["components"] == [k]
    # the projection is a non-convex problem solved from many starts: it matches the global
    # optimum to within 1 % and is never better than it
    assert got["curve"]["mean"][0] == pytest.approx(errors.mean(), rel=1e-2)
    assert got["curve"]["mean"][0] >= errors.mean() * (1 - 1e-6)
    assert got["curve"]["std"][0] == pytest.approx(errors.std(), rel=5e-2)
    assert got["scalar"]["mean"] == pytest.approx(got["curve"]["mean"][0], rel=1e-12)


def test_expression_generalization_against_independent_computation(tiny_db):
    x = tiny_db.data_tensor()
    m2, k = 3, 2
    errors = []
    for j in range(4):
        rest = np.delete(x, j, axis=1)
        mu = rest.mean((0, 1))
        core, u2, u3 = naive_tucker2(rest - mu, m2, k)
        for i in range(6):
            rec = global_bilinear_fit(core, mu, x[i, j])
            errors.append(np.linalg.norm((rec - x[i, j]).reshape(-1, 3), axis=1))
    errors = np.concatenate(errors)
    got = multilinear_generalization(tiny_db, "expression", m2, [k])
    assert got["curve"]["mean"][0] == pytest.approx(errors.mean(), rel=1e-2)
    assert got["curve"]["mean"][0] >= errors.mean() * (1 - 1e-6)


def test_specificity_against_brute_force(tiny_db):
    m = MultilinearModel.from_database(tiny_db, 3, 2)
    w2, w3 = m.sample(150, 7)
    samples = m.reconstruct(w2, w3)                                  # (S, n, 3)
    train = tiny_db.shapes.reshape(-1, tiny_db.n_vertices, 3).astype(float)
    brute = np.array([min(np.linalg.norm(s - t, axis=1).mean() for t in train)
                      for s in samples])
    exact = multilinear_specificity(m, tiny_db, samples=150, seed=7, candidates=None)
    assert exact["mean"] == pytest.approx(brute.mean(), rel=1e-6)
    assert exact["std"] == pytest.approx(brute.std(), rel=1e-5)
    pruned = multilinear_specificity(m, tiny_db, samples=150, seed=7, candidates=8)
    assert pruned["mean"] == pytest.approx(brute.mean(), rel=2e-3)
    assert pruned["mean"] >= brute.mean() - 1e-6        # pruning can only miss a closer shape


def test_evaluate_report_structure(tiny_db):
    m = MultilinearModel.from_database(tiny_db, 4, 3)
    r = evaluate_multilinear(m, tiny_db, specificity_samples=200, curve_samples=50)
    for mode, d in (("identity", 6), ("expression", 4)):
        q = r[mode]
        assert len(q["compactness"]) == d and q["compactness"][-1] == 1.0
        assert all(a <= b + 1e-12 for a, b in zip(q["compactness"], q["compactness"][1:]))
        assert set(q["generalization_mm"]) >= {"mean", "std"}
        assert set(q["specificity_mm"]) >= {"mean", "std"}
        assert 0 < q["generalization_mm"]["mean"] < 20 and 0 < q["specificity_mm"]["mean"] < 20
        cur = q["generalization_curve_mm"]
        assert len(cur["components"]) == len(cur["mean"]) == len(cur["std"])
    # hosvd: the scalar is the curve point at the model's components
    g = r["identity"]
    k = g["generalization_mm"]["components"]
    assert g["generalization_curve_mm"]["mean"][g["generalization_curve_mm"]["components"]
                                                .index(k)] == pytest.approx(
        g["generalization_mm"]["mean"])


def test_pca_quality_against_naive(small_db):
    x = small_db.shapes[:, 0].astype(float)                     # 8 neutral faces
    flat = x.reshape(8, -1)
    errs = []
    for i in range(8):
        rest = np.delete(flat, i, 0)
        mu = rest.mean(0)
        u = np.linalg.svd(rest - mu, full_matrices=False)[2][:3]
        rec = mu + (flat[i] - mu) @ u.T @ u
        errs.append(np.linalg.norm((rec - flat[i]).reshape(-1, 3), axis=1))
    errs = np.concatenate(errs)
    g = pca_generalization(x, 3)
    assert g["mean"] == pytest.approx(errs.mean(), rel=1e-8)
    p = PCAModel.from_shapes(x, small_db.template, 3)
    w = p.sample(100, 3)
    samples = p.reconstruct(w)
    brute = np.array([min(np.linalg.norm(s - t, axis=1).mean() for t in x) for s in samples])
    assert pca_specificity(p, x, 100, 3, candidates=None)["mean"] == pytest.approx(brute.mean(),
                                                                                  rel=1e-6)
