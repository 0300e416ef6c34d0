"""Fitting localised wavelet models to scans and sequences (thesis §5.2).

Energy (eq. 5.3) over all per-coefficient model parameters, with the scan correspondences of a
pass fixed:

    E = w_D E_D + w_L E_L + w_R E_R + w_T E_T

* ``E_D`` (eq. 5.4): mean squared distance of the valid grid vertices to their projected
  nearest neighbours on the scan (10 mm / 45° gates, scan boundary rejected);
* ``E_L`` (eq. 5.5): mean squared distance of the model landmarks to the given ones;
* ``E_R`` (eqs. 5.6–5.7): mean squared double umbrella (bi-Laplacian) over the valid grid
  stencils;
* ``E_T`` (eq. 5.8): squared vertex movement from the previous frame (sequences), averaged over
  the grid vertices so that ``w_T = 1`` weighs a millimetre of jitter like a millimetre of misfit
  (eq. 5.8 as printed is a sum, which next to the averaged E_D would freeze the motion).

Every term is quadratic in the coefficient values ``c`` (K, 3): ``w ‖A c − b‖²`` with a sparse
``A`` acting alike on x, y, z (:class:`QuadraticTerm`, value and gradient), and ``c_k`` is
bilinear in the coefficient's own ``(w2,k, w3,k)`` (eq. 5.2), so with everything but coefficient
``k`` fixed the energy is ``α_k ‖c_k − τ_k‖²`` + const. The thesis minimises these small problems
one after another with L-BFGS; here the coefficients of a level are *coloured* so that
coefficients of one colour share no vertex (nor bi-Laplacian stencil): each colour is then
solved at once, vectorised, exactly as Gauss–Seidel would, and each small problem is solved by
box-constrained alternation (w2 then w3, each a 3-variable box QP: closed form, one active-set
step, then coordinate descent from the current value, so a visit never raises the energy).

Schedules. ``init="landmarks"`` follows the thesis and the author's tools: landmarks only on
levels 0–2 × 4 passes (box c = 1, regularised), then levels 0..J with ``J + 1 − j`` passes each
(box c = 0.5), the landmark term at weight 0.5 in the first pass of a level, correspondences
recomputed every pass and the rigid pose refined after every level. ``init="global"`` (the
facespace default) fits the model file's embedded global multilinear model first, projects that
face onto the local models and refines each level once; in sequences every frame after the
first starts from a short global fit from the previous frame (identity of the local models
kept). ``E_R`` regularises the deviation from the mean face by default
(``regularize_deviation``).
"""
from __future__ import annotations

import time
import warnings
import weakref
from dataclasses import dataclass, field, replace
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from .._threads import single_threaded
from ..errors import FacespaceError, check_numbers
from ..geometry.rigid import RigidTransform, similarity_from_points
from ..models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from ..wavelets.colouring import colour_groups, support_colouring
from .correspondences import ScanSurface
from .evaluation import error_summary
from .qp import box_qp3
from .result import FitResult
from .static import (
    FitOptions,
    align_to_reference,
    fit_multilinear_to_scan,
    prepare_surface,
    rigid_plane_step,
)


