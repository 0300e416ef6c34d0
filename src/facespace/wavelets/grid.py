"""Resampling registered faces onto the regular grid of a subdivision hierarchy.

The grid lives in the template's UV domain (the author's tools render a planar parametrisation
of the template into a 129 × 193 image): grid point ``(i, j)`` sits at
``u = u0 + j / (W − 1) · Δu``, ``v = v0 + i / (H − 1) · Δv`` over the UV bounding box widened
by ``margin``. A grid point is *valid* if it falls inside a template triangle; its position is
then the barycentric interpolation of that triangle's vertices (grid ← template, matrix ``B``).
Invalid points (outside the face, in the eye and mouth holes) get a harmonic extension of the
valid ones (a discrete Laplace equation with the valid points as boundary values), so the
wavelet transform sees a smooth, complete grid. Template vertices are read back from the grid
as the least-squares inverse of ``B``: ``X = argmin ‖B X − G‖² + ε ‖L (X − X̄)‖²`` with ``L``
the template's graph Laplacian, ``X̄`` a reference face (the training mean) and a small ``ε``
(1e-2). The second term matters only for template vertices that no grid point sees (where the
template is finer than the grid: eyelids, nostrils, inner lips); they keep the reference's local
shape (its Laplacian coordinates) between their seen neighbours. A face resampled onto the grid
maps back to the template almost exactly (template → grid → template), and a grid face in the
span of ``B`` survives grid → template → grid unchanged.
"""
from __future__ import annotations

from functools import cached_property

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import FacespaceError


