"""Box-constrained convex quadratic programs: the QP solvers of every fit, in one place.

All solvers minimise

    q(x) = ½ xᵀ H x − gᵀ x    subject to    lower ≤ x ≤ upper

(note the sign: ``g`` is the right-hand side, the unconstrained minimiser is ``H⁻¹ g``).

* :func:`solve_box_qp` (and :func:`box_qp`, which returns ``x`` only): one problem with a dense
  or ``scipy.sparse`` symmetric positive-definite ``H`` — the expression curve and the identity
  of the sequence fit (:func:`facespace.fitting.sequence.block_coordinate_solve`). Two methods,
  both ending at a point that satisfies the KKT conditions to a relative tolerance (or saying
  that they did not):

  - ``"projected-newton"`` (default): a primal-dual active-set iteration first (the semismooth
    Newton method of Hintermüller, Ito & Kunisch 2002: all variables that leave the box are
    fixed at their bounds and all bound variables with a wrong-signed multiplier released at
    once; it ends in a few factorisations on the problems of the fits, but it can cycle on a
    general SPD matrix), then, if its result is not a KKT point, Bertsekas' (1982) projected
    Newton method with an Armijo search along the projection arc, which converges from any
    feasible point and, under strict complementarity, identifies the active set in finitely
    many steps;
  - ``"active-set"``: the primal active-set method of Nocedal & Wright (2006), Algorithm 16.3,
    specialised to bounds — one constraint added (the blocking bound of a step) or removed (the
    most negative multiplier) per iteration; exact, but slower when many bounds change.

* :func:`box_qp3`: a batch of 3-variable problems (the per-coefficient problems of the wavelet
  fits): closed form, one active-set step with a KKT check, then either enumeration of all 27
  active sets or, given a feasible start, projected coordinate descent.

References
----------
Bertsekas, D. P. (1982). Projected Newton methods for optimization problems with simple
constraints. SIAM J. Control Optim. 20(2), 221–246.
Hintermüller, M., Ito, K. & Kunisch, K. (2002). The primal-dual active set strategy as a
semismooth Newton method. SIAM J. Optim. 13(3), 865–888.
Nocedal, J. & Wright, S. J. (2006). Numerical Optimization, 2nd ed., Springer, ch. 16 (§16.5
active-set methods for convex QP, Algorithm 16.3; §16.7 gradient projection).
"""
from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

__all__ = ["BoxQPResult", "QPConvergenceWarning", "box_qp", "box_qp3", "kkt_residual",
           "solve_box_qp"]

METHODS = ("projected-newton", "active-set")


class QPConvergenceWarning(RuntimeWarning):
    """A box QP stopped before its KKT conditions held to the requested tolerance."""


@dataclass(frozen=True)
class BoxQPResult:
    """Result of :func:`solve_box_qp`.

    Attributes
    ----------
    x : ndarray, shape (n,)
        The solution; always inside the box.
    converged : bool
        Whether the KKT conditions hold to ``tol`` (see :func:`kkt_residual`).
    kkt_residual : float
        The relative KKT residual at ``x``.
    iterations : int
        Linear solves (factorisations of a reduced ``H``) in all stages.
    method : str
        ``"primal-dual"`` (the primal-dual active-set start was already optimal),
        ``"projected-newton"`` or ``"active-set"``.
    at_lower, at_upper : ndarray of bool, shape (n,)
        Variables at their lower / upper bound (both where ``lower == upper``).
    """

    x: np.ndarray
    converged: bool
    kkt_residual: float
    iterations: int
    method: str
    at_lower: np.ndarray
    at_upper: np.ndarray


