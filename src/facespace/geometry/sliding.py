"""Sliding vertices within a surface through its texture map.

A registered shape's vertices can move *within* the surface (a re-parametrisation) without
changing the surface: a tangential displacement (mm) is mapped to texture coordinates by each
vertex's 1-ring Jacobian (:func:`uv_jacobians`), the moved texture point is located in the
template's UV triangulation (:class:`UVLocator`) and the vertex lands at the barycentric
point of that triangle (:func:`slide`, :func:`apply_sliding`), exactly on the piecewise-linear
surface. Used by the synthetic world (registration drift, :mod:`facespace.synth.fields`) and
by the landmark-guided drift correction of registered databases
(:mod:`facespace.groupwise.landmark_drift`).
"""
from __future__ import annotations

import numpy as np

from .mesh import edges

__all__ = ["UVLocator", "apply_sliding", "slide", "uv_jacobians"]


def uv_jacobians(vertices: np.ndarray, uv: np.ndarray, triangles: np.ndarray,
                 edge_pairs: np.ndarray | None = None) -> np.ndarray:
    """Per-vertex pseudo-inverse Jacobians (n, 2, 3) of the texture map: ``δu ≈ P_i δx`` for a
    small tangential displacement ``δx`` (mm) at vertex ``i``.

    Fitted by least squares to the vertex's 1-ring edges: ``dx ≈ J du`` with ``J`` (3, 2).
    ``edge_pairs`` (k, 2): the mesh's edges (:func:`facespace.geometry.mesh.edges`), when the
    caller slides many shapes of one topology.
    """
    e = edges(triangles) if edge_pairs is None else edge_pairs
    i = np.concatenate([e[:, 0], e[:, 1]])
    j = np.concatenate([e[:, 1], e[:, 0]])
    du = uv[j] - uv[i]
    dx = vertices[j] - vertices[i]
    n = len(vertices)
    m = np.zeros((n, 2, 2))
    np.add.at(m, i, du[:, :, None] * du[:, None, :])
    q = np.zeros((n, 3, 2))
    np.add.at(q, i, dx[:, :, None] * du[:, None, :])
    jac = q @ np.linalg.pinv(m)                                   # (n, 3, 2)
    return np.linalg.pinv(jac)                                    # (n, 2, 3)


