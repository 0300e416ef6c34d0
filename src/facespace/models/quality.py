"""Quality measures of statistical face models: compactness, generalisation, specificity.

Thesis section 3.2 (linear models) and section 4.2.2 (their multilinear extension, Fig. 4.5):

* **compactness** ``C(k) = Σ_{i≤k} λ_i / Σ λ_i`` per mode, with ``λ`` the eigenvalues of
  ``X_(2)X_(2)ᵀ/d3`` (identity) or ``X_(3)X_(3)ᵀ/d2`` (expression);
* **generalisation**: leave one identity (or one expression) out, learn on the rest, reconstruct
  every excluded shape by least-squares projection, and pool the per-vertex Euclidean errors
  (mean ± sd, mm);
* **specificity**: draw Gaussian coefficient samples (default 10 000), reconstruct them and take,
  per sample, the minimum over the training shapes of the mean per-vertex distance (mean ± sd
  over samples, mm).

For the identity-mode curves the expression components are fixed at the model's ``m3`` and vice
versa, as in the thesis (which fixed 7 and 30). The scalar values are those of the evaluated
model's own ``(m2, m3)`` and decomposition method; the curves use truncated HOSVD, whose nested
factors let every curve point of one leave-out fold share one decomposition.

The multilinear curves work from the Gram matrix of all shapes (computed once): a fold's
mode Gram matrices, its factors, the Gram matrix ``G = CCᵀ`` of its model ``C`` (the core
tensor, (m2·m3, 3n)) and the projections of the left-out shapes onto it are small products
of that matrix, so only the model itself and the reconstructions are formed in the 3n
coordinates. The left-out shapes of a fold are projected together for all starts at once
(:mod:`facespace.models.projection`). Coordinates are stored in planes (all x, then all y,
then all z) so that per-vertex distances read contiguous memory.
"""
from __future__ import annotations

from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from functools import partial
from itertools import pairwise
from multiprocessing import get_all_start_methods, get_context

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf

from .._threads import single_threaded
from ..data.database import FaceDatabase
from ..tensor.tucker import _top_eigvecs
from .multilinear import MultilinearModel
from .pca import PCAModel, pca_basis
from .projection import BilinearGram, polish_gram, screen_gram, swap_modes

Progress = Callable[[str, int, int], None] | None


@dataclass
class _Moments:
    """Running mean and standard deviation of pooled values."""

    n: int = 0
    s: float = 0.0
    ss: float = 0.0

    def add(self, v: np.ndarray) -> None:
        self.add_sums(v.size, float(v.sum()), float((v.astype(np.float64) ** 2).sum()))

    def add_sums(self, n: int, s: float, ss: float) -> None:
        """Add ``n`` values of sum ``s`` and sum of squares ``ss``."""
        self.n += n
        self.s += s
        self.ss += ss

    def result(self) -> dict[str, float]:
        if self.n == 0:
            return {"mean": float("nan"), "std": float("nan")}
        m = self.s / self.n
        return {"mean": m, "std": float(np.sqrt(max(self.ss / self.n - m * m, 0.0)))}