# -- operators of a wavelet space ------------------------------------------------------------
class WaveletOperators:
    """Sparse operators and the colouring of one model's wavelet space (built once per model,
    see :func:`operators`), and the fit's cache of coefficient slices."""

    def __init__(self, model):
        space = model.space
        self.space = space
        grid = space.grid
        self.valid = np.flatnonzero(grid.valid)
        r = space.synthesis                                   # (P, K) csc
        self.synthesis = r
        self.data_rows = r[self.valid].tocsc()                # (V, K)
        u2, self.centres = grid.bilaplacian()
        self.smooth_rows = (u2 @ r).tocsc()                   # (C, K)
        self.level = space.coefficient_level
        self._colours: dict[bool, list[list[np.ndarray]]] = {}
        self._data: dict[int, tuple[np.ndarray, sp.csc_matrix]] = {1: (self.valid,
                                                                       self.data_rows)}
        self.slices: dict = {}                            # coefficient slices of the fit
        self.cache: dict = {}                             # landmark rows, smoothing targets

    def data_points(self, stride: int) -> tuple[np.ndarray, sp.csc_matrix]:
        """Valid grid points on the lattice of ``stride`` and their synthesis rows."""
        if stride not in self._data:
            h, w = self.space.transform.shape
            i, j = self.valid // w, self.valid % w
            pts = self.valid[(i % stride == 0) & (j % stride == 0)]
            self._data[stride] = (pts, self.synthesis[pts].tocsc())
        return self._data[stride]

    def colours(self, regularised: bool) -> list[list[np.ndarray]]:
        """Per level, groups of coefficient indices whose supports (dilated by the reach of the
        bi-Laplacian, two grid points, when ``regularised``) do not overlap: the colouring
        saved with the model, else computed (:func:`~facespace.wavelets.colouring.
        support_colouring`)."""
        if regularised not in self._colours:
            name = "smooth" if regularised else "plain"
            flat = self.space.colours.get(name)
            if flat is None or len(flat) != self.space.size:
                flat = support_colouring(self.synthesis, self.space.transform.shape,
                                         self.level, 2 if regularised else 0)
            self._colours[regularised] = colour_groups(flat, self.level,
                                                       self.space.transform.levels)
        return self._colours[regularised]


_OPERATORS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def operators(model) -> WaveletOperators:
    """The operators of a model's wavelet space, built once per model and process (the cache
    belongs to this module; models stay immutable)."""
    ops = _OPERATORS.get(model)
    if ops is None:
        ops = _OPERATORS[model] = WaveletOperators(model)
    return ops


# -- energy terms -----------------------------------------------------------------------------
@dataclass
class QuadraticTerm:
    """``weight · Σ_r ρ_r ‖(A c)_r − b_r‖²`` over coefficient values ``c`` (K, 3).

    ``A`` (rows, K) sparse csc acts alike on the three coordinates; ``ρ`` are row weights
    (already normalised, e.g. ``1/Σ b_j`` for eq. 5.4). Keeps the residual ``b − A c`` of the
    current ``c`` for the coefficient-wise solver.
    """

    matrix: sp.csc_matrix
    target: np.ndarray
    row_weights: np.ndarray
    weight: float = 1.0
    name: str = "term"
    residual: np.ndarray | None = None
    cache_key: str | None = None          # set for matrices that live as long as the model

    def value_and_grad(self, c: np.ndarray) -> tuple[float, np.ndarray]:
        res = self.matrix @ c - self.target
        wr = self.weight * self.row_weights[:, None] * res
        return float((wr * res).sum()), 2.0 * (self.matrix.T @ wr)

    def start(self, c: np.ndarray) -> None:
        self.residual = self.target - self.matrix @ c

    def local(self, cols: sp.csc_matrix, cols_sq: sp.csc_matrix) -> tuple[np.ndarray, np.ndarray]:
        """``(α, β)`` of the columns: ``E(c + δ) = E − 2 Σ β·δ + Σ α ‖δ‖²`` per column."""
        rw = self.weight * self.row_weights
        return cols_sq.T @ rw, cols.T @ (rw[:, None] * self.residual)

    def update(self, cols: sp.csc_matrix, delta: np.ndarray) -> None:
        self.residual -= cols @ delta


def _slice(term: QuadraticTerm, idx: np.ndarray, cache: dict) -> tuple:
    """Columns ``idx`` of the term's matrix and their squares (cached per colour)."""
    key = None if term.cache_key is None else (term.cache_key, int(idx[0]), len(idx))
    hit = cache.get(key) if key is not None else None
    if hit is None:
        cols = term.matrix[:, idx]
        hit = (cols, cols.multiply(cols).tocsc())
        if key is not None:
            cache[key] = hit
    return hit


