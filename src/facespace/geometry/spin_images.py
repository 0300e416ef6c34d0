"""Spin images and rigid alignment of surfaces by spin-image correspondences.

Johnson & Hebert (1999), "Using spin images for efficient object recognition in cluttered 3D
scenes", IEEE PAMI 21(5) (and Johnson's 1997 CMU thesis, "Spin-images: a representation for
3-D surface matching"). A spin image is the 2-D histogram, around an oriented basis point
``(p, n)``, of the surface points ``x`` in cylindrical coordinates

* ``α = sqrt(|x − p|² − (n · (x − p))²)`` — distance from the normal line, mm;
* ``β = n · (x − p)`` — signed height along the normal, mm;

it does not change under rigid motions. Matching spin images of two surfaces gives candidate
point correspondences; RANSAC on minimal sets of four correspondences picks the geometrically
consistent ones, and point-to-plane ICP refines the alignment.

All lengths are in mm. Normals must be oriented consistently on both surfaces (e.g. both
outward, as :func:`facespace.geometry.mesh.vertex_normals` gives for counter-clockwise
triangles seen from outside).
"""
from __future__ import annotations

import warnings

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from ..errors import FacespaceError
from .mesh import triangle_normals, vertex_normals
from .rigid import RigidTransform, icp_point_to_plane, kabsch, similarity_from_points

__all__ = ["spin_image_shape", "spin_images", "match_spin_images", "ransac_rigid",
           "align_by_spin_images", "spin_image_alignments"]


# -- spin images ---------------------------------------------------------------------------------
def spin_image_shape(support_mm: float, bin_mm: float) -> tuple[int, int]:
    """Number of (α, β) bins of a spin image: ``(m + 1, 2 m + 1)`` with ``m = ⌊support/bin⌋``.

    Bin ``(i, j)`` is centred on ``α = i · bin_mm`` and ``β = (j − m) · bin_mm``.
    """
    if not (np.isfinite(support_mm) and np.isfinite(bin_mm)) or bin_mm <= 0 or support_mm < bin_mm:
        raise FacespaceError(f"spin images need 0 < bin_mm <= support_mm, got bin_mm={bin_mm}, "
                             f"support_mm={support_mm}")
    m = int(np.floor(support_mm / bin_mm + 1e-9))
    return m + 1, 2 * m + 1


def _ball_members(tree: cKDTree, centres: np.ndarray, radius: float
                  ) -> tuple[np.ndarray, np.ndarray]:
    """All (centre index, point index) pairs within ``radius``, both (p,), via a kd-tree join."""
    pairs = cKDTree(centres).sparse_distance_matrix(tree, radius, output_type="ndarray")
    return pairs["i"].astype(np.int64), pairs["j"].astype(np.int64)


def _accumulate(pts: np.ndarray, nrm: np.ndarray, w_all: np.ndarray, centres: np.ndarray,
                centre_normals: np.ndarray, tree: cKDTree, bin_mm: float, m: int,
                cos_support: float) -> np.ndarray:
    """Spin images of a few basis points, flattened (k, (m + 1)(2m + 1))."""
    n_alpha, n_beta = m + 1, 2 * m + 1
    owner, member = _ball_members(tree, centres, m * bin_mm)
    n_own = centre_normals[owner]
    keep = np.einsum("ij,ij->i", nrm[member], n_own) >= cos_support
    owner, member, n_own = owner[keep], member[keep], n_own[keep]
    d = pts[member] - centres[owner]
    beta = np.einsum("ij,ij->i", d, n_own)
    alpha = np.sqrt(np.maximum(np.einsum("ij,ij->i", d, d) - beta * beta, 0.0))
    a = alpha / bin_mm
    b = beta / bin_mm + m
    i0 = np.minimum(a.astype(np.int64), m - 1)
    j0 = np.clip(np.floor(b).astype(np.int64), 0, 2 * m - 1)
    fa, fb = np.clip(a - i0, 0, 1), np.clip(b - j0, 0, 1)
    w = w_all[member]
    base = owner * (n_alpha * n_beta) + i0 * n_beta + j0
    wa0, wa1 = w * (1 - fa), w * fa
    size = len(centres) * n_alpha * n_beta
    images = (np.bincount(base, weights=wa0 * (1 - fb), minlength=size)
              + np.bincount(base + 1, weights=wa0 * fb, minlength=size)
              + np.bincount(base + n_beta, weights=wa1 * (1 - fb), minlength=size)
              + np.bincount(base + n_beta + 1, weights=wa1 * fb, minlength=size))
    return images.reshape(len(centres), n_alpha * n_beta)


