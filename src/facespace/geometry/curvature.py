"""Discrete curvatures of triangle meshes: mixed areas, Gaussian and mean curvature, shape index.

The operators follow Meyer, Desbrun, Schröder & Barr (2003), "Discrete differential-geometry
operators for triangulated 2-manifolds" (Visualization and Mathematics III): curvatures at a
vertex are integrals over its *mixed Voronoi area* divided by that area; the Gaussian curvature
is the angle defect and the mean curvature comes from the cotangent Laplacian (the
mean-curvature normal). The shape index is that of Koenderink & van Doorn (1992), "Surface
shape and curvature scales", Image and Vision Computing 10(8).

Units: vertices in mm, so areas are mm², mean and principal curvatures 1/mm, Gaussian curvature
1/mm²; the shape index is dimensionless.

Sign convention: the mean curvature is measured against the vertex normals of
:func:`facespace.geometry.mesh.vertex_normals` (which point to the side from which the triangles
are seen counter-clockwise). It is **positive where the surface bends away from its normal**:
a sphere with outward normals, a nose tip or a cheek of an outward-oriented face have ``H > 0``
and shape index near +1; reversing the triangle orientation flips the sign of ``H`` and of the
shape index (``K`` is unchanged).

Isolated vertices (used by no triangle) get NaN everywhere. Boundary vertices get the angle
defect ``π − Σθ`` and the unmodified cotangent formula; both are unreliable there (they mostly
measure how the boundary curve turns), so the smoothing of :func:`curvature_descriptors` gives
them no weight.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import FacespaceError
from .mesh import boundary_vertex_mask, vertex_normals

__all__ = ["mixed_voronoi_areas", "gaussian_curvature", "mean_curvature", "principal_curvatures",
           "shape_index", "shape_index_from_curvatures", "curvature_descriptors"]


# -- per-triangle quantities ---------------------------------------------------------------------
def _check_mesh(vertices: np.ndarray, triangles: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.asarray(vertices, dtype=float)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3:
        raise FacespaceError(f"vertices must have shape (n, 3), got {v.shape}")
    if t.ndim != 2 or t.shape[1] != 3 or (t.size and not np.issubdtype(t.dtype, np.integer)):
        raise FacespaceError(f"triangles must be integer indices of shape (t, 3), got {t.shape}")
    if t.size and (t.min() < 0 or t.max() >= len(v)):
        raise FacespaceError("triangle indices out of range of the vertices")
    return v, t.astype(np.int64, copy=False)


def _corner_geometry(v: np.ndarray, t: np.ndarray) -> dict[str, np.ndarray]:
    """Per-corner dot products, cotangents and angles, and per-triangle areas.

    Corner ``c`` of triangle ``f`` is vertex ``t[f, c]``; the edge opposite it is
    ``e[:, c] = v[t[:, c + 2]] - v[t[:, c + 1]]`` (indices mod 3). Degenerate triangles (zero
    area) get zero cotangents and area, so they add nothing to the Laplacian and the areas;
    their angles (0 or π) keep the angle sums of their vertices right.
    """
    p0, p1, p2 = v[t[:, 0]], v[t[:, 1]], v[t[:, 2]]
    e = np.stack([p2 - p1, p0 - p2, p1 - p0], axis=1)          # (t, 3 corners, 3)
    sq = np.einsum("tcd,tcd->tc", e, e)                        # (t, 3) squared lengths
    # at corner c the two edges leaving it are -e[c+2] and e[c+1]: dot = -e[c+1]·e[c+2]
    dots = -np.einsum("tcd,tcd->tc", e[:, [1, 2, 0]], e[:, [2, 0, 1]])
    double_area = np.linalg.norm(np.cross(e[:, 0], e[:, 1]), axis=1)
    ok = double_area > 1e-12 * np.maximum(sq.max(1), 1e-300)
    safe = np.where(ok, double_area, 1.0)
    cot = np.where(ok[:, None], dots / safe[:, None], 0.0)
    angles = np.arctan2(double_area[:, None], dots)           # 0 or π on degenerate ones
    return {"edges": e, "sq": sq, "dots": dots, "area": np.where(ok, 0.5 * double_area, 0.0),
            "cot": cot, "angles": angles}


def _scatter(index: np.ndarray, values: np.ndarray, n: int) -> np.ndarray:
    """Sum ``values`` (k,) or (k, d) into ``n`` bins given by ``index`` (k,)."""
    if values.ndim == 1:
        return np.bincount(index, weights=values, minlength=n)
    return np.stack([np.bincount(index, weights=values[:, d], minlength=n)
                     for d in range(values.shape[1])], axis=1)


def _mixed_areas(g: dict[str, np.ndarray], t: np.ndarray, n: int) -> np.ndarray:
    area, cot, sq, dots = g["area"], g["cot"], g["sq"], g["dots"]
    # Voronoi part of corner c: (|e_{c+1}|² cot_{c+1} + |e_{c+2}|² cot_{c+2}) / 8
    w = sq * cot
    voronoi = (np.roll(w, -1, axis=1) + np.roll(w, -2, axis=1)) / 8.0
    obtuse = dots < 0                                          # (t, 3), at most one per row
    any_obtuse = obtuse.any(1)
    corner = np.where(any_obtuse[:, None],
                      np.where(obtuse, 0.5, 0.25) * area[:, None], voronoi)
    return _scatter(t.ravel(), corner.ravel(), n)


def _angle_defect(g: dict[str, np.ndarray], t: np.ndarray, n: int,
                  boundary: np.ndarray) -> np.ndarray:
    total = _scatter(t.ravel(), g["angles"].ravel(), n)
    return np.where(boundary, np.pi, 2.0 * np.pi) - total


def _laplacian_of_positions(v: np.ndarray, g: dict[str, np.ndarray], t: np.ndarray
                            ) -> np.ndarray:
    """``cotangent_laplacian(v, t) @ v`` without assembling the matrix, (n, 3).

    Row i is ``½ Σ_j (cot α_ij + cot β_ij)(x_i − x_j)``, i.e. the integral of −Δx = 2Hn over
    the vertex's area (Meyer et al. 2003, eq. 8).
    """
    e, cot = g["edges"], g["cot"]
    # corner c's cotangent weights the opposite edge (c+1 -> c+2): e = x_{c+2} - x_{c+1}
    contrib = 0.5 * cot[:, :, None] * e                        # (t, 3, 3)
    j = np.roll(t, -1, axis=1).ravel()                         # vertex c+1 gets -contrib
    k = np.roll(t, -2, axis=1).ravel()                         # vertex c+2 gets +contrib
    flat = contrib.reshape(-1, 3)
    n = len(v)
    return _scatter(k, flat, n) - _scatter(j, flat, n)


def _integrated(vertices: np.ndarray, triangles: np.ndarray) -> dict[str, np.ndarray]:
    """Integrated curvatures per vertex: mixed area, angle defect, mean curvature × area."""
    v, t = _check_mesh(vertices, triangles)
    n = len(v)
    g = _corner_geometry(v, t)
    used = np.bincount(t.ravel(), minlength=n) > 0
    boundary = boundary_vertex_mask(n, t)
    area = _mixed_areas(g, t, n)
    defect = np.where(used, _angle_defect(g, t, n, boundary), 0.0)
    normals = vertex_normals(v, t)
    # ∫ H dA = ½ (L x)·n  (mean-curvature normal K(x) = 2 H n, Meyer et al. 2003, eq. 9)
    mean_area = 0.5 * (_laplacian_of_positions(v, g, t) * normals).sum(1)
    valid = used & (area > 0)
    return {"area": area, "defect": defect, "mean_area": mean_area, "valid": valid,
            "boundary": boundary}


def _per_area(integral: np.ndarray, area: np.ndarray, valid: np.ndarray) -> np.ndarray:
    out = np.full(len(area), np.nan)
    np.divide(integral, area, out=out, where=valid)
    return out


# -- public functions ----------------------------------------------------------------------------
def mixed_voronoi_areas(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Mixed Voronoi area of every vertex (Meyer et al. 2003, section 3.3, Fig. 4), mm².

    For a non-obtuse triangle each corner gets its Voronoi region,
    ``(|PR|² cot Q + |PQ|² cot R) / 8``; for an obtuse triangle the obtuse corner gets half the
    triangle's area and the two others a quarter each. The areas tile the mesh: they sum to the
    total surface area.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)

    Returns
    -------
    ndarray, shape (n,)
        Areas in mm² (0 for isolated vertices).
    """
    v, t = _check_mesh(vertices, triangles)
    return _mixed_areas(_corner_geometry(v, t), t, len(v))


