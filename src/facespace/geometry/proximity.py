"""Closest points on triangle meshes and normals of point sets."""
from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree


def closest_point_on_triangles(p: np.ndarray, a: np.ndarray, b: np.ndarray, c: np.ndarray
                               ) -> np.ndarray:
    """Closest points to ``p`` on triangles ``(a, b, c)``, all (k, 3), vectorised.

    Region tests of Ericson, *Real-Time Collision Detection* (2005), section 5.1.5.
    """
    ab, ac, ap = b - a, c - a, p - a
    d1, d2 = (ab * ap).sum(1), (ac * ap).sum(1)
    bp = p - b
    d3, d4 = (ab * bp).sum(1), (ac * bp).sum(1)
    cp = p - c
    d5, d6 = (ab * cp).sum(1), (ac * cp).sum(1)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    with np.errstate(divide="ignore", invalid="ignore"):
        denom = va + vb + vc
        v = np.where(denom != 0, vb / denom, 0.0)
        w = np.where(denom != 0, vc / denom, 0.0)
        out = a + ab * v[:, None] + ac * w[:, None]           # interior
        # edges
        t_ab = d1 / (d1 - d3)
        m = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
        out[m] = a[m] + ab[m] * t_ab[m, None]
        t_ac = d2 / (d2 - d6)
        m = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
        out[m] = a[m] + ac[m] * t_ac[m, None]
        t_bc = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        m = (va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0)
        out[m] = b[m] + (c[m] - b[m]) * t_bc[m, None]
    # vertices
    m = (d1 <= 0) & (d2 <= 0)
    out[m] = a[m]
    m = (d3 >= 0) & (d4 <= d3)
    out[m] = b[m]
    m = (d6 >= 0) & (d5 <= d6)
    out[m] = c[m]
    return out


class MeshProximity:
    """Closest-point queries against a triangle mesh (kd-tree over vertices, built once).

    For each query the triangles incident to its ``k`` nearest vertices are tested exactly;
    this is exact whenever the closest triangle touches one of those vertices, which holds for
    queries near a reasonably uniform surface (all uses here: fits and scans of faces).
    """

    def __init__(self, vertices: np.ndarray, triangles: np.ndarray, k: int = 8):
        self.vertices = np.asarray(vertices, float)
        self.triangles = np.asarray(triangles)
        self.k = k
        self.tree = cKDTree(self.vertices)
        nv, nt = len(self.vertices), len(self.triangles)
        # vertex -> incident triangles, padded with -1
        order = np.argsort(self.triangles.ravel(), kind="stable")
        counts = np.bincount(self.triangles.ravel(), minlength=nv)
        width = max(int(counts.max(initial=0)), 1)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]])
        table = -np.ones((nv, width), dtype=np.int64)
        tri_of = order // 3
        rank = np.arange(3 * nt) - np.repeat(starts, counts)
        table[np.repeat(np.arange(nv), counts), rank] = tri_of
        self._incident = table

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Distances (q,), closest points (q, 3) and triangle indices (q,)."""
        p = np.asarray(points, float)
        _, nn = self.tree.query(p, k=min(self.k, len(self.vertices)), workers=-1)
        nn = np.atleast_2d(nn.T).T if nn.ndim == 1 else nn
        cand = self._incident[nn].reshape(len(p), -1)              # (q, k*width)
        qi, ci = np.nonzero(cand >= 0)
        tri = cand[qi, ci]
        t = self.triangles[tri]
        cp = closest_point_on_triangles(p[qi], self.vertices[t[:, 0]], self.vertices[t[:, 1]],
                                        self.vertices[t[:, 2]])
        d2 = ((cp - p[qi]) ** 2).sum(1)
        best = np.full(len(p), np.inf)
        np.minimum.at(best, qi, d2)
        is_best = d2 <= best[qi]
        first = np.full(len(p), -1)
        sel = np.nonzero(is_best)[0]
        first[qi[sel][::-1]] = sel[::-1]
        ok = first >= 0
        closest = np.full((len(p), 3), np.nan)
        tri_out = -np.ones(len(p), dtype=np.int64)
        closest[ok] = cp[first[ok]]
        tri_out[ok] = tri[first[ok]]
        return np.sqrt(best), closest, tri_out


def point_cloud_normals(points: np.ndarray, k: int = 12, viewpoint: np.ndarray | None = None
                        ) -> np.ndarray:
    """Unit normals of a point cloud by PCA of the ``k`` nearest neighbours (Hoppe et al.
    1992), oriented towards ``viewpoint`` (default: +z far away, i.e. out of a frontal face)."""
    p = np.asarray(points, float)
    _, nn = cKDTree(p).query(p, k=min(k, len(p)), workers=-1)
    nb = p[nn] - p[nn].mean(1, keepdims=True)
    cov = np.einsum("qki,qkj->qij", nb, nb)
    _, vecs = np.linalg.eigh(cov)
    n = vecs[:, :, 0]
    view = (np.array([0.0, 0.0, 1e6]) if viewpoint is None else np.asarray(viewpoint)) - p
    flip = (n * view).sum(1) < 0
    n[flip] *= -1
    return n