def spin_images(points: np.ndarray, normals: np.ndarray, basis: np.ndarray,
                support_mm: float = 36.0, bin_mm: float = 3.0, support_angle_deg: float = 60.0,
                weights: np.ndarray | None = None, basis_normals: np.ndarray | None = None,
                tree: cKDTree | None = None, chunk: int = 256) -> np.ndarray:
    """Spin images of oriented basis points (Johnson & Hebert 1999, section 2).

    Every surface point ``x`` within ``support_mm`` of a basis point ``p`` (a ball, the
    inscribed part of Johnson's square (α, β) support) whose normal is within
    ``support_angle_deg`` of ``n`` adds its weight to the four bins around ``(α, β)`` by bilinear
    interpolation. Neighbours come from kd-tree joins (chunks of basis points) and the images
    are accumulated with ``np.bincount``.

    Parameters
    ----------
    points : ndarray, shape (m, 3)
        Surface points, mm.
    normals : ndarray, shape (m, 3)
        Their unit normals (consistently oriented).
    basis : ndarray of int, shape (k,)
        Indices of the basis points into ``points``.
    support_mm : float
        Support radius (image width), mm.
    bin_mm : float
        Bin size, mm (Johnson suggests about the mesh resolution).
    support_angle_deg : float
        Points whose normal makes a larger angle with the basis normal are ignored (limits the
        effect of self-occlusion and clutter); 180 keeps all.
    weights : ndarray, shape (m,), optional
        Per-point weights; the surface area each point stands for (mm²) makes the images
        independent of the sampling density. Default 1.
    basis_normals : ndarray, shape (k, 3), optional
        Normals of the basis points, if they should differ from ``normals[basis]`` (e.g.
        smoothed ones).
    tree : cKDTree, optional
        A kd-tree over ``points``, to reuse.
    chunk : int
        Basis points processed together (bounds the memory).

    Returns
    -------
    ndarray, shape (k, A, B)
        ``A = ⌊support/bin⌋ + 1`` α bins (α = 0 first) by ``B = 2⌊support/bin⌋ + 1`` β bins
        (β = −support first); see :func:`spin_image_shape`.

    Examples
    --------
    >>> import trimesh
    >>> s = trimesh.creation.icosphere(subdivisions=3, radius=30.0)
    >>> spin_images(s.vertices, s.vertex_normals, [0, 1]).shape
    (2, 13, 25)
    """
    pts = np.asarray(points, float)
    nrm = np.asarray(normals, float)
    idx = np.asarray(basis, dtype=np.int64).ravel()
    if pts.ndim != 2 or pts.shape[1] != 3 or nrm.shape != pts.shape:
        raise FacespaceError("spin images need points and normals of the same shape (m, 3)")
    if idx.size and (idx.min() < 0 or idx.max() >= len(pts)):
        raise FacespaceError("spin-image basis indices out of range")
    n_alpha, n_beta = spin_image_shape(support_mm, bin_mm)
    m = n_alpha - 1
    w_all = np.ones(len(pts)) if weights is None else np.asarray(weights, float)
    bn = nrm[idx] if basis_normals is None else np.asarray(basis_normals, float)
    tree = tree if tree is not None else cKDTree(pts)
    cos_support = np.cos(np.radians(support_angle_deg)) - 1e-12
    out = np.zeros((len(idx), n_alpha * n_beta))
    for start in range(0, len(idx), chunk):                   # bounded memory
        sl = slice(start, start + chunk)
        out[sl] = _accumulate(pts, nrm, w_all, pts[idx[sl]], bn[sl], tree, bin_mm, m,
                              cos_support)
    return out.reshape(len(idx), n_alpha, n_beta)


