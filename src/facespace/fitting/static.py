"""Fitting a multilinear model to one scan (thesis §4.2.1, §4.3.1 with F = 1; author's tool).

Steps: similarity from landmarks (default: the rigid set) and one point-to-plane ICP step bring
the scan into model space; then an ICP-style loop alternates (1) correspondences from the
current fit to the scan (kd-tree built once; 10 mm / 45° / boundary gates; point-to-plane
projected targets), (2) a rigid refinement of the scan pose on those pairs and (3) L-BFGS-B over
the identity and expression coefficients minimising ``E_D + w_L E_L`` inside the box prior
``w̄ ± c/√d`` around the mean coefficients.

For fixed correspondences every term is quadratic in ``z = w2 ⊗ w3`` (and the pose step), so
each iteration merges the data, landmark, tangential and prior terms into one quadratic form
(:class:`~facespace.fitting.energies.QuadraticForm`, assembled from the model's vertex-major
tensor and stored Gram matrix) and runs L-BFGS-B on variables scaled by that form's
Gauss-Newton diagonal (``x = D^{-1/2} y``, the box scaled alike), where it reaches its
projected-gradient tolerance (on the unscaled gradient: ``pgtol``, looser ``coarse_pgtol`` in
the coarse iterations) in some tens to a hundred and fifty evaluations per iteration instead
of stopping at the evaluation cap (:attr:`FitResult.evaluations_per_call`).

Departures from the author's tool, each an option: from the third iteration the pose is
optimised *jointly* with the coefficients (six linearised rigid unknowns inside the same
quadratic form, :class:`~facespace.fitting.energies.JointPoseQuadraticTerm`; ``joint_pose``),
which removed most of the 1-3° pose error that noisy landmarks leave; the landmark term
(weight 2 in the first iteration, as the author's tool) stays on with weight 0.2 afterwards
(``landmark_weight_later``; thesis 0), which reduces tangential sliding; it weights each
landmark's residual by the inverse of its covariance — the annotation uncertainty along its
contour, across it and along the normal (:data:`~facespace.data.landmarks.ANNOTATION_NOISE`)
plus the model's own error at a landmark, σ_m = 2 mm (``landmark_covariance="annotation"``,
:func:`landmark_directions`; the thesis: ``"isotropic"``), so jaw-line, chin and eyebrow
points, whose position along their contour an annotator cannot fix, guide the fit across
their contour and not along it; and it is a sum in which each landmark counts ``w/18``
(``landmark_reference_count = 18``; the thesis's Eq. 4.4 averages, ``w/L``), so 86 landmarks
guide the fit more than 18 (issue #11; on validation people 1.36 → 1.32 × the vertex oracle
for a training person with 68 + named landmarks, 1.64 → 1.52 × with the 18 named, 1.19 →
1.14 × for an unseen one with 68 + named); the data term is
point-to-plane with a pull to the projected targets (``tangential_weight``, 0.1; ``None`` =
the author's projected-target form). The coefficients live in a ±2σ box (thesis ±1σ) with a
weak Gaussian (Mahalanobis) prior of weight 0.1 per mode (thesis: the box only). All chosen on
validation people of the calibrated world (``benchmarks/validate_defaults.py static``, issue
#11; on the old world 0.05 / 0.03 with the thesis's box and no prior). A symmetric data term is
one option away: ``scan_to_model_weight`` adds the scan-to-model half
(:func:`scan_to_model_term`; each of a fixed subset of scan points pulls its nearest model
vertex onto its tangent plane), off by default (it measured worse on validation people). Multi-resolution: 4 iterations on about 10 %
of the template vertices, then 3 on all.
"""
from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from .._threads import single_threaded
from ..errors import FacespaceError, check_numbers
from ..data.landmarks import annotation_frames, documented_noise
from ..geometry.mesh import vertex_normals
from ..geometry.rigid import (
    RigidTransform,
    icp_point_to_plane,
    rotation_matrix,
    similarity_from_points,
)
from ..models.multilinear import MultilinearModel
from .correspondences import ScanSurface
from .energies import (
    BilinearQuadraticTerm,
    GaussianPriorTerm,
    JointPoseQuadraticTerm,
    MultilinearRows,
    QuadraticForm,
)
from .evaluation import error_summary
from .optimize import minimize_lbfgsb
from .result import FitResult
from .scan import prepare_surface


