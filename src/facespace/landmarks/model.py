"""The learned landmark MRF of thesis §4.1.1: node, edge and temporal Gaussians and a mean face.

Training (:meth:`LandmarkModel.train`) uses registered faces in template topology, with the
landmarks where they were annotated (``annotations``: the registered landmark vertices, or the
database's true correspondence, as manual landmarks on real scans are):

1. all present shapes are rigidly aligned by generalised Procrustes on the rigid part of the
   face (forehead, eyes, nose), which defines the model's canonical frame; the **mean face** is
   their average (used for the initial alignment of a sequence, thesis Fig. 4.3);
2. **node potentials** ``φ_j = N(μ_j, Σ_j)`` over the curvature descriptor
   ``(H, K, SI)`` (mean curvature 1/mm, Gaussian curvature 1/mm², shape index;
   :func:`facespace.geometry.curvature.curvature_descriptors`) at each landmark's vertex over all
   training faces;
3. **edge potentials** ``ψ_jk = N(μ_jk, Σ_jk)`` over the edge vector ``x_k − x_j`` (mm) in the
   canonical frame, which encodes the edge's length and orientation together;
4. **temporal potentials** ``ψ_jj = N(0, σ_j² I)`` over the displacement of landmark ``j``
   between consecutive frames, with ``σ_j`` from the landmark's expression variation (a
   fraction of its RMS displacement from the neutral face, with a floor);
5. a **point-distribution model** (PDM; a facespace improvement, not in the thesis): the
   principal components of the aligned training shapes, on an even subsample of the template
   vertices whose first ``L`` rows are the landmarks. The tracker fits it to every frame
   (regularised, trimmed point-to-plane ICP over the coefficients) and uses the fitted
   landmarks as a Gaussian *shape prior* in the node potentials and as extra label-set centres
   (:mod:`facespace.landmarks.tracking`). It is what locates the landmarks whose curvature is
   weak (chin, mouth corners, outer brows) and follows fast expression changes: on 24
   validation sequences of the calibrated world (issue #11) the thesis method alone puts all
   18 landmarks within 5 mm in 1 % of the frames, with the PDM prior 88 % (BENCHMARKS.md).

Covariances get a diagonal floor (``descriptor_floor``, ``edge_floor_mm``): the training faces
are clean registrations at the template's resolution, while scans carry noise, holes and another
sampling, so descriptors and edges measured on scans vary more than on the training set.

File format (``.npz`` of plain arrays, no pickle; ``format = "facespace-landmark-model"``,
``version = 1``): ``names`` (L,), ``edges`` (E, 2), ``descriptor_mean`` (L, 3),
``descriptor_cov`` (L, 3, 3), ``edge_mean`` (E, 3), ``edge_cov`` (E, 3, 3),
``temporal_sigma_mm`` (L,), ``mean_face`` (n, 3), ``triangles`` (t, 3),
``landmark_vertices`` (L,), ``mean_landmarks`` (L, 3), ``alignment_vertices`` (k,),
``smoothing_mm``, ``n_training``; version 2 adds the PDM: ``pdm_vertices`` (k,),
``pdm_mean`` (k, 3), ``pdm_basis`` (c, k, 3), ``pdm_sdev`` (c,). Version-1 files load with an
empty PDM (the tracker then runs the thesis method alone).
"""
from __future__ import annotations

import os
import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from ..data.database import FaceDatabase
from ..errors import FacespaceError
from ..geometry.curvature import curvature_descriptors
from ..geometry.rigid import similarity_from_points
from ..io.atomic import save_npz
from ..io.npzfile import load_value
from .graph import LANDMARK_GRAPH_EDGES, LANDMARK_GRAPH_NODES, edge_index_array

__all__ = ["LandmarkModel", "FORMAT", "VERSION"]

FORMAT = "facespace-landmark-model"
VERSION = 2
_RIGID_REGIONS = ("forehead", "nose", "left_eye", "right_eye")


def _frozen(a, dtype=None) -> np.ndarray:
    a = np.array(a, dtype=dtype, copy=True)
    a.setflags(write=False)
    return a


