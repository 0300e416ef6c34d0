"""Continuous maps Φ from the template's parameter domain (its UVs) onto each shape's surface
(thesis §6.1.2), with their Jacobians (appendix A.1.3).

All shapes of a registered database share one discrete parametrisation: vertex ``k`` of every
shape sits at the template's ``uv[k]``. A mapping moves a vertex within its shape's surface by
changing its parameter ``α_k``. Three are offered, each with ``points(q, α)`` (n, 3) mm and
``jacobian(q, α)`` (n, 3, 2) mm per parameter unit:

:class:`MeshMapping` (``"mesh"``, the default)
    The registered mesh itself: ``α`` is located in the template's UV triangulation and mapped
    by the barycentric (piecewise-linear) interpolation of that triangle's vertices of shape
    ``q``; outside the chart (holes, beyond the boundary) the nearest triangle's affine map
    extrapolates. Exactly on the registered surface, ``O(1)`` per vertex.
:class:`TpsMapping` (``"tps"``, the thesis's)
    The exact thin-plate spline of eqs. 6.4–6.5 through every vertex. All shapes share the
    centres, so the ``(n + 3)²`` system is factorised once (LU) and every shape is one
    right-hand side. An evaluation costs ``O(n²)`` kernel terms per shape.
:class:`GridMapping` (``"grid"``)
    The TPS sampled once per shape on a regular UV grid and interpolated bicubically
    (scipy's ``RectBivariateSpline``, derivatives included).

Measured on the embedded kit's template (6 706 vertices; ``benchmarks/bench_groupwise.py
--only mapping``, BENCHMARKS.md): the exact TPS through every vertex has weights up to
|W| ≈ 5·10⁶ (the eyelids' and lips' tiny triangles are nearly coincident centres), and half an
edge away from the vertices its surface leaves the mesh by up to 5.5 mm (p99 1.3 mm); the
bicubic grid misses the exact TPS there by p99 1.1 mm at 256 samples per side (32 s per shape).
Neither is a faithful surface map of this topology and the grid fails issue #14's 0.01 mm rule,
hence the mesh default; the thesis's TPS stays one flag away.
"""
from __future__ import annotations

import numpy as np
from scipy.interpolate import RectBivariateSpline
from scipy.linalg import lu_factor, lu_solve
from scipy.spatial import cKDTree

from ..errors import FacespaceError
from ..geometry.tps import kernel

MAPPINGS = ("mesh", "tps", "grid")