@dataclass(frozen=True)
class FitOptions:
    """Parameters of :func:`fit_multilinear_to_scan`.

    Defaults are the thesis's / author's tool's except where commented "facespace" (the joint
    pose, the later landmark weight, the tangential weight; see the module docstring).
    Distances in mm, angles in degrees; ``max_evaluations``, ``factr`` and ``pgtol`` are the
    limits of each L-BFGS-B call (``pgtol`` on each component of the projected gradient w.r.t.
    the coefficients and pose unknowns, whatever the scaling the optimiser runs on);
    ``coarse_pgtol`` replaces ``pgtol`` in the coarse iterations, whose solutions only steer the
    next correspondences (converging them as tightly costs about a third more evaluations
    and changes no error on the benchmark scans).
    """

    coarse_iterations: int = 4
    fine_iterations: int = 3
    coarse_fraction: float = 0.1
    landmark_weight: float = 2.0
    landmark_iterations: int = 1
    landmark_weight_later: float = 0.2   # facespace: a weak landmark term afterwards (thesis 0)
    box_identity: float = 2.0            # c2 (thesis 1; chosen on validation, issue #11)
    box_expression: float = 2.0          # c3 (thesis 1)
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True
    max_evaluations: int = 200
    factr: float = 1e3
    pgtol: float = 1e-3
    coarse_pgtol: float = 0.05           # facespace: the coarse iterations only steer
    estimate_scale: bool = False
    rigid_refinement: bool = True
    rigid_regions: tuple[str, ...] = ()      # template regions for the pose update; () = all
    rigid_from_iteration: int = 2
    joint_pose: bool = True               # facespace: optimise pose with shape (else alternate)
    landmark_names: tuple[str, ...] | None = None
    tangential_weight: float | None = 0.1    # facespace (None: the author's point-to-point)
    prior_identity: float = 0.1           # facespace: Gaussian prior weights (thesis: box only)
    prior_expression: float = 0.1
    scan_to_model_weight: float = 0.0     # facespace: symmetric data term, point-to-plane mode
    scan_to_model_points: int = 4000      # scan points of that term (a fixed random subset)
    landmark_covariance: str = "annotation"  # facespace: each landmark's uncertainty (thesis:
    #                                          "isotropic", every landmark alike)
    landmark_model_sd_mm: float = 2.0     # the model's own error at a landmark (with "annotation")
    landmark_reference_count: int = 18    # facespace: E_L = (w/L₀)·Σ_l (each landmark w/18);
    #                                       0: the thesis's mean (w/L)·Σ_l

    def __post_init__(self) -> None:
        check_numbers(self, nonnegative=(  # options check themselves when built
            "box_identity", "box_expression", "coarse_iterations", "fine_iterations",
            "landmark_weight", "landmark_iterations", "landmark_weight_later",
            "rigid_from_iteration", "tangential_weight", "prior_identity", "prior_expression",
            "scan_to_model_weight", "landmark_reference_count"),
        positive=("scan_to_model_points", "landmark_model_sd_mm",
            "coarse_fraction", "max_distance_mm", "max_angle_deg", "max_evaluations", "factr",
            "pgtol", "coarse_pgtol"))
        if self.coarse_iterations + self.fine_iterations < 1:
            raise FacespaceError("a fit needs at least one iteration (coarse or fine)")
        if self.landmark_covariance not in ("isotropic", "annotation"):
            raise FacespaceError(f"landmark_covariance must be 'isotropic' or 'annotation', not "
                                 f"{str(self.landmark_covariance)[:40]!r}")