def _precision(cov: np.ndarray) -> np.ndarray:
    """Inverses of symmetric positive-definite matrices (..., d, d)."""
    return np.linalg.inv(0.5 * (cov + np.swapaxes(cov, -1, -2)))


@dataclass(frozen=True, eq=False)
class LandmarkModel:
    """A trained landmark graph (thesis §4.1.1, eq. 4.1); immutable.

    Attributes
    ----------
    names : tuple of str, length L
        Landmark names (the graph's nodes).
    edges : ndarray of int, shape (E, 2)
        Spatial edges as indices into ``names``.
    descriptor_mean, descriptor_cov : ndarray, shapes (L, 3) and (L, 3, 3)
        Node Gaussians over ``(H [1/mm], K [1/mm²], SI)``.
    edge_mean, edge_cov : ndarray, shapes (E, 3) and (E, 3, 3)
        Edge Gaussians over ``x_b − x_a`` (mm, canonical frame) of edge ``(a, b)``.
    temporal_sigma_mm : ndarray, shape (L,)
        Standard deviation (mm, per axis) of a landmark's displacement between frames.
    mean_face : ndarray, shape (n, 3)
        Mean of the aligned training shapes, mm (canonical frame).
    triangles : ndarray of int32, shape (t, 3)
        Template triangles of ``mean_face``.
    landmark_vertices : ndarray of int, shape (L,)
        Template vertex of each landmark.
    mean_landmarks : ndarray, shape (L, 3)
        Mean landmark positions, mm (canonical frame).
    alignment_vertices : ndarray of int, shape (k,)
        Mean-face vertices used for rigid ICP (the parts expressions move least).
    smoothing_mm : float
        Smoothing radius of the curvature descriptors (use the same on scans).
    n_training : int
        Number of training faces.
    pdm_vertices : ndarray of int, shape (k,)
        Template vertices of the point-distribution model; the first L are
        :attr:`landmark_vertices` (k = 0: no PDM).
    pdm_mean : ndarray, shape (k, 3)
        Mean of the PDM vertices, mm (canonical frame).
    pdm_basis : ndarray, shape (c, k, 3)
        Orthonormal principal directions (each flattened row has unit norm).
    pdm_sdev : ndarray, shape (c,)
        Standard deviation of the training shapes along each direction, mm.
    """

    names: tuple[str, ...]
    edges: np.ndarray
    descriptor_mean: np.ndarray
    descriptor_cov: np.ndarray
    edge_mean: np.ndarray
    edge_cov: np.ndarray
    temporal_sigma_mm: np.ndarray
    mean_face: np.ndarray
    triangles: np.ndarray
    landmark_vertices: np.ndarray
    mean_landmarks: np.ndarray
    alignment_vertices: np.ndarray
    smoothing_mm: float = 3.0
    n_training: int = 0
    pdm_vertices: np.ndarray | None = None
    pdm_mean: np.ndarray | None = None
    pdm_basis: np.ndarray | None = None
    pdm_sdev: np.ndarray | None = None
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def __post_init__(self):
        set_ = object.__setattr__
        set_(self, "names", tuple(str(s) for s in self.names))
        L = len(self.names)  # noqa: N806
        for name, dt in (("edges", np.int64), ("descriptor_mean", np.float64),
                         ("descriptor_cov", np.float64), ("edge_mean", np.float64),
                         ("edge_cov", np.float64), ("temporal_sigma_mm", np.float64),
                         ("mean_face", np.float64), ("triangles", np.int32),
                         ("landmark_vertices", np.int64), ("mean_landmarks", np.float64),
                         ("alignment_vertices", np.int64)):
            set_(self, name, _frozen(getattr(self, name), dt))
        if self.pdm_vertices is None:
            set_(self, "pdm_vertices", np.zeros(0, np.int64))
            set_(self, "pdm_mean", np.zeros((0, 3)))
            set_(self, "pdm_basis", np.zeros((0, 0, 3)))
            set_(self, "pdm_sdev", np.zeros(0))
        for name, dt in (("pdm_vertices", np.int64), ("pdm_mean", np.float64),
                         ("pdm_basis", np.float64), ("pdm_sdev", np.float64)):
            set_(self, name, _frozen(getattr(self, name), dt))
        k_pdm, c_pdm = len(self.pdm_vertices), len(self.pdm_sdev)
        if k_pdm and (self.pdm_mean.shape != (k_pdm, 3)
                      or self.pdm_basis.shape != (c_pdm, k_pdm, 3)
                      or k_pdm < len(self.names)
                      or not np.array_equal(self.pdm_vertices[:len(self.names)],
                                            self.landmark_vertices)):
            raise FacespaceError("landmark model: inconsistent point-distribution model")
        set_(self, "smoothing_mm", float(self.smoothing_mm))
        set_(self, "n_training", int(self.n_training))
        E = len(self.edges)  # noqa: N806
        n = len(self.mean_face)
        shapes = {"edges": (E, 2), "descriptor_mean": (L, 3), "descriptor_cov": (L, 3, 3),
                  "edge_mean": (E, 3), "edge_cov": (E, 3, 3), "temporal_sigma_mm": (L,),
                  "mean_face": (n, 3), "landmark_vertices": (L,), "mean_landmarks": (L, 3)}
        for k, want in shapes.items():
            if getattr(self, k).shape != want:
                raise FacespaceError(f"landmark model: {k} has shape {getattr(self, k).shape}, "
                                     f"expected {want}")
        if L == 0 or len(set(self.names)) != L:
            raise FacespaceError("landmark model: landmark names must be non-empty and unique")
        if E and (self.edges.min() < 0 or self.edges.max() >= L):
            raise FacespaceError("landmark model: edge index out of range")
        for k in ("landmark_vertices", "alignment_vertices"):
            a = getattr(self, k)
            if a.size and (a.min() < 0 or a.max() >= n):
                raise FacespaceError(f"landmark model: {k} out of range of the mean face")
        if self.triangles.ndim != 2 or self.triangles.shape[1] != 3 or (
                self.triangles.size and (self.triangles.min() < 0 or self.triangles.max() >= n)):
            raise FacespaceError("landmark model: bad mean-face triangles")
        if not (self.temporal_sigma_mm > 0).all():
            raise FacespaceError("landmark model: temporal sigmas must be positive")
        try:
            self._cache["descriptor_precision"] = _precision(self.descriptor_cov)
            self._cache["edge_precision"] = _precision(self.edge_cov)
            self._cache["edge_whitener"] = np.linalg.cholesky(self._cache["edge_precision"])
        except np.linalg.LinAlgError:
            raise FacespaceError("landmark model: singular covariance matrix") from None

    # -- potentials ----------------------------------------------------------------------------
    @property
    def n_landmarks(self) -> int:
        return len(self.names)

    @property
    def has_pdm(self) -> bool:
        """Whether the model carries a point-distribution model (version-2 files)."""
        return len(self.pdm_vertices) > 0 and len(self.pdm_sdev) > 0

    def descriptor_mahalanobis(self, node: int, descriptors: np.ndarray) -> np.ndarray:
        """Mahalanobis distance of descriptors (m, 3) to node ``node``'s Gaussian, shape (m,).

        NaN descriptors give ``inf``.
        """
        d = np.asarray(descriptors, float) - self.descriptor_mean[node]
        p = self._cache["descriptor_precision"][node]
        m2 = np.einsum("mi,ij,mj->m", d, p, d)
        return np.where(np.isfinite(m2), np.sqrt(np.maximum(m2, 0.0)), np.inf)

    def node_log_potential(self, node: int, descriptors: np.ndarray) -> np.ndarray:
        """``log φ_j`` up to a constant: ``−½ (d − μ_j)ᵀ Σ_j⁻¹ (d − μ_j)``, shape (m,)."""
        m = self.descriptor_mahalanobis(node, descriptors)
        return -0.5 * m * m

    def edge_log_potential(self, edge: int, points_a: np.ndarray, points_b: np.ndarray,
                           mean: np.ndarray | None = None) -> np.ndarray:
        """``log ψ_ab`` up to a constant for all label pairs, shape (m_a, m_b).

        Parameters
        ----------
        edge : int
            Row of :attr:`edges` ``(a, b)``.
        points_a, points_b : ndarray, shapes (m_a, 3) and (m_b, 3)
            Candidate positions of landmarks ``a`` and ``b`` in the canonical frame, mm.
        mean : ndarray, shape (3,), optional
            Replaces the learned mean edge vector (mm), e.g. by that of a fitted shape.
        """
        # (b - a - μ)ᵀ P (b - a - μ) = |Lᵀb - Lᵀ(a + μ)|² with P = L Lᵀ: one matrix product
        w = self._cache["edge_whitener"][edge]
        mu = self.edge_mean[edge] if mean is None else np.asarray(mean, float)
        qa = (np.asarray(points_a, float) + mu) @ w
        qb = np.asarray(points_b, float) @ w
        d2 = (qa * qa).sum(1)[:, None] + (qb * qb).sum(1)[None, :] - 2.0 * qa @ qb.T
        return -0.5 * np.maximum(d2, 0.0)

    def temporal_log_potential(self, node: int, points_prev: np.ndarray,
                               points_next: np.ndarray) -> np.ndarray:
        """``log ψ_jj``: ``−|x' − x|² / (2 σ_j²)`` for all label pairs, shape (m, m')."""
        a = np.asarray(points_prev, float)
        b = np.asarray(points_next, float)
        d2 = ((a * a).sum(1)[:, None] + (b * b).sum(1)[None, :] - 2.0 * a @ b.T)
        return -0.5 * np.maximum(d2, 0.0) / self.temporal_sigma_mm[node] ** 2

    # -- training ------------------------------------------------------------------------------
    @classmethod
    def train(cls, db: FaceDatabase, names: Sequence[str] = LANDMARK_GRAPH_NODES,
              edges: Sequence[tuple[str, str]] = LANDMARK_GRAPH_EDGES,
              smoothing_mm: float = 3.0,
              descriptor_floor: tuple[float, float, float] = (0.03, 0.01, 0.25),
              edge_floor_mm: float = 1.5, temporal_fraction: float = 0.1,
              temporal_min_mm: float = 1.0, procrustes_iterations: int = 3,
              pdm_vertex_spacing: int = 3, pdm_components: int = 60,
              annotations: str = "auto",
              progress: Callable[[int, int], None] | None = None) -> "LandmarkModel":
        """Learn the landmark graph's potentials from a registered database (thesis §4.1.1).

        Parameters
        ----------
        db : FaceDatabase
            Registered faces (identities × expressions × n × 3, mm); missing shapes are
            skipped. At least 3 present shapes are needed.
        names : sequence of str
            Landmarks (the template's names); default the 18 of
            :data:`~facespace.landmarks.graph.LANDMARK_GRAPH_NODES` that the template has (a
            warning names those it lacks).
        edges : sequence of (str, str)
            Spatial edges; pairs naming a landmark not in ``names`` are dropped.
        smoothing_mm : float
            Radius of the curvature descriptors' smoothing ball, mm.
        descriptor_floor : (float, float, float)
            Standard deviations added in quadrature to the node covariances' diagonals, for
            H (1/mm), K (1/mm²) and SI.
        edge_floor_mm : float
            Standard deviation (mm) added in quadrature to the edge covariances' diagonals.
        temporal_fraction, temporal_min_mm : float
            ``σ_j = sqrt(temporal_min_mm² + (temporal_fraction · rms_j)²)`` where ``rms_j`` is
            the RMS displacement (mm) of landmark ``j`` between a person's neutral face and
            their expressions (``temporal_min_mm`` alone without a neutral column).
        procrustes_iterations : int
            Rounds of generalised Procrustes alignment.
        pdm_vertex_spacing : int
            The point-distribution model uses every ``pdm_vertex_spacing``-th template vertex
            (plus the landmarks); 0 trains no PDM (the thesis model alone).
        pdm_components : int
            Most principal components kept in the PDM (those with a standard deviation above
            0.05 mm, at most ``S − 1``).
        annotations : {'auto', 'registered', 'truth'}
            Where the training landmarks are. ``registered``: at the landmark vertices of the
            registered shapes (their drift included). ``truth``: at the database's true
            correspondence (``FaceDatabase.true_shapes``), as manually annotated landmarks on
            real scans are (thesis §4.1.1 trains on BU-3DFE's manual landmarks); the curvature
            descriptors are then measured there, the rigid alignment and the PDM's other
            vertices stay those of the registration. ``auto``: ``truth`` when the database
            stores a true correspondence (a synthetic world with drift), else ``registered``.
        progress : callable(done, total), optional

        Returns
        -------
        LandmarkModel

        Examples
        --------
        >>> from facespace.synth import synthesize_population
        >>> model = LandmarkModel.train(synthesize_population(8, 1, seed=5))  # doctest: +SKIP
        >>> model.n_landmarks, len(model.edges)                                # doctest: +SKIP
        (18, 35)
        >>> model.save("landmarks.npz")                                        # doctest: +SKIP
        """
        tpl = db.template
        if names is LANDMARK_GRAPH_NODES:     # the default graph, on the template's landmarks
            lacking = [k for k in names if k not in tpl.landmarks]
            if lacking:
                warnings.warn(f"the template has no landmark(s) {', '.join(lacking)}: the "
                              "landmark model leaves them out", stacklevel=2)
            names = tuple(k for k in names if k in tpl.landmarks)
        names = tuple(names)
        for k in names:
            if k not in tpl.landmark_names:
                raise FacespaceError(f"unknown landmark {k!r} for this template (known: "
                                     f"{', '.join(tpl.landmarks)}"
                                     + (", mp68_00..mp68_67)" if len(tpl.multipie68)
                                        else ")"))
        e_idx = edge_index_array(names, tuple(edges))
        present = np.argwhere(db.present)
        if len(present) < 3:
            raise FacespaceError(f"training a landmark model needs at least 3 faces, the "
                                 f"database has {len(present)}")
        if annotations not in ("auto", "registered", "truth"):
            raise FacespaceError(f"annotations must be 'auto', 'registered' or 'truth', got "
                                 f"{annotations!r}")
        has_truth = "gt_shapes" in db.ground_truth
        if annotations == "truth" and not has_truth:
            raise FacespaceError("annotations='truth' needs a database with a stored true "
                                 "correspondence (gt_shapes)")
        shapes = np.asarray(db.shapes[db.present], dtype=np.float64)        # (S, n, 3)
        lm_idx = tpl.landmark_indices(names)
        # the faces the landmarks are read from (and their descriptors measured on)
        annotated = (np.asarray(db.true_shapes[db.present], dtype=np.float64)
                     if annotations == "truth" or (annotations == "auto" and has_truth)
                     else shapes)
        rigid = np.zeros(tpl.n_vertices, bool)
        for r in _RIGID_REGIONS:
            if r in tpl.region_names:
                rigid |= tpl.region_mask(r)
        if rigid.sum() < 10:
            rigid[:] = True
        # 1. generalised Procrustes on the rigid part: the canonical frame
        aligned = shapes.copy()
        ref = shapes[0]
        for _ in range(max(1, procrustes_iterations)):
            for s in range(len(shapes)):
                t = similarity_from_points(shapes[s][rigid], ref[rigid], scale=False)
                aligned[s] = t.apply(shapes[s])
                aligned[s, lm_idx] = t.apply(annotated[s, lm_idx])
            ref = aligned.mean(0)
        mean_face = ref
        # 2. node Gaussians over curvature descriptors
        desc = np.empty((len(shapes), len(names), 3))
        for s in range(len(shapes)):
            desc[s] = curvature_descriptors(annotated[s], tpl.triangles, smoothing_mm)[lm_idx]
            if progress:
                progress(s + 1, len(shapes))
        floor = np.diag(np.asarray(descriptor_floor, float) ** 2)
        d_mean = np.empty((len(names), 3))
        d_cov = np.empty((len(names), 3, 3))
        for j in range(len(names)):
            ok = np.isfinite(desc[:, j]).all(1)
            if ok.sum() < 2:
                raise FacespaceError(f"landmark {names[j]!r}: curvature undefined on the "
                                     "training faces (isolated or boundary vertex?)")
            d_mean[j] = desc[ok, j].mean(0)
            d_cov[j] = np.cov(desc[ok, j].T, bias=True) + floor
        # 3. edge Gaussians over the edge vectors in the canonical frame
        pts = aligned[:, lm_idx]                                             # (S, L, 3)
        vec = pts[:, e_idx[:, 1]] - pts[:, e_idx[:, 0]]                      # (S, E, 3)
        e_mean = vec.mean(0)
        c = vec - e_mean
        e_cov = (np.einsum("sei,sej->eij", c, c) / len(vec)
                 + edge_floor_mm ** 2 * np.eye(3)[None])
        # 4. temporal sigmas from the expression variation
        sigma = np.full(len(names), float(temporal_min_mm))
        ne = db.neutral_index
        if ne is not None and db.n_expressions > 1:
            al = np.full(db.present.shape + (len(names), 3), np.nan)
            al[db.present] = pts
            disp = al - al[:, ne:ne + 1]
            ok = db.present & db.present[:, ne:ne + 1]
            ok[:, ne] = False
            if ok.any():
                rms = np.sqrt((disp[ok] ** 2).sum(2).mean(0))                 # (L,)
                sigma = np.sqrt(temporal_min_mm ** 2 + (temporal_fraction * rms) ** 2)
        align_v = np.flatnonzero(rigid)
        # 5. point-distribution model of the aligned shapes (facespace improvement)
        pdm = {}
        if pdm_vertex_spacing > 0 and pdm_components > 0:
            rest = np.setdiff1d(np.arange(0, tpl.n_vertices, int(pdm_vertex_spacing)), lm_idx)
            pv = np.concatenate([lm_idx, rest])
            x = aligned[:, pv].reshape(len(shapes), -1)
            mu = x.mean(0)
            _, sv, vt = np.linalg.svd(x - mu, full_matrices=False)
            sd = sv / np.sqrt(len(shapes))
            keep = int(min(pdm_components, len(shapes) - 1, (sd > 0.05).sum()))
            pdm = {"pdm_vertices": pv, "pdm_mean": mu.reshape(-1, 3),
                   "pdm_basis": vt[:keep].reshape(keep, -1, 3), "pdm_sdev": sd[:keep]}
        return cls(names, e_idx, d_mean, d_cov, e_mean, e_cov, sigma, mean_face,
                   tpl.triangles, lm_idx, mean_face[lm_idx], align_v, smoothing_mm,
                   len(shapes), **pdm)

    # -- files ---------------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the model to one versioned ``.npz`` (plain arrays, no pickle), atomically."""
        return save_npz(path, format=np.array(FORMAT), version=np.array(VERSION),
                        names=np.array(self.names), edges=self.edges,
                        descriptor_mean=self.descriptor_mean, descriptor_cov=self.descriptor_cov,
                        edge_mean=self.edge_mean, edge_cov=self.edge_cov,
                        temporal_sigma_mm=self.temporal_sigma_mm, mean_face=self.mean_face,
                        triangles=self.triangles, landmark_vertices=self.landmark_vertices,
                        mean_landmarks=self.mean_landmarks,
                        alignment_vertices=self.alignment_vertices,
                        smoothing_mm=np.array(self.smoothing_mm),
                        n_training=np.array(self.n_training),
                        pdm_vertices=self.pdm_vertices, pdm_mean=self.pdm_mean,
                        pdm_basis=self.pdm_basis, pdm_sdev=self.pdm_sdev)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "LandmarkModel":
        """Read a model written by :meth:`save`."""
        return load_value(path, FORMAT, VERSION, lambda a: cls(
            tuple(map(str, a["names"])), a["edges"], a["descriptor_mean"], a["descriptor_cov"],
            a["edge_mean"], a["edge_cov"], a["temporal_sigma_mm"], a["mean_face"],
            a["triangles"], a["landmark_vertices"], a["mean_landmarks"], a["alignment_vertices"],
            float(a["smoothing_mm"]), int(a["n_training"]),
            **{k: a[k] for k in ("pdm_vertices", "pdm_mean", "pdm_basis", "pdm_sdev")
               if k in a}))