class SubdivisionGrid:
    """The grid of a :class:`~facespace.wavelets.lifting.WaveletTransform` over a template.

    Parameters
    ----------
    uv : ndarray, shape (n, 2)
        Template UV coordinates (a planar, non-overlapping chart).
    triangles : ndarray, shape (t, 3)
    shape : (rows, columns) of the grid.
    margin : the UV bounding box is widened by this factor (author's tools: 1.02).
    reference : ndarray, shape (n, 3), optional
        ``X̄`` of the grid → template map (default: a flat face, the UV chart).
    ridge : ε of the grid → template map.
    """

    def __init__(self, uv: np.ndarray, triangles: np.ndarray, shape: tuple[int, int],
                 margin: float = 1.02, reference: np.ndarray | None = None,
                 ridge: float = 1e-2):
        self.uv = np.asarray(uv, float)
        self.triangles = np.asarray(triangles, np.int64)
        self.shape = (int(shape[0]), int(shape[1]))
        self.size = self.shape[0] * self.shape[1]
        self.n_vertices = len(self.uv)
        lo, hi = self.uv.min(0), self.uv.max(0)
        c, half = (lo + hi) / 2, (hi - lo) / 2 * margin
        self.uv_min, self.uv_max = c - half, c + half
        self.to_grid_matrix, self.valid = self._barycentric()
        self.bilinear_matrix = self._bilinear()
        self.ridge = float(ridge)
        self.reference = (np.c_[self.uv, np.zeros(len(self.uv))] if reference is None
                          else np.asarray(reference, float))

    # -- construction -----------------------------------------------------------------------
    def grid_uv(self) -> np.ndarray:
        """UV position of every grid point, (rows·cols, 2)."""
        h, w = self.shape
        i, j = np.mgrid[0:h, 0:w]
        u = self.uv_min[0] + j.ravel() / (w - 1) * (self.uv_max[0] - self.uv_min[0])
        v = self.uv_min[1] + i.ravel() / (h - 1) * (self.uv_max[1] - self.uv_min[1])
        return np.stack([u, v], 1)

    def _to_pixels(self, uv: np.ndarray) -> np.ndarray:
        h, w = self.shape
        return np.stack([(uv[:, 1] - self.uv_min[1]) / (self.uv_max[1] - self.uv_min[1]) * (h - 1),
                         (uv[:, 0] - self.uv_min[0]) / (self.uv_max[0] - self.uv_min[0]) * (w - 1)],
                        1)

    def _barycentric(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """Grid points inside template triangles and their barycentric weights."""
        h, w = self.shape
        px = self._to_pixels(self.uv)                       # (n, 2) row, col (float)
        tri = px[self.triangles]                            # (t, 3, 2)
        rmin = np.ceil(tri[:, :, 0].min(1) - 1e-9).astype(int)
        rmax = np.floor(tri[:, :, 0].max(1) + 1e-9).astype(int)
        cmin = np.ceil(tri[:, :, 1].min(1) - 1e-9).astype(int)
        cmax = np.floor(tri[:, :, 1].max(1) + 1e-9).astype(int)
        nr, nc = np.maximum(rmax - rmin + 1, 0), np.maximum(cmax - cmin + 1, 0)
        count = nr * nc
        t_id = np.repeat(np.arange(len(tri)), count)
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        rr = rmin[t_id] + local // np.maximum(nc[t_id], 1)
        cc = cmin[t_id] + local % np.maximum(nc[t_id], 1)
        a, b, c = tri[t_id, 0], tri[t_id, 1], tri[t_id, 2]
        p = np.stack([rr, cc], 1).astype(float)
        v0, v1, v2 = b - a, c - a, p - a
        den = v0[:, 0] * v1[:, 1] - v0[:, 1] * v1[:, 0]
        l1 = (v2[:, 0] * v1[:, 1] - v2[:, 1] * v1[:, 0]) / den
        l2 = (v0[:, 0] * v2[:, 1] - v0[:, 1] * v2[:, 0]) / den
        l0 = 1 - l1 - l2
        eps = 1e-9
        inside = (l0 >= -eps) & (l1 >= -eps) & (l2 >= -eps) & (rr >= 0) & (rr < h) & \
            (cc >= 0) & (cc < w)
        g = (rr * w + cc)[inside]
        _, first = np.unique(g, return_index=True)         # a point on a shared edge: once
        g = g[first]
        lam = np.stack([l0, l1, l2], 1)[inside][first]
        verts = self.triangles[t_id[inside][first]]
        lam = np.clip(lam, 0, 1)
        lam /= lam.sum(1, keepdims=True)
        m = sp.csr_matrix((lam.ravel(), (np.repeat(g, 3), verts.ravel())),
                          shape=(self.size, self.n_vertices))
        valid = np.zeros(self.size, bool)
        valid[g] = True
        if valid.sum() < 16:
            raise FacespaceError("the template's UV chart covers fewer than 16 grid points")
        return m, valid

    def _bilinear(self) -> sp.csr_matrix:
        h, w = self.shape
        px = self._to_pixels(self.uv)
        r0 = np.clip(np.floor(px[:, 0]).astype(int), 0, h - 2)
        c0 = np.clip(np.floor(px[:, 1]).astype(int), 0, w - 2)
        fr, fc = px[:, 0] - r0, px[:, 1] - c0
        rows = np.repeat(np.arange(self.n_vertices), 4)
        cols = np.stack([r0 * w + c0, r0 * w + c0 + 1, (r0 + 1) * w + c0,
                         (r0 + 1) * w + c0 + 1], 1).ravel()
        vals = np.stack([(1 - fr) * (1 - fc), (1 - fr) * fc, fr * (1 - fc), fr * fc], 1).ravel()
        return sp.csr_matrix((vals, (rows, cols)), shape=(self.n_vertices, self.size))

    @cached_property
    def _fill_solver(self):
        """Factorised 4-neighbour Laplacian on the invalid points (Dirichlet on valid ones)."""
        h, w = self.shape
        idx = np.arange(self.size).reshape(h, w)
        pairs = np.concatenate([np.stack([idx[:, :-1].ravel(), idx[:, 1:].ravel()], 1),
                                np.stack([idx[:-1, :].ravel(), idx[1:, :].ravel()], 1)])
        a = sp.coo_matrix((np.ones(len(pairs)), (pairs[:, 0], pairs[:, 1])),
                          shape=(self.size, self.size))
        a = (a + a.T).tocsr()
        lap = sp.diags(np.asarray(a.sum(1)).ravel()) - a
        inv = np.flatnonzero(~self.valid)
        val = np.flatnonzero(self.valid)
        lii = lap[inv][:, inv].tocsc()
        liv = lap[inv][:, val].tocsr()
        return inv, val, spla.splu(lii), liv

    # -- mappings ---------------------------------------------------------------------------
    def fill(self, values: np.ndarray) -> np.ndarray:
        """Replace the invalid points of flat grid ``values`` (size, ...) by the harmonic
        extension of the valid ones."""
        x = np.array(values, float)
        inv, val, lu, liv = self._fill_solver
        if len(inv):
            rhs = -(liv @ x[val].reshape(len(val), -1))
            x[inv] = lu.solve(rhs).reshape((len(inv),) + x.shape[1:])
        return x

    def from_template(self, vertices: np.ndarray) -> np.ndarray:
        """Template-topology vertices (n, 3) → complete grid (rows, cols, 3), mm."""
        v = np.asarray(vertices, float)
        if v.shape != (self.n_vertices, 3):
            raise FacespaceError(f"expected ({self.n_vertices}, 3) template vertices, got "
                                 f"{v.shape}")
        return self.fill(self.to_grid_matrix @ v).reshape(self.shape + (3,))

    @cached_property
    def _template_solver(self):
        n = self.n_vertices
        e = np.concatenate([self.triangles[:, [0, 1]], self.triangles[:, [1, 2]],
                            self.triangles[:, [2, 0]]])
        a = sp.coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n)).tocsr()
        a = ((a + a.T) > 0).astype(float)
        deg = np.asarray(a.sum(1)).ravel()
        lap = sp.identity(n) - sp.diags(1.0 / np.maximum(deg, 1)) @ a
        ltl = (lap.T @ lap).tocsr()
        b = self.to_grid_matrix
        lu = spla.splu((b.T @ b + self.ridge * ltl).tocsc())
        return lu, self.ridge * (ltl @ self.reference)

    def to_template(self, grid_values: np.ndarray) -> np.ndarray:
        """Grid (rows, cols, 3) or flat (size, 3) → template vertices (n, 3): the least-squares
        inverse of the barycentric resampling (see the module notes)."""
        g = np.asarray(grid_values, float).reshape(self.size, -1)
        lu, prior = self._template_solver
        return lu.solve(self.to_grid_matrix.T @ g + prior)

    @cached_property
    def _orientation(self) -> float:
        e = self.uv[self.triangles]
        area = ((e[:, 1, 0] - e[:, 0, 0]) * (e[:, 2, 1] - e[:, 0, 1])
                - (e[:, 1, 1] - e[:, 0, 1]) * (e[:, 2, 0] - e[:, 0, 0]))
        return 1.0 if np.median(area) > 0 else -1.0

    def normals(self, positions: np.ndarray) -> np.ndarray:
        """Unit normals of grid positions (size, 3) from central differences along the grid
        axes (one-sided at the border), oriented like the template, (size, 3)."""
        g = np.asarray(positions, float).reshape(self.shape + (3,))
        du = np.gradient(g, axis=1)
        dv = np.gradient(g, axis=0)
        n = np.cross(du, dv).reshape(-1, 3) * self._orientation
        ln = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, ln, out=np.zeros_like(n), where=ln > 0)

    @cached_property
    def triangles_grid(self) -> np.ndarray:
        """Triangulation of the grid cells whose four corners are valid, (t, 3)."""
        h, w = self.shape
        idx = np.arange(self.size).reshape(h, w)
        a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        c, d = idx[1:, :-1].ravel(), idx[1:, 1:].ravel()
        ok = self.valid[a] & self.valid[b] & self.valid[c] & self.valid[d]
        t = np.concatenate([np.stack([a, b, c], 1)[ok], np.stack([b, d, c], 1)[ok]])
        # (a, b, c) runs counter-clockwise in (u, v); follow the template's orientation
        return t if self._orientation > 0 else t[:, ::-1].copy()

    def bilaplacian(self) -> tuple[sp.csr_matrix, np.ndarray]:
        """Double umbrella operator ``U²`` (thesis eq. 5.7) on the grid's 8-neighbourhood
        (as the author's tools), rows restricted to the valid stencil centres: points whose
        1- and 2-rings are valid and inside the grid. Returns ``(U² rows, centre indices)``."""
        h, w = self.shape
        idx = np.arange(self.size).reshape(h, w)
        rows, cols = [], []
        for di in (-1, 0, 1):
            for dj in (-1, 0, 1):
                if di == 0 and dj == 0:
                    continue
                src = idx[max(0, -di):h - max(0, di), max(0, -dj):w - max(0, dj)]
                dst = idx[max(0, di):h - max(0, -di) or None, max(0, dj):w - max(0, -dj) or None]
                rows.append(src.ravel())
                cols.append(dst.ravel())
        rows, cols = np.concatenate(rows), np.concatenate(cols)
        deg = np.bincount(rows, minlength=self.size).astype(float)
        u = sp.csr_matrix((1.0 / deg[rows], (rows, cols)), shape=(self.size, self.size)) - \
            sp.identity(self.size, format="csr")
        u2 = (u @ u).tocsr()
        ok = np.zeros((h, w), bool)
        vm = self.valid.reshape(h, w)
        inner = np.ones((h - 4, w - 4), bool)
        for di in range(5):
            for dj in range(5):
                inner &= vm[di:h - 4 + di, dj:w - 4 + dj]
        ok[2:h - 2, 2:w - 2] = inner
        centres = np.flatnonzero(ok.ravel())
        return u2[centres], centres