def subsample_vertices(points: np.ndarray, fraction: float) -> np.ndarray:
    """About ``fraction`` of the points (n, 3), spread evenly: the first point of each
    occupied cell of a voxel grid whose cell size is adapted to the fraction; sorted indices
    (k,)."""
    p = np.asarray(points, float)
    if fraction >= 1:
        return np.arange(len(p))
    ext = np.ptp(p, axis=0).prod() / max(len(p) * fraction, 1)
    cell = max(ext ** (1 / 3) * 0.6, 1e-6)
    for _ in range(20):
        # one integer key per cell (lexicographic in the cell indices), first point of each
        keys = np.floor(p / cell).astype(np.int64)
        keys -= keys.min(axis=0)
        span = keys.max(axis=0) + 1
        _, first = np.unique((keys[:, 0] * span[1] + keys[:, 1]) * span[2] + keys[:, 2],
                             return_index=True)
        if len(first) > len(p) * fraction * 1.15:
            cell *= 1.1
        elif len(first) < len(p) * fraction * 0.85:
            cell /= 1.1
        else:
            break
    return np.sort(first)


def gauss_newton_scale(form: QuadraticForm, x: np.ndarray) -> np.ndarray:
    """``√D``, ``D`` the Gauss-Newton diagonal of ``form`` at ``x`` (len(x),), floored at
    1e-12 of its largest entry: the variable scaling ``y = √D · x`` of the fit's L-BFGS-B."""
    d = form.gauss_newton_diagonal(x)
    top = float(d.max()) if len(d) else 0.0
    if not top > 0:
        return np.ones(len(x))
    return np.sqrt(np.maximum(d, 1e-12 * top))


def rigid_plane_step(points: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
                     weights: np.ndarray | None = None) -> RigidTransform:
    """The linearised rigid motion that moves ``points`` (k, 3) onto the tangent planes of the
    model at ``model_points`` with ``model_normals`` (least squares, Chen & Medioni 1992).

    ``weights`` (k,), optional, weigh the squared plane distances (a point-to-point pair is
    three rows with the coordinate axes as normals)."""
    r = ((points - model_points) * model_normals).sum(1)
    a = np.hstack([np.cross(points, model_normals), model_normals])
    if weights is not None:
        sw = np.sqrt(np.asarray(weights, float))
        a, r = a * sw[:, None], r * sw
    sol = np.linalg.lstsq(a, -r, rcond=None)[0]
    return RigidTransform(rotation_matrix(sol[:3]), sol[3:])


def landmark_directions(face: np.ndarray, template, names: tuple[str, ...],
                        model_sd_mm: float = 1.0) -> np.ndarray:
    """Weighted residual directions of an anisotropic landmark term, (L, 3, 3).

    A landmark's residual ``r = f − q`` (model point minus annotation, mm) is weighted by
    ``Σ_j s_j (r·v_j)²`` over its local frame ``v_j`` (along its contour, across it, the normal;
    :func:`~facespace.data.landmarks.annotation_frames` on ``face``) with
    ``s_j = σ_m² / (σ_j² + σ_m²)``: ``σ_j`` the annotation's standard deviation in that direction
    (:data:`~facespace.data.landmarks.ANNOTATION_NOISE`) and ``σ_m`` (``model_sd_mm``) the
    model's own error at the landmark, so the weights are the inverse of the residual's
    covariance, scaled to 1 for a landmark annotated without error. A jaw-line point (3 mm
    along the contour) counts about a tenth along the jaw and fully along the normal; an eye
    corner nearly fully in every direction. Row ``j`` of entry ``l`` is ``√s_j v_j``. A name
    without a documented uncertainty (a landmark of one's own template) gets the unit axes,
    i.e. the isotropic term.
    """
    names = tuple(names)
    known = documented_noise(names)
    out = np.tile(np.eye(3), (len(names), 1, 1))
    if known:
        frames, sds = annotation_frames(face, template, tuple(names[k] for k in known))
        s = model_sd_mm ** 2 / (sds ** 2 + model_sd_mm ** 2)
        out[known] = frames * np.sqrt(s)[:, :, None]
    return out


