"""Spatial and temporal registration of 4D face sequences with a multilinear model (thesis §4.3).

Spatial registration minimises (eq. 4.2)

    E = E_D + w_L E_L + w_T E_T

jointly over one identity vector ``w2`` and ``F`` expression vectors ``w3,1 … w3,F``:

* ``E_D`` (eq. 4.3): per frame, the averaged squared distances of the model vertices to their
  scan correspondences (10 mm / 45° / boundary gates), summed over frames. As in the static fit
  the distance is point-to-plane with a small pull ``τ`` towards the projected targets.
* ``E_L`` (eq. 4.4): squared landmark distances, ``1/L`` per frame, summed over frames.
* ``E_T`` (eq. 4.5): ``(1/m3)(‖w3,1 − w3ne‖² + ‖w3,F − w3ne‖² + Σ ‖w3,i − w3,i+1‖²)``; the
  neutral-endpoint terms are optional (sequences that do not start and end neutral).

For fixed correspondences each frame's data and landmark terms are quadratic in
``u_f = w2 ⊗ w3,f``; their ``(m2·m3)²`` matrices are assembled once per correspondence update,
so an energy evaluation costs ``O(F (m2 m3)²)`` independent of the number of vertices, and
L-BFGS-B (box priors of §4.2.1 on every coefficient) runs to convergence at every step.

facespace defaults (chosen on validation sequences of the calibrated world, issue #11;
``benchmarks/validate_defaults.py sequence``): w_T = 300 (thesis 10⁴), a ±3σ box (thesis ±1σ)
with a Gaussian (Mahalanobis) prior of weight 0.3 on the identity and on every frame's
expression, as the static fit's (the prior alone moved 0 → 42 % of the validation sequences
within 1.5 × their oracle); the per-frame poses are updated at every step (thesis: fixed).
``preset="thesis"`` restores the thesis's constants.

Initialisation (§4.3.2, Fig. 4.6): per frame, a rigid alignment from the eye and nose landmarks
plus ICP, then per-frame fits with ``w_L = 0.2``: the first frame from the mean identity and the
neutral expression, each later frame from the previous one (the last frame's expression starts
neutral too); the identity is the average of the per-frame identities. The per-frame poses are
then fixed. Multi-resolution: 6 steps on about 10 % of the vertices, then 3 at full resolution.

Temporal registration (§4.3.3): :func:`resample_arc_length` resamples the expression curve by
its arc length, so that sequences of different speeds correspond in time.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np
import scipy.sparse as sp

from .._threads import single_threaded
from ..errors import FacespaceError, check_numbers
from ..geometry.mesh import vertex_normals
from ..geometry.rigid import RigidTransform
from ..io.sequences import SequenceFrame
from ..models.multilinear import MultilinearModel
from .correspondences import ScanSurface
from .energies import BilinearQuadraticTerm, GaussianPriorTerm, MultilinearRows, Objective
from .evaluation import error_summary
from .optimize import minimize_lbfgsb
from .qp import box_qp
from .scan import validate_scan
from .static import (
    FitOptions,
    align_to_reference,
    fit_multilinear_to_scan,
    landmark_directions,
    landmark_term,
    rigid_plane_step,
    subsample_vertices,
)

def _frame_error(frame: SequenceFrame, index: int, e: FacespaceError) -> FacespaceError:
    """``e`` about one frame: the frame's name in the message, its scan file as the path."""
    return type(e)(f"frame {frame.name or index}: {e.problem}", e.path or frame.path or None)


#: the variants of thesis Table 4.3
VARIANTS = ("base", "base-multires", "base-lmks", "combined")


