"""Smooth random fields on the template surface: identity detail and registration drift.

Two effects of a real registered database that a model trained on others cannot represent:

* **identity detail** (:func:`identity_detail`): person-specific multi-scale displacement along
  the surface normal (the bumps of a nose, chin, cheek or brow that a 100-mode PCA of other
  people misses), emphasised on the regions where faces differ most (nose, chin, cheeks, brows)
  and faded to zero at the mesh boundaries (where the face is attached to the rest of the head);
* **registration drift** (:func:`drift_fields`, slid by :func:`facespace.geometry.sliding.slide`):
  template fitting leaves every registered shape with a smooth tangential slip of its vertices
  within the surface — small on well-constrained features, large near the outer boundary where
  nothing holds the template — and none on the mouth boundary, which registrations constrain (thesis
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
