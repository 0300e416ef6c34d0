"""Landmark prediction for motion sequences with a Markov random field (thesis §4.1.2).

Given scans ``s_1, …, s_F`` of a face in motion and a trained
:class:`~facespace.landmarks.model.LandmarkModel`, :func:`track_sequence_landmarks`

1. **aligns** the first frame to the model's mean face with spin-image correspondences and
   RANSAC (Johnson & Hebert 1999, thesis Fig. 4.3;
   :func:`facespace.geometry.spin_images.align_by_spin_images`), refined by trimmed
   point-to-plane ICP of the whole mean face onto the scan — rigid, then with a uniform scale
   (an extension: edge vectors of a larger or smaller face then still match the model). Every
   later frame starts from the previous frame's pose and is refined by a few ICP iterations
   against the first frame's rigid part (forehead, eyes, nose) mapped into the model frame: the
   same person, so neither the mean face's shape nor accumulated drift biases the pose;
2. **selects label sets** (thesis Fig. 4.4): for the first frame, the scan vertices within
   ``search_radius_mm`` of each aligned mean landmark whose curvature descriptor lies within
   one standard deviation of the node Gaussian (Mahalanobis distance ≤ 1; relaxed to the
   ``min_labels`` best when fewer qualify), plus all vertices within ``prior_radius_mm`` of the
   aligned mean landmark, subsampled to at most ``max_labels``; for every later frame, all
   vertices within a sphere of radius ``radius_mm`` around the previous frame's prediction
   (carried through the per-frame alignment). The first frame is then predicted once more
   from full spheres around its coarse prediction, like the later frames;
3. predicts each frame's landmarks with **max-product belief propagation** on the landmark
   graph without temporal edges (Weiss & Freeman 2001, thesis ref. [137]); this prediction
   centres the next frame's label spheres;
4. runs belief propagation once over the **whole sequence** (eq. 4.1): the spatial graph of
   every frame plus temporal edges ``ψ_jj = N(0, σ_j² I)`` between a landmark and itself in the
   next frame, which keep the landmarks of adjacent frames close.

**Shape prior (facespace improvement, on by default with a version-2 model).** The curvature
descriptors of the chin, the mouth corners and the outer brows are weak, and the population edge
Gaussians pull them towards the mean face: with the thesis method alone a frame-0 error of 6-11
mm persists through the sequence and the chin lags a fast jaw drop. Every frame therefore also
fits the model's point-distribution model (PCA of the aligned training shapes) to the scan by
regularised, trimmed ICP over its coefficients and a small rigid correction (warm-started from
the previous frame, so it follows fast expression changes), and

* adds ``−½ min(|x − p_j|² / σ², 4²)`` around the fitted landmark ``p_j`` to each node potential
  (``prior_sigma_mm`` σ = 1 mm);
* centres the edge Gaussians on the fitted shape's edge vectors ``p_b − p_a``
  (``conditional_edges``; the learned covariances are kept);
* selects the first frame's candidates around ``p_j`` instead of the aligned mean landmark, and
  every later frame's label set from spheres around both the previous prediction and ``p_j``;
* returns ``p_j`` itself where the scan has no surface within ``extrapolate_mm`` of it (holes,
  the crop boundary under the chin).

The graph, the potentials' form and the (loopy, exact on trees) max-product propagation are
unchanged. Measured with a model trained on ``synthesize_population(40, 4, seed=3)`` on 30
sequences (5 unseen identities × 6 expressions, 60 frames each, DI3D-like scans): median
error 2.61 → 1.23 mm, success (all 18 landmarks within 5 mm) 17 → 94 % (the fitted PDM
landmarks alone: 1.16 mm, 98 %); chin 3.98 → 1.81 mm, mouth corners 3.5 → 1.5-1.8 mm, outer
brows 4.7 → 2.0 mm (medians); about 12 s CPU per 100 frames (10.7 s without the prior).

Node potentials use the Gaussian's Mahalanobis distance truncated at ``max_mahalanobis`` (robust
to a descriptor that differs on scans from the registered training faces). All potentials are
evaluated in the model's canonical frame (each frame's scan → model pose), so edge vectors and
temporal displacements do not see the head motion. Labels are scan vertices; predicted
landmarks are returned in scan coordinates (mm).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Mapping, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .._threads import single_threaded
from ..errors import FacespaceError
from ..geometry.curvature import curvature_descriptors
from ..geometry.mesh import vertex_normals
from ..geometry.rigid import RigidTransform, icp_point_to_plane
from .bp import BPResult, max_product_bp
from .model import LandmarkModel

__all__ = ["LandmarkTrack", "track_sequence_landmarks", "predict_sequence_landmarks",
           "landmark_errors"]

Frame = tuple[np.ndarray, np.ndarray]


@dataclass
class LandmarkTrack:
    """Result of :func:`track_sequence_landmarks`.

    Attributes
    ----------
    landmarks : list of dict str -> ndarray (3,)
        Per frame, the predicted landmarks in scan coordinates, mm.
    vertices : ndarray of int, shape (F, L)
        The scan vertex chosen for each landmark (the landmark itself, unless extrapolated).
    poses : list of RigidTransform
        Per frame, scan → model canonical frame.
    label_counts : ndarray of int, shape (F, L)
        Sizes of the label sets.
    frame_landmarks : list of dict
        The per-frame predictions (step 3, before the sequence-wide propagation).
    label_sets : list of list of ndarray of int
        Per frame and landmark, the scan vertices of the label set.
    sequence_bp : dict
        ``iterations``, ``converged`` and ``score`` of the sequence-wide propagation.
    seconds : dict str -> float
        Time spent in alignment, label selection (incl. descriptors), per-frame BP, sequence BP
        and in total (and in the shape prior's fit, when used).
    prior_landmarks : list of dict str -> ndarray (3,)
        Per frame, the fitted point-distribution model's landmarks (scan coordinates, mm);
        empty without a shape prior.
    extrapolated : ndarray of bool, shape (F, L)
        Landmarks returned at the PDM's position because the scan has no surface there (see
        ``extrapolate_mm``); their :attr:`vertices` entry is the chosen, nearby scan vertex.
    """

    landmarks: list[dict[str, np.ndarray]]
    vertices: np.ndarray
    poses: list[RigidTransform]
    label_counts: np.ndarray
    frame_landmarks: list[dict[str, np.ndarray]]
    label_sets: list[list[np.ndarray]] = field(default_factory=list)
    sequence_bp: dict = field(default_factory=dict)
    seconds: dict = field(default_factory=dict)
    prior_landmarks: list[dict[str, np.ndarray]] = field(default_factory=list)
    extrapolated: np.ndarray | None = None


def _check_frame(f: int, frame: Frame) -> tuple[np.ndarray, np.ndarray]:
    try:
        v, t = frame
    except (TypeError, ValueError):
        raise FacespaceError(f"frame {f}: expected a (vertices, triangles) pair") from None
    v = np.asarray(v, dtype=np.float64)
    t = np.asarray(t)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 10:
        raise FacespaceError(f"frame {f}: vertices must be (m, 3) with m >= 10, got {v.shape}")
    if not np.isfinite(v).all():
        raise FacespaceError(f"frame {f}: vertices have NaN or infinite coordinates")
    if t.ndim != 2 or t.shape[1] != 3 or len(t) == 0:
        raise FacespaceError(f"frame {f}: landmark prediction needs a triangle mesh, got "
                             f"triangles of shape {t.shape}")
    if t.min() < 0 or t.max() >= len(v):
        raise FacespaceError(f"frame {f}: triangle index out of range")
    return v, t.astype(np.int64)


def _patch_descriptors(v: np.ndarray, t: np.ndarray, tree: cKDTree, centres: np.ndarray,
                       reach_mm: float, smoothing_mm: float) -> np.ndarray:
    """Curvature descriptors (m, 3) of the vertices within ``reach_mm`` of any centre.

    Computed on the sub-mesh within ``reach_mm + smoothing_mm + 3`` mm, so that each needed
    vertex's smoothing ball and one-ring are complete; other rows are NaN.
    """
    out = np.full((len(v), 3), np.nan)
    margin = reach_mm + smoothing_mm + 3.0
    near = tree.query_ball_point(centres, margin)
    keep = np.zeros(len(v), bool)
    for ids in near:
        keep[ids] = True
    tri = t[keep[t].all(1)]
    if len(tri) == 0:
        return out
    used = np.unique(tri)
    remap = -np.ones(len(v), np.int64)
    remap[used] = np.arange(len(used))
    out[used] = curvature_descriptors(v[used], remap[tri], smoothing_mm)
    return out


def _subsample(ids: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    if len(ids) <= k:
        return ids
    return np.sort(rng.choice(ids, k, replace=False))


def _first_labels(model: LandmarkModel, j: int, prior: np.ndarray, tree: cKDTree,
                  desc: np.ndarray, search_radius_mm: float, prior_radius_mm: float,
                  min_labels: int, max_labels: int, rng: np.random.Generator) -> np.ndarray:
    """Thesis Fig. 4.4, first frame: descriptor within one σ of node ``j``'s Gaussian.

    Candidates lie within ``search_radius_mm`` of the aligned mean landmark ``prior``; when
    fewer than ``min_labels`` are within one σ, the ``min_labels`` best are taken. The vertices
    within ``prior_radius_mm`` of ``prior`` are always added (a landmark whose descriptor on
    scans differs from the training faces keeps its true position among the labels). At most
    ``max_labels`` are kept (random subsample).
    """
    ids = np.asarray(tree.query_ball_point(prior, search_radius_mm), np.int64)
    if len(ids) == 0:
        ids = np.atleast_1d(tree.query(prior, k=min(min_labels, tree.n))[1]).astype(np.int64)
    maha = model.descriptor_mahalanobis(j, desc[ids])
    inside = ids[maha <= 1.0]
    if len(inside) < min_labels:
        order = np.argsort(maha, kind="stable")
        inside = ids[order[:min(min_labels, len(ids))]]
    if prior_radius_mm > 0:
        near = np.linalg.norm(tree.data[ids] - prior, axis=1) <= prior_radius_mm
        inside = np.union1d(inside, ids[near & np.isfinite(maha)])
    return _subsample(np.sort(inside), max_labels, rng)


def _sphere_labels(centre: np.ndarray, tree: cKDTree, radius_mm: float,
                   max_labels: int) -> np.ndarray:
    """Thesis Fig. 4.4, later frames: all vertices within ``radius_mm`` of the centre."""
    ids = np.asarray(tree.query_ball_point(centre, radius_mm), np.int64)
    if len(ids) == 0:                 # a hole: the nearest few vertices instead
        ids = np.atleast_1d(tree.query(centre, k=min(8, tree.n))[1]).astype(np.int64)
    if len(ids) > max_labels:         # keep the ones nearest to the centre
        d = np.linalg.norm(tree.data[ids] - centre, axis=1)
        ids = ids[np.argsort(d, kind="stable")[:max_labels]]
    return np.sort(ids)


def _align_first_frame(v: np.ndarray, t: np.ndarray, normals: np.ndarray, tree: cKDTree,
                       model: LandmarkModel, face_src: np.ndarray,
                       initial_pose: RigidTransform | None, seed: int, icp_iterations: int,
                       estimate_scale: bool) -> RigidTransform:
    """Model → scan pose of the first frame: spin images + RANSAC, then ICP (thesis Fig. 4.3).

    ICP moves the whole (subsampled) mean face onto the scan, trimmed; the rigid motion first,
    then, optionally, with a uniform scale as well (the scale is unstable far from the optimum).
    """
    if initial_pose is not None:
        to_model = initial_pose
    else:
        from ..geometry.spin_images import align_by_spin_images
        try:
            to_model = align_by_spin_images(v, t, model.mean_face, model.triangles, seed=seed)
        except FacespaceError as e:
            raise FacespaceError(f"frame 0: the initial alignment by spin images failed "
                                 f"({e.problem})") from None
    to_scan = to_model.inverse()
    if icp_iterations > 0:
        try:
            to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                         max_iterations=icp_iterations, trim=0.8,
                                         max_distance=10.0, tree=tree).transform
            if estimate_scale:
                to_scan = icp_point_to_plane(face_src, v, normals, init=to_scan,
                                             max_iterations=icp_iterations, trim=0.8,
                                             max_distance=5.0, tree=tree,
                                             estimate_scale=True).transform
        except FacespaceError:
            raise FacespaceError("frame 0: the initial alignment failed (ICP found no overlap "
                                 "with the mean face)") from None
    return to_scan


def _rotation_from_vector(w: np.ndarray) -> np.ndarray:
    """Rotation matrix (3, 3) of the axis-angle vector ``w`` (rad), Rodrigues' formula."""
    a = float(np.linalg.norm(w))
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + np.sin(a) * kx + (1.0 - np.cos(a)) * kx @ kx