def landmark_term(term, model: MultilinearModel, indices: np.ndarray, targets: np.ndarray,
                  weight: float, directions: np.ndarray | None = None):
    """The landmark energy as a quadratic term of the fit: ``(w/L) Σ_l ‖f_l − q_l‖²`` or, with
    ``directions`` (L, 3, 3) from :func:`landmark_directions`,
    ``(w/L) Σ_l Σ_j ((f_l − q_l)·d_lj)²``.

    ``term`` is :class:`~facespace.fitting.energies.BilinearQuadraticTerm.point_plane` or
    :class:`~facespace.fitting.energies.JointPoseQuadraticTerm`; ``indices`` (L,) the model
    vertices, ``targets`` (L, 3) the annotated points in the model frame, mm.
    """
    idx = np.asarray(indices)
    if directions is None:
        rows = MultilinearRows.of_model(model, idx)
        return term(rows, np.ones(len(idx), bool), targets, None, None, 1.0, weight, "landmarks")
    # one plane-type residual per direction (the directions carry their weights): 3L rows,
    # so the weight is tripled to keep the 1/L normalisation of the isotropic term
    rows = MultilinearRows.of_model(model, np.repeat(idx, 3))
    return term(rows, np.ones(3 * len(idx), bool), np.repeat(targets, 3, axis=0),
                np.asarray(directions).reshape(-1, 3), None, 0.0, 3.0 * weight, "landmarks")


def scan_sample(surface: ScanSurface, count: int, seed: int = 0) -> np.ndarray:
    """Indices of at most ``count`` scan points off the scan's boundary (a fixed random subset,
    sorted): the points of the scan-to-model term."""
    inner = np.flatnonzero(~surface.boundary)
    if len(inner) > count:
        inner = np.sort(np.random.default_rng(seed).choice(inner, count, replace=False))
    return inner


def scan_to_model_term(term, model: MultilinearModel, face: np.ndarray, normals: np.ndarray,
                       vertices: np.ndarray, points: np.ndarray, point_normals: np.ndarray,
                       excluded: np.ndarray, max_distance_mm: float, max_angle_deg: float,
                       weight: float):
    """The scan-to-model half of a symmetric data term: each scan point pulls the model
    vertex nearest to it onto its tangent plane, ``(1/k) Σ_j ((f_v(j) − q_j)·n_j)²``.

    The model-to-scan term alone lets the fit leave scan regions uncovered (a face that is
    too narrow or slid sideways has nothing pulling it back); this is the reverse direction of
    the usual symmetric ICP distance (e.g. Chen & Medioni 1992 use one direction; the
    symmetric form is the standard scan-to-mesh plus mesh-to-scan error of face-model
    fitting). Point-to-plane only: the nearest *vertex* is a point of the model's sampling,
    so a pull along the plane would pull the sampling towards the scan's.

    Parameters
    ----------
    term : BilinearQuadraticTerm.point_plane or JointPoseQuadraticTerm
        The term type of the iteration (with the joint pose the scan points move with it).
    model : MultilinearModel
    face, normals : ndarray, shape (n, 3)
        The current fit and its vertex normals (exact at ``vertices``), model frame, mm.
    vertices : ndarray of int, shape (k,)
        The model vertices of this resolution.
    points, point_normals : ndarray, shape (s, 3)
        Scan points and their unit normals in the model frame, mm.
    excluded : ndarray of bool, shape (n,)
        Model vertices that take no scan point (the template's boundary: scan points beyond
        the model's region map there).
    max_distance_mm, max_angle_deg : float
        Gates of a pair.
    weight : float

    Returns
    -------
    The term, or None when fewer than 10 pairs pass the gates.
    """
    d, j = cKDTree(face[vertices]).query(points)
    v = vertices[j]
    ok = ((d <= max_distance_mm) & ~excluded[v]
          & ((normals[v] * point_normals).sum(1) >= np.cos(np.radians(max_angle_deg))))
    if ok.sum() < 10:
        return None
    rows = MultilinearRows.of_model(model, v[ok])
    return term(rows, np.ones(int(ok.sum()), bool), points[ok], point_normals[ok], None, 0.0,
                weight, "scan_to_model")


