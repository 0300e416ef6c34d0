"""Landmark prediction for motion sequences with a Markov random field (thesis §4.1.2).

Given scans ``s_1, …, s_F`` of a face in motion and a trained
:class:`~facespace.landmarks.model.LandmarkModel`, :func:`track_sequence_landmarks`

1. **aligns** the first frame to the model's mean face with spin-image correspondences and
   RANSAC (Johnson & Hebert 1999, thesis Fig. 4.3;
   :func:`facespace.geometry.spin_images.align_by_spin_images`), refined by trimmed rigid
   point-to-plane ICP of the whole mean face onto the scan (optionally with a uniform scale as
   well, ``estimate_scale``: off by default, since the model's canonical frame keeps each
   face's size and the point-distribution model carries it; an upper-face scale of a small
   face then stretched the lower face's landmarks by 10 % and more). facespace runs the
   spin-image alignment with three seeds, two RANSAC hypotheses each, and keeps the one that
   puts the mean face clearly closest to the scan: RANSAC's single best matched 2 of 72
   validation first frames upside down or 20 mm off, the restarts none
   (``benchmarks/validate_defaults.py alignment``). Every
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
  the crop boundary under the chin), and always for the landmarks named in ``prior_only`` —
  by default **every landmark**: on 72 validation sequences of 12 people (first three frames)
  the fitted PDM's landmarks were within 5 mm together in 62.0 % of the frames against 53.7 %
  for the MRF's scan vertices (which had the fitted PDM in their potentials and kept it for the
  chin and outer brows, :data:`WEAK_LANDMARKS`), 66.7 % with ten PDM iterations per frame
  instead of five, 68.5 % with twenty (``benchmarks/validate_defaults.py landmarks --grid
  prior-all`` and ``--grid prior-more``); on 72 ten-frame validation sequences 80.8 % with
  thirty iterations and 90 % of the matches kept (``--grid pdm-fit-more``). The MRF is then
  skipped (the same landmarks; ``mrf=True`` runs it), and its picks are one argument away
  (``prior_only="weak"`` or ``"none"``).

The graph, the potentials' form and the (loopy, exact on trees) max-product propagation are
unchanged (measurements: BENCHMARKS.md, faces in motion).

Node potentials use the Gaussian's Mahalanobis distance truncated at ``max_mahalanobis`` (robust
to a descriptor that differs on scans from the registered training faces). All potentials are
evaluated in the model's canonical frame (each frame's scan → model pose), so edge vectors and
temporal displacements do not see the head motion. Labels are scan vertices; predicted
landmarks are returned in scan coordinates (mm).
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
from scipy.spatial import cKDTree

from .._threads import single_threaded
from ..errors import FacespaceError
from ..geometry.mesh import boundary_vertex_mask, vertex_normals
from ..geometry.rigid import RigidTransform, icp_point_to_plane
from .alignment import align_first_frame, mean_face_points
from .bp import BPResult, max_product_bp
from .labels import (
    first_frame_labels,
    frame_potentials,
    patch_descriptors,
    sphere_labels,
    union_sphere_labels,
)
from .model import LandmarkModel
from .shape_prior import ModelFrameTree, PDMState, fit_shape_prior

Frame = tuple[np.ndarray, np.ndarray]


#: Named settings of :func:`track_sequence_landmarks`: ``"thesis"`` is the thesis's method
#: (§4.1.2: spin-image alignment refined rigidly, label sets by descriptor alone, the MRF
#: without facespace's shape prior or robust node term); ``"default"`` is facespace's
#: (the function's defaults, chosen on validation sequences).
TRACKING_PRESETS: dict[str, dict] = {
    "default": {},
    "thesis": {"shape_prior": False, "estimate_scale": False, "prior_radius_mm": 0.0,
               "alignment_restarts": 1, "alignment_hypotheses": 1, "prior_only": (),
               "alignment_fallback_restarts": 0,
               "refine_first_frame": False, "max_mahalanobis": float("inf")},
}


#: Landmarks whose curvature descriptors are weak (the pogonion slides along the chin, the outer
#: brows lie in the eyebrows' holes; on the test sequences the chin was found less often where
#: the scanner saw it than where it was extrapolated): the previous default of ``prior_only``
#: (now every landmark), kept for returning the MRF's picks for the others.
WEAK_LANDMARKS: tuple[str, ...] = ("chin", "right_brow_outer", "left_brow_outer")

#: Names of ``prior_only`` sets (the command's ``--prior-only``): ``"all"`` every landmark
#: (the default), ``"weak"`` :data:`WEAK_LANDMARKS`, ``"none"`` the MRF's scan vertex for each.
PRIOR_ONLY_SETS: dict[str, tuple[str, ...] | None] = {"all": None, "weak": WEAK_LANDMARKS,
                                                       "none": ()}


def prior_only_names(prior_only: Sequence[str] | str | None,
                     names: Sequence[str]) -> list[str]:
    """The landmarks ``prior_only`` selects among the model's ``names``: a name of
    :data:`PRIOR_ONLY_SETS`, landmark names, or ``None`` (every landmark)."""
    if isinstance(prior_only, str):
        if prior_only not in PRIOR_ONLY_SETS:
            raise FacespaceError(f"unknown prior_only set {prior_only!r} (choose from "
                                 f"{', '.join(PRIOR_ONLY_SETS)}, or name landmarks)")
        prior_only = PRIOR_ONLY_SETS[prior_only]
    chosen = list(names) if prior_only is None else list(prior_only)
    unknown = sorted(set(chosen) - set(names))
    if unknown:
        raise FacespaceError(f"prior_only names landmarks the model does not have: "
                             f"{', '.join(unknown)}")
    return chosen


def tracking_options(preset: str | None = None, **options) -> dict:
    """Keywords of :func:`track_sequence_landmarks` for ``preset`` (a name of
    :data:`TRACKING_PRESETS`; ``None`` = ``"default"``), explicit ``options`` taking precedence.
    """
    name = "default" if preset is None else preset
    if name not in TRACKING_PRESETS:
        raise FacespaceError(f"unknown landmark tracking preset {name!r} (choose from "
                             f"{', '.join(TRACKING_PRESETS)})")
    return {**TRACKING_PRESETS[name], **options}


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
                             estimate_scale: bool = False, alignment_restarts: int = 3,
                             alignment_hypotheses: int = 2,
                             alignment_margin_mm: float = 0.2,
                             alignment_fallback_restarts: int = 6,
                             shape_prior: bool = True, prior_sigma_mm: float = 1.0,
                             max_prior_mahalanobis: float = 4.0, pdm_iterations: int = 30,
                             pdm_first_iterations: int = 30, pdm_noise_mm: float = 2.5,
                             pdm_trim: float = 0.9,
                             pdm_points: int = 1000, pdm_reject_boundary: bool = False,
                             pdm_max_distance_mm: float = 6.0,
                             conditional_edges: bool = True, extrapolate_mm: float = 1.5,
                             prior_only: Sequence[str] | str | None = None,
                             mrf: bool | None = None,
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
        Let the first frame's ICP estimate a uniform scale as well; the later frames keep that
        scale. Off by default: the training faces are aligned without scale, so the canonical
        frame and the PDM keep each face's size (on validation sequences the scale estimate
        lowered the success rate from 87 % to 66 %; ``benchmarks/validate_defaults.py
        landmarks``).
    alignment_restarts, alignment_hypotheses : int
        Independent spin-image alignments of the first frame (seeds ``seed`` …) and the
        alternatives each gives (sequential RANSAC); every alternative is refined by ICP and
        the one that puts the mean face closest to the scan wins, if by more than
        ``alignment_margin_mm`` (mm) over the first seed's best (facespace; the thesis takes
        RANSAC's single best, ``1`` and ``1``). A single run matched a face upside down in
        some sequences (:func:`~facespace.landmarks.alignment.align_first_frame`).
    alignment_fallback_restarts : int
        Further seeds tried, one at a time, where all ``alignment_restarts`` fail (thesis: 0,
        the sequence then has no landmarks).
    alignment_margin_mm : float
        0.0 and 0.2 tie on validation (no failure in 72 first frames); with 0 a face of
        another size than the mean's took a pose 7 mm off whose residual was 0.08 mm lower.
    shape_prior : bool
        Use the model's point-distribution model (when it has one) as a shape prior: fit it to
        every frame and add the Gaussian prior term around its landmarks to the node potentials,
        and centre the label sets on the fitted landmarks as well (facespace improvement).
    prior_sigma_mm, max_prior_mahalanobis : float
        Standard deviation (mm) of the shape prior's node term and its truncation (in σ).
    pdm_iterations, pdm_first_iterations : int
        ICP iterations of the PDM fit per frame (warm-started from the previous frame), and for
        the first frame (on 72 three-frame validation sequences 20: 68.5 % success, 10:
        66.7 %, 5: 62.0 %, ``--grid prior-all`` and ``--grid prior-more``; on 72 ten-frame
        ones, with ``pdm_trim`` 0.9, 30: 80.8 %, 20: 79.9 %, ``--grid pdm-fit-more``).
    pdm_noise_mm : float
        Noise level σ_n of the PDM fit (weighs the data against the PCA prior), mm; chosen on
        validation sequences (``benchmarks/validate_defaults.py landmarks``: 2.5 mm gave 88 %
        of the frames with every landmark within 5 mm, 1 mm 71 %, 0.5 mm 61 %, 4 mm 84 %).
    pdm_trim : float
        Fraction of the PDM fit's closest matches kept per iteration (the rest are taken for
        outliers: holes, hair, the crop boundary); 0.9: 79.9 % success on 72 ten-frame
        validation sequences, 0.85: 77.8 % (``--grid pdm-fit``; 0.95 and 1.0 were no better
        on three-frame ones).
    pdm_points : int
        Most PDM vertices (landmarks plus an even subsample) used by the fit.
    pdm_max_distance_mm : float
        The PDM fit's matches farther than this are dropped, mm.
    pdm_reject_boundary : bool
        Drop the PDM fit's matches to scan vertices on the scan's border or a hole's rim. Off:
        on 12 validation sequences × 40 frames 52.7 % success with it (the chin, whose matches
        lie on the crop border below it, 54 %), 94.2 % with it and ``pdm_trim`` 0.95, 99.8 %
        without (``benchmarks/validate_defaults.py landmarks --grid boundary``).
    conditional_edges : bool
        With the shape prior, centre each edge Gaussian on the fitted PDM's edge vector (this
        person, this expression) instead of the population mean, which pulls weak landmarks
        towards the mean face shape.
    extrapolate_mm : float
        With the shape prior: where the fitted PDM landmark is farther than this from every scan
        vertex (the landmark lies in a hole or beyond the scan's crop), the PDM landmark is
        returned instead of a scan vertex (``LandmarkTrack.extrapolated``); ``inf`` disables.
    prior_only : sequence of str, str, optional
        With the shape prior: landmarks always returned at the fitted PDM's position (marked
        extrapolated) instead of the MRF's scan vertex; their names or a set of
        :data:`PRIOR_ONLY_SETS` (``"all"``, ``"weak"``, ``"none"``). Default (``None``): every
        landmark —
        on 72 validation first frames of 12 people 62.0 % success against 53.7 % with
        :data:`WEAK_LANDMARKS` alone (the previous default), 52.8 % with the chin alone and
        51.9 % with none (``benchmarks/validate_defaults.py landmarks --grid prior-only`` and
        ``--grid prior-all``); ``()`` for none.
    mrf : bool, optional
        Run the MRF (label sets, descriptors, the per-frame and sequence-wide propagation).
        Default (``None``): only where some landmark is returned from it, i.e. not when the
        shape prior returns every landmark (``prior_only`` all, the default) — the landmarks are
        the same, in a fraction of the time; ``True`` runs it anyway (``label_sets``,
        ``frame_landmarks`` and ``vertices`` then hold its picks). Without it each frame's
        label set is the scan vertex closest to the fitted PDM landmark.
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
    if not pdm_noise_mm > 0 or not prior_sigma_mm > 0:
        raise FacespaceError("pdm_noise_mm and prior_sigma_mm must be positive lengths")
    prior_only = prior_only_names(prior_only, model.names)
    use_pdm = bool(shape_prior and model.has_pdm)
    all_prior = use_pdm and set(prior_only) == set(model.names)
    run_mrf = (not all_prior) if mrf is None else bool(mrf)
    if not run_mrf and not all_prior:
        raise FacespaceError("mrf=False needs every landmark from the shape prior "
                             "(shape_prior on, a model with a PDM, prior_only all)")
    if not 0 < pdm_trim <= 1:
        raise FacespaceError(f"pdm_trim must be in (0, 1], got {pdm_trim}")
    if min_labels < 1 or max_labels < 1 or max_labels_per_frame < 1:
        raise FacespaceError("label set sizes must be at least 1")
    if alignment_restarts < 1 or alignment_hypotheses < 1:
        raise FacespaceError(f"alignment restarts and hypotheses must be at least 1, got "
                             f"{alignment_restarts} and {alignment_hypotheses}")
    t_start = time.perf_counter()
    secs = {"alignment": 0.0, "labels": 0.0, "frame_bp": 0.0, "sequence_bp": 0.0}
    rng = np.random.default_rng(seed)
    n_frames, n_lm = len(frames), model.n_landmarks
    face_src = mean_face_points(model, icp_points)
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
    pdm_state = PDMState(np.zeros(len(model.pdm_sdev))) if use_pdm else None
    priors: list[np.ndarray] = []                  # fitted PDM landmarks, scan frame
    prior_gap = np.zeros((n_frames, n_lm))         # their distance to the scan, mm
    for f, frame in enumerate(frames):
        v, t = _check_frame(f, frame)
        t0 = time.perf_counter()
        tree = cKDTree(v, balanced_tree=False, compact_nodes=False)   # fast to build
        normals = vertex_normals(v, t)
        try:
            if f == 0:
                to_scan = align_first_frame(v, t, normals, tree, model, face_src,
                                             initial_pose, seed, icp_iterations,
                                             estimate_scale, alignment_restarts,
                                             alignment_hypotheses,
                                             margin_mm=alignment_margin_mm,
                                             fallback_restarts=alignment_fallback_restarts)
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
            prior = fit_shape_prior(model, ModelFrameTree(tree, pos_model, to_scan),
                             to_model.apply_vectors(normals), pdm_state,
                             pdm_first_iterations if f == 0 else pdm_iterations, pdm_noise_mm,
                             pdm_points, trim=pdm_trim, max_distance_mm=pdm_max_distance_mm,
                             boundary=boundary_vertex_mask(len(v), t) if pdm_reject_boundary
                             else None)
            priors.append(to_scan.apply(prior))
            prior_gap[f] = tree.query(priors[-1])[0]
            secs["shape_prior"] = secs.get("shape_prior", 0.0) + time.perf_counter() - tp
            t1 = time.perf_counter()

        def solve(labels: list[np.ndarray], desc: np.ndarray, pos_model: np.ndarray):
            ta = time.perf_counter()
            unary, pair = frame_potentials(model, labels, pos_model, desc, max_mahalanobis,
                                            prior, prior_sigma_mm, max_prior_mahalanobis,
                                            conditional_edges)
            tb = time.perf_counter()
            res: BPResult = max_product_bp(unary, model.edges, pair,
                                           max_iterations=bp_iterations, damping=damping,
                                           tol=bp_tol, dtype=np.float32)
            secs["labels"] += tb - ta
            secs["frame_bp"] += time.perf_counter() - tb
            return unary, pair, res

        if f == 0:
            # later frames are aligned to this frame's rigid part (same person: no bias from
            # the mean face's shape, no drift)
            near = rigid_tree.query(pos_model, distance_upper_bound=3.0)[0] < 3.0
            reference = pos_model[near][::max(1, int(near.sum()) // max(icp_points, 1))]
        if not run_mrf:
            # every landmark is the fitted PDM's: its closest scan vertex stands for the label
            labels = [np.array([i]) for i in tree.query(priors[-1])[1]]
            unary, pair, chosen = None, None, np.zeros(n_lm, np.int64)
        # -- label sets and per-frame belief propagation (no temporal edges) ----------------
        elif f == 0:
            centres = to_scan.apply(model.mean_landmarks if prior is None else prior)
            desc = patch_descriptors(v, t, tree, centres, search_radius_mm + radius_mm,
                                      model.smoothing_mm)      # (+ the refinement's spheres)
            labels = [first_frame_labels(model, j, centres[j], tree, desc, search_radius_mm,
                                    prior_radius_mm, min_labels, max_labels, rng)
                      for j in range(n_lm)]
            secs["labels"] += time.perf_counter() - t1
            unary, pair, res = solve(labels, desc, pos_model)
            if refine_first_frame:
                centres = np.stack([v[labels[j][res.labels[j]]] for j in range(n_lm)])
                labels = [sphere_labels(centres[j], tree, radius_mm, max_labels_per_frame)
                          for j in range(n_lm)]
                unary, pair, res = solve(labels, desc, pos_model)
            chosen = res.labels
        else:
            centres = to_scan.apply(prev_model)
            if prior is None:
                sets = [[c] for c in centres]
            else:
                pc = to_scan.apply(prior)
                far = np.linalg.norm(pc - centres, axis=1) > 0.5
                sets = [[centres[j], pc[j]] if far[j] else [centres[j]] for j in range(n_lm)]
                centres = np.concatenate([centres, pc[far]])
            desc = patch_descriptors(v, t, tree, centres, radius_mm, model.smoothing_mm)
            labels = [union_sphere_labels(sets[j], tree, radius_mm, max_labels_per_frame)
                      for j in range(n_lm)]
            secs["labels"] += time.perf_counter() - t1
            unary, pair, res = solve(labels, desc, pos_model)
            chosen = res.labels
        poses.append(to_model)
        frame_choice[f] = chosen
        prev_model = np.stack([pos_model[labels[j][chosen[j]]] for j in range(n_lm)])
        labels_all.append(labels)
        unary_all.append(unary)
        pair_all.append(pair)
        pos_all.append([pos_model[ids] for ids in labels])
        scan_pos.append([v[ids] for ids in labels])
        if progress:
            progress(f + 1, n_frames + (1 if temporal and n_frames > 1 and run_mrf else 0))

    extrapolated = prior_gap > extrapolate_mm if use_pdm else np.zeros((n_frames, n_lm), bool)
    if use_pdm:
        extrapolated[:, [model.names.index(n) for n in prior_only]] = True

    def as_dicts(choice: np.ndarray) -> list[dict[str, np.ndarray]]:
        return [{name: (priors[f][j] if extrapolated[f, j] else scan_pos[f][j][choice[f, j]]
                        ).copy() for j, name in enumerate(model.names)}
                for f in range(n_frames)]

    frame_lm = as_dicts(frame_choice)
    choice = frame_choice
    seq_info = {"iterations": 0, "converged": None, "score": None}
    if temporal and n_frames > 1 and run_mrf:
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


__all__ = ["LandmarkTrack", "predict_sequence_landmarks", "track_sequence_landmarks"]
