"""Energies of groupwise correspondence optimisation (thesis eqs. 6.2, 6.3, appendix A.1):
values against an independent HOSVD, analytic gradients against finite differences, and the
incremental Gram updates against recomputation."""
import numpy as np
import pytest

from facespace.groupwise.energy import BiLaplacianEnergy, CompactnessEnergy
from facespace.tensor.tucker import hosvd


@pytest.fixture
def shapes(rng):
    base = rng.normal(size=(1, 1, 30, 3)) * 20
    ident = rng.normal(size=(5, 1, 30, 3)) * 3
    expr = rng.normal(size=(1, 4, 30, 3)) * 2
    return base + ident + expr + rng.normal(size=(5, 4, 30, 3)) * 0.5


def _fd(fun, x, h=1e-5):
    g = np.zeros_like(x)
    for k in np.ndindex(x.shape):
        d = np.zeros_like(x)
        d[k] = h
        g[k] = (fun(x + d) - fun(x - d)) / (2 * h)
    return g


def test_compactness_matches_hosvd_eigenvalues(shapes):
    e = CompactnessEnergy(shapes)
    x = shapes.reshape(5, 4, -1)
    t = hosvd(x - x.mean((0, 1)), 5, 4)
    lam2, lam3 = e.eigenvalues()
    assert np.allclose(np.sort(lam2), np.sort(t.eig2 / 4), rtol=1e-9, atol=1e-9)
    assert np.allclose(np.sort(lam3), np.sort(t.eig3 / 5), rtol=1e-9, atol=1e-9)
    want = np.log(t.eig2 / 4 + 0.01).sum() / 5 + np.log(t.eig3 / 5 + 0.01).sum() / 4
    assert e.value() == pytest.approx(want, rel=1e-10)


@pytest.mark.parametrize("kind", ["multilinear", "pca"])
def test_compactness_gradient_against_finite_differences(shapes, kind, rng):
    e = CompactnessEnergy(shapes) if kind == "multilinear" else CompactnessEnergy.pca(shapes)
    q = e.index(2, 1) if kind == "multilinear" else 7
    x = e.shape(q) + rng.normal(size=(30, 3)) * 0.3
    v, g = e.value_and_gradient(q, x)
    num = _fd(lambda y: e.value_and_gradient(q, y)[0], x)
    assert np.abs(g - num).max() < 1e-6 * max(1.0, np.abs(num).max())
    # the candidate leaves the energy's state untouched
    assert e.value() == pytest.approx(e.value_and_gradient(q, e.shape(q))[0], rel=1e-12)


def test_incremental_updates_equal_recomputation(shapes, rng):
    e = CompactnessEnergy(shapes)
    moved = shapes.copy()
    for (i, j) in ((0, 0), (3, 2), (0, 0)):
        x = moved[i, j] + rng.normal(size=(30, 3))
        moved[i, j] = x
        v_candidate = e.value_and_gradient(e.index(i, j), x)[0]
        e.update(e.index(i, j), x)
        fresh = CompactnessEnergy(moved)
        assert e.value() == pytest.approx(fresh.value(), rel=1e-11)
        assert v_candidate == pytest.approx(fresh.value(), rel=1e-11)
        assert np.allclose(e._centred_gram(e.gram), fresh._centred_gram(fresh.gram),
                           rtol=1e-10, atol=1e-8)
        assert np.allclose(e.identity_sums, fresh.identity_sums, atol=1e-9)
        assert np.allclose(e.expression_sums, fresh.expression_sums, atol=1e-9)
        q = e.index(1, 1)
        assert np.allclose(e.value_and_gradient(q, moved[1, 1])[1],
                           fresh.value_and_gradient(q, moved[1, 1])[1], rtol=1e-8, atol=1e-12)


def test_pca_energy_is_the_log_spectrum_of_all_shapes(shapes):
    e = CompactnessEnergy.pca(shapes)
    flat = shapes.reshape(20, -1)
    c = flat - flat.mean(0)
    lam = np.linalg.eigvalsh(c @ c.T)
    assert e.value() == pytest.approx(np.log(np.maximum(lam, 0) + 0.01).mean(), rel=1e-9)


def test_compactness_terms_fall_back_where_rounding_leaves_an_indefinite_matrix(shapes):
    """The log-determinant by Cholesky needs ``C + δI`` positive definite; an indefinite one
    (only rounding can make it so) takes the eigen-decomposition with λ clipped at 0."""
    e = CompactnessEnergy.pca(shapes)
    (value, inv), _ = e._terms(-10.0 * np.eye(20))          # every eigenvalue clipped to 0
    assert value == pytest.approx(np.log(0.01))              # (1/N) Σ ln(0 + δ)
    np.testing.assert_allclose(inv, np.eye(20) / (20 * 0.01), atol=1e-12)
    (value, inv), _ = e._terms(e.gram)                       # the Cholesky path
    lam = np.linalg.eigvalsh(e._centred_gram(e.gram))
    assert value == pytest.approx(np.log(np.maximum(lam, 0) + 0.01).mean(), rel=1e-9)


def test_bilaplacian_energy(kit, rng):
    tpl = kit.template
    r = BiLaplacianEnergy(tpl.triangles, tpl.n_vertices)
    v, g = r.value_and_gradient(tpl.vertices)
    # translation-invariant, boundary 1-rings excluded, analytic gradient
    v2, _ = r.value_and_gradient(tpl.vertices + [5.0, -3.0, 2.0])
    assert v2 == pytest.approx(v, rel=1e-9)
    assert r.active < tpl.n_vertices - len(tpl.boundary_vertices)
    x = tpl.vertices.astype(float) + rng.normal(size=(tpl.n_vertices, 3)) * 0.1
    _, g = r.value_and_gradient(x)
    k = rng.choice(tpl.n_vertices, 5, replace=False)
    for kk in k:
        for c in range(3):
            d = np.zeros_like(x)
            d[kk, c] = 1e-5
            num = (r.value_and_gradient(x + d)[0] - r.value_and_gradient(x - d)[0]) / 2e-5
            assert g[kk, c] == pytest.approx(num, rel=1e-5, abs=1e-9)