class MeshMapping:
    """Piecewise-linear Φ on the registered meshes (see the module docstring).

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        The template's parameters (shared by all shapes).
    triangles : ndarray, shape (t, 3)
    shapes : ndarray, shape (N, n, 3)
        The registered shapes (mm) in their own frames.
    candidates : int
        Triangles tried per point (nearest by centroid).
    """

    def __init__(self, uv: np.ndarray, triangles: np.ndarray, shapes: np.ndarray,
                 candidates: int = 16):
        self.uv = np.asarray(uv, np.float64)
        tri = np.asarray(triangles, np.int64)
        a, b, c = self.uv[tri[:, 0]], self.uv[tri[:, 1]], self.uv[tri[:, 2]]
        m = np.stack([b - a, c - a], axis=2)                      # (t, 2, 2): columns
        det = m[:, 0, 0] * m[:, 1, 1] - m[:, 0, 1] * m[:, 1, 0]
        ok = np.abs(det) > 1e-14
        if not ok.any():
            raise FacespaceError("the template's UV chart has no non-degenerate triangle")
        self.triangles = tri[ok]
        self.origin = a[ok]
        self.inverse = np.linalg.inv(m[ok])                        # (t, 2, 2)
        self.tree = cKDTree((a + b + c)[ok] / 3)
        self.k = int(min(candidates, len(self.triangles)))
        self.shapes = np.asarray(shapes, np.float64)
        # per shape, the triangle each vertex's parameter was last found in (a vertex moves a
        # little between evaluations: most stay in their triangle); start: an incident one
        first = np.full(len(self.uv), -1, np.int64)
        corner = self.triangles.ravel()
        first[corner[::-1]] = np.repeat(np.arange(len(self.triangles)), 3)[::-1]
        if (first < 0).any():
            first[first < 0] = self.tree.query(self.uv[first < 0])[1]
        self.cache = np.tile(first, (len(self.shapes), 1))

    def _barycentric(self, t: np.ndarray, p: np.ndarray) -> np.ndarray:
        return np.einsum("...ij,...j->...i", self.inverse[t], p - self.origin[t])

    def locate(self, alpha: np.ndarray, q: int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """Triangle (m,) and barycentric coordinates ``(λb, λc)`` (m, 2) of parameters (m, 2)
        (``q``: the vertices of shape ``q``, tried first in their last triangle)."""
        p = np.asarray(alpha, np.float64).reshape(-1, 2)
        if q is not None and len(p) == len(self.uv):
            t = self.cache[q].copy()
            lam = self._barycentric(t, p)
            out = ~((lam >= -1e-12).all(1) & (lam.sum(1) <= 1 + 1e-12))
            if out.any():
                t[out], lam[out] = self._search(p[out])
            self.cache[q] = t
            return t, lam
        return self._search(p)

    def _search(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        _, cand = self.tree.query(p, self.k)
        cand = cand.reshape(len(p), -1)
        lam = self._barycentric(cand, p[:, None])
        worst = np.minimum(np.minimum(lam[..., 0], lam[..., 1]), 1 - lam.sum(-1))
        best = np.argmax(worst, axis=1)                            # inside if worst ≥ 0
        rows = np.arange(len(p))
        return cand[rows, best], lam[rows, best]

    def points(self, q: int, alpha: np.ndarray) -> np.ndarray:
        t, lam = self.locate(alpha, q)
        v = self.shapes[q][self.triangles[t]]                       # (m, 3, 3)
        return v[:, 0] + lam[:, :1] * (v[:, 1] - v[:, 0]) + lam[:, 1:] * (v[:, 2] - v[:, 0])

    def _affine(self, q: int) -> tuple[np.ndarray, np.ndarray]:
        """Every triangle's affine map ``x = A α + b`` on shape ``q``: A (t, 3, 2), b (t, 3)
        (kept for the last shape asked: an optimisation evaluates one shape many times)."""
        if getattr(self, "_affine_of", None) != q:
            v = self.shapes[q][self.triangles]
            e = np.stack([v[:, 1] - v[:, 0], v[:, 2] - v[:, 0]], axis=2)
            a = e @ self.inverse
            self._affine_maps = (a, v[:, 0] - (a @ self.origin[:, :, None])[..., 0])
            self._affine_of = q
        return self._affine_maps

    def points_and_jacobian(self, q: int, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Φ (m, 3) and ∂Φ/∂α (m, 3, 2): the located triangle's affine map."""
        t, _ = self.locate(alpha, q)
        a, b = self._affine(q)
        jac = a[t]
        p = np.asarray(alpha, np.float64).reshape(-1, 2)
        return b[t] + (jac @ p[:, :, None])[..., 0], jac

    def jacobian(self, q: int, alpha: np.ndarray) -> np.ndarray:
        return self.points_and_jacobian(q, alpha)[1]


class TpsMapping:
    """The exact thin-plate spline of each shape (thesis eqs. 6.4–6.5, A.15–A.18).

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Centres ``t_i`` (the template's parameters).
    shapes : ndarray, shape (N, n, 3)
        Values interpolated at the centres, mm.
    chunk : int
        Points per kernel block when evaluating.
    """

    def __init__(self, uv: np.ndarray, shapes: np.ndarray, chunk: int = 2048):
        self.uv = np.asarray(uv, np.float64)
        x = np.asarray(shapes, np.float64)
        n = len(self.uv)
        if x.ndim != 3 or x.shape[1:] != (n, 3):
            raise FacespaceError(f"TPS mapping: expected shapes (N, {n}, 3), got {x.shape}")
        k = kernel(np.linalg.norm(self.uv[:, None] - self.uv[None], axis=2))
        p = np.hstack([np.ones((n, 1)), self.uv])
        system = np.block([[k, p], [p.T, np.zeros((3, 3))]])
        del k
        try:
            lu = lu_factor(system, overwrite_a=True, check_finite=False)
        except (np.linalg.LinAlgError, ValueError):
            raise FacespaceError("thin-plate spline system is singular (duplicate UVs)") from None
        rhs = np.zeros((n + 3, 3 * len(x)))
        rhs[:n] = x.transpose(1, 0, 2).reshape(n, -1)
        sol = lu_solve(lu, rhs, check_finite=False).reshape(n + 3, len(x), 3)
        self.weights = np.ascontiguousarray(sol[:n].transpose(1, 0, 2))    # W (N, n, 3)
        self.affine = np.ascontiguousarray(sol[n:].transpose(1, 0, 2))     # (N, 3, 3): c, A
        self.chunk = int(chunk)

    def points_and_jacobian(self, q: int, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Φ_q (m, 3) and its Jacobian (m, 3, 2) (eqs. A.17–A.18)."""
        p = np.asarray(alpha, np.float64).reshape(-1, 2)
        w, aff = self.weights[q], self.affine[q]
        x = np.empty((len(p), 3))
        jac = np.empty((len(p), 3, 2))
        for s in range(0, len(p), self.chunk):
            h = p[s:s + self.chunk, None] - self.uv[None]                  # (b, n, 2)
            r2 = (h * h).sum(-1)
            big = r2 >= 1e-12
            lr = np.zeros_like(r2)
            lr[big] = 0.5 * np.log(r2[big])
            x[s:s + self.chunk] = aff[0] + p[s:s + self.chunk] @ aff[1:] + (r2 * lr) @ w
            f = np.where(big, 2 * lr + 1, 0.0)                             # dσ/dh = h(2 ln r + 1)
            for d in range(2):
                jac[s:s + self.chunk, :, d] = aff[1 + d] + (h[..., d] * f) @ w
        return x, jac

    def points(self, q: int, alpha: np.ndarray) -> np.ndarray:
        return self.points_and_jacobian(q, alpha)[0]

    def jacobian(self, q: int, alpha: np.ndarray) -> np.ndarray:
        return self.points_and_jacobian(q, alpha)[1]


class GridMapping:
    """The TPS of each shape sampled on a ``resolution``-point grid along its longer UV side
    (over ``box``) and interpolated bicubically."""

    def __init__(self, uv: np.ndarray, shapes: np.ndarray, box: tuple[np.ndarray, np.ndarray],
                 resolution: int = 256, tps: TpsMapping | None = None):
        tps = tps or TpsMapping(uv, shapes)
        lo, hi = np.asarray(box[0], float), np.asarray(box[1], float)
        span = hi - lo
        nu = max(int(resolution * span[0] / span.max()), 4)
        nv = max(int(resolution * span[1] / span.max()), 4)
        self.gu, self.gv = np.linspace(lo[0], hi[0], nu), np.linspace(lo[1], hi[1], nv)
        grid = np.stack(np.meshgrid(self.gu, self.gv, indexing="ij"), -1).reshape(-1, 2)
        self.splines = []
        for q in range(len(tps.weights)):
            vals = tps.points(q, grid).reshape(nu, nv, 3)
            self.splines.append([RectBivariateSpline(self.gu, self.gv, vals[:, :, c])
                                 for c in range(3)])

    def points_and_jacobian(self, q: int, alpha: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        p = np.asarray(alpha, np.float64).reshape(-1, 2)
        u = np.clip(p[:, 0], self.gu[0], self.gu[-1])
        v = np.clip(p[:, 1], self.gv[0], self.gv[-1])
        sp = self.splines[q]
        x = np.stack([s.ev(u, v) for s in sp], 1)
        jac = np.stack([np.stack([s.ev(u, v, dx=1), s.ev(u, v, dy=1)], 1) for s in sp], 1)
        return x, jac

    def points(self, q: int, alpha: np.ndarray) -> np.ndarray:
        return self.points_and_jacobian(q, alpha)[0]

    def jacobian(self, q: int, alpha: np.ndarray) -> np.ndarray:
        return self.points_and_jacobian(q, alpha)[1]


def make_mapping(kind: str, uv: np.ndarray, triangles: np.ndarray, shapes: np.ndarray,
                 box: tuple[np.ndarray, np.ndarray], resolution: int = 256):
    """The mapping ``kind`` (:data:`MAPPINGS`) of ``shapes`` (N, n, 3) over the template's
    ``uv`` and ``triangles``."""
    if kind == "mesh":
        return MeshMapping(uv, triangles, shapes)
    if kind == "tps":
        return TpsMapping(uv, shapes)
    if kind == "grid":
        return GridMapping(uv, shapes, box, resolution)
    raise FacespaceError(f"unknown mapping {kind!r} (known: {', '.join(MAPPINGS)})")


__all__ = ["MAPPINGS", "GridMapping", "MeshMapping", "TpsMapping", "make_mapping"]