# -- matching ------------------------------------------------------------------------------------
def _similarity_matrix(p: np.ndarray, q: np.ndarray, measure: str, overlap_weight: float,
                       min_overlap: int) -> np.ndarray:
    """Similarities of every pair of flattened images, (k, l)."""
    if measure == "correlation":
        pc = p - p.mean(1, keepdims=True)
        qc = q - q.mean(1, keepdims=True)
        pn = np.linalg.norm(pc, axis=1, keepdims=True)
        qn = np.linalg.norm(qc, axis=1, keepdims=True)
        return (pc / np.maximum(pn, 1e-300)) @ (qc / np.maximum(qn, 1e-300)).T
    # Johnson & Hebert 1999, eqs. 3-4: correlation over the bins occupied in both images
    mp, mq = (p > 0).astype(float), (q > 0).astype(float)
    n = mp @ mq.T
    sp_, sq_ = p @ mq.T, mp @ q.T
    spp, sqq, spq = (p * p) @ mq.T, mp @ (q * q).T, p @ q.T
    with np.errstate(divide="ignore", invalid="ignore"):
        r = (n * spq - sp_ * sq_) / np.sqrt(np.maximum(n * spp - sp_ ** 2, 0.0)
                                            * np.maximum(n * sqq - sq_ ** 2, 0.0))
        r = np.clip(np.nan_to_num(r, nan=0.0), 0.0, 1.0 - 1e-7)
        c = np.arctanh(r) ** 2 - overlap_weight / np.maximum(n - 3, 1.0)
    return np.where(n >= max(min_overlap, 4), c, -np.inf)


def _extreme_outlier_threshold(scores: np.ndarray) -> np.ndarray:
    """Per row: upper fourth + 3 × fourth spread of the finite scores, (k,)."""
    finite = np.where(np.isfinite(scores), scores, np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)          # rows without finite scores
        q1, q3 = np.nanquantile(finite, [0.25, 0.75], axis=1)
    return np.where(np.isnan(q3), np.inf, q3 + 3.0 * (q3 - q1))


