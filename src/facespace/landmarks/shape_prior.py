"""The shape prior of the landmark tracker (facespace improvement): the point-distribution model
fitted to a frame by regularised, trimmed ICP."""
from __future__ import annotations

import weakref
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..geometry.rigid import RigidTransform
from .alignment import rotation_from_vector
from .model import LandmarkModel


@dataclass
class PDMState:
    """A point-distribution-model fit: coefficients and a rigid correction ``x -> R x + t``."""

    coef: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))


class ModelFrameTree:
    """The scan's kd-tree seen from the model frame (no second tree per frame): ``data`` are
    the scan vertices in the model frame, queries are mapped to the scan frame."""

    def __init__(self, tree: cKDTree, model_points: np.ndarray, to_scan: RigidTransform):
        self.tree, self.data, self.to_scan = tree, model_points, to_scan

    def query(self, x: np.ndarray, distance_upper_bound: float = np.inf):
        s = float(self.to_scan.scale)
        d, idx = self.tree.query(self.to_scan.apply(x), distance_upper_bound=s *
                                 distance_upper_bound)
        return d / s, idx


_PDM_ROWS: "weakref.WeakKeyDictionary" = weakref.WeakKeyDictionary()


def _pdm_rows(model: LandmarkModel, max_points: int) -> tuple[np.ndarray, np.ndarray]:
    """The PDM's mean (k', 3) and basis (k', 3, c) on the landmarks and an even subsample of the
    other PDM vertices (at most ``max_points`` in all), contiguous; cached per model by this
    module (the model itself stays immutable)."""
    per_model = _PDM_ROWS.setdefault(model, {})
    if max_points not in per_model:
        n_lm, k = model.n_landmarks, len(model.pdm_vertices)
        step = max(1, int(np.ceil((k - n_lm) / max(1, max_points - n_lm))))
        rows = np.concatenate([np.arange(n_lm), np.arange(n_lm, k, step)])
        per_model[max_points] = (model.pdm_mean[rows].copy(), np.ascontiguousarray(
            model.pdm_basis[:, rows].transpose(1, 2, 0)))
    return per_model[max_points]


def fit_shape_prior(model: LandmarkModel, tree: "cKDTree | ModelFrameTree", normals: np.ndarray,
             state: PDMState,
             iterations: int, noise_mm: float, max_points: int = 1000,
             max_distance_mm: float = 6.0, trim: float = 0.85, point_weight: float = 0.3,
             boundary: np.ndarray | None = None) -> np.ndarray:
    """Fit the model's PDM to a scan (in the model frame) and return its landmarks, (L, 3) mm.

    Regularised Gauss-Newton ICP over the PCA coefficients ``c`` and a small rigid correction
    ``(R, t)`` of the shape ``x(c) = R (μ + B c) + t``: each iteration matches every PDM
    vertex to its closest scan vertex (matches beyond ``max_distance_mm`` and the worst
    ``1 − trim`` are dropped) and minimises

    .. math:: \\sum_i [n_i·(x_i − q_i)]² + w_p |x_i − q_i|²\\big/ σ_n² + \\sum_k c_k² / s_k²

    (point-to-plane plus ``point_weight`` × point-to-point, Gaussian prior of the PCA with
    standard deviations ``s_k``, noise ``σ_n = noise_mm``), linearised in ``δc``, a rotation
    vector and ``δt``. ``state`` is updated in place (warm start for the next frame).

    Parameters
    ----------
    tree : cKDTree
        Over the scan vertices in the model frame (mm).
    normals : ndarray, shape (m, 3)
        Unit scan normals in the model frame.
    max_points : int
        The fit uses the landmarks and an even subsample of the other PDM vertices, at most
        this many in all.
    boundary : ndarray of bool, shape (m,), optional
        Scan vertices on the scan's border or a hole's: a PDM vertex whose closest scan vertex
        is one of them is not matched (where the scanner lost the surface the closest point
        lies on the hole's rim, not on the face; Turk & Levoy 1994).
    """
    sd = model.pdm_sdev
    n_c, n_lm = len(sd), model.n_landmarks
    mu, bt = _pdm_rows(model, int(max_points))
    prior = np.concatenate([1.0 / sd ** 2, np.full(6, 1e-6)])
    pts = tree.data
    sw = np.sqrt(point_weight)
    for _ in range(max(0, iterations)):
        shape = mu + bt @ state.coef
        x = shape @ state.rotation.T + state.translation
        d, idx = tree.query(x, distance_upper_bound=max_distance_mm)
        ok = np.isfinite(d)
        if boundary is not None:
            ok[ok] &= ~boundary[idx[ok]]
        if ok.sum() < max(20, n_c):
            break
        ok &= d <= np.quantile(d[ok], trim)
        q, n, xo = pts[idx[ok]], normals[idx[ok]], x[ok]
        m = len(xo)
        # Jacobian of x_i, rotated back by Rᵀ (lengths and dot products unchanged):
        # (m, 3, n_c + 6) = [B_i, Rᵀ(−[x_i]×), Rᵀ]
        rt = state.rotation.T
        rig = np.zeros((m, 3, 6))
        rig[:, 0, 1], rig[:, 0, 2], rig[:, 1, 2] = xo[:, 2], -xo[:, 1], xo[:, 0]
        rig[:, 1, 0], rig[:, 2, 0], rig[:, 2, 1] = -xo[:, 2], xo[:, 1], -xo[:, 0]
        rig[:, :, 3:] = np.eye(3)
        rig = np.einsum("ij,mjk->mik", rt, rig)
        jac = np.concatenate([bt[ok], rig], axis=2)
        res = (q - xo) @ state.rotation                                 # Rᵀ (q − x), (m, 3)
        nr = n @ state.rotation                                         # Rᵀ n
        # stacked rows: point-to-plane (m) and weighted point-to-point (3 m)
        rows = np.concatenate([(nr[:, :, None] * jac).sum(1), sw * jac.reshape(-1, n_c + 6)])
        rhs_v = np.concatenate([(nr * res).sum(1), sw * res.reshape(-1)])
        lhs = rows.T @ rows / noise_mm ** 2
        rhs = rows.T @ rhs_v / noise_mm ** 2
        lhs[np.diag_indices_from(lhs)] += prior
        rhs[:n_c] -= prior[:n_c] * state.coef
        step = np.linalg.solve(lhs, rhs)
        state.coef = state.coef + step[:n_c]
        rot = rotation_from_vector(step[n_c:n_c + 3])
        state.rotation = rot @ state.rotation
        state.translation = rot @ state.translation + step[n_c + 3:]
        if np.abs(step[n_c:]).max() < 1e-3 and np.abs(step[:n_c]).max() < 1e-2:
            break
    lm = mu[:n_lm] + bt[:n_lm] @ state.coef
    return lm @ state.rotation.T + state.translation