@dataclass(frozen=True)
class SequenceOptions:
    """Parameters of :func:`register_sequence` (defaults: thesis §4.5.2, variant "combined").

    ``variant`` selects Table 4.3: ``base`` (no landmarks in the energy, full resolution),
    ``base-multires`` (no landmarks, multi-resolution), ``base-lmks`` (landmarks, full
    resolution), ``combined`` (landmarks and multi-resolution). Every variant uses the eye and
    nose landmarks for the initial rigid alignment of each frame.
    """

    variant: str = "combined"
    init_landmark_weight: float = 0.2      # w_L of the per-frame initial fits
    init_landmark_covariance: str = "isotropic"   # their landmark term (FitOptions)
    landmark_weight: float = 0.1           # w_L during the sequence optimisation (facespace;
    #                                        thesis 0: landmarks in the initial fits only)
    landmark_covariance: str = "isotropic"   # its landmark term and the pose updates' (or
    #                                          "annotation": as the static fit's option)
    landmark_model_sd_mm: float = 2.0      # σ_m of the "annotation" covariance
    temporal_weight: float = 300.0         # w_T (thesis 1e4; 300 measures best on validation)
    neutral_endpoints: bool = True         # E_T pulls frames 1 and F to w3ne; init there
    coarse_iterations: int = 6
    fine_iterations: int = 3
    coarse_fraction: float = 0.1
    box_identity: float = 3.0              # c2 (thesis 1; ±3σ with the prior below: validation)
    box_expression: float = 3.0            # c3 (thesis 1)
    max_distance_mm: float = 10.0
    max_angle_deg: float = 45.0
    reject_boundary: bool = True
    tangential_weight: float = 0.03
    max_evaluations: int = 60             # L-BFGS-B polish after the block solves
    factr: float = 1e3
    pgtol: float = 1e-5
    init_coarse_iterations: int = 3        # per-frame initial fits (previous frame as start)
    init_fine_iterations: int = 0
    refine_poses: bool = True              # facespace: per-frame rigid updates (thesis: fixed)
    block_sweeps: int = 5                  # exact alternating solves before L-BFGS-B (0: off)
    pose_landmark_weight: float = 0.0      # facespace: landmarks in the pose updates (used
    #                                        when landmark_weight is 0; else landmark_weight)
    prior_identity: float = 0.3            # facespace: Gaussian (Mahalanobis) prior weights,
    prior_expression: float = 0.3          # as the static fit's (thesis: the box only)

    def __post_init__(self) -> None:
        self.validate()                  # options check themselves when built

    def validate(self) -> None:
        if self.variant not in VARIANTS:
            raise FacespaceError(f"unknown variant {self.variant!r} (known: {', '.join(VARIANTS)})")
        for name in ("init_landmark_covariance", "landmark_covariance"):
            if getattr(self, name) not in ("isotropic", "annotation"):
                raise FacespaceError(f"{name} must be 'isotropic' or 'annotation'")
        check_numbers(self, nonnegative=(  # options check themselves when built
            "box_identity", "box_expression", "init_landmark_weight", "landmark_weight",
            "temporal_weight", "coarse_iterations", "fine_iterations", "tangential_weight",
            "init_coarse_iterations", "init_fine_iterations", "block_sweeps",
            "pose_landmark_weight", "prior_identity", "prior_expression"),
        positive=("landmark_model_sd_mm",
            "coarse_fraction", "max_distance_mm", "max_angle_deg", "max_evaluations"))

    @property
    def uses_landmarks(self) -> bool:
        return self.variant in ("base-lmks", "combined")

    @property
    def multi_resolution(self) -> bool:
        return self.variant in ("base-multires", "combined")


