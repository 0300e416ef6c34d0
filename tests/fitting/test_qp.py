"""Box-constrained QP solvers (facespace.fitting.qp): KKT conditions, references, edge cases."""
import itertools
import warnings

import numpy as np
import pytest
import scipy.sparse as sp
from scipy.optimize import minimize

from facespace.fitting.optimize import minimize_lbfgsb
from facespace.fitting.qp import QPConvergenceWarning, box_qp, box_qp3, kkt_residual, solve_box_qp

CONFIGS = {"projected-newton": dict(method="projected-newton"),
           "projected-newton-only": dict(method="projected-newton", pdas_rounds=0),
           "newton-after-one-pdas-round": dict(method="projected-newton", pdas_rounds=1),
           "active-set": dict(method="active-set")}


def _dense_spd(rng, n, ridge=0.05):
    r = rng.normal(size=(n, n))
    return r @ r.T / n + ridge * np.eye(n)


def _sparse_spd(rng, n, block=3, stiffness=50.0):
    """Block-diagonal SPD plus a stiff chain coupling neighbouring blocks, like the
    expression curve of the sequence fit."""
    f = int(np.ceil(n / block))
    blocks = [_dense_spd(rng, block) for _ in range(f)]
    d = sp.diags([np.ones(f - 1), -np.ones(f - 1)], [0, 1], shape=(f - 1, f))
    h = sp.block_diag(blocks) + stiffness * sp.kron(d.T @ d, sp.identity(block))
    return sp.csr_matrix(h[:n, :n])


def _box(rng, n, kind, h=None, g=None):
    if kind == "inactive":                  # around the unconstrained minimiser
        x = np.linalg.solve(_dense(h), g)
        return x - 0.1 - rng.random(n), x + 0.1 + rng.random(n)
    if kind == "active":
        return -0.05 - 0.1 * rng.random(n), 0.05 + 0.1 * rng.random(n)
    return -0.3 - rng.random(n), 0.3 + rng.random(n)          # mixed


def _dense(h):
    return h.toarray() if sp.issparse(h) else np.asarray(h)


def assert_kkt(h, g, lo, hi, x, rtol=1e-8):
    """Feasibility, stationarity on the free variables, multiplier signs on the bounds."""
    hd = _dense(h)
    grad = hd @ x - g
    scale = max(np.abs(g).max(), np.abs(hd).max() * np.abs(x).sum(), 1e-300)
    assert np.all(x >= lo) and np.all(x <= hi)
    at_lo, at_hi = (x <= lo), (x >= hi)
    free = ~(at_lo | at_hi)
    assert np.abs(grad[free]).max(initial=0.0) <= rtol * scale
    fixed = lo == hi
    assert np.all(grad[at_lo & ~fixed] >= -rtol * scale)     # multiplier of x >= lo
    assert np.all(grad[at_hi & ~fixed] <= rtol * scale)      # multiplier of x <= hi


def brute_force(h, g, lo, hi):
    """Exact minimiser by enumerating every free / lower / upper pattern (small n)."""
    hd, n = _dense(h), len(g)
    best, best_f = None, np.inf
    for pattern in itertools.product((0, 1, 2), repeat=n):
        p = np.array(pattern)
        x = np.where(p == 1, lo, np.where(p == 2, hi, 0.0))
        free = p == 0
        if free.any():
            rhs = (g - hd @ x)[free]
            x[free] = np.linalg.solve(hd[np.ix_(free, free)], rhs)
        if np.any(x < lo - 1e-12) or np.any(x > hi + 1e-12):
            continue
        f = 0.5 * x @ hd @ x - g @ x
        if f < best_f:
            best, best_f = x, f
    return best


def _objective(h, g, x):
    return float(0.5 * x @ (h @ x) - g @ x)