# -- one problem with a dense or sparse H -----------------------------------------------------
class _Hessian:
    """``H`` with products and reduced solves ``H[F, F] y = r``; dense or sparse."""

    def __init__(self, h, n: int):
        self.sparse = sp.issparse(h)
        if self.sparse:
            self.h = h if h.format == "csr" and h.dtype == float else sp.csr_matrix(h, dtype=float)
            if not self.h.has_canonical_format:          # sorted, no duplicates (a copy)
                self.h = self.h.copy()
                self.h.sum_duplicates()
        else:
            self.h = np.asarray(h, dtype=float)
        if self.h.shape != (n, n):
            raise ValueError(f"H must be ({n}, {n}), got {self.h.shape}")
        self.diag = np.asarray(self.h.diagonal(), float)
        if not np.all(np.isfinite(self.diag)) or np.any(self.diag <= 0):
            raise ValueError("H must be positive definite (its diagonal is not positive)")
        self._abs = None

    def __matmul__(self, x: np.ndarray) -> np.ndarray:
        return self.h @ x

    def scale(self, g: np.ndarray, x: np.ndarray) -> float:
        """``max(‖g‖∞, ‖|H| |x|‖∞)``: the size of the terms of ``∇q = H x − g``."""
        if self._abs is None:
            self._abs = abs(self.h) if self.sparse else np.abs(self.h)
        return max(float(np.abs(g).max(initial=0.0)),
                   float((self._abs @ np.abs(x)).max(initial=0.0)))

    def _sparse_block(self, idx: np.ndarray) -> sp.csc_matrix:
        """``H[idx, idx]`` in CSC form, read off the CSR arrays (``H`` symmetric, so the rows
        of the CSR block are the columns of the CSC one)."""
        h = self.h
        pos = np.full(h.shape[0], -1)
        pos[idx] = np.arange(len(idx))
        start, count = h.indptr[idx], np.diff(h.indptr)[idx]
        entries = np.repeat(start - np.cumsum(count) + count, count) + np.arange(count.sum())
        col = pos[h.indices[entries]]
        keep = col >= 0
        rows = np.repeat(np.arange(len(idx)), count)[keep]
        indptr = np.zeros(len(idx) + 1, dtype=np.int64)
        np.cumsum(np.bincount(rows, minlength=len(idx)), out=indptr[1:])
        return sp.csc_matrix((h.data[entries][keep], col[keep], indptr),
                             shape=(len(idx), len(idx)))

    def solve(self, free: np.ndarray, rhs: np.ndarray) -> np.ndarray:
        """Solve ``H[free, free] y = rhs``: SuperLU in symmetric mode with a minimum-degree
        ordering of ``Hᵀ + H`` (sparse) or LAPACK's LU (dense, small)."""
        everything = bool(free.all())
        if self.sparse:
            if everything:
                hff = self.h.T          # CSC view of the symmetric matrix, no copy
            else:
                hff = self._sparse_block(np.flatnonzero(free))
            return spla.splu(hff, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                             options={"SymmetricMode": True}).solve(rhs)
        hff = self.h if everything else self.h[np.ix_(free, free)]
        return np.linalg.solve(hff, rhs)


def _bound_masks(x, lower, upper, fixed):
    at_lo = fixed | (x <= lower)
    at_hi = fixed | (x >= upper)
    return at_lo, at_hi


def _residual(hess: _Hessian, g, lower, upper, fixed, x, grad) -> float:
    """Relative KKT residual (see :func:`kkt_residual`) with the gradient given."""
    r = np.abs(grad)
    at_lo, at_hi = _bound_masks(x, lower, upper, fixed)
    r[at_lo] = np.maximum(-grad[at_lo], 0.0)
    r[at_hi & ~at_lo] = np.maximum(grad[at_hi & ~at_lo], 0.0)
    r[fixed] = 0.0
    worst = float(r.max(initial=0.0))
    if worst == 0.0:
        return 0.0
    scale = hess.scale(g, x)
    return worst / scale if scale > 0 else np.inf


