"""Smooth random fields on the template surface: identity detail and registration drift.

Two effects of a real registered database that a model trained on others cannot represent:

* **identity detail** (:func:`identity_detail`): person-specific multi-scale displacement along
  the surface normal (the bumps of a nose, chin, cheek or brow that a 100-mode PCA of other
  people misses), emphasised on the regions where faces differ most (nose, chin, cheeks, brows)
  and faded to zero at the mesh boundaries (where the face is attached to the rest of the head);
* **registration drift** (:func:`drift_field`, :func:`slide_on_surface`): template fitting
  leaves every registered shape with a smooth tangential slip of its vertices within the
  surface — small on well-constrained features, large near the outer boundary where nothing
  holds the template — and none on the mouth boundary, which registrations constrain (thesis
  §6.1: the template-fitting correspondence "drifts" and groupwise optimisation removes it).
  The slid vertices lie exactly on the true (piecewise-linear) surface.

Fields are band-limited white noise: ``N(0, 1)`` per vertex smoothed by repeated umbrella
averaging (:func:`~facespace.synth.scanner.umbrella_smooth`); on the template (edges about
2.7 mm) ``s`` iterations give a correlation length of roughly ``2.7·sqrt(s)`` mm.
"""
from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.csgraph import dijkstra

from ..geometry.mesh import edges, vertex_normals

#: Relative amplitude of the identity detail per template region (nose, chin, cheeks and brows
#: vary most between people; around the eyes and on the mouth the kit's modes already do).
DETAIL_REGION_GAIN: dict[str, float] = {
    "forehead": 0.8, "right_eye": 0.5, "left_eye": 0.5, "nose": 1.5, "mouth": 0.7,
    "chin": 1.3, "right_cheek": 1.0, "left_cheek": 1.0,
}


def _adjacency(triangles: np.ndarray, n: int) -> sp.csr_matrix:
    e = edges(triangles)
    i, j = np.concatenate([e[:, 0], e[:, 1]]), np.concatenate([e[:, 1], e[:, 0]])
    return sp.csr_matrix((np.ones(len(i)), (i, j)), shape=(n, n))


def ring_distance(triangles: np.ndarray, n_vertices: int, sources: np.ndarray) -> np.ndarray:
    """Edge-count (ring) distance of every vertex to the nearest of ``sources``, (n,) int;
    unreachable vertices get a large number."""
    adj = _adjacency(triangles, n_vertices)
    d = dijkstra(adj, unweighted=True, indices=np.asarray(sources), min_only=True)
    return np.where(np.isfinite(d), d, 10 ** 6).astype(np.int64)


def smoothstep(x: np.ndarray) -> np.ndarray:
    """``3x² − 2x³`` on [0, 1] (clipped): a C¹ ramp from 0 to 1."""
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


class Smoother:
    """Uniform umbrella smoothing on one mesh, the averaging operator built once.

    ``smooth(x, s)`` is :func:`~facespace.synth.scanner.umbrella_smooth` of ``x`` (n, d) with
    ``s`` iterations; many fields are smoothed at once as columns.
    """

    def __init__(self, triangles: np.ndarray, n_vertices: int):
        adj = _adjacency(triangles, n_vertices)
        deg = np.asarray(adj.sum(1)).ravel()
        self._avg = (sp.diags(np.divide(1.0, deg, out=np.zeros(n_vertices), where=deg > 0))
                     @ adj).tocsr()
        self._isolated = deg == 0
        self.n_vertices = n_vertices

    def smooth(self, x: np.ndarray, iterations: int) -> np.ndarray:
        x = np.array(x, float)
        for _ in range(int(iterations)):
            y = self._avg @ x
            y[self._isolated] = x[self._isolated]
            x = y
        return x

    def noise(self, iterations: int, rng: np.random.Generator, columns: int = 1) -> np.ndarray:
        """``columns`` independent zero-mean fields, each of unit RMS over the vertices,
        (n, columns)."""
        x = self.smooth(rng.standard_normal((self.n_vertices, columns)), iterations)
        x -= x.mean(0)
        return x / np.maximum(np.sqrt(np.mean(x * x, axis=0)), 1e-300)


