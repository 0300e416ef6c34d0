"""Errors of fits against ground truth (thesis §4.5.2, Fig. 4.9) and the model oracles.

An *oracle* is the best shape a model can produce for a known true face: the floor of any fit's
error with that model. Three are provided, all after the best rigid alignment of the truth to
the model (alternating Procrustes and projection, each step lowering the energy):

* :func:`oracle_projection` (and its batched form :func:`oracle_projections`): the
  least-squares projection of the true vertices onto the model (the vertex oracle);
* :func:`box_oracle_projection`: the same projection with the coefficients kept inside a
  fit's box prior ``w̄ ± c/√d`` (thesis §4.2.1; :meth:`MultilinearModel.box_bounds`), by
  alternating box-constrained least squares in ``w2`` and ``w3`` (:func:`.qp.solve_box_qp`);
* :func:`surface_oracle_projection`: the model shape closest to the true *surface*, minimising
  the squared vertex-to-surface distances by ICP-like alternation (closest points on the true
  surface, then one rigid + least-squares projection step towards them), started from the
  vertex oracle.

Global multilinear models (:class:`~facespace.models.multilinear.MultilinearModel`) have all
three; linear (PCA) models (:class:`~facespace.models.pca.PCAModel`) the vertex and surface
oracles (no fit uses a box on them). They run with one BLAS thread, as the fits
(:mod:`facespace._threads`: many small products, which threads only slow down).
"""
from __future__ import annotations

import numpy as np

from .._threads import single_threaded
from ..errors import FacespaceError
from ..geometry.proximity import MeshProximity
from ..geometry.rigid import RigidTransform, kabsch, rotation_matrix, similarity_from_points
from ..models.multilinear import MultilinearModel
from ..models.pca import PCAModel
from ..models.projection import BilinearGram, polish_gram, project_gram, reduced_solutions
from .qp import solve_box_qp

#: Model types with a vertex and a surface oracle.
ORACLE_MODELS = (MultilinearModel, PCAModel)


def error_summary(d: np.ndarray) -> dict[str, float]:
    """``median``, ``mean``, ``p90`` and ``fraction_below_1mm`` of distances (mm)."""
    d = np.asarray(d, float)
    d = d[np.isfinite(d)]
    if len(d) == 0:
        return {"median": float("nan"), "mean": float("nan"), "p90": float("nan"),
                "fraction_below_1mm": float("nan")}
    return {"median": float(np.median(d)), "mean": float(d.mean()),
            "p90": float(np.quantile(d, 0.9)), "fraction_below_1mm": float((d < 1.0).mean())}