def gaussian_curvature(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Gaussian curvature as angle defect over mixed area (Meyer et al. 2003, eq. 11), 1/mm².

    ``K_i = (2π − Σ_f θ_f,i) / A_mixed,i`` with ``π`` instead of ``2π`` on the boundary (a flat
    straight boundary then has ``K = 0``; elsewhere on the boundary the value measures the
    turning of the boundary curve and should not be trusted).

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)

    Returns
    -------
    ndarray, shape (n,)
        1/mm²; NaN for isolated vertices.
    """
    q = _integrated(vertices, triangles)
    return _per_area(q["defect"], q["area"], q["valid"])


def mean_curvature(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Signed mean curvature from the cotangent Laplacian (Meyer et al. 2003, eqs. 8-9), 1/mm.

    The mean-curvature normal ``2 H n = (L x)_i / A_mixed,i`` (``L`` the positive semi-definite
    cotangent Laplacian of :func:`facespace.geometry.mesh.cotangent_laplacian`) is projected on
    the vertex normal of :func:`facespace.geometry.mesh.vertex_normals`. ``H = (k1 + k2) / 2``
    is **positive** for a sphere whose normals point outward (convex, like a nose tip) and
    changes sign when the triangle orientation is reversed.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)
        Consistently oriented triangles.

    Returns
    -------
    ndarray, shape (n,)
        1/mm; NaN for isolated vertices.

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    >>> h = mean_curvature(s.vertices, s.faces)
    >>> bool(abs(h.mean() - 1 / 20.0) < 1e-3)
    True
    """
    q = _integrated(vertices, triangles)
    return _per_area(q["mean_area"], q["area"], q["valid"])