def align_to_reference(reference: np.ndarray, template, surface: ScanSurface,
                       landmarks: dict[str, np.ndarray], names=None,
                       estimate_scale: bool = False, max_distance: float = 10.0,
                       outlier_mm: float = 20.0
                       ) -> tuple[RigidTransform, tuple[str, ...], list[str]]:
    """Scan -> reference transform: Procrustes on named landmarks (default: the rigid set),
    then one trimmed point-to-plane ICP step of the reference against the scan. Landmarks
    more than ``outlier_mm`` off after the Procrustes step are dropped one by one (with a note);
    if three remain and still disagree, the landmarks are rejected as contradictory.

    ``reference`` (n, 3) is a face in template topology (a model's mean, the template).
    """
    notes = []
    names = [k for k in (names or template.rigid_landmarks) if k in landmarks]
    if len(names) < 3:
        names = [k for k in landmarks if k in template.landmarks or k.startswith("mp68_")]
    if len(names) < 3:
        raise FacespaceError(f"need at least 3 known landmarks for the initial alignment, got "
                             f"{len(names)} ({', '.join(landmarks) or 'none'})")
    names = list(names)
    while True:
        src = np.array([landmarks[k] for k in names])
        dst = np.asarray(reference)[template.landmark_indices(names)]
        t = similarity_from_points(src, dst, scale=estimate_scale)
        resid = np.linalg.norm(t.apply(src) - dst, axis=1)
        # contradictory landmarks (swapped, misplaced): drop the worst while it is far off
        if resid.max() <= outlier_mm or len(names) <= 3:
            break
        worst = int(resid.argmax())
        notes.append(f"ignored landmark {names[worst]!r}: {resid[worst]:.0f} mm off after "
                     "alignment (contradictory landmarks?)")
        del names[worst]
    if estimate_scale and not 0.7 < t.scale < 1.4:
        raise FacespaceError(f"landmarks imply a scale of {t.scale:.3g} between scan and model: "
                             "contradictory landmarks or wrong units")
    if resid.max() > outlier_mm:
        raise FacespaceError(f"landmarks are contradictory: after alignment "
                             f"{names[int(resid.argmax())]!r} is still {resid.max():.0f} mm off")
    inv = t.inverse()
    try:
        icp = icp_point_to_plane(inv.apply(reference), surface.vertices, surface.normals,
                                 max_iterations=1, trim=0.9, max_distance=max_distance,
                                 tree=surface.tree)
        t = t.compose(icp.transform.inverse())
    except FacespaceError as e:
        notes.append(f"skipped the ICP refinement of the alignment: {e}")
    return t, tuple(names), notes


def align_scan_to_model(model: MultilinearModel, surface: ScanSurface,
                        landmarks: dict[str, np.ndarray], names=None,
                        estimate_scale: bool = False, max_distance: float = 10.0
                        ) -> tuple[RigidTransform, tuple[str, ...], list[str]]:
    """:func:`align_to_reference` with the model's mean face."""
    return align_to_reference(model.reconstruct(model.identity_mean, model.expression_mean),
                              model.template, surface, landmarks, names, estimate_scale,
                              max_distance)