def _lbfgsb(h, g, lo, hi):
    hd = _dense(h)
    r = minimize(lambda z: (0.5 * z @ hd @ z - g @ z, hd @ z - g), np.clip(0.0, lo, hi),
                 jac=True, bounds=list(zip(lo, hi)), method="L-BFGS-B",
                 options=dict(ftol=1e-15, gtol=1e-12, maxiter=20000, maxfun=40000))
    return r.x, r.fun


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("bounds", ["inactive", "mixed", "active"])
@pytest.mark.parametrize("n", [3, 5])
def test_small_problems_match_brute_force_enumeration(rng, config, sparse, bounds, n):
    for _ in range(3):
        h = _sparse_spd(rng, n) if sparse else _dense_spd(rng, n)
        g = rng.normal(size=n) * 2
        lo, hi = _box(rng, n, bounds, h, g)
        r = solve_box_qp(h, g, lo, hi, **CONFIGS[config])
        assert r.converged and r.kkt_residual <= 1e-10
        assert_kkt(h, g, lo, hi, r.x)
        np.testing.assert_allclose(r.x, brute_force(h, g, lo, hi), rtol=0, atol=1e-9)
        if bounds == "inactive":
            np.testing.assert_allclose(r.x, np.linalg.solve(_dense(h), g), atol=1e-10)
            assert not (r.at_lower | r.at_upper).any()


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("sparse", [False, True])
@pytest.mark.parametrize("bounds", ["inactive", "mixed", "active"])
@pytest.mark.parametrize("n", [12, 60, 200])
def test_random_problems_satisfy_kkt_and_match_lbfgsb(rng, config, sparse, bounds, n):
    h = _sparse_spd(rng, n) if sparse else _dense_spd(rng, n)
    g = rng.normal(size=n) * 3
    lo, hi = _box(rng, n, bounds, h, g)
    r = solve_box_qp(h, g, lo, hi, **CONFIGS[config])
    assert r.converged, r
    assert_kkt(h, g, lo, hi, r.x)
    assert np.array_equal(r.at_lower, r.x <= lo) and np.array_equal(r.at_upper, r.x >= hi)
    x_ref, f_ref = _lbfgsb(h, g, lo, hi)
    f = _objective(h, g, r.x)
    assert f <= f_ref + 1e-9 * max(1.0, abs(f_ref))       # never worse than L-BFGS-B
    assert np.abs(r.x - x_ref).max() < 1e-4                 # the same (unique) minimiser
    if bounds == "active":
        assert (r.at_lower | r.at_upper).sum() > n // 4


@pytest.mark.parametrize("n", [12, 60])
def test_dense_and_sparse_and_both_methods_agree(rng, n):
    h = _sparse_spd(rng, n, stiffness=1e4)          # the stiff chain of w_T = 1e4
    g = rng.normal(size=n) * 3
    lo, hi = _box(rng, n, "mixed")
    xs = [solve_box_qp(m, g, lo, hi, **c).x for m in (h, h.toarray()) for c in CONFIGS.values()]
    for x in xs:
        assert_kkt(h, g, lo, hi, x)
        np.testing.assert_allclose(x, xs[0], rtol=0, atol=1e-9)


def test_sign_convention_unconstrained_minimiser(rng):
    h = _dense_spd(rng, 6)
    g = rng.normal(size=6)
    x = box_qp(h, g, np.full(6, -np.inf), np.full(6, np.inf))
    np.testing.assert_allclose(h @ x, g, atol=1e-12)         # ½xᵀHx − gᵀx: H x = g


@pytest.mark.parametrize("config", CONFIGS)
def test_infeasible_start_is_projected(rng, config):
    n = 20
    h, g = _dense_spd(rng, n), rng.normal(size=n) * 3
    lo, hi = _box(rng, n, "mixed")
    x0 = rng.normal(size=n) * 100                             # far outside the box
    r = solve_box_qp(h, g, lo, hi, x0, **CONFIGS[config])
    assert r.converged
    assert_kkt(h, g, lo, hi, r.x)
    np.testing.assert_allclose(r.x, solve_box_qp(h, g, lo, hi).x, atol=1e-10)


@pytest.mark.parametrize("config", CONFIGS)
@pytest.mark.parametrize("sparse", [False, True])
def test_all_bounds_active(rng, config, sparse):
    n = 5
    h = _sparse_spd(rng, n) if sparse else _dense_spd(rng, n)
    sign = rng.choice([-1.0, 1.0], size=n)
    g = 1e3 * sign * (1 + rng.random(n))                      # pushes every variable out
    lo, hi = -np.ones(n), np.ones(n)
    r = solve_box_qp(h, g, lo, hi, **CONFIGS[config])
    assert r.converged and (r.at_lower | r.at_upper).all()
    np.testing.assert_array_equal(r.x, sign)
    assert_kkt(h, g, lo, hi, r.x)
    np.testing.assert_array_equal(r.x, brute_force(h, g, lo, hi))


@pytest.mark.parametrize("config", CONFIGS)
def test_equal_bounds_fix_variables(rng, config):
    n = 6
    h, g = _dense_spd(rng, n), rng.normal(size=n) * 3
    lo, hi = _box(rng, n, "mixed")
    fixed = np.array([True, False, True, False, False, False])
    lo[fixed] = hi[fixed] = [0.25, -0.4]
    r = solve_box_qp(h, g, lo, hi, **CONFIGS[config])
    assert r.converged
    assert np.all(r.x[fixed] == lo[fixed]) and np.all(r.at_lower[fixed] & r.at_upper[fixed])
    assert_kkt(h, g, lo, hi, r.x)
    np.testing.assert_allclose(r.x, brute_force(h, g, lo, hi), atol=1e-9)
    # every variable fixed: the box is a point
    everything = solve_box_qp(h, g, lo * 0 + 0.1, hi * 0 + 0.1, **CONFIGS[config])
    assert everything.converged and np.all(everything.x == 0.1)


