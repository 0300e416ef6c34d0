"""Batched multi-start least-squares projection onto a bilinear model.

Solves, for many targets at once, the reduced problem of
:func:`facespace.models.multilinear.bilinear_least_squares`,

    min over (w2, w3) of  ‖R (w2 ⊗ w3) − t‖²,

with ``R`` (n, n), ``n = m2·m3`` (column index ``a·m3 + b``), with the same multi-start strategy
and the same steps, vectorised over all targets and all starts instead of one small solve at a
time:

1. starts for ``w3``: the given mean ``w̄3``, the rank-1 start from the unconstrained solution
   ``z = R⁺t`` reshaped to (m2, m3), each given start (e.g. the training coefficients of the
   fixed mode) and ``random_starts`` fixed pseudo-random directions of norm ``‖w̄3‖``;
2. a screen of three alternating-least-squares sweeps from every start (a sweep solves for
   ``w2`` given ``w3``, then for ``w3`` given ``w2``; it stops early when the error does not
   decrease);
3. the ``refine`` best starts per target get one more sweep (as many as
   ``bilinear_least_squares`` gives them: its refinement loop ends after its first sweep);
4. the best of them is polished by joint damped Newton (Levenberg-Marquardt) steps.

Everything is computed from the Gram form ``G = RᵀR``, ``h = Rᵀt``, ``‖t‖²``: for fixed ``w3``
the normal matrix of ``w2`` is ``M2(w3) = Σ_bb' w3_b w3_b' G[·b, ·b']`` and for fixed ``w2``
that of ``w3`` is ``M3(w2) = Σ_aa' w2_a w2_a' G[a·, a'·]``. Both are products of one small
matrix ``Γ`` (pairs ``a ≤ a'`` × pairs ``b ≤ b'``, the symmetrised ``G``) with the pair
products of the coefficients, so one sweep over ``B`` candidates is two matrix products of
about ``B·n²/4`` multiply-adds. The screen's error is ``‖t‖² − 2 w2ᵀ H w3 + w3ᵀ M3(w2) w3``
with ``H = h`` reshaped to (m2, m3); the polish, whose stopping test is relative to 1e-12,
uses ``(x − z)ᵀ G (x − z)`` with the unconstrained solution ``z``, which has no cancellation.
The polish of several problems of the same size (e.g. the folds of a leave-one-out
evaluation) runs as one batch (:func:`polish_gram`).
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cache, cached_property
from itertools import pairwise

import numpy as np
from scipy.linalg import solve_triangular

from .._threads import single_threaded

_LM_TRIALS = 20
_TRIAL_ROUNDS = (1, 2, 4, 13)      # dampings tried together per round (20 in all)


@cache
def _pairs(m: int) -> tuple[np.ndarray, np.ndarray]:
    """Index pairs ``(i, j)``, ``i ≤ j < m``, ordered by ``j`` then ``i``.

    The first ``k(k+1)/2`` pairs are those of the first ``k`` indices, so a model truncated
    to its first ``k`` components uses leading blocks.
    """
    j = np.concatenate([np.full(b + 1, b) for b in range(m)]).astype(np.intp)
    i = np.concatenate([np.arange(b + 1) for b in range(m)]).astype(np.intp)
    i.setflags(write=False)
    j.setflags(write=False)
    return i, j


@cache
def _pair_index(m: int) -> np.ndarray:
    """(m, m) matrix of the pair index of ``(min(i, j), max(i, j))``."""
    i, j = _pairs(m)
    idx = np.empty((m, m), np.intp)
    idx[i, j] = np.arange(len(i))
    idx[j, i] = np.arange(len(i))
    idx.setflags(write=False)
    return idx


@dataclass(frozen=True)
class BilinearGram:
    """Gram form of a reduced bilinear model ``R (w2 ⊗ w3)`` with ``G = RᵀR``.

    Build with :meth:`from_gram`; :meth:`leading` gives the model of the first ``k``
    components of ``w2`` (the leading ``k·m3`` block of ``G``) without recomputation.

    Attributes
    ----------
    gram : ndarray, shape (n, n)
        ``G = RᵀR``, ``n = m2·m3``, index ``a·m3 + b``.
    m2, m3 : int
    a2 : ndarray, shape (m2(m2+1)/2, m3(m3+1)/2)
        ``M2(w3)`` in pairs: ``M2[a, a'] = (a2 @ p3(w3))[pair(a, a')]`` with
        ``p3(w3)_{bb'} = w3_b w3_b'`` over pairs ``b ≤ b'``.
    a3 : ndarray, shape (m2(m2+1)/2, m3(m3+1)/2)
        ``M3(w2)`` in pairs: ``M3[b, b'] = (p2(w2) @ a3)[pair(b, b')]``.
    """

    gram: np.ndarray
    m2: int
    m3: int
    a2: np.ndarray
    a3: np.ndarray

    @classmethod
    def from_gram(cls, gram: np.ndarray, m2: int, m3: int) -> BilinearGram:
        """From ``G`` (n, n) of a model with ``m2 × m3`` components."""
        g = np.asarray(gram, float)
        g4 = g.reshape(m2, m3, m2, m3)
        f = g4 + g4.transpose(0, 3, 2, 1)                 # + G[a, b', a', b]
        f = f + f.transpose(2, 1, 0, 3)                   # + the same with a, a' swapped
        ia, ja = _pairs(m2)
        ib, jb = _pairs(m3)
        # f sums the (up to) four orderings; coincident indices count twice
        gamma = f[ia[:, None], ib[None, :], ja[:, None], jb[None, :]]
        gamma /= np.where(ia == ja, 2.0, 1.0)[:, None] * np.where(ib == jb, 2.0, 1.0)[None, :]
        half2 = np.where(ia == ja, 1.0, 0.5)
        half3 = np.where(ib == jb, 1.0, 0.5)
        return cls(g, m2, m3, gamma * half2[:, None], gamma * half3[None, :])

    def leading(self, k: int) -> BilinearGram:
        """The model of the first ``k`` components of ``w2``."""
        if k == self.m2:
            return self
        n, p = k * self.m3, k * (k + 1) // 2
        return BilinearGram(self.gram[:n, :n], k, self.m3, self.a2[:p], self.a3[:p])

    def transposed(self) -> BilinearGram:
        """The same model with the modes exchanged, ``R (w3 ⊗ w2)`` (see :func:`swap_modes`)."""
        g = self.gram.reshape(self.m2, self.m3, self.m2, self.m3).transpose(1, 0, 3, 2)
        return BilinearGram.from_gram(g.reshape(self.gram.shape), self.m3, self.m2)

    # -- normal matrices ----------------------------------------------------------------------
    @cached_property
    def _a2_full(self) -> np.ndarray:
        """``a2`` laid out as whole matrices: (m3(m3+1)/2, m2·m2)."""
        return np.ascontiguousarray(self.a2.T[:, _pair_index(self.m2).ravel()])

    @cached_property
    def _a3_full(self) -> np.ndarray:
        """``a3`` laid out as whole matrices: (m2(m2+1)/2, m3·m3)."""
        return np.ascontiguousarray(self.a3[:, _pair_index(self.m3).ravel()])

    def m2_matrix(self, w3: np.ndarray) -> np.ndarray:
        """``M2(w3)`` for w3 (B, m3): (B, m2, m2)."""
        return (pair_products(w3) @ self._a2_full).reshape(-1, self.m2, self.m2)

    def m3_matrix(self, w2: np.ndarray) -> np.ndarray:
        """``M3(w2)`` for w2 (B, m2): (B, m3, m3)."""
        return (pair_products(w2) @ self._a3_full).reshape(-1, self.m3, self.m3)


def pair_products(w: np.ndarray) -> np.ndarray:
    """``w_i w_j`` over the pairs ``i ≤ j`` of :func:`_pairs`, for w (B, m): (B, m(m+1)/2).

    The pairs of one ``j`` are contiguous, so for ``m ≥ 16`` they are ``m`` broadcast
    products of slices (2.6× faster than the gather at m = 99, the same numbers)."""
    m = w.shape[1]
    if m < 16:
        i, j = _pairs(m)
        return w[:, i] * w[:, j]
    out = np.empty((len(w), m * (m + 1) // 2))
    off = 0
    for j in range(m):
        np.multiply(w[:, :j + 1], w[:, j:j + 1], out=out[:, off:off + j + 1])
        off += j + 1
    return out


def swap_modes(v: np.ndarray, m2: int, m3: int) -> np.ndarray:
    """Vectors (J, m2·m3) indexed ``a·m3 + b`` re-indexed ``b·m2 + a`` (the layout of
    :meth:`BilinearGram.transposed`)."""
    return v.reshape(len(v), m2, m3).transpose(0, 2, 1).reshape(len(v), -1)


def _ridged_solve(m: np.ndarray, rhs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Solve ``(M + ε I) x = rhs`` with ``ε = 1e-12·(tr M + 1e-300)`` (the ridge of the normal
    equations of :func:`multilinear._lsq`) for M (..., k, k), rhs (..., k).

    ``m`` is overwritten with ``M + ε I``; returns ``(x, ε)``.
    """
    k = m.shape[-1]
    eps = 1e-12 * (np.trace(m, axis1=-2, axis2=-1) + 1e-300)
    m.reshape(*m.shape[:-2], k * k)[..., :: k + 1] += eps[..., None]
    return np.linalg.solve(m, rhs[..., None])[..., 0], eps


