"""Planar parametrisation of a disk-like face mesh (for resampling onto regular grids).

:func:`mean_value_parametrization` is Floater's mean-value embedding (Floater 2003, "Mean value
coordinates", CAGD 20): every interior vertex is the mean-value-weighted average of its
neighbours (weights from the 3-D angles, all positive), the outer boundary is pinned to a given
planar curve. With a convex boundary the embedding is injective (Tutte's theorem); the weights
follow the geometry, so the map is close to conformal and far less distorted than a texture
atlas. Inner boundary loops (eyes, mouth) are closed by a virtual centre vertex each so that they
become interior.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import FacespaceError
from .mesh import boundary_loops


def _close_holes(vertices: np.ndarray, triangles: np.ndarray, holes: list[np.ndarray]
                 ) -> tuple[np.ndarray, np.ndarray]:
    v, t = [vertices], [triangles]
    n = len(vertices)
    for loop in holes:
        c = vertices[loop].mean(0)
        v.append(c[None])
        nxt = np.roll(loop, -1)
        # keep the orientation of the mesh: the loop runs opposite to its neighbouring faces
        t.append(np.stack([nxt, loop, np.full(len(loop), n)], 1))
        n += 1
    return np.concatenate(v), np.concatenate(t)


def _mean_value_weights(v: np.ndarray, t: np.ndarray) -> sp.csr_matrix:
    """W[i, j] = (tan(α/2) + tan(β/2)) / |v_i − v_j| over the two angles at i next to edge ij."""
    n = len(v)
    rows, cols, vals = [], [], []
    for k in range(3):
        i, j, l = t[:, k], t[:, (k + 1) % 3], t[:, (k + 2) % 3]
        a, b = v[j] - v[i], v[l] - v[i]
        la, lb = np.linalg.norm(a, axis=1), np.linalg.norm(b, axis=1)
        cos = np.clip((a * b).sum(1) / np.maximum(la * lb, 1e-300), -1, 1)
        half = np.tan(np.arccos(cos) / 2)
        rows += [i, i]
        cols += [j, l]
        vals += [half / np.maximum(la, 1e-300), half / np.maximum(lb, 1e-300)]
    return sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                         shape=(n, n))


def mean_value_parametrization(vertices: np.ndarray, triangles: np.ndarray,
                               boundary_xy: np.ndarray | None = None) -> np.ndarray:
    """Planar coordinates (n, 2) of a disk-like mesh with holes.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3), mm
    triangles : ndarray, shape (t, 3)
    boundary_xy : ndarray, shape (b, 2), optional
        Positions of the outer (longest) boundary loop's vertices, in loop order; default its
        frontal projection (x, y), which for a face is close to convex. Output units are
        those of ``boundary_xy`` (mm for the default).
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, np.int64)
    loops = sorted(boundary_loops(t), key=len, reverse=True)
    if not loops:
        raise FacespaceError("mesh has no boundary: cannot parametrise it over the plane")
    outer, holes = np.asarray(loops[0]), [np.asarray(h) for h in loops[1:]]
    vv, tt = _close_holes(v, t, holes)
    w = _mean_value_weights(vv, tt)
    n = len(vv)
    fixed = np.zeros(n, bool)
    fixed[outer] = True
    xy = np.zeros((n, 2))
    xy[outer] = v[outer, :2] if boundary_xy is None else np.asarray(boundary_xy, float)
    free = np.flatnonzero(~fixed)
    lap = sp.diags(np.asarray(w.sum(1)).ravel()) - w
    a = lap[free][:, free].tocsc()
    rhs = -(lap[free][:, np.flatnonzero(fixed)] @ xy[fixed])
    xy[free] = spla.splu(a).solve(rhs)
    return xy[: len(v)]