def vertex_errors(fit: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """Per-vertex distances between two shapes in the same topology, (n,) mm."""
    return np.linalg.norm(np.asarray(fit, float) - np.asarray(truth, float), axis=1)


def surface_errors(points: np.ndarray, vertices: np.ndarray, triangles: np.ndarray) -> np.ndarray:
    """Distances from points to a triangle surface (exact closest points), (k,) mm."""
    return MeshProximity(vertices, triangles).query(points)[0]


def check_oracle_model(model, n_vertices: int | None = None) -> None:
    """Raise :class:`~facespace.errors.FacespaceError` unless ``model`` has oracles (a global
    multilinear or a PCA model) with ``n_vertices`` vertices."""
    if not isinstance(model, ORACLE_MODELS):
        raise FacespaceError(f"the oracle needs a global multilinear or a PCA model, not a "
                             f"{type(model).__name__}")
    if n_vertices is not None and model.template.n_vertices != n_vertices:
        raise FacespaceError(f"model has {model.template.n_vertices} vertices, ground truth "
                             f"{n_vertices} (different topologies)")


def _reconstruct(model: MultilinearModel, w2: np.ndarray, w3: np.ndarray) -> np.ndarray:
    """:meth:`MultilinearModel.reconstruct` for w2 (m2,) or (k, m2) and w3 likewise, as one
    product with the contiguous ``M_(1)ᵀ`` (n, 3) or (k, n, 3) mm."""
    w2, w3 = np.asarray(w2, float), np.asarray(w3, float)
    z = (w2[..., :, None] * w3[..., None, :]).reshape(*w2.shape[:-1], -1)
    flat = model.vertex_tensor.reshape(-1, z.shape[-1])
    out = (flat @ z.T).T + model.mean.reshape(-1)
    return out.reshape(*w2.shape[:-1], -1, 3)


def _mean_shape(model) -> np.ndarray:
    if isinstance(model, PCAModel):
        return model.mean
    return _reconstruct(model, model.identity_mean, model.expression_mean)


def _project_one(model, shape: np.ndarray) -> np.ndarray:
    """Least-squares model shape (n, 3) for a shape (n, 3) in the model frame."""
    if isinstance(model, PCAModel):
        return model.reconstruct(model.project(shape))
    return _reconstruct(model, *model.project(shape))


def _converged(prev: float, err: float, tol: float, floor: float) -> bool:
    """Whether a squared error fell from ``prev`` to ``err`` by at most ``tol`` relative, or
    is at most ``floor`` (an exact solution: rounding noise is no progress)."""
    return err <= floor or (np.isfinite(prev) and prev - err <= tol * prev)


def _floor(t: np.ndarray) -> float:
    """Squared errors below this (mm²) count as exact: 1e-16 × the spread of ``t`` (n, 3)
    (for a face, a root-mean-square error of about 5e-7 mm)."""
    return 1e-16 * float(((t - t.mean(-2, keepdims=True)) ** 2).sum())


class _BatchProjector:
    """Least-squares model shapes for batches of shapes in the model frame.

    :meth:`start` is the multi-start projection of :meth:`MultilinearModel.project`, batched
    (:func:`facespace.models.projection.project_gram`); :meth:`polish` refines given
    coefficients for new targets (after a small pose change) by Levenberg-Marquardt
    (:func:`~facespace.models.projection.polish_gram`), which never raises the error from
    there. :meth:`tangent` is the tangent basis of the model at given coefficients.
    """

    def __init__(self, model):
        self.model = model
        if isinstance(model, MultilinearModel):
            m2, m3 = model.n_identity_components, model.n_expression_components
            self.q, self.r = model.projection_basis
            self.gram = BilinearGram.from_gram(self.r.T @ self.r, m2, m3)

    def _reduced(self, shapes):
        m = self.model
        # (Qᵀ Xᵀ)ᵀ: the product in this order is many times faster than X Q for X (k, 3n)
        t = (self.q.T @ (shapes.reshape(len(shapes), -1) - m.mean.reshape(-1)).T).T
        return reduced_solutions(self.r, t), t @ self.r, (t * t).sum(1)

    def start(self, shapes: np.ndarray):
        """Shapes (k, n, 3) -> model shapes (k, n, 3) mm and coefficients."""
        m = self.model
        if isinstance(m, PCAModel):
            w = m.project(shapes)
            return m.reconstruct(w), (w,)
        z, h, tt = self._reduced(shapes)
        w2, w3 = project_gram(self.gram, h, tt, z, m.expression_mean,
                              m.expression_coefficients)
        return _reconstruct(m, w2, w3), (w2, w3)

    def polish(self, shapes: np.ndarray, coefficients: tuple):
        """As :meth:`start`, refining ``coefficients`` (a PCA model: exact again)."""
        m = self.model
        if isinstance(m, PCAModel):
            return self.start(shapes)
        z, _, _ = self._reduced(shapes)
        (w2, w3), = polish_gram([self.gram], [z], [coefficients[0]], [coefficients[1]])
        return _reconstruct(m, w2, w3), (w2, w3)

    def tangent(self, coefficients: tuple) -> np.ndarray:
        """Columns spanning the model's tangent space, (k, 3n, K)."""
        m = self.model
        if isinstance(m, PCAModel):
            c = m.components.T
            return np.broadcast_to(c, (len(coefficients[0]),) + c.shape)
        w2, w3 = coefficients
        vt = m.vertex_tensor.reshape(-1, m.n_identity_components, m.n_expression_components)
        j2 = (vt @ w3.T).transpose(2, 0, 1)                          # (k, 3n, m2)
        j3 = (vt.transpose(0, 2, 1) @ w2.T).transpose(2, 0, 1)        # (k, 3n, m3)
        return np.ascontiguousarray(np.concatenate([j2, j3], axis=2))


def _pose_step(moved: np.ndarray, residual: np.ndarray, tangent: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray]:
    """Gauss-Newton step of the pose with the shape eliminated (variable projection, Golub &
    Pereyra 1973): the residual ``r = m − f(w*)`` of moved shapes ``m`` (k, n, 3) changes with
    a small motion ``ξ = (ω, τ)`` (about each centroid) by ``(I − P_T) G ξ``, ``G`` the motion's
    generators and ``P_T`` the projector onto the model's tangent (k, 3n, K); ``ξ`` is the
    pose part of the least-squares solution of ``[T G] (a, ξ) = −r`` (the Schur complement).
    Returns the rotations (k, 3, 3) and translations (k, 3) of the step
    (``m ↦ m R_ωᵀ + τ'``)."""
    k, n, _ = moved.shape
    c = moved.mean(1, keepdims=True)
    x = moved - c
    rot, trans = np.empty((k, 3, 3)), np.empty((k, 3))
    for f in range(k):                      # one contiguous BLAS product per frame
        g = np.zeros((n, 3, 6))
        xf = x[f]
        g[:, 1, 0], g[:, 2, 0] = -xf[:, 2], xf[:, 1]                  # e_x × x
        g[:, 0, 1], g[:, 2, 1] = xf[:, 2], -xf[:, 0]                  # e_y × x
        g[:, 0, 2], g[:, 1, 2] = -xf[:, 1], xf[:, 0]                  # e_z × x
        g[:, :, 3:] = np.eye(3)
        a = np.concatenate([tangent[f], g.reshape(3 * n, 6)], axis=1)
        xi = -(np.linalg.pinv(a.T @ a, rcond=1e-12, hermitian=True)
               @ (a.T @ residual[f].reshape(-1)))[-6:]
        rot[f] = rotation_matrix(xi[:3])
        # m ↦ R (m − c) + c + τ
        trans[f] = c[f, 0] + xi[3:] - rot[f] @ c[f, 0]
    return rot, trans


def oracle_projection(model, truth: np.ndarray, iterations: int = 50,
                      tol: float = 1e-7) -> tuple[np.ndarray, RigidTransform]:
    """The vertex oracle: least-squares projection of a true shape onto the model after the best
    rigid alignment; the floor of any fit's vertex error with that model.

    Minimises ``‖P(truth) − f(w)‖²`` over rigid poses ``P`` and coefficients ``w`` from the
    Procrustes alignment onto the model's mean shape: the multi-start projection of
    :meth:`MultilinearModel.project` (:meth:`PCAModel.project`), then alternating pose steps
    and refinements of the coefficients until the squared error falls by less than ``tol``
    relative (:func:`oracle_projections` with one shape).

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    truth : ndarray, shape (n, 3)
        The true shape in template topology (mm, any pose).
    iterations : int
        Alternations at most.
    tol : float
        Relative decrease of the squared error (mm²) that ends the alternation.

    Returns
    -------
    projection : ndarray, shape (n, 3)
        The model shape in the frame of ``truth`` (mm).
    pose : RigidTransform
        Maps ``truth`` into the model frame.
    """
    t = np.asarray(truth, float)
    if t.ndim != 2 or t.shape[1] != 3:
        raise FacespaceError(f"truth must be (n, 3), got shape {t.shape}")
    proj, rot, tr = oracle_projections(model, t[None], iterations, tol)
    return proj[0], RigidTransform(rot[0], tr[0], 1.0)


@single_threaded
def oracle_projections(model, truths: np.ndarray, iterations: int = 50, tol: float = 1e-7,
                       poses: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The vertex oracle (:func:`oracle_projection`) of many true shapes at once (e.g. the
    frames of a sequence), with a pose step that converges in a few iterations.

    Plain alternation of Procrustes and projection crawls where the model can partly absorb a
    rotation (tens of iterations). Here each iteration first tries a Gauss-Newton step of the
    pose with the shape eliminated (variable projection: the linearised change of the
    projection residual under a small rigid motion, orthogonal to the model's tangent space),
    accepted where it lowers the error, else takes the Procrustes step; then the coefficients
    for the new pose are the better of a refinement of the previous ones and a new multi-start
    projection (the basin of the first projection need not be the best at the new pose). All frames not yet converged are processed together: one
    batched multi-start projection first (the starts and steps of
    :meth:`MultilinearModel.project`, :func:`facespace.models.projection.project_gram`), then
    Levenberg-Marquardt refinements (:func:`facespace.models.projection.polish_gram`). Every
    step lowers the squared error (or leaves it).

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    truths : ndarray, shape (F, n, 3)
        True shapes in template topology (mm, each in any pose).
    iterations, tol : as :func:`oracle_projection`
    poses : (ndarray (F, 3, 3), ndarray (F, 3)), optional
        Starting poses truth -> model (rotations, translations mm), e.g. a registration's
        ``scan_to_model``. Default: Procrustes onto the model's mean shape.

    Returns
    -------
    projections : ndarray, shape (F, n, 3)
        The model shapes in the frames of the truths (mm).
    rotations : ndarray, shape (F, 3, 3)
    translations : ndarray, shape (F, 3)
        The poses truth -> model: ``truth @ R.T + t`` is in the model frame (mm).
    """
    check_oracle_model(model)
    t = np.asarray(truths, float)
    if t.ndim != 3 or t.shape[2] != 3:
        raise FacespaceError(f"truths must be (F, n, 3), got shape {t.shape}")
    if poses is None:
        rot, tr, _ = kabsch(t, _mean_shape(model)[None])
    else:
        rot = np.array(np.broadcast_to(poses[0], (len(t), 3, 3)), float)
        tr = np.array(np.broadcast_to(poses[1], (len(t), 3)), float)
    proj = _BatchProjector(model)
    floors = 1e-16 * ((t - t.mean(1, keepdims=True)) ** 2).sum((1, 2))     # as _floor

    def moved_by(r, s, idx):
        return t[idx] @ r.transpose(0, 2, 1) + s[:, None]

    def sq(a, b):
        return ((a - b) ** 2).sum((1, 2))

    rec, coef = proj.start(moved_by(rot, tr, slice(None)))
    coef = [np.array(c) for c in coef]
    err = sq(moved_by(rot, tr, slice(None)), rec)
    active = np.flatnonzero(err > floors)
    for _ in range(iterations):
        if not len(active):
            break
        a = active
        ca = tuple(c[a] for c in coef)
        m = moved_by(rot[a], tr[a], a)
        # candidate 1: the variable-projection pose step
        sr, st = _pose_step(m, m - rec[a], proj.tangent(ca))
        r1 = sr @ rot[a]
        t1 = (sr @ tr[a][..., None])[..., 0] + st
        m1 = moved_by(r1, t1, a)
        rec1, c1 = proj.polish(m1, ca)
        e1 = sq(m1, rec1)
        # the basin of the first projection need not be the best at the new pose
        rec_s, c_s = proj.start(m1)
        e_s = sq(m1, rec_s)
        fresh = e_s < e1
        rec1[fresh], e1[fresh] = rec_s[fresh], e_s[fresh]
        for c, cn in zip(c1, c_s):
            c[fresh] = cn[fresh]
        # candidate 2 (where 1 does not lower the error): Procrustes, then the projection
        bad = ~(e1 < err[a])
        if bad.any():
            r2, t2, _ = kabsch(t[a[bad]], rec[a[bad]])
            rec2, c2 = proj.start(moved_by(r2, t2, a[bad]))           # multi-start again
            r1[bad], t1[bad], rec1[bad] = r2, t2, rec2
            for c, cn in zip(c1, c2):
                c[bad] = cn
            e1[bad] = sq(moved_by(r2, t2, a[bad]), rec2)
        better = e1 <= err[a]
        ok = a[better]
        rot[ok], tr[ok], rec[ok] = r1[better], t1[better], rec1[better]
        for c, cn in zip(coef, c1):
            c[ok] = cn[better]
        new = np.where(better, e1, err[a])
        done = ~better | (new <= floors[a]) | (err[a] - new <= tol * err[a])
        err[a] = new
        active = a[~done]
    back = (rec - tr[:, None]) @ rot                                  # model -> truth frame
    return back, rot, tr


def _box_steps(model: MultilinearModel, t: np.ndarray, w2: np.ndarray, w3: np.ndarray,
               lo: np.ndarray, hi: np.ndarray, pose: RigidTransform, iterations: int,
               tol: float):
    """Alternate rigid Procrustes, box-constrained ``w2`` and ``w3`` least squares from
    ``(w2, w3, pose)``; returns ``(w2, w3, pose, squared error mm²)``."""
    m2, m3 = model.n_identity_components, model.n_expression_components
    flat = model.vertex_tensor.reshape(-1, m2 * m3)                   # M_(1)ᵀ, (3n, m2·m3)
    g4 = model.gram.reshape(m2, m3, m2, m3)
    mean = model.mean.reshape(-1)

    def solve(h, g, lower, upper, x0):
        h = h + 1e-12 * (np.trace(h) + 1e-300) * np.eye(len(h))
        return solve_box_qp(h, g, lower, upper, x0).x

    floor = _floor(t)
    err = float(((pose.apply(t) - _reconstruct(model, w2, w3)) ** 2).sum())
    for _ in range(iterations):
        x = pose.apply(t).reshape(-1) - mean
        hm = (x @ flat).reshape(m2, m3)                               # M_(1)(x − x̄)
        w2 = solve(np.einsum("b,abcd,d->ac", w3, g4, w3), hm @ w3, lo[:m2], hi[:m2], w2)
        w3 = solve(np.einsum("a,abcd,c->bd", w2, g4, w2), w2 @ hm, lo[m2:], hi[m2:], w3)
        rec = _reconstruct(model, w2, w3)
        pose = similarity_from_points(t, rec, scale=False)
        new = float(((pose.apply(t) - rec) ** 2).sum())
        stop = _converged(err, new, tol, floor)
        err = min(err, new)
        if stop:
            break
    return w2, w3, pose, err


@single_threaded
def box_oracle_projection(model: MultilinearModel, truth: np.ndarray, box_identity: float = 1.0,
                          box_expression: float = 1.0,
                          starts: list[tuple[np.ndarray, np.ndarray]] | None = None,
                          iterations: int = 200, tol: float = 1e-9,
                          vertex_oracle: tuple[np.ndarray, RigidTransform] | None = None
                          ) -> tuple[np.ndarray, RigidTransform, tuple[np.ndarray, np.ndarray]]:
    """The box oracle: the least-squares projection of a true shape onto a multilinear model
    with the coefficients inside a fit's box prior, after the best rigid alignment.

    The box is the static fit's, ``w̄2 ± c2/√d2`` and ``w̄3 ± c3/√d3``
    (:meth:`MultilinearModel.box_bounds`; about ±c standard deviations of the training
    coefficients, thesis §4.2.1). The energy ``‖P(truth) − f(w2, w3)‖²`` is lowered by
    alternating exact steps: the rigid pose ``P`` (Procrustes), ``w2`` given ``w3`` and ``w3``
    given ``w2`` (each a convex box QP, :func:`facespace.fitting.qp.solve_box_qp`). The problem
    is not convex, so several starts are run and the best kept: the unconstrained vertex oracle
    (:func:`oracle_projection`) clipped to the box, the mean coefficients and each of
    ``starts`` (e.g. a fit's own coefficients, clipped too).

    Parameters
    ----------
    model : MultilinearModel
    truth : ndarray, shape (n, 3)
        The true shape in template topology (mm, any pose).
    box_identity, box_expression : float
        ``c2``, ``c3`` of the box (the fit's ``FitOptions.box_identity``/``box_expression``).
    starts : list of (w2 (m2,), w3 (m3,)), optional
        Further starting coefficients.
    iterations : int
        Alternations per start at most.
    tol : float
        Relative decrease of the squared error that ends a start's alternation.
    vertex_oracle : (ndarray (n, 3), RigidTransform), optional
        The result of :func:`oracle_projection` for ``truth``, if already computed.

    Returns
    -------
    projection : ndarray, shape (n, 3)
        The model shape in the frame of ``truth`` (mm).
    pose : RigidTransform
        Maps ``truth`` into the model frame.
    coefficients : tuple of ndarray
        ``(w2 (m2,), w3 (m3,))`` inside the box.
    """
    if not isinstance(model, MultilinearModel):
        raise FacespaceError(f"the box oracle needs a global multilinear model, not a "
                             f"{type(model).__name__}")
    t = np.asarray(truth, float)
    m2 = model.n_identity_components
    lo, hi = model.box_bounds(box_identity, box_expression)
    _, pose0 = vertex_oracle if vertex_oracle is not None else oracle_projection(model, t)
    cands = [model.project(pose0.apply(t)),
             (model.identity_mean, model.expression_mean)] + list(starts or [])
    best = None
    for w2, w3 in cands:
        w2 = np.clip(np.asarray(w2, float), lo[:m2], hi[:m2])
        w3 = np.clip(np.asarray(w3, float), lo[m2:], hi[m2:])
        if w2.shape != (m2,) or w3.shape != (model.n_expression_components,):
            raise FacespaceError("box oracle starts must have the model's coefficient counts")
        pose = similarity_from_points(t, _reconstruct(model, w2, w3), scale=False)
        res = _box_steps(model, t, w2, w3, lo, hi, pose, iterations, tol)
        if best is None or res[3] < best[3]:
            best = res
    w2, w3, pose, _ = best
    return pose.inverse().apply(_reconstruct(model, w2, w3)), pose, (w2, w3)


@single_threaded
def surface_oracle_projection(model, truth: np.ndarray, triangles: np.ndarray,
                              iterations: int = 30, tol: float = 1e-3,
                              starts: list[tuple[np.ndarray, RigidTransform]] | None = None
                              ) -> tuple[np.ndarray, RigidTransform]:
    """The surface oracle: the model shape whose vertices lie closest to the true surface.

    Minimises ``E = Σ_i d(P⁻¹ f_i, S)²`` over the model shape ``f`` and a rigid pose ``P``,
    ``d`` the distance to the true triangle surface ``S``, by ICP-like alternation (Besl &
    McKay 1992) from the vertex oracle: closest points ``c`` on ``S``
    (:class:`~facespace.geometry.proximity.MeshProximity`), then one Procrustes step of ``c``
    onto the current shape and a least-squares projection of the aligned ``c``. Each step lowers
    ``E`` (a projection that would raise it is rejected, which ends the alternation), so the
    result's surface error is never above the vertex oracle's. Unlike the vertex oracle it
    lets the model slide along the surface: it measures what the model can represent of the
    *shape*, independent of the correspondence. On faces of the synthetic population the
    root-mean-square surface error settles within 1e-4 relative in about 20 alternations
    (about 0.25 s each for the 6706-vertex template, mostly the closest-point queries).

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    truth : ndarray, shape (n, 3)
        The true mesh's vertices (mm, any pose).
    triangles : ndarray, shape (t, 3)
        The true mesh's triangles.
    iterations : int
        Alternations at most.
    tol : float
        Relative decrease of ``E`` (mm²) that ends the alternation.
    starts : list of (ndarray (n, 3), RigidTransform), optional
        Candidate starts, each a model shape in the frame of ``truth`` and its pose truth ->
        model (e.g. the vertex oracle and a fit of the same model); the alternation runs from
        the one closest to the surface. Default: the vertex oracle (:func:`oracle_projection`).

    Returns
    -------
    projection : ndarray, shape (n, 3)
        The model shape in the frame of ``truth`` (mm).
    pose : RigidTransform
        Maps ``truth`` into the model frame.
    """
    check_oracle_model(model)
    t = np.asarray(truth, float)
    prox = MeshProximity(t, triangles, k=4)      # 4 nearest vertices: enough near the surface
    best = None
    for s, pose in starts or [oracle_projection(model, t)]:
        s = np.asarray(s, float)
        d, c, _ = prox.query(s)
        err = float((d * d).sum())
        if best is None or err < best[4]:
            best = (s, pose, d, c, err)
    s, pose, d, c, err = best
    rec, floor = pose.apply(s), _floor(t)
    for _ in range(iterations):
        ok = np.isfinite(d)
        if ok.sum() < 3 or err <= floor:
            break
        c = np.where(ok[:, None], c, s)
        new_pose = similarity_from_points(c, rec, scale=False)
        new_rec = _project_one(model, new_pose.apply(c))
        new_s = new_pose.inverse().apply(new_rec)
        nd, nc, _ = prox.query(new_s)
        new_err = float((nd * nd).sum())
        if not new_err < err:
            break
        stop = _converged(err, new_err, tol, floor)
        s, rec, pose, d, c, err = new_s, new_rec, new_pose, nd, nc, new_err
        if stop:
            break
    return s, pose


__all__ = ["ORACLE_MODELS", "box_oracle_projection", "check_oracle_model", "error_summary",
           "oracle_projection", "oracle_projections", "surface_errors",
           "surface_oracle_projection", "vertex_errors"]