def vertex_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Per-vertex Euclidean distances of flattened shapes (..., 3n) -> (..., n), mm."""
    d = a - b
    d *= d
    return np.sqrt(d[..., 0::3] + d[..., 1::3] + d[..., 2::3])


def _plane_norms(d: np.ndarray) -> np.ndarray:
    """Per-vertex norms of planar coordinate differences (..., 3n) -> (..., n), mm.

    ``d`` (overwritten) holds the x of all vertices, then the y, then the z.
    """
    n = d.shape[-1] // 3
    d *= d
    x = d[..., :n]
    np.add(x, d[..., n:2 * n], out=x)
    np.add(x, d[..., 2 * n:], out=x)
    return np.sqrt(x, out=x)


def _to_planes(a: np.ndarray) -> np.ndarray:
    """Flattened shapes (..., 3n) with xyz per vertex -> planar (..., 3n), a new array."""
    n = a.shape[-1] // 3
    return np.ascontiguousarray(a.reshape(*a.shape[:-1], n, 3).swapaxes(-1, -2)).reshape(
        a.shape)


def default_curve_points(d: int, count: int = 12) -> list[int]:
    """Component counts 1..d, all of them up to ``count``, else ``count`` spread values."""
    if d <= count:
        return list(range(1, d + 1))
    return sorted(set(np.unique(np.round(np.geomspace(1, d, count)).astype(int)).tolist()))


# -- specificity ------------------------------------------------------------------------------
def _nearest_errors(coords: np.ndarray, a: np.ndarray, resid2: np.ndarray,
                    samples_of: Callable[[int, int], np.ndarray], training: np.ndarray,
                    candidates: int | None, batch: int, block: int = 8) -> np.ndarray:
    """Minimum mean vertex distance of each sample to the training shapes, (S,) mm.

    ``coords`` (S, K) and ``a`` (N, K) are samples and training shapes in an orthonormal basis,
    ``resid2`` (N,) the training shapes' squared distances to it (mm²); ``samples_of(i, j)``
    gives samples ``i:j`` as planar float32 shapes (j − i, 3n) and ``training`` (N, 3n) is
    planar float32. Candidates and samples are made ``batch`` samples at a time, distances
    ``block`` samples at a time (their arrays then stay in the processor's cache).
    """
    k = len(training) if candidates is None else min(candidates, len(training))
    out = np.empty(len(coords))
    aa = (a * a).sum(1)
    for s0 in range(0, len(coords), batch):
        c = coords[s0:s0 + batch]
        d2 = (c * c).sum(1)[:, None] + aa[None] - 2 * c @ a.T + resid2[None]
        cand = (np.argpartition(d2, k - 1, axis=1)[:, :k] if k < len(training)
                else np.broadcast_to(np.arange(k), d2.shape))
        smp = samples_of(s0, s0 + len(c))
        for b0 in range(0, len(c), block):
            d = training[cand[b0:b0 + block]]                           # (b, k, 3n)
            np.subtract(d, smp[b0:b0 + block, None, :], out=d)
            out[s0 + b0:s0 + b0 + len(d)] = _plane_norms(d).mean(-1).min(1)
    return out


def specificity_errors(coords: np.ndarray, basis: np.ndarray, mean: np.ndarray,
                       training: np.ndarray, candidates: int | None = 8,
                       batch: int = 128) -> np.ndarray:
    """Minimum mean vertex distance of each sample to the training shapes, (S,) mm.

    Parameters
    ----------
    coords : ndarray, shape (S, K)
        Samples as coordinates in the orthonormal ``basis`` (p, K) around ``mean`` (p,),
        ``p = 3n`` (xyz per vertex), mm.
    training : ndarray, shape (N, p)
        Flattened training shapes, mm.
    candidates : int or None
        The exact mean vertex distance is computed for the ``candidates`` training shapes
        nearest to a sample in RMS distance (found cheaply in the K-dimensional basis, since
        ``‖s − t‖² = ‖c − a‖² + ‖r‖²`` for a training shape ``t = mean + basis·a + r``).
        ``None`` compares with every training shape (brute force).
    batch : int
        Samples per batch.

    Notes
    -----
    Distances are computed in float32 on coordinate planes (all x, then y, then z).
    """
    tc = training - mean
    a = tc @ basis                                                   # (N, K)
    resid2 = np.maximum((tc * tc).sum(1) - (a * a).sum(1), 0.0)
    tr = _to_planes(np.asarray(training).astype(np.float32))

    def samples_of(i, j):
        return _to_planes((mean + coords[i:j] @ basis.T).astype(np.float32))

    return _nearest_errors(coords, a, resid2, samples_of, tr, candidates, batch)


def _summary(errors: np.ndarray) -> dict[str, float]:
    return {"mean": float(errors.mean()), "std": float(errors.std())}


# -- multilinear: a database and its Gram matrix ---------------------------------------------------
@dataclass(frozen=True)
class _Population:
    """A complete database in one mode's layout (evaluated mode first).

    Attributes
    ----------
    x : ndarray, shape (da, db, p), float32
        Shapes centred on their mean, planar coordinates (``p = 3n``), mm. Single precision
        (about 1e-5 mm here), which halves the time of the reconstructions; the Gram
        matrix and the sums are double precision.
    mean : ndarray, shape (p,)
        Their mean, planar, mm.
    gram : ndarray, shape (da·db, da·db)
        Inner products of the centred shapes (computed in double precision), mm².
    total : ndarray, shape (p,)
        ``x.sum((0, 1))`` in double precision (zero up to rounding), mm.
    """

    x: np.ndarray
    mean: np.ndarray
    gram: np.ndarray
    total: np.ndarray

    @property
    def gram4(self) -> np.ndarray:
        da, db = self.x.shape[:2]
        return self.gram.reshape(da, db, da, db)

    def transposed(self) -> _Population:
        """The other mode's layout."""
        da, db = self.x.shape[:2]
        return _Population(np.ascontiguousarray(self.x.transpose(1, 0, 2)), self.mean,
                           np.ascontiguousarray(self.gram4.transpose(1, 0, 3, 2))
                           .reshape(da * db, da * db), self.total)


def _population(db: FaceDatabase, mode: str = "identity") -> _Population:
    """The database in the layout of ``mode`` with its Gram matrix."""
    x = _to_planes(db.data_tensor())
    mean = x.mean((0, 1))
    x -= mean
    flat = x.reshape(-1, x.shape[2])
    x32 = x.astype(np.float32)
    pop = _Population(x32, mean, flat @ flat.T, x32.sum((0, 1), dtype=np.float64))
    return pop if mode == "identity" else pop.transposed()


def _kron_contract(k: np.ndarray, ua: np.ndarray, ub: np.ndarray) -> np.ndarray:
    """``Σ_ij k[..., i, j] ua[i, a] ub[j, b]`` for k (..., da, db) -> (..., ka·kb)."""
    y = (k @ ub).swapaxes(-1, -2) @ ua                                # (..., kb, ka)
    return y.swapaxes(-1, -2).reshape(*k.shape[:-2], -1)


def _mode_grams(k4: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``X_(2)X_(2)ᵀ`` and ``X_(3)X_(3)ᵀ`` from the Gram matrix (da, db, da, db) of the shapes."""
    return np.einsum("ijkj->ik", k4), np.einsum("ijil->jl", k4)


def _hooi_factors(k4: np.ndarray, ua: np.ndarray, ub: np.ndarray, max_iter: int = 50,
                  tol: float = 1e-10) -> tuple[np.ndarray, np.ndarray]:
    """:func:`facespace.tensor.tucker.hooi` from the Gram matrix (da, db, da, db) of the shapes.

    The same sweeps from the HOSVD factors ``ua`` (da, ka), ``ub`` (db, kb): the mode Gram
    matrices of ``X ×2 uaᵀ`` and ``X ×3 ubᵀ`` are contractions of the shapes' Gram matrix, the
    captured energy ``‖M‖²`` is ``Σ (ua uaᵀ) ∘ (X ×3 ubᵀ)_(2)(X ×3 ubᵀ)_(2)ᵀ``.
    """
    ka, kb = ua.shape[1], ub.shape[1]
    prev = float((np.tensordot(ub @ ub.T, k4, axes=([0, 1], [1, 3])) * (ua @ ua.T)).sum())
    for _ in range(max_iter):
        _, ub = _top_eigvecs(np.tensordot(ua @ ua.T, k4, axes=([0, 1], [0, 2])), kb)
        g2 = np.tensordot(ub @ ub.T, k4, axes=([0, 1], [1, 3]))
        _, ua = _top_eigvecs(g2, ka)
        energy = float((g2 * (ua @ ua.T)).sum())
        if abs(energy - prev) <= tol * max(energy, 1e-300):
            break
        prev = energy
    return ua, ub


@dataclass(frozen=True)
class _Reduced:
    """A Tucker2 model of (part of) a population in reduced form (its Gram matrix).

    Attributes
    ----------
    ua, ub : ndarray, shapes (da', ka), (db, kb)
        Factors of the evaluated and the fixed mode (rows: training entries).
    gram : BilinearGram
        ``G = CCᵀ`` (mm²) of the model tensor ``C`` (ka·kb, p), row ``a·kb + b``.
    proj : ndarray, shape (N, ka·kb)
        ``C`` applied to the shapes of the population, centred on the training mean (mm²):
        training shapes, or the left-out shapes of a fold.
    r : ndarray, shape (nr, nr)
        Upper triangular Cholesky factor ``RᵀR`` of the leading ``nr × nr`` block of ``G``, the
        largest block of whole components that is well conditioned (``Cᵀ = qR`` with
        orthonormal ``q`` there); models with more components are singular (e.g. all
        components of data centred on their mean) and use :func:`_eigen_basis`.
    """

    ua: np.ndarray
    ub: np.ndarray
    gram: BilinearGram
    proj: np.ndarray
    r: np.ndarray

    def orthonormal_coordinates(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Linear maps to coordinates in an orthonormal basis of the span of the first ``k``
        components: ``(A, B)`` with ``coords = (w2 ⊗ w3) @ A`` for coefficients and
        ``coords = proj[:, :n] @ B`` for shapes (``n = k·kb``)."""
        n = k * self.ub.shape[1]
        if n <= len(self.r):
            r = self.r[:n, :n]
            return r.T, solve_triangular(r, np.eye(n), lower=False)
        v, s = _eigen_basis(self.gram.gram[:n, :n])
        return v * s, v / s

    def core(self, x: np.ndarray, mean: np.ndarray, skip: int | None = None) -> np.ndarray:
        """The model tensor ``C`` (ka·kb, p) of the shapes ``x`` (da, db, p) without entry
        ``skip`` of the first mode, centred on ``mean`` (p,) (planar coordinates, mm)."""
        da, p = x.shape[0], x.shape[2]
        ua_all = self.ua if skip is None else np.insert(self.ua, skip, 0.0, axis=0)
        ua_all, ub = ua_all.astype(x.dtype), self.ub.astype(x.dtype)     # x's precision
        c = (ua_all.T @ np.matmul(ub.T, x).reshape(da, -1)).reshape(-1, p)
        c -= np.outer(np.kron(self.ua.sum(0), self.ub.sum(0)), mean).astype(x.dtype)
        return c


def _eigen_basis(g: np.ndarray, rtol: float = 1e-11) -> tuple[np.ndarray, np.ndarray]:
    """Eigenvectors (n, K) and square-rooted eigenvalues (K,) of a positive semi-definite
    Gram matrix (n, n), those above ``rtol`` times the largest (its numerical range)."""
    lam, v = np.linalg.eigh(g)
    keep = lam > rtol * lam.max()
    return v[:, keep], np.sqrt(lam[keep])


def _valid_cholesky(g: np.ndarray, block: int) -> np.ndarray:
    """Upper Cholesky factor of the largest leading block of ``g`` (size a multiple of
    ``block``) whose pivots stay above 1e-6 of the largest."""
    r, info = dpotrf(g, lower=0, clean=1)
    n = len(g) if info == 0 else max(info - 1, 0)
    d = np.diag(r)[:n]
    bad = np.flatnonzero(d <= 1e-6 * np.maximum.accumulate(d)) if n else []
    n = (min(n, bad[0]) if len(bad) else n) // block * block
    return np.ascontiguousarray(r[:n, :n])


def _reduced_model(k4: np.ndarray, k_other: np.ndarray, ka: int, kb: int,
                   method: str) -> _Reduced:
    """Tucker2 model with ``ka × kb`` components from the Gram matrix ``k4`` (da', db, da', db)
    of the training shapes centred on their mean; ``k_other`` (N, da', db) holds the inner
    products of the shapes to project with them."""
    db = k4.shape[1]
    ga, gb = _mode_grams(k4)
    _, ua = _top_eigvecs(ga, ka)
    _, ub = _top_eigvecs(gb, kb)
    if method == "hooi":
        ua, ub = _hooi_factors(k4, ua, ub)
    nt = k4.shape[0] * db
    kw = _kron_contract(k4.reshape(nt, -1, db), ua, ub)                # (nt, n)
    g = _kron_contract(np.ascontiguousarray(kw.T).reshape(-1, k4.shape[0], db), ua, ub)
    g = (g + g.T) / 2
    return _Reduced(ua, ub, BilinearGram.from_gram(g, ka, kb), _kron_contract(k_other, ua, ub),
                    _valid_cholesky(g, kb))


# -- multilinear generalisation --------------------------------------------------------------------
def _fold_model(pop: _Population, i: int, k: int, mb: int, method: str):
    """Leave entry ``i`` of the evaluated mode out: the reduced ``k × mb`` model of the rest,
    its training mean (p,) and the left-out shapes' projections ``h`` (db, n) and
    coordinates ``t`` in the orthonormal basis of the model's well-conditioned part."""
    x = pop.x
    da, db = x.shape[:2]
    n_all = da * db
    held = np.arange(i * db, (i + 1) * db)
    train = np.r_[0:i * db, (i + 1) * db:n_all]
    nt = len(train)
    e = np.full(n_all, 1.0 / nt)
    e[held] = 0.0
    m = pop.gram @ e                                                    # <x_n, μ>
    c = float(e @ m)                                                    # <μ, μ>
    k_tt = pop.gram[np.ix_(train, train)]                              # centred in place
    k_tt -= m[train][:, None] - c
    k_tt -= m[train][None]
    k_ht = pop.gram[np.ix_(held, train)] - m[held][:, None] - m[train][None] + c
    mu = (pop.total - x[i].sum(0, dtype=np.float64)) / nt               # training mean
    red = _reduced_model(k_tt.reshape(da - 1, db, da - 1, db), k_ht.reshape(db, da - 1, db),
                         k, mb, method)
    nr = len(red.r)
    t = (solve_triangular(red.r, red.proj[:, :nr].T, trans="T", lower=False).T if nr
         else np.zeros((db, 0)))
    return red, mu, t


def _projection_problem(red: _Reduced, t: np.ndarray, k: int):
    """Gram-form projection problem of the left-out shapes with the first ``k`` components:
    ``(model, h, ‖t‖², z)`` as :func:`~facespace.models.projection.project_gram` takes them."""
    n = k * red.ub.shape[1]
    h = red.proj[:, :n]
    if n <= len(red.r):
        tk = t[:, :n]
        z = solve_triangular(red.r[:n, :n], tk.T, lower=False).T
    else:                                               # singular: minimum-norm solutions
        v, sv = _eigen_basis(red.gram.gram[:n, :n])
        tk = (h @ v) / sv
        z = (tk / sv) @ v.T
    return red.gram.leading(k), h, (tk * tk).sum(1), z


def _fold_screen(pop: _Population, i: int, jobs) -> list:
    """Fold ``i``'s models and screened projections per job: ``[(red, mu, {k: (model, z, w2,
    w3)})]`` (see :func:`_generalization_chunk`)."""
    out = []
    for method, ks, mb, _ in jobs:
        red, mu, t = _fold_model(pop, i, max(ks), mb, method)
        fits = {}
        for k in ks:
            model, h, tt, z = _projection_problem(red, t, k)
            fits[k] = (model, z, *_screen(model, h, tt, z, red.ua[:, :k], red.ub))
        out.append((red, mu, fits))
    return out


def _screen(model: BilinearGram, h: np.ndarray, tt: np.ndarray, z: np.ndarray,
            ua: np.ndarray, ub: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Screened ``(w2, w3)`` of one fold's projection problem, started from the training
    coefficients of the mode with fewer training entries: ``ub`` (db, mb) of the fixed mode
    as :func:`~facespace.models.multilinear.bilinear_least_squares` does, or ``ua`` (da', k)
    of the evaluated mode when ``da' < db`` (then the problem is solved with its modes
    exchanged). The problem has many local minima; on leave-one-expression-out folds of
    100 × 25 shapes (30 identity components) the 34 starts of the 24 training expressions
    reached a 0.1 % lower total error than the 110 starts of the 100 identities, in a
    quarter of the time."""
    if len(ua) >= len(ub):
        return screen_gram(model, h, tt, z, ub.mean(0), ub)
    m2, m3 = model.m2, model.m3
    w3, w2 = screen_gram(model.transposed(), swap_modes(h, m2, m3), tt,
                         swap_modes(z, m2, m3), ua.mean(0), ua)
    return w2, w3


def _fold_sums(pop: _Population, i: int, red: _Reduced, mu: np.ndarray,
               products: dict) -> dict:
    """Per-vertex reconstruction errors of fold ``i``'s left-out shapes from the coefficient
    products ``{k: (db, k·mb)}``, as ``{k: (count, sum, sum of squares)}`` (mm)."""
    core = red.core(pop.x, mu, skip=i)
    off = (mu - pop.x[i]).astype(core.dtype)
    sums = {}
    for k, w in products.items():
        v = _plane_norms(w.astype(core.dtype) @ core[:w.shape[1]] + off)
        sums[k] = (v.size, float(v.sum()), float((v.astype(np.float64) ** 2).sum()))
    return sums


def _generalization_chunk(pop: _Population, folds: Sequence[int], jobs) -> list:
    """Leave-one-out errors of ``folds``: for each job ``(method, ks, mb, accs)``, learn a
    ``max(ks) × mb`` model without the fold, project the left-out shapes with the first ``k``
    components for each ``k`` in ``ks`` (screened per fold, the polish batched over the
    folds); returns, fold by fold, ``(job, k, count, sum, sum of squares)`` of their
    per-vertex errors (mm), to be pooled into ``accs[k]`` in this order."""
    screened = [_fold_screen(pop, i, jobs) for i in folds]
    products = [[{} for _ in jobs] for _ in folds]
    for jn, (_, ks, _, _) in enumerate(jobs):
        for k in ks:
            fits = [screened[f][jn][2][k] for f in range(len(folds))]
            polished = polish_gram(*map(list, zip(*fits, strict=True)))
            for f, (a, b) in enumerate(polished):
                products[f][jn][k] = (a[:, :, None] * b[:, None, :]).reshape(len(a), -1)

    out = []
    for f, i in enumerate(folds):
        for jn, (red, mu, _) in enumerate(screened[f]):
            for k, (n, s, ss) in _fold_sums(pop, i, red, mu, products[f][jn]).items():
                out.append((jn, k, n, s, ss))
    return out


_FORKED: dict = {}          # the tasks of a parallel evaluation (inherited by forked workers)


@single_threaded
def _forked_task(index: int):
    """Worker of :func:`_run_tasks`: task ``index``, inherited from the fork."""
    return _FORKED["tasks"][index]()


def _run_tasks(tasks: Sequence[Callable[[], object]], costs: Sequence[float],
               workers: int = 1) -> Iterator[object]:
    """The results of ``tasks`` in their order. ``workers`` > 1 runs them in that many forked
    processes, the costliest first (so that the workers finish together); the results do not
    depend on it."""
    if workers > 1 and len(tasks) > 1 and "fork" in get_all_start_methods():
        _FORKED["tasks"] = list(tasks)
        try:
            with ProcessPoolExecutor(min(workers, len(tasks)),
                                     mp_context=get_context("fork")) as ex:
                futures = {}
                for i in np.argsort(-np.asarray(costs, float), kind="stable"):
                    futures[int(i)] = ex.submit(_forked_task, int(i))
                for i in range(len(tasks)):
                    yield futures[i].result()
        finally:
            _FORKED.clear()
    else:
        for task in tasks:
            yield task()


@dataclass
class _GeneralizationPlan:
    """The leave-one-out folds of one mode, in chunks (one task each), and their pooling."""

    pop: _Population
    ks: list[int]
    jobs: list
    chunks: list[range]
    scalar: int | None
    scalar_acc: _Moments | None

    @classmethod
    def make(cls, pop: _Population, fixed_components: int,
             components: Sequence[int], scalar_components: int | None = None,
             method: str = "hosvd", chunk: int = 10) -> _GeneralizationPlan:
        da, db_ = pop.x.shape[:2]
        ksc = None if scalar_components is None else min(scalar_components, da - 1)
        ks = {min(int(k), da - 1) for k in components if k >= 1}
        if ksc is not None and method == "hosvd":
            ks.add(ksc)                     # the scalar is then a point of the curve
        ks = sorted(ks)
        mb = min(fixed_components, db_)
        accs = {k: _Moments() for k in ks}
        jobs = [("hosvd", ks, mb, accs)]
        if ksc is not None and method != "hosvd":
            sc_acc = _Moments()
            jobs.append((method, [ksc], mb, {ksc: sc_acc}))
        else:
            sc_acc = accs[ksc] if ksc is not None else None
        # an even number of balanced chunks (two workers finish together), none over `chunk`
        count = 2 * -(-da // (2 * chunk))
        bounds = np.linspace(0, da, count + 1).round().astype(int)
        chunks = [range(lo, hi) for lo, hi in pairwise(bounds) if hi > lo]
        return cls(pop, ks, jobs, chunks, ksc, sc_acc)

    def tasks(self) -> tuple[list[Callable[[], list]], list[float]]:
        """One task per chunk and its estimated cost (candidate starts × model sizes)."""
        da, db_ = self.pop.x.shape[:2]
        starts = min(da - 1, db_) + 10
        size = sum((k * mb) ** 2 for _, ks, mb, _ in self.jobs for k in ks)
        return ([partial(_generalization_chunk, self.pop, folds, self.jobs)
                 for folds in self.chunks],
                [len(folds) * db_ * starts * size for folds in self.chunks])

    def pool(self, parts: list) -> None:
        for jn, k, n, s, ss in parts:
            self.jobs[jn][3][k].add_sums(n, s, ss)

    def result(self) -> dict:
        accs = self.jobs[0][3]
        res = {"curve": {"components": self.ks, **{key: [accs[k].result()[key] for k in self.ks]
                                                   for key in ("mean", "std")}}}
        if self.scalar is not None:
            res["scalar"] = {**self.scalar_acc.result(), "components": self.scalar}
        return res


@single_threaded
def _generalization(pop: _Population, mode: str, fixed_components: int,
                    components: Sequence[int], scalar_components: int | None = None,
                    method: str = "hosvd", progress: Progress = None, chunk: int = 10,
                    workers: int = 1) -> dict:
    """:func:`multilinear_generalization` of a population; the folds of a chunk (at most
    ``chunk``, an even number of chunks) share a polish; ``workers`` > 1 runs the chunks in
    forked processes (results identical: the same sums, pooled in the same order)."""
    plan = _GeneralizationPlan.make(pop, fixed_components, components,
                                    scalar_components, method, chunk)
    for folds, parts in zip(plan.chunks, _run_tasks(*plan.tasks(), workers), strict=True):
        plan.pool(parts)
        if progress:
            progress(f"generalization ({mode})", folds[-1] + 1, len(pop.x))
    return plan.result()


def multilinear_generalization(db: FaceDatabase, mode: str, fixed_components: int,
                               components: Sequence[int], scalar_components: int | None = None,
                               method: str = "hosvd", progress: Progress = None,
                               workers: int = 1) -> dict:
    """Leave-one-identity-out (``mode='identity'``) or leave-one-expression-out generalisation.

    Each left-out shape is reconstructed by the least-squares projection of
    :func:`~facespace.models.multilinear.bilinear_least_squares` (multi-start alternating least
    squares and a Levenberg-Marquardt polish), computed for all left-out shapes of a fold and
    all starts at once.

    Parameters
    ----------
    db : FaceDatabase
        Complete database, ``d2`` identities × ``d3`` expressions.
    mode : {'identity', 'expression'}
    fixed_components : int
        Components of the other mode (thesis: 7 expression or 30 identity components).
    components : sequence of int
        Curve points: component counts of the evaluated mode (capped at ``d − 1``).
    scalar_components : int, optional
        Component count of the reported scalar, computed with ``method``.
    method : {'hosvd', 'hooi'}
    progress : callable, optional
        Called as ``progress(label, fold, folds)`` after each chunk of folds.
    workers : int
        Processes for the folds (forked; 1: this process). The result does not depend on it.

    Returns
    -------
    dict with ``curve`` ({components, mean, std}) and, if requested, ``scalar``
    ({mean, std, components}); errors in mm.
    """
    return _generalization(_population(db, mode), mode, fixed_components, components,
                           scalar_components, method, progress, workers=workers)


# -- multilinear specificity -----------------------------------------------------------------------
@single_threaded
def _specificity_curve(pop: _Population, fixed_components: int, components: Sequence[int],
                       samples: int = 1000, seed: int = 0, candidates: int | None = 8,
                       batch: int = 128) -> dict:
    """:func:`multilinear_specificity_curve` of a population."""
    x = pop.x
    da, db_, p = x.shape
    ks = sorted({min(int(k), da) for k in components if k >= 1})
    kmax, mb = max(ks), min(fixed_components, db_)
    flat = x.reshape(-1, p)
    red = _reduced_model(pop.gram4, pop.gram.reshape(len(flat), da, db_), kmax, mb, "hosvd")
    model_core = red.core(x, np.zeros(p))
    norms = np.diag(pop.gram)
    train = (flat + pop.mean).astype(np.float32)
    rng = np.random.default_rng(seed)
    means, stds = [], []
    for k in ks:
        ua = red.ua[:, :k]
        wa = ua.mean(0) + rng.standard_normal((samples, k)) * ua.std(0)
        wb = red.ub.mean(0) + rng.standard_normal((samples, mb)) * red.ub.std(0)
        n = k * mb
        w = (wa[:, :, None] * wb[:, None, :]).reshape(samples, n)
        to_coords, shapes_to_coords = red.orthonormal_coordinates(k)
        a = red.proj[:, :n] @ shapes_to_coords
        core = model_core[:n]
        w32 = w.astype(core.dtype)

        def samples_of(i, j, w=w32, core=core):
            return (pop.mean + w[i:j] @ core).astype(np.float32)

        e = _nearest_errors(w @ to_coords, a, np.maximum(norms - (a * a).sum(1), 0.0),
                            samples_of, train, candidates, batch)
        means.append(float(e.mean()))
        stds.append(float(e.std()))
    return {"components": ks, "mean": means, "std": stds}


def multilinear_specificity_curve(db: FaceDatabase, mode: str, fixed_components: int,
                                  components: Sequence[int], samples: int = 1000,
                                  seed: int = 0, candidates: int | None = 8) -> dict:
    """Specificity of truncated HOSVD models learned on all of ``db`` per component count.

    Parameters
    ----------
    db : FaceDatabase
        Complete database.
    mode : {'identity', 'expression'}
        The mode whose component count varies.
    fixed_components : int
        Components of the other mode.
    components : sequence of int
        Curve points (capped at the mode's size).
    samples, seed, candidates
        Gaussian samples per point, their seed, and the candidates of
        :func:`specificity_errors`.

    Returns
    -------
    dict with ``components``, ``mean`` and ``std`` (mm) per curve point.
    """
    return _specificity_curve(_population(db, mode), fixed_components, components, samples,
                              seed, candidates)


@single_threaded
def multilinear_specificity(model: MultilinearModel, db: FaceDatabase, samples: int = 10000,
                            seed: int = 0, candidates: int | None = 8) -> dict:
    """Specificity of ``model`` against the shapes of ``db`` (mean ± sd over samples, mm)."""
    w2, w3 = model.sample(samples, seed)
    q, r = model.projection_basis
    k = (w2[:, :, None] * w3[:, None, :]).reshape(samples, -1)
    e = specificity_errors(k @ r.T, q, model.mean.reshape(-1),
                           db.data_tensor().reshape(-1, 3 * db.n_vertices), candidates)
    return {**_summary(e), "samples": samples}


def component_variances(model: MultilinearModel) -> tuple[np.ndarray, np.ndarray]:
    """Variance of the faces along each model component, mm².

    The mean over the vertices of the squared displacement that one training standard
    deviation of a component produces, ``σ_c² ‖∂f/∂w_c‖² / n``: identity components at the
    mean identity and neutral expression coefficients, expression components at the same face
    (the base face of ``facespace model show``). The face is linear in each mode, so ``kσ``
    displaces every vertex ``k`` times as far.

    Returns
    -------
    identity : ndarray, shape (m2,)
    expression : ndarray, shape (m3,)
    """
    j2, j3 = model.jacobians(model.identity_mean, model.neutral_expression)   # (3n, m)
    n = len(model.mean)
    return ((j2 * j2).sum(0) * model.identity_std ** 2 / n,
            (j3 * j3).sum(0) * model.expression_std ** 2 / n)


def compactness(eigenvalues: np.ndarray) -> list[float]:
    """Cumulative explained variance for k = 1..len, ending at 1."""
    e = np.maximum(np.asarray(eigenvalues, float), 0.0)
    c = np.cumsum(e) / e.sum()
    c[-1] = 1.0
    return c.tolist()


def evaluate_multilinear(model: MultilinearModel, db: FaceDatabase, *,
                         specificity_samples: int = 10000, curve_samples: int = 1000,
                         curve_points: int = 12, seed: int = 0, candidates: int | None = 8,
                         progress: Progress = None, workers: int = 1) -> dict:
    """All quality measures of a multilinear model on its training database (Fig. 4.5).

    Returns a JSON-ready dict with, per mode ``identity`` and ``expression``: ``compactness``
    (cumulative list ending at 1), ``generalization_mm`` and ``specificity_mm`` ({mean, std} at
    the model's components), and curves ``generalization_curve_mm``, ``specificity_curve_mm``.
    ``workers`` processes share the leave-one-out folds (the report does not depend on it).
    """
    pop = _population(db)           # the shapes' Gram matrix: one large product, BLAS threads
    return _evaluate_multilinear(model, db, pop, specificity_samples, curve_samples,
                                 curve_points, seed, candidates, progress, workers)


@single_threaded
def _evaluate_multilinear(model: MultilinearModel, db: FaceDatabase, pop: _Population,
                          specificity_samples: int, curve_samples: int, curve_points: int,
                          seed: int, candidates: int | None, progress: Progress,
                          workers: int) -> dict:
    """:func:`evaluate_multilinear` given the population, in single-threaded processes."""
    d2, d3 = db.n_identities, db.n_expressions
    m2, m3 = model.n_identity_components, model.n_expression_components
    out = {"model": {"identity_components": m2, "expression_components": m3,
                     "method": model.method, "training_identities": model.training_shape[0],
                     "training_expressions": model.training_shape[1]},
           "database": {"identities": d2, "expressions": d3, "vertices": db.n_vertices}}
    pops = {"identity": pop}
    pops["expression"] = pops["identity"].transposed()
    g2, g3 = _mode_grams(pops["identity"].gram4)
    eig2, eig3 = _top_eigvecs(g2, 1)[0], _top_eigvecs(g3, 1)[0]
    # one list of tasks (all folds of both modes and the specificities), run by one pool
    modes = (("identity", d2, m2, m3, eig2), ("expression", d3, m3, m2, eig3))
    tasks = [partial(multilinear_specificity, model, db, specificity_samples, seed, candidates)]
    costs, labels, plans = [None], ["specificity"], {}
    for mode, d, m, fixed, _ in modes:
        plan = plans[mode] = _GeneralizationPlan.make(
            pops[mode], fixed, default_curve_points(d - 1, curve_points),
            scalar_components=m, method=model.method)
        t, c = plan.tasks()
        tasks += t
        costs += c
        labels += [mode] * len(t)
        tasks.append(partial(_specificity_curve, pops[mode], fixed,
                             default_curve_points(d, curve_points), curve_samples, seed,
                             candidates))
        costs.append(None)
        labels.append(f"specificity curve ({mode})")
    small = min(c for c in costs if c is not None) / 2       # the specificities come last
    costs = [small if c is None else c for c in costs]
    results = {}
    chunk_of = {mode: iter(plans[mode].chunks) for mode in plans}
    for label, res in zip(labels, _run_tasks(tasks, costs, workers), strict=True):
        if label in plans:
            plans[label].pool(res)
            if progress:
                progress(f"generalization ({label})", next(chunk_of[label])[-1] + 1,
                         len(pops[label].x))
        else:
            results[label] = res
            if progress:
                progress(label, 1, 1)
    for mode, _, _, fixed, eig in modes:
        gen = plans[mode].result()
        out[mode] = {
            "compactness": compactness(eig),
            "generalization_mm": gen["scalar"],
            "specificity_mm": dict(results["specificity"]),
            "generalization_curve_mm": gen["curve"],
            "specificity_curve_mm": results[f"specificity curve ({mode})"],
            "fixed_other_components": fixed,
        }
    return out


# -- PCA -----------------------------------------------------------------------------------------
def pca_generalization(shapes: np.ndarray, n_components: int) -> dict[str, float]:
    """Leave-one-out generalisation of a PCA model with ``n_components`` (mean ± sd, mm)."""
    x = np.asarray(shapes, float).reshape(len(shapes), -1)
    acc = _Moments()
    for i in range(len(x)):
        rest = np.delete(x, i, axis=0)
        mu = rest.mean(0)
        comp, _ = pca_basis(rest - mu)
        u = comp[: min(n_components, len(rest) - 1)]
        acc.add(vertex_distances(mu + ((x[i] - mu) @ u.T) @ u, x[i]))
    return acc.result()


def pca_specificity(model: PCAModel, shapes: np.ndarray, samples: int = 10000, seed: int = 0,
                    candidates: int | None = 8) -> dict[str, float]:
    """Specificity of a PCA model against training ``shapes`` (d, n, 3)."""
    x = np.asarray(shapes, float).reshape(len(shapes), -1)
    e = specificity_errors(model.sample(samples, seed), model.components.T,
                           model.mean.reshape(-1), x, candidates)
    return _summary(e)


def evaluate_pca(model: PCAModel, shapes: np.ndarray, *, specificity_samples: int = 10000,
                 seed: int = 0, candidates: int | None = 8, curve_points: int = 12) -> dict:
    """Compactness, leave-one-out generalisation and specificity of a PCA model (section 3.2).

    ``shapes`` (d, n, 3) are the training shapes. Returns a JSON-ready dict under ``pca``.
    """
    x = np.asarray(shapes, float)
    m = model.n_components
    ks = default_curve_points(min(len(x) - 2, model.n_components) or 1, curve_points)
    curve = [pca_generalization(x, k) for k in ks]
    return {"model": {"kind": "pca", "components": m, "training_shapes": model.n_samples},
            "pca": {"compactness": model.compactness().tolist(),
                    "generalization_mm": {**pca_generalization(x, m),
                                          "components": min(m, len(x) - 2)},
                    "specificity_mm": {**pca_specificity(model, x, specificity_samples, seed,
                                                         candidates),
                                       "samples": specificity_samples},
                    "generalization_curve_mm": {"components": ks,
                                                "mean": [c["mean"] for c in curve],
                                                "std": [c["std"] for c in curve]}}}