class SequenceDataTerm:
    """``Σ_f (u_fᵀ A_f u_f − 2 b_fᵀ u_f + c_f)`` with ``u_f = w2 ⊗ w3,f``.

    ``x = (w2, w3,1, …, w3,F)``. The per-frame forms already include each term's ``1/k`` and
    weight (see :meth:`from_terms`).

    Parameters
    ----------
    a : ndarray, shape (F, m2·m3, m2·m3)
    b : ndarray, shape (F, m2·m3)
    c : ndarray, shape (F,)
    """

    def __init__(self, a: np.ndarray, b: np.ndarray, c: np.ndarray, m2: int, m3: int,
                 weight: float = 1.0, name: str = "data"):
        self.a, self.b, self.c = np.asarray(a), np.asarray(b), np.asarray(c)
        self.m2, self.m3, self.weight, self.name = m2, m3, weight, name

    @classmethod
    def from_terms(cls, frames: Sequence[Sequence[BilinearQuadraticTerm]], m2: int, m3: int
                   ) -> "SequenceDataTerm":
        """Stack per-frame sums of :class:`BilinearQuadraticTerm` (weights and ``1/k`` folded)."""
        K = m2 * m3
        a, b, c = np.zeros((len(frames), K, K)), np.zeros((len(frames), K)), np.zeros(len(frames))
        for f, terms in enumerate(frames):
            for t in terms:
                s = t.weight / t.k
                a[f] += s * t.a
                b[f] += s * t.b
                c[f] += s * t.c
        return cls(a, b, c, m2, m3)

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return x[: self.m2], x[self.m2:].reshape(-1, self.m3)

    def expression_forms(self, w2: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For a fixed identity each frame's energy is ``w3ᵀ A3 w3 − 2 b3ᵀ w3 + c``:
        ``(A3 (F, m3, m3), b3 (F, m3))``."""
        F = len(self.c)
        a = self.a.reshape(F, self.m2, self.m3, self.m2, self.m3)
        return (self.weight * np.einsum("i,filjm,j->flm", w2, a, w2),
                self.weight * np.einsum("i,fil->fl", w2, self.b.reshape(F, self.m2, self.m3)))

    def identity_form(self, w3: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """For fixed expressions the energy is ``w2ᵀ A2 w2 − 2 b2ᵀ w2 + c``: ``(A2, b2)``."""
        F = len(self.c)
        a = self.a.reshape(F, self.m2, self.m3, self.m2, self.m3)
        return (self.weight * np.einsum("fl,filjm,fm->ij", w3, a, w3),
                self.weight * np.einsum("fil,fl->i", self.b.reshape(F, self.m2, self.m3), w3))

    def per_frame(self, x: np.ndarray) -> np.ndarray:
        """Each frame's energy, (F,)."""
        w2, w3 = self.split(x)
        u = (w2[None, :, None] * w3[:, None, :]).reshape(len(w3), -1)
        au = np.einsum("fij,fj->fi", self.a, u)
        return (u * au).sum(1) - 2 * (self.b * u).sum(1) + self.c

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        w2, w3 = self.split(x)
        F = len(w3)
        u = (w2[None, :, None] * w3[:, None, :]).reshape(F, -1)
        au = np.einsum("fij,fj->fi", self.a, u)
        val = float((u * au).sum() - 2 * (self.b * u).sum() + self.c.sum())
        gu = 2.0 * (au - self.b).reshape(F, self.m2, self.m3)
        g2 = np.einsum("fij,fj->i", gu, w3)
        g3 = np.einsum("fij,i->fj", gu, w2)
        return self.weight * val, self.weight * np.concatenate([g2, g3.ravel()])


@dataclass
class TemporalSmoothnessTerm:
    """``E_T`` of thesis eq. 4.5 over ``x = (w2, w3,1, …, w3,F)``.

    ``(1/m3) (‖w3,1 − w3ne‖² + ‖w3,F − w3ne‖² + Σ_i ‖w3,i − w3,i+1‖²)``; with
    ``endpoints=False`` the two neutral terms are left out.
    """

    m2: int
    m3: int
    neutral: np.ndarray
    weight: float = 1e4
    endpoints: bool = True
    name: str = "temporal"

    def value_and_grad(self, x: np.ndarray) -> tuple[float, np.ndarray]:
        w3 = x[self.m2:].reshape(-1, self.m3)
        d = np.diff(w3, axis=0)
        val = float((d * d).sum())
        g3 = np.zeros_like(w3)
        g3[:-1] -= 2 * d
        g3[1:] += 2 * d
        if self.endpoints:
            e0, e1 = w3[0] - self.neutral, w3[-1] - self.neutral
            val += float(e0 @ e0 + e1 @ e1)
            g3[0] += 2 * e0
            g3[-1] += 2 * e1
        g = np.concatenate([np.zeros(self.m2), g3.ravel()])
        s = self.weight / self.m3
        return s * val, s * g


def block_coordinate_solve(data: SequenceDataTerm, temporal: TemporalSmoothnessTerm,
                           x: np.ndarray, lower: np.ndarray, upper: np.ndarray,
                           sweeps: int = 3, prior: GaussianPriorTerm | None = None
                           ) -> np.ndarray:
    """Alternating exact minimisation over the expression curve and the identity.

    With the identity fixed the sequence energy is a box-constrained quadratic in all
    ``F·m3`` expression coefficients at once: each frame's form plus the temporal chain, a
    sparse block-tridiagonal system; with the expressions fixed it is one in ``w2``. Both are
    solved exactly (:func:`box_qp`; bounds = box prior), which sidesteps the poor conditioning
    that the stiff temporal chain (w_T = 10⁴) gives a first-order method. facespace
    improvement; L-BFGS-B then polishes the joint problem. A Gaussian ``prior`` over ``x``
    (diagonal) adds to both systems.
    """
    m2, m3 = data.m2, data.m3
    x = np.clip(np.asarray(x, float).copy(), lower, upper)
    F = (len(x) - m2) // m3
    s = temporal.weight / m3
    d = sp.diags([np.ones(F - 1), -np.ones(F - 1)], [0, 1], shape=(F - 1, F))
    lap = d.T @ d
    g_t = np.zeros(F * m3)
    if temporal.endpoints:
        lap = lap + sp.csr_matrix(([1.0, 1.0], ([0, F - 1], [0, F - 1])), shape=(F, F))
        g_t[:m3] += temporal.neutral
        g_t[-m3:] += temporal.neutral
    h_t = sp.kron(lap, sp.identity(m3)) * s
    p2 = p3 = np.zeros(0)
    g2 = g3 = 0.0
    if prior is not None:                    # Σ p_j (x_j − μ_j)²: H += diag(p), g += p·μ
        pr = prior.weight * np.asarray(prior.precision, float)
        p2, p3 = pr[:m2], pr[m2:]
        g2, g3 = p2 * prior.mean[:m2], p3 * prior.mean[m2:]
        h_t = h_t + sp.diags(p3)
    for _ in range(sweeps):
        a3, b3 = data.expression_forms(x[:m2])
        h = sp.block_diag(list(a3)) + h_t
        x[m2:] = box_qp(h, b3.ravel() + s * g_t + g3, lower[m2:], upper[m2:], x[m2:])
        a2, b2 = data.identity_form(x[m2:].reshape(F, m3))
        if len(p2):
            a2 = a2 + np.diag(p2)
        x[:m2] = box_qp(a2, b2 + g2, lower[:m2], upper[:m2], x[:m2])
    return x


#: the sequence energy is a plain sum of terms over ``x = (w2, w3,1, …, w3,F)``


@dataclass
class SequenceRegistration:
    """A registered sequence: one identity, an expression curve, per-frame poses and meshes."""

    identity: np.ndarray                 # (m2,)
    expression: np.ndarray               # (F, m3)
    scan_to_model: list[RigidTransform]
    vertices: np.ndarray                 # (F, n, 3) in each scan's frame
    model_vertices: np.ndarray           # (F, n, 3) in the model frame
    seconds: float
    variant: str
    evaluations: int
    distance_mm: list[dict]              # per frame: fit vertices to the scan
    energies: dict = field(default_factory=dict)
    warnings: list = field(default_factory=list)
    timings: dict = field(default_factory=dict)

    def report(self) -> dict:
        return {"variant": self.variant, "seconds": self.seconds, "frames": len(self.expression),
                "identity_coefficients": self.identity.tolist(),
                "expression_coefficients": self.expression.tolist(),
                "scan_to_model": [p.as_dict() for p in self.scan_to_model],
                "evaluations": self.evaluations, "distance_to_scan_mm": self.distance_mm,
                "energies": self.energies, "timings": self.timings, "warnings": self.warnings}


def _landmark_arrays(template, landmarks: dict) -> tuple[np.ndarray, np.ndarray]:
    names = [k for k in landmarks if k in template.landmarks]
    if not names:
        return np.zeros(0, int), np.zeros((0, 3))
    return template.landmark_indices(names), np.array([landmarks[k] for k in names], float)


def landmarks_of_faces(template, faces: np.ndarray) -> list[dict]:
    """The named landmarks (not the Multi-PIE ones) of faces in template topology: per face
    (F, n, 3), name -> (3,) mm, the template's landmark vertices."""
    names = [n for n in template.landmarks if not n.startswith("mp68_")]
    idx = template.landmark_indices(names)
    return [dict(zip(names, v[idx])) for v in faces]


def _pose_step(targets: np.ndarray, model_points: np.ndarray, model_normals: np.ndarray,
               landmarks: np.ndarray, model_landmarks: np.ndarray, landmark_weight: float,
               directions: np.ndarray | None = None) -> RigidTransform:
    """One rigid step of a frame's pose: the scan targets (k, 3) onto the model's tangent
    planes (each row weight ``1/k``, as in the data term) and, with ``landmark_weight`` > 0, the
    scan landmarks (l, 3) onto the model's landmark vertices (point to point, weight
    ``landmark_weight / l``, as in the landmark term; with ``directions`` (l, 3, 3) from
    :func:`~facespace.fitting.static.landmark_directions`, along those weighted directions).
    Without the landmarks the step slides the face along its own surface where the fit's
    shape misfit pulls it (issue #11)."""
    k, n_l = len(targets), len(landmarks)
    if landmark_weight <= 0 or n_l == 0:
        return rigid_plane_step(targets, model_points, model_normals)
    axes = (np.tile(np.eye(3), (n_l, 1)) if directions is None
            else np.asarray(directions).reshape(-1, 3))
    return rigid_plane_step(
        np.vstack([targets, np.repeat(landmarks, 3, axis=0)]),
        np.vstack([model_points, np.repeat(model_landmarks, 3, axis=0)]),
        np.vstack([model_normals, axes]),
        np.r_[np.full(k, 1.0 / k), np.full(3 * n_l, landmark_weight / n_l)])


@single_threaded
def register_sequence(model: MultilinearModel, frames: Sequence[SequenceFrame],
                      options: SequenceOptions | None = None,
                      progress: Callable[[str, int, int], None] | None = None
                      ) -> SequenceRegistration:
    """Register a sequence of scans with a multilinear model (thesis §4.3.1–4.3.2).

    Parameters
    ----------
    model : MultilinearModel
    frames : sequence of SequenceFrame
        Scans in temporal order (mm; any rigid pose, each frame its own triangulation) with
        their landmarks (predicted or given; ≥ 3 eye/nose landmarks for the alignment of at
        least the first frame — a frame without them reuses the previous frame's pose).
    options : SequenceOptions
    progress : callable(stage, done, total), optional

    Returns
    -------
    SequenceRegistration
    """
    opt = options or SequenceOptions()
    opt.validate()
    if len(frames) < 2:
        raise FacespaceError(f"a sequence needs at least 2 frames, got {len(frames)}")
    t0 = time.perf_counter()
    tpl = model.template
    m2, m3 = model.n_identity_components, model.n_expression_components
    notes: list[str] = []
    surfaces = []
    for f, fr in enumerate(frames):
        try:
            v, t, n_ = validate_scan(fr.vertices, fr.triangles)
        except FacespaceError as e:
            raise _frame_error(fr, f, e) from None
        notes += [f"frame {fr.name or f}: {x}" for x in n_]
        surfaces.append(ScanSurface(v, t))
    t_prep = time.perf_counter()

    # -- initialisation: rigid alignment per frame, then per-frame fits -------------------------
    mean_face = model.reconstruct(model.identity_mean, model.expression_mean)
    w_init = opt.init_landmark_weight if opt.uses_landmarks else 0.0
    fit_opt = FitOptions(coarse_iterations=opt.init_coarse_iterations,
                         fine_iterations=opt.init_fine_iterations,
                         coarse_fraction=opt.coarse_fraction, landmark_weight=w_init,
                         landmark_weight_later=w_init, box_identity=opt.box_identity,
                         box_expression=opt.box_expression, max_distance_mm=opt.max_distance_mm,
                         max_angle_deg=opt.max_angle_deg, reject_boundary=opt.reject_boundary,
                         tangential_weight=opt.tangential_weight, rigid_from_iteration=1,
                         prior_identity=opt.prior_identity,
                         prior_expression=opt.prior_expression,
                         landmark_covariance=opt.init_landmark_covariance,
                         landmark_reference_count=0)
    poses: list[RigidTransform] = []
    w2s, w3s = [], []
    start = (model.identity_mean, model.neutral_expression if opt.neutral_endpoints
             else model.expression_mean)
    F = len(frames)
    for f, (fr, surf) in enumerate(zip(frames, surfaces)):
        pose = None
        if len(fr.landmarks) >= 3:
            try:
                pose, _, n_ = align_to_reference(mean_face if f == 0 else
                                                 model.reconstruct(*start), tpl, surf,
                                                 fr.landmarks, max_distance=opt.max_distance_mm)
                notes += [f"frame {fr.name or f}: {x}" for x in n_]
            except FacespaceError as e:
                notes.append(f"frame {fr.name or f}: alignment from landmarks failed ({e})")
        if pose is None:
            if not poses:
                raise FacespaceError(f"frame {fr.name or f}: need at least 3 eye/nose landmarks "
                                     "to align the first frame", fr.path or None)
            pose = poses[-1]
        lms = fr.landmarks if w_init > 0 else {}
        if f == F - 1 and opt.neutral_endpoints:
            start = (start[0], model.neutral_expression)
        try:
            r = fit_multilinear_to_scan(model, None, None, lms, fit_opt, init=pose, start=start,
                                        surface=surf)
        except FacespaceError as e:
            raise _frame_error(fr, f, e) from None
        poses.append(r.scan_to_model)
        w2s.append(r.identity)
        w3s.append(r.expression)
        start = (r.identity, r.expression)
        if progress:
            progress("initial per-frame fits", f + 1, F)
    t_init = time.perf_counter()

    # -- sequence optimisation --------------------------------------------------------------
    x = np.concatenate([np.mean(w2s, axis=0), np.ravel(w3s)])
    lo2, hi2 = model.box_bounds(opt.box_identity, opt.box_expression)
    lo = np.concatenate([lo2[:m2], np.tile(lo2[m2:], F)])
    hi = np.concatenate([hi2[:m2], np.tile(hi2[m2:], F)])
    x = np.clip(x, lo, hi)
    coarse = subsample_vertices(mean_face, opt.coarse_fraction)
    full = np.arange(tpl.n_vertices)
    n_steps = opt.coarse_iterations + opt.fine_iterations
    schedule = ([coarse] * opt.coarse_iterations + [full] * opt.fine_iterations
                if opt.multi_resolution else [full] * n_steps)
    temporal = TemporalSmoothnessTerm(m2, m3, np.asarray(model.neutral_expression, float),
                                      opt.temporal_weight, opt.neutral_endpoints)
    d2, d3 = model.training_shape
    prior = None
    if opt.prior_identity > 0 or opt.prior_expression > 0:
        # the static fit's prior per frame; the identity's once (the frames are its data)
        prior = GaussianPriorTerm(
            np.concatenate([model.identity_mean, np.tile(model.expression_mean, F)]),
            np.r_[np.full(m2, opt.prior_identity * d2),
                  np.full(F * m3, opt.prior_expression * d3)])
    w_l = opt.landmark_weight if opt.uses_landmarks else 0.0
    w_pose = (w_l or opt.pose_landmark_weight) if opt.uses_landmarks else 0.0
    lm = [_landmark_arrays(tpl, fr.landmarks) for fr in frames]
    lm_dirs: list = [None] * F
    if opt.landmark_covariance == "annotation":
        by_names: dict = {}           # frames mostly share their landmark names: once per set
        for f, (fr, (idx, _)) in enumerate(zip(frames, lm)):
            names = tuple(k for k in fr.landmarks if k in tpl.landmarks)
            if len(idx) and names not in by_names:
                by_names[names] = landmark_directions(mean_face, tpl, names,
                                                      opt.landmark_model_sd_mm)
            lm_dirs[f] = by_names.get(names) if len(idx) else None
    evaluations = 0
    objective = None
    for step, subset in enumerate(schedule):
        rows = MultilinearRows.of_model(model, subset)   # a view for all vertices, else a gather
        w2 = x[:m2]
        w3 = x[m2:].reshape(F, m3)
        per_frame = []
        for f in range(F):
            face = model.reconstruct(w2, w3[f])
            normals = vertex_normals(face, tpl.triangles)
            pose, surf = poses[f], surfaces[f]
            inv = pose.inverse()
            c = surf.correspond(inv.apply(face[subset]), inv.apply_vectors(normals[subset]),
                                opt.max_distance_mm, opt.max_angle_deg, opt.reject_boundary)
            sel = c.valid
            idx, pts = lm[f]
            if opt.refine_poses and sel.sum() >= 30:
                # facespace: a rigid pose update per frame and step (the thesis fixes the
                # poses after the initialisation), of the energy the shape solve sees: the
                # point-to-plane rows and, with their weights, the landmarks
                step_t = _pose_step(pose.apply(c.targets[sel]), face[subset][sel],
                                    normals[subset][sel], pose.apply(pts),
                                    face[idx], w_pose, lm_dirs[f])
                pose = poses[f] = step_t.compose(pose)
            terms = []
            if sel.sum() >= 10:
                terms.append(BilinearQuadraticTerm.point_plane(
                    rows, sel, pose.apply(surf.vertices[c.index[sel]]),
                    pose.apply_vectors(surf.normals[c.index[sel]]), pose.apply(c.targets[sel]),
                    opt.tangential_weight))
            else:
                notes.append(f"frame {frames[f].name or f}, step {step + 1}: fewer than 10 "
                             "valid correspondences")
            if w_l > 0 and len(idx):
                terms.append(landmark_term(BilinearQuadraticTerm.point_plane, model, idx,
                                           pose.apply(pts), w_l, lm_dirs[f]))
            per_frame.append(terms)
        data = SequenceDataTerm.from_terms(per_frame, m2, m3)
        objective = Objective([data, temporal] + ([prior] if prior is not None else []))
        if opt.block_sweeps:
            x = block_coordinate_solve(data, temporal, x, lo, hi, opt.block_sweeps, prior)
        res = minimize_lbfgsb(objective, x, (lo, hi), opt.max_evaluations, opt.factr, opt.pgtol)
        if res.value > objective(x)[0]:      # never worse than the block solution
            res.x = x
        x = res.x
        evaluations += res.evaluations
        if progress:
            progress("sequence optimisation", step + 1, len(schedule))
    t_opt = time.perf_counter()
    w2 = x[:m2]
    w3 = x[m2:].reshape(F, m3)
    model_faces = np.stack([model.reconstruct(w2, w3[f]) for f in range(F)])
    faces = np.stack([poses[f].inverse().apply(model_faces[f]) for f in range(F)])
    dist = []
    for f in range(F):
        d, _ = surfaces[f].tree.query(faces[f], workers=-1)
        dist.append(error_summary(d))
    energies = objective.values(x) if objective is not None else {}
    t1 = time.perf_counter()
    timings = {"prepare_scans": t_prep - t0, "initial_fits": t_init - t_prep,
               "sequence_optimisation": t_opt - t_init}
    return SequenceRegistration(w2, w3, poses, faces, model_faces, t1 - t0, opt.variant,
                                evaluations, dist, energies, notes, timings)


def arc_length(curve: np.ndarray) -> np.ndarray:
    """Cumulative arc length of a polyline, (F,), starting at 0."""
    c = np.asarray(curve, float)
    return np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(c, axis=0), axis=1))])


