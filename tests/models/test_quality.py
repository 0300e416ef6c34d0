"""Quality measures against independent, brute-force computations."""
import numpy as np
import pytest

from facespace.models import MultilinearModel, PCAModel, quality
from facespace.models.multilinear import bilinear_least_squares, orthonormal_columns
from facespace.models.projection import (
    BilinearGram,
    project_gram,
    project_reduced,
    reduced_solutions,
    swap_modes,
)
from facespace.models.quality import (
    compactness,
    component_variances,
    evaluate_multilinear,
    multilinear_generalization,
    multilinear_specificity,
    multilinear_specificity_curve,
    pca_generalization,
    pca_specificity,
    specificity_errors,
    vertex_distances,
)
from facespace.models.variations import shown_components
from facespace.tensor.tucker import hooi, hosvd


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


# -- the batched evaluation against the per-shape computation it replaces --------------------------
def strided_specificity_errors(coords, basis, mean, training, candidates=8, batch=128):
    """The specificity search as it was before coordinate planes (xyz interleaved)."""
    tc = training - mean
    a = tc @ basis
    resid2 = np.maximum((tc * tc).sum(1) - (a * a).sum(1), 0.0)
    k = len(training) if candidates is None else min(candidates, len(training))
    out = np.empty(len(coords))
    tr32 = training.astype(np.float32)
    for s0 in range(0, len(coords), batch):
        c = coords[s0:s0 + batch]
        d2 = (c * c).sum(1)[:, None] + (a * a).sum(1)[None] - 2 * c @ a.T + resid2[None]
        cand = (np.argpartition(d2, k - 1, axis=1)[:, :k] if k < len(training)
                else np.broadcast_to(np.arange(k), d2.shape))
        samples = (mean + c @ basis.T).astype(np.float32)
        out[s0:s0 + batch] = vertex_distances(samples[:, None, :], tr32[cand]).mean(-1).min(1)
    return out


def per_shape_generalization(db, mode, fixed, k):
    """Leave-one-out errors with one HOSVD, one QR and one multi-start projection per shape
    (the computation before batching), pooled (mean, std) in mm."""
    x = db.data_tensor()
    if mode == "expression":
        x = x.transpose(1, 0, 2)
    errors = []
    for i in range(len(x)):
        xt = np.delete(x, i, axis=0)
        mu = xt.mean((0, 1))
        t = hosvd(xt - mu, k, fixed)
        q, r = orthonormal_columns(t.core.reshape(k * fixed, -1).T)
        for shape in x[i]:
            w2, w3 = bilinear_least_squares(r, q.T @ (shape - mu), t.u2.mean(0), t.u3.mean(0),
                                            iterations=50, tol=1e-10, starts=t.u3)
            errors.append(vertex_distances(mu + q @ (r @ np.outer(w2, w3).ravel()), shape))
    errors = np.concatenate(errors)
    return errors.mean(), errors.std()


@pytest.mark.parametrize("mode, fixed, k", [("identity", 2, 3), ("identity", 3, 5),
                                            ("expression", 3, 2)])
def test_batched_generalization_equals_per_shape_loop(tiny_db, mode, fixed, k):
    mean, std = per_shape_generalization(tiny_db, mode, fixed, k)
    got = multilinear_generalization(tiny_db, mode, fixed, [k])
    assert got["curve"]["components"] == [k]
    assert got["curve"]["mean"][0] == pytest.approx(mean, abs=1e-6)
    assert got["curve"]["std"][0] == pytest.approx(std, abs=1e-6)


def test_hooi_scalar_equals_per_shape_loop(tiny_db):
    x = tiny_db.data_tensor()
    errors = []
    for i in range(len(x)):
        xt = np.delete(x, i, axis=0)
        mu = xt.mean((0, 1))
        t = hooi(xt - mu, 3, 2)
        q, r = orthonormal_columns(t.core.reshape(6, -1).T)
        for shape in x[i]:
            w2, w3 = bilinear_least_squares(r, q.T @ (shape - mu), t.u2.mean(0), t.u3.mean(0),
                                            iterations=50, tol=1e-10, starts=t.u3)
            errors.append(vertex_distances(mu + q @ (r @ np.outer(w2, w3).ravel()), shape))
    errors = np.concatenate(errors)
    got = multilinear_generalization(tiny_db, "identity", 2, [3], scalar_components=3,
                                     method="hooi")
    assert got["scalar"]["mean"] == pytest.approx(errors.mean(), abs=1e-6)


def test_batched_projection_equals_bilinear_least_squares(rng):
    m2, m3, targets = 5, 4, 12
    r = np.linalg.qr(rng.standard_normal((60, m2 * m3)) * np.linspace(3, 0.3, m2 * m3))[1]
    truth = (rng.standard_normal((targets, m2, 1)) * rng.standard_normal((targets, 1, m3)))
    t = truth.reshape(targets, -1) @ r.T + 0.2 * rng.standard_normal((targets, m2 * m3))
    starts = rng.standard_normal((6, m3))
    w2m = rng.standard_normal(m2)
    w2, w3 = project_reduced(r, t, m2, m3, starts.mean(0), starts)
    for j in range(targets):
        a, b = bilinear_least_squares(r, t[j], w2m, starts.mean(0), iterations=50, tol=1e-10,
                                      starts=starts)
        assert np.allclose(np.outer(w2[j], w3[j]), np.outer(a, b), atol=1e-6)


