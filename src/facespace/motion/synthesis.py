"""Synthesis of facial motion from registered sequences (thesis §4.4.1-4.4.3, §4.5.4-4.5.6).

A registered motion sequence is one identity vector ``w2`` (m2,) and an expression curve
``w3,i`` (F, m3) of a multilinear model (thesis §4.3); its frames are
``f(w2, w3,i)`` (eq. 3.16), in mm. This module provides

* :func:`morph` — expression morphing between two frames (§4.4.1, Fig. 4.13);
* :class:`CombinedPCA` — a PCA of identity vectors and a PCA of temporally registered
  expression curves, sampled and combined to make new sequences (§4.4.2, Figs. 4.14-4.15);
* :func:`animate_scan` — animating a static neutral scan with the best-matching registered
  sequence (§4.4.3, Figs. 4.16-4.17);
* helpers for temporal registration (arc-length resampling of expression curves, §4.3.3) and
  for pictures of frame sequences (PNG strips, animated GIFs).
"""
from __future__ import annotations

import dataclasses
import warnings
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..errors import FacespaceError
from ..fitting.sequence import resample_arc_length
from ..fitting.static import FitOptions, fit_multilinear_to_scan
from ..models.multilinear import MultilinearModel

__all__ = ["AnimationResult", "CombinedPCA", "MotionSynthesis", "animate_scan",
           "apex_expression", "identity_distance", "identity_weights", "morph",
           "morph_coefficients", "synthesize_motion", "temporally_register"]


# -- temporal registration ---------------------------------------------------------------------
def temporally_register(curves: Sequence[np.ndarray], count: int) -> np.ndarray:
    """Temporally register expression curves by resampling each by arc length (thesis §4.3.3).

    Parameters
    ----------
    curves : sequence of ndarray, each (F_s, m3)
        Expression curves of registered sequences (frame counts may differ).
    count : int
        Common number of frames ``T`` (>= 2).

    Returns
    -------
    ndarray, shape (S, T, m3)
        Each curve resampled by :func:`facespace.fitting.sequence.resample_arc_length`. Since
        sequences start and end neutral, the apex of each resampled curve lies near its middle.
    """
    if count < 2:
        raise FacespaceError(f"need at least 2 frames to resample to, got {count}")
    curves = [np.asarray(c, float) for c in curves]
    if not curves:
        raise FacespaceError("no expression curves to register")
    dims = {c.shape[1] if c.ndim == 2 else -1 for c in curves}
    if len(dims) != 1 or -1 in dims or any(len(c) < 1 for c in curves):
        raise FacespaceError("expression curves must all be (frames, m3) with the same m3")
    return np.stack([np.repeat(c, count, axis=0) if len(c) == 1
                     else resample_arc_length(c, count) for c in curves])


