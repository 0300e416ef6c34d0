"""Boundary loops and planar parameterisations (UVs) of open triangle meshes.

A template of any topology needs ordered boundary loops (the face's outer border, the mouth,
the eyes) and an injective 2D chart (UVs) for the wavelet grid. Both come from libigl's Python
bindings: ``boundary_loop_all`` for the loops, ``harmonic`` (Floater & Hormann 2005, a discrete
harmonic map with the outer loop fixed; Tutte's uniform weights where the cotangent weights
fold) for the chart, ``flipped_triangles`` for the check that the chart has no folds.
"""
from __future__ import annotations

import igl
import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ..errors import FacespaceError


def boundary_loops(triangles: np.ndarray) -> list[np.ndarray]:
    """Every boundary loop of a triangle mesh as ordered vertex indices, longest first.

    Parameters
    ----------
    triangles : ndarray of int, shape (t, 3)

    Returns
    -------
    list of ndarray of int32
        One per loop (a closed mesh has none).
    """
    f = np.ascontiguousarray(triangles, dtype=np.int64)
    loops = [np.asarray(lp, np.int32) for lp in igl.boundary_loop_all(f) if len(lp) >= 3]
    return sorted(loops, key=len, reverse=True)


def loop_length(vertices: np.ndarray, loop: np.ndarray) -> float:
    """Perimeter of a closed vertex loop (mm)."""
    p = np.asarray(vertices, float)[loop]
    return float(np.linalg.norm(p - np.roll(p, -1, axis=0), axis=1).sum())


def rectangle_uv(vertices: np.ndarray, triangles: np.ndarray, outer: np.ndarray) -> np.ndarray:
    """A fold-free chart of an open mesh with its outer loop on a rectangle.

    The rectangle has the aspect ratio of the mesh's extent in x and y (a frontal face: +z out
    of the face); its corners are the outer-loop vertices nearest to the corners of that
    extent, the loop runs along the sides by arc length, and the interior follows by the
    harmonic map (libigl ``harmonic``, k = 1, cotangent weights). UVs are in [0, 1]² scaled to
    the aspect ratio of the face's width to height.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3), mm
    triangles : ndarray of int, shape (t, 3)
    outer : ndarray of int, shape (b,)
        The outer boundary loop, ordered.

    Returns
    -------
    ndarray, shape (n, 2)

    Raises
    ------
    FacespaceError
        Where the chart folds (flipped triangles) or vertices are not connected to the outer
        loop.
    """
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(triangles, dtype=np.int64)
    outer = np.asarray(outer, np.int64)
    if len(outer) < 4:
        raise FacespaceError("the outer boundary loop needs at least 4 vertices for a chart")
    lo, hi = v[:, :2].min(0), v[:, :2].max(0)
    width, height = hi - lo
    if width <= 0 or height <= 0:
        raise FacespaceError("the mesh is flat in x or y: cannot frame a face chart")
    # loop orientation: counter-clockwise seen from +z, like the rectangle walked below
    p = v[outer, :2]
    area = 0.5 * np.sum(p[:, 0] * np.roll(p[:, 1], -1) - np.roll(p[:, 0], -1) * p[:, 1])
    if area < 0:
        outer = outer[::-1]
        p = p[::-1]
    corners_xy = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    corner_at = [int(np.argmin(np.linalg.norm(p - c, axis=1))) for c in corners_xy]
    start = corner_at[0]
    outer = np.roll(outer, -start)
    p = np.roll(p, -start, axis=0)
    corner_at = [(c - start) % len(outer) for c in corner_at]
    if corner_at != sorted(corner_at) or len(set(corner_at)) < 4:
        raise FacespaceError("the outer boundary loop does not run around the face's corners "
                             "in order: cannot map it to a rectangle")
    aspect = width / height
    rect = np.array([[0.0, 0.0], [aspect, 0.0], [aspect, 1.0], [0.0, 1.0]])
    seg = np.linalg.norm(np.diff(np.vstack([v[outer], v[outer[:1]]]), axis=0), axis=1)
    bc = np.zeros((len(outer), 2))
    bounds = corner_at + [len(outer)]
    for s in range(4):
        a, b = bounds[s], bounds[s + 1]
        run = np.r_[0.0, np.cumsum(seg[a:b])]
        t = run[:-1] / max(run[-1], 1e-12)
        bc[a:b] = rect[s] + t[:, None] * (rect[(s + 1) % 4] - rect[s])
    uv = np.asarray(igl.harmonic(v, f, outer, bc, 1), float)
    if not np.isfinite(uv).all() or flipped_triangle_count(uv, f):
        # cotangent weights fold at obtuse triangles; Tutte's uniform weights do not for a
        # convex outer boundary (Floater 1997)
        uv = _tutte(len(v), f, outer, bc)
    if not np.isfinite(uv).all():
        raise FacespaceError("the chart is not finite: vertices not connected to the outer "
                             "boundary loop")
    flips = flipped_triangle_count(uv, f)
    if flips:
        raise FacespaceError(f"the chart folds: {flips} flipped triangles (give UVs with --uv)")
    return uv


def _tutte(n: int, triangles: np.ndarray, fixed: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Tutte's embedding: every free vertex the mean of its neighbours, ``fixed`` at
    ``values`` (a sparse solve)."""
    e = np.vstack([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]])
    e = np.unique(np.sort(e, axis=1), axis=0)
    a = sp.coo_matrix((np.ones(2 * len(e)), (np.r_[e[:, 0], e[:, 1]], np.r_[e[:, 1], e[:, 0]])),
                      shape=(n, n)).tocsr()
    lap = sp.diags(np.asarray(a.sum(1)).ravel()) - a
    free = np.setdiff1d(np.arange(n), fixed)
    uv = np.zeros((n, 2))
    uv[fixed] = values
    rhs = -lap[free][:, fixed] @ values
    uv[free] = np.column_stack([spla.spsolve(lap[free][:, free].tocsc(), rhs[:, k])
                                for k in range(2)])
    return uv


def flipped_triangle_count(uv: np.ndarray, triangles: np.ndarray) -> int:
    """How many triangles a chart turns over (0 for a fold-free, injective chart)."""
    return int(np.asarray(igl.flipped_triangles(np.ascontiguousarray(uv, dtype=np.float64),
                                                np.ascontiguousarray(triangles, np.int64))
                          ).size)


__all__ = ["boundary_loops", "flipped_triangle_count", "loop_length", "rectangle_uv"]
