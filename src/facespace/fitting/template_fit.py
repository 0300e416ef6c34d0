"""Template fitting by optimal-step non-rigid ICP (Amberg, Romdhani & Vetter 2007).

Registers a raw scan into template topology when no model exists yet (the registration used to
build training databases, thesis [114]/[6]). Every template vertex gets an affine 3 × 4
transform ``X_i``; for a stiffness ``α`` the energy

    E(X) = Σ_valid ‖X_i v_i − u_i‖² + α² ‖(M ⊗ G) X‖²_F + β² Σ_landmarks ‖X_l v_l − p_l‖²

(``M`` the edge-vertex incidence matrix, ``G = diag(1, 1, 1, γ)``, ``u_i`` point-to-plane
projected correspondences with the 10 mm / 45° / boundary gates) is minimised exactly by one
sparse linear solve per correspondence update; ``α`` decreases over a schedule, and for each
``α`` the solve is repeated until the template stops moving. The landmark weight falls with
the stiffness.
"""
from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import splu

from ..data.template import Template
from ..errors import FacespaceError
from ..geometry.mesh import edges, vertex_normals
from .correspondences import ScanSurface
from .static import align_to_reference, validate_scan


@dataclass(frozen=True)
class TemplateFitOptions:
    """Parameters of :func:`fit_template_to_scan` (stiffness schedule of Amberg et al.)."""

    stiffness: tuple[float, ...] = (50.0, 20.0, 5.0, 2.0, 1.0)
    gamma: float = 1.0
    landmark_weight: float = 1.0           # β relative to the stiffness at each step
    max_inner: int = 2
    tol_mm: float = 0.05
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True


@dataclass
class TemplateFitResult:
    vertices: np.ndarray                   # (n, 3) in the scan frame
    valid_fraction: float
    solves: int
    seconds: float
    distance_mm: dict


def fit_template_to_scan(template: Template, vertices: np.ndarray,
                         triangles: np.ndarray | None, landmarks: dict[str, np.ndarray],
                         options: TemplateFitOptions | None = None,
                         reference: np.ndarray | None = None) -> TemplateFitResult:
    """Deform the template onto a scan; returns it in template topology in the scan frame.

    ``reference`` (n, 3) is the starting shape (default: the template's own vertices, e.g.
    a model's mean face is a better start).
    """
    opt = options or TemplateFitOptions()
    t0 = time.perf_counter()
    v, tri, _ = validate_scan(vertices, triangles)
    surface = ScanSurface(v, tri)
    ref = template.vertices if reference is None else np.asarray(reference, float)
    pose, _, _ = align_to_reference(ref, template, surface, landmarks)
    src = pose.inverse().apply(ref)                       # template in the scan frame
    n = len(src)
    lm_names = [k for k in landmarks if k in template.landmarks or k.startswith("mp68_")]
    lm_idx = template.landmark_indices(lm_names) if lm_names else np.zeros(0, int)
    lm_pts = np.array([landmarks[k] for k in lm_names]).reshape(-1, 3)

    e = edges(template.triangles)
    ne = len(e)
    inc = sp.csr_matrix((np.r_[-np.ones(ne), np.ones(ne)],
                         (np.r_[np.arange(ne), np.arange(ne)], np.r_[e[:, 0], e[:, 1]])),
                        shape=(ne, n))
    g = sp.diags([1.0, 1.0, 1.0, opt.gamma])
    mg = sp.kron(inc, g).tocsr()                          # (4 ne, 4 n)
    stiff = (mg.T @ mg).tocsc()
    vh = np.hstack([src, np.ones((n, 1))])
    d = sp.csr_matrix((vh.ravel(), (np.repeat(np.arange(n), 4), np.arange(4 * n))),
                      shape=(n, 4 * n))
    dl = d[lm_idx] if len(lm_idx) else None
    cur = src.copy()
    solves, valid = 0, np.zeros(n, bool)
    for alpha in opt.stiffness:
        for _ in range(opt.max_inner):
            nrm = vertex_normals(cur, template.triangles)
            c = surface.correspond(cur, nrm, opt.max_distance_mm, opt.max_angle_deg,
                                   opt.reject_boundary)
            valid = c.valid
            w = sp.diags(valid.astype(float))
            a = (d.T @ w @ d) + alpha ** 2 * stiff
            b = d.T @ (valid[:, None] * c.targets)
            if dl is not None and opt.landmark_weight > 0:
                beta2 = (opt.landmark_weight * alpha) ** 2
                a = a + beta2 * (dl.T @ dl)
                b = b + beta2 * (dl.T @ lm_pts)
            if valid.sum() < 10:
                raise FacespaceError("template fitting: fewer than 10 template vertices have a "
                                     "scan point within reach")
            x_new = splu(a.tocsc()).solve(np.asarray(b))
            solves += 1
            new = d @ x_new
            moved = np.abs(new - cur).max()
            cur = new
            if moved < opt.tol_mm:
                break
    dist, _ = surface.tree.query(cur, workers=-1)
    return TemplateFitResult(cur, float(valid.mean()), solves, time.perf_counter() - t0,
                             {"median": float(np.median(dist)), "mean": float(dist.mean()),
                              "p90": float(np.quantile(dist, 0.9))})