def kkt_residual(h, g: np.ndarray, lower: np.ndarray, upper: np.ndarray, x: np.ndarray) -> float:
    """Relative violation of the KKT conditions of the box QP at a feasible ``x``.

    With ``∇q = H x − g`` the conditions are ``∇q_i = 0`` for ``lower_i < x_i < upper_i``,
    ``∇q_i ≥ 0`` at a lower and ``∇q_i ≤ 0`` at an upper bound (the bound multipliers are
    non-negative; Nocedal & Wright 2006, §16.4); nothing for
    ``lower_i == upper_i``. The largest violation is divided by
    ``max(‖g‖∞, ‖|H| |x|‖∞)``, the size of the terms that make up ``∇q``.

    Parameters
    ----------
    h : ndarray or sparse matrix, shape (n, n)
    g, lower, upper, x : ndarray, shape (n,)

    Returns
    -------
    float
        0 at an exact KKT point; ``inf`` if ``x`` is outside the box.
    """
    g = np.asarray(g, float)
    x = np.asarray(x, float)
    lower, upper = np.broadcast_to(lower, g.shape), np.broadcast_to(upper, g.shape)
    if np.any(x < lower) or np.any(x > upper):
        return np.inf
    hess = _Hessian(h, len(g))
    return _residual(hess, g, lower, upper, lower == upper, x, hess @ x - g)


def _objective(hess: _Hessian, g, x) -> float:
    return float(0.5 * x @ (hess @ x) - g @ x)


def _primal_dual(hess: _Hessian, g, lower, upper, fixed, x0, rounds: int, tol: float):
    """Primal-dual active-set iteration (Hintermüller, Ito & Kunisch 2002).

    Starts from the bounds active at ``x0``; each round solves the problem with the current
    bound variables fixed, then fixes every free variable outside the box at the violated bound
    and frees every bound variable whose multiplier has the wrong sign. Returns
    ``(x, solves, converged)``; ``converged`` means the sets did not change (a KKT point);
    otherwise ``x`` may lie outside the box. Stops early when a pair of sets repeats (a cycle).
    """
    at_lo = fixed | (x0 <= lower)
    at_hi = (x0 >= upper) & ~at_lo
    seen = set()
    x = x0
    for k in range(rounds):
        free = ~(at_lo | at_hi)
        x = np.where(at_lo, lower, np.where(at_hi, upper, 0.0))
        if free.any():
            x[free] = hess.solve(free, (g - hess @ x)[free])
        grad = hess @ x - g
        lo_v, hi_v = free & (x < lower), free & (x > upper)
        release = (at_lo & ~fixed & (grad < 0)) | (at_hi & (grad > 0))
        if release.any():                  # multipliers within round-off of 0 are kept
            slack = tol * hess.scale(g, x)
            release &= np.abs(grad) > slack
        if not (lo_v.any() or hi_v.any() or release.any()):
            return x, k + 1, True
        seen.add((at_lo.tobytes(), at_hi.tobytes()))
        at_lo = (at_lo | lo_v) & ~release
        at_hi = (at_hi | hi_v) & ~release
        if (at_lo.tobytes(), at_hi.tobytes()) in seen:
            return x, k + 1, False
    return x, rounds, False