@dataclass
class WaveletObjective:
    """The energy as a function of all per-coefficient parameters ``x = (w2 (K, m2), w3 (K,
    m3))`` flattened, with the analytic gradient (for L-BFGS-B and for tests)."""

    model: MultilinearWaveletModel
    terms: list

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        m = self.model
        k, m2 = m.mean.shape[0], m.n_identity_components
        w2 = x[: k * m2].reshape(k, m2)
        w3 = x[k * m2:].reshape(k, -1)
        c = m.coefficient_values(w2, w3)
        val, g = 0.0, np.zeros_like(c)
        for t in self.terms:
            v, gt = t.value_and_grad(c)
            val += v
            g += gt
        g2 = np.einsum("kcab,kc,kb->ka", m.core, g, w3)
        g3 = np.einsum("kcab,kc,ka->kb", m.core, g, w2)
        return val, np.concatenate([g2.ravel(), g3.ravel()])


# -- the small per-coefficient problems -------------------------------------------------------
class _MultilinearState:
    """Per-coefficient parameters of a :class:`MultilinearWaveletModel` fit."""

    def __init__(self, model: MultilinearWaveletModel, w2=None, w3=None):
        self.model = model
        self.w2 = np.array(model.identity_mean if w2 is None else w2, float)
        self.w3 = np.array(model.expression_mean if w3 is None else w3, float)

    def copy(self):
        return _MultilinearState(self.model, self.w2, self.w3)

    def values(self, idx=slice(None)) -> np.ndarray:
        return self.model.coefficient_values(self.w2[idx], self.w3[idx], idx)

    def solve(self, idx, target, box, fix_identity=False, alternations=2) -> np.ndarray:
        """Move coefficients ``idx`` to the box-constrained minimiser of ‖c_k − τ_k‖²
        (alternating exact box QPs in w2 and w3); returns the new values (k, 3)."""
        m = self.model
        h2, h3 = m.box_half_widths(*box)
        core, mean = m.core[idx], m.mean[idx]
        base = target - mean
        w2, w3 = self.w2[idx], self.w3[idx]
        # the box never forces a jump: it is widened to contain the current value
        c2, c3 = m.identity_mean[idx], m.expression_mean[idx]
        lo2, hi2 = np.minimum(c2 - h2, w2), np.maximum(c2 + h2, w2)
        lo3, hi3 = np.minimum(c3 - h3, w3), np.maximum(c3 + h3, w3)
        k, _, a2, a3 = core.shape
        flat2 = core.reshape(k, 3 * a2, a3)                         # (k, 3·m2, m3)
        flat3 = core.transpose(0, 1, 3, 2).reshape(k, 3 * a3, a2)   # (k, 3·m3, m2)
        for _ in range(1 if fix_identity else alternations):
            if not fix_identity:
                p = (flat2 @ w3[:, :, None]).reshape(k, 3, a2)       # c − c̄ = P w2
                pt = p.transpose(0, 2, 1)
                w2 = box_qp3(pt @ p, (pt @ base[:, :, None])[..., 0], lo2, hi2, w2)
            q = (flat3 @ w2[:, :, None]).reshape(k, 3, a3)           # c − c̄ = Q w3
            qt = q.transpose(0, 2, 1)
            w3 = box_qp3(qt @ q, (qt @ base[:, :, None])[..., 0], lo3, hi3, w3)
        self.w2[idx], self.w3[idx] = w2, w3
        return mean + (q @ w3[:, :, None])[..., 0]


