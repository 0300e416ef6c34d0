"""The coarse-to-fine schedule over the wavelet levels: correspondences, coloured
Gauss–Seidel sweeps, rigid refinement per level."""
from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np
import scipy.sparse as sp

from ...errors import FacespaceError
from ...geometry.rigid import RigidTransform, similarity_from_points
from ...models.wavelet import LinearWaveletModel, MultilinearWaveletModel
from ..correspondences import ScanSurface
from ..evaluation import error_summary
from ..result import FitResult
from ..static import rigid_plane_step
from .operators import WaveletOperators
from .options import WaveletFitOptions
from .states import LinearState, MultilinearState
from .terms import QuadraticTerm, term_slice


@dataclass
class Problem:
    model: object
    ops: WaveletOperators
    state: object
    pose: RigidTransform                  # scan -> model
    lm_rows: sp.csc_matrix | None         # landmark rows of the synthesis (model landmarks)
    lm_scan: np.ndarray | None            # given landmarks, scan frame
    smooth_target: np.ndarray | None = None   # U² of the mean face's grid (or zeros)


def grid_positions(state, ops) -> tuple[np.ndarray, np.ndarray]:
    c = state.values()
    return c, ops.synthesis @ c


def run_levels(prob: Problem, surface: ScanSurface | None, opt: WaveletFitOptions,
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
                sl = [term_slice(t, idx, cache) for t in terms]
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


def model_state(model, opt: WaveletFitOptions):
    if isinstance(model, MultilinearWaveletModel):
        return MultilinearState(model)
    if isinstance(model, LinearWaveletModel):
        return LinearState(model, model.group_index(opt.group))
    raise FacespaceError(f"not a wavelet model: {type(model).__name__}")


def smooth_target(model, ops: WaveletOperators, opt: WaveletFitOptions) -> np.ndarray:
    """``U²`` of the mean face (deviation form of E_R) or zeros (thesis eq. 5.6)."""
    if not opt.regularize_deviation:
        return np.zeros((len(ops.centres), 3))
    key = ("smooth_target", opt.group)                    # the mean differs per group
    if key not in ops.cache:
        ops.cache[key] = ops.smooth_rows @ model_state(model, opt).values()
    return ops.cache[key]


def landmark_setup(model, landmarks: dict, ops: WaveletOperators):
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


def finish_fit(model, prob: Problem, surface: ScanSurface, t0: float, notes: list,
            used: tuple, stats: dict) -> FitResult:
    c, pos = grid_positions(prob.state, prob.ops)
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