def apex_expression(curve: np.ndarray) -> np.ndarray:
    """Expression coefficients of the apex frame of a registered sequence (thesis §4.4.4).

    The apex is the midpoint of the arc-length-resampled expression curve (the sequence starts
    and ends neutral). The curve (F, m3) is resampled to an odd number of frames (F or F + 1)
    and the middle sample (half the arc length) is returned, shape (m3,).
    """
    c = np.asarray(curve, float)
    if c.ndim != 2 or len(c) == 0:
        raise FacespaceError(f"expression curve must be (frames, m3), got shape {c.shape}")
    count = max(3, len(c) + (1 - len(c) % 2))
    return temporally_register([c], count)[0, count // 2]


# -- morphing (§4.4.1) -------------------------------------------------------------------------
def morph_coefficients(w2_start: np.ndarray, w3_start: np.ndarray, w2_end: np.ndarray,
                       w3_end: np.ndarray, frames: int = 30) -> tuple[np.ndarray, np.ndarray]:
    """Coefficients of an expression morph (thesis §4.4.1).

    The identity is the average of the two frames' identities (both frames show the same
    subject); the expression interpolates linearly from ``w3_start`` to ``w3_end``.

    Returns
    -------
    identity : ndarray, shape (m2,)
    expressions : ndarray, shape (frames, m3)
        Row 0 is ``w3_start``, the last row ``w3_end``.
    """
    a2, b2 = np.asarray(w2_start, float), np.asarray(w2_end, float)
    a3, b3 = np.asarray(w3_start, float), np.asarray(w3_end, float)
    if a2.shape != b2.shape or a3.shape != b3.shape or a2.ndim != 1 or a3.ndim != 1:
        raise FacespaceError("morph endpoints must be coefficient vectors of the same model")
    if frames < 2:
        raise FacespaceError(f"a morph needs at least 2 frames, got {frames}")
    t = np.linspace(0.0, 1.0, frames)[:, None]
    return 0.5 * (a2 + b2), (1 - t) * a3 + t * b3


def morph(model: MultilinearModel, w2_start: np.ndarray, w3_start: np.ndarray,
          w2_end: np.ndarray, w3_end: np.ndarray, frames: int = 30) -> np.ndarray:
    """Morph between two frames of one subject (thesis §4.4.1, §4.5.4, Fig. 4.13).

    Parameters
    ----------
    model : MultilinearModel
    w2_start, w3_start : ndarray, shapes (m2,), (m3,)
        Identity and expression coefficients of the start frame.
    w2_end, w3_end : ndarray, shapes (m2,), (m3,)
        Those of the end frame (possibly from another registered sequence).
    frames : int
        Number of frames ``F`` (>= 2), endpoints included.

    Returns
    -------
    ndarray, shape (F, n, 3)
        Faces in mm (model frame): the mean of the two identities with linearly interpolated
        expression coefficients. If both identities are equal the first and last frames equal
        the two input frames.

    Examples
    --------
    >>> seq = morph(model, w2, model.neutral_expression, w2, w3_happy, frames=30)  # doctest: +SKIP
    """
    _check_coefficients(model, w2_start, np.atleast_2d(w3_start))
    _check_coefficients(model, w2_end, np.atleast_2d(w3_end))
    w2, w3 = morph_coefficients(w2_start, w3_start, w2_end, w3_end, frames)
    return model.reconstruct(w2, w3)


def _check_coefficients(model: MultilinearModel, w2: np.ndarray, curve: np.ndarray) -> None:
    m2, m3 = model.n_identity_components, model.n_expression_components
    w2, curve = np.asarray(w2), np.asarray(curve)
    if w2.shape != (m2,) or curve.ndim != 2 or curve.shape[1] != m3:
        raise FacespaceError(f"coefficients do not fit the model: identity {w2.shape} and "
                             f"expression {curve.shape} for a model with m2 = {m2}, m3 = {m3}")


# -- combined PCA (§4.4.2) ---------------------------------------------------------------------
def _pca(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean (D,), components (k, D) (orthonormal rows) and standard deviations (k,) of the rows
    of ``x`` (S, D); sample covariance ``XᵀX / (S − 1)``; only components with nonzero spread."""
    mean = x.mean(0)
    _, sv, vt = np.linalg.svd(x - mean, full_matrices=False)
    sd = sv / np.sqrt(max(len(x) - 1, 1))
    keep = sd > 1e-12 * max(float(sd[0]) if len(sd) else 0.0, 1e-300)
    vt, sd = vt[keep], sd[keep]
    # a deterministic sign: the largest-magnitude entry of each component is positive
    sign = np.sign(vt[np.arange(len(vt)), np.abs(vt).argmax(1)])
    return mean, vt * sign[:, None], sd


@dataclass(frozen=True, eq=False)
class CombinedPCA:
    """PCA spaces of identity vectors and of expression curves of one expression (§4.4.2).

    Fit with :meth:`fit` on the identities and temporally registered expression curves of the
    registered sequences of one expression. A new sequence combines a sample of the identity
    space with a sample of the curve space (thesis §4.5.5: Fig. 4.14 varies the curve along its
    first component at the mean identity, Fig. 4.15 the identity at the mean curve).

    Attributes
    ----------
    identity_mean_ : ndarray, shape (m2,)
    identity_components_ : ndarray, shape (k2, m2)
        Orthonormal principal directions of the identity vectors (``k2 <= S − 1``).
    identity_sigmas_ : ndarray, shape (k2,)
        Standard deviation along each direction: the singular value of the centred data over
        ``√(S − 1)`` (the square root of the covariance eigenvalue).
    curve_mean_ : ndarray, shape (T, m3)
        The mean expression curve.
    curve_components_ : ndarray, shape (k3, T·m3)
        Orthonormal principal directions of the flattened curves (points of ``R^{T·m3}``).
    curve_sigmas_ : ndarray, shape (k3,)
    n_sequences_ : int
        ``S``, the number of training sequences.
    """

    identity_mean_: np.ndarray
    identity_components_: np.ndarray
    identity_sigmas_: np.ndarray
    curve_mean_: np.ndarray
    curve_components_: np.ndarray
    curve_sigmas_: np.ndarray
    n_sequences_: int

    @classmethod
    def fit(cls, identities: np.ndarray, curves: np.ndarray) -> "CombinedPCA":
        """Learn both PCA spaces.

        Parameters
        ----------
        identities : ndarray, shape (S, m2)
            Identity coefficients of the S registered sequences.
        curves : ndarray, shape (S, T, m3)
            Their expression curves, already temporally registered to a common length ``T``
            (:func:`temporally_register`).

        Returns
        -------
        CombinedPCA

        Examples
        --------
        >>> curves = temporally_register([c for _, c in happy], 40)       # doctest: +SKIP
        >>> pca = CombinedPCA.fit(np.stack([w2 for w2, _ in happy]), curves)  # doctest: +SKIP
        >>> plus3 = pca.synthesize(model, curve_sigma=3.0)   # Fig. 4.14 top  # doctest: +SKIP
        """
        w2 = np.asarray(identities, float)
        c = np.asarray(curves, float)
        if w2.ndim != 2 or c.ndim != 3 or len(w2) != len(c):
            raise FacespaceError(f"need identities (S, m2) and curves (S, T, m3) of the same S, "
                                 f"got {w2.shape} and {c.shape}")
        if len(w2) < 2:
            raise FacespaceError(f"a PCA needs at least 2 sequences, got {len(w2)}")
        if not (np.isfinite(w2).all() and np.isfinite(c).all()):
            raise FacespaceError("identities or expression curves contain NaN or infinity")
        m2_mean, m2_comp, m2_sd = _pca(w2)
        c_mean, c_comp, c_sd = _pca(c.reshape(len(c), -1))
        return cls(m2_mean, m2_comp, m2_sd, c_mean.reshape(c.shape[1:]), c_comp, c_sd, len(w2))

    @property
    def n_frames(self) -> int:
        """``T``, frames of every curve."""
        return self.curve_mean_.shape[0]

    @staticmethod
    def _along(mean, comps, sds, component, sigmas, what):
        if not 0 <= component < len(comps):
            raise FacespaceError(f"{what} component {component} out of range: the PCA has "
                                 f"{len(comps)} component(s) (at most sequences − 1)")
        s = np.atleast_1d(np.asarray(sigmas, float))
        return mean.reshape(-1) + (s * sds[component])[:, None] * comps[component]

    def identity_variation(self, component: int = 0,
                           sigmas: Sequence[float] | np.ndarray = (-3.0, 0.0, 3.0)) -> np.ndarray:
        """Identity vectors ``w̄2 + s·σ_k·v_k`` for each ``s`` in ``sigmas``, shape (K, m2)."""
        return self._along(self.identity_mean_, self.identity_components_, self.identity_sigmas_,
                           component, sigmas, "identity")

    def curve_variation(self, component: int = 0,
                        sigmas: Sequence[float] | np.ndarray = (-3.0, 0.0, 3.0)) -> np.ndarray:
        """Expression curves ``w̄3 + s·σ_k·v_k`` for each ``s`` in ``sigmas``, (K, T, m3)."""
        out = self._along(self.curve_mean_, self.curve_components_, self.curve_sigmas_,
                          component, sigmas, "expression-curve")
        return out.reshape((-1,) + self.curve_mean_.shape)

    def sample(self, rng: np.random.Generator | int | None = None
               ) -> tuple[np.ndarray, np.ndarray]:
        """A random new sequence: Gaussian samples of both PCA spaces (thesis §4.4.2).

        Returns ``(identity (m2,), curve (T, m3))``.
        """
        rng = np.random.default_rng(rng)
        a = rng.standard_normal(len(self.identity_sigmas_)) * self.identity_sigmas_
        b = rng.standard_normal(len(self.curve_sigmas_)) * self.curve_sigmas_
        return (self.identity_mean_ + a @ self.identity_components_,
                self.curve_mean_ + (b @ self.curve_components_).reshape(self.curve_mean_.shape))

    def synthesize(self, model: MultilinearModel, identity_sigma: float = 0.0,
                   curve_sigma: float = 0.0, component: int = 0, *,
                   identity_component: int | None = None,
                   curve_component: int | None = None) -> np.ndarray:
        """A new motion sequence from both PCA spaces (thesis §4.4.2, Figs. 4.14-4.15).

        Parameters
        ----------
        model : MultilinearModel
            The model the sequences were registered with.
        identity_sigma, curve_sigma : float
            Positions along the chosen component in units of its standard deviation σ (the
            thesis uses −3σ, 0, +3σ); 0 is the mean identity / mean curve.
        component : int
            Principal component of both spaces (0 = first).
        identity_component, curve_component : int, optional
            Separate components for the two spaces (default: ``component``).

        Returns
        -------
        ndarray, shape (T, n, 3)
            Frames in mm (model frame).
        """
        w2 = self.identity_variation(component if identity_component is None
                                     else identity_component, [identity_sigma])[0]
        w3 = self.curve_variation(component if curve_component is None else curve_component,
                                  [curve_sigma])[0]
        _check_coefficients(model, w2, w3)
        return model.reconstruct(w2, w3)


# -- static scan animation (§4.4.3) ------------------------------------------------------------
@dataclass
class MotionSynthesis:
    """New sequences from a combined PCA of registered sequences (thesis §4.4.2).

    Attributes
    ----------
    pca : CombinedPCA
    frames : int
        Frames of every sequence (the curves resampled by arc length).
    variations : list of (sigma, ndarray (frames, n, 3))
        One synthesised sequence per requested ``sigma`` (mm, model frame).
    """

    pca: "CombinedPCA"
    frames: int
    variations: list


def synthesize_motion(model: MultilinearModel, registrations: Sequence, mode: str,
                      sigmas: Sequence[float], component: int = 0,
                      frames: int | None = None) -> MotionSynthesis:
    """Fit a combined PCA of identities × arc-length-resampled expression curves to registered
    sequences and walk ``sigmas`` standard deviations along one component (Figs. 4.14–4.15).

    Parameters
    ----------
    model : MultilinearModel
    registrations : sequence of RegisteredSequence
        At least two (``identity`` (m2,), ``expression`` (F, m3)).
    mode : {"identity", "expression"}
        Vary the identity (with the mean expression curve) or the curve (mean identity).
    sigmas : sequence of float
    component : int
    frames : int, optional
        Frames per synthesised sequence (default: the median length of the inputs).
    """
    if len(registrations) < 2:
        raise FacespaceError(f"a PCA needs at least 2 sequences, got {len(registrations)}")
    if mode not in ("identity", "expression"):
        raise FacespaceError(f"mode must be 'identity' or 'expression', got {mode!r}")
    count = frames if frames is not None else max(
        2, int(round(np.median([len(r.expression) for r in registrations]))))
    if count < 2:
        raise FacespaceError(f"--frames must be at least 2, got {count}")
    curves = temporally_register([r.expression for r in registrations], count)
    pca = CombinedPCA.fit(np.stack([r.identity for r in registrations]), curves)
    out = []
    for s in sigmas:
        ident, curve = (s, 0.0) if mode == "identity" else (0.0, s)
        out.append((float(s), pca.synthesize(model, ident, curve, component)))
    return MotionSynthesis(pca, count, out)


@dataclass
class AnimationResult:
    """Result of :func:`animate_scan`.

    Attributes
    ----------
    best_index : int
        Index of the best-matching candidate sequence.
    distances : ndarray, shape (J,)
        Dissimilarity of each candidate in mm: ``sqrt(Σ_k λ_k (w2,k^s − w2,k)² / n)``, the
        identity distance weighted by the identity-mode eigenvalues ``λ_k``
        (:func:`identity_distance`).
    identity : ndarray, shape (m2,)
        Fitted identity ``w2^s`` of the scan for the best candidate.
    frames : ndarray, shape (F, n, 3)
        The animated scan in the scan's coordinate frame, mm.
    expression : ndarray, shape (F, m3)
        The best candidate's expression curve.
    model_frames : ndarray, shape (F, n, 3)
        The same frames in the model frame (frontal, for rendering).
    scan_to_model : RigidTransform
        Pose of the scan found by the best candidate's fit.
    fitted_identities : ndarray, shape (J, m2)
        ``w2^s`` fitted for every candidate.
    fit_distance_mm : list of dict
        Fit-to-scan distance statistics of each candidate's fit.
    """

    best_index: int
    distances: np.ndarray
    identity: np.ndarray
    frames: np.ndarray
    expression: np.ndarray
    model_frames: np.ndarray
    scan_to_model: object
    fitted_identities: np.ndarray
    fit_distance_mm: list


def _fixed_expression_model(model: MultilinearModel, w3: np.ndarray) -> MultilinearModel:
    """The model with its expression mode contracted by a fixed ``w3``.

    ``f'(w2, [1]) = x̄ + (M ×3 w3ᵀ) ×2 w2ᵀ = f(w2, w3)``: a model with a one-dimensional
    expression space whose only coefficient is 1 (pinned by a collapsed box), so the static fit
    optimises the identity (and pose) only.
    """
    t = np.tensordot(model.tensor, np.asarray(w3, float), axes=([1], [0]))[:, None, :]
    one = np.ones(1)
    return MultilinearModel(model.mean, t, model.identity_coefficients, np.ones((1, 1)),
                            model.identity_mean, one, one, model.identity_eigenvalues, one,
                            model.method, model.template)


def identity_weights(model: MultilinearModel) -> np.ndarray:
    """Variability of each identity component: the eigenvalues of the identity-mode covariance
    (its singular values, as it is symmetric positive semi-definite), shape (m2,), mm²."""
    return np.asarray(model.identity_eigenvalues[: model.n_identity_components], float)


def identity_distance(model: MultilinearModel, w2_a: np.ndarray, w2_b: np.ndarray
                      ) -> np.ndarray:
    """Variability-weighted distance of identity vectors (thesis §4.4.3), mm.

    ``d = sqrt(Σ_k λ_k (a_k − b_k)² / n)`` with ``λ_k`` the identity-mode eigenvalues
    (:func:`identity_weights`) and ``n`` the number of vertices. The thesis weighs each
    component by its variability; dividing by ``n`` only changes the unit: for an untruncated
    expression mode, ``d`` is the RMS vertex distance between the faces of the two identities
    over the training expressions. ``w2_a``, ``w2_b`` (..., m2) broadcast; returns (...).
    """
    diff = np.asarray(w2_a, float) - np.asarray(w2_b, float)
    return np.sqrt((diff ** 2 * identity_weights(model)).sum(-1) / model.template.n_vertices)


def animate_scan(model: MultilinearModel, vertices: np.ndarray, triangles: np.ndarray | None,
                 landmarks: dict[str, np.ndarray],
                 sequences: Sequence[tuple[np.ndarray, np.ndarray]], options=None,
                 init=None) -> AnimationResult:
    """Animate a static neutral scan with the best-matching registered sequence (§4.4.3).

    For each candidate sequence ``(w2, w3,i)`` the expression of the scan is fixed to the
    sequence's first frame ``w3,1``, the identity is initialised to ``w2`` and the model is
    fitted to the scan (``E_D``, thesis eq. 4.3; here with the static fit of
    :func:`facespace.fitting.static.fit_multilinear_to_scan`, identity and pose only). The
    dissimilarity is the distance between the fitted ``w2^s`` and ``w2``, each identity
    component weighted by its variability (the eigenvalue of the identity-mode covariance
    matrix, :func:`identity_distance`). The best candidate has the lowest dissimilarity; the
    scan in motion is ``f(w2^s, w3,i)``.

    Parameters
    ----------
    model : MultilinearModel
    vertices : ndarray, shape (m, 3)
        The scan in mm, any pose; ideally neutral.
    triangles : ndarray, shape (t, 3), optional
    landmarks : dict name -> (3,)
        Scan landmarks in mm (template vocabulary) for the initial alignment.
    sequences : sequence of (w2 (m2,), curve (F_j, m3))
        Candidate registered sequences (e.g. all of one expression).
    options : FitOptions, optional
        Options of the static fit; the expression box is collapsed regardless.
    init : RigidTransform, optional
        Scan → model pose to start every fit from (default: landmark alignment).

    Returns
    -------
    AnimationResult
        Frames in the scan's coordinate frame (and in the model frame).

    Examples
    --------
    >>> res = animate_scan(model, scan_v, scan_t, scan_landmarks, surprise_seqs)  # doctest: +SKIP
    >>> res.best_index, res.frames.shape                                         # doctest: +SKIP
    (3, (60, 6706, 3))
    """
    seqs = [(np.asarray(w2, float), np.asarray(c, float)) for w2, c in sequences]
    if not seqs:
        raise FacespaceError("no candidate sequences to animate the scan with")
    for w2, c in seqs:
        _check_coefficients(model, w2, c)
    opt = dataclasses.replace(options or FitOptions(), box_expression=0.0, prior_expression=0.0)
    fits = []
    for w2, c in seqs:
        reduced = _fixed_expression_model(model, c[0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")   # alignment notes repeat for every candidate
            fits.append(fit_multilinear_to_scan(reduced, vertices, triangles, landmarks, opt,
                                                init=init, start=(w2, np.ones(1))))
    fitted = np.stack([f.identity for f in fits])
    ref = np.stack([w2 for w2, _ in seqs])
    dist = identity_distance(model, fitted, ref)
    best = int(np.argmin(dist))
    curve = seqs[best][1]
    model_frames = model.reconstruct(fitted[best], curve)
    pose = fits[best].scan_to_model
    return AnimationResult(best, dist, fitted[best], pose.inverse().apply(model_frames), curve,
                           model_frames, pose, fitted, [f.distance_mm for f in fits])


# -- pictures ----------------------------------------------------------------------------------