def _projected_newton(hess: _Hessian, g, lower, upper, fixed, x, tol: float, max_iter: int,
                      sigma: float = 1e-4, beta: float = 0.5, epsilon: float = 0.1):
    """Bertsekas' (1982) projected Newton method for a box QP, from a feasible ``x``.

    Iteration: ``w = ‖x − P[x − D⁻¹∇q]‖`` (``D = diag H``); the ε-active set holds the
    variables within ``ε_i = min(epsilon · (upper_i − lower_i), w)`` of a bound whose gradient
    points out of the box; the step is Newton's on the other variables
    (``d_F = −H_FF⁻¹ ∇q_F``) and scaled steepest descent (``d_A = −∇q_A / H_AA``) on the
    ε-active ones, projected back onto the box, with Armijo's rule along the projection arc
    (Bertsekas 1982, §2). Returns ``(x, solves, converged, residual)``.
    """
    width = upper - lower
    solves = 0
    residual = np.inf
    for _ in range(max_iter):
        grad = hess @ x - g
        residual = _residual(hess, g, lower, upper, fixed, x, grad)
        if residual <= tol:
            return x, solves, True, residual
        w = float(np.linalg.norm(x - np.clip(x - grad / hess.diag, lower, upper)))
        eps = np.minimum(epsilon * width, w)
        active = fixed | ((x <= lower + eps) & (grad > 0)) | ((x >= upper - eps) & (grad < 0))
        free = ~active
        d = -grad / hess.diag
        d[fixed] = 0.0
        slope = 0.0
        if free.any():
            d[free] = hess.solve(free, -grad[free])
            solves += 1
            slope = float(grad[free] @ d[free])            # < 0: H_FF is positive definite
        alpha = 1.0
        for _ in range(60):
            xn = np.clip(x + alpha * d, lower, upper)
            s = xn - x
            if not s.any():
                return x, solves, False, residual           # stagnation (round-off)
            decrease = -float(grad @ s + 0.5 * s @ (hess @ s))
            wanted = sigma * (-alpha * slope + float(grad[active] @ (x[active] - xn[active])))
            if decrease >= wanted and decrease > 0:
                break
            alpha *= beta
        else:
            return x, solves, False, residual
        x = xn
    residual = _residual(hess, g, lower, upper, fixed, x, hess @ x - g)
    return x, solves, residual <= tol, residual


def _active_set(hess: _Hessian, g, lower, upper, fixed, x, tol: float, max_iter: int):
    """Primal active-set method for a box QP (Nocedal & Wright 2006, Algorithm 16.3).

    The working set starts as the bounds active at the feasible ``x``. On a working set the
    step is the equality-constrained minimiser; a bound blocking it is added (one per step),
    and at a minimiser of the working set the bound with the most negative multiplier
    (``∇q_i`` at a lower bound, ``−∇q_i`` at an upper one) is removed, until none is negative.
    Returns ``(x, solves, converged, residual)``.
    """
    w_lo = fixed | (x <= lower)
    w_hi = (x >= upper) & ~w_lo
    solves = 0
    residual = np.inf
    for _ in range(max_iter):
        grad = hess @ x - g
        free = ~(w_lo | w_hi)
        scale = hess.scale(g, x)
        if np.abs(grad[free]).max(initial=0.0) <= tol * scale:
            # a minimiser on the working set: check the multipliers, drop the worst one
            mult = np.where(w_lo & ~fixed, grad, np.where(w_hi, -grad, np.inf))
            j = int(np.argmin(mult))
            if mult[j] >= -tol * scale:
                residual = _residual(hess, g, lower, upper, fixed, x, grad)
                return x, solves, residual <= tol, residual
            w_lo[j] = w_hi[j] = False
            continue
        p = np.zeros_like(x)
        p[free] = hess.solve(free, -grad[free])
        solves += 1
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = np.where(p < 0, (lower - x) / p, np.where(p > 0, (upper - x) / p, np.inf))
        ratio[~free] = np.inf
        j = int(np.argmin(ratio))
        alpha = min(1.0, max(float(ratio[j]), 0.0))
        x = np.clip(x + alpha * p, lower, upper)
        if alpha < 1.0:                                    # a blocking bound joins the set
            if p[j] < 0:
                x[j], w_lo[j] = lower[j], True
            else:
                x[j], w_hi[j] = upper[j], True
    residual = _residual(hess, g, lower, upper, fixed, x, hess @ x - g)
    return x, solves, residual <= tol, residual


