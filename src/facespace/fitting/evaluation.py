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
oracles (no fit uses a box on them).
"""
from __future__ import annotations

import numpy as np

from ..errors import FacespaceError
from ..geometry.proximity import MeshProximity
from ..geometry.rigid import RigidTransform, kabsch, similarity_from_points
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


def _mean_shape(model) -> np.ndarray:
    return model.mean if isinstance(model, PCAModel) else model.reconstruct()


def _project_one(model, shape: np.ndarray) -> np.ndarray:
    """Least-squares model shape (n, 3) for a shape (n, 3) in the model frame."""
    if isinstance(model, PCAModel):
        return model.reconstruct(model.project(shape))
    return model.reconstruct(*model.project(shape))


class _BatchProjector:
    """Least-squares model shapes for batches of shapes in the model frame.

    A multilinear model's first call per frame is the multi-start projection of
    :meth:`MultilinearModel.project`, batched (:func:`facespace.models.projection.project_gram`);
    later calls for the same frames (after a small pose change) polish the frame's previous
    coefficients by Levenberg-Marquardt (:func:`~facespace.models.projection.polish_gram`),
    which never raises the error from there.
    """

    def __init__(self, model, frames: int):
        self.model = model
        if isinstance(model, MultilinearModel):
            m2, m3 = model.n_identity_components, model.n_expression_components
            self.q, self.r = model.projection_basis
            self.gram = BilinearGram.from_gram(self.r.T @ self.r, m2, m3)
            self.w2, self.w3 = np.zeros((frames, m2)), np.zeros((frames, m3))
            self.started = np.zeros(frames, bool)

    def __call__(self, shapes: np.ndarray, idx: np.ndarray) -> np.ndarray:
        """Shapes (k, n, 3) of frames ``idx`` (k,) -> model shapes (k, n, 3), mm."""
        m = self.model
        if isinstance(m, PCAModel):
            return m.reconstruct(m.project(shapes))
        # (Qᵀ Xᵀ)ᵀ: the product in this order is many times faster than X Q for X (k, 3n)
        t = (self.q.T @ (shapes.reshape(len(shapes), -1) - m.mean.reshape(-1)).T).T
        z, h, tt = reduced_solutions(self.r, t), t @ self.r, (t * t).sum(1)
        new = ~self.started[idx]
        if new.any():
            w2, w3 = project_gram(self.gram, h[new], tt[new], z[new], m.expression_mean,
                                  m.expression_coefficients)
            self.w2[idx[new]], self.w3[idx[new]] = w2, w3
        if (~new).any():
            old = idx[~new]
            (w2, w3), = polish_gram([self.gram], [z[~new]], [self.w2[old]], [self.w3[old]])
            self.w2[old], self.w3[old] = w2, w3
        self.started[idx] = True
        return m.reconstruct(self.w2[idx], self.w3[idx]).reshape(shapes.shape)


def oracle_projection(model, truth: np.ndarray, iterations: int = 50,
                      tol: float = 1e-7) -> tuple[np.ndarray, RigidTransform]:
    """The vertex oracle: least-squares projection of a true shape onto the model after the best
    rigid alignment.

    Alternates rigid Procrustes (truth -> model shape) and least-squares projection of the
    aligned truth (:meth:`MultilinearModel.project` / :meth:`PCAModel.project`), from the
    Procrustes alignment to the model's mean shape, until the squared error falls by less than
    ``tol`` relative. The floor of any fit's vertex error with that model.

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
    check_oracle_model(model)
    t = np.asarray(truth, float)
    pose = similarity_from_points(t, _mean_shape(model), scale=False)
    rec, prev = None, np.inf
    for _ in range(iterations):
        rec = _project_one(model, pose.apply(t))
        pose = similarity_from_points(t, rec, scale=False)
        err = float(((pose.apply(t) - rec) ** 2).sum())
        if np.isfinite(prev) and prev - err <= tol * prev:
            break
        prev = err
    return pose.inverse().apply(rec), pose


