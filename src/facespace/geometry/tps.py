"""Thin-plate splines from the 2D parameter plane into 3D (thesis §6.2.1, eq. 6.1).

``Φ(p) = c + A p + Σ_i W_i U(‖p − p_i‖)`` with ``U(r) = r² log r`` (0 for ``r < 1e-6``, as the
author's tools), centres ``p_i`` the shape's texture coordinates. :meth:`ThinPlateSpline.fit`
is the exact, unregularised interpolant (Bookstein 1989): the bending-energy minimiser through
every ``(p_i, v_i)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import FacespaceError


def kernel(r: np.ndarray) -> np.ndarray:
    """``U(r) = r² log r``, 0 below ``1e-6``."""
    r = np.asarray(r, float)
    out = np.zeros_like(r)
    big = r >= 1e-6
    out[big] = r[big] ** 2 * np.log(r[big])
    return out


@dataclass(frozen=True, eq=False)
class ThinPlateSpline:
    """A thin-plate spline R² → R³.

    Attributes
    ----------
    c : ndarray, shape (3,)
    A : ndarray, shape (3, 2)
        One row per target coordinate.
    W : ndarray, shape (n, 3)
        Kernel weights.
    points : ndarray, shape (n, 2)
        Centres (texture coordinates).
    """

    c: np.ndarray
    A: np.ndarray
    W: np.ndarray
    points: np.ndarray

    def __post_init__(self):
        c, a = np.asarray(self.c, float), np.asarray(self.A, float)
        w, p = np.asarray(self.W, float), np.asarray(self.points, float)
        if c.shape != (3,) or a.shape != (3, 2) or w.ndim != 2 or w.shape[1] != 3 \
                or p.shape != (len(w), 2):
            raise FacespaceError(f"thin-plate spline needs c (3,), A (3, 2), W (n, 3) and "
                                 f"points (n, 2); got {c.shape}, {a.shape}, {w.shape}, "
                                 f"{p.shape}")
        if not all(np.isfinite(x).all() for x in (c, a, w, p)):
            raise FacespaceError("thin-plate spline has NaN or infinite values")
        for name, x in (("c", c), ("A", a), ("W", w), ("points", p)):
            x.setflags(write=False)
            object.__setattr__(self, name, x)

    @property
    def n_points(self) -> int:
        return len(self.points)

    @classmethod
    def fit(cls, points: np.ndarray, values: np.ndarray) -> "ThinPlateSpline":
        """The interpolating spline through ``values`` (n, 3) at ``points`` (n, 2) (at least 3
        points, not collinear, no duplicates)."""
        p = np.asarray(points, float)
        v = np.asarray(values, float)
        n = len(p)
        if p.shape != (n, 2) or v.shape != (n, 3) or n < 3:
            raise FacespaceError(f"a thin-plate spline needs points (n ≥ 3, 2) and values "
                                 f"(n, 3), got {p.shape} and {v.shape}")
        k = kernel(np.linalg.norm(p[:, None] - p[None], axis=2))
        q = np.hstack([np.ones((n, 1)), p])
        m = np.block([[k, q], [q.T, np.zeros((3, 3))]])
        rhs = np.vstack([v, np.zeros((3, 3))])
        try:
            sol = np.linalg.solve(m, rhs)
        except np.linalg.LinAlgError:
            raise FacespaceError("thin-plate spline system is singular (duplicate or "
                                 "collinear points)") from None
        return cls(sol[n], sol[n + 1:].T, sol[:n], p)

    def __call__(self, p: np.ndarray, chunk: int = 4096) -> np.ndarray:
        """Φ at parameters ``p`` (m, 2) → (m, 3) (evaluated in chunks of ``chunk`` points)."""
        p = np.asarray(p, float).reshape(-1, 2)
        out = np.empty((len(p), 3))
        for s in range(0, len(p), chunk):
            q = p[s:s + chunk]
            u = kernel(np.linalg.norm(q[:, None] - self.points[None], axis=2))
            out[s:s + chunk] = self.c + q @ self.A.T + u @ self.W
        return out


__all__ = ["ThinPlateSpline", "kernel"]