_BLOCK_BYTES = 1 << 21      # normal matrices per block of candidates (they stay in cache)


def _blocks(count: int, k: int) -> list[tuple[int, int]]:
    """Slices of ``count`` candidates whose (k, k) normal matrices fill about 2 MB."""
    step = max(1, _BLOCK_BYTES // (8 * k * k))
    return [(lo, min(lo + step, count)) for lo in range(0, count, step)]


def _w2_step(model: BilinearGram, h3: np.ndarray, w3: np.ndarray) -> np.ndarray:
    """Best ``w2`` given ``w3`` (J, S, m3) for targets ``h3`` (J, m2, m3): (J, S, m2)."""
    nj, ns = w3.shape[:2]
    flat = w3.reshape(-1, model.m3)
    rhs = (h3[:, None] @ w3[..., None]).reshape(nj * ns, model.m2)
    out = np.empty_like(rhs)
    for lo, hi in _blocks(len(flat), model.m2):
        out[lo:hi] = _ridged_solve(model.m2_matrix(flat[lo:hi]), rhs[lo:hi])[0]
    return out.reshape(nj, ns, model.m2)


def _w3_step(model: BilinearGram, h3: np.ndarray, tt: np.ndarray, w2: np.ndarray):
    """Best ``w3`` given ``w2`` (J, S, m2) for targets ``h3`` (J, m2, m3) with ``‖t‖²`` tt
    (J,); returns ``w3`` (J, S, m3) and the errors ``‖R(w2 ⊗ w3) − t‖²`` (J, S)."""
    nj, ns = w2.shape[:2]
    flat = w2.reshape(-1, model.m2)
    rhs = (w2[:, :, None, :] @ h3[:, None])[:, :, 0]                  # Hᵀ w2
    rf = rhs.reshape(nj * ns, model.m3)
    w3 = np.empty_like(rf)
    quad = np.empty(len(rf))
    for lo, hi in _blocks(len(flat), model.m3):
        m = model.m3_matrix(flat[lo:hi])
        w3[lo:hi], eps = _ridged_solve(m, rf[lo:hi])
        quad[lo:hi] = (((m @ w3[lo:hi, :, None])[..., 0] * w3[lo:hi]).sum(-1)
                       - eps * (w3[lo:hi] * w3[lo:hi]).sum(-1))
    w3 = w3.reshape(nj, ns, model.m3)
    return w3, tt[:, None] - 2 * (w3 * rhs).sum(-1) + quad.reshape(nj, ns)


def _parts(rows: np.ndarray, offsets: np.ndarray) -> list[tuple[int, int, int]]:
    """``(problem, lo, hi)``: the slices of sorted candidate indices ``rows`` per problem,
    problem ``f`` owning candidates ``offsets[f]:offsets[f + 1]``."""
    cut = np.searchsorted(rows, offsets)
    return [(f, int(cut[f]), int(cut[f + 1])) for f in range(len(offsets) - 1)
            if cut[f + 1] > cut[f]]


def _offset_energy(models: list[BilinearGram], parts, z: np.ndarray, w2: np.ndarray,
                   w3: np.ndarray):
    """``(x − z)ᵀ G (x − z)`` and ``G (x − z)`` for ``x = w2 ⊗ w3`` (B, n), per candidate.

    With the unconstrained solutions ``z`` this is ``‖R x − t‖²`` less the constant
    ``‖R z − t‖²`` (zero for a nonsingular model), a sum of non-negative terms without the
    cancellation of ``‖t‖² − 2 xᵀh + xᵀGx`` (accurate to rounding where the fit is close).
    """
    d = (w2[:, :, None] * w3[:, None, :]).reshape(len(w2), -1) - z
    gd = np.empty_like(d)
    for f, lo, hi in parts:
        gd[lo:hi] = d[lo:hi] @ models[f].gram                           # G symmetric
    return (gd * d).sum(1), gd


def _levenberg_marquardt(models: list[BilinearGram], offsets: np.ndarray, z: np.ndarray,
                         w2: np.ndarray, w3: np.ndarray, iterations: int, tol: float = 1e-14,
                         newton: bool = True):
    """Joint Levenberg-Marquardt polish of (w2, w3), batched over candidates of several
    problems of the same size (candidates ``offsets[f]:offsets[f+1]`` belong to
    ``models[f]``) with unconstrained solutions ``z`` (B, n).

    The steps of :func:`multilinear._levenberg_marquardt`, with the exact Hessian of the
    error when ``newton`` (default) instead of the Gauss-Newton matrix ``JᵀJ``: the error is
    not zero at the solution, so Gauss-Newton converges only linearly; the Hessian adds
    ``E = Rᵀ(Rx − t)`` (m2, m3) to the ``w2``-``w3`` block of ``JᵀJ`` (the second derivative of
    ``x = w2 ⊗ w3``). On 100 × 25 shapes (leave-one-out folds of the 30 × 7 model) it reached a
    lower error for 0-59 % of the targets per curve point and a higher one (by at most 2e-2
    relative) for at most 2 %, 1.3-1.7× faster. Damping ``λ(diag JᵀJ + 1e-12)`` with ``λ``
    from 1e-6, ×10 on a rejected step (at most 20 tries, evaluated in rounds of 1, 2, 4 and
    13 dampings), ÷3 (at least 1e-12) on an accepted one (the smallest decrease of
    Nielsen's rule, H. B. Nielsen, *Damping parameter in Marquardt's method*, IMM-REP-1999-05:
    ÷10 had 39 % of the first tries rejected on those folds; ÷3 took 30 % less time to the
    same minima, a different one for 0.3 % of the targets, the total error 0.001 % lower on
    the identity folds and 0.003 % higher on the expression folds); stop when a step gains
    less than ``tol`` relative. Errors are those of :func:`_offset_energy`.
    """
    m2, m3 = models[0].m2, models[0].m3
    w2, w3 = w2.copy(), w3.copy()
    err, gd = _offset_energy(models, _parts(np.arange(len(w2)), offsets), z, w2, w3)
    lam = np.full(len(w2), 1e-6)
    active = np.ones(len(w2), bool)
    # T[a, b, b'] = Σ_a' G[a b, a' b'] w2_a' from one product with G laid out (a', a, b, b')
    gts = [m.gram.reshape(m2, m3, m2, m3).transpose(2, 0, 1, 3).reshape(m2, -1).copy()
           for m in models]
    factors = 10.0 ** np.arange(_LM_TRIALS)
    for _ in range(iterations):
        idx = np.flatnonzero(active)
        if not len(idx):
            break
        parts = _parts(idx, offsets)
        a2, a3 = w2[idx], w3[idx]
        e = gd[idx].reshape(len(idx), m2, m3)                           # Rᵀ(Rx − t)
        t = np.empty((len(idx), m2 * m3 * m3))
        jtj = np.empty((len(idx), m2 + m3, m2 + m3))
        for f, lo, hi in parts:
            t[lo:hi] = a2[lo:hi] @ gts[f]
            jtj[lo:hi, :m2, :m2] = models[f].m2_matrix(a3[lo:hi])
        t = t.reshape(len(idx), m2, m3, m3)
        g = np.concatenate([(e @ a3[..., None])[..., 0], (a2[:, None, :] @ e)[:, 0]], 1)
        jtj[:, m2:, m2:] = (a2[:, None, :] @ t.reshape(len(idx), m2, m3 * m3)).reshape(
            -1, m3, m3)
        cross = (a3[:, None, None, :] @ t)[:, :, 0, :]                 # j2ᵀ j3, (B, m2, m3)
        if newton:
            cross += e                                                  # + ∂²x/∂w2∂w3 term
        jtj[:, :m2, m2:], jtj[:, m2:, :m2] = cross, cross.transpose(0, 2, 1)
        damp = np.diagonal(jtj, axis1=1, axis2=2) + 1e-12                  # (B, m2+m3)
        improved = np.zeros(len(idx), bool)
        pend, tried = np.arange(len(idx)), 0
        for count in _TRIAL_ROUNDS:
            if not len(pend):
                break
            trials = factors[tried:tried + count] / factors[tried]
            lp = lam[idx[pend]][:, None] * trials[None]                 # (P, T)
            a = np.repeat(jtj[pend][:, None], len(trials), axis=1)         # (P, T, ., .)
            a.reshape(*a.shape[:2], -1)[..., :: m2 + m3 + 1] += lp[:, :, None] * damp[pend][:, None]
            step = np.linalg.solve(a, -g[pend][:, None, :, None])[..., 0]   # (P, T, m2+m3)
            n2 = (a2[pend][:, None] + step[..., :m2]).reshape(-1, m2)
            n3 = (a3[pend][:, None] + step[..., m2:]).reshape(-1, m3)
            rows = np.repeat(idx[pend], len(trials))
            en, gn = _offset_energy(models, _parts(rows, offsets), z[rows], n2, n3)
            e0 = err[idx[pend]]
            ok = en.reshape(len(pend), -1) < e0[:, None]
            has = ok.any(1)
            first = ok.argmax(1)
            pick = np.flatnonzero(has) * len(trials) + first[has]
            acc = pend[has]
            gi = idx[acc]
            improved[acc] = e0[has] - en[pick] > tol * np.maximum(e0[has], 1e-300)
            w2[gi], w3[gi], err[gi], gd[gi] = n2[pick], n3[pick], en[pick], gn[pick]
            lam[gi] = np.maximum(lam[gi] * trials[first[has]] / 3, 1e-12)
            lam[idx[pend[~has]]] *= 10 * trials[-1]
            pend, tried = pend[~has], tried + count
        active[idx[~improved]] = False
    return w2, w3


def random_directions(count: int, m3: int, norm: float) -> np.ndarray:
    """The fixed pseudo-random ``w3`` starts of ``bilinear_least_squares``: (count, m3)."""
    v = np.random.default_rng(0).standard_normal((count, m3))
    return v * (norm / np.linalg.norm(v, axis=1, keepdims=True))


@single_threaded
def screen_gram(model: BilinearGram, h: np.ndarray, tt: np.ndarray, z: np.ndarray,
                w3_mean: np.ndarray, starts: np.ndarray | None = None, *,
                random_starts: int = 8, refine: int | None = 6, screen_sweeps: int = 3,
                refine_sweeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Steps 1-3 of the projection (starts, screen, refinement) for ``J`` targets in Gram
    form; returns the best refined ``(w2, w3)`` per target, (J, m2) and (J, m3), the starting
    points of :func:`polish_gram`. Parameters as :func:`project_gram`."""
    m2, m3 = model.m2, model.m3
    h = np.asarray(h, float)
    z = np.asarray(z, float)
    nj = len(h)
    h3 = h.reshape(nj, m2, m3)
    tt = np.asarray(tt, float)
    w3_mean = np.asarray(w3_mean, float)
    # shared starts (in the candidate order of bilinear_least_squares, rank-1 start second)
    shared = [w3_mean[None]]
    if starts is not None:
        shared.append(np.asarray(starts, float).reshape(-1, m3))
    if random_starts:
        shared.append(random_directions(random_starts, m3, float(np.linalg.norm(w3_mean))))
    shared = np.concatenate(shared)                                     # (S, m3)
    # rank-1 starts from the unconstrained solutions
    _, sv, vt = np.linalg.svd(z.reshape(nj, m2, m3))
    rank1 = vt[:, 0] * np.sqrt(sv[:, :1])                               # (J, m3)
    # first w2 step: one normal matrix per shared start, all targets as right-hand sides
    ms = model.m2_matrix(shared)
    ms.reshape(len(ms), -1)[:, :: m2 + 1] += 1e-12 * (np.trace(ms, axis1=1, axis2=2)
                                                      + 1e-300)[:, None]
    w2s = np.linalg.solve(ms, np.einsum("jab,sb->saj", h3, shared)).transpose(2, 0, 1)
    w2r = _w2_step(model, h3, rank1[:, None])                           # (J, 1, m2)
    w2 = np.concatenate([w2s[:, :1], w2r, w2s[:, 1:]], 1)               # (J, S+1, m2)
    w3, err = _w3_step(model, h3, tt, w2)
    # further screening sweeps; a candidate stops when its error does not decrease
    go = np.ones(err.shape, bool)
    for _ in range(screen_sweeps - 1):
        if not go.any():
            break
        a2 = _w2_step(model, h3, w3)
        a3, e = _w3_step(model, h3, tt, a2)
        w3 = np.where(go[..., None], a3, w3)
        go, err = go & (err - e > 0), np.where(go, e, err)
    # the best starts per target get more sweeps; the best of them is returned
    order = np.argsort(err, axis=1, kind="stable")[:, :refine or err.shape[1]]
    r3 = np.take_along_axis(w3, order[..., None], 1)
    for _ in range(refine_sweeps):
        r2 = _w2_step(model, h3, r3)
        r3, rerr = _w3_step(model, h3, tt, r2)
    best = np.argmin(rerr, axis=1)[:, None, None]
    return np.take_along_axis(r2, best, 1)[:, 0], np.take_along_axis(r3, best, 1)[:, 0]


@single_threaded
def polish_gram(models: list[BilinearGram], z: list[np.ndarray], w2: list[np.ndarray],
                w3: list[np.ndarray], iterations: int = 50, tol: float = 1e-12
                ) -> list[tuple[np.ndarray, np.ndarray]]:
    """Step 4 of the projection (Levenberg-Marquardt polish) for several problems of the same
    size at once: problem ``f`` has model ``models[f]``, unconstrained solutions ``z[f]``
    (J_f, n) and starting points ``w2[f]`` (J_f, m2), ``w3[f]`` (J_f, m3) from
    :func:`screen_gram`; a candidate stops when a step gains less than ``tol`` relative (on
    the leave-one-out folds of 100 × 25 shapes, 1e-12 instead of 1e-14 gave the same errors
    to 1e-13 relative for all but one of 3 000 left-out shapes (0.7 % there) in 20 % less
    time). Returns ``(w2, w3)`` per problem."""
    sizes = [len(a) for a in w2]
    offsets = np.concatenate([[0], np.cumsum(sizes)])
    a2, a3 = _levenberg_marquardt(models, offsets, np.concatenate(z).astype(float),
                                  np.concatenate(w2), np.concatenate(w3), iterations, tol)
    return [(a2[lo:hi], a3[lo:hi]) for lo, hi in pairwise(offsets)]


def project_gram(model: BilinearGram, h: np.ndarray, tt: np.ndarray, z: np.ndarray,
                 w3_mean: np.ndarray, starts: np.ndarray | None = None, *,
                 random_starts: int = 8, refine: int | None = 6, screen_sweeps: int = 3,
                 refine_sweeps: int = 1, polish_iterations: int = 50
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Least-squares bilinear coefficients of ``J`` targets given in Gram form.

    Parameters
    ----------
    model : BilinearGram
        ``G = RᵀR`` of the reduced model, ``m2 × m3`` components.
    h : ndarray, shape (J, n)
        ``Rᵀt`` per target.
    tt : ndarray, shape (J,)
        ``‖t‖²`` per target (mm², the squared norm of the target in the model's span).
    z : ndarray, shape (J, n)
        Unconstrained solutions ``R⁺t`` (the rank-1 starts; the polish's errors).
    w3_mean : ndarray, shape (m3,)
        Mean coefficients of the fixed mode (first start; norm of the random starts).
    starts : ndarray, shape (S, m3), optional
        Further ``w3`` starts (e.g. the training coefficients).
    random_starts, refine, screen_sweeps, refine_sweeps, polish_iterations : int
        As described in the module docstring (defaults: those of
        ``bilinear_least_squares`` as ``MultilinearModel.project`` and the model evaluation
        call it).

    Returns
    -------
    w2 : ndarray, shape (J, m2)
    w3 : ndarray, shape (J, m3)
        Only the product ``w2 ⊗ w3`` is determined (scale ambiguity).
    """
    w2, w3 = screen_gram(model, h, tt, z, w3_mean, starts, random_starts=random_starts,
                         refine=refine, screen_sweeps=screen_sweeps,
                         refine_sweeps=refine_sweeps)
    return polish_gram([model], [z], [w2], [w3], polish_iterations)[0]


def project_reduced(r: np.ndarray, t: np.ndarray, m2: int, m3: int, w3_mean: np.ndarray,
                    starts: np.ndarray | None = None, **options
                    ) -> tuple[np.ndarray, np.ndarray]:
    """Batched :func:`~facespace.models.multilinear.bilinear_least_squares` for targets
    ``t`` (J, n) of the reduced model ``r`` (n, n), ``n = m2·m3``; ``options`` as
    :func:`project_gram`. Returns ``(w2, w3)`` of shapes (J, m2), (J, m3)."""
    r = np.asarray(r, float)
    t = np.atleast_2d(np.asarray(t, float))
    return project_gram(BilinearGram.from_gram(r.T @ r, m2, m3), t @ r, (t * t).sum(1),
                        reduced_solutions(r, t), w3_mean, starts, **options)


def reduced_solutions(r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Unconstrained least-squares solutions ``R⁺t`` of targets t (J, n), (J, n).

    ``r`` upper triangular (n, n): a triangular solve when it is well conditioned, else the
    minimum-norm solution (as ``np.linalg.lstsq``).
    """
    d = np.abs(np.diag(r))
    if len(d) and d.min() > 1e-6 * d.max():
        return solve_triangular(r, t.T, lower=False).T
    return np.linalg.lstsq(r, t.T, rcond=None)[0].T