@single_threaded
def fit_multilinear_to_scan(model: MultilinearModel, vertices: np.ndarray,
                            triangles: np.ndarray | None = None,
                            landmarks: dict[str, np.ndarray] | None = None,
                            options: FitOptions | None = None,
                            init: RigidTransform | None = None,
                            start: tuple[np.ndarray, np.ndarray] | None = None,
                            surface: ScanSurface | None = None) -> FitResult:
    """Fit a multilinear model to a scan (mm, any pose); returns the fit in the scan's frame.

    Parameters
    ----------
    model : MultilinearModel
    vertices, triangles : the scan (triangles optional: a point cloud)
    landmarks : dict name -> (3,) mm, in scan coordinates
        Used for the initial alignment (rigid set first) and the landmark term.
    init : RigidTransform, optional
        Scan -> model transform to start from instead of the landmark alignment.
    start : (w2, w3), optional
        Coefficients to start from (default: the mean coefficients), e.g. the previous frame's.
    surface : ScanSurface, optional
        The scan already prepared (kd-tree, normals) by the caller, e.g. a sequence that
        visits each frame several times; ``vertices`` and ``triangles`` are then ignored.
    """
    opt = options or FitOptions()
    t0 = time.perf_counter()
    surface, notes = prepare_surface(vertices, triangles, surface)
    landmarks = dict(landmarks or {})
    tpl = model.template
    mean_face = model.reconstruct(model.identity_mean, model.expression_mean)
    if init is None:
        if not landmarks:
            raise FacespaceError("no landmarks given and no initial pose: cannot align the scan")
        pose, used, n2 = align_to_reference(mean_face, tpl, surface, landmarks,
                                            opt.landmark_names, opt.estimate_scale,
                                            opt.max_distance_mm)
        notes += n2
    else:
        pose, used = init, ()
    lm_names = [k for k in landmarks if k in tpl.landmarks or k.startswith("mp68_")]
    if lm_names:   # the landmark term leaves out landmarks that contradict the alignment
        off = np.linalg.norm(pose.apply(np.array([landmarks[k] for k in lm_names]))
                             - mean_face[tpl.landmark_indices(lm_names)], axis=1)
        lm_names = [k for k, o in zip(lm_names, off) if o <= 20.0]
    lm_idx = tpl.landmark_indices(lm_names) if lm_names else np.zeros(0, int)
    lm_scan = np.array([landmarks[k] for k in lm_names]).reshape(-1, 3)

    m2 = model.n_identity_components
    x = (np.concatenate([model.identity_mean, model.expression_mean]) if start is None
         else np.concatenate([np.asarray(start[0], float), np.asarray(start[1], float)]))
    lo, hi = model.box_bounds(opt.box_identity, opt.box_expression)
    # the model rows of both resolutions, owned by this fit: the full ones are a view of the
    # model's vertex-major tensor with its stored Gram matrix, the coarse ones one gather
    full = MultilinearRows.of_model(model, np.arange(tpl.n_vertices))
    schedule = [(full, tpl.triangles)] * opt.fine_iterations
    if opt.coarse_iterations:
        # with the triangles around the coarse vertices: all that their normals need
        coarse = MultilinearRows.of_model(model, subsample_vertices(mean_face, opt.coarse_fraction))
        around = tpl.triangles[np.isin(tpl.triangles, coarse.vertices).any(axis=1)]
        schedule = [(coarse, around)] * opt.coarse_iterations + schedule
    rigid_region = np.zeros(tpl.n_vertices, bool)
    for r in opt.rigid_regions:
        if r in tpl.region_names:
            rigid_region |= tpl.region_mask(r)
    if not rigid_region.any():
        rigid_region[:] = True
    lm_dirs = (landmark_directions(mean_face, tpl, tuple(lm_names), opt.landmark_model_sd_mm)
               if len(lm_idx) and opt.landmark_covariance == "annotation" else None)
    calls, valid_fraction = [], 0.0
    d2, d3 = model.training_shape
    prior = GaussianPriorTerm(
        np.concatenate([model.identity_mean, model.expression_mean]),
        np.r_[np.full(m2, opt.prior_identity * d2),
              np.full(model.n_expression_components, opt.prior_expression * d3)])
    step_lim = np.r_[np.full(3, np.radians(3.0)), np.full(3, 5.0)]   # pose step per iteration
    s2m = model_boundary = None
    if opt.scan_to_model_weight > 0 and opt.tangential_weight is not None:
        s2m = scan_sample(surface, opt.scan_to_model_points)
        model_boundary = np.zeros(tpl.n_vertices, bool)
        model_boundary[tpl.boundary_vertices] = True
    for it, (rows, triangles) in enumerate(schedule):
        subset = rows.vertices
        face = model.reconstruct(x[:m2], x[m2:])
        normals = vertex_normals(face, triangles)        # exact at ``subset``
        inv = pose.inverse()
        c = surface.correspond(inv.apply(face[subset]), inv.apply_vectors(normals[subset]),
                               opt.max_distance_mm, opt.max_angle_deg, opt.reject_boundary)
        valid_fraction = float(c.valid.mean())
        if c.valid.sum() < 10:
            raise FacespaceError("no scan points within reach of the model (fewer than 10 valid "
                                 "correspondences): check the landmarks, units and pose")
        targets = pose.apply(c.targets)               # model frame
        sel = c.valid
        w_l = opt.landmark_weight if it < opt.landmark_iterations else opt.landmark_weight_later
        if opt.landmark_reference_count > 0:   # each landmark counts w/L₀, however many
            w_l *= len(lm_idx) / opt.landmark_reference_count
        # pose and shape together from the third iteration: 6 more unknowns, bounded per step
        joint = (opt.joint_pose and it >= opt.rigid_from_iteration
                 and opt.tangential_weight is not None)
        if not joint and opt.rigid_refinement and it >= opt.rigid_from_iteration:
            # rigid update of the scan pose: move scan targets onto the model's tangent planes
            # (from the third iteration on: earlier, the pose would absorb the shape misfit)
            use = c.valid & rigid_region[subset]
            if use.sum() < 30:
                use = c.valid
            step = rigid_plane_step(targets[use], face[subset][use], normals[subset][use])
            pose = step.compose(pose)
            targets = step.apply(targets)
        term = JointPoseQuadraticTerm if joint else BilinearQuadraticTerm.point_plane
        if opt.tangential_weight is None:     # the author's projected-target form
            terms = [term(rows, sel, targets[sel], None, None)]
        else:
            terms = [term(rows, sel, pose.apply(surface.vertices[c.index[sel]]),
                          pose.apply_vectors(surface.normals[c.index[sel]]), targets[sel],
                          opt.tangential_weight)]
        if len(lm_idx) and w_l > 0:
            terms.append(landmark_term(term, model, lm_idx, pose.apply(lm_scan), w_l, lm_dirs))
        if s2m is not None:
            t2 = scan_to_model_term(term, model, face, normals, subset,
                                    pose.apply(surface.vertices[s2m]),
                                    pose.apply_vectors(surface.normals[s2m]), model_boundary,
                                    opt.max_distance_mm, opt.max_angle_deg,
                                    opt.scan_to_model_weight)
            if t2 is not None:
                terms.append(t2)
        terms.append(prior)
        # one merged quadratic form per iteration, solved in variables scaled by its
        # Gauss-Newton diagonal (unit curvatures: L-BFGS-B converges before its cap)
        form = QuadraticForm.merge(terms, m2, model.n_expression_components)
        x0, bounds = x, (lo, hi)
        if joint:
            x0, bounds = np.r_[x, np.zeros(6)], (np.r_[lo, -step_lim], np.r_[hi, step_lim])
        pgtol = opt.coarse_pgtol if it < opt.coarse_iterations else opt.pgtol
        res = minimize_lbfgsb(form, x0, bounds, opt.max_evaluations, opt.factr, pgtol,
                              scale=gauss_newton_scale(form, np.clip(x0, *bounds)))
        calls.append(res.evaluations)
        x = res.x[: len(x)]
        if joint:
            xi = res.x[len(x):]
            pose = RigidTransform(rotation_matrix(xi[:3]), xi[3:]).compose(pose)
    w2, w3 = x[: model.n_identity_components], x[model.n_identity_components:]
    face = model.reconstruct(w2, w3)
    fit_scan = pose.inverse().apply(face)
    d, _ = surface.tree.query(fit_scan, workers=-1)
    for n_ in notes:
        warnings.warn(n_, stacklevel=2)
    return FitResult(w2, w3, fit_scan, face, pose, len(schedule), sum(calls),
                     time.perf_counter() - t0, valid_fraction, error_summary(d), used, notes,
                     residuals=d, evaluations_per_call=list(calls))