def match_spin_images(source_images: np.ndarray, target_images: np.ndarray,
                      matches_per_point: int = 3, min_score: float | None = None,
                      measure: str = "similarity", overlap_weight: float = 3.0,
                      min_overlap: int = 10) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Candidate correspondences between two sets of spin images.

    Parameters
    ----------
    source_images : ndarray, shape (k, A, B)
    target_images : ndarray, shape (l, A, B)
        Spin images of the same shape (same support and bin size).
    matches_per_point : int
        The best target images kept for every source image.
    min_score : float, optional
        Matches scoring below are rejected. Default for ``"similarity"``: Johnson & Hebert's
        rule, per source image, keep only extreme upper outliers of its similarity histogram
        (above the upper fourth plus three fourth spreads); for ``"correlation"``: 0.5.
    measure : {"similarity", "correlation"}
        ``"similarity"``: Johnson & Hebert (1999, eq. 4), ``C = atanh(R)² − λ / (N − 3)`` with R
        the correlation over the N bins occupied in both images (robust to clutter and partial
        overlap). ``"correlation"``: plain normalised correlation over all bins.
    overlap_weight : float
        λ, the weight of the overlap term of ``"similarity"``.
    min_overlap : int
        Pairs with fewer bins occupied in both images are not matched.

    Returns
    -------
    source_index, target_index : ndarray of int, shape (c,)
    score : ndarray, shape (c,)
        Sorted by decreasing score.
    """
    p = np.asarray(source_images, float)
    q = np.asarray(target_images, float)
    if p.ndim != 3 or q.ndim != 3 or p.shape[1:] != q.shape[1:]:
        raise FacespaceError("spin images to match must be (k, A, B) arrays of the same shape")
    if measure not in ("similarity", "correlation"):
        raise FacespaceError(f"unknown spin-image measure {measure!r} "
                             "(known: similarity, correlation)")
    if len(p) == 0 or len(q) == 0:
        empty = np.zeros(0, np.int64)
        return empty, empty, np.zeros(0)
    s = _similarity_matrix(p.reshape(len(p), -1), q.reshape(len(q), -1), measure,
                           overlap_weight, min_overlap)
    top = min(int(matches_per_point), s.shape[1])
    cand = np.argpartition(-s, top - 1, axis=1)[:, :top]
    rows = np.repeat(np.arange(len(p)), top)
    cols = cand.ravel()
    score = s[rows, cols]
    if min_score is not None:
        threshold = np.full(len(p), float(min_score))
    elif measure == "correlation":
        threshold = np.full(len(p), 0.5)
    else:
        threshold = _extreme_outlier_threshold(s)
    keep = np.isfinite(score) & (score >= threshold[rows])
    order = np.argsort(-score[keep], kind="stable")
    return rows[keep][order], cols[keep][order], score[keep][order]


# -- RANSAC --------------------------------------------------------------------------------------
def _consistent_samples(src: np.ndarray, dst: np.ndarray, draws: np.ndarray,
                        tolerance_mm: float, min_spread_mm: float) -> np.ndarray:
    """Rows of ``draws`` (h, s) whose pairwise distances agree (rigid-motion invariant)."""
    a, b = np.triu_indices(draws.shape[1], 1)
    ds = np.linalg.norm(src[draws[:, a]] - src[draws[:, b]], axis=2)
    dd = np.linalg.norm(dst[draws[:, a]] - dst[draws[:, b]], axis=2)
    ok = (np.abs(ds - dd) <= tolerance_mm).all(1)
    ok &= (ds >= min_spread_mm).all(1) & (dd >= min_spread_mm).all(1)
    return draws[ok]


def _guided_samples(src: np.ndarray, dst: np.ndarray, count: int, size: int,
                    tolerance_mm: float, min_spread_mm: float, rng: np.random.Generator
                    ) -> np.ndarray:
    """Minimal samples grown inside the pairwise-consistency graph, (h, size).

    Correspondences i, j are compatible when ``| |s_i − s_j| − |d_i − d_j| | ≤ tolerance`` and
    both distances are at least ``min_spread_mm``. A sample starts at a random correspondence
    and adds, one at a time, a random correspondence compatible with all chosen so far, so
    every sample passes the distance test of :func:`_consistent_samples` by construction and
    far more samples are all-inlier than with uniform draws.
    """
    ds, dd = cdist(src, src), cdist(dst, dst)
    compatible = ((np.abs(ds - dd) <= tolerance_mm) & (ds >= min_spread_mm)
                  & (dd >= min_spread_mm))
    chosen = [rng.integers(0, len(src), size=count)]
    allowed = compatible[chosen[0]]
    for _ in range(size - 1):
        keys = np.where(allowed, rng.random(allowed.shape), -1.0)
        nxt = keys.argmax(1)
        alive = keys[np.arange(len(nxt)), nxt] >= 0
        chosen = [c[alive] for c in chosen] + [nxt[alive]]
        allowed = allowed[alive] & compatible[nxt[alive]]
    return np.stack(chosen, axis=1)


def _best_hypothesis(src: np.ndarray, dst: np.ndarray, samples: np.ndarray, inlier_mm: float,
                     chunk: int = 128) -> tuple[np.ndarray, np.ndarray, float]:
    """Fit every sample, score all correspondences (MSAC cost), return the best (R, t, cost)."""
    best = (np.eye(3), np.zeros(3), np.inf)
    tau2 = inlier_mm ** 2
    for start in range(0, len(samples), chunk):
        s = samples[start:start + chunk]
        r, t, _ = kabsch(src[s], dst[s])
        res = src[None] @ r.transpose(0, 2, 1) + (t[:, None, :] - dst[None])   # (h, c, 3)
        cost = np.minimum((res * res).sum(2), tau2).sum(1)
        k = int(np.argmin(cost))
        if cost[k] < best[2]:
            best = (r[k], t[k], float(cost[k]))
    return best


def ransac_rigid(src_points: np.ndarray, dst_points: np.ndarray, iterations: int = 1000,
                 inlier_mm: float = 4.0, samples: int = 4, seed: int | None = 0,
                 min_inliers: int = 8, min_spread_mm: float = 10.0,
                 consistency_mm: float | None = None, guided: bool | None = None,
                 refinements: int = 3) -> tuple[RigidTransform, np.ndarray]:
    """Robust rigid transform from putative correspondences ``src_points[i] ↔ dst_points[i]``.

    RANSAC (Fischler & Bolles 1981) on minimal sets of ``samples`` correspondences (four, as
    Johnson's thesis uses for spin-image correspondences). A sample is used only if its points
    are ``min_spread_mm`` apart and its pairwise distances agree in both sets within
    ``consistency_mm`` (a rigid motion preserves them), which rejects degenerate and most
    outlier samples without fitting. Samples are either drawn uniformly and filtered, or
    (``guided``) grown inside the graph of pairwise-consistent correspondences, which keeps
    RANSAC reliable when most candidates are wrong (spin-image matches on faces: 80-95 %).
    All samples are fitted at once (batched Kabsch) and scored with the truncated squared
    residual (MSAC, Torr & Zisserman 2000); the best is refitted on its inliers with
    :func:`facespace.geometry.rigid.similarity_from_points` (``scale=False``), ``refinements``
    times.

    Parameters
    ----------
    src_points, dst_points : ndarray, shape (c, 3)
        Corresponding points, mm.
    iterations : int
        Number of random minimal samples drawn (and, at most, fitted).
    inlier_mm : float
        A correspondence is an inlier if the transform moves its source within this distance
        of its target, mm.
    samples : int
        Size of a minimal sample (>= 3).
    seed : int or None
        Random seed.
    min_inliers : int
        Fewer inliers than this is a failure.
    min_spread_mm : float
        Smallest allowed distance between points of one sample (rejects degenerate samples).
    consistency_mm : float, optional
        Tolerance on pairwise distances; default ``2 · inlier_mm``.
    guided : bool, optional
        Grow samples in the consistency graph (needs a (c, c) matrix); default: when
        ``c <= 3000``.
    refinements : int
        Rounds of refitting on the inliers.

    Returns
    -------
    transform : RigidTransform
        Maps source points onto target points (scale 1).
    inliers : ndarray of bool, shape (c,)

    Raises
    ------
    FacespaceError
        If there are too few correspondences, no consistent sample, or too few inliers.
    """
    src = np.asarray(src_points, float)
    dst = np.asarray(dst_points, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise FacespaceError("RANSAC needs two (c, 3) arrays of corresponding points")
    if samples < 3:
        raise FacespaceError(f"RANSAC samples must be >= 3, got {samples}")
    need = max(samples, min_inliers)
    if len(src) < need:
        raise FacespaceError(f"RANSAC needs at least {need} correspondences, got {len(src)}")
    tol = 2.0 * inlier_mm if consistency_mm is None else consistency_mm
    rng = np.random.default_rng(seed)
    if guided is None:
        guided = len(src) <= 3000
    if guided:
        good = _guided_samples(src, dst, int(iterations), samples, tol, min_spread_mm, rng)
    else:
        draws = rng.integers(0, len(src), size=(int(iterations), samples))
        good = _consistent_samples(src, dst, draws, tol, min_spread_mm)
    if len(good) == 0:
        raise FacespaceError("RANSAC found no geometrically consistent set of correspondences")
    r, t, _ = _best_hypothesis(src, dst, good, inlier_mm)
    transform = RigidTransform(r, t)
    inliers = np.linalg.norm(transform.apply(src) - dst, axis=1) <= inlier_mm
    for _ in range(refinements):
        if inliers.sum() < max(3, samples):
            break
        transform = similarity_from_points(src[inliers], dst[inliers], scale=False)
        new = np.linalg.norm(transform.apply(src) - dst, axis=1) <= inlier_mm
        if np.array_equal(new, inliers):
            break
        inliers = new
    if inliers.sum() < min_inliers:
        raise FacespaceError(f"RANSAC: only {int(inliers.sum())} of {len(src)} correspondences "
                             f"agree (need {min_inliers}); no consistent alignment")
    return transform, inliers


# -- alignment -----------------------------------------------------------------------------------
def _surface_samples(vertices: np.ndarray, triangles: np.ndarray, voxel_mm: float
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted voxel-grid resampling of a mesh: points, area vectors, areas (mm²).

    Each triangle's area and area-weighted normal go to its vertices in equal thirds; the
    vertices of each voxel are merged into their area-weighted centroid with the summed area
    and area vector (normal × area, not normalised). Unused vertices are dropped.
    """
    v = np.asarray(vertices, float)
    t = np.asarray(triangles, dtype=np.int64)
    if v.ndim != 2 or v.shape[1] != 3 or t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise FacespaceError("alignment needs a triangle mesh: vertices (n, 3), triangles (t, 3)")
    if t.min() < 0 or t.max() >= len(v):
        raise FacespaceError("triangle indices out of range of the vertices")
    if not np.isfinite(v).all():
        raise FacespaceError("mesh vertices must be finite")
    if not (np.isfinite(voxel_mm) and voxel_mm > 0):
        raise FacespaceError(f"voxel_mm must be a positive length, got {voxel_mm}")
    area_normal = triangle_normals(v, t, unit=False) / 6.0      # area/3 × unit normal
    corners = t.ravel()
    n = len(v)
    a = np.bincount(corners, weights=np.repeat(np.linalg.norm(area_normal, axis=1), 3),
                    minlength=n)
    an = np.stack([np.bincount(corners, weights=np.repeat(area_normal[:, d], 3), minlength=n)
                   for d in range(3)], 1)
    used = a > 0
    v, a, an = v[used], a[used], an[used]
    keys = np.floor((v - v.min(0)) / voxel_mm).astype(np.int64)
    _, cell = np.unique(keys, axis=0, return_inverse=True)
    cell = cell.ravel()
    k = cell.max() + 1
    area = np.bincount(cell, weights=a, minlength=k)
    centre = np.stack([np.bincount(cell, weights=a * v[:, d], minlength=k)
                       for d in range(3)], 1) / area[:, None]
    normal = np.stack([np.bincount(cell, weights=an[:, d], minlength=k) for d in range(3)], 1)
    return centre, normal, area


def _smoothed_normals(points: np.ndarray, area_normals: np.ndarray, radius_mm: float,
                      tree: cKDTree) -> np.ndarray:
    """Unit normals averaged (area-weighted) over balls of ``radius_mm``, (m, 3)."""
    pairs = tree.query_pairs(radius_mm, output_type="ndarray")
    m = len(points)
    rows = np.concatenate([pairs[:, 0], pairs[:, 1], np.arange(m)])
    cols = np.concatenate([pairs[:, 1], pairs[:, 0], np.arange(m)])
    ball = sp.csr_matrix((np.ones(len(rows)), (rows, cols)), shape=(m, m))
    s = ball @ area_normals
    norm = np.linalg.norm(s, axis=1, keepdims=True)
    return np.divide(s, norm, out=np.zeros_like(s), where=norm > 0)


def _spread_subset(points: np.ndarray, count: int, rng: np.random.Generator) -> np.ndarray:
    """About ``count`` well-spread indices: one random point per cell of a coarse voxel grid."""
    if count >= len(points):
        return np.arange(len(points))
    extent = np.ptp(points, axis=0)
    # grid cell size for ~count occupied cells on a surface (area ~ product of 2 largest extents)
    cell = np.sqrt(np.prod(np.sort(extent)[1:]) / count)
    for _ in range(8):
        keys = np.floor((points - points.min(0)) / cell).astype(np.int64)
        order = rng.permutation(len(points))
        _, first = np.unique(keys[order], axis=0, return_index=True)
        chosen = order[first]
        if len(chosen) >= 0.8 * count:
            break
        cell *= 0.8
    if len(chosen) > count:
        chosen = rng.choice(chosen, count, replace=False)
    return np.sort(chosen)


def align_by_spin_images(source_vertices: np.ndarray, source_triangles: np.ndarray,
                         target_vertices: np.ndarray, target_triangles: np.ndarray,
                         seed: int | None = 0, **options) -> RigidTransform:
    """Rigid transform mapping a source surface onto a target surface, without an initial guess:
    the best of :func:`spin_image_alignments` (same parameters; see there).

    Examples
    --------
    >>> from facespace.data import load_kit
    >>> from facespace.synth.scanner import simulate_scan
    >>> tpl = load_kit().template
    >>> scan = simulate_scan(tpl.vertices, preset="3dmd", seed=1)
    >>> t = align_by_spin_images(scan.vertices, scan.triangles, tpl.vertices, tpl.triangles)
    >>> bool(t.compose(scan.pose).angle_degrees() < 1.0)
    True
    """
    return spin_image_alignments(source_vertices, source_triangles, target_vertices,
                                 target_triangles, seed, **options)[0][0]


def spin_image_alignments(source_vertices: np.ndarray, source_triangles: np.ndarray,
                          target_vertices: np.ndarray, target_triangles: np.ndarray,
                          seed: int | None = 0, *, hypotheses: int = 1, voxel_mm: float = 3.0,
                         normal_radius_mm: float = 5.0, n_basis: int = 300,
                         n_target_basis: int | None = 1500,
                         support_mm: float = 36.0, bin_mm: float = 3.0,
                         support_angle_deg: float = 60.0, matches_per_point: int = 4,
                         measure: str = "correlation", ransac_iterations: int = 1000,
                         inlier_mm: float = 5.0, min_inliers: int = 10,
                         icp_iterations: int = 40, icp_trim: float = 0.7,
                         icp_max_distance_mm: float = 5.0,
                         min_overlap: float = 0.25) -> list[tuple[RigidTransform, float]]:
    """Rigid transforms mapping a source surface onto a target surface, without an initial guess.

    1. Both meshes are resampled on a ``voxel_mm`` grid (area-weighted points, normals averaged
       over ``normal_radius_mm``, areas as weights, so the two samplings need not match).
    2. Spin images (Johnson & Hebert 1999) of about ``n_basis`` well-spread source points
       (one per cell of a coarse grid) are compared with those of ``n_target_basis``
       well-spread target samples; each source point keeps its ``matches_per_point`` best
       matches (:func:`match_spin_images`).
    3. :func:`ransac_rigid` on four-point samples picks a consistent subset of the matches;
       with ``hypotheses`` > 1, RANSAC runs again on the matches that no earlier hypothesis
       explains (sequential RANSAC), so the alternatives differ (a face matched upside down
       and upright, say); one that ICP takes to a pose already found (within 1° and 1 mm) is
       dropped.
    4. Trimmed point-to-plane ICP (:func:`facespace.geometry.rigid.icp_point_to_plane`) refines
       the transform with all source samples against the target vertices, and the result is
       accepted if at least ``min_overlap`` of the source lies on the target. Each accepted
       hypothesis is scored by the mean distance of the ``icp_trim`` closest source samples to
       the target after ICP (mm).

    Parameters
    ----------
    source_vertices : ndarray, shape (n, 3)
    source_triangles : ndarray of int, shape (t, 3)
        The surface to move, e.g. a scan, mm.
    target_vertices : ndarray, shape (m, 3)
    target_triangles : ndarray of int, shape (u, 3)
        The fixed surface, e.g. a template, mm. Both meshes must be oriented alike (normals
        outward).
    seed : int or None
        Seed of the basis choice and of RANSAC.
    hypotheses : int
        Most RANSAC hypotheses tried (sequentially, each on the matches the earlier ones leave).
    voxel_mm : float
        Resampling grid, mm.
    normal_radius_mm : float
        Radius over which normals are averaged (depth noise), mm.
    n_basis : int
        Number of source basis points.
    n_target_basis : int or None
        Number of target basis points (well spread); None uses every target sample.
    support_mm, bin_mm, support_angle_deg : float
        Spin-image parameters (see :func:`spin_images`); about a quarter of a face's width.
    matches_per_point : int
        Candidate matches per source basis point (faces are nearly symmetric, so the right
        match is often the second).
    measure : {"similarity", "correlation"}
        Spin-image comparison (see :func:`match_spin_images`).
    ransac_iterations : int
        Random four-point samples drawn.
    inlier_mm : float
        RANSAC inlier distance, mm.
    min_inliers : int
        Fewer consistent correspondences than this raises.
    icp_iterations : int
        Maximum ICP iterations (0 skips ICP).
    icp_trim : float
        Fraction of the closest pairs ICP keeps (the part of the source that overlaps the
        target).
    icp_max_distance_mm : float
        ICP ignores pairs farther apart, mm.
    min_overlap : float
        Least fraction of the (resampled) source that must end within ``icp_max_distance_mm``
        of the target.

    Returns
    -------
    list of (RigidTransform, float)
        The accepted ``source → target`` transforms (scale 1) with their trimmed mean
        residual (mm), best first; at least one.

    Raises
    ------
    FacespaceError
        If no consistent alignment is found (too few spin-image matches agree, or too little
        of the source ends on the target, for every hypothesis).

    Notes
    -----
    Matching uses plain normalised correlation by default: on simulated face scans it gave
    more correct matches than Johnson's overlap similarity and is cheaper.
    Aligning faces of different people gives a plausible rigid fit, not a unique one; the
    alternatives (``hypotheses``) let a caller choose by a criterion of its own.
    """
    rng = np.random.default_rng(seed)
    src_p, src_an, src_a = _surface_samples(source_vertices, source_triangles, voxel_mm)
    dst_p, dst_an, dst_a = _surface_samples(target_vertices, target_triangles, voxel_mm)
    src_tree, dst_tree = cKDTree(src_p), cKDTree(dst_p)
    src_n = _smoothed_normals(src_p, src_an, normal_radius_mm, src_tree)
    dst_n = _smoothed_normals(dst_p, dst_an, normal_radius_mm, dst_tree)
    basis = _spread_subset(src_p, n_basis, rng)
    options = dict(support_mm=support_mm, bin_mm=bin_mm, support_angle_deg=support_angle_deg)
    src_img = spin_images(src_p, src_n, basis, weights=src_a, tree=src_tree, **options)
    dst_basis = (np.arange(len(dst_p)) if n_target_basis is None
                 else _spread_subset(dst_p, n_target_basis, rng))
    dst_img = spin_images(dst_p, dst_n, dst_basis, weights=dst_a, tree=dst_tree, **options)
    si, di, _ = match_spin_images(src_img, dst_img, matches_per_point=matches_per_point,
                                  measure=measure)
    di = dst_basis[di]
    if len(si) < max(4, min_inliers):
        raise FacespaceError(f"spin images gave only {len(si)} candidate correspondences; "
                             "no consistent alignment (do the surfaces overlap?)")
    tv = np.asarray(target_vertices, float)
    tn = vertex_normals(tv, np.asarray(target_triangles))
    on_surface = np.linalg.norm(tn, axis=1) > 0                 # drop unused vertices
    tv, tn = tv[on_surface], tn[on_surface]
    tree = cKDTree(tv)
    src_m, dst_m = src_p[basis[si]], dst_p[di]
    left = np.ones(len(si), bool)                               # matches not yet explained
    out: list[tuple[RigidTransform, float]] = []
    problem = ""
    for _ in range(max(1, int(hypotheses))):
        if left.sum() < max(4, min_inliers):
            break
        try:
            transform, inl = ransac_rigid(src_m[left], dst_m[left], iterations=ransac_iterations,
                                          inlier_mm=inlier_mm, seed=rng.integers(2 ** 31),
                                          min_inliers=min_inliers)
        except FacespaceError as e:
            problem = problem or e.problem
            break
        left[np.flatnonzero(left)[inl]] = False
        if icp_iterations > 0:
            try:
                transform = icp_point_to_plane(
                    src_p, tv, tn, init=transform, max_iterations=icp_iterations,
                    trim=icp_trim, max_distance=icp_max_distance_mm, tree=tree).transform
            except FacespaceError as e:
                problem = problem or e.problem
                continue
        dist, _ = tree.query(transform.apply(src_p))
        overlap = float(np.mean(dist <= icp_max_distance_mm))
        if overlap < min_overlap:
            problem = problem or (
                f"spin-image alignment: only {overlap:.0%} of the source lies within "
                f"{icp_max_distance_mm:g} mm of the target (need {min_overlap:.0%}); no "
                "consistent alignment")
            continue
        if any(transform.compose(h.inverse()).angle_degrees() < 1.0 and np.linalg.norm(
                transform.apply(src_p[basis]) - h.apply(src_p[basis]), axis=1).max() < 1.0
               for h, _ in out):
            continue                                            # the same pose again
        near = np.sort(dist)[:max(1, int(icp_trim * len(dist)))]
        out.append((transform, float(near.mean())))
    if not out:
        raise FacespaceError(problem or "spin images: no consistent alignment")
    return sorted(out, key=lambda h: h[1])
