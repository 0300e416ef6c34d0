"""Landmark-guided removal of template fitting's correspondence drift.

Template fitting leaves every registered face with a smooth slip of its vertices within the
surface (thesis §6.1). Chapter 6 removes it by making the model compact; measured against the
true correspondence of our synthetic world that does not move a template fitting's drift
(BENCHMARKS.md, "Where the energies put the truth": the drifted registration is as compact as
the truth or more), because the shapes alone do not say where the truth is. The manual
landmarks that come with a database do (BU-3DFE has 83 per scan; thesis §4.1.1 trains its
landmark model on them): at each annotated landmark the registration's landmark vertex should
be where the annotator put it.

:func:`correct_drift` turns that into a correction of each registered shape:

1. the drift seen at the landmarks, ``d_l = x_{v_l} − a_l`` (registered landmark vertex minus
   annotation, mm), projected onto the tangent plane of the registration (a re-parametrisation
   moves vertices within the surface; the normal part is annotation noise or surface error);
2. a smooth field through those samples: Gaussian-process regression (kriging) with the
   squared-exponential kernel ``k(x, y) = σ_d² exp(−‖x − y‖² / 2ℓ²)`` (``drift_sd_mm`` σ_d,
   ``kernel_mm`` ℓ) and, per landmark, the annotation noise in its tangent plane (the normal
   part unobserved): isotropic (``annotation_sd_mm``, the default, chosen on validation) or
   anisotropic (``covariance="annotation"``: the documented
   :data:`facespace.data.landmarks.ANNOTATION_NOISE`, a jaw point uncertain along the jaw, an
   eye corner in no direction);
3. every vertex slid within the registration's own surface by minus the field's tangential
   part (through the texture map, :func:`facespace.geometry.sliding.slide`), so the surface is
   unchanged and only the correspondence moves.

A facespace addition, not in the thesis. Landmark outliers (offsets above ``max_offset_mm``)
are left out of the regression.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Callable, Sequence

import numpy as np
from scipy.linalg import solve
from scipy.spatial.distance import cdist

from .._threads import single_threaded
from ..data.database import FaceDatabase
from ..data.landmarks import annotation_frames, documented_noise
from ..errors import FacespaceError
from ..geometry.mesh import edges, vertex_normals
from ..geometry.sliding import UVLocator, apply_sliding, slide, uv_jacobians

__all__ = ["DriftCorrectionOptions", "correct_drift", "drift_field"]


@dataclass(frozen=True)
class DriftCorrectionOptions:
    """Options of :func:`correct_drift`.

    Parameters
    ----------
    kernel_mm : float
        Correlation length ℓ of the drift (mm): the squared-exponential kernel's width.
        The defaults (ℓ 25 mm, σ_d 1.5 mm, isotropic 1.5 mm) measured best on the validation
        population (BENCHMARKS.md; ``validate_defaults.py drift-correction``).
    drift_sd_mm : float
        Prior standard deviation σ_d of each tangential drift component (mm).
    covariance : {"isotropic", "annotation"}
        The annotation noise of each landmark in its tangent plane: ``annotation_sd_mm`` in
        every direction, or its documented anisotropic covariance
        (:data:`~facespace.data.landmarks.ANNOTATION_NOISE`; landmarks without a documented
        uncertainty get ``annotation_sd_mm``). Chosen on validation (BENCHMARKS.md): the
        isotropic noise removes more drift — the prior's constant σ_d understates the drift at
        the outer boundary, where the jaw points sit whose documented noise along the jaw is
        largest.
    annotation_sd_mm : float
        Isotropic annotation sd (mm).
    max_offset_mm : float
        Landmarks whose tangential offset from the registration exceeds this are taken for
        annotation errors and left out (mm).
    """

    kernel_mm: float = 25.0
    drift_sd_mm: float = 1.5
    covariance: str = "isotropic"
    annotation_sd_mm: float = 1.5
    max_offset_mm: float = 12.0

    def __post_init__(self):
        for k in ("kernel_mm", "drift_sd_mm", "annotation_sd_mm", "max_offset_mm"):
            v = getattr(self, k)
            if not (np.isfinite(v) and v > 0):
                raise FacespaceError(f"{k} must be a positive number (mm), got {v}")
        if self.covariance not in ("annotation", "isotropic"):
            raise FacespaceError(f"covariance must be 'annotation' or 'isotropic', "
                                 f"got {self.covariance!r}")


#: Variance (mm²) given to the normal direction of every landmark offset: unobserved.
_UNOBSERVED_MM2 = 1e4


def _noise_covariances(face: np.ndarray, nrm: np.ndarray, template, names: Sequence[str],
                       opt: DriftCorrectionOptions) -> np.ndarray:
    """Noise covariance of each landmark's tangential offset, (L, 3, 3) mm², given the
    normals (L, 3) at the landmarks: the annotation's in the tangent plane, unobserved along
    the normal."""
    names = tuple(names)
    cov = (np.eye(3) - nrm[:, :, None] * nrm[:, None, :]) * opt.annotation_sd_mm ** 2
    if opt.covariance == "annotation":
        known = documented_noise(names)
        if known:
            frames, sds = annotation_frames(face, template, tuple(names[k] for k in known))
            cov[known] = np.einsum("lji,lj,ljk->lik", frames[:, :2], sds[:, :2] ** 2,
                                   frames[:, :2])
    # the normal part of an offset is not drift (it is projected out): unobserved
    return cov + _UNOBSERVED_MM2 * nrm[:, :, None] * nrm[:, None, :]


def drift_field(shape: np.ndarray, template, names: Sequence[str], landmarks: np.ndarray,
                options: DriftCorrectionOptions | None = None) -> np.ndarray:
    """The drift of one registered shape interpolated from its annotated landmarks, (n, 3) mm.

    Parameters
    ----------
    shape : ndarray, shape (n, 3)
        Registered face in template topology, mm.
    template : Template
    names : sequence of str
        Landmark names, (L,).
    landmarks : ndarray, shape (L, 3)
        Their annotated positions on the scanned surface, mm; NaN rows are unannotated.
    options : DriftCorrectionOptions, optional

    Returns
    -------
    ndarray, shape (n, 3)
        The posterior mean of the tangential drift at every vertex (mm): where the registration
        put each vertex minus where it belongs. Zero without usable landmarks.
    """
    opt = options or DriftCorrectionOptions()
    x = np.asarray(shape, float)
    a = np.asarray(landmarks, float)
    idx = np.asarray(template.landmark_indices(tuple(names)))
    if a.shape != (len(idx), 3):
        raise FacespaceError(f"landmarks must have shape ({len(idx)}, 3), got {a.shape}")
    nrm = vertex_normals(x, template.triangles)
    d = x[idx] - a
    d -= (d * nrm[idx]).sum(1, keepdims=True) * nrm[idx]
    ok = np.isfinite(d).all(1)
    ok[ok] = np.linalg.norm(d[ok], axis=1) <= opt.max_offset_mm
    if not ok.any():
        return np.zeros_like(x)
    p, d = x[idx[ok]], d[ok]
    cov = _noise_covariances(x, nrm[idx[ok]], template,
                             [n for n, k in zip(names, ok) if k], opt)
    m = len(p)
    k_ll = np.exp(-cdist(p, p, "sqeuclidean") / (2 * opt.kernel_mm ** 2))
    big = np.kron(k_ll * opt.drift_sd_mm ** 2, np.eye(3))
    blocks = big.reshape(m, 3, m, 3)                           # a view: (l, ·, l', ·)
    blocks[np.arange(m), :, np.arange(m), :] += cov
    alpha = solve(big, d.reshape(-1), assume_a="pos").reshape(m, 3)
    k_xl = np.exp(-cdist(x, p, "sqeuclidean") / (2 * opt.kernel_mm ** 2))
    f = opt.drift_sd_mm ** 2 * (k_xl @ alpha)
    return f - (f * nrm).sum(1, keepdims=True) * nrm


@single_threaded
def correct_drift(db: FaceDatabase, names: Sequence[str], landmarks: np.ndarray,
                  options: DriftCorrectionOptions | None = None,
                  progress: Callable[[int, int], None] | None = None) -> FaceDatabase:
    """The database with each registered shape's drift, seen at its annotated landmarks,
    slid out (surfaces unchanged, correspondence moved).

    Parameters
    ----------
    db : FaceDatabase
        Registered faces (I, E, n, 3) mm.
    names : sequence of str
        Landmark names of the template, (L,).
    landmarks : ndarray, shape (I, E, L, 3)
        Annotated landmarks of every face, mm (NaN: not annotated; e.g.
        :func:`facespace.synth.annotation.annotate_database`).
    options : DriftCorrectionOptions, optional
    progress : callable, optional
        Called as ``progress(done, total)`` after each shape.

    Returns
    -------
    FaceDatabase
        Same faces, labels and ground truth; ``shapes`` re-parametrised within their surfaces.

    Examples
    --------
    >>> import facespace as fs
    >>> from facespace.synth.annotation import annotate_database
    >>> db = fs.synthesize_population(4, 1, seed=3)  # doctest: +SKIP
    >>> names, lm = annotate_database(db, "all", seed=1)  # doctest: +SKIP
    >>> fixed = fs.groupwise.correct_drift(db, names, lm)  # doctest: +SKIP
    """
    opt = options or DriftCorrectionOptions()
    lm = np.asarray(landmarks, float)
    want = (db.n_identities, db.n_expressions, len(names), 3)
    if lm.shape != want:
        raise FacespaceError(f"landmarks must have shape {want}, got {lm.shape}")
    tpl = db.template
    locator = UVLocator(tpl.uv, tpl.triangles)
    pairs = edges(tpl.triangles)
    out = np.array(db.shapes, copy=True)
    todo = list(zip(*np.nonzero(db.present)))
    for k, (i, e) in enumerate(todo):
        x = np.asarray(db.shapes[i, e], float)
        f = drift_field(x, tpl, names, lm[i, e], opt)
        if np.any(f):
            jac = uv_jacobians(x, tpl.uv, tpl.triangles, pairs)
            t, lam = slide(x, tpl.uv, jac, locator, tpl.triangles, -f)
            out[i, e] = apply_sliding(x, tpl.triangles, t, lam)
        if progress is not None:
            progress(k + 1, len(todo))
    return replace(db, shapes=out)