class UVLocator:
    """Point location in the template's texture-coordinate triangulation.

    A uniform grid over the UV domain lists the triangles whose bounding box touches each cell;
    a query tests only its cell's triangles (2-D barycentric coordinates).

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Texture coordinates of a flat, fold-free parameterisation.
    triangles : ndarray, shape (t, 3)
    cells : int
        Grid cells per side.
    """

    def __init__(self, uv: np.ndarray, triangles: np.ndarray, cells: int = 160):
        self.uv = np.asarray(uv, float)
        self.triangles = np.asarray(triangles)
        self.lo = self.uv.min(0)
        self.size = np.maximum(self.uv.max(0) - self.lo, 1e-12) / cells
        self.cells = cells
        tuv = self.uv[self.triangles]                              # (t, 3, 2)
        c0 = self._cell(tuv.min(1))
        c1 = self._cell(tuv.max(1))
        span = c1 - c0 + 1
        counts = span[:, 0] * span[:, 1]
        tri = np.repeat(np.arange(len(self.triangles)), counts)
        k = np.arange(counts.sum()) - np.repeat(np.cumsum(counts) - counts, counts)
        sx = np.repeat(span[:, 0], counts)
        cx = np.repeat(c0[:, 0], counts) + k % sx
        cy = np.repeat(c0[:, 1], counts) + k // sx
        flat = cx * cells + cy
        order = np.argsort(flat, kind="stable")
        self._tri = tri[order]
        per = np.bincount(flat[order], minlength=cells * cells)
        self._start = np.cumsum(per) - per
        self._count = per

    def _cell(self, p: np.ndarray) -> np.ndarray:
        return np.clip(((p - self.lo) / self.size).astype(np.int64), 0, self.cells - 1)

    def locate(self, points: np.ndarray, tolerance: float = 1e-9
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Triangle (q,), barycentric coordinates (q, 3) and found flag (q,) of UV points."""
        p = np.asarray(points, float)
        c = self._cell(p)
        cell = c[:, 0] * self.cells + c[:, 1]
        cnt = self._count[cell]
        q = np.repeat(np.arange(len(p)), cnt)                      # one row per candidate
        k = np.arange(cnt.sum()) - np.repeat(np.cumsum(cnt) - cnt, cnt)
        cand = self._tri[self._start[cell][q] + k]
        t = self.triangles[cand]
        a, b, cc = (self.uv[t[:, j]] for j in range(3))
        e0, e1, ep = b - a, cc - a, p[q] - a
        den = e0[:, 0] * e1[:, 1] - e0[:, 1] * e1[:, 0]
        den = np.where(np.abs(den) > 1e-300, den, 1e-300)
        v = (ep[:, 0] * e1[:, 1] - ep[:, 1] * e1[:, 0]) / den
        w = (e0[:, 0] * ep[:, 1] - e0[:, 1] * ep[:, 0]) / den
        u = 1 - v - w
        inside = np.nonzero((u >= -tolerance) & (v >= -tolerance) & (w >= -tolerance))[0]
        found = np.zeros(len(p), bool)
        tri = np.zeros(len(p), np.int64)
        lam = np.zeros((len(p), 3))
        first = inside[::-1]                      # the first inside candidate of each query
        tri[q[first]] = cand[first]
        lam[q[first]] = np.stack([u[first], v[first], w[first]], 1)
        found[q[first]] = True
        lam = np.clip(lam, 0, 1)
        lam /= np.maximum(lam.sum(1, keepdims=True), 1e-300)
        return tri, lam, found


def slide(reference: np.ndarray, uv: np.ndarray, jacobians: np.ndarray, locator: UVLocator,
          triangles: np.ndarray, displacement: np.ndarray, attempts: int = 4
          ) -> tuple[np.ndarray, np.ndarray]:
    """Where vertices land when slid by a tangential ``displacement`` (n, 3) mm within the
    surface, through the texture map: landing triangle (n,) and barycentric coordinates (n, 3).

    ``reference`` (n, 3) is the surface the displacement was drawn on. A landing point outside
    the parameter domain (past the outer boundary or into an eye or mouth hole), or one that
    lands more than ``2·|δx| + 0.5`` mm from the vertex (where the texture map is strongly
    distorted), is retried with half the displacement, ``attempts`` times, then the vertex
    stays where it is. Apply the result to any shape of the topology with
    :func:`apply_sliding`: it lies exactly on that shape's surface.
    """
    du = np.einsum("nij,nj->ni", jacobians, displacement)
    n = len(uv)
    tri = np.zeros(n, np.int64)
    lam = np.zeros((n, 3))
    todo = np.arange(n)
    scale = 1.0
    for _ in range(attempts + 1):
        t, lm, ok = locator.locate(uv[todo] + scale * du[todo])
        landed = apply_sliding(reference, triangles, t, lm)
        reach = 2 * scale * np.linalg.norm(displacement[todo], axis=1) + 0.5
        ok &= np.linalg.norm(landed - reference[todo], axis=1) <= reach
        tri[todo[ok]], lam[todo[ok]] = t[ok], lm[ok]
        todo = todo[~ok]
        if not len(todo):
            break
        scale *= 0.5
    if len(todo):                         # stay: the vertex's own corner of a triangle
        flat = np.asarray(triangles).ravel()
        slot = np.empty(n, np.int64)
        slot[flat[::-1]] = np.arange(len(flat))[::-1]
        tri[todo] = slot[todo] // 3
        lam[todo] = np.eye(3)[slot[todo] % 3]
    return tri, lam


def apply_sliding(shape: np.ndarray, triangles: np.ndarray, tri: np.ndarray, lam: np.ndarray
                  ) -> np.ndarray:
    """``shape`` (..., n, 3) resampled at the landing points of :func:`slide`, (..., n, 3)."""
    t = triangles[tri]
    return (lam[:, :, None] * np.asarray(shape)[..., t, :]).sum(-2)