class _LinearState:
    """Per-coefficient PCA coefficients of a :class:`LinearWaveletModel` fit (one group)."""

    def __init__(self, model: LinearWaveletModel, group: int = 0, r=None):
        self.model, self.group = model, group
        self.r = np.zeros((model.space.size, 3)) if r is None else np.array(r, float)

    def copy(self):
        return _LinearState(self.model, self.group, self.r)

    def values(self, idx=slice(None)) -> np.ndarray:
        return self.model.coefficient_values(self.r[idx], self.group, idx)

    def solve(self, idx, target, box, fix_identity=False, alternations=1) -> np.ndarray:
        """Orthonormal basis: the box-constrained minimiser is the clipped projection."""
        m, g = self.model, self.group
        r = np.einsum("kij,ki->kj", m.basis[g][idx], target - m.mean[g][idx])
        half = box[0] * m.sigma[g][idx]
        cur = self.r[idx]
        self.r[idx] = np.clip(r, np.minimum(-half, cur), np.maximum(half, cur))
        return self.values(idx)


# -- options and results ------------------------------------------------------------------------
@dataclass(frozen=True)
class WaveletFitOptions:
    """Parameters of :func:`fit_wavelet_to_scan` (defaults: thesis §5.2 / author's tools)."""

    init: str = "global"                 # "global" (facespace) or "landmarks" (thesis)
    init_levels: int = 3                 # landmark-only initialisation on levels 0..2
    init_passes: int = 4
    init_box: float = 1.0                # c2 = c3 during initialisation
    init_regularization_weight: float = 1000.0
    box: float = 0.5                     # c2 = c3 during refinement
    regularization_weight: float = 100.0  # w_R (thesis: 100 or 0)
    data_weight: float = 1.0             # w_D
    landmark_weight: float | None = None  # w_L, first pass of a level: None = 0.5 (author's
    #                                       tool) after the landmark init, 0 after the global
    #                                       init (whose fit used the landmarks already)
    projection_box: float = 3.0          # global init: box of the projection onto local models
    global_box: float = 1.0              # global init: c2 = c3 of the global fit (thesis 1)
    landmark_weight_later: float = 0.0
    temporal_weight: float = 1.0         # w_T (sequences)
    passes: tuple[int, ...] | None = None  # per level; default J + 1 − j (global init: 1)
    coarse_stride: int = 2               # facespace: data term on every 2nd grid row/column
    #                                       below the two finest levels (1 = all points)
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True
    max_tangential_mm: float = 3.0       # in-plane offset of the target clipped (author)
    rigid_refinement: bool = True
    estimate_scale: bool = False
    alternations: int = 1                # w2 / w3 alternations per coefficient visit
    regularize_deviation: bool = True    # facespace: E_R on U²(f − f̄) (thesis: U²(f))
    group: str | None = None             # linear models: expression group (local multiple PCA)

    def data_stride(self, level: int, levels: int) -> int:
        """Grid stride of the data term at a level: every point on the finest two levels,
        every ``coarse_stride``-th row and column below (their bases span many points)."""
        return 1 if level >= levels - 1 else self.coarse_stride

    def level_passes(self, levels: int) -> list[int]:
        if self.passes is not None:
            return [int(p) for p in self.passes][: levels + 1]
        if self.init == "global":
            return [1] * (levels + 1)
        return [levels + 1 - j for j in range(levels + 1)]

    def resolved(self) -> "WaveletFitOptions":
        """The options with the init-dependent defaults filled in."""
        if self.landmark_weight is None:
            return replace(self, landmark_weight=0.0 if self.init == "global" else 0.5)
        return self

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.init not in ("global", "landmarks"):
            raise FacespaceError(f"unknown wavelet fit initialisation {self.init!r} (known: "
                                 "global, landmarks)")
        check_numbers(self, nonnegative=("init_levels", "init_passes",
                                         "init_regularization_weight", "regularization_weight",
                                         "data_weight", "landmark_weight",
                                         "landmark_weight_later", "temporal_weight",
                                         "max_tangential_mm", "alternations"),
                      positive=("init_box", "box", "projection_box", "global_box",
                                "coarse_stride", "max_distance_mm", "max_angle_deg"))


@dataclass
class _Problem:
    model: object
    ops: WaveletOperators
    state: object
    pose: RigidTransform                  # scan -> model
    lm_rows: sp.csc_matrix | None         # landmark rows of the synthesis (model landmarks)
    lm_scan: np.ndarray | None            # given landmarks, scan frame
    smooth_target: np.ndarray | None = None   # U² of the mean face's grid (or zeros)


