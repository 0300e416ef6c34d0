"""Rigid and similarity transforms: Procrustes (Umeyama 1991) and point-to-plane ICP."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..errors import FacespaceError


@dataclass(frozen=True)
class RigidTransform:
    """``x -> scale · R x + t`` (a similarity; ``scale = 1`` for a rigid motion), mm."""

    rotation: np.ndarray = field(default_factory=lambda: np.eye(3))
    translation: np.ndarray = field(default_factory=lambda: np.zeros(3))
    scale: float = 1.0

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Transform points (..., 3)."""
        return self.scale * np.asarray(points) @ self.rotation.T + self.translation

    def apply_vectors(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate direction vectors (normals), (..., 3)."""
        return np.asarray(vectors) @ self.rotation.T

    def inverse(self) -> "RigidTransform":
        r = self.rotation.T
        return RigidTransform(r, -(r @ self.translation) / self.scale, 1.0 / self.scale)

    def compose(self, first: "RigidTransform") -> "RigidTransform":
        """``self ∘ first``: apply ``first``, then ``self``."""
        return RigidTransform(self.rotation @ first.rotation,
                              self.scale * self.rotation @ first.translation + self.translation,
                              self.scale * first.scale)

    def as_dict(self) -> dict:
        return {"rotation": self.rotation.tolist(), "translation_mm": self.translation.tolist(),
                "scale": float(self.scale)}

    @classmethod
    def from_dict(cls, d: dict) -> "RigidTransform":
        return cls(np.asarray(d["rotation"], float), np.asarray(d["translation_mm"], float),
                   float(d.get("scale", 1.0)))

    def angle_degrees(self) -> float:
        """Rotation angle in degrees."""
        return float(np.degrees(np.arccos(np.clip((np.trace(self.rotation) - 1) / 2, -1, 1))))


def rotation_matrix(axis_angle: np.ndarray) -> np.ndarray:
    """Rotation matrix of an axis-angle vector (radians), Rodrigues' formula."""
    v = np.asarray(axis_angle, float)
    theta = np.linalg.norm(v)
    if theta < 1e-15:
        return np.eye(3)
    k = v / theta
    kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(theta) * kx + (1 - np.cos(theta)) * kx @ kx


def kabsch(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None = None,
           scale: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares rotation, translation and (optionally) scale, for one or many point sets.

    Minimises ``Σ_k w_k ‖s R p_k + t − q_k‖²`` over rotations ``R`` (reflections excluded),
    translations ``t`` and, with ``scale=True``, a uniform scale ``s > 0``: Kabsch's (1976)
    SVD solution with Umeyama's (1991) reflection correction and scale, "Least-squares
    estimation of transformation parameters between two point patterns", IEEE TPAMI 13(4),
    eqs. 38–42. No degeneracy checks (see :func:`similarity_from_points`).

    Parameters
    ----------
    source : ndarray, shape (..., k, 3)
        Points ``p``; leading axes are a batch of independent problems.
    target : ndarray, shape (..., k, 3)
        Points ``q``, broadcast against ``source`` (e.g. one ``(k, 3)`` set for a batch).
    weights : ndarray, shape (..., k), optional
        Non-negative weights, broadcast likewise; default all equal.
    scale : bool
        Estimate ``s`` (a similarity); otherwise ``s = 1`` (a rigid motion).

    Returns
    -------
    rotation : ndarray, shape (..., 3, 3)
    translation : ndarray, shape (..., 3)
    scale : ndarray, shape (...)
        With ``target ≈ scale · source @ rotation.T + translation``.
    """
    src = np.asarray(source, float)
    dst = np.asarray(target, float)
    shape = np.broadcast_shapes(src.shape, dst.shape)
    src, dst = np.broadcast_to(src, shape), np.broadcast_to(dst, shape)
    if weights is None:
        w = np.full(shape[:-1], 1.0 / shape[-2])
    else:
        w = np.broadcast_to(np.asarray(weights, float), shape[:-1])
        w = w / w.sum(-1, keepdims=True)
    mu_s = (w[..., None, :] @ src)[..., 0, :]
    mu_d = (w[..., None, :] @ dst)[..., 0, :]
    s0, d0 = src - mu_s[..., None, :], dst - mu_d[..., None, :]
    cov = np.swapaxes(d0 * w[..., None], -1, -2) @ s0
    u, sv, vt = np.linalg.svd(cov)
    d = np.where(np.linalg.det(u) * np.linalg.det(vt) < 0, -1.0, 1.0)
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    r = u @ vt
    if scale:
        var_s = (w * (s0 * s0).sum(-1)).sum(-1)
        with np.errstate(divide="ignore", invalid="ignore"):
            c = (sv[..., 0] + sv[..., 1] + d * sv[..., 2]) / var_s
    else:
        c = np.ones(shape[:-2])
    t = mu_d - ((c[..., None, None] * r) @ mu_s[..., None])[..., 0]
    return r, t, c


def similarity_from_points(source: np.ndarray, target: np.ndarray, scale: bool = True,
                           weights: np.ndarray | None = None) -> RigidTransform:
    """Least-squares similarity (or rigid) transform mapping ``source`` onto ``target``.

    Umeyama (1991), "Least-squares estimation of transformation parameters between two point
    patterns", with the reflection correction (:func:`kabsch`), after checks for degenerate
    point sets. (The author's tools instead use an RMS-radius scale and the polar factor of a
    least-squares linear map, which is not optimal.)

    Parameters
    ----------
    source, target : ndarray, shape (k, 3), k >= 3
    scale : bool
        Estimate a uniform scale (similarity) or not (rigid).
    weights : ndarray, shape (k,), optional

    Returns
    -------
    RigidTransform
        With ``transform.apply(source) ≈ target``.
    """
    src, dst = np.asarray(source, float), np.asarray(target, float)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise FacespaceError("point sets for alignment must both be (k, 3)")
    if len(src) < 3:
        raise FacespaceError(f"alignment needs at least 3 point pairs, got {len(src)}")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, float)
    w = w / w.sum()
    s0 = src - w @ src
    var_s = float((w * (s0 ** 2).sum(1)).sum())
    if var_s < 1e-12:
        raise FacespaceError("alignment points are degenerate (all at one place)")
    if np.linalg.matrix_rank(s0, tol=1e-6 * np.sqrt(var_s)) < 2:
        raise FacespaceError("alignment points are collinear")
    r, t, c = kabsch(src, dst, weights, scale)
    return RigidTransform(r, t, float(c))


@dataclass
class ICPResult:
    """Result of :func:`icp_point_to_plane`."""

    transform: RigidTransform
    iterations: int
    rms_mm: float
    inlier_fraction: float
    converged: bool


def icp_point_to_plane(source: np.ndarray, target: np.ndarray, target_normals: np.ndarray,
                       init: RigidTransform | None = None, max_iterations: int = 50,
                       trim: float = 0.9, max_distance: float | None = 10.0,
                       tol: float = 1e-7, tree: cKDTree | None = None,
                       estimate_scale: bool = False) -> ICPResult:
    """Trimmed point-to-plane ICP (Chen & Medioni 1992; trimming as Chetverikov et al. 2002).

    Moves ``source`` (k, 3) onto the surface sampled by ``target`` (m, 3) with unit normals.
    Each iteration pairs every transformed source point with its nearest target point (kd-tree
    built once), keeps the ``trim`` fraction with the smallest distances (and within
    ``max_distance`` mm), and solves the linearised point-to-plane problem for a small rotation
    and translation (and, optionally, a scale).
    """
    src = np.asarray(source, float)
    tgt = np.asarray(target, float)
    nrm = np.asarray(target_normals, float)
    tree = tree or cKDTree(tgt)
    t = init or RigidTransform()
    rms, frac, it, converged = np.inf, 0.0, 0, False
    for it in range(1, max_iterations + 1):
        p = t.apply(src)
        # threads pay off only for big queries (starting them costs ~0.5 ms)
        dist, idx = tree.query(p, workers=-1 if len(p) > 20000 else 1)
        keep = np.isfinite(dist)
        if max_distance is not None:
            keep &= dist <= max_distance
        if keep.sum() < 6:
            raise FacespaceError("ICP: fewer than 6 point pairs within reach; the scan and the "
                                 "model are too far apart (check the landmarks and units)")
        cut = np.quantile(dist[keep], trim) if trim < 1 else np.inf
        keep &= dist <= cut
        q, n, pk = tgt[idx[keep]], nrm[idx[keep]], p[keep]
        r = ((pk - q) * n).sum(1)
        cols = [np.cross(pk, n), n]
        if estimate_scale:
            cols.append(((pk - t.translation) * n).sum(1, keepdims=True))
        a = np.hstack(cols)
        sol = np.linalg.lstsq(a, -r, rcond=None)[0]
        step = RigidTransform(rotation_matrix(sol[:3]), sol[3:6],
                              1.0 + (sol[6] if estimate_scale else 0.0))
        t = step.compose(t)
        new_rms = float(np.sqrt((r ** 2).mean()))
        frac = float(keep.mean())
        if abs(rms - new_rms) < tol * max(new_rms, 1e-9) or np.linalg.norm(sol) < tol:
            rms, converged = new_rms, True
            break
        rms = new_rms
    return ICPResult(t, it, rms, frac, converged)