def solve_box_qp(h, g: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                 x0: np.ndarray | None = None, method: str = "projected-newton",
                 tol: float = 1e-10, max_iter: int | None = None,
                 pdas_rounds: int = 30) -> BoxQPResult:
    """Minimise ``½ xᵀ H x − gᵀ x`` subject to ``lower ≤ x ≤ upper``.

    Parameters
    ----------
    h : ndarray or scipy.sparse matrix, shape (n, n)
        Symmetric positive definite.
    g : ndarray, shape (n,)
        Linear term (with a minus sign in the objective).
    lower, upper : ndarray, shape (n,) or broadcastable
        The box; ``lower ≤ upper``, equal entries fix a variable, infinite ones are allowed.
    x0 : ndarray, shape (n,), optional
        Start (need not be feasible: it is clipped to the box); its active bounds are the
        first guess of the active set. Default: the projection of 0.
    method : {"projected-newton", "active-set"}
        ``"projected-newton"``: the primal-dual active-set iteration (``pdas_rounds`` solves at
        most), then, unless that ended at a KKT point, Bertsekas' projected Newton method from
        the better of its (clipped) result and ``x0``. ``"active-set"``: Nocedal & Wright's
        Algorithm 16.3 from ``x0``. See the module docstring.
    tol : float
        Relative KKT tolerance (:func:`kkt_residual`).
    max_iter : int, optional
        Iterations of the projected Newton / active-set stage; default ``max(100, 5 n)``.
    pdas_rounds : int
        Solves of the primal-dual start (0: start projected Newton from ``x0`` at once).

    Returns
    -------
    BoxQPResult
    """
    if method not in METHODS:
        raise ValueError(f"unknown box-QP method {method!r}; one of {', '.join(METHODS)}")
    g = np.asarray(g, float).ravel()
    n = len(g)
    lower = np.array(np.broadcast_to(np.asarray(lower, float), (n,)))
    upper = np.array(np.broadcast_to(np.asarray(upper, float), (n,)))
    if np.any(lower > upper) or np.any(np.isnan(lower) | np.isnan(upper)):
        raise ValueError("box QP: lower bounds must not exceed the upper ones")
    if not np.all(np.isfinite(g)):
        raise ValueError("box QP: g must be finite")
    hess = _Hessian(h, n)
    fixed = lower == upper
    start = np.zeros(n) if x0 is None else np.asarray(x0, float).ravel()
    if start.shape != (n,):
        raise ValueError(f"box QP: x0 must have {n} entries, got {start.shape}")
    start = np.clip(start, lower, upper)
    max_iter = max(100, 5 * n) if max_iter is None else int(max_iter)
    solves = 0
    if method == "active-set":
        x, solves, ok, res = _active_set(hess, g, lower, upper, fixed, start, tol, max_iter)
    else:
        x = start
        ok = False
        if pdas_rounds > 0:
            xp, solves, ok = _primal_dual(hess, g, lower, upper, fixed, start, pdas_rounds, tol)
            xp = np.clip(xp, lower, upper)
            res = _residual(hess, g, lower, upper, fixed, xp, hess @ xp - g)
            ok = ok and res <= tol
            if ok:
                method = "primal-dual"
            if ok or _objective(hess, g, xp) < _objective(hess, g, start):
                x = xp
        if not ok:
            x, more, ok, res = _projected_newton(hess, g, lower, upper, fixed, x, tol,
                                                 max_iter)
            solves += more
    at_lo, at_hi = _bound_masks(x, lower, upper, fixed)
    return BoxQPResult(x, bool(ok), float(res), solves, method, at_lo, at_hi)


def box_qp(h, g: np.ndarray, lower: np.ndarray, upper: np.ndarray,
           x0: np.ndarray | None = None, **options) -> np.ndarray:
    """:func:`solve_box_qp`, returning the solution only.

    Parameters
    ----------
    h : ndarray or scipy.sparse matrix, shape (n, n)
        Symmetric positive definite.
    g, lower, upper : ndarray, shape (n,)
    x0 : ndarray, shape (n,), optional
    **options
        ``method``, ``tol``, ``max_iter``, ``pdas_rounds`` of :func:`solve_box_qp`.

    Returns
    -------
    ndarray, shape (n,)
        The minimiser of ``½ xᵀ H x − gᵀ x`` in the box. Warns with
        :class:`QPConvergenceWarning` if the KKT conditions do not hold to ``tol``.
    """
    r = solve_box_qp(h, g, lower, upper, x0, **options)
    if not r.converged:
        warnings.warn(f"box QP ({r.method}, n = {len(r.x)}) stopped after {r.iterations} "
                      f"solves with relative KKT residual {r.kkt_residual:.1e}",
                      QPConvergenceWarning, stacklevel=2)
    return r.x