def _grid_positions(state, ops) -> tuple[np.ndarray, np.ndarray]:
    c = state.values()
    return c, ops.synthesis @ c


def _run_levels(prob: _Problem, surface: ScanSurface | None, opt: WaveletFitOptions,
                levels: Sequence[int], passes: Sequence[int], box: float, w_r: float,
                landmarks_only: bool, fix_identity: bool = False,
                previous: np.ndarray | None = None, cache: dict | None = None) -> dict:
    """Coarse-to-fine passes over ``levels``; returns statistics of the last pass."""
    ops, state = prob.ops, prob.state
    cache = {} if cache is None else cache
    colours = ops.colours(w_r > 0)
    stats = {}
    c = state.values()                       # kept up to date below, colour by colour
    for lev, n_pass in zip(levels, passes):
        for p in range(n_pass):
            pos = ops.synthesis @ c
            terms: list[QuadraticTerm] = []
            if prob.lm_rows is not None and landmarks_only:
                # re-estimate the rigid alignment from the landmarks before each pass
                model_lm = prob.lm_rows @ c
                prob.pose = similarity_from_points(prob.lm_scan, model_lm,
                                                   scale=opt.estimate_scale)
            inv = prob.pose.inverse()
            if not landmarks_only:
                stride = opt.data_stride(lev, ops.space.levels)
                pts, rows_ = ops.data_points(stride)
                vpos = pos[pts]
                nrm = ops.space.grid.normals(pos)[pts]
                cor = surface.correspond(inv.apply(vpos), inv.apply_vectors(nrm),
                                         opt.max_distance_mm, opt.max_angle_deg,
                                         opt.reject_boundary)
                if cor.valid.sum() < 10:
                    raise FacespaceError("no scan points within reach of the model (fewer than "
                                         "10 valid correspondences): check the landmarks, units "
                                         "and pose")
                if p == 0 and lev != levels[0] and opt.rigid_refinement and \
                        cor.valid.sum() >= 30:
                    # the rigid refinement after the previous level, from this pass's pairs
                    scan_pts = prob.pose.apply(surface.vertices[cor.index[cor.valid]])
                    step = rigid_plane_step(scan_pts, vpos[cor.valid], nrm[cor.valid])
                    prob.pose = step.compose(prob.pose)
                # projected target, in-plane offset from the scan point clipped (author: 3 mm)
                q = surface.vertices[cor.index]
                off = cor.targets - q
                ln = np.linalg.norm(off, axis=1, keepdims=True)
                tg = q + off * np.minimum(1.0, opt.max_tangential_mm / np.maximum(ln, 1e-12))
                tg = prob.pose.apply(tg)
                wv = opt.data_weight * cor.valid / cor.valid.sum()
                stats = {"valid_fraction": float(cor.valid.mean())}
                if previous is not None and opt.temporal_weight > 0:
                    # E_D and E_T share the matrix: one term with merged weights and targets,
                    # ρ_d ‖r − y‖² + ρ_t ‖r − r_prev‖² = (ρ_d + ρ_t) ‖r − ȳ‖² + const
                    wt = np.full(len(pts), opt.temporal_weight / len(pts))
                    tg = (wv[:, None] * tg + wt[:, None] * previous[pts]) / \
                        (wv + wt)[:, None]
                    wv = wv + wt
                terms.append(QuadraticTerm(rows_, tg, wv, 1.0, "data",
                                           cache_key=f"data{stride}"))
            w_l = opt.landmark_weight if (p == 0 or landmarks_only) else opt.landmark_weight_later
            if prob.lm_rows is not None and w_l > 0:
                tgt = prob.pose.apply(prob.lm_scan)
                terms.append(QuadraticTerm(prob.lm_rows, tgt, np.full(len(tgt), 1 / len(tgt)),
                                           w_l, "landmarks"))
            if w_r > 0:
                terms.append(QuadraticTerm(ops.smooth_rows, prob.smooth_target,
                                           np.full(len(ops.centres), 1 / len(ops.centres)),
                                           w_r, "regularization", cache_key="smooth"))
            if not terms:
                continue
            for t in terms:
                t.start(c)
            for idx in colours[lev]:
                alpha = np.zeros(len(idx))
                beta = np.zeros((len(idx), 3))
                sl = [_slice(t, idx, cache) for t in terms]
                for t, (cols, sq) in zip(terms, sl):
                    a, b = t.local(cols, sq)
                    alpha += a
                    beta += b
                act = alpha > 1e-12
                if not act.any():
                    continue
                sub = idx[act]
                old = c[sub]
                target = old + beta[act] / alpha[act, None]
                new = state.solve(sub, target, (box, box), fix_identity, opt.alternations)
                delta = np.zeros((len(idx), 3))
                delta[act] = new - old
                c[sub] = new
                for t, (cols, _) in zip(terms, sl):
                    t.update(cols, delta)
    return stats