def _principal_from(h: np.ndarray, k: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    d = np.sqrt(np.maximum(h * h - k, 0.0))
    return h + d, h - d


def principal_curvatures(vertices: np.ndarray, triangles: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """Principal curvatures ``k1 ≥ k2`` from ``H ± sqrt(max(H² − K, 0))`` (Meyer et al. 2003).

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)

    Returns
    -------
    k1, k2 : ndarray, shape (n,)
        1/mm, with the sign convention of :func:`mean_curvature`; NaN for isolated vertices.
    """
    q = _integrated(vertices, triangles)
    h = _per_area(q["mean_area"], q["area"], q["valid"])
    k = _per_area(q["defect"], q["area"], q["valid"])
    return _principal_from(h, k)


def shape_index_from_curvatures(mean: np.ndarray, gaussian: np.ndarray,
                                flat_tolerance: float = 1e-9) -> np.ndarray:
    """Shape index of Koenderink & van Doorn (1992) from mean and Gaussian curvature.

    ``SI = (2/π) arctan((k1 + k2) / (k1 − k2))`` with ``k1 ≥ k2``, computed as
    ``(2/π) arctan2(H, sqrt(max(H² − K, 0)))`` so that umbilics (``k1 == k2``) get ±1 by the sign
    of ``H``. +1: cap (dome), 0.5: ridge (cylinder), 0: saddle, −0.5: rut, −1: cup.

    Parameters
    ----------
    mean : ndarray, shape (n,)
        Mean curvature H, 1/mm.
    gaussian : ndarray, shape (n,)
        Gaussian curvature K, 1/mm².
    flat_tolerance : float
        Points whose curvedness ``sqrt((k1² + k2²)/2)`` is below this (1/mm) are flat: SI = 0.

    Returns
    -------
    ndarray, shape (n,)
        In [−1, 1]; NaN where ``mean`` or ``gaussian`` is NaN.
    """
    h = np.asarray(mean, float)
    k = np.asarray(gaussian, float)
    d = np.sqrt(np.maximum(h * h - k, 0.0))
    si = (2.0 / np.pi) * np.arctan2(h, d)
    curvedness = np.sqrt(h * h + d * d)          # = sqrt((k1² + k2²) / 2)
    si = np.where(curvedness < flat_tolerance, 0.0, si)
    return np.where(np.isnan(h) | np.isnan(k), np.nan, si)


def shape_index(vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Shape index (Koenderink & van Doorn 1992) of every vertex, in [−1, 1].

    +1 cap / dome (e.g. an outward-oriented sphere, a nose tip), 0.5 ridge, 0 saddle, −0.5 rut,
    −1 cup; umbilics get ±1 by the sign of ``H``, flat points 0. See
    :func:`shape_index_from_curvatures`.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)

    Returns
    -------
    ndarray, shape (n,)
        Dimensionless; NaN for isolated vertices.
    """
    q = _integrated(vertices, triangles)
    h = _per_area(q["mean_area"], q["area"], q["valid"])
    k = _per_area(q["defect"], q["area"], q["valid"])
    return shape_index_from_curvatures(h, k)


def _ball_matrix(points: np.ndarray, radius: float) -> sp.csr_matrix:
    """Sparse 0/1 matrix (n, n), ``W_ij = 1`` where ``|x_i − x_j| ≤ radius`` (diagonal included).

    ``W @ values`` sums per-vertex values over each vertex's Euclidean ball (kd-tree pairs).
    """
    n = len(points)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    diag = np.arange(n)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], diag])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], diag])
    return sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(n, n))


def _denoise_along_normals(v: np.ndarray, t: np.ndarray, ball: sp.csr_matrix) -> np.ndarray:
    """Move every vertex along the local normal onto the plane fitted to its ball, (n, 3).

    The plane passes through the area-weighted centroid of the ball with the area-weighted mean
    normal (the first step of a moving-least-squares projection). It removes depth noise; on a
    surface of mean curvature H the points sink by about ``H r² / 4`` (r the ball radius),
    which raises |H| by about ``H² r² / 4`` relative (2 % for r = 3 mm, H = 0.1 /mm).
    """
    n = len(v)
    cross = np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]])   # 2 × area × normal
    area = np.linalg.norm(cross, axis=1) / 6.0                           # barycentric share
    corners = t.ravel()
    per_vertex = np.concatenate([
        _scatter(corners, np.repeat(area, 3), n)[:, None],
        _scatter(corners, np.repeat(cross, 3, axis=0), n)], axis=1)
    weighted = np.concatenate([per_vertex[:, :1] * v, per_vertex], axis=1)  # (n, 7)
    sums = ball @ weighted
    a_sum = sums[:, 3]
    normal_len = np.linalg.norm(sums[:, 4:], axis=1)
    ok = (a_sum > 0) & (normal_len > 0)
    safe_a = np.where(ok, a_sum, 1.0)
    centroid = sums[:, :3] / safe_a[:, None]
    normal = sums[:, 4:] / np.where(ok, normal_len, 1.0)[:, None]
    offset = np.where(ok, ((centroid - v) * normal).sum(1), 0.0)
    return v + offset[:, None] * normal


def curvature_descriptors(vertices: np.ndarray, triangles: np.ndarray,
                          smoothing_mm: float | None = 3.0) -> np.ndarray:
    """Per-vertex curvature descriptors (H, K, SI), optionally smoothed for noisy scans.

    Without smoothing, H and K are those of :func:`mean_curvature` and
    :func:`gaussian_curvature` (Meyer et al. 2003). With ``smoothing_mm`` = r, for scans with
    depth noise:

    1. every vertex is moved along the normal onto the plane through the area-weighted centroid
       of the vertices within r, with their area-weighted mean normal (this removes most of
       the depth noise, to which discrete curvatures are very sensitive);
    2. H and K of the denoised mesh are averaged, area-weighted, over all vertices within r
       (Euclidean ball, kd-tree): ``H̄_i = Σ_j ∫H dA_j / Σ_j A_j``, the integrated curvature of
       the ball over its area (angle defects telescope, Gauss-Bonnet);
    3. the shape index (Koenderink & van Doorn 1992) is derived from the smoothed H and K.

    Boundary and isolated vertices carry no weight in step 2 (boundary values come from
    interior neighbours; only where no interior vertex is within reach are boundary vertices
    used). Step 1 sinks strongly curved parts by about ``H r² / 4``, which raises |H| by
    about ``H² r² / 4`` relative (≈ 2 % for r = 3 mm on a nose tip, H ≈ 0.1 /mm); step 2
    blurs details smaller than r.

    Parameters
    ----------
    vertices : ndarray, shape (n, 3)
        Vertex positions, mm.
    triangles : ndarray of int, shape (t, 3)
        Consistently oriented triangles (see the sign convention of :func:`mean_curvature`).
    smoothing_mm : float or None
        Radius r of the smoothing ball in mm; ``None`` (or 0) gives the raw per-vertex values.
        2-3 times the mesh spacing suits scans with depth noise of 0.1-0.3 mm; noisier scans
        (Kinect-like, 1-1.5 mm) need 6-10 mm.

    Returns
    -------
    ndarray, shape (n, 3)
        Columns H (1/mm), K (1/mm²), SI (dimensionless, [−1, 1]). Rows of isolated vertices
        are NaN (and do not affect their neighbours).

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(subdivisions=4, radius=20.0)
    >>> d = curvature_descriptors(s.vertices, s.faces, smoothing_mm=3.0)
    >>> d.shape
    (2562, 3)
    """
    if smoothing_mm is None or smoothing_mm == 0:
        q = _integrated(vertices, triangles)
        h = _per_area(q["mean_area"], q["area"], q["valid"])
        k = _per_area(q["defect"], q["area"], q["valid"])
        return np.stack([h, k, shape_index_from_curvatures(h, k)], axis=1)
    if not np.isfinite(smoothing_mm) or smoothing_mm < 0:
        raise FacespaceError(f"smoothing_mm must be a positive length in mm, got {smoothing_mm}")
    v, t = _check_mesh(vertices, triangles)
    ball = _ball_matrix(v, float(smoothing_mm))
    q = _integrated(_denoise_along_normals(v, t, ball), t)
    valid = q["valid"]
    interior = valid & ~q["boundary"]
    cols = [np.where(m, x, 0.0) for m in (interior, valid)
            for x in (q["area"], q["mean_area"], q["defect"])]
    sums = ball @ np.stack(cols, axis=1)
    sums = np.where(sums[:, :1] > 0, sums[:, :3], sums[:, 3:])
    h = _per_area(sums[:, 1], sums[:, 0], valid)
    k = _per_area(sums[:, 2], sums[:, 0], valid)
    return np.stack([h, k, shape_index_from_curvatures(h, k)], axis=1)