def oracle_projections(model, truths: np.ndarray, iterations: int = 50, tol: float = 1e-7,
                       poses: tuple[np.ndarray, np.ndarray] | None = None
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`oracle_projection` of many true shapes at once (e.g. the frames of a sequence).

    Each alternation is one batched Kabsch (:func:`facespace.geometry.rigid.kabsch`) and one
    batched projection of all frames not yet converged: the first the multi-start projection
    of :meth:`MultilinearModel.project` vectorised over frames
    (:func:`facespace.models.projection.project_gram`), later ones a Levenberg-Marquardt
    polish of each frame's coefficients (:func:`facespace.models.projection.polish_gram`).
    Results agree with :func:`oracle_projection` to about 1e-6 mm where both converge.

    Parameters
    ----------
    model : MultilinearModel or PCAModel
    truths : ndarray, shape (F, n, 3)
        True shapes in template topology (mm, each in any pose).
    iterations, tol : as :func:`oracle_projection`
    poses : (ndarray (F, 3, 3), ndarray (F, 3)), optional
        Starting poses truth -> model (rotations, translations mm), e.g. a registration's
        ``scan_to_model``: the alternation converges slowly along rotations that the model can
        partly absorb, so a start near the optimum saves most iterations. Default: Procrustes
        onto the model's mean shape.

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
    rec = np.empty_like(t)
    prev = np.full(len(t), np.inf)
    active = np.arange(len(t))
    project = _BatchProjector(model, len(t))
    for _ in range(iterations):
        if not len(active):
            break
        moved = t[active] @ rot[active].transpose(0, 2, 1) + tr[active, None]
        rec[active] = project(moved, active)
        rot[active], tr[active], _ = kabsch(t[active], rec[active])
        moved = t[active] @ rot[active].transpose(0, 2, 1) + tr[active, None]
        err = ((moved - rec[active]) ** 2).sum((1, 2))
        p = prev[active]
        done = np.isfinite(p) & (p - err <= tol * np.where(np.isfinite(p), p, 0.0))
        prev[active] = err
        active = active[~done]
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

    def energy(w2, w3, pose):
        rec = model.reconstruct(w2, w3)
        return float(((pose.apply(t) - rec) ** 2).sum()), rec

    err, rec = energy(w2, w3, pose)
    for _ in range(iterations):
        x = pose.apply(t).reshape(-1) - mean
        hm = (x @ flat).reshape(m2, m3)                               # M_(1)(x − x̄)
        w2 = solve(np.einsum("b,abcd,d->ac", w3, g4, w3), hm @ w3, lo[:m2], hi[:m2], w2)
        w3 = solve(np.einsum("a,abcd,c->bd", w2, g4, w2), w2 @ hm, lo[m2:], hi[m2:], w3)
        rec = model.reconstruct(w2, w3)
        pose = similarity_from_points(t, rec, scale=False)
        new, rec = energy(w2, w3, pose)
        stop = err - new <= tol * err
        err = min(err, new)
        if stop:
            break
    return w2, w3, pose, err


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
        pose = similarity_from_points(t, model.reconstruct(w2, w3), scale=False)
        res = _box_steps(model, t, w2, w3, lo, hi, pose, iterations, tol)
        if best is None or res[3] < best[3]:
            best = res
    w2, w3, pose, _ = best
    return pose.inverse().apply(model.reconstruct(w2, w3)), pose, (w2, w3)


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
    rec = pose.apply(s)
    for _ in range(iterations):
        ok = np.isfinite(d)
        if ok.sum() < 3:
            break
        c = np.where(ok[:, None], c, s)
        new_pose = similarity_from_points(c, rec, scale=False)
        new_rec = _project_one(model, new_pose.apply(c))
        new_s = new_pose.inverse().apply(new_rec)
        nd, nc, _ = prox.query(new_s)
        new_err = float((nd * nd).sum())
        if not new_err < err:
            break
        stop = err - new_err <= tol * err
        s, rec, pose, d, c, err = new_s, new_rec, new_pose, nd, nc, new_err
        if stop:
            break
    return s, pose


__all__ = ["ORACLE_MODELS", "box_oracle_projection", "check_oracle_model", "error_summary",
           "oracle_projection", "oracle_projections", "surface_errors",
           "surface_oracle_projection", "vertex_errors"]