@dataclass
class _PDMState:
    """A point-distribution-model fit: coefficients and a rigid correction ``x -> R x + t``."""

    coef: np.ndarray
    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))


class _ModelFrameTree:
    """The scan's kd-tree seen from the model frame (no second tree per frame): ``data`` are
    the scan vertices in the model frame, queries are mapped to the scan frame."""

    def __init__(self, tree: cKDTree, model_points: np.ndarray, to_scan: RigidTransform):
        self.tree, self.data, self.to_scan = tree, model_points, to_scan

    def query(self, x: np.ndarray, distance_upper_bound: float = np.inf):
        s = float(self.to_scan.scale)
        d, idx = self.tree.query(self.to_scan.apply(x), distance_upper_bound=s *
                                 distance_upper_bound)
        return d / s, idx


def _fit_pdm(model: LandmarkModel, tree: "cKDTree | _ModelFrameTree", normals: np.ndarray,
             state: _PDMState,
             iterations: int, noise_mm: float, max_points: int = 1000,
             max_distance_mm: float = 6.0, trim: float = 0.85, point_weight: float = 0.3
             ) -> np.ndarray:
    """Fit the model's PDM to a scan (in the model frame) and return its landmarks, (L, 3) mm.

    Regularised Gauss-Newton ICP over the PCA coefficients ``c`` and a small rigid correction
    ``(R, t)`` of the shape ``x(c) = R (μ + B c) + t``: each iteration matches every PDM
    vertex to its closest scan vertex (matches beyond ``max_distance_mm`` and the worst
    ``1 − trim`` are dropped) and minimises

    .. math:: \\sum_i [n_i·(x_i − q_i)]² + w_p |x_i − q_i|²\\big/ σ_n² + \\sum_k c_k² / s_k²

    (point-to-plane plus ``point_weight`` × point-to-point, Gaussian prior of the PCA with
    standard deviations ``s_k``, noise ``σ_n = noise_mm``), linearised in ``δc``, a rotation
    vector and ``δt``. ``state`` is updated in place (warm start for the next frame).

    Parameters
    ----------
    tree : cKDTree
        Over the scan vertices in the model frame (mm).
    normals : ndarray, shape (m, 3)
        Unit scan normals in the model frame.
    max_points : int
        The fit uses the landmarks and an even subsample of the other PDM vertices, at most
        this many in all.
    """
    sd = model.pdm_sdev
    n_c, n_lm = len(sd), model.n_landmarks
    key = ("pdm_fit", int(max_points))
    if key not in model._cache:                      # basis as (k', 3, c), contiguous
        k = len(model.pdm_vertices)
        step = max(1, int(np.ceil((k - n_lm) / max(1, max_points - n_lm))))
        rows = np.concatenate([np.arange(n_lm), np.arange(n_lm, k, step)])
        model._cache[key] = (model.pdm_mean[rows].copy(),
                             np.ascontiguousarray(model.pdm_basis[:, rows].transpose(1, 2, 0)))
    mu, bt = model._cache[key]
    prior = np.concatenate([1.0 / sd ** 2, np.full(6, 1e-6)])
    pts = tree.data
    sw = np.sqrt(point_weight)
    for _ in range(max(0, iterations)):
        shape = mu + bt @ state.coef
        x = shape @ state.rotation.T + state.translation
        d, idx = tree.query(x, distance_upper_bound=max_distance_mm)
        ok = np.isfinite(d)
        if ok.sum() < max(20, n_c):
            break
        ok &= d <= np.quantile(d[ok], trim)
        q, n, xo = pts[idx[ok]], normals[idx[ok]], x[ok]
        m = len(xo)
        # Jacobian of x_i, rotated back by Rᵀ (lengths and dot products unchanged):
        # (m, 3, n_c + 6) = [B_i, Rᵀ(−[x_i]×), Rᵀ]
        rt = state.rotation.T
        rig = np.zeros((m, 3, 6))
        rig[:, 0, 1], rig[:, 0, 2], rig[:, 1, 2] = xo[:, 2], -xo[:, 1], xo[:, 0]
        rig[:, 1, 0], rig[:, 2, 0], rig[:, 2, 1] = -xo[:, 2], xo[:, 1], -xo[:, 0]
        rig[:, :, 3:] = np.eye(3)
        rig = np.einsum("ij,mjk->mik", rt, rig)
        jac = np.concatenate([bt[ok], rig], axis=2)
        res = (q - xo) @ state.rotation                                 # Rᵀ (q − x), (m, 3)
        nr = n @ state.rotation                                         # Rᵀ n
        # stacked rows: point-to-plane (m) and weighted point-to-point (3 m)
        rows = np.concatenate([(nr[:, :, None] * jac).sum(1), sw * jac.reshape(-1, n_c + 6)])
        rhs_v = np.concatenate([(nr * res).sum(1), sw * res.reshape(-1)])
        lhs = rows.T @ rows / noise_mm ** 2
        rhs = rows.T @ rhs_v / noise_mm ** 2
        lhs[np.diag_indices_from(lhs)] += prior
        rhs[:n_c] -= prior[:n_c] * state.coef
        step = np.linalg.solve(lhs, rhs)
        state.coef = state.coef + step[:n_c]
        rot = _rotation_from_vector(step[n_c:n_c + 3])
        state.rotation = rot @ state.rotation
        state.translation = rot @ state.translation + step[n_c + 3:]
        if np.abs(step[n_c:]).max() < 1e-3 and np.abs(step[:n_c]).max() < 1e-2:
            break
    lm = mu[:n_lm] + bt[:n_lm] @ state.coef
    return lm @ state.rotation.T + state.translation