def _model_state(model, opt: WaveletFitOptions):
    if isinstance(model, MultilinearWaveletModel):
        return _MultilinearState(model)
    if isinstance(model, LinearWaveletModel):
        return _LinearState(model, model.group_index(opt.group))
    raise FacespaceError(f"not a wavelet model: {type(model).__name__}")


def _smooth_target(model, ops: WaveletOperators, opt: WaveletFitOptions) -> np.ndarray:
    """``U²`` of the mean face (deviation form of E_R) or zeros (thesis eq. 5.6)."""
    if not opt.regularize_deviation:
        return np.zeros((len(ops.centres), 3))
    key = ("smooth_target", opt.group)                    # the mean differs per group
    if key not in ops.cache:
        ops.cache[key] = ops.smooth_rows @ _model_state(model, opt).values()
    return ops.cache[key]


def _landmark_setup(model, landmarks: dict, ops: WaveletOperators):
    tpl = model.template
    names = [k for k in landmarks if k in tpl.landmarks]
    if not names:
        return None, None
    idx = tpl.landmark_indices(names)
    key = ("landmark_rows", tuple(int(i) for i in idx))
    rows = ops.cache.get(key)
    if rows is None:
        rows = ops.cache[key] = (ops.space.landmark_rows[idx] @ ops.synthesis).tocsc()
    return rows, np.array([landmarks[k] for k in names], float)


def _finish(model, prob: _Problem, surface: ScanSurface, t0: float, notes: list,
            used: tuple, stats: dict) -> FitResult:
    c, pos = _grid_positions(prob.state, prob.ops)
    face = model.space.to_template(pos)
    fit_scan = prob.pose.inverse().apply(face)
    d, _ = surface.tree.query(fit_scan, workers=-1)
    dist = error_summary(d)
    st = prob.state
    w2 = getattr(st, "w2", getattr(st, "r", None))
    w3 = getattr(st, "w3", np.zeros((len(w2), 0)))
    return FitResult(w2, w3, fit_scan, face, prob.pose, 0, 0,
                     time.perf_counter() - t0, stats.get("valid_fraction", 0.0), dist, used,
                     notes, residuals=d, kind=model.kind)


@single_threaded
def fit_wavelet_to_scan(model, vertices: np.ndarray, triangles: np.ndarray | None = None,
                        landmarks: dict[str, np.ndarray] | None = None,
                        options: WaveletFitOptions | None = None,
                        surface: ScanSurface | None = None) -> FitResult:
    """Fit a multilinear (or linear) wavelet model to a scan (thesis §5.2.2, static).

    Parameters
    ----------
    model : MultilinearWaveletModel or LinearWaveletModel
    vertices, triangles : the scan, mm, any pose (triangles optional: a point cloud)
    landmarks : dict name -> (3,) mm in scan coordinates (≥ 3 for the initial alignment)
    options : WaveletFitOptions

    Returns
    -------
    FitResult
        ``identity`` / ``expression`` hold the per-coefficient parameters (K, m2) / (K, m3)
        (linear models: (K, 3) and an empty array); ``vertices`` the fit in template topology
        in the scan frame.
    """
    t0 = time.perf_counter()
    surface, notes = prepare_surface(vertices, triangles, surface)
    return _fit_static(model, surface, landmarks, options or WaveletFitOptions(), notes, t0)[0]