def test_projected_newton_takes_over_when_the_primal_dual_start_stops(rng):
    n = 80
    h, g = _dense_spd(rng, n, ridge=1e-3), rng.normal(size=n) * 3
    lo, hi = _box(rng, n, "active")
    r = solve_box_qp(h, g, lo, hi, pdas_rounds=1)
    assert r.method == "projected-newton" and r.converged
    assert_kkt(h, g, lo, hi, r.x)
    full = solve_box_qp(h, g, lo, hi)
    assert full.method in ("primal-dual", "projected-newton") and full.converged
    np.testing.assert_allclose(r.x, full.x, atol=1e-9)


def test_non_convergence_is_reported(rng):
    n = 40
    h, g = _dense_spd(rng, n), rng.normal(size=n) * 3
    lo, hi = _box(rng, n, "active")
    r = solve_box_qp(h, g, lo, hi, method="active-set", max_iter=3)
    assert not r.converged and r.kkt_residual > 1e-10 and r.iterations <= 3
    assert np.all(r.x >= lo) and np.all(r.x <= hi)
    with pytest.warns(QPConvergenceWarning):
        box_qp(h, g, lo, hi, method="active-set", max_iter=3)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        box_qp(h, g, lo, hi)


def test_kkt_residual_and_input_checks(rng):
    n = 8
    h, g = _dense_spd(rng, n), rng.normal(size=n)
    lo, hi = -np.ones(n), np.ones(n)
    x = box_qp(h, g, lo, hi)
    assert kkt_residual(h, g, lo, hi, x) < 1e-12
    assert kkt_residual(sp.csr_matrix(h), g, lo, hi, x) < 1e-12
    assert kkt_residual(h, g, lo, hi, np.zeros(n)) > 1e-3
    assert kkt_residual(h, g, lo, hi, np.full(n, 2.0)) == np.inf
    with pytest.raises(ValueError, match="lower"):
        box_qp(h, g, hi, lo)
    with pytest.raises(ValueError, match="method"):
        box_qp(h, g, lo, hi, method="simplex")
    with pytest.raises(ValueError, match="positive definite"):
        box_qp(-h, g, lo, hi)
    with pytest.raises(ValueError, match="H must be"):
        box_qp(h[:-1, :-1], g, lo, hi)


def test_box_qp_matches_a_bounded_quasi_newton_solution(rng):
    n = 12
    r = rng.normal(size=(n, n))
    h = r @ r.T + 0.5 * np.eye(n)
    g = rng.normal(size=n) * 3
    lo, hi = -0.3 * np.ones(n), 0.4 * np.ones(n)
    x = box_qp(h, g, lo, hi)
    assert np.all(x >= lo) and np.all(x <= hi)
    f = lambda z: (0.5 * z @ h @ z - g @ z, h @ z - g)           # noqa: E731
    ref = minimize_lbfgsb(f, np.zeros(n), (lo, hi), 2000, 1e1, 1e-12)
    assert f(x)[0] <= ref.value + 1e-9
    # KKT: free variables have zero gradient, bound ones point out of the box
    grad = h @ x - g
    free = (x > lo + 1e-9) & (x < hi - 1e-9)
    assert np.abs(grad[free]).max(initial=0) < 1e-8
    assert np.all(grad[np.isclose(x, lo)] >= -1e-8) and np.all(grad[np.isclose(x, hi)] <= 1e-8)


# -- batches of 3-variable problems -------------------------------------------------------------
def test_box_qp3_is_optimal(rng):
    a = rng.normal(size=(60, 3, 3))
    h = a @ a.transpose(0, 2, 1)
    g = rng.normal(size=(60, 3)) * 3
    lo, hi = -np.ones((60, 3)), np.ones((60, 3))
    x = box_qp3(h, g, lo, hi)
    x_cd = box_qp3(h, g, lo, hi, x0=np.zeros((60, 3)), sweeps=50)
    for i in range(60):
        r = minimize(lambda z: 0.5 * z @ h[i] @ z - g[i] @ z, np.zeros(3),
                     jac=lambda z: h[i] @ z - g[i], bounds=[(-1, 1)] * 3, method="L-BFGS-B",
                     options=dict(ftol=1e-15, gtol=1e-12))
        f = 0.5 * x[i] @ h[i] @ x[i] - g[i] @ x[i]
        assert f <= r.fun + 1e-9
        f_cd = 0.5 * x_cd[i] @ h[i] @ x_cd[i] - g[i] @ x_cd[i]
        assert f_cd <= 1e-12                       # never worse than the start x0 = 0 (f = 0)
        assert f_cd <= r.fun + 1e-6 * max(1.0, abs(r.fun))   # and converged to the optimum