def test_specificity_planes_bit_identical_to_strided(tiny_db):
    m = MultilinearModel.from_database(tiny_db, 3, 2)
    w2, w3 = m.sample(300, 11)
    q, r = m.projection_basis
    coords = (w2[:, :, None] * w3[:, None, :]).reshape(300, -1) @ r.T
    train = tiny_db.data_tensor().reshape(-1, 3 * tiny_db.n_vertices)
    for candidates in (8, None):
        assert np.array_equal(specificity_errors(coords, q, m.mean.reshape(-1), train,
                                                 candidates),
                              strided_specificity_errors(coords, q, m.mean.reshape(-1), train,
                                                         candidates))


@pytest.mark.parametrize("mode, fixed", [("identity", 2), ("expression", 3)])
def test_specificity_curve_against_brute_force(tiny_db, mode, fixed):
    x = tiny_db.data_tensor()
    if mode == "expression":
        x = x.transpose(1, 0, 2)
    mu = x.mean((0, 1))
    t = hosvd(x - mu, 3, fixed)
    train = x.reshape(-1, x.shape[2])
    rng = np.random.default_rng(4)
    means = []
    for k in (1, 3):
        ua = t.u2[:, :k]
        wa = ua.mean(0) + rng.standard_normal((60, k)) * ua.std(0)
        wb = t.u3.mean(0) + rng.standard_normal((60, fixed)) * t.u3.std(0)
        samples = mu + (wa[:, :, None] * wb[:, None, :]).reshape(60, -1) @ \
            t.core[:k].reshape(k * fixed, -1)
        means.append(np.mean([min(vertex_distances(s, tr).mean() for tr in train)
                              for s in samples]))
    got = multilinear_specificity_curve(tiny_db, mode, fixed, [1, 3], samples=60, seed=4,
                                        candidates=None)
    assert got["components"] == [1, 3]
    assert got["mean"] == pytest.approx(means, abs=1e-5)     # float32 distances


def test_model_show_shows_largest_variance_first(small_db):
    m = MultilinearModel.from_database(small_db, 6, 7)
    base = m.reconstruct(m.identity_mean, m.neutral_expression)
    for mode, std, count in (("identity", m.identity_std, 6), ("expression", m.expression_std, 7)):
        rms = []
        for c in range(count):
            w2, w3 = m.identity_mean.copy(), m.neutral_expression.copy()
            (w2 if mode == "identity" else w3)[c] += 3 * std[c]
            rms.append(np.sqrt(((m.reconstruct(w2, w3) - base) ** 2).sum(1).mean()))
        shown = shown_components(m, mode, 3)
        assert shown[0] == int(np.argmax(rms))             # largest displacement at +3σ
        assert list(shown) == list(np.argsort(rms)[::-1][:3])
        assert np.allclose(np.sqrt(component_variances(m)[mode == "expression"]) * 3, rms)


def test_parallel_folds_give_the_same_report(tiny_db):
    """Folds shared by forked workers: the same sums pooled in the same order, bit for bit."""
    pop = quality._population(tiny_db)
    one = quality._generalization(pop, "identity", 2, [1, 3], scalar_components=3, chunk=2)
    two = quality._generalization(pop, "identity", 2, [1, 3], scalar_components=3, chunk=2,
                                  workers=2)
    assert one == two and one["curve"]["mean"][0] > one["curve"]["mean"][1] > 0
    assert not quality._FORKED                        # the fork's data are released


def test_whole_evaluation_in_forked_workers_gives_the_same_report(tiny_db):
    """All folds of both modes and the specificities in one pool of two forked workers."""
    m = MultilinearModel.from_database(tiny_db, 3, 2)
    kw = {"specificity_samples": 40, "curve_samples": 30, "curve_points": 3}
    assert evaluate_multilinear(m, tiny_db, **kw) == evaluate_multilinear(m, tiny_db, workers=2,
                                                                          **kw)
    assert not quality._FORKED


def test_transposed_model_gives_the_same_projection(rng):
    """Exchanging the modes of the reduced problem (the expression-fold screen, started from
    the other mode's coefficients) changes only the layout: near-bilinear targets (one
    minimum) get the same products w2 ⊗ w3."""
    m2, m3, targets = 4, 3, 10
    r = np.linalg.qr(rng.standard_normal((40, m2 * m3)) * np.linspace(3, 0.3, m2 * m3))[1]
    truth = rng.standard_normal((targets, m2, 1)) * rng.standard_normal((targets, 1, m3))
    t = truth.reshape(targets, -1) @ r.T + 0.01 * rng.standard_normal((targets, m2 * m3))
    g = BilinearGram.from_gram(r.T @ r, m2, m3)
    h, tt, z = t @ r, (t * t).sum(1), reduced_solutions(r, t)
    s3, s2 = rng.standard_normal((5, m3)), rng.standard_normal((5, m2))
    a2, a3 = project_gram(g, h, tt, z, s3.mean(0), s3)
    b3, b2 = project_gram(g.transposed(), swap_modes(h, m2, m3), tt, swap_modes(z, m2, m3),
                          s2.mean(0), s2)
    a, b = np.einsum("ja,jb->jab", a2, a3), np.einsum("ja,jb->jab", b2, b3)
    assert np.allclose(a, b, atol=1e-8)
    assert np.allclose(a, truth, atol=0.05)
    assert np.allclose(g.transposed().transposed().gram, g.gram)
    x = rng.standard_normal((2, m2 * m3))
    assert np.allclose(swap_modes(x, m2, m3)[:, 1], x[:, m3])        # (a=1, b=0) moves to 1