def _global_options(opt: WaveletFitOptions) -> FitOptions:
    """Options of the embedded global model's fit (facespace initialisation)."""
    return FitOptions(estimate_scale=opt.estimate_scale, box_identity=opt.global_box,
                      box_expression=opt.global_box, max_distance_mm=opt.max_distance_mm,
                      max_angle_deg=opt.max_angle_deg)


def _fit_static(model, surface: ScanSurface, landmarks: dict | None, opt: WaveletFitOptions,
                notes: list, t0: float) -> tuple[FitResult, FitResult | None]:
    """The static fit; also returns the global model's fit of the facespace initialisation."""
    landmarks = dict(landmarks or {})
    if not landmarks:
        raise FacespaceError("a wavelet model fit needs landmarks for its initialisation")
    opt.validate()
    opt = opt.resolved()
    ops = operators(model)
    state = _model_state(model, opt)
    glob = opt.init == "global" and getattr(model, "global_model", None) is not None
    if glob:
        # facespace: fit the embedded global multilinear model, project its face onto the
        # local models (box c = init_box), refine locally
        g = fit_multilinear_to_scan(model.global_model, None, None, landmarks,
                                    _global_options(opt), surface=surface)
        pose, used = g.scan_to_model, g.landmarks_used
        notes += list(g.warnings)
        tau = model.space.decompose(g.model_vertices[None])[0]
        state.solve(np.arange(len(tau)), tau, (opt.projection_box, opt.projection_box),
                    alternations=2)
    else:
        g = None
        mean_face = model.space.to_template(ops.synthesis @ state.values())
        pose, used, n2 = align_to_reference(mean_face, model.template, surface, landmarks,
                                            None, opt.estimate_scale, opt.max_distance_mm)
        notes += n2
    rows, lm_scan = _landmark_setup(model, landmarks, ops)
    prob = _Problem(model, ops, state, pose, rows, lm_scan,
                    _smooth_target(model, ops, opt))
    levels = model.space.levels
    cache = ops.slices
    if rows is not None and opt.init_levels > 0 and not glob:
        n_init = min(opt.init_levels, levels + 1)
        _run_levels(prob, surface, opt, range(n_init), [opt.init_passes] * n_init,
                    opt.init_box, opt.init_regularization_weight, True, cache=cache)
    stats = _run_levels(prob, surface, opt, range(levels + 1), opt.level_passes(levels),
                        opt.box, opt.regularization_weight, False, cache=cache)
    for n_ in notes:
        warnings.warn(n_, stacklevel=3)
    return _finish(model, prob, surface, t0, notes, used, stats), g


# -- sequences ----------------------------------------------------------------------------------
@dataclass
class WaveletSequenceRegistration:
    """A sequence registered with a multilinear wavelet model (thesis §5.2.2, dynamic)."""

    identity: np.ndarray                 # (K, m2), fixed after the first frame
    expression: np.ndarray               # (F, K, m3)
    scan_to_model: list[RigidTransform]
    vertices: np.ndarray                 # (F, n, 3) scan frames
    model_vertices: np.ndarray           # (F, n, 3) model frame
    seconds: float
    distance_mm: list[dict]
    variant: str = "wavelet"
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    def report(self) -> dict:
        return {"variant": self.variant, "seconds": self.seconds, "frames": len(self.vertices),
                "seconds_per_frame": self.seconds / max(len(self.vertices), 1),
                "scan_to_model": [p.as_dict() for p in self.scan_to_model],
                "distance_to_scan_mm": self.distance_mm, "timings": self.timings,
                "warnings": self.warnings}