def _union_sphere_labels(centres: Sequence[np.ndarray], tree: cKDTree, radius_mm: float,
                         max_labels: int) -> np.ndarray:
    """All vertices within ``radius_mm`` of any of the centres (each (3,)), at most
    ``max_labels`` (those nearest to their closest centre are kept)."""
    if len(centres) == 1:
        return _sphere_labels(centres[0], tree, radius_mm, max_labels)
    c = np.stack(centres)
    ids = np.unique(np.concatenate([np.asarray(tree.query_ball_point(x, radius_mm), np.int64)
                                    for x in c]))
    if len(ids) == 0:
        return _sphere_labels(c[0], tree, radius_mm, max_labels)
    if len(ids) > max_labels:
        d = np.linalg.norm(tree.data[ids, None] - c[None], axis=2).min(1)
        ids = ids[np.argsort(d, kind="stable")[:max_labels]]
    return np.sort(ids)


def _frame_potentials(model: LandmarkModel, labels: list[np.ndarray], pos_model: np.ndarray,
                      desc: np.ndarray, max_mahalanobis: float,
                      prior: np.ndarray | None = None, prior_sigma_mm: float = 2.0,
                      max_prior_mahalanobis: float = 4.0, conditional_edges: bool = False
                      ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Unary (node) and pairwise (spatial edge) log-potentials of one frame.

    The node term is the Gaussian's ``−½ m²`` with the Mahalanobis distance ``m`` truncated at
    ``max_mahalanobis`` (a robust potential: one landmark's unusual descriptor cannot outweigh
    the whole graph); vertices without a descriptor get the truncated value. With a shape
    ``prior`` (L, 3) (the fitted PDM's landmarks, model frame, mm) each node also gets
    ``−½ min(|x − p_j|² / σ², max_prior_mahalanobis²)``, ``σ = prior_sigma_mm``; with
    ``conditional_edges`` the edge Gaussians are centred on the prior's edge vectors
    ``p_b − p_a`` instead of the population means (the learned covariances are kept).
    """
    unary = []
    for j, ids in enumerate(labels):
        m = np.minimum(model.descriptor_mahalanobis(j, desc[ids]), max_mahalanobis)
        u = -0.5 * m * m
        if prior is not None:
            d2 = ((pos_model[ids] - prior[j]) ** 2).sum(1) / prior_sigma_mm ** 2
            u = u - 0.5 * np.minimum(d2, max_prior_mahalanobis ** 2)
        unary.append(u)
    pts = [pos_model[ids] for ids in labels]
    cond = conditional_edges and prior is not None
    pair = [model.edge_log_potential(k, pts[a], pts[b], prior[b] - prior[a] if cond else None)
            for k, (a, b) in enumerate(model.edges)]
    return unary, pair


@single_threaded
def track_sequence_landmarks(frames: Sequence[Frame], model: LandmarkModel,
                             radius_mm: float = 4.0, seed: int = 0, *,
                             search_radius_mm: float = 18.0, prior_radius_mm: float = 8.0,
                             max_labels: int = 200, min_labels: int = 20,
                             max_labels_per_frame: int = 80, max_mahalanobis: float = 3.0,
                             refine_first_frame: bool = True, temporal: bool = True,
                             icp_iterations: int = 30, frame_icp_iterations: int = 3,
                             icp_points: int = 1500, bp_iterations: int = 60,
                             sequence_bp_iterations: int = 40, damping: float = 0.5,
                             bp_tol: float = 1e-4,
                             initial_pose: RigidTransform | None = None,
                             estimate_scale: bool = True,
                             shape_prior: bool = True, prior_sigma_mm: float = 1.0,
                             max_prior_mahalanobis: float = 4.0, pdm_iterations: int = 5,
                             pdm_first_iterations: int = 20, pdm_noise_mm: float = 1.0,
                             pdm_points: int = 1000,
                             conditional_edges: bool = True, extrapolate_mm: float = 1.5,
                             progress: Callable[[int, int], None] | None = None
                             ) -> LandmarkTrack:
    """Predict landmarks for every frame of a motion sequence (thesis §4.1.2).

    Parameters
    ----------
    frames : sequence of (vertices (m_i, 3), triangles (t_i, 3))
        The scans in temporal order, mm; frames need not share vertices.
    model : LandmarkModel
    radius_mm : float
        Radius ``r`` of the label sphere around the previous frame's landmark (frames 2..F).
    seed : int
        Seeds the spin-image RANSAC and the subsampling of the first frame's label sets.
    search_radius_mm : float
        First frame: label candidates lie within this distance of the aligned mean landmark.
    prior_radius_mm : float
        First frame: vertices this close to the aligned mean landmark are always candidates,
        whatever their descriptor (0 = the thesis' selection only).
    max_labels, min_labels : int
        First frame: cap on the label set size (random subsample), and the number of best
        candidates by descriptor taken when fewer than this are within one σ.
    max_labels_per_frame : int
        Sphere label sets: cap on the label count (the nearest to the centre are kept).
    max_mahalanobis : float
        Truncation of the node potentials' Mahalanobis distance (robust node term).
    refine_first_frame : bool
        After the first frame's prediction from the coarse (subsampled) label sets, predict it
        again from full spheres of radius ``radius_mm`` around that prediction, like every
        later frame.
    temporal : bool
        Run the sequence-wide propagation with temporal edges (step 4); otherwise the
        per-frame predictions are returned.
    icp_iterations, frame_icp_iterations : int
        ICP iterations refining the first frame's spin-image alignment, and for every later
        frame starting from the previous pose.
    icp_points : int
        Number of (evenly subsampled) rigid mean-face vertices used by ICP.
    bp_iterations, sequence_bp_iterations : int
        Iteration limits of the per-frame and the sequence-wide propagation.
    damping : float
        Message damping of both propagations.
    bp_tol : float
        Convergence threshold of both propagations (largest message change, log units).
    initial_pose : RigidTransform, optional
        A known scan → model pose of the first frame; skips the spin-image alignment (ICP still
        refines it).
    estimate_scale : bool
        Let the first frame's ICP estimate a uniform scale (the canonical frame normalises the
        face's size); the later frames keep that scale.
    shape_prior : bool
        Use the model's point-distribution model (when it has one) as a shape prior: fit it to
        every frame and add the Gaussian prior term around its landmarks to the node potentials,
        and centre the label sets on the fitted landmarks as well (facespace improvement).
    prior_sigma_mm, max_prior_mahalanobis : float
        Standard deviation (mm) of the shape prior's node term and its truncation (in σ).
    pdm_iterations, pdm_first_iterations : int
        ICP iterations of the PDM fit per frame (warm-started from the previous frame), and for
        the first frame.
    pdm_noise_mm : float
        Noise level σ_n of the PDM fit (weighs the data against the PCA prior), mm.
    pdm_points : int
        Most PDM vertices (landmarks plus an even subsample) used by the fit.
    conditional_edges : bool
        With the shape prior, centre each edge Gaussian on the fitted PDM's edge vector (this
        person, this expression) instead of the population mean, which pulls weak landmarks
        towards the mean face shape.
    extrapolate_mm : float
        With the shape prior: where the fitted PDM landmark is farther than this from every scan
        vertex (the landmark lies in a hole or beyond the scan's crop), the PDM landmark is
        returned instead of a scan vertex (``LandmarkTrack.extrapolated``); ``inf`` disables.
    progress : callable(done, total), optional
        Called after each frame (and once more after the sequence-wide propagation).

    Returns
    -------
    LandmarkTrack
    """
    if len(frames) == 0:
        raise FacespaceError("the sequence has no frames")
    if radius_mm <= 0 or search_radius_mm <= 0:
        raise FacespaceError("radius_mm and search_radius_mm must be positive lengths")
    if min_labels < 1 or max_labels < 1 or max_labels_per_frame < 1:
        raise FacespaceError("label set sizes must be at least 1")
    t_start = time.perf_counter()
    secs = {"alignment": 0.0, "labels": 0.0, "frame_bp": 0.0, "sequence_bp": 0.0}
    rng = np.random.default_rng(seed)
    n_frames, n_lm = len(frames), model.n_landmarks
    face_src = model.mean_face[::max(1, len(model.mean_face) // max(icp_points, 1))]
    rigid_tree = cKDTree(model.mean_face[model.alignment_vertices])

    labels_all: list[list[np.ndarray]] = []       # per frame, per landmark: vertex ids
    unary_all: list[list[np.ndarray]] = []
    pair_all: list[list[np.ndarray]] = []
    pos_all: list[list[np.ndarray]] = []           # label positions, model frame
    scan_pos: list[list[np.ndarray]] = []          # label positions, scan frame
    poses: list[RigidTransform] = []
    frame_choice = np.zeros((n_frames, n_lm), np.int64)
    to_scan = None                                 # model -> scan of the previous frame
    prev_model = None                              # previous prediction, model frame
    reference = None                               # frame 0's rigid part, model frame
    use_pdm = bool(shape_prior and model.has_pdm)
    pdm_state = _PDMState(np.zeros(len(model.pdm_sdev))) if use_pdm else None
    priors: list[np.ndarray] = []                  # fitted PDM landmarks, scan frame
    prior_gap = np.zeros((n_frames, n_lm))         # their distance to the scan, mm
    for f, frame in enumerate(frames):
        v, t = _check_frame(f, frame)
        t0 = time.perf_counter()
        tree = cKDTree(v, balanced_tree=False, compact_nodes=False)   # fast to build
        normals = vertex_normals(v, t)
        try:
            if f == 0:
                to_scan = _align_first_frame(v, t, normals, tree, model, face_src,
                                             initial_pose, seed, icp_iterations,
                                             estimate_scale)
            elif frame_icp_iterations > 0:
                to_scan = icp_point_to_plane(reference, v, normals, init=to_scan,
                                             max_iterations=frame_icp_iterations, trim=0.8,
                                             max_distance=5.0, tree=tree).transform
        except FacespaceError:
            if f == 0:
                raise
            # keep the previous pose (a frame without overlap: its labels come from there)
        to_model = to_scan.inverse()
        t1 = time.perf_counter()
        secs["alignment"] += t1 - t0
        pos_model = to_model.apply(v)
        prior = None
        if use_pdm:
            tp = time.perf_counter()
            prior = _fit_pdm(model, _ModelFrameTree(tree, pos_model, to_scan),
                             to_model.apply_vectors(normals), pdm_state,
                             pdm_first_iterations if f == 0 else pdm_iterations, pdm_noise_mm,
                             pdm_points)
            priors.append(to_scan.apply(prior))
            prior_gap[f] = tree.query(priors[-1])[0]
            secs["shape_prior"] = secs.get("shape_prior", 0.0) + time.perf_counter() - tp
            t1 = time.perf_counter()

        def solve(labels: list[np.ndarray], desc: np.ndarray, pos_model: np.ndarray):
            ta = time.perf_counter()
            unary, pair = _frame_potentials(model, labels, pos_model, desc, max_mahalanobis,
                                            prior, prior_sigma_mm, max_prior_mahalanobis,
                                            conditional_edges)
            tb = time.perf_counter()
            res: BPResult = max_product_bp(unary, model.edges, pair,
                                           max_iterations=bp_iterations, damping=damping,
                                           tol=bp_tol, dtype=np.float32)
            secs["labels"] += tb - ta
            secs["frame_bp"] += time.perf_counter() - tb
            return unary, pair, res

        # -- label sets and per-frame belief propagation (no temporal edges) ----------------
        if f == 0:
            centres = to_scan.apply(model.mean_landmarks if prior is None else prior)
            desc = _patch_descriptors(v, t, tree, centres, search_radius_mm + radius_mm,
                                      model.smoothing_mm)      # (+ the refinement's spheres)
            labels = [_first_labels(model, j, centres[j], tree, desc, search_radius_mm,
                                    prior_radius_mm, min_labels, max_labels, rng)
                      for j in range(n_lm)]
            secs["labels"] += time.perf_counter() - t1
            unary, pair, res = solve(labels, desc, pos_model)
            if refine_first_frame:
                centres = np.stack([v[labels[j][res.labels[j]]] for j in range(n_lm)])
                labels = [_sphere_labels(centres[j], tree, radius_mm, max_labels_per_frame)
                          for j in range(n_lm)]
                unary, pair, res = solve(labels, desc, pos_model)
            # later frames are aligned to this frame's rigid part (same person: no bias from
            # the mean face's shape, no drift)
            near = rigid_tree.query(pos_model, distance_upper_bound=3.0)[0] < 3.0
            reference = pos_model[near][::max(1, int(near.sum()) // max(icp_points, 1))]
        else:
            centres = to_scan.apply(prev_model)
            if prior is None:
                sets = [[c] for c in centres]
            else:
                pc = to_scan.apply(prior)
                far = np.linalg.norm(pc - centres, axis=1) > 0.5
                sets = [[centres[j], pc[j]] if far[j] else [centres[j]] for j in range(n_lm)]
                centres = np.concatenate([centres, pc[far]])
            desc = _patch_descriptors(v, t, tree, centres, radius_mm, model.smoothing_mm)
            labels = [_union_sphere_labels(sets[j], tree, radius_mm, max_labels_per_frame)
                      for j in range(n_lm)]
            secs["labels"] += time.perf_counter() - t1
            unary, pair, res = solve(labels, desc, pos_model)
        poses.append(to_model)
        frame_choice[f] = res.labels
        prev_model = np.stack([pos_model[labels[j][res.labels[j]]] for j in range(n_lm)])
        labels_all.append(labels)
        unary_all.append(unary)
        pair_all.append(pair)
        pos_all.append([pos_model[ids] for ids in labels])
        scan_pos.append([v[ids] for ids in labels])
        if progress:
            progress(f + 1, n_frames + (1 if temporal and n_frames > 1 else 0))

    extrapolated = prior_gap > extrapolate_mm if use_pdm else np.zeros((n_frames, n_lm), bool)

    def as_dicts(choice: np.ndarray) -> list[dict[str, np.ndarray]]:
        return [{name: (priors[f][j] if extrapolated[f, j] else scan_pos[f][j][choice[f, j]]
                        ).copy() for j, name in enumerate(model.names)}
                for f in range(n_frames)]

    frame_lm = as_dicts(frame_choice)
    choice = frame_choice
    seq_info = {"iterations": 0, "converged": None, "score": None}
    if temporal and n_frames > 1:
        t3 = time.perf_counter()
        choice, seq_info = _sequence_bp(model, unary_all, pair_all, pos_all,
                                        sequence_bp_iterations, damping, bp_tol)
        secs["sequence_bp"] = time.perf_counter() - t3
        if progress:
            progress(n_frames + 1, n_frames + 1)
    verts = np.array([[labels_all[f][j][choice[f, j]] for j in range(n_lm)]
                      for f in range(n_frames)], dtype=np.int64)
    counts = np.array([[len(ids) for ids in lab] for lab in labels_all], dtype=np.int64)
    secs["total"] = time.perf_counter() - t_start
    prior_lm = [dict(zip(model.names, p)) for p in priors]
    return LandmarkTrack(as_dicts(choice), verts, poses, counts, frame_lm, labels_all, seq_info,
                         secs, prior_lm, extrapolated)


def _sequence_bp(model: LandmarkModel, unary_all, pair_all, pos_all, iterations: int,
                 damping: float, tol: float) -> tuple[np.ndarray, dict]:
    """Max-product BP over the whole sequence: spatial edges per frame + temporal chains."""
    n_frames, n_lm = len(unary_all), model.n_landmarks
    unary = [u for frame in unary_all for u in frame]
    spatial = model.edges
    edges = [spatial + f * n_lm for f in range(n_frames)]
    temporal = np.stack([np.arange(n_lm), np.arange(n_lm) + n_lm], 1)
    edges += [temporal + f * n_lm for f in range(n_frames - 1)]
    edges = np.concatenate(edges)
    n_spatial = n_frames * len(spatial)

    def pairwise(k: int) -> np.ndarray:
        if k < n_spatial:
            return pair_all[k // len(spatial)][k % len(spatial)]
        f, j = divmod(k - n_spatial, n_lm)
        return model.temporal_log_potential(j, pos_all[f][j], pos_all[f + 1][j])

    res = max_product_bp(unary, edges, pairwise, max_iterations=iterations, damping=damping,
                         tol=tol, dtype=np.float32)
    return (res.labels.reshape(n_frames, n_lm),
            {"iterations": res.iterations, "converged": res.converged, "score": res.score})


def predict_sequence_landmarks(frames: Sequence[Frame], model: LandmarkModel,
                               radius_mm: float = 4.0, seed: int = 0, **options
                               ) -> list[dict[str, np.ndarray]]:
    """Landmarks of every frame of a sequence (thesis §4.1.2), scan coordinates (mm).

    Parameters
    ----------
    frames : sequence of (vertices (m_i, 3), triangles (t_i, 3))
        Scans in temporal order, mm.
    model : LandmarkModel
    radius_mm : float
        Radius of the label sphere around the previous frame's prediction.
    seed : int
    **options
        Further keywords of :func:`track_sequence_landmarks`.

    Returns
    -------
    list of dict str -> ndarray (3,)
        One dict per frame, landmark name -> position.

    Examples
    --------
    >>> model = LandmarkModel.load("landmarks.npz")              # doctest: +SKIP
    >>> lms = predict_sequence_landmarks([(v0, t0), (v1, t1)], model)   # doctest: +SKIP
    >>> lms[1]["nose_tip"]                                        # doctest: +SKIP
    array([ 1.2, -3.4, 98.7])
    """
    return track_sequence_landmarks(frames, model, radius_mm, seed, **options).landmarks


def landmark_errors(predicted: Mapping[str, np.ndarray], truth: Mapping[str, np.ndarray],
                    threshold_mm: float = 5.0) -> dict:
    """Euclidean errors of predicted landmarks against ground truth, mm.

    Parameters
    ----------
    predicted, truth : dict str -> ndarray (3,)
        Landmark positions in the same frame, mm. Only names in both are compared.
    threshold_mm : float
        A frame is a success when every compared landmark is within this distance.

    Returns
    -------
    dict
        ``per_landmark`` (name -> error mm), ``mean``, ``median``, ``max`` (mm), ``success``
        (bool) and ``missing`` (names of ``truth`` without a prediction).
    """
    names = [k for k in truth if k in predicted]
    if not names:
        raise FacespaceError("no landmark names in common between prediction and ground truth")
    err = {k: float(np.linalg.norm(np.asarray(predicted[k], float)
                                   - np.asarray(truth[k], float))) for k in names}
    vals = np.array(list(err.values()))
    return {"per_landmark": err, "mean": float(vals.mean()), "median": float(np.median(vals)),
            "max": float(vals.max()), "success": bool((vals <= threshold_mm).all()),
            "missing": [k for k in truth if k not in predicted]}