# -- batches of 3-variable problems -------------------------------------------------------------
_PATTERNS = np.array(np.meshgrid(*[np.arange(3)] * 3, indexing="ij")).reshape(3, -1).T


def _solve_sym3(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Batched solve of symmetric 3 × 3 systems by the adjugate (no LAPACK call overhead).

    ``h`` (k, 3, 3), ``g`` (k, 3) -> (k, 3).
    """
    a, b, c = h[:, 0, 0], h[:, 0, 1], h[:, 0, 2]
    d, e, f = h[:, 1, 1], h[:, 1, 2], h[:, 2, 2]
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    det = a * A + b * B + c * C
    det = np.where(np.abs(det) > 1e-300, det, 1e-300)
    x0 = (A * g[:, 0] + B * g[:, 1] + C * g[:, 2]) / det
    x1 = (B * g[:, 0] + D * g[:, 1] + E * g[:, 2]) / det
    x2 = (C * g[:, 0] + E * g[:, 1] + F * g[:, 2]) / det
    return np.stack([x0, x1, x2], 1)


def _box_qp_enumerate(h, g, lo, hi):
    """Exact minimisers of a batch by enumeration, ``h`` (k, 3, 3), the rest (k, 3) -> (k, 3).

    All 27 free / lower / upper patterns of 3 variables at once: each pattern's reduced
    system is the full one with the fixed rows and columns replaced by the identity; the best
    feasible candidate wins (the optimum is one of the candidates).
    """
    free = (_PATTERNS == 0).astype(float)                            # (P, 3)
    xc = np.where(_PATTERNS[:, None, :] == 1, lo[None], np.where(
        _PATTERNS[:, None, :] == 2, hi[None], 0.0))                  # (P, k, 3)
    ff = free[:, :, None] * free[:, None, :]
    m = h[None] * ff[:, None] + np.eye(3)[None, None] * (1 - free)[:, None, :, None]
    rhs = free[:, None, :] * (g[None] - (h[None] @ xc[..., None])[..., 0]) + xc
    p, k = xc.shape[:2]
    x = _solve_sym3(m.reshape(p * k, 3, 3), rhs.reshape(p * k, 3)).reshape(p, k, 3)
    ok = np.all((x >= lo[None] - 1e-9) & (x <= hi[None] + 1e-9), axis=2)
    f = 0.5 * ((h[None] @ x[..., None])[..., 0] * x).sum(2) - (g[None] * x).sum(2)
    f = np.where(ok, f, np.inf)
    return x[np.argmin(f, axis=0), np.arange(k)]


def _masked_solve(h, g, lo, hi, at_lo, at_hi):
    """Minimisers with the variables of ``at_lo`` / ``at_hi`` (k, d) fixed at their bounds."""
    xc = np.where(at_lo, lo, np.where(at_hi, hi, 0.0))
    free = (~(at_lo | at_hi)).astype(float)
    d = h.shape[-1]
    m = h * (free[:, :, None] * free[:, None, :]) + np.eye(d)[None] * (1 - free)[:, :, None]
    rhs = free * (g - (h @ xc[..., None])[..., 0]) + xc
    return _solve_sym(m, rhs)


def _solve_sym(h: np.ndarray, g: np.ndarray) -> np.ndarray:
    """Batched symmetric solves, (k, d, d) and (k, d) -> (k, d): by the adjugate for d = 3."""
    return _solve_sym3(h, g) if h.shape[-1] == 3 else np.linalg.solve(h, g[..., None])[..., 0]


def box_qp3(h: np.ndarray, g: np.ndarray, lo: np.ndarray, hi: np.ndarray,
            x0: np.ndarray | None = None, sweeps: int = 6) -> np.ndarray:
    """Minimisers of ``½ xᵀ H x − gᵀ x`` on boxes, for a batch of 3-variable problems (fewer
    variables are padded to three; more take the same steps with LAPACK solves, and the
    problems left after the active-set step are solved one by one with :func:`box_qp`).

    Problems whose unconstrained minimiser lies in the box are done, then those settled by one
    active-set step (violated variables fixed at their bounds, KKT conditions checked; Nocedal
    & Wright 2006, §16.5). The rest are solved exactly by enumerating every pattern of free /
    lower / upper variables (the optimum is one of the candidates, and every candidate is
    feasible) — or, given a feasible start ``x0``, by ``sweeps`` of projected coordinate
    descent from it, which never increases the objective but need not reach the optimum (the
    fast path of the wavelet fits, which revisit every problem).

    Parameters
    ----------
    h : ndarray, shape (k, d, d)
        Symmetric positive semi-definite (a relative ``1e-9`` ridge is added).
    g, lo, hi : ndarray, shape (k, d)
    x0 : ndarray, shape (k, d), optional
        Feasible starts; selects coordinate descent instead of enumeration.
    sweeps : int
        Coordinate-descent sweeps.

    Returns
    -------
    ndarray, shape (k, d)
    """
    d = g.shape[1]
    if d < 3:
        # fewer variables (a model with 1 or 2 components per mode): padded with variables
        # fixed at 0 (their rows and columns of H are the identity, so they do not couple)
        k, pad = len(g), 3 - d
        hp = np.zeros((k, 3, 3))
        hp[:, :d, :d] = h
        hp[:, d:, d:] = np.eye(pad)
        z = np.zeros((k, pad))
        xp = box_qp3(hp, np.hstack([g, z]), np.hstack([lo, z]), np.hstack([hi, z]),
                     None if x0 is None else np.hstack([x0, z]), sweeps)
        return xp[:, :d]
    # the ridge makes H definite; with more than 3 variables (more local components than a
    # wavelet coefficient's 3 coordinates) H = PᵀP is singular without it
    h = h + np.eye(d) * (1e-12 + 1e-9 * np.trace(h, axis1=1, axis2=2))[:, None, None]
    x = _solve_sym(h, g)
    bad = np.flatnonzero(((x < lo - 1e-12) | (x > hi + 1e-12)).any(1))
    if len(bad):
        # one active-set step (fix the violated variables at their bounds), then KKT check
        hb, gb, lb, ub, xb = h[bad], g[bad], lo[bad], hi[bad], x[bad]
        at_lo, at_hi = xb < lb, xb > ub
        x1 = _masked_solve(hb, gb, lb, ub, at_lo, at_hi)
        grad = (hb @ x1[..., None])[..., 0] - gb
        ok = (np.all((x1 >= lb - 1e-9) & (x1 <= ub + 1e-9), axis=1)
              & ~np.any((at_lo & (grad < -1e-9)) | (at_hi & (grad > 1e-9)), axis=1))
        x[bad[ok]] = x1[ok]
        rest = bad[~ok]
        if len(rest) and x0 is None and d == 3:
            x[rest] = _box_qp_enumerate(h[rest], g[rest], lo[rest], hi[rest])
        elif len(rest) and x0 is None:                  # 3^d patterns: one exact QP each
            x[rest] = [box_qp(h[i], g[i], lo[i], hi[i]) for i in rest]
        elif len(rest):
            hr, gr, lr, ur = h[rest], g[rest], lo[rest], hi[rest]
            xr = np.clip(x0[rest], lr, ur)
            diag = np.maximum(np.diagonal(hr, axis1=1, axis2=2), 1e-300)
            for _ in range(sweeps):
                for i in range(d):
                    r = gr[:, i] - (hr[:, i] * xr).sum(1) + hr[:, i, i] * xr[:, i]
                    xr[:, i] = np.clip(r / diag[:, i], lr[:, i], ur[:, i])
            x[rest] = xr
    return x