@single_threaded
def register_sequence_wavelet(model: MultilinearWaveletModel, frames: Sequence,
                              options: WaveletFitOptions | None = None,
                              sequence_passes: tuple[int, ...] | None = (1, 1, 1, 1, 1, 1),
                              progress: Callable[[str, int, int], None] | None = None
                              ) -> WaveletSequenceRegistration:
    """Track a sequence (thesis §5.2.2): identity and expression fitted to the first frame,
    then per frame the expression only, started from the previous frame, with ``E_T``
    (``w_T = options.temporal_weight``, thesis 1) towards the previous frame's surface.

    ``frames``: objects with ``vertices``, ``triangles``, ``landmarks`` (as
    :class:`~facespace.fitting.sequence.SequenceFrame`). ``sequence_passes``: passes per level
    for the frames after the first (default one per level).
    """
    if not isinstance(model, MultilinearWaveletModel):
        raise FacespaceError("sequence registration needs a multilinear wavelet model")
    opt = options or WaveletFitOptions()
    t0 = time.perf_counter()
    if not frames:
        raise FacespaceError("sequence has no frames")
    ops = operators(model)
    cache = ops.slices
    first = frames[0]
    surface0, notes0 = prepare_surface(first.vertices, first.triangles)
    res0, g = _fit_static(model, surface0, first.landmarks, opt, notes0, t0)
    state = _MultilinearState(model, res0.identity, res0.expression)
    pose = res0.scan_to_model
    out_v, out_m, poses, dists = [res0.vertices], [res0.model_vertices], [pose], \
        [res0.distance_mm]
    expr = [state.w3.copy()]
    notes = list(res0.warnings)
    opt = opt.resolved()
    seq_opt = replace(opt, passes=sequence_passes) if sequence_passes is not None else opt
    levels = model.space.levels
    glob = g is not None
    if glob:
        # later frames: a short global fit from the previous frame (landmarks not re-fitted)
        gopt = replace(_global_options(opt), coarse_iterations=3, fine_iterations=0,
                       landmark_iterations=0)
        gstart = (g.identity, g.expression)
    everything = np.arange(model.space.size)
    for f in range(1, len(frames)):
        if progress:
            progress("frames", f, len(frames))
        fr = frames[f]
        surface, n_ = prepare_surface(fr.vertices, fr.triangles)
        _, prev = _grid_positions(state, ops)
        if glob:
            # facespace: the global model tracks the frame from the previous one (a few
            # iterations); its face, projected onto the expression parameters of the local
            # models (identity kept), starts the local refinement
            g = fit_multilinear_to_scan(model.global_model, None, None, fr.landmarks, gopt,
                                        init=pose, start=gstart, surface=surface)
            gstart, pose = (g.identity, g.expression), g.scan_to_model
            tau = model.space.decompose(g.model_vertices[None])[0]
            state.solve(everything, tau, (opt.projection_box, opt.projection_box),
                        fix_identity=True)
        rows, lm_scan = _landmark_setup(model, dict(fr.landmarks or {}), ops)
        prob = _Problem(model, ops, state, pose, rows, lm_scan,
                        _smooth_target(model, ops, opt))
        _run_levels(prob, surface, seq_opt, range(levels + 1), seq_opt.level_passes(levels),
                    opt.box, opt.regularization_weight, False, fix_identity=True,
                    previous=prev, cache=cache)
        pose = prob.pose
        r = _finish(model, prob, surface, t0, n_, (), {})
        out_v.append(r.vertices)
        out_m.append(r.model_vertices)
        poses.append(pose)
        dists.append(r.distance_mm)
        expr.append(state.w3.copy())
        notes += n_
    return WaveletSequenceRegistration(state.w2.copy(), np.stack(expr), poses, np.stack(out_v),
                                       np.stack(out_m), time.perf_counter() - t0, dists,
                                       warnings=notes)