def identity_detail(neutral: np.ndarray, triangles: np.ndarray, vertex_region: np.ndarray,
                    region_names: tuple[str, ...], fade: np.ndarray,
                    scales: tuple[tuple[int, float], ...], smoother: Smoother,
                    rng: np.random.Generator) -> np.ndarray:
    """A person's detail beyond the kit's span: displacements (n, 3) mm along the normals.

    Parameters
    ----------
    neutral : ndarray, shape (n, 3)
        The person's neutral face (mm), template topology.
    triangles : ndarray, shape (t, 3)
    vertex_region : ndarray, shape (n,)
        Template region index per vertex (``Template.vertex_region``).
    region_names : tuple of str
        Names of the regions; gains from :data:`DETAIL_REGION_GAIN` (1 for others).
    fade : ndarray, shape (n,)
        Factor in [0, 1] per vertex, 0 on the mesh boundaries (where the face joins the head).
    scales : tuple of (iterations, rms_mm)
        One band-limited field per scale: smoothing iterations and its RMS height in mm (before
        region gains, which average about 1, and the fade).
    smoother : Smoother
        Of the template mesh.
    rng : numpy.random.Generator

    Returns
    -------
    ndarray, shape (n, 3)
        Normal displacement field, mm.
    """
    n = len(neutral)
    h = np.zeros(n)
    for iterations, rms in scales:
        if rms > 0:
            h += rms * smoother.noise(int(iterations), rng)[:, 0]
    gains = np.array([DETAIL_REGION_GAIN.get(name, 1.0) for name in region_names] + [1.0])
    region = np.where(np.asarray(vertex_region) >= 0, vertex_region, len(region_names))
    h *= gains[region] * fade
    return h[:, None] * vertex_normals(neutral, triangles)


def drift_profile(triangles: np.ndarray, n_vertices: int, outer: np.ndarray,
                  fixed: np.ndarray, outer_gain: float = 3.0, falloff_rings: int = 12,
                  fixed_rings: int = 3) -> np.ndarray:
    """Relative drift amplitude per vertex, (n,), mean 1 over the vertices.

    ``1 + (outer_gain − 1)·exp(−r/falloff)`` with ``r`` the ring distance to the outer
    boundary (drift is largest where nothing constrains the template), times a ramp that is 0
    on ``fixed`` and their 1-ring and reaches 1 at ``fixed_rings`` rings (the mouth boundary).
    """
    r = ring_distance(triangles, n_vertices, outer) if len(outer) else np.full(n_vertices, 10 ** 6)
    w = 1.0 + (outer_gain - 1.0) * np.exp(-r / max(falloff_rings, 1))
    if len(fixed):
        rf = ring_distance(triangles, n_vertices, fixed)
        w *= smoothstep((rf - 1) / max(fixed_rings - 1, 1))
    return w / max(w.mean(), 1e-300)


def drift_fields(surface: np.ndarray, triangles: np.ndarray, profile: np.ndarray,
                 smoother: Smoother, iterations: int, count: int, rng: np.random.Generator
                 ) -> np.ndarray:
    """``count`` smooth tangential fields (count, n, 3) on ``surface``, each of mean length 1 mm
    after weighting by ``profile`` (n,).

    Band-limited 3-vector noise is projected onto the tangent planes (vertex normals of
    ``surface``) and multiplied by ``profile``.
    """
    n = len(surface)
    v = smoother.noise(iterations, rng, 3 * count).reshape(n, count, 3).transpose(1, 0, 2)
    nrm = vertex_normals(surface, triangles)
    v -= (v * nrm).sum(2, keepdims=True) * nrm
    v *= profile[None, :, None]
    return v / np.maximum(np.linalg.norm(v, axis=2).mean(1), 1e-300)[:, None, None]


def uv_jacobians(vertices: np.ndarray, uv: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Per-vertex pseudo-inverse Jacobians (n, 2, 3) of the texture map: ``δu ≈ P_i δx`` for a
    small tangential displacement ``δx`` (mm) at vertex ``i``.

    Fitted by least squares to the vertex's 1-ring edges: ``dx ≈ J du`` with ``J`` (3, 2).
    """
    e = edges(triangles)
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