def resample_arc_length(curve: np.ndarray, count: int) -> np.ndarray:
    """Temporal registration (thesis §4.3.3): ``count`` points evenly spaced in arc length.

    Parameters
    ----------
    curve : ndarray, shape (F, m3)
        An expression curve (one expression vector per frame).
    count : int
        The common length.

    Returns
    -------
    ndarray, shape (count, m3)
        Linear interpolation of the polyline at arc-length parameters ``0, L/(count−1), …, L``.
        A constant curve is resampled uniformly in time.
    """
    c = np.asarray(curve, float)
    if c.ndim != 2 or len(c) < 2:
        raise FacespaceError("an expression curve needs shape (frames ≥ 2, components)")
    if count < 2:
        raise FacespaceError(f"resampling needs at least 2 points, got {count}")
    s = arc_length(c)
    if s[-1] <= 0:
        s = np.linspace(0, 1, len(c))
    # strictly increasing parameter (repeated points would stall the interpolation)
    s = s + np.linspace(0, 1e-12 * max(s[-1], 1.0), len(s))
    q = np.linspace(s[0], s[-1], count)
    return np.stack([np.interp(q, s, c[:, j]) for j in range(c.shape[1])], axis=1)


__all__ = ["VARIANTS", "SequenceOptions", "SequenceFrame", "SequenceRegistration",
           "SequenceDataTerm", "TemporalSmoothnessTerm", "register_sequence",
           "arc_length", "resample_arc_length"]