def test_box_qp3_agrees_with_the_general_solver(rng):
    k = 200
    a = rng.normal(size=(k, 3, 3))
    h = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3)
    g = rng.normal(size=(k, 3)) * 3
    lo, hi = -rng.random((k, 3)), rng.random((k, 3))
    x = box_qp3(h, g, lo, hi)
    assert np.all(x >= lo - 1e-9) and np.all(x <= hi + 1e-9)
    for i in range(k):
        ref = solve_box_qp(h[i], g[i], lo[i], hi[i])
        assert ref.converged
        # box_qp3 adds a 1e-9 relative ridge to H
        np.testing.assert_allclose(x[i], ref.x, atol=1e-7)


def test_a_cycle_of_the_primal_dual_iteration_is_left_by_projected_newton():
    # a 3-variable problem on which "fix all violators, free all wrong multipliers" cycles
    rng = np.random.default_rng(809)
    n = int(rng.integers(2, 6))
    r = rng.normal(size=(n, n))
    h = r @ r.T + 1e-2 * np.eye(n)
    g = rng.normal(size=n) * 3
    lo, hi = -np.ones(n), np.ones(n)
    res = solve_box_qp(h, g, lo, hi)
    assert res.method == "projected-newton" and res.converged
    assert_kkt(h, g, lo, hi, res.x)
    np.testing.assert_allclose(res.x, brute_force(h, g, lo, hi), atol=1e-9)
    np.testing.assert_allclose(solve_box_qp(h, g, lo, hi, method="active-set").x, res.x,
                               atol=1e-9)


@pytest.mark.parametrize("d", [1, 2, 4])
def test_box_qp3_other_sizes_match_the_general_solver(d):
    """Wavelet models with 1, 2 (or more than 3) components per mode: box_qp3 pads or falls
    back, and agrees with the general box QP (a 2 × 2 model crashed the §5.3 comparison)."""
    from facespace.fitting.qp import box_qp, box_qp3
    rng = np.random.default_rng(d)
    k = 40
    a = rng.normal(size=(k, d + 2, d))
    h = a.transpose(0, 2, 1) @ a
    g = rng.normal(size=(k, d)) * 3
    lo, hi = -np.ones((k, d)) * 0.5, np.ones((k, d)) * 0.5
    for x0 in (None, np.zeros((k, d))):
        x = box_qp3(h, g, lo, hi, x0)
        assert x.shape == (k, d) and np.all((x >= lo - 1e-9) & (x <= hi + 1e-9))
        ref = np.stack([box_qp(h[i], g[i], lo[i], hi[i]) for i in range(k)])
        f = lambda z: 0.5 * np.einsum("ki,kij,kj->k", z, h, z) - (g * z).sum(1)  # noqa: E731
        if x0 is None:
            np.testing.assert_allclose(f(x), f(ref), atol=1e-8)
        else:
            assert np.all(f(x) <= f(np.zeros((k, d))) + 1e-12)


@pytest.mark.parametrize("d", [4, 5])
def test_box_qp3_singular_local_problems(d):
    """More local components than a wavelet coefficient's 3 coordinates: H = PᵀP with P of
    shape (3, d) is singular (a 5 × 5 wavelet model's fit raised LinAlgError). The batch
    reaches the box optimum of the semi-definite problem, compared with an enumeration of
    every free / lower / upper pattern (minimum-norm solves on the free variables)."""
    from itertools import product

    rng = np.random.default_rng(10 + d)
    k = 30
    p = rng.normal(size=(k, 3, d))
    h = p.transpose(0, 2, 1) @ p
    g = (p.transpose(0, 2, 1) @ rng.normal(size=(k, 3, 1)) * 3)[..., 0]
    lo, hi = -np.ones((k, d)) * 0.4, np.ones((k, d)) * 0.4
    x = box_qp3(h, g, lo, hi)
    assert np.all((x >= lo - 1e-9) & (x <= hi + 1e-9))
    f = lambda z, i: 0.5 * z @ h[i] @ z - g[i] @ z                          # noqa: E731
    for i in range(k):
        best = np.inf
        for pat in product((0, 1, 2), repeat=d):
            pat = np.array(pat)
            z = np.where(pat == 1, lo[i], np.where(pat == 2, hi[i], 0.0))
            free = pat == 0
            if free.any():
                rhs = g[i][free] - h[i][np.ix_(free, ~free)] @ z[~free]
                z[free] = np.linalg.lstsq(h[i][np.ix_(free, free)], rhs, rcond=None)[0]
            if np.all((z >= lo[i] - 1e-9) & (z <= hi[i] + 1e-9)):
                best = min(best, f(z, i))
        assert f(x[i], i) <= best + 1e-7 * (1 + abs(best))
